"""The shards' preview and the run report write their pictures through `pictures.write_png`."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from indoordepth.demo.report import plot_training
from indoordepth.pipeline.manifest import load_manifest
from indoordepth.pipeline.preview import sample_row, write_preview
from indoordepth.pipeline.shards import ShardReader


def test_the_preview_png_holds_one_row_per_sample_in_rgb(tiny_shards: Path, tmp_path: Path) -> None:
    assert write_preview(tiny_shards, tmp_path / "p.png", num_samples=2) == 2
    picture = cv2.imread(str(tmp_path / "p.png"))[..., ::-1]
    reader = ShardReader(tiny_shards / load_manifest(tiny_shards)["shards"][0]["file"])
    first = sample_row(reader.sample(0))
    reader.close()
    assert picture.shape == (2 * first.shape[0], first.shape[1], 3)
    np.testing.assert_array_equal(picture[: first.shape[0]], first)


def test_the_training_curves_png_is_written(tmp_path: Path) -> None:
    records = [{"step": s, "loss": 1.0 / s, "photometric": 0.5 / s, "depth_median": 2.0} for s in (1, 2, 3)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    plot_training(tmp_path / "metrics.jsonl", tmp_path / "curves.png")
    picture = cv2.imread(str(tmp_path / "curves.png"))
    assert picture is not None and picture.shape == (360, 640 + 480, 3)
