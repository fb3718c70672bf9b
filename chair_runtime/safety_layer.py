"""A laser safety layer: the velocity command scaled so the chair can stop before any return.

Pure: a command, the latest combined scan's points in the chair frame and the chair's limits in;
the admissible command out. In the style of the dynamic window's admissible velocities, on the
commanded arc only (the layer never steers, it only slows):

1. The command ``(v, ω)`` keeps its arc when scaled by ``k ∈ [0, 1]`` (both components alike), so
   one number, the *progress* τ (seconds at the full command), says where the chair is on it:
   ``pose(τ) = (v/ω · sin ωτ, v/ω · (1 − cos ωτ), ωτ)``.
2. Stopping from scale ``k`` costs ``τ_stop(k) = k·L + k² / (2β)``: the latency ``L`` (the scan's
   age plus a control period) at full speed, then braking at ``β = min(a_max/|v|, α_max/|ω|)``
   (the tighter of the linear and angular deceleration limits, in scale per second).
3. ``τ_free`` is the first progress at which any return comes within ``margin`` of the footprint
   rectangle *and* nearer than it was at the start (a return already that near blocks only a
   motion towards it: the chair may always back away or turn clear).
4. ``k = max{k ≤ 1 : τ_stop(k) ≤ τ_free}`` — the root of the quadratic — so the command is
   untouched whenever the stop fits in the free arc, and is never increased or reversed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.footprint import ChairParams
from tandem.common.errors import InputError


@dataclass(frozen=True)
class SafetyLayerParams:
    """``latency_s``: how old the scan may be plus how long until the next command (10 Hz lasers,
    20 Hz control → 0.1 + 0.05 s). ``margin_m``: kept between the footprint and any return.
    ``step_m``: the arc is checked at most this far apart (at the footprint's corners)."""

    latency_s: float = 0.15
    margin_m: float = 0.05
    step_m: float = 0.02

    def __post_init__(self) -> None:
        for name in ("latency_s", "margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"safety layer: {name} must be finite and ≥ 0, got {v}")
        if not (math.isfinite(self.step_m) and 0.0 < self.step_m <= self.margin_m + 0.05):
            raise InputError(f"safety layer: step_m must be in (0, margin_m + 0.05], got {self.step_m}")


@dataclass(frozen=True)
class Limit:
    """What the layer did: ``command`` = ``scale`` × the command; ``free_s`` is the free progress
    along its arc (seconds at the full command; inf when nothing is within reach)."""

    command: np.ndarray
    scale: float
    free_s: float

    @property
    def limiting(self) -> bool:
        return self.scale < 1.0


def stopping_progress(scale: float | np.ndarray, *, latency_s: float, beta: float) -> float | np.ndarray:
    """τ_stop(k) = k·L + k²/(2β): progress covered from scale ``k`` until standstill."""
    return scale * latency_s + scale * scale / (2.0 * beta)


def arc_poses(v: float, w: float, times: npt.ArrayLike) -> np.ndarray:
    """(K, 3) unicycle poses after ``times`` (s, or progress) at constant (v, ω) from the origin.

    x = v sin(ωt)/ω, y = v (1 − cos ωt)/ω, written with sinc so that ω → 0 is the straight line
    with no threshold. One function for the safety layer's stopping arc and the simulated
    assistant's look-ahead.
    """
    return np.stack(arc_components(v, w, np.asarray(times, dtype=float)), axis=-1)


def arc_components(v: float, w: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``arc_poses``' x, y and heading as separate contiguous arrays (for compiled loops)."""
    a = w * t
    x = v * t * _sinc(a / np.pi)
    y = v * t * np.sin(a / 2.0) * _sinc(a / (2.0 * np.pi))
    return x, y, a


_EPS = float(np.finfo(float).eps)  # where np.sinc puts πx = 0


def _sinc(x: np.ndarray) -> np.ndarray:
    """np.sinc's operations (sin(πx)/(πx), πx = 0 taken as the float epsilon) without its
    per-call type inspection."""
    y = np.pi * x
    y = np.where(y, y, _EPS)
    return np.sin(y) / y


def rectangle_distance(points: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
    """Signed distance of body-frame ``points`` (..., 2) to the rectangle (negative inside)."""
    qx = np.abs(points[..., 0]) - half_length
    qy = np.abs(points[..., 1]) - half_width
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0)


def free_progress(v: float, w: float, points: np.ndarray, *, chair: ChairParams, margin_m: float,
                  step_m: float, horizon_s: float) -> float:
    """The first progress ≤ ``horizon_s`` at which a return enters the margin while getting nearer
    than at the start (one step before it, to be safe); ``inf`` when none does."""
    hl, hw = 0.5 * chair.length, 0.5 * chair.width
    corner = math.hypot(hl, hw)
    speed = abs(v) + abs(w) * corner  # the fastest any footprint point moves, per second of progress
    if speed <= 0.0 or len(points) == 0:
        return math.inf
    reach = corner + margin_m + speed * horizon_s  # nothing farther can be met within the horizon
    near = points[np.einsum("ij,ij->i", points, points) <= reach * reach]
    if len(near) == 0:
        return math.inf
    d_tau = step_m / speed
    taus = np.arange(1, math.ceil(horizon_s / d_tau) + 1) * d_tau
    poses = arc_poses(v, w, taus)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    dx, dy = near[None, :, 0] - poses[:, None, 0], near[None, :, 1] - poses[:, None, 1]
    local = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)  # each return in each pose's frame
    d = rectangle_distance(local, hl, hw)
    d0 = rectangle_distance(near, hl, hw)
    blocked = ((d < margin_m) & (d < d0[None, :] - 1e-9)).any(axis=1)
    hit = np.flatnonzero(blocked)
    return math.inf if len(hit) == 0 else float(max(0.0, taus[hit[0]] - d_tau))


def limit_command(command: npt.ArrayLike, points: npt.ArrayLike, *, chair: ChairParams | None = None,
                  params: SafetyLayerParams | None = None) -> Limit:
    """Scale ``command`` = (v m/s, ω rad/s) so the chair stops before the returns ``points``
    ((n, 2), metres in the chair frame: x forward, y left) — see the module's four steps."""
    chair = chair or ChairParams()
    params = params or SafetyLayerParams()
    cmd = np.asarray(command, dtype=float)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if cmd.shape != (2,) or not np.isfinite(cmd).all():
        raise InputError(f"safety layer: command must be a finite (v, ω), got {command!r}")
    pts = pts[np.isfinite(pts).all(axis=1)]  # no return on a beam (inf / NaN) is no obstacle
    v, w = float(cmd[0]), float(cmd[1])
    if v == 0.0 and w == 0.0:
        return Limit(cmd.copy(), 1.0, math.inf)
    beta = min(chair.a_max / abs(v) if v else math.inf, chair.alpha_max / abs(w) if w else math.inf)
    need = float(stopping_progress(1.0, latency_s=params.latency_s, beta=beta))
    free = free_progress(v, w, pts, chair=chair, margin_m=params.margin_m, step_m=params.step_m, horizon_s=need)
    if free >= need:
        return Limit(cmd.copy(), 1.0, free)
    lat = params.latency_s
    scale = beta * (math.sqrt(lat * lat + 2.0 * free / beta) - lat)  # the root of τ_stop(k) = τ_free
    scale = min(1.0, max(0.0, scale))
    return Limit(cmd * scale, scale, free)
