"""Simulated people: the wheelchair user and the remote assistant of the study (paper §5–7).

Both output an *intent*: the 2-D joystick command (linear, angular) in [−1, 1] the person wants
at this control tick. Hands, devices and the haptic negotiation that merges the two agents live
elsewhere; these models only decide what a person would push.

* ``SimulatedUser`` follows a track by pure pursuit with a personal speed, look-ahead, steering
  gain, reaction delay and smooth (Ornstein–Uhlenbeck) motor noise, and has attention lapses:
  Poisson onsets during which the user stops slowing for curves and aims toward the inside of
  the curve (where the obstacles are) — what makes unassisted driving risky.
* ``SimulatedAssistant`` watches the chair as the remote assistant did, from what the learned
  policy also sees — laser ranges, the chair's (v, w) and the user's command, never the pose, map
  or track — and steps in only when driving gets dangerous (the paper's instruction: "assist the
  user only if his/her operation may lead to dangerous situations, e.g. too fast or prone to
  collisions"). Her intent is a continuous function of the observation, delayed, low-passed and
  slightly noisy. She judges the whole combined scan, not the policy's 16 sampled ranges, and
  her delay, lag and resting hand carry state: measured with ``tandem learnability``, no learner
  of the 20-D feature predicts her angular command below ≈ 0.07–0.15 RMSE even on her own
  sessions, while adding her logged aim brings it to ≈ 0.03.

People draw their randomness from a ``numpy.random.Generator`` passed in (the run's seed); who
they are comes from ``UserParams.draw(subject_id)`` / ``AssistantParams.draw(assistant_id)``.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from tandem.chair_runtime.safety_layer import arc_components
from tandem.chair_runtime.scan import LaserScan
from tandem.common.compiled import F64, MAT, VEC, VEC_READONLY, VOID, compiled
from tandem.common.errors import InputError

FOOTPRINT_LENGTH = 1.1  # m, ARTA, centred on base_link (mid-wheel drive)
FOOTPRINT_WIDTH = 0.65  # m
# Intents are where the hand aims; past ±1 it presses the stick against its end stop (the
# device never leaves [−1, 1]): what a user does when the chair does not respond.
PUSH_LIMIT = 1.5

# Seed-sequence domain tags: subject k and assistant k come from unrelated streams.
_USER_STREAM = 0x05E7
_ASSISTANT_STREAM = 0xA551


@runtime_checkable
class TrackLike(Protocol):
    """What a user needs from a track (``map_tools.tracks.Track`` satisfies it)."""

    @property
    def length(self) -> float: ...

    def project(self, xy: np.ndarray, hint_s: float | None = None) -> float: ...

    def point_at(self, s: float) -> np.ndarray: ...

    def heading_at(self, s: float) -> float: ...


def _clip(a: np.ndarray, bound: float) -> np.ndarray:
    """np.clip(a, −bound, bound) for the people's 2-vectors: the same ufuncs without np.clip's
    dispatch, which costs more than the clipping."""
    return np.minimum(np.maximum(a, -bound), bound)


# -- observation -----------------------------------------------------------------------------


def _vector(name: str, value: Any, n: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise InputError(f"{name}: expected {n} finite numbers, got {value!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Observation:
    """What the people see at one control tick.

    ``pose`` (x, y, yaw) is ground truth in the map frame (the user looks at the world);
    ``velocity`` (v, w) is measured; ``scan`` is the combined 360° scan in base_link;
    ``user_command`` is the user's current HIP (linear, angular), felt/seen by the assistant.
    """

    t: float
    pose: np.ndarray
    velocity: np.ndarray
    scan: LaserScan | None = None
    user_command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    own_command: np.ndarray = field(default_factory=lambda: np.zeros(2))  # the person's own device

    def __post_init__(self) -> None:
        try:
            t = float(self.t)
        except (TypeError, ValueError):
            raise InputError(f"observation.t: expected a number, got {self.t!r}") from None
        if not math.isfinite(t):
            raise InputError(f"observation.t: must be finite, got {self.t!r}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "pose", _vector("observation.pose", self.pose, 3))
        object.__setattr__(self, "velocity", _vector("observation.velocity", self.velocity, 2))
        object.__setattr__(self, "user_command", _vector("observation.user_command", self.user_command, 2))
        object.__setattr__(self, "own_command", _vector("observation.own_command", self.own_command, 2))
        if self.scan is not None and not isinstance(self.scan, LaserScan):
            raise TypeError(f"observation.scan: expected a LaserScan, got {type(self.scan).__name__}")


# -- personal parameters ---------------------------------------------------------------------


def _param(default: float, low: float, high: float = math.inf, *, low_open: bool = False) -> Any:
    """A dataclass field with its valid range [low, high] (or (low, high]) in the metadata."""
    return field(default=default, metadata={"low": low, "high": high, "low_open": low_open})


def _validate_params(obj: Any) -> None:
    """Check every ``_param`` field against its range; store it as a float."""
    owner = type(obj).__name__
    for f in fields(obj):
        low, high, low_open = f.metadata["low"], f.metadata["high"], f.metadata["low_open"]
        raw = getattr(obj, f.name)
        try:
            value = float(raw)
        except (TypeError, ValueError):
            raise InputError(f"{owner}.{f.name}: expected a number, got {raw!r}") from None
        above = value > low if low_open else value >= low
        if not (math.isfinite(value) and above and value <= high):
            bracket = "(" if low_open else "["
            raise InputError(f"{owner}.{f.name}: must lie in {bracket}{low}, {high}], got {raw!r}")
        object.__setattr__(obj, f.name, value)


def _person_rng(stream: int, person_id: int, what: str) -> np.random.Generator:
    if isinstance(person_id, bool) or not isinstance(person_id, (int, np.integer)) or person_id < 0:
        raise InputError(f"{what}: must be a non-negative integer, got {person_id!r}")
    return np.random.default_rng([stream, int(person_id)])


@dataclass(frozen=True)
class UserParams:
    """One driver's style. Speeds are normalised joystick commands; lengths in m, times in s."""

    preferred_speed: float = _param(0.6, 0.0, 1.0, low_open=True)  # forward push on straights
    lookahead: float = _param(1.0, 0.0, 10.0, low_open=True)  # pure-pursuit look-ahead distance
    steering_gain: float = _param(1.0, 0.0, 5.0, low_open=True)  # × the pure-pursuit yaw rate
    lateral_accel: float = _param(0.4, 0.0, 5.0, low_open=True)  # tolerated v²κ in curves (m/s²)
    preview_distance: float = _param(2.0, 0.0, 10.0, low_open=True)  # how far ahead curves are seen
    reaction_delay: float = _param(0.25, 0.0, 2.0)  # perception → hand
    noise_std: float = _param(0.04, 0.0, 1.0)  # stationary std of the motor noise (per axis)
    noise_tau: float = _param(0.3, 0.0, 10.0, low_open=True)  # its correlation time
    lapse_rate: float = _param(1.0 / 60.0, 0.0, 1.0)  # lapse onsets per second of attentive driving
    lapse_duration: float = _param(2.0, 0.0, 60.0, low_open=True)  # mean lapse length
    lapse_offset: float = _param(0.5, 0.0, 3.0)  # how far the aim drifts toward the obstacle side
    push_gain: float = _param(2.0, 0.0, 5.0, low_open=True)  # learnt stick-per-speed (NIP ≈ HIP / 2 alone)
    speed_feedback: float = _param(0.6, 0.0, 5.0)  # P gain on the speed error (normalised units)
    speed_integral: float = _param(1.2, 0.0, 10.0)  # I gain (1/s): pushes harder while too slow
    stuck_time: float = _param(1.5, 0.0, 10.0, low_open=True)  # s blocked before backing off
    backoff_time: float = _param(1.0, 0.0, 10.0, low_open=True)  # s of reversing when stuck
    hand_stiffness: float = _param(60.0, 0.0, 500.0, low_open=True)  # grip impedance, N per unit
    hand_damping: float = _param(4.0, 0.0, 50.0)  # N·s per unit

    def __post_init__(self) -> None:
        _validate_params(self)

    @classmethod
    def draw(cls, subject_id: int) -> UserParams:
        """Subject ``subject_id`` of the simulated population (the same person on every call).

        A latent riskiness r ~ Beta(2, 2) couples speed, curve tolerance and lapse-proneness, so
        the population holds careful slow drivers and fast lapse-prone ones; log-normal factors
        add independent person-to-person spread on top.
        """
        rng = _person_rng(_USER_STREAM, subject_id, "subject_id")
        r = float(rng.beta(2.0, 2.0))
        z = rng.standard_normal(11)  # one draw, fixed order: reproducible field by field
        return cls(
            preferred_speed=float(np.clip(0.42 + 0.5 * r + 0.05 * z[0], 0.3, 1.0)),
            lookahead=1.0 * math.exp(0.2 * z[1]),
            steering_gain=math.exp(0.15 * z[2]),
            lateral_accel=(0.25 + 0.5 * r) * math.exp(0.15 * z[3]),
            preview_distance=2.0 * math.exp(0.2 * z[4]) * (1.2 - 0.4 * r),
            reaction_delay=float(np.clip(0.25 * math.exp(0.25 * z[5]), 0.1, 0.6)),
            noise_std=float(np.clip(0.04 * math.exp(0.3 * z[6]), 0.01, 0.15)),
            noise_tau=0.3 * math.exp(0.25 * z[7]),
            lapse_rate=(0.3 + 3.0 * r) * math.exp(0.3 * z[8]) / 60.0,
            lapse_duration=(1.0 + 1.5 * r) * math.exp(0.2 * z[9]),
            lapse_offset=(0.25 + 0.45 * r) * math.exp(0.15 * z[10]),
        )


@dataclass(frozen=True)
class AssistantParams:
    """One assistant's style: how early, how strongly, how wide a berth, how fast and how smooth."""

    horizon: float = _param(2.0, 0.0, 10.0, low_open=True)  # predicted arc length in time (s)
    gain: float = _param(1.0, 0.0, 3.0)  # push per unit danger
    clearance: float = _param(0.25, 0.0, 3.0, low_open=True)  # wanted footprint gap at rest (m)
    headway: float = _param(0.5, 0.0, 5.0)  # extra gap per m/s of speed (s): faster, wider berth
    reaction_delay: float = _param(0.3, 0.0, 2.0)  # screen/camera → hand
    smoothing_tau: float = _param(0.15, 0.0, 2.0)  # first-order lag; 10–90 % rise time 2.2 τ
    noise_std: float = _param(0.03, 0.0, 1.0)  # hand noise while engaged (per axis)
    noise_tau: float = _param(0.3, 0.0, 10.0, low_open=True)
    tolerance: float = _param(0.15, 0.0, 0.95)  # threat she lets pass before stepping in
    hand_stiffness: float = _param(60.0, 0.0, 500.0, low_open=True)  # grip impedance while engaged
    hand_damping: float = _param(4.0, 0.0, 50.0)

    def __post_init__(self) -> None:
        _validate_params(self)

    @classmethod
    def draw(cls, assistant_id: int) -> AssistantParams:
        """Assistant ``assistant_id`` (reproducible): cautious ones look further ahead and want
        more room; assertive ones push harder. Log-normal spread around a typical therapist."""
        rng = _person_rng(_ASSISTANT_STREAM, assistant_id, "assistant_id")
        caution = float(rng.beta(2.0, 2.0))
        z = rng.standard_normal(9)
        return cls(
            tolerance=float(np.clip((0.22 - 0.14 * caution) * math.exp(0.2 * z[8]), 0.02, 0.5)),
            horizon=(1.5 + 1.5 * caution) * math.exp(0.1 * z[0]),
            gain=float(np.clip(math.exp(0.25 * z[1]), 0.4, 2.0)),
            clearance=(0.15 + 0.2 * caution) * math.exp(0.1 * z[2]),
            headway=(0.3 + 0.4 * caution) * math.exp(0.15 * z[3]),
            reaction_delay=float(np.clip(0.3 * math.exp(0.2 * z[4]), 0.15, 0.8)),
            smoothing_tau=0.15 * math.exp(0.25 * z[5]),
            noise_std=float(np.clip(0.03 * math.exp(0.3 * z[6]), 0.005, 0.1)),
            noise_tau=0.3 * math.exp(0.2 * z[7]),
        )


# -- building blocks -------------------------------------------------------------------------


def _positive(name: str, raw: Any) -> float:
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {raw!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{name}: must be > 0, got {raw!r}")
    return value


class OrnsteinUhlenbeck:
    """Smooth noise dx = −x/τ dt + σ√(2/τ) dW, stepped exactly (any dt).

    x ← a x + σ √(1 − a²) ξ with a = e^{−dt/τ}: stationary std σ, autocorrelation e^{−|Δt|/τ}.
    Starts at 0 (a hand at rest). Always consumes one normal per axis, so a run's other random
    events do not change when the noise level does.
    """

    def __init__(self, std: float, tau: float, dim: int = 2) -> None:
        self.std, self.tau = float(std), float(tau)
        self.state = np.zeros(dim)

    def step(self, dt: float, rng: np.random.Generator) -> np.ndarray:
        a = math.exp(-dt / self.tau)
        self.state = a * self.state + self.std * math.sqrt(1.0 - a * a) * rng.standard_normal(self.state.shape)
        return self.state.copy()


class LapseProcess:
    """Attention lapses: Poisson onsets at ``rate`` (1/s) while attentive, gamma durations.

    Onsets only happen while attentive, so over a long run the number of lapses is about
    T / (1/rate + mean_duration) and the fraction of time lapsing mean_duration·rate /
    (1 + mean_duration·rate).
    """

    DURATION_SHAPE = 4.0  # CV 0.5: lapses last about the mean, rarely several times longer

    def __init__(self, rate: float, mean_duration: float) -> None:
        self.rate, self.mean_duration = float(rate), float(mean_duration)
        self.active = False
        self.count = 0
        self._remaining = 0.0

    def step(self, dt: float, rng: np.random.Generator) -> bool:
        """Advance by ``dt``; True while a lapse is under way."""
        if self.active:
            self._remaining -= dt
            self.active = self._remaining > 0.0
        elif self.rate > 0.0 and rng.random() < -math.expm1(-self.rate * dt):
            self.active = True
            self.count += 1
            self._remaining = float(rng.gamma(self.DURATION_SHAPE, self.mean_duration / self.DURATION_SHAPE))
        return self.active


class DelayLine:
    """A pure time delay: ``get(t)`` returns the newest value pushed at or before t − delay."""

    _EPS = 1e-9  # s; absorbs the rounding of accumulated control periods

    def __init__(self, delay: float, initial: np.ndarray) -> None:
        self.delay = float(delay)
        self.initial = np.array(initial, dtype=float)
        self._buffer: deque[tuple[float, np.ndarray]] = deque()

    def push(self, t: float, value: np.ndarray) -> None:
        self._buffer.append((t, np.array(value, dtype=float)))

    def get(self, t: float) -> np.ndarray:
        cutoff = t - self.delay + self._EPS
        buffer = self._buffer
        while len(buffer) >= 2 and buffer[1][0] <= cutoff:
            buffer.popleft()
        if buffer and buffer[0][0] <= cutoff:
            return buffer[0][1].copy()
        return self.initial.copy()


# -- the user --------------------------------------------------------------------------------


class SimulatedUser:
    """A wheelchair user following ``track`` by pure pursuit; ``step`` returns the intent.

    Per tick: project the pose on the track, aim at the point ``lookahead`` further on, and push
        angular = gain · (2 sin α / ℓ) · v / w_max        (pure pursuit, κ = 2 sin α / ℓ)
        linear  = min(preferred, v_curve / v_max) · clip(2 cos α, 0, 1)
    with α the bearing of the aim point in the chair frame, ℓ its distance, v the chair's speed
    (or the intended one, whichever is larger, so a user standing still still turns), full speed
    while the aim point lies within ±60° and none beyond ±90° (turn toward the path first), and
    v_curve = min(√(a_lat/κ_ahead), w_max/κ_ahead) for the sharpest curvature within the preview.
    During a lapse the user stops slowing for curves and aims ``lapse_offset`` to the inside of
    the curve ahead (on straights: to a side drawn at the lapse's onset). The intent goes through
    the reaction delay; motor noise is added after it.

    ``v_max`` / ``w_max`` are the user's learnt sense of the chair (from the practice laps): how
    far to push for a speed or a turn rate.
    """

    _CURVE_SAMPLES = 6
    _CURVE_SIDE_KAPPA = 0.2  # 1/m: curvature ahead above which a lapse drifts to the curve's inside

    def __init__(
        self,
        track: TrackLike,
        params: UserParams,
        rng: np.random.Generator,
        *,
        v_max: float,
        w_max: float,
    ) -> None:
        if not isinstance(track, TrackLike):
            raise TypeError(f"track: needs length, project, point_at and heading_at, got {type(track).__name__}")
        if not isinstance(params, UserParams):
            raise TypeError(f"params: expected UserParams, got {type(params).__name__}")
        self.track, self.params, self._rng = track, params, rng
        self.v_max, self.w_max = _positive("v_max", v_max), _positive("w_max", w_max)
        self._t = 0.0
        self._s: float | None = None
        self._lapse_side = 1.0
        self._lapses = LapseProcess(params.lapse_rate, params.lapse_duration)
        self._noise = OrnsteinUhlenbeck(params.noise_std, params.noise_tau)
        self._delay = DelayLine(params.reaction_delay, np.zeros(2))
        self._integral = np.zeros(2)
        self._blocked_for = 0.0
        self._backoff_left = 0.0

    @property
    def lapsing(self) -> bool:
        return self._lapses.active

    @property
    def lapse_count(self) -> int:
        return self._lapses.count

    @property
    def progress(self) -> float | None:
        """Arc length of the last projection on the track (m), None before the first step."""
        return self._s

    def step(self, obs: Observation, dt: float) -> np.ndarray:
        """The user's intent (linear, angular) in [−PUSH_LIMIT, PUSH_LIMIT] after ``dt`` more seconds."""
        dt = _positive("dt", dt)
        self._t += dt
        onsets = self._lapses.count
        lapsing = self._lapses.step(dt, self._rng)
        if self._lapses.count != onsets:
            self._lapse_side = float(self._rng.choice((-1.0, 1.0)))
        self._delay.push(self._t, self._drive(self._pursue(obs, lapsing), obs, dt))
        noise = self._noise.step(dt, self._rng)
        return _clip(self._delay.get(self._t) + noise, PUSH_LIMIT)

    def _drive(self, wanted: np.ndarray, obs: Observation, dt: float) -> np.ndarray:
        """Stick position for a wanted (normalised) velocity: what the user learnt in practice.

            push = push_gain · wanted + k_p · e + k_i ∫ e dt,   e = wanted − measured
        The feed-forward is the user's sense of the stick (the chair follows about half the
        push); the PI part is the user leaning on the stick while the chair is slower than
        wanted (deadband, an assistant holding back) and easing off when it is faster. The
        integral stops winding in a direction once the push is saturated there (anti-windup).
        Blocked against an obstacle for ``stuck_time`` (pushing, not moving), the user backs off.
        """
        p = self.params
        measured = np.array([obs.velocity[0] / self.v_max, obs.velocity[1] / self.w_max])
        if self._backoff_left > 0.0:
            self._backoff_left -= dt
            self._integral[:] = 0.0
            return np.array([-0.8, 0.0])
        pushing = wanted[0] > 0.15 and abs(measured[0]) < 0.02
        self._blocked_for = self._blocked_for + dt if pushing else 0.0
        if self._blocked_for >= p.stuck_time:
            self._blocked_for, self._backoff_left = 0.0, p.backoff_time
        error = wanted - measured
        push = p.push_gain * wanted + p.speed_feedback * error + p.speed_integral * self._integral
        winding = ~(((push >= PUSH_LIMIT) & (error > 0)) | ((push <= -PUSH_LIMIT) & (error < 0)))
        self._integral += np.where(winding, error * dt, 0.0)
        return _clip(push, PUSH_LIMIT)

    def _curvature_ahead(self, s: float) -> np.ndarray:
        """Signed curvature (1/m) of the preview's consecutive pieces: Δheading / Δs."""
        track, n = self.track, self._CURVE_SAMPLES
        ds = self.params.preview_distance / (n - 1)
        headings = [float(track.heading_at((s + k * ds) % track.length)) for k in range(n)]
        turns = [math.remainder(b - a, math.tau) for a, b in zip(headings[:-1], headings[1:])]
        return np.asarray(turns) / ds

    def _curve_speed(self, kappa: float) -> float:
        """Fastest speed (m/s) the user accepts on curvature ``kappa``: lateral comfort and the
        chair's turn-rate limit."""
        if kappa <= 1e-9:
            return math.inf
        return min(math.sqrt(self.params.lateral_accel / kappa), self.w_max / kappa)

    def _pursue(self, obs: Observation, lapsing: bool) -> np.ndarray:
        p, track = self.params, self.track
        x, y, yaw = obs.pose
        s = float(track.project(obs.pose[:2], hint_s=self._s))
        self._s = s
        kappa = self._curvature_ahead(s)

        s_aim = (s + p.lookahead) % track.length
        aim = np.asarray(track.point_at(s_aim), dtype=float)
        if lapsing and p.lapse_offset > 0.0:
            net = float(kappa.mean())
            side = math.copysign(1.0, net) if abs(net) > self._CURVE_SIDE_KAPPA else self._lapse_side
            h = float(track.heading_at(s_aim))
            aim = aim + side * p.lapse_offset * np.array([-math.sin(h), math.cos(h)])

        dx, dy = aim[0] - x, aim[1] - y
        c, sn = math.cos(yaw), math.sin(yaw)
        fx, fy = c * dx + sn * dy, -sn * dx + c * dy  # aim point in the chair frame
        alpha = math.atan2(fy, fx)
        dist = max(math.hypot(fx, fy), 1e-6)

        wanted = p.preferred_speed
        if not lapsing:
            wanted = min(wanted, self._curve_speed(float(np.abs(kappa).max())) / self.v_max)
        linear = wanted * min(1.0, max(0.0, 2.0 * math.cos(alpha)))  # face the path before driving on

        sin_a = math.sin(alpha) if abs(alpha) <= math.pi / 2 else math.copysign(1.0, alpha)
        v_ref = max(abs(float(obs.velocity[0])), wanted * self.v_max)
        angular = p.steering_gain * (2.0 * sin_a / dist) * v_ref / self.w_max
        return _clip(np.array([linear, angular]), 1.0)


# -- the assistant ---------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _arc_times(horizon: float, time_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The times t_k ∈ [0, T] of ``arc_threat``'s poses and t_k / T: one assistant asks for
    the same ones every tick (her horizon is hers), so they are made once."""
    times = np.linspace(0.0, horizon, max(2, math.ceil(horizon / time_step) + 1))
    elapsed = times / horizon
    times.setflags(write=False)
    elapsed.setflags(write=False)
    return times, elapsed


class ArcThreat(NamedTuple):
    """Per-scan-point scores in [0, 1] along the chair's predicted arc (see ``arc_threat``)."""

    urgency: np.ndarray  # how close and how soon: drives how strongly to assist
    nearness: np.ndarray  # how close at all within the horizon: says which side to avoid


def arc_threat(
    points: np.ndarray,
    v: float,
    w: float,
    *,
    horizon: float,
    clearance: float,
    footprint: tuple[float, float] = (FOOTPRINT_LENGTH, FOOTPRINT_WIDTH),
    time_step: float = 0.1,
) -> ArcThreat:
    """Score scan points (base_link, (P, 2)) against the footprint swept along the arc (v, w).

        urgency_i  = clip(max_k [1 − d_ik / c − t_k / T], 0, 1)
        nearness_i = clip(max_k [1 − d_ik / c], 0, 1)

    with d_ik the signed distance from point i to the footprint at the arc pose at t_k ∈ [0, T]
    (negative inside). A point touching the footprint now has urgency 1; one at the clearance c
    now, or touched only at the horizon T, has urgency 0; in between urgency grows as the
    conflict gets nearer in time and space — continuous in the observation, as a person's is.
    """
    pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
    hx, hy = 0.5 * float(footprint[0]), 0.5 * float(footprint[1])
    urgency, nearness = np.zeros(pts.shape[0]), np.zeros(pts.shape[0])
    if not pts.shape[0]:
        return ArcThreat(urgency, nearness)
    reach = abs(v) * horizon + math.hypot(hx, hy) + clearance  # farther points cannot score
    # A point farther than the footprint's circumradius plus c from every pose is farther than c
    # from the footprint: its closeness is negative at every t_k and both its scores are 0. With
    # a margin, so that rounding cannot turn a score of 0 into one just above it.
    bound = (math.hypot(hx, hy) + clearance) * (1.0 + 1e-6)
    times, elapsed = _arc_times(float(horizon), float(time_step))
    x, y, yaw = arc_components(v, w, times)
    _arc_scores(pts, x, y, np.cos(yaw), np.sin(yaw), elapsed, hx, hy, float(clearance), reach * reach,
                bound * bound, urgency, nearness)
    return ArcThreat(urgency, nearness)


@compiled(VOID(MAT, VEC, VEC, VEC, VEC, VEC_READONLY, F64, F64, F64, F64, F64, VEC, VEC))
def _arc_scores(pts: np.ndarray, x: np.ndarray, y: np.ndarray, c: np.ndarray, s: np.ndarray, elapsed: np.ndarray,
                hx: float, hy: float, clearance: float, reach2: float, bound2: float, urgency: np.ndarray,
                nearness: np.ndarray) -> None:
    """``arc_threat``'s scores into ``urgency`` and ``nearness``, point by point (compiled: the
    assistant judges hundreds of points against a dozen poses twenty times a simulated second).

    Arc pose k is (x_k, y_k) with heading cos/sin (c_k, s_k); a point's offset from it, turned
    into the footprint's frame, gives the rectangle's signed distance d_ik. Points beyond
    ``reach`` of the chair, or beyond ``bound`` of every pose, keep their zeros. The same float
    operations as the vectorised expression tests/test_people.py keeps as the reference, bitwise.
    """
    for i in range(pts.shape[0]):
        px, py = pts[i, 0], pts[i, 1]
        if not px * px + py * py < reach2:
            continue
        scored = False
        for k in range(x.shape[0]):
            dx, dy = px - x[k], py - y[k]
            if dx * dx + dy * dy < bound2:
                scored = True
                break
        if not scored:
            continue
        best_urgency, best_nearness = -np.inf, -np.inf
        for k in range(x.shape[0]):
            dx, dy = px - x[k], py - y[k]
            qx = abs(c[k] * dx + s[k] * dy) - hx
            qy = abs(c[k] * dy - s[k] * dx) - hy
            d = math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)
            closeness = 1.0 - d / clearance
            best_urgency = max(best_urgency, closeness - elapsed[k])
            best_nearness = max(best_nearness, closeness)
        urgency[i] = min(max(best_urgency, 0.0), 1.0)
        nearness[i] = min(max(best_nearness, 0.0), 1.0)


class Assessment(NamedTuple):
    """The assistant's judgement of one observation, before her delay, lag and noise."""

    intent: np.ndarray  # (linear, angular) she means to push, at full engagement on both axes
    danger: float  # 0 (hands off) … 1 (collision now)
    levels: np.ndarray = np.zeros(2)  # how much she takes each axis: (braking, steering) in [0, 1]


class SimulatedAssistant:
    """A remote assistant who assists only when driving becomes dangerous.

    From one observation (scan, (v, w), user's command — nothing else):
        c      = clearance + headway · |v|              (wider berth when faster)
        b      = max_i urgency_i(points, v, w; T, c)    (danger, see ``arc_threat``)
        f_i    = (urgency_i + nearness_i) / 2           (how close the chair will get, how soon)
        side   = −Σ ω_i tanh(y_i / σ) / Σ ω_i,   ω_i = f_i exp((f_i − max f) / τ)
        levels = (brake, steer) = (clip(2b − 1, 0, 1), b)
        push   = gain · (−u_lin, side)
        intent = own + levels ⊙ (push − own)             (per axis)
    so she steers away from the side of the worst points as soon as she worries, and pushes back
    against the user's forward push x₁ only as the conflict becomes imminent. On an axis she does
    not take she rides along with her own device (``own``: where her stick is now, so her hand
    adds no force there) instead of holding it at centre — a held-centred stick would halve the
    chair's command (NIP ≈ (x₁ + x₂)/3) and stall it in the deadband. The push and the levels pass
    her reaction delay and a first-order lag (``smoothing_tau``); OU hand noise scaled by her
    engagement max(levels) is added, so she adds nothing while there is nothing to fear.
    """

    _SIDE_SCALE = 0.15  # m: lateral offset at which a point counts as fully on one side
    _SIDE_TEMPERATURE = 0.05  # threat units: the side is that of the (nearly) worst points

    def __init__(
        self,
        params: AssistantParams,
        rng: np.random.Generator,
        *,
        footprint: tuple[float, float] = (FOOTPRINT_LENGTH, FOOTPRINT_WIDTH),
    ) -> None:
        if not isinstance(params, AssistantParams):
            raise TypeError(f"params: expected AssistantParams, got {type(params).__name__}")
        fp = np.asarray(footprint, dtype=float)
        if fp.shape != (2,) or not np.all(np.isfinite(fp)) or np.any(fp <= 0):
            raise InputError(f"footprint: expected (length, width) > 0 in m, got {footprint!r}")
        self.params, self._rng = params, rng
        self.footprint = (float(fp[0]), float(fp[1]))
        self._t = 0.0
        self._delay = DelayLine(params.reaction_delay, np.zeros(4))
        self._lagged = np.zeros(4)  # (linear, angular) intent, (braking, steering) levels
        self._noise = OrnsteinUhlenbeck(params.noise_std, params.noise_tau)
        self._scan: LaserScan | None = None  # the last scan judged, and its points (base_link)
        self._points = np.zeros((0, 2))

    @property
    def engagement(self) -> float:
        """Delayed, smoothed max(braking, steering) in [0, 1]: how firmly she holds the device now."""
        return float(self._lagged[2:].max())

    def assess(self, obs: Observation) -> Assessment:
        """The deterministic part: what she would push for this observation (no delay/noise)."""
        if obs.scan is None:
            raise ValueError("observation.scan: the assistant needs the combined laser scan")
        p = self.params
        if obs.scan is not self._scan:  # a combined scan arrives every other control tick
            self._scan, self._points = obs.scan, obs.scan.points()
        points = self._points
        v, w = float(obs.velocity[0]), float(obs.velocity[1])
        scores = arc_threat(
            points, v, w, horizon=p.horizon, clearance=p.clearance + p.headway * abs(v), footprint=self.footprint
        )
        threat = float(scores.urgency.max()) if points.size else 0.0
        # She lets small threats pass: the user is driving, and she steps in past her tolerance.
        danger = max(0.0, (threat - p.tolerance) / (1.0 - p.tolerance))
        if danger <= 0.0:
            return Assessment(np.zeros(2), 0.0, np.zeros(2))
        focus = 0.5 * (scores.urgency + scores.nearness)
        weight = focus * np.exp((focus - focus.max()) / self._SIDE_TEMPERATURE)
        side = -float(np.sum(weight * np.tanh(points[:, 1] / self._SIDE_SCALE)) / np.sum(weight))
        # Steer away early; brake only as a conflict becomes imminent (the upper half of danger).
        levels = np.array([min(1.0, max(0.0, 2.0 * danger - 1.0)), danger])
        intent = p.gain * levels * np.array([-float(obs.user_command[0]), side])
        return Assessment(_clip(intent, 1.0), danger, levels)

    def step(self, obs: Observation, dt: float) -> np.ndarray:
        """The assistant's intent (linear, angular) in [−1, 1] after ``dt`` more seconds."""
        dt = _positive("dt", dt)
        self._t += dt
        judged = self.assess(obs)
        self._delay.push(self._t, np.concatenate([judged.intent, judged.levels]))
        target = self._delay.get(self._t)
        tau = self.params.smoothing_tau
        k = 1.0 if tau == 0.0 else -math.expm1(-dt / tau)  # exact first-order lag for held input
        self._lagged += k * (target - self._lagged)
        noise = self._noise.step(dt, self._rng)
        intent, levels = self._lagged[:2], self._lagged[2:]
        ride_along = (1.0 - levels) * obs.own_command  # axes she does not take follow her stick
        return _clip(ride_along + intent + self.engagement * noise, 1.0)
