"""`indoor-prep`: build, verify and merge the training shards from the raw NYU Depth V2 sequences."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from indoordepth.cli.args import OneLineParser, UsageError, error_line, non_negative_int, positive_int
from indoordepth.pipeline.build import BuildError, PrepConfig, RunOptions, SceneFilter, build_shards
from indoordepth.pipeline.lines import LineParams
from indoordepth.pipeline.manifest import ManifestError, merge, verify
from indoordepth.pipeline.planes import RESOLUTIONS, SuperpixelParams
from indoordepth.pipeline.rawio import RawDataError
from indoordepth.pipeline.sampling import SamplingParams
from indoordepth.pipeline.shards import COMPRESSIONS, ShardFormatError
from indoordepth.pipeline.testsets import SCANNET_TEST_LIST, TestSetError, build_nyu_testset, build_scannet_testset
from indoordepth.provenance import WriteError
from indoordepth.splits import NYU_TEST_RAW_RGB, SplitFileError, read_scene_list
from indoordepth.machine import available_cpus
from indoordepth.synthetic.world import (DEFAULT_FRAME_STEP, DEFAULT_FRAMES, DEFAULT_PRESET, DEFAULT_RENDER_STEP,
                                         DEFAULT_SCENES, DEFAULT_SEED, DEFAULT_TEST_FRAMES, DEFAULT_TEST_SCENES,
                                         DEMO_BUILD_OPTIONS, PRESETS, RENDER_STEPS, make_demo_world)

USER_ERRORS = (BuildError, ManifestError, RawDataError, SplitFileError, ShardFormatError, TestSetError, WriteError,
               ValueError)


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    pass


def _partition(text: str) -> tuple[int, int]:
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N (e.g. 2/4), got {text!r}") from None
    if not 1 <= index <= count:
        raise argparse.ArgumentTypeError(f"expected 1 <= I <= N, got {text!r}")
    return index, count


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="indoor-prep", formatter_class=_Formatter,
        description="Offline data preparation for IndoorDepth: raw NYU Depth V2 sequences → verified HDF5 shards.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    b = sub.add_parser(
        "build-shards", formatter_class=_Formatter, help="raw NYUv2 scenes → HDF5 shards + manifest.json",
        description="Read the raw NYUv2 scenes under RAW_ROOT (scene folders, or part folders of scene "
                    "folders), synchronise, sample targets and sources, undistort, crop, resize to 320×256, "
                    "compute superpixel pseudo-planes and LSD lines, and write OUT_DIR/shards/*.h5 and "
                    "OUT_DIR/manifest.json. Re-running on the same OUT_DIR reuses the shards that verify.")
    b.add_argument("raw_root", type=Path, metavar="RAW_ROOT", help="root of the raw NYUv2 scene folders")
    b.add_argument("out_dir", type=Path, metavar="OUT_DIR", help="output folder (shards/, manifest.json)")
    b.add_argument("--scenes", type=Path, metavar="FILE", default=None,
                   help="only the scenes named in FILE (e.g. data_manifests/nyu_train_scenes_284_hu.txt); "
                        "default: every scene under RAW_ROOT")
    b.add_argument("--exclude-scenes", metavar="FILE", default=str(NYU_TEST_RAW_RGB),
                   help="leave out the scenes named in FILE; the default list holds the scenes of the 654 "
                        "NYUv2 test images; 'none' excludes nothing")
    b.add_argument("--stride", type=int, default=SamplingParams.stride,
                   help="every STRIDE-th synchronised frame is a target")
    b.add_argument("--source-offset", type=int, default=SamplingParams.source_offset,
                   help="the sources are the frames OFFSET before and after the target")
    b.add_argument("--with-depth", action="store_true",
                   help="also store the synchronised Kinect depth, projected into the RGB camera (metres)")
    b.add_argument("--compression", choices=COMPRESSIONS, default=PrepConfig.compression,
                   help="HDF5 compression of frames, planes and depth (lzf: best build and read speed for "
                        "its size, see benchmarks/prep_throughput.py)")
    b.add_argument("--shard-frames", type=int, default=PrepConfig.shard_frames,
                   help="close a shard once it holds this many frames (whole scenes per shard)")
    b.add_argument("--superpixel-resolution", choices=sorted(RESOLUTIONS), default=SuperpixelParams.resolution,
                   help="resolution of the Felzenszwalb segmentation: 320x256 with the area threshold scaled "
                        "(~741 px), the authors' 384x288 with 1000 px, or 160x128 (5× faster, for networks at "
                        "160x128 or less)")
    b.add_argument("--max-lines", type=int, default=LineParams.max_lines, help="keep at most this many segments, longest first")
    b.add_argument("--workers", type=non_negative_int, default=0,
                   help="parallel processes over scenes; 0 = one per available CPU")
    b.add_argument("--partition", type=_partition, default="1/1", metavar="I/N",
                   help="build only shards I, I+N, I+2N, … of the plan (1-based), for N machines; join with merge")
    b.add_argument("--hash-inputs", action="store_true", help="record the sha256 of every raw file used")
    b.add_argument("--strict", action="store_true",
                   help="stop at the first bad file or scene instead of skipping and recording it")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")

    v = sub.add_parser("verify", formatter_class=_Formatter, help="re-hash the shards and check them against the manifest",
                       description="Re-hash every shard of OUT_DIR and check its schema and counts against "
                                   "OUT_DIR/manifest.json; exits 1 naming the first mismatch.")
    v.add_argument("out_dir", type=Path, metavar="OUT_DIR")

    m = sub.add_parser("merge", formatter_class=_Formatter, help="join the partition builds of one plan",
                       description="Join the manifests of the N partition builds (--partition I/N) of one plan "
                                   "into one manifest in the first OUT_DIR (or --into), linking the shards there, "
                                   "then verify the result.")
    m.add_argument("out_dirs", type=Path, nargs="+", metavar="OUT_DIR")
    m.add_argument("--into", type=Path, default=None, help="destination folder; default: the first OUT_DIR")

    p = sub.add_parser("preview", formatter_class=_Formatter, help="draw a PNG of samples from the shards",
                       description="Draw, for samples spread over the dataset in OUT_DIR, the source and target "
                                   "frames, the pseudo-planes, the line segments and (with --with-depth) depth.")
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    p.add_argument("--out", type=Path, default=None, help="PNG to write; default: OUT_DIR/preview.png")
    p.add_argument("--samples", type=positive_int, default=4, help="number of samples (rows)")

    t = sub.add_parser("build-testset", formatter_class=_Formatter, help="NYUv2 or ScanNet test images → one HDF5",
                       description="Write an evaluation test set (640×480 RGB, depth in metres, indices, names, "
                                   "protocol and intrinsics) to OUT.h5 and its checksummed manifest to OUT.json.")
    tsub = t.add_subparsers(dest="testset", required=True, metavar="TESTSET")
    tn = tsub.add_parser("nyu", formatter_class=_Formatter, help="the 654 NYUv2 labeled test images",
                         description="The testNdxs (1-based) images and depths of the labeled NYUv2 set, in "
                                     "splits.mat order.")
    tn.add_argument("--labeled", type=Path, required=True, default=argparse.SUPPRESS, metavar="MAT",
                    help="nyu_depth_v2_labeled.mat (MATLAB v7.3); required")
    tn.add_argument("--splits", type=Path, required=True, default=argparse.SUPPRESS, metavar="MAT",
                    help="splits.mat (MATLAB v5, testNdxs); required")
    ts = tsub.add_parser("scannet", formatter_class=_Formatter, help="the ScanNet test frames of a list",
                         description="The frames named by --list under --root, laid out as scene/color/N.jpg + "
                                     "scene/depth/N.png or flattened as scene_color_N.jpg + scene_depth_N.png "
                                     "(depth uint16 mm, 640×480; 1296×968 colour is area-resized to 640×480).")
    ts.add_argument("--root", type=Path, required=True, default=argparse.SUPPRESS, metavar="DIR",
                    help="folder of the ScanNet frames; required")
    ts.add_argument("--list", type=Path, default=SCANNET_TEST_LIST, metavar="FILE",
                    help="entries scene/color/<frame>.jpg, one per line")
    for q in (tn, ts):
        q.add_argument("out", type=Path, metavar="OUT.h5", help="test set to write (manifest: OUT.json)")
        q.add_argument("--compression", choices=COMPRESSIONS, default="lzf", help="HDF5 compression of images and depths")
        q.add_argument("--no-progress", action="store_true", help="no progress bar")

    d = sub.add_parser("make-demo", formatter_class=_Formatter, help="render a small synthetic NYUv2 (raw + labeled)",
                       description="Render seeded box rooms by exact ray casting through the NYU Kinect calibration: "
                                   "OUT/raw/<scene>/ as the raw download (distorted RGB PPM, little-endian Kinect "
                                   "disparity PGM, asynchronous timestamps, INDEX.txt), held-out test scenes as "
                                   "OUT/labeled/nyu_depth_v2_labeled.mat (v7.3) + splits.mat (v5), and "
                                   "OUT/world.json. Then, for the default world: "
                                   f"indoor-prep build-shards OUT/raw SHARDS {' '.join(DEMO_BUILD_OPTIONS)} (short "
                                   "scenes: every frame a target, sources ±K frames with 2K + 1 ≤ --frames, here "
                                   f"{DEFAULT_FRAMES}; the build-shards defaults need 21 frames a scene; these "
                                   "defaults are `make demo`'s world) "
                                   "and indoor-prep build-testset nyu --labeled OUT/labeled/nyu_depth_v2_labeled.mat "
                                   "--splits OUT/labeled/splits.mat TEST.h5.")
    d.add_argument("out", type=Path, metavar="OUT", help="output folder; must not exist or be empty")
    d.add_argument("--scenes", type=int, default=DEFAULT_SCENES, help="training scenes (raw sequences)")
    d.add_argument("--frames", type=int, default=DEFAULT_FRAMES, help="RGB and depth frames per training scene (every --frame-step-th of the 30 Hz stream)")
    d.add_argument("--test-scenes", type=int, default=DEFAULT_TEST_SCENES,
                   help="held-out scenes of the labeled test set")
    d.add_argument("--test-frames", type=int, default=DEFAULT_TEST_FRAMES, help="labeled test images per test scene")
    d.add_argument("--seed", type=int, default=DEFAULT_SEED, help="world seed (same seed, same bytes)")
    d.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET,
                   help="oblique: a steady walk (0.5–1 m/s, ≤ 15 °/s) through richly textured rooms with "
                        "free-standing furniture, the camera turned 35–55° off the walk (what the demo trains "
                        "on); learnable: the same walk looking ahead (±15°); nyu-like: hand-held, "
                        "rotation-heavy motion in rooms of nearly plain walls, as the real NYUv2")
    d.add_argument("--frame-step", type=positive_int, default=DEFAULT_FRAME_STEP,
                   help="render every N-th frame of the 30 Hz stream (fewer frames for the same motion)")
    d.add_argument("--render-step", type=int, choices=RENDER_STEPS, default=DEFAULT_RENDER_STEP,
                   help="raw training frames: one ray per pixel (1) or per 2×2 block, upsampled (2: 4× faster)")
    d.add_argument("--workers", type=positive_int, default=available_cpus(), help="rendering processes (one per CPU)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _scene_filter(value: str | Path | None, reason: str) -> SceneFilter | None:
    if value is None or str(value) == "none":
        return None
    return SceneFilter(read_scene_list(Path(value)), reason)


def run_build(args: argparse.Namespace) -> int:
    config = PrepConfig(
        sampling=SamplingParams(stride=args.stride, source_offset=args.source_offset),
        superpixels=SuperpixelParams(resolution=args.superpixel_resolution),
        lines=LineParams(max_lines=args.max_lines),
        with_depth=args.with_depth, compression=args.compression, shard_frames=args.shard_frames)
    options = RunOptions(workers=args.workers, partition=args.partition, hash_inputs=args.hash_inputs,
                         strict=args.strict, progress=not args.no_progress)
    include = _scene_filter(args.scenes, f"not in --scenes {args.scenes}")
    exclude = _scene_filter(args.exclude_scenes, f"held out: in the 654 test list ({NYU_TEST_RAW_RGB.name})"
                            if args.exclude_scenes == str(NYU_TEST_RAW_RGB) else f"in --exclude-scenes {args.exclude_scenes}")
    summary = build_shards(args.raw_root, args.out_dir, config, options, include, exclude)
    m = summary.manifest
    t = m["totals"]
    print(f"{t['scenes']} scenes, {t['frames']} frames, {t['samples']} samples, {t['lines']} lines in "
          f"{t['shards']} shard(s) ({summary.shards_written} written, {summary.shards_reused} reused), "
          f"{t['bytes'] / 2**20:.1f} MiB, {summary.seconds:.1f} s")
    if m["excluded"]:
        reasons = Counter(e["reason"] for e in m["excluded"])
        print(f"excluded {len(m['excluded'])} scene(s) (listed in the manifest): "
              + "; ".join(f"{n} {reason}" for reason, n in reasons.items()))
    if m["skipped"]:
        print(f"skipped {len(m['skipped'])} item(s) (listed in the manifest):")
        for item in m["skipped"][:10]:
            print(f"  {item['item']}: {item['reason']}")
        if len(m["skipped"]) > 10:
            print(f"  … and {len(m['skipped']) - 10} more")
    print(f"manifest: {summary.manifest_path}  dataset sha256: {m['dataset_sha256']}")
    return 0


def run_verify(args: argparse.Namespace) -> int:
    m = verify(args.out_dir)
    t = m["totals"]
    print(f"OK: {t['shards']} shard(s), {t['frames']} frames, {t['samples']} samples match {args.out_dir / 'manifest.json'}"
          f" (dataset sha256 {m['dataset_sha256']})")
    return 0


def run_merge(args: argparse.Namespace) -> int:
    m = merge(args.out_dirs, args.into)
    dest = args.into or args.out_dirs[0]
    print(f"merged {len(args.out_dirs)} partition(s) into {dest / 'manifest.json'}: {m['totals']['shards']} shard(s), "
          f"{m['totals']['samples']} samples (dataset sha256 {m['dataset_sha256']})")
    return 0


def run_preview(args: argparse.Namespace) -> int:
    # Imported here: the preview's colour maps live with inference, which loads torch; build-shards does not need it.
    from indoordepth.pipeline.preview import write_preview

    png = args.out or args.out_dir / "preview.png"
    rows = write_preview(args.out_dir, png, args.samples)
    print(f"wrote {png} ({rows} samples)")
    return 0


def run_build_testset(args: argparse.Namespace) -> int:
    if args.testset == "nyu":
        m = build_nyu_testset(args.labeled, args.splits, args.out, args.compression, not args.no_progress)
    else:
        m = build_scannet_testset(args.root, args.list, args.out, args.compression, not args.no_progress)
    print(f"wrote {args.out}: {m['num_images']} {m['protocol']} test images, {m['bytes'] / 2**20:.1f} MiB, "
          f"sha256 {m['sha256']}; manifest {args.out.with_suffix('.json')}")
    return 0


def run_make_demo(args: argparse.Namespace) -> int:
    w = make_demo_world(args.out, args.scenes, args.frames, args.seed, args.test_scenes, args.test_frames,
                        progress=not args.no_progress, preset=args.preset, frame_step=args.frame_step,
                        render_step=args.render_step, workers=args.workers)
    print(f"wrote {len(w.scenes)} raw scene(s) to {w.out / 'raw'}, {w.labeled_images} labeled images "
          f"({len(w.test_scenes)} test scene(s)) to {w.out / 'labeled'}, {w.bytes / 2**20:.1f} MiB in "
          f"{w.seconds:.1f} s ({w.seconds_per_scene:.1f} s per scene); description: {w.out / 'world.json'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except UsageError as err:
        print(f"indoor-prep: error: {err}", file=sys.stderr)
        return 1
    handlers = {"build-shards": run_build, "verify": run_verify, "merge": run_merge, "preview": run_preview,
                "build-testset": run_build_testset, "make-demo": run_make_demo}
    try:
        return handlers[args.command](args)
    except USER_ERRORS as err:
        print(f"indoor-prep {args.command}: error: {error_line(err)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"indoor-prep {args.command}: interrupted; run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
