"""The labeled NYUv2 files of the synthetic world as MATLAB writes them: `nyu_depth_v2_labeled.mat`
(v7.3, HDF5) and `splits.mat` (v5), byte-reproducible."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import scipy.io

from indoordepth.camera import RAW_HEIGHT, RAW_WIDTH
from indoordepth.files import atomic_path, atomic_write_bytes

# MATLAB v7.3 = HDF5 with a 512-byte user block whose first 128 bytes are the MAT header.
_MAT73_USERBLOCK = 512
_MAT73_TEXT = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: indoordepth synthetic world HDF5 schema 1.00 ."
_MAT5_TEXT = b"MATLAB 5.0 MAT-file, Platform: posix, Created by: indoordepth synthetic world"


def write_labeled_mat(path: Path, frames: Iterator[tuple[np.ndarray, np.ndarray]], count: int) -> None:
    """Write a MATLAB v7.3 `nyu_depth_v2_labeled.mat` of `count` frames, atomically.

    frames: (480, 640, 3) uint8 RGB and (480, 640) float32 metres each. Layout as MATLAB writes
    the real file (column-major, so h5py sees it transposed): `images` (N, 3, 640, 480) uint8 with
    images[i].transpose(2, 1, 0) the RGB image, `depths` (N, 640, 480) float32 with depths[i].T
    the depth; MATLAB_class attributes 'uint8' and 'single'; gzip level 3 chunks of one frame.
    """
    with atomic_path(path, durable=False) as tmp:
        with h5py.File(tmp, "w", userblock_size=_MAT73_USERBLOCK, libver="earliest") as f:
            images = f.create_dataset(
                "images",
                shape=(count, 3, RAW_WIDTH, RAW_HEIGHT),
                dtype="u1",
                chunks=(1, 3, RAW_WIDTH, RAW_HEIGHT),
                compression="gzip",
                compression_opts=3,
                track_times=False,
            )
            depths = f.create_dataset(
                "depths",
                shape=(count, RAW_WIDTH, RAW_HEIGHT),
                dtype="<f4",
                chunks=(1, RAW_WIDTH, RAW_HEIGHT),
                compression="gzip",
                compression_opts=3,
                track_times=False,
            )
            images.attrs.create("MATLAB_class", np.bytes_("uint8"))
            depths.attrs.create("MATLAB_class", np.bytes_("single"))
            written = 0
            for rgb, depth in frames:
                images[written] = rgb.transpose(2, 1, 0)
                depths[written] = depth.T
                written += 1
            if written != count:
                raise ValueError(f"{path}: got {written} labeled frames, expected {count}")
        header = _MAT73_TEXT.ljust(116, b" ") + bytes(8) + np.uint16(0x0200).tobytes() + b"IM"
        with open(tmp, "r+b") as f:
            f.write(header)


def write_splits_mat(path: Path, test_indices: np.ndarray, train_indices: np.ndarray) -> None:
    """Write a MATLAB v5 `splits.mat` with 1-based `testNdxs`, `trainNdxs` as (n, 1) float64, atomically.

    The header's free text (scipy writes the creation time) is fixed so the file is reproducible.
    """
    buffer = io.BytesIO()
    scipy.io.savemat(
        buffer,
        {
            "testNdxs": np.asarray(test_indices, dtype=np.float64).reshape(-1, 1),
            "trainNdxs": np.asarray(train_indices, dtype=np.float64).reshape(-1, 1),
        },
    )
    data = bytearray(buffer.getvalue())
    data[:116] = _MAT5_TEXT.ljust(116, b" ")
    atomic_write_bytes(path, bytes(data), durable=False)
