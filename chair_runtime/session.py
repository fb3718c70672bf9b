"""A whole simulated session in one process: the simulated lab, two people, the control step.

This is the wiring, not the algorithms: it steps the simulated ARTA lab on a fixed schedule
(control at 20 Hz through :class:`~chair_runtime.control.ControlStep`, the same step the live
chair runs; haptics at 1 kHz through the exact multi-step transition; the chair's I/O at 40 Hz;
lasers at their own rates), asks the simulated people for their intents, and records everything
to an MCAP session log. Time is simulated, so it runs as fast as the machine allows.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tandem.chair_runtime.chair_io import ChairReading
from tandem.chair_runtime.control import (
    CONTROL_DT,
    HAPTIC_DT,
    PHYSICS_DT,
    ControlStep,
    LapSummary,
    LapTracker,
    Policy,
    Supervision,
    plan_mode,
)
from tandem.chair_runtime.footprint import ChairParams, footprint_clearance
from tandem.chair_runtime.hands import NIP, NIP_VEL, CoupledHaptics, CoupledState, HandParams, NegotiationTick
from tandem.chair_runtime.localisation.amcl import MAX_TWINS, RIVAL_RATIO, TWIN_ODDS, apart_from, twin_evidence
from tandem.chair_runtime.modes import AssistSource, Feedback, Hip2Source
from tandem.chair_runtime.negotiation import velocity_command
from tandem.chair_runtime.protocol import ChairSample, HapticsSample, LapEvent, SessionInfo
from tandem.chair_runtime.recording import (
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
from tandem.chair_runtime.policy.features import FEATURE_SETS
from tandem.chair_runtime.safety_layer import SafetyLayerParams
from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.sim.lab import Setting, SimChairIO, SimulatedPeople, session_rngs
from tandem.chair_runtime.sim.lasers import ARTA_RIG, ChairLaserRig
from tandem.chair_runtime.sim.overrides import Overrides
from tandem.common.errors import InputError
from tandem.common.se2 import compose, invert
from tandem.common.version import __version__
from tandem.map_tools.tracks import Track


@dataclass(frozen=True)
class SessionConfig:
    """Everything that chooses a session; see ``tandem sim --help``."""

    track: str = "figure8"
    laps: int = 2
    assist: AssistSource = AssistSource.HUMAN  # a string is taken too: none | human | learned
    feedback: Feedback = Feedback.HAPTIC  # haptic | none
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
    lasers: ChairLaserRig = ARTA_RIG  # the lasers on it (``sim.robots``: the chair's, or a TurtleBot3's)
    safety_layer: bool = False  # the laser safety layer between negotiation and chair (the paper: none)
    supervised: bool = False  # whenever in assist learned, the simulated assistant supervises and takes over
    overrides: Overrides = field(default_factory=Overrides)  # a sweep's people and NIP (chair_runtime.sim.overrides)
    unmapped: int = 0  # boxes put in the world, off the track, that the chair's map does not show

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "assist", AssistSource(self.assist))
        except ValueError:
            raise InputError(f"assist: must be none, human or learned, got {self.assist!r}") from None
        try:
            object.__setattr__(self, "feedback", Feedback(self.feedback))
        except ValueError:
            raise InputError(f"feedback: must be haptic or none, got {self.feedback!r}") from None
        if self.laps < 1:
            raise InputError(f"laps: must be at least 1, got {self.laps}")
        if not isinstance(self.safety_layer, bool):
            raise InputError(f"safety_layer: must be true or false, got {self.safety_layer!r}")
        if not isinstance(self.supervised, bool):
            raise InputError(f"supervised: must be true or false, got {self.supervised!r}")
        if isinstance(self.unmapped, bool) or not isinstance(self.unmapped, int) or self.unmapped < 0:
            raise InputError(f"unmapped: must be a whole number of boxes >= 0, got {self.unmapped!r}")

    def control_step(self, *, policy: Policy | None = None, laps: LapTracker | None = None,
                     offered: Collection[str] = FEATURE_SETS) -> ControlStep:
        """The control step this configuration runs (its safety layer on or off, supervised or not)."""
        return ControlStep(policy=policy, laps=laps, chair=self.chair,
                           safety_layer=SafetyLayerParams() if self.safety_layer else None,
                           supervision=Supervision() if self.supervised else None, offered=offered)

    @property
    def has_assistant(self) -> bool:
        """A simulated assistant takes part: she assists (assist human) or supervises the policy."""
        return self.assist is AssistSource.HUMAN or (self.supervised and self.assist is AssistSource.LEARNED)


def _check_path_on_map(track: Track, grid, config: SessionConfig) -> None:
    """A path must lie on its map, and its start must leave room for the chair: say which file."""
    cr = grid.world_to_cell(track.points)
    off = np.flatnonzero(~grid.in_bounds(cr))
    if off.size:
        x0, x1, y0, y1 = grid.extent
        x, y = track.points[off[0]]
        raise InputError(f"{config.path_csv}: the path leaves the map {config.map_yaml} at ({x:.2f}, {y:.2f}) "
                         f"(the map spans x {x0:.2f}…{x1:.2f}, y {y0:.2f}…{y1:.2f} m)")
    if footprint_clearance(grid, track.start_pose, config.chair) <= 0.0:
        x, y, _ = track.start_pose
        raise InputError(f"{config.path_csv}: the chair does not fit at the path's start ({x:.2f}, {y:.2f}) on "
                         f"{config.map_yaml}: it touches an obstacle there")


def load_setting(config: SessionConfig) -> Setting:
    """A built-in or YAML world (rasterised), or any ROS map with a CSV waypoint path; with
    ``config.unmapped`` boxes added to the world that its map does not show."""
    if config.map_yaml is not None:
        from tandem.map_tools.ros_map import load_map

        if config.path_csv is None:
            raise InputError("a ROS map needs a waypoint path (--path P.csv)")
        grid = load_map(config.map_yaml)
        track = Track.from_csv(config.path_csv, name="path")
        _check_path_on_map(track, grid, config)
        return _out_of_date(Setting(name=str(config.map_yaml), grid=grid, track=track), config)
    from tandem.map_tools.world import load_world

    world = load_world(config.world)
    grid = world.rasterise(resolution=0.05)
    colours, heights = world.appearance(grid)
    setting = Setting(name=world.name, grid=grid, track=world.track(config.track), colours=colours, heights=heights)
    return _out_of_date(setting, config)


#: the unmapped boxes: sides (m) and height (m) as the camera sees them, and their grey
UNMAPPED_SIDES_M, UNMAPPED_HEIGHT_M, UNMAPPED_COLOUR = (0.3, 0.6), 0.8, (128, 128, 128)
#: their own random stream beside the run's seed, apart from the session's (``session_rngs``)
UNMAPPED_STREAM = 0x6D6F766564


def _out_of_date(setting: Setting, config: SessionConfig) -> Setting:
    """``setting`` whose world has ``config.unmapped`` boxes its map does not (furniture moved in
    since the map was made: what every real map comes to), off the track by the path clearance,
    drawn from the run's seed. The chair's map stays as it was."""
    if not config.unmapped:
        return setting
    from tandem.map_tools.generator import off_path_boxes

    rng = np.random.default_rng([config.seed, UNMAPPED_STREAM])
    world = off_path_boxes(setting.grid, setting.track.points, config.unmapped, rng, size=UNMAPPED_SIDES_M)
    added = world.occupied & ~setting.grid.occupied
    colours = heights = None
    if setting.colours is not None and setting.heights is not None:
        colours, heights = setting.colours.copy(), setting.heights.copy()
        colours[added], heights[added] = UNMAPPED_COLOUR, UNMAPPED_HEIGHT_M
    return replace(setting, grid=world, colours=colours, heights=heights, map_grid=setting.grid)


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


def hand_params(people: SimulatedPeople) -> tuple[HandParams, HandParams]:
    """The user's and the assistant's grips on their devices (the negotiation's hands)."""
    user, helper = people.user_params, people.assistant_params
    return (HandParams(stiffness=user.hand_stiffness, damping=user.hand_damping),
            HandParams(stiffness=helper.hand_stiffness, damping=helper.hand_damping))


def chair_sample(t: float, reading: ChairReading, clearance: float) -> ChairSample:
    """A reading as the session log stores it (clearance NaN where the chair could not know it)."""
    return ChairSample(
        t=t, pose=list(map(float, reading.pose)), odom_pose=list(map(float, reading.odometry_pose)),
        velocity=list(map(float, reading.odometry_velocity)), imu_yaw_rate=float(reading.imu_yaw_rate),
        collisions=int(reading.collisions), in_contact=bool(reading.in_contact),
        clearance_m=float(min(clearance, 1e3)) if math.isfinite(clearance) else 0.0,
    )


def make_localiser(grid, *, mode: str, start_pose: np.ndarray, rng: np.random.Generator):
    """AMCL on ``grid`` (the localisation stack is imported only when a session localises)."""
    from tandem.chair_runtime.localisation.localiser import Localiser

    return Localiser(grid, mode=mode, initial_pose=start_pose, rng=rng)


class SimulatedSession:
    """The simulated lab and its two people, stepped one control tick at a time."""

    def __init__(self, config: SessionConfig, *, setting: Setting | None = None, policy: Policy | None = None) -> None:
        self.config = config
        self.setting = setting if setting is not None else load_setting(config)
        rngs = session_rngs(config.seed, config.subject)
        self.io = SimChairIO(self.setting, chair=config.chair, rngs=rngs, camera=config.camera, lasers=config.lasers)
        self.people = SimulatedPeople.draw(
            self.setting.track, subject=config.subject, chair=config.chair, rngs=rngs,
            assistant_id=config.assistant_id if config.has_assistant else None, overrides=config.overrides)
        if config.assist is AssistSource.LEARNED and policy is None:
            raise InputError("assist learned: a policy is required (load one with --model)")
        user_hand, assistant_hand = hand_params(self.people)
        self.negotiate = NegotiationTick(user=user_hand, assistant_hand=assistant_hand, mode=config.assist,
                                         params=config.overrides.negotiation())
        laps = LapTracker(self.setting.grid, self.setting.track, config.chair, name=config.track)
        self.control = config.control_step(policy=policy, laps=laps)
        self.t = 0.0
        self.localiser = None
        if config.localise is not None:
            self.localiser = make_localiser(self.setting.map, mode=config.localise,
                                            start_pose=self.setting.track.start_pose, rng=rngs["localisation"])
        # (t, position error m, yaw error rad, the localiser's own health then)
        self.localisation_errors: list[tuple[float, float, float, str]] = []
        # after a global start: (t, true pose, end points, range_max) of each scan that weighed the
        # particles, and twin ⊕ truth⁻¹ of each twin the filter found (``twin_resolved_after``)
        self.weighed_scans: list[tuple[float, np.ndarray, np.ndarray, float]] = []
        self.twin_maps: list[np.ndarray] = []
        self._kidnapped = False
        self._map_pose: np.ndarray | None = None  # the localiser's newest estimate (without one: the truth)
        self.scan = self.io.new_scan()  # the first scans at t = 0, so every observation has one
        self._first_scan = self.scan
        self.ticks = 0
        self.taken_over_ticks = 0  # ticks in which a supervising assistant held HIP₂

    @property
    def haptics(self) -> CoupledHaptics:
        """The negotiation now (its mode is the session's, or human while she has taken over)."""
        return self.negotiate.haptics

    @property
    def lap_summaries(self) -> list[LapSummary]:
        return self.control.laps.summaries

    @property
    def policy_rejected(self) -> int:
        return self.control.policy_rejected

    # -- one control tick -------------------------------------------------------------------
    def tick(self) -> Tick:
        cfg = self.config
        reading = self.io.reading()
        intent1, assistant = self.people.step(self.t, reading, self.scan, hip1=self.haptics.hip1,
                                              hip2=self.haptics.hip2, dt=CONTROL_DT)
        plan = self.control.plan(cfg.assist, user_intent=intent1, hip1=self.haptics.hip1, reading=reading,
                                 scan=self.scan, assistant=assistant,
                                 nip=self.haptics.state_vector[[NIP, NIP_VEL]],
                                 map_pose=reading.pose if self.localiser is None else self._map_pose)
        self.ticks += 1
        self.taken_over_ticks += plan.source is Hip2Source.TAKEN_OVER
        n_phys = round(CONTROL_DT / PHYSICS_DT)
        n_hap = round(PHYSICS_DT / HAPTIC_DT)
        new_scan, jpeg, estimate, particles = self._first_scan, None, None, None
        self._first_scan = None  # recorded with the first tick
        self._maybe_kidnap()
        scale = 1.0
        tick = dict(mode=plan_mode(plan, cfg.assist), intent1=plan.intent1, intent2=plan.intent2,
                    grip=cfg.overrides.grip(plan, assistant), hip2_vel=plan.hip2_vel, feedback=cfg.feedback,
                    assistant_released=False)
        for _ in range(n_phys):
            if cfg.haptics_single_step:
                for _ in range(n_hap):
                    h = self.negotiate(**tick)
            else:  # exact multi-step transition, equal to the loop above (tested)
                h = self.negotiate(**tick, n_steps=n_hap)
            limit = self.control.limit(velocity_command(h.nip), self.scan)
            command, scale = limit.command, min(scale, limit.scale)
            self.io.send_command(command)
            self.io.advance(PHYSICS_DT)
            self.t += PHYSICS_DT
            scan = self.io.new_scan()
            if scan is not None:
                self.scan = new_scan = scan
                if self.localiser is not None:
                    estimate, particles = self.localise(scan)
                    if estimate is not None:
                        self._map_pose = estimate
            frame = self.io.camera_frame()
            if frame is not None:
                jpeg = frame
        reading = self.io.reading()
        clearance, lap = self.control.finish(self.t, reading)
        haptics_msg = haptics_sample(self.t, h, plan.intent1, plan.intent2, command, cfg.assist is not AssistSource.NONE,
                                     limit_scale=scale, hip2_source=plan.source)
        return Tick(t=self.t, haptics=haptics_msg, chair=chair_sample(self.t, reading, clearance), scan=new_scan,
                    lap=lap, camera_jpeg=jpeg, estimate=estimate, particles=particles)

    def localise(self, scan: LaserScan) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Feed the localiser one combined scan; record its error against ground truth."""
        reading = self.io.reading()
        pose = self.localiser.update(self.t, scan, odom_pose=reading.odometry_pose, imu_yaw_rate=reading.imu_yaw_rate)
        if pose is None:
            return None, None
        err = np.hypot(*(pose[:2] - reading.pose[:2]))
        yaw_err = abs(math.remainder(float(pose[2] - reading.pose[2]), math.tau))
        self.localisation_errors.append((self.t, float(err), yaw_err, self.localiser.health.value))
        if self.config.localise == "global":
            self._watch_twin(reading.pose)
        return pose, self.localiser.display_particles()

    def _watch_twin(self, truth: np.ndarray) -> None:
        """Keep each scan that weighed the particles with the true pose, and each twin the filter's
        rival search finds (up to the filter's own MAX_TWINS, each far from the others), as the transform taking
        the truth to it."""
        amcl = self.localiser.amcl
        weighed = amcl.last_weighed
        if weighed is not None and (not self.weighed_scans or weighed[0] is not self.weighed_scans[-1][2]):
            self.weighed_scans.append((self.t, truth.copy(), *weighed))
        estimate, rival_map = amcl.estimate(), amcl.rival_map
        if len(self.twin_maps) >= MAX_TWINS or estimate is None or rival_map is None or estimate.rival < RIVAL_RATIO:
            return
        rival = compose(rival_map, estimate.pose)  # rival_map takes the estimate to its rival
        on_truth = np.hypot(*(estimate.pose[:2] - truth[:2])) <= np.hypot(*(rival[:2] - truth[:2]))
        twin_map = rival_map if on_truth else invert(rival_map)
        known = [compose(m, truth) for m in self.twin_maps]
        if not known or apart_from(np.array(known), compose(twin_map, truth)).all():
            self.twin_maps.append(twin_map)

    def _maybe_kidnap(self) -> None:
        """At ``kidnap_at_s`` move the chair to the track's far side without telling anyone."""
        at = self.config.kidnap_at_s
        if at is None or self._kidnapped or self.t < at:
            return
        track = self.setting.track
        s = (track.project(self.io.chair.pose[:2]) + 0.5 * track.length) % track.length
        self.io.teleport(np.array([*track.point_at(s), float(track.heading_at(s))]))
        self._kidnapped = True

    def session_info(self) -> SessionInfo:
        return session_info(self.config, self.setting.name)


def session_info(config: SessionConfig, world: str, **update) -> SessionInfo:
    """The log's header for a session of ``config`` in ``world`` (fields in ``update`` replace)."""
    cfg = config
    info = SessionInfo(
        software_version=__version__, subject=cfg.subject, seed=cfg.seed, track=cfg.track,
        feedback=cfg.feedback, assist=cfg.assist, phase=cfg.phase,
        world=world if cfg.map_yaml is None else "", map_yaml=cfg.map_yaml or "",
        assistant=cfg.assistant_id if cfg.has_assistant else None, model=cfg.model_path or "",
        v_max=cfg.chair.v_max, w_max=cfg.chair.w_max, started_unix=time.time(), safety_layer=cfg.safety_layer,
        supervised=cfg.supervised, unmapped=cfg.unmapped,
    )
    return info.model_copy(update=update) if update else info


def haptics_sample(t: float, h: CoupledState, intent1, intent2, command, active: bool, *,
                   limit_scale: float = 1.0, hip2_source: Hip2Source | None = None) -> HapticsSample:
    v = lambda a: [float(a[0]), float(a[1])]  # noqa: E731
    return HapticsSample(
        t=t, hip1=v(h.hip1), hip1_vel=v(h.hip1_vel), hip2=v(h.hip2), hip2_vel=v(h.hip2_vel),
        nip=v(h.nip), nip_vel=v(h.nip_vel), f_h1n=v(h.f_h1n), f_h2n=v(h.f_h2n), f_on=v(h.f_on),
        f_d1=v(h.f_d1), f_d2=v(h.f_d2), user_intent=v(intent1), assistant_intent=v(intent2),
        command=v(command), assistant_active=active, limit_scale=float(limit_scale), hip2_source=hip2_source,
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
        layer = (", safety layer on" if cfg.safety_layer else "") + (", supervised" if cfg.supervised else "")
        lines = [f"subject {cfg.subject}, {cfg.track}, assist {cfg.assist.value}, feedback {cfg.feedback.value}{layer}: "
                 f"{len(self.laps)}/{cfg.laps} laps in {self.sim_time_s:.1f} s simulated "
                 f"({self.sim_time_s / max(self.wall_time_s, 1e-9):.0f}x real time)"]
        for lap in self.laps:
            lines.append(f"  lap {lap.lap}: {lap.lap_time_s:6.1f} s, {lap.collisions} collisions, "
                         f"clearance mean {lap.mean_obstacle_distance_m:.2f} m, min {lap.min_obstacle_distance_m:.2f} m")
        if not self.completed:
            lines.append(f"  stopped: lap not finished within {cfg.max_lap_time_s:.0f} s")
        if "supervision" in self.extra:
            sup = self.extra["supervision"]
            lines.append(f"  the assistant took over {sup['takeovers']} time(s), "
                         f"{sup['takeover_share']:.1%} of the session's ticks")
        return "\n".join(lines)


def run_session(
    config: SessionConfig, *, out: str | Path | None = None, progress: bool = False, policy: object | None = None,
    exist: str = "error",
) -> SessionResult:
    """Run a session to its last lap (or its time limit), recording to ``out`` if given (``exist``:
    what if it exists, as :class:`SessionWriter`'s)."""
    if config.assist == "learned" and policy is None:
        if config.model_path is None:
            raise InputError("assist learned: needs a model (--model MODEL.npz)")
        from tandem.chair_runtime.policy import load_model

        policy = load_model(config.model_path)
    session = SimulatedSession(config, policy=policy)
    info = session.session_info()
    writer = SessionWriter(out, info, exist=exist) if out is not None else None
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
        if config.localise == "global":  # twins_found, twins_resolved_after_s: see twin_resolved_after
            resolved = [twin_resolved_after(session.weighed_scans, m, session.localiser.amcl.log_likelihood)
                        for m in session.twin_maps]
            extra["localisation"].update(
                twins_found=len(resolved),
                twins_resolved_after_s=None if None in resolved else round(max(resolved, default=0.0), 2))
    if config.has_assistant and config.assist is AssistSource.LEARNED:
        extra["supervision"] = {"takeovers": session.control.takeovers,
                                "takeover_share": round(session.taken_over_ticks / max(session.ticks, 1), 4)}
    return SessionResult(
        config=config, info=info, laps=list(session.lap_summaries), sim_time_s=session.t,
        wall_time_s=time.perf_counter() - wall0, collisions=int(session.io.chair.collisions),
        completed=completed, extra=extra,
    )


def twin_resolved_after(
    steps: list[tuple[float, np.ndarray, np.ndarray, float]], twin_map: np.ndarray,
    log_likelihood: Callable[[np.ndarray, np.ndarray, float], np.ndarray],
) -> float | None:
    """The first time by which the scans favour the truth over its twin TWIN_ODDS : 1 under the
    filter's own laser model, or None if they never do: the soonest a filter without sampling
    noise could have told them apart, so a global start that took longer was up against the
    world, not its particles.

    ``steps``: (t, true pose, base-frame end points, range_max) of each scan that weighed the
    particles; the twin of a pose p is ``twin_map`` ⊕ p; ``log_likelihood(poses, end points,
    range_max)`` is the filter's (``Amcl.log_likelihood``). The log-odds are the running sum of
    each scan's ``twin_evidence`` (both poses refined, the twin map carried on: re-using the
    first map unrefined biased the odds towards the truth by about 0.01 a scan in a room
    symmetric under a half turn, 9 : 1 after 30 s) — the same sum the filter itself keeps for
    the twins it follows. A twin that stands where the chair cannot is resolved at once.
    A global start's summary reports ``twins_found`` and ``twins_resolved_after_s``, the latest
    of their times (None: some twin never was; 0 with none found)."""
    log_odds, threshold = 0.0, math.log(TWIN_ODDS)
    for t, truth, endpoints, range_max in steps:
        evidence, _, twin_map = twin_evidence(truth, twin_map, lambda q: log_likelihood(q, endpoints, range_max))
        log_odds += evidence
        if log_odds > threshold:
            return float(t)
    return None


CONVERGED_M = 0.2  # a pose estimate within this of the truth (and CONVERGED_YAW_RAD) counts as converged
CONVERGED_YAW_RAD = math.radians(10.0)  # a position near the truth facing the other way is not converged
DIVERGED_M = 0.5  # an estimate this far from the truth after converging has diverged (issue #17: never)


def localisation_summary(errors: list[tuple], *, kidnap_at_s: float | None = None) -> dict:
    """RMSE against ground truth once converged, when convergence (and recovery) happened, and
    whether the estimate stayed with the truth and said so honestly.

    ``converged_after_s``: first time from which the error — against the simulator's truth, not
    the filter's belief — stays under CONVERGED_M and CONVERGED_YAW_RAD for at least 2 s (a pose
    on the truth's spot facing the other way, as a near-symmetric room's twin passes it, is not
    converged); the RMSE is over
    the samples after it (before a kidnap, and again after the recovery). ``recovered_after_s``:
    seconds from the kidnap to convergence again; ``recovered_within_30s``: whether that took at
    most 30 s (issue #4's criterion). ``max_error_m``: the largest position error after
    convergence (excluding the kidnap's own jump until recovery); ``diverged_after_s``: the first
    time after convergence the error passed DIVERGED_M (None: it never did) — the summary then
    says so even when the RMSE looks fine. With the localiser's health per sample (a fourth
    element), ``time_lost_s`` / ``time_uncertain_s``: the time it reported itself lost or
    uncertain, and ``wrong_but_converged_s``: the time it reported converged while more than
    DIVERGED_M from the truth (a confident wrong pose: the worst case).

    The times are the session clock, a running sum of PHYSICS_DT: two samples nominally 2 s apart
    may differ by 2 s ± a few ulps, so the 2 s window is closed with a tolerance (without it the
    window holds only 1.9 s from 2.5 s to 14.3 s, and convergence there was reported at 14.4 s).
    """
    if not errors:
        return {"position_rmse_m": None, "yaw_rmse_deg": None, "converged_after_s": None}
    arr = np.asarray([e[:3] for e in errors], dtype=float)
    t, pos, yaw = arr[:, 0], arr[:, 1], arr[:, 2]
    health = np.asarray([e[3] if len(e) > 3 else "" for e in errors])

    def converged_from(mask: np.ndarray) -> float | None:
        ok = (pos < CONVERGED_M) & (yaw < CONVERGED_YAW_RAD) & mask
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
    out["max_error_m"] = round(float(pos[use].max()), 4) if use.any() else None
    after = np.flatnonzero(use & (pos > DIVERGED_M))
    out["diverged_after_s"] = round(float(t[after[0]]), 2) if after.size else None
    if (health != "").any():
        dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if t.size > 1 else 0.0))  # each sample holds until the next
        out["time_lost_s"] = round(float(dt[health == "lost"].sum()), 2)
        out["time_uncertain_s"] = round(float(dt[health == "uncertain"].sum()), 2)
        out["wrong_but_converged_s"] = round(float(dt[(health == "converged") & (pos > DIVERGED_M)].sum()), 2)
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
