"""Pictures without torch: depth colour maps, captions and RGB PNG files, for predict, evaluate,
training's validation, the shards' preview and the run report."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from indoordepth.camera import MAX_DEPTH_M
from indoordepth.files import atomic_write_bytes


def draw_caption(image: np.ndarray, text: str, origin: tuple[int, int] = (4, 14)) -> None:
    """In place: white text outlined in black at `origin` (x, y of the baseline), readable on any picture."""
    for colour, thickness in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, thickness, cv2.LINE_AA)


def _colour_map(levels: np.ndarray, valid: np.ndarray, colormap: int) -> np.ndarray:
    """(H, W) uint8 levels → (H, W, 3) uint8 RGB through an OpenCV colour map, black where not valid."""
    rgb = cv2.cvtColor(cv2.applyColorMap(levels, colormap), cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


def colourise(values: np.ndarray, valid: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """(H, W) values → (H, W, 3) uint8 RGB (viridis over [vmin, vmax], never black), black where not valid.

    For depth: near (low) = dark purple, far (high) = yellow, in indoor-eval's and indoor-predict's pictures.
    """
    scaled = np.clip((np.asarray(values, dtype=np.float64) - vmin) / max(vmax - vmin, 1e-12), 0.0, 1.0)
    return _colour_map(np.round(scaled * 255).astype(np.uint8), valid, cv2.COLORMAP_VIRIDIS)


def colour_depth(depth: np.ndarray, max_depth: float = MAX_DEPTH_M) -> np.ndarray:
    """(H, W) metres → (H, W, 3) RGB over the fixed range [0, max_depth] (magma, near = bright); 0 = black.

    The fixed range makes pictures of the shards and of successive validations comparable.
    """
    scaled = np.clip(depth / max_depth, 0, 1)
    return _colour_map((255 * (1 - scaled)).astype(np.uint8), depth > 0, cv2.COLORMAP_MAGMA)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB picture as a PNG file, atomically."""
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    atomic_write_bytes(Path(path), encoded.tobytes())
