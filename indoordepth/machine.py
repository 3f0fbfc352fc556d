"""The machine a command runs on: how many CPUs it may use, which caps the default worker counts."""

from __future__ import annotations

from joblib import cpu_count


def available_cpus() -> int:
    """CPUs this process may use: affinity (taskset) and container CPU quotas counted, at least 1."""
    return max(cpu_count(), 1)
