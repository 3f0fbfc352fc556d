"""`indoor-predict` refuses inputs whose outputs would collide, and an --out it cannot create is one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb, write_video
from indoordepth.cli.predict import main
from indoordepth.inference.input_files import iter_inputs


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


def clip(path: Path, frames: int = 3) -> Path:
    """A small MJPG video of `frames` distinct frames, named <stem>_000000, … by predict."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_video(path, [np.roll(real_rgb((96, 64)), 8 * k, axis=1) for k in range(frames)])


def predict_error(model: Path, inputs: list[Path], out: Path, capsys: pytest.CaptureFixture, *options: str) -> str:
    """The one `indoor-predict: error:` line of a run that must fail, without its prefix."""
    assert main([str(model), *map(str, inputs), "--out", str(out), "--no-progress", *options]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("indoor-predict: error: "), err
    return err.removeprefix("indoor-predict: error: ")


def test_an_image_named_like_a_video_frame_is_refused_before_anything_is_written(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    video = clip(tmp_path / "in" / "clip.avi", frames=8)
    image = write_rgb(tmp_path / "in" / "clip_000000.png", real_rgb((96, 64)))
    out = tmp_path / "out"
    err = predict_error(model, [video, image], out, capsys)
    assert err == (
        f"{image} and frame 0 of {video} have the same output name 'clip_000000': their outputs would "
        "overwrite each other (rename one)"
    )
    assert not out.exists()


def test_a_folder_image_named_like_a_later_frame_of_a_video_given_first_is_refused(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    video = clip(tmp_path / "clip.avi")
    image = write_rgb(tmp_path / "photos" / "clip_000002.png", real_rgb((96, 64)))
    err = predict_error(model, [tmp_path / "photos", video], tmp_path / "out", capsys)
    assert err.startswith(f"{image} and frame 2 of {video} have the same output name 'clip_000002': ")
    assert not (tmp_path / "out").exists()


def test_two_videos_with_the_same_stem_are_refused_naming_both(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    first, second = clip(tmp_path / "day1" / "clip.avi"), clip(tmp_path / "day2" / "clip.avi")
    err = predict_error(model, [first, second], tmp_path / "out", capsys)
    assert err == (
        f"{second} and {first} have the same output name 'clip_<frame>': their outputs would "
        "overwrite each other (rename one)"
    )
    assert not (tmp_path / "out").exists()


def test_equal_stems_of_images_with_different_extensions_are_refused_naming_both(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    png = write_rgb(tmp_path / "a.png", real_rgb((96, 64)))
    jpg = write_rgb(tmp_path / "a.jpg", real_rgb((96, 64), "4"))
    err = predict_error(model, [png, jpg], tmp_path / "out", capsys)
    assert err == (
        f"{jpg} and {png} have the same output name 'a': their outputs would overwrite each other (rename one)"
    )


def test_names_that_no_frame_takes_are_accepted(tmp_path: Path) -> None:
    video = clip(tmp_path / "clip.avi")
    images = [
        write_rgb(tmp_path / f"{stem}.png", real_rgb((96, 64)))
        for stem in ("clip", "clip_000001", "clip_0000002", "clip_x_000000")
    ]
    names = [name for name, _ in iter_inputs([video, *images], every=2)]
    assert names == ["clip_000000", "clip_000002", "clip", "clip_000001", "clip_0000002", "clip_x_000000"]


def test_an_out_folder_under_a_file_is_one_line_naming_it(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    image = write_rgb(tmp_path / "a.png", real_rgb((96, 64)))
    (tmp_path / "notes.txt").write_text("a file where a folder belongs")
    out = tmp_path / "notes.txt" / "depth"
    assert predict_error(model, [image], out, capsys) == f"{out}: cannot write (Not a directory)"


@pytest.mark.parametrize(
    "value, named",
    [
        ("inf,500,320,240", "fx must be a finite number > 0, got inf"),
        ("500,0,320,240", "fy must be a finite number > 0, got 0"),
        ("500,500,nan,240", "cx must be a finite number, got nan"),
    ],
)
def test_intrinsics_that_are_not_a_camera_are_refused_naming_the_value(
    tmp_path: Path, capsys: pytest.CaptureFixture, value: str, named: str
) -> None:
    assert main(["model.pt", "x.png", "--out", str(tmp_path / "out"), f"--intrinsics={value}"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and named in err
    assert not (tmp_path / "out").exists()


def test_a_negative_intrinsics_value_without_equals_says_how_to_write_it(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(["model.pt", "x.png", "--out", str(tmp_path / "out"), "--intrinsics", "-500,500,320,240"]) == 1
    assert "a value that starts with '-' is written --option=VALUE" in capsys.readouterr().err


def test_a_truncated_image_is_skipped_and_listed_as_damaged_and_the_others_are_written(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    write_rgb(photos / "good.png", real_rgb((96, 64)))
    for name in ("cut_a.jpg", "cut_b.png"):  # a copy or download that stopped halfway
        data = write_rgb(tmp_path / name, real_rgb((96, 64), "4")).read_bytes()
        (photos / name).write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    assert main([str(model), str(photos), "--out", str(out), "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["good_depth.npy", "good_depth.png", "good_depth_vis.png"]
    printed = capsys.readouterr().out
    assert "skipped 2 input(s) that could not be decoded:" in printed
    assert (
        f"  {photos / 'cut_a.jpg'}: damaged image: the JPEG is cut short (no end-of-image marker after its image data)"
    ) in printed
    assert f"  {photos / 'cut_b.png'}: damaged image: the PNG is cut short (no IEND chunk at its end)" in printed
