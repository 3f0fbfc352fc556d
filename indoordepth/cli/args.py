"""What the four commands share: `run_command`, one-line usage errors, defaults in --help,
and output streams that take any file name and a reader that goes away."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NoReturn, TextIO, TypeVar

from indoordepth.errors import IndoorDepthError

# What a command runs with: its parsed command line (an argparse.Namespace), or options built in code.
T = TypeVar("T")


class UsageError(IndoorDepthError):
    """A command line that cannot run: argparse rejects it, or its options contradict each other."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors raise UsageError, so that main prints one line and exits 1 (not usage + 2).

    The line ends with the --help to read: a subcommand's parser names its own (`indoor-prep verify --help`).
    Abbreviated options are refused (`allow_abbrev=False`, inherited by the subcommands' parsers, which
    argparse makes of this class), so that a new option never changes what an old prefix meant.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        if message.endswith("expected one argument"):  # e.g. --intrinsics -500,…: argparse took it for an option
            message += "; a value that starts with '-' is written --option=VALUE"
        if message.startswith("unrecognized arguments: "):
            message += self._abbreviation_hint(message.removeprefix("unrecognized arguments: ").split())
        raise UsageError(f"{message} (see {self.prog} --help)")

    def _abbreviation_hint(self, given: list[str]) -> str:
        """'; options are written in full: --a-b?' for the first of `given` that abbreviates options of
        this parser or its subcommands' ('' if none does)."""
        flags = set(_option_strings(self))
        for text in given:
            name = text.split("=", 1)[0]
            if name.startswith("--"):
                meant = sorted(flag for flag in flags if flag.startswith(name))
                if meant:
                    return f"; options are written in full: {' or '.join(meant[:3])}?"
        return ""


def _option_strings(parser: argparse.ArgumentParser) -> Iterator[str]:
    """Every option string of `parser` and of its subcommands' parsers."""
    for action in parser._actions:
        yield from action.option_strings
        if isinstance(action, argparse._SubParsersAction):
            for sub in set(action.choices.values()):
                yield from _option_strings(sub)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows defaults, except for flags and where the help text already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False:
            return text
        return super()._get_help_string(action)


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


class CommandStream:
    """sys.stdout or sys.stderr while a command runs: it never stops the command.

    Text that the stream's encoding cannot hold (a file name that is not valid UTF-8, as a
    surrogate escape) is written backslash-escaped, as Python's stderr does. Once the reader of a
    pipe has gone (`| head`, `| less` then q) the rest is dropped instead of raising
    BrokenPipeError, so that the command still finishes and writes its files.
    """

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.reader_gone = False
        if getattr(stream, "errors", None) == "strict" and hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")

    def write(self, text: str) -> int:
        if not self.reader_gone:
            try:
                self.stream.write(text)
            except BrokenPipeError:
                self._drop()
        return len(text)

    def flush(self) -> None:
        if not self.reader_gone:
            try:
                self.stream.flush()
            except BrokenPipeError:
                self._drop()

    def _drop(self) -> None:
        self.reader_gone = True
        try:
            fd = self.stream.fileno()
        except (OSError, ValueError):  # a stream without a descriptor (a test's capture)
            return
        # The interpreter flushes the stream again at exit: into /dev/null, not the closed pipe.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


@contextmanager
def command_streams() -> Iterator[None]:
    """sys.stdout and sys.stderr as `CommandStream`s for the block."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = CommandStream(sys.stdout), CommandStream(sys.stderr)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


def _raise_interrupt(signum: int, frame: Any) -> NoReturn:
    raise KeyboardInterrupt


@contextmanager
def _terminate_as_interrupt(enabled: bool) -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt in the block, so that it stops as Ctrl-C does (workers shut down,
    the same line printed) instead of killing the process on the spot."""
    if not enabled:
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_command(
    prog: str,
    parse: Callable[[Sequence[str] | None], T],
    run: Callable[[T], int],
    argv: Sequence[str] | None = None,
    interrupted: str | None = None,
) -> int:
    """Parse `argv` (None: sys.argv[1:]) and `run` it: the one way a command's `main` turns user errors into exit 1.

    An IndoorDepthError (a usage error included) is printed as the one line `PROG: error: …` on
    stderr and gives 1; any other exception is a bug and propagates with its traceback. A command
    whose parser has subcommands (argparse `add_subparsers(dest="command")`) heads the errors of
    the run with the subcommand, `PROG COMMAND: error: …`. interrupted: the line printed after
    `PROG: ` on Ctrl-C or SIGTERM (`kill`), which then give 130; None lets KeyboardInterrupt propagate
    and leaves SIGTERM as it is. Output goes through `command_streams`: a closed pipe or an odd file
    name never stops the command.
    """
    with command_streams(), _terminate_as_interrupt(interrupted is not None):
        try:
            args = parse(argv)
        except IndoorDepthError as err:
            return _fail(prog, err)
        command = getattr(args, "command", None)
        where = f"{prog} {command}" if command else prog
        try:
            return run(args)
        except IndoorDepthError as err:
            return _fail(where, err)
        except KeyboardInterrupt:
            if interrupted is None:
                raise
            print(f"{where}: {interrupted}", file=sys.stderr)
            return 130


def run_options(prog: str, run: Callable[[T], int], options: T, interrupted: str | None = None) -> int:
    """`run(options)` as `run_command` runs a command line (one-line errors, exit codes), for options built
    in code (the demo's steps)."""
    return run_command(prog, lambda _: options, run, (), interrupted)


def _fail(where: str, err: IndoorDepthError) -> int:
    print(f"{where}: error: {error_line(err)}", file=sys.stderr)
    return 1
