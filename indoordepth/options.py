"""Configuration fields that describe their own command-line option: flag, help and choices, once.

A config dataclass declares each knob with `option(...)`; the commands generate their argparse
options from that metadata (`indoordepth/cli/config_options.py`), so a knob, its default, its
choices and its help live in one line of the module that owns the knob.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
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
    argtype: Callable[[str], Any] | None = None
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


def _holds_section(f: dataclasses.Field) -> bool:
    factory = f.default_factory
    return factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory)


def section_fields(sections: Mapping[str, type]) -> dict[str, tuple[str, dataclasses.Field]]:
    """Field name → (section name, field) over the value fields of `sections` (not those holding a
    section); ValueError if two sections share a name, since their options share one command line
    (and one flat config file)."""
    fields: dict[str, tuple[str, dataclasses.Field]] = {}
    for section, cls in sections.items():
        for f in dataclasses.fields(cls):
            if _holds_section(f):
                continue
            if f.name in fields:
                raise ValueError(
                    f"config field {f.name!r} is in both section {fields[f.name][0]!r} and {section!r}; "
                    "sections that share one command line need unique field names"
                )
            fields[f.name] = (section, f)
    return fields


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


def read_config_mapping(path: Path, error: Callable[[str], Exception]) -> dict[str, Any]:
    """The mapping a YAML (.yaml, .yml) or JSON config file holds; `error(message)` raised, the
    message one line naming the file, when it is unreadable, not UTF-8, invalid or not a mapping."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")  # a byte-order mark, as some editors write, is no text
    except OSError as err:
        raise error(f"{path}: cannot read config ({err.strerror or err})") from err
    except UnicodeDecodeError as err:
        raise error(
            f"{path}: not a UTF-8 text file ({err.reason} at byte {err.start}); a config is YAML or JSON text"
        ) from None
    is_yaml = Path(path).suffix in (".yaml", ".yml")
    if is_yaml:
        try:
            import yaml
        except ImportError:
            raise error(
                f"{path}: reading YAML needs PyYAML, which is not installed (pip install pyyaml), "
                "or give the config as JSON"
            ) from None
    try:
        values = (yaml.safe_load(text) or {}) if is_yaml else json.loads(text)
    except Exception as err:  # yaml.YAMLError or json.JSONDecodeError: both are the file's mistakes
        raise error(f"{path}: not valid {'YAML' if is_yaml else 'JSON'} ({err})") from err
    if not isinstance(values, dict):
        raise error(f"{path}: a config file must hold a mapping of option: value")
    return values
