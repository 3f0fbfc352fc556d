"""Planning a shard build (`indoor-prep build-shards`, stage 1 of 3; then `processing`, `writing`).

The build's configuration (what goes into the shards, how to run) and its plan: discover and select
scenes, list and synchronise each (file names only), choose the sample triplets and so the frames
to decode, group whole scenes into shards. No image is read.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from indoordepth import __version__
from indoordepth.errors import IndoorDepthError
from indoordepth.options import non_negative_int, option, positive_int
from indoordepth.pipeline.lines import LineParams
from indoordepth.pipeline.planes import SuperpixelParams
from indoordepth.pipeline.rawio import (
    FrameFile,
    list_scene,
    scan_root,
    synchronise,
    text_name,
)
from indoordepth.pipeline.sampling import SamplingParams, make_triplets
from indoordepth.pipeline.shards import (
    COMPRESSIONS,
    SCHEMA_VERSION,
    compression_filters,
)
from indoordepth.pipeline.splits import NYU_TEST_RAW_RGB, read_scene_list, scene_matches
from indoordepth.provenance import sha256_json


class BuildError(IndoorDepthError):
    """A problem that stops the build (bad arguments, a refused OUT_DIR, a --strict failure)."""


@dataclass(frozen=True)
class PrepConfig:
    """Everything that determines the shards' contents (the paper's preprocessing by default)."""

    sampling: SamplingParams = field(default_factory=SamplingParams)
    superpixels: SuperpixelParams = field(default_factory=SuperpixelParams)
    lines: LineParams = field(default_factory=LineParams)
    with_depth: bool = option(
        False, help="also store the synchronised Kinect depth, projected into the RGB camera (metres)"
    )
    compression: str = option(
        "lzf",
        help="HDF5 compression of frames, planes and depth (lzf: best build and read speed for "
        "its size, see benchmarks/prep_throughput.py)",
        choices=COMPRESSIONS,
    )
    shard_frames: int = option(
        2000,
        help="close a shard once it holds this many frames (whole scenes per shard)",
        argtype=positive_int,
    )

    def __post_init__(self) -> None:
        compression_filters(self.compression)
        if self.shard_frames < 1:
            raise ValueError(f"shard frames must be >= 1, got {self.shard_frames}")

    def as_dict(self) -> dict[str, Any]:
        return {"schema_version": SCHEMA_VERSION, "package_version": __version__, **asdict(self)}

    def fingerprint(self) -> str:
        return sha256_json(self.as_dict())


def parse_partition(text: str) -> tuple[int, int]:
    """argparse type: 'I/N' → (I, N) with 1 <= I <= N."""
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N (e.g. 2/4), got {text!r}") from None
    if not 1 <= index <= count:
        raise argparse.ArgumentTypeError(f"expected 1 <= I <= N, got {text!r}")
    return index, count


@dataclass(frozen=True)
class RunOptions:
    """How to build, not what: these never change the shards' bytes."""

    workers: int = option(0, help="parallel processes over scenes; 0 = one per available CPU", argtype=non_negative_int)
    partition: tuple[int, int] = option(
        (1, 1),
        help="build only shards I, I+N, I+2N, … of the plan (1-based), for N machines; join with merge",
        argtype=parse_partition,
        metavar="I/N",
        default_text="1/1",
    )
    hash_inputs: bool = option(False, help="record the sha256 of every raw file used")
    strict: bool = option(False, help="stop at the first bad file or scene instead of skipping and recording it")
    progress: bool = option(True, help="no progress bar")


@dataclass(frozen=True)
class PlannedFrame:
    """One synchronised frame pair that some sample uses."""

    rgb: FrameFile
    depth: FrameFile


@dataclass
class ScenePlan:
    name: str
    path: Path
    rel_path: str
    frames: list[PlannedFrame]
    samples: list[tuple[int, int, int]]  # indices into frames


@dataclass
class ShardPlan:
    index: int
    scenes: list[ScenePlan]

    @property
    def name(self) -> str:
        return f"train-{self.index:05d}"

    @property
    def num_frames(self) -> int:
        return sum(len(s.frames) for s in self.scenes)


@dataclass(frozen=True)
class SceneFilter:
    """A scene list (`read_scene_list`) and why a scene it leaves out is left out."""

    names: set[str]
    reason: str  # e.g. "held out: in the 654 test list (…)"


@dataclass(frozen=True)
class SceneSelection:
    """Which scene folders under RAW_ROOT to build: those a list names, less those another names."""

    scenes: Path | None = option(
        None,
        help="only the scenes named in FILE (e.g. data_manifests/nyu_train_scenes_284_hu.txt); "
        "default: every scene under RAW_ROOT",
        metavar="FILE",
    )
    exclude_scenes: str = option(
        str(NYU_TEST_RAW_RGB),
        help="leave out the scenes named in FILE; 'none' excludes nothing (default: "
        f"{NYU_TEST_RAW_RGB}, the scenes of the 654 NYUv2 test images)",
        metavar="FILE",
    )

    def filters(self) -> tuple[SceneFilter | None, SceneFilter | None]:
        """(include, exclude): the scene lists read, each with the reason it gives a scene it leaves out."""
        excluded = (
            f"held out: in the 654 test list ({NYU_TEST_RAW_RGB.name})"
            if self.exclude_scenes == str(NYU_TEST_RAW_RGB)
            else f"in --exclude-scenes {self.exclude_scenes}"
        )
        return _scene_filter(self.scenes, f"not in --scenes {self.scenes}"), _scene_filter(
            self.exclude_scenes, excluded
        )


def _scene_filter(value: str | Path | None, reason: str) -> SceneFilter | None:
    if value is None or str(value) == "none":
        return None
    return SceneFilter(read_scene_list(Path(value)), reason)


@dataclass
class BuildPlan:
    root: Path
    scenes: list[ScenePlan]
    shards: list[ShardPlan]
    skipped: list[dict[str, str]]
    excluded: list[dict[str, str]]  # {"scene", "reason"}: left out by --scenes / --exclude-scenes
    unmatched: list[str]  # names of --scenes that match no scene folder found

    def digest(self) -> str:
        """Checksum of the shard plan: which frames of which scene go into which shard."""
        return sha256_json(
            [[sh.name, [[sc.name, [f.rgb.path.name for f in sc.frames]] for sc in sh.scenes]] for sh in self.shards]
        )


def skip_entry(item: str, reason: str) -> dict[str, str]:
    return {"item": item, "reason": reason}


def select_scenes(
    scene_dirs: list[Path], names: dict[Path, str], include: SceneFilter | None, exclude: SceneFilter | None
) -> tuple[list[Path], list[dict[str, str]]]:
    """Scene folders named by `include` (all if None) and not by `exclude`, and the others with the reason
    (`names`: each folder's scene name, `text_name`)."""
    chosen, excluded = [], []
    for path in scene_dirs:
        name = names[path]
        if include is not None and not scene_matches(name, include.names):
            excluded.append({"scene": name, "reason": include.reason})
        elif exclude is not None and scene_matches(name, exclude.names):
            excluded.append({"scene": name, "reason": exclude.reason})
        else:
            chosen.append(path)
    return chosen, excluded


def plan_scene(path: Path, root: Path, sampling: SamplingParams, strict: bool) -> tuple[ScenePlan | None, list[dict]]:
    """List and synchronise one scene and choose its samples; no image is read.

    The scene is named by `text_name` of its folder (its shards and manifest hold that name). A
    scene without a sample gives None, the reason last in its skipped items.
    """
    name = text_name(path.name)
    listing = list_scene(path)
    skipped = [skip_entry(f"{name}/{text_name(p.name)}", reason) for p, reason in listing.problems]
    if strict and listing.problems:
        bad, reason = listing.problems[0]
        raise BuildError(f"{bad}: {reason}")
    pairs = synchronise(listing.depth, listing.rgb)
    unpaired = len(listing.rgb) - len({rgb for _, rgb in pairs})
    if pairs and unpaired:
        # Depth is the primary stream: an RGB frame no depth frame is paired with is never used.
        skipped.append(
            skip_entry(
                name,
                f"{unpaired} of {len(listing.rgb)} RGB frames have no depth frame "
                f"(missing d-*.pgm?) and are not used; samples are taken over the "
                f"{len(pairs)} synchronised frames",
            )
        )
    problem = None
    if not listing.rgb or not listing.depth:
        problem = f"no {'RGB (r-*.ppm)' if not listing.rgb else 'depth (d-*.pgm)'} frames"
    elif len(pairs) < sampling.min_frames:
        problem = (
            f"too few frames: {len(pairs)} synchronised, a sample needs {sampling.min_frames} "
            f"(2 × --source-offset {sampling.source_offset} + 1)"
        )
    triplets = make_triplets(len(pairs), sampling) if problem is None else []
    if problem is None and not triplets:
        problem = (
            f"no target has both sources: {len(pairs)} frames, targets every --stride {sampling.stride} "
            f"from the first, sources ±{sampling.source_offset}"
        )
    if problem is not None:
        if strict:
            raise BuildError(f"{path}: {problem}")
        return None, skipped + [skip_entry(name, problem)]
    used = sorted({i for t in triplets for i in t})
    local = {pair_index: k for k, pair_index in enumerate(used)}
    frames = [PlannedFrame(rgb=listing.rgb[pairs[i][1]], depth=listing.depth[pairs[i][0]]) for i in used]
    samples = [(local[t], local[b], local[a]) for t, b, a in triplets]
    return ScenePlan(name, path, path.relative_to(root).as_posix(), frames, samples), skipped


def group_shards(scenes: list[ScenePlan], shard_frames: int) -> list[ShardPlan]:
    """Consecutive whole scenes per shard; a shard closes once it holds `shard_frames` frames."""
    shards: list[ShardPlan] = []
    current: list[ScenePlan] = []
    count = 0
    for scene in scenes:
        current.append(scene)
        count += len(scene.frames)
        if count >= shard_frames:
            shards.append(ShardPlan(len(shards), current))
            current, count = [], 0
    if current:
        shards.append(ShardPlan(len(shards), current))
    return shards


def no_sample_message(root: Path, count: int, reasons: Counter[str], sampling: SamplingParams) -> str:
    """Why none of the `count` selected scenes gives a sample (`reasons`: scenes per reason) and what to do."""
    listed = "; ".join(f"{n} scene(s): {reason}" for reason, n in reasons.most_common(3))
    more = f"; … ({len(reasons) - 3} other reasons)" if len(reasons) > 3 else ""
    if all(reason.startswith(("no RGB", "no depth")) for reason in reasons):
        advice = "each scene folder needs both r-*.ppm and d-*.pgm frames: is RAW_ROOT the raw NYUv2 download?"
    else:
        advice = (
            f"with --stride {sampling.stride} --source-offset {sampling.source_offset} a scene needs "
            f"{sampling.min_frames} frames: for short scenes give a smaller --source-offset (and --stride), "
            "e.g. --stride 1 --source-offset 1 (3 frames a scene)"
        )
    return f"{root}: none of the {count} selected scenes gives a sample ({listed}{more}); {advice}"


def make_plan(
    root: Path, config: PrepConfig, include: SceneFilter | None, exclude: SceneFilter | None, strict: bool = False
) -> BuildPlan:
    """Plan a build over the selected scenes of `root` (a root of scene folders or of part folders)."""
    root = Path(root)
    found = scan_root(root)
    if not found.scenes:
        raise BuildError(
            f"{root}: no scene folders found (a scene folder, e.g. bedroom_0001, holds the raw "
            "r-*.ppm and d-*.pgm files, directly in RAW_ROOT or in part folders like bedrooms_part1)"
        )
    names = {p: text_name(p.name) for p in found.scenes + found.empty}
    scene_dirs, excluded = select_scenes(found.scenes, names, include, exclude)
    unmatched = (
        sorted(n for n in include.names if not any(scene_matches(name, {n}) for name in names.values()))
        if include is not None
        else []
    )
    if not scene_dirs:
        filtered = "; ".join(f"{n} {reason}" for reason, n in Counter(e["reason"] for e in excluded).items())
        raise BuildError(
            f"{root}: no scene selected: all {len(found.scenes)} scene folders found are filtered out "
            f"({filtered}; check --scenes / --exclude-scenes)"
        )
    empty, _ = select_scenes(found.empty, names, include, exclude)
    if strict and empty:
        raise BuildError(f"{empty[0]}: empty scene folder (no r-*.ppm or d-*.pgm file)")
    scenes = []
    skipped = [
        skip_entry(p.relative_to(root).as_posix(), "empty scene folder: no r-*.ppm or d-*.pgm file") for p in empty
    ]
    reasons: Counter[str] = Counter()
    for path in scene_dirs:
        scene, scene_skips = plan_scene(path, root, config.sampling, strict)
        skipped += scene_skips
        if scene is not None:
            scenes.append(scene)
        else:
            reasons[scene_skips[-1]["reason"]] += 1
    if not scenes:
        raise BuildError(no_sample_message(root, len(scene_dirs), reasons, config.sampling))
    return BuildPlan(root, scenes, group_shards(scenes, config.shard_frames), skipped, excluded, unmatched)
