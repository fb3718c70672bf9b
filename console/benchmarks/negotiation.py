"""Haptic negotiation costs: one 1 kHz step, and a 50-step control tick by the LTI path.

Peers: the same step written with plain Python floats (what a hand-coded haptic loop would do),
and 50 single steps of the coupled NIP + devices system.
"""

from __future__ import annotations

import math

from tandem.chair_runtime.hands import CoupledHaptics
from tandem.chair_runtime.modes import Feedback
from tandem.chair_runtime.negotiation import HapticNegotiation, NegotiationParams
from tandem.console.benchmarks import BenchResult, time_per_call

Pair = tuple[float, float]


def reference_step(
    p: NegotiationParams,
    nip: Pair,
    nip_vel: Pair,
    hip1: Pair,
    hip1_vel: Pair,
    hip2: Pair,
    hip2_vel: Pair,
    haptic: bool,
) -> tuple[Pair, Pair, Pair, Pair]:
    """Eq. 1–2 and 8 in floats: (nip, nip_vel, f_d1, f_d2) after one tick, clamp and end stop included."""
    new_x, new_v, fd1, fd2 = [], [], [], []
    for i in range(2):
        f1 = p.kp_hn * (hip1[i] - nip[i]) + p.kd_hn * (hip1_vel[i] - nip_vel[i])
        f2 = p.kp_hn * (hip2[i] - nip[i]) + p.kd_hn * (hip2_vel[i] - nip_vel[i])
        fo = -p.kp_no * nip[i] - p.kd_no * nip_vel[i]
        a = (f1 + f2 + fo) / p.mass
        v = nip_vel[i] + a * p.dt
        x = nip[i] + nip_vel[i] * p.dt + a * p.dt * p.dt
        if abs(x) > 1.0:
            x, v = math.copysign(1.0, x), 0.0
        new_x.append(x)
        new_v.append(v)
        fd1.append(-f1 if haptic else -p.kp_hn * hip1[i] - p.kd_hn * hip1_vel[i])
        fd2.append(-f2)
    out = []
    for f in (fd1, fd2):
        norm = math.hypot(f[0], f[1])
        scale = min(1.0, p.force_limit / norm) if p.force_limit is not None and norm > 0.0 else 1.0
        out.append((f[0] * scale, f[1] * scale))
    return (new_x[0], new_x[1]), (new_v[0], new_v[1]), out[0], out[1]


def run(*, quick: bool) -> list[BenchResult]:
    min_time = 0.05 if quick else 0.3
    p = NegotiationParams()
    h1, v1, h2, v2 = (0.6, 0.2), (0.1, 0.0), (0.3, -0.4), (0.0, 0.05)

    neg = HapticNegotiation(p)
    ours_step = time_per_call(lambda: neg.step(h1, v1, h2, v2, Feedback.HAPTIC), min_time_s=min_time)
    state = [(0.0, 0.0), (0.0, 0.0)]

    def peer() -> None:
        x, v, _, _ = reference_step(p, state[0], state[1], h1, v1, h2, v2, True)
        state[0], state[1] = x, v

    peer_step = time_per_call(peer, min_time_s=min_time)

    i1, i2 = (0.7, 0.2), (0.1, -0.3)
    results = [
        BenchResult(
            name="negotiation step (NIP, 1 tick)",
            ours=ours_step * 1e6,
            peer=peer_step * 1e6,
            unit="µs",
            peer_name="plain-Python floats",
            note="numpy 2-vectors with input checks; ours is the API, the peer a bare loop",
        )
    ]
    for label, make, how in (
        ("NIP only", lambda: HapticNegotiation(p),
         "cached LTI transition, checked for clamp / end stops at every tick"),
        ("NIP + 2 devices", lambda: CoupledHaptics(p), "every tick compiled, clamp and end stops included"),
    ):
        lti, single = make(), make()
        if isinstance(lti, HapticNegotiation):
            fast = lambda: lti.advance(50, h1, v1, h2, v2, Feedback.HAPTIC)  # noqa: E731
            slow = lambda: [single.step(h1, v1, h2, v2, Feedback.HAPTIC) for _ in range(50)]  # noqa: E731
        else:
            fast = lambda: lti.advance(50, i1, i2, Feedback.HAPTIC)  # noqa: E731
            slow = lambda: [single.step(i1, i2, Feedback.HAPTIC) for _ in range(50)]  # noqa: E731
        results.append(
            BenchResult(
                name=f"advance 50 ticks ({label})",
                ours=time_per_call(fast, min_time_s=min_time) * 1e6,
                peer=time_per_call(slow, min_time_s=min_time) * 1e6,
                unit="µs",
                peer_name="50 single steps",
                note=how,
            )
        )
    return results
