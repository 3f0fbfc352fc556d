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

import numpy as np

from indoordepth import __version__
from indoordepth.errors import IndoorDepthError
from indoordepth.options import non_negative_int, option, positive_int
from indoordepth.pipeline.lines import LineParams
from indoordepth.pipeline.planes import SuperpixelParams
from indoordepth.pipeline.rawio import (
    FrameFile,
    RawDataError,
    list_scene,
    scan_root,
    synchronise,
    text_name,
)
from indoordepth.pipeline.sampling import SamplingParams, make_triplets
from indoordepth.pipeline.sequences import (
    SEQUENCE_SOURCES,
    SOURCES,
    CameraOptions,
    SequenceListing,
    find_sequences,
    list_sequence,
    read_image,
    read_video_frames,
)
from indoordepth.pipeline.shards import (
    COMPRESSIONS,
    SCHEMA_VERSION,
    compression_filters,
)
from indoordepth.pipeline.spacing import REFERENCE_MOTION_PX, choose_offset, frames_of, motion_image
from indoordepth.pipeline.splits import NYU_TEST_RAW_RGB, read_scene_list, scene_matches
from indoordepth.provenance import sha256_json


class BuildError(IndoorDepthError):
    """A problem that stops the build (bad arguments, a refused OUT_DIR, a --strict failure)."""


@dataclass(frozen=True)
class SourceParams:
    """What RAW_ROOT holds, and the preprocessing of footage that the paper does not fix (docs/footage.md)."""

    source: str = option(
        "nyu",
        help="what RAW_ROOT holds: nyu (the raw NYUv2 layout), tum, 7scenes, scannet, frames (folders of images) "
        "or video (video files); docs/footage.md",
        choices=SOURCES,
    )
    crop: int | None = option(
        None,
        help="footage: px removed from every side before the crop to the network's aspect (default 0; NYU's "
        "16 px undistortion border is fixed)",
        argtype=non_negative_int,
        metavar="PX",
    )
    static_threshold: float = option(
        1.0,
        help="footage: drop a sample whose target differs from a source by less than this mean absolute grey "
        "level (0–255, at 80×64): a camera held still; 0 keeps every sample",
        metavar="LEVEL",
    )

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if not 0.0 <= self.static_threshold <= 255.0:
            raise ValueError(f"static threshold must be in 0..255, got {self.static_threshold}")

    @property
    def footage(self) -> bool:
        """True for every source but NYU's raw layout."""
        return self.source in SEQUENCE_SOURCES


@dataclass(frozen=True)
class PrepConfig:
    """Everything that determines the shards' contents (the paper's preprocessing by default)."""

    sampling: SamplingParams = field(default_factory=SamplingParams)
    source: SourceParams = field(default_factory=SourceParams)
    camera: CameraOptions = field(default_factory=CameraOptions)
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
        """Every parameter; NYU's builds record no source or camera section (their parameters, and so
        their records and manifests, are those of the builds before footage sources existed)."""
        values = asdict(self)
        if not self.source.footage:
            del values["source"], values["camera"]
        return {"schema_version": SCHEMA_VERSION, "package_version": __version__, **values}

    @property
    def crop(self) -> int:
        """Footage: px cropped from every side (0 unless --crop)."""
        return self.source.crop or 0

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
    """One scene's frames to decode and its samples; footage scenes carry their listing (camera, source)."""

    name: str
    path: Path
    rel_path: str
    frames: list[Any]  # PlannedFrame (NYU) or SequenceFrame (footage: `listing` set)
    samples: list[tuple[int, int, int]]  # indices into frames
    listing: SequenceListing | None = None  # footage: the sequence, its camera and what it left out
    spacing: tuple[int, int] = (0, 0)  # footage: (stride, source offset) in frames, as resolved for this scene

    def frame_keys(self) -> list[list[str | None]]:
        """The names of each frame's files (colour, depth), which the plan and the shard keys pin."""
        if self.listing is None:
            return [[f.rgb.path.name, f.depth.path.name] for f in self.frames]
        return [[f.name, f.depth.name if f.depth is not None else None] for f in self.frames]

    @property
    def frame_names(self) -> list[str]:
        """The colour file of each frame, as its shard names it after the scene."""
        return [str(keys[0]) for keys in self.frame_keys()]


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
    warnings: list[str] = field(default_factory=list)  # footage without intrinsics, scene folders linked twice, …

    def digest(self) -> str:
        """Checksum of the shard plan: which frames of which scene go into which shard."""
        return sha256_json([[sh.name, [[sc.name, sc.frame_names] for sc in sh.scenes]] for sh in self.shards])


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
    times = [listing.depth[d].timestamp for d, _ in pairs]
    stride, offset = frames_of(sampling.stride, times), frames_of(_frames_offset(sampling), times)
    problem = None
    if not listing.rgb or not listing.depth:
        problem = f"no {'RGB (r-*.ppm)' if not listing.rgb else 'depth (d-*.pgm)'} frames"
    else:
        problem = _sampling_problem(len(pairs), "synchronised", stride, offset, sampling)
    triplets = make_triplets(len(pairs), stride, offset) if problem is None else []
    if problem is not None:
        if strict:
            raise BuildError(f"{path}: {problem}")
        return None, skipped + [skip_entry(name, problem)]
    used = sorted({i for t in triplets for i in t})
    local = {pair_index: k for k, pair_index in enumerate(used)}
    frames = [PlannedFrame(rgb=listing.rgb[pairs[i][1]], depth=listing.depth[pairs[i][0]]) for i in used]
    samples = [(local[t], local[b], local[a]) for t, b, a in triplets]
    return ScenePlan(name, path, path.relative_to(root).as_posix(), frames, samples), skipped


def _motion_images(listing: SequenceListing, indices: set[int]) -> dict[int, np.ndarray]:
    """Frames `indices` of a sequence at the size its motion is measured at (`spacing.motion_image`)."""
    frames = listing.frames
    if listing.source == "video":
        decoded = read_video_frames(listing.path, {frames[i].index for i in indices})
        return {i: motion_image(decoded[frames[i].index]) for i in indices if frames[i].index in decoded}
    return {i: motion_image(read_image(frames[i].rgb)) for i in indices}


def auto_offset(listing: SequenceListing) -> tuple[int, dict[int, float]]:
    """`spacing.choose_offset` over the sequence's frames (decoded on demand, each once)."""
    cache: dict[int, np.ndarray] = {}

    def image(i: int) -> np.ndarray:
        if i not in cache:
            if listing.source == "video":  # one pass over the video for every frame a candidate needs
                wanted = set(range(len(listing.frames)))
                cache.update(_motion_images(listing, wanted))
            else:
                cache.update(_motion_images(listing, {i}))
        if i not in cache:
            raise RawDataError(listing.path, f"frame {i} does not decode")
        return cache[i]

    return choose_offset(len(listing.frames), image)


def plan_sequence(
    path: Path, root: Path, config: PrepConfig, strict: bool
) -> tuple[ScenePlan | None, list[dict], list[str]]:
    """List one footage sequence and choose its samples (`auto` reads the images it measures); no other image
    is read. Returns the plan (None without a sample, the reason last in its skipped items), the skipped items
    and the notes to log (the offset chosen, what the listing left out)."""
    source, sampling = config.source.source, config.sampling
    listing = list_sequence(source, path, root, config.camera)
    name = listing.name
    skipped = [skip_entry(f"{name}/{text_name(p.name)}", reason) for p, reason in listing.problems]
    skipped += [skip_entry(name, note) for note in listing.notes if "not used" in note]
    if strict and listing.problems:
        bad, reason = listing.problems[0]
        raise BuildError(f"{bad}: {reason}")
    if config.with_depth and not listing.has_depth:
        raise BuildError(f"{path}: --with-depth, but a {source} sequence has no depth")
    times = [f.timestamp for f in listing.frames]
    notes = [f"{name}: {note}" for note in listing.notes if "not used" not in note]
    stride = frames_of(sampling.stride, times)
    if sampling.source_offset == "auto":
        offset, measured = auto_offset(listing)
        tried = ", ".join(f"{k}: {v:.1f}" for k, v in measured.items())
        notes.append(
            f"{name}: --source-offset auto chose {offset} frame{'s' if offset != 1 else ''} (median image motion "
            "in px at 320×256 per "
            f"offset tried: {tried}; NYU's sources move it {REFERENCE_MOTION_PX:g})"
        )
    else:
        offset = frames_of(sampling.source_offset, times)
        if not isinstance(sampling.source_offset, int) or not isinstance(sampling.stride, int):
            notes.append(f"{name}: stride {stride} frames, source offset {offset} frames")
    problem = _sampling_problem(len(listing.frames), "usable", stride, offset, sampling)
    if problem is not None:
        if strict:
            raise BuildError(f"{path}: {problem}")
        return None, skipped + [skip_entry(name, problem)], notes
    triplets = make_triplets(len(listing.frames), stride, offset)
    used = sorted({i for t in triplets for i in t})
    local = {index: k for k, index in enumerate(used)}
    frames = [listing.frames[i] for i in used]
    samples = [(local[t], local[b], local[a]) for t, b, a in triplets]
    rel = path.relative_to(root).as_posix() if path != root else "."
    return ScenePlan(name, path, rel, frames, samples, listing, (stride, offset)), skipped, notes


def _frames_offset(sampling: SamplingParams) -> int | str:
    if sampling.source_offset == "auto":
        raise BuildError(
            "--source-offset auto measures the image motion of footage: give it with a --source other than nyu "
            "(NYU's offset is the paper's 10 frames, or give frames or seconds)"
        )
    return sampling.source_offset


def _sampling_problem(count: int, what: str, stride: int, offset: int, sampling: SamplingParams) -> str | None:
    """Why `count` frames, targets every `stride`, sources ±`offset` (frames) give no sample; None if they do."""
    spacing = f"--source-offset {sampling.source_offset}" + (
        f" = {offset} frames" if not isinstance(sampling.source_offset, int) else ""
    )
    if count < 2 * offset + 1:
        return f"too few frames: {count} {what}, a sample needs {2 * offset + 1} (2 × {spacing} + 1)"
    if not make_triplets(count, stride, offset):
        return (
            f"no target has both sources: {count} frames, targets every --stride {sampling.stride} "
            f"from the first, sources ±{offset}"
        )
    return None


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
        needs = f"{sampling.min_frames} frames" if sampling.in_frames else "2 × the offset + 1 frames"
        advice = (
            f"with --stride {sampling.stride} --source-offset {sampling.source_offset} a scene needs "
            f"{needs}: for short scenes give a smaller --source-offset (and --stride), "
            "e.g. --stride 1 --source-offset 1 (3 frames a scene)"
        )
    return f"{root}: none of the {count} selected scenes gives a sample ({listed}{more}); {advice}"


def _scene_folders(root: Path, config: PrepConfig) -> tuple[list[Path], list[Path], dict[Path, str], list[str]]:
    """(scene folders or video files, frameless folders, each one's scene name, warnings: the scene folders
    reached again through a symbolic link and left out) under RAW_ROOT for the source."""
    if config.source.footage:
        scenes = find_sequences(config.source.source, root)
        names = {p: text_name(p.stem if p.is_file() else p.name) for p in scenes}
        seen: dict[str, Path] = {}
        for path, name in names.items():
            if name in seen:
                raise BuildError(f"{path}: duplicate scene name {name!r} (also {seen[name]})")
            seen[name] = path
        return scenes, [], names, []
    found = scan_root(root)
    if not found.scenes:
        raise BuildError(
            f"{root}: no scene folders found (a scene folder, e.g. bedroom_0001, holds the raw "
            "r-*.ppm and d-*.pgm files, directly in RAW_ROOT or in part folders like bedrooms_part1; "
            "footage in another layout: --source, docs/footage.md)"
        )
    names = {p: text_name(p.name) for p in found.scenes + found.empty}
    return found.scenes, found.empty, names, found.alias_warnings()


def make_plan(
    root: Path, config: PrepConfig, include: SceneFilter | None, exclude: SceneFilter | None, strict: bool = False
) -> BuildPlan:
    """Plan a build over the selected scenes of `root` (a root of scene folders or of part folders; for
    footage, of sequences, or one sequence itself)."""
    root = Path(root)
    found_scenes, found_empty, names, warnings = _scene_folders(root, config)
    scene_dirs, excluded = select_scenes(found_scenes, names, include, exclude)
    unmatched = (
        sorted(n for n in include.names if not any(scene_matches(name, {n}) for name in names.values()))
        if include is not None
        else []
    )
    if not scene_dirs:
        filtered = "; ".join(f"{n} {reason}" for reason, n in Counter(e["reason"] for e in excluded).items())
        raise BuildError(
            f"{root}: no scene selected: all {len(found_scenes)} scene folders found are filtered out "
            f"({filtered}; check --scenes / --exclude-scenes)"
        )
    empty, _ = select_scenes(found_empty, names, include, exclude)
    if strict and empty:
        raise BuildError(f"{empty[0]}: empty scene folder (no r-*.ppm or d-*.pgm file)")
    scenes = []
    skipped = [
        skip_entry(p.relative_to(root).as_posix(), "empty scene folder: no r-*.ppm or d-*.pgm file") for p in empty
    ]
    unlisted: list[str] = []  # footage sequences that could not be listed, why
    reasons: Counter[str] = Counter()
    for path in scene_dirs:
        if config.source.footage:
            try:
                scene, scene_skips, notes = plan_sequence(path, root, config, strict)
            except RawDataError as err:  # a sequence that cannot be listed is skipped, as NYU's scenes without a sample
                if strict:
                    raise BuildError(str(err)) from err
                scene, scene_skips, notes = None, [skip_entry(names[path], str(err))], []
                unlisted.append(str(err))
            if scene is not None and scene.listing is not None:
                warnings += [w for w in scene.listing.warnings if w not in warnings]
            warnings += notes
        else:
            scene, scene_skips = plan_scene(path, root, config.sampling, strict)
        skipped += scene_skips
        if scene is not None:
            scenes.append(scene)
        else:
            reasons[scene_skips[-1]["reason"]] += 1
    if not scenes and len(unlisted) == len(scene_dirs):
        more = f" (and {len(unlisted) - 1} more sequence(s) that cannot be read)" if len(unlisted) > 1 else ""
        raise BuildError(unlisted[0] + more)
    if not scenes:
        raise BuildError(no_sample_message(root, len(scene_dirs), reasons, config.sampling))
    return BuildPlan(root, scenes, group_shards(scenes, config.shard_frames), skipped, excluded, unmatched, warnings)
