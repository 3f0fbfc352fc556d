"""The ONNX depth model that `indoor-train export RUN OUT.onnx` writes and `indoor-predict` reads.

Shared by the exporter (training/onnx_export.py) and the runtime (predict_onnx.py); imports neither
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
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError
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


class OnnxModelError(IndoorDepthError):
    """An ONNX file that is not an indoordepth depth model, cannot be read, or cannot take the images given."""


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
            trained_size(values["config"])
        except (KeyError, ValueError, TypeError) as err:
            raise OnnxModelError(f"{path}: its indoordepth metadata is damaged ({type(err).__name__}: {err})") from None
        return cls(image_size=image_size, opset=opset, **values)
