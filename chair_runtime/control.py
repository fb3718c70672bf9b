"""The one control step: what HIP₂ does this tick, and what the tick counts (laps, collisions).

Both drivers call this and nothing else decides it: ``SimulatedSession`` (``tandem sim``, the
study) steps it in simulated time, ``ChairRuntime`` (``tandem chair``, ``tandem demo``) in real
time, next to the 1 kHz negotiation. It is pure — arrays and readings in, a plan and events out,
no clock and no I/O — so the lockstep test can hold the live chair to the study's numbers.

One control tick (20 Hz) is split in two, around the physics that runs between them:

- :meth:`ControlStep.plan` at the start of the tick: from the user's intent, the assistant's
  intent and engagement (a simulated or remote person) or the learned policy's command, decide
  HIP₂'s source, its target, its velocity (policy: finite difference) and the assistant's grip;
- :meth:`ControlStep.finish` at its end: the chair's clearance and the lap it may have completed.

Between them, at every chair I/O step, :meth:`ControlStep.limit` passes the negotiated command
through the laser safety layer (when it is on) on its way to the chair.

At 1 kHz :func:`hip2_inputs` lets a remote assistant in control drive HIP₂ directly, and
``negotiation.applied_command`` zeroes the command whenever the safety decision stops the chair.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tandem.chair_runtime.chair_io import ChairReading
from tandem.chair_runtime.footprint import ChairParams, footprint_clearance
from tandem.chair_runtime.modes import AssistSource, Hip2Source
from tandem.chair_runtime.negotiation import FiniteDifference
from tandem.chair_runtime.policy.features import FEATURE_SETS, PolicyInputs, require_sets
from tandem.chair_runtime.protocol import LapEvent
from tandem.chair_runtime.safety_layer import Limit, SafetyLayerParams, limit_command
from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.tracks import LapCounter, Track

CONTROL_DT = 0.05  # s: people, policy and logging at 20 Hz (the paper logs at 20 Hz)
PHYSICS_DT = 0.025  # s: the chair's I/O at 40 Hz (a simulated chair sub-steps its own collisions)
HAPTIC_DT = 0.001  # s: negotiation at 1 kHz (the paper's Δt)
ASSISTANT_REST_GRIP = 0.15  # a resting hand on the device when the assistant is not intervening


class Policy(Protocol):
    """What the control step needs of a learned policy (``AssistancePolicy``)."""

    def predict_inputs(self, inputs: PolicyInputs, *, dt: float = 0.0) -> tuple[np.ndarray, bool]: ...

    def observe(self, inputs: PolicyInputs) -> None: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class AssistantIntent:
    """A simulated assistant's wish this tick: where her hand pulls, and how firmly (0 … 1)."""

    intent: np.ndarray
    engagement: float


@dataclass(frozen=True)
class Hip2Plan:
    """What the negotiation is given until the next control tick.

    ``intent1`` None: the user's HIP comes from a device on the network, fed at 1 kHz as it arrives.
    ``intent2`` None: HIP₂ is absent (assist none)."""

    source: Hip2Source
    intent1: np.ndarray | None
    intent2: np.ndarray | None
    hip2_vel: np.ndarray | None = None
    grip: float = 1.0
    policy_ok: bool | None = None  # the policy's verdict on its input, when it was asked
    hand: bool = False  # in assist learned: ``intent2`` is a supervisor's hand target (taken over), not x_HIP₂


@dataclass(frozen=True)
class Supervision:
    """When a supervising assistant takes HIP₂ from the learned policy, and when she gives it back.

    She watches the policy drive with her own judgement of danger — a simulated assistant's
    engagement (``SimulatedAssistant.engagement``: her delayed, smoothed wish to brake or steer,
    0 … 1), untouched — and takes over once it reaches ``take_over_at``: she would have stepped in.
    She gives back once it has fallen under ``give_back_at``: she would have let go. The gap keeps a
    wavering judgement from passing HIP₂ back and forth every tick. Set once from the meaning of
    engagement (a tenth of a full grip; a hand at rest), not fitted to any study's numbers."""

    take_over_at: float = 0.1
    give_back_at: float = 0.02

    def __post_init__(self) -> None:
        if not 0.0 <= self.give_back_at < self.take_over_at <= 1.0:
            raise ValueError(f"supervision: need 0 <= give_back_at < take_over_at <= 1, got "
                             f"{self.give_back_at} and {self.take_over_at}")


def offered_sets(*, map_pose: bool) -> frozenset[str]:
    """The feature sets a driver can feed: every one from its own state, ``pose`` only with a pose
    on the map (a localiser's estimate, or a simulator's ground truth)."""
    return frozenset(s for s in FEATURE_SETS if map_pose or s != "pose")


def assistant_grip(engagement: float) -> float:
    """A simulated assistant's grip: a resting hand, firming to a full grip as she engages."""
    return ASSISTANT_REST_GRIP + (1.0 - ASSISTANT_REST_GRIP) * engagement


class ControlStep:
    """The control tick's decisions, shared by the simulator and the live chair.

    Owns what must persist between ticks: the policy's finite-difference velocity, its rejection
    count and the lap tracker. ``policy`` may be given (or swapped) later, e.g. once trained.
    ``safety_layer`` None: the layer is off (the paper's study), commands reach the chair as
    negotiated. ``supervision``: in assist learned a simulated assistant, when there is one,
    supervises the policy and takes over by that rule (None: she does not). ``offered``: the
    feature sets the driver can feed a policy (:func:`offered_sets`); a policy needing another is
    refused when it is given."""

    def __init__(self, *, policy: Policy | None = None, laps: LapTracker | None = None,
                 safety_layer: SafetyLayerParams | None = None, chair: ChairParams | None = None,
                 supervision: Supervision | None = None, offered: Collection[str] = FEATURE_SETS) -> None:
        self.offered = frozenset(offered)
        self.policy = policy
        self.laps = laps
        self.safety_layer = safety_layer
        self.chair = chair or ChairParams()
        self.supervision = supervision
        self.policy_rejected = 0
        self.takeovers = 0  # interventions begun (a simulated or a remote supervisor)
        self._taken_over = False
        self._hip2_fd = FiniteDifference(CONTROL_DT)

    @property
    def policy(self) -> Policy | None:
        return self._policy

    @policy.setter
    def policy(self, policy: Policy | None) -> None:
        options = getattr(policy, "feature_options", None)
        if options is not None:
            require_sets(options, self.offered, where="the policy")
        self._policy = policy

    def reset_policy(self) -> None:
        """A mode switch: the policy's velocity and smoother start from rest again."""
        self._hip2_fd = FiniteDifference(CONTROL_DT)
        if self.policy is not None:
            self.policy.reset()

    def plan(self, assist: AssistSource, *, user_intent: np.ndarray | None, hip1: np.ndarray,
             reading: ChairReading | None, scan: LaserScan | None,
             assistant: AssistantIntent | None = None, remote_supervisor: bool | None = None,
             nip: np.ndarray | None = None, map_pose: np.ndarray | None = None) -> Hip2Plan:
        """HIP₂ for the coming tick. ``hip1`` is the user's device now (the policy's input);
        ``assistant`` a simulated assistant's intent (None: no simulated assistant, or a remote one).
        ``nip`` (the NIP's position and velocity now) and ``map_pose`` (the chair's pose on the map,
        None where the runtime has none) are offered to a policy whose feature sets use them.

        In assist learned, a supervisor may take HIP₂ from the policy: the simulated assistant by
        :class:`Supervision`, or a remote person — ``remote_supervisor`` True while she has taken
        over (her device reaches HIP₂ at 1 kHz through :func:`hip2_inputs`; the plan keeps the
        policy's command for the moment she lets go), False while she watches, None when nobody
        does. While she holds HIP₂ the negotiation runs as in assist human (:func:`plan_mode`): her
        hand on her device, with its grip and dynamics — what a take-over is, and what makes its
        samples the same kind of target as her demonstration's."""
        if assist is AssistSource.NONE:
            return Hip2Plan(Hip2Source.NOBODY, user_intent, np.zeros(2))
        if assist is AssistSource.HUMAN:
            if assistant is None:  # a remote person: hip2_inputs puts their HIP in at 1 kHz
                return Hip2Plan(Hip2Source.REMOTE, user_intent, np.zeros(2))
            return Hip2Plan(Hip2Source.ASSISTANT, user_intent, assistant.intent,
                            grip=assistant_grip(assistant.engagement))
        simulated = self.supervision is not None and assistant is not None
        taken_over = self._holds(assistant.engagement) if simulated else bool(remote_supervisor)
        if taken_over and not self._taken_over:
            self.takeovers += 1
        self._taken_over = taken_over
        inputs = None
        if self.policy is not None and reading is not None:
            inputs = PolicyInputs(scan, reading.odometry_velocity, np.asarray(hip1, dtype=float), nip=nip,
                                  pose=map_pose)
        if taken_over and simulated:  # her hand holds HIP₂ as in assist human (plan_mode)
            if inputs is not None:
                self.policy.observe(inputs)  # the policy's history goes on while she drives
            return Hip2Plan(Hip2Source.TAKEN_OVER, user_intent, assistant.intent,
                            grip=assistant_grip(assistant.engagement), hand=True)
        command, ok = np.zeros(2), None
        if inputs is not None and scan is None:
            self.policy.observe(inputs)
        elif inputs is not None:
            raw, ok = self.policy.predict_inputs(inputs, dt=CONTROL_DT)
            command = np.asarray(raw, dtype=float)
            if not ok:
                self.policy_rejected += 1
        source = (Hip2Source.TAKEN_OVER if taken_over else
                  Hip2Source.SUPERVISED if simulated or remote_supervisor is not None else Hip2Source.POLICY)
        return Hip2Plan(source, user_intent, command, hip2_vel=self._hip2_fd(command), policy_ok=ok)

    def _holds(self, engagement: float) -> bool:
        """The simulated supervisor's hysteresis: whether she holds HIP₂ this tick."""
        rule = self.supervision
        return engagement >= (rule.give_back_at if self._taken_over else rule.take_over_at)

    def limit(self, command: np.ndarray, scan: LaserScan | None) -> Limit:
        """The command the chair may be sent now: the layer's limit of the negotiated ``command``
        against the latest combined ``scan`` (chair frame). With the layer on and no scan yet the
        chair is held (nothing is known to be free); with it off the command passes untouched."""
        command = np.asarray(command, dtype=float)
        if self.safety_layer is None:
            return Limit(command, 1.0, math.inf)
        if scan is None:
            return Limit(np.zeros(2), 0.0, 0.0)
        return limit_command(command, scan.points(), chair=self.chair, params=self.safety_layer)

    def finish(self, t: float, reading: ChairReading) -> tuple[float, LapEvent | None]:
        """End of the tick: the footprint's clearance and the lap completed, if any."""
        if self.laps is None:
            return math.nan, None
        return self.laps.update(t, reading)


def plan_mode(plan: Hip2Plan, assist: AssistSource) -> AssistSource:
    """The negotiation's mode for ``plan``: the session's, except human while a simulated
    supervisor's hand holds HIP₂ (taken over from the policy: her device, as in assist human). A
    remote one's device switches it at 1 kHz instead (:func:`hip2_inputs`)."""
    return AssistSource.HUMAN if plan.hand else assist


def hip2_inputs(plan: Hip2Plan, assist: AssistSource, *, remote_hip: np.ndarray | None
                ) -> tuple[np.ndarray | None, float, np.ndarray | None, AssistSource]:
    """(intent2, grip, hip2_vel, negotiation mode) now, at 1 kHz.

    A remote assistant in control (``remote_hip`` given) drives HIP₂ with her device's latest
    position and a firm grip, whatever the plan said 50 ms ago: in assist human, and in assist
    learned once she has taken over (``remote_hip`` is given only then), when the negotiation
    runs as in assist human. Otherwise the plan holds — unless it was made for another mode (a
    switch since the last control tick), when HIP₂ is given nothing to follow until the next plan."""
    if remote_hip is not None and assist in (AssistSource.HUMAN, AssistSource.LEARNED):
        return remote_hip, 1.0, None, AssistSource.HUMAN
    if plan.source.assist is not assist:
        return None, 1.0, None, assist
    return plan.intent2, plan.grip, plan.hip2_vel, plan_mode(plan, assist)


@dataclass(frozen=True)
class LapSummary:
    lap: int
    lap_time_s: float
    collisions: int
    mean_obstacle_distance_m: float
    min_obstacle_distance_m: float

    def as_dict(self) -> dict:
        return {
            "lap_time_s": round(self.lap_time_s, 3),
            "collisions": self.collisions,
            "mean_obstacle_distance_m": round(self.mean_obstacle_distance_m, 4),
            "min_obstacle_distance_m": round(self.min_obstacle_distance_m, 4),
        }


@dataclass
class LapTracker:
    """Laps of a track, with each lap's collisions and footprint clearance to the map.

    Clearance is measured at the reading's pose: ground truth in simulation, the chair's own
    belief on a real chair."""

    grid: OccupancyGrid
    track: Track
    chair: ChairParams = field(default_factory=ChairParams)
    name: str = ""

    def __post_init__(self) -> None:
        self.counter = LapCounter(self.track)
        self.summaries: list[LapSummary] = []
        self._clearances: list[float] = []
        self._start_collisions = 0

    @property
    def laps(self) -> int:
        return len(self.summaries)

    def update(self, t: float, reading: ChairReading) -> tuple[float, LapEvent | None]:
        clearance = footprint_clearance(self.grid, reading.pose, self.chair)
        self._clearances.append(clearance)
        event = self.counter.update(t, reading.pose[:2])
        if event is None:
            return clearance, None
        clear = np.asarray(self._clearances)
        collisions = int(reading.collisions) - self._start_collisions
        self.summaries.append(LapSummary(
            lap=event.lap, lap_time_s=event.lap_time, collisions=collisions,
            mean_obstacle_distance_m=float(clear.mean()), min_obstacle_distance_m=float(clear.min()),
        ))
        self._clearances = []
        self._start_collisions = int(reading.collisions)
        return clearance, LapEvent(t=event.end_time, lap=event.lap, track=self.track.name or self.name,
                                   start_t=event.start_time, lap_time_s=event.lap_time, collisions=collisions)

