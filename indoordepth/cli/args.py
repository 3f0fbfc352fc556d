"""Argument-parsing pieces shared by the commands: one-line usage errors, defaults in --help, int types."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn


class UsageError(ValueError):
    """A command line argparse rejects (unknown option, bad value, missing argument)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors raise UsageError, so that main prints one line and exits 1 (not usage + 2)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see --help)")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows defaults, except for flags and where the help text already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False:
            return text
        return super()._get_help_string(action)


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


def error_line(err: BaseException) -> str:
    """The one line to print for a user error.

    An error raised in a DataLoader worker comes back with torch's wrapper text ("Caught X in
    DataLoader worker process 0. Original Traceback …"); its own message is the traceback's last
    line, after the exception's name.
    """
    lines = [line for line in str(err).splitlines() if line.strip()]
    if len(lines) > 1 and "Original Traceback" in str(err):
        name, _, message = lines[-1].partition(": ")
        return message if message and name.rsplit(".", 1)[-1] == type(err).__name__ else lines[-1]
    return " ".join(lines)


def run_command(prog: str, parser: argparse.ArgumentParser, run: Callable[[argparse.Namespace], int],
                user_errors: tuple[type[BaseException], ...], argv: Sequence[str] | None) -> int:
    """Parse `argv` and `run` it; a user error becomes one line `prog: error: …` on stderr and exit 1."""
    try:
        return run(parser.parse_args(argv))
    except user_errors as err:
        print(f"{prog}: error: {error_line(err)}", file=sys.stderr)
        return 1
