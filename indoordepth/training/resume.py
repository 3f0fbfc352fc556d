"""The resume policy: which options a resumed run may change, the checkpoint it may continue from,
and the config it continues with."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from indoordepth.config import (
    FIELDS,
    RESUMABLE,
    ConfigError,
    TrainConfig,
    absolute_path_value,
    config_from_dict,
    field_value,
    flag,
    read_config_file,
    resolve_config,
)
from indoordepth.errors import IndoorDepthError
from indoordepth.inference.model_file import checkpoint_config, load, run_checkpoint_path
from indoordepth.options import field_option
from indoordepth.training.run_folder import check_resumable


def _same_folders(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    return a == b or [Path(p).resolve() for p in a] == [Path(p).resolve() for p in b]


def _spelled(name: str, value: Any) -> str:
    """A value as the command line says it: a switch given or not, an option not given (in words: what
    its default means), WxH, folders by spaces."""
    if value is None:
        spec = field_option(FIELDS[name][1])
        meaning = spec.default_text if spec is not None else None
        if not meaning:
            return f"no {flag(name)}"
        return f"no {flag(name)} ({'the same as ' if meaning.startswith('--') else ''}{meaning})"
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


def _changed_options(theirs: TrainConfig, ours: TrainConfig, record: str) -> list[str]:
    """The fields outside RESUMABLE that differ between the checkpoint's config (`theirs`) and the
    record's (`ours`), as `field (checkpoint: THEIRS, RECORD: OURS)` texts."""
    changes = []
    ours_flat = ours.flat()
    for name, value in theirs.flat().items():
        run_value = ours_flat[name]
        if (
            name in RESUMABLE
            or value == run_value
            or (name in ("shards", "val_shards") and _same_folders(value, run_value))
        ):
            continue
        changes.append(f"{name} (checkpoint: {_spelled(name, value)}, {record}: {_spelled(name, run_value)})")
    return changes


def check_checkpoint_of_run(run_dir: Path, checkpoint: dict[str, Any], path: Path) -> None:
    """ConfigError unless the checkpoint at `path` agrees with the run's records: its config (the
    RESUMABLE options aside) with RUN/config.json's, its shards' dataset_sha256 with RUN/run.json's,
    where they exist. The checkpoint is what the run trained with; the records are copies of it (a
    resume writes them again), so the error names the field, the file and both values."""
    recorded = checkpoint_config(checkpoint, path)
    config_path, run_path = run_dir / "config.json", run_dir / "run.json"
    try:
        run_config = config_from_dict(json.loads(config_path.read_text())) if config_path.is_file() else None
        shards = json.loads(run_path.read_text())["shards"] if run_path.is_file() else None
        run_data = None if shards is None else [entry["dataset_sha256"] for entry in shards]
    except (OSError, ValueError, KeyError, TypeError, IndoorDepthError) as err:
        raise ConfigError(
            f"{run_dir}: its config.json or run.json is unreadable ({type(err).__name__}: {err}), so "
            f"{path} cannot be checked against the run; delete the damaged record (a resume writes it "
            "again from the checkpoint)"
        ) from err
    differences = _changed_options(recorded, run_config, "config.json") if run_config is not None else []
    records = ["config.json"] if differences else []
    theirs = list(checkpoint.get("dataset_sha256", []))
    if run_data is not None and theirs != run_data:
        records.append("run.json")
        differences.append(
            f"dataset_sha256 (checkpoint: {', '.join(d[:12] + '…' for d in theirs)}, run.json: "
            f"{', '.join(d[:12] + '…' for d in run_data)})"
        )
    if differences:
        what = "config.json and run.json are records" if len(records) == 2 else f"{records[0]} is a record"
        raise ConfigError(
            f"{path} and the records of {run_dir} differ in {'; '.join(differences[:3])}"
            f"{'; …' if len(differences) > 3 else ''}. The checkpoint is what the run trained with, {what} "
            "of it: if a record was edited, undo the edit or delete the record (a resume writes it again); "
            f"if the checkpoint is another run's, put back this run's own, or start a new run from its "
            f"weights with --init-from {path} --run NEW"
        )


def check_steps_left(run_dir: Path, config: TrainConfig, checkpoint: dict[str, Any]) -> None:
    """ConfigError when a resume of the run would train no step: its --max-steps reached, or every epoch trained."""
    step, max_steps, epochs = checkpoint["step"], config.runtime.max_steps, config.optim.epochs
    if max_steps is not None and max_steps <= step:
        raise ConfigError(
            f"cannot resume {run_dir}: it is at step {step}, and --max-steps {max_steps} stops it "
            "there; give a larger --max-steps"
        )
    if checkpoint["epoch"] >= epochs:
        raise ConfigError(
            f"{run_dir} has trained all its {epochs} epochs (step {step}): nothing left to resume; "
            "give a larger --epochs to train on"
        )


def _refuse_changes(run_dir: Path, given: dict[str, Any], recorded: TrainConfig) -> None:
    """ConfigError naming the first option (by name) of `given` that a resume of the run may not change."""
    for name, value in sorted(given.items()):
        change = _difference(name, value, recorded)
        if change is not None:
            raise ConfigError(
                f"cannot change {flag(name)} when resuming {run_dir}: the run has {change[0]}, given "
                f"{change[1]} (options that may change: {', '.join(sorted(map(flag, RESUMABLE)))})"
            )


def check_resume(run_dir: Path, config: TrainConfig, checkpoint: dict[str, Any], path: Path) -> None:
    """ConfigError unless `config` may continue the run in `run_dir` from `checkpoint` (read from `path`):
    the checkpoint is the run's own (`check_checkpoint_of_run`), `config` differs from the checkpoint's
    only in RESUMABLE options, and it leaves a step to train (`check_steps_left`)."""
    check_checkpoint_of_run(run_dir, checkpoint, path)
    _refuse_changes(run_dir, config.flat(), checkpoint_config(checkpoint, path))
    check_steps_left(run_dir, config, checkpoint)


def resume_config(
    run_dir: Path, overrides: dict[str, Any], config_file: Path | None = None, run: Path | None = None
) -> TrainConfig:
    """The run's own config (its checkpoint's) with the options given: what `train(..., resume=True)` takes.

    So the original command with `--resume RUN` added works: `--run RUN`, `--config FILE` and every
    option may be given again unchanged. A real change raises ConfigError naming the option, the
    run's value and the new one (the rules of `check_resume`, which `train` applies again).
    """
    if run is not None and run.resolve() != run_dir.resolve():
        raise ConfigError(
            f"--run {run} and --resume {run_dir} are different folders; a resumed run stays in its own folder"
        )
    if overrides.get("init_from") is not None:
        raise ConfigError("--init-from starts a new run from a model's weights; --resume continues a run: use one")
    check_resumable(run_dir)
    path = run_checkpoint_path(run_dir)
    checkpoint = load(path)
    check_checkpoint_of_run(run_dir, checkpoint, path)
    recorded = checkpoint_config(checkpoint, path)
    given = {
        **(read_config_file(config_file) if config_file is not None else {}),
        **{name: value for name, value in overrides.items() if value is not None},
    }
    _refuse_changes(run_dir, given, recorded)
    return resolve_config(config_file, overrides, base=recorded)
