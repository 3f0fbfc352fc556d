"""Evaluate a disparity predictor on a test set: batched inference, the protocol (docs/evaluation.md), reports.

`evaluate` runs the predictor over the test set in batches on any device, scores every image
with its protocol (`indoordepth.evaluate.protocols`) and `compute_depth_metrics`, and averages the
per-image metrics. With `out_dir` it writes `metrics.json`, `per_image.csv`, optionally
`vis/worst.png` + `vis/best.png` (grids: input | predicted depth | ground truth | AbsRel error) and
`ply/*.ply` (the predicted, median-scaled depth as a coloured point cloud), all at once when the
evaluation completes (`indoordepth.evaluate.outputs`: one evaluation at a time, never two mixed).
Each image is fed its own K where the test set stores one per image (sequence sets). Baselines
(`indoordepth.evaluate.baselines`) are scored in the same pass, on the same images and pixels.
"""

from __future__ import annotations

import csv
import heapq
import io
import re
import time
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from indoordepth import __version__
from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.metrics import METRIC_NAMES
from indoordepth.evaluate.outputs import FORMAT, EvalFolder, eval_folder
from indoordepth.evaluate.protocols import Protocol, get_protocol, protocol_for
from indoordepth.files import atomic_write_bytes, atomic_write_json
from indoordepth.inference.network_input import to_unit_float
from indoordepth.inference.point_cloud import depth_to_points, write_ply
from indoordepth.pictures import colourise, draw_caption, write_png
from indoordepth.pipeline.testset_reader import TestSet
from indoordepth.provenance import git_commit


class EvalError(IndoorDepthError):
    """An evaluation that cannot run as asked: an output folder that is a file, no image the protocol can score."""


# predict_disparity(images (B, 3, H, W) float in [0, 1], K (B, 3, 3) at H×W) → (B, 1, H, W) disparity.
Predictor = Callable[[Tensor, Tensor], Tensor]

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
# AbsRel error maps share one fixed colour range so that rows and runs compare; ≥ 0.5 saturates.
ERROR_VMAX = 0.5
VIS_PANEL_SIZE = (320, 240)  # (W, H) of each grid panel: the 640×480 frame at half size
PLY_FORMATS = ("binary", "ascii")


@dataclass
class ImageRow:
    """The score of one test image; metrics and scale are None when it has no valid GT pixel."""

    name: str
    index: int
    valid_pixels: int
    scale: float | None
    metrics: dict[str, float] | None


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


# ------------------------------------------------------------------------------------ vis grids


def _panel(rgb: np.ndarray, caption: str) -> np.ndarray:
    small = cv2.resize(rgb, VIS_PANEL_SIZE, interpolation=cv2.INTER_AREA)
    draw_caption(small, caption)
    return small


def render_row(
    rgb: np.ndarray, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, name: str, abs_rel: float
) -> np.ndarray:
    """One grid row, (240, 1280, 3) uint8: input | predicted depth | GT | AbsRel error.

    rgb (480, 640, 3) uint8; pred, gt (480, 640) metres (0 = none); mask: the scored pixels.
    Prediction and GT share one colour range, [min, max] of both over the scored pixels.
    """
    vmin = float(min(gt[mask].min(), pred[mask].min()))
    vmax = float(max(gt[mask].max(), pred[mask].max()))
    error = np.zeros_like(gt)
    error[mask] = np.abs(pred[mask] - gt[mask]) / gt[mask]
    ascii_name = name.encode("ascii", "replace").decode()
    return np.concatenate(
        [
            _panel(rgb, ascii_name),
            _panel(colourise(pred, pred > 0, vmin, vmax), f"pred {vmin:.2f}-{vmax:.2f} m"),
            _panel(colourise(gt, gt > 0, vmin, vmax), f"GT {vmin:.2f}-{vmax:.2f} m"),
            _panel(colourise(error, mask, 0.0, ERROR_VMAX), f"AbsRel {abs_rel:.3f} (0-{ERROR_VMAX})"),
        ],
        axis=1,
    )


class _Extremes:
    """The n worst and n best images by AbsRel seen so far, with their scaled predictions."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._worst: list[tuple[float, int]] = []  # min-heap of (abs_rel, i): the root is evicted first
        self._best: list[tuple[float, int]] = []  # min-heap of (−abs_rel, i)
        self.preds: dict[int, np.ndarray] = {}

    def add(self, i: int, abs_rel: float, pred: np.ndarray) -> None:
        if self.n == 0:
            return
        for heap, key in ((self._worst, abs_rel), (self._best, -abs_rel)):
            if len(heap) < self.n:
                heapq.heappush(heap, (key, i))
            else:
                heapq.heappushpop(heap, (key, i))
        kept = {j for _, j in self._worst} | {j for _, j in self._best}
        if i in kept:
            self.preds[i] = pred
        self.preds = {j: p for j, p in self.preds.items() if j in kept}

    def worst(self) -> list[int]:
        return [i for _, i in sorted(self._worst, reverse=True)]

    def best(self) -> list[int]:
        return [i for _, i in sorted(self._best, reverse=True)]


def _write_grids(
    folder: EvalFolder, testset: TestSet, protocol: Protocol, rows: list[ImageRow], extremes: _Extremes
) -> None:
    for title, order in (("worst", extremes.worst()), ("best", extremes.best())):
        if not order:
            continue
        grid = []
        for i in order:
            gt = testset.depth(i)
            metrics = rows[i].metrics
            assert metrics is not None  # the extremes are scored images
            grid.append(
                render_row(
                    testset.image(i),
                    extremes.preds[i],
                    gt,
                    protocol.valid_mask(gt),
                    rows[i].name,
                    metrics["abs_rel"],
                )
            )
        write_png(folder.path(f"vis/{title}.png"), np.concatenate(grid, axis=0))


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def _write_csv(path: Path, rows: list[ImageRow]) -> None:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["name", "index", "valid_pixels", "scale", *METRIC_NAMES])
    for row in rows:
        values = [row.metrics[k] for k in METRIC_NAMES] if row.metrics else [""] * len(METRIC_NAMES)
        writer.writerow(
            [
                row.name,
                row.index,
                row.valid_pixels,
                "" if row.scale is None else repr(row.scale),
                *(repr(v) if v != "" else v for v in values),
            ]
        )
    atomic_write_bytes(path, text.getvalue().encode())


# ------------------------------------------------------------------------------------ evaluation


def _resolve_protocol(protocol: Protocol | str | None, testset: TestSet) -> Protocol:
    if protocol is None:
        return protocol_for(testset)
    return get_protocol(protocol) if isinstance(protocol, str) else protocol


def _network_input(protocol: Protocol, images: np.ndarray, device: torch.device) -> Tensor:
    """(B, 480, 640, 3) uint8 frames → (B, 3, H, W) float in [0, 1] at input_size on `device`."""
    prepared = torch.from_numpy(np.stack([protocol.prepare_input(im) for im in images]))
    return to_unit_float(prepared.to(device))


def _predict_depth(predict_disparity: Predictor, protocol: Protocol, batch: Tensor, K: Tensor) -> np.ndarray:
    """Network input (B, 3, H, W) and its K (B, 3, 3) → (B, H, W) float32 depth at prediction_size."""
    width, height = protocol.input_size
    with torch.inference_mode():
        disparity = predict_disparity(batch, K.clone())
        if tuple(disparity.shape) != (len(batch), 1, height, width):
            raise ValueError(
                f"predict_disparity returned shape {tuple(disparity.shape)}, expected {(len(batch), 1, height, width)}"
            )
        return protocol.disparity_to_depth(disparity).cpu().numpy()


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
    if batch_size < 1 or save_vis < 0 or save_ply < 0:
        raise ValueError(
            f"batch_size must be >= 1 and save_vis, save_ply >= 0, got {batch_size}, {save_vis}, {save_ply}"
        )
    if ply_format not in PLY_FORMATS:
        raise ValueError(f"ply_format must be one of {PLY_FORMATS}, got {ply_format!r}")
    if (save_vis or save_ply) and out_dir is None:
        raise ValueError("save_vis and save_ply need out_dir")
    start = time.perf_counter()
    device = torch.device(device)
    out_dir = Path(out_dir) if out_dir is not None else None
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise EvalError(f"{out_dir}: the output folder (--out) is a file")
    with TestSet(testset_path) as testset:
        manifest = testset.verify()  # the bytes scored are the ones its manifest (and metrics.json) name
        proto = _resolve_protocol(protocol, testset)
        identity = {
            "checkpoint": (meta or {}).get("checkpoint"),
            "testset": str(Path(testset_path).resolve()),
            "protocol": proto.name,
        }
        with eval_folder(out_dir, identity, replace) if out_dir is not None else nullcontext() as folder:
            print(proto.describe())
            if proto.name != testset.protocol:
                print(f"note: protocol {proto.name!r} overrides the test set's {testset.protocol!r}")
            K_net = proto.network_intrinsics(testset.intrinsics)
            rows: list[ImageRow] = []
            baseline_scores: dict[str, list[dict[str, float]]] = {key: [] for key in baselines or {}}
            extremes = _Extremes(save_vis)
            plys_left = save_ply
            bar = tqdm(total=len(testset), unit="image", desc=f"eval {proto.name}", disable=not progress)
            for first in range(0, len(testset), batch_size):
                last = min(first + batch_size, len(testset))
                images = testset.images[first:last]
                gts = testset.depths[first:last]
                batch = _network_input(proto, images, device)
                Ks = np.stack([proto.network_intrinsics(testset.image_intrinsics(i)) for i in range(first, last)])
                K_batch = torch.as_tensor(Ks, dtype=torch.float32, device=device)
                depths = _predict_depth(predict_disparity, proto, batch, K_batch)
                baseline_depths = {
                    key: _predict_depth(predictor, proto, batch, K_batch)
                    for key, predictor in (baselines or {}).items()
                }
                for b, i in enumerate(range(first, last)):
                    if not np.isfinite(depths[b]).all():
                        raise EvalError(
                            f"{testset.names[i]} (image {i} of {testset_path}): the model predicts "
                            "non-finite depth (NaN or inf); it cannot be scored (a diverged run?)"
                        )
                    pred = proto.frame_depth(depths[b])
                    score = proto.score(gts[b], pred)
                    rows.append(ImageRow(testset.names[i], int(testset.indices[i]), *score))
                    if score.metrics is None:
                        continue
                    for key, baseline in baseline_depths.items():
                        scored_baseline = proto.score(gts[b], proto.frame_depth(baseline[b])).metrics
                        assert scored_baseline is not None  # the same valid pixels as the model's score
                        baseline_scores[key].append(scored_baseline)
                    if save_vis or plys_left:
                        inside = pred > 0
                        scaled = np.zeros_like(pred)
                        scaled[inside] = np.clip(pred[inside] * score.scale, *proto.clamp)
                        extremes.add(i, score.metrics["abs_rel"], scaled)
                        if plys_left:
                            assert folder is not None  # save_ply needs out_dir (checked above)
                            points, pixels = depth_to_points(scaled, testset.image_intrinsics(i))
                            write_ply(
                                folder.path(f"ply/{i:04d}_{_safe_name(testset.names[i])}.ply"),
                                points,
                                images[b].reshape(-1, 3)[pixels],
                                binary=ply_format == "binary",
                            )
                            plys_left -= 1
                bar.update(last - first)
            bar.close()
            scored = [row.metrics for row in rows if row.metrics is not None]
            if not scored:
                raise EvalError(f"{testset_path}: no image has a valid ground-truth pixel under protocol {proto.name}")
            means = {k: float(np.mean([m[k] for m in scored])) for k in METRIC_NAMES}
            if manifest is None:
                print(f"note: {testset_path} has no manifest; metrics.json records no test-set checksum")
            choices = proto.as_dict()
            choices["network_K"] = K_net.tolist()
            choices["frame_K"] = testset.intrinsics.tolist()
            if testset.image_K is not None:
                choices["per_image_K"] = True  # each image fed its own; frame_K and network_K are the first's
            choices["batch_size"] = batch_size
            choices["device"] = str(device)
            info = {
                "path": str(Path(testset_path).resolve()),
                "protocol": testset.protocol,
                "num_images": len(testset),
                "sha256": manifest["sha256"] if manifest else None,
            }
            result = EvalResult(
                protocol=choices,
                rows=rows,
                means=means,
                testset=info,
                seconds=time.perf_counter() - start,
                meta=dict(meta or {}),
                baselines={
                    key: {k: float(np.mean([m[k] for m in scores])) for k in METRIC_NAMES}
                    for key, scores in baseline_scores.items()
                },
            )
            if folder is not None:
                if save_vis:
                    _write_grids(folder, testset, proto, rows, extremes)
                _write_csv(folder.path("per_image.csv"), rows)
                atomic_write_json(folder.path("metrics.json"), result.as_dict())
                folder.commit()
    return result
