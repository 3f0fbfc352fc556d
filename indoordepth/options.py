"""Configuration fields that describe their own command-line option: flag, help and choices, once.

A config dataclass declares each knob with `option(...)`; the commands generate their argparse
options from that metadata (`indoordepth/cli/config_options.py`), so a knob, its default, its
choices and its help live in one line of the module that owns the knob.
"""

from __future__ import annotations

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
    resumable: the option may change when a run is resumed. path: its value names files or folders
    (recorded absolute). networks: the networks whose weights' meaning it decides ("depth_net",
    "pose_net"): a weights file's value and the run's must agree.
    """

    help: str
    flag: str | None = None
    choices: Sequence[Any] | None = None
    metavar: str | None = None
    parse: Callable[[str], Any] | None = None
    sets: tuple[str, ...] = ()
    const: Any = None
    default_text: str | None = None
    shortcuts: tuple[tuple[str, Any, str], ...] = ()
    resumable: bool = False
    path: bool = False
    networks: tuple[str, ...] = ()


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


def fields_by_name(sections: dict[str, type]) -> dict[str, tuple[str, dataclasses.Field]]:
    """Field name → (section, field) over config dataclasses that share one flag namespace;
    ValueError when two sections declare the same name (one flag could not set both)."""
    fields: dict[str, tuple[str, dataclasses.Field]] = {}
    for section, cls in sections.items():
        for f in dataclasses.fields(cls):
            if f.name in fields:
                raise ValueError(f"config field {f.name!r} is declared in both {fields[f.name][0]} and {section}")
            fields[f.name] = (section, f)
    return fields
