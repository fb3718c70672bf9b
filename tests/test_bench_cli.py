"""``tandem bench --quick --json`` end to end: every topic runs and every entry carries its peer."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from tandem.console.benchmarks import BENCH_MODULES


@pytest.mark.slow
def test_bench_quick_json_has_a_measured_peer_for_every_entry() -> None:
    """Every topic but the fault trials (tests/test_faults.py runs their rig and their entries)."""
    out = subprocess.run([sys.executable, "-m", "tandem.console", "bench", "--quick", "--json", "--skip", "faults"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    entries = json.loads(out.stdout)  # stdout is the JSON alone (no viser banner): pipeable to jq
    assert len(entries) >= 2 * (len(BENCH_MODULES) - 1)
    assert not any(e["name"].startswith("faults:") for e in entries)
    for e in entries:
        assert {"name", "ours", "peer", "ratio", "unit", "peer_name"} <= set(e), e
        assert math.isfinite(e["ours"]) and math.isfinite(e["peer"]) and e["peer"] > 0, e
        assert e["ratio"] == pytest.approx(e["ours"] / e["peer"]), e
        assert e["peer_name"], e
    names = " ".join(e["name"] for e in entries)
    for topic in ("gp predict", "gp fit", "amcl", "negotiation step", "full-stack simulation",
                  "1 kHz loop", "round_trip", "state rate", "review: open"):
        assert topic in names, topic
