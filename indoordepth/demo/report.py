"""Pictures and a markdown report of a run: the training curves as a PNG, the metrics as a table, and the
demo's report.md (`write_report`) with its health and pose lines."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from indoordepth.files import atomic_write_bytes
from indoordepth.pictures import write_png
from indoordepth.synthetic.world import DEMO_SOURCE_OFFSET

if TYPE_CHECKING:  # the demo's run calls the report: its World for the types only, no import cycle
    from indoordepth.demo.run import World

METRIC_ORDER = ("abs_rel", "log10", "rmse", "a1", "a2", "a3", "sq_rel", "rmse_log", "log_corr")
METRIC_LABELS = {
    "abs_rel": "AbsRel",
    "log10": "Log10",
    "rmse": "RMS",
    "a1": "δ<1.25",
    "a2": "δ<1.25²",
    "a3": "δ<1.25³",
    "sq_rel": "SqRel",
    "rmse_log": "RMSlog",
    "log_corr": "log corr",
}
PAPER_NYU = {"abs_rel": 0.126, "log10": 0.054, "rmse": 0.494, "a1": 0.845, "a2": 0.965, "a3": 0.991}
COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def read_metrics(path: Path) -> list[dict]:
    """The records of a run's metrics.jsonl."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def line_chart(series: dict[str, list[tuple[float, float]]], title: str, size: tuple[int, int]) -> np.ndarray:
    """One line chart (white background, axes, legend) of named (x, y) series against steps; (H, W, 3) RGB.

    OpenCV's Hershey fonts are ASCII only: titles and names must be."""
    width, height = size
    canvas = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 60, 15, 30, 35
    points = [p for values in series.values() for p in values]
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(canvas, title, (left, 20), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    if not points:
        return canvas
    xs, ys = np.array([p[0] for p in points]), np.array([p[1] for p in points])
    x0, x1 = float(xs.min()), float(xs.max()) if xs.max() > xs.min() else float(xs.min()) + 1
    y0, y1 = float(ys.min()), float(ys.max())
    pad = 0.05 * (y1 - y0 or abs(y1) or 1.0)
    y0, y1 = y0 - pad, y1 + pad

    def to_px(x: float, y: float) -> tuple[int, int]:
        return (
            int(left + (x - x0) / (x1 - x0) * (width - left - right)),
            int(height - bottom - (y - y0) / (y1 - y0) * (height - top - bottom)),
        )

    cv2.rectangle(canvas, (left, top), (width - right, height - bottom), (0, 0, 0), 1)
    for k in range(5):
        y = y0 + (y1 - y0) * k / 4
        _, py = to_px(x0, y)
        cv2.line(canvas, (left, py), (width - right, py), (225, 225, 225), 1)
        cv2.putText(canvas, f"{y:.3g}", (4, py + 4), font, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(5):
        x = x0 + (x1 - x0) * k / 4
        px, _ = to_px(x, y0)
        cv2.putText(canvas, f"{x:.0f}", (px - 10, height - bottom + 15), font, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(canvas, "step", (width // 2 - 10, height - 6), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (name, values) in enumerate(series.items()):
        colour = COLOURS[i % len(COLOURS)]
        pts = np.array([to_px(x, y) for x, y in values], np.int32)
        if len(pts) > 1:
            cv2.polylines(canvas, [pts], False, colour, 2, cv2.LINE_AA)
        elif len(pts):
            cv2.circle(canvas, tuple(int(v) for v in pts[0]), 3, colour, -1)
        cv2.putText(canvas, name, (width - right - 230, top + 18 + 16 * i), font, 0.4, colour, 1, cv2.LINE_AA)
    return canvas


def plot_training(metrics_jsonl: Path, png: Path) -> None:
    """Loss terms, training health (depth median, relative translation) and validation AbsRel / δ1
    (when validated) over the steps of a run, side by side."""
    records = read_metrics(metrics_jsonl)
    losses = {
        name: [(r["step"], r[name]) for r in records if name in r and "loss" in r]
        for name in ("loss", "photometric", "smoothness", "plane", "line")
    }
    panels = [
        line_chart({k: v for k, v in losses.items() if v}, "training loss (mean per logging interval)", (640, 360))
    ]
    # Training health on a log scale, where a scale collapse shows as a dive of the depth and a
    # jump of the camera's motion relative to it (training/health.py).
    health = {
        label: [(r["step"], math.log10(r[name])) for r in records if r.get(name, 0) > 0]
        for name, label in (("depth_median", "log10 depth median (m)"), ("relative_translation", "log10 |t| / depth"))
    }
    if any(health.values()):
        panels.append(line_chart({k: v for k, v in health.items() if v}, "training health", (480, 360)))
    validation = {
        name: [(r["step"], r[f"val_{name}"]) for r in records if f"val_{name}" in r] for name in ("abs_rel", "a1")
    }
    if any(validation.values()):
        # OpenCV's Hershey fonts are ASCII only: no δ in the picture.
        ascii_labels = {"abs_rel": "AbsRel", "a1": "d<1.25"}
        panels.append(
            line_chart(
                {ascii_labels[k]: v for k, v in validation.items() if v}, "validation (median-scaled)", (480, 360)
            )
        )
    write_png(Path(png), np.concatenate(panels, axis=1))


def metrics_table(rows: Sequence[tuple[str, dict[str, float]]]) -> str:
    """A markdown table: one row per (name, metrics), columns in the paper's order."""
    header = "| | " + " | ".join(METRIC_LABELS[k] for k in METRIC_ORDER) + " |"
    rule = "|---|" + "---:|" * len(METRIC_ORDER)
    lines = [header, rule]
    for name, metrics in rows:
        cells = [f"{metrics[k]:.3f}" if k in metrics else "–" for k in METRIC_ORDER]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def last_health(metrics_jsonl: Path) -> dict[str, float]:
    """The training health of the run's last logging step (`training/health.py`): depth range, pose
    and photometric loss per stage. A median-scaled metric alone hides a collapsed scale."""
    logged = [record for record in read_metrics(metrics_jsonl) if "depth_median" in record]
    return (
        {
            key: value
            for key, value in logged[-1].items()
            if key == "step" or key.startswith(("depth_", "pose_", "photometric_", "relative_"))
        }
        if logged
        else {}
    )


def health_line(health: dict[str, float]) -> str:
    """One line: depth p05/median/p95, |t| and rotation per stage, each stage's photometric loss."""
    stages = sorted(int(k.removeprefix("pose_t_stage")) for k in health if k.startswith("pose_t_stage"))

    def by_stage(prefix: str, spec: str) -> str:
        return ", ".join(format(health[f"{prefix}{i}"], spec) for i in stages)

    return (
        f"step {health['step']}: depth {health['depth_p05']:.3g} / {health['depth_median']:.3g} / "
        f"{health['depth_p95']:.3g} m (p05 / median / p95); |t| by stage {by_stage('pose_t_stage', '.3g')}; "
        f"rotation by stage {by_stage('pose_rot_deg_stage', '.2f')} deg; photometric by stage "
        f"{by_stage('photometric_stage', '.3f')} (unwarped {health['photometric_identity']:.3f}); "
        f"relative translation {health['relative_translation']:.3g}"
    )


def pose_line(pose: dict[str, float]) -> str:
    return (
        f"translation direction cosine {pose['translation_cosine']:.3f}, rotation error "
        f"{pose['rotation_error_deg']:.2f}° for a true {pose['true_rotation_deg']:.2f}° "
        f"({pose['rotation_error_ratio']:.2f} of it), |t| / |t_true| {pose['translation_ratio']:.2f}"
    )


def write_report(
    out: Path,
    world: World,
    rows: dict[str, dict],
    args: argparse.Namespace,
    timings: dict[str, float],
    pose: dict[str, float],
) -> Path:
    """OUT/report.md (and the training curves it shows, OUT/training_curves.png) of a finished demo."""
    run_dir = out / "run"
    plot_training(run_dir / "metrics.jsonl", out / "training_curves.png")
    manifest = json.loads((world.shards / "manifest.json").read_text())
    lines = [
        "# indoordepth demo report",
        "",
        _chain_paragraph(world, args, timings),
        "",
        *_depth_section(rows, last_health(run_dir / "metrics.jsonl"), pose),
        *_training_and_data_sections(manifest),
        *_time_section(timings),
    ]
    report = out / "report.md"
    atomic_write_bytes(report, "\n".join(lines).encode())
    return report


def _chain_paragraph(world: World, args: argparse.Namespace, timings: dict[str, float]) -> str:
    """What ran: the world, its shards, the training and its recipe, the evaluation."""
    recipe = ", ".join(f"{k} {v}" for k, v in args.recipe.items())
    return (
        f"A synthetic NYU-format world (`{world.root}`, preset `{args.preset}`, world seed {args.world_seed}) → "
        f"shards (every frame with both sources a target, sources ±{DEMO_SOURCE_OFFSET} frames) → "
        f"{args.steps} training steps (a fixed step count, the same on every machine; "
        f"{timings['train (IndoorDepth)']:.0f} s "
        f"here) from random weights, seed {args.seed}, the paper's IndoorDepth loss and two residual pose blocks, "
        f"with the demo's recipe ({recipe}; `run.recipe.json`) → the NYUv2 evaluation protocol on "
        f"{world.testset.name}. These are CPU-sized settings (see `indoordepth/demo/run.py`); the paper trains 87,840 "
        "steps of batch 16 at 320×256 from ImageNet weights."
    )


def _depth_section(rows: dict[str, dict], health: dict[str, float], pose: dict[str, float]) -> list[str]:
    """The test rooms' metrics against the baselines and the paper, the training health, the pose, the grids."""
    trained, constant, prior = rows["trained"], rows["constant"], rows["layout_prior"]
    ratio = trained["abs_rel"] / constant["abs_rel"]
    return [
        "## Depth on the held-out test rooms",
        "",
        metrics_table(
            [
                ("trained IndoorDepth (this demo)", trained),
                ("constant depth, median-scaled", constant),
                ("layout prior (per-pixel median of the training depth)", prior),
                ("IndoorDepth on real NYUv2 (paper)", PAPER_NYU),
            ]
        ),
        "",
        f"The trained model's AbsRel is {ratio:.2f} × the constant baseline's and "
        f"{'below' if trained['abs_rel'] < prior['abs_rel'] else 'not below'} the layout prior's; its depth's "
        f"log correlation with the truth is {trained['log_corr']:.2f} (a constant: 0). "
        "The paper row is real NYUv2 after 30 epochs from ImageNet weights, for scale only.",
        "",
        f"Training health at the end (the networks' own scale; median scaling hides it): {health_line(health)}."
        if health
        else "",
        "",
        f"The learnt pose against the world's exact one (64 training samples, both sources): {pose_line(pose)}.",
        "",
        "Worst and best test images by AbsRel (input | predicted depth | ground truth | error):",
        "",
        "![worst](run/eval/vis/worst.png)",
        "",
        "![best](run/eval/vis/best.png)",
        "",
    ]


def _training_and_data_sections(manifest: dict[str, Any]) -> list[str]:
    """The training curves, and the shards' counts, checksum and preview."""
    totals = manifest["totals"]
    return [
        "## Training",
        "",
        "![training curves](training_curves.png)",
        "",
        "## Data",
        "",
        f"{totals['scenes']} scenes, {totals['frames']} frames, "
        f"{totals['samples']} samples; dataset sha256 `{manifest['dataset_sha256']}`.",
        "",
        "Samples (source −, target, source +, pseudo-planes, lines, depth):",
        "",
        "![shards](shards_preview.png)",
        "",
    ]


def _time_section(timings: dict[str, float]) -> list[str]:
    """Each stage's seconds."""
    return [
        "## Time",
        "",
        "| stage | seconds |",
        "|---|---:|",
        *[f"| {name} | {seconds:.1f} |" for name, seconds in timings.items()],
        "",
    ]
