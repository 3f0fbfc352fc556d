"""`indoor-train import-authors` and `--init-from`: the authors' save_model folders as exports, fine-tuning.

The folders are written in the authors' layout and key names (tests/helpers/authors_files.py, from the
golden file's fill rule), in float32 as their released files are.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from helpers.authors_files import authors_weights, load_golden, write_authors_folder
from helpers.frames import video_frames
from helpers.paths import RAW_FRAME, VIDEOS
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.inference import model_file
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.resnet import load_imagenet_weights
from indoordepth.pipeline.rawio import read_pgm
from indoordepth.pipeline.rawscene import write_raw_scene
from indoordepth.provenance import sha256_file
from indoordepth.run import checkpoint as ckpt
from indoordepth.training.objective import SelfSupervisedObjective

pytestmark = pytest.mark.slow

POSE_FILES = ("pose_encoder.pth", "pose_rec.pth", "pose.pth", "pose_third.pth")
# A CPU-sized fine-tuning run (the networks stay ResNet-18 with two residual blocks).
TINY_RUN = [
    "--image-size",
    "64x64",
    "--batch-size",
    "2",
    "--workers",
    "0",
    "--max-steps",
    "1",
    "--log-every",
    "1",
    "--no-verify-shards",
    "--no-progress",
]


@pytest.fixture(scope="module")
def weights() -> dict[str, dict[str, np.ndarray]]:
    return authors_weights(load_golden())


@pytest.fixture(scope="module")
def folder(weights: dict[str, dict[str, np.ndarray]], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_authors_folder(weights, tmp_path_factory.mktemp("authors") / "weights_29", dtype=torch.float32)


@pytest.fixture(scope="module")
def imported(folder: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("imported") / "authors.pt"
    assert train_cli(["import-authors", str(folder), str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("raw")
    depth = read_pgm(RAW_FRAME / "NYU_depth.pgm")
    frames = video_frames("nyu_0")
    write_raw_scene(root / "scene_0000", [frames[i % 8] for i in range(8)], [depth] * 8, start_time=1294851000.0)
    out = tmp_path_factory.mktemp("shards")
    assert (
        prep_cli(
            [
                "build-shards",
                str(root),
                str(out),
                "--stride",
                "2",
                "--source-offset",
                "1",
                "--no-progress",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    return out


def linked_folder(folder: Path, target: Path, names: tuple[str, ...]) -> Path:
    """A folder holding links to some of `folder`'s files."""
    target.mkdir()
    for name in names:
        (target / name).symlink_to(folder / name)
    return target


def error_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err


def test_import_writes_an_export_with_both_networks_and_their_provenance(folder: Path, imported: Path) -> None:
    state = ckpt.load(imported)
    assert state["format"] == ckpt.EXPORT_FORMAT and {"depth_net", "pose_net"} <= set(state)
    assert (
        state["config"]["model"]["pose_input_order"] == "temporal" and state["config"]["model"]["residual_blocks"] == 2
    )
    assert state["source"]["sha256"] == {
        name: sha256_file(folder / name) for name in ("encoder.pth", "depth.pth", *POSE_FILES)
    }
    config = ckpt.checkpoint_config(state, imported)
    objective = SelfSupervisedObjective(config.model, config.loss)
    record = ckpt.init_networks(imported, objective.depth_net, objective.pose_net, config.model)
    assert record["networks"] == ["depth_net", "pose_net"] and record["sha256"] == sha256_file(imported)
    authors_head = torch.load(folder / "pose_third.pth", weights_only=True)
    torch.testing.assert_close(objective.pose_net.heads[2].out.weight, authors_head["net.3.weight"], rtol=0, atol=0)


def test_indoor_eval_and_predict_run_on_an_imported_export(
    imported: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    testset = make_nyu_testset(tmp_path, count=2, test=(1, 2))[0]
    out = tmp_path / "eval"
    assert eval_cli([str(imported), str(testset), "--out", str(out), "--device", "cpu", "--no-progress"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["checkpoint_format"] == ckpt.EXPORT_FORMAT
    assert metrics["run"]["checkpoint_source"] == ckpt.load(imported)["source"]
    assert all(np.isfinite(v) for v in metrics["means"].values())
    assert "AbsRel" in capsys.readouterr().out
    image = VIDEOS / "nyu_0" / "000.png"
    assert predict_cli([str(imported), str(image), "--out", str(tmp_path / "depth"), "--device", "cpu"]) == 0
    # The depth written is the imported network's own prediction (its weights, not a fresh net's).
    from indoordepth.inference.input_files import read_image
    from indoordepth.inference.predict import default_intrinsics
    from indoordepth.inference.predict_torch import predict_depth

    net, _, _ = model_file.load_depth_net(imported)
    rgb = read_image(image)
    expected = predict_depth(net.eval(), [rgb], [default_intrinsics(640, 480)])[0]
    np.testing.assert_allclose(np.load(tmp_path / "depth" / "000_depth.npy"), expected, rtol=1e-5)
    fresh = predict_depth(type(net)().eval(), [rgb], [default_intrinsics(640, 480)])[0]
    assert not np.allclose(fresh, expected, rtol=1e-3)


def test_legacy_serialisation_imports_the_same_tensors(
    weights: dict[str, dict[str, np.ndarray]], imported: Path, tmp_path: Path
) -> None:
    legacy = write_authors_folder(weights, tmp_path / "legacy", dtype=torch.float32, legacy=True)
    assert not (legacy / "depth.pth").read_bytes().startswith(b"PK")  # not a zip archive
    assert train_cli(["import-authors", str(legacy), str(tmp_path / "legacy.pt")]) == 0
    ours, reference = ckpt.load(tmp_path / "legacy.pt"), ckpt.load(imported)
    for network in ("depth_net", "pose_net"):
        assert ours[network].keys() == reference[network].keys()
        for key, value in ours[network].items():
            assert torch.equal(value, reference[network][key]), (network, key)


def test_a_depth_only_folder_gives_a_depth_only_export_and_says_so(
    folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    release = linked_folder(folder, tmp_path / "release", ("encoder.pth", "depth.pth"))
    assert train_cli(["import-authors", str(release), str(tmp_path / "depth.pt")]) == 0
    assert "depth net only" in capsys.readouterr().out
    state = ckpt.load(tmp_path / "depth.pt")
    assert "pose_net" not in state and set(state["source"]["sha256"]) == {"encoder.pth", "depth.pth"}
    net, config, _ = model_file.load_depth_net(tmp_path / "depth.pt")
    assert isinstance(net, DepthNet) and config.model.num_layers == 18


@pytest.mark.parametrize("damage", ["truncated", "foreign", "text"])
def test_a_truncated_or_foreign_file_is_one_line_naming_it(
    folder: Path, tmp_path: Path, damage: str, capsys: pytest.CaptureFixture
) -> None:
    broken = linked_folder(
        folder, tmp_path / "broken", ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose_rec.pth", "pose_third.pth")
    )
    if damage == "truncated":
        data = (folder / "pose.pth").read_bytes()
        (broken / "pose.pth").write_bytes(data[: len(data) // 2])
    elif damage == "foreign":
        (broken / "pose.pth").write_bytes(pickle.dumps({"net.0.weight": np.zeros(3)}, protocol=2))
    else:
        (broken / "pose.pth").write_text("not weights\n")
    assert train_cli(["import-authors", str(broken), str(tmp_path / "out.pt")]) == 1
    err = error_line(capsys, "indoor-train import-authors")
    assert err.endswith(f"error: {broken / 'pose.pth'}: not a PyTorch weights file (not a file written by torch.save)")
    assert not (tmp_path / "out.pt").exists()


def edited(folder: Path, target: Path, name: str, change: Any) -> Path:
    """A copy of the authors' folder (links) whose file `name` is rewritten by change(state dict)."""
    copy = linked_folder(folder, target, tuple(n for n in ("encoder.pth", "depth.pth", *POSE_FILES) if n != name))
    state = torch.load(folder / name, weights_only=True)
    change(state)
    torch.save(state, copy / name)
    return copy


@pytest.mark.parametrize(
    "name, change, message",
    [
        (
            "depth.pth",
            lambda s: s.update({"decoder.11.conv.weight": torch.zeros(1)}),
            "does not match the DepthNet — unexpected: decoder.11.conv.weight",
        ),
        ("depth.pth", lambda s: s.pop("decoder.3.conv.conv.bias"), "missing: decoder.3.conv.conv.bias"),
        (
            "pose.pth",
            lambda s: s.update({"net.3.weight": torch.zeros(12, 256, 1, 1)}),
            "shape mismatch: net.3.weight (12, 256, 1, 1) in the file, (6, 256, 1, 1) in the model",
        ),
        ("pose.pth", lambda s: s.update({"net.3.weight": 6}), "not tensors: net.3.weight"),
        (
            "encoder.pth",
            lambda s: s.pop("encoder.layer4.1.bn2.running_var"),
            "missing: encoder.layer4.1.bn2.running_var",
        ),
        ("encoder.pth", lambda s: s.update({"width": "320"}), "key 'width' must be an int"),
        ("encoder.pth", lambda s: s.update({"width": 300}), "--image-size 300x256: each side must be a multiple of 32"),
    ],
)
def test_a_wrong_key_or_shape_is_one_line_naming_file_and_key(
    folder: Path, tmp_path: Path, name: str, change: Any, message: str, capsys: pytest.CaptureFixture
) -> None:
    copy = edited(folder, tmp_path / "edited", name, change)
    assert train_cli(["import-authors", str(copy), str(tmp_path / "out.pt")]) == 1
    err = error_line(capsys, "indoor-train import-authors")
    assert str(copy / name) in err and message in err


def test_a_missing_file_is_one_line_naming_it(folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    no_depth = linked_folder(folder, tmp_path / "no_depth", ("encoder.pth",))
    assert train_cli(["import-authors", str(no_depth), str(tmp_path / "out.pt")]) == 1
    assert f"{no_depth / 'depth.pth'}: no such PyTorch weights file" in error_line(
        capsys, "indoor-train import-authors"
    )
    partial = linked_folder(
        folder, tmp_path / "partial", ("encoder.pth", "depth.pth", "pose_encoder.pth", "pose_rec.pth", "pose.pth")
    )
    assert train_cli(["import-authors", str(partial), str(tmp_path / "out.pt")]) == 1
    assert f"{partial / 'pose_third.pth'}: no such file" in error_line(capsys, "indoor-train import-authors")


def test_encoder_weights_accept_the_authors_encoder_file(folder: Path) -> None:
    authors = torch.load(folder / "encoder.pth", weights_only=True)
    depth_net, pose_net = DepthNet(), PoseNet()
    load_imagenet_weights(depth_net.encoder, folder / "encoder.pth")
    load_imagenet_weights(pose_net.encoder, folder / "encoder.pth")
    torch.testing.assert_close(
        depth_net.encoder.layer3[1].conv2.weight, authors["encoder.layer3.1.conv2.weight"], rtol=0, atol=0
    )
    first = authors["encoder.conv1.weight"]
    torch.testing.assert_close(pose_net.encoder.conv1.weight, torch.cat([first, first], dim=1) / 2, rtol=0, atol=0)


def test_init_from_starts_training_from_the_files_weights(
    imported: Path, shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[dict[str, torch.Tensor]] = []
    original = SelfSupervisedObjective.forward

    def record_first_step(self: SelfSupervisedObjective, batch: Any, **options: Any) -> Any:
        if not seen:
            seen.append(
                {f"depth_net.{k}": v.clone() for k, v in self.depth_net.state_dict().items()}
                | {f"pose_net.{k}": v.clone() for k, v in self.pose_net.state_dict().items()}
            )
        return original(self, batch, **options)

    monkeypatch.setattr(SelfSupervisedObjective, "forward", record_first_step)
    run = tmp_path / "finetune"
    assert train_cli([str(shards), "--run", str(run), "--init-from", str(imported), *TINY_RUN]) == 0
    state = ckpt.load(imported)
    start = seen[0]
    for network in ("depth_net", "pose_net"):
        for key, value in state[network].items():
            assert torch.equal(start[f"{network}.{key}"], value), (network, key)
    record = json.loads((run / "run.json").read_text())["init_from"]
    assert record["path"] == str(imported.resolve()) and record["sha256"] == sha256_file(imported)
    assert record["networks"] == ["depth_net", "pose_net"] and record["source"]["kind"].startswith("fcntes/IndoorDepth")
    assert json.loads((run / "config.json").read_text())["model"]["init_from"] == str(imported)
    assert ckpt.load(ckpt.run_checkpoint_path(run))["init_from"] == record


def test_init_from_refuses_resume_other_model_options_and_overwritten_encoder_weights(
    folder: Path, imported: Path, shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert train_cli(["--resume", str(tmp_path / "run"), "--init-from", str(imported)]) == 1
    assert "--init-from starts a new run" in error_line(capsys, "indoor-train")
    assert (
        train_cli(
            [
                str(shards),
                "--run",
                str(tmp_path / "both"),
                "--init-from",
                str(imported),
                "--encoder-weights",
                str(folder / "encoder.pth"),
                *TINY_RUN,
            ]
        )
        == 1
    )
    assert "--encoder-weights has no effect" in error_line(capsys, "indoor-train")
    assert (
        train_cli(
            [
                str(shards),
                "--run",
                str(tmp_path / "flat"),
                "--init-from",
                str(imported),
                "--initial-depth",
                "3",
                *TINY_RUN,
            ]
        )
        == 1
    )
    assert "--initial-depth has no effect" in error_line(capsys, "indoor-train")
    for option, message in (
        (["--pose-input-order", "target-first"], "pose_input_order 'temporal', this run 'target-first'"),
        (["--residual-blocks", "1"], "residual_blocks 2, this run 1 (set --residual-blocks 2)"),
    ):
        assert (
            train_cli([str(shards), "--run", str(tmp_path / "other"), "--init-from", str(imported), *option, *TINY_RUN])
            == 1
        )
        err = error_line(capsys, "indoor-train")
        assert str(imported) in err and message in err
    not_a_model = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, not_a_model)
    assert train_cli([str(shards), "--run", str(tmp_path / "foreign"), "--init-from", str(not_a_model), *TINY_RUN]) == 1
    assert "not an indoordepth checkpoint" in error_line(capsys, "indoor-train")
