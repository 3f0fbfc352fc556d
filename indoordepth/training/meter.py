"""Per-step bookkeeping that stays on the device: loss sums and the non-finite guard.

A training step must not wait for the GPU, so nothing here reads a value back to the host except
`read`, which the loop calls on logging steps only (Monodepth2 and nanoGPT sync the same way).

The guard. A step whose loss is not finite (on any rank) updates nothing: `skip_flag` returns the
device flag by which `trainer.train_step` skips it (see there). After `max_nonfinite` consecutive such
steps the run is *tripped*: every later step is skipped too, so the parameters stay those of the
last good step until the loop sees the trip at its next logging step and stops with a checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import Tensor


@dataclass(frozen=True)
class MeterReading:
    """Host values of a `StepMeter`: term means over the good steps since the last reading."""

    means: dict[str, float]
    nonfinite_skipped: int
    tripped: bool


class StepMeter:
    """Loss terms summed over good steps and non-finite counters, all device tensors."""

    def __init__(self, device: torch.device, max_nonfinite: int, nonfinite_skipped: int = 0) -> None:
        self.max_nonfinite = max_nonfinite
        self.skipped = torch.tensor(nonfinite_skipped, dtype=torch.int64, device=device)
        self.consecutive = torch.zeros((), dtype=torch.int64, device=device)
        self.tripped = torch.zeros((), dtype=torch.bool, device=device)
        self._good = torch.ones((), dtype=torch.bool, device=device)
        self._sums: dict[str, Tensor] = {}
        self._counts: dict[str, Tensor] = {}

    def skip_flag(self, total: Tensor, distributed: bool) -> Tensor:
        """Float 0-d flag, 1 where this step must not update: a non-finite loss on any rank, or tripped."""
        bad = ~torch.isfinite(total.detach())
        if distributed:  # every rank must skip the same steps, or the replicas drift apart
            flag = bad.float()
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
            bad = flag > 0
        self._good = ~bad
        self.skipped += bad
        self.consecutive = torch.where(bad, self.consecutive + 1, 0)
        self.tripped |= self.consecutive >= self.max_nonfinite
        return (bad | self.tripped).float()

    def add(self, terms: dict[str, Tensor]) -> None:
        """Add this step's terms to the sums if its loss was finite (call after `skip_flag`)."""
        for name, value in terms.items():
            value = value.detach().double()
            zero = torch.zeros_like(value)
            self._sums[name] = self._sums.get(name, zero) + torch.where(self._good, value, zero)
            self._counts[name] = self._counts.get(name, zero) + self._good

    def read(self) -> MeterReading:
        """One host read of everything, then the sums restart (the counters do not)."""
        names = list(self._sums)
        values = torch.stack(
            [
                self.skipped.double(),
                self.tripped.double(),
                *(self._sums[n] / self._counts[n].clamp(min=1) for n in names),
                *(self._counts[n] for n in names),
            ]
        ).tolist()
        self._sums, self._counts = {}, {}
        means, counts = values[2 : 2 + len(names)], values[2 + len(names) :]
        return MeterReading(
            means={n: m for n, m, c in zip(names, means, counts, strict=True) if c > 0},
            nonfinite_skipped=int(values[0]),
            tripped=values[1] > 0,
        )
