"""The fault suite: a chair in its own process, its inputs' processes killed, timed from outside.

Bounded in count and time, loopback only. The same rig gives `tandem bench`'s fault figures
(``console.benchmarks.faults``), there with 20 trials per case with and without load.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from console.benchmarks.faults import ASSISTANT_RELEASE_BOUND_S, USER_STOP_BOUND_S, measure, results

pytestmark = pytest.mark.slow  # and real-time: listed in conftest.REALTIME_FILES


def test_killed_inputs_stop_and_release_the_chair_within_their_bounds_under_a_flood(tmp_path: Path) -> None:
    """User device SIGKILLed → chair stopped ≤ 100 ms; assistant's → released ≤ 200 ms, while
    5 000 junk messages a second and five near-4 MB payloads a second hit the command keys; and
    no state after a stop carries a non-zero command."""
    run = measure(4, load=True, recordings=tmp_path)
    assert not any(math.isnan(x) for x in run.user_stop_s + run.assistant_release_s), run
    assert max(run.user_stop_s) <= USER_STOP_BOUND_S, run.user_stop_s
    assert max(run.assistant_release_s) <= ASSISTANT_RELEASE_BOUND_S, run.assistant_release_s
    assert run.late_commands == 0
    assert run.refused > 1000  # the flood did reach the chair, and was refused or dropped unread
    entries = results(run)  # what `tandem bench` prints of it
    assert {e.name for e in entries} >= {"faults: kill → user stop p99, under 5000 msg/s + 5 × 4.1 MB/s",
                                         "faults: kill → assistant release p99, under 5000 msg/s + 5 × 4.1 MB/s"}
    assert all(math.isfinite(e.ours) and e.peer > 0 for e in entries)
