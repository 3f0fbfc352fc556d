"""`indoor-predict` and `indoordepth.inference.predict`: images of any size, folders, videos, intrinsics, errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from helpers.checkpoints import count_checkpoint_reads, random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb, write_video
from indoordepth.camera import RGB_K
from indoordepth.cli.predict import main
from indoordepth.inference.input_files import InputError, iter_inputs
from indoordepth.inference.output_files import LEGEND_HEIGHT, depth_to_png_mm
from indoordepth.inference.predict import default_intrinsics
from indoordepth.inference.predict_torch import predict_depth
from indoordepth.run.checkpoint import TRAINING_FORMAT


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


def read_outputs(out: Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(uint16 mm PNG, float32 npy, colour picture without its legend strip) written for `name`."""
    png = cv2.imread(str(out / f"{name}_depth.png"), cv2.IMREAD_UNCHANGED)
    npy = np.load(out / f"{name}_depth.npy")
    vis = cv2.imread(str(out / f"{name}_depth_vis.png"))
    assert vis.shape[0] == png.shape[0] + LEGEND_HEIGHT, "the picture has a legend strip below"
    return png, npy, vis[: png.shape[0]]


def ply_vertex_count(path: Path) -> int:
    head = path.read_bytes().split(b"end_header\n", 1)[0].decode()
    return int(next(line for line in head.splitlines() if line.startswith("element vertex")).split()[-1])


def one_error_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("indoor-predict: error: "), err
    return err


@pytest.mark.slow
def test_png_of_another_size(model: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    image = write_rgb(tmp_path / "room.png", real_rgb((800, 600)))
    out = tmp_path / "out"
    assert main([str(model), str(image), "--out", str(out), "--ply", "--max-depth", "5", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "1 image(s)" in printed and "network's own scale" in printed
    assert sorted(p.name for p in out.iterdir()) == [
        "room.ply",
        "room_depth.npy",
        "room_depth.png",
        "room_depth_vis.png",
    ]
    png, npy, vis = read_outputs(out, "room")
    assert png.shape == npy.shape == (600, 800) and vis.shape == (600, 800, 3)
    assert png.dtype == np.uint16 and npy.dtype == np.float32 and np.all(np.isfinite(npy) & (npy > 0))
    valid = png > 0
    assert 0 < valid.sum()
    np.testing.assert_array_equal(png[valid], np.round(npy[valid] * 1000).astype(np.uint16))
    np.testing.assert_array_equal(~valid, npy > 5)  # 0 = beyond --max-depth (no depth rounds to 0 mm here)
    assert np.all(vis[~valid] == 0) and np.all(vis[valid].max(axis=1) > 0)
    assert ply_vertex_count(out / "room.ply") == valid.sum()


def test_indoor_predict_with_a_run_folder_reads_its_checkpoint_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    last = write_checkpoint(run_dir / "checkpoints" / "last.pt", random_depth_net(), fmt=TRAINING_FORMAT)
    image = write_rgb(tmp_path / "room.png", real_rgb((320, 256)))
    reads = count_checkpoint_reads(monkeypatch)
    assert main([str(run_dir), str(image), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert reads.count(last) == 1


@pytest.mark.slow
def test_network_sees_the_whole_image(tmp_path: Path) -> None:
    # At 320×256 nothing is cropped or resampled: depth = 1/disparity of the net, K passed unchanged.
    net = random_depth_net()
    rgb = real_rgb((320, 256))
    K = np.array([[250.0, 0, 150], [0, 260, 120], [0, 0, 1]])
    depth = predict_depth(net, [rgb], [K])[0]
    image = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255
    with torch.no_grad():
        disparity = net(image, torch.linalg.inv(torch.as_tensor(K, dtype=torch.float32))[None]).disparity
    np.testing.assert_allclose(depth, 1 / disparity[0, 0].numpy(), rtol=1e-5)


def test_default_intrinsics_are_the_nyu_camera_rescaled() -> None:
    np.testing.assert_array_equal(default_intrinsics(640, 480), RGB_K)
    np.testing.assert_allclose(default_intrinsics(800, 600), RGB_K * np.array([[1.25], [1.25], [1]]))
    wide = default_intrinsics(1280, 480)
    assert (wide[0, 0], wide[0, 2], wide[1, 1], wide[1, 2]) == (
        2 * RGB_K[0, 0],
        2 * RGB_K[0, 2],
        RGB_K[1, 1],
        RGB_K[1, 2],
    )


@pytest.mark.slow
def test_intrinsics_change_the_result(model: Path, tmp_path: Path) -> None:
    image = write_rgb(tmp_path / "in" / "room.png", real_rgb((400, 300)))
    depth = {}
    for label, options in {"default": [], "wide": ["--intrinsics", "150,150,200,150"]}.items():
        assert main([str(model), str(image), "--out", str(tmp_path / label), "--no-progress", *options]) == 0
        depth[label] = np.load(tmp_path / label / "room_depth.npy")
    assert np.median(np.abs(depth["wide"] / depth["default"] - 1)) > 0.01


@pytest.mark.slow
def test_folder_and_video(model: Path, tmp_path: Path) -> None:
    folder = tmp_path / "photos"
    write_rgb(folder / "b.jpg", real_rgb((640, 480), "4"))
    write_rgb(folder / "a.png", real_rgb((500, 375)))
    (folder / "notes.txt").write_text("not an image")
    frames = [np.roll(real_rgb((224, 160)), 8 * k, axis=1) for k in range(3)]
    video = write_video(tmp_path / "clip.avi", frames)
    out = tmp_path / "out"
    assert main([str(model), str(folder), str(video), "--out", str(out), "--batch-size", "2", "--no-progress"]) == 0
    names = ["a", "b", "clip_000000", "clip_000001", "clip_000002"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        f"{n}{s}" for n in names for s in ("_depth.png", "_depth.npy", "_depth_vis.png")
    )
    sizes = {"a": (375, 500), "b": (480, 640), "clip_000000": (160, 224)}
    for name, shape in sizes.items():
        png, npy, vis = read_outputs(out, name)
        assert png.shape == npy.shape == vis.shape[:2] == shape
    assert not np.array_equal(np.load(out / "clip_000000_depth.npy"), np.load(out / "clip_000001_depth.npy"))
    every_2 = list(iter_inputs([video], every=2))
    assert [name for name, _ in every_2] == ["clip_000000", "clip_000002"]
    decoded = dict(iter_inputs([video]))
    np.testing.assert_array_equal(every_2[1][1], decoded["clip_000002"])


def test_png_millimetres_and_invalid() -> None:
    depth = np.array([[0.0, 0.0004, 1.2346, 10.0], [10.001, np.inf, 65.0, 2.5]], dtype=np.float32)
    np.testing.assert_array_equal(depth_to_png_mm(depth), [[0, 0, 1235, 10000], [0, 0, 0, 2500]])
    assert depth_to_png_mm(depth, max_depth=65.535)[1, 2] == 65000
    with pytest.raises(ValueError, match="max_depth"):
        depth_to_png_mm(depth, max_depth=70)


def test_bad_inputs_name_the_file(model: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    good = write_rgb(tmp_path / "good.png", real_rgb((320, 240)))
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    empty = tmp_path / "empty"
    empty.mkdir()
    twin = write_rgb(tmp_path / "other" / "good.jpg", real_rgb((320, 240)))
    cases = [
        (text, "unsupported input type '.txt'"),
        (tmp_path / "missing.png", "no such file or folder"),
        (empty, "folder holds no"),
        (twin, "their outputs would overwrite each other"),
    ]
    for path, message in cases:
        out = tmp_path / f"out_{path.stem}"
        assert main([str(model), str(good), str(path), "--out", str(out), "--no-progress"]) == 1
        err = one_error_line(capsys)
        assert str(path) in err and message in err, err
    assert not (tmp_path / "out_notes").exists()  # path errors come before any output
    for options, message in (
        (["--intrinsics", "1,2,3"], "expected fx,fy,cx,cy"),
        (["--intrinsics", "0,500,320,240"], "fx must be a finite number > 0, got 0"),
        (["--max-depth", "100"], "--max-depth: must be in (0, 65.535]"),
        (["--every", "0"], "--every: must be >= 1"),
        ([], "--out"),
    ):
        out_options = [] if message == "--out" else ["--out", str(tmp_path / "x")]
        assert main([str(model), str(good), *out_options, *options]) == 1
        assert message in one_error_line(capsys)
    with pytest.raises(InputError, match="no input given"):
        iter_inputs([])


def test_a_model_trained_at_another_size_sees_its_own_resolution():
    import torch

    from indoordepth.inference.disparity import network_disparity
    from indoordepth.model.depth_net import DepthNet

    torch.manual_seed(0)
    net = DepthNet(18).eval()
    images = torch.rand(1, 3, 256, 320)
    K = torch.tensor([[[273.0, 0.0, 163.0], [0.0, 297.0, 136.0], [0.0, 0.0, 1.0]]])
    with torch.no_grad():
        full = network_disparity(net, images, K, network_size=(160, 128))
        small = network_disparity(
            net,
            torch.nn.functional.interpolate(images, size=(128, 160), mode="area"),
            torch.diag(torch.tensor([0.5, 0.5, 1.0])) @ K,
        )
    assert full.shape == (1, 1, 256, 320)
    up = torch.nn.functional.interpolate(small, size=(256, 320), mode="bilinear", align_corners=False)
    torch.testing.assert_close(full, up)
