"""Raw NYU Depth V2 sequences: file names, scene discovery, strict PPM/PGM I/O, synchronisation.

A raw scene folder holds `r-<t>-<k>.ppm` (RGB, `P6 640 480 255`), `d-<t>-<k>.pgm` (Kinect
disparity, `P5 640 480 65535` with a *little-endian* payload), `a-<t>-<k>.dump` (accelerometer)
and usually `INDEX.txt`; `<t>` is Unix time in seconds, `<k>` a device counter (docs/shards.md).
The full set is ~400 GB and has missing or truncated files, so every reader here raises
`RawDataError` naming the bad file and the reason instead of returning garbage.
"""

from __future__ import annotations

import errno
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from indoordepth.errors import IndoorDepthError
from indoordepth.files import atomic_write_bytes

INDEX_NAME = "INDEX.txt"
FRAME_EXTENSIONS = {"r": ".ppm", "d": ".pgm", "a": ".dump"}
# The largest image side a header may claim; refused before anything is allocated.
MAX_IMAGE_SIDE = 8192
# The longest header (comments included) a PPM/PGM may have: the raw set's are 15-17 bytes, and a
# depth frame's header and size are checked from this many first bytes (`check_pgm`).
MAX_HEADER_BYTES = 1024

_FRAME_NAME = re.compile(r"^(?P<kind>[rda])-(?P<rest>.*)$")
_FRAME_BODY = re.compile(r"^(?P<t>\d+(?:\.\d+)?)-(?P<k>\d+)(?P<ext>\.[A-Za-z0-9]+)$")
# Netpbm whitespace: space, \t, \n, \v, \f, \r.
_WHITESPACE = frozenset(b" \t\n\v\f\r")
_MAX_HEADER_DIGITS = 10


class RawDataError(IndoorDepthError):
    """A raw file or folder that cannot be used; `str(err)` is one line `"<path>: <reason>"`."""

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self) -> tuple[type[RawDataError], tuple[Path, str]]:
        # Rebuild from (path, reason) so the error survives pickling to/from worker processes.
        return (RawDataError, (self.path, self.reason))


@dataclass(frozen=True)
class FrameFile:
    """One raw frame file: `kind` is 'r' (RGB), 'd' (depth) or 'a' (accelerometer)."""

    kind: str
    timestamp: float  # Unix time, seconds
    counter: int  # device counter `<k>` of the name
    path: Path

    @property
    def name(self) -> str:
        return self.path.name


def text_name(name: str) -> str:
    """A file name as text that HDF5, JSON and scene lists hold: the name itself when its bytes are valid
    UTF-8, else those bytes with each one that does not decode written as `\\xNN` (`synth\\xff_0002`)."""
    return os.fsencode(name).decode("utf-8", "backslashreplace")


def parse_frame_name(path: Path) -> FrameFile:
    """Parse `r-<t>-<k>.ppm`, `d-<t>-<k>.pgm` or `a-<t>-<k>.dump`; anything else → RawDataError."""
    path = Path(path)
    head = _FRAME_NAME.match(path.name)
    if head is None:
        raise RawDataError(path, "unparsable frame name (expected r-<t>-<k>.ppm, d-<t>-<k>.pgm or a-<t>-<k>.dump)")
    kind = head["kind"]
    body = _FRAME_BODY.match(head["rest"])
    if body is None:
        raise RawDataError(path, "unparsable frame name (unparsable timestamp or counter)")
    if body["ext"] != FRAME_EXTENSIONS[kind]:
        raise RawDataError(
            path,
            f"unparsable frame name (extension {body['ext']!r} does not match kind {kind!r}, "
            f"expected {FRAME_EXTENSIONS[kind]!r})",
        )
    return FrameFile(kind=kind, timestamp=float(body["t"]), counter=int(body["k"]), path=path)


@dataclass
class SceneListing:
    """The frame files of one scene folder, each stream sorted by its parsed float timestamp."""

    name: str
    path: Path
    rgb: list[FrameFile] = field(default_factory=list)
    depth: list[FrameFile] = field(default_factory=list)
    accel: list[FrameFile] = field(default_factory=list)
    problems: list[tuple[Path, str]] = field(default_factory=list)  # (file, reason) skipped


def _scandir(folder: Path) -> list[os.DirEntry[str]]:
    """All entries of `folder`, or RawDataError if it is missing or unreadable."""
    try:
        with os.scandir(folder) as it:
            return list(it)
    except FileNotFoundError:
        raise RawDataError(folder, "no such folder") from None
    except NotADirectoryError:
        raise RawDataError(folder, "not a folder") from None
    except OSError as err:
        raise RawDataError(folder, f"cannot list folder: {err.strerror or err}") from None


def _unique_sorted(frames: list[FrameFile], problems: list[tuple[Path, str]]) -> list[FrameFile]:
    """Sort by timestamp; of files sharing a timestamp keep the first by name, report the rest."""
    frames = sorted(frames, key=lambda f: (f.timestamp, f.name))
    kept: list[FrameFile] = []
    for frame in frames:
        if kept and kept[-1].timestamp == frame.timestamp:
            problems.append((frame.path, f"duplicate timestamp {frame.timestamp!r} (also {kept[-1].name})"))
        else:
            kept.append(frame)
    return kept


def list_scene(scene_dir: Path) -> SceneListing:
    """List one scene folder (a single scandir).

    `INDEX.txt` and entries not starting with `r-`, `d-`, `a-` are ignored; frame-like names that
    do not parse or are not regular files, and later duplicates of a timestamp, are skipped into
    `problems`.
    """
    scene_dir = Path(scene_dir)
    streams: dict[str, list[FrameFile]] = {"r": [], "d": [], "a": []}
    problems: list[tuple[Path, str]] = []
    for entry in _scandir(scene_dir):
        name = entry.name
        if name == INDEX_NAME or name[:2] not in ("r-", "d-", "a-"):
            continue
        path = scene_dir / name
        try:
            regular = entry.is_file()
        except OSError as err:  # a symbolic link loop
            problems.append((path, f"cannot read: {_stat_problem(err)}"))
            continue
        if not regular:
            problems.append((path, "cannot read: not a regular file (a folder or a broken link)"))
            continue
        try:
            frame = parse_frame_name(path)
        except RawDataError as err:
            problems.append((path, err.reason))
            continue
        streams[frame.kind].append(frame)
    listing = SceneListing(name=scene_dir.name, path=scene_dir, problems=problems)
    listing.rgb = _unique_sorted(streams["r"], problems)
    listing.depth = _unique_sorted(streams["d"], problems)
    listing.accel = _unique_sorted(streams["a"], problems)
    problems.sort(key=lambda p: p[0].name)
    return listing


def _has_frames(folder: Path) -> bool:
    """True if `folder` holds at least one `r-*.ppm` or `d-*.pgm` (stops at the first hit)."""
    try:
        with os.scandir(folder) as it:
            for entry in it:
                name = entry.name
                if (name.startswith("r-") and name.endswith(".ppm")) or (
                    name.startswith("d-") and name.endswith(".pgm")
                ):
                    return True
    except OSError as err:
        raise RawDataError(folder, f"cannot list folder: {err.strerror or err}") from None
    return False


@dataclass
class RootScan:
    """What a raw root holds: its scene folders, sorted by name, the folders without any frame, and the
    scene folders reached again through a symbolic link (built once, under the name `scenes` holds)."""

    scenes: list[Path]
    empty: list[Path]  # folders where a scene folder would be that hold no r-*.ppm or d-*.pgm, sorted
    aliases: list[tuple[Path, Path]] = field(default_factory=list)  # (path left out, the scene path it is)

    def alias_warnings(self) -> list[str]:
        """One `warning:` line per alias: which path was left out as the same folder as which scene."""
        return [
            f"warning: {alias}: the same folder as {kept} (a symbolic link), built once as scene {kept.name}"
            for alias, kept in self.aliases
        ]


def _stat_problem(err: OSError) -> str:
    """Why an entry cannot be looked at: a symbolic link loop, or the system's reason."""
    if err.errno == errno.ELOOP:
        return "a symbolic link loop (too many levels of symbolic links); remove or fix the link"
    return f"cannot look at it: {err.strerror or err}"


def _is_folder(entry: os.DirEntry[str], path: Path) -> bool:
    """Whether `entry` is a folder (following links); RawDataError naming `path` for a link loop."""
    try:
        return entry.is_dir()
    except OSError as err:
        raise RawDataError(path, _stat_problem(err)) from None


def _through_link(path: Path, root: Path) -> bool:
    """Whether `path` (inside `root`) is reached through a symbolic link: itself, or its part folder."""
    parts = path.relative_to(root).parts
    return any(root.joinpath(*parts[: i + 1]).is_symlink() for i in range(len(parts)))


def _one_path_per_folder(paths: list[Path], root: Path) -> tuple[list[Path], list[tuple[Path, Path]]]:
    """`paths` less those leading to a folder another one leads to (links), and those as (left out, kept):
    of the paths to one folder, the one not through a link is kept, else the first by name."""
    by_folder: dict[tuple[int, int], list[Path]] = {}
    for path in sorted(paths, key=lambda p: (_through_link(p, root), p.name, p)):
        by_folder.setdefault(_identity(path), []).append(path)
    kept = [first for first, *_ in by_folder.values()]
    return kept, sorted((other, first) for first, *others in by_folder.values() for other in others)


def _identity(folder: Path) -> tuple[int, int]:
    """(device, inode) of the folder `folder` leads to: the same through every link to it."""
    info = folder.stat()
    return info.st_dev, info.st_ino


def scan_root(root: Path) -> RootScan:
    """Scene folders and frameless folders under `root` (hidden folders ignored).

    `root` holds scene folders (`root/bedroom_0001`) or part folders
    (`root/bedrooms_part1/bedroom_0001`), or a mix. A scene folder is one holding an `r-*.ppm` or
    `d-*.pgm` file. A folder of `root` with neither frames nor scene folders, and a frameless
    subfolder of a part folder, are `empty` (e.g. a scene whose files were not unpacked). A folder
    reached under several paths (a symbolic link to a scene or to a part folder) is one scene: the
    path not through a link is kept (else the first by name), the others are `aliases`. Two
    different scenes with the same name in different parts → RawDataError naming both; a symbolic
    link loop → RawDataError naming the link.
    """
    root = Path(root)
    if not root.is_dir():
        raise RawDataError(root, "no such folder" if not root.exists() else "not a folder")
    candidates: list[Path] = []
    empty: list[Path] = []
    holders = {_identity(root)}  # the root and its part folders: a link back to one is no scene folder
    for entry in sorted(_scandir(root), key=lambda e: e.name):
        child = root / entry.name
        if entry.name.startswith(".") or not _is_folder(entry, child):
            continue
        if _has_frames(child):
            candidates.append(child)
            continue
        subfolders = [
            child / sub.name
            for sub in sorted(_scandir(child), key=lambda e: e.name)
            if not sub.name.startswith(".") and _is_folder(sub, child / sub.name)
        ]
        if subfolders:
            holders.add(_identity(child))
        in_part = [sub for sub in subfolders if _has_frames(sub)]
        candidates += in_part
        # A part folder's frameless subfolders, or a frameless folder without subfolders itself.
        empty += [sub for sub in subfolders if sub not in in_part] if subfolders else [child]
    scenes, aliases = _one_path_per_folder(candidates, root)
    found: dict[str, Path] = {}
    for scene in sorted(scenes, key=lambda p: (p.name, p)):
        if scene.name in found:
            raise RawDataError(scene, f"duplicate scene name (also {found[scene.name]})")
        found[scene.name] = scene
    empty, _ = _one_path_per_folder([p for p in empty if _identity(p) not in holders], root)
    return RootScan([found[name] for name in sorted(found)], sorted(empty, key=lambda p: (p.name, p)), aliases)


def discover_scenes(root: Path) -> list[Path]:
    """Scene folders under `root`, sorted by scene name (`scan_root`); empty when there is none."""
    return scan_root(root).scenes


# ----------------------------------------------------------------------------------- PPM / PGM


def _read_bytes(path: Path, max_bytes: int) -> bytes:
    """The whole file in one read, refusing files larger than any valid image could be."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > max_bytes:
                raise RawDataError(path, f"file is {size} bytes, larger than any allowed image")
            data = f.read()
    except OSError as err:
        raise RawDataError(path, f"cannot read file: {err.strerror or err}") from None
    if not data:
        raise RawDataError(path, "empty file")
    return data


def _parse_header(path: Path, data: bytes, magic: bytes, file_size: int) -> tuple[int, int, int, int]:
    """Parse a binary netpbm header → (width, height, maxval, payload offset).

    `data`: the file's first bytes (at least MAX_HEADER_BYTES of them, or the whole file), of a
    file of `file_size` bytes. Fields are separated by whitespace and `#` comments (to end of
    line); exactly one whitespace byte follows maxval; the header ends within MAX_HEADER_BYTES.
    """
    data = data[:MAX_HEADER_BYTES]

    def truncated(what: str) -> RawDataError:
        if file_size > len(data):
            return RawDataError(path, f"header longer than {MAX_HEADER_BYTES} bytes")
        return RawDataError(path, f"truncated header ({what})")

    if data[:2] != magic:
        raise RawDataError(path, f"not a {magic.decode()} file (magic {data[:2]!r})")
    pos = 2
    values: list[int] = []
    names = ("width", "height", "maxval")
    while len(values) < 3:
        # Separator before each field: at least one whitespace byte, comments allowed.
        start = pos
        while pos < len(data) and (data[pos] in _WHITESPACE or data[pos] == ord("#")):
            if data[pos] == ord("#"):
                while pos < len(data) and data[pos] not in (ord("\n"), ord("\r")):
                    pos += 1
            else:
                pos += 1
        if pos >= len(data):
            raise truncated(f"no {names[len(values)]}")
        if pos == start:
            raise RawDataError(path, f"malformed header (no whitespace before {names[len(values)]})")
        digits_start = pos
        limit = min(len(data), digits_start + _MAX_HEADER_DIGITS + 1)
        while pos < limit and 48 <= data[pos] <= 57:  # ASCII digits
            pos += 1
        token = data[digits_start:pos]
        if not token or pos - digits_start > _MAX_HEADER_DIGITS:
            raise RawDataError(path, f"malformed header ({names[len(values)]} is not a number)")
        values.append(int(token))
    if pos >= len(data):
        raise truncated("no whitespace after maxval")
    if data[pos] not in _WHITESPACE:
        raise RawDataError(path, "malformed header (maxval not followed by whitespace)")
    width, height, maxval = values
    for name, side in (("width", width), ("height", height)):
        if not 1 <= side <= MAX_IMAGE_SIDE:
            raise RawDataError(path, f"image {name} {side} outside 1..{MAX_IMAGE_SIDE}")
    return width, height, maxval, pos + 1


def _check_layout(
    path: Path, header: bytes, file_size: int, magic: bytes, channels: int, expected_size: tuple[int, int] | None
) -> tuple[int, int, int, int, int]:
    """Header, maxval, size and payload length of a P5/P6 file → (width, height, maxval, offset, sample bytes)."""
    width, height, maxval, offset = _parse_header(path, header, magic, file_size)
    max_allowed = 255 if magic == b"P6" else 65535
    if not 1 <= maxval <= max_allowed:
        raise RawDataError(path, f"maxval {maxval} outside 1..{max_allowed} for {magic.decode()}")
    if expected_size is not None and (width, height) != tuple(expected_size):
        raise RawDataError(path, f"image is {width}x{height}, expected {expected_size[0]}x{expected_size[1]}")
    sample_bytes = 1 if maxval <= 255 else 2
    expected = width * height * channels * sample_bytes
    got = file_size - offset
    if got < expected:
        raise RawDataError(path, f"truncated payload: {got} of {expected} bytes")
    if got > expected:
        raise RawDataError(path, f"{got - expected} unexpected trailing bytes")
    return width, height, maxval, offset, sample_bytes


def _read_netpbm(
    path: Path, magic: bytes, channels: int, byteorder: str, expected_size: tuple[int, int] | None
) -> np.ndarray:
    """Decode a P5/P6 file to (H, W) or (H, W, 3) uint8 (maxval ≤ 255) or uint16."""
    path = Path(path)
    if byteorder not in ("<", ">"):
        raise ValueError(f"byteorder must be '<' or '>', got {byteorder!r}")
    data = _read_bytes(path, max_bytes=MAX_HEADER_BYTES + MAX_IMAGE_SIDE * MAX_IMAGE_SIDE * channels * 2)
    width, height, maxval, offset, sample_bytes = _check_layout(path, data, len(data), magic, channels, expected_size)
    expected = width * height * channels * sample_bytes
    dtype = np.dtype(np.uint8) if sample_bytes == 1 else np.dtype(f"{byteorder}u2")
    shape = (height, width, channels) if channels > 1 else (height, width)
    # Copy to a writeable, native-endian array (frombuffer over bytes is read-only).
    image = np.frombuffer(data, dtype=dtype, count=expected // sample_bytes, offset=offset)
    image = image.astype(dtype.newbyteorder("="), copy=True).reshape(shape)
    if maxval < np.iinfo(image.dtype).max and int(image.max()) > maxval:
        raise RawDataError(path, f"sample value {int(image.max())} exceeds maxval {maxval}")
    return image


def read_ppm(path: Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """Read a binary PPM (P6, maxval 1..255) → (H, W, 3) uint8 RGB.

    `expected_size` = (W, H) to check, e.g. (640, 480). Any defect → RawDataError naming the file.
    """
    return _read_netpbm(Path(path), b"P6", 3, "<", expected_size)


def read_pgm(path: Path, byteorder: str = "<", expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """Read a binary PGM (P5) → (H, W) uint16.

    16-bit payloads (maxval > 255) are decoded with `byteorder`: '<' for raw NYU depth (the
    toolbox byte-swaps, docs/shards.md), '>' for standard PGMs. 8-bit payloads are widened to uint16.
    `expected_size` = (W, H) to check. Any defect → RawDataError naming the file.
    """
    image = _read_netpbm(Path(path), b"P5", 1, byteorder, expected_size)
    return image.astype(np.uint16, copy=False)


def check_pgm(path: Path, expected_size: tuple[int, int] | None = None) -> None:
    """The checks of `read_pgm` that need only the header and the file size, without reading the payload.

    RawDataError naming the file for a missing, empty or unreadable file, a bad header or maxval,
    another size than `expected_size` (W, H), or a payload of the wrong length.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            header = f.read(MAX_HEADER_BYTES)
    except OSError as err:
        raise RawDataError(path, f"cannot read file: {err.strerror or err}") from None
    if not header:
        raise RawDataError(path, "empty file")
    _check_layout(path, header, size, b"P5", 1, expected_size)


def write_ppm(path: Path, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as `P6 W H 255` (the raw NYU header layout), atomically."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_ppm needs (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    height, width = rgb.shape[:2]
    header = f"P6 {width} {height} 255\n".encode()
    atomic_write_bytes(path, header + np.ascontiguousarray(rgb).tobytes(), durable=False)


def write_pgm(path: Path, values_uint16: np.ndarray, byteorder: str = "<") -> None:
    """Write (H, W) uint16 as `P5 W H 65535`, payload in `byteorder` ('<' = raw NYU), atomically."""
    values = np.asarray(values_uint16)
    if values.dtype != np.uint16 or values.ndim != 2:
        raise ValueError(f"write_pgm needs (H, W) uint16, got {values.shape} {values.dtype}")
    if byteorder not in ("<", ">"):
        raise ValueError(f"byteorder must be '<' or '>', got {byteorder!r}")
    height, width = values.shape
    header = f"P5 {width} {height} 65535\n".encode()
    atomic_write_bytes(path, header + values.astype(f"{byteorder}u2").tobytes(), durable=False)


def write_index(scene_dir: Path, names: Iterable[str]) -> None:
    """Write `scene_dir/INDEX.txt`: one file name per line, like the raw set."""
    text = "".join(f"{name}\n" for name in names)
    atomic_write_bytes(Path(scene_dir) / INDEX_NAME, text.encode(), durable=False)


# ------------------------------------------------------------------------------ synchronisation


def synchronise(depth: list[FrameFile], rgb: list[FrameFile]) -> list[tuple[int, int]]:
    """Pair every depth frame with an RGB frame: the toolbox `get_synched_frames.m` rule.

    Depth is the primary stream. For each depth frame in time order the toolbox advances its RGB
    pointer `jj` while the next RGB frame is *at least as close* in time (it breaks only on
    `tmpDiff > tDiff`); the pointer never moves back. Both lists must be sorted by timestamp (as
    `list_scene` returns them). Because depth times increase, this equals "the nearest RGB frame,
    ties going to the later one", computed here with searchsorted. An RGB frame may be paired
    with several depth frames (kept, as in the toolbox); RGB frames may go unused.

    Returns (depth_index, rgb_index) pairs, one per depth frame; empty if there is no RGB frame.
    """
    if not rgb or not depth:
        return []
    td = np.array([f.timestamp for f in depth], dtype=np.float64)
    tr = np.array([f.timestamp for f in rgb], dtype=np.float64)
    if np.any(np.diff(td) < 0) or np.any(np.diff(tr) < 0):
        raise ValueError("synchronise needs depth and RGB frames sorted by timestamp")
    after = np.searchsorted(tr, td, side="right")  # first RGB strictly later than each depth
    before = np.clip(after - 1, 0, len(tr) - 1)  # last RGB at or before (last of equal times)
    later = np.clip(after, 0, len(tr) - 1)
    # The toolbox walks past RGB frames with equal timestamps: take the last of a tie run.
    later = np.searchsorted(tr, tr[later], side="right") - 1
    d_before = np.abs(tr[before] - td)
    d_later = np.abs(tr[later] - td)
    use_later = (after == 0) | ((after < len(tr)) & (d_later <= d_before))
    choice = np.where(use_later, later, before)
    return [(i, int(j)) for i, j in enumerate(choice)]
