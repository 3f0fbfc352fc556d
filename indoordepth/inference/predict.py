"""Depth for any image or video: read the inputs, run the DepthNet at 320×256, map the depth back.

This module imports no torch: the depth comes from a `DepthFunction`, `predict_torch.predict_depth`
(a DepthNet: a .pt export, a checkpoint or a run) or `predict_onnx.predict_depth` (an exported
.onnx model through onnxruntime, numpy only). Both follow the steps below.

Network input (`prepare_input`, the one place for it): predict feeds the *whole* image — the W×H
frame is area-resized to 320×256 and its intrinsics are scaled by 320/W, 256/H
(`camera.crop_resize_intrinsics` with crop 0: the authors' convention, no half-pixel shift).
The NYU evaluation protocol (`indoordepth.evaluate.protocols`) differs only in first cropping
16 px per side, which removes the undistortion border of NYU frames; arbitrary photos have none.

Output (`disparity.disparity_to_depth`): the (256, 320) disparity is bilinearly resized to W×H
(align_corners=False, the pixel-centre grid of cv2.resize) and depth = 1/disparity, as the NYU
protocol does. A model trained at another size (or an ONNX graph fixed at one) gets the 320×256
frame area-resized to its size, K scaled along, and its disparity bilinearly resized back to
320×256 first (`disparity.network_disparity`).

Scale: a self-supervised monocular network knows depth only up to one unknown factor. Evaluation
fixes it per image by median scaling against ground truth; predict has no ground truth, so its
"metres" are the network's own scale (close to metric only as far as training made it so).

Faults: two inputs whose outputs would have the same name are refused before anything is
written (`check_output_names`); an input that cannot be decoded, or is cut short, is skipped and
reported, the others are written; any file name works, valid UTF-8 or not; depth that is not
finite (a diverged model) is refused, naming the image; a write that fails (a full disk, a file
in place of the output folder) removes what was written for that image and stops with one line.
"""

from __future__ import annotations

import io
import math
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from indoordepth.camera import (
    MAX_DEPTH_M,
    RAW_HEIGHT,
    RAW_WIDTH,
    RGB_K,
    TRAIN_HEIGHT,
    TRAIN_WIDTH,
    crop_resize_intrinsics,
    intrinsics_matrix,
)
from indoordepth.errors import IndoorDepthError
from indoordepth.files import WriteError, atomic_write_bytes, make_folder
from indoordepth.inference.point_cloud import depth_to_points, write_ply
from indoordepth.pictures import ImageFileError, colourise, draw_caption, read_image_file
from indoordepth.pipeline.frames import resize_rgb

NETWORK_SIZE = (TRAIN_WIDTH, TRAIN_HEIGHT)  # (W, H) the network sees, as in training and evaluation
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".webm")
MM_PER_M = 1000.0  # the 16-bit PNG stores millimetres
MAX_PNG_DEPTH_M = np.iinfo(np.uint16).max / MM_PER_M  # 65.535 m: the largest depth a uint16 mm PNG holds
OUTPUT_SUFFIXES = ("_depth.png", "_depth.npy", "_depth_vis.png")  # + ".ply" with ply=True
# The colour picture spans each image's 2nd–98th percentile of valid depth; a legend strip below.
VIS_PERCENTILES = (2.0, 98.0)
LEGEND_HEIGHT = 20
# (H_i, W_i, 3) uint8 RGB images and their 3×3 K at W_i×H_i → (H_i, W_i) float32 depth of each, in the
# network's scale: `predict_torch.predict_depth` or `predict_onnx.predict_depth` with their model bound.
DepthFunction = Callable[[Sequence[np.ndarray], Sequence[np.ndarray]], list[np.ndarray]]


class InputError(IndoorDepthError):
    """An input path that is missing, of an unsupported type, or that cannot be decoded (names it)."""


class PredictionError(IndoorDepthError):
    """A prediction that must not be written (non-finite depth), naming the image."""


@dataclass(frozen=True)
class PredictSummary:
    """What `predict_inputs` wrote: one name per image or video frame, all in out_dir."""

    names: list[str]
    out_dir: Path
    ply: bool


# ------------------------------------------------------------------------------------ geometry


def default_intrinsics(width: int, height: int) -> np.ndarray:
    """3×3 K for a W×H image without calibration: the NYU RGB camera `RGB_K` scaled from 640×480.

    fx·W/640, fy·H/480, cx·W/640, cy·H/480 (no half-pixel shift); for other aspect ratios fx and
    fy scale differently, i.e. the field of view of the Kinect RGB camera is kept.
    """
    return crop_resize_intrinsics(RGB_K, crop=0, src_size=(RAW_WIDTH, RAW_HEIGHT), dst_size=(width, height))


def prepare_input(rgb: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB and its 3×3 K (pixels at W×H) → ((256, 320, 3) uint8, 3×3 K at 320×256).

    The whole image, area-resized (no crop; see the module docstring).
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or min(rgb.shape[:2]) < 1:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3×3, got {K.shape}")
    height, width = rgb.shape[:2]
    small = resize_rgb(np.ascontiguousarray(rgb), NETWORK_SIZE)
    return small, crop_resize_intrinsics(K, crop=0, src_size=(width, height), dst_size=NETWORK_SIZE)


# ------------------------------------------------------------------------------------ inputs


def read_image(path: Path) -> np.ndarray:
    """An image file → (H, W, 3) uint8 RGB (grey and 16-bit images converted, alpha dropped).

    Any file name works; a file cut short is refused as damaged, never decoded in part
    (`pictures.read_image_file`).
    """
    try:
        return cv2.cvtColor(read_image_file(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    except ImageFileError as err:
        raise InputError(str(err)) from None


@contextmanager
def opencv_path(path: Path) -> Iterator[str]:
    """`path` as a string OpenCV can open: itself, or, for a name that is not valid UTF-8 (which OpenCV
    cannot convert: cv2.VideoCapture crashes on it), a link to it with a plain name in a temporary folder."""
    text = str(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        with tempfile.TemporaryDirectory(prefix="indoordepth-") as folder:
            link = Path(folder) / f"input{path.suffix}"  # an accepted (ASCII) video suffix, see _kind
            link.symlink_to(path.absolute())
            yield str(link)
        return
    yield text


def iter_video(path: Path, every: int = 1) -> Iterator[tuple[str, np.ndarray]]:
    """Frames 0, every, 2·every, … of a video as (`<stem>_<frame:06d>`, (H, W, 3) uint8 RGB)."""
    with opencv_path(path) as name:
        capture = cv2.VideoCapture(name)
        try:
            if not capture.isOpened():
                raise InputError(f"{path}: cannot open the video")
            index = 0
            yielded = 0
            while True:
                ok, bgr = capture.read()
                if not ok:
                    break
                if index % every == 0:
                    yield f"{path.stem}_{index:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                    yielded += 1
                index += 1
            if yielded == 0:
                raise InputError(f"{path}: no frame could be decoded from the video")
        finally:
            capture.release()


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return "image"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    raise InputError(
        f"{path}: unsupported input type {path.suffix or '(no suffix)'!r} "
        f"(images: {' '.join(IMAGE_SUFFIXES)}; videos: {' '.join(VIDEO_SUFFIXES)}; or a folder)"
    )


def collect_inputs(paths: Sequence[Path]) -> list[tuple[Path, str]]:
    """Expand the command-line inputs into (file, 'image' | 'video'), in order; folders → their images, sorted.

    Raises InputError naming the path for a missing path, an unsupported file or a folder without
    images (`check_output_names` checks that the outputs do not collide).
    """
    if not paths:
        raise InputError("no input given")
    files: list[tuple[Path, str]] = []
    for path in map(Path, paths):
        if path.is_dir():
            # A broken link named like an image is listed (then skipped as unreadable), not passed over.
            images = sorted(p for p in path.iterdir() if not p.is_dir() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not images:
                raise InputError(f"{path}: folder holds no {'/'.join(IMAGE_SUFFIXES)} image")
            files.extend((p, "image") for p in images)
        elif path.exists():
            files.append((path, _kind(path)))
        else:
            raise InputError(f"{path}: no such file or folder")
    return files


def _collision(later: Path | str, earlier: Path | str, name: str) -> InputError:
    return InputError(
        f"{later} and {earlier} have the same output name {name!r}: their outputs would overwrite "
        "each other (rename one)"
    )


def _frame_named(name: str, videos: dict[str, Path], every: int) -> tuple[Path, int] | None:
    """(video, frame index) of the frame of `videos` (by stem) that `iter_video` would name `name`, if any."""
    stem, _, digits = name.rpartition("_")
    if stem not in videos or not digits.isdecimal() or f"{int(digits):06d}" != digits or int(digits) % every:
        return None
    return videos[stem], int(digits)


def check_output_names(files: Sequence[tuple[Path, str]], every: int = 1) -> None:
    """InputError naming two inputs of `files` (from collect_inputs) whose outputs would have the same name.

    An image writes `<stem>_depth.png`, …, the frames of a video `<stem>_<frame:06d>_depth.png`, …
    (`iter_video`, every `every`-th frame). Two images, or two videos, of the same stem collide
    (`a.png` and `a.jpg`), and so does an image named like a frame that a video writes
    (`clip_000000.png` and `clip.avi`), whether or not the video is that long: its length is known
    only once it is decoded. Frame names of videos with different stems never coincide (the part
    after the last `_` holds only digits).
    """
    seen: dict[str, dict[str, Path]] = {"image": {}, "video": {}}
    for file, kind in files:
        earlier = seen[kind].get(file.stem)
        if earlier is not None:
            raise _collision(file, earlier, file.stem if kind == "image" else f"{file.stem}_<frame>")
        seen[kind][file.stem] = file
    for stem, image in seen["image"].items():
        frame = _frame_named(stem, seen["video"], every)
        if frame is not None:
            raise _collision(image, f"frame {frame[1]} of {frame[0]}", stem)


@dataclass
class Inputs:
    """The decoded inputs: iterating gives (output name, (H, W, 3) uint8 RGB) in order.

    An image or video that cannot be decoded is skipped; its one-line reason is added to
    `skipped` and iteration goes on with the next input.
    """

    files: list[tuple[Path, str]]  # (file, 'image' | 'video'), from collect_inputs
    every: int = 1
    skipped: list[str] = field(default_factory=list)

    @property
    def total(self) -> int | None:
        """Images and video frames to expect (a video that does not open counts none), or None where a
        video does not say how many frames it has."""
        count = 0
        for path, kind in self.files:
            if kind == "image":
                count += 1
                continue
            with opencv_path(path) as name:
                capture = cv2.VideoCapture(name)
                opened = capture.isOpened()
                frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if opened else 0
                capture.release()
            if opened and frames <= 0:
                return None
            count += math.ceil(frames / self.every)
        return count

    def __iter__(self) -> Iterator[tuple[str, np.ndarray]]:
        for path, kind in self.files:
            try:
                if kind == "image":
                    yield path.stem, read_image(path)
                else:
                    yield from iter_video(path, self.every)
            except InputError as err:
                self.skipped.append(str(err))


def iter_inputs(paths: Sequence[Path], every: int = 1) -> Inputs:
    """Every image and every `every`-th video frame of `paths`, in order (`Inputs`).

    Images are named by their stem, video frames `<video stem>_<frame:06d>`. The paths and their
    output names are checked (`collect_inputs`, `check_output_names`) when this is called, before
    anything is decoded; an input that does not decode is skipped while iterating and listed in
    `.skipped`, naming the file.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    files = collect_inputs(paths)
    check_output_names(files, every)
    return Inputs(files, every)


# ------------------------------------------------------------------------------------ outputs


def check_max_depth(max_depth: float) -> None:
    """ValueError unless 0 < max_depth ≤ 65.535 m, the range of a uint16 millimetre PNG."""
    if not 0 < max_depth <= MAX_PNG_DEPTH_M:
        raise ValueError(f"max_depth must be in (0, {MAX_PNG_DEPTH_M}] m (uint16 millimetres), got {max_depth}")


def depth_to_png_mm(depth: np.ndarray, max_depth: float = MAX_DEPTH_M) -> np.ndarray:
    """(H, W) metres → (H, W) uint16 millimetres round(depth·1000); 0 where depth > max_depth (invalid)."""
    check_max_depth(max_depth)
    valid = np.isfinite(depth) & (depth > 0) & (depth <= max_depth)
    return np.where(valid, np.round(depth * MM_PER_M), 0).astype(np.uint16)


def _encode_png(image: np.ndarray, path: Path) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return data.tobytes()


def depth_picture(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) depth and its valid pixels → (H + LEGEND_HEIGHT, W, 3) uint8 RGB with a legend strip below.

    The colours span this image's 2nd–98th percentile of valid depth (viridis, near = dark, far =
    bright: the convention of indoor-eval's pictures), black where not valid; the strip shows the
    colour bar with the range in the network's scale.
    """
    height, width = depth.shape
    if valid.any():
        near, far = (float(v) for v in np.percentile(depth[valid], VIS_PERCENTILES))
    else:
        near, far = 0.0, 1.0
    far = max(far, near + 1e-6)
    bar = np.broadcast_to(np.linspace(near, far, width, dtype=np.float32), (LEGEND_HEIGHT, width))
    legend = colourise(bar, np.ones(bar.shape, dtype=bool), near, far)
    draw_caption(legend, f"near {near:.2f}", (2, LEGEND_HEIGHT - 6))
    text = f"{far:.2f} m far"
    (text_width, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    draw_caption(legend, text, (max(width - text_width - 2, 2), LEGEND_HEIGHT - 6))
    return np.concatenate([colourise(depth, valid, near, far), legend], axis=0)


def write_prediction(
    out_dir: Path,
    name: str,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    max_depth: float = MAX_DEPTH_M,
    ply: bool = False,
) -> list[Path]:
    """Write one prediction atomically; returns the paths written.

    rgb (H, W, 3) uint8, depth (H, W) metres (network scale), K 3×3 at W×H.
    `<name>_depth.png`: uint16 mm, 0 = invalid or beyond max_depth; `<name>_depth.npy`: float32
    metres, every pixel; `<name>_depth_vis.png`: `depth_picture` of the PNG's valid pixels (their
    2nd–98th percentile, near = dark as in indoor-eval's pictures, black = 0 in the PNG, a legend
    strip below); `<name>.ply` (ply=True): the PNG's valid pixels back-projected with K (OpenCV
    camera axes: x right, y down, z forward), coloured by the image. When a write fails
    (WriteError), the files already written for this image are removed.
    """
    out_dir = Path(out_dir)
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth {depth.shape} and image {rgb.shape[:2]} sizes differ")
    mm = depth_to_png_mm(depth, max_depth)
    shown = np.where(mm > 0, depth, 0.0)
    paths = [out_dir / f"{name}{suffix}" for suffix in OUTPUT_SUFFIXES] + ([out_dir / f"{name}.ply"] if ply else [])
    buffer = io.BytesIO()
    np.save(buffer, depth)
    picture = cv2.cvtColor(depth_picture(shown, mm > 0), cv2.COLOR_RGB2BGR)
    try:
        atomic_write_bytes(paths[0], _encode_png(mm, paths[0]))
        atomic_write_bytes(paths[1], buffer.getvalue())
        atomic_write_bytes(paths[2], _encode_png(picture, paths[2]))
        if ply:
            points, pixels = depth_to_points(shown, np.asarray(K, dtype=np.float64))
            write_ply(paths[3], points, rgb.reshape(-1, 3)[pixels])
    except WriteError:
        for path in paths:
            if not path.is_dir():  # a folder in the place of an output is what failed, not an output
                path.unlink(missing_ok=True)
        raise
    return paths


def predict_inputs(
    depth_of: DepthFunction,
    inputs: Iterable[tuple[str, np.ndarray]],
    out_dir: Path,
    intrinsics: tuple[float, float, float, float] | None = None,
    batch_size: int = 8,
    max_depth: float = MAX_DEPTH_M,
    ply: bool = False,
    progress: bool = True,
    total: int | None = None,
) -> PredictSummary:
    """Predict (`depth_of`) and write (`write_prediction`) the depth of every (name, (H, W, 3) uint8 RGB) of `inputs`.

    inputs: typically `iter_inputs(paths, every)`, consumed in batches of batch_size, so videos
    need not fit in memory. intrinsics: (fx, fy, cx, cy) in pixels of each input's own
    resolution, the same for all inputs; None = `default_intrinsics` of each input's size.
    total: the number of inputs, for the progress bar's ETA. Depth that is not finite →
    PredictionError naming the image, before anything of its batch is written. out_dir is
    created first (WriteError naming it where it cannot be: a file in place of a folder above
    it, no permission).
    """
    check_max_depth(max_depth)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: the output folder (--out) is a file")
    make_folder(out_dir)
    names: list[str] = []
    with tqdm(total=total, unit="image", desc="predict", disable=not progress, dynamic_ncols=True) as bar:

        def flush(batch: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
            depths = depth_of([rgb for _, rgb, _ in batch], [K for _, _, K in batch])
            for (name, _, _), depth in zip(batch, depths, strict=True):
                bad = int(np.count_nonzero(~np.isfinite(depth)))
                if bad:
                    raise PredictionError(
                        f"{name}: the model predicts non-finite depth (NaN or inf) at {bad} of "
                        f"{depth.size} pixels; nothing written for it (has the model diverged?)"
                    )
            for (name, rgb, K), depth in zip(batch, depths, strict=True):
                write_prediction(out_dir, name, rgb, depth, K, max_depth, ply)
                names.append(name)
            bar.update(len(batch))

        pending: list[tuple[str, np.ndarray, np.ndarray]] = []
        for name, rgb in inputs:
            height, width = rgb.shape[:2]
            K = default_intrinsics(width, height) if intrinsics is None else intrinsics_matrix(*intrinsics)
            pending.append((name, rgb, K))
            if len(pending) == batch_size:
                flush(pending)
                pending = []
        if pending:
            flush(pending)
    return PredictSummary(names=names, out_dir=out_dir, ply=ply)
