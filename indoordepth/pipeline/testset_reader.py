"""Reading an evaluation test set that `testset_builders` wrote (`OUT.h5` and its manifest `OUT.json`;
the layout is in that module's docstring and docs/evaluation.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from indoordepth.camera import RAW_HEIGHT, RAW_WIDTH, intrinsics_matrix
from indoordepth.errors import IndoorDepthError
from indoordepth.hdf5_checks import check_self_contained, open_failure
from indoordepth.provenance import sha256_file

FORMAT = "indoordepth-testset"
SCHEMA_VERSION = 1
PROTOCOL_NAMES = ("nyu", "scannet", "sequence")
# Every test set is stored at the Kinect / ScanNet depth resolution.
FRAME_SHAPE = (RAW_HEIGHT, RAW_WIDTH)  # (H, W)


class TestSetError(IndoorDepthError):
    """An input or test-set file that is missing, malformed or inconsistent (message names it)."""

    __test__ = False  # the name starts with "Test": keep pytest from collecting it


def manifest_path(out: Path) -> Path:
    """The manifest of a test set: `OUT.h5` → `OUT.json`."""
    return Path(out).with_suffix(".json")


class TestSet:
    """A test set written by `build_*_testset`, read lazily (the HDF5 opens on first data access).

    Attributes: path, protocol ('nyu' | 'scannet' | 'sequence'), intrinsics (3×3 float64 at
    640×480: the set's one K; a sequence set's first image's), image_K ((N, 3, 3) float64, each
    image's own K at 640×480, or None where the set has one K: NYU, ScanNet), names (list[str]),
    indices ((N,) int64). `images`/`depths` are the h5py datasets (N, 480, 640, 3) uint8 and
    (N, 480, 640) float32 metres; `image(i)`/`depth(i)` read one, `image_intrinsics(i)` its K.
    """

    __test__ = False  # the name starts with "Test": keep pytest from collecting it

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None
        if self.path.is_dir():
            raise TestSetError(
                f"{self.path}: a folder, not a test set; give the OUT.h5 file that indoor-prep build-testset wrote"
            )
        if not self.path.is_file():
            raise TestSetError(f"{self.path}: file not found")
        try:
            f = h5py.File(self.path, "r")
        except OSError as err:
            raise TestSetError(f"{self.path}: {open_failure(err)}") from None
        with f:
            self._check(f)
            self.protocol = str(f.attrs["protocol"])
            fx, fy, cx, cy = (float(v) for v in f.attrs["intrinsics"])
            self.intrinsics = intrinsics_matrix(fx, fy, cx, cy)
            self.names = [n.decode("utf-8", "backslashreplace") for n in f["names"][()]]
            self._check_names()
            self.indices = np.asarray(f["indices"][()], dtype=np.int64)
            self.image_K = np.asarray(f["K"][()], dtype=np.float64) if "K" in f else None

    def _check(self, f: h5py.File) -> None:
        check_self_contained(f, self.path, TestSetError, "test set")
        if f.attrs.get("format") != FORMAT:
            raise TestSetError(f"{self.path}: not an {FORMAT} file (format attribute {f.attrs.get('format')!r})")
        version = f.attrs.get("schema_version")
        if version != SCHEMA_VERSION:
            raise TestSetError(f"{self.path}: schema version {version}, this package reads {SCHEMA_VERSION}")
        if f.attrs.get("protocol") not in PROTOCOL_NAMES:
            raise TestSetError(f"{self.path}: protocol attribute {f.attrs.get('protocol')!r} not in {PROTOCOL_NAMES}")
        missing = [k for k in ("images", "depths", "indices", "names") if k not in f]
        if missing:
            raise TestSetError(f"{self.path}: missing dataset(s) {', '.join(missing)}")
        groups = [k for k in f if not isinstance(f[k], h5py.Dataset)]
        if groups:
            raise TestSetError(f"{self.path}: '{groups[0]}' is a group; a test set holds datasets only")
        n = f["images"].shape[0] if f["images"].shape else -1
        if n == 0:
            raise TestSetError(f"{self.path}: holds no image")
        expected = {"images": (n, *FRAME_SHAPE, 3), "depths": (n, *FRAME_SHAPE), "indices": (n,), "names": (n,)}
        if "K" in f:
            expected["K"] = (n, 3, 3)
        for key, shape in expected.items():
            if f[key].shape != shape:
                raise TestSetError(f"{self.path}: '{key}' has shape {f[key].shape}, expected {shape}")
        kinds = {"images": "uint8", "depths": "float (metres)", "indices": "integer", "K": "float"}
        for key, ok in (
            ("images", f["images"].dtype == np.uint8),
            ("depths", f["depths"].dtype.kind == "f"),
            ("indices", f["indices"].dtype.kind in "iu"),
            ("K", "K" not in f or f["K"].dtype.kind == "f"),
        ):
            if not ok:
                raise TestSetError(f"{self.path}: '{key}' holds {f[key].dtype} values, expected {kinds[key]}")
        if h5py.check_string_dtype(f["names"].dtype) is None:
            raise TestSetError(f"{self.path}: 'names' holds {f['names'].dtype} values, not the images' names (strings)")
        if "K" in f and not np.isfinite(f["K"][()]).all():
            raise TestSetError(f"{self.path}: 'K' holds non-finite intrinsics (NaN or inf)")
        intrinsics = np.asarray(f.attrs.get("intrinsics", np.array([])))
        if intrinsics.shape != (4,) or intrinsics.dtype.kind not in "iuf" or not np.isfinite(intrinsics).all():
            raise TestSetError(f"{self.path}: attribute 'intrinsics' is not four finite numbers (fx, fy, cx, cy)")

    def _check_names(self) -> None:
        """Every image has a name of its own: the per-image CSV and the vis/ and ply/ files are named by it."""
        empty = [i for i, name in enumerate(self.names) if not name.strip()]
        if empty:
            raise TestSetError(
                f"{self.path}: {len(empty)} image(s) without a name in 'names' (the first: image {empty[0]}); "
                "rebuild the test set with indoor-prep build-testset"
            )
        first: dict[str, int] = {}
        for i, name in enumerate(self.names):
            if name in first:
                raise TestSetError(
                    f"{self.path}: images {first[name]} and {i} have the same name {name!r} in 'names'; "
                    "rebuild the test set with indoor-prep build-testset"
                )
            first[name] = i

    def _h5(self) -> h5py.File:
        if self._file is None:
            f = h5py.File(self.path, "r")
            try:
                check_self_contained(f, self.path, TestSetError, "test set")
            except TestSetError:
                f.close()
                raise
            self._file = f
        return self._file

    def __len__(self) -> int:
        return len(self.names)

    @property
    def images(self) -> h5py.Dataset:
        """(N, 480, 640, 3) uint8 RGB, read on slicing."""
        return self._h5()["images"]

    @property
    def depths(self) -> h5py.Dataset:
        """(N, 480, 640) float32 metres, 0 = no depth, read on slicing."""
        return self._h5()["depths"]

    def image(self, i: int) -> np.ndarray:
        """(480, 640, 3) uint8 RGB of image i (0-based)."""
        return self.images[i]

    def depth(self, i: int) -> np.ndarray:
        """(480, 640) float32 ground truth of image i in metres, 0 = no depth."""
        return self.depths[i]

    def image_intrinsics(self, i: int) -> np.ndarray:
        """3×3 float64 K of image i at 640×480: its own where the set stores one per image, else the set's."""
        return self.image_K[i] if self.image_K is not None else self.intrinsics

    @property
    def manifest(self) -> dict[str, Any] | None:
        """The `OUT.json` written with the file, or None if there is none."""
        path = manifest_path(self.path)
        if not path.is_file():
            return None
        try:
            manifest = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise TestSetError(f"{path}: unreadable manifest ({err})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise TestSetError(f"{path}: not an {FORMAT} manifest")
        return manifest

    def verify(self) -> dict[str, Any] | None:
        """The manifest, after re-hashing the file against it (TestSetError on a mismatch); None without one."""
        manifest = self.manifest
        if manifest is None:
            return None
        size = self.path.stat().st_size
        digest = sha256_file(self.path) if size == manifest.get("bytes") else None
        if digest != manifest.get("sha256"):
            found = f"sha256 {digest[:12]}…" if digest else f"{size} bytes"
            recorded = f"sha256 {str(manifest.get('sha256'))[:12]}…" if digest else f"{manifest.get('bytes')} bytes"
            raise TestSetError(
                f"{self.path}: {found}, its manifest {manifest_path(self.path)} says {recorded}: the "
                "file changed after build-testset (rebuild it)"
            )
        return manifest

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TestSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
