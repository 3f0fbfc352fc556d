"""`indoor-train`'s options: one per training config field (indoordepth/config.py), by section."""

from __future__ import annotations

import argparse
from typing import Any

from indoordepth.cli.config_options import add_section_options, given_values
from indoordepth.config import FIELDS, SECTIONS

SECTION_TITLES = {
    "data": "data",
    "model": "model (Tables IV–VI ablations)",
    "loss": "loss (eq. 21)",
    "optim": "optimisation",
    "runtime": "runtime",
}


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per config field (in argument groups by section), and each field's shortcuts."""
    add_section_options(parser, SECTIONS, SECTION_TITLES)


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The config fields given on the command line, flat (a positional given no value is not given)."""
    return given_values(args, FIELDS)
