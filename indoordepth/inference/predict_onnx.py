"""The depth of `indoor-predict` from an exported ONNX model (`onnx_format`), through onnxruntime on the CPU.

Imports no torch (nor does anything it imports): numpy, OpenCV, onnxruntime and the torch-free
helpers. The steps are the PyTorch path's (`predict_torch.predict_depth`,
`disparity.network_disparity`) written in numpy, with torch's resampling weights (`resample`):
the 320×256 frame of `predict.prepare_input` in [0, 1]; at a model size other than 320×256 it is
area-resized to it, K scaled along, and the disparity resized back bilinearly; then the disparity
is resized bilinearly to each input's size and depth = 1/disparity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from indoordepth.inference.onnx_format import DISPARITY, EXTRA, IMAGE, K_INV, ModelInfo, OnnxModelError
from indoordepth.inference.predict import prepare_input
from indoordepth.network_size import network_size_problem, size_text
from indoordepth.resample import resize

_WARNINGS_OFF = 3  # onnxruntime's log severity "error": a model that loads prints nothing


@dataclass(frozen=True)
class OnnxDepthModel:
    """An exported depth model, loaded into an onnxruntime CPU session, and what its metadata says."""

    path: Path
    info: ModelInfo
    session: Any  # onnxruntime.InferenceSession

    @classmethod
    def load(cls, path: Path, threads: int | None = None) -> OnnxDepthModel:
        """Load `path` (threads: onnxruntime's intra-op threads, None = its default, one per core).

        OnnxModelError in one line naming the file: onnxruntime not installed, the file unreadable,
        not an ONNX model, or an ONNX model that is not one of ours (no indoordepth metadata).
        """
        path = Path(path)
        try:
            import onnxruntime
        except ImportError:
            raise OnnxModelError(f"{path}: running an ONNX model needs onnxruntime: {EXTRA}") from None
        try:
            data = path.read_bytes()
        except OSError as err:
            raise OnnxModelError(f"{path}: cannot read the ONNX model ({err.strerror or err})") from None
        options = onnxruntime.SessionOptions()
        options.log_severity_level = _WARNINGS_OFF
        if threads is not None:
            options.intra_op_num_threads = threads
        try:
            session = onnxruntime.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        except _load_errors(onnxruntime) as err:
            raise OnnxModelError(f"{path}: not an ONNX model onnxruntime can load ({_first_line(err)})") from None
        return cls(path, ModelInfo.from_metadata(session.get_modelmeta().custom_metadata_map, path), session)

    def check_size(self, width: int, height: int) -> None:
        """OnnxModelError naming the model unless its graph takes W×H images."""
        fixed = self.info.image_size
        if fixed is not None and (width, height) != fixed:
            raise OnnxModelError(
                f"{self.path}: a fixed-size model (exported with --image-size {size_text(fixed)}) "
                f"cannot take {width}x{height} images; export it without --image-size for "
                "dynamic sizes"
            )
        problem = network_size_problem(width, height)
        if problem is not None:
            raise OnnxModelError(f"{self.path}: cannot take images of {problem}")

    def disparity(self, images: np.ndarray, K_inv: np.ndarray) -> np.ndarray:
        """The graph's disparity: images (N, 3, H, W) float32 in [0, 1], K_inv (N, 3, 3) at H×W → (N, 1, H, W)."""
        self.check_size(images.shape[3], images.shape[2])
        feeds = {
            IMAGE: np.ascontiguousarray(images, dtype=np.float32),
            K_INV: np.ascontiguousarray(K_inv, dtype=np.float32),
        }
        return self.session.run([DISPARITY], feeds)[0]


def _load_errors(onnxruntime: Any) -> tuple[type[Exception], ...]:
    """The exceptions onnxruntime raises for a file it cannot load as a model."""
    state = onnxruntime.capi.onnxruntime_pybind11_state
    return state.InvalidProtobuf, state.InvalidGraph, state.InvalidArgument, state.Fail, state.NotImplemented


def _first_line(err: Exception) -> str:
    return (str(err).splitlines() or [type(err).__name__])[0]


def network_disparity(model: OnnxDepthModel, images: np.ndarray, K: np.ndarray) -> np.ndarray:
    """images (N, 3, H, W) float32 in [0, 1], K (N, 3, 3) float32 at H×W → (N, 1, H, W) float32 disparity.

    At the model's `network_size`, as `disparity.network_disparity` does with a .pt model's
    trained size: other images are area-resized to it with K scaled, the disparity resized back.
    """
    height, width = images.shape[-2:]
    size = model.info.network_size
    if size != (width, height):
        scale = np.diag(np.array([size[0] / width, size[1] / height, 1.0], dtype=np.float32))
        disparity = network_disparity(model, resize(images, size, "area"), scale @ K)
        return resize(disparity, (width, height), "bilinear")
    return model.disparity(images, np.linalg.inv(K))


def disparity_to_depth(disparity: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w) disparity → bilinear to size = (W, H) → (H, W) float32 depth = 1/disparity, as
    `disparity.disparity_to_depth` (disparity ≤ 0 becomes the smallest positive float32)."""
    return 1.0 / np.maximum(resize(disparity, size, "bilinear"), np.finfo(np.float32).tiny)


def predict_depth(
    model: OnnxDepthModel, images: Sequence[np.ndarray], K_list: Sequence[np.ndarray], batch_size: int = 8
) -> list[np.ndarray]:
    """Depth of each (H_i, W_i, 3) uint8 RGB image with its 3×3 K at W_i×H_i → (H_i, W_i) float32, in the network's
    scale: `predict_torch.predict_depth` for an ONNX model."""
    if len(images) != len(K_list):
        raise ValueError(f"{len(images)} images but {len(K_list)} intrinsics")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    depths: list[np.ndarray] = []
    for first in range(0, len(images), batch_size):
        chunk = images[first : first + batch_size]
        prepared = [prepare_input(rgb, K) for rgb, K in zip(chunk, K_list[first : first + batch_size], strict=True)]
        batch = np.stack([small for small, _ in prepared]).transpose(0, 3, 1, 2).astype(np.float32) / np.float32(255)
        K_net = np.stack([k for _, k in prepared]).astype(np.float32)
        disparity = network_disparity(model, batch, K_net)
        depths.extend(disparity_to_depth(disparity[b, 0], (rgb.shape[1], rgb.shape[0])) for b, rgb in enumerate(chunk))
    return depths
