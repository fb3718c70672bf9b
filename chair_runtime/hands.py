"""Haptic devices held by hands, coupled through the negotiation: what feedback does to hands.

Each agent's HIP is a device end effector (mass ``m_dev``, light friction) pushed by two forces:
the hand, an impedance pulling toward where the person means to put the stick,

    F_hand = K_hand (x_intent − x_HIP) − B_hand v_HIP,

and the force the device renders, F_d (H: −F_HiN; NH for the user: eq. 8). Stiff hands (dominant
agents) hold their intent against the partner; compliant hands (weak agents) yield. Under H the
user's hand is pulled by the NIP and so by the assistant; under NH it is only pulled toward the
origin — so feedback changes where the user's HIP settles and the forces, as a consequence of the
model rather than of a rule.

Per axis the coupled state is (x_NIP, v_NIP, x_HIP1, v_HIP1, x_HIP2, v_HIP2): 12 numbers in 2-D,
stored as a (6, 2) array whose columns are the (linear, angular) axes. Everything is linear except
the force clamp and the end stops, so with intents held over a control tick ``advance`` steps the
one-step matrices, with those two corrections, in compiled code (``constrained_ticks``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.modes import AssistSource, Feedback
from tandem.chair_runtime.negotiation import (
    WORKSPACE_BOUND,
    AffineRecurrence,
    NegotiationParams,
    NegotiationState,
    check_number,
    check_steps,
    as_vec2,
    clamp_force,
    clip_to_workspace,
    coupling_forces,
    rendered_forces,
    semi_implicit_euler,
)
from tandem.common.errors import InputError

# rows of the per-axis state
NIP, NIP_VEL, HIP1, HIP1_VEL, HIP2, HIP2_VEL = range(6)
_POSITIONS = [NIP, HIP1, HIP2]
# position rows for ``constrained_ticks``: the devices' in the order of their rendered-force rows, the end stops'
_CLAMPED_HUMAN, _CLAMPED_USER = np.array([HIP1, HIP2]), np.array([HIP1])
_STOPPED = np.array(_POSITIONS)
GRIP_LEVELS = 20  # assistant grip is quantised to 1/20


@dataclass(frozen=True)
class HandParams:
    """A person's grip as an impedance toward their intended command (personal parameters)."""

    stiffness: float = 30.0  # N per normalised unit; 9 N moves a firm grip 0.3 off its intent
    damping: float = 3.0  # N·s per unit; ζ ≈ 0.7 on the default device

    def __post_init__(self) -> None:
        check_number("hand.stiffness", self.stiffness, minimum=0.0)
        check_number("hand.damping", self.damping, minimum=0.0)

    @classmethod
    def weak(cls) -> HandParams:
        """A compliant grip that yields to the partner (ζ ≈ 0.6 on the default device)."""
        return cls(stiffness=10.0, damping=1.5)

    @classmethod
    def dominant(cls) -> HandParams:
        """A stiff grip that holds its intent (ζ ≈ 0.7 on the default device)."""
        return cls(stiffness=80.0, damping=5.0)


@dataclass(frozen=True)
class DeviceParams:
    """The end effector in normalised units (a Falcon's moving mass, ~0.1–0.2 kg-equivalent)."""

    mass: float = 0.15  # kg-equivalent
    damping: float = 0.05  # N·s per unit, the device's own friction

    def __post_init__(self) -> None:
        check_number("device.mass", self.mass, minimum=0.0, strict=True)
        check_number("device.damping", self.damping, minimum=0.0)


@dataclass(frozen=True)
class CoupledState(NegotiationState):
    """A tick of the coupled system: forces during it, positions and velocities at its end."""

    hip1: np.ndarray
    hip1_vel: np.ndarray
    hip2: np.ndarray
    hip2_vel: np.ndarray


class CoupledHaptics:
    """NIP and both devices stepped together at the haptic rate.

    ``step(intent1, intent2, feedback)`` is one tick; ``advance(n, …)`` n ticks with the intents
    held (one control tick). In ``LEARNED`` mode ``intent2`` is the policy's command, used directly
    as x_HIP2, and ``hip2_vel`` its velocity (see ``negotiation.FiniteDifference``); in ``NONE``
    mode ``intent2`` is ignored.
    """

    def __init__(
        self,
        params: NegotiationParams | None = None,
        *,
        user: HandParams | None = None,
        assistant_hand: HandParams | None = None,
        device: DeviceParams | None = None,
        assistant: AssistSource = AssistSource.HUMAN,
    ):
        if not isinstance(assistant, AssistSource):
            raise TypeError(f"assistant: must be an AssistSource, got {assistant!r}")
        self.params = params if params is not None else NegotiationParams()
        self.user = user if user is not None else HandParams()
        self.assistant_hand = assistant_hand if assistant_hand is not None else HandParams()
        self.device = device if device is not None else DeviceParams()
        self.assistant = assistant
        self._s = np.zeros((6, 2))
        self._grip = 1.0
        self._recurrences: dict[tuple[Feedback, float], AffineRecurrence] = {}
        self._force_matrices: dict[Feedback, np.ndarray] = {}
        self._step_matrices: dict[tuple[Feedback, float], np.ndarray] = {}

    # -- state ------------------------------------------------------------------------------
    @property
    def state_vector(self) -> np.ndarray:
        """(6, 2) copy: rows NIP, NIP_VEL, HIP1, HIP1_VEL, HIP2, HIP2_VEL; columns (linear, angular)."""
        return self._s.copy()

    @property
    def nip(self) -> np.ndarray:
        return self._s[NIP].copy()

    @property
    def hip1(self) -> np.ndarray:
        return self._s[HIP1].copy()

    @property
    def hip2(self) -> np.ndarray:
        return self._s[HIP2].copy()

    def reset(
        self, *, nip: npt.ArrayLike = (0.0, 0.0), hip1: npt.ArrayLike = (0.0, 0.0), hip2: npt.ArrayLike = (0.0, 0.0)
    ) -> None:
        """Everything at rest at the given positions (HIP₂ is forced to 0 without an assistant)."""
        self._s = np.zeros((6, 2))
        self._s[NIP] = np.clip(as_vec2(nip, "nip"), -WORKSPACE_BOUND, WORKSPACE_BOUND)
        self._s[HIP1] = np.clip(as_vec2(hip1, "hip1"), -WORKSPACE_BOUND, WORKSPACE_BOUND)
        if self.assistant is not AssistSource.NONE:
            self._s[HIP2] = np.clip(as_vec2(hip2, "hip2"), -WORKSPACE_BOUND, WORKSPACE_BOUND)

    # -- the model (shape-agnostic in the trailing axes) ------------------------------------
    def _forces(self, s: np.ndarray, feedback: Feedback):
        """Eq. 1 and the rendered forces (before the clamp) at state ``s``."""
        p = self.params
        f_h1n, f_h2n, f_on = coupling_forces(
            p, s[HIP1], s[HIP1_VEL], s[HIP2], s[HIP2_VEL], s[NIP], s[NIP_VEL]
        )
        if self.assistant is AssistSource.NONE:
            f_h2n = np.zeros_like(f_h2n)
        f_d1, f_d2 = rendered_forces(p, feedback, s[HIP1], s[HIP1_VEL], f_h1n, f_h2n)
        if self.assistant is not AssistSource.HUMAN:  # nothing renders on an absent / off device
            f_d2 = np.zeros_like(f_d2)
        return f_h1n, f_h2n, f_on, f_d1, f_d2

    def _device_accel(self, hand: HandParams, intent, x, v, f_d):
        """(F_hand + F_d − b_dev v) / m_dev with F_hand = K (x_intent − x) − B v."""
        dev = self.device
        return (hand.stiffness * (intent - x) - (hand.damping + dev.damping) * v + f_d) / dev.mass

    def _integrate(self, s, u, f_h1n, f_h2n, f_on, f_d1, f_d2) -> np.ndarray:
        """Semi-implicit Euler (eq. 2) for the NIP and both devices, from forces at the start."""
        p = self.params
        nip, nip_vel = semi_implicit_euler(s[NIP], s[NIP_VEL], (f_h1n + f_h2n + f_on) / p.mass, p.dt)
        a1 = self._device_accel(self.user, u[0], s[HIP1], s[HIP1_VEL], f_d1)
        hip1, hip1_vel = semi_implicit_euler(s[HIP1], s[HIP1_VEL], a1, p.dt)
        if self.assistant is AssistSource.HUMAN:
            a2 = self._device_accel(self._gripping_hand(), u[1], s[HIP2], s[HIP2_VEL], f_d2)
            hip2, hip2_vel = semi_implicit_euler(s[HIP2], s[HIP2_VEL], a2, p.dt)
        else:  # held: the policy's command for this control tick, or 0 without an assistant
            hip2, hip2_vel = s[HIP2], s[HIP2_VEL]
        return np.stack([nip, nip_vel, hip1, hip1_vel, hip2, hip2_vel])

    def _linear_step(self, feedback: Feedback):
        def step(s: np.ndarray, u: np.ndarray) -> np.ndarray:
            return self._integrate(s, u, *self._forces(s, feedback))

        return step

    def _gripping_hand(self) -> HandParams:
        """The assistant's hand at the current grip: a relaxed hand (grip → 0) lets the device go."""
        if self._grip == 1.0:
            return self.assistant_hand
        h = self.assistant_hand
        return HandParams(stiffness=h.stiffness * self._grip, damping=h.damping * self._grip)

    def _recurrence(self, feedback: Feedback) -> AffineRecurrence:
        key = (feedback, self._grip)
        rec = self._recurrences.get(key)
        if rec is None:
            rec = self._recurrences[key] = AffineRecurrence(self._linear_step(feedback), n_state=6, n_input=2)
        return rec

    def _set_grip(self, grip: float) -> None:
        """Quantised to 1/20 so the LTI transitions stay cached (at most 21 per condition)."""
        check_number("assistant_grip", grip, minimum=0.0)
        g = float(grip)
        if g > 1.0:
            raise InputError(f"assistant_grip: must lie in [0, 1], got {grip!r}")
        self._grip = round(g * GRIP_LEVELS) / GRIP_LEVELS

    # -- stepping ---------------------------------------------------------------------------
    def _inputs(
        self, intent1: npt.ArrayLike, intent2: npt.ArrayLike | None, hip2_vel: npt.ArrayLike | None
    ) -> np.ndarray:
        """(2, 2) held inputs (intent1, intent2); in LEARNED mode also writes x_HIP2, v_HIP2."""
        u = np.zeros((2, 2))
        u[0] = as_vec2(intent1, "intent1")
        if self.assistant is AssistSource.HUMAN:
            u[1] = as_vec2(intent2, "intent2")
        elif self.assistant is AssistSource.LEARNED:
            if hip2_vel is None:
                raise ValueError("hip2_vel: required in LEARNED mode (finite difference of the policy command)")
            self._s[HIP2] = np.clip(as_vec2(intent2, "intent2"), -WORKSPACE_BOUND, WORKSPACE_BOUND)
            self._s[HIP2_VEL] = as_vec2(hip2_vel, "hip2_vel")
        return u

    def _step(self, u: np.ndarray, feedback: Feedback) -> CoupledState:
        lim = self.params.force_limit
        f_h1n, f_h2n, f_on, f_d1, f_d2 = self._forces(self._s, feedback)
        f_d1, f_d2 = clamp_force(f_d1, lim), clamp_force(f_d2, lim)
        s = self._integrate(self._s, u, f_h1n, f_h2n, f_on, f_d1, f_d2)
        for row in _POSITIONS:
            s[row], s[row + 1] = clip_to_workspace(s[row], s[row + 1])
        self._s = s
        return CoupledState(
            nip=s[NIP].copy(),
            nip_vel=s[NIP_VEL].copy(),
            f_h1n=f_h1n,
            f_h2n=f_h2n,
            f_on=f_on,
            f_d1=f_d1,
            f_d2=f_d2,
            hip1=s[HIP1].copy(),
            hip1_vel=s[HIP1_VEL].copy(),
            hip2=s[HIP2].copy(),
            hip2_vel=s[HIP2_VEL].copy(),
        )

    def step(
        self,
        intent1: npt.ArrayLike,
        intent2: npt.ArrayLike | None,
        feedback: Feedback,
        *,
        hip2_vel: npt.ArrayLike | None = None,
        assistant_grip: float = 1.0,
    ) -> CoupledState:
        """One haptic tick. ``assistant_grip`` in [0, 1] scales the assistant's hand impedance."""
        self._set_grip(assistant_grip)
        return self._step(self._inputs(intent1, intent2, hip2_vel), feedback)

    def advance(
        self,
        n_steps: int,
        intent1: npt.ArrayLike,
        intent2: npt.ArrayLike | None,
        feedback: Feedback,
        *,
        hip2_vel: npt.ArrayLike | None = None,
        assistant_grip: float = 1.0,
    ) -> CoupledState:
        """``n_steps`` ticks with the intents held; equal to as many ``step`` calls, returns the last.

        Each tick is the one-step map as matrices with the clamp and end stops
        (``_constrained_steps``); the last tick's state also yields the forces.
        """
        n = check_steps(n_steps)
        self._set_grip(assistant_grip)
        u = self._inputs(intent1, intent2, hip2_vel)
        steps = self._constrained_steps(u, feedback)
        s = steps(self._s, n - 1)
        # The last tick also reports its forces: the same linear maps, then the clamp (as _step).
        lim = self.params.force_limit
        f_h1n, f_h2n, f_on, f_d1, f_d2 = np.dot(self._force_matrix(feedback), s)
        self._s = steps(s, 1)
        return CoupledState(
            nip=self._s[NIP].copy(), nip_vel=self._s[NIP_VEL].copy(),
            f_h1n=f_h1n, f_h2n=f_h2n, f_on=f_on, f_d1=clamp_force(f_d1, lim), f_d2=clamp_force(f_d2, lim),
            hip1=self._s[HIP1].copy(), hip1_vel=self._s[HIP1_VEL].copy(),
            hip2=self._s[HIP2].copy(), hip2_vel=self._s[HIP2_VEL].copy(),
        )

    def _constrained_steps(self, u: np.ndarray, feedback: Feedback):
        """``steps(s, k)``: k ticks of the one-step map with clamp and end stops, as matrices,
        compiled (``constrained_ticks``); equal to k ``_step`` calls to rounding.

        Everything in a tick is linear except two corrections, both exact:
          clamp:     the devices feel f' = clamp(f) instead of f, so (semi-implicit Euler)
                     v_HIP += (f' − f)/m_dev · Δt and x_HIP += (f' − f)/m_dev · Δt²;
          end stops: positions clipped to [−1, 1], outward velocity zeroed (``clip_to_workspace``).
        A, B come from the linear step applied to the identity (``AffineRecurrence``) and the
        rendered-force rows from ``_forces`` applied to the identity, so no equation is written twice.
        """
        rec = self._recurrence(feedback)
        a_render = self._step_matrix(rec, feedback)  # (8, 6): A's rows, then the rendered forces' (f_d1, f_d2)
        bu = np.ascontiguousarray(rec.matrix[: rec.n_state, rec.n_state :] @ u)  # B u, held over the control tick
        lim = self.params.force_limit
        limit = math.inf if lim is None else float(lim)
        dt, mass = self.params.dt, self.device.mass
        # the devices that render a force (the assistant's only when she holds it)
        clamped = _CLAMPED_HUMAN if self.assistant is AssistSource.HUMAN else _CLAMPED_USER
        # Imported here, not with this module: the 1 kHz haptic process steps one tick at a time
        # (``step``) and so never loads numba.
        from tandem.chair_runtime.constrained_ticks import constrained_ticks

        def steps(s: np.ndarray, k: int) -> np.ndarray:
            return constrained_ticks(a_render, bu, s, k, limit, clamped, _STOPPED, dt * dt / mass, dt / mass,
                                     WORKSPACE_BOUND)

        return steps

    def _step_matrix(self, rec: AffineRecurrence, feedback: Feedback) -> np.ndarray:
        """(8, 6): A, then the rendered-force rows, so that one product gives both (cached per
        condition). Each element of a matrix product is its own sum, so stacking changes no bit."""
        key = (feedback, self._grip)
        m = self._step_matrices.get(key)
        if m is None:
            m = self._step_matrices[key] = np.ascontiguousarray(np.vstack([rec.a, self._render_rows(feedback)]))
        return m

    def _force_matrix(self, feedback: Feedback) -> np.ndarray:
        """(5, 6): F_H1N, F_H2N, F_ON, F_d1, F_d2 (pre-clamp) as linear maps of the state, per axis.

        ``_forces`` applied to the identity, so the equations are written once; cached per condition.
        """
        m = self._force_matrices.get(feedback)
        if m is None:
            m = self._force_matrices[feedback] = np.stack(self._forces(np.eye(6), feedback))
        return m

    def _render_rows(self, feedback: Feedback) -> np.ndarray:
        """(2, 6): rows giving the rendered forces f_d1, f_d2 (pre-clamp) as linear maps of the state."""
        return self._force_matrix(feedback)[3:]

    def equilibrium(
        self,
        intent1: npt.ArrayLike,
        intent2: npt.ArrayLike | None,
        feedback: Feedback,
        *,
        hip2_vel: npt.ArrayLike | None = None,
    ) -> np.ndarray:
        """(6, 2) fixed point s* = (I − A)⁻¹ B u of the linear model with the intents held.

        Where the system settles if neither the clamp nor an end stop is active there (the caller
        can check the forces); in LEARNED mode HIP₂ is held, so ``hip2_vel`` should be zero.
        """
        saved = self._s.copy()
        u = self._inputs(intent1, intent2, hip2_vel)
        held = self._s[[HIP2, HIP2_VEL]].copy()
        self._s = saved
        rec = self._recurrence(feedback)
        m = rec.matrix
        a, b = m[:6, :6], m[:6, 6:]
        if self.assistant is AssistSource.HUMAN:
            return np.linalg.solve(np.eye(6) - a, b @ u)
        # HIP₂ rows are identity (held): solve for the other four with HIP₂ as an input
        free = [NIP, NIP_VEL, HIP1, HIP1_VEL]
        fixed = [HIP2, HIP2_VEL]
        rhs = b[free] @ u + a[np.ix_(free, fixed)] @ held
        out = np.zeros((6, 2))
        out[free] = np.linalg.solve(np.eye(4) - a[np.ix_(free, free)], rhs)
        out[fixed] = held
        return out


class NegotiationTick:
    """What the 1 kHz loop does with its inputs, wherever it runs (its own process, or inline).

    A mode switch keeps the devices where they are; a released assistant's hand lets go of her
    device (grip 0, target where it is); only the policy's HIP₂ carries a given velocity."""

    def __init__(self, *, user: HandParams, assistant_hand: HandParams, mode: AssistSource,
                 params: NegotiationParams | None = None) -> None:
        self.user, self.assistant_hand, self.params = user, assistant_hand, params
        self.haptics = self._new(mode)

    def _new(self, mode: AssistSource) -> CoupledHaptics:
        return CoupledHaptics(self.params, assistant=mode, user=self.user, assistant_hand=self.assistant_hand)

    @property
    def mode(self) -> AssistSource:
        return self.haptics.assistant

    def __call__(self, *, mode: AssistSource, intent1: np.ndarray, intent2: np.ndarray, grip: float,
                 hip2_vel: np.ndarray | None, feedback: Feedback, assistant_released: bool,
                 n_steps: int = 1) -> CoupledState:
        if mode is not self.haptics.assistant:
            old, self.haptics = self.haptics, self._new(mode)
            self.haptics.reset(nip=old.nip, hip1=old.hip1, hip2=old.hip2)
        if mode is AssistSource.HUMAN and assistant_released:
            intent2, grip = self.haptics.hip2, 0.0  # hands off: the device is let go
        if mode is not AssistSource.LEARNED:
            hip2_vel = None
        if n_steps == 1:
            return self.haptics.step(intent1, intent2, feedback, hip2_vel=hip2_vel, assistant_grip=grip)
        return self.haptics.advance(n_steps, intent1, intent2, feedback, hip2_vel=hip2_vel, assistant_grip=grip)
