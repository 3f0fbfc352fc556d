"""The project's user errors: one class hierarchy, so that a command prints a user mistake as one line.

Every error a user can cause (a bad option, a missing or foreign file, a full disk) derives from
`IndoorDepthError`; the commands catch that class alone. Anything else, a `ValueError` of an
internal shape check included, is a bug and keeps its traceback.
"""

from __future__ import annotations


class IndoorDepthError(Exception):
    """A user mistake or an unusable input: the commands print it as one line and exit 1."""


class TrainingError(IndoorDepthError):
    """A run that cannot start or must stop (bad input, a foreign run folder, diverged losses)."""
