"""A command's options generated from config fields' `Option` metadata (indoordepth/options.py), and
the values of a `--config FILE` for them.

A command names its config sections (section name → dataclass); every field of theirs that holds a
value (not another section) is one option, spelled by its `Option`. Every option defaults to None
("not given"), so that a config file (or a resumed run's own config) stays in force for what the
command line leaves out; --help shows the field's default instead.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError
from indoordepth.options import (
    Option,
    field_option,
    file_relative_paths,
    flag_of,
    flat_config,
    read_config_mapping,
    section_fields,
    yaml_boolean_hint,
)

Sections = Mapping[str, type]
# Field name → (section name, dataclass field).
Fields = dict[str, tuple[str, dataclasses.Field]]


class ConfigFileError(IndoorDepthError):
    """A --config file that cannot be used: unreadable, not YAML or JSON, an unknown key or a bad value."""


def _list_of(item: Callable[[str], Any]) -> Callable[[str], tuple[Any, ...]]:
    def parse(text: str) -> tuple[Any, ...]:
        try:
            return tuple(item(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {item.__name__} values, got {text!r}") from None

    return parse


def _checked(parse: Callable[[str], Any], metavar: str | None) -> Callable[[str], Any]:
    def checked(text: str) -> Any:
        try:
            return parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {metavar or 'a value'}, got {text!r}") from None

    return checked


def _required(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _default_text(f: dataclasses.Field, spec: Option) -> str:
    if spec.default_text is not None:
        return spec.default_text
    factory = f.default_factory  # a field has a default or a default factory, never both
    value = f.default if factory is dataclasses.MISSING else factory()
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) or "none"
    return "none" if value is None else str(value)


_SCALARS: dict[str, Callable[[str], Any]] = {"int": int, "float": float, "str": str, "Path": Path}


def _kind(f: dataclasses.Field) -> str:
    return str(f.type).removesuffix(" | None")


def _argument(f: dataclasses.Field, spec: Option) -> tuple[list[str], dict[str, Any]]:
    """The add_argument call of field `f`: its flags and keywords."""
    kind = _kind(f)
    required = _required(f)
    shown = required or "default" in spec.help
    help_ = spec.help if shown else f"{spec.help} (default: {_default_text(f, spec)})"
    kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": help_}
    if required:
        kwargs["required"] = True
    if kind == "bool":
        return [flag_of(f)], {**kwargs, "action": "store_false" if f.default else "store_true", "help": spec.help}
    if spec.argtype is not None:
        kwargs.update(type=spec.argtype, metavar=spec.metavar, choices=spec.choices)
    elif kind == "tuple[str, ...]":
        kwargs.update(nargs="+", metavar=spec.metavar)
    elif kind.startswith("tuple["):
        kwargs.update(type=_list_of({"int": int, "float": float}[kind[6:].split(",")[0]]), metavar=spec.metavar)
    else:
        parse = spec.parse or _SCALARS[kind]
        kwargs.update(
            type=_checked(parse, spec.metavar) if spec.parse else parse, metavar=spec.metavar, choices=spec.choices
        )
    if spec.const is not None:
        kwargs.update(nargs="?", const=spec.const)
    return [flag_of(f)], kwargs


def add_section_options(
    parser: argparse.ArgumentParser, sections: Sections, titles: Mapping[str, str] | None = None
) -> Fields:
    """One option per value field of `sections` (in an argument group per section where `titles`
    names them), and each field's shortcuts; the fields, checked unique (`section_fields`)."""
    fields = section_fields(sections)
    for name, (section, f) in fields.items():
        spec = field_option(f)
        if spec is None or spec.flag == "":
            continue
        if spec.flag is not None and not spec.flag.startswith("-"):  # a positional, e.g. SHARD_DIR...
            parser.add_argument(name, nargs="*", metavar=spec.flag, help=spec.help)
            continue
        group: Any = parser
        if titles is not None:
            group = next((g for g in parser._action_groups if g.title == titles[section]), None)
            group = group or parser.add_argument_group(titles[section])
        flags, kwargs = _argument(f, spec)
        group.add_argument(*flags, **kwargs)
        for flag, value, help_ in spec.shortcuts:
            group.add_argument(flag, dest=name, action="store_const", const=value, help=help_)
    return fields


def given_values(args: argparse.Namespace, fields: Fields) -> dict[str, Any]:
    """The fields given on the command line, flat (a positional given no value is not given)."""
    values: dict[str, Any] = {}
    for name, (_, f) in fields.items():
        value = getattr(args, name, None)
        if value is None or value == []:
            continue
        spec = field_option(f)
        if spec is not None and spec.sets:
            values.update(zip(spec.sets, value, strict=True))
        else:
            values[name] = tuple(value) if isinstance(value, list) else value
    return values


def section_values(values: Mapping[str, Any], fields: Fields) -> dict[str, dict[str, Any]]:
    """Flat `field: value` pairs grouped by their section."""
    grouped: dict[str, dict[str, Any]] = {section: {} for section, _ in fields.values()}
    for name, value in values.items():
        grouped[fields[name][0]][name] = value
    return grouped


def read_options_file(path: Path, sections: Sections, fields: Fields) -> dict[str, Any]:
    """The flat values of a YAML or JSON file (flat `field: value`, or nested by section: `flat_config`),
    each read as its field's option reads its text (so checked as on the command line), relative paths
    from the file's folder (`file_relative_paths`); ConfigFileError in one line naming the file."""
    flat = flat_config(read_config_mapping(Path(path), ConfigFileError), sections, fields, path, ConfigFileError)
    values = {}
    for name, value in flat.items():
        try:
            parsed = _file_value(fields[name][1], value)
        except (ValueError, TypeError, argparse.ArgumentTypeError) as err:
            raise ConfigFileError(f"{path}: {err}") from None
        values[name] = file_relative_paths(name, fields[name][1], parsed, path, ConfigFileError)
    return values


_KIND_WORDS = {"int": "an integer", "float": "a number", "str": "a text", "Path": "a path"}


def _kind_words(kind: str) -> str:
    if kind.startswith("tuple["):
        return f"a list of {_KIND_WORDS.get(kind[6:].split(',')[0], 'value')[2:]}s"
    return _KIND_WORDS.get(kind, "a value")


def _file_value(f: dataclasses.Field, value: Any) -> Any:
    """A file's `value` for field `f`: a bool as a bool, None where the field may be None, anything
    else read as the field's option reads its text (so checked as on the command line)."""
    kind = _kind(f)
    if value is None and str(f.type).endswith(" | None"):
        return None
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{f.name} must be true or false, got {value!r}")
        return value
    if isinstance(value, (dict, bool)) or value is None:
        raise ValueError(f"{f.name} needs {_kind_words(kind)}, got {value!r}{yaml_boolean_hint(value, kind)}")
    spec = field_option(f) or Option(help="")
    if isinstance(value, list) and not kind.startswith("tuple["):
        raise ValueError(f"{f.name} takes one value, not a list; got {value!r}")
    if isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value):
        raise ValueError(f"{f.name} needs {_kind_words(kind)}, got {value!r}")
    text = ",".join(str(v) for v in value) if isinstance(value, list) else str(value)
    _, kwargs = _argument(f, spec)
    parse = kwargs.get("type", str)
    try:
        parsed = parse(text)
    except ValueError:  # Python's words (int(): "invalid literal …"): the option's instead
        custom = spec.metavar and (spec.parse or spec.argtype or kind not in _KIND_WORDS)
        what = spec.metavar if custom else _kind_words(kind)
        raise ValueError(f"{f.name} must be {what}, got {value!r}") from None
    except argparse.ArgumentTypeError as err:
        raise ValueError(f"{f.name}: {err}") from None
    choices = kwargs.get("choices")
    if choices is not None and parsed not in choices:
        raise ValueError(f"{f.name} must be one of {tuple(choices)}, got {parsed!r}")
    return parsed
