"""RGB(-D) sequences other than NYU's raw layout: finding them, listing their frames, their camera.

Sources (`indoor-prep build-shards --source`, docs/footage.md):

  tum      ROOT/SEQUENCE/{rgb.txt, depth.txt, rgb/, depth/} (TUM RGB-D): colour and depth paired by
           nearest timestamp within --max-time-difference (TUM's associate.py rule: closest pairs
           first, each frame used once); depth PNG / 5000 = metres; K and distortion from
           --intrinsics or an intrinsics file in the sequence folder.
  7scenes  ROOT/SCENE/frame-NNNNNN.{color.png|color.jpg, depth.png, pose.txt} (Microsoft 7-Scenes):
           30 Hz, depth in mm with 0 and 65535 invalid; K from --intrinsics, else a 3×3
           camera-intrinsics.txt in the scene folder or ROOT, else the published 585/585/320/240.
  scannet  ROOT/SCENE/{color/N.jpg, depth/N.png, intrinsic/intrinsic_{color,depth}.txt, pose/}
           (ScanNet's exported frames): colour and depth at their own resolutions and intrinsics.
  frames   ROOT/SCENE/*.{jpg,jpeg,png} in name order, --fps apart; no depth.
  video    ROOT/*.{mp4,mov,avi,mkv} (one scene a file, or ROOT the file itself), OpenCV; no depth.

A root holds one sequence per folder; a root that is itself one sequence is read as one scene.
Without intrinsics (frames, video, tum without a file) one warning states the assumed field of
view. Every reader raises `RawDataError` naming the bad file: nothing is guessed silently.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from indoordepth.options import option
from indoordepth.pipeline.rawio import RawDataError, text_name

SEQUENCE_SOURCES = ("tum", "7scenes", "scannet", "frames", "video")
SOURCES = ("nyu", *SEQUENCE_SOURCES)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv")
SEVEN_SCENES_K = (585.0, 585.0, 320.0, 240.0)  # the published 7-Scenes Kinect intrinsics at 640×480
SEVEN_SCENES_FPS = 30.0
SCANNET_FPS = 30.0
TUM_DEPTH_PER_M = 5000.0
MM_PER_M = 1000.0
INTRINSICS_FILES = ("intrinsics.txt", "camera-intrinsics.txt", "camera.txt")
_SEVEN_SCENES_COLOR = re.compile(r"^frame-(?P<n>\d+)\.color\.(?:png|jpg)$")
_MAX_LIST_BYTES = 64 * 2**20  # rgb.txt / depth.txt: TUM's longest are ~1 MB


@dataclass(frozen=True)
class CameraOptions:
    """Where a sequence's camera and timing come from when its folder does not say."""

    intrinsics: str | None = option(
        None,
        help="the colour camera as fx,fy,cx,cy (pixels of the colour images) or a FILE (fx,fy,cx,cy; a 3×3 "
        "matrix; or TUM-style 'fx 517.3' lines, with 'd k1 k2 p1 p2 k3' for distortion); default: the "
        "sequence's own file, else the source's published camera, else --field-of-view",
        metavar="FX,FY,CX,CY|FILE",
    )
    field_of_view: float = option(
        60.0,
        help="the horizontal field of view (degrees) assumed, with a warning, for footage without intrinsics",
        metavar="DEGREES",
    )
    max_time_difference: float = option(
        0.02,
        help="tum: the largest colour–depth timestamp difference (s) paired (default: 0.02, as TUM's associate.py)",
        metavar="SECONDS",
    )
    fps: float = option(30.0, help="frames: the frame rate of a folder of images", metavar="FPS")

    def __post_init__(self) -> None:
        if not 1.0 <= self.field_of_view <= 170.0:
            raise ValueError(f"field of view must be in 1..170 degrees, got {self.field_of_view}")
        if not self.max_time_difference > 0:
            raise ValueError(f"max time difference must be > 0 s, got {self.max_time_difference}")
        if not self.fps > 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at (width, height), OpenCV distortion (k1 k2 p1 p2 k3; () = none), and its origin."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = ()
    origin: str = ""

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled_to(self, width: int, height: int) -> Camera:
        """The same camera for the image resized to (width, height) (no half-pixel shift, as camera.py)."""
        sx, sy = width / self.width, height / self.height
        return Camera(
            self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height, self.distortion, self.origin
        )

    def as_dict(self) -> dict:
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "size": [self.width, self.height],
            "distortion": list(self.distortion),
            "origin": self.origin,
        }


@dataclass(frozen=True)
class SequenceFrame:
    """One usable frame: its colour image (a file, or frame `index` of a video) and depth file, if any."""

    name: str  # unique in the scene: the colour file's name, or frame-NNNNNN for a video
    timestamp: float  # seconds
    rgb: Path
    depth: Path | None = None
    index: int = -1  # the frame's index in a video, -1 for image files


@dataclass
class SequenceListing:
    """A sequence's usable frames in time order, its cameras and what was left out (and why)."""

    name: str
    path: Path
    source: str
    frames: list[SequenceFrame]
    camera: Camera
    depth_camera: Camera | None = None  # scannet: the depth images' own camera; None = registered to colour
    depth_per_m: float = MM_PER_M  # depth PNG units per metre
    invalid_depth: tuple[int, ...] = (0,)  # depth PNG values that mean no reading
    problems: list[tuple[Path, str]] = field(default_factory=list)  # (file, reason) skipped
    notes: list[str] = field(default_factory=list)  # what the listing chose or left out, for the log
    warnings: list[str] = field(default_factory=list)  # assumptions the user should know about

    @property
    def has_depth(self) -> bool:
        return any(frame.depth is not None for frame in self.frames)


# ------------------------------------------------------------------------------------ cameras


def assumed_camera(width: int, height: int, field_of_view: float) -> tuple[Camera, str]:
    """A centred pinhole camera of the given horizontal field of view, and the warning that says so."""
    f = width / (2.0 * math.tan(math.radians(field_of_view) / 2.0))
    camera = Camera(
        f, f, width / 2.0, height / 2.0, width, height, (), f"assumed: {field_of_view:g}° horizontal field of view"
    )
    warning = (
        f"no intrinsics given: assuming a {field_of_view:g}° horizontal field of view (fx = fy = {f:.1f} px at "
        f"{width}×{height}, centred); give --intrinsics fx,fy,cx,cy for metric geometry (docs/footage.md)"
    )
    return camera, warning


def _floats(text: str, path: Path | str) -> list[float]:
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise RawDataError(path, f"intrinsics: expected numbers, got {text.strip()[:60]!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise RawDataError(path, "intrinsics: not finite")
    return values


def read_intrinsics(path: Path) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    """(fx, fy, cx, cy), distortion from a file: 'fx,fy,cx,cy', a 3×3 (or 4×4) matrix, or TUM-style key lines."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise RawDataError(path, f"cannot read intrinsics ({getattr(err, 'strerror', None) or err})") from None
    lines = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    keyed: dict[str, list[float]] = {}
    for line in lines:
        head, _, rest = line.partition(" ")
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", head):
            keyed[head.lower()] = _floats(rest, path)
    if keyed:
        try:
            fx, fy, cx, cy = (keyed[k][0] for k in ("fx", "fy", "cx", "cy"))
        except (KeyError, IndexError):
            raise RawDataError(path, "intrinsics: needs fx, fy, cx and cy lines") from None
        distortion = tuple(keyed.get("d", keyed.get("distortion", [])))
        if distortion and len(distortion) not in (4, 5, 8):
            raise RawDataError(path, f"intrinsics: distortion needs 4, 5 or 8 coefficients, got {len(distortion)}")
        return _checked_intrinsics((fx, fy, cx, cy), path), distortion
    values = _floats(" ".join(lines), path)
    if len(values) == 4:
        return _checked_intrinsics((values[0], values[1], values[2], values[3]), path), ()
    if len(values) in (9, 16):
        n = 3 if len(values) == 9 else 4
        m = np.array(values).reshape(n, n)
        return _checked_intrinsics((m[0, 0], m[1, 1], m[0, 2], m[1, 2]), path), ()
    raise RawDataError(path, f"intrinsics: expected fx,fy,cx,cy, a 3×3 or 4×4 matrix, got {len(values)} numbers")


def _checked_intrinsics(values: tuple[float, ...], path: Path | str) -> tuple[float, float, float, float]:
    fx, fy, cx, cy = (float(v) for v in values)
    if not (fx > 0 and fy > 0):
        raise RawDataError(path, f"intrinsics: focal lengths must be > 0, got fx {fx}, fy {fy}")
    return fx, fy, cx, cy


def given_camera(options: CameraOptions, width: int, height: int) -> Camera | None:
    """The camera `--intrinsics` names (values or a file), for images of (width, height); None if not given."""
    if options.intrinsics is None:
        return None
    text = options.intrinsics
    if Path(text).is_file():
        values, distortion = read_intrinsics(Path(text))
        origin = f"--intrinsics {Path(text).name}"
    else:
        try:
            numbers = [float(v) for v in text.replace(",", " ").split()]
        except ValueError:
            raise RawDataError("--intrinsics", f"no such file {text!r}, and not fx,fy,cx,cy numbers either") from None
        if len(numbers) != 4 or not all(math.isfinite(v) for v in numbers):
            raise RawDataError(
                "--intrinsics", f"expected fx,fy,cx,cy or an existing file, got {text!r} (no such file either)"
            )
        values, distortion = _checked_intrinsics(tuple(numbers), "--intrinsics"), ()
        origin = f"--intrinsics {text}"
    return Camera(*values, width, height, distortion, origin)


def _folder_camera(
    folders: list[Path], width: int, height: int, names: tuple[str, ...] = INTRINSICS_FILES
) -> Camera | None:
    for folder in folders:
        for name in names:
            path = folder / name
            if path.is_file():
                values, distortion = read_intrinsics(path)
                # The file's name, not its path: the shards' contents (and dataset_sha256) do not depend on
                # where the footage lies.
                return Camera(*values, width, height, distortion, path.name)
    return None


def _image_size(frames: list[SequenceFrame]) -> tuple[int, int]:
    """(width, height) of the sequence's first colour frame that decodes (a bad one is recorded when the
    frames are processed); RawDataError naming the first if none of the first ten does."""
    first_error = None
    for frame in frames[:10]:
        try:
            image = read_image(frame.rgb)
        except RawDataError as err:
            first_error = first_error or err
            continue
        return image.shape[1], image.shape[0]
    assert first_error is not None
    raise first_error


def resolve_camera(
    options: CameraOptions, folders: list[Path], width: int, height: int, published: Camera | None = None
) -> tuple[Camera, list[str]]:
    """--intrinsics, else a file in `folders`, else the source's published camera, else the assumed field of view."""
    camera = given_camera(options, width, height) or _folder_camera(folders, width, height) or published
    if camera is not None:
        return camera, []
    assumed, warning = assumed_camera(width, height, options.field_of_view)
    return assumed, [warning]


# ------------------------------------------------------------------------------------ images


def read_image(path: Path) -> np.ndarray:
    """A colour image file → (H, W, 3) uint8 RGB; RawDataError naming it if it does not decode."""
    data = _read_file(path)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise RawDataError(path, "not a decodable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png(path: Path) -> np.ndarray:
    """A 16-bit depth PNG → (H, W) uint16; RawDataError naming it if it is not one."""
    data = _read_file(path)
    depth = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise RawDataError(path, "not a decodable depth image")
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise RawDataError(path, f"not a single-channel 16-bit depth image ({depth.dtype}, shape {depth.shape})")
    return depth


def _read_file(path: Path) -> bytes:
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > 256 * 2**20:
                raise RawDataError(path, f"file is {size} bytes, larger than any allowed image")
            data = f.read()
    except FileNotFoundError:
        raise RawDataError(path, "no such file") from None
    except OSError as err:
        raise RawDataError(path, f"cannot read file: {err.strerror or err}") from None
    if not data:
        raise RawDataError(path, "empty file")
    return data


def open_video(path: Path) -> cv2.VideoCapture:
    """An opened OpenCV capture of `path`; RawDataError naming it if it cannot be opened."""
    if not Path(path).is_file():
        raise RawDataError(path, "no such file")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise RawDataError(path, "cannot open as a video (OpenCV could not decode it)")
    return capture


def read_video_frames(path: Path, indices: set[int]) -> dict[int, np.ndarray]:
    """The RGB frames `indices` of a video, decoded in one pass from its start."""
    capture = open_video(path)
    frames: dict[int, np.ndarray] = {}
    try:
        last = max(indices, default=-1)
        index = 0
        while index <= last:
            if index in indices:
                ok, bgr = capture.read()
                if not ok:
                    break
                frames[index] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            elif not capture.grab():
                break
            index += 1
    finally:
        capture.release()
    return frames


# ------------------------------------------------------------------------------------ discovery


def _is_sequence(source: str, folder: Path) -> bool:
    try:
        names = os.listdir(folder)
    except OSError:
        return False
    if source == "tum":  # a folder of rgb/ without its rgb.txt is one too: listing it names the missing file
        return "rgb.txt" in names or "depth.txt" in names or ("rgb" in names and (folder / "rgb").is_dir())
    if source == "7scenes":
        return any(_SEVEN_SCENES_COLOR.match(n) for n in names)
    if source == "scannet":
        return "color" in names and (folder / "color").is_dir()
    if source == "frames":
        return any(n.lower().endswith(IMAGE_SUFFIXES) and not n.startswith(".") for n in names)
    raise ValueError(f"unknown sequence source {source!r}")


def _expected_layout(source: str) -> str:
    return {
        "tum": "SEQUENCE/rgb.txt with rgb/ and depth/ (TUM RGB-D)",
        "7scenes": "SCENE/frame-NNNNNN.color.png|jpg (7-Scenes)",
        "scannet": "SCENE/color/, depth/, intrinsic/ (ScanNet exported frames)",
        "frames": "SCENE/*.jpg|png",
        "video": "*.mp4|mov|avi|mkv",
    }[source]


def find_sequences(source: str, root: Path) -> list[Path]:
    """The sequence folders (or video files) under `root`, sorted by name; `root` itself if it is one."""
    root = Path(root)
    if source not in SEQUENCE_SOURCES:
        raise ValueError(f"source must be one of {SEQUENCE_SOURCES}, got {source!r}")
    if not root.exists():
        raise RawDataError(root, "no such file or folder")
    if source == "video":
        if root.is_file():
            return [root]
        found = [p for p in _children(root) if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file()]
    elif not root.is_dir():
        raise RawDataError(root, "not a folder")
    elif _is_sequence(source, root):
        return [root]
    else:
        found = [p for p in _children(root) if p.is_dir() and _is_sequence(source, p)]
    if not found:
        raise RawDataError(
            root, f"no {source} sequence found (expected {_expected_layout(source)}, in ROOT or ROOT itself)"
        )
    return found


def _children(root: Path) -> list[Path]:
    try:
        entries = sorted(os.listdir(root))
    except OSError as err:
        raise RawDataError(root, f"cannot list folder: {err.strerror or err}") from None
    return [root / name for name in entries if not name.startswith(".")]


def list_sequence(source: str, folder: Path, root: Path, options: CameraOptions) -> SequenceListing:
    """The usable frames of one sequence of `source`, its camera, and what was skipped (with reasons)."""
    readers = {
        "tum": _list_tum,
        "7scenes": _list_seven_scenes,
        "scannet": _list_scannet,
        "frames": _list_frames,
        "video": _list_video,
    }
    return readers[source](Path(folder), Path(root), options)


def _scene_name(folder: Path, root: Path) -> str:
    if folder.is_file():
        return text_name(folder.stem)
    return text_name(folder.name)


def read_timestamp_list(path: Path) -> list[tuple[float, str]]:
    """A TUM list file (`timestamp filename` lines, '#' comments) → entries; RawDataError naming the line."""
    if not path.is_file():
        raise RawDataError(path, "no such list file (a TUM sequence has rgb.txt and depth.txt)")
    if path.stat().st_size > _MAX_LIST_BYTES:
        raise RawDataError(path, f"list file larger than {_MAX_LIST_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise RawDataError(path, f"cannot read list file ({getattr(err, 'strerror', None) or err})") from None
    entries: list[tuple[float, str]] = []
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            stamp = float(parts[0])
        except ValueError:
            raise RawDataError(path, f"line {number}: expected 'timestamp filename', got {line[:60]!r}") from None
        if len(parts) < 2 or not math.isfinite(stamp):
            raise RawDataError(path, f"line {number}: expected 'timestamp filename', got {line[:60]!r}")
        if entries and stamp <= entries[-1][0]:
            raise RawDataError(
                path, f"line {number}: timestamp {parts[0]} is not after the previous one ({entries[-1][0]:.6f})"
            )
        entries.append((stamp, parts[1]))
    return entries


def associate(rgb: list[float], depth: list[float], max_difference: float) -> list[tuple[int, int]]:
    """(rgb index, depth index) pairs: closest timestamps first, each frame at most once, within the bound
    (TUM's associate.py); sorted by the colour frame."""
    pairs: list[tuple[int, int]] = []
    if not rgb or not depth:
        return pairs
    depth_times = np.asarray(depth)
    candidates = []
    for i, t in enumerate(rgb):
        lo = int(np.searchsorted(depth_times, t - max_difference, side="left"))
        hi = int(np.searchsorted(depth_times, t + max_difference, side="right"))
        candidates += [(abs(t - depth[j]), i, j) for j in range(lo, hi) if abs(t - depth[j]) < max_difference]
    used_rgb: set[int] = set()
    used_depth: set[int] = set()
    for _, i, j in sorted(candidates):
        if i not in used_rgb and j not in used_depth:
            used_rgb.add(i)
            used_depth.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def _list_tum(folder: Path, root: Path, options: CameraOptions) -> SequenceListing:
    rgb_entries = read_timestamp_list(folder / "rgb.txt")
    depth_list = folder / "depth.txt"
    depth_entries = read_timestamp_list(depth_list) if depth_list.exists() else []
    problems: list[tuple[Path, str]] = []
    notes: list[str] = []
    name = _scene_name(folder, root)
    if not rgb_entries:
        raise RawDataError(folder / "rgb.txt", "lists no frame")
    pairs = associate([t for t, _ in rgb_entries], [t for t, _ in depth_entries], options.max_time_difference)
    if depth_entries and not pairs:
        raise RawDataError(
            depth_list,
            f"no depth frame is within {options.max_time_difference:g} s of a colour frame of rgb.txt "
            "(--max-time-difference)",
        )
    if depth_entries:
        unmatched = len(rgb_entries) - len(pairs)
        if unmatched:
            notes.append(
                f"{unmatched} of {len(rgb_entries)} colour frames have no depth frame within "
                f"{options.max_time_difference:g} s and are not used"
            )
        chosen: list[tuple[tuple[float, str], tuple[float, str] | None]] = [
            (rgb_entries[i], depth_entries[j]) for i, j in pairs
        ]
    else:
        notes.append(
            "depth.txt lists no frame: colour frames only"
            if depth_list.exists()
            else "no depth.txt: colour frames only"
        )
        chosen = [(entry, None) for entry in rgb_entries]
    frames = []
    for (t, rgb_name), depth_entry in chosen:
        rgb_path = folder / rgb_name
        depth_path = folder / depth_entry[1] if depth_entry is not None else None
        missing = next((p for p in (rgb_path, depth_path) if p is not None and not p.is_file()), None)
        if missing is not None:
            problems.append((missing, "listed but missing (not a file)"))
            continue
        frames.append(SequenceFrame(text_name(rgb_path.name), t, rgb_path, depth_path))
    if not frames:
        raise RawDataError(folder, "no usable frame (every listed image is missing)")
    width, height = _image_size(frames)
    camera, warnings = resolve_camera(options, [folder], width, height)
    return SequenceListing(name, folder, "tum", frames, camera, None, TUM_DEPTH_PER_M, (0,), problems, notes, warnings)


def _frames_with_depth(
    colour: dict[int, Path], depth_of: Callable[[int], Path], fps: float, problems: list[tuple[Path, str]]
) -> list[SequenceFrame]:
    """The colour frames numbered n (at n / fps s), in number order, that have their depth file `depth_of(n)`;
    each missing depth file added to `problems`."""
    frames = []
    for n in sorted(colour):
        depth = depth_of(n)
        if not depth.is_file():
            problems.append((depth, "missing: the colour frame is not used"))
            continue
        frames.append(SequenceFrame(colour[n].name, n / fps, colour[n], depth))
    return frames


def _list_seven_scenes(folder: Path, root: Path, options: CameraOptions) -> SequenceListing:
    problems: list[tuple[Path, str]] = []
    numbered: dict[int, Path] = {}
    for path in _children(folder):
        match = _SEVEN_SCENES_COLOR.match(path.name)
        if match is None:
            continue
        n = int(match["n"])
        if n in numbered:
            problems.append((path, f"duplicate frame number {n} (also {numbered[n].name})"))
            continue
        numbered[n] = path
    frames = _frames_with_depth(numbered, lambda n: folder / f"frame-{n:06d}.depth.png", SEVEN_SCENES_FPS, problems)
    if not frames:
        raise RawDataError(folder, "no frame with both frame-NNNNNN.color and frame-NNNNNN.depth.png")
    width, height = _image_size(frames)
    published = Camera(*SEVEN_SCENES_K, 640, 480, (), "published 7-Scenes intrinsics (585, 585, 320, 240)")
    camera, warnings = resolve_camera(options, [folder, root], width, height, published.scaled_to(width, height))
    return SequenceListing(
        _scene_name(folder, root), folder, "7scenes", frames, camera, None, MM_PER_M, (0, 65535), problems, [], warnings
    )


def _list_scannet(folder: Path, root: Path, options: CameraOptions) -> SequenceListing:
    problems: list[tuple[Path, str]] = []
    colour = {}
    for path in _children(folder / "color"):
        if path.suffix.lower() in IMAGE_SUFFIXES and path.stem.isdigit():
            colour[int(path.stem)] = path
    frames = _frames_with_depth(colour, lambda n: folder / "depth" / f"{n}.png", SCANNET_FPS, problems)
    if not frames:
        raise RawDataError(folder, "no frame with both color/N.jpg and depth/N.png")
    width, height = _image_size(frames)
    intrinsic = folder / "intrinsic"
    camera = given_camera(options, width, height) or _folder_camera(
        [intrinsic], width, height, ("intrinsic_color.txt",)
    )
    if camera is None:
        raise RawDataError(intrinsic / "intrinsic_color.txt", "missing (or give --intrinsics)")
    depth_size = read_depth_png(frames[0].depth).shape[::-1] if frames[0].depth else (width, height)
    depth_camera = _folder_camera([intrinsic], depth_size[0], depth_size[1], ("intrinsic_depth.txt",))
    if depth_camera is None:
        raise RawDataError(
            intrinsic / "intrinsic_depth.txt", "missing: the depth cannot be brought onto the colour image"
        )
    return SequenceListing(
        _scene_name(folder, root), folder, "scannet", frames, camera, depth_camera, MM_PER_M, (0,), problems, [], []
    )


def _list_frames(folder: Path, root: Path, options: CameraOptions) -> SequenceListing:
    paths = [p for p in _children(folder) if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    frames = [SequenceFrame(text_name(p.name), i / options.fps, p) for i, p in enumerate(paths)]
    if not frames:
        raise RawDataError(folder, "no .jpg or .png image")
    width, height = _image_size(frames)
    camera, warnings = resolve_camera(options, [folder], width, height)
    return SequenceListing(_scene_name(folder, root), folder, "frames", frames, camera, warnings=warnings)


def _list_video(path: Path, root: Path, options: CameraOptions) -> SequenceListing:
    capture = open_video(path)
    try:
        fps = capture.get(cv2.CAP_PROP_FPS)
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        count = 0
        while capture.grab():  # the container's frame count is often wrong: count what decodes
            count += 1
    finally:
        capture.release()
    if count == 0 or width <= 0 or height <= 0:
        raise RawDataError(path, "the video holds no decodable frame")
    notes = []
    if not (fps and math.isfinite(fps) and 0 < fps <= 1000):
        notes.append(f"the video gives no frame rate; assuming {options.fps:g} fps")
        fps = options.fps
    frames = [SequenceFrame(f"frame-{i:06d}", i / fps, path, None, i) for i in range(count)]
    camera, warnings = resolve_camera(options, [path.parent], width, height)
    notes.append(f"{count} frames at {fps:g} fps")
    return SequenceListing(_scene_name(path, root), path, "video", frames, camera, notes=notes, warnings=warnings)
