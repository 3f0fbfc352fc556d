"""`indoor-prep merge`: the N partitions of one plan joined into one dataset folder and manifest."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.files import atomic_path, atomic_write_bytes, atomic_write_json, make_folder
from indoordepth.options import option
from indoordepth.pipeline.build_folder import (
    build_record_path,
    existing_manifest,
    hold_folder,
    manifest_differences,
    refuse_unrecorded_shard,
)
from indoordepth.pipeline.manifest import (
    SHARDS_DIR,
    ManifestError,
    dataset_digest,
    manifest_totals,
    shard_path,
    unique_skipped,
    verify,
)
from indoordepth.provenance import git_commit


def _link_or_copy(src: Path, dst: Path) -> None:
    with atomic_path(dst) as tmp:
        tmp.unlink()  # os.link creates the name itself
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def _refuse_to_overwrite(dest: Path, plan: dict[str, Any], sources: list[tuple[Path, dict[str, Any]]]) -> None:
    """Refuse a merge destination holding another dataset's manifest or a shard file no build of it recorded.

    plan: the manifest of a partition being merged; sources: (partition folder, shard entry) of every shard.
    """
    existing = existing_manifest(dest / "manifest.json")
    if existing is not None:
        differences = manifest_differences(
            existing, plan["input_root"], plan["parameters"], None, plan["plan"]["sha256"], ours="the partitions merged"
        )
        if differences:
            raise ManifestError(
                f"{dest}: its manifest.json describes another dataset ({'; '.join(differences)}); "
                "merge into an empty folder or one of the partition folders"
            )
    for part, entry in sources:
        if shard_path(part, entry["file"]).resolve() != shard_path(dest, entry["file"]).resolve():
            refuse_unrecorded_shard(dest, entry["file"], "merge into another folder")


def _build_record(out_dir: Path, entry: dict[str, Any]) -> bytes | None:
    """The bytes of the build record in OUT_DIR/.build of manifest entry `entry`, None if there is none;
    ManifestError for a record that leads out of OUT_DIR or records another shard."""
    path = build_record_path(out_dir, entry["file"])
    if not path.is_file():
        return None
    if not path.resolve().is_relative_to(Path(out_dir).resolve()):
        raise ManifestError(f"{path}: a symlink out of {out_dir} (to {path.resolve()}); a build record is a file")
    data = path.read_bytes()
    try:
        record = json.loads(data)
    except ValueError:  # not JSON, or not UTF-8 text
        record = None
    if not isinstance(record, dict) or (record.get("file"), record.get("sha256")) != (entry["file"], entry["sha256"]):
        raise ManifestError(
            f"{path}: not the build record of {entry['file']} (sha256 {entry['sha256'][:12]}…) that "
            f"{Path(out_dir) / 'manifest.json'} lists; rebuild that partition with the same build-shards command"
        )
    return data


def _check_partitions(parts: list[tuple[Path, dict[str, Any]]]) -> None:
    """Refuse (folder, manifest) partitions that are not all N partitions of one plan, each once."""
    first_dir, first = parts[0]
    keys = ("input_root", "params_sha256", "hash_inputs")
    for d, m in parts[1:]:
        for key in keys:
            if m.get(key) != first.get(key):
                raise ManifestError(f"{d / 'manifest.json'}: {key} differs from {first_dir / 'manifest.json'}")
        if m["plan"]["sha256"] != first["plan"]["sha256"]:
            raise ManifestError(f"{d / 'manifest.json'}: built from another plan than {first_dir / 'manifest.json'}")
    count = first["plan"]["partition"][1]
    have = sorted(m["plan"]["partition"][0] for _, m in parts)
    if any(m["plan"]["partition"][1] != count for _, m in parts) or len(set(have)) != len(have):
        raise ManifestError(
            "partitions overlap or come from different partition counts: "
            + ", ".join(f"{d} = {'/'.join(map(str, m['plan']['partition']))}" for d, m in parts)
        )
    missing = sorted(set(range(1, count + 1)) - set(have))
    if missing:
        raise ManifestError(f"missing partition(s) {', '.join(f'{i}/{count}' for i in missing)}")


@dataclass(frozen=True)
class MergeOptions:
    """Where `merge` joins the partitions."""

    into: Path | None = option(None, help="destination folder; default: the first OUT_DIR", output=True)


def merge(out_dirs: list[Path], dest: Path | None = None) -> dict[str, Any]:
    """Join the manifests of all N partitions of one plan into one, in `dest` (default: the first).

    Shards of the other folders are hard-linked (copied across file systems) into dest/shards,
    their build records copied into dest/.build (a build of dest reuses them); the merged
    manifest is written last and verified. A dest holding another dataset's manifest, or a shard
    file that no build of dest recorded, is refused before anything is written.
    """
    out_dirs = [Path(d) for d in out_dirs]
    dest = Path(dest) if dest is not None else out_dirs[0]
    parts = [(d, verify(d)) for d in out_dirs]
    _check_partitions(parts)
    first = parts[0][1]
    sources = [(d, entry) for d, m in parts for entry in m["shards"]]
    owner: dict[str, Path] = {}
    for d, entry in sources:
        if entry["file"] in owner:
            raise ManifestError(
                f"{d / 'manifest.json'}: lists {entry['file']}, as {owner[entry['file']] / 'manifest.json'} does: "
                "the partitions would overwrite each other's shard"
            )
        owner[entry["file"]] = d
    records = {entry["file"]: _build_record(d, entry) for d, entry in sources}
    with hold_folder(dest, "merge"):
        _refuse_to_overwrite(dest, first, sources)
        make_folder(dest / SHARDS_DIR)
        for d, entry in sources:
            src, dst = shard_path(d, entry["file"]), shard_path(dest, entry["file"])
            if src.resolve() != dst.resolve():
                # Its build record first, so that build-shards on dest knows (and reuses) the shard, and a
                # merge killed before the link leaves no shard file that no build recorded (it links it again).
                record = records[entry["file"]]
                if record is not None:
                    atomic_write_bytes(build_record_path(dest, src), record)
                _link_or_copy(src, dst)
        shards = sorted((entry for _, entry in sources), key=lambda e: e["index"])
        skipped = unique_skipped([item for _, m in parts for item in m["skipped"]])
        merged = {
            **first,
            "git_commit": git_commit(),
            "shards": shards,
            "skipped": skipped,
            "totals": manifest_totals(shards, skipped),
            "dataset_sha256": dataset_digest(shards),
            "plan": {
                **first["plan"],
                "partition": [1, 1],
                "shards": [e["index"] for e in shards],
                "merged_from": [str(d) for d in out_dirs],
            },
        }
        atomic_write_json(dest / "manifest.json", merged)
        return verify(dest)
