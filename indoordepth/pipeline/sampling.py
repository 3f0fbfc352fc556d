"""Training samples: every `stride`-th synchronised frame is a target, its sources `offset` before and after."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SamplingParams:
    """The paper's frames (0, −10, +10) on every 5th frame of the synchronised sequence."""

    stride: int = 5
    source_offset: int = 10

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
