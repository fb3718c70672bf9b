"""The live chair runtime: real-time loops around a chair, served over Zenoh.

The chair is whatever stands behind :class:`~chair_runtime.chair_io.ChairIO` — the simulated ARTA
lab (:class:`~chair_runtime.sim.lab.SimChairIO`, the default) or a ROS 2 chair
(:class:`~chair_runtime.ros2.Ros2ChairIO`) — and the control tick is the study's own
:class:`~chair_runtime.control.ControlStep`. Three loops with absolute-deadline timing
(:mod:`chair_runtime.periodic`):

- **haptics, 1 kHz** — :class:`CoupledHaptics` (eq. 1–2 one tick at a time) in a process of its
  own (:mod:`chair_runtime.haptic_process`: no GIL shared with lasers and camera), fed through
  shared memory by an exchange thread here that owns the :class:`SafetySupervisor` decision at the
  same rate, so a stale assistant is released and a stale user stopped within a tick or so of the
  watchdog expiring, and a dead haptic process stops the chair;
- **chair, 40 Hz I/O / 20 Hz control** — sends the command (zero whenever the supervisor stops the
  chair or the chair's inputs go stale), lets the chair advance, takes odometry and the combined
  scan, localises, and every other period runs the control step: laps, state (20 Hz), the log,
  and HIP₂'s plan for the next tick (the simulated people, where there are any, or the policy);
- **camera, 15 fps** — where the chair has a camera: publishes its JPEG (the simulated one
  renders in a process of its own, as a real camera's frames are made outside this interpreter).

The loops exchange only the latest values, under one short lock (with the haptic process: seqlocked
shared memory). Zenoh callbacks stamp arrivals with the runtime clock and hand them to the
supervisor; queryables answer at once (training runs on a worker thread and reports progress in the
status reply). ``lockstep=True`` runs no loop and no process: :meth:`ChairRuntime.step` then
advances everything one I/O period in the simulator's order, for the equivalence test.
"""

from __future__ import annotations

import base64
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from tandem.chair_runtime.chair_io import ChairIO, ChairReading
from tandem.chair_runtime.control import (
    CONTROL_DT,
    HAPTIC_DT,
    PHYSICS_DT,
    Hip2Plan,
    LapTracker,
    hip2_inputs,
    offered_sets,
)
from tandem.chair_runtime.hands import CoupledState
from tandem.chair_runtime.haptic_process import HapticProcess, HapticProcessConfig, InlineHaptics, SharedPeriodStats
from tandem.chair_runtime.modes import AssistSource, Feedback, Hip2Source, LocalisationHealth
from tandem.chair_runtime.negotiation import NegotiationParams, applied_command
from tandem.chair_runtime.periodic import PeriodStats, run_periodic
from tandem.chair_runtime.protocol import (
    AssistantInput,
    CameraFrame,
    ChairHealth,
    ChairState,
    CombinedScan,
    EStop,
    InitialPoseRequest,
    MapReply,
    MapRequest,
    Message,
    ModeRequest,
    Particles,
    ProtocolError,
    RecordingRequest,
    StatusReply,
    ReleaseRequest,
    SafetyTransition,
    TakeOverRequest,
    TrainRequest,
    UserInput,
    check_identity,
)
from tandem.chair_runtime.recording import SessionWriter
from tandem.chair_runtime.safety import SafetyDecision, SafetySupervisor, TakeOver
from tandem.chair_runtime.safety_layer import Limit
from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.session import (
    SessionConfig,
    Tick,
    chair_sample,
    hand_params,
    haptics_sample,
    load_setting,
    make_localiser,
    record_tick,
    session_info,
)
from tandem.chair_runtime.sim.lab import CAMERA_DT, SimChairIO, SimulatedPeople, session_rngs
from tandem.chair_runtime.transport import ChairLink, Latest, TransportConfig
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid

SIM_ASSISTANT = "sim-assistant"  # the simulated assistant's sender id in the supervisor
SIM_USER = "sim-user"
COMMAND_KEYS = ("assistant_input", "user_input", "estop")
_PARTICLES_SHOWN = 500
_log = logging.getLogger("tandem.safety")
_LABEL = re.compile(r"[^A-Za-z0-9_.-]+")


# --- configuration -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RuntimeConfig:
    """What the runtime runs. ``user_input``: ``sim`` (the simulated user, wired: never stale) or
    ``network`` (HIP1 from ``cmd/user_input``, watched by the user watchdog). ``user_sender`` binds
    HIP1 to one sender (the user's device, or its account): anyone else's user inputs are refused
    and counted (``user_rejected``); None accepts every sender's.

    The watchdogs fire ``timeout`` after the last input, and an input source dies up to one of its
    periods after its last message: 150 ms for the assistant (50 Hz console) and 80 ms for the user
    (100 Hz or faster devices) keep "released within 200 ms / stopped within 100 ms of the source
    dying" with room for the 1 kHz loop's latency."""

    session: SessionConfig = field(default_factory=lambda: SessionConfig(laps=1_000_000, assist="human"))
    user_input: str = "sim"
    user_sender: str | None = None
    camera: bool = True
    localise: bool = True  # use chair_runtime.localisation.localiser when it is importable
    recordings_dir: Path = Path("recordings")
    assistant_timeout_s: float = 0.15
    user_timeout_s: float = 0.08
    haptic_process: HapticProcessConfig = field(default_factory=HapticProcessConfig)
    # The paper's gains by default. Its NIP (m = 1, Kd 0.25 / 0.2) is damped at ζ ≈ 0.05: haptic
    # devices held by hands absorb that; a position-only device (gamepad, network HIP) does not,
    # and the NIP rings after a step (``tandem chair --nip-damping``).
    negotiation: NegotiationParams = field(default_factory=NegotiationParams)

    def __post_init__(self) -> None:
        if self.user_input not in ("sim", "network"):
            raise InputError(f"runtime: user_input must be sim or network, got {self.user_input!r}")
        if self.user_sender is not None:
            if self.user_input != "network":
                raise InputError("runtime: user_sender binds a network user device: needs user_input='network'")
            try:
                check_identity(self.user_sender)
            except ProtocolError as exc:
                raise InputError(f"runtime: user_sender: {exc}") from None


def _localiser_available() -> bool:
    try:
        import tandem.chair_runtime.localisation.localiser  # noqa: F401
    except ImportError:
        return False
    return True


class Camera(Protocol):
    """A camera the runtime can publish: its frame size and a JPEG of what it sees now."""

    width: int
    height: int

    def render_jpeg(self) -> bytes: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class SafetyEvent:
    """A transition of the safety state, stamped with the runtime clock (s since start)."""

    t: float
    kind: str  # assistant_released | assistant_engaged | chair_stopped | chair_moving | takeover_forced
    controller: str | None
    reason: str


class _Localisation(NamedTuple):
    """How the last scan judged the pose estimate: what the health and the state report."""

    health: LocalisationHealth
    explained: float  # share of the beams the map explains from the estimate
    covariance: np.ndarray | None  # 3×3 over (x, y, yaw)
    twins: int  # other places that fit, not yet ruled out by the scans


def _stopped(decision: SafetyDecision, why: str) -> SafetyDecision:
    """``decision`` with the chair stopped for ``why`` as well (unchanged when ``why`` is empty)."""
    if not why:
        return decision
    return replace(decision, chair_stopped=True, reason="; ".join(r for r in (why, decision.reason) if r))


# --- the runtime -------------------------------------------------------------------------------


def remote_supervision(decision: SafetyDecision | None) -> bool | None:
    """Whether a remote person in control holds HIP₂ now: True while her inputs are fresh, False
    while she is released (in assist learned: she watches the policy), None when nobody remote
    is in control. Both the 1 kHz hand-over and the control tick ask this."""
    if decision is None or decision.controller in (None, SIM_ASSISTANT):
        return None
    return not decision.assistant_released


def _with_loop_watchdogs(decision: SafetyDecision, user_stale: bool, assistant_stale: bool) -> SafetyDecision:
    """What the 1 kHz loop applied by itself (an input's freshness ran out before this thread
    looked): the decision reported and logged must say so too."""
    if user_stale and not decision.chair_stopped:
        decision = _stopped(decision, "user input stale (seen by the 1 kHz loop)")
    if assistant_stale and not decision.assistant_released:
        why = "assistant input stale (seen by the 1 kHz loop)"
        decision = replace(decision, assistant_released=True,
                           reason=f"{decision.reason}; {why}" if decision.reason else why)
    return decision


class ChairRuntime:
    """The chair: loops, safety and services. Use as a context manager (it owns a Zenoh session).

    Without ``chair_io`` it drives the simulated lab of ``config.session`` (with its simulated
    people, its camera and its track's laps); with one (a real chair) HIP₁ comes from the network,
    HIP₂ from a console or the policy, and ``grid`` is the map it localises on (default: the
    session's map, which lacks the world's ``unmapped`` boxes)."""

    def __init__(self, config: RuntimeConfig, transport: TransportConfig, *,
                 clock: Callable[[], float] = time.monotonic, chair_io: ChairIO | None = None,
                 grid: OccupancyGrid | None = None, lockstep: bool = False) -> None:
        if chair_io is not None and config.user_input != "network":
            raise InputError("runtime: a real chair takes HIP1 from the network (user_input='network'), "
                             "never from the simulated user")
        self.config = config
        self.chair_id = transport.chair_id
        self._clock = clock
        self._t0 = clock()
        self.link = ChairLink(transport, clock=self.now)  # inputs stamped on arrival, on this clock
        cfg = config.session
        setting = load_setting(cfg)
        rngs = session_rngs(cfg.seed, cfg.subject)
        camera: Camera | None = None
        if chair_io is None:  # the simulated lab and the people in it
            lab = SimChairIO(setting, chair=cfg.chair, rngs=rngs, camera=config.camera, lasers=cfg.lasers)
            chair_io, camera = lab, (lab.camera_view() if config.camera else None)
            self.people = SimulatedPeople.draw(setting.track, subject=cfg.subject, assistant_id=cfg.assistant_id,
                                               chair=cfg.chair, rngs=rngs, with_user=config.user_input == "sim")
            laps = LapTracker(setting.grid, setting.track, cfg.chair, name=cfg.track)
        else:
            self.people = SimulatedPeople(None, None)
            laps = None
        self.chair_io: ChairIO = chair_io
        self.grid = grid if grid is not None else setting.map  # the chair's map (the world may differ)
        self._world = setting.name
        self.localiser = None
        if config.localise and _localiser_available():
            self.localiser = make_localiser(self.grid, mode="known", start_pose=setting.track.start_pose,
                                            rng=rngs["localisation"])
        self.control = config.session.control_step(
            laps=laps, offered=offered_sets(map_pose=self.localiser is not None or chair_io.ground_truth))
        self.safety = SafetySupervisor(assistant_timeout_s=config.assistant_timeout_s,
                                       user_timeout_s=config.user_timeout_s, yielding=(SIM_ASSISTANT,))
        self.haptic_stats: PeriodStats | SharedPeriodStats = PeriodStats(HAPTIC_DT)  # the process's, once started
        self.control_stats = PeriodStats(PHYSICS_DT)
        self.events: deque[SafetyEvent] = deque(maxlen=1000)
        self.lockstep = lockstep
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()  # one writer of the haptic inputs: the 1 kHz thread or an arrival
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.last_loop_error = ""
        self._assist = AssistSource(cfg.assist)
        self._feedback = Feedback(cfg.feedback)
        if self._assist is AssistSource.LEARNED:
            raise InputError("runtime: start in assist none or human; learned needs a trained policy first")
        self._haptic = self._new_haptics(self._assist)
        self._plan = Hip2Plan(Hip2Source.NOBODY, None, None)
        self._network_hip1 = np.zeros(2)  # the user's device, from cmd/user_input
        self._remote_hip = np.zeros(2)  # the controlling console's or device's HIP₂
        self._sent: tuple[np.ndarray, np.ndarray | None] = (np.zeros(2), None)
        self.hip2_handed: Latest[tuple[float, np.ndarray]] = Latest()
        """Each new HIP₂ the 1 kHz loop was handed, (runtime time, HIP₂): what a latency probe or a
        test waits on — a poll of :attr:`haptic_inputs` would itself take the GIL it measures."""
        self._out: CoupledState | None = None
        self._command = np.zeros(2)
        self._decision: SafetyDecision | None = None
        self._user_seq = 0
        self._sim_seq = 0
        self._state_seq = 0
        self._steps = 0
        self._reading: ChairReading | None = chair_io.reading()
        self._estimate: np.ndarray | None = None
        # health, share of beams explained, 3×3 covariance and twins, as the last scan judged the estimate
        self._localisation = _Localisation(
            LocalisationHealth.NONE if self.localiser is None else LocalisationHealth.LOST, 0.0, None, 0)
        self._estimate_unrecorded = False
        self._initial_pose: tuple[np.ndarray, np.ndarray] | None = None  # asked for, not yet applied
        self._twist = (0.0, 0.0)  # the last command sent to the chair (v m/s, ω rad/s)
        self._limit = Limit(np.zeros(2), 1.0, math.inf)  # the safety layer's last verdict
        self._scans: Latest[tuple[LaserScan, ChairReading | None]] = Latest()  # I/O loop → localisation thread
        self._tick_scale = 1.0  # its least scale since the last control tick (what the log keeps)
        self._scan: LaserScan | None = chair_io.new_scan()  # the latest combined scan
        self._scan_unrecorded = self._scan is not None
        self._writer: SessionWriter | None = None
        self._rec_lock = threading.Lock()  # held while writing a tick and while swapping the writer
        self.last_assistant_input_t = -math.inf  # runtime time of the last accepted remote input
        self.last_user_input_t = -math.inf
        self.recording_path: Path | None = None
        self.last_recording: Path | None = None
        self._training: threading.Thread | None = None
        self.training_status = ""
        self._camera = camera
        if self._assist is AssistSource.HUMAN and self.people.assistant is not None:
            self.safety.take_over(SIM_ASSISTANT, 0.0)

    # -- public state ------------------------------------------------------------------------------
    @property
    def policy(self):
        """The learned policy the control step asks in assist learned (None before training)."""
        return self.control.policy

    @policy.setter
    def policy(self, policy) -> None:
        self.control.policy = policy

    @property
    def command(self) -> np.ndarray:
        """The command applied now: the negotiation's, or zero while the chair is stopped."""
        with self._lock:
            return self._command.copy()

    @property
    def haptic_state(self) -> CoupledState | None:
        """The negotiation's latest tick (None before the first)."""
        with self._lock:
            return self._out

    @property
    def remote_hip(self) -> np.ndarray:
        """The controlling remote assistant's latest accepted HIP₂."""
        with self._lock:
            return self._remote_hip.copy()

    @property
    def haptic_inputs(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(HIP₁ intent, HIP₂ intent) the 1 kHz loop last handed the negotiation (None: no HIP₂)."""
        with self._lock:
            intent1, intent2 = self._sent
        return intent1.copy(), None if intent2 is None else intent2.copy()

    @property
    def plan(self) -> Hip2Plan:
        """The control step's plan for HIP₂ this tick."""
        with self._lock:
            return self._plan

    @property
    def estimate(self) -> np.ndarray | None:
        """The localiser's latest map pose (None before its first)."""
        return None if self._estimate is None else self._estimate.copy()

    @property
    def state_seq(self) -> int:
        """How many state messages have been published."""
        return self._state_seq

    @property
    def laps(self) -> int:
        return self.control.laps.laps if self.control.laps is not None else 0

    # -- clocks & lifetime -------------------------------------------------------------------------
    def now(self) -> float:
        """Runtime time: seconds since this runtime was made, on its own (monotonic) clock."""
        return self._clock() - self._t0

    def __enter__(self) -> ChairRuntime:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        self._haptic.start()  # first: when it cannot start, nothing else has been opened
        if self._haptic.stats is not None:
            self.haptic_stats = self._haptic.stats
        link = self.link.open()
        link.subscribe("assistant_input", self._on_assistant, stamped=True)
        link.subscribe("user_input", self._on_user, stamped=True)
        link.subscribe("estop", self._on_estop)
        handlers: dict[str, Callable[[Message], Message]] = {
            "map": self._serve_map, "status": lambda r: self.status(), "mode": self._serve_mode,
            "takeover": self._serve_takeover, "release": self._serve_release,
            "initial_pose": self._serve_initial_pose,
            "recording": self._serve_recording, "train": self._serve_train,
        }
        for name, handler in handlers.items():
            link.serve(name, handler)
        if self.lockstep:
            return  # no loops: ``step`` drives
        loops = [("haptics", HAPTIC_DT, self._exchange_step, None),
                 ("chair", PHYSICS_DT, self._chair_step, self.control_stats)]
        if self._camera is not None:
            loops.append(("camera", CAMERA_DT, self._camera_step, None))
        for name, period, step, stats in loops:
            th = threading.Thread(target=run_periodic, args=(period, self._guard(name, step), self._stop, stats),
                                  name=f"tandem-{name}", daemon=True)
            th.start()
            self._threads.append(th)
        th = threading.Thread(target=self._localise_loop, name="tandem-localise", daemon=True)
        th.start()
        self._threads.append(th)

    def step(self) -> None:
        """Lockstep only: one I/O period, everything in this thread, in the simulator's order —
        the control tick when due, the inputs to the negotiation, its haptic ticks, the chair."""
        if not self.lockstep:
            raise RuntimeError("ChairRuntime.step drives a lockstep runtime only (its loops run by themselves)")
        self._control_if_due()
        decision = self._send_inputs(self.now())
        self._haptic.advance(round(PHYSICS_DT / HAPTIC_DT))
        self._take_outputs(self.now(), decision)
        self._io_step()

    def _guard(self, name: str, step: Callable[[float], None]) -> Callable[[float], None]:
        """A failing step is counted and the chair commanded to stop; the loop goes on."""

        def guarded(now: float) -> None:
            try:
                step(now)
            except Exception as exc:  # noqa: BLE001 — a bug in one tick must not kill a loop
                with self._lock:
                    self._command = np.zeros(2)
                    self.safety.counters[f"loop_errors_{name}"] += 1
                self.last_loop_error = f"{name}: {type(exc).__name__}: {' '.join(str(exc).split())[:160]}"

        return guarded

    def close(self) -> None:
        """Stop the loops, then the chair: a real chair's last cmd_vel is a zero Twist."""
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads.clear()
        try:
            self.chair_io.close()
        finally:  # a failing zero Twist (bridge gone) must not leave the haptic process or the log open
            self._haptic.close()
            if self._camera is not None:
                self._camera.close()
            with self._rec_lock:
                if self._writer is not None:
                    self._writer.close()
                    self._writer = None
            self.link.close()

    @property
    def running(self) -> bool:
        loops = self.lockstep or (bool(self._threads) and all(th.is_alive() for th in self._threads))
        return loops and self._haptic.alive

    @property
    def haptic_mode(self) -> AssistSource:
        """The assistant mode the haptic loop is running (a mode switch shows once applied)."""
        return self._haptic.mode

    @property
    def haptics(self) -> HapticProcess | InlineHaptics:
        """The haptic loop's handle (its process, or the inline twin in lockstep)."""
        return self._haptic

    @property
    def haptic_pid(self) -> int | None:
        return self._haptic.pid

    # -- inputs (the link's intake threads: short, never raising) ---------------------------------
    def _on_assistant(self, msg: AssistantInput, t: float) -> None:
        """``t``: when it arrived, not when it was decoded — a late decode can only make it staler."""
        with self._lock:
            accepted = self.safety.accept_assistant(msg.sender, msg.seq, t, session=msg.session)
            if accepted:
                self._remote_hip = np.asarray(msg.hip, dtype=float)
                self.last_assistant_input_t = t
        if accepted:
            self._push_inputs()

    def _on_user(self, msg: UserInput, t: float) -> None:
        if self.config.user_input != "network":
            with self._lock:
                self.safety.counters["user_input_ignored"] += 1
            return
        with self._lock:
            bound = self.config.user_sender
            if bound is not None and msg.sender != bound:
                self.safety.counters["user_rejected"] += 1
                return
            accepted = self.safety.accept_user(msg.sender, msg.seq, t, session=msg.session)
            if accepted:
                self._network_hip1 = np.asarray(msg.hip, dtype=float)
                self.last_user_input_t = t
        if accepted:
            self._push_inputs()

    def _push_inputs(self) -> None:
        """An accepted input goes to the 1 kHz loop from the thread it arrived on, not at the
        exchange thread's next tick: a haptic channel wants the put's latency, not a tick's."""
        if not self.lockstep and self._threads and not self._stop.is_set():  # lockstep: ``step`` hands over
            self._send_inputs(self.now())

    def _on_estop(self, msg: EStop) -> None:
        """Anyone may stop the chair; only the controller (while there is one) may reset it."""
        with self._lock:
            if msg.engaged:
                self.safety.estop(msg.sender, msg.reason)
            else:
                self.safety.reset_estop(msg.sender)

    # -- the 1 kHz loop ------------------------------------------------------------------------------
    def _new_haptics(self, assist: AssistSource) -> HapticProcess | InlineHaptics:
        user, assistant_hand = hand_params(self.people)
        if self.lockstep:
            return InlineHaptics(mode=assist, user=user, assistant_hand=assistant_hand, params=self.config.negotiation)
        return HapticProcess(mode=assist, period_s=HAPTIC_DT, config=self.config.haptic_process, user=user,
                             assistant_hand=assistant_hand, params=self.config.negotiation)

    def _exchange_step(self, _: float) -> None:
        """Decide safety, hand the inputs to the haptic process, take its latest tick back.

        The process applies the flags itself (release: the assistant's hand lets go; stopped:
        command zero); the command is also zeroed here at once, and whenever the process is dead
        or silent."""
        t = self.now()
        self._take_outputs(t, self._send_inputs(t))

    def _send_inputs(self, t: float) -> SafetyDecision:
        with self._send_lock:
            return self._send_inputs_locked(t)

    def _send_inputs_locked(self, t: float) -> SafetyDecision:
        io_fault = self.chair_io.stale_reason()
        with self._lock:
            if self.config.user_input == "sim":
                self._user_seq += 1
                self.safety.accept_user(SIM_USER, self._user_seq, t)  # wired: fed every tick
            decision = _stopped(self.safety.decide(t), io_fault)
            user_fresh_s, assistant_fresh_s = self.safety.fresh_for(t)
            plan, assist, feedback = self._plan, self._assist, self._feedback
            intent1 = plan.intent1 if plan.intent1 is not None else self._network_hip1
            supervising = remote_supervision(decision)
            remote = supervising if assist is AssistSource.LEARNED else supervising is not None
            intent2, grip, hip2_vel, mode = hip2_inputs(plan, assist, remote_hip=self._remote_hip if remote else None)
            previous, self._sent = self._sent[1], (intent1, intent2)
        self._haptic.send(intent1=intent1, intent2=intent2, grip=grip, hip2_vel=hip2_vel, mode=mode,
                          feedback=feedback, chair_stopped=decision.chair_stopped,
                          assistant_released=decision.assistant_released,
                          user_fresh_s=user_fresh_s, assistant_fresh_s=assistant_fresh_s)
        if intent2 is not None and intent2 is not previous:  # a new input or plan, not the same one again
            self.hip2_handed((self.now(), intent2.copy()))
        return decision

    def _take_outputs(self, t: float, decision: SafetyDecision) -> None:
        haptic = self._haptic
        fresh = haptic.receive()
        decision = _stopped(decision, haptic.fault())
        decision = _with_loop_watchdogs(decision, *haptic.watchdogs())
        out = haptic.state() if fresh else None
        with self._lock:
            previous, self._decision = self._decision, decision
            if out is not None:
                self._out = out
            self._command = applied_command(haptic.command, chair_stopped=decision.chair_stopped)
        self._log_transitions(t, previous, decision)

    def _log_transitions(self, t: float, before: SafetyDecision | None, now: SafetyDecision) -> None:
        def changed(attr: str) -> bool:
            return before is None or getattr(before, attr) != getattr(now, attr)

        kinds = []
        if changed("assistant_released"):
            kinds.append("assistant_released" if now.assistant_released else "assistant_engaged")
        if changed("chair_stopped"):
            kinds.append("chair_stopped" if now.chair_stopped else "chair_moving")
        for kind in kinds:
            self.events.append(SafetyEvent(t, kind, now.controller, now.reason))
            # At once, from this loop: a console (or a test outside the process) sees the change
            # within a millisecond, not at the state's next 20 Hz tick.
            self.link.publish("safety", SafetyTransition(t=t, kind=kind, controller=now.controller or "",
                                                         reason=now.reason[:400]))

    # -- the chair loop (40 Hz I/O, 20 Hz control) --------------------------------------------------
    def _chair_step(self, _: float) -> None:
        self._control_if_due()
        self._io_step()

    def _io_step(self) -> None:
        """Send the command, let the chair advance, take its odometry and scan. Staleness is
        checked here again, not only at 1 kHz: this is the last place a stale input could still
        move the chair."""
        io = self.chair_io
        with self._lock:
            command = applied_command(self._command.copy(), chair_stopped=bool(io.stale_reason()))
        limit = self.control.limit(command, self._scan)
        with self._lock:
            self._limit, self._tick_scale = limit, min(self._tick_scale, limit.scale)
        self._twist = io.send_command(limit.command)
        io.advance(PHYSICS_DT)
        reading = io.reading()
        if reading is not None:
            self._reading = reading
        scan = io.new_scan()
        if scan is not None:
            self._scan, self._scan_unrecorded = scan, True
            if self.lockstep:
                self._publish_scan(scan, reading)  # in order, as the simulator does
            else:
                self._scans((scan, reading))  # to the localisation thread: AMCL never delays the I/O
        self._steps += 1

    def _localise_loop(self) -> None:
        """Publish and localise each new scan (the newest: a slow update skips, never queues)."""
        seen = 0
        step = self._guard("localise", lambda _: self._publish_scan(*self._scans.get()))
        while not self._stop.is_set():
            if self._scans.wait(timeout_s=0.1, after=seen) is None:
                continue
            seen = self._scans.count
            step(0.0)

    def _publish_scan(self, scan: LaserScan, reading: ChairReading | None) -> None:
        t = self.now()
        self.link.publish("scan", CombinedScan.from_scan(scan, t=t))
        if self.localiser is None or reading is None:
            return
        with self._lock:
            initial, self._initial_pose = self._initial_pose, None
        if initial is not None:
            self.localiser.set_initial_pose(*initial)
        try:
            estimate = self.localiser.update(scan.stamp, scan, odom_pose=reading.odometry_pose,
                                             imu_yaw_rate=reading.imu_yaw_rate)
        except InputError:  # e.g. a scan stamp replayed by a bridge: skip it, keep driving
            with self._lock:
                self.safety.counters["localise_rejected"] += 1
            return
        if estimate is None:
            return
        judged = self.localiser.estimate
        with self._lock:  # the localisation thread writes it, the chair loop records it
            self._estimate = np.asarray(estimate, dtype=float)
            self._estimate_unrecorded = True
            self._localisation = _Localisation(
                self.localiser.health, 0.0 if judged is None else float(np.nan_to_num(judged.explained)),
                None if judged is None else judged.covariance, 0 if judged is None else judged.twins)
        particles = self.localiser.display_particles()
        if particles is not None and len(particles):
            shown = np.asarray(particles, dtype=float)[:_PARTICLES_SHOWN]
            self.link.publish("particles", Particles(t=t, poses=shown.tolist(),
                                                     weights=[1.0 / len(shown)] * len(shown)))

    def _control_if_due(self) -> None:
        if self._steps % round(CONTROL_DT / PHYSICS_DT) == 0:
            self._control_tick()

    def _control_tick(self) -> None:
        """The end of one control tick (laps, state, the log) and the plan for the next."""
        reading = self._reading
        if reading is None:  # a real chair publishes no state before its first odometry
            return
        with self._lock:
            out, assist, sent = self._out, self._assist, self._sent
            command, scale, self._tick_scale = self._limit.command.copy(), self._tick_scale, 1.0
        if self._steps > 0 and out is not None:
            clearance, lap = self.control.finish(reading.stamp, reading)
            if lap is not None:
                self.link.publish("lap", lap)
            self._publish_state(self.now(), out, reading)
            with self._rec_lock:
                if self._writer is not None:
                    self._record(self._writer, out, sent, command, reading, clearance, lap, scale)
        hip1 = out.hip1 if out is not None else np.zeros(2)
        hip2 = out.hip2 if out is not None else np.zeros(2)
        intent1, assistant = self.people.step(reading.stamp, reading, self._scan, hip1=hip1, hip2=hip2, dt=CONTROL_DT)
        with self._lock:
            sim_in_control, decision = self.safety.controller == SIM_ASSISTANT, self._decision
        with self._lock:
            estimate = self._estimate
        plan = self.control.plan(assist, user_intent=intent1, hip1=hip1, reading=reading, scan=self._scan,
                                 assistant=assistant if sim_in_control else None,
                                 remote_supervisor=remote_supervision(decision),
                                 nip=None if out is None else np.stack([out.nip, out.nip_vel]),
                                 map_pose=estimate if self.localiser is not None else  # as a replay reads it
                                 reading.pose if self.chair_io.ground_truth else None)
        t = self.now()
        with self._lock:
            self._plan = plan
            if sim_in_control and assistant is not None:
                self._sim_seq += 1
                self.safety.accept_assistant(SIM_ASSISTANT, self._sim_seq, t)

    def _publish_state(self, t: float, h: CoupledState, reading: ChairReading) -> None:
        v = lambda a: [float(a[0]), float(a[1])]  # noqa: E731
        with self._lock:
            pose = self._estimate if self._estimate is not None else reading.pose
            cov = self._localisation.covariance
        self._state_seq += 1
        self.link.publish("state", ChairState(
            t=t, seq=self._state_seq, pose=[float(x) for x in pose],
            pose_cov=[0.0] * 9 if cov is None else [float(x) for x in np.asarray(cov).ravel()],
            hip1=v(h.hip1), hip2=v(h.hip2), nip=v(h.nip), f_h1n=v(h.f_h1n), f_h2n=v(h.f_h2n),
            f_on=v(h.f_on), f_d1=v(h.f_d1), f_d2=v(h.f_d2),
            command=v(self._twist),
            velocity=v(reading.odometry_velocity), assist=self._assist, feedback=self._feedback,
            hip2_source=self._plan.source, safety_layer=self.control.safety_layer is not None,
            limit_scale=self._limit.scale,
            health=self.health(collisions=int(reading.collisions)),
        ))

    def health(self, *, collisions: int | None = None) -> ChairHealth:
        """The safety decision and every counter: supervisor, rejected payloads, loop timing."""
        with self._lock:
            d = self._decision
            counters = dict(self.safety.counters)
        for name, n in self.link.rejected.items():
            counters[f"rejected_{name}"] = int(n)
        for name, n in self.link.dropped.items():
            counters[f"dropped_{name}"] = int(n)
        for name, n in self.link.forged.items():
            counters[f"forged_{name}"] = int(n)
        p50, p99 = self.haptic_stats.percentiles()
        if math.isfinite(p99):
            counters["haptic_period_err_p50_us"] = round(p50 * 1e6)
            counters["haptic_period_err_p99_us"] = round(p99 * 1e6)
        counters["haptic_ticks"] = self.haptic_stats.ticks
        counters["haptic_overruns"] = self.haptic_stats.overruns
        counters["chair_ticks"] = self.control_stats.ticks  # the 40 Hz I/O loop, and the deadlines it
        counters["chair_overruns"] = self.control_stats.overruns  # missed (each one a step not run)
        counters.update(self._haptic.counters())
        counters["laps"] = self.laps
        reading = self._reading
        counters["collisions"] = int(collisions if collisions is not None else (reading.collisions if reading else 0))
        counters["pose_is_ground_truth"] = int(self._estimate is None and self.chair_io.ground_truth)
        counters["policy_rejected"] = self.control.policy_rejected
        counters.update(self.chair_io.counters())
        with self._lock:
            localisation, explained, _, twins = self._localisation
        return ChairHealth(
            estop=bool(d and d.estop), chair_stopped=bool(d and d.chair_stopped),
            assistant_released=bool(d is None or d.assistant_released), localised=self._estimate is not None,
            localisation=localisation, beams_explained=min(max(explained, 0.0), 1.0), twins=twins,
            controller=(d.controller or "") if d else "", reason=d.reason if d else "starting", counters=counters,
        )

    def _record(self, writer: SessionWriter, h: CoupledState, sent: tuple[np.ndarray, np.ndarray | None],
                command: np.ndarray, reading: ChairReading, clearance: float, lap, limit_scale: float) -> None:
        t = reading.stamp  # the chair's clock, as its scans
        intent1, intent2 = sent
        haptics = haptics_sample(t, h, intent1, np.zeros(2) if intent2 is None else intent2, command,
                                 self._assist is not AssistSource.NONE, limit_scale=limit_scale,
                                 hip2_source=self._plan.source)
        scan, self._scan_unrecorded = (self._scan if self._scan_unrecorded else None), False
        with self._lock:
            estimate, self._estimate_unrecorded = (self._estimate if self._estimate_unrecorded else None), False
        record_tick(writer, Tick(t=t, haptics=haptics, chair=chair_sample(t, reading, clearance), scan=scan, lap=lap,
                                 estimate=estimate))

    # -- the camera loop ------------------------------------------------------------------------------
    def _camera_step(self, _: float) -> None:
        cam = self._camera
        jpeg = cam.render_jpeg()
        self.link.publish("camera", CameraFrame(t=self.now(), width=cam.width, height=cam.height,
                                                jpeg_b64=base64.b64encode(jpeg).decode()))

    # -- services (zenoh threads: answer at once) ---------------------------------------------------
    def status(self, ok: bool = True, reason: str = "") -> StatusReply:
        with self._lock:
            controller = self.safety.controller or ""
            estop = self.safety.estopped
        recording = self._writer is not None
        if not reason and self.training_status:
            reason = self.training_status
        return StatusReply(ok=ok, reason=reason, chair_id=self.chair_id, assist=self._assist,
                           feedback=self._feedback, controller=controller, recording=recording, estop=estop)

    def _serve_map(self, _: MapRequest) -> MapReply:
        return MapReply.from_grid(self.grid)

    def _refused(self, sender: str, what: str) -> StatusReply | None:
        """The refusal when another assistant is in control (only the controller changes what the
        chair does), else None."""
        with self._lock:
            why = self.safety.refusal(sender, what)
        return self.status(False, why) if why else None

    def _serve_mode(self, req: ModeRequest) -> StatusReply:
        return self._refused(req.sender, "change the mode") or self.set_mode(req.assist, req.feedback)

    def set_mode(self, assist: AssistSource, feedback: Feedback) -> StatusReply:
        """Switch who may hold HIP₂ and what the user's device renders (the haptic loop follows on
        its next tick); learned needs a policy."""
        if assist is AssistSource.LEARNED and self.policy is None:
            return self.status(False, "no policy yet: record a demonstration and train first")
        with self._lock:
            if assist is not self._assist:
                self.control.reset_policy()
            self._assist, self._feedback = assist, feedback
            if assist is AssistSource.HUMAN and self.safety.controller is None and self.people.assistant is not None:
                self.safety.take_over(SIM_ASSISTANT, self.now())
        return self.status(True, f"assist {assist.value}, feedback {feedback.value}")

    def _serve_takeover(self, req: TakeOverRequest) -> StatusReply:
        """Refused while another assistant is in control, unless forced: then logged as a safety
        event (``takeover_forced``) and a warning, and counted."""
        t = self.now()
        with self._lock:
            before = self.safety.controller
            outcome = self.safety.take_over(req.sender, t, force=req.force)
        if not outcome:
            return self.status(False, f"{before} is in control: {req.sender} may take over only by forcing it "
                                      "(an explicit override, logged)")
        if outcome is TakeOver.FORCED:
            why = f"{req.sender} forced a take-over from {before}"
            self.events.append(SafetyEvent(t, "takeover_forced", req.sender, why))
            self.link.publish("safety", SafetyTransition(t=t, kind="takeover_forced", controller=req.sender, reason=why))
            _log.warning("chair %s: %s", self.chair_id, why)
            return self.status(True, f"{why} (override logged)")
        return self.status(True, f"{req.sender} took over from {before or 'nobody'}")

    def _serve_release(self, req: ReleaseRequest) -> StatusReply:
        with self._lock:
            controller = self.safety.controller
            released = self.safety.release(req.sender)
        if not released:
            return self.status(False, f"{req.sender} is not in control (the controller is {controller or 'nobody'})")
        return self.status(True, f"{req.sender} released control")

    def _serve_initial_pose(self, req: InitialPoseRequest) -> StatusReply:
        """rviz's "2D Pose Estimate": handed to the chair loop, which owns the localiser, and applied
        before its next scan (a zenoh thread must not step the filter under the loop's feet)."""
        refused = self._refused(req.sender, "set the initial pose")
        if refused is not None:
            return refused
        if self.localiser is None:
            return self.status(False, "no localiser running: the pose is ground truth")
        cov = np.diag([req.std_xy ** 2, req.std_xy ** 2, req.std_yaw ** 2])
        with self._lock:
            self._initial_pose = (np.asarray(req.pose, dtype=float), cov)
        return self.status(True, f"initial pose set to {req.pose}")

    def _serve_recording(self, req: RecordingRequest) -> StatusReply:
        refused = self._refused(req.sender, f"{req.action} a recording")
        if refused is not None:
            return refused
        return self.start_recording(req.label) if req.action == "start" else self.stop_recording()

    def start_recording(self, label: str = "") -> StatusReply:
        """Record the session from the next control tick to ``recordings_dir/LABEL-TIME.mcap``."""
        with self._rec_lock:
            if self._writer is not None:
                return self.status(False, f"already recording to {self.recording_path}")
            label = _LABEL.sub("_", label)[:60] or "session"
            self.config.recordings_dir.mkdir(parents=True, exist_ok=True)
            path = self.config.recordings_dir / f"{label}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
            info = session_info(self.config.session, self._world, assist=self._assist, feedback=self._feedback,
                                phase=label)
            self._writer = SessionWriter(path, info, exist="rename")  # a taken name → LABEL-TIME-2.mcap
            self.recording_path = path = self._writer.path
        return self.status(True, f"recording to {path}")

    def stop_recording(self) -> StatusReply:
        with self._rec_lock:
            if self._writer is None:
                return self.status(False, "not recording")
            self._writer.close()
            self.last_recording, self.recording_path = self._writer.path, None  # its name may have moved on
            self._writer = None
        return self.status(True, f"recorded {self.last_recording}")

    def _serve_train(self, req: TrainRequest) -> StatusReply:
        refused = self._refused(req.sender, "train a policy")
        if refused is not None:
            return refused
        if self._training is not None and self._training.is_alive():
            return self.status(False, "already training")
        if req.recording == "last":
            if self.last_recording is None:
                return self.status(False, "nothing recorded yet")
            path = self.last_recording
        else:  # only the chair's own recordings: a console must not name arbitrary files
            path = self.config.recordings_dir / Path(req.recording).name
            if not path.is_file():
                return self.status(False, f"no recording {path.name} on this chair")
        self.training_status = f"training on {path.name}" + (f" lap {req.lap}" if req.lap is not None else "")
        self._training = threading.Thread(target=self._train, args=(path, req.lap), name="tandem-train", daemon=True)
        self._training.start()
        return self.status(True, self.training_status)

    def _train(self, path: Path, lap: int | None) -> None:
        """``tandem train`` in-process (same builder, defaults and refusals); the model is kept beside the recording."""
        from tandem.chair_runtime.policy.training import train_from_recording

        def progress(message: str) -> None:
            self.training_status = f"training: {message}"

        try:
            policy, what = train_from_recording(path, lap=lap, progress=progress)
        except Exception as exc:  # noqa: BLE001 — report, never kill the chair
            self.training_status = f"training failed: {' '.join(str(exc).split())[:500]}"
            return
        self.policy = policy
        self.training_status = f"trained on {what}; assist learned is available"

    def wait_trained(self, timeout_s: float) -> bool:
        """Wait for the training in progress: True when it finished with a model (a refusal is False).

        With no training started, whether the chair has a policy at all (e.g. loaded at start)."""
        th = self._training
        if th is None:
            return self.policy is not None
        th.join(timeout_s)
        return not th.is_alive() and self.training_status.startswith("trained on ")
