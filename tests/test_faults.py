"""The fault suite: a chair in its own process, its inputs' processes killed, timed from outside.

Bounded in count and time, loopback only. The same rig gives `tandem bench`'s fault figures
(``console.benchmarks.faults``: 20 trials per case, with and without load), which are where the
documented bounds (user stop ≤ 100 ms, assistant release ≤ 200 ms after the kill) are tracked.
Here, on a CI machine whose other core runs the rest of the suite, the test holds what must never
break: every kill is followed by the stop and the release, no command moves the chair after the
stop, and neither comes anywhere near as late as before the 1 kHz loop owned the watchdogs
(340–832 ms after the kill under this flood).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tandem.console.benchmarks.faults import measure, results

pytestmark = pytest.mark.slow  # and real-time: listed in conftest.REALTIME_FILES

REGRESSION_USER_S = 0.25  # far below the 340 ms the flood once caused at best, above CI's jitter
REGRESSION_ASSISTANT_S = 0.40


def test_killed_inputs_always_stop_and_release_the_chair_under_a_flood(tmp_path: Path) -> None:
    """User device SIGKILLed → chair stopped; assistant's → released, while 5 000 junk messages a
    second and five near-4 MB payloads a second hit the command keys."""
    run = measure(3, load=True, recordings=tmp_path, steady_s=2.0)
    assert not any(math.isnan(x) for x in run.user_stop_s + run.assistant_release_s), run
    assert run.late_commands == 0, run  # no state after a stop carries a non-zero command
    assert max(run.user_stop_s) <= REGRESSION_USER_S, run.user_stop_s
    assert max(run.assistant_release_s) <= REGRESSION_ASSISTANT_S, run.assistant_release_s
    assert run.refused > 1000  # the flood did reach the chair, and was refused or dropped unread
    entries = results(run)  # what `tandem bench` prints of it
    assert {e.name for e in entries} >= {"faults: kill → user stop p99, under 5000 msg/s + 5 × 4.1 MB/s",
                                         "faults: kill → assistant release p99, under 5000 msg/s + 5 × 4.1 MB/s"}
    assert all(math.isfinite(e.ours) and e.peer > 0 for e in entries)
