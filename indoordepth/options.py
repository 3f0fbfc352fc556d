"""Configuration fields that describe their own command-line option: flag, help and choices, once.

A config dataclass declares each knob with `option(...)`; the commands generate their argparse
options from that metadata (`indoordepth/cli/config_options.py`), so a knob, its default, its
choices and its help live in one line of the module that owns the knob.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError

MISSING: Any = dataclasses.MISSING


@dataclass(frozen=True)
class Option:
    """How a config field is spelled on the command line.

    flag: the option ("--lr"), None for the field's own name ("--" + name with dashes; "--no-…"
    for a boolean whose default is True); "" for a field with no option of its own (set through
    another's `sets`); a word without dashes for a positional, its metavar ("SHARD_DIR"). aliases:
    further spellings of the option. parse: text → value (defaults to the field's type). sets: the
    fields a parsed tuple fills (e.g. --image-size WxH fills image_width, image_height). const: the
    value of the flag given alone (nargs "?"). default_text: the default --help shows ("" for none).
    shortcuts: extra flags that set the field to a value. resumable: the option may change when a
    run is resumed. path: its value names files or folders (recorded absolute). output: a path the
    command writes, which a config file may name before it exists. networks: the networks whose
    weights' meaning it decides ("depth_net", "pose_net"): a weights file's value and the run's must
    agree.
    """

    help: str
    flag: str | None = None
    aliases: tuple[str, ...] = ()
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
    output: bool = False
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


# A config file is a few KiB of options: the bound keeps an alias-free YAML parse under a second.
MAX_CONFIG_BYTES = 256 * 1024
# Sections hold options, options hold values or short lists: deeper nesting is no config's.
MAX_CONFIG_DEPTH = 8
YAML_SUFFIXES = (".yaml", ".yml")


class _ConfigProblem(IndoorDepthError):
    """What a config file's text holds that a config may not, and where (`read_config_mapping` prefixes the file)."""


class _Invalid(_ConfigProblem):
    """Text that its parser (YAML or JSON) rejects, and where."""


def _yaml_line(item: Any) -> str:
    """'line N' of a YAML node or event."""
    mark = item.start_mark
    return "line ?" if mark is None else f"line {mark.line + 1}"


def _yaml_loader() -> type:
    """PyYAML's safe loader (libyaml's where built) refusing merge keys and duplicate or non-text keys."""
    import yaml

    base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

    class Loader(base):  # type: ignore[misc, valid-type]
        def construct_mapping(self, node: Any, deep: bool = False) -> dict[Any, Any]:
            seen: set[str] = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise _ConfigProblem(
                        f"{_yaml_line(key_node)}: merge keys (<<) are not read in a config; write the values out"
                    )
                key = self.construct_object(key_node, deep=deep)
                if not isinstance(key, str):
                    shown = "null (an empty key)" if key is None else repr(key)
                    raise _ConfigProblem(f"{_yaml_line(key_node)}: the key {shown} is not an option name")
                if key in seen:
                    raise _ConfigProblem(f"{_yaml_line(key_node)}: {key} is given twice; keep one")
                seen.add(key)
            return super().construct_mapping(node, deep=deep)

    return Loader


def _check_yaml_events(text: str, loader: type) -> None:
    """_ConfigProblem for an alias (a YAML 'billion laughs' expands a few hundred bytes to gigabytes)
    or nesting deeper than MAX_CONFIG_DEPTH, found in the parser's events before anything is built."""
    import yaml

    depth = 0
    for event in yaml.parse(text, Loader=loader):
        if isinstance(event, yaml.AliasEvent):
            raise _ConfigProblem(
                f"{_yaml_line(event)}: YAML aliases (*{event.anchor}) are not read in a config; write the value out"
            )
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            depth += 1
            if depth > MAX_CONFIG_DEPTH:
                raise _ConfigProblem(f"{_yaml_line(event)}: nested deeper than {MAX_CONFIG_DEPTH} levels")
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            depth -= 1


def _load_yaml(text: str) -> Any:
    import yaml

    loader = _yaml_loader()
    try:
        _check_yaml_events(text, loader)
        return yaml.load(text, Loader=loader)  # a safe loader: no Python objects
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise _Invalid(where + ", ".join(part for part in (err.context, err.problem) if part)) from None
    except yaml.YAMLError as err:  # an unmarked error, e.g. a character YAML does not allow
        raise _Invalid(" ".join(str(err).split())) from None


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for key, value in pairs:
        if key in values:
            raise _ConfigProblem(f"{key} is given twice; keep one")
        values[key] = value
    return values


def _load_json(text: str) -> Any:
    try:
        return json.loads(text, object_pairs_hook=_unique_pairs)
    except json.JSONDecodeError as err:
        raise _Invalid(f"line {err.lineno}, column {err.colno}: {err.msg}") from None
    except RecursionError:  # the decoder's own bound, far above MAX_CONFIG_DEPTH
        raise _ConfigProblem(f"nested deeper than {MAX_CONFIG_DEPTH} levels") from None


def _deeper_than(value: Any, levels: int) -> bool:
    """Whether `value` nests mappings or lists more than `levels` deep (recursing at most levels + 1)."""
    items = value.values() if isinstance(value, dict) else value if isinstance(value, list) else None
    if items is None:
        return False
    return levels == 0 or any(_deeper_than(item, levels - 1) for item in items)


def config_format(path: Path, text: str) -> tuple[str, str]:
    """('YAML' or 'JSON', why): the suffix decides (any case: .json; .yaml, .yml), else the text (JSON
    starts with '{')."""
    suffix = Path(path).suffix
    if suffix.lower() == ".json":
        return "JSON", f"its suffix is {suffix}"
    if suffix.lower() in YAML_SUFFIXES:
        return "YAML", f"its suffix is {suffix}"
    if text.lstrip().startswith("{"):
        return "JSON", "it starts with '{'"
    return "YAML", f"its suffix {suffix or '(none)'} is not .json and it does not start with '{{'"


def read_config_mapping(path: Path, error: Callable[[str], Exception]) -> dict[str, Any]:
    """The mapping a YAML or JSON config file holds (`config_format` tells which); `error(message)`
    raised, the message one line naming the file, when it is unreadable, larger than
    MAX_CONFIG_BYTES, not UTF-8, invalid (which parser, where and why), holds a key twice, a YAML
    alias or merge key, nesting deeper than MAX_CONFIG_DEPTH, or is not a mapping."""
    try:
        with open(path, "rb") as handle:  # a pipe, /dev/zero or a huge file: read no more than the bound
            data = handle.read(MAX_CONFIG_BYTES + 1)
    except OSError as err:
        raise error(f"{path}: cannot read config ({err.strerror or err})") from err
    if len(data) > MAX_CONFIG_BYTES:
        raise error(
            f"{path}: larger than {MAX_CONFIG_BYTES // 1024} KiB, too large for a config (a few KiB of options)"
        )
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark, as some editors write, is no text
    except UnicodeDecodeError as err:
        raise error(
            f"{path}: not a UTF-8 text file ({err.reason} at byte {err.start}); a config is YAML or JSON text"
        ) from None
    kind, why = config_format(path, text)
    try:
        values = _load_json(text) if kind == "JSON" else _load_yaml(text)
        if _deeper_than(values, MAX_CONFIG_DEPTH):
            raise _ConfigProblem(f"nested deeper than {MAX_CONFIG_DEPTH} levels")
    except _Invalid as problem:
        raise error(f"{path}: not valid {kind} (read as {kind}: {why}): {problem}") from None
    except _ConfigProblem as problem:
        raise error(f"{path}: {problem}") from None
    if values is None:  # a YAML file of comments only
        values = {}
    if not isinstance(values, dict):
        raise error(f"{path}: a config file must hold a mapping of option: value")
    return values


def flat_config(
    values: Mapping[str, Any],
    sections: Mapping[str, type],
    fields: Mapping[str, tuple[str, dataclasses.Field]],
    path: Path,
    error: Callable[[str], Exception],
) -> dict[str, Any]:
    """The flat `field: value` pairs of a config file's mapping (`read_config_mapping`), whose keys are
    fields or sections of fields; `error(message)` naming the file and the key for a section given
    something else than a mapping, a field in another section than its own, a field given both at the
    top and in its section, and unknown keys (with the nearest option's name)."""
    flat: dict[str, Any] = {}
    section_of: dict[str, str] = {}  # the section each of `flat`'s keys was given in, where it was
    for key, value in values.items():
        if key in sections and (isinstance(value, dict) or key not in fields):
            if not isinstance(value, dict):
                names = [name for name, (section, _) in fields.items() if section == key]
                raise error(
                    f"{path}: {key} is a section of options ({', '.join(names[:4])}{', …' if len(names) > 4 else ''}), "
                    f"not a value: write them under it, e.g. {key}: {{{names[0]}: …}}; got {value!r}"
                )
            for name, item in value.items():
                if name in sections and name not in fields:
                    raise error(f"{path}: {name} is a section, and sections do not nest (it is inside {key})")
                if name in fields and fields[name][0] != key:
                    raise error(f"{path}: {name} is an option of section {fields[name][0]}, not of {key}")
                if name in flat:
                    raise error(f"{path}: {name} is given twice, at the top and in section {key}; keep one")
                flat[name], section_of[name] = item, key
        elif key in flat:
            raise error(f"{path}: {key} is given twice, at the top and in section {section_of[key]}; keep one")
        else:
            flat[key] = value
    unknown = sorted(set(flat) - fields.keys())
    if unknown:
        raise error(f"{path}: unknown option(s) {', '.join(unknown)}{_nearest(unknown[0], sections, fields)}")
    return flat


def _nearest(key: str, sections: Mapping[str, Any], fields: Mapping[str, tuple[str, dataclasses.Field]]) -> str:
    """' (…)': the key a config file means by unknown `key`: the fields a flag of that name sets
    (image_size: --image-size sets image_width and image_height), or the nearest name; '' if none."""
    for name, (_, f) in fields.items():
        spec = field_option(f)
        if spec is not None and spec.flag and spec.flag.startswith("--") and spec.flag[2:].replace("-", "_") == key:
            sets = spec.sets or (name,)
            return f" ({spec.flag} is the option of {' and '.join(sets)}: give {'those' if len(sets) > 1 else 'that'})"
    near = difflib.get_close_matches(key, [*fields, *sections], n=1)
    return f" (did you mean {near[0]}?)" if near else ""


def _yaml_boolean_hint(value: Any, kind: str) -> str:
    """' (…)' for a text option given a boolean, which YAML 1.1 reads a bare yes, no, on or off as; '' otherwise."""
    if isinstance(value, bool) and kind == "str":
        return f" (YAML reads a bare yes/no/on/off as true/false: quote the text, e.g. '{'on' if value else 'off'}')"
    return ""


def field_kind(f: dataclasses.Field) -> str:
    """The type of field `f` as text, without its ' | None' ("int", "tuple[str, ...]")."""
    return str(f.type).removesuffix(" | None")


_KIND_WORDS = {"int": "an integer", "float": "a number", "str": "a text", "Path": "a path"}


def _kind_words(kind: str) -> str:
    if kind.startswith("tuple["):
        return f"a list of {_KIND_WORDS.get(kind[6:].split(',')[0], 'value')[2:]}s"
    return _KIND_WORDS.get(kind, "a value")


def typed_value(f: dataclasses.Field, value: Any) -> Any:
    """`value` (from a config file, a saved config or code) as field `f`'s type, checked as its option
    checks the command line's text where it has its own parser; ValueError naming the field.

    None stays None where the field may be None; a bool must be a bool; an int or a float is read as
    the number it holds (a float from text too: YAML 1.1 reads 1e-4 as text); a text or path takes a
    text or a number; a list field takes a list, or one value as a list of one.
    """
    name, kind, spec = f.name, field_kind(f), field_option(f) or Option(help="")
    if value is None:
        if str(f.type).endswith(" | None"):
            return None
        raise ValueError(f"{name} needs a value, got null")
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(value, (dict, bool)):
        raise ValueError(f"{name} needs {_kind_words(kind)}, got {value!r}{_yaml_boolean_hint(value, kind)}")
    many = isinstance(value, (list, tuple))
    if many and not kind.startswith("tuple["):
        raise ValueError(f"{name} takes one value, not a list; got {value!r}")
    if many and any(isinstance(v, (list, tuple, dict)) for v in value):
        raise ValueError(f"{name} needs {_kind_words(kind)}, got {value!r}")
    parse = spec.argtype or (spec.parse if not spec.sets else None)
    if parse is not None:
        parsed = _parsed(f, spec, parse, ",".join(str(v) for v in value) if many else str(value), value)
    elif kind.startswith("tuple["):
        item = kind[6:].split(",")[0]
        parsed = tuple(_scalar(name, v, item) for v in (value if many else (value,)))
    else:
        parsed = _scalar(name, value, kind)
    if spec.choices is not None and parsed not in spec.choices:
        raise ValueError(f"{name} must be one of {tuple(spec.choices)}, got {parsed!r}")
    return parsed


def _parsed(f: dataclasses.Field, spec: Option, parse: Callable[[str], Any], text: str, value: Any) -> Any:
    """`text` read by the field's own parser, as the command line's is; ValueError in the option's words."""
    try:
        return parse(text)
    except argparse.ArgumentTypeError as err:
        raise ValueError(f"{f.name}: {err}") from None
    except ValueError:  # Python's words (int(): "invalid literal …"): the option's instead
        if spec.argtype is None:
            raise ValueError(f"{f.name}: expected {spec.metavar or 'a value'}, got {text!r}") from None
        what = spec.metavar or _kind_words(field_kind(f))
        raise ValueError(f"{f.name} must be {what}, got {value!r}") from None


def _scalar(name: str, value: Any, kind: str) -> Any:
    """One value of kind int, float, str or Path (lists and booleans are refused before)."""
    try:
        if kind == "int" and isinstance(value, str):
            return int(value)
        if kind == "float" and isinstance(value, str):
            return float(value)
    except ValueError:
        pass
    else:
        if kind == "str":
            return str(value)
        if kind == "Path":
            return Path(str(value))
        if kind == "int" and isinstance(value, int):
            return value
        if kind == "float" and isinstance(value, (int, float)):
            return float(value)
    raise ValueError(f"{name} must be {_KIND_WORDS.get(kind, 'a value')}, got {value!r}")


def read_options_file(
    path: Path,
    sections: Mapping[str, type],
    fields: Mapping[str, tuple[str, dataclasses.Field]],
    error: Callable[[str], Exception],
) -> dict[str, Any]:
    """The flat values of a YAML or JSON config file (flat `field: value`, or nested by section:
    `flat_config`), each read by `typed_value`, relative paths from the file's folder
    (`file_relative_paths`); `error(message)` in one line naming the file."""
    flat = flat_config(read_config_mapping(Path(path), error), sections, fields, path, error)
    values = {}
    for name, value in flat.items():
        try:
            parsed = typed_value(fields[name][1], value)
        except ValueError as err:
            raise error(f"{path}: {err}") from None
        values[name] = file_relative_paths(name, fields[name][1], parsed, path, error)
    return values


def names_file(f: dataclasses.Field) -> bool:
    """Whether field `f`'s value always names files or folders (`Option.path`, or a Path field or list)."""
    spec = field_option(f)
    return (spec is not None and spec.path) or field_kind(f) in ("Path", "tuple[Path, ...]")


def may_name_file(f: dataclasses.Field) -> bool:
    """Whether field `f`'s value may name a file: its metavar says FILE (e.g. 'none' or FILE, numbers or FILE)."""
    spec = field_option(f)
    return spec is not None and spec.metavar is not None and "FILE" in spec.metavar


def file_relative_paths(
    name: str, f: dataclasses.Field, value: Any, config: Path, error: Callable[[str], Exception]
) -> Any:
    """A config file's value for field `f` with its relative paths read from the file's folder: a path
    field's (`names_file`) always, as absolute paths, and `error` naming the file, the value and where it
    was looked for if one does not exist (an `Option.output` may not exist yet); a `may_name_file`
    field's where that file exists; others as they are."""
    always, maybe = names_file(f), may_name_file(f)
    written = (spec := field_option(f)) is not None and spec.output
    if value is None or not (always or maybe):
        return value
    folder = Path(config).absolute().parent
    items = (value,) if isinstance(value, (str, Path)) else tuple(value)
    resolved = []
    for item in items:
        target = folder / Path(item).expanduser()
        if always and not written and not target.exists():
            raise error(
                f"{config}: {name}: {item} is not there ({target}; a relative path in a config is read "
                "from the config's folder)"
            )
        resolved.append(type(item)(target) if always or target.exists() else item)
    return resolved[0] if isinstance(value, (str, Path)) else tuple(resolved)
