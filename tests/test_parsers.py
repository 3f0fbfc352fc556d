"""Every command's parser: options only in full (a new option never changes what an old prefix
meant), and the README's multi-GPU command as torchrun reads it."""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from helpers.paths import REPO
from helpers.runs import TINY_TRAIN
from indoordepth.cli import eval as eval_cli
from indoordepth.cli import predict, prep, train
from indoordepth.demo import run as demo
from indoordepth.options import field_option
from indoordepth.run import checkpoint as ckpt

PARSERS = {
    "indoor-prep": prep.build_parser,
    "indoor-train": train.build_parser,
    "indoor-train export": train.export_parser,
    "indoor-train import-authors": train.import_authors_parser,
    "indoor-eval": eval_cli.build_parser,
    "indoor-predict": predict.build_parser,
    "python -m indoordepth.demo": demo.build_parser,
}


def walk(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """`parser` and every subcommand's parser under it."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from walk(sub)


def test_every_parser_of_every_command_refuses_abbreviations() -> None:
    seen = []
    for build in PARSERS.values():
        for parser in walk(build()):
            seen.append(parser.prog)
            assert parser.allow_abbrev is False, parser.prog
    assert {"indoor-prep build-shards", "indoor-prep build-testset sequence", "indoor-prep make-demo"} <= set(seen)
    assert len(seen) >= 15


def test_every_command_takes_a_config_file_and_only_options_of_dataclass_fields() -> None:
    commands = []
    for build in PARSERS.values():
        for parser in walk(build()):
            if any(isinstance(a, argparse._SubParsersAction) for a in parser._actions):
                continue  # a command of subcommands: each subcommand has the options
            commands.append(parser.prog)
            assert "--config" in parser._option_string_actions, parser.prog
            for action in parser._actions:
                if isinstance(action, argparse._HelpAction):
                    continue
                f = getattr(action, "option_field", None)
                assert isinstance(f, dataclasses.Field) and field_option(f) is not None, (parser.prog, action.dest)
                assert action.dest == f.name, (parser.prog, action.dest)
    assert len(commands) == 14 and "python -m indoordepth.demo" in commands, commands


def test_a_prefix_of_a_build_shards_option_is_refused_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert prep.main(["build-shards", str(tmp_path), str(tmp_path / "out"), "--source-off", "3"]) == 1
    assert capsys.readouterr().err == (
        "indoor-prep: error: unrecognized arguments: --source-off 3; options are written in full: "
        "--source-offset? (see indoor-prep --help)\n"
    )


@pytest.mark.parametrize(
    ("main", "argv", "meant"),
    [
        (train.main, ["shards", "--max-st", "3"], "--max-steps"),
        (train.main, ["shards", "--ru", "r"], "--run or --run-dir"),
        (eval_cli.main, ["model.pt", "test.h5", "--dev=cpu"], "--device"),
        (predict.main, ["model.pt", "a.jpg", "--out", "x", "--dev", "cpu"], "--device"),
    ],
)
def test_a_prefix_of_an_option_is_refused_by_every_command(
    main: Callable[[list[str]], int],
    argv: list[str],
    meant: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "unrecognized arguments" in err and f"options are written in full: {meant}?" in err, err
    assert not any(tmp_path.iterdir())


def test_a_prefix_of_a_demo_option_is_refused_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        demo.main([str(tmp_path / "out"), "--wor", "3"])
    assert exited.value.code == 2 and "unrecognized arguments: --wor 3" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def readme_torchrun_line() -> list[str]:
    """The README's multi-GPU command, split as a shell would."""
    lines = [line.strip() for line in (REPO / "README.md").read_text().splitlines() if "torchrun --nproc" in line]
    assert len(lines) == 1, lines
    return shlex.split(lines[0])


def test_the_readmes_torchrun_command_reaches_indoor_train_with_its_run_folder() -> None:
    from torch.distributed.run import get_args_parser

    words = readme_torchrun_line()
    assert words[0] == "torchrun"
    launched = get_args_parser().parse_args(words[1:])  # exits 2 on "ambiguous option: --run"
    assert launched.module and launched.training_script == "indoordepth.cli.train"
    args = train.parse(launched.training_script_args)
    assert args.run == Path("runs/indoordepth-8gpu") and args.shards == ["data/nyu_shards"]
    docs = (REPO / "docs" / "training.md").read_text()
    assert re.search(r"torchrun --nproc_per_node 8 -m indoordepth\.cli\.train data/nyu_shards --run-dir ", docs)


@pytest.mark.slow
def test_the_readmes_torchrun_command_trains_on_two_cpu_ranks(tiny_shards: Path, tmp_path: Path) -> None:
    words = readme_torchrun_line()
    run = tmp_path / "run"
    words = [str(tiny_shards) if w == "data/nyu_shards" else str(run) if w.startswith("runs/") else w for w in words]
    words[words.index("8")] = "2"
    command = [str(Path(sys.executable).parent / "torchrun"), "--standalone", *words[1:]]
    command += [*TINY_TRAIN, "--batch-size", "1", "--max-steps", "1", "--no-verify-shards", "--no-progress"]
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "batch 1 × 2 rank(s)" in done.stdout
    assert ckpt.load(ckpt.run_checkpoint_path(run))["step"] == 1
