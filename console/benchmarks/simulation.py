"""Full-stack simulation speed: simulated seconds per wall second, camera off.

The peer is the same session with the 1 kHz negotiation stepped tick by tick (the
straightforward implementation) instead of the exact multi-step transition, measured in the
same run; both drive the identical session (same subject, seed and result).
"""

from __future__ import annotations

import time

from console.benchmarks import BenchResult


def _speed(config, seconds: float) -> float:
    from chair_runtime.session import SimulatedSession

    session = SimulatedSession(config)
    t0 = time.perf_counter()
    while session.t < seconds:
        session.tick()
    return session.t / (time.perf_counter() - t0)


def run(*, quick: bool) -> list[BenchResult]:
    from chair_runtime.session import SessionConfig

    seconds = 10.0 if quick else 40.0
    ours = _speed(SessionConfig(assist="human", subject=1), seconds)
    peer = _speed(SessionConfig(assist="human", subject=1, haptics_single_step=True), seconds / 4)
    return [
        BenchResult(
            name="full-stack simulation (camera off)",
            ours=ours, peer=peer, unit="x real time", better="higher",
            peer_name="same session, negotiation single-stepped",
            note=f"{seconds:.0f} s simulated (peer {seconds / 4:.0f} s); target ≥ 20x real time",
        )
    ]
