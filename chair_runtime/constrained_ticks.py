"""Many ticks of a linear map with a force clamp and end stops, compiled: the inner loop of
``hands.CoupledHaptics.advance``.

Its own module so that only what advances many ticks at once (the simulator, a lockstep runtime)
loads numba; the 1 kHz haptic process steps one tick at a time and never imports this.
"""

from __future__ import annotations

import math

import numpy as np

from tandem.common.compiled import F64, I64, IVEC, MAT_ANY, compiled


@compiled(MAT_ANY(MAT_ANY, MAT_ANY, MAT_ANY, I64, F64, IVEC, IVEC, F64, F64, F64))
def constrained_ticks(a_render: np.ndarray, bu: np.ndarray, s0: np.ndarray, k: int, limit: float,
                      clamped_rows: np.ndarray, stop_rows: np.ndarray, dx: float, dv: float,
                      bound: float) -> np.ndarray:
    """k ticks of s ← A s + B u, each followed by the clamp and the end stops.

    ``a_render`` (n + m, n) is A's n rows, then one rendered-force row per device, so that one
    product gives the next state and the forces the devices render at this one; ``bu`` (n, d) is
    B u. Device j (its force row n + j) is clamped when it is listed: ``clamped_rows[j]`` is its
    position row, the next its velocity's; a force f beyond ``limit`` is rendered as limit along f,
    which moves them by (f' − f)·dx and (f' − f)·dv (dx = Δt²/m, dv = Δt/m). ``stop_rows`` are the
    position rows that end stops hold to ±``bound``, zeroing the velocity (the next row).

    Compiled: on a (6, 2) state numpy's per-call overhead, not arithmetic, is the cost, and the
    simulator runs 1000 ticks a simulated second.
    """
    n, d = s0.shape
    s = s0.copy()
    z = np.empty((a_render.shape[0], d))
    for _ in range(k):
        for i in range(a_render.shape[0]):
            for c in range(d):
                acc = 0.0
                for j in range(n):
                    acc += a_render[i, j] * s[j, c]
                z[i, c] = acc
        for i in range(n):
            for c in range(d):
                s[i, c] = z[i, c] + bu[i, c]
        for device in range(clamped_rows.shape[0]):
            row, sq = clamped_rows[device], 0.0
            for c in range(d):
                sq += z[n + device, c] * z[n + device, c]
            if sq > limit * limit:
                gain = limit / math.sqrt(sq) - 1.0
                for c in range(d):
                    s[row, c] += gain * dx * z[n + device, c]
                    s[row + 1, c] += gain * dv * z[n + device, c]
        for row in stop_rows:
            for c in range(d):
                if abs(s[row, c]) > bound:
                    s[row, c] = math.copysign(bound, s[row, c])
                    s[row + 1, c] = 0.0
    return s
