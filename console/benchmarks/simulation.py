"""Full-stack simulation speed: simulated seconds per wall second, camera off.

The peer is the same session with the 1 kHz negotiation stepped tick by tick (the
straightforward implementation) instead of the exact multi-step transition, measured in the
same run; both drive the identical session (same subject, seed and result). Like every other
entry (``time_per_call``), each figure is the best of a few repeats: on a shared machine noise
only ever adds wall time, so the fastest run is the least noisy estimate of the code's speed.
"""

from __future__ import annotations

import time

from tandem.chair_runtime.session import SessionConfig, SimulatedSession
from tandem.console.benchmarks import BenchResult


REPEATS = 3


def _speed(config, seconds: float, repeats: int = REPEATS) -> float:
    """Best of ``repeats`` fresh runs of the same (deterministic) session: simulated s per wall s."""
    best = 0.0
    for _ in range(repeats):
        session = SimulatedSession(config)
        t0 = time.perf_counter()
        while session.t < seconds:
            session.tick()
        best = max(best, session.t / (time.perf_counter() - t0))
    return best


def run(*, quick: bool) -> list[BenchResult]:
    seconds = 10.0 if quick else 40.0
    ours = _speed(SessionConfig(assist="human", subject=1), seconds)
    peer = _speed(SessionConfig(assist="human", subject=1, haptics_single_step=True), seconds / 4)
    return [
        BenchResult(
            name="full-stack simulation (camera off)",
            ours=ours, peer=peer, unit="x real time", better="higher",
            peer_name="same session, negotiation single-stepped",
            note=f"best of {REPEATS} runs of {seconds:.0f} s simulated (peer {seconds / 4:.0f} s); target ≥ 40x real time",
        )
    ]
