"""indoor-predict: undecodable inputs are skipped and listed, the colour picture and its legend, the progress bar."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb, write_video
from indoordepth.cli.predict import main
from indoordepth.evaluate.outputs import render_row
from indoordepth.inference.output_files import LEGEND_HEIGHT, depth_picture
from indoordepth.pictures import colourise


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


@pytest.mark.slow
def test_an_undecodable_input_is_skipped_and_listed_and_the_others_are_written(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    write_rgb(photos / "a.png", real_rgb((160, 120)))
    (photos / "b.png").write_bytes(b"\x89PNG not really")
    write_rgb(photos / "c.jpg", real_rgb((160, 120), "4"))
    broken = tmp_path / "broken.avi"
    broken.write_bytes(b"garbage" * 100)
    out = tmp_path / "out"
    assert main([str(model), str(photos), str(broken), "--out", str(out), "--batch-size", "2", "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        f"{n}{s}" for n in "ac" for s in ("_depth.png", "_depth.npy", "_depth_vis.png")
    )
    printed = capsys.readouterr().out
    assert "2 image(s)" in printed and "skipped 2 input(s) that could not be decoded:" in printed
    assert f"  {photos / 'b.png'}: cannot decode the image (damaged, or not a PNG or JPEG file)" in printed
    assert f"  {broken}: cannot open the video" in printed
    assert main([str(model), str(photos / "b.png"), "--out", str(tmp_path / "none"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        f"indoor-predict: error: no input could be decoded: {photos / 'b.png'}: cannot decode the image "
        "(damaged, or not a PNG or JPEG file)"
    )


def test_the_colour_picture_spans_the_images_2nd_to_98th_percentile_near_dark_as_in_indoor_eval() -> None:
    depth = np.tile(np.linspace(1.0, 5.0, 200, dtype=np.float32), (100, 1))
    valid = np.ones(depth.shape, dtype=bool)
    valid[:, :10] = False  # 0 in the PNG: black
    picture = depth_picture(np.where(valid, depth, 0), valid)
    assert picture.shape == (100 + LEGEND_HEIGHT, 200, 3)
    near, far = np.percentile(depth[valid], [2, 98])
    np.testing.assert_array_equal(picture[:100], colourise(np.where(valid, depth, 0), valid, near, far))
    assert np.all(picture[:100, :10] == 0)
    dark, bright = colourise(np.array([[near, far]]), np.ones((1, 2), bool), near, far)[0]
    assert dark.sum() < bright.sum(), "near is dark, far bright"
    # indoor-eval's pictures colour the same depth the same way (a prediction equal to the ground truth).
    gt = np.zeros((480, 640), np.float32)
    gt[:, 100:300] = np.linspace(near, far, 200)[None]
    row = render_row(np.zeros((480, 640, 3), np.uint8), gt, gt, gt > 0, "x", 0.0)
    assert row[120, 320 + 52].sum() < row[120, 320 + 148].sum()
    # The legend strip runs from the near colour (left) to the far colour (right).
    legend = picture[100:]
    np.testing.assert_array_equal(legend[0, 0], dark)
    np.testing.assert_array_equal(legend[0, -1], bright)


@pytest.mark.slow
def test_the_picture_written_by_indoor_predict_uses_the_images_own_range(model: Path, tmp_path: Path) -> None:
    image = write_rgb(tmp_path / "room.png", real_rgb((200, 150)))
    out = tmp_path / "out"
    assert main([str(model), str(image), "--out", str(out), "--no-progress"]) == 0
    depth = np.load(out / "room_depth.npy")
    picture = cv2.cvtColor(cv2.imread(str(out / "room_depth_vis.png")), cv2.COLOR_BGR2RGB)
    valid = cv2.imread(str(out / "room_depth.png"), cv2.IMREAD_UNCHANGED) > 0
    near, far = np.percentile(depth[valid], [2, 98])
    np.testing.assert_array_equal(picture[:150], colourise(np.where(valid, depth, 0), valid, near, far))
    assert picture.shape[0] == 150 + LEGEND_HEIGHT


@pytest.mark.slow
def test_the_progress_bar_counts_down_to_a_known_total(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    for name in ("a", "b"):
        write_rgb(photos / f"{name}.png", real_rgb((160, 120)))
    video = write_video(tmp_path / "clip.avi", [np.roll(real_rgb((160, 120)), 8 * k, axis=1) for k in range(5)])
    assert main([str(model), str(photos), str(video), "--every", "2", "--out", str(tmp_path / "out")]) == 0
    bar = capsys.readouterr().err
    assert "5/5" in bar, bar  # 2 images + frames 0, 2, 4 of the video
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d", bar), "elapsed < remaining: the ETA"
