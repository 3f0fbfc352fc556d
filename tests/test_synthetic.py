"""The synthetic NYU world: its renders agree with the pipeline's camera model, its files with docs/shards.md
(raw files) and docs/evaluation.md (test sets)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import scipy.io
import torch

from helpers.worlds import synthetic_world_shards
from indoordepth.camera import (
    CROP,
    KINECT_DEPTH_NUM,
    KINECT_INVALID,
    KINECT_MIN_DEPTH_M,
    MAX_DEPTH_M,
    RAW_HEIGHT,
    RAW_WIDTH,
    encode_kinect_disparity,
    raw_depth_to_metres,
)
from indoordepth.evaluate.protocols import NYU_EVAL_WINDOW
from indoordepth.model.geometry import warp
from indoordepth.pipeline.frames import (
    TRAIN_SIZE,
    DepthToRgbProjector,
    RgbUndistorter,
    crop,
    resize_nearest,
    resize_rgb,
)
from indoordepth.pipeline.planning import plan_scene
from indoordepth.pipeline.rawio import list_scene, read_pgm, read_ppm
from indoordepth.pipeline.sampling import SamplingParams
from indoordepth.pipeline.splits import NYU_TEST_RAW_RGB, read_scene_list, scene_matches
from indoordepth.pipeline.testset_builders import WriteOptions, build_nyu_testset
from indoordepth.synthetic.raycast import cast
from indoordepth.synthetic.room import FURNITURE_CLEARANCE_M
from indoordepth.synthetic.trajectory import (
    MAX_ANGULAR_SPEED_DEG_S,
    TRANSLATION_SPEED_RANGE_M_S,
    WALK_MAX_ANGULAR_SPEED_DEG_S,
    WALL_CLEARANCE_M,
    motion_speeds,
)
from indoordepth.synthetic.world import (
    DEPTH_DELAY_RANGE_S,
    LABELED_NAME,
    SPLITS_NAME,
    TIMESTAMP_JITTER_S,
    SyntheticScene,
    WorldError,
    camera_rays,
    depth_camera_pose,
    ground_truth_pose,
    labeled_items,
    make_demo_world,
    make_scene,
    render_pinhole,
    render_raw_depth,
    render_raw_rgb,
)

SEED = 3
# Every frame of the 30 Hz stream, rendered at full resolution (the demo's defaults drop frames and render at half).
TINY = dict(scenes=1, frames=3, test_scenes=1, test_frames=2, progress=False, frame_step=1, render_step=1)


def depth_edges(depth: np.ndarray, grow: int = 3) -> np.ndarray:
    """Pixels within `grow` px of a depth discontinuity (> 2 % jump between neighbours)."""
    log = np.log(np.maximum(depth, 1e-6))
    edges = np.zeros(depth.shape, dtype=bool)
    edges[:, 1:] |= np.abs(np.diff(log, axis=1)) > 0.02
    edges[1:, :] |= np.abs(np.diff(log, axis=0)) > 0.02
    return cv2.dilate(edges.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0


def file_hashes(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return make_scene(SEED, 0, 30, preset="nyu-like")


@pytest.fixture(scope="module")
def view(scene: SyntheticScene) -> dict[str, np.ndarray]:
    """One RGB pose with its raw RGB, raw disparity and the pinhole RGB + z-depth of the same view."""
    pose = scene.trajectory.pose([0.5])[0]
    pinhole_rgb, pinhole_depth = render_pinhole(scene.room, pose)
    return {
        "pose": pose,
        "raw_rgb": render_raw_rgb(scene.room, pose),
        "raw_depth": render_raw_depth(scene.room, pose),
        "pinhole_rgb": pinhole_rgb,
        "pinhole_depth": pinhole_depth,
    }


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("world") / "w"
    make_demo_world(out, seed=SEED, **TINY)
    return out


def test_renderer_distortion_is_undone_by_the_pipeline(view: dict[str, np.ndarray]) -> None:
    raw = view["raw_rgb"]
    assert raw.shape == (RAW_HEIGHT, RAW_WIDTH, 3) and raw.dtype == np.uint8
    undistorted = RgbUndistorter()(raw)
    keep = ~depth_edges(view["pinhole_depth"])[CROP:-CROP, CROP:-CROP]
    assert keep.mean() > 0.8

    def error(image: np.ndarray) -> float:
        diff = np.abs(image.astype(np.int16) - view["pinhole_rgb"])[CROP:-CROP, CROP:-CROP]
        return float(diff[keep].mean())

    # Bilinear resampling of a sharp texture costs ~1 grey level; a wrong distortion model is several.
    assert error(undistorted) < 1.5
    assert error(raw) > 2 * error(undistorted)


def test_disparity_decodes_to_the_rendered_depth(scene: SyntheticScene, view: dict[str, np.ndarray]) -> None:
    z = cast(scene.room, depth_camera_pose(view["pose"]), camera_rays("depth_raw")).depth.reshape(RAW_HEIGHT, RAW_WIDTH)
    raw = view["raw_depth"]
    assert raw.dtype == np.uint16 and raw.shape == (RAW_HEIGHT, RAW_WIDTH)
    in_range = (z >= KINECT_MIN_DEPTH_M) & (z <= MAX_DEPTH_M)
    np.testing.assert_array_equal(raw != KINECT_INVALID, in_range)
    assert in_range.mean() > 0.95
    metres = raw_depth_to_metres(raw)
    # Within half a disparity step, i.e. |351.3/z − 351.3/decoded| ≤ 0.5.
    step = np.abs(KINECT_DEPTH_NUM / z[in_range] - KINECT_DEPTH_NUM / metres[in_range])
    assert step.max() <= 0.5 + 1e-3
    assert np.median(np.abs(metres[in_range] - z[in_range]) / z[in_range]) < 0.005


def test_disparity_encoding_range() -> None:
    raw = encode_kinect_disparity(np.array([0.3, KINECT_MIN_DEPTH_M, 2.0, MAX_DEPTH_M, 10.5, np.inf, np.nan]))
    assert raw[[0, 4, 5, 6]].tolist() == [KINECT_INVALID] * 4
    metres = raw_depth_to_metres(raw[1:4])
    assert np.all((metres > 0) & (metres <= MAX_DEPTH_M))
    np.testing.assert_allclose(metres, [KINECT_MIN_DEPTH_M, 2.0, MAX_DEPTH_M], rtol=0.011)


def test_pipeline_depth_projection_matches_the_rgb_camera_depth(view: dict[str, np.ndarray]) -> None:
    projected = DepthToRgbProjector()(raw_depth_to_metres(view["raw_depth"]))
    truth = view["pinhole_depth"]
    top, bottom, left, right = NYU_EVAL_WINDOW
    window = (slice(top, bottom), slice(left, right))
    # The depth camera's narrower field of view covers the NYU evaluation window, not the border.
    assert (projected[window] > 0).mean() > 0.99
    keep = ~depth_edges(truth)[window] & (projected[window] > 0)
    relative = (np.abs(projected - truth) / truth)[window][keep]
    assert np.median(relative) < 0.01
    assert (relative < 0.02).mean() >= 0.9


def assert_clear_of_walls_and_surfaces(scene: SyntheticScene, positions: np.ndarray, checked: np.ndarray) -> None:
    """Camera centres keep the wall clearance; from the `checked` poses the nearest surface seen by
    either camera stays beyond the Kinect's minimum range."""
    assert np.all(positions[:, :2] >= WALL_CLEARANCE_M - 1e-6)
    assert np.all(positions[:, :2] <= np.array(scene.room.size[:2]) - WALL_CLEARANCE_M + 1e-6)
    for pose in checked:
        for camera, p in (("rgb_raw", pose), ("depth_raw", depth_camera_pose(pose))):
            assert cast(scene.room, p, camera_rays(camera)).depth.min() > KINECT_MIN_DEPTH_M


def test_camera_motion_is_handheld_and_clear_of_the_scene() -> None:
    times = 0.01 + np.arange(0.0, 10.0, 1 / 30)
    low, high = TRANSLATION_SPEED_RANGE_M_S
    medians = []
    for index in range(6):
        s = make_scene(SEED, index, 2, preset="nyu-like")
        poses = s.trajectory.pose(times)
        translation, rotation = motion_speeds(poses, times)
        assert low - 0.01 <= translation.min() and translation.max() <= high + 0.01
        assert rotation.max() <= MAX_ANGULAR_SPEED_DEG_S
        medians.append(np.median(rotation))
        # The optical axis stays near horizontal, looking into the room: tilted down by at most 20° + 8°.
        assert np.all(np.abs(poses[:, 2, 2]) < np.sin(np.radians(28)))
        assert_clear_of_walls_and_surfaces(s, poses[:, :3, 3], poses[::75])
    # Rotation-heavy: typical rates of ten or more degrees per second.
    assert np.median(medians) > 10
    assert FURNITURE_CLEARANCE_M * np.cos(np.radians(40)) > KINECT_MIN_DEPTH_M


def test_learnable_walk_translates_steadily_rotates_gently_and_stays_clear() -> None:
    times = 0.01 + np.arange(0.0, 4.0, 1 / 30)
    for index in range(6):
        s = make_scene(SEED, index, 2, preset="learnable")
        poses = s.trajectory.pose(times)
        translation, rotation = motion_speeds(poses, times)
        # Walking speed in the middle of the walk (the first 0.4 s, a demo scene's length).
        assert np.all(translation[:12] >= 0.5 * np.sin(np.pi / 4) - 0.01) and translation.max() <= 1.0 + 0.01
        assert rotation.max() <= WALK_MAX_ANGULAR_SPEED_DEG_S
        # Translation dominates: the sideways/forward parallax of 10 cm beats a 15 °/s rotation's.
        assert np.median(translation[:12]) / np.radians(np.median(rotation[:12])) > 2.0
        assert_clear_of_walls_and_surfaces(s, poses[:, :3, 3], poses[::40])


def test_learnable_rooms_are_textured_everywhere_and_furnished_in_the_open() -> None:
    learnable, nyu_like = make_scene(SEED, 0, 1, preset="learnable"), make_scene(SEED, 0, 1, preset="nyu-like")
    wall = learnable.room.materials[learnable.room.shell.face_materials[0]]
    assert wall.kind == "wallpaper" and nyu_like.room.materials[nyu_like.room.shell.face_materials[0]].kind == "plain"
    assert len(learnable.room.furniture) > len(nyu_like.room.furniture)
    assert {"crate", "column", "stand"} & {b.kind for b in learnable.room.furniture}

    def textureless(preset: str) -> float:
        """Fraction of 32×32-pixel blocks whose grey levels vary by less than 2 (std), over 3 rooms."""
        fractions = []
        for index in range(3):
            scene = make_scene(SEED, index, 1, preset=preset)
            rgb, _ = render_pinhole(scene.room, scene.trajectory.pose([0.2])[0])
            grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
            blocks = grey.reshape(15, 32, 20, 32).transpose(0, 2, 1, 3).reshape(300, -1)
            fractions.append(float((blocks.std(axis=1) < 2.0).mean()))
        return float(np.mean(fractions))

    # Texture everywhere: plain wall and ceiling patches, common in the NYU-like rooms, are rare here.
    assert textureless("learnable") < 0.5 * textureless("nyu-like")


@pytest.mark.slow
def test_streams_are_asynchronous_and_named_like_the_raw_set(tiny_world: Path) -> None:
    listing = list_scene(tiny_world / "raw" / "synthetic_0001")
    assert len(listing.rgb) == len(listing.depth) == len(listing.accel) == TINY["frames"] and not listing.problems
    rgb_t = np.array([f.timestamp for f in listing.rgb])
    depth_t = np.array([f.timestamp for f in listing.depth])
    assert np.all(np.abs(np.diff(rgb_t) - 1 / 30) <= 2 * TIMESTAMP_JITTER_S + 1e-5)
    lag = depth_t - rgb_t
    assert np.all(lag >= DEPTH_DELAY_RANGE_S[0] - 2 * TIMESTAMP_JITTER_S - 1e-5)
    assert np.all(lag <= DEPTH_DELAY_RANGE_S[1] + 2 * TIMESTAMP_JITTER_S + 1e-5)
    index = (tiny_world / "raw" / "synthetic_0001" / "INDEX.txt").read_text().split()
    assert sorted(index) == sorted(f.name for f in listing.rgb + listing.depth + listing.accel)
    assert read_ppm(listing.rgb[0].path, expected_size=(RAW_WIDTH, RAW_HEIGHT)).dtype == np.uint8
    assert read_pgm(listing.depth[0].path, expected_size=(RAW_WIDTH, RAW_HEIGHT)).max() <= KINECT_INVALID


def test_a_frame_step_keeps_every_kth_frame_of_the_stream_and_half_resolution_rendering_stays_close(
    tmp_path: Path,
) -> None:
    make_demo_world(tmp_path / "w", seed=SEED, **{**TINY, "frame_step": 6, "render_step": 2})
    listing = list_scene(tmp_path / "w" / "raw" / "synthetic_0001")
    rgb_t = np.array([f.timestamp for f in listing.rgb])
    assert np.all(np.abs(np.diff(rgb_t) - 6 / 30) <= 2 * TIMESTAMP_JITTER_S + 1e-5)
    scene = make_scene(SEED, 0, 3, frame_step=6)
    pose = scene.trajectory.pose([0.2])[0]
    full, half = render_raw_rgb(scene.room, pose).astype(float), render_raw_rgb(scene.room, pose, step=2).astype(float)
    assert full.shape == half.shape and np.abs(full - half).mean() < 8  # textures blur; the geometry stays
    depth_full, depth_half = render_raw_depth(scene.room, pose), render_raw_depth(scene.room, pose, step=2)
    valid = (depth_full < KINECT_INVALID) & (depth_half < KINECT_INVALID)
    assert np.median(np.abs(depth_full[valid].astype(float) - depth_half[valid])) <= 2


@pytest.mark.slow
def test_same_seed_same_bytes_and_other_seed_other_world(tiny_world: Path, tmp_path: Path) -> None:
    make_demo_world(tmp_path / "again", seed=SEED, **TINY)
    make_demo_world(tmp_path / "other", seed=SEED + 1, **TINY)
    first, again, other = file_hashes(tiny_world), file_hashes(tmp_path / "again"), file_hashes(tmp_path / "other")
    assert first == again
    assert len(first) == 3 * TINY["frames"] + 4  # r, d, a per frame, INDEX.txt, two .mat, world.json
    assert not set(first.items()) & set(other.items())  # different names or bytes everywhere
    # Scenes do not depend on the number of frames (or of scenes) asked for.
    short, long = make_scene(SEED, 0, 5), make_scene(SEED, 0, 50)
    np.testing.assert_array_equal(short.trajectory.pose(short.rgb_times), long.trajectory.pose(long.rgb_times[:5]))
    assert [b.centre.tolist() for b in short.room.furniture] == [b.centre.tolist() for b in long.room.furniture]


def test_refuses_a_non_empty_output(tiny_world: Path) -> None:
    with pytest.raises(WorldError, match="not an empty folder"):
        make_demo_world(tiny_world, seed=SEED, **TINY)


def test_labeled_files_have_the_real_layout(tiny_world: Path, tmp_path: Path) -> None:
    labeled, splits = tiny_world / "labeled" / LABELED_NAME, tiny_world / "labeled" / SPLITS_NAME
    assert labeled.read_bytes()[:19] == b"MATLAB 7.3 MAT-file"
    assert scipy.io.matlab.matfile_version(str(labeled)) == (2, 0)
    items = labeled_items(
        [make_scene(SEED, 0, TINY["frames"])], [make_scene(SEED, 0, 1, "test")], TINY["test_frames"], SEED
    )
    n = len(items)
    mat = scipy.io.loadmat(str(splits))
    test, train = mat["testNdxs"], mat["trainNdxs"]
    assert test.dtype == train.dtype == np.float64 and test.shape == (TINY["test_frames"], 1) and train.shape[1] == 1
    assert sorted(test.ravel().tolist() + train.ravel().tolist()) == list(range(1, n + 1))
    with h5py.File(labeled, "r") as f:
        assert f["images"].shape == (n, 3, 640, 480) and f["images"].dtype == np.uint8
        assert f["depths"].shape == (n, 640, 480) and f["depths"].dtype == np.float32
        assert f["images"].attrs["MATLAB_class"] == b"uint8" and f["depths"].attrs["MATLAB_class"] == b"single"
        for k, item in enumerate(items):
            rgb, depth = render_pinhole(item.scene.room, item.scene.trajectory.pose([item.time])[0])
            np.testing.assert_array_equal(f["images"][k].transpose(2, 1, 0), rgb)
            np.testing.assert_array_equal(f["depths"][k].T, depth)
            assert (k + 1 in test) == (item.split == "test") == item.scene.name.startswith("synthetic_test_")
    world = json.loads((tiny_world / "world.json").read_text())
    assert [i["index"] for i in world["labeled"]["items"] if i["split"] == "test"] == sorted(test.ravel().astype(int))
    # build-testset reads it as it reads the real file.
    manifest = build_nyu_testset(labeled, splits, tmp_path / "nyu.h5", write=WriteOptions(progress=False))
    assert manifest["num_images"] == TINY["test_frames"]


@pytest.fixture(scope="module")
def world_shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 26-frame synthetic scene (default sampling: 6 frames, 2 samples) in shards with depth."""
    root = tmp_path_factory.mktemp("shards_world")
    synthetic_world_shards(root, preset="nyu-like", scenes=1, frames=26, seed=SEED, build_options=["--workers", "1"])
    return root


@pytest.mark.slow
def test_build_shards_with_depth_on_a_synthetic_scene(world_shards: Path) -> None:
    out, tmp_path = world_shards / "world", world_shards
    scene = make_scene(SEED, 0, 26, preset="nyu-like")
    assert not scene_matches(scene.name, read_scene_list(NYU_TEST_RAW_RGB))  # not excluded as a test scene
    plan, _ = plan_scene(out / "raw" / scene.name, out / "raw", SamplingParams(), strict=True)
    shard = next((tmp_path / "shards" / "shards").glob("*.h5"))
    with h5py.File(shard, "r") as f:
        names = [n.decode() for n in f["frame_names"][:]]
        frames, depths = f["frames"][:], f["depth"][:]
    assert names == [f"{scene.name}/{frame.rgb.name}" for frame in plan.frames] and len(names) == 6
    for k, frame in enumerate(plan.frames):
        # Depth: the projected depth frame equals the RGB camera's depth at the *depth* frame's time.
        pose = scene.trajectory.pose([frame.depth.timestamp - scene.start_time])[0]
        truth = resize_nearest(np.ascontiguousarray(crop(render_pinhole(scene.room, pose)[1])), TRAIN_SIZE)
        # The depth camera sees the NYU evaluation window (≈ rows 16:256, cols 13:307 at 320×256).
        assert (depths[k][16:256, 16:304] > 0).mean() > 0.99
        keep = ~depth_edges(truth, grow=2) & (depths[k] > 0)
        relative = (np.abs(depths[k] - truth) / truth)[keep]
        assert np.median(relative) < 0.01 and (relative < 0.02).mean() >= 0.9
        # RGB: the shard frame is the undistorted, cropped, resized pinhole view at the RGB time.
        rgb = render_pinhole(scene.room, scene.trajectory.pose([frame.rgb.timestamp - scene.start_time])[0])[0]
        expected = resize_rgb(np.ascontiguousarray(crop(rgb)))
        assert np.abs(frames[k].astype(np.int16) - expected).mean() < 1.5


def test_ground_truth_pose_and_depth_warp_the_source_onto_the_target(world_shards: Path) -> None:
    shard = next((world_shards / "shards" / "shards").glob("*.h5"))
    with h5py.File(shard, "r") as f:
        names = [n.decode() for n in f["frame_names"][:]]
        frames, depths, samples, K = f["frames"][:], f["depth"][:], f["samples"][:], f.attrs["K"]
    K = torch.tensor(K, dtype=torch.float32)[None]

    def image(i: int) -> torch.Tensor:
        return torch.from_numpy(frames[i]).permute(2, 0, 1).float()[None] / 255

    for target, before, after in samples:
        depth = torch.from_numpy(depths[target])[None, None]
        valid = (depth > 0).float()
        for source in (before, after):
            poses = {i: ground_truth_pose(names[i], SEED, "nyu-like") for i in (target, source)}
            errors = {}
            for label, T in (
                ("truth", np.linalg.inv(poses[source]) @ poses[target]),
                ("identity", np.eye(4)),
                ("inverse", np.linalg.inv(poses[target]) @ poses[source]),
            ):
                synth = warp(
                    image(source),
                    depth.clamp(min=0.5),
                    torch.tensor(T, dtype=torch.float32)[None],
                    K,
                    torch.linalg.inv(K),
                )
                errors[label] = float(((synth - image(target)).abs().mean(1, keepdim=True) * valid).sum() / valid.sum())
            assert errors["truth"] < 0.02 and errors["truth"] < 0.25 * min(errors["identity"], errors["inverse"]), (
                errors
            )


def test_ground_truth_pose_refuses_a_frame_that_is_not_synthetic() -> None:
    with pytest.raises(ValueError, match="not a synthetic training RGB frame"):
        ground_truth_pose("bedroom_0001/r-1294851097.528505-2321469380.ppm")
