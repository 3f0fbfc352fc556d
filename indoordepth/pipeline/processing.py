"""Processing the planned scenes of a shard build (stage 2 of 3; after `planning`, before `writing`).

Per scene, in parallel over worker processes, decode only the used frames, undistort, crop,
resize, superpixels, lines (and depth), and record the raw input each scene is processed from
(names and sizes of its files, sha256 with --hash-inputs), by which a re-run tells a changed input
(`input_change`). The worker processes exit when the build process dies, even by kill -9.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from joblib.externals.loky import ProcessPoolExecutor
from joblib.externals.loky.process_executor import TerminatedWorkerError

from indoordepth.camera import RAW_HEIGHT, RAW_WIDTH
from indoordepth.machine import available_cpus, exit_with
from indoordepth.pipeline.frames import DepthToRgbProjector, RgbUndistorter, prepare_depth, prepare_rgb, to_gray
from indoordepth.pipeline.lines import compute_lines
from indoordepth.pipeline.planes import compute_planes
from indoordepth.pipeline.planning import (
    BuildError,
    PlannedFrame,
    PrepConfig,
    RunOptions,
    ScenePlan,
    ShardPlan,
    skip_entry,
)
from indoordepth.pipeline.rawio import (
    RawDataError,
    check_pgm,
    read_pgm,
    read_ppm,
    text_name,
)
from indoordepth.pipeline.sequence_frames import SequencePreparer
from indoordepth.pipeline.sequences import SequenceFrame, read_image, read_video_frames
from indoordepth.pipeline.shards import (
    SceneArrays,
)
from indoordepth.pipeline.spacing import grey_difference, static_image
from indoordepth.provenance import sha256_file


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


def file_entry(path: Path, hash_inputs: bool) -> dict[str, Any]:
    """Name and size of a raw file, and its sha256 if hash_inputs; size None if it is gone (it then fails to read)."""
    try:
        entry: dict[str, Any] = {"name": path.name, "size": path.stat().st_size}
        if hash_inputs:
            entry["sha256"] = sha256_file(path)
    except OSError:
        return {"name": path.name, "size": None}
    return entry


def input_paths(plan: ScenePlan) -> list[Path]:
    """The raw files a scene's samples depend on: the RGB and depth file of every planned frame, in order
    (footage: each file once, a video once)."""
    if plan.listing is None:
        return [path for frame in plan.frames for path in (frame.rgb.path, frame.depth.path)]
    paths = [path for frame in plan.frames for path in (frame.rgb, frame.depth) if path is not None]
    return list(dict.fromkeys(paths))


def scene_inputs(plan: ScenePlan, hash_inputs: bool) -> list[dict[str, Any]]:
    """`file_entry` of each of the scene's `input_paths`."""
    return [file_entry(path, hash_inputs) for path in input_paths(plan)]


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
        for then, path in zip(recorded[scene.name], input_paths(scene), strict=False):
            now = file_entry(path, hash_inputs)
            if now != then:
                return f"{scene.name}/{path.name}: {_describe_change(then, now)}"
    return None


def scene_arrays(
    name: str,
    frame_names: list[str],
    outputs: dict[int, tuple],
    samples: list[tuple[int, int, int]],
    with_depth: bool,
    K: np.ndarray | None = None,
    camera_origin: str = "",
) -> SceneArrays:
    """The shard arrays of a scene's frames that `samples` use (`outputs`: frame → (rgb, planes, lines,
    depth); `frame_names`: of those frames, in order), the samples re-indexed onto them."""
    used = sorted({i for s in samples for i in s})
    local = {k: j for j, k in enumerate(used)}
    return SceneArrays(
        name=name,
        frame_names=frame_names,
        frames=np.stack([outputs[k][0] for k in used]),
        planes=np.stack([outputs[k][1] for k in used]),
        lines=[outputs[k][2] for k in used],
        samples=np.array([[local[i] for i in s] for s in samples], dtype=np.int32),
        depth=np.stack([outputs[k][3] for k in used]) if with_depth else None,
        K=K,
        camera_origin=camera_origin,
    )


def process_scene(plan: ScenePlan, config: PrepConfig, hash_inputs: bool = False, strict: bool = False) -> SceneResult:
    """Decode and process the frames of one planned scene; unreadable frames drop the samples using them."""
    cv2.setNumThreads(1)  # one core per worker: parallelism is over scenes
    if plan.listing is not None:
        return process_footage(plan, config, hash_inputs, strict)
    process = _frame_processor(config)
    outputs: dict[int, tuple] = {}
    skipped, files = [], []
    inputs = scene_inputs(plan, hash_inputs)
    for k, frame in enumerate(plan.frames):
        try:
            outputs[k] = process(frame)
            rgb, depth = inputs[2 * k], inputs[2 * k + 1]  # `input_paths` order
            files += [rgb, depth] if config.with_depth else [rgb]
        except RawDataError as err:
            if strict:
                raise BuildError(str(err)) from err
            skipped.append(skip_entry(f"{plan.name}/{err.path.name}", err.reason))
    samples = _complete_samples(plan, outputs, skipped)
    used = sorted({i for s in samples for i in s})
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
    names = [f"{plan.name}/{plan.frames[k].rgb.path.name}" for k in used]
    return SceneResult(scene_arrays(plan.name, names, outputs, samples, config.with_depth), record, skipped, inputs)


def _complete_samples(
    plan: ScenePlan, outputs: dict[int, tuple], skipped: list[dict[str, str]]
) -> list[tuple[int, int, int]]:
    """The planned samples whose frames all processed; the others dropped, saying so in `skipped`."""
    samples = [s for s in plan.samples if all(i in outputs for i in s)]
    if len(samples) < len(plan.samples):
        skipped.append(
            skip_entry(
                plan.name,
                f"{len(plan.samples) - len(samples)} of {len(plan.samples)} samples dropped: a frame they use "
                "is unreadable",
            )
        )
    return samples


def _decoded_colour(plan: ScenePlan) -> Iterator[tuple[int, np.ndarray | RawDataError]]:
    """Each planned frame's colour image (or why it does not decode), a video in one pass."""
    assert plan.listing is not None
    frames: list[SequenceFrame] = plan.frames
    if plan.listing.source == "video":
        decoded = read_video_frames(plan.listing.path, {f.index for f in frames})
        for k, frame in enumerate(frames):
            image = decoded.get(frame.index)
            yield (
                k,
                image if image is not None else RawDataError(plan.listing.path, f"frame {frame.index} does not decode"),
            )
        return
    for k, frame in enumerate(frames):
        try:
            yield k, read_image(frame.rgb)
        except RawDataError as err:
            yield k, err


def static_samples(samples: list[tuple[int, int, int]], small: dict[int, np.ndarray], threshold: float) -> set[int]:
    """The samples (indices into `samples`) whose target differs from a source by less than `threshold`."""
    if threshold <= 0:
        return set()
    still = {k: static_image(image) for k, image in small.items()}
    return {
        i
        for i, (t, b, a) in enumerate(samples)
        if min(grey_difference(still[t], still[b]), grey_difference(still[t], still[a])) < threshold
    }


def _moving_samples(
    plan: ScenePlan,
    samples: list[tuple[int, int, int]],
    outputs: dict[int, tuple],
    config: PrepConfig,
    skipped: list[dict[str, str]],
) -> list[tuple[int, int, int]]:
    """`samples` without the static ones (`static_samples` under --static-threshold), saying so in `skipped`."""
    still = static_samples(samples, {k: out[0] for k, out in outputs.items()}, config.source.static_threshold)
    if not still:
        return samples
    skipped.append(
        skip_entry(
            plan.name,
            f"{len(still)} of {len(samples)} samples static and dropped: the target differs from a source by "
            f"less than --static-threshold {config.source.static_threshold:g} grey levels",
        )
    )
    return [s for i, s in enumerate(samples) if i not in still]


def _footage_files(plan: ScenePlan, inputs: list[dict[str, Any]], with_depth: bool) -> list[dict[str, Any]]:
    """The input records of the files a footage scene's shard uses: its colour files, and depth files with depth."""
    colour_files = {f.rgb for f in plan.frames}
    return [entry for path, entry in zip(input_paths(plan), inputs, strict=True) if with_depth or path in colour_files]


def process_footage(plan: ScenePlan, config: PrepConfig, hash_inputs: bool, strict: bool) -> SceneResult:
    """`process_scene` for a footage sequence: its camera's undistortion, crop, aspect crop and K; static
    samples dropped (`--static-threshold`)."""
    assert plan.listing is not None
    frames: list[SequenceFrame] = plan.frames
    prepare = SequencePreparer(plan.listing, config.crop)
    outputs: dict[int, tuple] = {}
    skipped: list[dict[str, str]] = []
    inputs = scene_inputs(plan, hash_inputs)
    for k, decoded in _decoded_colour(plan):
        frame = frames[k]
        try:
            if isinstance(decoded, RawDataError):
                raise decoded
            prepared = prepare(frame, decoded, config.with_depth)
            planes = compute_planes(prepared.crop, config.superpixels)
            lines = compute_lines(to_gray(prepared.crop), config.lines)
            outputs[k] = (prepared.small, planes, lines, prepared.depth)
        except RawDataError as err:
            if strict:
                raise BuildError(str(err)) from err
            # The file that failed, as NYU's scenes record it; a video's frame by its name.
            bad = frame.name if err.path == plan.listing.path else text_name(err.path.name)
            skipped.append(skip_entry(f"{plan.name}/{bad}", err.reason))
    samples = _moving_samples(plan, _complete_samples(plan, outputs, skipped), outputs, config, skipped)
    used = sorted({i for s in samples for i in s})
    camera = plan.listing.camera
    record = {
        "name": plan.name,
        "path": plan.rel_path,
        "num_frames": len(used),
        "num_samples": len(samples),
        "files": _footage_files(plan, inputs, config.with_depth),
        "source": plan.listing.source,
        "sampling": {"stride": plan.spacing[0], "source_offset": plan.spacing[1]},
        "camera": {"K": prepare.K.tolist(), "native": camera.as_dict()},
    }
    if not samples:
        skipped.append(skip_entry(plan.name, "no sample left after unreadable and static frames"))
        return SceneResult(None, record, skipped, inputs)
    names = [f"{plan.name}/{frames[k].name}" for k in used]
    arrays = scene_arrays(plan.name, names, outputs, samples, config.with_depth, prepare.K, camera.origin)
    return SceneResult(arrays, record, skipped, inputs)


def parallel_results(scenes: list[ScenePlan], config: PrepConfig, options: RunOptions) -> Iterator[SceneResult]:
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
