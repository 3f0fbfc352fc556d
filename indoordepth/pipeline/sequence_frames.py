"""From a sequence's frames (`sequences`) to network-size arrays: undistort, crop, aspect crop, resize, K following.

Per source the paper speaks only for NYU (`frames`: undistort, 16 px crop, 320×256). Here, stated:
1. undistort with K kept when the camera has distortion coefficients (as for NYU);
2. crop `--crop` px per side (default 0: only NYU has an undistortion border to remove);
3. crop the centre to the network's aspect (320/256 = 1.25: 640×480 → 600×480), so that the
   picture is not stretched;
4. area-resize to 320×256 (RGB) and nearest (depth), K cropped and scaled alike (no half-pixel
   shift, as `camera.crop_resize_intrinsics`); the planes and lines are computed on the crop
   resized to NYU's 608×448, so their parameters mean what they mean for NYU.
Depth comes in metres on the colour image: ScanNet's depth camera is brought onto the colour one
through the two intrinsics (`depth_on_colour`); TUM's and 7-Scenes' are registered to the colour.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from indoordepth.camera import CROP_HEIGHT, CROP_WIDTH, TRAIN_HEIGHT, TRAIN_WIDTH, intrinsics_matrix
from indoordepth.pipeline.rawio import RawDataError
from indoordepth.pipeline.sequences import Camera, SequenceFrame, SequenceListing, read_depth_png, read_image

Window = tuple[int, int, int, int]  # (left, top, right, bottom) pixels of the native image


def aspect_window(width: int, height: int, crop: int, aspect: float) -> Window:
    """The centred window of `aspect` (W/H) inside the image less `crop` px per side."""
    left, top, right, bottom = crop, crop, width - crop, height - crop
    if right - left < 8 or bottom - top < 8:
        raise ValueError(f"cannot crop {crop} px per side from a {width}×{height} image")
    w, h = right - left, bottom - top
    if w / h > aspect:
        keep = int(round(h * aspect))
        left += (w - keep) // 2
        right = left + keep
    else:
        keep = int(round(w / aspect))
        top += (h - keep) // 2
        bottom = top + keep
    return left, top, right, bottom


def window_intrinsics(K: np.ndarray, window: Window, size: tuple[int, int]) -> np.ndarray:
    """K of the `window` of an image resized to `size` (W, H) (no half-pixel shift, as camera.py)."""
    left, top, right, bottom = window
    sx, sy = size[0] / (right - left), size[1] / (bottom - top)
    return intrinsics_matrix(K[0, 0] * sx, K[1, 1] * sy, (K[0, 2] - left) * sx, (K[1, 2] - top) * sy)


def depth_on_colour(depth_m: np.ndarray, depth_camera: Camera, colour: Camera) -> np.ndarray:
    """Depth from its own camera onto the colour image (same centre, no rotation: ScanNet's exported frames),
    nearest: each colour pixel takes the depth pixel its ray meets."""
    h, w = colour.height, colour.width
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    map_x = (u - colour.cx) / colour.fx * depth_camera.fx + depth_camera.cx
    map_y = (v - colour.cy) / colour.fy * depth_camera.fy + depth_camera.cy
    return cv2.remap(
        depth_m.astype(np.float32), map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_depth_png(path: Path, size: tuple[int, int]) -> None:
    """RawDataError naming `path` unless its header is a single-channel 16-bit PNG of `size` (W, H); the header
    only (26 bytes), as NYU's `check_pgm`: a build without --with-depth drops the same frames as one with it."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
    except FileNotFoundError:
        raise RawDataError(path, "no such file") from None
    except OSError as err:
        raise RawDataError(path, f"cannot read file: {err.strerror or err}") from None
    if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise RawDataError(path, "not a decodable depth image")
    width, height = struct.unpack(">II", head[16:24])
    if head[24] != 16 or head[25] != 0:  # bit depth, colour type 0 = grey
        raise RawDataError(
            path, f"not a single-channel 16-bit depth image (PNG bit depth {head[24]}, colour type {head[25]})"
        )
    if (width, height) != size:
        raise RawDataError(path, f"depth is {width}x{height}, expected {size[0]}x{size[1]}")


@dataclass
class PreparedFrame:
    """One frame at the crop resolution (for planes and lines) and at network size, and its depth."""

    crop: np.ndarray  # (448, 608, 3) uint8: the window resized to NYU's crop size
    small: np.ndarray  # (256, 320, 3) uint8
    depth: np.ndarray | None  # (256, 320) float32 metres, 0 = none


class SequencePreparer:
    """Turns one sequence's frames into network-size arrays; built once per sequence (its camera)."""

    def __init__(self, listing: SequenceListing, crop: int = 0, size: tuple[int, int] = (TRAIN_WIDTH, TRAIN_HEIGHT)):
        self.listing = listing
        camera = listing.camera
        self.size = size
        try:
            self.window = aspect_window(camera.width, camera.height, crop, size[0] / size[1])
        except ValueError as err:  # --crop too large for this sequence's images: one line naming it
            raise RawDataError(listing.path, f"--crop {crop}: {err}") from None
        self.K = window_intrinsics(camera.matrix(), self.window, size)
        self._maps = None
        if camera.distortion and any(camera.distortion):
            K = camera.matrix()
            dist = np.asarray(camera.distortion, dtype=np.float64)
            self._maps = cv2.initUndistortRectifyMap(K, dist, None, K, (camera.width, camera.height), cv2.CV_32FC1)

    def undistort(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        """The image undistorted with K kept (unchanged without distortion coefficients)."""
        if self._maps is None:
            return image
        mode = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, self._maps[0], self._maps[1], mode, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def native_rgb(self, frame: SequenceFrame, rgb: np.ndarray) -> np.ndarray:
        """A decoded colour frame, checked for the sequence's size and undistorted."""
        camera = self.listing.camera
        if rgb.shape[:2] != (camera.height, camera.width):
            raise RawDataError(
                frame.rgb,
                f"image is {rgb.shape[1]}x{rgb.shape[0]}, the sequence's first is {camera.width}x{camera.height}",
            )
        return self.undistort(rgb)

    def native_depth(self, frame: SequenceFrame) -> np.ndarray | None:
        """The frame's depth in metres on the undistorted colour image (0 = none); None without depth."""
        if frame.depth is None:
            return None
        listing = self.listing
        raw = read_depth_png(frame.depth)
        expected = listing.depth_camera or listing.camera
        if raw.shape != (expected.height, expected.width):
            raise RawDataError(
                frame.depth, f"depth is {raw.shape[1]}x{raw.shape[0]}, expected {expected.width}x{expected.height}"
            )
        metres = raw.astype(np.float32) / np.float32(listing.depth_per_m)
        metres[np.isin(raw, listing.invalid_depth)] = 0.0
        if listing.depth_camera is not None:
            metres = depth_on_colour(metres, listing.depth_camera, listing.camera)
        return self.undistort(metres, nearest=True)

    def __call__(self, frame: SequenceFrame, rgb: np.ndarray, with_depth: bool) -> PreparedFrame:
        """A decoded colour frame (and, with depth, the frame's depth file) → `PreparedFrame`."""
        left, top, right, bottom = self.window
        window = np.ascontiguousarray(self.native_rgb(frame, rgb)[top:bottom, left:right])
        depth = None
        if with_depth:
            native = self.native_depth(frame)
            if native is not None:
                depth = cv2.resize(
                    np.ascontiguousarray(native[top:bottom, left:right]),
                    self.size,
                    interpolation=cv2.INTER_NEAREST_EXACT,
                )
            else:
                depth = np.zeros(self.size[::-1], np.float32)
        elif frame.depth is not None:
            expected = self.listing.depth_camera or self.listing.camera
            check_depth_png(frame.depth, (expected.width, expected.height))
        return PreparedFrame(
            crop=cv2.resize(window, (CROP_WIDTH, CROP_HEIGHT), interpolation=cv2.INTER_AREA),
            small=cv2.resize(window, self.size, interpolation=cv2.INTER_AREA),
            depth=depth,
        )


def native_rgbd(listing: SequenceListing, frame: SequenceFrame) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(RGB undistorted with K kept, depth in metres on it (None without depth), K) of one image frame."""
    preparer = SequencePreparer(listing)
    rgb = preparer.native_rgb(frame, read_image(frame.rgb))
    return rgb, preparer.native_depth(frame), listing.camera.matrix()
