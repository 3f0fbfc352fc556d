"""`make demo`: the pipeline end to end on the small embedded set of real NYU frames.

Writes two raw-format NYUv2 scenes (timestamped PPM/PGM, INDEX.txt) from the real frames in
tests/data, builds the shards with the paper's sampling (every 5th frame, sources ±10) and depth,
verifies them against the manifest, and draws a preview. Usage: python -m indoordepth.demo OUT
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import cv2

from indoordepth.cli.prep import main as prep
from indoordepth.pipeline.rawio import read_pgm
from indoordepth.pipeline.rawscene import write_raw_scene

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"
FRAMES_PER_SCENE = 40  # the 8 real frames of each video, cycled: 4 targets per scene at stride 5, offset 10


def write_demo_raw_root(root: Path) -> None:
    depth = read_pgm(DATA / "nyu_raw_frame" / "NYU_depth.pgm")
    for k, (scene, video) in enumerate((("bedroom_0001", "nyu_0"), ("living_room_0001", "nyu_1"))):
        frames = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
                  for p in sorted((DATA / "nyu_video" / video).glob("*.png"))]
        rgb = [frames[i % len(frames)] for i in range(FRAMES_PER_SCENE)]
        write_raw_scene(root / scene, rgb, [depth] * FRAMES_PER_SCENE, start_time=1294851000.0 + 100 * k, seed=k)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="demo output folder (replaced)")
    args = parser.parse_args(argv)
    if args.out.exists():
        shutil.rmtree(args.out)
    raw, shards = args.out / "raw", args.out / "shards"
    print(f"1/4 writing a raw-format NYUv2 root from the embedded real frames: {raw}")
    write_demo_raw_root(raw)
    print("2/4 indoor-prep build-shards")
    steps = [["build-shards", str(raw), str(shards), "--with-depth"],
             ["verify", str(shards)],
             ["preview", str(shards), "--out", str(args.out / "preview.png"), "--samples", "4"]]
    for number, step in enumerate(steps, start=2):
        if number > 2:
            print(f"{number}/4 indoor-prep {step[0]}")
        code = prep(step)
        if code:
            return code
    print(f"done: shards and manifest in {shards}, picture in {args.out / 'preview.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
