"""`indoor-prep`: build, verify and merge the training shards from the raw NYU Depth V2 sequences."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.cli.args import HelpFormatter, OneLineParser, UsageError, run_command
from indoordepth.cli.config_options import Sections, add_section_options, command_options, section_options
from indoordepth.options import option, positive_int, section_fields
from indoordepth.pipeline.lines import LineParams
from indoordepth.pipeline.manifest import verify
from indoordepth.pipeline.merge import MergeOptions, merge
from indoordepth.pipeline.planes import SuperpixelParams
from indoordepth.pipeline.planning import PrepConfig, RunOptions, SceneSelection, SourceParams
from indoordepth.pipeline.preview import write_preview
from indoordepth.pipeline.sampling import SamplingParams
from indoordepth.pipeline.sequences import CameraOptions
from indoordepth.pipeline.testset_builders import (
    DEFAULT_EVERY,
    NyuSource,
    ScannetSource,
    SequenceSource,
    WriteOptions,
    build_nyu_testset,
    build_scannet_testset,
    build_sequence_testset,
)
from indoordepth.pipeline.writing import build_shards
from indoordepth.synthetic.world import DEFAULT_FRAMES, DEMO_BUILD_CONFIG, WorldParams, make_demo_world

PROG = "indoor-prep"
INTERRUPTED = "interrupted; run the same command again to resume"
Subcommands = argparse._SubParsersAction  # what `add_subparsers` returns


@dataclass(frozen=True)
class BuildFolders:
    """Where build-shards reads and writes, and its recipe."""

    raw_root: Path = option(
        help="root of the raw NYUv2 scene folders (or, with --source, of the sequences, or one sequence itself)",
        flag="RAW_ROOT",
    )
    out_dir: Path = option(help="output folder (shards/, manifest.json)", flag="OUT_DIR", output=True)
    config: Path | None = option(
        None,
        help="build recipe (YAML or JSON, e.g. configs/demo_build.yaml); command-line options override it",
        metavar="FILE",
        default_text="",
    )


@dataclass(frozen=True)
class ShardsFolder:
    """The build that verify re-hashes."""

    out_dir: Path = option(help="", flag="OUT_DIR")


@dataclass(frozen=True)
class MergeFolders:
    """The partition builds that merge joins."""

    out_dirs: tuple[Path, ...] = option(help="", flag="OUT_DIR")


@dataclass(frozen=True)
class PreviewOptions:
    """The shards preview draws, and its picture."""

    out_dir: Path = option(help="", flag="OUT_DIR")
    out: Path | None = option(None, help="PNG to write; default: OUT_DIR/preview.png", output=True)
    samples: int = option(4, help="number of samples (rows), at most 100", argtype=positive_int)
    force: bool = option(False, help="replace an --out file that an earlier preview did not write")


@dataclass(frozen=True)
class TestsetFile:
    """The test set build-testset writes."""

    out: Path = option(help="test set to write (manifest: OUT.json)", flag="OUT.h5", output=True)


@dataclass(frozen=True)
class DemoFolder:
    """Where make-demo renders its world."""

    out: Path = option(help="output folder; must not exist or be empty", flag="OUT", output=True)


# The sections of each command's options: one flag namespace per command, so field names are unique
# within each (checked here, at import).
BUILD_SECTIONS: Sections = {
    "folders": BuildFolders,
    "source": SourceParams,
    "camera": CameraOptions,
    "scenes": SceneSelection,
    "sampling": SamplingParams,
    "shards": PrepConfig,
    "superpixels": SuperpixelParams,
    "lines": LineParams,
    "run": RunOptions,
}
VERIFY_SECTIONS: Sections = {"folder": ShardsFolder}
MERGE_SECTIONS: Sections = {"folders": MergeFolders, "merge": MergeOptions}
PREVIEW_SECTIONS: Sections = {"preview": PreviewOptions}
NYU_TESTSET_SECTIONS: Sections = {"source": NyuSource, "write": WriteOptions, "file": TestsetFile}
SCANNET_TESTSET_SECTIONS: Sections = {"source": ScannetSource, "write": WriteOptions, "file": TestsetFile}
SEQUENCE_TESTSET_SECTIONS: Sections = {
    "source": SequenceSource,
    "camera": CameraOptions,
    "write": WriteOptions,
    "file": TestsetFile,
}
DEMO_SECTIONS: Sections = {"folder": DemoFolder, "world": WorldParams}
for _sections in (
    BUILD_SECTIONS,
    VERIFY_SECTIONS,
    MERGE_SECTIONS,
    PREVIEW_SECTIONS,
    NYU_TESTSET_SECTIONS,
    SCANNET_TESTSET_SECTIONS,
    SEQUENCE_TESTSET_SECTIONS,
    DEMO_SECTIONS,
):
    section_fields(_sections)


def build_parser() -> argparse.ArgumentParser:
    """indoor-prep's parser: one subcommand per step (`SUBCOMMANDS`); each subcommand's `run` handles it."""
    parser = OneLineParser(
        prog=PROG,
        formatter_class=HelpFormatter,
        description="Offline data preparation for IndoorDepth: raw NYU Depth V2 sequences → verified HDF5 shards.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_, description, run, sections in SUBCOMMANDS:
        parser_ = _subcommand(sub, name, help_, description, run=run)
        if sections is None:  # build-testset: a subcommand per test set
            _build_testset_arguments(parser_)
        else:
            add_section_options(parser_, sections)
    return parser


def _subcommand(sub: Subcommands, name: str, help: str, description: str, **defaults: Any) -> argparse.ArgumentParser:
    """A subcommand's parser; `defaults`: what its namespace holds besides the options (`run`: its handler)."""
    parser = sub.add_parser(name, formatter_class=HelpFormatter, help=help, description=description)
    parser.set_defaults(**defaults)
    return parser


def _build_testset_arguments(t: argparse.ArgumentParser) -> None:
    tsub = t.add_subparsers(dest="testset", required=True, metavar="TESTSET")
    nyu = (
        "nyu",
        "the 654 NYUv2 labeled test images",
        "The testNdxs (1-based) images and depths of the labeled NYUv2 set, in splits.mat order.",
        NYU_TESTSET_SECTIONS,
    )
    scannet = (
        "scannet",
        "the ScanNet test frames of a list",
        "The frames named by --list under --root, laid out as scene/color/N.jpg + "
        "scene/depth/N.png or flattened as scene_color_N.jpg + scene_depth_N.png "
        "(depth uint16 mm, 640×480; 1296×968 colour is area-resized to 640×480).",
        SCANNET_TESTSET_SECTIONS,
    )
    sequence = (
        "sequence",
        "frames of RGB-D sequences (TUM RGB-D, 7-Scenes, ScanNet scenes)",
        f"Every --every-th (default {DEFAULT_EVERY}) of the usable frames --frames A:B of each "
        "sequence under ROOT (--source: tum SEQ/rgb.txt, depth.txt, rgb/, depth/; 7scenes "
        "SCENE/frame-NNNNNN.color.png|jpg + .depth.png; scannet SCENE/color/, depth/, intrinsic/), "
        "undistorted with K kept, area-resized to 640×480 with depth in metres (nearest) and each "
        "image's K; scored with indoor-eval's sequence protocol (docs/evaluation.md).",
        SEQUENCE_TESTSET_SECTIONS,
    )
    for name, help_, description, sections in (nyu, scannet, sequence):
        add_section_options(_subcommand(tsub, name, help_, description, sections=sections), sections)


def run_build(args: argparse.Namespace) -> int:
    """build-shards: build (or reuse) the shards and manifest of OUT_DIR and summarise them."""
    return build(section_options(args, BUILD_SECTIONS))


def build(given: Mapping[str, Mapping[str, Any]]) -> int:
    """build-shards with the values of `BUILD_SECTIONS`' fields, by section (`run_build`)."""
    config = PrepConfig(
        sampling=SamplingParams(**given["sampling"]),
        source=SourceParams(**given["source"]),
        camera=CameraOptions(**given["camera"]),
        superpixels=SuperpixelParams(**given["superpixels"]),
        lines=LineParams(**given["lines"]),
        **given["shards"],
    )
    include, exclude = SceneSelection(**given["scenes"]).filters()
    folders = BuildFolders(**given["folders"])
    summary = build_shards(folders.raw_root, folders.out_dir, config, RunOptions(**given["run"]), include, exclude)
    m = summary.manifest
    t = m["totals"]
    print(
        f"{t['scenes']} scenes, {t['frames']} frames, {t['samples']} samples, {t['lines']} lines in "
        f"{t['shards']} shard(s) ({summary.shards_written} written, {summary.shards_reused} reused), "
        f"{t['bytes'] / 2**20:.1f} MiB, {summary.seconds:.1f} s"
    )
    if m["excluded"]:
        reasons = Counter(e["reason"] for e in m["excluded"])
        print(
            f"excluded {len(m['excluded'])} scene(s) (listed in the manifest): "
            + "; ".join(f"{n} {reason}" for reason, n in reasons.items())
        )
    if m["skipped"]:
        print(f"skipped {len(m['skipped'])} item(s) (listed in the manifest):")
        for item in m["skipped"][:10]:
            print(f"  {item['item']}: {item['reason']}")
        if len(m["skipped"]) > 10:
            print(f"  … and {len(m['skipped']) - 10} more")
    print(f"manifest: {summary.manifest_path}  dataset sha256: {m['dataset_sha256']}")
    return 0


def run_verify(args: argparse.Namespace) -> int:
    """verify: re-hash the shards of OUT_DIR against its manifest."""
    out_dir = ShardsFolder(**section_options(args, VERIFY_SECTIONS)["folder"]).out_dir
    m = verify(out_dir)
    t = m["totals"]
    print(
        f"OK: {t['shards']} shard(s), {t['frames']} frames, {t['samples']} samples match "
        f"{out_dir / 'manifest.json'}"
        f" (dataset sha256 {m['dataset_sha256']})"
    )
    return 0


def run_merge(args: argparse.Namespace) -> int:
    """merge: join the partition builds into one manifest."""
    given = section_options(args, MERGE_SECTIONS)
    out_dirs, into = list(MergeFolders(**given["folders"]).out_dirs), MergeOptions(**given["merge"]).into
    m = merge(out_dirs, into)
    dest = into or out_dirs[0]
    print(
        f"merged {len(out_dirs)} partition(s) into {dest / 'manifest.json'}: {m['totals']['shards']} shard(s), "
        f"{m['totals']['samples']} samples (dataset sha256 {m['dataset_sha256']})"
    )
    return 0


def run_preview(args: argparse.Namespace) -> int:
    """preview: draw samples of the shards to a PNG."""
    return preview(command_options(args, "preview", PreviewOptions))


def preview(options: PreviewOptions) -> int:
    """preview with `options` (`run_preview`)."""
    png = options.out or options.out_dir / "preview.png"
    rows = write_preview(options.out_dir, png, options.samples, options.force)
    print(f"wrote {png} ({rows} samples)")
    return 0


def run_build_testset(args: argparse.Namespace) -> int:
    """build-testset: write the NYUv2, ScanNet or sequence test set and its manifest."""
    return build_testset(args.testset, section_options(args, args.sections))


def build_testset(testset: str, given: Mapping[str, Mapping[str, Any]]) -> int:
    """build-testset `testset` ("nyu", "scannet", "sequence") with the values of its sections' fields
    (`run_build_testset`)."""
    write = WriteOptions(**given["write"])
    out = TestsetFile(**given["file"]).out
    if testset == "nyu":
        nyu = NyuSource(**given["source"])
        m = build_nyu_testset(nyu.labeled, nyu.splits, out, write)
    elif testset == "sequence":
        sequences = SequenceSource(**given["source"])
        try:
            camera = CameraOptions(**given["camera"])
        except ValueError as err:  # e.g. --field-of-view 0
            raise UsageError(str(err)) from None
        m = build_sequence_testset(
            sequences.source,
            sequences.root,
            out,
            sequences.every,
            sequences.frames,
            camera,
            write,
        )
    else:
        scannet = ScannetSource(**given["source"])
        m = build_scannet_testset(scannet.root, scannet.list_file, out, write)
    print(
        f"wrote {out}: {m['num_images']} {m['protocol']} test images, {m['bytes'] / 2**20:.1f} MiB, "
        f"sha256 {m['sha256']}; manifest {out.with_suffix('.json')}"
    )
    return 0


def run_make_demo(args: argparse.Namespace) -> int:
    """make-demo: render the synthetic world."""
    given = section_options(args, DEMO_SECTIONS)
    return make_demo(DemoFolder(**given["folder"]).out, WorldParams(**given["world"]))


def make_demo(out: Path, params: WorldParams) -> int:
    """make-demo: render the world of `params` into `out` (`run_make_demo`)."""
    w = make_demo_world(out, **dataclasses.asdict(params))
    print(
        f"wrote {len(w.scenes)} raw scene(s) to {w.out / 'raw'}, {w.labeled_images} labeled images "
        f"({len(w.test_scenes)} test scene(s)) to {w.out / 'labeled'}, {w.bytes / 2**20:.1f} MiB in "
        f"{w.seconds:.1f} s ({w.seconds_per_scene:.1f} s per scene); description: {w.out / 'world.json'}"
    )
    return 0


# name, help, description, handler, the sections of its options (None: build-testset's subcommands have them)
SUBCOMMANDS: tuple[tuple[str, str, str, Callable[[argparse.Namespace], int], Sections | None], ...] = (
    (
        "build-shards",
        "raw NYUv2 scenes (or footage) → HDF5 shards + manifest.json",
        "Read the raw NYUv2 scenes under RAW_ROOT (scene folders, or part folders of scene "
        "folders), synchronise, sample targets and sources, undistort, crop, resize to 320×256, "
        "compute superpixel pseudo-planes and LSD lines, and write OUT_DIR/shards/*.h5 and "
        "OUT_DIR/manifest.json. Re-running on the same OUT_DIR reuses the shards that verify. "
        "With --source, RAW_ROOT holds footage instead: TUM RGB-D or 7-Scenes sequences, ScanNet's exported "
        "frames, folders of images or video files, each with its own camera (docs/footage.md).",
        run_build,
        BUILD_SECTIONS,
    ),
    (
        "verify",
        "re-hash the shards and check them against the manifest",
        "Re-hash every shard of OUT_DIR and check its schema and counts against "
        "OUT_DIR/manifest.json; exits 1 naming the first mismatch.",
        run_verify,
        VERIFY_SECTIONS,
    ),
    (
        "merge",
        "join the partition builds of one plan",
        "Join the manifests of the N partition builds (--partition I/N) of one plan into one "
        "manifest in the first OUT_DIR (or --into), linking the shards there, then verify the result.",
        run_merge,
        MERGE_SECTIONS,
    ),
    (
        "preview",
        "draw a PNG of samples from the shards",
        "Draw, for samples spread over the dataset in OUT_DIR, the source and target frames, the "
        "pseudo-planes, the line segments and (with --with-depth) depth.",
        run_preview,
        PREVIEW_SECTIONS,
    ),
    (
        "build-testset",
        "NYUv2, ScanNet or RGB-D sequence test images → one HDF5",
        "Write an evaluation test set (640×480 RGB, depth in metres, indices, names, protocol "
        "and intrinsics) to OUT.h5 and its checksummed manifest to OUT.json.",
        run_build_testset,
        None,
    ),
    (
        "make-demo",
        "render a small synthetic NYUv2 (raw + labeled)",
        "Render seeded box rooms by exact ray casting through the NYU Kinect calibration: "
        "OUT/raw/<scene>/ as the raw download (distorted RGB PPM, little-endian Kinect "
        "disparity PGM, asynchronous timestamps, INDEX.txt), held-out test scenes as "
        "OUT/labeled/nyu_depth_v2_labeled.mat (v7.3) + splits.mat (v5), and "
        "OUT/world.json. Then, for the default world: "
        f"indoor-prep build-shards OUT/raw SHARDS --config {DEMO_BUILD_CONFIG} (short "
        "scenes: every frame a target, sources ±K frames with 2K + 1 ≤ --frames, here "
        f"{DEFAULT_FRAMES}; the build-shards defaults need 21 frames a scene; these "
        "defaults are `make demo`'s world) "
        "and indoor-prep build-testset nyu --labeled OUT/labeled/nyu_depth_v2_labeled.mat "
        "--splits OUT/labeled/splits.mat TEST.h5.",
        run_make_demo,
        DEMO_SECTIONS,
    ),
)


def run_subcommand(args: argparse.Namespace) -> int:
    """Run the handler that the chosen subcommand's parser set (`args.run`)."""
    return args.run(args)


def main(argv: Sequence[str] | None = None) -> int:
    """indoor-prep: a user error is one line and exit 1, Ctrl-C exit 130 (`run_command`)."""
    return run_command(PROG, build_parser().parse_args, run_subcommand, argv, interrupted=INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
