"""A whole simulated session in one process: the chair, its lasers, two people, negotiation.

This is the wiring, not the algorithms: it steps the simulated ARTA lab on a fixed schedule
(control at 20 Hz; haptics at 1 kHz through the exact multi-step transition; chair physics at
100 Hz; lasers at their own rates), asks the simulated people for their intents, detects laps
and records everything to an MCAP session log. Time is simulated, so it runs as fast as the
machine allows; ``SimulatedSession.tick`` is also what the live demo paces in real time.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from chair_runtime.hands import AssistantMode, CoupledHaptics, CoupledState, HandParams
from chair_runtime.localisation.combiner import LaserCombiner
from chair_runtime.negotiation import FeedbackCondition, FiniteDifference, velocity_command
from chair_runtime.protocol import AssistSource, ChairSample, Feedback, HapticsSample, LapEvent, SessionInfo
from chair_runtime.recording import (
    TOPIC_AMCL_POSE,
    TOPIC_CAMERA,
    TOPIC_CHAIR,
    TOPIC_HAPTICS,
    TOPIC_LAPS,
    TOPIC_PARTICLES,
    TOPIC_POSE,
    TOPIC_SCAN,
    SessionWriter,
)
from chair_runtime.scan import LaserScan
from chair_runtime.sim.chair import ChairParams, SimulatedChair, footprint_clearance
from chair_runtime.sim.lasers import ARTA_RIG, scan_lasers
from chair_runtime.sim.people import (
    AssistantParams,
    Observation,
    SimulatedAssistant,
    SimulatedUser,
    UserParams,
)
from common.errors import InputError
from common.version import __version__
from map_tools.grid import OccupancyGrid
from map_tools.tracks import LapCounter, Track

CONTROL_DT = 0.05  # s: people, policy and logging at 20 Hz (the paper logs at 20 Hz)
PHYSICS_DT = 0.025  # s: chair dynamics at 40 Hz (the chair sub-steps its own collision checks)
SCAN_DT = 0.1  # s: the combined scan at the URG's 10 Hz
LASER_STAGGER_STEPS = 1  # physics steps between consecutive lasers' scans (unsynchronised lasers)
HAPTIC_DT = 0.001  # s: negotiation at 1 kHz (the paper's Δt)
CAMERA_DT = 1.0 / 15.0  # s: 15 fps
ASSISTANT_REST_GRIP = 0.15  # a resting hand on the device when the assistant is not intervening

# Deterministic, independent random streams per concern, so e.g. turning the camera on does
# not change the people's noise.
_STREAMS = {"chair": 1, "lasers": 2, "user": 3, "assistant": 4, "localisation": 5}


@dataclass(frozen=True)
class SessionConfig:
    """Everything that chooses a session; see ``tandem sim --help``."""

    track: str = "figure8"
    laps: int = 2
    assist: str = "human"  # none | human | learned
    feedback: str = "haptic"  # haptic | none
    subject: int = 1
    assistant_id: int = 0
    seed: int = 0
    phase: str = "session"
    world: str = "lab"
    map_yaml: str | None = None
    path_csv: str | None = None
    camera: bool = False
    model_path: str | None = None
    localise: str | None = None  # None | "known" | "global"
    max_lap_time_s: float = 120.0
    kidnap_at_s: float | None = None  # teleport the chair (a kidnapped-robot test for AMCL)
    haptics_single_step: bool = False  # step the 1 kHz negotiation tick by tick (benchmark peer)
    chair: ChairParams = field(default_factory=ChairParams)

    def __post_init__(self) -> None:
        if self.assist not in ("none", "human", "learned"):
            raise InputError(f"assist: must be none, human or learned, got {self.assist!r}")
        if self.feedback not in ("haptic", "none"):
            raise InputError(f"feedback: must be haptic or none, got {self.feedback!r}")
        if self.laps < 1:
            raise InputError(f"laps: must be at least 1, got {self.laps}")

    @property
    def feedback_condition(self) -> FeedbackCondition:
        return FeedbackCondition.HAPTIC if self.feedback == "haptic" else FeedbackCondition.NON_HAPTIC


@dataclass
class Setting:
    """Where a session takes place: the map, the track, and how the camera sees it."""

    name: str
    grid: OccupancyGrid
    track: Track
    colours: np.ndarray | None = None
    heights: np.ndarray | None = None


def load_setting(config: SessionConfig) -> Setting:
    """A built-in or YAML world (rasterised), or any ROS map with a CSV waypoint path."""
    if config.map_yaml is not None:
        from map_tools.ros_map import load_map

        if config.path_csv is None:
            raise InputError("a ROS map needs a waypoint path (--path P.csv)")
        grid = load_map(config.map_yaml)
        track = Track.from_csv(config.path_csv, name="path")
        return Setting(name=str(config.map_yaml), grid=grid, track=track)
    from map_tools.world import load_world

    world = load_world(config.world)
    grid = world.rasterise(resolution=0.05)
    colours, heights = world.appearance(grid)
    return Setting(name=world.name, grid=grid, track=world.track(config.track), colours=colours, heights=heights)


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
class Tick:
    """What one control tick produced (for the recorder and the live views)."""

    t: float
    haptics: HapticsSample
    chair: ChairSample
    scan: LaserScan | None = None  # a new combined scan, if one arrived this tick
    lap: LapEvent | None = None
    camera_jpeg: bytes | None = None
    estimate: np.ndarray | None = None  # localiser's map pose, when it updated this tick
    particles: np.ndarray | None = None  # (k, 3) particle poses, decimated for display/logging


class SimulatedSession:
    """The simulated chair and its two people, stepped one control tick at a time."""

    def __init__(self, config: SessionConfig, *, setting: Setting | None = None, policy: object | None = None) -> None:
        self.config = config
        self.setting = setting if setting is not None else load_setting(config)
        grid, track = self.setting.grid, self.setting.track
        seeds = np.random.SeedSequence([config.seed, config.subject])
        rngs = {name: np.random.default_rng(seeds.spawn(1)[0]) for name in _STREAMS}
        self._rngs = rngs
        p = config.chair
        self.chair = SimulatedChair(grid, p, pose=track.start_pose, rng=rngs["chair"])
        self.lasers = list(ARTA_RIG.lasers)
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=LASER_STAGGER_STEPS * len(self.lasers) + 1)
        self._next_scan = 0.0
        self.combiner = LaserCombiner(ARTA_RIG.poses_by_frame())
        self.scan: LaserScan | None = None
        self.user = SimulatedUser(track, UserParams.draw(config.subject), rngs["user"], v_max=p.v_max, w_max=p.w_max)
        self.assistant = (
            SimulatedAssistant(AssistantParams.draw(config.assistant_id), rngs["assistant"])
            if config.assist == "human" else None
        )
        self.policy = policy
        if config.assist == "learned" and policy is None:
            raise InputError("assist learned: a policy is required (load one with --model)")
        mode = {"none": AssistantMode.NONE, "human": AssistantMode.HUMAN, "learned": AssistantMode.POLICY}
        user_params = self.user.params
        assistant_params = self.assistant.params if self.assistant is not None else AssistantParams()
        self.haptics = CoupledHaptics(
            assistant=mode[config.assist],
            user=HandParams(stiffness=user_params.hand_stiffness, damping=user_params.hand_damping),
            assistant_hand=HandParams(stiffness=assistant_params.hand_stiffness, damping=assistant_params.hand_damping),
        )
        self._hip2_fd = FiniteDifference(CONTROL_DT)
        self.laps = LapCounter(track)
        self.t = 0.0
        self._camera = None
        self._camera_due = 0.0
        if config.camera:
            from chair_runtime.sim.camera import FrontCamera

            self._camera = FrontCamera(grid, colours=self.setting.colours, heights=self.setting.heights)
        self.lap_summaries: list[LapSummary] = []
        self._lap_clearances: list[float] = []
        self._lap_start_collisions = 0
        self.policy_rejected = 0
        self.localiser = None
        if config.localise is not None:
            from chair_runtime.localisation.localiser import Localiser

            self.localiser = Localiser(
                grid, mode=config.localise, initial_pose=track.start_pose, rng=rngs["localisation"],
            )
        self.localisation_errors: list[tuple[float, float, float]] = []  # (t, position m, yaw rad)
        self._kidnapped = False
        self._first_scan = self.sense()  # the first scans at t = 0, so every observation has one

    # -- sensors ----------------------------------------------------------------------------
    def sense(self) -> LaserScan | None:
        """Every SCAN_DT: the three lasers' latest scans, combined, motion-compensated to now.

        The lasers are not synchronised: laser k scanned (n − 1 − k)·LASER_STAGGER ago, from
        where the chair was then. Each is cast from that past pose (one batched ray cast) and
        stamped with its time; the combiner moves them to now with the odometry poses at those
        stamps, as on the real chair. Each laser is simulated at the combiner's rate: the
        LMS-200's faster scans would be superseded before the next combination anyway.
        """
        self._history.append((self.t, self.chair.pose.copy(), self.chair.odometry_pose.copy()))
        if self.t + 1e-9 < self._next_scan:
            return None
        self._next_scan += SCAN_DT
        n = len(self.lasers)
        past = [self._history[max(0, len(self._history) - 1 - (n - 1 - k) * LASER_STAGGER_STEPS)] for k in range(n)]
        scans = scan_lasers(self.lasers, self.setting.grid, [p[1] for p in past], [p[0] for p in past],
                            self._rngs["lasers"])
        self.scan = self.combiner.combine(
            scans, scan_poses=[p[2] for p in past], target_pose=self.chair.odometry_pose, stamp=self.t,
        )
        return self.scan

    # -- one control tick -------------------------------------------------------------------
    def tick(self) -> Tick:
        cfg = self.config
        state = self.chair.state()
        hip1 = self.haptics.hip1
        obs = Observation(t=self.t, pose=state.pose, velocity=state.odometry_velocity, scan=self.scan,
                          user_command=hip1, own_command=self.haptics.hip2)
        intent1 = self.user.step(obs, CONTROL_DT)
        intent2, hip2_vel, grip = np.zeros(2), None, 1.0
        if self.assistant is not None:
            intent2 = self.assistant.step(obs, CONTROL_DT)
            grip = ASSISTANT_REST_GRIP + (1.0 - ASSISTANT_REST_GRIP) * self.assistant.engagement
        elif cfg.assist == "learned":
            intent2 = self._policy_command(obs)
            hip2_vel = self._hip2_fd(intent2)
        n_phys = round(CONTROL_DT / PHYSICS_DT)
        n_hap = round(PHYSICS_DT / HAPTIC_DT)
        new_scan, jpeg, estimate, particles = self._first_scan, None, None, None
        self._first_scan = None  # recorded with the first tick
        self._maybe_kidnap()
        for _ in range(n_phys):
            if cfg.haptics_single_step:
                for _ in range(n_hap):
                    h = self.haptics.step(intent1, intent2, cfg.feedback_condition,
                                          hip2_vel=hip2_vel, assistant_grip=grip)
            else:  # exact multi-step transition, equal to the loop above (tested)
                h = self.haptics.advance(n_hap, intent1, intent2, cfg.feedback_condition,
                                         hip2_vel=hip2_vel, assistant_grip=grip)
            command = velocity_command(h.nip)
            self.chair.step(command, PHYSICS_DT)
            self.t += PHYSICS_DT
            scan = self.sense()
            if scan is not None:
                new_scan = scan
                if self.localiser is not None:
                    estimate, particles = self.localise(scan)
            if self._camera is not None and self.t + 1e-9 >= self._camera_due:
                jpeg = self._camera.render_jpeg(self.chair.pose)
                self._camera_due += CAMERA_DT
        state = self.chair.state()
        clearance = footprint_clearance(self.setting.grid, state.pose, self.config.chair)
        self._lap_clearances.append(clearance)
        haptics_msg = haptics_sample(self.t, h, intent1, intent2, command, cfg.assist != "none")
        chair_msg = ChairSample(
            t=self.t, pose=list(map(float, state.pose)), odom_pose=list(map(float, state.odometry_pose)),
            velocity=list(map(float, state.odometry_velocity)), imu_yaw_rate=float(state.imu_yaw_rate),
            collisions=int(state.collisions), in_contact=bool(state.in_contact),
            clearance_m=float(min(clearance, 1e3)),
        )
        lap = self.detect_lap(state)
        return Tick(t=self.t, haptics=haptics_msg, chair=chair_msg, scan=new_scan, lap=lap, camera_jpeg=jpeg,
                    estimate=estimate, particles=particles)

    def localise(self, scan: LaserScan) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Feed the localiser one combined scan; record its error against ground truth."""
        state = self.chair.state()
        pose = self.localiser.update(self.t, scan, odom_pose=state.odometry_pose, imu_yaw_rate=state.imu_yaw_rate)
        if pose is None:
            return None, None
        err = np.hypot(*(pose[:2] - state.pose[:2]))
        yaw_err = abs(math.remainder(float(pose[2] - state.pose[2]), math.tau))
        self.localisation_errors.append((self.t, float(err), yaw_err))
        return pose, self.localiser.display_particles()

    def _maybe_kidnap(self) -> None:
        """At ``kidnap_at_s`` move the chair to the track's far side without telling anyone."""
        at = self.config.kidnap_at_s
        if at is None or self._kidnapped or self.t < at:
            return
        track = self.setting.track
        s = (track.project(self.chair.pose[:2]) + 0.5 * track.length) % track.length
        target = np.array([*track.point_at(s), float(track.heading_at(s))])
        self.chair.teleport(target)
        self._kidnapped = True

    def _policy_command(self, obs: Observation) -> np.ndarray:
        if obs.scan is None:
            return np.zeros(2)
        command, ok = self.policy.predict_command(obs.scan, obs.velocity, obs.user_command, dt=CONTROL_DT)
        if not ok:
            self.policy_rejected += 1
        return np.asarray(command, dtype=float)

    def detect_lap(self, state) -> LapEvent | None:
        event = self.laps.update(self.t, state.pose[:2])
        if event is None:
            return None
        clear = np.asarray(self._lap_clearances)
        collisions = int(state.collisions) - self._lap_start_collisions
        self.lap_summaries.append(LapSummary(
            lap=event.lap, lap_time_s=event.lap_time, collisions=collisions,
            mean_obstacle_distance_m=float(clear.mean()), min_obstacle_distance_m=float(clear.min()),
        ))
        self._lap_clearances = []
        self._lap_start_collisions = int(state.collisions)
        return LapEvent(t=event.end_time, lap=event.lap, track=self.setting.track.name or self.config.track,
                        start_t=event.start_time, lap_time_s=event.lap_time, collisions=collisions)

    def session_info(self) -> SessionInfo:
        cfg = self.config
        return SessionInfo(
            software_version=__version__, subject=cfg.subject, seed=cfg.seed, track=cfg.track,
            feedback=Feedback(cfg.feedback), assist=AssistSource(cfg.assist), phase=cfg.phase,
            world=self.setting.name if cfg.map_yaml is None else "", map_yaml=cfg.map_yaml or "",
            assistant=cfg.assistant_id if cfg.assist == "human" else None, model=cfg.model_path or "",
            v_max=cfg.chair.v_max, w_max=cfg.chair.w_max, started_unix=time.time(),
        )


def haptics_sample(t: float, h: CoupledState, intent1, intent2, command, active: bool) -> HapticsSample:
    v = lambda a: [float(a[0]), float(a[1])]  # noqa: E731
    return HapticsSample(
        t=t, hip1=v(h.hip1), hip1_vel=v(h.hip1_vel), hip2=v(h.hip2), hip2_vel=v(h.hip2_vel),
        nip=v(h.nip), nip_vel=v(h.nip_vel), f_h1n=v(h.f_h1n), f_h2n=v(h.f_h2n), f_on=v(h.f_on),
        f_d1=v(h.f_d1), f_d2=v(h.f_d2), user_intent=v(intent1), assistant_intent=v(intent2),
        command=v(command), assistant_active=active,
    )


@dataclass
class SessionResult:
    config: SessionConfig
    info: SessionInfo
    laps: list[LapSummary]
    sim_time_s: float
    wall_time_s: float
    collisions: int
    completed: bool
    extra: dict = field(default_factory=dict)

    def summary(self) -> dict:
        out = {
            "laps": [lap.as_dict() for lap in self.laps],
            "sim_time_s": round(self.sim_time_s, 3),
            "wall_time_s": round(self.wall_time_s, 3),
            "realtime_factor": round(self.sim_time_s / max(self.wall_time_s, 1e-9), 2),
            "collisions": self.collisions,
            "completed": self.completed,
            "session": self.info.model_dump(mode="json", exclude={"started_unix"}),
        }
        out.update(self.extra)
        return out

    def describe(self) -> str:
        cfg = self.config
        lines = [f"subject {cfg.subject}, {cfg.track}, assist {cfg.assist}, feedback {cfg.feedback}: "
                 f"{len(self.laps)}/{cfg.laps} laps in {self.sim_time_s:.1f} s simulated "
                 f"({self.sim_time_s / max(self.wall_time_s, 1e-9):.0f}x real time)"]
        for lap in self.laps:
            lines.append(f"  lap {lap.lap}: {lap.lap_time_s:6.1f} s, {lap.collisions} collisions, "
                         f"clearance mean {lap.mean_obstacle_distance_m:.2f} m, min {lap.min_obstacle_distance_m:.2f} m")
        if not self.completed:
            lines.append(f"  stopped: lap not finished within {cfg.max_lap_time_s:.0f} s")
        return "\n".join(lines)


def run_session(
    config: SessionConfig, *, out: str | Path | None = None, progress: bool = False, policy: object | None = None,
) -> SessionResult:
    """Run a session to its last lap (or its time limit), recording to ``out`` if given."""
    if config.assist == "learned" and policy is None:
        if config.model_path is None:
            raise InputError("assist learned: needs a model (--model MODEL.npz)")
        from chair_runtime.policy import load_model

        policy = load_model(config.model_path)
    session = SimulatedSession(config, policy=policy)
    info = session.session_info()
    writer = SessionWriter(out, info) if out is not None else None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.laps, desc="laps", unit="lap", leave=False, disable=None)
    wall0 = time.perf_counter()
    lap_started = 0.0
    completed = False
    try:
        while True:
            tick = session.tick()
            if writer is not None:
                record_tick(writer, tick)
            if tick.lap is not None:
                lap_started = tick.t
                if bar is not None:
                    bar.update(1)
                if len(session.lap_summaries) >= config.laps:
                    completed = True
                    break
            if tick.t - lap_started > config.max_lap_time_s:
                break
    finally:
        if writer is not None:
            writer.close()
        if bar is not None:
            bar.close()
    extra = {}
    if session.localiser is not None:
        extra["localisation"] = localisation_summary(session.localisation_errors, kidnap_at_s=config.kidnap_at_s)
    return SessionResult(
        config=config, info=info, laps=list(session.lap_summaries), sim_time_s=session.t,
        wall_time_s=time.perf_counter() - wall0, collisions=int(session.chair.collisions),
        completed=completed, extra=extra,
    )


CONVERGED_M = 0.2  # a pose estimate within this of the truth counts as converged


def localisation_summary(errors: list[tuple[float, float, float]], *, kidnap_at_s: float | None = None) -> dict:
    """RMSE against ground truth once converged, and when convergence (and recovery) happened.

    ``converged_after_s``: first time from which the position error stays under CONVERGED_M for
    at least 2 s; the RMSE is over the samples after it (before a kidnap, and again after the
    recovery). ``recovered_after_s``: seconds from the kidnap to convergence again;
    ``recovered_within_30s``: whether that took at most 30 s (issue #4's criterion).

    The times are the session clock, a running sum of PHYSICS_DT: two samples nominally 2 s apart
    may differ by 2 s ± a few ulps, so the 2 s window is closed with a tolerance (without it the
    window holds only 1.9 s from 2.5 s to 14.3 s, and convergence there was reported at 14.4 s).
    """
    if not errors:
        return {"position_rmse_m": None, "yaw_rmse_deg": None, "converged_after_s": None}
    arr = np.asarray(errors)
    t, pos, yaw = arr[:, 0], arr[:, 1], arr[:, 2]

    def converged_from(mask: np.ndarray) -> float | None:
        ok = (pos < CONVERGED_M) & mask
        for i in np.flatnonzero(ok):
            window = mask & (t >= t[i]) & (t <= t[i] + 2.0 + 1e-6)
            if ok[window].all() and t[window][-1] - t[i] >= 2.0 - 1e-6:
                return float(t[i])
        return None

    before = np.ones_like(t, dtype=bool) if kidnap_at_s is None else t < kidnap_at_s
    t_conv = converged_from(before)
    use = before & (t >= t_conv) if t_conv is not None else np.zeros_like(before)
    out = {"converged_after_s": None if t_conv is None else round(t_conv, 2)}
    if kidnap_at_s is not None:
        t_rec = converged_from(t >= kidnap_at_s)
        out["recovered_after_s"] = None if t_rec is None else round(t_rec - kidnap_at_s, 2)
        out["recovered_within_30s"] = t_rec is not None and t_rec - kidnap_at_s <= 30.0
        if t_rec is not None:
            use |= t >= t_rec
    out["position_rmse_m"] = round(float(np.sqrt(np.mean(pos[use] ** 2))), 4) if use.any() else None
    out["yaw_rmse_deg"] = round(float(np.degrees(np.sqrt(np.mean(yaw[use] ** 2)))), 3) if use.any() else None
    return out


def record_tick(writer: SessionWriter, tick: Tick) -> None:
    writer.write_message(TOPIC_HAPTICS, tick.haptics, t=tick.t)
    writer.write_message(TOPIC_CHAIR, tick.chair, t=tick.t)
    writer.write_pose(TOPIC_POSE, np.asarray(tick.chair.pose), t=tick.t)
    if tick.scan is not None:
        writer.write_scan(TOPIC_SCAN, tick.scan)
    if tick.lap is not None:
        writer.write_message(TOPIC_LAPS, tick.lap, t=tick.t)
    if tick.camera_jpeg is not None:
        writer.write_jpeg(TOPIC_CAMERA, tick.camera_jpeg, t=tick.t)
    if tick.estimate is not None:
        writer.write_pose(TOPIC_AMCL_POSE, tick.estimate, t=tick.t)
    if tick.particles is not None:
        writer.write_poses(TOPIC_PARTICLES, tick.particles, t=tick.t)
