"""Every HDF5 file the tools open holds its data itself, in the layout they wrote: shards (verify, preview,
indoor-train) and test sets (indoor-eval) whose datasets point elsewhere, or are crafted, are one line."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.pipeline.testset_reader import TestSet, TestSetError

SHARD = "shards/train-00000.h5"
SECRET = b"root:x:0:0:secret\n" * 4096  # stands for /etc/passwd: a file outside the shard
Edit = Callable[[h5py.File, Path], None]


def one_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    """The command's stderr, checked to be exactly one `<prog>: error:` line."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def tampered_shards(tiny_shards: Path, tmp_path: Path, edit: Edit) -> Path:
    """A copy of the tiny shards whose shard `edit` changed, its manifest re-hashed to match (as an
    attacker would): verify's checksums hold, so only the check of the file's contents can refuse it."""
    out = tmp_path / "shards"
    shutil.copytree(tiny_shards, out)
    with h5py.File(out / SHARD, "r+") as f:
        edit(f, tmp_path)
    manifest = json.loads((out / "manifest.json").read_text())
    entry = manifest["shards"][0]
    entry["bytes"] = (out / SHARD).stat().st_size
    entry["sha256"] = hashlib.sha256((out / SHARD).read_bytes()).hexdigest()
    manifest["totals"]["bytes"] = entry["bytes"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def secret_file(folder: Path) -> Path:
    path = folder / "secret.txt"
    path.write_bytes(SECRET)
    return path


def external_storage(name: str) -> Edit:
    """Dataset `name` replaced by one of its shape whose raw bytes are those of a file outside."""

    def edit(f: h5py.File, outside: Path) -> None:
        shape, dtype = f[name].shape, f[name].dtype
        del f[name]
        f.create_dataset(name, shape=shape, dtype=dtype, external=[(str(secret_file(outside)), 0, h5py.h5f.UNLIMITED)])

    return edit


def external_link(name: str) -> Edit:
    """Dataset `name` moved to another HDF5 file, an external link to it in its place."""

    def edit(f: h5py.File, outside: Path) -> None:
        with h5py.File(outside / "elsewhere.h5", "w") as other:
            other[name] = f[name][()]
        del f[name]
        f[name] = h5py.ExternalLink(str(outside / "elsewhere.h5"), f"/{name}")

    return edit


def virtual(name: str) -> Edit:
    """Dataset `name` moved to another HDF5 file, a virtual dataset mapping it in its place."""

    def edit(f: h5py.File, outside: Path) -> None:
        with h5py.File(outside / "elsewhere.h5", "w") as other:
            other[name] = f[name][()]
        layout = h5py.VirtualLayout(shape=f[name].shape, dtype=f[name].dtype)
        layout[:] = h5py.VirtualSource(str(outside / "elsewhere.h5"), name, shape=f[name].shape)
        del f[name]
        f.create_virtual_dataset(name, layout)

    return edit


def soft_link(name: str) -> Edit:
    def edit(f: h5py.File, outside: Path) -> None:
        f[f"{name}_data"] = f[name]
        del f[name]
        f[name] = h5py.SoftLink(f"/{name}_data")

    return edit


POINTING_ELSEWHERE = {
    "external storage": (external_storage, "keeps its data in an external file"),
    "external link": (external_link, "is an HDF5 external link"),
    "virtual dataset": (virtual, "is a virtual dataset"),
    "soft link": (soft_link, "is a soft link"),
}


@pytest.mark.parametrize("command", ["verify", "preview"])
@pytest.mark.parametrize("kind", POINTING_ELSEWHERE)
def test_a_shard_whose_frames_point_outside_the_file_is_refused_by_verify_and_preview(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str, kind: str
) -> None:
    make, words = POINTING_ELSEWHERE[kind]
    shards = tampered_shards(tiny_shards, tmp_path, make("frames"))
    extra = ["--out", str(tmp_path / "p.png")] if command == "preview" else []
    assert prep_cli([command, str(shards), *extra]) == 1
    err = one_line(capsys, f"indoor-prep {command}")
    assert err.startswith(f"{shards / SHARD}: ") and words in err and "'frames'" in err
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize("verify", [True, False])
def test_a_shard_whose_frames_are_another_files_bytes_is_refused_by_indoor_train(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, verify: bool
) -> None:
    shards = tampered_shards(tiny_shards, tmp_path, external_storage("frames"))
    options = ["--max-steps", "1", "--image-size", "64x64", "--batch-size", "2", "--device", "cpu", "--no-progress"]
    no_verify = [] if verify else ["--no-verify-shards"]
    assert train_cli([str(shards), "--run", str(tmp_path / "run"), *options, *no_verify]) == 1
    err = one_line(capsys, "indoor-train")
    assert f"{shards / SHARD}: dataset 'frames' keeps its data in an external file ({tmp_path / 'secret.txt'})" in err


def broken_layout(change: Callable[[h5py.File], None]) -> Edit:
    def edit(f: h5py.File, outside: Path) -> None:
        change(f)

    return edit


def replace(f: h5py.File, name: str, data: np.ndarray) -> None:
    del f[name]
    f[name] = data


def changed_rows(name: str, row: int, column: int, value: float) -> Callable[[h5py.File], None]:
    def change(f: h5py.File) -> None:
        data = f[name][()]
        data[row, column] = value
        replace(f, name, data)

    return change


CRAFTED_SHARDS: dict[str, tuple[Callable[[h5py.File], None], str]] = {
    "a group for lines": (lambda f: (f.__delitem__("lines"), f.create_group("lines")), "'lines' is a group"),
    "an extra group": (lambda f: f.create_group("extra").create_group("loop"), "'extra' is a group"),
    "small frames": (
        lambda f: replace(f, "frames", np.zeros((f["frames"].shape[0], 16, 20, 3), np.uint8)),
        "dataset 'frames' is uint8 (12, 16, 20, 3), expected uint8 (12, 256, 320, 3)",
    ),
    "float frames": (
        lambda f: replace(f, "frames", f["frames"][()].astype(np.float64)),
        "dataset 'frames' is float64",
    ),
    "two columns of samples": (
        lambda f: replace(f, "samples", f["samples"][()][:, :2]),
        "dataset 'samples' is int32 (8, 2), expected int (8, 3)",
    ),
    "numbers as frame names": (lambda f: replace(f, "frame_names", np.arange(12)), "dataset 'frame_names' is int64"),
    "a sample past the frames": (changed_rows("samples", 0, 0, 10**6), "'samples' indexes frames outside 0..11"),
    "a negative sample": (changed_rows("samples", 0, 1, -1), "'samples' indexes frames outside 0..11"),
    "NaN line endpoints": (changed_rows("lines", 0, 0, np.nan), "'lines' holds non-finite endpoints"),
    "line offsets past the lines": (
        lambda f: replace(f, "line_offsets", f["line_offsets"][()] * 1000),
        "'line_offsets' do not run from 0 to the",
    ),
    "a K of two numbers": (lambda f: f.attrs.__setitem__("K", np.zeros(2)), "attribute K is not a finite 3×3 matrix"),
    "a schema version in words": (lambda f: f.attrs.__setitem__("schema_version", "one"), "shard schema one"),
    "image size a scalar": (lambda f: f.attrs.__setitem__("image_size", 320), "image size 320, expected (320, 256)"),
}


@pytest.mark.parametrize("case", CRAFTED_SHARDS)
def test_a_shard_not_in_the_layout_it_was_written_in_is_refused_by_verify(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, case: str
) -> None:
    change, words = CRAFTED_SHARDS[case]
    shards = tampered_shards(tiny_shards, tmp_path, broken_layout(change))
    assert prep_cli(["verify", str(shards)]) == 1
    err = one_line(capsys, "indoor-prep verify")
    assert err.startswith(f"{shards / SHARD}: ") and words in err, err


def test_a_shard_with_a_sample_past_its_frames_is_refused_by_the_loader_unverified(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """The check is the reader's (training with --no-verify-shards reads the file too), not only verify's."""
    shards = tampered_shards(tiny_shards, tmp_path, broken_layout(changed_rows("samples", 0, 1, -1)))
    options = ["--max-steps", "1", "--image-size", "64x64", "--batch-size", "2", "--device", "cpu", "--no-progress"]
    assert train_cli([str(shards), "--run", str(tmp_path / "run"), "--no-verify-shards", *options]) == 1
    assert "'samples' indexes frames outside 0..11" in one_line(capsys, "indoor-train")


@pytest.fixture(scope="module")
def test_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A NYU test set of 2 images, with its manifest."""
    return make_nyu_testset(tmp_path_factory.mktemp("nyu"), count=3, test=(1, 2))[0]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


def crafted_test_set(test_set: Path, tmp_path: Path, edit: Edit) -> Path:
    """A copy of the test set changed by `edit`, without its manifest (nothing to compare it with)."""
    out = tmp_path / "crafted.h5"
    shutil.copy(test_set, out)
    with h5py.File(out, "r+") as f:
        edit(f, tmp_path)
    return out


@pytest.mark.parametrize("dataset", ["images", "depths"])
@pytest.mark.parametrize("kind", POINTING_ELSEWHERE)
def test_a_test_set_whose_data_points_outside_the_file_is_refused_by_indoor_eval(
    test_set: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture, kind: str, dataset: str
) -> None:
    make, words = POINTING_ELSEWHERE[kind]
    crafted = crafted_test_set(test_set, tmp_path, make(dataset))
    out = tmp_path / "eval"
    assert eval_cli([str(model), str(crafted), "--out", str(out), "--save-vis", "2", "--no-progress"]) == 1
    err = one_line(capsys, "indoor-eval")
    assert err.startswith(f"{crafted}: ") and words in err and f"'{dataset}'" in err
    assert not out.exists()


def names(values: list[str] | np.ndarray) -> Edit:
    def edit(f: h5py.File, outside: Path) -> None:
        del f["names"]
        data = np.array(values, dtype=object) if isinstance(values, list) else values
        f.create_dataset("names", data=data, dtype=h5py.string_dtype() if isinstance(values, list) else None)

    return edit


def layout(change: Callable[[h5py.File], None]) -> Edit:
    def edit(f: h5py.File, outside: Path) -> None:
        change(f)

    return edit


def no_image(f: h5py.File) -> None:
    for name in ("images", "depths", "indices"):
        replace(f, name, f[name][()][:0])
    replace(f, "names", np.array([], dtype=h5py.string_dtype()))


CRAFTED_TEST_SETS: dict[str, tuple[Edit, str]] = {
    "empty names": (names(["", ""]), "2 image(s) without a name in 'names' (the first: image 0)"),
    "one blank name": (names(["nyu_labeled_1", "  "]), "1 image(s) without a name in 'names' (the first: image 1)"),
    "a repeated name": (names(["a", "a"]), "images 0 and 1 have the same name 'a' in 'names'"),
    "numbers as names": (names(np.arange(2)), "'names' holds int64 values, not the images' names (strings)"),
    "a group for names": (
        layout(lambda f: (f.__delitem__("names"), f.create_group("names"))),
        "'names' is a group; a test set holds datasets only",
    ),
    "float images": (
        layout(lambda f: replace(f, "images", f["images"][()].astype(np.float64))),
        "'images' holds float64 values, expected uint8",
    ),
    "depth in millimetres": (
        layout(lambda f: replace(f, "depths", (f["depths"][()] * 1000).astype(np.uint16))),
        "'depths' holds uint16 values, expected float (metres)",
    ),
    "indices in words": (
        layout(lambda f: replace(f, "indices", np.array(["a", "b"], dtype=h5py.string_dtype()))),
        "'indices' holds object values, expected integer",
    ),
    "two intrinsics": (
        layout(lambda f: f.attrs.__setitem__("intrinsics", np.array([1.0, 2.0]))),
        "attribute 'intrinsics' is not four finite numbers (fx, fy, cx, cy)",
    ),
    "intrinsics in words": (
        layout(lambda f: f.attrs.__setitem__("intrinsics", "abc")),
        "attribute 'intrinsics' is not four finite numbers",
    ),
    "NaN per-image K": (
        layout(lambda f: f.create_dataset("K", data=np.full((2, 3, 3), np.nan))),
        "'K' holds non-finite intrinsics (NaN or inf)",
    ),
    "no image": (layout(no_image), "holds no image"),
}


@pytest.mark.parametrize("case", CRAFTED_TEST_SETS)
def test_a_test_set_not_in_the_layout_build_testset_writes_is_refused_by_indoor_eval(
    test_set: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture, case: str
) -> None:
    edit, words = CRAFTED_TEST_SETS[case]
    crafted = crafted_test_set(test_set, tmp_path, edit)
    out = tmp_path / "eval"
    assert eval_cli([str(model), str(crafted), "--out", str(out), "--save-ply", "1", "--no-progress"]) == 1
    err = one_line(capsys, "indoor-eval")
    assert err.startswith(f"{crafted}: ") and words in err, err
    assert not out.exists()


def test_a_test_set_replaced_by_one_with_an_external_link_after_it_was_opened_is_refused(
    test_set: Path, tmp_path: Path
) -> None:
    """The test set is checked again when its data is read: a file swapped in between reads nothing outside."""
    path = tmp_path / "set.h5"
    shutil.copy(test_set, path)
    testset = TestSet(path)
    shutil.copy(crafted_test_set(test_set, tmp_path, external_storage("images")), path)
    with pytest.raises(TestSetError, match="keeps its data in an external file"):
        testset.image(0)


def truncated(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("command", ["verify", "preview"])
def test_a_truncated_shard_is_one_line_saying_so_without_hdf5s_buffer_addresses(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str
) -> None:
    size = (tiny_shards / SHARD).stat().st_size
    shards = tampered_shards(tiny_shards, tmp_path, lambda f, outside: None)
    truncated(shards / SHARD)
    manifest = json.loads((shards / "manifest.json").read_text())  # re-hashed, as a copy that lost its tail would be
    manifest["shards"][0].update(bytes=size // 2, sha256=hashlib.sha256((shards / SHARD).read_bytes()).hexdigest())
    manifest["totals"]["bytes"] = size // 2
    (shards / "manifest.json").write_text(json.dumps(manifest))
    extra = ["--out", str(tmp_path / "p.png")] if command == "preview" else []
    assert prep_cli([command, str(shards), *extra]) == 1
    assert one_line(capsys, f"indoor-prep {command}") == (
        f"{shards / SHARD}: a truncated HDF5 file ({size // 2} of its {size} bytes)"
    )


def test_a_truncated_test_set_is_one_line_saying_so(
    test_set: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    cut = tmp_path / "cut.h5"
    shutil.copy(test_set, cut)
    truncated(cut)
    assert eval_cli([str(model), str(cut), "--out", str(tmp_path / "eval"), "--no-progress"]) == 1
    size = test_set.stat().st_size
    assert one_line(capsys, "indoor-eval") == f"{cut}: a truncated HDF5 file ({size // 2} of its {size} bytes)"
