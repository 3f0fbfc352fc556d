"""Evaluate a disparity predictor on a test set: batched inference, the protocol (docs/evaluation.md), reports.

`evaluate` runs the predictor over the test set in batches on any device, scores every image
with its protocol (`indoordepth.evaluate.protocols`) and `compute_depth_metrics` (`indoordepth.evaluate.scoring`),
and averages the per-image metrics. With `out_dir` it writes `metrics.json`, `per_image.csv`, optionally
`vis/worst.png` + `vis/best.png` (grids: input | predicted depth | ground truth | AbsRel error) and
`ply/*.ply` (the predicted, median-scaled depth as a coloured point cloud), all at once when the
evaluation completes (`indoordepth.evaluate.outputs`: one evaluation at a time, never two mixed).
Each image is fed its own K where the test set stores one per image (sequence sets). Baselines
(`indoordepth.evaluate.baselines`) are scored in the same pass, on the same images and pixels.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from indoordepth import __version__
from indoordepth.evaluate.metrics import METRIC_NAMES
from indoordepth.evaluate.outputs import FORMAT, EvalOutputs, eval_folder
from indoordepth.evaluate.protocols import Protocol, get_protocol, protocol_for
from indoordepth.evaluate.scoring import EvalError, ImageRow, Predictor, Scorer
from indoordepth.pipeline.testset_reader import TestSet
from indoordepth.provenance import git_commit

# The paper's table columns in its order, then the two it does not report.
TABLE_COLUMNS = (
    ("abs_rel", "AbsRel"),
    ("log10", "Log10"),
    ("rmse", "RMS"),
    ("a1", "d<1.25"),
    ("a2", "d<1.25^2"),
    ("a3", "d<1.25^3"),
    ("sq_rel", "SqRel"),
    ("rmse_log", "RMSlog"),
)
# IndoorDepth's rows of the paper's tables (§IV-C, §IV-D; docs/evaluation.md); ScanNet: trained on NYUv2 only.
# The paper has no row for the sequence protocol.
PAPER_INDOORDEPTH: dict[str, dict[str, float]] = {
    "nyu": {"abs_rel": 0.126, "log10": 0.054, "rmse": 0.494, "a1": 0.845, "a2": 0.965, "a3": 0.991},
    "scannet": {"abs_rel": 0.153, "log10": 0.065, "rmse": 0.373, "a1": 0.786, "a2": 0.950, "a3": 0.988},
}
PLY_FORMATS = ("binary", "ascii")


@dataclass
class EvalResult:
    """Per-image rows, their means over the evaluated images, and where the numbers came from."""

    protocol: dict[str, Any]
    rows: list[ImageRow]
    means: dict[str, float]
    testset: dict[str, Any]
    seconds: float
    meta: dict[str, Any] = field(default_factory=dict)
    baselines: dict[str, dict[str, float]] = field(default_factory=dict)  # name → means over the same images

    @property
    def excluded(self) -> list[str]:
        """Names of the images with no valid ground-truth pixel (not in the means)."""
        return [row.name for row in self.rows if row.metrics is None]

    @property
    def num_evaluated(self) -> int:
        return len(self.rows) - len(self.excluded)

    def format_table(self) -> str:
        """The paper's table row for these results, the baselines' rows, and the paper's IndoorDepth row beneath."""
        name = self.protocol["name"]
        measured = {f"ours ({name}, {self.num_evaluated} img)": self.means}
        measured.update({f"{key.replace('_', ' ')} baseline": means for key, means in self.baselines.items()})
        paper = PAPER_INDOORDEPTH.get(name)
        width = max(*map(len, measured), len("IndoorDepth (paper)"))
        lines = [" " * width + "".join(f"{title:>10}" for _, title in TABLE_COLUMNS)]
        lines += [
            f"{label:<{width}}" + "".join(f"{means[key]:>10.3f}" for key, _ in TABLE_COLUMNS)
            for label, means in measured.items()
        ]
        if paper is not None:
            lines.append(
                f"{'IndoorDepth (paper)':<{width}}"
                + "".join(f"{paper[key]:>10.3f}" if key in paper else f"{'-':>10}" for key, _ in TABLE_COLUMNS)
            )
        if self.excluded:
            lines.append(
                f"{len(self.excluded)} image(s) without valid ground truth excluded: "
                f"{', '.join(self.excluded[:10])}{' …' if len(self.excluded) > 10 else ''}"
            )
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """The content of metrics.json; each baseline's means under its name (`constant`, `layout_prior`)."""
        return {
            "format": FORMAT,
            "means": self.means,
            "protocol": self.protocol,
            "testset": self.testset,
            "counts": {"images": len(self.rows), "evaluated": self.num_evaluated, "excluded": len(self.excluded)},
            "excluded": self.excluded,
            "paper_indoordepth": PAPER_INDOORDEPTH.get(self.protocol["name"]),
            "seconds": self.seconds,
            "package_version": __version__,
            "git_commit": git_commit(),
            "run": self.meta,
            **self.baselines,
        }


def _resolve_protocol(protocol: Protocol | str | None, testset: TestSet) -> Protocol:
    if protocol is None:
        return protocol_for(testset)
    return get_protocol(protocol) if isinstance(protocol, str) else protocol


def _checked_arguments(
    batch_size: int, save_vis: int, save_ply: int, ply_format: str, out_dir: Path | None, device: str | torch.device
) -> tuple[Path | None, torch.device]:
    """ValueError or EvalError for arguments `evaluate` cannot run with; the output folder and the device."""
    if batch_size < 1 or save_vis < 0 or save_ply < 0:
        raise ValueError(
            f"batch_size must be >= 1 and save_vis, save_ply >= 0, got {batch_size}, {save_vis}, {save_ply}"
        )
    if ply_format not in PLY_FORMATS:
        raise ValueError(f"ply_format must be one of {PLY_FORMATS}, got {ply_format!r}")
    if (save_vis or save_ply) and out_dir is None:
        raise ValueError("save_vis and save_ply need out_dir")
    device = torch.device(device)
    out_dir = Path(out_dir) if out_dir is not None else None
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise EvalError(f"{out_dir}: the output folder (--out) is a file")
    return out_dir, device


def _announce(proto: Protocol, testset: TestSet) -> None:
    """Print the protocol line, and a note when it is not the test set's own."""
    print(proto.describe())
    if proto.name != testset.protocol:
        print(f"note: protocol {proto.name!r} overrides the test set's {testset.protocol!r}")


def _means(metrics: list[dict[str, float]]) -> dict[str, float]:
    """Each metric's mean over the scored images."""
    return {k: float(np.mean([m[k] for m in metrics])) for k in METRIC_NAMES}


def _protocol_record(proto: Protocol, testset: TestSet, batch_size: int, device: torch.device) -> dict[str, Any]:
    """metrics.json's "protocol": the protocol's choices, the intrinsics fed and how the batches ran."""
    choices = proto.as_dict()
    choices["network_K"] = proto.network_intrinsics(testset.intrinsics).tolist()
    choices["frame_K"] = testset.intrinsics.tolist()
    if testset.image_K is not None:
        choices["per_image_K"] = True  # each image fed its own; frame_K and network_K are the first's
    choices["batch_size"] = batch_size
    choices["device"] = str(device)
    return choices


def _testset_record(testset: TestSet, testset_path: Path, manifest: dict[str, Any] | None) -> dict[str, Any]:
    """metrics.json's "testset": its path, protocol, size and checksum (None without a manifest)."""
    if manifest is None:
        print(f"note: {testset_path} has no manifest; metrics.json records no test-set checksum")
    return {
        "path": str(Path(testset_path).resolve()),
        "protocol": testset.protocol,
        "num_images": len(testset),
        "sha256": manifest["sha256"] if manifest else None,
    }


def evaluate(
    predict_disparity: Predictor,
    testset_path: Path,
    protocol: Protocol | str | None = None,
    batch_size: int = 16,
    device: str | torch.device = "cpu",
    out_dir: Path | None = None,
    save_vis: int = 0,
    save_ply: int = 0,
    progress: bool = True,
    ply_format: str = "binary",
    meta: Mapping[str, Any] | None = None,
    replace: bool = False,
    baselines: Mapping[str, Predictor] | None = None,
) -> EvalResult:
    """Score `predict_disparity` on a test set built by `indoor-prep build-testset`.

    predict_disparity(images, K): images (B, 3, 256, 320) float32 in [0, 1] on `device`, K
    (B, 3, 3) float32 at 320×256 → (B, 1, 256, 320) disparity (depth = 1/disparity, any scale);
    called under `torch.inference_mode()`; K is each image's own where the test set has per-image
    K. protocol: None = the test set's, or 'nyu' | 'scannet' | 'sequence' | a Protocol. save_vis =
    N: the N worst and N best images by AbsRel in vis/{worst,best}.png; save_ply = N: point clouds
    of the first N evaluated images in ply/ (ply_format 'binary' | 'ascii'). meta: free-form run
    information (e.g. the checkpoint) stored in metrics.json.
    replace: replace the results of another evaluation in out_dir (`outputs.eval_folder`).
    baselines: name → predictor (`baselines.constant_disparity`, …), scored on the same images with the
    same protocol; their means are `result.baselines[name]`, stored in metrics.json under the name.
    The protocol line is printed; the table is `result.format_table()`.
    """
    start = time.perf_counter()
    out_dir, device = _checked_arguments(batch_size, save_vis, save_ply, ply_format, out_dir, device)
    with TestSet(testset_path) as testset:
        manifest = testset.verify()  # the bytes scored are the ones its manifest (and metrics.json) name
        proto = _resolve_protocol(protocol, testset)
        identity = {
            "checkpoint": (meta or {}).get("checkpoint"),
            "testset": str(Path(testset_path).resolve()),
            "protocol": proto.name,
        }
        with eval_folder(out_dir, identity, replace) if out_dir is not None else nullcontext() as folder:
            _announce(proto, testset)
            outputs = EvalOutputs(folder, testset, proto, save_vis, save_ply, binary=ply_format == "binary")
            scorer = Scorer(predict_disparity, baselines or {}, testset, testset_path, proto, device)
            scores = scorer.score(batch_size, progress, outputs.add)
            scored = [row.metrics for row in scores.rows if row.metrics is not None]
            if not scored:
                raise EvalError(f"{testset_path}: no image has a valid ground-truth pixel under protocol {proto.name}")
            result = EvalResult(
                protocol=_protocol_record(proto, testset, batch_size, device),
                rows=scores.rows,
                means=_means(scored),
                testset=_testset_record(testset, testset_path, manifest),  # prints a note without a manifest
                seconds=time.perf_counter() - start,
                meta=dict(meta or {}),
                baselines={key: _means(metrics) for key, metrics in scores.baselines.items()},
            )
            if folder is not None:
                outputs.write(scores.rows, result.as_dict())
    return result
