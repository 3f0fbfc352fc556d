"""The ONNX depth model that `indoor-train export RUN OUT.onnx` writes and `indoor-predict` reads.

Shared by the exporter (onnx_export.py) and the runtime (predict_onnx.py); imports neither
torch nor onnx.

Graph, opset `OPSET`:

    inputs   image      (N, 3, H, W) float32 RGB in [0, 1]
             K_inv      (N, 3, 3) float32: the inverse intrinsics at H×W; the graph computes the rays K⁻¹p
                        that the plane-coefficient head needs from it
    outputs  depth      (N, 1, H, W) float32 = 1/(disparity + 1e-7), in the network's scale
             disparity  (N, 1, H, W) float32 ≥ 0 (what predict resamples, as the PyTorch path does)

N is dynamic. H and W are dynamic (any multiple of 32, at least 64) unless the export fixed them
(`--image-size`). The rays are an input rather than constants of the graph because the depth
depends on the intrinsics: predict passes each input's (the NYU camera scaled to it, or
`--intrinsics`), which a graph with the trained intrinsics inside could not take, and a graph of
dynamic size has no one size to compute them at.

Metadata (ONNX metadata_props; every value a string, JSON where marked), `ModelInfo`:

    format, format_version  "indoordepth-depth-onnx", "1": what marks a file as one of ours
    opset                   the ONNX opset of the graph
    image_size              "dynamic", or "WxH" for a fixed-size graph
    config                  JSON: the run's resolved config (trained size: data.image_width, data.image_height)
    source_sha256           sha256 of the checkpoint or .pt export it was exported from
    source_format           that file's format (a training checkpoint or an export)
    step                    JSON: its training step (null for an import of the authors' weights)
    dataset_sha256          JSON: the training shards' dataset_sha256 list
    source                  JSON: an authors' import's folder and file sha256s (null otherwise)
    package_version, git_commit, exporter: the code and the torch exporter that wrote it
    content_sha256          sha256 of the file's bytes but its metadata (`content_sha256`): the graph and its
                            weights, which predict checks (a file without it, from before it existed, loads with
                            a note)

The file holds its weights itself: a tensor stored as external data (another file, which onnxruntime would
look up beside the model or in the current folder) is refused (`external_data_problem`); the exporter never
writes any. The sizes the metadata names are bounded (`model_size.size_bound_problem`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError
from indoordepth.inference.model_size import size_bound_problem
from indoordepth.network_size import parse_size, size_text

FORMAT = "indoordepth-depth-onnx"
FORMAT_VERSION = 1
# Opset 17: every op of the graph (reflection Pad, Resize nearest, …) and onnxruntime ≥ 1.11 have it.
OPSET = 17
SUFFIX = ".onnx"
IMAGE, K_INV = "image", "K_inv"
DEPTH, DISPARITY = "depth", "disparity"
DYNAMIC = "dynamic"
EXTRA = "pip install 'indoordepth[onnx]' (in a clone: pip install -c constraints.txt -e '.[onnx]')"
_JSON_KEYS = ("config", "step", "dataset_sha256", "source")
_TEXT_KEYS = ("source_sha256", "source_format", "package_version", "git_commit", "exporter")
CHECKSUM = "content_sha256"

# The protobuf fields (onnx.proto) that hold messages which may hold tensors, per message, for
# `external_data_problem`: a tensor's external_data (13) or data_location EXTERNAL (14 = 1).
_MODEL, _GRAPH, _NODE, _ATTRIBUTE, _TENSOR, _SPARSE, _FUNCTION, _TRAINING = range(8)
_CHILDREN = {
    _MODEL: {7: _GRAPH, 20: _TRAINING, 25: _FUNCTION},
    _GRAPH: {1: _NODE, 5: _TENSOR, 15: _SPARSE},
    _NODE: {5: _ATTRIBUTE},
    _ATTRIBUTE: {5: _TENSOR, 6: _GRAPH, 10: _TENSOR, 11: _GRAPH, 22: _SPARSE, 23: _SPARSE},
    _SPARSE: {1: _TENSOR, 2: _TENSOR},
    _FUNCTION: {7: _NODE, 11: _ATTRIBUTE},
    _TRAINING: {1: _GRAPH, 2: _GRAPH},
    _TENSOR: {},
}
_METADATA_FIELD = 14  # ModelProto.metadata_props
_EXTERNAL_DATA, _DATA_LOCATION, _EXTERNAL = 13, 14, 1
_MAX_DEPTH = 64  # nesting of graphs in attributes (If, Loop) beyond which a file is taken as crafted


class OnnxModelError(IndoorDepthError):
    """An ONNX file that is not an indoordepth depth model, cannot be read, or cannot take the images given."""


class _Damaged(OnnxModelError):
    """Bytes that are not a well-formed protobuf message."""


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if pos >= len(data) or shift > 63:
            raise _Damaged("a varint runs past the end")
        byte = data[pos]
        value |= (byte & 0x7F) << shift
        pos, shift = pos + 1, shift + 7
        if byte < 0x80:
            return value, pos


def _fields(data: bytes, start: int = 0, end: int | None = None) -> Iterator[tuple[int, int, int, int, int]]:
    """The fields of the protobuf message data[start:end]: (number, wire type, value, first byte, end byte);
    value is the varint's value, or the payload's first byte for a length-delimited field."""
    pos, end = start, len(data) if end is None else end
    while pos < end:
        first = pos
        tag, pos = _varint(data, pos)
        number, wire = tag >> 3, tag & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 2:
            length, value = _varint(data, pos)
            pos = value + length
        elif wire in (1, 5):
            value, pos = pos, pos + (8 if wire == 1 else 4)
        else:
            raise _Damaged(f"field {number} has wire type {wire}")
        if pos > end or number == 0:
            raise _Damaged(f"field {number} runs past its message")
        yield number, wire, value, first, pos


def _has_external_data(data: bytes, kind: int, start: int, end: int, depth: int) -> bool:
    if depth > _MAX_DEPTH:
        raise _Damaged(f"graphs nested more than {_MAX_DEPTH} deep")
    for number, wire, value, _, stop in _fields(data, start, end):
        if kind == _TENSOR and (number == _EXTERNAL_DATA or (number == _DATA_LOCATION and value == _EXTERNAL)):
            return True
        child = _CHILDREN[kind].get(number)
        if child is not None and wire == 2 and _has_external_data(data, child, value, stop, depth + 1):
            return True
    return False


def external_data_problem(data: bytes) -> str | None:
    """Why the ONNX model `data` cannot be loaded as a self-contained file, or None: a tensor kept in an
    external file (onnxruntime would read a file beside the model or in the current folder into the weights),
    or bytes that are not a protobuf message."""
    try:
        external = _has_external_data(data, _MODEL, 0, len(data), 0)
    except _Damaged as err:
        return f"not an ONNX model onnxruntime can load (damaged: {err})"
    if external:
        return (
            "its weights refer to external data (tensors kept in other files); indoordepth models hold their "
            "weights in the .onnx itself: export it again with indoor-train export RUN OUT.onnx"
        )
    return None


def content_sha256(data: bytes) -> str:
    """sha256 of a serialized ONNX model's fields but its metadata_props (the graph, its weights, the opsets):
    what the CHECKSUM entry records. The bytes of those fields do not change when metadata is added."""
    sha = hashlib.sha256()
    for number, _, _, first, stop in _fields(data):
        if number != _METADATA_FIELD:
            sha.update(data[first:stop])
    return sha.hexdigest()


def is_onnx_path(path: Path) -> bool:
    """Whether `path` names an ONNX model (by its suffix, as the export chooses its format)."""
    return Path(path).suffix.lower() == SUFFIX


def trained_size(config: dict[str, Any]) -> tuple[int, int]:
    """(W, H) a run's config (as a dict) trained its networks at."""
    return int(config["data"]["image_width"]), int(config["data"]["image_height"])


@dataclass(frozen=True)
class ModelInfo:
    """What the metadata of an exported ONNX model says: its graph's image size and its provenance."""

    image_size: tuple[int, int] | None  # (W, H) of a fixed-size graph; None: dynamic
    config: dict[str, Any]
    source_sha256: str
    source_format: str
    step: int | None
    dataset_sha256: list[str]
    source: dict[str, Any] | None
    package_version: str
    git_commit: str
    exporter: str
    opset: int = OPSET

    @property
    def trained_size(self) -> tuple[int, int]:
        """(W, H) the network was trained at."""
        return trained_size(self.config)

    @property
    def network_size(self) -> tuple[int, int]:
        """(W, H) predict feeds the graph: its fixed size, or for a dynamic graph the trained size (as with a .pt)."""
        return self.image_size or self.trained_size

    def to_metadata(self) -> dict[str, str]:
        """The metadata_props entries, in a fixed order."""
        return {
            "format": FORMAT,
            "format_version": str(FORMAT_VERSION),
            "opset": str(self.opset),
            "image_size": DYNAMIC if self.image_size is None else size_text(self.image_size),
            **{key: json.dumps(getattr(self, key), sort_keys=True) for key in _JSON_KEYS},
            **{key: getattr(self, key) for key in _TEXT_KEYS},
        }

    @classmethod
    def from_metadata(cls, metadata: dict[str, str], path: Path) -> ModelInfo:
        """The ModelInfo of a model's metadata; OnnxModelError naming `path` unless it is one of ours."""
        if metadata.get("format") != FORMAT:
            raise OnnxModelError(
                f"{path}: not an indoordepth ONNX model (no {FORMAT!r} metadata); write one with "
                "indoor-train export RUN OUT.onnx"
            )
        if metadata.get("format_version") != str(FORMAT_VERSION):
            raise OnnxModelError(
                f"{path}: ONNX model format version {metadata.get('format_version')}, this code reads "
                f"{FORMAT_VERSION}; export it again with this version"
            )
        try:
            image_size = None if metadata["image_size"] == DYNAMIC else parse_size(metadata["image_size"])
            values: dict[str, Any] = {key: json.loads(metadata[key]) for key in _JSON_KEYS}
            values |= {key: metadata[key] for key in _TEXT_KEYS}
            opset = int(metadata["opset"])
            sizes = {"trained size (config data.image_width, image_height)": trained_size(values["config"])}
            if not isinstance(values["config"]["model"]["num_layers"], int):
                raise TypeError("config model.num_layers is not a number")
        except (KeyError, ValueError, TypeError, OverflowError) as err:
            raise OnnxModelError(f"{path}: its indoordepth metadata is damaged ({type(err).__name__}: {err})") from None
        if image_size is not None:
            sizes["image_size"] = image_size
        for name, size in sizes.items():
            problem = size_bound_problem(*size)
            if problem is not None:
                raise OnnxModelError(f"{path}: its metadata's {name} {problem}")
        return cls(image_size=image_size, opset=opset, **values)
