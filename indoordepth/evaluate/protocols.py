"""The evaluation protocols of docs/evaluation.md and the shards' validation one, each a frozen dataclass.

NYUv2 (the authors' protocol):
  input   16-px crop of the 640×480 image (608×448), area-resized to 320×256; the network gets
          the test set's K (`camera.RGB_K`) cropped and scaled the same way, i.e. `camera.TRAIN_K`;
  output  the predicted *disparity* bilinearly resized to 608×448, depth = 1/disparity, placed
          back into the crop region (rows 16:464, cols 16:624) of the 640×480 frame;
  mask    0.01 < gt < 10 inside the eval window rows 44:471, cols 40:601 of 640×480 (0-based,
          end-exclusive: the toolbox's 1-based mask(45:471, 41:601)). That window reaches 7 rows
          past the prediction (rows 464–470 lie in the 16-px border). The authors apply it to the
          608×448 crop as rows 28:455, cols 24:585, which numpy clips to the crop's 448 rows, so the
          pixels actually evaluated are rows 44:464, cols 40:601 of 640×480 — `effective_window`.
  scale   per image s = median(gt)/median(pred) over the masked pixels, then clamp to [0.01, 10].
ScanNet:
  input   no crop: the 640×480 image area-resized to 320×256; K = the test set's intrinsics
          (ScanNet colour K scaled from 1296×968 to 640×480, `testset_builders.SCANNET_K`) scaled by
          320/640, 256/480 (fx·sx, fy·sy, cx·sx, cy·sy, no half-pixel shift);
  output  disparity resized to 640×480 with torch's 'nearest' (source pixel floor(x·in/out), the
          same as cv2.INTER_NEAREST), depth = 1/disparity;
  mask    gt > 0; scale by the median ratio, clamp to [0.1, 10].
Sequence (RGB-D sequences: TUM RGB-D, 7-Scenes, ScanNet scenes; each image with its own K):
  input   the 640×480 image centre-cropped to the network's aspect 320/256 = 1.25 (600×480: 20
          columns off each side, rows kept), area-resized to 320×256; the image's own K cropped and
          scaled the same way (no half-pixel shift) — what build-shards does for these sources;
  output  disparity bilinearly resized to 600×480, depth = 1/disparity, placed back (cols 20:620);
  mask    0.01 < gt < 10 inside the prediction window; median scaling, clamp to [0.01, 10].
Shards (training's validation, `shards_protocol`):
  input   the shards' target frames, already cropped and resized to the network size: no crop, no
          resize (the frame is the (H, W) batch at the run's image size), K = the shard's;
  output  the disparity at the frame size, depth = 1/disparity;
  mask    NYU's range 0.01 < gt < 10 over the whole frame; scale by the median ratio, clamp to [0.01, 10].
Metrics are computed per image on the masked pixels (`Protocol.score`) and then averaged (runner, validation).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
from torch import Tensor

from indoordepth.camera import (
    CROP,
    MAX_DEPTH_M,
    RAW_HEIGHT,
    RAW_WIDTH,
    TRAIN_HEIGHT,
    TRAIN_WIDTH,
    crop_resize_intrinsics,
    intrinsics_matrix,
)
from indoordepth.evaluate.metrics import compute_depth_metrics, median_scale
from indoordepth.inference.disparity import UPSAMPLE_MODES, disparity_to_depth
from indoordepth.pipeline.frames import resize_rgb
from indoordepth.pipeline.testset_reader import FRAME_SHAPE, PROTOCOL_NAMES, TestSet

# NYU eval window (docs/evaluation.md): toolbox 1-based mask(45:471, 41:601) → 0-based, end-exclusive.
NYU_EVAL_WINDOW = (44, 471, 40, 601)  # (top, bottom, left, right) in 640×480
NYU_DEPTH_RANGE = (0.01, MAX_DEPTH_M)  # metres: valid 0.01 < gt < 10, and the clamp of the prediction
SCANNET_CLAMP = (0.1, MAX_DEPTH_M)  # metres; ScanNet's valid mask is gt > 0 only
# (rows, cols) off each side of 640×480 to reach the network's aspect 320/256: 600×480, i.e. (0, 20).
SEQUENCE_INPUT_CROP = (0, (RAW_WIDTH - round(RAW_HEIGHT * TRAIN_WIDTH / TRAIN_HEIGHT)) // 2)
SHARDS_PROTOCOL = "shards"  # training's validation on shards with depth; not a test-set protocol

Window = tuple[int, int, int, int]  # (top, bottom, left, right), 0-based, end-exclusive, in the frame


def _intersect(a: Window, b: Window) -> Window:
    return max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])


class Score(NamedTuple):
    """One image's score: its valid pixels, the scale applied and the metrics; None, None without a valid pixel."""

    valid_pixels: int
    scale: float | None
    metrics: dict[str, float] | None


@dataclass(frozen=True)
class Protocol:
    """How a test set (or validation shards) is fed to the network and scored. Frame = the stored image.

    input_crop: px removed from every side of the frame before the area resize to input_size (W, H),
        or (rows, cols): px removed from the top and the bottom, and from the left and the right;
    upsample_mode: interpolation of the (B, 1, H, W) disparity back to the cropped frame size;
    gt_min, gt_max: valid ground truth gt_min < gt (< gt_max unless None), metres;
    eval_window: (top, bottom, left, right) of the frame scored (None = all of it);
    median_scaling: multiply each prediction by median(gt)/median(pred) over its valid pixels;
    clamp: (low, high) metres applied to the scaled prediction;
    frame_shape: (H, W) of the frames (test sets: 640×480).
    """

    name: str
    input_crop: int | tuple[int, int]
    upsample_mode: str
    gt_min: float
    gt_max: float | None
    eval_window: Window | None
    clamp: tuple[float, float]
    median_scaling: bool = True
    input_size: tuple[int, int] = (TRAIN_WIDTH, TRAIN_HEIGHT)
    frame_shape: tuple[int, int] = FRAME_SHAPE

    def __post_init__(self) -> None:
        names = (*PROTOCOL_NAMES, SHARDS_PROTOCOL)
        if self.name not in names:
            raise ValueError(f"protocol name must be one of {names}, got {self.name!r}")
        if self.upsample_mode not in UPSAMPLE_MODES:
            raise ValueError(f"upsample_mode must be one of {UPSAMPLE_MODES}, got {self.upsample_mode!r}")
        if isinstance(self.input_crop, int):
            if not 0 <= self.input_crop < min(self.frame_shape) // 2:
                raise ValueError(f"input_crop must be in [0, {min(self.frame_shape) // 2}), got {self.input_crop}")
        elif not all(0 <= c < side // 2 for c, side in zip(self.input_crop, self.frame_shape, strict=True)):
            limits = f"[0, {self.frame_shape[0] // 2}) rows and [0, {self.frame_shape[1] // 2}) cols"
            raise ValueError(f"input_crop (rows, cols) must be in {limits}, got {self.input_crop}")
        if not 0 < self.clamp[0] < self.clamp[1]:
            raise ValueError(f"clamp must be 0 < low < high, got {self.clamp}")

    @property
    def crop_margins(self) -> tuple[int, int]:
        """(rows, cols) removed from each side: input_crop as a pair."""
        c = self.input_crop
        return (c, c) if isinstance(c, int) else c

    @property
    def prediction_window(self) -> Window:
        """The part of the frame the (upsampled) prediction covers: the input crop."""
        rows, cols = self.crop_margins
        return rows, self.frame_shape[0] - rows, cols, self.frame_shape[1] - cols

    @property
    def prediction_size(self) -> tuple[int, int]:
        """(W, H) the disparity is upsampled to: the cropped frame (NYU 608×448, sequence 600×480; ScanNet and
        shards: all of it)."""
        top, bottom, left, right = self.prediction_window
        return right - left, bottom - top

    @property
    def effective_window(self) -> Window:
        """The frame pixels actually scored: eval_window ∩ prediction_window (NYU: 44:464, 40:601)."""
        full = (0, self.frame_shape[0], 0, self.frame_shape[1])
        return _intersect(self.eval_window or full, self.prediction_window)

    def prepare_input(self, rgb: np.ndarray) -> np.ndarray:
        """(*frame_shape, 3) uint8 frame → crop → area resize → (H, W, 3) uint8 at input_size."""
        if rgb.shape != (*self.frame_shape, 3):
            raise ValueError(f"expected a {(*self.frame_shape, 3)} image, got {rgb.shape}")
        top, bottom, left, right = self.prediction_window
        return resize_rgb(np.ascontiguousarray(rgb[top:bottom, left:right]), self.input_size)

    def network_intrinsics(self, frame_K: np.ndarray) -> np.ndarray:
        """3×3 K at input_size from the frame's K: cx − cols, cy − rows, then scaled (`crop_resize_intrinsics`)."""
        rows, cols = self.crop_margins
        cropped = intrinsics_matrix(frame_K[0, 0], frame_K[1, 1], frame_K[0, 2] - cols, frame_K[1, 2] - rows)
        return crop_resize_intrinsics(cropped, crop=0, src_size=self.prediction_size, dst_size=self.input_size)

    def disparity_to_depth(self, disparity: Tensor) -> Tensor:
        """(B, 1, h, w) predicted disparity → upsample_mode to prediction_size → (B, H, W) depth = 1/disp.

        `disparity.disparity_to_depth`: disparity ≤ 0 becomes far but finite depth, which the clamp
        then sets to the far limit.
        """
        return disparity_to_depth(disparity, self.prediction_size, self.upsample_mode)

    def frame_depth(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) depth at prediction_size → frame_shape float32 frame, 0 outside the prediction window."""
        top, bottom, left, right = self.prediction_window
        if depth.shape != (bottom - top, right - left):
            raise ValueError(f"expected a {(bottom - top, right - left)} depth map, got {depth.shape}")
        frame = np.zeros(self.frame_shape, dtype=np.float32)
        frame[top:bottom, left:right] = depth
        return frame

    def valid_mask(self, gt: np.ndarray) -> np.ndarray:
        """frame_shape bool: gt_min < gt (< gt_max) inside the effective window."""
        if gt.shape != self.frame_shape:
            raise ValueError(f"expected a {self.frame_shape} depth map, got {gt.shape}")
        valid = gt > self.gt_min
        if self.gt_max is not None:
            valid &= gt < self.gt_max
        window = np.zeros(self.frame_shape, dtype=bool)
        top, bottom, left, right = self.effective_window
        window[top:bottom, left:right] = True
        return valid & window

    def scale_and_clamp(self, gt: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, float]:
        """Masked gt and pred (metres, same shape) → (pred·s clamped to `clamp`, s); s = 1 without median scaling."""
        scale = median_scale(gt, pred) if self.median_scaling else 1.0
        return np.clip(np.asarray(pred, dtype=np.float64) * scale, *self.clamp), scale

    def score(self, gt: np.ndarray, pred: np.ndarray) -> Score:
        """gt and pred (metres, frame_shape) → `compute_depth_metrics` of the valid pixels, scaled and clamped."""
        mask = self.valid_mask(gt)
        count = int(mask.sum())
        if count == 0:
            return Score(0, None, None)
        gt_valid = gt[mask]
        pred_valid, scale = self.scale_and_clamp(gt_valid, pred[mask])
        return Score(count, scale, compute_depth_metrics(gt_valid, pred_valid))

    def as_dict(self) -> dict[str, Any]:
        """Every choice, JSON-ready, with the derived windows and sizes spelled out."""
        choices = asdict(self)
        rows, cols = self.crop_margins
        width, height = self.prediction_size
        crop = (
            f"crop {self.input_crop} px per side"
            if isinstance(self.input_crop, int)
            else f"crop {rows} px top and bottom, {cols} px left and right ({width}x{height})"
        )
        choices.update(
            {
                "input_resize": f"{crop}, area resize to {self.input_size[0]}x{self.input_size[1]}",
                "prediction_window": list(self.prediction_window),
                "prediction_size": list(self.prediction_size),
                "effective_window": list(self.effective_window),
                "depth_from_disparity": f"disparity {self.upsample_mode}-resized to "
                f"{self.prediction_size[0]}x{self.prediction_size[1]}, depth = 1/disparity",
                "valid": f"{self.gt_min} < gt"
                + (f" < {self.gt_max}" if self.gt_max is not None else "")
                + " inside effective_window",
                "windows": f"(top, bottom, left, right) of the {self.frame_shape[1]}x{self.frame_shape[0]} frame, "
                "0-based, end-exclusive",
            }
        )
        return {k: list(v) if isinstance(v, tuple) else v for k, v in choices.items()}

    def describe(self) -> str:
        """One line of the choices, for printing."""
        d = self.as_dict()
        top, bottom, left, right = self.effective_window
        return (
            f"protocol {self.name}: input {d['input_resize']}; {d['depth_from_disparity']}; "
            f"valid {d['valid']} = rows {top}:{bottom}, cols {left}:{right}; "
            f"median scaling {'on' if self.median_scaling else 'off'}; clamp {d['clamp']} m"
        )


def _in_nyu_range(name: str, input_crop: int | tuple[int, int], eval_window: Window | None, **sizes: Any) -> Protocol:
    """A protocol of NYU's depth range (valid 0.01 < gt < 10 m, the prediction clamped to it), upsampled bilinearly.

    sizes: input_size and frame_shape where they are not the test sets' (`Protocol`).
    """
    return Protocol(
        name=name,
        input_crop=input_crop,
        upsample_mode="bilinear",
        gt_min=NYU_DEPTH_RANGE[0],
        gt_max=NYU_DEPTH_RANGE[1],
        eval_window=eval_window,
        clamp=NYU_DEPTH_RANGE,
        **sizes,
    )


PROTOCOLS: dict[str, Protocol] = {
    "nyu": _in_nyu_range("nyu", CROP, NYU_EVAL_WINDOW),
    "scannet": Protocol(
        name="scannet",
        input_crop=0,
        upsample_mode="nearest",
        gt_min=0.0,
        gt_max=None,
        eval_window=None,
        clamp=SCANNET_CLAMP,
    ),
    "sequence": _in_nyu_range("sequence", SEQUENCE_INPUT_CROP, None),
}


def shards_protocol(size: tuple[int, int] = (TRAIN_WIDTH, TRAIN_HEIGHT)) -> Protocol:
    """Validation on shards with depth whose frames are (W, H) = size: no crop, NYU's depth range and clamp."""
    width, height = size
    return _in_nyu_range(SHARDS_PROTOCOL, 0, None, input_size=(width, height), frame_shape=(height, width))


def get_protocol(name: str) -> Protocol:
    """The test-set protocol called `name` ('nyu' | 'scannet' | 'sequence'); the shards' is `shards_protocol`."""
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


def protocol_for(testset: TestSet) -> Protocol:
    """The protocol a test set was built for (its `protocol` attribute)."""
    return get_protocol(testset.protocol)
