"""Deadline loops: a step called every period on absolute deadlines, and its period error.

Used by the chair runtime's loops and by the haptic process's 1 kHz loop alike.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np


SWITCH_INTERVAL_S = 2e-4
"""The GIL hand-over interval for a process hosting the 1 kHz loop (Python's default is 5 ms,
which would let any other thread hold the haptic loop for five periods)."""

RUNTIME_NICE = -5
"""The chair process's nice value where permitted: ahead of ordinary processes (a browser, a
flood of network input being parsed elsewhere on the box), behind the haptic loop's SCHED_FIFO."""


def prioritise_chair_process(*, nice: int = RUNTIME_NICE) -> int:
    """Schedule this process as a chair's runtime: GIL hand-overs every :data:`SWITCH_INTERVAL_S`
    and, when the OS permits, ``nice`` (never lowered below what it is). The nice value now."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    current = os.nice(0)
    if nice < current:
        try:
            return os.nice(nice - current)
        except OSError:  # not root and no CAP_SYS_NICE: run as is
            pass
    return current


class PeriodStats:
    """Period error of a periodic loop: |Δt_k − T| between successive wake-ups, over a window.

    Kept in a ring of the last ``window`` periods (numbers for the health message, not a log)."""

    def __init__(self, period_s: float, window: int = 10_000) -> None:
        self.period_s = float(period_s)
        self._errors: deque[float] = deque(maxlen=window)
        self._last: float | None = None
        self.ticks = 0
        self.overruns = 0  # deadlines skipped because the loop fell more than a period behind

    def wake(self, t: float) -> None:
        if self._last is not None:
            self._errors.append(abs((t - self._last) - self.period_s))
        self._last = t
        self.ticks += 1

    def reset(self) -> None:
        """Start a new measurement window (e.g. once a console is connected)."""
        self._errors.clear()
        self._last = None
        self.ticks = self.overruns = 0

    @property
    def samples(self) -> int:
        """Period errors in the window (one per interval between wake-ups, none across a skip)."""
        return len(self._errors)

    def skipped(self, n: int) -> None:
        self.overruns += n
        self._last = None  # the next interval spans the gap: not a period

    def percentiles(self, q: tuple[float, ...] = (50.0, 99.0)) -> tuple[float, ...]:
        """Period error percentiles in seconds (NaN before two wake-ups)."""
        if not self._errors:
            return tuple(math.nan for _ in q)
        return tuple(float(v) for v in np.percentile(np.fromiter(self._errors, float), q))


def run_periodic(period_s: float, step: Callable[[float], None], stop: threading.Event,
                 stats: PeriodStats | None = None, *, clock: Callable[[], float] = time.perf_counter,
                 spin_s: float = 0.0) -> None:
    """Call ``step(now)`` every ``period_s`` on absolute deadlines until ``stop`` is set.

    Sleeping to a deadline (not for a period) keeps the rate exact whatever ``step`` costs; a loop
    that fell more than one period behind skips the missed deadlines instead of bursting. With
    ``spin_s`` the sleep ends that long before the deadline and the rest is busy-waited: the
    sleep's wake-up latency (tens of µs, more under load) is hidden, at the cost of a core."""
    deadline = clock() + period_s
    while not stop.is_set():
        delay = deadline - clock()
        if delay > spin_s:
            time.sleep(delay - spin_s)
        while spin_s and clock() < deadline:
            pass
        now = clock()
        if stats is not None:
            stats.wake(now)
        step(now)
        deadline += period_s
        behind = clock() - deadline
        if behind > period_s:  # resume on the first deadline still ahead
            missed = int(behind // period_s) + 1
            deadline += missed * period_s
            if stats is not None:
                stats.skipped(missed)
