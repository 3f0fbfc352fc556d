"""Test sets in the inputs' own layouts: NYUv2's labeled.mat and splits.mat from the two real keyframes,
ScanNet folders and lists from the real SUN3D frames, and a built NYU test set."""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
import scipy.io

from helpers.frames import nyu_frame
from helpers.paths import RGBD
from indoordepth.pipeline.testset_builders import WriteOptions, build_nyu_testset

NYU_FRAMES = ("1", "4")


def nyu_like_frames(count: int) -> tuple[np.ndarray, np.ndarray]:
    """`count` distinct (rgb, depth) pairs from the two real frames (originals, then mirrored, …)."""
    rgbs, depths = [], []
    for k in range(count):
        rgb, depth = nyu_frame(NYU_FRAMES[k % 2])
        if k // 2 % 2:
            rgb, depth = rgb[:, ::-1], depth[:, ::-1]
        rgbs.append(np.roll(rgb, k // 4, axis=0))
        depths.append(np.roll(depth, k // 4, axis=0))
    return np.stack(rgbs), np.stack(depths)


def write_labeled_mat(path: Path, rgbs: np.ndarray, depths: np.ndarray) -> Path:
    """A MATLAB v7.3-layout labeled file: images (N, 3, 640, 480) uint8, depths (N, 640, 480) float32.

    h5py sees MATLAB's column-major arrays transposed, so images[i].transpose(2, 1, 0) and
    depths[i].T give back (480, 640, 3) and (480, 640). v7.3 files start with a 512-byte user block.
    """
    with h5py.File(path, "w", userblock_size=512) as f:
        f["images"] = np.stack([rgb.transpose(2, 1, 0) for rgb in rgbs])
        f["depths"] = np.stack([d.T for d in depths]).astype(np.float32)
    return path


def write_splits_mat(path: Path, test: list[int], train: list[int]) -> Path:
    """A MATLAB v5 splits.mat with 1-based column vectors (MATLAB doubles)."""
    scipy.io.savemat(
        path,
        {
            "testNdxs": np.array(test, dtype=np.float64)[:, None],
            "trainNdxs": np.array(train, dtype=np.float64)[:, None],
        },
    )
    return path


def make_nyu_testset(
    tmp: Path, count: int = 5, test: tuple[int, ...] = (4, 1, 5)
) -> tuple[Path, np.ndarray, np.ndarray]:
    """Build a NYU test set from `count` labeled frames; returns (OUT.h5, all rgbs, all depths)."""
    rgbs, depths = nyu_like_frames(count)
    labeled = write_labeled_mat(tmp / "labeled.mat", rgbs, depths)
    splits = write_splits_mat(tmp / "splits.mat", list(test), [i for i in range(1, count + 1) if i not in test])
    out = tmp / "nyu_test.h5"
    build_nyu_testset(labeled, splits, out, write=WriteOptions(progress=False))
    return out, rgbs, depths


def sun3d_frame(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Real SUN3D frame: (480, 640, 3) uint8 RGB, (480, 640) uint16 millimetres."""
    folder = RGBD / "sun3d_studyroom_1"
    rgb = cv2.cvtColor(cv2.imread(str(folder / f"frame-{name}.color.png")), cv2.COLOR_BGR2RGB)
    return rgb, cv2.imread(str(folder / f"frame-{name}.depth.png"), cv2.IMREAD_UNCHANGED)


# (entry, sun3d frame, colour size): the third is stored at ScanNet's own 1296×968 colour size.
SCANNET_ENTRIES = (
    ("scene0011_00/color/1860.jpg", "000000", (640, 480)),
    ("scene0011_00/color/620.jpg", "000116", (640, 480)),
    ("scene0707_00/color/10.jpg", "000116", (1296, 968)),
)


def make_scannet_root(root: Path, layout: str) -> tuple[Path, list[str]]:
    """ScanNet frames in the 'nested' or 'flat' layout, JPG colour + uint16 mm PNG depth; returns (root, entries)."""
    for entry, frame, size in SCANNET_ENTRIES:
        scene, _, name = entry.split("/")
        number = name.removesuffix(".jpg")
        rgb, depth_mm = sun3d_frame(frame)
        if size != (640, 480):
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_LINEAR)
        if layout == "nested":
            colour, depth = root / scene / "color" / f"{number}.jpg", root / scene / "depth" / f"{number}.png"
        else:
            colour, depth = root / f"{scene}_color_{number}.jpg", root / f"{scene}_depth_{number}.png"
        colour.parent.mkdir(parents=True, exist_ok=True)
        depth.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(colour), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(depth), depth_mm)
    return root, [entry for entry, _, _ in SCANNET_ENTRIES]


def write_list(path: Path, entries: list[str]) -> Path:
    path.write_text("# ScanNet test frames\n" + "\n".join(entries) + "\n\n")
    return path
