"""GPU checks (marker `cuda`): deselected by default, run by benchmarks/gpu_check.sh on a CUDA machine.

`pytest -m cuda` on a machine without CUDA fails loudly instead of skipping silently.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from helpers.runs import train_config
from indoordepth.model.depth_net import DepthNet
from indoordepth.training.trainer import train

pytestmark = pytest.mark.cuda


def test_cuda_is_available():
    assert torch.cuda.is_available(), "the cuda tests need a CUDA device"


def test_depth_net_on_cuda_matches_the_cpu():
    torch.manual_seed(0)
    net = DepthNet(18).eval()
    image, K = torch.rand(2, 3, 256, 320), torch.eye(3).repeat(2, 1, 1)
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 273.0, 297.0, 163.0, 136.0
    with torch.no_grad():
        cpu = net(image, torch.linalg.inv(K)).disparity
        gpu = net.cuda()(image.cuda(), torch.linalg.inv(K).cuda()).disparity.cpu()
    torch.testing.assert_close(gpu, cpu, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("amp", ["bf16", "fp16", "off"])
def test_training_runs_on_cuda_with_each_precision(amp, tmp_path, make_raw_root):
    from indoordepth.cli.prep import main as prep

    root = make_raw_root({"bedroom_0001": ("nyu_0", 12), "living_room_0001": ("nyu_1", 12)})
    shards = tmp_path / "shards"
    assert (
        prep(
            [
                "build-shards",
                str(root),
                str(shards),
                "--stride",
                "2",
                "--source-offset",
                "2",
                "--with-depth",
                "--no-progress",
            ]
        )
        == 0
    )
    config = train_config(
        shards,
        device="cuda",
        amp=amp,
        batch_size=4,
        workers=2,
        max_steps=4,
        log_every=1,
        verify_shards=False,
    )
    summary = train(config, tmp_path / "run", progress=False, log=lambda _: None)
    assert summary.step == 4 and summary.nonfinite_skipped == 0
    # The first step's loss (before any update) is the CPU's, within the precision's rounding.
    train(config.replace(device="cpu", amp="off", max_steps=1), tmp_path / "cpu", progress=False, log=lambda _: None)
    first = [
        json.loads((tmp_path / name / "metrics.jsonl").read_text().splitlines()[0])["loss"] for name in ("run", "cpu")
    ]
    assert first[0] == pytest.approx(first[1], rel={"bf16": 3e-2, "fp16": 1e-2, "off": 1e-3}[amp])
    run = json.loads((Path(tmp_path) / "run" / "run.json").read_text())
    assert run["device"].startswith("cuda") and run["amp"] == {"bf16": "bfloat16", "fp16": "float16", "off": "off"}[amp]
