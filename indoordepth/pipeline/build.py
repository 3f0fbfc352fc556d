"""`indoor-prep build-shards`: raw NYUv2 scenes → planned samples → processed frames → shards + manifest.

Stages:
1. plan: discover and select scenes, list and synchronise each (file names only), choose the
   sample triplets and so the frames to decode, group whole scenes into shards;
2. process: per scene, in parallel, decode only the used frames, undistort, crop, resize,
   superpixels, lines (and depth);
3. write: append the scenes of each shard in order to a temporary `shards/.<name>.h5.<random>.tmp`,
   record it in `.build/<name>.json` and rename it when complete; the manifest is written last.

A re-run skips the shards whose record, checksum and raw input (names and sizes of every planned
file, and sha256 with --hash-inputs) still match, so a killed build resumes and a changed raw frame
is rebuilt. One build holds OUT_DIR at a time (`manifest.hold_folder`). A shard file that no record
of this folder describes is never overwritten. A write that fails (a full disk) removes the partial
shard and stops with one line. The worker processes exit when the build process dies, even by
kill -9.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from joblib.externals.loky import ProcessPoolExecutor
from joblib.externals.loky.process_executor import TerminatedWorkerError
from tqdm import tqdm

from indoordepth import __version__
from indoordepth.camera import RAW_HEIGHT, RAW_WIDTH
from indoordepth.errors import IndoorDepthError
from indoordepth.files import atomic_path, atomic_write_json, make_folder, remove_stale_temporaries
from indoordepth.machine import available_cpus, exit_with
from indoordepth.pipeline import manifest as manifest_mod
from indoordepth.pipeline.frames import DepthToRgbProjector, RgbUndistorter, prepare_depth, prepare_rgb, to_gray
from indoordepth.pipeline.lines import LineParams, compute_lines
from indoordepth.pipeline.planes import SuperpixelParams, compute_planes
from indoordepth.pipeline.rawio import (
    FrameFile,
    RawDataError,
    check_pgm,
    list_scene,
    read_pgm,
    read_ppm,
    scan_root,
    synchronise,
    text_name,
)
from indoordepth.pipeline.sampling import SamplingParams, make_triplets
from indoordepth.pipeline.shards import SCHEMA_VERSION, SceneArrays, ShardWriter, compression_filters, content_sha256
from indoordepth.pipeline.splits import scene_matches
from indoordepth.provenance import sha256_file, sha256_json


class BuildError(IndoorDepthError):
    """A problem that stops the build (bad arguments, a refused OUT_DIR, a --strict failure)."""


@dataclass(frozen=True)
class PrepConfig:
    """Everything that determines the shards' contents (the paper's preprocessing by default)."""

    sampling: SamplingParams = field(default_factory=SamplingParams)
    superpixels: SuperpixelParams = field(default_factory=SuperpixelParams)
    lines: LineParams = field(default_factory=LineParams)
    with_depth: bool = False
    compression: str = "lzf"
    shard_frames: int = 2000

    def __post_init__(self) -> None:
        compression_filters(self.compression)
        if self.shard_frames < 1:
            raise ValueError(f"shard frames must be >= 1, got {self.shard_frames}")

    def as_dict(self) -> dict[str, Any]:
        return {"schema_version": SCHEMA_VERSION, "package_version": __version__, **asdict(self)}

    def fingerprint(self) -> str:
        return sha256_json(self.as_dict())


@dataclass(frozen=True)
class RunOptions:
    """How to build, not what: these never change the shards' bytes."""

    workers: int = 0  # 0 = one per available CPU (`available_cpus`)
    partition: tuple[int, int] = (1, 1)  # (I, N), 1-based
    hash_inputs: bool = False
    strict: bool = False
    progress: bool = True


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


# ---------------------------------------------------------------- plan


def select_scenes(
    scene_dirs: list[Path], include: SceneFilter | None, exclude: SceneFilter | None
) -> tuple[list[Path], list[dict[str, str]]]:
    """Scene folders named by `include` (all if None) and not by `exclude`, and the others with the reason."""
    chosen, excluded = [], []
    for path in scene_dirs:
        name = text_name(path.name)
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
    scene_dirs, excluded = select_scenes(found.scenes, include, exclude)
    names = [text_name(p.name) for p in found.scenes + found.empty]
    unmatched = (
        sorted(n for n in include.names if not any(scene_matches(name, {n}) for name in names))
        if include is not None
        else []
    )
    if not scene_dirs:
        filtered = "; ".join(f"{n} {reason}" for reason, n in Counter(e["reason"] for e in excluded).items())
        raise BuildError(
            f"{root}: no scene selected: all {len(found.scenes)} scene folders found are filtered out "
            f"({filtered}; check --scenes / --exclude-scenes)"
        )
    empty, _ = select_scenes(found.empty, include, exclude)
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


# ---------------------------------------------------------------- process


@dataclass
class SceneResult:
    arrays: SceneArrays | None
    record: dict[str, Any]  # the scene's manifest entry
    skipped: list[dict[str, str]]
    inputs: list[dict[str, Any]]  # `scene_inputs` as the scene was processed


class FrameProcessor:
    """Turns one raw frame pair into shard arrays; holds the precomputed undistortion and projection."""

    def __init__(self, config: PrepConfig) -> None:
        self.config = config
        self.undistorter = RgbUndistorter()
        self.projector = DepthToRgbProjector() if config.with_depth else None

    def __call__(self, frame: PlannedFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(rgb (256, 320, 3), planes (256, 320), lines (L, 4), depth (256, 320) or None); RawDataError if unreadable.

        Without depth the depth frame's header and size are still checked, so that a frame with a
        damaged PGM is dropped either way and the samples do not depend on --with-depth.
        """
        if self.projector is None:
            check_pgm(frame.depth.path, expected_size=(RAW_WIDTH, RAW_HEIGHT))
        prepared = prepare_rgb(read_ppm(frame.rgb.path, expected_size=(RAW_WIDTH, RAW_HEIGHT)), self.undistorter)
        planes = compute_planes(prepared.crop, self.config.superpixels)
        lines = compute_lines(to_gray(prepared.crop), self.config.lines)
        depth = None
        if self.projector is not None:
            depth = prepare_depth(read_pgm(frame.depth.path, expected_size=(RAW_WIDTH, RAW_HEIGHT)), self.projector)
        return prepared.small, planes, lines, depth


@lru_cache(maxsize=1)
def _frame_processor(config: PrepConfig) -> FrameProcessor:
    """One processor per worker process and config: its tables take ~0.1 s to build, a short scene a second."""
    return FrameProcessor(config)


def _file_entry(path: Path, hash_inputs: bool) -> dict[str, Any]:
    """Name and size of a raw file, and its sha256 if hash_inputs; size None if it is gone (it then fails to read)."""
    try:
        entry: dict[str, Any] = {"name": path.name, "size": path.stat().st_size}
        if hash_inputs:
            entry["sha256"] = sha256_file(path)
    except OSError:
        return {"name": path.name, "size": None}
    return entry


def _input_paths(plan: ScenePlan) -> list[Path]:
    """The raw files a scene's samples depend on: the RGB and depth file of every planned frame, in order."""
    return [path for frame in plan.frames for path in (frame.rgb.path, frame.depth.path)]


def scene_inputs(plan: ScenePlan, hash_inputs: bool) -> list[dict[str, Any]]:
    """`_file_entry` of each of the scene's `_input_paths`."""
    return [_file_entry(path, hash_inputs) for path in _input_paths(plan)]


def process_scene(plan: ScenePlan, config: PrepConfig, hash_inputs: bool = False, strict: bool = False) -> SceneResult:
    """Decode and process the frames of one planned scene; unreadable frames drop the samples using them."""
    cv2.setNumThreads(1)  # one core per worker: parallelism is over scenes
    process = _frame_processor(config)
    outputs: dict[int, tuple] = {}
    skipped, files = [], []
    inputs = scene_inputs(plan, hash_inputs)
    for k, frame in enumerate(plan.frames):
        try:
            outputs[k] = process(frame)
            rgb, depth = inputs[2 * k], inputs[2 * k + 1]  # `_input_paths` order
            files += [rgb, depth] if config.with_depth else [rgb]
        except RawDataError as err:
            if strict:
                raise BuildError(str(err)) from err
            skipped.append(skip_entry(f"{plan.name}/{err.path.name}", err.reason))
    samples = [s for s in plan.samples if all(i in outputs for i in s)]
    if len(samples) < len(plan.samples):
        skipped.append(
            skip_entry(
                plan.name,
                f"{len(plan.samples) - len(samples)} of {len(plan.samples)} samples "
                "dropped: a frame they use is unreadable",
            )
        )
    used = sorted({i for s in samples for i in s})
    local = {k: j for j, k in enumerate(used)}
    record = {
        "name": plan.name,
        "path": plan.rel_path,
        "num_frames": len(used),
        "num_samples": len(samples),
        "files": files,
    }
    if not samples:
        skipped.append(skip_entry(plan.name, "no sample left after unreadable frames"))
        return SceneResult(None, record, skipped, inputs)
    arrays = SceneArrays(
        name=plan.name,
        frame_names=[f"{plan.name}/{plan.frames[k].rgb.path.name}" for k in used],
        frames=np.stack([outputs[k][0] for k in used]),
        planes=np.stack([outputs[k][1] for k in used]),
        lines=[outputs[k][2] for k in used],
        samples=np.array([[local[i] for i in s] for s in samples], dtype=np.int32),
        depth=np.stack([outputs[k][3] for k in used]) if config.with_depth else None,
    )
    return SceneResult(arrays, record, skipped, inputs)


# ---------------------------------------------------------------- write


def _record_path(out_dir: Path, shard: ShardPlan) -> Path:
    return manifest_mod.build_record_path(out_dir, shard.name)


def _shard_key(shard: ShardPlan, config: PrepConfig, hash_inputs: bool) -> str:
    """What a shard's record must match to be reused: parameters, scenes, frames (their sizes: `input_change`)."""
    return sha256_json(
        {
            "params": config.fingerprint(),
            "hash_inputs": hash_inputs,
            "scenes": [[s.name, [[f.rgb.path.name, f.depth.path.name] for f in s.frames]] for s in shard.scenes],
        }
    )


def reusable_record(
    out_dir: Path, shard: ShardPlan, key: str, hash_inputs: bool, log: Callable[[str], None]
) -> dict[str, Any] | None:
    """The shard's record if the shard file on disk is complete and still matches it, and so does the raw input.

    A shard whose raw input changed is logged. A record written before shards had a
    `content_sha256` gets one (the arrays are hashed once).
    """
    record_path = _record_path(out_dir, shard)
    if not record_path.is_file():
        return None
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError):  # ValueError: not JSON, or not UTF-8 text
        return None
    path = out_dir / record.get("file", "")
    if record.get("key") != key or not path.is_file() or path.stat().st_size != record.get("bytes"):
        return None
    if sha256_file(path) != record.get("sha256"):
        return None
    change = input_change(record, shard, hash_inputs)
    if change is not None:
        log(f"{shard.name}: rebuilding it, its raw input changed ({change})")
        return None
    if "content_sha256" not in record:
        record["content_sha256"] = content_sha256(path)
        atomic_write_json(record_path, record)
    return record


def _describe_change(then: dict[str, Any], now: dict[str, Any]) -> str:
    if then.get("size") != now["size"]:
        return f"{then.get('size')} bytes when the shard was built, {now['size']} now"
    return "same size, another sha256 than when the shard was built"


def input_change(record: dict[str, Any], shard: ShardPlan, hash_inputs: bool) -> str | None:
    """How the raw input of a shard differs from what its record says it was built from; None if it does not."""
    recorded = record.get("inputs", {})
    for scene in shard.scenes:
        if scene.name not in recorded:
            return f"{scene.name}: its raw files are not recorded (an older version built the shard)"
        # The shard key pins the frame list, so the lengths match (strict=False: a damaged record stays no error).
        for then, path in zip(recorded[scene.name], _input_paths(scene), strict=False):
            now = _file_entry(path, hash_inputs)
            if now != then:
                return f"{scene.name}/{path.name}: {_describe_change(then, now)}"
    return None


@dataclass
class BuildSummary:
    manifest_path: Path
    manifest: dict[str, Any]
    shards_written: int
    shards_reused: int
    seconds: float


def _parallel_results(scenes: list[ScenePlan], config: PrepConfig, options: RunOptions) -> Iterator[SceneResult]:
    """The processed scenes in order; over worker processes, at most two per worker in flight."""
    workers = min(options.workers or available_cpus(), len(scenes))
    if workers <= 1:
        yield from (process_scene(s, config, options.hash_inputs, options.strict) for s in scenes)
        return
    threads = str(max(available_cpus() // workers, 1))  # as joblib does: no BLAS/OpenMP oversubscription
    env = {name: threads for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    executor = ProcessPoolExecutor(workers, initializer=exit_with, initargs=(os.getpid(),), env=env)
    finished = False
    try:
        queue = iter(scenes)
        pending = deque(
            executor.submit(process_scene, s, config, options.hash_inputs, options.strict)
            for s in islice(queue, 2 * workers)
        )
        while pending:
            try:
                result = pending.popleft().result()
            except TerminatedWorkerError:  # killed from outside, most often by the OOM killer
                raise BuildError(
                    f"a build worker process died (killed, e.g. by the out-of-memory killer) while "
                    f"{workers} worked at once; run the same command again with fewer --workers "
                    "(finished shards are reused)"
                ) from None
            pending.extend(
                executor.submit(process_scene, s, config, options.hash_inputs, options.strict) for s in islice(queue, 1)
            )
            finished = not pending  # closed after the last result: the workers are idle, let them exit
            yield result
    finally:
        executor.shutdown(wait=finished, kill_workers=not finished)


def write_shards(
    plan: BuildPlan, out_dir: Path, config: PrepConfig, options: RunOptions, log: Callable[[str], None] = print
) -> tuple[list[dict], int, int]:
    """Build this partition's shards (reusing verified ones); returns (records, written, reused)."""
    index, count = options.partition
    mine = [sh for sh in plan.shards if sh.index % count == index - 1]
    shard_dir = out_dir / "shards"
    make_folder(shard_dir)
    records: dict[int, dict] = {}
    todo: list[ShardPlan] = []
    for shard in mine:
        record = reusable_record(
            out_dir, shard, _shard_key(shard, config, options.hash_inputs), options.hash_inputs, log
        )
        if record is not None:
            records[shard.index] = record
        else:
            todo.append(shard)
    for shard in todo:
        manifest_mod.refuse_unrecorded_shard(out_dir, f"shards/{shard.name}.h5", "use another OUT_DIR")
        remove_stale_temporaries(shard_dir / f"{shard.name}.h5")
    if records:
        log(f"reusing {len(records)} verified shard(s), building {len(todo)}")
    scenes = [sc for sh in todo for sc in sh.scenes]
    bar = tqdm(
        total=sum(len(sc.frames) for sc in scenes),
        unit="frame",
        disable=not options.progress,
        desc="build-shards",
        dynamic_ncols=True,
    )
    results = _parallel_results(scenes, config, options)
    done_scenes = 0
    try:
        for shard in todo:
            final = shard_dir / f"{shard.name}.h5"
            scene_records, skipped, inputs = [], [], {}
            with atomic_path(final) as tmp:
                with ShardWriter(tmp, config.compression, config.with_depth, config.fingerprint()) as writer:
                    for scene in shard.scenes:
                        result = next(results)
                        if result.arrays is not None:
                            writer.add_scene(result.arrays)
                            scene_records.append({**result.record, "shard": final.name})
                        skipped += result.skipped
                        inputs[scene.name] = result.inputs
                        done_scenes += 1
                        bar.set_postfix(scenes=f"{done_scenes}/{len(scenes)}", refresh=False)
                        bar.update(len(scene.frames))
                # The record first: a kill before the rename leaves a record without its file (rebuilt).
                record = {
                    "file": f"shards/{final.name}",
                    "index": shard.index,
                    "key": _shard_key(shard, config, options.hash_inputs),
                    "sha256": sha256_file(tmp),
                    "content_sha256": content_sha256(tmp),
                    "bytes": tmp.stat().st_size,
                    **manifest_mod.shard_counts(tmp),
                    "scenes": scene_records,
                    "skipped": skipped,
                    "inputs": inputs,
                }
                atomic_write_json(_record_path(out_dir, shard), record)
            records[shard.index] = record
    finally:
        bar.close()
        if hasattr(results, "close"):
            results.close()
    return [records[i] for i in sorted(records)], len(todo), len(mine) - len(todo)


def manifest_input(plan: BuildPlan, config: PrepConfig, options: RunOptions) -> manifest_mod.ManifestInput:
    """What the manifest of this partition records about the build besides its shards."""
    index, count = options.partition
    return manifest_mod.ManifestInput(
        input_root=str(Path(plan.root).resolve()),
        parameters=config.as_dict(),
        params_sha256=config.fingerprint(),
        hash_inputs=options.hash_inputs,
        plan_sha256=plan.digest(),
        num_shards=len(plan.shards),
        partition=options.partition,
        partition_shards=[sh.index for sh in plan.shards if sh.index % count == index - 1],
        skipped=plan.skipped,
        excluded=plan.excluded,
    )


def build_shards(
    root: Path,
    out_dir: Path,
    config: PrepConfig,
    options: RunOptions,
    include: SceneFilter | None,
    exclude: SceneFilter | None,
    log: Callable[[str], None] = print,
) -> BuildSummary:
    """Plan, then, holding OUT_DIR, process and write the shards of one partition, then its manifest (last)."""
    start = time.perf_counter()
    root, out_dir = Path(root), Path(out_dir)
    index, count = options.partition
    if not 1 <= index <= count:
        raise BuildError(f"partition {index}/{count}: expected 1 <= I <= N")
    if not root.is_dir():
        raise BuildError(f"{root}: raw root does not exist or is not a folder")
    if out_dir.exists() and not out_dir.is_dir():
        raise BuildError(f"{out_dir}: OUT_DIR is a file, not a folder")
    if out_dir.resolve().is_relative_to(root.resolve()):
        raise BuildError(
            f"{out_dir}: OUT_DIR is inside RAW_ROOT {root}: its shards would be read as raw input; use "
            "an OUT_DIR outside RAW_ROOT"
        )
    manifest_path = out_dir / "manifest.json"
    manifest_mod.refuse_foreign_manifest(manifest_path, root, config.as_dict(), options.partition)
    plan = make_plan(root, config, include, exclude, options.strict)
    if plan.unmatched:
        assert include is not None  # unmatched: names that --scenes gives
        log(
            f"warning: {len(plan.unmatched)} of the {len(include.names)} scene(s) that --scenes names match no scene "
            f"folder under {root} (misspelt, or not unpacked?): {', '.join(plan.unmatched[:10])}"
            + (f", … ({len(plan.unmatched) - 10} more)" if len(plan.unmatched) > 10 else "")
        )
    with manifest_mod.hold_folder(out_dir, "build-shards"):
        manifest_mod.refuse_foreign_manifest(manifest_path, root, config.as_dict(), options.partition, plan.digest())
        log(
            f"{len(plan.scenes)} scenes, {sum(len(s.samples) for s in plan.scenes)} planned samples, "
            f"{sum(len(s.frames) for s in plan.scenes)} frames to decode, {len(plan.shards)} shard(s)"
            + (f"; building partition {index}/{count}" if count > 1 else "")
        )
        records, written, reused = write_shards(plan, out_dir, config, options, log)
        manifest = manifest_mod.make_manifest(manifest_input(plan, config, options), records)
        atomic_write_json(manifest_path, manifest)
    return BuildSummary(manifest_path, manifest, written, reused, time.perf_counter() - start)
