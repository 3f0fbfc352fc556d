"""Footage readers (`pipeline.sequences`), their frames' crop and K (`pipeline.sequence_frames`) and the
frame spacing (`pipeline.spacing`), unit by unit."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from helpers.frames import video_frames
from helpers.sequences import (
    SCANNET_COLOUR,
    SCANNET_COLOUR_K,
    SCANNET_DEPTH,
    SCANNET_DEPTH_K,
    TUM_DISTORTION,
    TUM_K,
    plane_depth,
    real_frames,
    tum_entries,
    write_camera_txt,
    write_frames,
    write_png,
    write_seven_scenes,
    write_tum,
    write_tum_list,
)
from indoordepth.pipeline.processing import static_samples
from indoordepth.pipeline.rawio import RawDataError
from indoordepth.pipeline.sequence_frames import (
    aspect_window,
    check_depth_png,
    depth_on_colour,
    native_rgbd,
    window_intrinsics,
)
from indoordepth.pipeline.sequences import (
    Camera,
    CameraOptions,
    associate,
    assumed_camera,
    find_sequences,
    given_camera,
    list_sequence,
    read_intrinsics,
    read_timestamp_list,
    resolve_camera,
)
from indoordepth.pipeline.spacing import (
    AUTO_CANDIDATES,
    MOTION_SIZE,
    REFERENCE_MOTION_PX,
    choose_offset,
    frames_of,
    grey_difference,
    image_motion,
    motion_image,
    parse_offset,
    parse_spacing,
    static_image,
)

# ------------------------------------------------------------------------------ TUM association


def test_tum_pairs_closest_timestamps_first_not_in_time_order() -> None:
    # Depth 0.008 is 8 ms from colour 0.000 but 2 ms from colour 0.010: the closer pair wins.
    assert associate([0.000, 0.010], [0.008], 0.02) == [(1, 0)]


def test_tum_pairs_each_depth_frame_once() -> None:
    pairs = associate([0.000, 0.001, 0.002], [0.001], 0.02)
    assert pairs == [(1, 0)]
    rgb = [0.0, 0.033, 0.066, 0.099]
    depth = [0.001, 0.034, 0.036, 0.067, 0.101]
    pairs = associate(rgb, depth, 0.02)
    assert pairs == [(0, 0), (1, 1), (2, 3), (3, 4)]
    assert len({j for _, j in pairs}) == len(pairs) and len({i for i, _ in pairs}) == len(pairs)


def test_tum_pairs_only_within_the_time_bound() -> None:
    assert associate([0.0, 1.0], [0.019, 1.021], 0.02) == [(0, 0)]
    assert associate([0.0], [0.05], 0.02) == []
    assert associate([0.0], [0.05], 0.1) == [(0, 0)]
    assert associate([], [0.0], 0.02) == [] and associate([0.0], [], 0.02) == []


def test_tum_pairs_come_sorted_by_colour_frame() -> None:
    rgb = list(np.arange(20) / 30.0)
    depth = list(np.arange(20) / 30.0 + 0.004)[::-1][::-1]
    assert associate(rgb, depth, 0.02) == [(i, i) for i in range(20)]


def test_tum_listing_reports_colour_frames_without_depth(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    depth = tum_entries(folder, "depth.txt")
    write_tum_list(folder, "depth.txt", [depth[0], depth[1], depth[3]])  # frames 2, 4, 5 lose their depth
    listing = list_sequence("tum", folder, tmp_path, CameraOptions())
    assert [f.rgb.name for f in listing.frames] == [Path(e[1]).name for e in tum_entries(folder)[:2]] + [
        Path(tum_entries(folder)[3][1]).name
    ]
    assert [f.depth.name for f in listing.frames if f.depth] == [
        Path(e[1]).name for e in (depth[0], depth[1], depth[3])
    ]
    assert any("3 of 6 colour frames have no depth frame within 0.02 s" in note for note in listing.notes)


def test_tum_listing_without_any_pair_names_the_depth_list(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq", 3)
    write_tum_list(folder, "depth.txt", [(f"{float(t) + 0.5:.6f}", f) for t, f in tum_entries(folder, "depth.txt")])
    with pytest.raises(RawDataError) as caught:
        list_sequence("tum", folder, tmp_path, CameraOptions())
    assert caught.value.path == folder / "depth.txt" and "no depth frame is within 0.02 s" in caught.value.reason
    listing = list_sequence("tum", folder, tmp_path, CameraOptions(max_time_difference=0.6))
    assert len(listing.frames) == 3


def test_tum_listing_uses_its_intrinsics_file_with_distortion(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    listing = list_sequence("tum", folder, tmp_path, CameraOptions())
    assert (listing.camera.fx, listing.camera.fy, listing.camera.cx, listing.camera.cy) == TUM_K
    assert listing.camera.distortion == TUM_DISTORTION
    assert listing.camera.origin == "intrinsics.txt" and listing.warnings == []  # the name: no path in the shards
    assert listing.depth_per_m == 5000.0 and len(listing.frames) == 6
    stamps = [f.timestamp for f in listing.frames]
    assert stamps == sorted(stamps) and stamps[0] == pytest.approx(1305031229.528748)


def test_tum_listing_records_a_listed_file_that_is_missing(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    missing = folder / tum_entries(folder)[2][1]
    missing.unlink()
    listing = list_sequence("tum", folder, tmp_path, CameraOptions())
    assert len(listing.frames) == 5
    assert listing.problems == [(missing, "listed but missing (not a file)")]


def test_undistorted_tum_depth_is_in_metres_on_the_colour_image(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq", n_frames=1)
    listing = list_sequence("tum", folder, tmp_path, CameraOptions())
    raw = cv2.imread(str(listing.frames[0].depth), cv2.IMREAD_UNCHANGED)
    rgb, depth, K = native_rgbd(listing, listing.frames[0])
    assert rgb.shape == (480, 640, 3) and depth is not None and depth.shape == (480, 640)
    np.testing.assert_allclose(K, Camera(*TUM_K, 640, 480).matrix())
    # Undistortion keeps K: the principal point's pixel stays put, the depth there is raw / 5000.
    v, u = round(TUM_K[3]), round(TUM_K[2])
    window = raw[v - 1 : v + 2, u - 1 : u + 2].astype(np.float64) / 5000.0
    assert window.min() - 1e-6 <= depth[v, u] <= window.max() + 1e-6
    valid = depth[depth > 0]
    assert 0.3 < np.median(valid) < 6.0 and abs(np.median(valid) - np.median(raw[raw > 0]) / 5000.0) < 0.1


# ------------------------------------------------------------------------------ TUM list files


def test_out_of_order_timestamp_list_names_the_file_and_line(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    entries = tum_entries(folder)
    entries[2], entries[3] = entries[3], entries[2]
    path = write_tum_list(folder, "rgb.txt", entries)
    with pytest.raises(RawDataError) as caught:
        read_timestamp_list(path)
    assert caught.value.path == path
    assert "line 7:" in caught.value.reason and "not after the previous one" in caught.value.reason
    assert len(str(caught.value).splitlines()) == 1
    with pytest.raises(RawDataError, match="line 7"):
        list_sequence("tum", folder, tmp_path, CameraOptions())


def test_repeated_timestamp_is_out_of_order(tmp_path: Path) -> None:
    path = tmp_path / "rgb.txt"
    path.write_text("1.0 rgb/a.png\n1.0 rgb/b.png\n")
    with pytest.raises(RawDataError, match="line 2: timestamp 1.0 is not after"):
        read_timestamp_list(path)


def test_malformed_timestamp_line_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "depth.txt"
    path.write_text("# comment\n\n1.0 depth/a.png\nabc depth/b.png\n")
    with pytest.raises(RawDataError, match="line 4: expected 'timestamp filename'"):
        read_timestamp_list(path)
    path.write_text("1.0\n")
    with pytest.raises(RawDataError, match="line 1"):
        read_timestamp_list(path)
    path.write_text("# header\n1.0 a.png\n2.5 b.png extra\n")
    assert read_timestamp_list(path) == [(1.0, "a.png"), (2.5, "b.png")]


def test_missing_list_file_names_it(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    (folder / "rgb.txt").unlink()
    with pytest.raises(RawDataError) as caught:
        list_sequence("tum", folder, tmp_path, CameraOptions())
    assert caught.value.path == folder / "rgb.txt" and "no such list file" in caught.value.reason


def test_tum_without_depth_list_lists_colour_only(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    (folder / "depth.txt").unlink()
    listing = list_sequence("tum", folder, tmp_path, CameraOptions())
    assert len(listing.frames) == 6 and not listing.has_depth
    assert "no depth.txt: colour frames only" in listing.notes


# ------------------------------------------------------------------------------ intrinsics


@pytest.mark.parametrize("form", ["values", "3x3", "4x4", "keys"])
def test_intrinsics_file_formats_give_the_same_camera(tmp_path: Path, form: str) -> None:
    path = write_camera_txt(tmp_path / "K.txt", (500.5, 501.25, 320.0, 241.5), form)
    values, distortion = read_intrinsics(path)
    assert values == pytest.approx((500.5, 501.25, 320.0, 241.5)) and distortion == ()


def test_intrinsics_file_with_tum_keys_reads_distortion_and_ignores_other_keys(tmp_path: Path) -> None:
    path = tmp_path / "intrinsics.txt"
    path.write_text(
        "# fr1\nfx 517.3\nfy 516.5  # focal\ncx 318.6\ncy 255.3\nd 0.2624 -0.9531 -0.0054 0.0026 1.1633\n"
        "depth_scale 5000.0\nwidth 640\n"
    )
    assert read_intrinsics(path) == (TUM_K, TUM_DISTORTION)
    path.write_text("fx 1\nfy 2\ncx 3\ncy 4\ndistortion 0.1 0.2 0 0\n")
    assert read_intrinsics(path) == ((1.0, 2.0, 3.0, 4.0), (0.1, 0.2, 0.0, 0.0))


def test_intrinsics_file_with_a_space_separated_row_and_comments(tmp_path: Path) -> None:
    path = tmp_path / "K.txt"
    path.write_text("# fx fy cx cy\n585 585 320 240\n")
    assert read_intrinsics(path) == ((585.0, 585.0, 320.0, 240.0), ())
    path.write_text("5.85e+02 0 3.2e+02\n0 5.85e+02 2.4e+02\n0 0 1\n")  # 7-Scenes' camera-intrinsics.txt
    assert read_intrinsics(path) == ((585.0, 585.0, 320.0, 240.0), ())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("500,500,320\n", "expected fx,fy,cx,cy, a 3×3 or 4×4 matrix, got 3 numbers"),
        ("fx 500\nfy 500\ncx 320\n", "needs fx, fy, cx and cy lines"),
        ("fx 5\nfy 5\ncx 3\ncy 2\nd 0.1 0.2\n", "distortion needs 4, 5 or 8 coefficients, got 2"),
        ("0,500,320,240\n", "focal lengths must be > 0"),
        ("500 500 three 240\n", "expected numbers"),
        ("500 nan 320 240\n", "not finite"),
    ],
)
def test_bad_intrinsics_file_names_it(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "K.txt"
    path.write_text(text)
    with pytest.raises(RawDataError) as caught:
        read_intrinsics(path)
    assert caught.value.path == path and message in caught.value.reason


def test_missing_intrinsics_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="cannot read intrinsics"):
        read_intrinsics(tmp_path / "none.txt")


def test_intrinsics_option_takes_values_or_a_file(tmp_path: Path) -> None:
    camera = given_camera(CameraOptions(intrinsics="500,501,320.5,240"), 640, 480)
    assert camera is not None
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height) == (500, 501, 320.5, 240, 640, 480)
    assert camera.distortion == () and camera.origin == "--intrinsics 500,501,320.5,240"
    spaced = given_camera(CameraOptions(intrinsics="500 501 320.5 240"), 640, 480)
    assert spaced is not None and spaced.matrix().tolist() == camera.matrix().tolist()
    path = tmp_path / "cam.txt"
    path.write_text("fx 517.3\nfy 516.5\ncx 318.6\ncy 255.3\nd 0.2624 -0.9531 -0.0054 0.0026 1.1633\n")
    from_file = given_camera(CameraOptions(intrinsics=str(path)), 640, 480)
    assert (
        from_file is not None and from_file.distortion == TUM_DISTORTION and from_file.origin == "--intrinsics cam.txt"
    )
    assert given_camera(CameraOptions(), 640, 480) is None


@pytest.mark.parametrize("text", ["500,500,320", "500,500,320,240,1", "none.txt", "0,500,320,240"])
def test_bad_intrinsics_option_is_one_error_naming_the_option(text: str) -> None:
    with pytest.raises(RawDataError) as caught:
        given_camera(CameraOptions(intrinsics=text), 640, 480)
    assert str(caught.value.path) == "--intrinsics" and len(str(caught.value).splitlines()) == 1


def test_intrinsics_option_overrides_the_sequence_file(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "seq")
    listing = list_sequence("tum", folder, tmp_path, CameraOptions(intrinsics="600,600,320,240"))
    assert (listing.camera.fx, listing.camera.cx, listing.camera.distortion) == (600.0, 320.0, ())


def test_assumed_camera_has_the_field_of_view_and_says_so() -> None:
    camera, warning = assumed_camera(640, 480, 60.0)
    assert camera.fx == camera.fy == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    assert (camera.cx, camera.cy, camera.width, camera.height, camera.distortion) == (320.0, 240.0, 640, 480, ())
    assert "60° horizontal field of view" in warning and "--intrinsics" in warning and "554.3" in warning
    wide, _ = assumed_camera(640, 480, 90.0)
    assert wide.fx == pytest.approx(320.0)
    camera, warnings = resolve_camera(CameraOptions(field_of_view=90.0), [], 640, 480)
    assert camera.fx == pytest.approx(320.0) and len(warnings) == 1 and "90°" in warnings[0]


def test_field_of_view_option_is_checked() -> None:
    with pytest.raises(ValueError, match="field of view"):
        CameraOptions(field_of_view=0.0)
    with pytest.raises(ValueError, match="max time difference"):
        CameraOptions(max_time_difference=0.0)
    with pytest.raises(ValueError, match="fps"):
        CameraOptions(fps=0.0)


def test_frames_without_intrinsics_get_the_assumed_camera_and_one_warning(tmp_path: Path) -> None:
    folder = write_frames(tmp_path / "walk", 3)
    listing = list_sequence("frames", folder, tmp_path, CameraOptions(fps=10.0))
    assert listing.camera.origin.startswith("assumed: 60°") and len(listing.warnings) == 1
    assert [f.timestamp for f in listing.frames] == pytest.approx([0.0, 0.1, 0.2])
    write_camera_txt(folder / "intrinsics.txt", (400.0, 400.0, 320.0, 240.0), "values")
    listing = list_sequence("frames", folder, tmp_path, CameraOptions())
    assert listing.camera.fx == 400.0 and listing.warnings == [] and len(listing.frames) == 3


def test_seven_scenes_camera_from_scene_folder_then_root_then_published(tmp_path: Path) -> None:
    root = tmp_path / "root"
    scene = write_seven_scenes(root / "kitchen", 2)
    listing = list_sequence("7scenes", scene, root, CameraOptions())
    assert (listing.camera.fx, listing.camera.cx, listing.camera.cy) == (585.0, 320.0, 240.0)
    assert "published" in listing.camera.origin and listing.warnings == []
    assert listing.invalid_depth == (0, 65535) and listing.depth_per_m == 1000.0
    write_camera_txt(root / "camera-intrinsics.txt", (580.0, 581.0, 319.0, 239.0))
    assert list_sequence("7scenes", scene, root, CameraOptions()).camera.fx == 580.0
    write_camera_txt(scene / "camera-intrinsics.txt", (590.0, 591.0, 321.0, 241.0))
    assert list_sequence("7scenes", scene, root, CameraOptions()).camera.fx == 590.0


def test_seven_scenes_published_camera_follows_the_image_size(tmp_path: Path) -> None:
    small = [cv2.resize(f, (320, 240), interpolation=cv2.INTER_AREA) for f in real_frames(2)]
    scene = write_seven_scenes(tmp_path / "small", 2, images=small)
    camera = list_sequence("7scenes", scene, tmp_path, CameraOptions()).camera
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.width) == (292.5, 292.5, 160.0, 120.0, 320)


def test_seven_scenes_colour_without_depth_is_left_out_and_recorded(tmp_path: Path) -> None:
    scene = write_seven_scenes(tmp_path / "s", 4, colour_ext=".jpg")
    (scene / "frame-000002.depth.png").unlink()
    listing = list_sequence("7scenes", scene, tmp_path, CameraOptions())
    assert [f.name for f in listing.frames] == [
        "frame-000000.color.jpg",
        "frame-000001.color.jpg",
        "frame-000003.color.jpg",
    ]
    assert listing.frames[2].timestamp == pytest.approx(0.1)
    assert listing.problems == [(scene / "frame-000002.depth.png", "missing: the colour frame is not used")]


# ------------------------------------------------------------------------------ finding sequences


def test_a_root_that_is_one_sequence_is_one_scene(tmp_path: Path) -> None:
    scene = write_seven_scenes(tmp_path / "kitchen", 2)
    assert find_sequences("7scenes", scene) == [scene]
    root = tmp_path / "many"
    a, b = write_tum(root / "b_seq", 2), write_tum(root / "a_seq", 2)
    (root / "notes").mkdir()
    assert find_sequences("tum", root) == [b, a]


def test_a_root_without_a_sequence_of_the_source_names_it(tmp_path: Path) -> None:
    write_frames(tmp_path / "root" / "walk", 2)
    for source in ("tum", "7scenes", "scannet", "video"):
        with pytest.raises(RawDataError) as caught:
            find_sequences(source, tmp_path / "root")
        assert caught.value.path == tmp_path / "root" and f"no {source} sequence found" in caught.value.reason
    with pytest.raises(RawDataError, match="no such file or folder"):
        find_sequences("frames", tmp_path / "nothing")


# ------------------------------------------------------------------------------ crop and K


def test_aspect_window_of_640x480_is_the_centred_600x480() -> None:
    assert aspect_window(640, 480, 0, 1.25) == (20, 0, 620, 480)
    assert aspect_window(640, 480, 16, 1.25) == (40, 16, 600, 464)  # 608×448 → 560×448
    assert aspect_window(480, 640, 0, 1.25) == (0, 128, 480, 512)  # portrait: rows cropped
    assert aspect_window(1296, 968, 0, 1.25) == (43, 0, 1253, 968)
    assert aspect_window(320, 256, 0, 1.25) == (0, 0, 320, 256)
    with pytest.raises(ValueError, match="cannot crop"):
        aspect_window(64, 48, 30, 1.25)


def test_window_intrinsics_shift_by_the_window_then_scale() -> None:
    K = Camera(585.0, 586.0, 321.0, 239.0, 640, 480).matrix()
    out = window_intrinsics(K, (20, 0, 620, 480), (320, 256))
    s = 320 / 600
    assert s == 256 / 480
    np.testing.assert_allclose(out, [[585 * s, 0, (321 - 20) * s], [0, 586 * s, 239 * s], [0, 0, 1]])


# ------------------------------------------------------------------------------ ScanNet depth onto colour


def test_scannet_depth_edge_lands_where_the_two_intrinsics_say() -> None:
    colour = Camera(*SCANNET_COLOUR_K, *SCANNET_COLOUR)
    depth_camera = Camera(*SCANNET_DEPTH_K, *SCANNET_DEPTH)
    depth = np.full(SCANNET_DEPTH[::-1], 1.0, np.float32)
    depth[:, 400:] = 3.0  # a vertical edge between depth columns 399 and 400
    depth[300:, :] += 10.0  # a horizontal one between rows 299 and 300
    on_colour = depth_on_colour(depth, depth_camera, colour)
    assert on_colour.shape == SCANNET_COLOUR[::-1] and on_colour.dtype == np.float32
    # The edge's ray x = (399.5 − cx_d) / fx_d meets the colour image at u = x · fx_c + cx_c.
    u = (399.5 - SCANNET_DEPTH_K[2]) / SCANNET_DEPTH_K[0] * SCANNET_COLOUR_K[0] + SCANNET_COLOUR_K[2]
    v = (299.5 - SCANNET_DEPTH_K[3]) / SCANNET_DEPTH_K[1] * SCANNET_COLOUR_K[1] + SCANNET_COLOUR_K[3]
    row, col = int(v) - 40, int(u) - 40  # inside the quadrants, well away from the edges
    assert np.all(on_colour[row, 100 : int(u) - 2] == 1.0) and np.all(on_colour[row, int(u) + 3 : 1200] == 3.0)
    assert np.all(on_colour[100 : int(v) - 2, col] == 1.0) and np.all(on_colour[int(v) + 3 : 900, col] == 11.0)
    assert abs(u - 821.0) < 1 and abs(v - 601.0) < 2  # ScanNet's cameras: the edge is not at 2.025 × 400


def test_scannet_depth_outside_the_depth_camera_is_zero() -> None:
    colour = Camera(1000.0, 1000.0, 648.0, 484.0, *SCANNET_COLOUR)  # a wider view than the depth camera's
    depth_camera = Camera(*SCANNET_DEPTH_K, *SCANNET_DEPTH)
    on_colour = depth_on_colour(np.full((480, 640), 2.0, np.float32), depth_camera, colour)
    assert on_colour[484, 0] == 0.0 and on_colour[484, 648] == 2.0 and on_colour[0, 648] == 0.0


# ------------------------------------------------------------------------------ spacing


def test_spacing_parses_frames_and_seconds() -> None:
    assert parse_spacing("10") == 10 and parse_spacing(" 3 ") == 3
    assert parse_spacing("0.33s") == "0.33s" and parse_spacing(".5s") == ".5s" and parse_spacing("2s") == "2s"
    for bad in ("0", "-1", "1.5", "0s", "0.0s", "abc", "s", "1 s", "auto"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_spacing(bad)
    assert parse_offset("auto") == "auto" and parse_offset("4") == 4 and parse_offset("0.1s") == "0.1s"


def test_seconds_at_30_fps_are_the_nearest_frame_count() -> None:
    times = list(np.arange(100) / 30.0)
    assert frames_of("0.33s", times) == 10
    assert frames_of("1s", times) == 30 and frames_of("0.1s", times) == 3 and frames_of(".05s", times) == 2
    assert frames_of("0.001s", times) == 1  # at least one frame
    assert frames_of(7, times) == 7
    # TUM's irregular clock: the median interval counts, not the mean.
    jittery = np.cumsum([0.0] + [1 / 30.0] * 20 + [1.0])
    assert frames_of("0.33s", list(jittery)) == 10


def textured_strip(width: int, height: int, seed: int = 0) -> np.ndarray:
    """A smooth random grey texture (uint8), for images that shift by known amounts."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(height, width)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 2.0)
    return cv2.normalize(smooth, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def shifting_images(step: int, count: int) -> list[np.ndarray]:
    """`count` MOTION_SIZE windows of one texture, each `step` px (at MOTION_SIZE) right of the last."""
    w, h = MOTION_SIZE
    strip = textured_strip(w + step * count + 8, h)
    return [strip[:, k * step : k * step + w] for k in range(count)]


def test_measured_motion_is_the_shift_at_320_wide() -> None:
    images = shifting_images(3, 3)
    assert image_motion(images[0], images[1]) == pytest.approx(6.0, abs=0.5)
    assert image_motion(images[0], images[2]) == pytest.approx(12.0, abs=0.8)
    assert image_motion(images[0], images[0]) == pytest.approx(0.0, abs=0.05)


def test_auto_offset_picks_the_crossing_of_the_reference_motion() -> None:
    images = shifting_images(3, 40)  # 6 px at 320 wide per frame: 12 at 2 frames, 18 at 3
    offset, measured = choose_offset(len(images), images.__getitem__)
    assert offset == 3 and list(measured) == [1, 2, 3]
    assert measured[1] < measured[2] < measured[3] and measured[2] < REFERENCE_MOTION_PX <= measured[3]


def test_auto_offset_takes_the_offset_before_the_crossing_where_nearer() -> None:
    images = shifting_images(2, 40)  # 4 px per frame: 16 at 4 frames (nearer 17.6), 20 at 5
    offset, measured = choose_offset(len(images), images.__getitem__)
    assert offset == 4 and list(measured) == [1, 2, 3, 4, 5]
    assert all(measured[a] < measured[b] for a, b in zip(list(measured), list(measured)[1:], strict=False))
    assert measured[4] < REFERENCE_MOTION_PX <= measured[5]


def test_auto_offset_without_enough_motion_or_frames() -> None:
    still = shifting_images(0, 12)
    offset, measured = choose_offset(len(still), still.__getitem__)
    usable = [k for k in AUTO_CANDIDATES if 2 * k < 12]
    assert offset == usable[-1] and list(measured) == usable
    assert choose_offset(2, still.__getitem__) == (1, {})


def test_reference_motion_is_what_the_nyu_clips_measure() -> None:
    """REFERENCE_MOTION_PX: the median over the 14 adjacent-frame pairs of tests/data/nyu_video of the median
    flow magnitude, after NYU's 16 px crop, at 320×256."""
    motions = []
    for clip in ("nyu_0", "nyu_1"):
        small = [
            motion_image(cv2.resize(f[16:-16, 16:-16], (320, 256), interpolation=cv2.INTER_AREA))
            for f in video_frames(clip)
        ]
        motions += [image_motion(a, b) for a, b in zip(small, small[1:], strict=False)]
    assert len(motions) == 14
    assert float(np.median(motions)) == pytest.approx(REFERENCE_MOTION_PX, rel=0.10)


def test_static_samples_are_those_whose_target_matches_a_source() -> None:
    frames = real_frames(8)
    images = {0: frames[0], 1: frames[0].copy(), 2: frames[2], 3: frames[3], 4: frames[4], 5: frames[5]}
    brighter = np.clip(frames[5].astype(np.int16) + 3, 0, 255).astype(np.uint8)  # 3 grey levels brighter
    images[6] = brighter
    samples = [(1, 0, 2), (4, 3, 5), (5, 4, 6)]
    assert static_samples(samples, images, 1.0) == {0}  # sample 0: target = source before
    assert static_samples(samples, images, 3.5) == {0, 2}  # sample 2: its sources differ by 3 levels or more
    assert static_samples(samples, images, 0.0) == set()
    assert grey_difference(static_image(frames[0]), static_image(frames[0])) == 0.0
    assert grey_difference(static_image(frames[5]), static_image(brighter)) == pytest.approx(3.0, abs=0.1)


def test_depth_png_header_check_names_the_file(tmp_path: Path) -> None:
    good = write_png(tmp_path / "good.png", plane_depth((64, 48)))
    check_depth_png(good, (64, 48))
    with pytest.raises(RawDataError, match="depth is 64x48, expected 640x480") as caught:
        check_depth_png(good, (640, 480))
    assert caught.value.path == good
    eight_bit = write_png(tmp_path / "grey8.png", np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(RawDataError, match="not a single-channel 16-bit depth image"):
        check_depth_png(eight_bit, (64, 48))
    text = tmp_path / "text.png"
    text.write_text("no png")
    with pytest.raises(RawDataError, match="not a decodable depth image"):
        check_depth_png(text, (64, 48))
    with pytest.raises(RawDataError, match="no such file"):
        check_depth_png(tmp_path / "none.png", (64, 48))
