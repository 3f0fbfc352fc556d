"""`indoor-train --resume RUN` through the command line: SIGTERM, resume, same losses; what it accepts and refuses."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers.checkpoints import count_checkpoint_reads
from helpers.paths import REPO
from helpers.runs import TINY_TRAIN, tiny_config
from helpers.shards import TINY_BUILD
from indoordepth.cli.prep import main as prep
from indoordepth.cli.train import main as train_cli
from indoordepth.config import ConfigError
from indoordepth.run import checkpoint as ckpt
from indoordepth.training.trainer import train

# Tiny but real: 64×64, batch 2 (8 samples: 4 steps an epoch), no residual pose block, every step logged.
RUN_OPTIONS = [*TINY_TRAIN, "--log-every", "1", "--no-progress"]


def losses(run: Path) -> dict[int, dict[str, float]]:
    """Per logged step, every loss term of RUN/metrics.jsonl (not the speed)."""
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return {line["step"]: {k: v for k, v in line.items() if k != "samples_per_s"} for line in lines if "loss" in line}


def one_error_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("indoor-train: error: "), err
    return err


@pytest.mark.slow
def test_a_run_stopped_by_sigterm_and_resumed_through_the_cli_logs_the_losses_of_an_uninterrupted_run(
    tiny_shards: Path, tmp_path: Path
) -> None:
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert train_cli([str(tiny_shards), "--run", str(straight), *RUN_OPTIONS, "--max-steps", "6"]) == 0
    # The same command in its own process, with room for 100 steps, stopped by SIGTERM once it has logged a step.
    command = [sys.executable, "-m", "indoordepth.cli.train", str(tiny_shards), "--run", str(resumed), *RUN_OPTIONS]
    process = subprocess.Popen(
        [*command, "--max-steps", "100"], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while not (resumed / "metrics.jsonl").is_file() or not (resumed / "metrics.jsonl").read_text().strip():
        assert process.poll() is None and time.monotonic() < deadline, process.stderr.read() if process.stderr else ""
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=120) == 130, process.stderr.read() if process.stderr else ""
    stopped_at = ckpt.load(ckpt.run_checkpoint_path(resumed))["step"]
    assert 1 <= stopped_at < 6, "stopped early, so the resumed run has steps left"
    # The original command again plus --resume (re-typed options are accepted; --max-steps may change).
    assert (
        train_cli([str(tiny_shards), "--run", str(resumed), *RUN_OPTIONS, "--max-steps", "6", "--resume", str(resumed)])
        == 0
    )
    expected, got = losses(straight), losses(resumed)
    assert sorted(got) == sorted(expected) == [1, 2, 3, 4, 5, 6]
    for step in expected:
        assert got[step].keys() == expected[step].keys()
        for key, value in expected[step].items():
            assert got[step][key] == pytest.approx(value, rel=1e-5, abs=1e-7), (step, key)
    assert ckpt.load(ckpt.run_checkpoint_path(resumed))["step"] == 6


@pytest.mark.slow
def test_a_run_resumed_inside_an_epoch_stops_at_max_steps_there(tiny_shards: Path, tmp_path: Path) -> None:
    # 4 steps an epoch: resumed at step 5 (epoch 1, one batch done), --max-steps 6 is inside that epoch.
    run = tmp_path / "run"
    assert train_cli([str(tiny_shards), "--run", str(run), *RUN_OPTIONS, "--epochs", "2", "--max-steps", "5"]) == 0
    assert train_cli(["--resume", str(run), "--max-steps", "6", "--no-progress"]) == 0
    assert ckpt.load(ckpt.run_checkpoint_path(run))["step"] == 6
    assert sorted(losses(run)) == [1, 2, 3, 4, 5, 6]


@pytest.fixture(scope="module")
def run(tiny_shards: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-step run of the tiny shards with the options of RUN_OPTIONS (read only)."""
    folder = tmp_path_factory.mktemp("run") / "run"
    config = tiny_config(tiny_shards, log_every=1, max_steps=1)
    train(config, folder, progress=False, log=lambda _: None)
    return folder


@pytest.mark.slow
@pytest.mark.parametrize(
    "options, named",
    [
        (["--batch-size", "4"], "cannot change --batch-size when resuming {run}: the run has 2, given 4"),
        (["--image-size", "128x64"], "cannot change --image-size when resuming {run}: the run has 64x64, given 128x64"),
        (
            ["--no-augment"],
            "cannot change --no-augment when resuming {run}: the run has no --no-augment, given --no-augment",
        ),
        (["{other}"], "cannot change SHARD_DIR when resuming {run}: the run has {shards}, given {other}"),
        (["--run", "{other}"], "--run {other} and --resume {run} are different folders"),
    ],
)
def test_resume_refuses_a_real_change_naming_the_option_and_both_values(
    run: Path, tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, options: list[str], named: str
) -> None:
    values = {"run": run, "shards": tiny_shards, "other": tmp_path}
    assert train_cli(["--resume", str(run), *(o.format(**values) for o in options)]) == 1
    assert named.format(**values) in one_error_line(capsys)


def test_resume_accepts_the_original_options_and_a_config_file_with_the_runs_values(
    run: Path, tiny_shards: Path, tmp_path: Path
) -> None:
    from indoordepth.cli.train import build_parser
    from indoordepth.cli.train_options import config_overrides
    from indoordepth.run.resume import resume_config

    preset = tmp_path / "same.yaml"
    preset.write_text("batch_size: 2\nresidual_blocks: 0\n")
    argv = [
        str(tiny_shards),
        "--run",
        str(run),
        *RUN_OPTIONS,
        "--config",
        str(preset),
        "--resume",
        str(run),
        "--max-steps",
        "3",
        "--time-limit",
        "60",
        "--checkpoint-every",
        "2",
        "--no-verify-shards",
    ]
    args = build_parser().parse_args(argv)
    config, _ = resume_config(args.resume, config_overrides(args), args.config, args.run)
    recorded = ckpt.checkpoint_config(ckpt.load(ckpt.run_checkpoint_path(run)), run)
    assert config == recorded.replace(max_steps=3, time_limit=60.0, checkpoint_every=2, verify_shards=False)
    preset.write_text("ssim_k: 3\n")
    with pytest.raises(ConfigError, match=r"cannot change --ssim-k when resuming .*: the run has 5\.0, given 3\.0 "):
        resume_config(args.resume, config_overrides(args), args.config, args.run)


def test_a_resume_through_the_cli_reads_the_runs_checkpoint_once(
    run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    resumed = tmp_path / "resumed"
    shutil.copytree(run, resumed)
    last = ckpt.run_checkpoint_path(resumed)
    reads = count_checkpoint_reads(monkeypatch)
    assert train_cli(["--resume", str(resumed), "--max-steps", "2", "--no-progress"]) == 0
    assert reads.count(last) == 1


@pytest.mark.slow
def test_resume_refuses_shards_whose_dataset_sha256_is_not_the_runs(
    tiny_shards: Path, tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    shards, run = tmp_path / "shards", tmp_path / "run"
    shutil.copytree(tiny_shards, shards)
    assert train_cli([str(shards), "--run", str(run), *RUN_OPTIONS, "--max-steps", "1"]) == 0
    recorded = json.loads((run / "run.json").read_text())["shards"][0]["dataset_sha256"]
    # The run's shard folder rebuilt from the same scenes with other parameters: other frames.
    shutil.rmtree(shards)
    assert prep(["build-shards", str(tiny_raw_root), str(shards), *TINY_BUILD, "--max-lines", "3"]) == 0
    capsys.readouterr()
    assert train_cli(["--resume", str(run), "--max-steps", "2"]) == 1
    err = one_error_line(capsys)
    assert f"cannot resume {run}: the shards in {shards} have dataset_sha256" in err
    assert f"the run was trained on {recorded[:12]}" in err and str(ckpt.run_checkpoint_path(run)) in err
    assert ckpt.load(ckpt.run_checkpoint_path(run))["step"] == 1


def test_the_per_option_rules_are_read_from_the_options_themselves() -> None:
    from indoordepth.config import PATH_FIELDS, RESUMABLE, network_options

    assert {"max_steps", "time_limit", "epochs", "device", "verify_shards"} <= RESUMABLE
    assert not {"lr", "num_layers", "shards", "seed", "image_width"} & RESUMABLE
    assert PATH_FIELDS == {"shards", "val_shards", "encoder_weights", "init_from"}
    assert network_options("depth_net") == ("num_layers",)
    assert {"num_layers", "residual_blocks", "pose_input_order"} <= set(network_options("pose_net"))
    assert "pose_unflip" not in network_options("pose_net")  # a training choice: the weights mean the same
