"""The laser safety layer's cost per control tick, beside the same check beam by beam in Python.

Ours: :func:`chair_runtime.safety_layer.limit_command` on a 720-beam scan of a room with a wall
1.2 m ahead of the nose (within reach, clear: every arc sample is checked) and 0.4 m ahead (the
layer limiting), at full forward speed with a slight turn.
Peer: :func:`reference_scale`, the module's four steps written in plain Python floats, one beam
and one arc sample at a time (what a first implementation would be; the tests hold the two equal).
Budget: the control tick is 50 ms.
"""

from __future__ import annotations

import math

import numpy as np

from tandem.chair_runtime.footprint import ChairParams
from tandem.chair_runtime.safety_layer import SafetyLayerParams, limit_command
from tandem.console.benchmarks import BenchResult, time_per_call


def reference_scale(command: tuple[float, float], points: list[tuple[float, float]], *,
                    chair: ChairParams, params: SafetyLayerParams) -> float:
    """The layer's scale, computed with floats and loops (the benchmark's peer, the tests' oracle)."""
    v, w = command
    if v == 0.0 and w == 0.0:
        return 1.0
    hl, hw = chair.length / 2, chair.width / 2
    corner = math.hypot(hl, hw)
    beta = min(chair.a_max / abs(v) if v else math.inf, chair.alpha_max / abs(w) if w else math.inf)
    need = params.latency_s + 1.0 / (2.0 * beta)
    speed = abs(v) + abs(w) * corner
    d_tau = params.step_m / speed

    def distance(px: float, py: float) -> float:
        qx, qy = abs(px) - hl, abs(py) - hw
        return math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)

    reach = corner + params.margin_m + speed * need
    near = [(x, y) for x, y in points if math.isfinite(x) and math.isfinite(y) and x * x + y * y <= reach * reach]
    start = [distance(x, y) for x, y in near]
    free = math.inf
    for k in range(1, math.ceil(need / d_tau) + 1):
        tau = k * d_tau
        th = w * tau
        if abs(w) < 1e-9:
            ox, oy = v * tau, 0.0
        else:
            ox, oy = v / w * math.sin(th), v / w * (1.0 - math.cos(th))
        c, s = math.cos(th), math.sin(th)
        for (x, y), d0 in zip(near, start):
            dx, dy = x - ox, y - oy
            d = distance(c * dx + s * dy, -s * dx + c * dy)
            if d < params.margin_m and d < d0 - 1e-9:
                free = max(0.0, tau - d_tau)
                break
        if free < math.inf:
            break
    if free >= need:
        return 1.0
    lat = params.latency_s
    return min(1.0, max(0.0, beta * (math.sqrt(lat * lat + 2.0 * free / beta) - lat)))


def room_scan(n_beams: int = 720, ahead_m: float = 1.2) -> np.ndarray:
    """Returns of a 360° scan in a 2.4 m × 6 m corridor-like room, the chair's nose towards a wall."""
    angles = np.linspace(-math.pi, math.pi, n_beams, endpoint=False)
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        to_x = np.where(c > 0, (ahead_m + 0.55) / c, np.where(c < 0, -4.0 / c, np.inf))
        to_y = np.where(s != 0, 1.2 / np.abs(s), np.inf)
    r = np.minimum(to_x, to_y)
    return np.stack([r * c, r * s], axis=-1)


def run(*, quick: bool) -> list[BenchResult]:
    chair, params = ChairParams(), SafetyLayerParams()
    command = (chair.v_max, 0.2 * chair.w_max)
    out = []
    for ahead_m in (1.2, 0.4):  # within reach but clear (every arc sample checked), and limiting
        scan = room_scan(ahead_m=ahead_m)
        points = [(float(x), float(y)) for x, y in scan]
        ours = time_per_call(lambda: limit_command(command, scan, chair=chair, params=params),
                             min_time_s=0.05 if quick else 0.3)
        peer = time_per_call(lambda: reference_scale(command, points, chair=chair, params=params),
                             min_time_s=0.05 if quick else 0.3, repeats=3)
        scale = limit_command(command, scan, chair=chair, params=params).scale
        out.append(BenchResult(f"safety layer: limit one command (720 beams, wall {ahead_m} m ahead)", ours * 1e3,
                               peer * 1e3, "ms", peer_name="the same check in plain Python, beam by beam",
                               note=f"scale {scale:.2f} of the command; budget: the 25 ms I/O period it runs in"))
    return out
