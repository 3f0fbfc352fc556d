"""`indoor-prep`: build, verify and merge the training shards from the raw NYU Depth V2 sequences."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from indoordepth.cli.args import HelpFormatter, OneLineParser, non_negative_int, positive_int, run_command
from indoordepth.machine import available_cpus
from indoordepth.pipeline.build import PrepConfig, RunOptions, SceneFilter, build_shards
from indoordepth.pipeline.lines import LineParams
from indoordepth.pipeline.manifest import merge, verify
from indoordepth.pipeline.planes import RESOLUTIONS, SuperpixelParams
from indoordepth.pipeline.preview import write_preview
from indoordepth.pipeline.sampling import SamplingParams
from indoordepth.pipeline.shards import COMPRESSIONS
from indoordepth.pipeline.splits import NYU_TEST_RAW_RGB, read_scene_list
from indoordepth.pipeline.testsets import SCANNET_TEST_LIST, build_nyu_testset, build_scannet_testset
from indoordepth.synthetic.world import (
    DEFAULT_FRAME_STEP,
    DEFAULT_FRAMES,
    DEFAULT_PRESET,
    DEFAULT_RENDER_STEP,
    DEFAULT_SCENES,
    DEFAULT_SEED,
    DEFAULT_TEST_FRAMES,
    DEFAULT_TEST_SCENES,
    DEMO_BUILD_OPTIONS,
    DEMO_SOURCE_OFFSET,
    PRESETS,
    RENDER_STEPS,
    make_demo_world,
)

PROG = "indoor-prep"
INTERRUPTED = "interrupted; run the same command again to resume"
Subcommands = argparse._SubParsersAction  # what `add_subparsers` returns


def _partition(text: str) -> tuple[int, int]:
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N (e.g. 2/4), got {text!r}") from None
    if not 1 <= index <= count:
        raise argparse.ArgumentTypeError(f"expected 1 <= I <= N, got {text!r}")
    return index, count


def _demo_frames(text: str) -> int:
    """argparse type: frames of a demo scene, enough for one sample of the demo's build (a frame and
    --source-offset frames on each side)."""
    value = int(text)
    minimum = 2 * DEMO_SOURCE_OFFSET + 1
    if value < minimum:
        raise argparse.ArgumentTypeError(
            f"must be >= {minimum}, got {value}: a sample is a frame with "
            f"{DEMO_SOURCE_OFFSET} on each side, so fewer frames never give one"
        )
    return value


def build_parser() -> argparse.ArgumentParser:
    """indoor-prep's parser: one subcommand per step; each subcommand's `run` handles it."""
    parser = OneLineParser(
        prog=PROG,
        formatter_class=HelpFormatter,
        description="Offline data preparation for IndoorDepth: raw NYU Depth V2 sequences → verified HDF5 shards.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_build_shards, _add_verify, _add_merge, _add_preview, _add_build_testset, _add_make_demo):
        add(sub)
    return parser


def _subcommand(sub: Subcommands, name: str, help: str, description: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, formatter_class=HelpFormatter, help=help, description=description)


def _add_build_shards(sub: Subcommands) -> None:
    b = _subcommand(
        sub,
        "build-shards",
        "raw NYUv2 scenes → HDF5 shards + manifest.json",
        "Read the raw NYUv2 scenes under RAW_ROOT (scene folders, or part folders of scene "
        "folders), synchronise, sample targets and sources, undistort, crop, resize to 320×256, "
        "compute superpixel pseudo-planes and LSD lines, and write OUT_DIR/shards/*.h5 and "
        "OUT_DIR/manifest.json. Re-running on the same OUT_DIR reuses the shards that verify.",
    )
    b.set_defaults(run=run_build)
    b.add_argument("raw_root", type=Path, metavar="RAW_ROOT", help="root of the raw NYUv2 scene folders")
    b.add_argument("out_dir", type=Path, metavar="OUT_DIR", help="output folder (shards/, manifest.json)")
    b.add_argument(
        "--scenes",
        type=Path,
        metavar="FILE",
        default=None,
        help="only the scenes named in FILE (e.g. data_manifests/nyu_train_scenes_284_hu.txt); "
        "default: every scene under RAW_ROOT",
    )
    b.add_argument(
        "--exclude-scenes",
        metavar="FILE",
        default=str(NYU_TEST_RAW_RGB),
        help="leave out the scenes named in FILE; 'none' excludes nothing (default: %(default)s, "
        "the scenes of the 654 NYUv2 test images)",
    )
    b.add_argument(
        "--stride",
        type=positive_int,
        default=SamplingParams.stride,
        help="every STRIDE-th synchronised frame is a target",
    )
    b.add_argument(
        "--source-offset",
        type=positive_int,
        default=SamplingParams.source_offset,
        metavar="OFFSET",
        help="the sources are the frames OFFSET before and after the target",
    )
    b.add_argument(
        "--with-depth",
        action="store_true",
        help="also store the synchronised Kinect depth, projected into the RGB camera (metres)",
    )
    b.add_argument(
        "--compression",
        choices=COMPRESSIONS,
        default=PrepConfig.compression,
        help="HDF5 compression of frames, planes and depth (lzf: best build and read speed for "
        "its size, see benchmarks/prep_throughput.py)",
    )
    b.add_argument(
        "--shard-frames",
        type=positive_int,
        default=PrepConfig.shard_frames,
        help="close a shard once it holds this many frames (whole scenes per shard)",
    )
    b.add_argument(
        "--superpixel-resolution",
        choices=sorted(RESOLUTIONS),
        default=SuperpixelParams.resolution,
        help="resolution of the Felzenszwalb segmentation: 320x256 with the area threshold scaled "
        "(~741 px), the authors' 384x288 with 1000 px, or 160x128 (5× faster, for networks at "
        "160x128 or less)",
    )
    b.add_argument(
        "--max-lines",
        type=non_negative_int,
        default=LineParams.max_lines,
        help="keep at most this many segments, longest first",
    )
    b.add_argument(
        "--workers", type=non_negative_int, default=0, help="parallel processes over scenes; 0 = one per available CPU"
    )
    b.add_argument(
        "--partition",
        type=_partition,
        default="1/1",
        metavar="I/N",
        help="build only shards I, I+N, I+2N, … of the plan (1-based), for N machines; join with merge",
    )
    b.add_argument("--hash-inputs", action="store_true", help="record the sha256 of every raw file used")
    b.add_argument(
        "--strict", action="store_true", help="stop at the first bad file or scene instead of skipping and recording it"
    )
    b.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_verify(sub: Subcommands) -> None:
    v = _subcommand(
        sub,
        "verify",
        "re-hash the shards and check them against the manifest",
        "Re-hash every shard of OUT_DIR and check its schema and counts against "
        "OUT_DIR/manifest.json; exits 1 naming the first mismatch.",
    )
    v.set_defaults(run=run_verify)
    v.add_argument("out_dir", type=Path, metavar="OUT_DIR")


def _add_merge(sub: Subcommands) -> None:
    m = _subcommand(
        sub,
        "merge",
        "join the partition builds of one plan",
        "Join the manifests of the N partition builds (--partition I/N) of one plan into one "
        "manifest in the first OUT_DIR (or --into), linking the shards there, then verify the result.",
    )
    m.set_defaults(run=run_merge)
    m.add_argument("out_dirs", type=Path, nargs="+", metavar="OUT_DIR")
    m.add_argument("--into", type=Path, default=None, help="destination folder; default: the first OUT_DIR")


def _add_preview(sub: Subcommands) -> None:
    p = _subcommand(
        sub,
        "preview",
        "draw a PNG of samples from the shards",
        "Draw, for samples spread over the dataset in OUT_DIR, the source and target frames, the "
        "pseudo-planes, the line segments and (with --with-depth) depth.",
    )
    p.set_defaults(run=run_preview)
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p.add_argument("--out", type=Path, default=None, help="PNG to write; default: OUT_DIR/preview.png")
    p.add_argument("--samples", type=positive_int, default=4, help="number of samples (rows)")


def _add_build_testset(sub: Subcommands) -> None:
    t = _subcommand(
        sub,
        "build-testset",
        "NYUv2 or ScanNet test images → one HDF5",
        "Write an evaluation test set (640×480 RGB, depth in metres, indices, names, protocol "
        "and intrinsics) to OUT.h5 and its checksummed manifest to OUT.json.",
    )
    t.set_defaults(run=run_build_testset)
    tsub = t.add_subparsers(dest="testset", required=True, metavar="TESTSET")
    tn = _subcommand(
        tsub,
        "nyu",
        "the 654 NYUv2 labeled test images",
        "The testNdxs (1-based) images and depths of the labeled NYUv2 set, in splits.mat order.",
    )
    tn.add_argument(
        "--labeled",
        type=Path,
        required=True,
        default=argparse.SUPPRESS,
        metavar="MAT",
        help="nyu_depth_v2_labeled.mat (MATLAB v7.3); required",
    )
    tn.add_argument(
        "--splits",
        type=Path,
        required=True,
        default=argparse.SUPPRESS,
        metavar="MAT",
        help="splits.mat (MATLAB v5, testNdxs); required",
    )
    ts = _subcommand(
        tsub,
        "scannet",
        "the ScanNet test frames of a list",
        "The frames named by --list under --root, laid out as scene/color/N.jpg + "
        "scene/depth/N.png or flattened as scene_color_N.jpg + scene_depth_N.png "
        "(depth uint16 mm, 640×480; 1296×968 colour is area-resized to 640×480).",
    )
    ts.add_argument(
        "--root",
        type=Path,
        required=True,
        default=argparse.SUPPRESS,
        metavar="DIR",
        help="folder of the ScanNet frames; required",
    )
    ts.add_argument(
        "--list",
        type=Path,
        default=SCANNET_TEST_LIST,
        metavar="FILE",
        help="entries scene/color/<frame>.jpg, one per line",
    )
    for q in (tn, ts):
        q.add_argument("out", type=Path, metavar="OUT.h5", help="test set to write (manifest: OUT.json)")
        q.add_argument(
            "--compression", choices=COMPRESSIONS, default="lzf", help="HDF5 compression of images and depths"
        )
        q.add_argument(
            "--force",
            action="store_true",
            help="replace an OUT.h5 of other content (without it, one is refused; the same content is written again)",
        )
        q.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_make_demo(sub: Subcommands) -> None:
    d = _subcommand(
        sub,
        "make-demo",
        "render a small synthetic NYUv2 (raw + labeled)",
        "Render seeded box rooms by exact ray casting through the NYU Kinect calibration: "
        "OUT/raw/<scene>/ as the raw download (distorted RGB PPM, little-endian Kinect "
        "disparity PGM, asynchronous timestamps, INDEX.txt), held-out test scenes as "
        "OUT/labeled/nyu_depth_v2_labeled.mat (v7.3) + splits.mat (v5), and "
        "OUT/world.json. Then, for the default world: "
        f"indoor-prep build-shards OUT/raw SHARDS {' '.join(DEMO_BUILD_OPTIONS)} (short "
        "scenes: every frame a target, sources ±K frames with 2K + 1 ≤ --frames, here "
        f"{DEFAULT_FRAMES}; the build-shards defaults need 21 frames a scene; these "
        "defaults are `make demo`'s world) "
        "and indoor-prep build-testset nyu --labeled OUT/labeled/nyu_depth_v2_labeled.mat "
        "--splits OUT/labeled/splits.mat TEST.h5.",
    )
    d.set_defaults(run=run_make_demo)
    d.add_argument("out", type=Path, metavar="OUT", help="output folder; must not exist or be empty")
    d.add_argument("--scenes", type=positive_int, default=DEFAULT_SCENES, help="training scenes (raw sequences)")
    d.add_argument(
        "--frames",
        type=_demo_frames,
        default=DEFAULT_FRAMES,
        help="RGB and depth frames per training scene (every --frame-step-th of the 30 Hz stream)",
    )
    d.add_argument(
        "--test-scenes", type=positive_int, default=DEFAULT_TEST_SCENES, help="held-out scenes of the labeled test set"
    )
    d.add_argument(
        "--test-frames", type=positive_int, default=DEFAULT_TEST_FRAMES, help="labeled test images per test scene"
    )
    d.add_argument("--seed", type=non_negative_int, default=DEFAULT_SEED, help="world seed (same seed, same bytes)")
    d.add_argument(
        "--preset",
        choices=PRESETS,
        default=DEFAULT_PRESET,
        help="steady: a walk (0.5–1 m/s) through richly textured rooms with free-standing "
        "furniture, the camera turned 35–55° off the walk, always to the same side, with little "
        "sway (what the demo trains on); oblique: the same to either side with the full sway "
        "(≤ 15 °/s); learnable: that walk looking ahead (±15°); nyu-like: hand-held, "
        "rotation-heavy motion in rooms of nearly plain walls, as the real NYUv2",
    )
    d.add_argument(
        "--frame-step",
        type=positive_int,
        default=DEFAULT_FRAME_STEP,
        help="render every N-th frame of the 30 Hz stream (fewer frames for the same motion)",
    )
    d.add_argument(
        "--render-step",
        type=int,
        choices=RENDER_STEPS,
        default=DEFAULT_RENDER_STEP,
        help="raw training frames: one ray per pixel (1) or per 2×2 block, upsampled (2: 4× faster)",
    )
    d.add_argument("--workers", type=positive_int, default=available_cpus(), help="rendering processes (one per CPU)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")


def _scene_filter(value: str | Path | None, reason: str) -> SceneFilter | None:
    if value is None or str(value) == "none":
        return None
    return SceneFilter(read_scene_list(Path(value)), reason)


def run_build(args: argparse.Namespace) -> int:
    """build-shards: build (or reuse) the shards and manifest of OUT_DIR and summarise them."""
    config = PrepConfig(
        sampling=SamplingParams(stride=args.stride, source_offset=args.source_offset),
        superpixels=SuperpixelParams(resolution=args.superpixel_resolution),
        lines=LineParams(max_lines=args.max_lines),
        with_depth=args.with_depth,
        compression=args.compression,
        shard_frames=args.shard_frames,
    )
    options = RunOptions(
        workers=args.workers,
        partition=args.partition,
        hash_inputs=args.hash_inputs,
        strict=args.strict,
        progress=not args.no_progress,
    )
    include = _scene_filter(args.scenes, f"not in --scenes {args.scenes}")
    exclude = _scene_filter(
        args.exclude_scenes,
        f"held out: in the 654 test list ({NYU_TEST_RAW_RGB.name})"
        if args.exclude_scenes == str(NYU_TEST_RAW_RGB)
        else f"in --exclude-scenes {args.exclude_scenes}",
    )
    summary = build_shards(args.raw_root, args.out_dir, config, options, include, exclude)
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
    m = verify(args.out_dir)
    t = m["totals"]
    print(
        f"OK: {t['shards']} shard(s), {t['frames']} frames, {t['samples']} samples match "
        f"{args.out_dir / 'manifest.json'}"
        f" (dataset sha256 {m['dataset_sha256']})"
    )
    return 0


def run_merge(args: argparse.Namespace) -> int:
    """merge: join the partition builds into one manifest."""
    m = merge(args.out_dirs, args.into)
    dest = args.into or args.out_dirs[0]
    print(
        f"merged {len(args.out_dirs)} partition(s) into {dest / 'manifest.json'}: {m['totals']['shards']} shard(s), "
        f"{m['totals']['samples']} samples (dataset sha256 {m['dataset_sha256']})"
    )
    return 0


def run_preview(args: argparse.Namespace) -> int:
    """preview: draw samples of the shards to a PNG."""
    png = args.out or args.out_dir / "preview.png"
    rows = write_preview(args.out_dir, png, args.samples)
    print(f"wrote {png} ({rows} samples)")
    return 0


def run_build_testset(args: argparse.Namespace) -> int:
    """build-testset: write the NYUv2 or ScanNet test set and its manifest."""
    if args.testset == "nyu":
        m = build_nyu_testset(args.labeled, args.splits, args.out, args.compression, not args.no_progress, args.force)
    else:
        m = build_scannet_testset(args.root, args.list, args.out, args.compression, not args.no_progress, args.force)
    print(
        f"wrote {args.out}: {m['num_images']} {m['protocol']} test images, {m['bytes'] / 2**20:.1f} MiB, "
        f"sha256 {m['sha256']}; manifest {args.out.with_suffix('.json')}"
    )
    return 0


def run_make_demo(args: argparse.Namespace) -> int:
    """make-demo: render the synthetic world."""
    w = make_demo_world(
        args.out,
        args.scenes,
        args.frames,
        args.seed,
        args.test_scenes,
        args.test_frames,
        progress=not args.no_progress,
        preset=args.preset,
        frame_step=args.frame_step,
        render_step=args.render_step,
        workers=args.workers,
    )
    print(
        f"wrote {len(w.scenes)} raw scene(s) to {w.out / 'raw'}, {w.labeled_images} labeled images "
        f"({len(w.test_scenes)} test scene(s)) to {w.out / 'labeled'}, {w.bytes / 2**20:.1f} MiB in "
        f"{w.seconds:.1f} s ({w.seconds_per_scene:.1f} s per scene); description: {w.out / 'world.json'}"
    )
    return 0


def run_subcommand(args: argparse.Namespace) -> int:
    """Run the handler that the chosen subcommand's parser set (`args.run`)."""
    return args.run(args)


def main(argv: Sequence[str] | None = None) -> int:
    """indoor-prep: a user error is one line and exit 1, Ctrl-C exit 130 (`run_command`)."""
    return run_command(PROG, build_parser().parse_args, run_subcommand, argv, interrupted=INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
