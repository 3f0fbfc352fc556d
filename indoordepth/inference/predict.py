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

Inputs are found and decoded by `input_files`, the files of each image written by `output_files`.

Faults: two inputs whose outputs would have the same name are refused before anything is
written (`check_output_names`); an input that cannot be decoded, or is cut short, is skipped and
reported, the others are written; any file name works, valid UTF-8 or not; depth that is not
finite (a diverged model) is refused, naming the image; a write that fails (a full disk, a file
in place of the output folder) removes what was written for that image and stops with one line.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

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
from indoordepth.files import make_folder
from indoordepth.inference.input_files import InputError
from indoordepth.inference.output_files import check_max_depth, write_prediction
from indoordepth.pipeline.frames import resize_rgb

NETWORK_SIZE = (TRAIN_WIDTH, TRAIN_HEIGHT)  # (W, H) the network sees, as in training and evaluation
# (H_i, W_i, 3) uint8 RGB images and their 3×3 K at W_i×H_i → (H_i, W_i) float32 depth of each, in the
# network's scale: `predict_torch.predict_depth` or `predict_onnx.predict_depth` with their model bound.
DepthFunction = Callable[[Sequence[np.ndarray], Sequence[np.ndarray]], list[np.ndarray]]


class PredictionError(IndoorDepthError):
    """A prediction that must not be written (non-finite depth), naming the image."""


@dataclass(frozen=True)
class PredictSummary:
    """What `predict_inputs` wrote: one name per image or video frame, all in out_dir."""

    names: list[str]
    out_dir: Path
    ply: bool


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
