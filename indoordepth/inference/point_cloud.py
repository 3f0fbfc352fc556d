"""Point clouds without torch: the valid pixels of a depth map as camera points, and PLY files.

OpenCV camera axes: x right, y down, z forward.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from indoordepth.files import atomic_write_bytes


def depth_to_points(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) depth in metres (0 = none) and its 3×3 K → ((M, 3) float32 camera points, (M,) flat pixel indices).

    One point per pixel with depth > 0: X = (u − cx)·z/fx, Y = (v − cy)·z/fy, Z = z at integer
    pixel coordinates (u right, v down). (The dense torch counterpart is `model.geometry.backproject`.)
    """
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    points = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return points.astype(np.float32), v * depth.shape[1] + u


def write_ply(path: Path, points: np.ndarray, colours: np.ndarray, binary: bool = True) -> None:
    """Write (M, 3) float points and (M, 3) uint8 RGB as a PLY point cloud, atomically.

    binary: `binary_little_endian 1.0` (15 bytes per vertex), else `ascii 1.0`.
    """
    points = np.asarray(points, dtype=np.float32)
    colours = np.asarray(colours, dtype=np.uint8)
    if points.ndim != 2 or points.shape[1] != 3 or colours.shape != points.shape:
        raise ValueError(f"points and colours must both be (M, 3), got {points.shape} and {colours.shape}")
    header = (
        "ply\n"
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0\n"
        "comment written by indoordepth\n"
        f"element vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    ).encode("ascii")
    if binary:
        vertices = np.empty(len(points), dtype=[("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])
        vertices["xyz"], vertices["rgb"] = points, colours
        body = vertices.tobytes()
    else:
        text = io.StringIO()
        for (x, y, z), (r, g, b) in zip(points.tolist(), colours.tolist(), strict=True):
            text.write(f"{x:.6g} {y:.6g} {z:.6g} {r} {g} {b}\n")
        body = text.getvalue().encode("ascii")
    atomic_write_bytes(Path(path), header + body)
