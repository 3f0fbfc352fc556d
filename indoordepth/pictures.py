"""Pictures without torch: depth colour maps, captions, RGB PNG files and reading image files, for
predict, evaluate, training's validation, the shards' preview, the ScanNet test set and the run report."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from indoordepth.camera import MAX_DEPTH_M
from indoordepth.errors import IndoorDepthError
from indoordepth.files import atomic_write_bytes

_JPEG_MAGIC, _PNG_MAGIC = b"\xff\xd8", b"\x89PNG\r\n\x1a\n"
_JPEG_START_OF_SCAN, _JPEG_END_OF_IMAGE = b"\xff\xda", b"\xff\xd9"
_PNG_END_CHUNK = b"IEND"


class ImageFileError(IndoorDepthError):
    """An image file that cannot be read, is damaged or does not decode; one line naming it."""


def draw_caption(image: np.ndarray, text: str, origin: tuple[int, int] = (4, 14)) -> None:
    """In place: white text outlined in black at `origin` (x, y of the baseline), readable on any picture."""
    for colour, thickness in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, thickness, cv2.LINE_AA)


def _colour_map(levels: np.ndarray, valid: np.ndarray, colormap: int) -> np.ndarray:
    """(H, W) uint8 levels → (H, W, 3) uint8 RGB through an OpenCV colour map, black where not valid."""
    rgb = cv2.cvtColor(cv2.applyColorMap(levels, colormap), cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


def colourise(values: np.ndarray, valid: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """(H, W) values → (H, W, 3) uint8 RGB (viridis over [vmin, vmax], never black), black where not valid.

    For depth: near (low) = dark purple, far (high) = yellow, in indoor-eval's and indoor-predict's pictures.
    """
    scaled = np.clip((np.asarray(values, dtype=np.float64) - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    return _colour_map(np.round(scaled * 255).astype(np.uint8), valid, cv2.COLORMAP_VIRIDIS)


def colour_depth(depth: np.ndarray, max_depth: float = MAX_DEPTH_M) -> np.ndarray:
    """(H, W) metres → (H, W, 3) RGB over the fixed range [0, max_depth] (magma, near = bright); 0 = black.

    The fixed range makes pictures of the shards and of successive validations comparable.
    """
    scaled = np.clip(depth / max_depth, 0, 1)
    return _colour_map((255 * (1 - scaled)).astype(np.uint8), depth > 0, cv2.COLORMAP_MAGMA)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB picture as a PNG file, atomically."""
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    atomic_write_bytes(Path(path), encoded.tobytes())


def truncation(data: bytes) -> str | None:
    """Why the JPEG or PNG file `data` is cut short, or None (other formats are not checked here).

    A JPEG ends with an end-of-image marker after its last start-of-scan (the entropy-coded data
    between them cannot hold either marker); a PNG ends with its IEND chunk. A cut file would decode
    in part, its missing rows filled in.
    """
    if data.startswith(_JPEG_MAGIC) and data.rfind(_JPEG_END_OF_IMAGE) < data.rfind(_JPEG_START_OF_SCAN):
        return "the JPEG is cut short (no end-of-image marker after its image data)"
    if data.startswith(_PNG_MAGIC) and _PNG_END_CHUNK not in data[-12:]:
        return "the PNG is cut short (no IEND chunk at its end)"
    return None


@contextmanager
def _opencv_quiet() -> Iterator[None]:
    """OpenCV's own log lines off for the block: the caller reports a file that does not decode, once."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def read_image_file(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """The image in file `path` as cv2.imread(path, flags) gives it (BGR for colour), for any file name.

    The bytes are decoded in memory, so OpenCV never sees the name (a name that is not valid UTF-8
    crashes cv2.imread). ImageFileError naming the file for one that cannot be read, is empty, is cut
    short (`truncation`: never decoded in part) or does not decode.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise ImageFileError(f"{path}: cannot read the image ({err.strerror or err})") from None
    if not data:
        raise ImageFileError(f"{path}: damaged image: the file is empty")
    cut = truncation(data)
    if cut is not None:
        raise ImageFileError(f"{path}: damaged image: {cut}")
    with _opencv_quiet():
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    if image is None:
        raise ImageFileError(f"{path}: cannot decode the image (damaged, or not a PNG or JPEG file)")
    return image
