"""Scene lists: reading the committed split files and matching raw scene folders against them."""

from __future__ import annotations

import re
from pathlib import Path

from indoordepth.errors import IndoorDepthError

# The committed lists live at the top of the source tree (data_manifests/).
DATA_MANIFESTS = Path(__file__).resolve().parents[2] / "data_manifests"
NYU_TEST_RAW_RGB = DATA_MANIFESTS / "nyu_test_654_raw_rgb.txt"

_SUBCAPTURE = re.compile(r"^(.*\d)[a-z]$")


class SplitFileError(IndoorDepthError):
    """A scene list that cannot be read."""


def list_entries(path: Path, error: type[IndoorDepthError], what: str) -> list[tuple[int, str]]:
    """(line number, entry) of a UTF-8 text list file (with or without a byte-order mark), blank lines and
    `#` comments skipped; `error` names the file when it cannot be read or is not text (`what`: e.g.
    "scene list")."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")  # a byte-order mark, as some editors write, is no entry
    except OSError as err:
        raise error(f"{path}: cannot read {what} ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (a {what} holds one entry per line)") from None
    lines = ((number, line.split("#", 1)[0].strip()) for number, line in enumerate(text.splitlines(), start=1))
    return [(number, entry) for number, entry in lines if entry]


def read_scene_list(path: Path) -> set[str]:
    """Scene names of a list file: one entry per line, `scene` or `scene/<file>`; `#` comments.

    The 654-test list names raw frames (`kitchen_0004/r-….ppm`): their scenes are taken.
    """
    names = {entry.split("/", 1)[0] for _, entry in list_entries(path, SplitFileError, "scene list")}
    if not names:
        raise SplitFileError(f"{path}: scene list is empty")
    return names


def scene_matches(scene: str, names: set[str]) -> bool:
    """Whether a raw scene folder is named by a list.

    An entry names its folder and that folder's sub-captures: `basement_0001` matches
    `basement_0001` and `basement_0001a`, `…b`; `basement_0001a` matches only itself.
    """
    if scene in names:
        return True
    base = _SUBCAPTURE.match(scene)
    return base is not None and base.group(1) in names
