"""Haptic negotiation (paper §3.2, eq. 1–2; feedback conditions §5.1, eq. 8).

Two haptic interaction points (HIP₁ the user's, HIP₂ the assistant's) pull a negotiated interface
point (NIP) through zero-rest-length spring-dampers; a third spring-damper centres the NIP like a
sprung joystick. The NIP position is the chair's velocity command. Every vector is a 2-vector in
(linear, angular) order, normalised to [−1, 1] per axis, forces in N.

Conventions of this module:

* A step evaluates the forces at the start of the tick (they are what the devices render during
  it) and integrates the NIP to the end of the tick. ``NegotiationState`` therefore holds the
  forces of the tick and the NIP at its end.
* Rendered forces are clamped by their vector norm (the Falcon's 9 N continuous limit); the
  forces acting on the NIP are never clamped — they are the paper's F_H1N, F_H2N, F_ON.
* The deadband acts only on the velocity command read from the NIP, never on the NIP dynamics.
* The NIP is kept inside [−1, 1] per axis. The paper says normalisation "guarantees" this; that
  holds for the static equilibrium, x_NIP = Kp_hn (x_HIP1 + x_HIP2) / (2 Kp_hn + Kp_no), at most
  2/3 with the paper's gains, but not for transients: the NIP is lightly damped (ζ ≈ 0.05) and
  overshoots when the HIPs move fast. We treat ±1 as an end stop: clip the position and zero the
  velocity of an axis that would leave it (an inelastic stop, like a joystick's mechanical limit).

Between control ticks the HIP targets are held and all springs are linear, so the system is
linear time-invariant and N integrator steps are one matrix product (``AffineRecurrence``). The
matrices are read off the same one-step map that ``step`` uses, by stepping basis vectors, so the
two cannot disagree; the fast path only runs while no clip or clamp would act.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.modes import Feedback
from tandem.common.errors import InputError

WORKSPACE_BOUND = 1.0  # normalised device / NIP range, per axis

DeadbandMode = Literal["axis", "norm"]


@dataclass(frozen=True)
class NegotiationParams:
    """Gains and limits; defaults are the paper's (§3.2) and the Falcon's 9 N continuous force."""

    kp_hn: float = 15.0  # N/m, HIP ↔ NIP spring
    kd_hn: float = 0.25  # N·s/m, HIP ↔ NIP damper
    kp_no: float = 15.0  # N/m, NIP ↔ origin spring (sprung joystick)
    kd_no: float = 0.2  # N·s/m, NIP ↔ origin damper
    mass: float = 1.0  # kg, NIP
    dt: float = 1e-3  # s, haptic loop period (1 kHz)
    force_limit: float | None = 9.0  # N, norm of each rendered force; None renders unclamped
    deadband: float = 0.3  # command magnitudes below this do not move the chair
    deadband_mode: DeadbandMode = "axis"  # "axis": per component; "norm": on the 2-vector norm

    def __post_init__(self) -> None:
        for name in ("kp_hn", "kd_hn", "kp_no", "kd_no"):
            check_number(f"negotiation.{name}", getattr(self, name), minimum=0.0)
        check_number("negotiation.mass", self.mass, minimum=0.0, strict=True)
        check_number("negotiation.dt", self.dt, minimum=0.0, strict=True)
        if self.force_limit is not None:
            check_number("negotiation.force_limit", self.force_limit, minimum=0.0, strict=True)
        check_number("negotiation.deadband", self.deadband, minimum=0.0)
        if self.deadband >= 1.0:
            raise InputError(f"negotiation.deadband: must be < 1, got {self.deadband}")
        if self.deadband_mode not in ("axis", "norm"):
            raise InputError(f"negotiation.deadband_mode: must be 'axis' or 'norm', got {self.deadband_mode!r}")


@dataclass(frozen=True)
class NegotiationState:
    """One haptic tick: the forces acting during it and the NIP at its end, (linear, angular)."""

    nip: np.ndarray
    nip_vel: np.ndarray
    f_h1n: np.ndarray  # user ↔ NIP force on the NIP (logged as F_HIP1; FU = mean ‖·‖)
    f_h2n: np.ndarray  # assistant ↔ NIP force on the NIP (F_HIP2; FA)
    f_on: np.ndarray  # centring force on the NIP
    f_d1: np.ndarray  # force rendered on the user's device (after the clamp)
    f_d2: np.ndarray  # force rendered on the assistant's device (after the clamp)


# -- the equations, shape-agnostic (elementwise; the last axis is (linear, angular)) ------------


def coupling_forces(
    p: NegotiationParams,
    hip1: np.ndarray,
    hip1_vel: np.ndarray,
    hip2: np.ndarray,
    hip2_vel: np.ndarray,
    nip: np.ndarray,
    nip_vel: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 1: (F_H1N, F_H2N, F_ON), the three forces on the NIP."""
    f_h1n = p.kp_hn * (hip1 - nip) + p.kd_hn * (hip1_vel - nip_vel)
    f_h2n = p.kp_hn * (hip2 - nip) + p.kd_hn * (hip2_vel - nip_vel)
    f_on = -p.kp_no * nip - p.kd_no * nip_vel
    return f_h1n, f_h2n, f_on


def rendered_forces(
    p: NegotiationParams,
    feedback: Feedback,
    hip1: np.ndarray,
    hip1_vel: np.ndarray,
    f_h1n: np.ndarray,
    f_h2n: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(F_d1, F_d2) before the clamp: H renders the reaction −F_HiN; NH ties HIP₁ to the origin (eq. 8)."""
    if feedback is Feedback.HAPTIC:
        f_d1 = -f_h1n
    elif feedback is Feedback.NONE:
        f_d1 = -p.kp_hn * hip1 - p.kd_hn * hip1_vel
    else:
        raise TypeError(f"feedback: must be a Feedback, got {feedback!r}")
    return f_d1, -f_h2n


def clamp_force(force: np.ndarray, limit: float | None) -> np.ndarray:
    """Scale each force (last axis) down to norm ``limit``, keeping its direction; None: unchanged."""
    if limit is None:
        return force
    if force.ndim == 1:  # one (2,) force, as every tick reports: Python floats, the same operations
        x, y = force.tolist()
        sq = x * x + y * y
        return force * (limit / math.sqrt(sq)) if sq > limit * limit else force
    sq = force[..., 0] * force[..., 0] + force[..., 1] * force[..., 1]
    over = sq > limit * limit
    if not over.any():  # the common case, and exactly the case the LTI path relies on
        return force
    scale = np.where(over, limit / np.sqrt(np.where(over, sq, 1.0)), 1.0)
    return force * scale[..., None]


def semi_implicit_euler(
    x: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2: v ← v + aΔt; x ← x + v_old Δt + aΔt² (= x + v_new Δt)."""
    return x + v * dt + a * (dt * dt), v + a * dt


def clip_to_workspace(
    x: np.ndarray, v: np.ndarray, bound: float = WORKSPACE_BOUND
) -> tuple[np.ndarray, np.ndarray]:
    """End stop at ±bound: an axis that left the range is put back on it and stopped.

    A no-op whenever |x| ≤ bound, which is what lets the LTI fast path test for it exactly.
    """
    out = np.abs(x) > bound
    if not out.any():
        return x, v
    return np.where(out, np.sign(x) * bound, x), np.where(out, 0.0, v)


def velocity_command(
    nip: npt.ArrayLike, *, deadband: float = 0.3, mode: DeadbandMode = "axis"
) -> np.ndarray:
    """(linear, angular) command in [−1, 1] from the NIP; magnitudes below ``deadband`` give 0.

    The paper zeroes small commands and otherwise uses the NIP position directly (no rescaling).
    """
    c = np.asarray(nip, dtype=float)
    if mode == "axis" and c.shape == (2,):  # one NIP, as every physics step asks: in floats
        x, y = (min(max(v, -1.0), 1.0) for v in c.tolist())
        return np.array([0.0 if abs(x) < deadband else x, 0.0 if abs(y) < deadband else y])
    c = np.clip(c, -1.0, 1.0)
    if mode == "axis":
        return np.where(np.abs(c) < deadband, 0.0, c)
    if mode == "norm":
        keep = np.hypot(c[..., 0], c[..., 1])[..., None] >= deadband
        return np.where(keep, c, 0.0)
    raise InputError(f"deadband_mode: must be 'axis' or 'norm', got {mode!r}")


# -- N steps at once --------------------------------------------------------------------------


def applied_command(command: np.ndarray, *, chair_stopped: bool) -> np.ndarray:
    """The command the chair gets: the negotiated one, or zero when the chair must stop."""
    return np.zeros(2) if chair_stopped else command


class AffineRecurrence:
    """s_{k+1} = A s_k + B u with u held: all k-step states by one product with cached powers.

    ``step(S, U)`` is the unconstrained one-step map, elementwise over trailing axes, linear with
    no offset. Stepping the identity gives A and B exactly as ``step`` computes them. With the
    homogeneous matrix M = [[A, B], [0, I]], the state after k steps is the top of M^k [s₀; u].
    """

    def __init__(self, step: Callable[[np.ndarray, np.ndarray], np.ndarray], n_state: int, n_input: int):
        self.n_state = n_state
        a = step(np.eye(n_state), np.zeros((n_input, n_state)))
        b = step(np.zeros((n_state, n_input)), np.eye(n_input))
        m = np.eye(n_state + n_input)
        m[:n_state, :n_state] = a
        m[:n_state, n_state:] = b
        self.matrix = m
        self._powers = m[None].copy()  # M^1 … M^K for the longest horizon asked so far

    @property
    def a(self) -> np.ndarray:
        return self.matrix[: self.n_state, : self.n_state]

    def powers(self, n: int) -> np.ndarray:
        """(n, d, d) stack M^1 … M^n, extended on demand and cached."""
        have = self._powers.shape[0]
        if n > have:
            grown = np.empty((n,) + self.matrix.shape)
            grown[:have] = self._powers
            for k in range(have, n):
                grown[k] = self.matrix @ grown[k - 1]
            self._powers = grown
        return self._powers[:n]

    def trajectory(self, s0: np.ndarray, u: np.ndarray, n: int) -> np.ndarray:
        """(n + 1, n_state, …) states before step 1 and after steps 1 … n."""
        z0 = np.concatenate([s0, u], axis=0)
        after = np.matmul(self.powers(n), z0)[:, : self.n_state]
        return np.concatenate([s0[None], after], axis=0)

    def run(
        self,
        s0: np.ndarray,
        u: np.ndarray,
        n: int,
        violates: Callable[[np.ndarray, np.ndarray], np.ndarray],
        single: Callable[[np.ndarray], tuple[np.ndarray, bool]],
        *,
        max_chunk: int = 1024,
    ) -> np.ndarray:
        """The state after n steps: LTI chunks while the map is linear, ``single`` where it is not.

        ``violates(starts, ends)`` gets (k, n_state, …) states at the start and end of k steps and
        marks (bool (k,)) the steps in which a nonlinearity (end stop, clamp) would act; everything
        before the first marked step is exact. ``single(s)`` is the true, constrained one-step map
        and says whether a nonlinearity acted in that step: single steps go on while one does
        (a user holding the stick against its stop keeps the clamp on for seconds), and the LTI
        path is tried again, in chunks that restart small and double, once a step was linear.
        Chunks bound the cached powers.
        """
        s, done, chunk = s0, 0, max_chunk
        while done < n:
            k = min(chunk, n - done)
            # The first step alone first: where a nonlinearity acts from the start (a hand held
            # against the clamp) the chunk's other states would go unused. Each state of a chunk
            # is its own product (M^j z₀), so looking at fewer of them changes no bit.
            traj = self.trajectory(s, u, 1 if done == 0 else k)
            bad = np.flatnonzero(violates(traj[:-1], traj[1:]))
            if done == 0 and k > 1 and not bad.size:
                traj = self.trajectory(s, u, k)
                bad = np.flatnonzero(violates(traj[:-1], traj[1:]))
            if not bad.size:
                s, done, chunk = traj[k], done + k, min(2 * chunk, max_chunk)
                continue
            j = int(bad[0])
            s, done, acted = traj[j], done + j, True
            while acted and done < n:
                s, acted = single(s)
                done += 1
            chunk = 16
        return s


# -- the NIP alone, HIPs given from outside -----------------------------------------------------


class HapticNegotiation:
    """The NIP driven by two HIPs given each tick (live devices, or a policy in HRI).

    ``step`` is one 1 kHz tick; ``advance`` takes n ticks with the HIPs held, exactly, through the
    LTI transition while the NIP stays off its end stops.
    """

    def __init__(
        self,
        params: NegotiationParams | None = None,
        *,
        nip: npt.ArrayLike = (0.0, 0.0),
        nip_vel: npt.ArrayLike = (0.0, 0.0),
    ):
        self.params = params if params is not None else NegotiationParams()
        self._nip = as_vec2(nip, "nip")
        self._nip_vel = as_vec2(nip_vel, "nip_vel")
        self._recurrences: dict[bool, AffineRecurrence] = {}

    @property
    def nip(self) -> np.ndarray:
        return self._nip.copy()

    @property
    def nip_vel(self) -> np.ndarray:
        return self._nip_vel.copy()

    def reset(self, nip: npt.ArrayLike = (0.0, 0.0), nip_vel: npt.ArrayLike = (0.0, 0.0)) -> None:
        self._nip = as_vec2(nip, "nip")
        self._nip_vel = as_vec2(nip_vel, "nip_vel")

    def velocity_command(self) -> np.ndarray:
        """The chair's (linear, angular) command in [−1, 1] from the current NIP, deadbanded."""
        return velocity_command(self._nip, deadband=self.params.deadband, mode=self.params.deadband_mode)

    def _update(self, nip, nip_vel, h1, v1, h2, v2, assistant_active: bool):
        """Unconstrained tick: forces at the start, NIP at the end (eq. 1–2)."""
        p = self.params
        f_h1n, f_h2n, f_on = coupling_forces(p, h1, v1, h2, v2, nip, nip_vel)
        if not assistant_active:  # no assistant: its spring is absent, not anchored at the origin
            f_h2n = np.zeros_like(f_h2n)
        x, v = semi_implicit_euler(nip, nip_vel, (f_h1n + f_h2n + f_on) / p.mass, p.dt)
        return x, v, f_h1n, f_h2n, f_on

    def step(
        self,
        hip1: npt.ArrayLike,
        hip1_vel: npt.ArrayLike,
        hip2: npt.ArrayLike,
        hip2_vel: npt.ArrayLike,
        feedback: Feedback,
        *,
        assistant_active: bool = True,
    ) -> NegotiationState:
        """One tick with the HIPs measured now; with ``assistant_active=False`` HIP₂ is ignored."""
        h1, v1, h2, v2 = self._inputs(hip1, hip1_vel, hip2, hip2_vel)
        return self._step(h1, v1, h2, v2, feedback, assistant_active)

    def _step(self, h1, v1, h2, v2, feedback, assistant_active) -> NegotiationState:
        p = self.params
        x, v, f_h1n, f_h2n, f_on = self._update(self._nip, self._nip_vel, h1, v1, h2, v2, assistant_active)
        f_d1, f_d2 = rendered_forces(p, feedback, h1, v1, f_h1n, f_h2n)
        if not assistant_active:
            f_d2 = np.zeros(2)
        self._nip, self._nip_vel = clip_to_workspace(x, v)
        return NegotiationState(
            nip=self._nip.copy(),
            nip_vel=self._nip_vel.copy(),
            f_h1n=f_h1n,
            f_h2n=f_h2n,
            f_on=f_on,
            f_d1=clamp_force(f_d1, p.force_limit),
            f_d2=clamp_force(f_d2, p.force_limit),
        )

    def advance(
        self,
        n_steps: int,
        hip1: npt.ArrayLike,
        hip1_vel: npt.ArrayLike,
        hip2: npt.ArrayLike,
        hip2_vel: npt.ArrayLike,
        feedback: Feedback,
        *,
        assistant_active: bool = True,
    ) -> NegotiationState:
        """``n_steps`` ticks with the HIPs held; equal to as many ``step`` calls, returns the last.

        The first n − 1 ticks go through the cached transition matrix except where the NIP would
        hit an end stop; those, and always the last (which yields the forces), are single steps.
        Rendered forces do not act back on the NIP, so the clamp never breaks linearity here.
        """
        n = check_steps(n_steps)
        h1, v1, h2, v2 = self._inputs(hip1, hip1_vel, hip2, hip2_vel)
        rec = self._recurrences.get(assistant_active)
        if rec is None:
            rec = self._recurrences[assistant_active] = AffineRecurrence(
                lambda s, u: np.stack(self._update(s[0], s[1], u[0], u[1], u[2], u[3], assistant_active)[:2]),
                n_state=2,
                n_input=4,
            )

        def single(s: np.ndarray) -> tuple[np.ndarray, bool]:
            self._nip, self._nip_vel = s[0], s[1]
            self._step(h1, v1, h2, v2, feedback, assistant_active)
            at_stop = bool(np.abs(self._nip).max() >= WORKSPACE_BOUND)
            return np.stack([self._nip, self._nip_vel]), at_stop

        s = rec.run(
            np.stack([self._nip, self._nip_vel]),
            np.stack([h1, v1, h2, v2]),
            n - 1,
            lambda _, ends: np.any(np.abs(ends[:, 0]) > WORKSPACE_BOUND, axis=-1),
            single,
        )
        self._nip, self._nip_vel = s[0].copy(), s[1].copy()
        return self._step(h1, v1, h2, v2, feedback, assistant_active)

    @staticmethod
    def _inputs(hip1, hip1_vel, hip2, hip2_vel):
        names = ("hip1", "hip1_vel", "hip2", "hip2_vel")
        return tuple(as_vec2(x, name) for x, name in zip((hip1, hip1_vel, hip2, hip2_vel), names))


class FiniteDifference:
    """Velocity of a sampled command by backward difference.

    In HRI the policy's prediction stands in for x_HIP2 (§5.1) and has no measured velocity; feed
    each new prediction and its sample period here. The first sample has zero velocity.
    """

    def __init__(self, dt: float):
        check_number("finite_difference.dt", dt, minimum=0.0, strict=True)
        self.dt = float(dt)
        self._prev: np.ndarray | None = None

    def __call__(self, x: npt.ArrayLike) -> np.ndarray:
        x = as_vec2(x, "hip2")
        vel = np.zeros(2) if self._prev is None else (x - self._prev) / self.dt
        self._prev = x
        return vel

    def reset(self) -> None:
        self._prev = None


# -- input checks -------------------------------------------------------------------------------


def as_vec2(value: npt.ArrayLike, name: str) -> np.ndarray:
    """A finite float (linear, angular) pair (a copy), or InputError naming the field."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape != (2,) or not (math.isfinite(arr[0]) and math.isfinite(arr[1])):
        raise InputError(f"{name}: must be a finite (linear, angular) pair, got {value!r}")
    return arr


def check_number(name: str, value, *, minimum: float, strict: bool = False) -> None:
    """A finite real above (``strict``) or at least ``minimum``, or InputError naming the field."""
    real = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    ok = real and (value > minimum if strict else value >= minimum)
    if not ok:
        raise InputError(f"{name}: must be a finite number {'>' if strict else '>='} {minimum:g}, got {value!r}")


def check_steps(n_steps) -> int:
    """A step count of at least 1, or InputError."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise InputError(f"n_steps: must be an integer >= 1, got {n_steps!r}")
    return int(n_steps)
