"""`make demo` end to end on a tiny world: every stage runs and the report names the figures."""

from __future__ import annotations

import json

from indoordepth.demo import main


def test_demo_runs_every_stage_and_writes_the_report(tmp_path):
    out = tmp_path / "demo"
    assert main([str(out), "--scenes", "1", "--frames", "16", "--steps", "2", "--image-size", "64x64"]) == 0
    report = (out / "report.md").read_text()
    assert "constant depth, median-scaled" in report and "IndoorDepth on real NYUv2 (paper)" in report
    for picture in ("training_curves.png", "shards_preview.png", "run/eval/vis/worst.png", "run/eval/vis/best.png"):
        assert (out / picture).is_file(), picture
        assert f"]({picture})" in report
    metrics = json.loads((out / "run" / "eval" / "metrics.json").read_text())
    assert 0 < metrics["means"]["abs_rel"] < 10
