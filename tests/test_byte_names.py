"""Names are bytes: every command reads and writes files whose names are not valid UTF-8; a closed stdout
(`| head`) never stops a command before its outputs are written."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb, write_video
from helpers.paths import REPO
from helpers.runs import TINY_TRAIN
from helpers.shards import TINY_BUILD
from helpers.testsets import make_nyu_testset, make_scannet_root, write_list
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli

pytestmark = pytest.mark.slow

# As in a UTF-8 locale (the test machines' C.UTF-8 escapes what stdout cannot encode; en_US.UTF-8 does not).
STRICT_STDOUT = {**os.environ, "PYTHONIOENCODING": "utf-8:strict"}
TRAIN_OPTIONS = [*TINY_TRAIN, "--no-progress", "--max-steps", "1"]


def odd(folder: Path, name: bytes) -> Path:
    """folder/name for a name that is not valid UTF-8 (Python holds its bytes as surrogate escapes)."""
    return folder / os.fsdecode(name)


def shown(path: Path) -> str:
    """How a command prints `path`: each byte that is not UTF-8 backslash-escaped, as Python's stderr does."""
    return str(path).encode("utf-8", "backslashreplace").decode()


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(odd(tmp_path_factory.mktemp("model"), b"model\xff.pt"), random_depth_net())


@pytest.fixture(scope="module")
def nyu_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_nyu_testset(tmp_path_factory.mktemp("nyu"), count=3, test=(1, 2))[0]


def test_predict_takes_images_folders_videos_and_an_output_folder_whose_names_are_not_utf8(tmp_path: Path) -> None:
    model = write_checkpoint(tmp_path / "model.pt", random_depth_net())
    image = write_rgb(tmp_path / "image.jpg", real_rgb((96, 64)))
    bad_image = odd(tmp_path, b"bad\xff.jpg")
    image.rename(bad_image)
    mixed = tmp_path / "mixed"  # a folder holding one such file beside a good one
    write_rgb(mixed / "good.png", real_rgb((96, 64), "4"))
    write_rgb(mixed / "b.png", real_rgb((96, 64))).rename(odd(mixed, b"b\xfe.png"))
    video = write_video(tmp_path / "v.avi", [real_rgb((96, 64))] * 2)
    bad_video = odd(tmp_path, b"v\xff.avi")
    video.rename(bad_video)
    bad_folder = odd(tmp_path, b"d\xff")  # an ASCII-named image in a folder whose name is not UTF-8
    write_rgb(tmp_path / "d" / "a.jpg", real_rgb((96, 64))).parent.rename(bad_folder)  # (cv2 writes ASCII names)
    out = odd(tmp_path, b"out\xff")
    # A subprocess: cv2.imread and cv2.VideoCapture crashed the interpreter on such names (exit 139).
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "indoordepth.cli.predict",
            str(model),
            str(bad_image),
            str(mixed),
            str(bad_video),
            str(bad_folder),
            "--out",
            str(out),
            "--no-progress",
        ],
        cwd=REPO,
        capture_output=True,
        env=STRICT_STDOUT,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr.decode(errors="replace")
    names = sorted(os.fsencode(p.name) for p in out.iterdir())
    stems = [b"bad\xff", b"b\xfe", b"good", b"v\xff_000000", b"v\xff_000001", b"a"]
    assert names == sorted(
        stem + suffix for stem in stems for suffix in (b"_depth.npy", b"_depth.png", b"_depth_vis.png")
    )
    printed = done.stdout.decode()
    assert f"6 image(s) → {shown(out)}" in printed


def test_build_shards_verify_and_preview_take_scene_and_output_folders_whose_names_are_not_utf8(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = odd(tmp_path, b"raw\xff")
    shutil.copytree(tiny_raw_root / "scene_0000", root / "synth_0001")
    shutil.copytree(tiny_raw_root / "scene_0001", odd(root, b"synth\xff\xfe_0002"))
    out = odd(tmp_path, b"shards\xff")
    assert prep_cli(["build-shards", str(root), str(out), *TINY_BUILD]) == 0
    assert f"manifest: {shown(out / 'manifest.json')}" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    # Stored as text with the bytes that are not UTF-8 escaped; the manifest keeps the exact folder name too.
    scenes = [scene for shard in manifest["shards"] for scene in shard["scenes"]]
    assert [s["name"] for s in scenes] == ["synth_0001", "synth\\xff\\xfe_0002"]
    assert os.fsencode(scenes[1]["path"]) == b"synth\xff\xfe_0002"
    with h5py.File(out / manifest["shards"][0]["file"], "r") as f:
        assert [n.decode() for n in f["scene_names"][:]] == ["synth_0001", "synth\\xff\\xfe_0002"]
    assert prep_cli(["verify", str(out)]) == 0
    assert prep_cli(["preview", str(out), "--out", str(odd(tmp_path, b"preview\xff.png"))]) == 0
    assert odd(tmp_path, b"preview\xff.png").is_file()


def test_train_export_and_eval_take_folders_and_files_whose_names_are_not_utf8(
    tiny_shards: Path, nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    shards, run = odd(tmp_path, b"shards\xff"), odd(tmp_path, b"run\xfe")
    shutil.copytree(tiny_shards, shards)
    assert train_cli([str(shards), "--run", str(run), *TRAIN_OPTIONS]) == 0
    exported = odd(tmp_path, b"model\xff.pt")
    assert train_cli(["export", str(run), str(exported)]) == 0
    testset = odd(tmp_path, b"test\xff.h5")
    shutil.copy(nyu_set, testset)
    shutil.copy(nyu_set.with_suffix(".json"), testset.with_suffix(".json"))
    out = odd(tmp_path, b"eval\xff")
    assert eval_cli([str(exported), str(testset), "--out", str(out), "--no-progress"]) == 0
    assert f"wrote metrics.json, per_image.csv to {shown(out)}" in capsys.readouterr().out
    assert json.loads((out / "metrics.json").read_text())["run"]["checkpoint"] == str(exported.resolve())


def test_build_testset_takes_inputs_and_outputs_whose_names_are_not_utf8(tmp_path: Path) -> None:
    labeled_set = make_nyu_testset(tmp_path, count=3, test=(1, 2))[0].parent
    labeled, splits = odd(tmp_path, b"labeled\xff.mat"), odd(tmp_path, b"splits\xff.mat")
    (labeled_set / "labeled.mat").rename(labeled)
    (labeled_set / "splits.mat").rename(splits)
    root, entries = make_scannet_root(tmp_path / "scannet", "nested")
    root = root.rename(odd(tmp_path, b"scannet\xff"))
    listing = write_list(odd(tmp_path, b"list\xff.txt"), entries)
    outs = {"nyu": odd(tmp_path, b"nyu\xff.h5"), "scannet": odd(tmp_path, b"scannet\xfe.h5")}
    commands = {
        "nyu": ["nyu", "--labeled", str(labeled), "--splits", str(splits), str(outs["nyu"])],
        "scannet": ["scannet", "--root", str(root), "--list", str(listing), str(outs["scannet"])],
    }
    for kind, argv in commands.items():
        # A subprocess: reading ScanNet's frames with cv2.imread crashed the interpreter on such names.
        done = subprocess.run(
            [sys.executable, "-m", "indoordepth.cli.prep", "build-testset", *argv, "--no-progress"],
            cwd=REPO,
            capture_output=True,
            env=STRICT_STDOUT,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr.decode(errors="replace")
        assert f"wrote {shown(outs[kind])}" in done.stdout.decode()
        assert outs[kind].is_file() and outs[kind].with_suffix(".json").is_file()


def test_make_demo_writes_into_a_folder_whose_name_is_not_utf8(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = odd(tmp_path, b"world\xff")
    assert (
        prep_cli(
            [
                "make-demo",
                str(out),
                "--scenes",
                "1",
                "--frames",
                "3",
                "--test-scenes",
                "1",
                "--test-frames",
                "1",
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert f"to {shown(out / 'raw')}" in capsys.readouterr().out
    assert (out / "world.json").is_file()


def closed_stdout_run(argv: list[str]) -> subprocess.CompletedProcess:
    """Run a command whose stdout is a pipe that nobody reads any more (as `| head -0`)."""
    read, write = os.pipe()
    os.close(read)
    try:
        return subprocess.run(
            [sys.executable, "-m", *argv], cwd=REPO, stdout=write, stderr=subprocess.PIPE, text=True, timeout=300
        )
    finally:
        os.close(write)


def test_eval_into_a_closed_pipe_writes_its_outputs_and_exits_quietly(
    model: Path, nyu_set: Path, tmp_path: Path
) -> None:
    out = tmp_path / "eval"
    done = closed_stdout_run(
        ["indoordepth.cli.eval", str(model), str(nyu_set), "--out", str(out), "--save-vis", "1", "--no-progress"]
    )
    assert done.returncode in (0, 141) and done.stderr == "", done.stderr
    assert sorted(p.name for p in out.iterdir()) == [".lock", "metrics.json", "per_image.csv", "vis"]


def test_predict_into_a_closed_pipe_writes_its_outputs_and_exits_quietly(model: Path, tmp_path: Path) -> None:
    image = write_rgb(tmp_path / "room.png", real_rgb((96, 64)))
    out = tmp_path / "depth"
    done = closed_stdout_run(["indoordepth.cli.predict", str(model), str(image), "--out", str(out), "--no-progress"])
    assert done.returncode in (0, 141) and done.stderr == "", done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["room_depth.npy", "room_depth.png", "room_depth_vis.png"]
    assert np.load(out / "room_depth.npy").shape == (64, 96)
