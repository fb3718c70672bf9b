"""Benchmarks for `tandem bench`: every figure is ours beside a peer measured in the same run.

Each topic module here defines ``run(*, quick: bool) -> list[BenchResult]`` and is listed in
``BENCH_MODULES``. ``ratio`` is always ``ours / peer``; ``better`` says which direction wins.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

BENCH_MODULES: tuple[str, ...] = (
    "tandem.console.benchmarks.simulation",
    "tandem.console.benchmarks.negotiation",
    "tandem.console.benchmarks.safety_layer",
    "tandem.console.benchmarks.localisation",
    "tandem.console.benchmarks.camera",
    "tandem.console.benchmarks.sensors",
    "tandem.console.benchmarks.transport",
    "tandem.console.benchmarks.gp",
    "tandem.console.benchmarks.runtime",
    "tandem.console.benchmarks.faults",
    "tandem.console.benchmarks.review",
)
#: topics that need an extra (common/extras.py): skipped, and said so, where it is not installed
BENCH_EXTRAS: dict[str, str] = {"tandem.console.benchmarks.review": "figures"}


@dataclass(frozen=True)
class BenchResult:
    name: str
    ours: float
    peer: float
    unit: str
    better: str = "lower"  # "lower" for costs, "higher" for rates
    peer_name: str = ""
    note: str = ""

    @property
    def ratio(self) -> float:
        return self.ours / self.peer if self.peer else float("nan")

    def as_dict(self) -> dict:
        out = asdict(self)
        out["ratio"] = self.ratio
        return out


def time_per_call(fn: Callable[[], object], *, min_time_s: float = 0.2, repeats: int = 5) -> float:
    """Best-of-``repeats`` mean seconds per call, each repeat running for at least ``min_time_s``.

    The minimum over repeats is the least noisy estimate on a shared machine.
    """
    fn()  # warm up caches and lazy initialisation
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time_s / repeats or n >= 1 << 20:
            break
        n *= 2
    best = elapsed / n
    for _ in range(repeats - 1):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best
