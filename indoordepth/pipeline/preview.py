"""A picture of what the shards hold: per sample, the three frames, the pseudo-planes, the lines and depth.

The PNG carries a text chunk naming its writer (`Software: indoordepth preview`): a later preview
replaces a file that holds one, and refuses any other file (a photo, another picture) unless
--force (docs/troubleshooting.md, "Replacing files").
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.errors import IndoorDepthError
from indoordepth.files import ReplaceRefused, atomic_write_bytes
from indoordepth.pictures import colour_depth, draw_caption
from indoordepth.pipeline.manifest import ManifestError, load_manifest, shard_path
from indoordepth.pipeline.shards import ShardReader, ShardSample


def colour_labels(labels: np.ndarray) -> np.ndarray:
    """(H, W) plane labels → (H, W, 3) uint8, one fixed colour per label, black for 0 (no plane)."""
    rng = np.random.default_rng(0)
    palette = rng.integers(60, 256, size=(int(labels.max()) + 1, 3), dtype=np.uint8)
    palette[0] = 0
    return palette[labels]


def draw_lines(image: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """The segments (L, 4) drawn over a copy of the (H, W, 3) image."""
    canvas = (image // 2).copy()
    for x1, y1, x2, y2 in lines:
        cv2.line(canvas, (round(x1), round(y1)), (round(x2), round(y2)), (255, 255, 0), 1, cv2.LINE_AA)
    return canvas


def _label(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    draw_caption(out, text)
    return out


def sample_row(sample: ShardSample) -> np.ndarray:
    """One row: source −, target, source +, planes, lines (and depth)."""
    tiles = [
        _label(sample.source_before, "source -"),
        _label(sample.target, sample.target_name.split("/")[0]),
        _label(sample.source_after, "source +"),
        _label(colour_labels(sample.planes), f"{int(sample.planes.max())} planes"),
        _label(draw_lines(sample.target, sample.lines), f"{len(sample.lines)} lines"),
    ]
    if sample.depth is not None:
        tiles.append(_label(colour_depth(sample.depth), "depth"))
    return np.concatenate(tiles, axis=1)


MAX_SAMPLES = 100  # rows of 256 px: a taller picture is no preview, and 47K rows would need 70 GB
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_MARK = b"Software\x00indoordepth preview"  # a PNG tEXt chunk's keyword, NUL, text
_HEADER_BYTES = 1 << 16  # where the mark is looked for: it follows the 33 bytes of signature and IHDR


class PreviewError(IndoorDepthError):
    """A preview that cannot be written where it was asked to be (not a .png, a folder, too many samples)."""


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def preview_png(rgb: np.ndarray) -> bytes:
    """The PNG bytes of an (H, W, 3) uint8 RGB picture, marked as written by preview (after IHDR)."""
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("PNG encoding failed")
    data = encoded.tobytes()
    end_of_header = len(_PNG_MAGIC) + 25  # IHDR: length, type, 13 bytes, crc
    return data[:end_of_header] + _chunk(b"tEXt", _MARK) + data[end_of_header:]


def written_by_preview(path: Path) -> bool:
    """Whether `path` is a PNG file that preview wrote: its mark follows the header, or, unmarked (written
    before the mark existed), its size is a grid of 5 or 6 tiles of 320×256 by 1 to MAX_SAMPLES rows."""
    try:
        with open(path, "rb") as f:
            head = f.read(_HEADER_BYTES)
    except OSError:
        return False
    if not head.startswith(_PNG_MAGIC) or len(head) < 24 or head[12:16] != b"IHDR":
        return False
    width, height = struct.unpack(">II", head[16:24])
    earlier = width in (5 * TRAIN_WIDTH, 6 * TRAIN_WIDTH) and height % TRAIN_HEIGHT == 0
    return _chunk(b"tEXt", _MARK) in head or (earlier and 0 < height // TRAIN_HEIGHT <= MAX_SAMPLES)


def check_preview_out(png: Path, force: bool) -> bool:
    """Before drawing into `png`: PreviewError unless a .png file name; ReplaceRefused for an existing file that
    preview did not write, unless force; returns whether it replaces such a file."""
    if png.suffix.lower() != ".png":
        raise PreviewError(f"{png}: preview writes a PNG picture; give --out a file name ending in .png")
    if png.is_dir():
        raise PreviewError(f"{png}: a folder; give --out a file name ending in .png")
    if not os.path.lexists(png) or written_by_preview(png):
        return False  # nothing there, or an earlier preview: drawn afresh
    if not force:
        raise ReplaceRefused(
            f"{png}: already exists and is not a preview that indoor-prep wrote; give --force to replace it, "
            "or write to another file"
        )
    return True


def write_preview(
    out_dir: Path, png: Path, num_samples: int = 4, force: bool = False, log: Callable[[str], None] = print
) -> int:
    """Write a PNG grid of up to `num_samples` samples spread over the dataset; returns the rows drawn.

    An existing `png` is replaced if an earlier preview wrote it, refused otherwise unless force.
    """
    out_dir, png = Path(out_dir), Path(png)
    if not 0 < num_samples <= MAX_SAMPLES:
        raise PreviewError(f"--samples {num_samples}: a preview draws 1 to {MAX_SAMPLES} samples")
    replaces = check_preview_out(png, force)
    manifest = load_manifest(out_dir)
    readers = [ShardReader(shard_path(out_dir, s["file"])) for s in manifest["shards"]]
    index = [(r, i) for r in readers for i in range(len(r))]
    if not index:
        raise ManifestError(f"{out_dir}: the shards hold no sample")
    picks = np.unique(np.linspace(0, len(index) - 1, min(num_samples, len(index))).round().astype(int))
    rows = [sample_row(index[k][0].sample(index[k][1])) for k in picks]
    for reader in readers:
        reader.close()
    if replaces:
        log(f"replacing {png}, which held other content (--force)")
    atomic_write_bytes(png, preview_png(np.concatenate(rows, axis=0)))
    return len(rows)
