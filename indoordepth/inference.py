"""The one inference path: the DepthNet's disparity, depth from it, points, PLY files and depth pictures.

Used by `predict` (any image), `evaluate` (test sets, through their protocol) and training's
validation. Depth = 1/disparity after resizing the disparity to the output size; a point cloud
is the depth back-projected with the image's K (OpenCV camera axes: x right, y down, z forward).
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.camera import MAX_DEPTH_M
from indoordepth.provenance import atomic_write_bytes

# torch.nn.functional.interpolate modes allowed for the disparity upsampling.
UPSAMPLE_MODES = ("bilinear", "bicubic", "nearest", "nearest-exact")
_ALIGNED_MODES = ("bilinear", "bicubic")  # the modes that take align_corners (False = cv2.resize's grid)


def resolve_device(name: str) -> torch.device:
    """'auto' (CUDA if present, else CPU) | 'cpu' | 'cuda' | 'cuda:N' → torch.device; ValueError if unusable."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"unknown device {name!r}; use auto, cpu, cuda or cuda:N") from None
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"unsupported device {name!r}; use auto, cpu, cuda or cuda:N")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r} asked for, but no CUDA device is available")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"device {name!r}: only {torch.cuda.device_count()} CUDA device(s) present")
    return device


# ------------------------------------------------------------------------------------ network


def network_disparity(net: nn.Module, images: Tensor, K: Tensor, amp_dtype: torch.dtype | None = None,
                      network_size: tuple[int, int] | None = None) -> Tensor:
    """DepthNet disparity: images (B, 3, H, W) float in [0, 1], K (B, 3, 3) at H×W → (B, 1, H, W) float32.

    network_size (W, H): the resolution the model was trained at (its config's image size). When it
    differs from the images', they are area-resized to it with K scaled, and the disparity is
    resized back bilinearly. amp_dtype: autocast of the convolutions to bf16 or fp16 (None: float32;
    the disparity itself is computed in float32 by DepthNet). This is the `predict_disparity` that
    `evaluate` expects.
    """
    height, width = images.shape[-2:]
    if network_size is not None and tuple(network_size) != (width, height):
        net_w, net_h = network_size
        scale = torch.diag(torch.tensor([net_w / width, net_h / height, 1.0], dtype=K.dtype, device=K.device))
        small = F.interpolate(images, size=(net_h, net_w), mode="area")
        disparity = network_disparity(net, small, scale @ K, amp_dtype)
        return F.interpolate(disparity, size=(height, width), mode="bilinear", align_corners=False)
    with torch.autocast(images.device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
        return net(images, torch.linalg.inv(K)).disparity.float()


def disparity_to_depth(disparity: Tensor, size: tuple[int, int], mode: str = "bilinear") -> Tensor:
    """(B, 1, h, w) disparity → resize to size = (W, H) with `mode` → (B, H, W) float32 depth = 1/disparity.

    The bilinear and bicubic modes use align_corners=False, the pixel-centre grid of cv2.resize.
    Disparity ≤ 0 becomes the smallest positive float32, so depth stays finite (and far).
    """
    if disparity.ndim != 4 or disparity.shape[1] != 1:
        raise ValueError(f"disparity must be (B, 1, H, W), got {tuple(disparity.shape)}")
    if mode not in UPSAMPLE_MODES:
        raise ValueError(f"mode must be one of {UPSAMPLE_MODES}, got {mode!r}")
    width, height = size
    align = False if mode in _ALIGNED_MODES else None
    up = F.interpolate(disparity.float(), size=(height, width), mode=mode, align_corners=align)
    return 1.0 / up[:, 0].clamp_min(torch.finfo(torch.float32).tiny)


# ------------------------------------------------------------------------------------ point clouds


def backproject(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) depth in metres (0 = none) and its 3×3 K → ((M, 3) float32 camera points, (M,) flat pixel indices).

    X = (u − cx)·z/fx, Y = (v − cy)·z/fy, Z = z at integer pixel coordinates (u right, v down):
    OpenCV camera axes, x right, y down, z forward.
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
    header = ("ply\n" f"format {'binary_little_endian' if binary else 'ascii'} 1.0\n"
              "comment written by indoordepth\n" f"element vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n").encode("ascii")
    if binary:
        vertices = np.empty(len(points), dtype=[("xyz", "<f4", (3,)), ("rgb", "u1", (3,))])
        vertices["xyz"], vertices["rgb"] = points, colours
        body = vertices.tobytes()
    else:
        text = io.StringIO()
        for (x, y, z), (r, g, b) in zip(points.tolist(), colours.tolist()):
            text.write(f"{x:.6g} {y:.6g} {z:.6g} {r} {g} {b}\n")
        body = text.getvalue().encode("ascii")
    atomic_write_bytes(Path(path), header + body)


# ------------------------------------------------------------------------------------ colour maps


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
