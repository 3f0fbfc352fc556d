"""A build folder (OUT_DIR) while build-shards or merge writes it: its lock, its build records, and the refusals
that keep a build from overwriting what it did not write.

One build-shards or merge at a time writes a folder (`hold_folder`: the lock `OUT_DIR/.build/lock`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError
from indoordepth.files import LockHeld, WriteError, hold_lock, make_folder
from indoordepth.pipeline.manifest import BUILD_DIR, FORMAT, LOCK, ManifestError
from indoordepth.provenance import sha256_json


class FolderInUseError(IndoorDepthError):
    """Another build-shards or merge holds the folder's lock."""


def build_record_path(out_dir: Path, shard_file: str | Path) -> Path:
    """OUT_DIR/.build/<name>.json: what the build that wrote shard `shard_file` (shards/<name>.h5) recorded."""
    return Path(out_dir) / BUILD_DIR / f"{Path(shard_file).stem}.json"


def refuse_unrecorded_shard(out_dir: Path, shard_file: str, advice: str) -> None:
    """ManifestError if OUT_DIR holds `shard_file` (relative) but no build of OUT_DIR recorded it: never overwrite
    it."""
    path, record = Path(out_dir) / shard_file, build_record_path(out_dir, shard_file)
    if path.exists() and not record.is_file():
        raise ManifestError(
            f"{path}: a shard file that no build of this folder recorded "
            f"(no {record.relative_to(out_dir)}); refusing to overwrite it: {advice}"
        )


@contextmanager
def hold_folder(out_dir: Path, command: str) -> Iterator[None]:
    """Create OUT_DIR and hold its lock (`OUT_DIR/.build/lock`) for the block: one build-shards or merge at a time.

    WriteError naming OUT_DIR if it cannot be created or written, FolderInUseError naming the
    holder (its command and pid, written into the lock) if another process holds it. The lock
    (flock) goes with the process, even on kill -9.
    """
    out_dir = Path(out_dir)
    try:
        make_folder(out_dir / LOCK.parent)
    except WriteError as err:  # named as OUT_DIR: the folder the user gave cannot be written
        raise WriteError(out_dir, err.errno, err.reason) from None
    try:
        with hold_lock(out_dir / LOCK, f"{command} (pid {os.getpid()})"):
            yield
    except LockHeld as held:
        raise FolderInUseError(
            f"{out_dir}: another {held.holder or 'build-shards or merge'} holds this folder (lock {out_dir / LOCK})"
        ) from None


def _flat(parameters: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"sampling": {"stride": 2}} → {"sampling.stride": 2}."""
    flat: dict[str, Any] = {}
    for key, value in parameters.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _parameter_differences(recorded: Any, wanted: dict[str, Any], ours: str) -> str:
    """The parameters that differ, each with the manifest's value and ours."""
    old, new = _flat(recorded if isinstance(recorded, dict) else {}), _flat(wanted)
    return ", ".join(
        f"{key} {json.dumps(old.get(key))} ({ours}: {json.dumps(new.get(key))})"
        for key in sorted(old.keys() | new.keys())
        if old.get(key) != new.get(key)
    )


def manifest_differences(
    manifest: Any,
    input_root: str,
    parameters: dict[str, Any],
    partition: tuple[int, int] | None,
    plan_sha256: str | None,
    ours: str = "this build",
) -> list[str]:
    """How `manifest` differs from a build of `input_root` with `parameters` (partition and plan when not None).

    ours: whose values these are, in the texts ("this build", "the partitions merged").
    """
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        return ["it is not an indoordepth shard manifest"]
    differences = []
    if manifest.get("input_root") != input_root:
        differences.append(f"input root {manifest.get('input_root')} ({ours}: {input_root})")
    if manifest.get("params_sha256") != sha256_json(parameters):
        differences.append(f"other parameters: {_parameter_differences(manifest.get('parameters'), parameters, ours)}")
    plan = manifest.get("plan", {})
    if partition is not None and list(plan.get("partition", [])) != list(partition):
        differences.append(
            f"partition {'/'.join(map(str, plan.get('partition', [])))} ({ours}: {'/'.join(map(str, partition))})"
        )
    if plan_sha256 is not None and plan.get("sha256") != plan_sha256:
        differences.append("another scene/frame selection")
    return differences


def existing_manifest(path: Path) -> Any:
    """The JSON of a manifest found where one is to be written, or None if there is none."""
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:  # ValueError: not JSON, or not UTF-8 text
        raise ManifestError(f"{path}: existing manifest is unreadable ({err}); use another OUT_DIR") from err


def refuse_foreign_manifest(
    path: Path, root: Path, parameters: dict[str, Any], partition: tuple[int, int], plan_sha256: str | None = None
) -> None:
    """Refuse an OUT_DIR whose manifest describes another dataset (root, parameters, plan or partition)."""
    manifest = existing_manifest(path)
    if manifest is None:
        return
    differences = manifest_differences(manifest, str(Path(root).resolve()), parameters, partition, plan_sha256)
    if differences:
        raise ManifestError(f"{path} describes another dataset ({'; '.join(differences)}); use another OUT_DIR")
