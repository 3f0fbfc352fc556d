"""Building the evaluation test sets (docs/evaluation.md): NYUv2's 654 labeled test images, ScanNet's
533, and frames of RGB-D sequences (TUM RGB-D, 7-Scenes, ScanNet scenes), each as one HDF5 (read
back with `testset_reader.TestSet`).

Layout of `OUT.h5` (schema 1), N images, every set stored at 640×480:

    images   uint8   (N, 480, 640, 3)  RGB, one image per chunk
    depths   float32 (N, 480, 640)     ground truth in metres, 0 = no depth
    indices  int64   (N,)              NYU: the 1-based `testNdxs` into the labeled set;
                                       ScanNet: 0-based position of the entry in the list file;
                                       sequence: 0-based position among its sequence's usable frames
    names    str     (N,)              NYU: `nyu_labeled_<index>`; ScanNet: the list entry;
                                       sequence: `<sequence>/<frame file name>`
    K        float64 (N, 3, 3)         sequence sets only: each image's K at 640×480
    attrs: format, schema_version, protocol ('nyu' | 'scannet' | 'sequence'), intrinsics (fx, fy,
           cx, cy of the stored 640×480 images, pixels; a sequence set's first image's), source
           (JSON: input paths and choices), package_version

`OUT.json` (the manifest, written after `OUT.h5`) records the sha256 and size of `OUT.h5`, the
counts, the inputs (sha256 of the two .mat files; for ScanNet the list file's sha256 and the
byte size of every colour and depth file; for sequences the source, root, frame choice, each
sequence's camera and where it came from, and every file read), the package version and the git
commit.

Every input is checked before anything is written; the HDF5 goes to a temporary name in the
output folder and is renamed when complete, so a failed build leaves nothing behind. An existing
OUT.h5 of other bytes than the new one is refused unless force (`files.check_replace`). A write that
fails (a full disk, no permission, a file in place of the output folder) is one WriteError naming
`OUT.h5`.
"""

from __future__ import annotations

import errno
import json
import os
import re
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import h5py
import numpy as np
import scipy.io
from tqdm import tqdm

from indoordepth import __version__
from indoordepth.camera import RAW_HEIGHT, RAW_WIDTH, RGB_K, crop_resize_intrinsics, intrinsics_matrix
from indoordepth.files import WriteError, atomic_path, atomic_write_json, check_replace
from indoordepth.options import option, positive_int
from indoordepth.pictures import ImageFileError, read_image_file
from indoordepth.pipeline.frames import resize_nearest, resize_rgb
from indoordepth.pipeline.rawio import RawDataError
from indoordepth.pipeline.sequence_frames import native_rgbd
from indoordepth.pipeline.sequences import CameraOptions, SequenceFrame, SequenceListing, find_sequences, list_sequence
from indoordepth.pipeline.shards import COMPRESSIONS, compression_filters
from indoordepth.pipeline.splits import DATA_MANIFESTS, list_entries
from indoordepth.pipeline.testset_reader import (
    FORMAT,
    FRAME_SHAPE,
    SCHEMA_VERSION,
    TestSetError,
    manifest_path,
)
from indoordepth.provenance import git_commit, sha256_file

# Every test set is stored at the Kinect / ScanNet depth resolution.
FRAME_SIZE = (RAW_WIDTH, RAW_HEIGHT)  # (W, H), OpenCV order
_STR = h5py.string_dtype("utf-8")

# NYUv2 labeled set (MATLAB v7.3): h5py sees MATLAB's column-major arrays transposed.
NYU_IMAGES_SHAPE = (3, RAW_WIDTH, RAW_HEIGHT)  # per image; .transpose(2, 1, 0) → (480, 640, 3)
NYU_DEPTHS_SHAPE = (RAW_WIDTH, RAW_HEIGHT)  # per image; .T → (480, 640)

# ScanNet colour intrinsics (docs/evaluation.md) for the 1296×968 colour camera. The 640×480 colour of the
# test set (the authors' copy, or ours resized from 1296×968 with `resize_rgb`) has
# fx·640/1296, fy·480/968, cx·640/1296, cy·480/968 (no half-pixel shift, like
# `camera.crop_resize_intrinsics`): fx 573.704, fy 579.724, cx 324.959, cy 241.223.
SCANNET_COLOR_SIZE = (1296, 968)  # (W, H)
SCANNET_COLOR_K = intrinsics_matrix(1161.75, 1169.11, 658.042, 486.467)
SCANNET_K = crop_resize_intrinsics(SCANNET_COLOR_K, crop=0, src_size=SCANNET_COLOR_SIZE, dst_size=FRAME_SIZE)
SCANNET_MM_PER_M = 1000.0  # ScanNet depth PNGs are uint16 millimetres
SCANNET_TEST_LIST = DATA_MANIFESTS / "scannet_test_533.txt"  # the authors' 533 test frames

# RGB-D sequences with ground-truth depth (`sequences.SEQUENCE_SOURCES` less the colour-only ones).
SEQUENCE_TESTSET_SOURCES = ("tum", "7scenes", "scannet")
# Every 10th usable frame: 3 images a second of 30 Hz footage, neighbours ~1/3 s apart.
DEFAULT_EVERY = 10
_FRAME_RANGE = re.compile(r"^\s*(?P<start>-?\d+)?\s*:\s*(?P<stop>-?\d+)?\s*$")

# A list entry: `scene0011_00/color/1860.jpg` (data_manifests/scannet_test_533.txt).
_SCANNET_ENTRY = re.compile(r"^(?P<scene>[^/\s]+)/color/(?P<frame>[^/\s]+)\.jpg$")
_MAX_LISTED = 10
# HDF5's text of a failed write: "… (file write failed: time = …, errno = 28, error message = '…')".
_HDF5_WRITE_ERRNO = re.compile(r"file write failed: .*?\berrno = (\d+)", re.DOTALL)
# A close that fails leaves the file open; the next one closes it (one more in every case seen).
_CLOSE_ATTEMPTS = 3


@dataclass(frozen=True)
class NyuSource:
    """The labeled NYUv2 files that `build_nyu_testset` reads."""

    labeled: Path = option(help="nyu_depth_v2_labeled.mat (MATLAB v7.3); required", metavar="MAT")
    splits: Path = option(help="splits.mat (MATLAB v5, testNdxs); required", metavar="MAT")


@dataclass(frozen=True)
class ScannetSource:
    """The ScanNet frames that `build_scannet_testset` reads."""

    root: Path = option(help="folder of the ScanNet frames; required", metavar="DIR")
    list_file: Path = option(
        SCANNET_TEST_LIST, help="entries scene/color/<frame>.jpg, one per line", flag="--list", metavar="FILE"
    )


def frame_range(text: str) -> slice:
    """`A:B` → slice(A, B): Python's slice of the usable frames (0-based, negatives from the end, either end empty)."""
    match = _FRAME_RANGE.match(text)
    if match is None:
        raise ValueError(f"frames must be A:B (a Python slice, e.g. 100:400, :500 or -300:), got {text!r}")
    return slice(*(None if match[k] is None else int(match[k]) for k in ("start", "stop")))


def _checked_frame_range(text: str) -> str:
    frame_range(text)
    return text


@dataclass(frozen=True)
class SequenceSource:
    """The RGB-D sequences that `build_sequence_testset` reads, and which of their frames it keeps."""

    source: str = option(help="the sequences' layout; required", choices=SEQUENCE_TESTSET_SOURCES)
    root: Path = option(help="folder of the sequences, or one sequence itself", flag="ROOT")
    every: int = option(
        DEFAULT_EVERY, help="keep every N-th of the frames --frames selects", argtype=positive_int, metavar="N"
    )
    frames: str = option(
        ":",
        help="the usable frames of each sequence, time order, as a Python slice A:B (0-based; e.g. 100:400, "
        ":500, or --frames=-300: for the last 300); the default ':' is all of them",
        parse=_checked_frame_range,
        metavar="A:B",
    )


@dataclass(frozen=True)
class WriteOptions:
    """How a test set is written: its compression and whether it may replace another."""

    compression: str = option("lzf", help="HDF5 compression of images and depths", choices=COMPRESSIONS)
    force: bool = option(
        False,
        help="replace an OUT.h5 of other content (without it, one is refused; the same content is written again)",
    )
    progress: bool = option(True, help="no progress bar")


DEFAULT_WRITE = WriteOptions()  # build-testset's: lzf, a progress bar, no OUT.h5 of other content replaced


class StoredFrame(NamedTuple):
    """One test image as stored: (480, 640, 3) uint8 RGB, (480, 640) float32 metres, its own K (sequence sets)."""

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray | None = None


@dataclass(frozen=True)
class ScanNetFrame:
    """One ScanNet list entry resolved on disk."""

    entry: str  # the list entry, `scene/color/<frame>.jpg`
    color: Path
    depth: Path
    layout: str  # 'nested' (scene/color/N.jpg) or 'flat' (scene_color_N.jpg)


def _file_record(path: Path) -> dict[str, Any]:
    return {"path": str(Path(path).resolve()), "bytes": Path(path).stat().st_size, "sha256": sha256_file(path)}


def _intrinsics_vector(K: np.ndarray) -> list[float]:
    return [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]


def _check_output_folder(out: Path) -> None:
    """WriteError naming OUT, before any input is read, where a file stands in place of a folder above it."""
    folder = next((p for p in out.parents if p.exists()), None)  # exists() is False below a file
    if folder is not None and not folder.is_dir():
        raise WriteError(out, errno.ENOTDIR, os.strerror(errno.ENOTDIR))


def _release(f: h5py.File) -> None:
    """Close `f` after a failed write, ignoring its errors.

    The first close can fail flushing what did not fit, and leaves the file open; a file left to
    the garbage collector then crashes HDF5 (a segmentation fault), so close until it is closed.
    """
    for _ in range(_CLOSE_ATTEMPTS):
        if not f.id.valid:
            return
        with suppress(OSError, RuntimeError):
            f.close()


@contextmanager
def _new_hdf5(path: Path) -> Iterator[h5py.File]:
    """A new HDF5 file at `path` for the block to fill, closed at its end; any failure closes it too.

    The chunk cache is off (as in `ShardWriter`): a chunk that cannot be written fails at once, an
    OSError with its errno. The metadata that HDF5 writes when the file closes fails there as a
    RuntimeError with the errno in its text: re-raised as that OSError (atomic_path's WriteError).
    """
    f = h5py.File(path, "w", libver="earliest", rdcc_nbytes=0)
    try:
        yield f
        f.close()
    except BaseException as err:
        _release(f)
        found = _HDF5_WRITE_ERRNO.search(str(err)) if isinstance(err, RuntimeError) else None
        if found is None:
            raise
        code = int(found[1])
        raise OSError(code, os.strerror(code)) from err


def _write_testset(
    out: Path,
    protocol: str,
    K: np.ndarray,
    source: dict[str, str],
    names: list[str],
    indices: np.ndarray,
    frames: Iterator[StoredFrame],
    write: WriteOptions,
    log: Callable[[str], None],
    image_K: bool = False,
) -> dict[str, Any]:
    """Write `OUT.h5` through a temporary file and a rename; returns its size and sha256.

    `frames` yields one `StoredFrame` for each name in order; image_K: store each frame's K as the
    (N, 3, 3) dataset `K` (sequence sets; NYU and ScanNet have none). An OUT.h5 of other bytes is
    refused unless force (which says it replaces it).
    """
    out = Path(out)
    filters = compression_filters(write.compression)
    n = len(names)
    with atomic_path(out) as tmp:
        with _new_hdf5(tmp) as f:
            images = f.create_dataset(
                "images",
                shape=(n, *FRAME_SHAPE, 3),
                dtype="u1",
                chunks=(1, *FRAME_SHAPE, 3),
                track_times=False,
                **filters,
            )
            depths = f.create_dataset(
                "depths", shape=(n, *FRAME_SHAPE), dtype="f4", chunks=(1, *FRAME_SHAPE), track_times=False, **filters
            )
            f.create_dataset("indices", data=np.asarray(indices, dtype=np.int64), track_times=False)
            f.create_dataset("names", data=np.array(names, dtype=object), dtype=_STR, track_times=False)
            Ks = f.create_dataset("K", shape=(n, 3, 3), dtype="f8", track_times=False) if image_K else None
            f.attrs["format"] = FORMAT
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["protocol"] = protocol
            f.attrs["intrinsics"] = np.array(_intrinsics_vector(K))
            f.attrs["source"] = json.dumps(source, sort_keys=True)
            f.attrs["package_version"] = __version__
            bar = tqdm(frames, total=n, unit="image", desc=f"{protocol} test set", disable=not write.progress)
            for i, frame in enumerate(bar):
                images[i] = frame.rgb
                depths[i] = frame.depth
                if Ks is not None:
                    Ks[i] = frame.K
        record: dict[str, Any] = {"file": out.name, "bytes": tmp.stat().st_size, "sha256": sha256_file(tmp)}
        if check_replace(out, record["sha256"], write.force):
            log(f"replacing {out}, a test set of other content (--force)")
        # A manifest left from an earlier build must never describe the new file.
        manifest_path(out).unlink(missing_ok=True)
    return record


def _write_manifest(
    out: Path, protocol: str, K: np.ndarray, names: list[str], record: dict[str, Any], inputs: dict[str, Any]
) -> dict[str, Any]:
    manifest = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "protocol": protocol,
        **record,
        "num_images": len(names),
        "image_size": list(FRAME_SIZE),
        "intrinsics": _intrinsics_vector(K),
        "inputs": inputs,
        "package_version": __version__,
        "git_commit": git_commit(),
    }
    atomic_write_json(manifest_path(out), manifest)
    return manifest


# ---------------------------------------------------------------------------------------- NYUv2


def read_nyu_test_indices(splits: Path) -> np.ndarray:
    """The 1-based `testNdxs` of a MATLAB v5 `splits.mat`, in file order, as (K,) int64."""
    try:
        mat = scipy.io.loadmat(str(splits))
    except FileNotFoundError:
        raise TestSetError(f"{splits}: file not found") from None
    except (OSError, ValueError, NotImplementedError, scipy.io.matlab.MatReadError) as err:
        raise TestSetError(f"{splits}: not a readable MATLAB v5 splits file ({err})") from None
    if "testNdxs" not in mat:
        keys = sorted(k for k in mat if not k.startswith("__"))
        raise TestSetError(f"{splits}: no 'testNdxs' variable (found: {', '.join(keys) or 'none'})")
    raw = np.asarray(mat["testNdxs"])
    if raw.size == 0 or not np.issubdtype(raw.dtype, np.number) or sum(s > 1 for s in raw.shape) > 1:
        raise TestSetError(f"{splits}: 'testNdxs' must be a non-empty numeric vector, got {raw.dtype} {raw.shape}")
    values = raw.ravel().astype(np.float64)
    if not np.all(values == np.round(values)):
        raise TestSetError(f"{splits}: 'testNdxs' holds non-integer values")
    indices = values.astype(np.int64)
    unique, counts = np.unique(indices, return_counts=True)
    if np.any(counts > 1):
        raise TestSetError(f"{splits}: 'testNdxs' repeats indices {unique[counts > 1][:_MAX_LISTED].tolist()}")
    return indices


def _check_nyu_labeled(f: h5py.File, labeled: Path, indices: np.ndarray) -> None:
    missing = [k for k in ("images", "depths") if not isinstance(f.get(k), h5py.Dataset)]
    if missing:
        raise TestSetError(
            f"{labeled}: no {' or '.join(repr(k) for k in missing)} dataset "
            f"(found: {', '.join(sorted(f.keys())) or 'none'})"
        )
    images, depths = f["images"], f["depths"]
    if images.ndim != 4 or images.shape[1:] != NYU_IMAGES_SHAPE or images.dtype != np.uint8:
        raise TestSetError(
            f"{labeled}: 'images' must be (N, {', '.join(map(str, NYU_IMAGES_SHAPE))}) uint8, "
            f"got {images.shape} {images.dtype}"
        )
    n = images.shape[0]
    if depths.shape != (n, *NYU_DEPTHS_SHAPE) or depths.dtype.kind != "f":
        raise TestSetError(
            f"{labeled}: 'depths' must be ({n}, {', '.join(map(str, NYU_DEPTHS_SHAPE))}) float "
            f"to match 'images', got {depths.shape} {depths.dtype}"
        )
    bad = indices[(indices < 1) | (indices > n)]
    if bad.size:
        raise TestSetError(f"{labeled}: {bad.size} test index(es) outside 1..{n}: {bad[:_MAX_LISTED].tolist()}")


def build_nyu_testset(
    labeled: Path, splits: Path, out: Path, write: WriteOptions = DEFAULT_WRITE, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """NYUv2 labeled v7.3 `.mat` + v5 `splits.mat` → `OUT.h5` of the `testNdxs` images; returns the manifest.

    images[i].transpose(2, 1, 0) is the (480, 640, 3) RGB and depths[i].T the (480, 640) metres of
    labeled image i (0-based; `testNdxs` is 1-based). Intrinsics: `camera.RGB_K` (the labeled images
    are undistorted with K kept).
    """
    labeled, splits, out = Path(labeled), Path(splits), Path(out)
    _check_output_folder(out)
    indices = read_nyu_test_indices(splits)
    if not labeled.is_file():
        raise TestSetError(f"{labeled}: file not found")
    try:
        f = h5py.File(labeled, "r")
    except OSError:
        raise TestSetError(f"{labeled}: not a MATLAB v7.3 (HDF5) file") from None
    with f:
        _check_nyu_labeled(f, labeled, indices)
        names = [f"nyu_labeled_{i}" for i in indices]

        def frames() -> Iterator[StoredFrame]:
            for i in indices:
                try:
                    rgb = np.ascontiguousarray(f["images"][i - 1].transpose(2, 1, 0))
                    depth = np.ascontiguousarray(f["depths"][i - 1].T, dtype=np.float32)
                except OSError as err:  # a damaged input, not a failure to write OUT
                    reason = (str(err).splitlines() or [type(err).__name__])[0]
                    raise TestSetError(f"{labeled}: cannot read labeled image {i} ({reason})") from None
                yield StoredFrame(rgb, depth)

        source = {"labeled": str(labeled.resolve()), "splits": str(splits.resolve())}
        record = _write_testset(out, "nyu", RGB_K, source, names, indices, frames(), write, log)
    inputs = {"labeled": _file_record(labeled), "splits": _file_record(splits)}
    return _write_manifest(out, "nyu", RGB_K, names, record, inputs)


# -------------------------------------------------------------------------------------- ScanNet


def read_scannet_list(list_file: Path) -> list[str]:
    """Entries `scene/color/<frame>.jpg` of a ScanNet test list, in order (blank lines, `#` comments skipped)."""
    entries = []
    for number, entry in list_entries(list_file, TestSetError, "ScanNet list"):
        if not _SCANNET_ENTRY.match(entry):
            raise TestSetError(f"{list_file}:{number}: expected 'scene/color/<frame>.jpg', got {entry!r}")
        entries.append(entry)
    if not entries:
        raise TestSetError(f"{list_file}: list is empty")
    duplicates = sorted(e for e, count in Counter(entries).items() if count > 1)
    if duplicates:
        raise TestSetError(f"{list_file}: repeated entries {duplicates[:_MAX_LISTED]}")
    return entries


def resolve_scannet_frames(root: Path, entries: list[str], list_file: Path) -> list[ScanNetFrame]:
    """Find every entry's colour and depth under `root`, nested or flat layout; all missing in one error.

    nested: root/scene/color/N.jpg + root/scene/depth/N.png; flat (the authors' copy):
    root/scene_color_N.jpg + root/scene_depth_N.png.
    """
    root = Path(root)
    if not root.is_dir():
        raise TestSetError(f"{root}: not a folder")
    frames, missing = [], []
    for entry in entries:
        m = _SCANNET_ENTRY.match(entry)
        assert m is not None  # read_scannet_list only returns matching entries
        scene, frame = m["scene"], m["frame"]
        candidates = [
            ("nested", root / scene / "color" / f"{frame}.jpg", root / scene / "depth" / f"{frame}.png"),
            ("flat", root / f"{scene}_color_{frame}.jpg", root / f"{scene}_depth_{frame}.png"),
        ]
        found = next(((layout, c, d) for layout, c, d in candidates if c.is_file()), None)
        if found is None:
            missing.append(f"{entry} (colour)")
        elif not found[2].is_file():
            missing.append(f"{found[2].relative_to(root)} (depth)")
        else:
            frames.append(ScanNetFrame(entry, found[1], found[2], found[0]))
    if missing:
        more = f", … ({len(missing) - _MAX_LISTED} more)" if len(missing) > _MAX_LISTED else ""
        raise TestSetError(
            f"{list_file}: {len(missing)} of {len(entries)} entries missing under {root}: "
            f"{', '.join(missing[:_MAX_LISTED])}{more}"
        )
    return frames


def read_scannet_frame(frame: ScanNetFrame) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(480, 640, 3) uint8 RGB, (480, 640) float32 metres (0 = none), and the colour file's (W, H).

    Colour must be 640×480 (the authors' copy) or 1296×968 (ScanNet's), the latter area-resized;
    depth must be 640×480 uint16 millimetres.
    """
    try:
        depth_mm = read_image_file(frame.depth, cv2.IMREAD_UNCHANGED)
        bgr = read_image_file(frame.color, cv2.IMREAD_COLOR)
    except ImageFileError as err:
        raise TestSetError(str(err)) from None
    if depth_mm.shape != FRAME_SHAPE or depth_mm.dtype != np.uint16:
        raise TestSetError(
            f"{frame.depth}: depth must be {FRAME_SIZE[0]}×{FRAME_SIZE[1]} uint16 mm, "
            f"got shape {depth_mm.shape} {depth_mm.dtype}"
        )
    size = (bgr.shape[1], bgr.shape[0])
    if size not in (FRAME_SIZE, SCANNET_COLOR_SIZE):
        raise TestSetError(
            f"{frame.color}: colour must be {FRAME_SIZE[0]}×{FRAME_SIZE[1]} or "
            f"{SCANNET_COLOR_SIZE[0]}×{SCANNET_COLOR_SIZE[1]}, got {size[0]}×{size[1]}"
        )
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if size != FRAME_SIZE:
        rgb = resize_rgb(rgb, FRAME_SIZE)
    return rgb, (depth_mm.astype(np.float32) / np.float32(SCANNET_MM_PER_M)), size


def build_scannet_testset(
    root: Path, list_file: Path, out: Path, write: WriteOptions = DEFAULT_WRITE, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """ScanNet frames named by `list_file` under `root` → `OUT.h5`; returns the manifest.

    Intrinsics: `SCANNET_K` (ScanNet's colour intrinsics scaled from 1296×968 to 640×480).
    """
    root, list_file, out = Path(root), Path(list_file), Path(out)
    _check_output_folder(out)
    entries = read_scannet_list(list_file)
    frames = resolve_scannet_frames(root, entries, list_file)
    files: list[dict[str, Any]] = []

    def load() -> Iterator[StoredFrame]:
        for frame in frames:
            rgb, depth, size = read_scannet_frame(frame)
            files.append(
                {
                    "entry": frame.entry,
                    "layout": frame.layout,
                    "color_size": list(size),
                    "color": str(frame.color.relative_to(root)),
                    "color_bytes": frame.color.stat().st_size,
                    "depth": str(frame.depth.relative_to(root)),
                    "depth_bytes": frame.depth.stat().st_size,
                }
            )
            yield StoredFrame(rgb, depth)

    source = {"root": str(root.resolve()), "list": str(list_file.resolve())}
    record = _write_testset(out, "scannet", SCANNET_K, source, entries, np.arange(len(entries)), load(), write, log)
    inputs = {
        "root": str(root.resolve()),
        "list": _file_record(list_file),
        "layouts": sorted({frame.layout for frame in frames}),
        "files": files,
    }
    return _write_manifest(out, "scannet", SCANNET_K, entries, record, inputs)


# ------------------------------------------------------------------------------------ sequences


class ChosenFrame(NamedTuple):
    """A usable frame of a sequence kept for the test set, and its position among the sequence's usable frames."""

    listing: SequenceListing
    position: int
    frame: SequenceFrame

    @property
    def name(self) -> str:
        """`<sequence>/<frame file name>`: unique in the test set."""
        return f"{self.listing.name}/{self.frame.name}"


def choose_sequence_frames(listings: list[SequenceListing], frames: slice, every: int) -> list[ChosenFrame]:
    """Per sequence (in the given order), its usable frames[frames][::every], in time order."""
    return [
        ChosenFrame(listing, position, listing.frames[position])
        for listing in listings
        for position in range(len(listing.frames))[frames][::every]
    ]


def read_sequence_frame(chosen: ChosenFrame) -> StoredFrame:
    """RGB area-resized and depth nearest-resized to 640×480, with the image's K scaled alike (no half-pixel
    shift, as `camera.crop_resize_intrinsics`), from `sequence_frames.native_rgbd` (undistorted, K kept)."""
    rgb, depth, K = native_rgbd(chosen.listing, chosen.frame)
    if depth is None:
        raise RawDataError(chosen.frame.rgb, "no depth image for this frame: a test set needs ground truth")
    size = (rgb.shape[1], rgb.shape[0])
    K_frame = crop_resize_intrinsics(K, crop=0, src_size=size, dst_size=FRAME_SIZE)
    if size != FRAME_SIZE:
        rgb, depth = resize_rgb(rgb, FRAME_SIZE), resize_nearest(depth, FRAME_SIZE)
    return StoredFrame(np.ascontiguousarray(rgb), np.ascontiguousarray(depth, dtype=np.float32), K_frame)


def _sequence_record(listing: SequenceListing, root: Path, kept: int) -> dict[str, Any]:
    camera = listing.camera
    K = crop_resize_intrinsics(camera.matrix(), crop=0, src_size=(camera.width, camera.height), dst_size=FRAME_SIZE)
    return {
        "name": listing.name,
        "path": str(listing.path.relative_to(root)),
        "usable_frames": len(listing.frames),
        "kept": kept,
        "camera": camera.as_dict(),
        "intrinsics_640x480": _intrinsics_vector(K),
        "depth_camera": listing.depth_camera.as_dict() if listing.depth_camera is not None else None,
        "skipped": [{"file": str(path), "reason": reason} for path, reason in listing.problems],
        "notes": listing.notes,
        "warnings": listing.warnings,
    }


def build_sequence_testset(
    source: str,
    root: Path,
    out: Path,
    every: int = DEFAULT_EVERY,
    frames: str = ":",
    camera: CameraOptions | None = None,
    write: WriteOptions = DEFAULT_WRITE,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Every `every`-th of the usable frames `frames` ('A:B') of each sequence under `root` → `OUT.h5`; returns
    the manifest.

    `sequences.find_sequences` / `list_sequence` read the layout (`source`: tum | 7scenes | scannet) and the
    camera (`camera`: --intrinsics and the rest); each image is stored at 640×480 with its own K (`K`).
    """
    root, out = Path(root), Path(out)
    _check_output_folder(out)
    selected = _checked_selection(source, every, frames)
    options = camera or CameraOptions()
    listings = _sequences_with_depth(source, root, options, log)
    chosen = choose_sequence_frames(listings, selected, every)
    if not chosen:
        usable = ", ".join(f"{listing.name} {len(listing.frames)}" for listing in listings)
        raise TestSetError(f"{root}: frames {frames} every {every} keeps no frame (usable frames: {usable})")
    first = read_sequence_frame(chosen[0])  # a bad first file fails before anything is written
    assert first.K is not None  # read_sequence_frame always gives K
    files: list[dict[str, Any]] = []
    load = _stored_sequence_frames(chosen, first, root, files)
    names = [item.name for item in chosen]
    indices = np.array([item.position for item in chosen])
    attrs = {"source": source, "root": str(root.resolve()), "frames": frames, "every": str(every)}
    record = _write_testset(out, "sequence", first.K, attrs, names, indices, load, write, log, image_K=True)
    inputs = {
        "source": source,
        "root": str(root.resolve()),
        "frames": frames,
        "every": every,
        "camera_options": asdict(options),
        "sequences": [
            _sequence_record(listing, root, sum(item.listing is listing for item in chosen)) for listing in listings
        ],
        "files": files,
    }
    return _write_manifest(out, "sequence", first.K, names, record, inputs)


def _stored_sequence_frames(
    chosen: list[ChosenFrame], first: StoredFrame, root: Path, files: list[dict[str, Any]]
) -> Iterator[StoredFrame]:
    """The chosen frames as stored (the first one already read), each file's record appended to `files`."""
    for k, item in enumerate(chosen):
        stored = first if k == 0 else read_sequence_frame(item)
        depth = item.frame.depth
        assert depth is not None  # read_sequence_frame refuses a frame without depth
        files.append(
            {
                "name": item.name,
                "rgb": str(item.frame.rgb.relative_to(root)),
                "rgb_bytes": item.frame.rgb.stat().st_size,
                "depth": str(depth.relative_to(root)),
                "depth_bytes": depth.stat().st_size,
            }
        )
        yield stored


def _checked_selection(source: str, every: int, frames: str) -> slice:
    """The slice of usable frames `frames` names; TestSetError for an unknown source, every < 1 or a bad range."""
    if source not in SEQUENCE_TESTSET_SOURCES:
        raise TestSetError(f"source {source!r}: a sequence test set reads {', '.join(SEQUENCE_TESTSET_SOURCES)}")
    if every < 1:
        raise TestSetError(f"every must be >= 1, got {every}")
    try:
        return frame_range(frames)
    except ValueError as err:
        raise TestSetError(str(err)) from None


def _sequences_with_depth(
    source: str, root: Path, options: CameraOptions, log: Callable[[str], None]
) -> list[SequenceListing]:
    """The sequences under `root`, each with depth (RawDataError otherwise); their warnings and skipped
    frames logged."""
    listings = [list_sequence(source, folder, root, options) for folder in find_sequences(source, root)]
    for listing in listings:
        if not listing.has_depth:
            raise RawDataError(
                listing.path,
                f"no depth frames ({'; '.join(listing.notes) or 'none found'}): a test set needs ground truth",
            )
        for warning in listing.warnings:
            log(f"warning: {listing.name}: {warning}")
        if listing.problems:
            path, reason = listing.problems[0]
            log(
                f"{listing.name}: skipped {len(listing.problems)} frame(s), listed in the manifest "
                f"(first: {path}: {reason})"
            )
    return listings
