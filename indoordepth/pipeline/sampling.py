"""Training samples: every `stride`-th synchronised frame is a target, its sources `offset` before and after."""

from __future__ import annotations

from dataclasses import dataclass

from indoordepth.options import option, positive_int


@dataclass(frozen=True)
class SamplingParams:
    """The paper's frames (0, −10, +10) on every 5th frame of the synchronised sequence."""

    stride: int = option(5, help="every STRIDE-th synchronised frame is a target", argtype=positive_int)
    source_offset: int = option(
        10,
        help="the sources are the frames OFFSET before and after the target",
        argtype=positive_int,
        metavar="OFFSET",
    )

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        if self.source_offset < 1:
            raise ValueError(f"source offset must be >= 1, got {self.source_offset}")

    @property
    def min_frames(self) -> int:
        """Fewest synchronised frames that give one sample."""
        return 2 * self.source_offset + 1


def make_triplets(num_frames: int, params: SamplingParams = SamplingParams()) -> list[tuple[int, int, int]]:
    """(target, source_before, source_after) indices into a sequence of `num_frames` frames.

    Targets are the frames 0, stride, 2·stride, …; a target lacking either source is dropped.
    """
    off = params.source_offset
    return [(t, t - off, t + off) for t in range(0, num_frames, params.stride) if t - off >= 0 and t + off < num_frames]
