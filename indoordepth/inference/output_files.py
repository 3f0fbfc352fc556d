"""`indoor-predict`'s outputs for one image: the depth as a millimetre PNG and a float .npy, its picture, its
point cloud; written atomically, and removed together when a write fails."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np

from indoordepth.camera import MAX_DEPTH_M
from indoordepth.files import WriteError, atomic_write_bytes
from indoordepth.inference.point_cloud import depth_to_points, write_ply
from indoordepth.pictures import colourise, draw_caption

MM_PER_M = 1000.0  # the 16-bit PNG stores millimetres
MAX_PNG_DEPTH_M = np.iinfo(np.uint16).max / MM_PER_M  # 65.535 m: the largest depth a uint16 mm PNG holds
OUTPUT_SUFFIXES = ("_depth.png", "_depth.npy", "_depth_vis.png")  # + ".ply" with ply=True
# The colour picture spans each image's 2nd–98th percentile of valid depth; a legend strip below.
VIS_PERCENTILES = (2.0, 98.0)
LEGEND_HEIGHT = 20


def check_max_depth(max_depth: float) -> None:
    """ValueError unless 0 < max_depth ≤ 65.535 m, the range of a uint16 millimetre PNG."""
    if not 0 < max_depth <= MAX_PNG_DEPTH_M:
        raise ValueError(f"max_depth must be in (0, {MAX_PNG_DEPTH_M}] m (uint16 millimetres), got {max_depth}")


def depth_to_png_mm(depth: np.ndarray, max_depth: float = MAX_DEPTH_M) -> np.ndarray:
    """(H, W) metres → (H, W) uint16 millimetres round(depth·1000); 0 where depth > max_depth (invalid)."""
    check_max_depth(max_depth)
    valid = np.isfinite(depth) & (depth > 0) & (depth <= max_depth)
    return np.where(valid, np.round(depth * MM_PER_M), 0).astype(np.uint16)


def _encode_png(image: np.ndarray, path: Path) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return data.tobytes()


def depth_picture(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) depth and its valid pixels → (H + LEGEND_HEIGHT, W, 3) uint8 RGB with a legend strip below.

    The colours span this image's 2nd–98th percentile of valid depth (viridis, near = dark, far =
    bright: the convention of indoor-eval's pictures), black where not valid; the strip shows the
    colour bar with the range in the network's scale.
    """
    height, width = depth.shape
    if valid.any():
        near, far = (float(v) for v in np.percentile(depth[valid], VIS_PERCENTILES))
    else:
        near, far = 0.0, 1.0
    far = max(far, near + 1e-6)
    bar = np.broadcast_to(np.linspace(near, far, width, dtype=np.float32), (LEGEND_HEIGHT, width))
    legend = colourise(bar, np.ones(bar.shape, dtype=bool), near, far)
    draw_caption(legend, f"near {near:.2f}", (2, LEGEND_HEIGHT - 6))
    text = f"{far:.2f} m far"
    (text_width, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    draw_caption(legend, text, (max(width - text_width - 2, 2), LEGEND_HEIGHT - 6))
    return np.concatenate([colourise(depth, valid, near, far), legend], axis=0)


def write_prediction(
    out_dir: Path,
    name: str,
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    max_depth: float = MAX_DEPTH_M,
    ply: bool = False,
) -> list[Path]:
    """Write one prediction atomically; returns the paths written.

    rgb (H, W, 3) uint8, depth (H, W) metres (network scale), K 3×3 at W×H.
    `<name>_depth.png`: uint16 mm, 0 = invalid or beyond max_depth; `<name>_depth.npy`: float32
    metres, every pixel; `<name>_depth_vis.png`: `depth_picture` of the PNG's valid pixels (their
    2nd–98th percentile, near = dark as in indoor-eval's pictures, black = 0 in the PNG, a legend
    strip below); `<name>.ply` (ply=True): the PNG's valid pixels back-projected with K (OpenCV
    camera axes: x right, y down, z forward), coloured by the image. When a write fails
    (WriteError), the files already written for this image are removed.
    """
    out_dir = Path(out_dir)
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth {depth.shape} and image {rgb.shape[:2]} sizes differ")
    mm = depth_to_png_mm(depth, max_depth)
    shown = np.where(mm > 0, depth, 0.0)
    paths = [out_dir / f"{name}{suffix}" for suffix in OUTPUT_SUFFIXES] + ([out_dir / f"{name}.ply"] if ply else [])
    buffer = io.BytesIO()
    np.save(buffer, depth)
    picture = cv2.cvtColor(depth_picture(shown, mm > 0), cv2.COLOR_RGB2BGR)
    try:
        atomic_write_bytes(paths[0], _encode_png(mm, paths[0]))
        atomic_write_bytes(paths[1], buffer.getvalue())
        atomic_write_bytes(paths[2], _encode_png(picture, paths[2]))
        if ply:
            points, pixels = depth_to_points(shown, np.asarray(K, dtype=np.float64))
            write_ply(paths[3], points, rgb.reshape(-1, 3)[pixels])
    except WriteError:
        for path in paths:
            if not path.is_dir():  # a folder in the place of an output is what failed, not an output
                path.unlink(missing_ok=True)
        raise
    return paths
