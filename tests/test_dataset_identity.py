"""`dataset_sha256` names the decoded arrays: the same raw root gives one, whatever the workers, partitions or bytes."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from indoordepth.cli.prep import main
from indoordepth.pipeline.shards import content_sha256
from indoordepth.provenance import sha256_file

pytestmark = pytest.mark.slow

# tiny_raw_root's sampling; one scene (6 frames) per shard.
BUILD = ["--stride", "2", "--source-offset", "2", "--no-progress", "--shard-frames", "5"]


def build(root: Path, out: Path, *extra: str) -> dict:
    assert main(["build-shards", str(root), str(out), *BUILD, *extra]) == 0
    return json.loads((out / "manifest.json").read_text())


def test_three_builds_and_a_merged_partition_build_of_one_root_have_one_dataset_sha256(
    tiny_raw_root: Path, tmp_path: Path, capsys
) -> None:
    builds = [
        build(tiny_raw_root, tmp_path / f"build{k}", "--workers", workers) for k, workers in enumerate(("1", "2", "1"))
    ]
    first, second = (
        build(tiny_raw_root, tmp_path / f"part{i}", "--workers", "1", "--partition", f"{i}/2") for i in (1, 2)
    )
    assert len(first["shards"]) == len(second["shards"]) == 1
    assert main(["merge", str(tmp_path / "part1"), str(tmp_path / "part2")]) == 0
    merged = json.loads((tmp_path / "part1" / "manifest.json").read_text())
    assert len(builds[0]["shards"]) == 2
    assert {m["dataset_sha256"] for m in [*builds, merged]} == {builds[0]["dataset_sha256"]}
    assert main(["verify", str(tmp_path / "part1")]) == 0
    capsys.readouterr()
    # The merged folder is a build of the whole root: building it again reuses every shard.
    assert build(tiny_raw_root, tmp_path / "part1", "--workers", "1")["dataset_sha256"] == merged["dataset_sha256"]
    assert "0 written, 2 reused" in capsys.readouterr().out


def test_dataset_sha256_is_the_content_not_the_compressed_bytes(tiny_raw_root: Path, tmp_path: Path) -> None:
    manifests = {c: build(tiny_raw_root, tmp_path / c, "--workers", "1", "--compression", c) for c in ("lzf", "none")}
    lzf, none = (manifests[c]["shards"][0] for c in ("lzf", "none"))
    assert lzf["sha256"] != none["sha256"] and lzf["bytes"] < none["bytes"], "other bytes on disk"
    assert lzf["content_sha256"] == none["content_sha256"]
    assert manifests["lzf"]["dataset_sha256"] == manifests["none"]["dataset_sha256"]
    # The file checksum stays the integrity check, and the content hash is over the arrays.
    path = tmp_path / "lzf" / lzf["file"]
    assert sha256_file(path) == lzf["sha256"] and content_sha256(path) == lzf["content_sha256"]
    with h5py.File(path, "r+") as f:
        f["planes"][0, 0, 0] = np.uint16(f["planes"][0, 0, 0] + 1)
    assert content_sha256(path) != lzf["content_sha256"]
    assert main(["verify", str(tmp_path / "lzf")]) == 1


def test_the_shard_docs_promise_the_same_arrays_not_the_same_bytes() -> None:
    docs = " ".join((Path(__file__).resolve().parent.parent / "docs" / "shards.md").read_text().split())
    assert "byte-identical" not in docs
    assert "The same inputs and parameters give the same arrays" in docs and "`content_sha256`" in docs


def test_a_build_of_an_older_version_is_reused_and_gets_its_content_hash(
    tiny_raw_root: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "out"
    manifest = build(tiny_raw_root, out, "--workers", "1")
    for path in [out / "manifest.json", *(out / ".build").glob("*.json")]:  # as written before content_sha256
        text = json.loads(path.read_text())
        for entry in text.get("shards", [text]):
            del entry["content_sha256"]
        path.write_text(json.dumps(text))
    assert main(["verify", str(out)]) == 1
    assert "written by an older version (no content_sha256)" in capsys.readouterr().err
    again = build(tiny_raw_root, out, "--workers", "1")
    assert "0 written, 2 reused" in capsys.readouterr().out
    assert again["dataset_sha256"] == manifest["dataset_sha256"]
    assert main(["verify", str(out)]) == 0
