"""Raw NYU I/O: strict PPM/PGM decoding on the real frame, names, listing, discovery, sync."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from indoordepth.pipeline.rawio import (
    FrameFile,
    RawDataError,
    discover_scenes,
    list_scene,
    parse_frame_name,
    read_pgm,
    read_ppm,
    synchronise,
    write_index,
    write_pgm,
    write_ppm,
)

DATA = Path(__file__).parent / "data" / "nyu_raw_frame"
COLOR = DATA / "NYU_color.ppm"
DEPTH = DATA / "NYU_depth.pgm"


# ------------------------------------------------------------------------------ real frame


def test_real_depth_has_the_toolbox_raw_values_little_endian() -> None:
    raw = read_pgm(DEPTH, expected_size=(640, 480))
    assert raw.shape == (480, 640) and raw.dtype == np.uint16
    invalid = raw == 2047
    assert abs(invalid.mean() - 0.072) < 0.001
    assert (raw[~invalid].min(), raw[~invalid].max()) == (839, 1040)


def test_big_endian_reading_of_the_real_depth_gives_swapped_nonsense() -> None:
    little = read_pgm(DEPTH)
    big = read_pgm(DEPTH, byteorder=">")
    np.testing.assert_array_equal(big, little.byteswap())
    # Every raw disparity is < 2048; read in the wrong order 95 % exceed it (only values whose
    # low byte is < 8, e.g. 1024..1031, stay below).
    assert (big > 2047).mean() > 0.9


def test_real_color_decodes_to_rgb_uint8() -> None:
    rgb = read_ppm(COLOR, expected_size=(640, 480))
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert rgb.flags.writeable
    assert rgb.std() > 10  # a real picture, not a constant


def test_writing_the_real_frames_back_reproduces_the_raw_files(tmp_path: Path) -> None:
    write_ppm(tmp_path / "c.ppm", read_ppm(COLOR))
    write_pgm(tmp_path / "d.pgm", read_pgm(DEPTH))
    assert (tmp_path / "c.ppm").read_bytes() == COLOR.read_bytes()
    assert (tmp_path / "d.pgm").read_bytes() == DEPTH.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.ppm", "d.pgm"]  # no temp files left


@pytest.mark.parametrize("byteorder", ["<", ">"])
def test_pgm_round_trip_in_both_byte_orders(tmp_path: Path, byteorder: str) -> None:
    values = np.random.default_rng(0).integers(0, 65536, size=(7, 11), dtype=np.uint16)
    write_pgm(tmp_path / "x.pgm", values, byteorder=byteorder)
    np.testing.assert_array_equal(read_pgm(tmp_path / "x.pgm", byteorder=byteorder), values)


def test_ppm_round_trip(tmp_path: Path) -> None:
    rgb = np.random.default_rng(1).integers(0, 256, size=(5, 9, 3), dtype=np.uint8)
    write_ppm(tmp_path / "x.ppm", rgb)
    np.testing.assert_array_equal(read_ppm(tmp_path / "x.ppm", expected_size=(9, 5)), rgb)


def test_writers_refuse_wrong_arrays(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_ppm(tmp_path / "x.ppm", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError):
        write_pgm(tmp_path / "x.pgm", np.zeros((4, 4), np.int32))


# -------------------------------------------------------------------------- header strictness

PAYLOAD_4x2_16 = bytes(range(16))


@pytest.mark.parametrize(
    ("reader", "content", "reason"),
    [
        ("pgm", b"", "empty file"),
        ("pgm", b"P6 4 2 65535\n" + PAYLOAD_4x2_16, "not a P5 file"),
        ("ppm", b"P3 4 2 255\n" + bytes(24), "not a P6 file"),
        ("pgm", b"P5 4 2 65535\n" + PAYLOAD_4x2_16[:-3], "truncated payload: 13 of 16 bytes"),
        ("pgm", b"P5 4 2 65535\n" + PAYLOAD_4x2_16 + b"\n\n", "2 unexpected trailing bytes"),
        ("pgm", b"P5 100000 100000 65535\n" + PAYLOAD_4x2_16, "width 100000 outside 1..8192"),
        ("pgm", b"P5 4 9000 65535\n" + PAYLOAD_4x2_16, "height 9000 outside 1..8192"),
        ("pgm", b"P5 0 2 65535\n", "width 0 outside"),
        ("ppm", b"P6 4 2 65535\n" + bytes(48), "maxval 65535 outside 1..255 for P6"),
        ("pgm", b"P5 4 2 0\n" + bytes(8), "maxval 0 outside 1..65535 for P5"),
        ("pgm", b"P5 4 2 70000\n" + PAYLOAD_4x2_16, "maxval 70000 outside"),
        ("pgm", b"P5 4 2 65535", "truncated header"),
        ("pgm", b"P5 640", "truncated header"),
        ("pgm", b"P5 4x 2 65535\n" + PAYLOAD_4x2_16, "malformed header"),
        ("pgm", b"P5 4 2 65535x" + PAYLOAD_4x2_16, "maxval not followed by whitespace"),
        ("pgm", b"P5 4 2 99999999999999999999\n", "maxval is not a number"),
        ("pgm", b"P5 4 2 200\n" + bytes([0, 1, 2, 3, 4, 5, 6, 255]), "255 exceeds maxval 200"),
        ("ppm", b"P6 1 1 100\n" + bytes([1, 2, 200]), "sample value 200 exceeds maxval 100"),
    ],
)
def test_bad_headers_and_payloads_raise_naming_the_file(
    tmp_path: Path, reader: str, content: bytes, reason: str
) -> None:
    path = tmp_path / f"bad.{reader}"
    path.write_bytes(content)
    with pytest.raises(RawDataError) as err:
        (read_pgm if reader == "pgm" else read_ppm)(path)
    assert err.value.path == path
    assert str(err.value).startswith(f"{path}: ")
    assert "\n" not in str(err.value)
    assert reason in err.value.reason


def test_raw_data_error_survives_pickling_from_worker_processes() -> None:
    err = pickle.loads(pickle.dumps(RawDataError(Path("/a/d-1.0-1.pgm"), "empty file")))
    assert (err.path, err.reason, str(err)) == (Path("/a/d-1.0-1.pgm"), "empty file", "/a/d-1.0-1.pgm: empty file")


def test_size_other_than_expected_raises(tmp_path: Path) -> None:
    path = tmp_path / "small.pgm"
    write_pgm(path, np.zeros((2, 4), np.uint16))
    with pytest.raises(RawDataError, match=r"small\.pgm: image is 4x2, expected 640x480"):
        read_pgm(path, expected_size=(640, 480))


def test_missing_and_unreadable_files_raise(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="cannot read file"):
        read_ppm(tmp_path / "nope.ppm")
    with pytest.raises(RawDataError, match="cannot read file"):
        read_pgm(tmp_path)  # a folder


def test_header_comments_and_line_breaks_are_allowed(tmp_path: Path) -> None:
    path = tmp_path / "c.pgm"
    path.write_bytes(b"P5\n# made by hand\n4 # width\n2\n# maxval next\n65535\r" + PAYLOAD_4x2_16)
    expected = np.frombuffer(PAYLOAD_4x2_16, "<u2").reshape(2, 4)
    np.testing.assert_array_equal(read_pgm(path), expected)


def test_eight_bit_pgm_is_widened_to_uint16(tmp_path: Path) -> None:
    path = tmp_path / "g.pgm"
    path.write_bytes(b"P5 3 1 255\n" + bytes([0, 7, 255]))
    out = read_pgm(path)
    assert out.dtype == np.uint16 and out.tolist() == [[0, 7, 255]]


def test_frame_header_layout_matches_the_raw_set(tmp_path: Path) -> None:
    write_ppm(tmp_path / "r.ppm", np.zeros((480, 640, 3), np.uint8))
    write_pgm(tmp_path / "d.pgm", np.zeros((480, 640), np.uint16))
    assert (tmp_path / "r.ppm").read_bytes()[:15] == b"P6 640 480 255\n"
    assert (tmp_path / "d.pgm").read_bytes()[:17] == b"P5 640 480 65535\n"


# ---------------------------------------------------------------------------------- names


def test_frame_names_parse_kind_timestamp_and_counter() -> None:
    frame = parse_frame_name(Path("/x/r-1294851097.528505-2321469380.ppm"))
    path = Path("/x/r-1294851097.528505-2321469380.ppm")
    assert frame == FrameFile("r", 1294851097.528505, 2321469380, path)
    assert frame.name == "r-1294851097.528505-2321469380.ppm"
    assert parse_frame_name(Path("d-10.5-3.pgm")).kind == "d"
    assert parse_frame_name(Path("a-10.5-3.dump")).kind == "a"


@pytest.mark.parametrize(
    "name",
    [
        "r-1294851097.528505-2321469380.pgm",  # extension of another kind
        "d-1294851097.528505-2321469380.ppm",
        "a-1294851097.528505-2321469380.ppm",
        "r-1294851097.528505.ppm",  # no counter
        "r-12948x1097.528505-1.ppm",  # bad timestamp
        "r--1.ppm",
        "x-1294851097.528505-1.ppm",
        "INDEX.txt",
    ],
)
def test_unparsable_frame_names_raise(name: str) -> None:
    with pytest.raises(RawDataError, match="unparsable frame name"):
        parse_frame_name(Path(name))


def _touch(folder: Path, *names: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"")


def test_scene_listing_sorts_numerically_and_reports_bad_files(tmp_path: Path) -> None:
    scene = tmp_path / "kitchen_0001"
    _touch(
        scene,
        "r-10.1-2.ppm",
        "r-9.5-1.ppm",
        "r-100.0-3.ppm",  # string order differs from numeric
        "d-9.9-7.pgm",
        "d-10.0-5.pgm",
        "d-10.00-4.pgm",  # 10.0 == 10.00: a duplicate
        "a-9.6-1.dump",
        "INDEX.txt",
        "notes.txt",  # ignored silently
        "r-abc-1.ppm",
        "d-10.2-1.ppm",  # frame-like but unparsable
    )
    (scene / "r-11.0-1.ppm").mkdir()  # a folder where a frame should be: reported, not read
    listing = list_scene(scene)
    assert listing.name == "kitchen_0001" and listing.path == scene
    assert [f.name for f in listing.rgb] == ["r-9.5-1.ppm", "r-10.1-2.ppm", "r-100.0-3.ppm"]
    assert [f.name for f in listing.depth] == ["d-9.9-7.pgm", "d-10.0-5.pgm"]  # first by name kept
    assert [f.name for f in listing.accel] == ["a-9.6-1.dump"]
    problems = {p.name: reason for p, reason in listing.problems}
    assert set(problems) == {"d-10.00-4.pgm", "r-abc-1.ppm", "d-10.2-1.ppm", "r-11.0-1.ppm"}
    assert "not a regular file" in problems["r-11.0-1.ppm"]
    assert problems["d-10.00-4.pgm"] == "duplicate timestamp 10.0 (also d-10.0-5.pgm)"
    assert "unparsable" in problems["r-abc-1.ppm"]


def test_listing_a_missing_scene_raises(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="no such folder"):
        list_scene(tmp_path / "missing")


def test_write_index_lists_one_name_per_line(tmp_path: Path) -> None:
    write_index(tmp_path, ["r-1.0-1.ppm", "d-1.0-1.pgm"])
    assert (tmp_path / "INDEX.txt").read_text() == "r-1.0-1.ppm\nd-1.0-1.pgm\n"


# ------------------------------------------------------------------------------- discovery


def test_discovery_of_a_root_of_scene_folders(tmp_path: Path) -> None:
    _touch(tmp_path / "office_0002", "r-1.0-1.ppm")
    _touch(tmp_path / "bedroom_0001", "d-1.0-1.pgm")
    _touch(tmp_path / "not_a_scene", "INDEX.txt", "a-1.0-1.dump")
    (tmp_path / "README").write_text("x")
    assert discover_scenes(tmp_path) == [tmp_path / "bedroom_0001", tmp_path / "office_0002"]


def test_discovery_of_a_root_of_part_folders_sorts_by_scene_name(tmp_path: Path) -> None:
    _touch(tmp_path / "bedrooms_part1" / "bedroom_0002", "r-1.0-1.ppm")
    _touch(tmp_path / "bedrooms_part2" / "bedroom_0001", "r-1.0-1.ppm", "d-1.0-1.pgm")
    _touch(tmp_path / "basements" / "basement_0001a", "d-1.0-1.pgm")
    _touch(tmp_path / "basements" / "empty_0001")
    assert discover_scenes(tmp_path) == [
        tmp_path / "basements" / "basement_0001a",
        tmp_path / "bedrooms_part2" / "bedroom_0001",
        tmp_path / "bedrooms_part1" / "bedroom_0002",
    ]


def test_the_same_scene_in_two_parts_is_an_error_naming_both(tmp_path: Path) -> None:
    _touch(tmp_path / "part1" / "bedroom_0001", "r-1.0-1.ppm")
    _touch(tmp_path / "part2" / "bedroom_0001", "r-2.0-1.ppm")
    with pytest.raises(RawDataError) as err:
        discover_scenes(tmp_path)
    message = str(err.value)
    assert str(tmp_path / "part1" / "bedroom_0001") in message
    assert str(tmp_path / "part2" / "bedroom_0001") in message


def test_discovery_refuses_a_missing_or_file_root(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="no such folder"):
        discover_scenes(tmp_path / "missing")
    (tmp_path / "f").write_text("x")
    with pytest.raises(RawDataError, match="not a folder"):
        discover_scenes(tmp_path / "f")


# ------------------------------------------------------------------------- synchronisation


def _frames(kind: str, times: list[float]) -> list[FrameFile]:
    ext = {"r": "ppm", "d": "pgm"}[kind]
    return [FrameFile(kind, t, i, Path(f"{kind}-{t:.6f}-{i}.{ext}")) for i, t in enumerate(times)]


def _toolbox_get_synched_frames(depth_t: list[float], rgb_t: list[float]) -> list[int]:
    """Literal transcription of the toolbox loop (0-based): advance while not worse."""
    jj, out = 0, []
    for t_depth in depth_t:
        t_diff = abs(t_depth - rgb_t[jj])
        while jj < len(rgb_t) - 1:
            tmp_diff = abs(t_depth - rgb_t[jj + 1])
            if tmp_diff > t_diff:
                break
            t_diff = tmp_diff
            jj += 1
        out.append(jj)
    return out


@pytest.mark.parametrize(
    ("depth_t", "rgb_t", "expected_rgb"),
    [
        # RGB denser than depth: nearest of several candidates.
        ([1.0, 2.0, 3.0], [0.9, 1.2, 1.95, 2.1, 2.6, 3.3], [0, 2, 5]),
        # Jittered, asynchronous ~30 Hz streams.
        ([10.0, 10.033, 10.067, 10.1], [9.99, 10.02, 10.05, 10.09, 10.12], [0, 1, 2, 3]),
        # Depth denser than RGB: one RGB frame serves several depth frames.
        ([0.0, 1.0, 2.0, 3.0, 4.0], [0.4, 3.4], [0, 0, 1, 1, 1]),
        # A dropped RGB frame: its depth frame takes the nearer neighbour.
        ([0.0, 0.25, 0.5, 0.75], [0.01, 0.26, 0.76], [0, 1, 1, 2]),
        # Exact tie: the toolbox advances on "not worse", so the later RGB frame wins.
        ([1.0], [0.5, 1.5], [1]),
        # Depth outside the RGB time span: first / last RGB frame.
        ([0.0, 10.0], [5.0, 6.0], [0, 1]),
        # Equal RGB timestamps: the toolbox walks to the last of them.
        ([2.0], [1.0, 2.0, 2.0, 3.0], [2]),
    ],
)
def test_synchronisation_on_hand_made_streams(
    depth_t: list[float], rgb_t: list[float], expected_rgb: list[int]
) -> None:
    pairs = synchronise(_frames("d", depth_t), _frames("r", rgb_t))
    assert pairs == list(enumerate(expected_rgb))
    assert _toolbox_get_synched_frames(depth_t, rgb_t) == expected_rgb


@pytest.mark.parametrize("seed", range(5))
def test_synchronisation_equals_the_toolbox_loop_on_random_jittered_streams(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_depth, n_rgb = rng.integers(1, 300, size=2)
    # Jittered ~30 Hz streams, quantised to 10 ms so that ties and equal times occur.
    depth_t = np.round(np.cumsum(rng.uniform(0.0, 0.07, n_depth)) + rng.uniform(-1, 1), 2)
    rgb_t = np.round(np.cumsum(rng.uniform(0.0, 0.07, n_rgb)), 2)
    pairs = synchronise(_frames("d", depth_t.tolist()), _frames("r", rgb_t.tolist()))
    assert [i for i, _ in pairs] == list(range(n_depth))
    assert [j for _, j in pairs] == _toolbox_get_synched_frames(depth_t.tolist(), rgb_t.tolist())


def test_synchronisation_without_frames_is_empty() -> None:
    assert synchronise(_frames("d", [1.0, 2.0]), []) == []
    assert synchronise([], _frames("r", [1.0])) == []


def test_synchronisation_refuses_unsorted_streams() -> None:
    with pytest.raises(ValueError, match="sorted"):
        synchronise(_frames("d", [2.0, 1.0]), _frames("r", [1.0]))
