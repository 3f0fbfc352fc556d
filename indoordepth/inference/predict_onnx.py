"""The depth of `indoor-predict` from an exported ONNX model (`onnx_format`), through onnxruntime on the CPU.

Imports no torch (nor does anything it imports): numpy, OpenCV, onnxruntime and the torch-free
helpers. The steps are the PyTorch path's (`predict_torch.predict_depth`,
`disparity.network_disparity`) written in numpy, with torch's resampling weights (`resample`):
the 320×256 frame of `predict.prepare_input` in [0, 1]; at a model size other than 320×256 it is
area-resized to it, K scaled along, and the disparity resized back bilinearly; then the disparity
is resized bilinearly to each input's size and depth = 1/disparity.
"""

from __future__ import annotations

import os
import stat
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from indoordepth.inference.onnx_format import (
    CHECKSUM,
    DISPARITY,
    DYNAMIC,
    EXTRA,
    IMAGE,
    K_INV,
    ModelInfo,
    OnnxModelError,
    content_sha256,
    external_data_problem,
)
from indoordepth.inference.predict import prepare_input
from indoordepth.inference.resample import resize
from indoordepth.network_size import network_size_problem, size_text

MAX_MODEL_BYTES = 2**31  # protobuf's limit on one message: a larger .onnx would keep its weights outside
# onnxruntime's log severity "fatal": a model that loads prints nothing, and an error while it runs is the
# exception reported in one line, not also a log line of its own
_WARNINGS_OFF = 4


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
        not an ONNX model, an ONNX model that is not one of ours (no indoordepth metadata), one whose
        weights are external data, one whose content does not match its checksum (damaged), or one whose
        graph does not take and give what its metadata and predict need (`check_graph`). A model without
        a checksum (exported before it existed) loads with a note on stderr.
        """
        path = Path(path)
        try:
            import onnxruntime
        except ImportError:
            raise OnnxModelError(f"{path}: running an ONNX model needs onnxruntime: {EXTRA}") from None
        data = _read_model(path)
        problem = external_data_problem(data)
        if problem is not None:
            raise OnnxModelError(f"{path}: {problem}")
        options = onnxruntime.SessionOptions()
        options.log_severity_level = _WARNINGS_OFF
        if threads is not None:
            options.intra_op_num_threads = threads
        try:
            session = onnxruntime.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        except _load_errors(onnxruntime) as err:
            raise OnnxModelError(f"{path}: not an ONNX model onnxruntime can load ({_first_line(err)})") from None
        metadata = session.get_modelmeta().custom_metadata_map
        model = cls(path, ModelInfo.from_metadata(metadata, path), session)
        if CHECKSUM not in metadata:
            print(
                f"note: {path}: exported before ONNX models carried a checksum ({CHECKSUM}), so damage to it "
                "cannot be detected; export it again (indoor-train export) to add one",
                file=sys.stderr,
            )
        elif metadata[CHECKSUM] != content_sha256(data):
            raise OnnxModelError(
                f"{path}: damaged: its graph and weights do not match the checksum they were exported with "
                f"({CHECKSUM}); copy it again, or export it again from its run"
            )
        model.check_graph()
        return model

    def check_graph(self) -> None:
        """OnnxModelError in one line unless the graph takes `image` (N, 3, H, W) and `K_inv` (N, 3, 3), float32,
        nothing else, and gives `disparity` (N, 1, H, W) float32, H and W as its metadata's image_size says."""
        inputs = {arg.name: arg for arg in self.session.get_inputs()}
        outputs = {arg.name: arg for arg in self.session.get_outputs()}
        fixed = self.info.image_size
        expected = DYNAMIC if fixed is None else size_text(fixed)
        if set(inputs) != {IMAGE, K_INV}:
            self._refuse(f"its graph's inputs are {sorted(inputs)}, predict feeds {[IMAGE, K_INV]}")
        if DISPARITY not in outputs:
            self._refuse(f"its graph's outputs are {sorted(outputs)}, predict reads {DISPARITY!r}")
        for name, arg, rank in (
            (IMAGE, inputs[IMAGE], 4),
            (K_INV, inputs[K_INV], 3),
            (DISPARITY, outputs[DISPARITY], 4),
        ):
            if arg.type != "tensor(float)":
                self._refuse(f"its graph's {name!r} is {arg.type}, not tensor(float) (float32)")
            if len(arg.shape) != rank:
                self._refuse(f"its graph's {name!r} has shape {_shape(arg.shape)}, not of rank {rank}")
            if isinstance(arg.shape[0], int):
                self._refuse(f"its graph's {name!r} has a fixed batch of {arg.shape[0]}; the batch must be dynamic")
        for name, arg, fixed_dims in ((IMAGE, inputs[IMAGE], {1: 3}), (K_INV, inputs[K_INV], {1: 3, 2: 3})):
            if any(isinstance(arg.shape[axis], int) and arg.shape[axis] != size for axis, size in fixed_dims.items()):
                self._refuse(f"its graph's {name!r} has shape {_shape(arg.shape)}, predict feeds {_FEEDS[name]}")
        image, disparity = inputs[IMAGE].shape, outputs[DISPARITY].shape
        if isinstance(disparity[1], int) and disparity[1] != 1:
            self._refuse(f"its graph's {DISPARITY!r} has shape {_shape(disparity)}, predict reads (N, 1, H, W)")
        graph_size = (image[3], image[2]) if all(isinstance(side, int) for side in image[2:]) else None
        if any(isinstance(side, int) for side in image[2:]) and graph_size is None:
            self._refuse(f"its graph's {IMAGE!r} has shape {_shape(image)}: one side fixed, the other not")
        if graph_size is not None and graph_size != fixed:
            self._refuse(
                f"its graph takes {size_text(graph_size)} images only, its metadata's image_size is {expected}"
            )
        for axis in (2, 3):
            if isinstance(disparity[axis], int) and disparity[axis] != image[axis]:
                self._refuse(
                    f"its graph's {DISPARITY!r} has shape {_shape(disparity)}, its {IMAGE!r} {_shape(image)}: "
                    "the disparity must be the image's size"
                )

    def _refuse(self, problem: str) -> NoReturn:
        raise OnnxModelError(f"{self.path}: not a depth model predict can run: {problem}")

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
        try:
            disparity = self.session.run([DISPARITY], feeds)[0]
        except self._run_errors as err:
            raise OnnxModelError(
                f"{self.path}: onnxruntime failed on {images.shape[3]}x{images.shape[2]} images ({_first_line(err)})"
            ) from None
        if disparity.shape != (images.shape[0], 1, *images.shape[2:]):
            raise OnnxModelError(
                f"{self.path}: its graph gave a disparity of shape {disparity.shape} for images of shape "
                f"{images.shape}, not (N, 1, H, W)"
            )
        return disparity

    @property
    def _run_errors(self) -> tuple[type[Exception], ...]:
        import onnxruntime

        state = onnxruntime.capi.onnxruntime_pybind11_state
        return *_load_errors(onnxruntime), state.RuntimeException


def _read_model(path: Path) -> bytes:
    """The bytes of the model file `path`: a regular file of at most MAX_MODEL_BYTES (OnnxModelError otherwise:
    a device such as /dev/zero, or a FIFO, would never end)."""
    try:
        # O_NONBLOCK: opening a FIFO returns at once (its mode is refused below) instead of waiting for a writer
        with os.fdopen(os.open(path, os.O_RDONLY | os.O_NONBLOCK), "rb") as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise OnnxModelError(f"{path}: not a regular file (a device, a pipe or a socket); give the .onnx file")
            data = f.read(MAX_MODEL_BYTES + 1) if info.st_size <= MAX_MODEL_BYTES else b""
    except OSError as err:
        raise OnnxModelError(f"{path}: cannot read the ONNX model ({err.strerror or err})") from None
    if info.st_size > MAX_MODEL_BYTES or len(data) > MAX_MODEL_BYTES:
        raise OnnxModelError(
            f"{path}: larger than {MAX_MODEL_BYTES // 2**30} GiB, the most an ONNX file can hold; not an "
            "indoordepth model"
        )
    return data


def _load_errors(onnxruntime: Any) -> tuple[type[Exception], ...]:
    """The exceptions onnxruntime raises for a file it cannot load as a model."""
    state = onnxruntime.capi.onnxruntime_pybind11_state
    return state.InvalidProtobuf, state.InvalidGraph, state.InvalidArgument, state.Fail, state.NotImplemented


_FEEDS = {IMAGE: "(N, 3, H, W)", K_INV: "(N, 3, 3)"}


def _shape(shape: Sequence[int | str | None]) -> str:
    """A graph's shape as text: symbolic dimensions by name (None: '?')."""
    return "(" + ", ".join("?" if side is None else str(side) for side in shape) + ")"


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
