"""`indoor-train export RUN OUT.onnx`: a depth net as an ONNX graph (`onnx_format`) with its provenance.

The exporter is torch's TorchScript-based one (`torch.onnx.export(dynamo=False)`): it traces the
DepthNet, needs nothing beyond the `onnx` package, and its graph matches PyTorch within 1.2e-5
(relative; docs/performance.md). The dynamo exporter would add onnxscript and, for dynamic H and W, shape
constraints on every size check of the forward pass. While it traces, `torch.jit.is_tracing()`
and `torch.onnx.is_in_onnx_export()` are true, so layers with a CPU fast path export their plain
operators.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import torch
from torch import Tensor, nn

from indoordepth.config import check_image_size
from indoordepth.files import atomic_write_bytes, check_replace
from indoordepth.inference.model_file import load_depth_net
from indoordepth.inference.model_size import memory_problem, size_bound_problem
from indoordepth.inference.onnx_format import (
    CHECKSUM,
    DEPTH,
    DISPARITY,
    EXTRA,
    IMAGE,
    K_INV,
    OPSET,
    ModelInfo,
    OnnxModelError,
    content_sha256,
)
from indoordepth.network_size import size_text
from indoordepth.provenance import sha256_file
from indoordepth.run.checkpoint import CheckpointError, provenance


class DepthGraph(nn.Module):
    """The exported function: (image (N, 3, H, W) in [0, 1], K_inv (N, 3, 3)) → (depth, disparity), each
    (N, 1, H, W)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: Tensor, K_inv: Tensor) -> tuple[Tensor, Tensor]:
        output = self.net(image, K_inv)
        return output.depth, output.disparity


def _require_onnx(out: Path) -> ModuleType:
    try:
        import onnx
    except ImportError:
        raise OnnxModelError(f"{out}: writing an ONNX model needs the onnx package: {EXTRA}") from None
    return onnx


def trace(net: nn.Module, size: tuple[int, int], dynamic: bool) -> bytes:
    """The ONNX bytes of `DepthGraph(net)`, traced at size = (W, H); the batch is dynamic, H and W if `dynamic`."""
    width, height = size
    image, K_inv = torch.zeros(1, 3, height, width), torch.eye(3).unsqueeze(0)
    axes = {0: "N", 2: "H", 3: "W"} if dynamic else {0: "N"}
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # DepthNet's shape checks become constants of the trace (the runtime checks sizes itself,
        # predict_onnx.OnnxDepthModel.check_size); the TorchScript exporter and its parts are deprecated
        # upstream (torch >= 2.9 says so on every export); one Slice does not fold, which changes nothing.
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message="Constant folding - Only steps=1", category=UserWarning)
        torch.onnx.export(
            DepthGraph(net).eval(),
            (image, K_inv),
            buffer,  # type: ignore[arg-type]  # the TorchScript exporter (dynamo=False) writes to a file object too
            dynamo=False,
            opset_version=OPSET,
            input_names=[IMAGE, K_INV],
            output_names=[DEPTH, DISPARITY],
            dynamic_axes={IMAGE: axes, K_INV: {0: "N"}, DEPTH: axes, DISPARITY: axes},
        )
    return buffer.getvalue()


def with_metadata(onnx: ModuleType, graph: bytes, info: ModelInfo) -> bytes:
    """The model `graph` with `info` as its metadata_props and the CHECKSUM of the rest, checked by onnx.checker."""
    model = onnx.load_from_string(graph)
    del model.metadata_props[:]
    for key, value in info.to_metadata().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    entry = model.metadata_props.add()
    entry.key, entry.value = CHECKSUM, content_sha256(model.SerializeToString())
    onnx.checker.check_model(model)
    data: bytes = model.SerializeToString()
    if content_sha256(data) != entry.value:
        raise AssertionError("adding the checksum changed the graph's bytes")
    return data


def model_info(
    checkpoint: Path, state: dict[str, Any], config: dict[str, Any], image_size: tuple[int, int] | None
) -> ModelInfo:
    """The metadata of an export of `checkpoint` (loaded: `state`) with its resolved `config`."""
    origin = provenance()
    return ModelInfo(
        image_size=image_size,
        config=config,
        source_sha256=sha256_file(checkpoint),
        source_format=state["format"],
        step=state.get("step"),
        dataset_sha256=list(state.get("dataset_sha256", [])),
        source=state.get("source"),
        package_version=origin["package_version"],
        git_commit=origin["git_commit"],
        exporter=f"torch {torch.__version__} torch.onnx.export(dynamo=False)",
    )


def export_onnx(
    checkpoint: Path,
    out: Path,
    image_size: tuple[int, int] | None = None,
    force: bool = False,
    log: Callable[[str], None] = print,
) -> ModelInfo:
    """Write the depth net of a training checkpoint or a .pt export (e.g. an authors' import) as ONNX to `out`.

    image_size (W, H): fix the graph's H and W (checked as --image-size: multiples of 32, at least
    64); None: dynamic. A fixed size other than the one the run was trained at is written, with a
    warning through `log`: predict feeds such a graph its own size, and the depth differs from the .pt's,
    which runs the network at the trained size. An `out` of other content is refused
    unless force (`files.check_replace`). Without the onnx package: OnnxModelError saying what to install.
    """
    if Path(out).is_dir():
        raise CheckpointError(f"{out}: is a folder; give the file to write, e.g. {Path(out) / 'model.onnx'}")
    onnx = _require_onnx(out)
    if image_size is not None:
        check_image_size(*image_size)
        problem = size_bound_problem(*image_size)
        if problem is not None:
            raise OnnxModelError(f"--image-size {problem}")
    net, config, state = load_depth_net(checkpoint)
    info = model_info(checkpoint, state, config.to_dict(), image_size)
    problem = memory_problem(info.network_size, 1)
    if problem is not None:
        raise OnnxModelError(f"{out}: tracing the graph: {problem}")
    if image_size is not None and image_size != info.trained_size:
        log(
            f"warning: {checkpoint} was trained at {size_text(info.trained_size)}; a graph fixed at "
            f"{size_text(image_size)} runs the network at that size, so its depth differs from the .pt model's "
            f"(which resizes to {size_text(info.trained_size)}); export with --image-size "
            f"{size_text(info.trained_size)}, or without it (dynamic), for the same depth"
        )
    data = with_metadata(onnx, trace(net, info.network_size, dynamic=image_size is None), info)
    if check_replace(out, hashlib.sha256(data).hexdigest(), force):
        log(f"replacing {out}, which held other content (--force)")
    atomic_write_bytes(Path(out), data)
    return info
