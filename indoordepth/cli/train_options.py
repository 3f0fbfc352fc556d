"""`indoor-train`'s options: one per training config field (indoordepth/config.py), by section."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.cli.config_options import add_section_options, given_values
from indoordepth.config import FIELDS, SECTIONS
from indoordepth.options import option


@dataclass(frozen=True)
class RunFolder:
    """The run's folder and files: what `indoor-train` takes besides the config fields."""

    run: Path | None = option(
        None,
        help="run folder (default: runs/indoordepth-<date>-<time>); --run-dir is its spelling under torchrun, "
        "whose own parser takes --run for its --run-path",
        aliases=("--run-dir",),
        output=True,
    )
    resume: Path | None = option(
        None, help="continue the run in RUN from its last checkpoint", metavar="RUN", default_text=""
    )
    config: Path | None = option(
        None,
        help="experiment file (YAML or JSON, e.g. configs/indoordepth.yaml); command-line options override it",
        metavar="FILE",
        default_text="",
    )
    no_progress: bool = option(False, help="no progress bar")


SECTION_TITLES = {
    "data": "data",
    "model": "model (Tables IV–VI ablations)",
    "loss": "loss (eq. 21)",
    "optim": "optimisation",
    "runtime": "runtime",
}


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """The run's folder and files (`RunFolder`), then one option per config field (in argument groups by
    section), and each field's shortcuts."""
    add_section_options(parser, {"run_folder": RunFolder, **SECTIONS}, SECTION_TITLES)


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config fields given on the command line, flat (a positional given no value is not given)."""
    return given_values(args, FIELDS)
