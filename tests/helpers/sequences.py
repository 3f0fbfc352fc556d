"""Small footage sequences in each `--source` layout (tum, 7scenes, scannet, frames, video), written into a
temporary folder from the real frames of tests/data.

Colour is real: the NYU frames of tests/data/nyu_video (640×480, cycling through the 8 of a clip), or the
six TUM fr1_rpy frames of tests/data/tum_fr1_rpy. Depth, where the layout has it, is a fronto-parallel
plane at `PLANE_M` metres in the layout's units (7-Scenes and ScanNet mm, TUM /5000), with a few
invalid pixels (7-Scenes' 0 and 65535), unless the real TUM depth is asked for. Each writer returns
the sequence folder (or video file) it wrote.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np

from helpers.frames import video_frames
from helpers.paths import DATA

TUM = DATA / "tum_fr1_rpy"  # 6 real colour frames, their depth, rgb.txt, depth.txt, intrinsics.txt
TUM_K = (517.3, 516.5, 318.6, 255.3)  # fr1, as TUM/intrinsics.txt says
TUM_DISTORTION = (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
TUM_FRAMES = 6
SEVEN_SCENES_K = (585.0, 585.0, 320.0, 240.0)  # the published 7-Scenes camera at 640×480
SCANNET_COLOUR = (1296, 968)
SCANNET_DEPTH = (640, 480)
SCANNET_COLOUR_K = (1161.75, 1169.11, 658.042, 486.467)  # a real ScanNet colour camera at 1296×968
SCANNET_DEPTH_K = (577.591, 578.73, 318.905, 242.684)  # its depth camera at 640×480
PLANE_M = 2.5  # the synthetic depth plane, metres
IDENTITY_POSE = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"
INVALID_PIXELS = ((0, 0), (479, 639))  # (row, col) of 640×480 depth given 0 and 65535 (7-Scenes) or 0


def real_frames(n: int, video: str = "nyu_0") -> list[np.ndarray]:
    """`n` real (480, 640, 3) uint8 RGB frames of tests/data/nyu_video/<video>, cycling through its 8."""
    frames = video_frames(video)
    return [frames[i % len(frames)] for i in range(n)]


def plane_depth(size: tuple[int, int] = (640, 480), metres: float = PLANE_M, per_m: float = 1000.0) -> np.ndarray:
    """A fronto-parallel plane `metres` away as a (H, W) uint16 depth image of `per_m` units a metre."""
    return np.full(size[::-1], int(round(metres * per_m)), np.uint16)


def write_png(path: Path, image: np.ndarray) -> Path:
    """An RGB (H, W, 3) uint8 image as PNG or JPEG by suffix, or a (H, W) uint16 depth image as 16-bit PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    assert cv2.imwrite(str(path), data), path
    return path


def write_camera_txt(path: Path, K: tuple[float, float, float, float], form: str = "3x3") -> Path:
    """An intrinsics file: `form` '3x3' or '4x4' (a matrix, 7-Scenes / ScanNet), 'values' (fx,fy,cx,cy)
    or 'keys' (TUM-style 'fx 517.3' lines)."""
    fx, fy, cx, cy = K
    if form == "values":
        text = f"{fx},{fy},{cx},{cy}\n"
    elif form == "keys":
        text = f"fx {fx}\nfy {fy}\ncx {cx}\ncy {cy}\n"
    else:
        n = 3 if form == "3x3" else 4
        m = np.eye(n)
        m[0, 0], m[1, 1], m[0, 2], m[1, 2] = fx, fy, cx, cy
        text = "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in m)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def write_seven_scenes(
    folder: Path,
    n_frames: int,
    colour_ext: str = ".png",
    video: str = "nyu_0",
    images: list[np.ndarray] | None = None,
    intrinsics: tuple[float, float, float, float] | None = None,
    depth_m: float = PLANE_M,
) -> Path:
    """folder/frame-NNNNNN.{color<colour_ext>, depth.png (mm plane, 0 and 65535 at INVALID_PIXELS), pose.txt};
    `intrinsics`: also a 3×3 camera-intrinsics.txt in the folder (else the reader's published K)."""
    images = images if images is not None else real_frames(n_frames, video)
    for n, rgb in enumerate(images[:n_frames]):
        write_png(folder / f"frame-{n:06d}.color{colour_ext}", rgb)
        depth = plane_depth((rgb.shape[1], rgb.shape[0]), depth_m)
        (r0, c0), (r1, c1) = INVALID_PIXELS
        depth[r0, c0], depth[min(r1, depth.shape[0] - 1), min(c1, depth.shape[1] - 1)] = 0, 65535
        write_png(folder / f"frame-{n:06d}.depth.png", depth)
        (folder / f"frame-{n:06d}.pose.txt").write_text(IDENTITY_POSE)
    if intrinsics is not None:
        write_camera_txt(folder / "camera-intrinsics.txt", intrinsics)
    return folder


def write_tum(folder: Path, n_frames: int = TUM_FRAMES, depth_m: float | None = None, intrinsics: bool = True) -> Path:
    """The first `n_frames` (≤ 6) real TUM fr1_rpy frames in the TUM layout: rgb/, depth/, rgb.txt and depth.txt
    cut to them, intrinsics.txt (fr1 K and distortion) if `intrinsics`. `depth_m`: the depth PNGs replaced by
    a plane that far (value × 5000, 0 at INVALID_PIXELS); None keeps the real depth."""
    assert 1 <= n_frames <= TUM_FRAMES
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("rgb.txt", "depth.txt"):
        lines = (TUM / name).read_text().splitlines()
        header = [line for line in lines if line.startswith("#")]
        entries = [line for line in lines if line and not line.startswith("#")][:n_frames]
        (folder / name).write_text("\n".join(header + entries) + "\n")
        for entry in entries:
            rel = entry.split()[1]
            target = folder / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            if name == "depth.txt" and depth_m is not None:
                depth = plane_depth((640, 480), depth_m, 5000.0)
                for r, c in INVALID_PIXELS:
                    depth[r, c] = 0
                write_png(target, depth)
            else:
                shutil.copyfile(TUM / rel, target)
    if intrinsics:
        shutil.copyfile(TUM / "intrinsics.txt", folder / "intrinsics.txt")
    return folder


def tum_entries(folder: Path, name: str = "rgb.txt") -> list[tuple[str, str]]:
    """The (timestamp text, file) entries of a TUM list file, comments left out."""
    lines = (folder / name).read_text().splitlines()
    return [(line.split()[0], line.split()[1]) for line in lines if line and not line.startswith("#")]


def write_tum_list(folder: Path, name: str, entries: list[tuple[str, str]]) -> Path:
    """Rewrite a TUM list file with `entries` (timestamp text, file) under its usual header."""
    path = folder / name
    path.write_text("# list\n# file: 'test'\n# timestamp filename\n" + "".join(f"{t} {f}\n" for t, f in entries))
    return path


def write_scannet(
    folder: Path,
    n: int,
    video: str = "nyu_0",
    images: list[np.ndarray] | None = None,
    depth_m: float = PLANE_M,
    colour_K: tuple[float, float, float, float] = SCANNET_COLOUR_K,
    depth_K: tuple[float, float, float, float] = SCANNET_DEPTH_K,
    depth_images: list[np.ndarray] | None = None,
) -> Path:
    """ScanNet's exported frames: folder/color/N.jpg (1296×968, area-resized real frames), depth/N.png
    (640×480 uint16 mm: a plane, or `depth_images`), pose/N.txt, intrinsic/intrinsic_{color,depth}.txt (4×4)."""
    images = images if images is not None else real_frames(n, video)
    for k, rgb in enumerate(images[:n]):
        write_png(folder / "color" / f"{k}.jpg", cv2.resize(rgb, SCANNET_COLOUR, interpolation=cv2.INTER_AREA))
        depth = depth_images[k] if depth_images is not None else plane_depth(SCANNET_DEPTH, depth_m)
        write_png(folder / "depth" / f"{k}.png", depth)
        (folder / "pose").mkdir(parents=True, exist_ok=True)
        (folder / "pose" / f"{k}.txt").write_text(IDENTITY_POSE)
    write_camera_txt(folder / "intrinsic" / "intrinsic_color.txt", colour_K, "4x4")
    write_camera_txt(folder / "intrinsic" / "intrinsic_depth.txt", depth_K, "4x4")
    return folder


def write_frames(
    folder: Path, n: int, video: str = "nyu_0", ext: str = ".png", images: list[np.ndarray] | None = None
) -> Path:
    """A folder of `n` colour images frame_NNNN<ext> (in name order = time order), no depth."""
    images = images if images is not None else real_frames(n, video)
    for k, rgb in enumerate(images[:n]):
        write_png(folder / f"frame_{k:04d}{ext}", rgb)
    return folder


def write_video(
    path: Path, n: int, video: str = "nyu_0", fps: float = 30.0, images: list[np.ndarray] | None = None
) -> Path:
    """An MJPG video (.avi: no codec beyond OpenCV's own) of `n` real frames at `fps`."""
    images = images if images is not None else real_frames(n, video)
    height, width = images[0].shape[:2]
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
    assert writer.isOpened(), path
    for rgb in images[:n]:
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def network_K(
    K: tuple[float, float, float, float], size: tuple[int, int], crop: int = 0, out: tuple[int, int] = (320, 256)
) -> np.ndarray:
    """The 3×3 K at `out` of a camera K at `size` (W, H) after `crop` px per side and the centred crop to the
    out aspect (written out here, independently of the pipeline's `aspect_window`)."""
    fx, fy, cx, cy = K
    width, height = size[0] - 2 * crop, size[1] - 2 * crop
    aspect = out[0] / out[1]
    left = top = crop
    if width / height > aspect:
        keep_w, keep_h = int(round(height * aspect)), height
        left += (width - keep_w) // 2
    else:
        keep_w, keep_h = width, int(round(width / aspect))
        top += (height - keep_h) // 2
    sx, sy = out[0] / keep_w, out[1] / keep_h
    return np.array([[fx * sx, 0.0, (cx - left) * sx], [0.0, fy * sy, (cy - top) * sy], [0.0, 0.0, 1.0]])


def assumed_K(size: tuple[int, int], field_of_view: float = 60.0) -> tuple[float, float, float, float]:
    """The centred camera of a horizontal field of view at `size` (W, H): what footage without intrinsics gets."""
    f = size[0] / (2.0 * np.tan(np.radians(field_of_view) / 2.0))
    return float(f), float(f), size[0] / 2.0, size[1] / 2.0
