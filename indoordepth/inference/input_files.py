"""`indoor-predict`'s inputs: image files, folders of them and videos found, their output names checked, decoded.

Any file name works, valid UTF-8 or not. Two inputs whose outputs would have the same name are
refused before anything is decoded (`check_output_names`); an input that cannot be decoded, or is
cut short, is skipped and reported while iterating (`Inputs`).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from indoordepth.errors import IndoorDepthError
from indoordepth.pictures import ImageFileError, read_image_file

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".webm")


class InputError(IndoorDepthError):
    """An input path that is missing, of an unsupported type, or that cannot be decoded (names it)."""


def read_image(path: Path) -> np.ndarray:
    """An image file → (H, W, 3) uint8 RGB (grey and 16-bit images converted, alpha dropped).

    Any file name works; a file cut short is refused as damaged, never decoded in part
    (`pictures.read_image_file`).
    """
    try:
        return cv2.cvtColor(read_image_file(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    except ImageFileError as err:
        raise InputError(str(err)) from None


@contextmanager
def opencv_path(path: Path) -> Iterator[str]:
    """`path` as a string OpenCV can open: itself, or, for a name that is not valid UTF-8 (which OpenCV
    cannot convert: cv2.VideoCapture crashes on it), a link to it with a plain name in a temporary folder."""
    text = str(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        with tempfile.TemporaryDirectory(prefix="indoordepth-") as folder:
            link = Path(folder) / f"input{path.suffix}"  # an accepted (ASCII) video suffix, see _kind
            link.symlink_to(path.absolute())
            yield str(link)
        return
    yield text


def iter_video(path: Path, every: int = 1) -> Iterator[tuple[str, np.ndarray]]:
    """Frames 0, every, 2·every, … of a video as (`<stem>_<frame:06d>`, (H, W, 3) uint8 RGB)."""
    with opencv_path(path) as name:
        capture = cv2.VideoCapture(name)
        try:
            if not capture.isOpened():
                raise InputError(f"{path}: cannot open the video")
            index = 0
            yielded = 0
            while True:
                ok, bgr = capture.read()
                if not ok:
                    break
                if index % every == 0:
                    yield f"{path.stem}_{index:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                    yielded += 1
                index += 1
            if yielded == 0:
                raise InputError(f"{path}: no frame could be decoded from the video")
        finally:
            capture.release()


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return "image"
    if suffix in VIDEO_SUFFIXES:
        return "video"
    raise InputError(
        f"{path}: unsupported input type {path.suffix or '(no suffix)'!r} "
        f"(images: {' '.join(IMAGE_SUFFIXES)}; videos: {' '.join(VIDEO_SUFFIXES)}; or a folder)"
    )


def collect_inputs(paths: Sequence[Path]) -> list[tuple[Path, str]]:
    """Expand the command-line inputs into (file, 'image' | 'video'), in order; folders → their images, sorted.

    Raises InputError naming the path for a missing path, an unsupported file or a folder without
    images (`check_output_names` checks that the outputs do not collide).
    """
    if not paths:
        raise InputError("no input given")
    files: list[tuple[Path, str]] = []
    for path in map(Path, paths):
        if path.is_dir():
            # A broken link named like an image is listed (then skipped as unreadable), not passed over.
            images = sorted(p for p in path.iterdir() if not p.is_dir() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not images:
                raise InputError(f"{path}: folder holds no {'/'.join(IMAGE_SUFFIXES)} image")
            files.extend((p, "image") for p in images)
        elif path.exists():
            files.append((path, _kind(path)))
        else:
            raise InputError(f"{path}: no such file or folder")
    return files


def _collision(later: Path | str, earlier: Path | str, name: str) -> InputError:
    return InputError(
        f"{later} and {earlier} have the same output name {name!r}: their outputs would overwrite "
        "each other (rename one)"
    )


def _frame_named(name: str, videos: dict[str, Path], every: int) -> tuple[Path, int] | None:
    """(video, frame index) of the frame of `videos` (by stem) that `iter_video` would name `name`, if any."""
    stem, _, digits = name.rpartition("_")
    if stem not in videos or not digits.isdecimal() or f"{int(digits):06d}" != digits or int(digits) % every:
        return None
    return videos[stem], int(digits)


def check_output_names(files: Sequence[tuple[Path, str]], every: int = 1) -> None:
    """InputError naming two inputs of `files` (from collect_inputs) whose outputs would have the same name.

    An image writes `<stem>_depth.png`, …, the frames of a video `<stem>_<frame:06d>_depth.png`, …
    (`iter_video`, every `every`-th frame). Two images, or two videos, of the same stem collide
    (`a.png` and `a.jpg`), and so does an image named like a frame that a video writes
    (`clip_000000.png` and `clip.avi`), whether or not the video is that long: its length is known
    only once it is decoded. Frame names of videos with different stems never coincide (the part
    after the last `_` holds only digits).
    """
    seen: dict[str, dict[str, Path]] = {"image": {}, "video": {}}
    for file, kind in files:
        earlier = seen[kind].get(file.stem)
        if earlier is not None:
            raise _collision(file, earlier, file.stem if kind == "image" else f"{file.stem}_<frame>")
        seen[kind][file.stem] = file
    for stem, image in seen["image"].items():
        frame = _frame_named(stem, seen["video"], every)
        if frame is not None:
            raise _collision(image, f"frame {frame[1]} of {frame[0]}", stem)


@dataclass
class Inputs:
    """The decoded inputs: iterating gives (output name, (H, W, 3) uint8 RGB) in order.

    An image or video that cannot be decoded is skipped; its one-line reason is added to
    `skipped` and iteration goes on with the next input.
    """

    files: list[tuple[Path, str]]  # (file, 'image' | 'video'), from collect_inputs
    every: int = 1
    skipped: list[str] = field(default_factory=list)

    @property
    def total(self) -> int | None:
        """Images and video frames to expect (a video that does not open counts none), or None where a
        video does not say how many frames it has."""
        count = 0
        for path, kind in self.files:
            if kind == "image":
                count += 1
                continue
            with opencv_path(path) as name:
                capture = cv2.VideoCapture(name)
                opened = capture.isOpened()
                frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if opened else 0
                capture.release()
            if opened and frames <= 0:
                return None
            count += math.ceil(frames / self.every)
        return count

    def __iter__(self) -> Iterator[tuple[str, np.ndarray]]:
        for path, kind in self.files:
            try:
                if kind == "image":
                    yield path.stem, read_image(path)
                else:
                    yield from iter_video(path, self.every)
            except InputError as err:
                self.skipped.append(str(err))


def iter_inputs(paths: Sequence[Path], every: int = 1) -> Inputs:
    """Every image and every `every`-th video frame of `paths`, in order (`Inputs`).

    Images are named by their stem, video frames `<video stem>_<frame:06d>`. The paths and their
    output names are checked (`collect_inputs`, `check_output_names`) when this is called, before
    anything is decoded; an input that does not decode is skipped while iterating and listed in
    `.skipped`, naming the file.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    files = collect_inputs(paths)
    check_output_names(files, every)
    return Inputs(files, every)
