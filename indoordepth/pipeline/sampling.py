"""Training samples: every `stride`-th frame is a target, its sources `offset` before and after.

Both spacings are frames (NYU's default: every 5th synchronised frame, sources ±10) or, for any
source, seconds ('0.33s', `spacing.frames_of`); the source offset may be `auto` for footage
(`spacing.choose_offset`).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from indoordepth.options import option
from indoordepth.pipeline.spacing import parse_offset, parse_spacing


@dataclass(frozen=True)
class SamplingParams:
    """The paper's frames (0, −10, +10) on every 5th frame of the synchronised sequence."""

    stride: int | str = option(
        5,
        help="every STRIDE-th frame is a target; frames, or seconds as 0.5s",
        argtype=parse_spacing,
        metavar="STRIDE",
    )
    source_offset: int | str = option(
        10,
        help="the sources are the frames OFFSET before and after the target; frames, seconds as 0.33s, or "
        "auto (footage: chosen per scene from the image motion, docs/footage.md)",
        argtype=parse_offset,
        metavar="OFFSET",
    )

    def __post_init__(self) -> None:
        for name in ("stride", "source_offset"):
            value = getattr(self, name)
            if isinstance(value, int) and not isinstance(value, bool):
                if value < 1:
                    raise ValueError(f"{name.replace('_', ' ')} must be >= 1, got {value}")
            elif name == "source_offset" and value == "auto":
                continue
            else:
                try:
                    parse_spacing(str(value))
                except argparse.ArgumentTypeError as err:
                    raise ValueError(f"{name.replace('_', ' ')}: {err}") from None

    @property
    def in_frames(self) -> bool:
        """True when both spacings are whole frames (NYU's plan needs no timestamps)."""
        return isinstance(self.stride, int) and isinstance(self.source_offset, int)

    @property
    def min_frames(self) -> int:
        """Fewest frames that give one sample (spacings in frames)."""
        assert isinstance(self.source_offset, int)
        return 2 * self.source_offset + 1


def make_triplets(num_frames: int, stride: int, offset: int) -> list[tuple[int, int, int]]:
    """(target, source_before, source_after) indices into a sequence of `num_frames` frames.

    Targets are the frames 0, stride, 2·stride, …; a target lacking either source is dropped.
    """
    return [
        (t, t - offset, t + offset) for t in range(0, num_frames, stride) if t - offset >= 0 and t + offset < num_frames
    ]
