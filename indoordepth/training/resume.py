"""The resume policy: which options a resumed run may change, and the config it continues with."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from indoordepth.training.checkpoint import checkpoint_config, load, run_checkpoint_path
from indoordepth.training.config import (FIELDS, ConfigError, TrainConfig, absolute_path_value, field_value, flag,
                                         read_config_file, resolve_config)

# Options that may change when resuming; the others may be given again only with the run's own value.
RESUMABLE = frozenset({"max_steps", "time_limit", "workers", "device", "log_every", "checkpoint_every", "val_every",
                       "val_samples", "compile", "epochs", "verify_shards", "on_collapse"})


def _same_folders(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    return a == b or [Path(p).resolve() for p in a] == [Path(p).resolve() for p in b]


def _spelled(name: str, value: Any) -> str:
    """A value as the command line says it: a switch given or not, WxH, folders by spaces."""
    if isinstance(value, bool):
        switched_on = value != FIELDS[name][1].default
        return flag(name) if switched_on else f"no {flag(name)}"
    if isinstance(value, tuple):
        return " ".join(map(str, value)) if name in ("shards", "val_shards") else ",".join(map(str, value))
    return str(value)


def _size(config: TrainConfig) -> str:
    return f"{config.data.image_width}x{config.data.image_height}"


def _difference(name: str, value: Any, recorded: TrainConfig) -> tuple[str, str] | None:
    """(the run's, the given) spelling of option `name` when giving `value` on resume would change it, else None."""
    old, new = recorded.flat()[name], field_value(name, absolute_path_value(name, value))
    if name in RESUMABLE or old == new or (name in ("shards", "val_shards") and _same_folders(old, new)):
        return None
    if name in ("image_width", "image_height"):
        return _size(recorded), _size(recorded.replace(**{name: new}))
    return _spelled(name, old), _spelled(name, new)


def resume_config(run_dir: Path, overrides: dict[str, Any], config_file: Path | None = None,
                  run: Path | None = None) -> tuple[TrainConfig, dict[str, Any]]:
    """The run's own config with the RESUMABLE options given, and its checkpoint (loaded once).

    So the original command with `--resume RUN` added works: `--run RUN`, `--config FILE` and every
    option may be given again unchanged. A real change raises ConfigError naming the option, the
    run's value and the new one.
    """
    if run is not None and run.resolve() != run_dir.resolve():
        raise ConfigError(f"--run {run} and --resume {run_dir} are different folders; a resumed run "
                          "stays in its own folder")
    if overrides.get("init_from") is not None:
        raise ConfigError("--init-from starts a new run from a model's weights; --resume continues a run: use one")
    path = run_checkpoint_path(run_dir)
    checkpoint = load(path)
    recorded = checkpoint_config(checkpoint, path)
    given = {**(read_config_file(config_file) if config_file is not None else {}),
             **{name: value for name, value in overrides.items() if value is not None}}
    for name, value in sorted(given.items()):
        change = _difference(name, value, recorded)
        if change is not None:
            raise ConfigError(f"cannot change {flag(name)} when resuming {run_dir}: the run has {change[0]}, given "
                              f"{change[1]} (options that may change: {', '.join(sorted(map(flag, RESUMABLE)))})")
    return resolve_config(config_file, overrides, base=recorded), checkpoint
