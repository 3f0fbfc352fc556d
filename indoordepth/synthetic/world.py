"""A synthetic NYU Depth V2: rendered rooms written in the raw layout and the labeled .mat layout.

`make_demo_world(OUT, …)` writes

    OUT/raw/synthetic_0001/…       one raw scene per training scene, exactly as the Kinect download:
                                   r-<t>-<k>.ppm  RGB through RGB_K *with RGB_DIST applied* (distorted)
                                   d-<t>-<k>.pgm  Kinect disparity from the depth camera (DEPTH_K,
                                                  DEPTH_DIST), little-endian, 2047 = no reading
                                   a-<t>-<k>.dump, INDEX.txt
    OUT/labeled/nyu_depth_v2_labeled.mat   MATLAB v7.3 (HDF5): images (N, 3, 640, 480) uint8,
                                   depths (N, 640, 480) float32 metres, undistorted (pinhole RGB_K)
    OUT/labeled/splits.mat         MATLAB v5: testNdxs, trainNdxs, 1-based (n, 1) float64
    OUT/world.json                 what was generated (scenes, frames, speeds, labeled items)

The labeled set holds frames of held-out test scenes (`synthetic_test_0001`, …; in testNdxs, never
written to raw/) and LABELED_PER_TRAIN_SCENE frames of each training scene (in trainNdxs), in a
seeded shuffled order like the real file. Its images have no white border (the real ones do; the
evaluation crop removes it either way); its depths are the exact z-depth in the RGB camera, not
clipped (the evaluation mask 0.01 < d < 10 m applies).

The RGB and depth streams are asynchronous like the real Kinect: both at 30 Hz with ±2 ms jitter,
depth a per-scene 3–12 ms after RGB (less than half a frame, so each depth frame pairs with the
RGB frame of its index), and each frame is rendered at its own timestamp, i.e. its own pose.
Everything is a function of (seed, scene index): train scene i draws from SeedSequence([seed, 0,
i]), test scene i from SeedSequence([seed, 1, i]), so adding scenes never changes existing ones.
The .mat files are written by `matfiles`.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path
from typing import Any, overload

import cv2
import numpy as np
from joblib import Parallel, delayed
from tqdm import tqdm

import indoordepth
from indoordepth import __version__
from indoordepth.camera import (
    DEPTH_DIST,
    DEPTH_K,
    DEPTH_TO_RGB_ROTATION,
    DEPTH_TO_RGB_TRANSLATION,
    KINECT_MIN_DEPTH_M,
    MAX_DEPTH_M,
    RAW_HEIGHT,
    RAW_WIDTH,
    RGB_DIST,
    RGB_K,
    encode_kinect_disparity,
    pixel_centres,
    undistorted_rays,
)
from indoordepth.errors import IndoorDepthError
from indoordepth.files import atomic_write_json, make_folder
from indoordepth.machine import available_cpus
from indoordepth.options import non_negative_int, option, positive_int
from indoordepth.pipeline.rawscene import KINECT_FPS, write_raw_scene
from indoordepth.synthetic.matfiles import write_labeled_mat, write_splits_mat
from indoordepth.synthetic.raycast import RayGrid, cast
from indoordepth.synthetic.room import Room, make_room, random_room_size
from indoordepth.synthetic.textures import shade
from indoordepth.synthetic.trajectory import (
    HandheldTrajectory,
    WalkTrajectory,
    make_handheld_trajectory,
    make_walk_trajectory,
    motion_speeds,
)

FORMAT = "indoordepth-synthetic-world"
SCHEMA_VERSION = 1
# The defaults are the demo's world. Many short scenes rather than a few long ones: depth must
# generalise to unseen rooms, and a frame rendered is a frame trained on. Each scene is 3 frames
# 0.2 s apart (every 6th of the 30 Hz stream), one sample with sources ±1 frame; 8 test rooms of 6
# images make the held-out measure less noisy than 4 (docs/learning.md).
DEFAULT_SCENES, DEFAULT_FRAMES, DEFAULT_FRAME_STEP = 256, 3, 6
DEFAULT_TEST_SCENES, DEFAULT_TEST_FRAMES = 8, 6
DEFAULT_SEED = 0
# "nyu-like": hand-held NYU motion (rotation-heavy, tens of °/s) in rooms of pastel, nearly
# texture-free walls, as the real set. "learnable": a walk (0.5–1 m/s forward and sideways,
# ≤ 15 °/s of rotation) through rooms with texture on every surface and free-standing furniture —
# parallax and gradients that a pose network trained from random weights on a CPU budget can
# follow. "oblique": the learnable world's rooms and walk, the camera turned 35–55° off the walking
# direction to a random side (`trajectory.WALK_HEADING_OFFSETS_DEG`). "steady" (the default, the
# demo's): the oblique walk always to the same side, with a quarter of the sway (docs/learning.md).
PRESETS: tuple[str, ...] = ("steady", "oblique", "learnable", "nyu-like")
DEFAULT_PRESET = "steady"
# preset → (camera path: a walk style or "handheld", room style)
_PRESET_PARTS = {
    "steady": ("steady", "learnable"),
    "oblique": ("oblique", "learnable"),
    "learnable": ("forward", "learnable"),
    "nyu-like": ("handheld", "nyu-like"),
}
TIMESTAMP_JITTER_S = 0.002
# Raw training frames rendered with one ray per pixel (1) or per 2×2 block (2, then upsampled). The
# pipeline reduces 608×448 to 320×256 and the demo trains at 96×64, so a 2×2 block is still several
# rays per training pixel; the labeled test images are always rendered at every pixel.
RENDER_STEPS = (1, 2)
DEFAULT_RENDER_STEP = 2
# The build of a world of the defaults (every frame with both sources a target, sources ±1 frame;
# superpixels at 160×128, 5× faster and ample for the demo's 96×64; the exact depth kept for
# validation and the layout prior) is the build-shards config configs/demo_build.yaml.
DEMO_SOURCE_OFFSET = 1
DEMO_BUILD_CONFIG = Path("configs") / "demo_build.yaml"  # from the repository root
DEPTH_DELAY_RANGE_S = (0.003, 0.012)  # + jitter stays < half a frame: depth i pairs with RGB i
FIRST_FRAME_S = 0.01  # scene-relative time of frame 0 (keeps jittered times positive)
SCENE_START_TIME = 1300000000.0  # Unix time of training scene 0; scenes are 1000 s apart
LABELED_PER_TRAIN_SCENE = 2  # frames of each training scene in the labeled set (trainNdxs)
# Training scenes with labeled frames: like the real file's trainNdxs nothing reads them, and each
# costs a full-resolution render, so a world of many short scenes labels only its first ones.
LABELED_TRAIN_SCENES = 16
LABELED_TEST_SPACING_S = 0.7  # time between the labeled frames of a test scene
LABELED_NAME, SPLITS_NAME = "nyu_depth_v2_labeled.mat", "splits.mat"


# ------------------------------------------------------------------------------- NYU cameras


@cache
def camera_rays(camera: str, step: int = 1) -> RayGrid:
    """The rays of a 640×480 NYU camera (normalised coordinates (x/z, y/z), row-major).

    camera: 'rgb_raw' (distorted NYU RGB: the undistorted ray of each distorted pixel,
    cv2.undistortPoints with RGB_K, RGB_DIST), 'rgb_pinhole' (RGB_K, no distortion, as the
    undistorted pipeline images and the labeled set) or 'depth_raw' (DEPTH_K, DEPTH_DIST).
    step: one ray per step×step block of pixels, through the block's centre (1: every pixel).
    Built once per camera and shared: do not modify.
    """
    if step not in RENDER_STEPS:
        raise ValueError(f"render step must be one of {RENDER_STEPS}, got {step}")
    if camera == "rgb_pinhole":
        normalised = (pixel_centres(step) - RGB_K[:2, 2]) / np.array([RGB_K[0, 0], RGB_K[1, 1]])
    elif camera in ("rgb_raw", "depth_raw"):
        K, dist = (RGB_K, RGB_DIST) if camera == "rgb_raw" else (DEPTH_K, DEPTH_DIST)
        normalised = undistorted_rays(K, dist, step)
    else:
        raise ValueError(f"unknown camera {camera!r} (expected rgb_raw, rgb_pinhole or depth_raw)")
    return RayGrid(normalised, RAW_WIDTH // step, RAW_HEIGHT // step)


def depth_camera_pose(rgb_pose: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world pose of the depth camera of the Kinect whose RGB camera is at `rgb_pose`.

    X_rgb = DEPTH_TO_RGB_ROTATION·X_depth + DEPTH_TO_RGB_TRANSLATION, so world ← depth is
    (world ← rgb)·(rgb ← depth).
    """
    rgb_from_depth = np.eye(4)
    rgb_from_depth[:3, :3] = DEPTH_TO_RGB_ROTATION
    rgb_from_depth[:3, 3] = DEPTH_TO_RGB_TRANSLATION
    return np.asarray(rgb_pose, dtype=np.float64) @ rgb_from_depth


def render_raw_rgb(room: Room, rgb_pose: np.ndarray, step: int = 1) -> np.ndarray:
    """(480, 640, 3) uint8 raw NYU RGB (lens distortion applied) seen from camera-to-world `rgb_pose`.

    step 2: one ray per 2×2 block, bilinearly upsampled (4× faster; see RENDER_STEPS).
    """
    image = shade(room, cast(room, rgb_pose, camera_rays("rgb_raw", step)))
    image = image.reshape(RAW_HEIGHT // step, RAW_WIDTH // step, 3)
    return image if step == 1 else cv2.resize(image, (RAW_WIDTH, RAW_HEIGHT), interpolation=cv2.INTER_LINEAR)


def render_pinhole(room: Room, rgb_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted RGB view through RGB_K: ((480, 640, 3) uint8, (480, 640) float32 z-depth, metres)."""
    hits = cast(room, rgb_pose, camera_rays("rgb_pinhole"))
    return shade(room, hits).reshape(RAW_HEIGHT, RAW_WIDTH, 3), hits.depth.reshape(RAW_HEIGHT, RAW_WIDTH)


def render_raw_depth(room: Room, rgb_pose: np.ndarray, step: int = 1) -> np.ndarray:
    """(480, 640) uint16 raw Kinect disparity from the depth camera of the Kinect at `rgb_pose`.

    step 2: one ray per 2×2 block, its disparity repeated over the block.
    """
    hits = cast(room, depth_camera_pose(rgb_pose), camera_rays("depth_raw", step))
    disparity = encode_kinect_disparity(hits.depth.reshape(RAW_HEIGHT // step, RAW_WIDTH // step))
    return disparity if step == 1 else np.repeat(np.repeat(disparity, step, axis=0), step, axis=1)


# ------------------------------------------------------------------------------------ scenes


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """One generated scene: its room, camera path and frame times (seconds from `start_time`)."""

    name: str
    split: str  # 'train' (raw sequence) or 'test' (labeled test frames only)
    room: Room
    trajectory: HandheldTrajectory | WalkTrajectory
    start_time: float  # Unix seconds of t = 0
    rgb_times: np.ndarray  # (F,) seconds from start_time
    depth_times: np.ndarray  # (F,) seconds from start_time
    depth_delay: float  # mean delay of the depth stream behind RGB, seconds
    files_seed: int  # seed of the raw file counters


def make_scene(
    seed: int, index: int, frames: int, split: str = "train", preset: str = DEFAULT_PRESET, frame_step: int = 1
) -> SyntheticScene:
    """Scene `index` (0-based) of `split` for `seed` and `preset`, with `frames` RGB and `frames` depth times.

    frame_step: the frames are every `frame_step`-th of the Kinect's 30 Hz stream (the raw download
    drops frames too), so a scene of few frames spans more motion.
    """
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    if frames < 1:
        raise ValueError(f"a scene needs at least 1 frame, got {frames}")
    if frame_step < 1:
        raise ValueError(f"frame step must be >= 1, got {frame_step}")
    if preset not in PRESETS:
        raise ValueError(f"world preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    room_rng, path_rng, time_rng, files_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence([seed, int(split == "test"), index]).spawn(4)
    )
    size = random_room_size(room_rng)
    path, style = _PRESET_PARTS[preset]
    trajectory: HandheldTrajectory | WalkTrajectory
    if path == "handheld":
        trajectory = make_handheld_trajectory(size, path_rng)
    else:
        trajectory = make_walk_trajectory(size, path_rng, path)
    room = make_room(size, room_rng, trajectory.path_points(), style=style)
    delay = float(time_rng.uniform(*DEPTH_DELAY_RANGE_S))
    ticks = FIRST_FRAME_S + np.arange(frames) * frame_step / KINECT_FPS
    rgb_times = ticks + time_rng.uniform(-TIMESTAMP_JITTER_S, TIMESTAMP_JITTER_S, frames)
    depth_times = ticks + delay + time_rng.uniform(-TIMESTAMP_JITTER_S, TIMESTAMP_JITTER_S, frames)
    name = f"synthetic_{index + 1:04d}" if split == "train" else f"synthetic_test_{index + 1:04d}"
    start = SCENE_START_TIME + 1000.0 * index + (500.0 if split == "test" else 0.0)
    return SyntheticScene(
        name, split, room, trajectory, start, rgb_times, depth_times, delay, int(files_rng.integers(2**31))
    )


@lru_cache(maxsize=256)
def _training_scene(seed: int, index: int, preset: str) -> SyntheticScene:
    return make_scene(seed, index, 1, preset=preset)  # room, path and start time do not depend on the frame count


def ground_truth_pose(frame_name: str, seed: int = DEFAULT_SEED, preset: str = DEFAULT_PRESET) -> np.ndarray:
    """Camera-to-world pose (4, 4) of a training RGB frame `synthetic_NNNN/r-<t>-<k>.ppm` of world (`seed`, `preset`).

    The frame's timestamp names its time on the scene's camera path, so this is exact. The
    target→source transform of a sample is inv(P_source) @ P_target.
    """
    folder, _, file = frame_name.partition("/")
    number = folder.removeprefix("synthetic_")
    if folder == number or not number.isdigit() or not file.startswith("r-"):
        raise ValueError(f"{frame_name!r} is not a synthetic training RGB frame (synthetic_NNNN/r-<t>-<k>.ppm)")
    scene = _training_scene(seed, int(number) - 1, preset)
    return scene.trajectory.pose([float(file.split("-")[1]) - scene.start_time])[0]


class _RenderedFrames(Sequence[np.ndarray]):
    """Frames rendered on access, so a scene is streamed to disk instead of held in memory."""

    def __init__(
        self, render: Callable[[Room, np.ndarray, int], np.ndarray], room: Room, poses: np.ndarray, step: int
    ) -> None:
        self._render, self._room, self._poses, self._step = render, room, poses, step

    def __len__(self) -> int:
        return len(self._poses)

    @overload
    def __getitem__(self, i: int) -> np.ndarray: ...

    @overload
    def __getitem__(self, i: slice) -> list[np.ndarray]: ...

    def __getitem__(self, i: int | slice) -> np.ndarray | list[np.ndarray]:
        if isinstance(i, slice):
            return [self[j] for j in range(len(self._poses))[i]]
        if not 0 <= i < len(self._poses):
            raise IndexError(i)
        return self._render(self._room, self._poses[i], self._step)


def write_scene(scene: SyntheticScene, raw_root: Path, render_step: int = 1) -> list[str]:
    """Render and write one training scene as `raw_root/<name>/`; returns the file names written."""
    rgb = _RenderedFrames(render_raw_rgb, scene.room, scene.trajectory.pose(scene.rgb_times), render_step)
    depth = _RenderedFrames(render_raw_depth, scene.room, scene.trajectory.pose(scene.depth_times), render_step)
    return write_raw_scene(
        Path(raw_root) / scene.name,
        rgb,
        depth,
        start_time=scene.start_time,
        seed=scene.files_seed,
        rgb_times=list(scene.start_time + scene.rgb_times),
        depth_times=list(scene.start_time + scene.depth_times),
    )


def _render_labeled(item: LabeledItem) -> tuple[np.ndarray, np.ndarray]:
    return render_pinhole(item.scene.room, item.scene.trajectory.pose([item.time])[0])


# ---------------------------------------------------------------------------- labeled files


@dataclass(frozen=True)
class LabeledItem:
    """One image of the labeled set: the pinhole view of `scene` at `time` seconds."""

    scene: SyntheticScene
    time: float
    split: str


def labeled_items(
    train: list[SyntheticScene], test: list[SyntheticScene], test_frames: int, seed: int
) -> list[LabeledItem]:
    """The labeled set in file order: test frames every LABELED_TEST_SPACING_S s of each test scene,
    LABELED_PER_TRAIN_SCENE raw RGB frames (evenly spread) of each of the first LABELED_TRAIN_SCENES
    training scenes, shuffled by seed."""
    items = [LabeledItem(s, LABELED_TEST_SPACING_S * (k + 0.5), "test") for s in test for k in range(test_frames)]
    for s in train[:LABELED_TRAIN_SCENES]:
        spread = np.linspace(0, len(s.rgb_times) - 1, LABELED_PER_TRAIN_SCENE + 2)[1:-1]
        picks = np.unique(spread.round().astype(int))
        items += [LabeledItem(s, float(s.rgb_times[k]), "train") for k in picks]
    order = np.random.default_rng(np.random.SeedSequence([seed, 2])).permutation(len(items))
    return [items[k] for k in order]


# ------------------------------------------------------------------------------------- world


class WorldError(IndoorDepthError):
    """A world that cannot be written where asked (an OUT that holds files)."""


@dataclass(frozen=True)
class WorldSummary:
    """What `make_demo_world` wrote and how long it took (timings are not part of world.json)."""

    out: Path
    scenes: list[str]
    test_scenes: list[str]
    labeled_images: int
    bytes: int  # total size of the files under `out`
    seconds: float
    seconds_per_scene: float  # rendering and writing one raw training scene, mean


def _speed_stats(values: np.ndarray) -> dict[str, float]:
    return {
        "min": round(float(values.min()), 4),
        "mean": round(float(values.mean()), 4),
        "max": round(float(values.max()), 4),
    }


def _scene_record(scene: SyntheticScene) -> dict[str, Any]:
    """world.json entry of a scene; camera speeds over its RGB frames (test scenes: 10 s at 30 Hz)."""
    times = scene.rgb_times
    if scene.split == "test" or len(times) < 2:
        times = FIRST_FRAME_S + np.arange(0.0, 10.0, 1 / KINECT_FPS)
    translation, rotation = motion_speeds(scene.trajectory.pose(times), times)
    return {
        "name": scene.name,
        "split": scene.split,
        "frames": len(scene.rgb_times) if scene.split == "train" else 0,
        "room_size_m": [round(x, 4) for x in scene.room.size],
        "objects": dict(sorted(Counter(b.kind for b in scene.room.furniture).items())),
        "start_time": scene.start_time,
        "depth_delay_s": round(scene.depth_delay, 6),
        "path_length_m": round(scene.trajectory.path_length, 4),
        "translation_speed_m_s": _speed_stats(translation),
        "rotation_speed_deg_s": _speed_stats(rotation),
    }


def _folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())


def demo_build_config() -> Path:
    """configs/demo_build.yaml of the source tree: the `indoor-prep build-shards --config` of a world of
    the defaults; WorldError if it is missing (an installed package without its source tree)."""
    path = Path(indoordepth.__file__).resolve().parents[1] / DEMO_BUILD_CONFIG
    if not path.is_file():
        raise WorldError(
            f"{path}: the demo's build-shards config is missing; it ships with the source tree "
            f"({DEMO_BUILD_CONFIG}), run from a checkout of the repository"
        )
    return path


def demo_frames(text: str) -> int:
    """argparse type: frames of a demo scene, enough for one sample of the demo's build (a frame and
    --source-offset frames on each side)."""
    value = int(text)
    minimum = 2 * DEMO_SOURCE_OFFSET + 1
    if value < minimum:
        raise argparse.ArgumentTypeError(
            f"must be >= {minimum}, got {value}: a sample is a frame with "
            f"{DEMO_SOURCE_OFFSET} on each side, so fewer frames never give one"
        )
    return value


@dataclass(frozen=True)
class WorldParams:
    """What `make_demo_world` renders besides where: its keywords, each with its make-demo option."""

    scenes: int = option(DEFAULT_SCENES, help="training scenes (raw sequences)", argtype=positive_int)
    frames: int = option(
        DEFAULT_FRAMES,
        help="RGB and depth frames per training scene (every --frame-step-th of the 30 Hz stream)",
        argtype=demo_frames,
    )
    test_scenes: int = option(DEFAULT_TEST_SCENES, help="held-out scenes of the labeled test set", argtype=positive_int)
    test_frames: int = option(DEFAULT_TEST_FRAMES, help="labeled test images per test scene", argtype=positive_int)
    seed: int = option(DEFAULT_SEED, help="world seed (same seed, same bytes)", argtype=non_negative_int)
    preset: str = option(
        DEFAULT_PRESET,
        help="steady: a walk (0.5–1 m/s) through richly textured rooms with free-standing "
        "furniture, the camera turned 35–55° off the walk, always to the same side, with little "
        "sway (what the demo trains on); oblique: the same to either side with the full sway "
        "(≤ 15 °/s); learnable: that walk looking ahead (±15°); nyu-like: hand-held, "
        "rotation-heavy motion in rooms of nearly plain walls, as the real NYUv2",
        choices=PRESETS,
    )
    frame_step: int = option(
        DEFAULT_FRAME_STEP,
        help="render every N-th frame of the 30 Hz stream (fewer frames for the same motion)",
        argtype=positive_int,
    )
    render_step: int = option(
        DEFAULT_RENDER_STEP,
        help="raw training frames: one ray per pixel (1) or per 2×2 block, upsampled (2: 4× faster)",
        choices=RENDER_STEPS,
    )
    workers: int = option(help="rendering processes (one per CPU)", factory=available_cpus, argtype=positive_int)
    progress: bool = option(True, help="no progress bar")


def _check_world_arguments(
    out: Path, scenes: int, frames: int, test_scenes: int, test_frames: int, frame_step: int, render_step: int
) -> None:
    """ValueError for counts below 1 or an unknown render step, WorldError for an `out` that is not empty."""
    for name, value in (
        ("scenes", scenes),
        ("frames", frames),
        ("test scenes", test_scenes),
        ("test frames", test_frames),
        ("frame step", frame_step),
    ):
        if value < 1:
            raise ValueError(f"number of {name} must be >= 1, got {value}")
    if render_step not in RENDER_STEPS:
        raise ValueError(f"render step must be one of {RENDER_STEPS}, got {render_step}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise WorldError(f"{out}: exists and is not an empty folder; remove it or choose another")


def _render_world(
    out: Path,
    train: list[SyntheticScene],
    items: list[LabeledItem],
    frames: int,
    render_step: int,
    workers: int | None,
    progress: bool,
) -> float:
    """The raw training scenes and the labeled .mat rendered into `out`; the seconds per training scene."""
    make_folder(out / "labeled")
    # Scenes are independent and seeded by their index: any worker count writes the same bytes.
    parallel = Parallel(n_jobs=workers or available_cpus(), return_as="generator")
    with tqdm(
        total=2 * frames * len(train) + len(items), unit="frame", desc="synthetic world", disable=not progress
    ) as bar:
        scene_started = time.perf_counter()
        for _ in parallel(delayed(write_scene)(scene, out / "raw", render_step) for scene in train):
            bar.update(2 * frames)
        scene_seconds = (time.perf_counter() - scene_started) / len(train)

        def labeled_frames() -> Iterator[tuple[np.ndarray, np.ndarray]]:
            for frame in parallel(delayed(_render_labeled)(item) for item in items):
                bar.update(1)
                yield frame

        write_labeled_mat(out / "labeled" / LABELED_NAME, labeled_frames(), len(items))
    return scene_seconds


def _world_record(
    seed: int,
    preset: str,
    frames: int,
    frame_step: int,
    render_step: int,
    scenes: list[SyntheticScene],
    items: list[LabeledItem],
    split_counts: tuple[int, int],
) -> dict[str, Any]:
    """world.json: how the world was made, its cameras, every scene and every labeled image.

    split_counts: (test, train) labeled images.
    """
    return {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "package_version": __version__,
        "seed": seed,
        "preset": preset,
        "frames_per_scene": frames,
        "fps": KINECT_FPS,
        "frame_step": frame_step,
        "render_step": render_step,
        "timestamp_jitter_s": TIMESTAMP_JITTER_S,
        "kinect_depth_range_m": [KINECT_MIN_DEPTH_M, MAX_DEPTH_M],
        "cameras": {
            "raw_rgb": "RGB_K with RGB_DIST applied (distorted, as the Kinect delivers it)",
            "raw_depth": "depth camera DEPTH_K with DEPTH_DIST, pose = RGB pose · depth→RGB extrinsics",
            "labeled": "pinhole RGB_K (undistorted), exact z-depth in the RGB camera, no white border",
        },
        "scenes": [_scene_record(s) for s in scenes],
        "labeled": {
            "file": f"labeled/{LABELED_NAME}",
            "splits": f"labeled/{SPLITS_NAME}",
            "images": len(items),
            "test": split_counts[0],
            "train": split_counts[1],
            # time_s: seconds from the scene's start_time; index: 1-based, as in splits.mat
            "items": [
                {"index": k + 1, "scene": item.scene.name, "split": item.split, "time_s": round(item.time, 6)}
                for k, item in enumerate(items)
            ],
        },
    }


def make_demo_world(
    out: Path,
    scenes: int = DEFAULT_SCENES,
    frames: int = DEFAULT_FRAMES,
    seed: int = DEFAULT_SEED,
    test_scenes: int = DEFAULT_TEST_SCENES,
    test_frames: int = DEFAULT_TEST_FRAMES,
    progress: bool = True,
    preset: str = DEFAULT_PRESET,
    frame_step: int = DEFAULT_FRAME_STEP,
    render_step: int = DEFAULT_RENDER_STEP,
    workers: int | None = None,
) -> WorldSummary:
    """Render `scenes` raw training scenes of `frames` frames and a labeled set into `out` (see module).

    frame_step: every frame_step-th frame of the 30 Hz stream (`make_scene`); render_step: rays per
    pixel of the raw frames (`RENDER_STEPS`); workers: rendering processes (None: one per CPU).
    `out` must not exist or be empty (a half-overwritten world would mix scenes). Deterministic:
    the same arguments give byte-identical files, for any number of workers.
    """
    out = Path(out)
    _check_world_arguments(out, scenes, frames, test_scenes, test_frames, frame_step, render_step)
    started = time.perf_counter()
    train = [make_scene(seed, i, frames, "train", preset, frame_step) for i in range(scenes)]
    test = [make_scene(seed, i, 1, "test", preset) for i in range(test_scenes)]
    items = labeled_items(train, test, test_frames, seed)
    scene_seconds = _render_world(out, train, items, frames, render_step, workers, progress)
    test_indices = [k + 1 for k, item in enumerate(items) if item.split == "test"]
    train_indices = [k + 1 for k, item in enumerate(items) if item.split == "train"]
    write_splits_mat(out / "labeled" / SPLITS_NAME, np.array(test_indices), np.array(train_indices))
    record = _world_record(
        seed, preset, frames, frame_step, render_step, train + test, items, (len(test_indices), len(train_indices))
    )
    atomic_write_json(out / "world.json", record)
    return WorldSummary(
        out=out,
        scenes=[s.name for s in train],
        test_scenes=[s.name for s in test],
        labeled_images=len(items),
        bytes=_folder_bytes(out),
        seconds=time.perf_counter() - started,
        seconds_per_scene=scene_seconds,
    )
