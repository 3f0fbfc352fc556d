"""The resume policy: which options a resumed run may change (`changes_run`), the checkpoint it may
continue from, read once (`read_run_checkpoint`), and the config it continues with (`resume_config`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.config import (
    FIELDS,
    RESUMABLE,
    ConfigError,
    DataConfig,
    OptimConfig,
    RuntimeConfig,
    TrainConfig,
    absolute_path_value,
    config_from_dict,
    field_value,
    flag,
    read_config_file,
    resolve_config,
)
from indoordepth.errors import IndoorDepthError, TrainingError
from indoordepth.options import field_option
from indoordepth.run.checkpoint import RUN_LOCK, checkpoint_config, load, run_checkpoint_path, running_training

FOLDER_LISTS = ("shards", "val_shards")


@dataclass(frozen=True)
class RunCheckpoint:
    """The last checkpoint of the run in `run_dir`, read once from `path` (`read_run_checkpoint`)."""

    run_dir: Path
    path: Path
    state: dict[str, Any]

    @property
    def config(self) -> TrainConfig:
        """The config the run trained with, as its checkpoint holds it."""
        return checkpoint_config(self.state, self.path)


def changes_run(name: str, old: Any, new: Any) -> bool:
    """Whether option `name` at `new` changes a run that has it at `old`: what a resume refuses (RESUMABLE
    options may change; the shard folders are the same when they name the same folders)."""
    if name in RESUMABLE or old == new:
        return False
    return not (name in FOLDER_LISTS and [Path(p).resolve() for p in old] == [Path(p).resolve() for p in new])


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


def _size(data: DataConfig) -> str:
    return f"{data.image_width}x{data.image_height}"


def _difference(name: str, value: Any, recorded: TrainConfig) -> tuple[str, str] | None:
    """(the run's, the given) spelling of option `name` when giving `value` on resume would change it, else None."""
    old, new = recorded.flat()[name], field_value(name, absolute_path_value(name, value))
    if not changes_run(name, old, new):
        return None
    if name in ("image_width", "image_height"):
        return _size(recorded.data), _size(recorded.replace(**{name: new}).data)
    return _spelled(name, old), _spelled(name, new)


def _changed_options(theirs: TrainConfig, ours: TrainConfig, record: str) -> list[str]:
    """The options that differ between the checkpoint's config (`theirs`) and the record's (`ours`), as a
    resume counts them (`changes_run`), as `field (checkpoint: THEIRS, RECORD: OURS)` texts."""
    ours_flat = ours.flat()
    return [
        f"{name} (checkpoint: {_spelled(name, value)}, {record}: {_spelled(name, ours_flat[name])})"
        for name, value in theirs.flat().items()
        if changes_run(name, value, ours_flat[name])
    ]


def check_resumable(run_dir: Path) -> None:
    """TrainingError saying why `run_dir` cannot be resumed, when it cannot be: a training runs in it
    (its pid), it holds no checkpoint (never started, or stopped before its first: the original
    command starts it again) or is no run folder at all."""
    pid = running_training(run_dir)
    if pid is not None:
        raise TrainingError(
            f"cannot resume {run_dir}: a training is running in it (pid {pid}); wait for it to stop "
            "(or stop it: it checkpoints on Ctrl-C or kill), then resume"
        )
    if run_checkpoint_path(run_dir).is_file():
        return
    if Path(run_dir).is_file():
        run = Path(run_dir).parent.parent if Path(run_dir).parent.name == "checkpoints" else None
        raise TrainingError(
            f"cannot resume {run_dir}: a file; --resume takes the run folder"
            + (f" ({run}, whose checkpoint it is)" if run is not None else "")
        )
    if not Path(run_dir).is_dir():
        raise TrainingError(f"cannot resume {run_dir}: no such run folder")
    if (Path(run_dir) / "config.json").is_file() or (Path(run_dir) / RUN_LOCK).is_file():
        raise TrainingError(
            f"cannot resume {run_dir}: its training stopped before its first checkpoint "
            f"({run_checkpoint_path(run_dir)}), so there is nothing to resume; run its original command "
            f"again (without --resume: indoor-train SHARD_DIR... --run {run_dir} and the same options, "
            f"recorded in {Path(run_dir) / 'config.json'}) to start it afresh"
        )
    raise TrainingError(
        f"cannot resume {run_dir}: not a run folder (no {run_checkpoint_path(run_dir).relative_to(run_dir)}, "
        "no config.json); give the --run folder of a training"
    )


def check_checkpoint_of_run(resumed: RunCheckpoint) -> None:
    """ConfigError unless the run's checkpoint agrees with the run's records: its config (the
    RESUMABLE options aside) with RUN/config.json's, its shards' dataset_sha256 with RUN/run.json's,
    where they exist. The checkpoint is what the run trained with; the records are copies of it (a
    resume writes them again), so the error names the field, the file and both values."""
    run_dir, path, checkpoint = resumed.run_dir, resumed.path, resumed.state
    recorded = resumed.config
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


def check_steps_left(resumed: RunCheckpoint, optim: OptimConfig, runtime: RuntimeConfig) -> None:
    """ConfigError when resuming the run with these options would train no step: its --max-steps
    reached, or every epoch trained."""
    run_dir, checkpoint = resumed.run_dir, resumed.state
    step, max_steps, epochs = checkpoint["step"], runtime.max_steps, optim.epochs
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


def check_same_data(resumed: RunCheckpoint, provenance: list[dict[str, str]]) -> None:
    """Refuse to resume on shards whose dataset_sha256 is not the one the run's checkpoint holds."""
    run_dir, path = resumed.run_dir, resumed.path
    recorded = list(resumed.state.get("dataset_sha256", []))
    for k, shards in enumerate(provenance):
        now, then = shards["dataset_sha256"], recorded[k] if k < len(recorded) else None
        if now != then:
            raise TrainingError(
                f"cannot resume {run_dir}: the shards in {shards['folder']} have dataset_sha256 "
                f"{now[:12]}…, the run was trained on {str(then)[:12]}… ({path}); rebuild the run's "
                "shards or start a new run"
            )


def refuse_changes(resumed: RunCheckpoint, given: dict[str, Any]) -> None:
    """ConfigError naming the first option (by name) of `given` that a resume of the run may not change."""
    recorded = resumed.config
    for name, value in sorted(given.items()):
        change = _difference(name, value, recorded)
        if change is not None:
            raise ConfigError(
                f"cannot change {flag(name)} when resuming {resumed.run_dir}: the run has {change[0]}, given "
                f"{change[1]} (options that may change: {', '.join(sorted(map(flag, RESUMABLE)))})"
            )


def read_run_checkpoint(run_dir: Path) -> RunCheckpoint:
    """The last checkpoint of the run in `run_dir`, the one load of it a command makes: the folder
    resumable (`check_resumable`) and the checkpoint the run's own (`check_checkpoint_of_run`)."""
    check_resumable(run_dir)
    path = run_checkpoint_path(run_dir)
    resumed = RunCheckpoint(Path(run_dir), path, load(path))
    check_checkpoint_of_run(resumed)
    return resumed


def resume_checkpoint(run_dir: Path, config: TrainConfig) -> RunCheckpoint:
    """`read_run_checkpoint`, refusing a whole `config` that changes the run (`refuse_changes`)."""
    resumed = read_run_checkpoint(run_dir)
    refuse_changes(resumed, config.flat())
    return resumed


def resume_config(
    run_dir: Path, overrides: dict[str, Any], config_file: Path | None = None, run: Path | None = None
) -> tuple[TrainConfig, RunCheckpoint]:
    """The run's own config (its checkpoint's) with the options given, and its checkpoint: what
    `train(config, run_dir, resume)` takes.

    So the original command with `--resume RUN` added works: `--run RUN`, `--config FILE` and every
    option may be given again unchanged. A real change raises ConfigError naming the option, the
    run's value and the new one (`refuse_changes`).
    """
    if run is not None and run.resolve() != run_dir.resolve():
        raise ConfigError(
            f"--run {run} and --resume {run_dir} are different folders; a resumed run stays in its own folder"
        )
    if overrides.get("init_from") is not None:
        raise ConfigError("--init-from starts a new run from a model's weights; --resume continues a run: use one")
    resumed = read_run_checkpoint(run_dir)
    given = {
        **(read_config_file(config_file) if config_file is not None else {}),
        **{name: value for name, value in overrides.items() if value is not None},
    }
    refuse_changes(resumed, given)
    return resolve_config(config_file, overrides, base=resumed.config), resumed
