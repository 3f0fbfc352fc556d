"""indoor-train on real shards (CPU): exact resume, DDP agreement, faults, config layering, export."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
from pathlib import Path

import h5py
import pytest
import torch
import torch.multiprocessing as mp

from helpers.paths import CONFIGS, RAW_FRAME
from helpers.rawscenes import write_two_raw_scenes
from helpers.runs import train_config
from indoordepth.cli.prep import main as prep
from indoordepth.cli.train import main as train_cli
from indoordepth.config import ConfigError, TrainConfig, resolve_config
from indoordepth.inference import model_file
from indoordepth.model.geometry import resample
from indoordepth.model.weights import WeightsError
from indoordepth.pipeline.rawio import read_pgm
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.resume import resume_checkpoint
from indoordepth.training import setup, trainer
from indoordepth.training.dataset import ShardDataset
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.runtime import Placement
from indoordepth.training.trainer import TrainingError, train
from indoordepth.training.validation import validation_metrics

pytestmark = pytest.mark.slow

# Tiny but real: 64×64 network input, batch 2, two residual blocks, few key sets.
TINY = dict(
    image_width=64,
    image_height=64,
    batch_size=2,
    workers=0,
    log_every=1,
    num_plane_sets=16,
    num_line_sets=8,
    verify_shards=False,
)


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("raw")
    depth = read_pgm(RAW_FRAME / "NYU_depth.pgm")
    return write_two_raw_scenes(root, depth, 12)


def _build(raw_root: Path, out: Path, *extra: str) -> Path:
    assert (
        prep(
            [
                "build-shards",
                str(raw_root),
                str(out),
                "--stride",
                "2",
                "--source-offset",
                "2",
                "--no-progress",
                "--workers",
                "1",
                *extra,
            ]
        )
        == 0
    )
    return out  # 2 scenes × 4 samples


@pytest.fixture(scope="module")
def shards(raw_root, tmp_path_factory) -> Path:
    return _build(raw_root, tmp_path_factory.mktemp("shards"))


@pytest.fixture(scope="module")
def depth_shards(raw_root, tmp_path_factory) -> Path:
    return _build(raw_root, tmp_path_factory.mktemp("depth_shards"), "--with-depth")


def tiny(shards: Path, **changes) -> TrainConfig:
    return train_config(shards, **{**TINY, **changes})


def parameters(run_dir: Path) -> dict[str, torch.Tensor]:
    state = ckpt.load(ckpt.run_checkpoint_path(run_dir))
    return {
        **{f"depth.{k}": v for k, v in state["depth_net"].items()},
        **{f"pose.{k}": v for k, v in state["pose_net"].items()},
    }


def test_train_refuses_to_resume_a_run_with_another_model_or_no_step_left(shards, tmp_path):
    run = tmp_path / "run"
    train(tiny(shards, max_steps=1), run, progress=False, log=lambda _: None)
    before = ckpt.load(ckpt.run_checkpoint_path(run))["step"]
    with pytest.raises(ConfigError, match=r"cannot change --residual-blocks when resuming .*: the run has 2, given 1"):
        config = tiny(shards, max_steps=2, residual_blocks=1)
        train(config, run, resume_checkpoint(run, config), progress=False, log=lambda _: None)
    with pytest.raises(ConfigError, match=r"it is at step 1, and --max-steps 1 stops it there"):
        config = tiny(shards, max_steps=1)
        train(config, run, resume_checkpoint(run, config), progress=False, log=lambda _: None)
    assert ckpt.load(ckpt.run_checkpoint_path(run))["step"] == before == 1


def test_resume_continues_exactly_like_an_uninterrupted_run(shards, tmp_path):
    # 8 samples per epoch / batch 2 = 4 steps per epoch: 3 + 2 steps cross an epoch boundary.
    straight = train(tiny(shards, max_steps=5), tmp_path / "straight", progress=False, log=lambda _: None)
    assert straight.step == 5
    first = train(tiny(shards, max_steps=3), tmp_path / "resumed", progress=False, log=lambda _: None)
    assert first.stopped_by == "max_steps" and first.step == 3
    config, resumed = tiny(shards, max_steps=5), tmp_path / "resumed"
    second = train(config, resumed, resume_checkpoint(resumed, config), progress=False, log=lambda _: None)
    assert second.step == 5 and second.epoch == 1
    a, b = parameters(tmp_path / "straight"), parameters(tmp_path / "resumed")
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key].float(), b[key].float(), rtol=0, atol=1e-6, msg=key)
    lines = [json.loads(line) for line in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert [line["step"] for line in lines if "loss" in line] == [1, 2, 3, 4, 5]
    terms = {
        "loss",
        "photometric_stage0",
        "photometric_stage1",
        "photometric_stage2",
        "smoothness",
        "plane",
        "line",
        "lr",
        "samples_per_s",
    }
    assert terms <= set(lines[0])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(
    rank: int, world_size: int, port: int, shards: str, out: str, steps: int = 2, nan_step_on_rank1: int = 0
) -> None:
    """One torchrun-like rank: train `steps` steps under DDP (gloo) and save this rank's final
    parameters and skipped-step count; rank 1's loss is NaN at step `nan_step_on_rank1` (0: never)."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size)
    )
    torch.set_num_threads(1)
    import indoordepth.training.setup as setup_mod

    models = []

    class Capturing(setup_mod.SelfSupervisedObjective):  # keeps a handle on this rank's model
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            models.append(self)
            self.calls = 0

        def forward(self, batch, **options):
            self.calls += 1
            result = super().forward(batch, **options)
            if rank == 1 and self.calls == nan_step_on_rank1:
                result.total.data.fill_(float("nan"))
            return result

    setup_mod.SelfSupervisedObjective = Capturing
    config = train_config(shards, **{**TINY, "batch_size": 1, "max_steps": steps})
    summary = train(config, Path(out) / "run", progress=False, log=lambda _: None)
    trainer.distributed_cleanup()
    # Parameters, not buffers: each rank's last forward updates its own BatchNorm statistics.
    torch.save(
        {
            "parameters": {k: v.detach().clone() for k, v in models[0].named_parameters()},
            "skipped": summary.nonfinite_skipped,
        },
        Path(out) / f"rank{rank}.pt",
    )


def test_two_ddp_ranks_end_with_identical_parameters(shards, tmp_path):
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(shards), str(tmp_path)), nprocs=2, join=True)
    rank0 = torch.load(tmp_path / "rank0.pt", weights_only=True)["parameters"]
    rank1 = torch.load(tmp_path / "rank1.pt", weights_only=True)["parameters"]
    torch.manual_seed(0)
    config = tiny(shards)
    initial = dict(SelfSupervisedObjective(config.model, config.loss).named_parameters())
    changed = False
    for key in rank0:
        torch.testing.assert_close(rank0[key], rank1[key], rtol=0, atol=0, msg=key)
        changed |= not torch.equal(rank0[key], initial[key])
    assert changed, "the ranks trained"
    assert ckpt.run_checkpoint_path(tmp_path / "run").is_file()  # written by rank 0


def test_a_non_finite_loss_on_one_ddp_rank_skips_that_step_on_every_rank(shards, tmp_path):
    # The CPU skips before the backward: every rank must agree, or the others would wait forever
    # in the gradients' all-reduce.
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(shards), str(tmp_path), 3, 2), nprocs=2, join=True)
    rank0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    rank1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert rank0["skipped"] == rank1["skipped"] == 1
    for key in rank0["parameters"]:
        torch.testing.assert_close(rank0["parameters"][key], rank1["parameters"][key], rtol=0, atol=0, msg=key)


def test_a_depth_net_that_predicts_nan_at_validation_stops_the_run_in_one_line(depth_shards, tmp_path, monkeypatch):
    # As a run at --lr 1e4 does: finite training losses, but BatchNorm statistics that make the
    # eval-mode prediction NaN; no metric of it means anything.
    import indoordepth.training.validation as validation_mod

    original = validation_mod.network_disparity
    monkeypatch.setattr(validation_mod, "network_disparity", lambda *a, **k: original(*a, **k) * math.nan)
    with pytest.raises(
        TrainingError,
        match="validation at step 2: the depth net predicts non-finite depth .* diverged .*last checkpoint is",
    ):
        train(tiny(depth_shards, max_steps=2), tmp_path / "run", progress=False, log=lambda _: None)
    assert not any("val_abs_rel" in line for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines())


def test_nonfinite_losses_are_skipped_and_counted_then_stop_the_run(shards, tmp_path, monkeypatch):
    calls = {"n": 0}
    original = SelfSupervisedObjective.forward

    def sometimes_nan(self, batch, **options):
        calls["n"] += 1
        result = original(self, batch, **options)
        if calls["n"] == 2 or calls["n"] >= 4:
            result.total.data.fill_(float("nan"))
        return result

    monkeypatch.setattr(SelfSupervisedObjective, "forward", sometimes_nan)
    with pytest.raises(TrainingError, match="3 consecutive non-finite"):
        train(tiny(shards, max_nonfinite=3, max_steps=8), tmp_path / "run", progress=False, log=lambda _: None)
    state = ckpt.load(ckpt.run_checkpoint_path(tmp_path / "run"))
    assert state["nonfinite_skipped"] == 4 and state["step"] == 6
    logged = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [line["nonfinite_skipped"] for line in logged] == [0, 1, 1, 2, 3]  # step 6 trips before its line
    # The stop keeps the weights of the last finite step (3): the same as a run stopped there (the
    # BatchNorm statistics, not weights, follow every forward).
    calls["n"] = 0
    train(tiny(shards, max_steps=3), tmp_path / "three", progress=False, log=lambda _: None)
    stopped, three = parameters(tmp_path / "run"), parameters(tmp_path / "three")
    for key in (k for k in three if "running_" not in k and "num_batches" not in k):
        torch.testing.assert_close(stopped[key], three[key], rtol=0, atol=0, msg=key)


def test_a_non_finite_step_on_the_cpu_runs_no_backward(shards, tmp_path, monkeypatch):
    calls, backwards = {"n": 0}, []
    original, backward = SelfSupervisedObjective.forward, torch.Tensor.backward

    def nan_on_step_two(self, batch, **options):
        calls["n"] += 1
        result = original(self, batch, **options)
        if calls["n"] == 2:
            result.total.data.fill_(float("nan"))
        return result

    def counted(self, *args, **kwargs):
        backwards.append(calls["n"])
        return backward(self, *args, **kwargs)

    monkeypatch.setattr(SelfSupervisedObjective, "forward", nan_on_step_two)
    monkeypatch.setattr(torch.Tensor, "backward", counted)
    summary = train(tiny(shards, max_steps=3), tmp_path / "run", progress=False, log=lambda _: None)
    assert summary.nonfinite_skipped == 1 and backwards == [1, 3]


def test_no_value_is_read_back_from_the_device_between_logging_steps(shards, tmp_path, monkeypatch):
    # A read (.item(), float(), bool(), …) during step k or before step k + 1 is step k's. On CUDA
    # each would wait for the GPU; here the reads themselves are counted.
    steps, reads = {"n": 0}, []
    original = SelfSupervisedObjective.forward

    def counting(self, batch, **options):
        steps["n"] += 1
        return original(self, batch, **options)

    def recording(name):
        read = getattr(torch.Tensor, name)

        def recorded(self, *args, **kwargs):
            reads.append((steps["n"], name))
            return read(self, *args, **kwargs)

        return recorded

    monkeypatch.setattr(SelfSupervisedObjective, "forward", counting)
    # The CPU's own skip read (free there: no device to wait for) is what CUDA does without.
    monkeypatch.setattr(trainer, "skip_on_host", lambda skip, placement: False)
    for name in ("item", "tolist", "__float__", "__int__", "__bool__", "__index__"):
        monkeypatch.setattr(torch.Tensor, name, recording(name))
    train(tiny(shards, max_steps=3, log_every=3), tmp_path / "run", progress=False, log=lambda _: None)
    assert steps["n"] == 3
    # Logging steps: the first (the health statistics before any update) and every log_every-th.
    assert [read for read in reads if read[0] == 2] == []
    assert any(step == 1 for step, _ in reads) and any(step == 3 for step, _ in reads)


def test_sigterm_writes_a_checkpoint_and_stops(shards, tmp_path, monkeypatch):
    calls = {"n": 0}
    original = SelfSupervisedObjective.forward

    def terminate_on_second_step(self, batch, **options):
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self, batch, **options)

    monkeypatch.setattr(SelfSupervisedObjective, "forward", terminate_on_second_step)
    summary = train(tiny(shards, max_steps=8), tmp_path / "run", progress=False, log=lambda _: None)
    assert summary.stopped_by == "signal" and summary.step == 2
    assert ckpt.load(ckpt.run_checkpoint_path(tmp_path / "run"))["step"] == 2


def test_time_limit_stops_with_a_checkpoint(shards, tmp_path):
    summary = train(tiny(shards, time_limit=1e-3), tmp_path / "run", progress=False, log=lambda _: None)
    assert summary.stopped_by == "time_limit" and summary.step == 1
    assert ckpt.load(ckpt.run_checkpoint_path(tmp_path / "run"))["step"] == 1


def test_kept_checkpoints_hold_the_state_of_their_step_and_last_pt_the_latest(shards, tmp_path):
    run = tmp_path / "run"
    train(tiny(shards, max_steps=4, checkpoint_every=2, keep_checkpoints=True), run, progress=False, log=lambda _: None)
    kept = sorted((run / "checkpoints").glob("step_*.pt"))
    assert [p.name for p in kept] == ["step_0000002.pt", "step_0000004.pt"]
    second, fourth = (ckpt.load(p) for p in kept)
    assert (second["step"], fourth["step"], ckpt.load(ckpt.run_checkpoint_path(run))["step"]) == (2, 4, 4)
    assert any(not torch.equal(second["depth_net"][k], fourth["depth_net"][k]) for k in second["depth_net"])


def test_the_configs_flip_convention_reaches_the_training_samples(shards, tmp_path, monkeypatch):
    conventions = []

    class Recording(ShardDataset):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            conventions.append(self.augment_config.flip_cx)

    monkeypatch.setattr(setup, "ShardDataset", Recording)
    train(tiny(shards, flip_cx="authors", max_steps=1), tmp_path / "run", progress=False, log=lambda _: None)
    assert conventions[0] == "authors"
    with pytest.raises(ConfigError, match="flip_cx"):
        tiny(shards, flip_cx="half")


def test_run_folder_records_config_provenance_and_validation(depth_shards, tmp_path):
    shards = depth_shards
    train(tiny(shards, max_steps=2), tmp_path / "run", progress=False, log=lambda _: None)
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["loss"]["stage_weights"] == [0.0, 1.0, 1.0] and config["loss"]["ssim_k"] == 5.0
    assert config["data"]["image_width"] == 64 and config["optim"]["batch_size"] == 2
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    manifest = json.loads((shards / "manifest.json").read_text())
    assert run["shards"][0]["dataset_sha256"] == manifest["dataset_sha256"]
    assert {"package_version", "git_commit"} <= set(run)
    validation = [
        json.loads(line)
        for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
        if "val_abs_rel" in line
    ]
    # The logged figures are the validation of the final weights, recomputed here.
    net, _, _ = model_file.load_depth_net(ckpt.run_checkpoint_path(tmp_path / "run"))
    again = validation_metrics(
        net,
        ShardDataset([shards], seed=0, augment=False, verify=False),
        (64, 64),
        num_samples=64,
        batch_size=2,
        placement=Placement(torch.device("cpu"), None),
        png=None,
    )
    assert validation[-1]["step"] == 2 and validation[-1]["val_images"] == 8
    assert validation[-1]["val_abs_rel"] == pytest.approx(again["val_abs_rel"], rel=1e-6)
    assert list((tmp_path / "run" / "val").glob("step_*.png"))


def test_bad_input_is_one_line_before_training(shards, tmp_path, capsys):
    assert train_cli(["--run", str(tmp_path / "a")]) == 1
    assert "no shard folder" in capsys.readouterr().err
    assert train_cli([str(tmp_path / "missing"), "--run", str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]
    for lr in ("-1", "nan", "inf"):
        assert train_cli([str(shards), "--run", str(tmp_path / "c"), "--lr", lr]) == 1
        assert "lr must be a finite number > 0" in capsys.readouterr().err
    assert train_cli([str(shards), "--run", str(tmp_path / "d"), "--stage-weights", "1,1"]) == 1
    assert "stage_weights needs 3" in capsys.readouterr().err
    # A shard of another schema is refused by name.
    other = tmp_path / "other"
    other.mkdir()
    for item in shards.iterdir():
        if item.is_dir():
            (other / item.name).mkdir()
            for f in item.iterdir():
                (other / item.name / f.name).write_bytes(f.read_bytes())
        else:
            (other / item.name).write_bytes(item.read_bytes())
    shard = next((other / "shards").glob("*.h5"))
    with h5py.File(shard, "r+") as f:
        f.attrs["schema_version"] = 2
    assert train_cli([str(other), "--run", str(tmp_path / "e"), "--no-verify-shards"]) == 1
    err = capsys.readouterr().err
    assert shard.name in err and "schema" in err


def test_presets_layer_under_command_line_options():
    for preset in sorted(set(CONFIGS.glob("*.yaml")) - {CONFIGS / "demo_build.yaml"}):  # that one builds shards
        config = resolve_config(preset)
        assert len(config.loss.stage_weights) == config.model.residual_blocks + 1, preset.name
    plnet = resolve_config(CONFIGS / "plnet.yaml", {"lr": 2e-4})
    assert (plnet.model.residual_blocks, plnet.loss.ssim_k, plnet.optim.lr, plnet.optim.batch_size) == (
        0,
        1.0,
        2e-4,
        16,
    )
    assert resolve_config(CONFIGS / "indoordepth.yaml") == TrainConfig.of(stage_weights=(0.0, 1.0, 1.0))


def test_config_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("learning_rate: 0.1\n")
    with pytest.raises(ConfigError, match="bad.yaml: unknown option"):
        resolve_config(bad)
    bad.write_text("residual_blocks: 7\n")
    with pytest.raises(ConfigError, match="residual_blocks"):
        resolve_config(bad)


def test_export_holds_the_depth_net_and_loads_safely(shards, tmp_path):
    train(tiny(shards, max_steps=1), tmp_path / "run", progress=False, log=lambda _: None)
    assert train_cli(["export", str(tmp_path / "run"), str(tmp_path / "model.pt")]) == 0
    net, config, state = model_file.load_depth_net(tmp_path / "model.pt")
    assert state["format"] == ckpt.EXPORT_FORMAT and "pose_net" not in state and "optimizer" not in state
    trained = ckpt.load(ckpt.run_checkpoint_path(tmp_path / "run"))["depth_net"]
    for key, value in net.state_dict().items():
        torch.testing.assert_close(value, trained[key])
    wrong = {**state, "depth_net": {k: v for k, v in state["depth_net"].items() if not k.startswith("decoder")}}
    ckpt.save(tmp_path / "broken.pt", wrong)
    with pytest.raises(WeightsError, match="missing"):
        model_file.load_depth_net(tmp_path / "broken.pt")


def test_compile_loss_through_the_cli_gives_the_eager_losses(shards, tmp_path):
    def first_losses(name: str, *extra: str) -> tuple[dict, list[float]]:
        run = tmp_path / name
        args = [
            str(shards),
            "--run",
            str(run),
            "--image-size",
            "64x64",
            "--batch-size",
            "2",
            "--workers",
            "0",
            "--log-every",
            "1",
            "--max-steps",
            "2",
            "--no-verify-shards",
            "--no-progress",
            *extra,
        ]
        assert train_cli(args) == 0
        lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        return json.loads((run / "config.json").read_text()), [line["loss"] for line in lines if "loss" in line]

    config, compiled = first_losses("compiled", "--compile", "loss")
    assert config["runtime"]["compile"] == "loss"
    _, eager = first_losses("eager")
    assert compiled == pytest.approx(eager, rel=1e-5)
    assert train_cli([str(shards), "--compile", "everything"]) == 1


def test_configs_saved_with_a_boolean_compile_still_load():
    from indoordepth.config import config_from_dict

    assert config_from_dict({"compile": True}).runtime.compile == "all"
    assert config_from_dict({"compile": False}).runtime.compile == "off"


def test_a_diverging_run_stops_with_the_non_finite_error_instead_of_crashing(shards, tmp_path):
    # At lr 1e4 the second step's depth and pose are not finite; grid_sample's CPU backward can
    # crash the process (exit 139) on a NaN sampling grid, so a non-finite step's backward is skipped.
    with pytest.raises(TrainingError, match="consecutive non-finite losses"):
        train(
            tiny(shards, lr=1e4, max_steps=12, max_nonfinite=2, log_every=1),
            tmp_path / "run",
            progress=False,
            log=lambda _: None,
        )
    assert ckpt.run_checkpoint_path(tmp_path / "run").is_file()


def test_resampling_a_non_finite_grid_gives_the_edge_and_finite_gradients() -> None:
    source = torch.rand(1, 3, 4, 5, requires_grad=True)
    grid = torch.zeros(1, 4, 5, 2)
    grid[0, 0, 0] = torch.tensor([math.nan, math.inf])
    grid.requires_grad_(True)
    out = resample(source, grid)
    out.sum().backward()
    assert torch.isfinite(out).all() and torch.isfinite(source.grad).all() and torch.isfinite(grid.grad).all()
    assert torch.equal(out[0, :, 0, 0], source[0, :, -1, -1])  # (2, 2) in grid units: the bottom-right edge
