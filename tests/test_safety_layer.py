"""The laser safety layer against its own rules and against a wall driven at from every heading."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tandem.chair_runtime.control import ControlStep
from tandem.chair_runtime.footprint import ChairParams
from tandem.chair_runtime.safety_layer import (
    SafetyLayerParams,
    arc_poses,
    limit_command,
    rectangle_distance,
    stopping_progress,
)
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError
from tandem.console.benchmarks.safety_layer import reference_scale, room_scan

CHAIR = ChairParams()
PARAMS = SafetyLayerParams()


def _random_command(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, 2) * [CHAIR.v_max, CHAIR.w_max]


def test_rectangle_distance_is_the_signed_distance() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 3.0], [0.9, 0.0]])
    np.testing.assert_allclose(rectangle_distance(pts, 1.0, 0.5), [-0.5, 0.0, 1.5, math.hypot(2.0, 2.5), -0.1])


def test_arc_poses_follow_the_unicycle() -> None:
    taus = np.linspace(0.0, 2.0, 2001)
    poses = arc_poses(0.7, 0.9, taus)
    x = y = th = 0.0
    for k in range(1, len(taus)):  # forward Euler at 1 ms agrees to O(dt)
        dt = taus[k] - taus[k - 1]
        x, y, th = x + 0.7 * math.cos(th) * dt, y + 0.7 * math.sin(th) * dt, th + 0.9 * dt
    np.testing.assert_allclose(poses[-1], [x, y, th], atol=2e-3)
    np.testing.assert_allclose(arc_poses(0.5, 0.0, taus)[-1], [1.0, 0.0, 0.0])


def test_never_increases_never_reverses_and_keeps_the_arc() -> None:
    rng = np.random.default_rng(1)
    for _ in range(300):
        cmd = _random_command(rng)
        pts = rng.uniform(-3.0, 3.0, (rng.integers(0, 200), 2))
        out = limit_command(cmd, pts)
        assert 0.0 <= out.scale <= 1.0
        np.testing.assert_allclose(out.command, out.scale * cmd, rtol=0, atol=1e-12)


def test_untouched_when_every_return_is_beyond_the_stopping_distance() -> None:
    rng = np.random.default_rng(2)
    corner = math.hypot(CHAIR.length / 2, CHAIR.width / 2)
    for _ in range(300):
        cmd = _random_command(rng)
        v, w = abs(cmd[0]), abs(cmd[1])
        beta = min(CHAIR.a_max / v if v else math.inf, CHAIR.alpha_max / w if w else math.inf)
        stop = stopping_progress(1.0, latency_s=PARAMS.latency_s, beta=beta) * (v + w * corner)
        far = corner + PARAMS.margin_m + stop + 0.01  # no footprint point can get this far
        angles = rng.uniform(-math.pi, math.pi, 100)
        radii = far + rng.uniform(0.0, 5.0, 100)
        pts = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=-1)
        out = limit_command(cmd, pts)
        assert out.scale == 1.0 and not out.limiting
        np.testing.assert_array_equal(out.command, cmd)


def _wall(normal_angle: float, distance: float, pose: np.ndarray) -> np.ndarray:
    """Points every 2 cm on a 60 m wall whose nearest point to the map origin is at ``distance``
    along ``normal_angle``, in the body frame of ``pose``, within a 6 m laser range."""
    n = np.array([math.cos(normal_angle), math.sin(normal_angle)])
    along = np.linspace(-30.0, 30.0, 3001)
    wall = distance * n + along[:, None] * np.array([-n[1], n[0]])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = wall - pose[:2]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)
    return local[np.hypot(local[:, 0], local[:, 1]) < 6.0]


def _gap_to_wall(wall_at: float, pose: np.ndarray) -> float:
    """Distance from the footprint to the wall x = ``wall_at`` (its nearest point is a corner)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    hl, hw = CHAIR.length / 2, CHAIR.width / 2
    return min(wall_at - (pose[0] + c * x - s * y) for x in (-hl, hl) for y in (-hw, hw))


@pytest.mark.parametrize(("heading_deg", "turn"), [(h, 0.0) for h in range(-80, 81, 20)]
                         + [(h, 0.3) for h in (-60, 0, 60)])
def test_driven_at_a_wall_at_full_speed_from_every_heading_the_chair_stops_before_contact(heading_deg: int,
                                                                                         turn: float) -> None:
    """Closed loop at the chair's rates: the user holds full forward (and a slight turn); the scan
    comes at 10 Hz and is up to 0.1 s old; the command, 20 Hz, reaches the wheels a period late and
    the wheels accelerate at most at the chair's limits. The footprint never touches the wall."""
    pose = np.array([0.0, 0.0, math.radians(heading_deg)])
    vel = np.array([CHAIR.v_max, 0.0])  # already at full speed
    wish = np.array([CHAIR.v_max, turn * CHAIR.w_max])
    wall_at = 2.0  # the wall 2 m from the axle, whatever the heading
    scan, pending, applied = _wall(0.0, wall_at, pose), wish.copy(), wish.copy()
    closest = math.inf
    dt = 2e-3  # physics step; the scan every 50 steps (10 Hz), the command every 25 (20 Hz)
    accel = np.array([CHAIR.a_max, CHAIR.alpha_max]) * dt
    for k in range(7500):  # 15 s
        if k % 50 == 0:
            scan = _wall(0.0, wall_at, pose)  # a new scan, in the frame of the pose it was taken at
        if k % 25 == 0:
            applied, pending = pending, limit_command(wish, scan).command  # one control period late
        vel = vel + np.clip(applied - vel, -accel, accel)
        pose = pose + dt * np.array([vel[0] * math.cos(pose[2]), vel[0] * math.sin(pose[2]), vel[1]])
        gap = _gap_to_wall(wall_at, pose)
        closest = min(closest, gap)
        assert gap > 0.0, f"contact at t = {k * dt:.3f} s, pose {pose}"
        if not vel.any() and not applied.any() and not pending.any():
            break  # at a standstill and commanded to stay there
    if turn == 0.0:  # straight on: it drove up to the wall and stopped there, not merely slowed
        assert abs(vel[0]) < 1e-6 and closest < 0.5, (vel, closest)


def test_a_chair_at_a_wall_may_back_away_and_turn_clear_but_not_push_on() -> None:
    # A wall 3 cm ahead of the front edge (inside the 5 cm margin).
    front = CHAIR.length / 2 + 0.03
    wall = np.stack([np.full(401, front), np.linspace(-2, 2, 401)], axis=-1)
    assert limit_command([CHAIR.v_max, 0.0], wall).scale == 0.0  # on: stopped
    assert limit_command([-0.5, 0.0], wall).scale == 1.0  # back away: untouched
    assert limit_command([-0.5, 0.4], wall).scale == 1.0
    # Turning in place sweeps the front corners outwards to the corner radius: clear of a wall ahead
    # beyond it, blocked by one beside the chair.
    corner = math.hypot(CHAIR.length / 2, CHAIR.width / 2)
    ahead = np.stack([np.full(401, corner + 0.1), np.linspace(-2, 2, 401)], axis=-1)
    assert limit_command([0.0, CHAIR.w_max], ahead).scale == 1.0
    beside = np.stack([np.linspace(-2, 2, 401), np.full(401, CHAIR.width / 2 + 0.03)], axis=-1)
    assert limit_command([0.0, CHAIR.w_max], beside).scale < 1.0
    assert limit_command([0.0, 0.0], wall).scale == 1.0  # standing still is always allowed


def test_no_returns_or_unusable_beams_leave_the_command_alone() -> None:
    assert limit_command([1.0, 0.5], np.zeros((0, 2))).scale == 1.0
    assert limit_command([1.0, 0.5], [[np.inf, 0.0], [np.nan, 1.0]]).scale == 1.0


@pytest.mark.parametrize(("command", "message"), [([1.0], "finite"), ([np.nan, 0.0], "finite")])
def test_bad_commands_are_one_line_errors(command: list[float], message: str) -> None:
    with pytest.raises(InputError, match=message):
        limit_command(command, np.zeros((0, 2)))


def test_bad_parameters_are_one_line_errors() -> None:
    with pytest.raises(InputError, match="latency_s"):
        SafetyLayerParams(latency_s=-1.0)
    with pytest.raises(InputError, match="step_m"):
        SafetyLayerParams(step_m=0.0)


def test_the_vectorised_layer_equals_the_plain_python_reference() -> None:
    """The benchmark's peer is the oracle: the same four steps in floats, beam by beam."""
    rng = np.random.default_rng(5)
    cases = [((CHAIR.v_max, 0.2), room_scan()), ((0.0, CHAIR.w_max), room_scan(ahead_m=0.05))]
    for _ in range(60):
        cases.append((tuple(_random_command(rng)), rng.uniform(-2.5, 2.5, (rng.integers(1, 80), 2))))
    limited = 0
    for cmd, pts in cases:
        ours = limit_command(cmd, pts).scale
        ref = reference_scale(cmd, [tuple(p) for p in pts], chair=CHAIR, params=PARAMS)
        assert ours == pytest.approx(ref, abs=1e-12), (cmd, ours, ref)
        limited += ours < 1.0
    assert limited > 10  # the comparison covers the limiting branch, not only "untouched"


# --- the layer in the control step, the simulator and the log -----------------------------------


def _scan_of(points: np.ndarray) -> LaserScan:
    """A 360° scan (one beam per degree) whose returns are ``points`` (nearest per beam), else none."""
    n = 360
    ranges = np.full(n, np.inf)
    angles = np.arctan2(points[:, 1], points[:, 0])
    beams = np.round((angles + math.pi) / (2 * math.pi / n)).astype(int) % n
    np.minimum.at(ranges, beams, np.hypot(points[:, 0], points[:, 1]))
    return LaserScan(ranges=ranges, angle_min=-math.pi, angle_increment=2 * math.pi / n, range_min=0.05,
                     range_max=30.0)


def test_the_control_step_passes_commands_untouched_with_the_layer_off_and_limits_them_with_it_on() -> None:
    wall = _scan_of(room_scan(ahead_m=0.3))  # a wall 30 cm in front of the nose
    full = np.array([CHAIR.v_max, 0.0])
    off = ControlStep()
    assert off.limit(full, wall).scale == 1.0 and off.limit(full, None).scale == 1.0
    on = ControlStep(safety_layer=PARAMS, chair=CHAIR)
    limited = on.limit(full, wall)
    want = limit_command(full, wall.points(), chair=CHAIR, params=PARAMS)
    assert limited.scale == want.scale < 1.0
    np.testing.assert_array_equal(limited.command, want.command)
    held = on.limit(full, None)  # on, and no scan yet: nothing is known to be free
    assert held.scale == 0.0 and not held.command.any()
    np.testing.assert_array_equal(on.limit(-full, wall).command, -full)  # backing away is free


def test_tandem_sim_with_the_layer_on_records_it_in_the_header_and_each_tick(tmp_path) -> None:
    from tandem.chair_runtime.recording import read_session
    from tandem.chair_runtime.session import SessionConfig, run_session

    for layer in (False, True):
        out = tmp_path / f"{layer}.mcap"
        run_session(SessionConfig(laps=1, assist="none", subject=3, safety_layer=layer, max_lap_time_s=5.0),
                    out=out, progress=False)
        log = read_session(out)
        assert log.info.safety_layer is layer
        scales = log.haptics["limit_scale"]
        assert ((0.0 <= scales) & (scales <= 1.0)).all()
        if not layer:
            assert (scales == 1.0).all()
