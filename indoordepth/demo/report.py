"""Pictures and a markdown report of a run: the training curves as a PNG, the metrics as a table."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from indoordepth.pictures import write_png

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
