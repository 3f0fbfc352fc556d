"""`indoor-train export RUN OUT.onnx` and `indoor-predict MODEL.onnx`: parity with PyTorch, provenance, no torch,
errors.

The models are a run trained for two steps at 64x64 on the tiny shards (its .pt predicts at 64x64:
the area-resize path) and an import of the authors' weights (320x256: the direct path).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch

from helpers.authors_files import authors_weights, load_golden, write_authors_folder
from helpers.frames import video_frames
from helpers.runs import TINY_TRAIN
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.inference import model_file
from indoordepth.inference.onnx_format import DEPTH, FORMAT, IMAGE, K_INV, OPSET, OnnxModelError
from indoordepth.inference.predict import default_intrinsics
from indoordepth.inference.predict_onnx import OnnxDepthModel
from indoordepth.inference.predict_onnx import predict_depth as onnx_depth
from indoordepth.inference.predict_torch import predict_depth as torch_depth
from indoordepth.pipeline.frames import resize_rgb
from indoordepth.provenance import sha256_file
from indoordepth.run import checkpoint as ckpt

pytestmark = pytest.mark.slow

TINY_RUN = [*TINY_TRAIN, "--max-steps", "2", "--no-progress", "--no-verify-shards"]
PARITY = 1e-4  # max relative error of the ONNX depth against PyTorch's
SIZES = ((320, 256), (160, 128))
BATCHES = (1, 2)
INSTALL = "pip install 'indoordepth[onnx]'"


@pytest.fixture(scope="module")
def run(tiny_shards: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("run") / "run"
    assert train_cli([str(tiny_shards), "--run", str(folder), *TINY_RUN]) == 0
    return folder


@pytest.fixture(scope="module")
def run_onnx(run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run_onnx") / "model.onnx"
    assert train_cli(["export", str(run), str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def authors_pt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("authors")
    weights = write_authors_folder(
        authors_weights(load_golden()), folder / "weights_29", dtype=torch.float32, models=("encoder", "depth")
    )
    assert train_cli(["import-authors", str(weights), str(folder / "authors.pt")]) == 0
    return folder / "authors.pt"


@pytest.fixture(scope="module")
def authors_onnx(authors_pt: Path) -> Path:
    out = authors_pt.with_suffix(".onnx")
    assert train_cli(["export", str(authors_pt), str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two photos of other sizes than the network's and a 3-frame video."""
    folder = tmp_path_factory.mktemp("inputs")
    frames = video_frames("nyu_0")
    photos = folder / "photos"
    photos.mkdir()
    for name, frame, size in (("a.png", frames[0], (640, 480)), ("b.jpg", frames[3], (500, 375))):
        assert cv2.imwrite(str(photos / name), cv2.cvtColor(cv2.resize(frame, size), cv2.COLOR_RGB2BGR))
    video = folder / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (224, 160))
    for frame in frames[4:7]:
        writer.write(cv2.cvtColor(cv2.resize(frame, (224, 160)), cv2.COLOR_RGB2BGR))
    writer.release()
    return [photos, video]


def one_error_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def export_error_starts(capsys: pytest.CaptureFixture, start: str) -> bool:
    return one_error_line(capsys, "indoor-train export").startswith(start)


def graph_errors(checkpoint: Path, model: Path) -> dict[tuple[int, int, int], float]:
    """Max relative error of the ONNX graph's depth against the DepthNet's on the same images and K⁻¹, per (W, H, N)."""
    net, _, _ = model_file.load_depth_net(checkpoint)
    session = OnnxDepthModel.load(model).session
    frames = video_frames("nyu_0")
    errors = {}
    for width, height in SIZES:
        for batch in BATCHES:
            images = np.stack([resize_rgb(frames[i], (width, height)) for i in range(batch)])
            images = images.transpose(0, 3, 1, 2).astype(np.float32) / np.float32(255)
            K = np.stack([default_intrinsics(width, height) * [[1 + 0.1 * i], [1], [1]] for i in range(batch)])
            K_inv = np.linalg.inv(K).astype(np.float32)
            with torch.no_grad():
                expected = net(torch.from_numpy(images), torch.from_numpy(K_inv)).depth.numpy()
            depth = session.run([DEPTH], {IMAGE: images, K_INV: K_inv})[0]
            assert depth.shape == expected.shape == (batch, 1, height, width)
            errors[width, height, batch] = float(np.max(np.abs(depth - expected) / expected))
    return errors


def test_an_onnx_export_of_a_trained_run_gives_the_torch_depth_within_1e_4_at_two_sizes_and_two_batches(
    run: Path, run_onnx: Path
) -> None:
    errors = graph_errors(ckpt.resolve_checkpoint(run), run_onnx)
    assert max(errors.values()) <= PARITY, errors


def test_an_onnx_export_of_an_authors_import_gives_the_torch_depth_within_1e_4_at_two_sizes_and_two_batches(
    authors_pt: Path, authors_onnx: Path
) -> None:
    errors = graph_errors(authors_pt, authors_onnx)
    assert max(errors.values()) <= PARITY, errors


def read_ply(path: Path) -> np.ndarray:
    """The (M, 3) float32 points of a binary PLY written by `point_cloud.write_ply`."""
    header, body = path.read_bytes().split(b"end_header\n", 1)
    return np.frombuffer(body, dtype=[("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])["xyz"]


@pytest.mark.parametrize("source", ["run", "authors"])
def test_indoor_predict_writes_the_same_outputs_from_the_onnx_export_as_from_the_pt_model(
    source: str, request: pytest.FixtureRequest, inputs: list[Path], tmp_path: Path
) -> None:
    pt, model = (
        (ckpt.resolve_checkpoint(request.getfixturevalue("run")), request.getfixturevalue("run_onnx"))
        if source == "run"
        else (request.getfixturevalue("authors_pt"), request.getfixturevalue("authors_onnx"))
    )
    # --max-depth far beyond every depth here: no pixel sits at the limit, where 1e-6 could flip it.
    options = ["--ply", "--batch-size", "2", "--max-depth", "60", "--no-progress"]
    for name, checkpoint in (("pt", pt), ("onnx", model)):
        assert predict_cli([str(checkpoint), *map(str, inputs), "--out", str(tmp_path / name), *options]) == 0
    written = sorted(p.name for p in (tmp_path / "pt").iterdir())
    assert written == sorted(p.name for p in (tmp_path / "onnx").iterdir()) and len(written) == 5 * 4
    for name in ("a", "b", "clip_000000", "clip_000001", "clip_000002"):
        expected, depth = (np.load(tmp_path / kind / f"{name}_depth.npy") for kind in ("pt", "onnx"))
        assert np.max(np.abs(depth - expected) / expected) <= PARITY, name
        mm = [
            cv2.imread(str(tmp_path / kind / f"{name}_depth.png"), cv2.IMREAD_UNCHANGED).astype(int)
            for kind in ("pt", "onnx")
        ]
        assert np.abs(mm[0] - mm[1]).max() <= 1, name  # millimetres: a rounding may go the other way
        pictures = [cv2.imread(str(tmp_path / kind / f"{name}_depth_vis.png")).astype(int) for kind in ("pt", "onnx")]
        assert np.mean(np.any(pictures[0] != pictures[1], axis=2)) < 1e-3, name  # a colour level at most, rarely
        points = [read_ply(tmp_path / kind / f"{name}.ply") for kind in ("pt", "onnx")]
        np.testing.assert_allclose(points[1], points[0], rtol=PARITY, atol=1e-6, err_msg=name)


def test_predicting_from_an_onnx_model_imports_no_torch(run_onnx: Path, inputs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "depth"
    code = (
        "import sys\nfrom indoordepth.cli.predict import main\n"
        f"assert main([{str(run_onnx)!r}, *{[str(p) for p in inputs]!r}, '--out', {str(out)!r}, '--ply', "
        "'--no-progress']) == 0\n"
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert len(list(out.glob("*_depth.npy"))) == 5 and len(list(out.glob("*.ply"))) == 5


def test_the_onnx_metadata_records_the_opset_and_the_checkpoints_sha256_step_and_config(
    run: Path, run_onnx: Path, authors_pt: Path, authors_onnx: Path
) -> None:
    checkpoint = ckpt.resolve_checkpoint(run)
    state = ckpt.load(checkpoint)
    model = onnx.load(str(run_onnx))
    assert [entry.version for entry in model.opset_import if entry.domain in ("", "ai.onnx")] == [OPSET]
    metadata = {entry.key: entry.value for entry in model.metadata_props}
    assert metadata["format"] == FORMAT and metadata["opset"] == str(OPSET) and metadata["image_size"] == "dynamic"
    assert metadata["source_sha256"] == sha256_file(checkpoint) and json.loads(metadata["step"]) == state["step"] == 2
    assert json.loads(metadata["config"]) == json.loads(json.dumps(state["config"]))
    assert json.loads(metadata["dataset_sha256"]) == state["dataset_sha256"]
    assert "dynamo=False" in metadata["exporter"]
    info = OnnxDepthModel.load(authors_onnx).info
    assert info.source_sha256 == sha256_file(authors_pt) and info.step is None
    assert info.source == ckpt.load(authors_pt)["source"] and info.trained_size == (320, 256)


def test_a_fixed_size_export_takes_its_size_only_and_predicts_the_torch_depth_at_it(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "fixed.onnx"
    assert train_cli(["export", str(run), str(out), "--image-size", "160x128"]) == 0
    assert "H and W fixed 160x128" in capsys.readouterr().out
    model = OnnxDepthModel.load(out)
    assert model.session.get_inputs()[0].shape == ["N", 3, 128, 160]
    frames = [cv2.resize(frame, (500, 375)) for frame in video_frames("nyu_1")[:2]]
    K_list = [default_intrinsics(500, 375)] * 2
    net, _, _ = model_file.load_depth_net(ckpt.resolve_checkpoint(run))
    expected = torch_depth(net, frames, K_list, network_size=(160, 128))  # the .pt model run at 160x128
    for depth, reference in zip(onnx_depth(model, frames, K_list), expected, strict=True):
        assert np.max(np.abs(depth - reference) / reference) <= PARITY
    with pytest.raises(
        OnnxModelError,
        match=r"fixed.onnx: a fixed-size model \(exported with --image-size 160x128\) "
        "cannot take 320x256 images",
    ):
        model.disparity(np.zeros((1, 3, 256, 320), np.float32), np.eye(3, dtype=np.float32)[None])


def test_a_dynamic_export_refuses_a_size_that_is_not_a_multiple_of_32(run_onnx: Path) -> None:
    model = OnnxDepthModel.load(run_onnx)
    with pytest.raises(
        OnnxModelError,
        match=r"model.onnx: cannot take images of 300x256: each side must be a "
        "multiple of 32 and at least 64",
    ):
        model.disparity(np.zeros((1, 3, 256, 300), np.float32), np.eye(3, dtype=np.float32)[None])


@pytest.mark.parametrize(
    "size, prog, message",
    [
        ("300x256", "indoor-train export", "--image-size 300x256: each side must be a multiple of 32"),
        ("32x32", "indoor-train export", "--image-size 32x32: each side must be a multiple of 32 and at least 64"),
        ("big", "indoor-train", "argument --image-size: expected WxH, got 'big' (see indoor-train export --help)"),
    ],
)
def test_export_refuses_an_image_size_the_networks_cannot_take_in_one_line(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture, size: str, prog: str, message: str
) -> None:
    assert train_cli(["export", str(run), str(tmp_path / "model.onnx"), "--image-size", size]) == 1
    assert message in one_error_line(capsys, prog)
    assert not (tmp_path / "model.onnx").exists()


def test_the_export_format_follows_the_suffix_or_format_and_refuses_contradictions(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    cases = [
        (["model.pt", "--format", "onnx"], "model.pt: --format onnx contradicts the suffix .pt"),
        (["model.onnx", "--format", "pt"], "model.onnx: --format pt contradicts the suffix .onnx"),
        (["model.pt", "--image-size", "160x128"], "--image-size 160x128: fixes the size of an ONNX graph only"),
    ]
    for words, message in cases:
        assert train_cli(["export", str(run), str(tmp_path / words[0]), *words[1:]]) == 1
        assert message in one_error_line(capsys, "indoor-train export")
    assert train_cli(["export", str(run), str(tmp_path), "--format", "onnx"]) == 1
    assert export_error_starts(
        capsys, f"{tmp_path}: is a folder; give the file to write, e.g. {tmp_path / 'model.onnx'}"
    )
    assert train_cli(["export", str(run), str(tmp_path / "model"), "--format", "onnx"]) == 0
    assert "note: indoor-predict takes a model for ONNX by its suffix: rename" in capsys.readouterr().out
    assert onnx.load(str(tmp_path / "model")).metadata_props[0].value == FORMAT
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


def test_export_to_onnx_writes_the_same_content_again_and_refuses_other_content_unless_force(
    run: Path, run_onnx: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "model.onnx"
    out.write_bytes(run_onnx.read_bytes())
    assert train_cli(["export", str(run), str(out)]) == 0 and sha256_file(out) == sha256_file(run_onnx)
    capsys.readouterr()
    assert train_cli(["export", str(run), str(out), "--image-size", "128x128"]) == 1
    assert export_error_starts(capsys, f"{out}: already exists with other content (sha256 ")
    assert sha256_file(out) == sha256_file(run_onnx)
    assert train_cli(["export", str(run), str(out), "--image-size", "128x128", "--force"]) == 0
    assert f"replacing {out}, which held other content (--force)" in capsys.readouterr().out
    assert OnnxDepthModel.load(out).info.image_size == (128, 128)


def test_without_the_onnx_extra_export_and_predict_say_what_to_install(
    run: Path,
    run_onnx: Path,
    inputs: list[Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture,
) -> None:
    monkeypatch.setitem(sys.modules, "onnx", None)  # `import onnx` raises ImportError
    out = tmp_path / "model.onnx"
    assert train_cli(["export", str(run), str(out)]) == 1
    err = one_error_line(capsys, "indoor-train export")
    assert err.startswith(f"{out}: writing an ONNX model needs the onnx package: ") and INSTALL in err
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    assert predict_cli([str(run_onnx), *map(str, inputs), "--out", str(tmp_path / "depth"), "--no-progress"]) == 1
    err = one_error_line(capsys, "indoor-predict")
    assert err.startswith(f"{run_onnx}: running an ONNX model needs onnxruntime: ") and INSTALL in err
    assert not out.exists() and not (tmp_path / "depth").exists()


def test_an_onnx_file_that_is_not_ours_or_not_onnx_or_a_cuda_device_is_one_line_naming_it(
    run_onnx: Path, inputs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    graph = onnx.helper.make_graph(
        [onnx.helper.make_node("Identity", ["x"], ["y"])],
        "identity",
        [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])],
        [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])],
    )
    foreign, garbage = tmp_path / "foreign.onnx", tmp_path / "garbage.onnx"
    foreign.write_bytes(
        onnx.helper.make_model(
            graph, opset_imports=[onnx.helper.make_opsetid("", OPSET)], ir_version=8
        ).SerializeToString()
    )
    garbage.write_bytes(b"not a model" * 100)
    cases = [
        (
            foreign,
            [],
            f"{foreign}: not an indoordepth ONNX model (no '{FORMAT}' metadata); write one with "
            "indoor-train export RUN OUT.onnx",
        ),
        (garbage, [], f"{garbage}: not an ONNX model onnxruntime can load ("),
        (tmp_path / "missing.onnx", [], f"{tmp_path / 'missing.onnx'}: cannot read the ONNX model (No such file"),
        (run_onnx, ["--device", "cuda"], "--device cuda: an .onnx model runs on the CPU (onnxruntime)"),
    ]
    for model, options, message in cases:
        out = tmp_path / "depth"
        assert predict_cli([str(model), *map(str, inputs), "--out", str(out), "--no-progress", *options]) == 1
        assert one_error_line(capsys, "indoor-predict").startswith(message)
        assert not out.exists()
