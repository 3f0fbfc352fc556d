"""StepMeter: device-side loss sums and the non-finite guard of the training loop."""

from __future__ import annotations

import math

import torch

from indoordepth.training.meter import StepMeter


def feed(meter: StepMeter, losses: list[float]) -> list[float]:
    flags = []
    for loss in losses:
        total = torch.tensor(loss)
        flags.append(meter.skip_flag(total, distributed=False).item())
        meter.add({"loss": total})
    return flags


def test_means_count_only_the_finite_steps_and_restart_after_a_reading() -> None:
    meter = StepMeter(torch.device("cpu"), max_nonfinite=3, nonfinite_skipped=5)
    assert feed(meter, [1.0, math.nan, 3.0]) == [0.0, 1.0, 0.0]
    reading = meter.read()
    assert reading.means == {"loss": 2.0} and reading.nonfinite_skipped == 6 and not reading.tripped
    feed(meter, [math.inf])
    assert meter.read().means == {}  # no finite step since the last reading: nothing to report


def test_consecutive_nonfinite_losses_trip_the_meter_and_every_later_step_is_skipped() -> None:
    meter = StepMeter(torch.device("cpu"), max_nonfinite=2)
    assert feed(meter, [1.0, math.nan, 2.0, math.nan, math.nan, 4.0, 5.0]) == [0, 1, 0, 1, 1, 1, 1]
    reading = meter.read()
    assert reading.tripped and reading.nonfinite_skipped == 3
