"""Writing a shard build (stage 3 of 3, after `planning` and `processing`) and the whole build, `build_shards`.

`indoor-prep build-shards`: raw NYUv2 scenes → planned samples → processed frames → shards + manifest.

Stages:
1. plan: discover and select scenes, list and synchronise each (file names only), choose the
   sample triplets and so the frames to decode, group whole scenes into shards;
2. process: per scene, in parallel, decode only the used frames, undistort, crop, resize,
   superpixels, lines (and depth);
3. write: append the scenes of each shard in order to a temporary `shards/.<name>.h5.<random>.tmp`,
   record it in `.build/<name>.json` and rename it when complete; the manifest is written last.

A re-run skips the shards whose record, checksum and raw input (names and sizes of every planned
file, and sha256 with --hash-inputs) still match, so a killed build resumes and a changed raw frame
is rebuilt. One build holds OUT_DIR at a time (`build_folder.hold_folder`). A shard file that no record
of this folder describes is never overwritten. A write that fails (a full disk) removes the partial
shard and stops with one line. The worker processes exit when the build process dies, even by
kill -9.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from indoordepth.files import atomic_path, atomic_write_json, make_folder, remove_stale_temporaries
from indoordepth.pipeline.build_folder import (
    build_record_path,
    hold_folder,
    refuse_foreign_manifest,
    refuse_unrecorded_shard,
)
from indoordepth.pipeline.manifest import ManifestInput, make_manifest, shard_counts
from indoordepth.pipeline.planning import (
    BuildError,
    BuildPlan,
    PrepConfig,
    RunOptions,
    SceneFilter,
    ScenePlan,
    ShardPlan,
    SourceParams,
    make_plan,
)
from indoordepth.pipeline.processing import SceneResult, input_change, parallel_results
from indoordepth.pipeline.sequences import CameraOptions
from indoordepth.pipeline.shards import (
    ShardWriter,
    content_sha256,
)
from indoordepth.provenance import sha256_file, sha256_json


def _record_path(out_dir: Path, shard: ShardPlan) -> Path:
    return build_record_path(out_dir, shard.name)


def _shard_key(shard: ShardPlan, config: PrepConfig, hash_inputs: bool) -> str:
    """What a shard's record must match to be reused: parameters, scenes, frames (their sizes: `input_change`)."""
    return sha256_json(
        {
            "params": config.fingerprint(),
            "hash_inputs": hash_inputs,
            "scenes": [[s.name, s.frame_keys()] for s in shard.scenes],
            **({"cameras": [_scene_camera(s) for s in shard.scenes]} if config.source.footage else {}),
        }
    )


def _scene_camera(scene: ScenePlan) -> list[float]:
    """A footage scene's native camera (fx, fy, cx, cy, size, distortion): a changed intrinsics file rebuilds it."""
    assert scene.listing is not None
    c = scene.listing.camera
    return [c.fx, c.fy, c.cx, c.cy, c.width, c.height, *c.distortion]


def check_source_options(config: PrepConfig) -> None:
    """BuildError for footage options given to an NYU build (NYU's camera and crop are its calibration's)."""
    if config.source.footage:
        return
    given = [
        flag
        for flag, value, default in (
            ("--crop", config.source.crop, None),
            ("--static-threshold", config.source.static_threshold, SourceParams().static_threshold),
            ("--intrinsics", config.camera.intrinsics, None),
            ("--field-of-view", config.camera.field_of_view, CameraOptions().field_of_view),
            ("--max-time-difference", config.camera.max_time_difference, CameraOptions().max_time_difference),
            ("--fps", config.camera.fps, CameraOptions().fps),
        )
        if value != default
    ]
    if given:
        raise BuildError(
            f"{', '.join(given)}: for footage (--source tum|7scenes|scannet|frames|video); the NYU source uses its "
            "calibrated camera, 16 px crop and every sample"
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


@dataclass
class BuildSummary:
    manifest_path: Path
    manifest: dict[str, Any]
    shards_written: int
    shards_reused: int
    seconds: float


@dataclass
class _Progress:
    """build-shards' bar over the frames to process, with the scenes done of `scenes` as its postfix."""

    bar: tqdm
    scenes: int
    done: int = 0

    def scene_done(self, frames: int) -> None:
        self.done += 1
        self.bar.set_postfix(scenes=f"{self.done}/{self.scenes}", refresh=False)
        self.bar.update(frames)


def write_shards(
    plan: BuildPlan, out_dir: Path, config: PrepConfig, options: RunOptions, log: Callable[[str], None] = print
) -> tuple[list[dict], int, int]:
    """Build this partition's shards (reusing verified ones); returns (records, written, reused)."""
    index, count = options.partition
    mine = [sh for sh in plan.shards if sh.index % count == index - 1]
    keys = {shard.index: _shard_key(shard, config, options.hash_inputs) for shard in mine}
    records: dict[int, dict] = {}
    todo: list[ShardPlan] = []
    for shard in mine:
        record = reusable_record(out_dir, shard, keys[shard.index], options.hash_inputs, log)
        if record is not None:
            records[shard.index] = record
        else:
            todo.append(shard)
    _prepare_shard_folder(out_dir, todo)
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
    results = parallel_results(scenes, config, options)
    progress = _Progress(bar, len(scenes))
    try:
        for shard in todo:
            records[shard.index] = _write_shard(out_dir, shard, keys[shard.index], config, results, progress)
    finally:
        bar.close()
        if hasattr(results, "close"):
            results.close()
    return [records[i] for i in sorted(records)], len(todo), len(mine) - len(todo)


def _prepare_shard_folder(out_dir: Path, todo: list[ShardPlan]) -> None:
    """OUT_DIR/shards created; for each shard to build, a file no build recorded refused, stale temporaries removed."""
    shard_dir = out_dir / "shards"
    make_folder(shard_dir)
    for shard in todo:
        refuse_unrecorded_shard(out_dir, f"shards/{shard.name}.h5", "use another OUT_DIR")
        remove_stale_temporaries(shard_dir / f"{shard.name}.h5")


def _write_shard(
    out_dir: Path,
    shard: ShardPlan,
    key: str,
    config: PrepConfig,
    results: Iterator[SceneResult],
    progress: _Progress,
) -> dict[str, Any]:
    """One shard from the next processed scenes of `results`, its build record written before its rename."""
    final = out_dir / "shards" / f"{shard.name}.h5"
    scene_records, skipped, inputs = [], [], {}
    with atomic_path(final) as tmp:
        with ShardWriter(
            tmp, config.compression, config.with_depth, config.fingerprint(), config.source.footage
        ) as writer:
            for scene in shard.scenes:
                result = next(results)
                if result.arrays is not None:
                    writer.add_scene(result.arrays)
                    scene_records.append({**result.record, "shard": final.name})
                skipped += result.skipped
                inputs[scene.name] = result.inputs
                progress.scene_done(len(scene.frames))
        # The record first: a kill before the rename leaves a record without its file (rebuilt).
        record = {
            "file": f"shards/{final.name}",
            "index": shard.index,
            "key": key,
            "sha256": sha256_file(tmp),
            "content_sha256": content_sha256(tmp),
            "bytes": tmp.stat().st_size,
            **shard_counts(tmp),
            "scenes": scene_records,
            "skipped": skipped,
            "inputs": inputs,
        }
        atomic_write_json(_record_path(out_dir, shard), record)
    return record


def manifest_input(plan: BuildPlan, plan_sha256: str, config: PrepConfig, options: RunOptions) -> ManifestInput:
    """What the manifest of this partition records about the build besides its shards (`plan_sha256`:
    `plan.digest()`)."""
    index, count = options.partition
    return ManifestInput(
        input_root=str(Path(plan.root).resolve()),
        parameters=config.as_dict(),
        params_sha256=config.fingerprint(),
        hash_inputs=options.hash_inputs,
        plan_sha256=plan_sha256,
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
    if not root.is_dir() and not (config.source.source == "video" and root.is_file()):
        raise BuildError(f"{root}: raw root does not exist or is not a folder")
    if out_dir.exists() and not out_dir.is_dir():
        raise BuildError(f"{out_dir}: OUT_DIR is a file, not a folder")
    if out_dir.resolve().is_relative_to(root.resolve()):
        raise BuildError(
            f"{out_dir}: OUT_DIR is inside RAW_ROOT {root}: its shards would be read as raw input; use "
            "an OUT_DIR outside RAW_ROOT"
        )
    check_source_options(config)
    manifest_path = out_dir / "manifest.json"
    refuse_foreign_manifest(manifest_path, root, config.as_dict(), options.partition)
    plan = make_plan(root, config, include, exclude, options.strict)
    for warning in plan.warnings:
        log(f"warning: {warning}" if warning.startswith("no intrinsics") else warning)
    plan_sha256 = plan.digest()
    if plan.unmatched:
        assert include is not None  # unmatched: names that --scenes gives
        log(
            f"warning: {len(plan.unmatched)} of the {len(include.names)} scene(s) that --scenes names match no scene "
            f"folder under {root} (misspelt, or not unpacked?): {', '.join(plan.unmatched[:10])}"
            + (f", … ({len(plan.unmatched) - 10} more)" if len(plan.unmatched) > 10 else "")
        )
    with hold_folder(out_dir, "build-shards"):
        refuse_foreign_manifest(manifest_path, root, config.as_dict(), options.partition, plan_sha256)
        log(
            f"{len(plan.scenes)} scenes, {sum(len(s.samples) for s in plan.scenes)} planned samples, "
            f"{sum(len(s.frames) for s in plan.scenes)} frames to decode, {len(plan.shards)} shard(s)"
            + (f"; building partition {index}/{count}" if count > 1 else "")
        )
        described = manifest_input(plan, plan_sha256, config, options)
        records, written, reused = write_shards(plan, out_dir, config, options, log)
        manifest = make_manifest(described, records)
        atomic_write_json(manifest_path, manifest)
    return BuildSummary(manifest_path, manifest, written, reused, time.perf_counter() - start)
