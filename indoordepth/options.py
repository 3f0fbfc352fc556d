"""Configuration fields that describe their own command-line option: flag, help and choices, once.

A config dataclass declares each knob with `option(...)`; the commands generate their argparse
options from that metadata (`indoordepth/cli/config_options.py`), so a knob, its default, its
choices and its help live in one line of the module that owns the knob.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

MISSING: Any = dataclasses.MISSING


@dataclass(frozen=True)
class Option:
    """How a config field is spelled on the command line.

    flag: the option ("--lr"), None for the field's own name ("--" + name with dashes; "--no-…"
    for a boolean whose default is True); "" for a field with no option of its own (set through
    another's `sets`). parse: text → value (defaults to the field's type). sets: the fields a
    parsed tuple fills (e.g. --image-size WxH fills image_width, image_height). const: the value of
    the flag given alone (nargs "?"). shortcuts: extra flags that set the field to a value.
    """

    help: str
    flag: str | None = None
    choices: Sequence[Any] | None = None
    metavar: str | None = None
    parse: Callable[[str], Any] | None = None
    argtype: Callable[[str], Any] | None = None
    sets: tuple[str, ...] = ()
    const: Any = None
    default_text: str | None = None
    shortcuts: tuple[tuple[str, Any, str], ...] = ()


def option(default: Any = MISSING, *, help: str, factory: Callable[[], Any] | None = None, **spelling: Any) -> Any:
    """A dataclass field with its command-line `Option` (see `Option` for the keywords)."""
    metadata = {"option": Option(help=help, **spelling)}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def field_option(f: dataclasses.Field) -> Option | None:
    """The `Option` of a dataclass field, None for a field declared without one."""
    return f.metadata.get("option")


def flag_of(f: dataclasses.Field) -> str:
    """The command-line spelling of field `f` (its own flag, or the one that sets it)."""
    spec = field_option(f)
    if spec is not None and spec.flag:
        return spec.flag
    dashed = f.name.replace("_", "-")
    return f"--no-{dashed}" if f.default is True else f"--{dashed}"


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value
