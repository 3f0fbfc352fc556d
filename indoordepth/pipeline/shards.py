"""HDF5 shards (schema 1): writing whole scenes into one file, and reading samples back lazily.

Layout of one shard (M frames, N samples, L line segments, S scenes), all indices local to it:

    frames        uint8   (M, 256, 320, 3)  RGB, one frame per chunk
    samples       int32   (N, 3)            [target, source_before, source_after] rows into frames
    planes        uint16  (M, 256, 320)     superpixel labels, 0 = no plane, one frame per chunk
    lines         float32 (L, 4)            segment endpoints (x1, y1, x2, y2) in 320×256 pixels
    line_offsets  int64   (M + 1)           segments of frame i: lines[line_offsets[i]:line_offsets[i+1]]
    frame_names   str     (M,)              scene/r-<t>-<k>.ppm
    scene_names   str     (S,)              the scenes, in order
    scene_offsets int64   (S + 1)           frames of scene j: scene_offsets[j]:scene_offsets[j+1]
    depth         float32 (M, 256, 320)     metres in the RGB camera, 0 = none (only with --with-depth)
    scene_K       float64 (S, 3, 3)         each scene's K at 320×256 (footage sources only; NYU's is attrs K)
    scene_cameras str     (S,)              where each scene's K came from (footage sources only)
    attrs: schema_version, K (3×3 at 320×256), image_size (W, H), package_version, params_sha256

A shard of footage (`--source` other than nyu) gives each sample its scene's `scene_K`; NYU
shards hold none, so that their arrays, and `dataset_sha256`, are what they always were.

A shard's identity is `content_sha256`, over the decoded arrays: the compressed bytes need not
agree between two builds (h5py's lzf filter leaves its hash table uninitialised, so its output
depends on memory contents) while the arrays do.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from indoordepth import __version__
from indoordepth.camera import TRAIN_HEIGHT, TRAIN_K, TRAIN_WIDTH
from indoordepth.errors import IndoorDepthError
from indoordepth.hdf5_checks import check_self_contained, open_failure

SCHEMA_VERSION = 1
COMPRESSIONS = ("none", "lzf", "gzip")
GZIP_LEVEL = 4
_STR = h5py.string_dtype("utf-8")
# Attributes that describe the arrays (and so enter content_sha256); package_version and
# params_sha256 say how they were made.
CONTENT_ATTRIBUTES = ("schema_version", "K", "image_size")
_HASH_BLOCK_BYTES = 1 << 24


class ShardFormatError(IndoorDepthError):
    """A shard that is not a schema-1 indoordepth shard at 320×256."""


@dataclass
class SceneArrays:
    """One processed scene, ready to be appended to a shard. Sample indices are local to the scene."""

    name: str
    frame_names: list[str]
    frames: np.ndarray  # (M, 256, 320, 3) uint8
    planes: np.ndarray  # (M, 256, 320) uint16
    lines: list[np.ndarray]  # M arrays (L_i, 4) float32
    samples: np.ndarray  # (N, 3) int32
    depth: np.ndarray | None = None  # (M, 256, 320) float32
    K: np.ndarray | None = None  # (3, 3) float64 at 320×256: the scene's camera (footage sources)
    camera_origin: str = ""  # where K came from (footage sources)


def compression_filters(compression: str) -> dict:
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    if compression == "none":
        return {}
    if compression == "gzip":
        return {"compression": "gzip", "compression_opts": GZIP_LEVEL}
    return {"compression": "lzf"}


class ShardWriter:
    """Appends whole scenes to a new shard file. Use as a context manager; call `close()` to finish.

    The same scenes in the same order give the same arrays (`content_sha256`); no timestamps are
    stored. The chunk cache is off: every chunk is written whole and once, so a write that fails
    (a full disk) fails at once and the file can still be closed; with the cache on, HDF5 fails at
    the flush and crashes when the file is closed.
    """

    def __init__(
        self,
        path: Path,
        compression: str = "lzf",
        with_depth: bool = False,
        params_sha256: str = "",
        scene_cameras: bool = False,
    ) -> None:
        self.path = Path(path)
        self.with_depth = with_depth
        self.scene_cameras = scene_cameras
        filters = compression_filters(compression)
        self._file = h5py.File(self.path, "w", libver="earliest", track_order=False, rdcc_nbytes=0)
        try:
            self._create_layout(filters, params_sha256)
        except BaseException:
            self.abort()
            raise

    def _create_layout(self, filters: dict, params_sha256: str) -> None:
        f = self._file
        h, w = TRAIN_HEIGHT, TRAIN_WIDTH

        def image_set(name: str, shape: tuple[int, ...], dtype: str) -> h5py.Dataset:
            return f.create_dataset(
                name,
                shape=(0, *shape),
                maxshape=(None, *shape),
                chunks=(1, *shape),
                dtype=dtype,
                track_times=False,
                **filters,
            )

        def table(name: str, shape: tuple[int, ...], dtype) -> h5py.Dataset:
            return f.create_dataset(
                name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype, chunks=(4096, *shape), track_times=False
            )

        self._frames = image_set("frames", (h, w, 3), "u1")
        self._planes = image_set("planes", (h, w), "u2")
        self._depth = image_set("depth", (h, w), "f4") if self.with_depth else None
        self._samples = table("samples", (3,), "i4")
        self._lines = table("lines", (4,), "f4")
        self._frame_names = table("frame_names", (), _STR)
        self._scene_names = table("scene_names", (), _STR)
        # The offset tables grow with the scenes too: nothing is created when the file closes.
        self._line_offsets = table("line_offsets", (), "i8")
        self._scene_offsets = table("scene_offsets", (), "i8")
        self._scene_K = table("scene_K", (3, 3), "f8") if self.scene_cameras else None
        self._scene_cameras = table("scene_cameras", (), _STR) if self.scene_cameras else None
        self._append(self._line_offsets, np.zeros(1, np.int64))
        self._append(self._scene_offsets, np.zeros(1, np.int64))
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["K"] = TRAIN_K
        f.attrs["image_size"] = np.array([w, h], dtype=np.int64)
        f.attrs["package_version"] = __version__
        f.attrs["params_sha256"] = params_sha256

    @property
    def num_frames(self) -> int:
        return self._frames.shape[0]

    @staticmethod
    def _append(dataset: h5py.Dataset, rows: np.ndarray) -> None:
        start = dataset.shape[0]
        dataset.resize(start + len(rows), axis=0)
        if len(rows):
            dataset[start:] = rows

    def add_scene(self, scene: SceneArrays) -> None:
        """Append one scene's frames, labels, lines and samples (re-indexed into this shard)."""
        m = len(scene.frame_names)
        if scene.frames.shape[0] != m or scene.planes.shape[0] != m or len(scene.lines) != m:
            raise ValueError(f"scene {scene.name}: frames, planes, lines and names disagree in count")
        if (scene.depth is not None) != self.with_depth:
            raise ValueError(f"scene {scene.name}: depth presence does not match the shard")
        base = self.num_frames
        self._append(self._frames, scene.frames)
        self._append(self._planes, scene.planes)
        if self._depth is not None:
            assert scene.depth is not None  # checked above: depth presence matches the shard
            self._append(self._depth, scene.depth)
        self._append(self._samples, scene.samples.astype(np.int32) + base)
        line_base = self._lines.shape[0]
        self._append(self._lines, np.concatenate(scene.lines) if m else np.zeros((0, 4), np.float32))
        line_counts = np.array([len(segs) for segs in scene.lines], dtype=np.int64)
        self._append(self._line_offsets, line_base + np.cumsum(line_counts))
        self._append(self._frame_names, np.array(scene.frame_names, dtype=object))
        self._append(self._scene_names, np.array([scene.name], dtype=object))
        self._append(self._scene_offsets, np.array([base + m], dtype=np.int64))
        if self._scene_K is not None:
            if scene.K is None:
                raise ValueError(f"scene {scene.name}: a shard of footage needs each scene's K")
            self._append(self._scene_K, np.asarray(scene.K, dtype=np.float64)[None])
        if self._scene_cameras is not None:
            self._append(self._scene_cameras, np.array([scene.camera_origin], dtype=object))

    def close(self) -> None:
        """Close the finished file."""
        if self._file is None:
            return
        try:
            self._file.close()
        except BaseException:
            self.abort()  # a file left to the garbage collector after a failed write crashes HDF5
            raise
        self._file = None

    def abort(self) -> None:
        """Close without finishing; the caller removes the file."""
        if self._file is not None:
            file, self._file = self._file, None
            try:
                file.close()
            except (OSError, RuntimeError):  # after a failed write; the file is removed anyway
                pass

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@dataclass
class ShardSample:
    """One training sample: the three frames, the target's planes and lines, and K (all at 320×256)."""

    target: np.ndarray  # (256, 320, 3) uint8
    source_before: np.ndarray  # (256, 320, 3) uint8
    source_after: np.ndarray  # (256, 320, 3) uint8
    planes: np.ndarray  # (256, 320) uint16, target frame, 0 = no plane
    lines: np.ndarray  # (L, 4) float32, target frame
    K: np.ndarray  # (3, 3) float64
    target_name: str
    depth: np.ndarray | None = None  # (256, 320) float32 metres of the target, if the shard has depth


def content_sha256(path: Path) -> str:
    """Hex sha256 of a shard's arrays, independent of compression and file layout.

    Over every dataset in name order (its name, dtype, shape and C-order bytes; strings as UTF-8,
    each prefixed with its length), then the CONTENT_ATTRIBUTES in that order.
    """
    digest = hashlib.sha256()

    def header(name: str, dtype: str, shape: tuple[int, ...]) -> None:
        digest.update(json.dumps([name, dtype, list(shape)]).encode() + b"\n")

    with h5py.File(path, "r") as f:
        check_shard_file(f, path)
        for name in sorted(f):
            dataset = f[name]
            strings = h5py.check_string_dtype(dataset.dtype) is not None
            header(name, "utf-8" if strings else dataset.dtype.str, dataset.shape)
            row_bytes = max(dataset.dtype.itemsize * int(np.prod(dataset.shape[1:])), 1)
            step = max(_HASH_BLOCK_BYTES // row_bytes, 1)
            for start in range(0, dataset.shape[0], step):
                if strings:
                    for text in dataset.asstr()[start : start + step]:
                        encoded = text.encode()
                        digest.update(len(encoded).to_bytes(8, "little") + encoded)
                else:
                    digest.update(np.ascontiguousarray(dataset[start : start + step]).tobytes())
        for name in CONTENT_ATTRIBUTES:
            value = np.asarray(f.attrs[name])
            header(f"attrs/{name}", value.dtype.str, value.shape)
            digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


# The layout that check_shard_file holds a shard to: per dataset its kind of values and its shape, in
# counts M (frames), N (samples), L (lines), S (scenes) and fixed sizes.
_H, _W = TRAIN_HEIGHT, TRAIN_WIDTH
_LAYOUT: dict[str, tuple[str, tuple[str | int, ...]]] = {
    "frames": ("uint8", ("M", _H, _W, 3)),
    "samples": ("int", ("N", 3)),
    "planes": ("uint16", ("M", _H, _W)),
    "lines": ("float", ("L", 4)),
    "line_offsets": ("int", ("M+1",)),
    "frame_names": ("str", ("M",)),
    "scene_names": ("str", ("S",)),
    "scene_offsets": ("int", ("S+1",)),
    "depth": ("float32", ("M", _H, _W)),
    "scene_K": ("float", ("S", 3, 3)),
    "scene_cameras": ("str", ("S",)),
}
_OPTIONAL = ("depth", "scene_K", "scene_cameras")


def _kind_matches(dataset: h5py.Dataset, kind: str) -> bool:
    dtype = dataset.dtype
    if kind == "str":
        return h5py.check_string_dtype(dtype) is not None
    if kind == "int":
        return dtype.kind in "iu"
    if kind == "float":
        return dtype.kind == "f"
    return dtype == np.dtype(kind)


def _ascending(values: np.ndarray, last: int) -> bool:
    """Whether the offsets `values` run from 0 up to `last`, never decreasing."""
    return len(values) > 0 and values[0] == 0 and values[-1] == last and bool(np.all(np.diff(values) >= 0))


def check_shard_file(f: h5py.File, path: Path) -> None:
    """Raise ShardFormatError unless `f` is a schema-1 shard at 320×256 that holds all its data itself, with
    every dataset present in the layout above (dtypes, shapes) and every index inside its table."""
    check_self_contained(f, path, ShardFormatError, "shard")
    version = np.asarray(f.attrs.get("schema_version", np.array([])))
    if version.size == 0:
        raise ShardFormatError(f"{path}: not an indoordepth shard (no schema_version attribute)")
    if version.shape != () or version.dtype.kind not in "iu" or int(version) != SCHEMA_VERSION:
        raise ShardFormatError(f"{path}: shard schema {version}, this version reads schema {SCHEMA_VERSION}")
    size = np.asarray(f.attrs.get("image_size", np.array([])))
    if size.shape != (2,) or size.dtype.kind not in "iu" or tuple(int(v) for v in size) != (_W, _H):
        raise ShardFormatError(f"{path}: image size {size.tolist()}, expected ({_W}, {_H})")
    K = np.asarray(f.attrs.get("K", np.array([])))
    if K.shape != (3, 3) or K.dtype.kind != "f" or not np.isfinite(K).all():
        raise ShardFormatError(f"{path}: attribute K is not a finite 3×3 matrix")
    for name in f:
        if not isinstance(f[name], h5py.Dataset):
            raise ShardFormatError(f"{path}: '{name}' is a group; a shard holds datasets only")
    for name in _LAYOUT:
        if name not in f and name not in _OPTIONAL:
            raise ShardFormatError(f"{path}: missing dataset '{name}'")
    m, n, lines, scenes = (
        f[name].shape[0] if f[name].shape else -1 for name in ("frames", "samples", "lines", "scene_names")
    )
    counts = {"M": m, "M+1": m + 1, "N": n, "L": lines, "S": scenes, "S+1": scenes + 1}
    for name, (kind, shape) in _LAYOUT.items():
        if name not in f:
            continue
        expected = tuple(counts[d] if isinstance(d, str) else d for d in shape)
        if f[name].shape != expected or not _kind_matches(f[name], kind):
            raise ShardFormatError(
                f"{path}: dataset '{name}' is {f[name].dtype} {f[name].shape}, expected {kind} {expected}"
            )
    samples = f["samples"][()]
    if samples.size and (samples.min() < 0 or samples.max() >= m):
        raise ShardFormatError(f"{path}: 'samples' indexes frames outside 0..{m - 1}")
    if not np.isfinite(f["lines"][()]).all():
        raise ShardFormatError(f"{path}: 'lines' holds non-finite endpoints (NaN or inf)")
    if not _ascending(f["line_offsets"][()], lines):
        raise ShardFormatError(f"{path}: 'line_offsets' do not run from 0 to the {lines} lines in order")
    if not _ascending(f["scene_offsets"][()], m):
        raise ShardFormatError(f"{path}: 'scene_offsets' do not run from 0 to the {m} frames in order")


class ShardReader:
    """Lazy reader of one shard: the HDF5 handle is opened on first access, once per process.

    Safe to hand to DataLoader workers: pickling drops the handle, and a handle inherited across
    fork is never reused (each process opens its own).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None
        self._pid: int | None = None
        self._datasets: dict[str, h5py.Dataset] = {}
        self._tables: dict[str, np.ndarray] = {}
        f = self._handle()
        self.num_samples = int(f["samples"].shape[0])
        self.num_frames = int(f["frames"].shape[0])
        self.has_depth = "depth" in f
        self.K = np.asarray(f.attrs["K"], dtype=np.float64)
        # Footage: each scene's own K, looked up through the scene of a sample's target.
        self.scene_K = np.asarray(f["scene_K"][()], dtype=np.float64) if "scene_K" in f else None
        self.scene_offsets = np.asarray(f["scene_offsets"][()], dtype=np.int64) if "scene_K" in f else None
        self.close()

    def _handle(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            try:
                self._file = h5py.File(self.path, "r")
            except OSError as err:
                raise ShardFormatError(f"{self.path}: {open_failure(err)}") from err
            self._pid = os.getpid()
            self._datasets, self._tables = {}, {}
            check_shard_file(self._file, self.path)
        return self._file

    def _dataset(self, name: str) -> h5py.Dataset:
        # h5py's name lookup costs as much as reading a row: look each dataset up once per handle.
        f = self._handle()
        if name not in self._datasets:
            self._datasets[name] = f[name]
        return self._datasets[name]

    def _table(self, name: str) -> np.ndarray:
        """A small per-frame or per-sample table (samples, line_offsets, frame_names), read whole once per handle."""
        self._handle()
        if name not in self._tables:
            self._tables[name] = self._read(name, slice(0, self._dataset(name).shape[0]))
        return self._tables[name]

    def __len__(self) -> int:
        return self.num_samples

    def sample(self, index: int) -> ShardSample:
        """Sample `index` (0 ≤ index < len(self))."""
        if not 0 <= index < self.num_samples:
            raise IndexError(f"{self.path}: sample {index} out of range 0..{self.num_samples - 1}")
        t, b, a = (int(i) for i in self._table("samples")[index])
        lo, hi = (int(i) for i in self._table("line_offsets")[t : t + 2])
        name = self._table("frame_names")[t]
        return ShardSample(
            target=self._read("frames", t),
            source_before=self._read("frames", b),
            source_after=self._read("frames", a),
            planes=self._read("planes", t),
            lines=self._read("lines", slice(lo, hi)),
            K=self.frame_K(t),
            target_name=name.decode() if isinstance(name, bytes) else str(name),
            depth=self._read("depth", t) if self.has_depth else None,
        )

    def frame_K(self, frame: int) -> np.ndarray:
        """K (3×3 at 320×256) of frame `frame`: its scene's for footage, the shard's otherwise."""
        if self.scene_K is None or self.scene_offsets is None:
            return self.K.copy()
        scene = int(np.searchsorted(self.scene_offsets, frame, side="right")) - 1
        return self.scene_K[scene].copy()

    def _read(self, name: str, rows: int | slice) -> np.ndarray:
        """Rows of one dataset; a chunk that does not decode → ShardFormatError naming shard, dataset and rows."""
        try:
            return self._dataset(name)[rows]
        except OSError as err:
            where = rows if isinstance(rows, int) else f"{rows.start}:{rows.stop}"
            reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise ShardFormatError(
                f"{self.path}: dataset '{name}' [{where}] does not decode ({reason}); the file "
                "is damaged: check it with indoor-prep verify and rebuild"
            ) from err

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None
        self._pid = None
        self._datasets, self._tables = {}, {}

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_file"] = None
        state["_pid"] = None
        state["_datasets"], state["_tables"] = {}, {}
        return state

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: h5py may already be gone
            pass
