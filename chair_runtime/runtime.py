"""The live chair runtime: real-time loops around the (simulated) chair, served over Zenoh.

Three loops with absolute-deadline timing (sleep until the next period, never accumulate drift,
skip — and count — deadlines missed by more than a period):

- **haptics, 1 kHz** — :class:`CoupledHaptics` (eq. 1–2 one tick at a time) in a process of its
  own (:mod:`chair_runtime.haptic_process`: no GIL shared with lasers and camera), fed through
  shared memory by an exchange thread here that owns the :class:`SafetySupervisor` decision at the
  same rate, so a stale assistant is released and a stale user stopped within a tick or so of the
  watchdog expiring, and a dead haptic process stops the chair;
- **simulation, 40 Hz physics / 20 Hz control** — owns the chair, lasers, combiner, localiser and
  the simulated people; publishes state (20 Hz), scan and particles (10 Hz) and laps;
- **camera, 15 fps** — renders the front camera from the latest pose and publishes it as JPEG.

With ``chair_io`` (a :class:`~chair_runtime.ros2.Ros2ChairIO`: a real chair through
zenoh-bridge-ros2dds) the 40 Hz loop drives that chair instead of the simulation: it sends the
negotiated command as cmd_vel (zero whenever the supervisor stops the chair or odometry / a laser
goes stale), takes the bridged, merged laser scans and the odometry pose and velocity, and there is
no simulated user, assistant, camera or lap counter (HIP1 comes from the network, HIP2 from a
console or the policy).

The loops exchange only the latest values, under one short lock (with the haptic process: seqlocked
shared memory). Zenoh callbacks stamp arrivals
with the runtime clock and hand them to the supervisor; queryables answer at once (training runs
on a worker thread and reports progress in the status reply).
"""

from __future__ import annotations

import base64
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from chair_runtime.hands import AssistantMode, CoupledState, HandParams
from chair_runtime.haptic_process import HapticProcess, HapticProcessConfig, SharedPeriodStats
from chair_runtime.negotiation import FeedbackCondition, FiniteDifference, NegotiationParams
from chair_runtime.protocol import (
    AssistantInput,
    AssistSource,
    CameraFrame,
    ChairHealth,
    ChairState,
    CombinedScan,
    EStop,
    Feedback,
    InitialPoseRequest,
    MapReply,
    MapRequest,
    Message,
    ModeRequest,
    Particles,
    RecordingRequest,
    StatusReply,
    ReleaseRequest,
    TakeOverRequest,
    TrainRequest,
    UserInput,
)
from chair_runtime.recording import SessionWriter, read_session
from chair_runtime.safety import SafetyDecision, SafetySupervisor
from chair_runtime.scan import LaserScan
from chair_runtime.session import (
    ASSISTANT_REST_GRIP,
    CAMERA_DT,
    CONTROL_DT,
    HAPTIC_DT,
    PHYSICS_DT,
    SessionConfig,
    SimulatedSession,
    Tick,
    haptics_sample,
    record_tick,
)
from chair_runtime.sim.chair import ChairState as SimChairState
from chair_runtime.sim.people import Observation
from chair_runtime.transport import ChairLink, TransportConfig
from common.errors import InputError

if TYPE_CHECKING:
    from chair_runtime.ros2 import Ros2ChairIO

SIM_ASSISTANT = "sim-assistant"  # the simulated assistant's sender id in the supervisor
SIM_USER = "sim-user"
COMMAND_KEYS = ("assistant_input", "user_input", "estop")
_PARTICLES_SHOWN = 500
_LABEL = re.compile(r"[^A-Za-z0-9_.-]+")


# --- deadline loops ------------------------------------------------------------------------------


class PeriodStats:
    """Period error of a periodic loop: |Δt_k − T| between successive wake-ups, over a window.

    Kept in a ring of the last ``window`` periods (numbers for the health message, not a log)."""

    def __init__(self, period_s: float, window: int = 10_000) -> None:
        self.period_s = float(period_s)
        self._errors: deque[float] = deque(maxlen=window)
        self._last: float | None = None
        self.ticks = 0
        self.overruns = 0  # deadlines skipped because the loop fell more than a period behind

    def wake(self, t: float) -> None:
        if self._last is not None:
            self._errors.append(abs((t - self._last) - self.period_s))
        self._last = t
        self.ticks += 1

    def reset(self) -> None:
        """Start a new measurement window (e.g. once a console is connected)."""
        self._errors.clear()
        self._last = None
        self.ticks = self.overruns = 0

    def skipped(self, n: int) -> None:
        self.overruns += n
        self._last = None  # the next interval spans the gap: not a period

    def percentiles(self, q: tuple[float, ...] = (50.0, 99.0)) -> tuple[float, ...]:
        """Period error percentiles in seconds (NaN before two wake-ups)."""
        if not self._errors:
            return tuple(math.nan for _ in q)
        return tuple(float(v) for v in np.percentile(np.fromiter(self._errors, float), q))


def run_periodic(period_s: float, step: Callable[[float], None], stop: threading.Event,
                 stats: PeriodStats | None = None, *, clock: Callable[[], float] = time.perf_counter,
                 spin_s: float = 0.0) -> None:
    """Call ``step(now)`` every ``period_s`` on absolute deadlines until ``stop`` is set.

    Sleeping to a deadline (not for a period) keeps the rate exact whatever ``step`` costs; a loop
    that fell more than one period behind skips the missed deadlines instead of bursting. With
    ``spin_s`` the sleep ends that long before the deadline and the rest is busy-waited: the
    sleep's wake-up latency (tens of µs, more under load) is hidden, at the cost of a core."""
    deadline = clock() + period_s
    while not stop.is_set():
        delay = deadline - clock()
        if delay > spin_s:
            time.sleep(delay - spin_s)
        while spin_s and clock() < deadline:
            pass
        now = clock()
        if stats is not None:
            stats.wake(now)
        step(now)
        deadline += period_s
        behind = clock() - deadline
        if behind > period_s:  # resume on the first deadline still ahead
            missed = int(behind // period_s) + 1
            deadline += missed * period_s
            if stats is not None:
                stats.skipped(missed)


# --- configuration -----------------------------------------------------------------------------


@dataclass(frozen=True)
class RuntimeConfig:
    """What the runtime runs. ``user_input``: ``sim`` (the simulated user, wired: never stale) or
    ``network`` (HIP1 from ``cmd/user_input``, watched by the user watchdog).

    The watchdogs fire ``timeout`` after the last input, and an input source dies up to one of its
    periods after its last message: 150 ms for the assistant (50 Hz console) and 80 ms for the user
    (100 Hz or faster devices) keep "released within 200 ms / stopped within 100 ms of the source
    dying" with room for the 1 kHz loop's latency."""

    session: SessionConfig = field(default_factory=lambda: SessionConfig(laps=1_000_000, assist="human"))
    user_input: str = "sim"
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


def _localiser_available() -> bool:
    try:
        import chair_runtime.localisation.localiser  # noqa: F401
    except ImportError:
        return False
    return True


_MODES = {AssistSource.NONE: AssistantMode.NONE, AssistSource.HUMAN: AssistantMode.HUMAN,
          AssistSource.LEARNED: AssistantMode.POLICY}
_FEEDBACK = {Feedback.HAPTIC: FeedbackCondition.HAPTIC, Feedback.NONE: FeedbackCondition.NON_HAPTIC}


@dataclass
class _Inputs:
    """What the haptic loop reads each tick (written by the sim thread and zenoh callbacks)."""

    intent1: np.ndarray = field(default_factory=lambda: np.zeros(2))
    sim_intent2: np.ndarray = field(default_factory=lambda: np.zeros(2))
    sim_grip: float = 1.0
    remote_hip: np.ndarray = field(default_factory=lambda: np.zeros(2))
    policy_cmd: np.ndarray = field(default_factory=lambda: np.zeros(2))
    policy_vel: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass(frozen=True)
class SafetyEvent:
    """A transition of the safety state, stamped with the runtime clock (s since start)."""

    t: float
    kind: str  # assistant_released | assistant_engaged | chair_stopped | chair_moving
    controller: str | None
    reason: str


def _stopped(decision: SafetyDecision, why: str) -> SafetyDecision:
    """``decision`` with the chair stopped for ``why`` as well (unchanged when ``why`` is empty)."""
    if not why:
        return decision
    return replace(decision, chair_stopped=True, reason="; ".join(r for r in (why, decision.reason) if r))


def training_set(path: str | Path, lap: int = 1) -> tuple[np.ndarray, np.ndarray, str]:
    """Features (N, D) and the assistant's HIP2 (N, 2) at every scan of a recorded demonstration.

    Lap ``lap`` when the log has it; a log without a complete lap (a short demonstration) is used
    whole. The velocity and HIPs are the nearest control samples at or after each scan stamp."""
    from chair_runtime.policy import extract_features_batch

    log = read_session(path)
    if not log.scans or not log.haptics:
        raise InputError(f"{path}: no scans or haptics samples to train on")
    if log.laps and lap <= len(log.laps):
        ev = log.laps[lap - 1]
        lo, hi, what = ev.start_t, ev.t, f"lap {lap}"
    elif log.laps:
        raise InputError(f"{path}: lap {lap} requested, the log has {len(log.laps)}")
    else:
        lo, hi, what = -math.inf, math.inf, "the whole recording (no complete lap)"
    scans = [s for s in log.scans if lo <= s.stamp <= hi]
    t_h, t_c = log.haptics["t"], log.chair["t"]
    ih = np.clip(np.searchsorted(t_h, [s.stamp for s in scans]), 0, len(t_h) - 1)
    ic = np.clip(np.searchsorted(t_c, [s.stamp for s in scans]), 0, len(t_c) - 1)
    features = extract_features_batch(scans, log.chair["velocity"][ic], log.haptics["hip1"][ih])
    return features, log.haptics["hip2"][ih], what


class _LiveSimulation(SimulatedSession):
    """The simulated lab split for real time: physics steps and people ticks called separately.

    The parent's ``tick`` does haptics inline; here haptics belong to the 1 kHz loop, so the
    chair is stepped with whatever command the negotiation holds at that instant."""

    def physics_step(self, command: np.ndarray) -> LaserScan | None:
        self.chair.step(command, PHYSICS_DT)
        self.t += PHYSICS_DT
        return self.sense()

    def observe(self, hip1: np.ndarray) -> Observation:
        state = self.chair.state()
        return Observation(t=self.t, pose=state.pose, velocity=state.odometry_velocity, scan=self.scan,
                           user_command=hip1)


# --- the runtime -------------------------------------------------------------------------------


class ChairRuntime:
    """The chair: loops, safety and services. Use as a context manager (it owns a Zenoh session)."""

    def __init__(self, config: RuntimeConfig, transport: TransportConfig, *,
                 clock: Callable[[], float] = time.monotonic, chair_io: Ros2ChairIO | None = None) -> None:
        if chair_io is not None and config.user_input != "network":
            raise InputError("runtime: a real chair takes HIP1 from the network (user_input='network'), "
                             "never from the simulated user")
        self.config = config
        self.chair_io = chair_io
        self.chair_id = transport.chair_id
        self.link = ChairLink(transport)
        self._clock = clock
        self._t0 = clock()
        cfg = config.session
        self.localised = config.localise and _localiser_available()
        self.sim = _LiveSimulation(replace(cfg, assist="human", camera=False,
                                           localise="known" if self.localised else None))
        self.grid = self.sim.setting.grid
        self.safety = SafetySupervisor(assistant_timeout_s=config.assistant_timeout_s,
                                       user_timeout_s=config.user_timeout_s)
        self.haptic_stats: PeriodStats | SharedPeriodStats = PeriodStats(HAPTIC_DT)  # the process's, once started
        self.control_stats = PeriodStats(PHYSICS_DT)
        self.events: deque[SafetyEvent] = deque(maxlen=1000)
        self.policy = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.last_loop_error = ""
        self._inputs = _Inputs()
        self._assist = AssistSource(cfg.assist)
        self._feedback = Feedback(cfg.feedback)
        if self._assist is AssistSource.LEARNED:
            raise InputError("runtime: start in assist none or human; learned needs a trained policy first")
        self._haptic = self._new_haptic_process(self._assist)
        self._out: CoupledState | None = None
        self._command = np.zeros(2)
        self._decision: SafetyDecision | None = None
        self._user_seq = 0
        self._sim_seq = 0
        self._hip2_fd = FiniteDifference(CONTROL_DT)
        self._state_seq = 0
        self._steps = 0
        self._pose = np.asarray(self.sim.chair.pose, dtype=float).copy()
        self._estimate: np.ndarray | None = None
        self._twist = (0.0, 0.0)  # the real chair's last cmd_vel (v m/s, ω rad/s)
        self._scan: LaserScan | None = None  # the real chair's latest merged scan
        self._scan_unrecorded = False
        self._writer: SessionWriter | None = None
        self._rec_lock = threading.Lock()  # held while writing a tick and while swapping the writer
        self.last_assistant_input_t = -math.inf  # runtime time of the last accepted remote input
        self.last_user_input_t = -math.inf
        self.recording_path: Path | None = None
        self.last_recording: Path | None = None
        self._training: threading.Thread | None = None
        self.training_status = ""
        self._camera = None
        if config.camera and chair_io is None:  # the camera renders the simulated lab, not a real room
            from chair_runtime.sim.camera import FrontCamera

            setting = self.sim.setting
            self._camera = FrontCamera(setting.grid, colours=setting.colours, heights=setting.heights)
        if self._assist is AssistSource.HUMAN and chair_io is None:
            self.safety.take_over(SIM_ASSISTANT, 0.0)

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
        self.haptic_stats = self._haptic.stats
        link = self.link.open()
        link.subscribe("assistant_input", self._on_assistant)
        link.subscribe("user_input", self._on_user)
        link.subscribe("estop", self._on_estop)
        handlers: dict[str, Callable[[Message], Message]] = {
            "map": self._serve_map, "status": lambda r: self.status(), "mode": self._serve_mode,
            "takeover": self._serve_takeover, "release": self._serve_release,
            "initial_pose": self._serve_initial_pose,
            "recording": self._serve_recording, "train": self._serve_train,
        }
        for name, handler in handlers.items():
            link.serve(name, handler)
        loops = [("haptics", HAPTIC_DT, self._exchange_step, None),
                 ("simulation" if self.chair_io is None else "chair", PHYSICS_DT, self._sim_step, self.control_stats)]
        if self._camera is not None:
            loops.append(("camera", CAMERA_DT, self._camera_step, None))
        for name, period, step, stats in loops:
            th = threading.Thread(target=run_periodic, args=(period, self._guard(name, step), self._stop, stats),
                                  name=f"tandem-{name}", daemon=True)
            th.start()
            self._threads.append(th)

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
            if self.chair_io is not None:
                self.chair_io.close()
        finally:  # a failing zero Twist (bridge gone) must not leave the haptic process or the log open
            self._haptic.close()
            with self._rec_lock:
                if self._writer is not None:
                    self._writer.close()
                    self._writer = None
            self.link.close()

    @property
    def running(self) -> bool:
        return bool(self._threads) and all(th.is_alive() for th in self._threads) and self._haptic.alive

    @property
    def haptic_mode(self) -> AssistantMode:
        """The assistant mode the haptic process is running (a mode switch shows once applied)."""
        return self._haptic.mode

    @property
    def haptic_pid(self) -> int | None:
        return self._haptic.pid

    # -- inputs (zenoh threads: short, never raising) ----------------------------------------------
    def _on_assistant(self, msg: AssistantInput) -> None:
        t = self.now()
        with self._lock:
            if self.safety.accept_assistant(msg.sender, msg.seq, t):
                self._inputs.remote_hip = np.asarray(msg.hip, dtype=float)
                self.last_assistant_input_t = t

    def _on_user(self, msg: UserInput) -> None:
        if self.config.user_input != "network":
            with self._lock:
                self.safety.counters["user_input_ignored"] += 1
            return
        t = self.now()
        with self._lock:
            if self.safety.accept_user(msg.sender, msg.seq, t):
                self._inputs.intent1 = np.asarray(msg.hip, dtype=float)
                self.last_user_input_t = t

    def _on_estop(self, msg: EStop) -> None:
        with self._lock:
            if msg.engaged:
                self.safety.estop(msg.sender, msg.reason)
            else:
                self.safety.reset_estop(msg.sender)


    # -- the 1 kHz loop ------------------------------------------------------------------------------
    def _new_haptic_process(self, assist: AssistSource) -> HapticProcess:
        user = self.sim.user.params
        helper = self.sim.assistant.params
        return HapticProcess(
            mode=_MODES[assist], period_s=HAPTIC_DT, config=self.config.haptic_process,
            user=HandParams(stiffness=user.hand_stiffness, damping=user.hand_damping),
            assistant_hand=HandParams(stiffness=helper.hand_stiffness, damping=helper.hand_damping),
            params=self.config.negotiation,
        )

    def _exchange_step(self, _: float) -> None:
        """Decide safety, hand the inputs to the haptic process, take its latest tick back.

        The process applies the flags itself (release: the assistant's hand lets go; stopped:
        command zero); the command is also zeroed here at once, and whenever the process is dead
        or silent."""
        t = self.now()
        io_fault = self._io_fault()
        with self._lock:
            if self.config.user_input == "sim":
                self._user_seq += 1
                self.safety.accept_user(SIM_USER, self._user_seq, t)  # wired: fed every tick
            decision = _stopped(self.safety.decide(t), io_fault)
            inp, assist, feedback = self._inputs, self._assist, _FEEDBACK[self._feedback]
            intent1 = inp.intent1
            intent2, hip2_vel, grip = None, None, 1.0
            if assist is AssistSource.HUMAN:
                if decision.controller == SIM_ASSISTANT:
                    intent2, grip = inp.sim_intent2, inp.sim_grip
                else:
                    intent2 = inp.remote_hip
            elif assist is AssistSource.LEARNED:
                intent2, hip2_vel = inp.policy_cmd, inp.policy_vel
        haptic = self._haptic
        haptic.send(intent1=intent1, intent2=intent2, grip=grip, hip2_vel=hip2_vel, mode=_MODES[assist],
                    feedback=feedback, chair_stopped=decision.chair_stopped,
                    assistant_released=decision.assistant_released)
        fresh = haptic.receive()
        decision = _stopped(decision, haptic.fault())
        out = haptic.state() if fresh else None
        with self._lock:
            previous, self._decision = self._decision, decision
            if out is not None:
                self._out = out
            self._command = np.zeros(2) if decision.chair_stopped else haptic.command
        self._log_transitions(t, previous, decision)

    def _log_transitions(self, t: float, before: SafetyDecision | None, now: SafetyDecision) -> None:
        def changed(attr: str) -> bool:
            return before is None or getattr(before, attr) != getattr(now, attr)

        if changed("assistant_released"):
            kind = "assistant_released" if now.assistant_released else "assistant_engaged"
            self.events.append(SafetyEvent(t, kind, now.controller, now.reason))
        if changed("chair_stopped"):
            kind = "chair_stopped" if now.chair_stopped else "chair_moving"
            self.events.append(SafetyEvent(t, kind, now.controller, now.reason))

    # -- the simulation loop (40 Hz physics, 20 Hz control) -----------------------------------------
    def _sim_step(self, _: float) -> None:
        with self._lock:
            command = self._command.copy()
        if self.chair_io is None:
            scan = self.sim.physics_step(command)
            self._pose = np.asarray(self.sim.chair.pose, dtype=float).copy()
        else:
            command, scan = self._drive(command)
        if scan is not None:
            self._publish_scan(scan)
        self._steps += 1
        if self._steps % round(CONTROL_DT / PHYSICS_DT) == 0:
            self._control_tick(command)

    def _publish_scan(self, scan: LaserScan) -> None:
        t = self.now()
        self.link.publish("scan", CombinedScan.from_scan(scan, t=t))
        if self.sim.localiser is None:
            return
        estimate, particles = self.sim.localise(scan) if self.chair_io is None else self._localise_real(scan)
        if estimate is not None:
            self._estimate = np.asarray(estimate, dtype=float)
        if particles is not None and len(particles):
            shown = np.asarray(particles, dtype=float)[:_PARTICLES_SHOWN]
            self.link.publish("particles", Particles(t=t, poses=shown.tolist(),
                                                     weights=[1.0 / len(shown)] * len(shown)))

    def _control_tick(self, command: np.ndarray) -> None:
        sim, real = self.sim, self.chair_io is not None
        with self._lock:
            out, assist = self._out, self._assist
        hip1 = out.hip1 if out is not None else np.zeros(2)
        state = self._real_state() if real else sim.chair.state()
        obs = self._real_observation(hip1, state) if real else sim.observe(hip1)
        intent1 = sim.user.step(obs, CONTROL_DT) if self.config.user_input == "sim" else None
        sim_intent2, grip = np.zeros(2), 1.0
        if not real:  # a real chair's assistant is a person at a console, or the policy
            sim_intent2 = sim.assistant.step(obs, CONTROL_DT)
            grip = ASSISTANT_REST_GRIP + (1.0 - ASSISTANT_REST_GRIP) * sim.assistant.engagement
        policy_cmd = policy_vel = None
        if assist is AssistSource.LEARNED and self.policy is not None and obs.scan is not None:
            policy_cmd, ok = self.policy.predict_command(obs.scan, obs.velocity, hip1)
            policy_vel = self._hip2_fd(policy_cmd)
        t = self.now()
        with self._lock:
            if intent1 is not None:
                self._inputs.intent1 = intent1
            self._inputs.sim_intent2, self._inputs.sim_grip = sim_intent2, grip
            if policy_cmd is not None:
                self._inputs.policy_cmd, self._inputs.policy_vel = np.asarray(policy_cmd), np.asarray(policy_vel)
            if self.safety.controller == SIM_ASSISTANT:
                self._sim_seq += 1
                self.safety.accept_assistant(SIM_ASSISTANT, self._sim_seq, t)
        if out is None or state is None:  # a real chair publishes no state before its first odometry
            return
        lap = None if real else sim.detect_lap(state)
        if lap is not None:
            self.link.publish("lap", lap)
        self._publish_state(t, out, command, state)
        with self._rec_lock:
            if self._writer is not None:
                self._record(self._writer, out, intent1 if intent1 is not None else hip1, command, state, lap)

    def _publish_state(self, t: float, h: CoupledState, command: np.ndarray, state: SimChairState) -> None:
        v = lambda a: [float(a[0]), float(a[1])]  # noqa: E731
        pose = self._estimate if self._estimate is not None else state.pose
        cfg = self.config.session.chair
        sent = self._twist if self.chair_io is not None else (command[0] * cfg.v_max, command[1] * cfg.w_max)
        self._state_seq += 1
        self.link.publish("state", ChairState(
            t=t, seq=self._state_seq, pose=[float(x) for x in pose], pose_cov=[0.0] * 9,
            hip1=v(h.hip1), hip2=v(h.hip2), nip=v(h.nip), f_h1n=v(h.f_h1n), f_h2n=v(h.f_h2n),
            f_on=v(h.f_on), f_d1=v(h.f_d1), f_d2=v(h.f_d2),
            command=v(sent),
            velocity=v(state.odometry_velocity), assist=self._assist, feedback=self._feedback,
            health=self.health(collisions=int(state.collisions)),
        ))

    def health(self, *, collisions: int | None = None) -> ChairHealth:
        """The safety decision and every counter: supervisor, rejected payloads, loop timing."""
        with self._lock:
            d = self._decision
            counters = dict(self.safety.counters)
        for name, n in self.link.rejected.items():
            counters[f"rejected_{name}"] = int(n)
        p50, p99 = self.haptic_stats.percentiles()
        if math.isfinite(p99):
            counters["haptic_period_err_p50_us"] = round(p50 * 1e6)
            counters["haptic_period_err_p99_us"] = round(p99 * 1e6)
        counters["haptic_ticks"] = self.haptic_stats.ticks
        counters["haptic_overruns"] = self.haptic_stats.overruns
        counters.update(self._haptic.counters())
        counters["laps"] = len(self.sim.lap_summaries)
        counters["collisions"] = int(self.sim.chair.collisions if collisions is None else collisions)
        counters["pose_is_ground_truth"] = int(self._estimate is None and self.chair_io is None)
        if self.chair_io is not None:
            counters.update(self.chair_io.counters())
        return ChairHealth(
            estop=bool(d and d.estop), chair_stopped=bool(d and d.chair_stopped),
            assistant_released=bool(d is None or d.assistant_released), localised=self._estimate is not None,
            controller=(d.controller or "") if d else "", reason=d.reason if d else "starting", counters=counters,
        )

    def _record(self, writer: SessionWriter, h: CoupledState, intent1, command, state, lap) -> None:
        from chair_runtime.protocol import ChairSample

        t = self.sim.t if self.chair_io is None else state.stamp  # the real chair's clock, as its scans
        chair = ChairSample(
            t=t, pose=[float(x) for x in state.pose], odom_pose=[float(x) for x in state.odometry_pose],
            velocity=[float(x) for x in state.odometry_velocity], imu_yaw_rate=float(state.imu_yaw_rate),
            collisions=int(state.collisions), in_contact=bool(state.in_contact), clearance_m=0.0,
        )
        with self._lock:
            intent2 = self._inputs.remote_hip if self.safety.controller not in (None, SIM_ASSISTANT) else self._inputs.sim_intent2
        haptics = haptics_sample(t, h, intent1, intent2, command, self._assist is not AssistSource.NONE)
        scan = self._recorded_scan(t)
        record_tick(writer, Tick(t=t, haptics=haptics, chair=chair, scan=scan, lap=lap, estimate=self._estimate))

    def _recorded_scan(self, t: float) -> LaserScan | None:
        """The scan to log with this tick: the simulation's when taken within the tick, a real
        chair's each time a new one has arrived (its lasers keep their own time)."""
        if self.chair_io is None:
            scan = self.sim.scan
            return scan if scan is not None and abs(scan.stamp - t) < CONTROL_DT else None
        fresh, self._scan_unrecorded = self._scan_unrecorded, False
        return self._scan if fresh else None

    # -- a real chair (ROS 2 through the bridge) ----------------------------------------------------
    def _io_fault(self) -> str:
        """Why a real chair must stand still whatever the people ask ("" when its inputs are fresh)."""
        return self.chair_io.stale_reason() if self.chair_io is not None else ""

    def _drive(self, command: np.ndarray) -> tuple[np.ndarray, LaserScan | None]:
        """Send cmd_vel and take the chair's new scan. Staleness is checked here again, not only at
        1 kHz: the Twist is the last place a stale input could still move the chair."""
        io = self.chair_io
        if self._io_fault():
            command = np.zeros(2)
        self._twist = io.send_command(command)
        odom = io.odometry()
        if odom is not None:
            self._pose = odom.pose.copy()
        scan = io.new_scan()
        if scan is not None:
            self._scan, self._scan_unrecorded = scan, True
        return command, scan

    def _real_state(self) -> SimChairState | None:
        """The real chair in the simulated chair's terms: odometry as both pose and odometry
        (no ground truth), the IMU's yaw rate (odometry's ω without an IMU)."""
        odom = self.chair_io.odometry()
        if odom is None:
            return None
        imu = self.chair_io.imu()
        return SimChairState(stamp=odom.t, pose=odom.pose, velocity=odom.velocity, odometry_pose=odom.pose,
                             odometry_velocity=odom.velocity,
                             imu_yaw_rate=float(imu.yaw_rate if imu is not None else odom.velocity[1]),
                             collisions=0, in_contact=False)

    def _real_observation(self, hip1: np.ndarray, state: SimChairState | None) -> Observation:
        pose, vel = (state.pose, state.odometry_velocity) if state is not None else (np.zeros(3), np.zeros(2))
        return Observation(t=self.now(), pose=pose, velocity=vel, scan=self._scan, user_command=hip1)

    def _localise_real(self, scan: LaserScan) -> tuple[np.ndarray | None, np.ndarray | None]:
        """AMCL on the bridged scan and odometry (no ground truth to score it against)."""
        state = self._real_state()
        if state is None:
            return None, None
        loc = self.sim.localiser
        try:
            pose = loc.update(scan.stamp, scan, odom_pose=state.odometry_pose, imu_yaw_rate=state.imu_yaw_rate)
        except InputError:  # e.g. a scan stamp replayed by the bridge: skip it, keep driving
            with self._lock:
                self.safety.counters["localise_rejected"] += 1
            return None, None
        return (None, None) if pose is None else (pose, loc.display_particles())

    # -- the camera loop ------------------------------------------------------------------------------
    def _camera_step(self, _: float) -> None:
        cam = self._camera
        jpeg = cam.render_jpeg(self._pose)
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

    def _serve_mode(self, req: ModeRequest) -> StatusReply:
        if req.assist is AssistSource.LEARNED and self.policy is None:
            return self.status(False, "no policy yet: record a demonstration and train first")
        with self._lock:
            if req.assist is not self._assist:  # the haptic process switches on its next tick
                self._hip2_fd = FiniteDifference(CONTROL_DT)
                if self.policy is not None:
                    self.policy.reset()
            self._assist, self._feedback = req.assist, req.feedback
            if req.assist is AssistSource.HUMAN and self.safety.controller is None and self.chair_io is None:
                self.safety.take_over(SIM_ASSISTANT, self.now())
        return self.status(True, f"assist {req.assist.value}, feedback {req.feedback.value}")

    def _serve_takeover(self, req: TakeOverRequest) -> StatusReply:
        with self._lock:
            before = self.safety.controller
            self.safety.take_over(req.sender, self.now())
        return self.status(True, f"{req.sender} took over from {before or 'nobody'}")

    def _serve_release(self, req: ReleaseRequest) -> StatusReply:
        with self._lock:
            controller = self.safety.controller
            released = self.safety.release(req.sender)
        if not released:
            return self.status(False, f"{req.sender} is not in control (the controller is {controller or 'nobody'})")
        return self.status(True, f"{req.sender} released control")

    def _serve_initial_pose(self, req: InitialPoseRequest) -> StatusReply:
        loc = self.sim.localiser
        if loc is None or not hasattr(loc, "set_initial_pose"):
            return self.status(False, "no localiser running: the pose is ground truth")
        cov = np.diag([req.std_xy ** 2, req.std_xy ** 2, req.std_yaw ** 2])
        loc.set_initial_pose(np.asarray(req.pose, dtype=float), cov)
        return self.status(True, f"initial pose set to {req.pose}")

    def _serve_recording(self, req: RecordingRequest) -> StatusReply:
        with self._rec_lock:
            if req.action == "start":
                if self._writer is not None:
                    return self.status(False, f"already recording to {self.recording_path}")
                label = _LABEL.sub("_", req.label)[:60] or "session"
                self.config.recordings_dir.mkdir(parents=True, exist_ok=True)
                path = self.config.recordings_dir / f"{label}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
                info = self.sim.session_info().model_copy(
                    update={"assist": self._assist, "feedback": self._feedback, "phase": label})
                self._writer, self.recording_path = SessionWriter(path, info), path
                return self.status(True, f"recording to {path}")
            if self._writer is None:
                return self.status(False, "not recording")
            self._writer.close()
            self._writer = None
            self.last_recording, self.recording_path = self.recording_path, None
        return self.status(True, f"recorded {self.last_recording}")

    def _serve_train(self, req: TrainRequest) -> StatusReply:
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
        self.training_status = f"training on {path.name}"
        self._training = threading.Thread(target=self._train, args=(path, req.lap), name="tandem-train", daemon=True)
        self._training.start()
        return self.status(True, self.training_status)

    def _train(self, path: Path, lap: int) -> None:
        from chair_runtime.policy import AssistancePolicy

        try:
            features, targets, what = training_set(path, lap)
            self.training_status = f"training: fitting the GP on {len(features)} samples of {what}"
            policy = AssistancePolicy.fit(features, targets)
        except Exception as exc:  # noqa: BLE001 — report, never kill the chair
            self.training_status = f"training failed: {' '.join(str(exc).split())[:160]}"
            return
        self.policy = policy
        self.training_status = f"trained on {len(features)} samples of {path.name} ({what}); assist learned is available"

    def wait_trained(self, timeout_s: float) -> bool:
        th = self._training
        if th is not None:
            th.join(timeout_s)
        return self.policy is not None
