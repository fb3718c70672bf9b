"""Simulated user and assistant: driving, delays, lapses, population draws, assistance rules."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.safety_layer import rectangle_distance
from tandem.chair_runtime.sim.people import (
    FOOTPRINT_LENGTH,
    FOOTPRINT_WIDTH,
    AssistantParams,
    DelayLine,
    LapseProcess,
    Observation,
    OrnsteinUhlenbeck,
    SimulatedAssistant,
    SimulatedUser,
    TrackLike,
    UserParams,
    arc_threat,
)
from tandem.chair_runtime.safety_layer import arc_poses
from tandem.common.errors import InputError

V_MAX, W_MAX = 0.8, 1.0  # chair limits of the test unicycle (m/s, rad/s)
DT = 0.02  # 50 Hz control


# -- stand-ins -------------------------------------------------------------------------------


class LoopTrack:
    """Stand-in for ``map_tools.tracks.Track``: a closed polyline densified to ~5 cm."""

    def __init__(self, vertices: np.ndarray, spacing: float = 0.05) -> None:
        closed = np.vstack([vertices, vertices[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        n = int(np.ceil(cum[-1] / spacing))
        s = np.linspace(0.0, cum[-1], n, endpoint=False)
        self.points = np.stack([np.interp(s, cum, closed[:, 0]), np.interp(s, cum, closed[:, 1])], axis=1)
        nxt = np.roll(self.points, -1, axis=0)
        self._seg = nxt - self.points
        self._seg_len = np.linalg.norm(self._seg, axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length = float(self._cum[-1])

    @classmethod
    def rounded_rectangle(cls, width: float, height: float, radius: float) -> LoopTrack:
        """Counter-clockwise, starting mid bottom edge heading +x."""
        cx, cy = width / 2 - radius, height / 2 - radius
        corners = [((cx, -cy), -np.pi / 2), ((cx, cy), 0.0), ((-cx, cy), np.pi / 2), ((-cx, -cy), np.pi)]
        pts = [np.array([[0.0, -height / 2]])]
        for (x0, y0), a0 in corners:
            a = np.linspace(a0, a0 + np.pi / 2, 200)
            pts.append(np.stack([x0 + radius * np.cos(a), y0 + radius * np.sin(a)], axis=1))
        return cls(np.vstack(pts))

    def _index(self, s: float) -> tuple[int, float]:
        s = s % self.length
        i = int(np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self.points) - 1))
        return i, (s - self._cum[i]) / self._seg_len[i]

    def project(self, xy: np.ndarray, hint_s: float | None = None) -> float:
        d = np.asarray(xy, dtype=float) - self.points
        u = np.clip(np.einsum("ij,ij->i", d, self._seg) / self._seg_len**2, 0.0, 1.0)
        err = np.linalg.norm(d - u[:, None] * self._seg, axis=1)
        i = int(np.argmin(err))
        return float(self._cum[i] + u[i] * self._seg_len[i])

    def point_at(self, s: float) -> np.ndarray:
        i, u = self._index(s)
        return self.points[i] + u * self._seg[i]

    def heading_at(self, s: float) -> float:
        i, _ = self._index(s)
        return float(math.atan2(self._seg[i, 1], self._seg[i, 0]))

    @property
    def start_pose(self) -> np.ndarray:
        return np.array([*self.points[0], self.heading_at(0.0)])

    def signed_offset(self, xy: np.ndarray) -> float:
        """Lateral offset from the path, positive to its left (the inside of this CCW loop)."""
        s = self.project(xy)
        h = self.heading_at(s)
        return float(np.dot(np.asarray(xy) - self.point_at(s), [-math.sin(h), math.cos(h)]))


def unicycle_step(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    dx, dy, dth = arc_poses(v, w, np.array([dt]))[0]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy, pose[2] + dth])


def drive(user: SimulatedUser, track: LoopTrack, seconds: float) -> dict[str, np.ndarray]:
    """Close the loop: intent → (v, w) = (v_max, w_max)·u / push_gain → unicycle (one lap).

    The plant is the one the user's feed-forward expects (the chair follows push/push_gain), so
    the speed feedback stays idle and these tests see the pursuit layer.
    """
    pose, vel = track.start_pose, np.zeros(2)
    log: dict[str, list] = {"pose": [], "intent": [], "lapsing": [], "s": []}
    travelled, last_s = 0.0, 0.0
    for k in range(int(seconds / DT)):
        intent = user.step(Observation(k * DT, pose, vel), DT)
        vel = np.array([V_MAX * intent[0], W_MAX * intent[1]]) / user.params.push_gain
        pose = unicycle_step(pose, *vel, DT)
        s = user.progress
        travelled += math.remainder(s - last_s, track.length)
        last_s = s
        for key, value in (("pose", pose), ("intent", intent), ("lapsing", user.lapsing), ("s", s)):
            log[key].append(value)
        if travelled >= track.length:
            break
    out = {key: np.asarray(value) for key, value in log.items()}
    out["travelled"] = np.array(travelled)
    return out


def quiet(params: UserParams | AssistantParams, **changes: float):
    """The same person without noise (users: without lapses; assistant: no tolerance)."""
    # users: no lapses and a stick that maps 1:1 to speed (so intents read as wanted speeds)
    direct = {"lapse_rate": 0.0, "push_gain": 1.0, "speed_feedback": 0.0, "speed_integral": 0.0}
    extra = direct if isinstance(params, UserParams) else {"tolerance": 0.0}
    return dataclasses.replace(params, **{"noise_std": 0.0, **extra, **changes})


N_BEAMS = 720
ANGLES = -np.pi + np.arange(N_BEAMS) * (2 * np.pi / N_BEAMS)


def scan_of_circles(circles: list[tuple[float, float, float]], range_max: float = 8.0) -> LaserScan:
    """A 360° base_link scan of circular obstacles (x, y, r), by exact ray–circle intersection."""
    ranges = np.full(N_BEAMS, np.inf)
    u = np.stack([np.cos(ANGLES), np.sin(ANGLES)], axis=1)
    for cx, cy, r in circles:
        b = u @ np.array([cx, cy])
        disc = b * b - (cx * cx + cy * cy - r * r)
        hit = disc >= 0
        t = np.where(hit, b - np.sqrt(np.where(hit, disc, 0.0)), np.inf)
        t[t <= 0] = np.inf
        ranges = np.minimum(ranges, t)
    ranges[ranges >= range_max] = np.inf
    return LaserScan(ranges, angle_min=-np.pi, angle_increment=2 * np.pi / N_BEAMS, range_min=0.05, range_max=range_max)


def scan_of_point(x: float, y: float) -> LaserScan:
    """One return at (x, y) (must lie on a beam), nothing else."""
    ranges = np.full(N_BEAMS, np.inf)
    i = int(np.argmin(np.abs(np.angle(np.exp(1j * (ANGLES - math.atan2(y, x)))))))
    assert abs(ANGLES[i] - math.atan2(y, x)) < 1e-9 or abs(abs(ANGLES[i] - math.atan2(y, x)) - 2 * np.pi) < 1e-9
    ranges[i] = math.hypot(x, y)
    return LaserScan(ranges, angle_min=-np.pi, angle_increment=2 * np.pi / N_BEAMS, range_min=0.05, range_max=8.0)


def obs(scan: LaserScan, v: float = 0.0, w: float = 0.0, user=(0.8, 0.0), pose=(0.0, 0.0, 0.0), t: float = 0.0):
    return Observation(t, np.asarray(pose, float), np.array([v, w]), scan, np.asarray(user, float))


TRACK = LoopTrack.rounded_rectangle(6.0, 4.0, 1.2)


def circle_track(radius: float) -> LoopTrack:
    a = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
    return LoopTrack(np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1))


# -- building blocks -------------------------------------------------------------------------


def test_stand_in_satisfies_the_track_protocol() -> None:
    assert isinstance(TRACK, TrackLike)
    assert not isinstance(object(), TrackLike)


def test_ou_noise_has_its_stationary_std_and_exponential_autocorrelation() -> None:
    # Many independent axes at once: cross-sectional statistics of the exact OU step.
    ou = OrnsteinUhlenbeck(std=0.1, tau=0.3, dim=20000)
    rng = np.random.default_rng(7)
    for _ in range(400):  # 8 s ≫ τ: stationary
        ou.step(DT, rng)
    x0 = ou.step(DT, rng)
    lag1 = ou.step(DT, rng)
    for _ in range(14):
        lagged = ou.step(DT, rng)  # 0.3 s = τ after x0
    assert np.std(x0) == pytest.approx(0.1, rel=0.03)
    assert np.corrcoef(x0, lag1)[0, 1] == pytest.approx(math.exp(-DT / 0.3), abs=0.01)
    assert np.corrcoef(x0, lagged)[0, 1] == pytest.approx(math.exp(-1.0), abs=0.03)


def test_delay_line_holds_values_for_the_delay() -> None:
    line = DelayLine(0.1, np.array([0.0]))
    got = []
    for k in range(6):
        t = 0.05 * k
        line.push(t, np.array([k + 1.0]))
        got.append(float(line.get(t)[0]))
    assert got == [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]  # value pushed at t shows at t + 0.1


def test_lapses_occur_at_the_configured_rate() -> None:
    rate, duration, dt, hours = 2.0 / 60.0, 3.0, 0.05, 2.0
    process = LapseProcess(rate, duration)
    rng = np.random.default_rng(11)
    active = np.array([process.step(dt, rng) for _ in range(int(hours * 3600 / dt))])
    cycle = 1.0 / rate + duration  # attentive wait + lapse
    expected = hours * 3600 / cycle  # ≈ 218 lapses, renewal-process sd ≈ 13
    assert abs(process.count - expected) < 4 * 13.5
    assert active.mean() == pytest.approx(duration / cycle, rel=0.15)
    assert active.sum() * dt / process.count == pytest.approx(duration, rel=0.1)  # mean length


# -- the user ----------------------------------------------------------------------------------


def test_user_drives_a_lap_and_stays_near_the_path() -> None:
    params = dataclasses.replace(UserParams.draw(1), lapse_rate=0.0)  # with motor noise
    user = SimulatedUser(TRACK, params, np.random.default_rng(0), v_max=V_MAX, w_max=W_MAX)
    log = drive(user, TRACK, 120.0)
    offsets = np.array([TRACK.signed_offset(xy) for xy in log["pose"][:, :2]])
    assert float(log["travelled"]) >= TRACK.length  # a full lap, no getting stuck
    assert np.abs(offsets).max() < 0.2
    lap_time = len(offsets) * DT
    mean_speed = TRACK.length / lap_time
    assert 0.5 * params.preferred_speed * V_MAX < mean_speed < 1.05 * params.preferred_speed * V_MAX


def test_user_slows_to_the_lateral_acceleration_they_accept_in_curves() -> None:
    radius, a_lat = 1.2, 0.15
    params = quiet(UserParams(), preferred_speed=0.8, lateral_accel=a_lat)
    user = SimulatedUser(TRACK, params, np.random.default_rng(0), v_max=V_MAX, w_max=W_MAX)
    log = drive(user, TRACK, 120.0)
    s, linear = log["s"], log["intent"][:, 0]
    straight = 1.8  # half the bottom edge: the lap starts mid-edge
    arc = np.pi / 2 * radius
    mid_corner = (s > straight + 0.4 * arc) & (s < straight + 0.6 * arc)
    top_edge = straight + arc + 1.6 + arc  # the 3.6 m top edge, more than the 2 m preview
    mid_edge = (s > top_edge + 0.4) & (s < top_edge + 1.2)
    assert linear[mid_corner].mean() == pytest.approx(math.sqrt(a_lat * radius) / V_MAX, abs=0.02)
    assert linear[mid_edge].mean() == pytest.approx(0.8, abs=0.01)  # no curve within the preview


def test_reaction_delay_shifts_the_response_by_the_delay() -> None:
    base = quiet(UserParams.draw(2))
    k_delay = 15  # 0.3 s at 50 Hz
    outputs = {}
    for delay in (0.0, k_delay * DT):
        params = dataclasses.replace(base, reaction_delay=delay)
        user = SimulatedUser(TRACK, params, np.random.default_rng(0), v_max=V_MAX, w_max=W_MAX)
        start = TRACK.start_pose
        seq = []
        for k in range(100):  # open loop: at 1 s the chair is suddenly 0.4 m right of the path
            pose = start + (np.array([0.0, -0.4, 0.0]) if k >= 50 else 0.0)
            seq.append(user.step(Observation(k * DT, pose, np.array([0.4, 0.0])), DT))
        outputs[delay] = np.array(seq)
    undelayed, delayed = outputs[0.0], outputs[k_delay * DT]
    assert np.all(delayed[:k_delay] == 0.0)  # hand at rest until the first percept arrives
    np.testing.assert_allclose(delayed[k_delay:], undelayed[:-k_delay], atol=1e-12)
    jump = np.flatnonzero(np.diff(delayed[:, 1]) > 0.05)[0] + 1  # steering left toward the path
    assert jump == 50 + k_delay


def test_lapses_cut_toward_the_inside_and_stop_curve_slowing() -> None:
    radius = 2.0
    track = circle_track(radius)
    attentive = quiet(UserParams(), preferred_speed=0.9, lateral_accel=0.2, lookahead=1.0)
    lapsing = dataclasses.replace(attentive, lapse_rate=10.0 / 60.0, lapse_duration=4.0, lapse_offset=0.6)
    logs = {}
    for name, params in (("attentive", attentive), ("lapsing", lapsing)):
        user = SimulatedUser(track, params, np.random.default_rng(3), v_max=V_MAX, w_max=W_MAX)
        logs[name] = drive(user, track, 60.0)
        logs[name]["offset"] = np.array([track.signed_offset(xy) for xy in logs[name]["pose"][:, :2]])
    quiet_log, lapse_log = logs["attentive"], logs["lapsing"]
    in_lapse = lapse_log["lapsing"]
    assert in_lapse.any() and not quiet_log["lapsing"].any()
    assert np.abs(quiet_log["offset"]).max() < 0.1
    # During lapses the chair drifts inside (left of this CCW circle), toward where obstacles stand.
    assert lapse_log["offset"][in_lapse].max() > 0.45
    assert lapse_log["offset"][in_lapse].mean() > lapse_log["offset"][~in_lapse].mean() + 0.1
    # Attentive: v = √(a_lat R); lapsing: the preferred speed regardless of the curve.
    v_curve = math.sqrt(0.2 * radius) / V_MAX
    assert np.median(quiet_log["intent"][50:, 0]) == pytest.approx(v_curve, abs=0.02)
    assert np.median(lapse_log["intent"][in_lapse, 0]) == pytest.approx(0.9, abs=0.03)


def test_user_noise_and_lapses_come_from_the_run_seed() -> None:
    params = UserParams.draw(4)

    def run(seed: int) -> np.ndarray:
        user = SimulatedUser(TRACK, params, np.random.default_rng(seed), v_max=V_MAX, w_max=W_MAX)
        return drive(user, TRACK, 4.0)["intent"]

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.allclose(run(5), run(6))


def test_population_draws_are_reproducible_and_differ_across_people() -> None:
    assert UserParams.draw(3) == UserParams.draw(3)
    assert UserParams.draw(3) != UserParams.draw(4)
    assert AssistantParams.draw(0) == AssistantParams.draw(0)
    assert AssistantParams.draw(0) != AssistantParams.draw(1)


def test_population_holds_careful_and_fast_lapse_prone_users() -> None:
    people = [UserParams.draw(i) for i in range(300)]
    speed = np.array([p.preferred_speed for p in people])
    lapses_per_min = np.array([p.lapse_rate for p in people]) * 60.0
    delay = np.array([p.reaction_delay for p in people])
    careful = (speed < 0.6) & (lapses_per_min < 1.0)
    reckless = (speed > 0.8) & (lapses_per_min > 2.0)
    assert careful.mean() > 0.05 and reckless.mean() > 0.05
    assert np.corrcoef(speed, lapses_per_min)[0, 1] > 0.4  # one latent riskiness drives both
    assert 0.2 < np.median(delay) < 0.3 and delay.min() >= 0.1 and delay.max() <= 0.6
    assert speed.std() > 0.08


# -- the assistant -----------------------------------------------------------------------------


def test_arc_and_rectangle_geometry_by_hand() -> None:
    quarter = arc_poses(1.0, np.pi / 2, np.array([1.0]))[0]  # quarter circle of radius 2/π
    np.testing.assert_allclose(quarter, [2 / np.pi, 2 / np.pi, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(arc_poses(0.5, 0.0, np.array([0.0, 2.0])), [[0, 0, 0], [1.0, 0, 0]], atol=1e-15)
    got = rectangle_distance(np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 0.0], [0.5, 0.0]]), 0.55, 0.325)
    np.testing.assert_allclose(got, [0.45, math.hypot(0.45, 0.675), -0.325, -0.05])


def test_danger_of_a_static_chair_is_the_clearance_deficit() -> None:
    params = quiet(AssistantParams(), clearance=0.6, gain=1.0)
    judge = SimulatedAssistant(params, np.random.default_rng(0))
    ahead = judge.assess(obs(scan_of_point(1.0, 0.0), v=0.0, user=(0.8, 0.0)))
    assert ahead.danger == pytest.approx(1 - 0.45 / 0.6)  # 0.45 m gap from the front edge
    brake = lambda b: max(0.0, 2.0 * b - 1.0)  # noqa: E731 - braking only in the upper half of danger
    np.testing.assert_allclose(ahead.levels, [brake(ahead.danger), ahead.danger], atol=1e-12)
    np.testing.assert_allclose(ahead.intent, [-brake(ahead.danger) * 0.8, 0.0], atol=1e-12)
    left = judge.assess(obs(scan_of_point(0.0, 0.6), v=0.0, user=(0.5, 0.0)))
    b = 1 - (0.6 - FOOTPRINT_WIDTH / 2) / 0.6
    assert left.danger == pytest.approx(b)
    np.testing.assert_allclose(left.intent, [-brake(b) * 0.5, -b * math.tanh(0.6 / 0.15)], atol=1e-12)


def test_danger_grows_toward_a_conflict_at_the_horizon() -> None:
    # Point 1.3 m ahead, v = 0.5 m/s, T = 2 s, c = 0.5 m: its gap is d(t) = 0.75 − 0.5 t, so the
    # urgency 1 − d/c − t/T = 0.5 t − 0.5 peaks at t = T with 0.5.
    params = quiet(AssistantParams(), horizon=2.0, clearance=0.5, headway=0.0, gain=1.0)
    judge = SimulatedAssistant(params, np.random.default_rng(0))
    near = judge.assess(obs(scan_of_point(1.3, 0.0), v=0.5, user=(0.6, 0.0)))
    assert near.danger == pytest.approx(0.5)
    np.testing.assert_allclose(near.intent, [0.0, 0.0], atol=1e-12)  # worried, not braking yet
    nearer = judge.assess(obs(scan_of_point(1.0, 0.0), v=0.5, user=(0.6, 0.0)))
    assert nearer.danger > 0.5 and nearer.intent[0] == pytest.approx(-0.6 * (2 * nearer.danger - 1))
    scores = arc_threat(np.array([[1.3, 0.0], [2.0, 0.0]]), 0.5, 0.0, horizon=2.0, clearance=0.5)
    np.testing.assert_allclose(scores.urgency, [0.5, 0.0])  # 2 m ahead: 1 − 0.45/0.5 − 1 < 0
    np.testing.assert_allclose(scores.nearness, [1.0, 0.1])


def arc_threat_reference(points: np.ndarray, v: float, w: float, *, horizon: float, clearance: float,
                         footprint: tuple[float, float] = (FOOTPRINT_LENGTH, FOOTPRINT_WIDTH),
                         time_step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``arc_threat`` as one vectorised expression over (poses × points), as it was first written:
    the compiled scorer must give exactly (bitwise) its urgency and nearness."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    hx, hy = 0.5 * footprint[0], 0.5 * footprint[1]
    times = np.linspace(0.0, horizon, max(2, math.ceil(horizon / time_step) + 1))
    x, y, yaw = (c[:, None] for c in arc_poses(v, w, times).T)  # each (K, 1)
    dx, dy = pts[:, 0] - x, pts[:, 1] - y  # (K, P)
    c, s = np.cos(yaw), np.sin(yaw)
    closeness = 1.0 - rectangle_distance(np.stack([c * dx + s * dy, c * dy - s * dx], axis=-1), hx, hy) / clearance
    urgency = np.clip((closeness - (times / horizon)[:, None]).max(axis=0), 0.0, 1.0)
    return urgency, np.clip(closeness.max(axis=0), 0.0, 1.0)


def test_arc_threat_is_bitwise_the_vectorised_expression() -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        points = rng.uniform(-4.0, 4.0, size=(int(rng.integers(0, 400)), 2))
        v, w = float(rng.uniform(-1.0, 1.0)), float(rng.choice([0.0, rng.uniform(-1.0, 1.0)]))
        horizon, clearance = float(rng.uniform(0.5, 3.0)), float(rng.uniform(0.2, 1.0))
        got = arc_threat(points, v, w, horizon=horizon, clearance=clearance)
        urgency, nearness = arc_threat_reference(points, v, w, horizon=horizon, clearance=clearance)
        np.testing.assert_array_equal(got.urgency, urgency)
        np.testing.assert_array_equal(got.nearness, nearness)


def run_assistant(assistant: SimulatedAssistant, observation: Observation, seconds: float = 2.0) -> np.ndarray:
    return np.array([assistant.step(observation, DT) for _ in range(int(seconds / DT))])


def test_assistant_is_silent_in_open_space_at_moderate_speed() -> None:
    for i in range(5):
        params = AssistantParams.draw(i)  # with noise
        for scan in (scan_of_circles([]), scan_of_circles([(5.0, 0.0, 0.3), (-3.0, 2.0, 0.5)])):
            out = run_assistant(SimulatedAssistant(params, np.random.default_rng(i)), obs(scan, v=0.4, w=0.2))
            assert np.all(out == 0.0)


def test_assistant_slows_and_steers_away_from_an_obstacle_ahead() -> None:
    params = quiet(AssistantParams())
    outs = {}
    for side, y in (("right", -0.35), ("left", 0.35)):
        scan = scan_of_circles([(1.0, y, 0.25)])  # imminent: she brakes as well as steers
        assistant = SimulatedAssistant(params, np.random.default_rng(0))
        outs[side] = run_assistant(assistant, obs(scan, v=0.5, user=(0.8, 0.0)))[-1]
    assert outs["right"][0] < -0.1 and outs["left"][0] < -0.1  # pushes back against the user
    assert outs["right"][1] > 0.1  # obstacle on the right → turn left (REP-103: +angular)
    assert outs["left"][1] < -0.1
    np.testing.assert_allclose(outs["left"], outs["right"] * [1.0, -1.0], atol=1e-9)  # mirror image


def test_turning_into_a_wall_of_a_corridor_steers_the_other_way() -> None:
    walls = [(x, y, 0.05) for x in np.arange(-3.0, 6.0, 0.1) for y in (-0.8, 0.8)]
    judge = SimulatedAssistant(quiet(AssistantParams()), np.random.default_rng(0))
    straight = judge.assess(obs(scan_of_circles(walls), v=0.5, w=0.0))
    turning_left = judge.assess(obs(scan_of_circles(walls), v=0.5, w=0.3))
    assert abs(straight.intent[1]) < 1e-9  # symmetric: brake only
    assert turning_left.intent[1] < -0.1  # toward the right wall's side is away from the conflict


def test_horizon_sets_how_early_the_assistant_reacts() -> None:
    scan = scan_of_circles([(3.2, 0.0, 0.3)])
    for horizon, acts in ((2.0, False), (5.0, True)):
        judge = SimulatedAssistant(quiet(AssistantParams(), horizon=horizon), np.random.default_rng(0))
        assert (judge.assess(obs(scan, v=0.5)).danger > 0.0) is acts


def test_faster_driving_needs_a_wider_berth() -> None:
    scan = scan_of_point(0.0, 0.85)  # beside the chair: 0.525 m from its side
    judge = SimulatedAssistant(quiet(AssistantParams(), clearance=0.45, headway=0.5), np.random.default_rng(0))
    assert judge.assess(obs(scan, v=0.1)).danger == 0.0  # c = 0.5 m
    assert judge.assess(obs(scan, v=0.8)).danger == pytest.approx(1 - 0.525 / 0.85)  # c = 0.85 m


def test_assistant_reacts_after_her_delay_with_a_first_order_rise() -> None:
    delay, tau = 0.3, 0.15
    params = quiet(AssistantParams(), reaction_delay=delay, smoothing_tau=tau)
    assistant = SimulatedAssistant(params, np.random.default_rng(0))
    calm, danger = obs(scan_of_circles([])), obs(scan_of_circles([(1.6, -0.3, 0.25)]), v=0.5)
    target = assistant.assess(danger).intent
    out = np.array([assistant.step(calm if k < 10 else danger, DT) for k in range(60)])
    onset = 10 + round(delay / DT)
    assert np.all(out[:onset] == 0.0)
    m = np.arange(60 - onset)
    expected = target * (1.0 - np.exp(-(m + 1) * DT / tau))[:, None]  # exact lag of a held step
    np.testing.assert_allclose(out[onset:], expected, atol=1e-12)


def test_assistant_sees_only_scan_velocity_and_user_command() -> None:
    params = AssistantParams.draw(2)  # with noise: same seed must give the same hand
    scan = scan_of_circles([(1.5, 0.4, 0.3), (-0.5, -0.9, 0.2)])
    a, b = (SimulatedAssistant(params, np.random.default_rng(9)) for _ in range(2))
    rng = np.random.default_rng(1)
    for k in range(50):
        pose_a, pose_b = rng.uniform(-10, 10, 3), rng.uniform(-10, 10, 3)
        out_a = a.step(obs(scan, v=0.5, w=0.1, pose=pose_a, t=k * DT), DT)
        out_b = b.step(obs(scan, v=0.5, w=0.1, pose=pose_b, t=100.0 + 3 * k), DT)
        np.testing.assert_array_equal(out_a, out_b)
    assert a.engagement > 0.1  # and it was actually assisting
    judge = SimulatedAssistant(params, np.random.default_rng(9))
    imminent = scan_of_point(0.9, 0.0)
    harder = judge.assess(obs(imminent, v=0.5, w=0.1, user=(1.0, 0.0)))
    softer = judge.assess(obs(imminent, v=0.5, w=0.1, user=(0.2, 0.0)))
    assert harder.intent[0] < softer.intent[0] < 0.0  # pushes back harder against a harder push


# -- bad input ---------------------------------------------------------------------------------


def test_bad_input_raises_input_error_naming_the_field() -> None:
    with pytest.raises(InputError, match="observation.pose"):
        Observation(0.0, np.zeros(2), np.zeros(2))
    with pytest.raises(InputError, match="observation.velocity"):
        Observation(0.0, np.zeros(3), np.array([np.nan, 0.0]))
    with pytest.raises(InputError, match="UserParams.preferred_speed"):
        UserParams(preferred_speed=1.5)
    with pytest.raises(InputError, match="AssistantParams.horizon"):
        AssistantParams(horizon=0.0)
    with pytest.raises(InputError, match="subject_id"):
        UserParams.draw(-1)
    with pytest.raises(InputError, match="assistant_id"):
        AssistantParams.draw(True)
    with pytest.raises(TypeError, match="track"):  # a programming error, not bad input
        SimulatedUser(object(), UserParams(), np.random.default_rng(0), v_max=V_MAX, w_max=W_MAX)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="w_max"):
        SimulatedUser(TRACK, UserParams(), np.random.default_rng(0), v_max=V_MAX, w_max=0.0)
    assistant = SimulatedAssistant(AssistantParams(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="observation.scan"):
        assistant.step(Observation(0.0, np.zeros(3), np.zeros(2)), DT)
    with pytest.raises(InputError, match="dt"):
        assistant.step(obs(scan_of_circles([])), 0.0)


def test_user_leans_on_the_stick_when_the_chair_is_slower_than_wanted() -> None:
    """Speed feedback: with a plant that gives a third of the push (an assistant holding the
    stick at centre, NIP ≈ (HIP1 + HIP2)/3), the user pushes harder until the speed is right."""
    d = UserParams()
    params = quiet(d, preferred_speed=0.3, reaction_delay=0.0, push_gain=d.push_gain,
                   speed_feedback=d.speed_feedback, speed_integral=d.speed_integral)
    user = SimulatedUser(TRACK, params, np.random.default_rng(0), v_max=V_MAX, w_max=W_MAX)
    pose, vel, pushes = TRACK.start_pose, np.zeros(2), []
    for k in range(int(20.0 / DT)):
        intent = user.step(Observation(k * DT, pose, vel), DT)
        vel = np.array([V_MAX * intent[0], W_MAX * intent[1]]) / 3.0
        pose = unicycle_step(pose, *vel, DT)
        pushes.append(intent[0])
    straight = np.asarray(pushes[-20:])
    # feed-forward alone would push 2 × 0.3 = 0.6 and get 0.2; the integral brings it to ≈ 0.9
    assert straight.mean() > 0.8
    assert vel[0] / V_MAX == pytest.approx(0.3, abs=0.05)


def test_assistant_rides_along_on_the_axes_she_does_not_take() -> None:
    """Calm: her output is her own stick position (no force); alarmed: her push takes over."""
    assistant = SimulatedAssistant(quiet(AssistantParams(), reaction_delay=0.0, smoothing_tau=0.0),
                                   np.random.default_rng(0))
    own = np.array([0.35, -0.1])
    calm = obs(scan_of_circles([]), v=0.3)
    calm = dataclasses.replace(calm, own_command=own)
    np.testing.assert_allclose(assistant.step(calm, DT), own, atol=1e-12)
    alarmed = dataclasses.replace(obs(scan_of_point(0.9, 0.0), v=0.5, user=(0.9, 0.0)), own_command=own)
    judged = assistant.assess(alarmed)
    out = assistant.step(alarmed, DT)
    np.testing.assert_allclose(out, (1 - judged.levels) * own + judged.intent, atol=1e-12)
    assert out[0] < 0.0  # braking took the linear axis
