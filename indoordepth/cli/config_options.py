"""`indoor-train`'s options, generated from the config fields' `Option` metadata (indoordepth/options.py).

Every option defaults to None ("not given"), so that a config file or a resumed run's own config
stays in force for what the command line leaves out; --help shows the config's default instead.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any

from indoordepth.options import Option, field_option, flag_of
from indoordepth.training.config import FIELDS, SECTIONS

SECTION_TITLES = {
    "data": "data",
    "model": "model (Tables IV–VI ablations)",
    "loss": "loss (eq. 21)",
    "optim": "optimisation",
    "runtime": "runtime",
}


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


def _default_text(f: dataclasses.Field, spec: Option) -> str:
    if spec.default_text is not None:
        return spec.default_text
    factory = f.default_factory  # a field has a default or a default factory, never both
    value = f.default if factory is dataclasses.MISSING else factory()
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) or "none"
    return "none" if value is None else str(value)


def _argument(f: dataclasses.Field, spec: Option) -> tuple[list[str], dict[str, Any]]:
    """The add_argument call of field `f`: its flags and keywords."""
    kind = str(f.type).removesuffix(" | None")
    help_ = spec.help if "default" in spec.help else f"{spec.help} (default: {_default_text(f, spec)})"
    kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": help_}
    if kind == "bool":
        return [flag_of(f)], {**kwargs, "action": "store_false" if f.default else "store_true", "help": spec.help}
    if kind == "tuple[str, ...]":
        kwargs.update(nargs="+", metavar=spec.metavar)
    elif kind.startswith("tuple["):
        kwargs.update(type=_list_of({"int": int, "float": float}[kind[6:].split(",")[0]]), metavar=spec.metavar)
    else:
        parse = spec.parse or {"int": int, "float": float, "str": str}[kind]
        kwargs.update(
            type=_checked(parse, spec.metavar) if spec.parse else parse, metavar=spec.metavar, choices=spec.choices
        )
    if spec.const is not None:
        kwargs.update(nargs="?", const=spec.const)
    return [flag_of(f)], kwargs


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per config field (in argument groups by section), and each field's shortcuts."""
    for section, cls in SECTIONS.items():
        group = parser.add_argument_group(SECTION_TITLES[section])
        for f in dataclasses.fields(cls):
            spec = field_option(f)
            if spec is None or spec.flag == "":
                continue
            if spec.flag is not None and not spec.flag.startswith("-"):  # a positional, e.g. SHARD_DIR...
                parser.add_argument(f.name, nargs="*", metavar=spec.flag, help=spec.help)
                continue
            flags, kwargs = _argument(f, spec)
            group.add_argument(*flags, **kwargs)
            for flag, value, help_ in spec.shortcuts:
                group.add_argument(flag, dest=f.name, action="store_const", const=value, help=help_)


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config fields given on the command line, flat (a positional given no value is not given)."""
    values: dict[str, Any] = {}
    for name, (_, f) in FIELDS.items():
        value = getattr(args, name, None)
        if value is None or value == []:
            continue
        spec = field_option(f)
        if spec is not None and spec.sets:
            values.update(zip(spec.sets, value, strict=True))
        else:
            values[name] = tuple(value) if isinstance(value, list) else value
    return values
