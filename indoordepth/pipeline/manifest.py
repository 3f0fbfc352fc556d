"""The dataset manifest: a versioned, checksummed index of the shards, written last; read and verify.

`OUT_DIR/manifest.json` records the schema and package version, the git commit, every parameter,
the input root, per scene the raw files used, per shard its file, sha256, counts and scenes,
every skipped item with its reason, the scenes left out by the scene selection and why, and
totals. `dataset_sha256` (over the shards' `content_sha256`, their decoded arrays, in order) names
the dataset in one string: two runs trained on the same frames report the same one, whatever the
compression and its bytes. The file `sha256` of each shard is for `verify`'s integrity check.
The folder's lock and its refusals are in `build_folder`, the join of partitions in `merge`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py

from indoordepth import __version__
from indoordepth.errors import IndoorDepthError
from indoordepth.files import lock_holder
from indoordepth.hdf5_checks import open_failure
from indoordepth.pipeline.shards import SCHEMA_VERSION, ShardFormatError, check_shard_file
from indoordepth.provenance import git_commit, sha256_file, sha256_json

FORMAT = "indoordepth-shards"
BUILD_DIR = Path(".build")  # in OUT_DIR: the record of each shard a build wrote there, and the lock
LOCK = BUILD_DIR / "lock"  # held (flock) by the build-shards or merge writing OUT_DIR
SHARDS_DIR = "shards"  # in OUT_DIR: the shard files; a manifest names each `shards/NAME.h5`
_ENTRY_INTEGERS = ("index", "bytes", "num_frames", "num_samples", "num_lines")


class ManifestError(IndoorDepthError):
    """A manifest that is missing, unreadable, of another format, or that its shards do not match."""


@dataclass(frozen=True)
class ManifestInput:
    """What a build tells its manifest besides the shard records: its input, parameters and plan."""

    input_root: str  # the raw root, resolved
    parameters: dict[str, Any]  # every parameter that determines the shards' contents
    params_sha256: str  # their checksum
    hash_inputs: bool
    plan_sha256: str  # checksum of the plan: which frames of which scene go into which shard
    num_shards: int  # of the whole plan
    partition: tuple[int, int]  # (I, N), 1-based
    partition_shards: list[int]  # the shard indices this partition builds
    skipped: list[dict[str, str]]  # {"item", "reason"} found while planning
    excluded: list[dict[str, str]]  # {"scene", "reason"}: left out by the scene selection


def shard_counts(path: Path) -> dict[str, int]:
    """Frame, sample and line counts of a shard file."""
    with h5py.File(path, "r") as f:
        return {
            "num_frames": int(f["frames"].shape[0]),
            "num_samples": int(f["samples"].shape[0]),
            "num_lines": int(f["lines"].shape[0]),
        }


def dataset_digest(shards: list[dict[str, Any]]) -> str:
    """One checksum for the whole dataset: sha256 over (file, content_sha256) of every shard in order."""
    return sha256_json([[s["file"], s["content_sha256"]] for s in shards])


def manifest_totals(shards: list[dict[str, Any]], skipped: list[dict]) -> dict[str, int]:
    return {
        "shards": len(shards),
        "scenes": sum(len(s["scenes"]) for s in shards),
        "frames": sum(s["num_frames"] for s in shards),
        "samples": sum(s["num_samples"] for s in shards),
        "lines": sum(s["num_lines"] for s in shards),
        "bytes": sum(s["bytes"] for s in shards),
        "skipped": len(skipped),
    }


def unique_skipped(items: list[dict[str, str]]) -> list[dict[str, str]]:
    seen, out = set(), []
    for item in items:
        key = (item["item"], item["reason"])
        if key not in seen:
            seen.add(key)
            out.append(item)
    return out


def make_manifest(build: ManifestInput, records: list[dict[str, Any]]) -> dict[str, Any]:
    """The manifest of one partition (the whole dataset when the partition is 1/1)."""
    shards = [{k: v for k, v in r.items() if k not in ("key", "skipped", "inputs")} for r in records]
    skipped = unique_skipped(build.skipped + [item for r in records for item in r["skipped"]])
    return {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "package_version": __version__,
        "git_commit": git_commit(),
        "input_root": build.input_root,
        "parameters": build.parameters,
        "params_sha256": build.params_sha256,
        "hash_inputs": build.hash_inputs,
        "plan": {
            "sha256": build.plan_sha256,
            "num_shards": build.num_shards,
            "partition": list(build.partition),
            "shards": build.partition_shards,
        },
        "shards": shards,
        "skipped": skipped,
        "excluded": build.excluded,
        "totals": manifest_totals(shards, skipped),
        "dataset_sha256": dataset_digest(shards),
    }


def load_manifest(out_dir: Path) -> dict[str, Any]:
    """Read and check OUT_DIR/manifest.json: format, schema version, the fields and types that the commands use,
    and every shard named once as `shards/NAME.h5` inside OUT_DIR (`shard_path`)."""
    path = Path(out_dir) / "manifest.json"
    if Path(out_dir).is_file():
        raise ManifestError(
            f"{out_dir}: a file, not a build-shards OUT_DIR (the folder holding manifest.json and shards/)"
        )
    if not path.is_file():
        holder = lock_holder(Path(out_dir) / LOCK)
        if holder is not None:
            raise ManifestError(
                f"{path}: no manifest yet: a build is running: {holder or 'another process'}; wait for it to end"
            )
        if (Path(out_dir) / BUILD_DIR).is_dir():
            raise ManifestError(
                f"{path}: no manifest: the build of {out_dir} did not finish (interrupted?); run the "
                "same build-shards command again, which reuses the shards it finished"
            )
        raise ManifestError(f"{path}: no manifest (is this a build-shards OUT_DIR?)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:  # ValueError: not JSON, or not UTF-8 text
        raise ManifestError(f"{path}: unreadable manifest ({err})") from err
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ManifestError(f"{path}: not an indoordepth shard manifest")
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise ManifestError(
            f"{path}: schema {manifest.get('schema_version')}, this version reads schema {SCHEMA_VERSION}"
        )
    _check_structure(path, manifest)
    names: set[str] = set()
    for entry in manifest["shards"]:
        shard_path(out_dir, entry["file"])
        if entry["file"] in names:
            raise ManifestError(f"{path}: shard file {entry['file']} is listed twice")
        names.add(entry["file"])
    return manifest


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_structure(path: Path, manifest: dict[str, Any]) -> None:
    """ManifestError naming the first field of `manifest` (at `path`) that is missing or of the wrong type."""

    def malformed(what: str) -> ManifestError:
        return ManifestError(f"{path}: malformed manifest: {what}; rebuild it with the same build-shards command")

    shards, plan = manifest.get("shards"), manifest.get("plan")
    if not isinstance(shards, list):
        raise malformed("'shards' is not a list")
    for k, entry in enumerate(shards):
        if not isinstance(entry, dict):
            raise malformed(f"shards[{k}] is not an object")
        for key in _ENTRY_INTEGERS:
            if not _is_int(entry.get(key)):
                raise malformed(f"shards[{k}].{key} is missing or not an integer")
        for key in ("file", "sha256"):
            if not isinstance(entry.get(key), str):
                raise malformed(f"shards[{k}].{key} is missing or not a string")
        if "content_sha256" in entry and not isinstance(entry["content_sha256"], str):
            raise malformed(f"shards[{k}].content_sha256 is not a string")
        scenes = entry.get("scenes")
        if not isinstance(scenes, list) or not all(
            isinstance(s, dict) and isinstance(s.get("name"), str) for s in scenes
        ):
            raise malformed(f"shards[{k}].scenes is missing or not a list of scenes with a name")
    skipped = manifest.get("skipped")
    if not isinstance(skipped, list) or not all(
        isinstance(item, dict) and isinstance(item.get("item"), str) and isinstance(item.get("reason"), str)
        for item in skipped
    ):
        raise malformed("'skipped' is missing or not a list of items with a reason")
    if not isinstance(manifest.get("totals"), dict):
        raise malformed("'totals' is missing or not an object")
    partition = plan.get("partition") if isinstance(plan, dict) else None
    if not isinstance(plan, dict) or not isinstance(plan.get("sha256"), str):
        raise malformed("'plan' is missing or has no sha256")
    if not (isinstance(partition, list) and len(partition) == 2 and all(_is_int(v) and v > 0 for v in partition)):
        raise malformed("plan.partition is not [I, N]")


def shard_path(out_dir: Path, name: str) -> Path:
    """OUT_DIR/`name` for a shard file name of a manifest, which must be `shards/NAME.h5` inside OUT_DIR.

    ManifestError otherwise: an absolute name, `..`, another folder, or a symlink (the file or
    shards/) that leads out of OUT_DIR; the tools never read or write outside the folder.
    """
    out_dir = Path(out_dir)
    parts = name.split("/")
    plain = len(parts) == 2 and parts[0] == SHARDS_DIR and parts[1] not in ("", ".", "..")
    if not plain or not parts[1].endswith(".h5") or "\\" in name or "\0" in name:
        raise ManifestError(
            f"{out_dir / 'manifest.json'}: shard file {json.dumps(name)} is not a plain file name in shards/ "
            f"(shards/NAME.h5 inside {out_dir}); refusing to read or write outside the folder"
        )
    path = out_dir / name
    try:
        real, inside = path.resolve(), out_dir.resolve()
    except (OSError, RuntimeError) as err:  # RuntimeError: a symlink loop (Python < 3.13)
        raise ManifestError(f"{path}: cannot resolve the shard's path ({err})") from None
    if not real.is_relative_to(inside):
        raise ManifestError(
            f"{path}: a symlink out of {out_dir} (to {real}); a shard folder holds its shard files itself: "
            f"copy them into {out_dir / 'shards'}"
        )
    return path


def verify(out_dir: Path) -> dict[str, Any]:
    """Re-hash every shard and check its schema and counts against the manifest.

    Raises ManifestError naming the first mismatch; returns the manifest when all match.
    """
    out_dir = Path(out_dir)
    manifest = load_manifest(out_dir)
    for entry in manifest["shards"]:
        path = shard_path(out_dir, entry["file"])
        if not path.is_file():
            raise ManifestError(f"{path}: shard listed in the manifest is missing")
        size = path.stat().st_size
        if size != entry["bytes"]:
            raise ManifestError(f"{path}: {size} bytes, manifest says {entry['bytes']}")
        digest = sha256_file(path)
        if digest != entry["sha256"]:
            raise ManifestError(f"{path}: sha256 {digest[:12]}…, manifest says {entry['sha256'][:12]}…")
        try:
            with h5py.File(path, "r") as f:
                check_shard_file(f, path)
                scenes = [s.decode() if isinstance(s, bytes) else s for s in f["scene_names"][:]]
        except (OSError, ShardFormatError) as err:
            reason = str(err) if isinstance(err, ShardFormatError) else f"{path}: {open_failure(err)}"
            raise ManifestError(reason) from err
        counts = shard_counts(path)
        for key, value in counts.items():
            if value != entry[key]:
                raise ManifestError(f"{path}: {key} = {value}, manifest says {entry[key]}")
        if scenes != [s["name"] for s in entry["scenes"]]:
            raise ManifestError(f"{path}: scenes differ from the manifest")
    if manifest["totals"] != manifest_totals(manifest["shards"], manifest["skipped"]):
        raise ManifestError(f"{out_dir / 'manifest.json'}: totals do not add up")
    if any("content_sha256" not in s for s in manifest["shards"]):
        raise ManifestError(
            f"{out_dir / 'manifest.json'}: written by an older version (no content_sha256); "
            "re-run the same build-shards command, which reuses the shards"
        )
    if manifest.get("dataset_sha256") != dataset_digest(manifest["shards"]):
        raise ManifestError(f"{out_dir / 'manifest.json'}: dataset_sha256 does not match the shard checksums")
    return manifest
