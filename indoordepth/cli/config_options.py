"""Every command's options generated from options dataclasses' `Option` metadata (indoordepth/options.py),
and the values of the `--config FILE` every command takes.

A command names its sections (section name → dataclass); every field of theirs that holds a value
(not another section) is one option or positional, spelled by its `Option`. Every option defaults to
None ("not given"), so that a config file (or a resumed run's own config) stays in force for what the
command line leaves out; --help shows the field's default instead.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from indoordepth.cli.args import OneLineParser
from indoordepth.errors import IndoorDepthError
from indoordepth.options import Option, field_kind, field_option, flag_of, option, read_options_file, section_fields

Sections = Mapping[str, type]
T = TypeVar("T")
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


def _help(f: dataclasses.Field, spec: Option, defaults_in_help: bool) -> str:
    """The option's help, with its default unless it is required, says it, or shows none."""
    if not defaults_in_help or _required(f) or "default" in spec.help or spec.default_text == "":
        return spec.help
    return f"{spec.help} (default: {_default_text(f, spec)})"


def _named(spec: Option) -> bool:
    """Whether the option is spelled with dashes (not a positional)."""
    return spec.flag is None or spec.flag.startswith("-")


def _positional(f: dataclasses.Field, spec: Option) -> tuple[list[str], dict[str, Any]]:
    """The add_argument call of a positional field (`Option.flag` its metavar): one value, or a list."""
    kind = field_kind(f)
    kwargs: dict[str, Any] = {"metavar": spec.flag, "help": spec.help or None}
    if kind.startswith("tuple["):
        item = kind[6:].split(",")[0]
        kwargs["nargs"] = "+" if _required(f) else "*"
        if item != "str":
            kwargs["type"] = _SCALARS[item]
    else:
        kwargs["type"] = spec.argtype or spec.parse or _SCALARS[kind]
    return [f.name], kwargs


def _argument(f: dataclasses.Field, spec: Option, defaults_in_help: bool = True) -> tuple[list[str], dict[str, Any]]:
    """The add_argument call of field `f`: its flags and keywords."""
    if not _named(spec):
        return _positional(f, spec)
    kind = field_kind(f)
    flags = [flag_of(f), *spec.aliases]
    kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": _help(f, spec, defaults_in_help)}
    if _required(f):
        kwargs["required"] = True
    if kind == "bool":
        return flags, {**kwargs, "action": "store_false" if f.default else "store_true", "help": spec.help}
    if spec.argtype is not None:
        kwargs.update(type=spec.argtype, metavar=spec.metavar, choices=spec.choices)
    elif kind == "tuple[str, ...]":
        kwargs.update(nargs="+", metavar=spec.metavar)
    elif kind == "tuple[Path, ...]":
        kwargs.update(nargs="+", type=Path, metavar=spec.metavar)
    elif kind.startswith("tuple["):
        kwargs.update(type=_list_of({"int": int, "float": float}[kind[6:].split(",")[0]]), metavar=spec.metavar)
    else:
        parse = spec.parse or _SCALARS[kind]
        kwargs.update(
            type=_checked(parse, spec.metavar) if spec.parse else parse, metavar=spec.metavar, choices=spec.choices
        )
    if spec.const is not None:
        kwargs.update(nargs="?", const=spec.const)
    return flags, kwargs


@dataclass(frozen=True)
class ConfigFile:
    """The --config FILE of a command whose own options declare none."""

    config: Path | None = option(
        None,
        metavar="FILE",
        help="options file (YAML or JSON) whose values the command-line options override",
        default_text="",
    )


def _add(group: Any, f: dataclasses.Field, spec: Option, defaults_in_help: bool) -> None:
    """Field `f`'s option and its shortcuts on `group`, each action marked with the field it comes from."""
    flags, kwargs = _argument(f, spec, defaults_in_help)
    group.add_argument(*flags, **kwargs).option_field = f
    for flag, value, help_ in spec.shortcuts:
        group.add_argument(flag, dest=f.name, action="store_const", const=value, help=help_).option_field = f


def add_section_options(
    parser: argparse.ArgumentParser,
    sections: Sections,
    titles: Mapping[str, str] | None = None,
    defaults_in_help: bool = True,
) -> Fields:
    """One option per value field of `sections` (in an argument group per section that `titles`
    names), each field's shortcuts, and --config FILE first unless a section declares its own; the
    fields, checked unique (`section_fields`). Every action is marked with its field (`option_field`)."""
    fields = section_fields(sections)
    if "config" not in fields:
        (f,) = dataclasses.fields(ConfigFile)
        _add(parser, f, _spec(f), defaults_in_help)
    for section, f in fields.values():
        spec = field_option(f)
        if spec is None or spec.flag == "":
            continue
        group: Any = parser
        title = (titles or {}).get(section)
        if title is not None and _named(spec):  # positionals stay with the parser's own
            group = next((g for g in parser._action_groups if g.title == title), None)
            group = group or parser.add_argument_group(title)
        _add(group, f, spec, defaults_in_help)
    return fields


def options_parser(prog: str, description: str | None, sections: Sections, **kwargs: Any) -> argparse.ArgumentParser:
    """A command's parser (`OneLineParser`, `kwargs` its other arguments) with one option per field of
    `sections` (`add_section_options`)."""
    parser = OneLineParser(prog=prog, description=description, **kwargs)
    add_section_options(parser, sections)
    return parser


def _spec(f: dataclasses.Field) -> Option:
    spec = field_option(f)
    assert spec is not None, f"field {f.name} has no option()"
    return spec


def section_options(args: argparse.Namespace, sections: Sections) -> dict[str, dict[str, Any]]:
    """The values of `sections`' fields by section: the --config file's, then those given on the
    command line over them (`options_values`)."""
    return options_values(args.config, given_values(args, section_fields(sections)), sections)


def options_values(config: Path | None, given: Mapping[str, Any], sections: Sections) -> dict[str, dict[str, Any]]:
    """The values of `sections`' fields by section: those of the file `config` (`read_options_file`,
    any field but config itself), then the flat `given` over them."""
    fields = section_fields(sections)
    in_file = {name: field for name, field in fields.items() if name != "config"}
    values = read_options_file(config, sections, in_file, ConfigFileError) if config is not None else {}
    values.update(given)
    return section_values(values, fields)


def command_options(args: argparse.Namespace, name: str, options: type[T]) -> T:
    """The options dataclass of a command whose options are its one section `name` (`section_options`)."""
    return options(**section_options(args, {name: options})[name])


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
