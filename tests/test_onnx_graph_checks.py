"""ONNX models that are not what they say, through `indoor-predict`: external data, a damaged copy, metadata
that disagrees with the graph, sizes out of bounds. Each is one line naming the file (exit 1), checked before
a depth is computed.

The models are tiny hand-built graphs with an exporter's metadata (no tracing): disparity = sigmoid of the
image's mean over its channels, plus a weight tensor (`BIAS`) large enough that flipping 4 KiB in the middle
of the file changes weights.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from onnx import TensorProto, helper

from helpers.frames import real_rgb, write_rgb
from indoordepth.cli.predict import main as predict_cli
from indoordepth.config import TrainConfig
from indoordepth.inference import model_size
from indoordepth.inference.onnx_format import CHECKSUM, DEPTH, DISPARITY, IMAGE, K_INV, ModelInfo, content_sha256

BIAS = 32768  # floats in the weight tensor: 128 KiB of the file


def metadata(image_size: tuple[int, int] | None = None, **config: object) -> dict[str, str]:
    """An exporter's metadata for a graph fixed at image_size (None: dynamic) of a run with TrainConfig.of(**config)."""
    return ModelInfo(
        image_size=image_size,
        config=TrainConfig.of(**config).to_dict(),
        source_sha256="cd" * 32,
        source_format="indoordepth-depth-model",
        step=1,
        dataset_sha256=["ab" * 32],
        source=None,
        package_version="0.1.0",
        git_commit="test",
        exporter="hand-built",
    ).to_metadata()


TAILS = {
    "transpose": [helper.make_node("Transpose", ["sigmoid"], ["one_channel"], perm=[0, 1, 3, 2])],
    "reshape": [
        helper.make_node("Shape", [IMAGE], ["image_shape"]),
        helper.make_node("Slice", ["image_shape", "zero", "one"], ["batch"]),
        helper.make_node("Concat", ["batch", "rest"], ["shape"], axis=0),
        helper.make_node("Reshape", ["sigmoid", "shape"], ["one_channel"]),
    ],
}


def write_model(
    path: Path,
    meta: dict[str, str],
    image_shape: Sequence[int | str] = ("N", 3, "H", "W"),
    names: tuple[str, str] = (IMAGE, K_INV),
    channels: int = 1,
    k_shape: Sequence[int | str] = ("N", 3, 3),
    external: str | None = None,
    checksum: bool = True,
    tail: str | None = None,
) -> Path:
    """A graph image, K_inv → depth, disparity (N, channels, H, W) = sigmoid(mean(image) + BIAS[0]), with `meta`
    and, unless not `checksum`, its content_sha256; `external`: BIAS is stored in that file (external data);
    `tail`: 'transpose' swaps H and W of the one channel, 'reshape' reshapes it to (N, 1, 7, -1) (a graph that gives
    another shape, or fails, when run)."""
    bias = np.zeros(BIAS, dtype=np.float32)
    weight = helper.make_tensor("bias", TensorProto.FLOAT, [BIAS], bias.tobytes(), raw=True)
    if external is not None:
        weight.ClearField("raw_data")
        weight.data_location = TensorProto.EXTERNAL
        for key, value in (("location", external), ("offset", "0"), ("length", str(4 * BIAS))):
            entry = weight.external_data.add()
            entry.key, entry.value = key, value
    nodes = [
        helper.make_node("ReduceMean", [names[0]], ["mean"], keepdims=1, axes=[1]),
        helper.make_node("Slice", ["bias", "zero", "one"], ["first"]),
        helper.make_node("Add", ["mean", "first"], ["shifted"]),
        helper.make_node("Sigmoid", ["shifted"], ["sigmoid" if tail else "one_channel"]),
        *TAILS.get(tail or "", []),
        helper.make_node("Concat", ["one_channel"] * channels, [DISPARITY], axis=1),
        helper.make_node("Reciprocal", [DISPARITY], [DEPTH]),
    ]
    out_shape = [image_shape[0], channels, *image_shape[2:]]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [
            helper.make_tensor_value_info(names[0], TensorProto.FLOAT, list(image_shape)),
            helper.make_tensor_value_info(names[1], TensorProto.FLOAT, list(k_shape)),
        ],
        [
            helper.make_tensor_value_info(DEPTH, TensorProto.FLOAT, out_shape),
            helper.make_tensor_value_info(DISPARITY, TensorProto.FLOAT, out_shape),
        ],
        [
            weight,
            helper.make_tensor("zero", TensorProto.INT64, [1], [0]),
            helper.make_tensor("one", TensorProto.INT64, [1], [1]),
            helper.make_tensor("rest", TensorProto.INT64, [3], [1, 7, -1]),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    if checksum:
        entry = model.metadata_props.add()
        entry.key, entry.value = CHECKSUM, content_sha256(model.SerializeToString())
    path.write_bytes(model.SerializeToString())
    return path


@pytest.fixture
def photo(tmp_path: Path) -> Path:
    return write_rgb(tmp_path / "photos" / "a.png", real_rgb((160, 120)))


def predict(capsys: pytest.CaptureFixture, model: Path, photo: Path, *extra: str) -> tuple[int, str]:
    """(exit status, stderr) of indoor-predict MODEL PHOTO --out PHOTO's folder/../depth."""
    code = predict_cli([str(model), str(photo), "--out", str(photo.parent.parent / "depth"), "--no-progress", *extra])
    return code, capsys.readouterr().err.strip()


def refusal(capsys: pytest.CaptureFixture, model: Path, photo: Path, *extra: str) -> str:
    """The one-line error of an indoor-predict that must refuse `model`, with nothing written."""
    code, err = predict(capsys, model, photo, *extra)
    assert code == 1 and "\n" not in err and err.startswith(f"indoor-predict: error: {model}: "), err
    assert not any((photo.parent.parent / "depth").glob("*"))  # nothing written
    return err


def test_a_hand_built_model_with_consistent_metadata_predicts(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    """The baseline the refusals below depart from: the tiny graph is a model predict runs."""
    code, err = predict(capsys, write_model(tmp_path / "m.onnx", metadata()), photo)
    assert code == 0 and err == ""
    assert (tmp_path / "depth" / "a_depth.npy").is_file()


@pytest.mark.parametrize("where", ["cwd", "beside the model"])
def test_a_model_whose_weights_are_external_data_is_refused_and_the_file_is_never_read(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    models = tmp_path / "models"
    models.mkdir()
    folder = tmp_path if where == "cwd" else models
    (folder / "secret_in_cwd.txt").write_bytes(b"password=hunter2 " * (BIAS // 4))
    monkeypatch.chdir(tmp_path)
    model = write_model(models / "m.onnx", metadata(), external="secret_in_cwd.txt")
    assert "external data" in refusal(capsys, model, photo)


def flip_middle(path: Path, count: int = 4096) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes(b ^ 0xFF for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def test_a_model_with_4_kib_of_flipped_bits_is_refused_as_damaged(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    model = write_model(tmp_path / "m.onnx", metadata())
    flip_middle(model)
    assert "damaged" in refusal(capsys, model, photo)


def test_a_model_exported_before_checksums_existed_predicts_with_a_note(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    code, err = predict(capsys, write_model(tmp_path / "m.onnx", metadata(), checksum=False), photo)
    assert code == 0 and err.startswith(f"note: {tmp_path / 'm.onnx'}: exported before") and "\n" not in err


GRAPH_DISAGREES = {
    "fixed graph, metadata another size": (
        dict(meta=metadata((128, 64)), image_shape=("N", 3, 64, 64)),
        "takes 64x64 images only, its metadata's image_size is 128x64",
    ),
    "fixed graph, metadata dynamic": (
        dict(meta=metadata(), image_shape=("N", 3, 64, 64)),
        "takes 64x64 images only, its metadata's image_size is dynamic",
    ),
    "inputs named otherwise": (dict(meta=metadata(), names=("input", "intrinsics")), "inputs are"),
    "disparity of two channels": (dict(meta=metadata(), channels=2), "'disparity' has shape (N, 2, H, W)"),
    "a fixed batch": (dict(meta=metadata(), image_shape=(1, 3, "H", "W")), "fixed batch of 1"),
    "K_inv of another shape": (dict(meta=metadata(), k_shape=("N", 4, 4)), "'K_inv' has shape (N, 4, 4)"),
    "one side fixed": (dict(meta=metadata(), image_shape=("N", 3, 64, "W")), "one side fixed"),
}


@pytest.mark.parametrize("case", GRAPH_DISAGREES)
def test_a_model_whose_graph_disagrees_with_its_metadata_or_with_predict_is_one_line_saying_what(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, case: str
) -> None:
    kwargs, expected = GRAPH_DISAGREES[case]
    meta = kwargs.pop("meta")
    model = write_model(tmp_path / "m.onnx", meta, **kwargs)  # type: ignore[arg-type]
    assert expected in refusal(capsys, model, photo)


def edited(meta: dict[str, str], section: str, **values: object) -> dict[str, str]:
    config = json.loads(meta["config"])
    config[section] |= values
    return meta | {"config": json.dumps(config)}


SIZE_OUT_OF_BOUNDS = {
    "trained at 8000x8000": edited(metadata(), "data", image_width=8000, image_height=8000),
    "fixed at 8000x8000": metadata() | {"image_size": "8000x8000"},
    "trained at 0x256": edited(metadata(), "data", image_width=0),
    "trained at an infinite size": metadata()
    | {"config": metadata()["config"].replace('"image_width": 320', '"image_width": Infinity')},
}


@pytest.mark.parametrize("case", SIZE_OUT_OF_BOUNDS)
def test_a_size_out_of_bounds_in_the_metadata_is_refused_before_anything_is_allocated(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, case: str
) -> None:
    model = write_model(tmp_path / "m.onnx", SIZE_OUT_OF_BOUNDS[case])
    err = refusal(capsys, model, photo)
    assert "out of bounds" in err or "damaged" in err


def test_metadata_without_the_networks_depth_is_one_line_not_a_keyerror(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    meta = metadata()
    config = json.loads(meta["config"])
    del config["model"]["num_layers"]
    model = write_model(tmp_path / "m.onnx", meta | {"config": json.dumps(config)})
    assert "metadata is damaged" in refusal(capsys, model, photo)


def test_a_batch_that_would_not_fit_the_free_memory_is_refused_before_the_first_forward_pass(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(model_size, "available_memory", lambda: 2**30)
    model = write_model(tmp_path / "m.onnx", metadata((1024, 1024)), image_shape=("N", 3, 1024, 1024))
    err = refusal(capsys, model, photo, "--batch-size", "8")
    assert "needs about 8.0 GiB, this machine has 1.0 GiB free" in err


def test_bytes_that_are_not_a_protobuf_message_are_one_line(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    model = write_model(tmp_path / "m.onnx", metadata())
    model.write_bytes(model.read_bytes()[:-7])  # cut inside the metadata
    assert "not an ONNX model" in refusal(capsys, model, photo)


@pytest.mark.parametrize(
    ("tail", "expected"),
    [
        ("reshape", "onnxruntime failed on 320x256 images"),
        ("transpose", "gave a disparity of shape (1, 1, 320, 256) for images of shape (1, 3, 256, 320)"),
    ],
)
def test_a_graph_that_fails_or_gives_another_shape_when_run_is_one_line(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, tail: str, expected: str
) -> None:
    model = write_model(tmp_path / "m.onnx", metadata(), tail=tail)
    assert expected in refusal(capsys, model, photo)


@pytest.mark.parametrize("kind", ["a link to /dev/zero", "a FIFO", "a 3 GiB sparse file"])
def test_a_model_path_that_is_not_a_regular_file_of_onnx_size_is_refused_without_reading_it(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, kind: str
) -> None:
    model = tmp_path / "m.onnx"
    if kind == "a link to /dev/zero":
        model.symlink_to("/dev/zero")
    elif kind == "a FIFO":
        os.mkfifo(model)
    else:
        with open(model, "wb") as f:
            f.truncate(3 * 2**30)
    err = refusal(capsys, model, photo)
    assert ("not a regular file" if kind != "a 3 GiB sparse file" else "larger than 2 GiB") in err


def test_an_empty_onnx_file_is_one_line(tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "m.onnx").write_bytes(b"")
    assert "not an ONNX model onnxruntime can load" in refusal(capsys, tmp_path / "m.onnx", photo)
