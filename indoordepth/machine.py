"""The machine a command runs on: how many CPUs it may use; worker processes that end with their owner."""

from __future__ import annotations

import os
import select
import threading
import time

from joblib import cpu_count


def available_cpus() -> int:
    """CPUs this process may use: affinity (taskset) and container CPU quotas counted, at least 1."""
    return max(cpu_count(), 1)


def exit_with(pid: int) -> None:
    """End this process (`os._exit(1)`) as soon as process `pid` exits, even by kill -9.

    For worker initializers, given the pid of the process that owns the workers: a daemon
    thread waits for it. `pid` need not be this process's parent (a forkserver's children).
    """
    threading.Thread(target=_exit_after, args=(pid,), name=f"exit-with-{pid}", daemon=True).start()


def _exit_after(pid: int) -> None:
    _wait_for_exit(pid)
    os._exit(1)


def _wait_for_exit(pid: int) -> None:
    """Return once process `pid` has exited (at once if it already has)."""
    try:
        pidfd = os.pidfd_open(pid)
    except ProcessLookupError:
        return
    except (AttributeError, OSError):  # no pidfd (not Linux >= 5.3, or refused by a seccomp filter): poll,
        # which, unlike a pidfd, takes an exited process for alive until its parent reaps it
        while _exists(pid):
            time.sleep(0.2)
        return
    # A pidfd turns readable when its process exits (a zombie counts) and, unlike a pid, is never reused.
    waiter = select.poll()
    waiter.register(pidfd, select.POLLIN)
    waiter.poll()


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it exists
        pass
    return True
