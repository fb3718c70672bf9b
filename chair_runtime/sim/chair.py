"""The simulated ARTA chair: a mid-wheel-drive differential-drive base with a rectangular body.

Kinematics are integrated exactly along arcs; the body is checked against the occupancy grid at
sub-steps no longer than half a cell, so it cannot tunnel through a one-cell wall at any speed or
``dt``. A sub-step that would collide is not taken: the chair stops, as a real chair's bumper or
its user would stop it. Wheel odometry and the IMU are simulated from the true motion with noise,
so the localisation stack sees what it would see on the real chair.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from common.errors import InputError
from map_tools.grid import OccupancyGrid


@dataclass(frozen=True)
class ChairParams:
    """Limits and noise of the chair. Defaults suit an indoor powered chair (ARTA-like)."""

    v_max: float = 1.0  # m/s at full forward stick
    w_max: float = 1.0  # rad/s at full side stick
    a_max: float = 1.0  # m/s²
    alpha_max: float = 2.0  # rad/s²
    length: float = 1.1  # m, footprint along x, centred on the mid-wheel axle
    width: float = 0.65  # m, footprint along y
    track: float = 0.55  # m, distance between the drive wheels (for odometry noise)
    wheel_noise: float = 0.02  # relative σ of each measured wheel speed, per tick
    wheel_scale_error: tuple[float, float] = (0.0, 0.0)  # fixed (left, right) scale errors: drift
    imu_noise: float = 0.005  # σ of the IMU yaw rate, rad/s
    imu_bias: float = 0.001  # constant IMU yaw-rate bias, rad/s
    contact_release: float = 0.05  # m of clearance that ends a contact episode

    def __post_init__(self) -> None:
        for name in ("v_max", "w_max", "a_max", "alpha_max", "length", "width", "track"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"chair params: {name} must be > 0, got {value}")
        for name in ("wheel_noise", "imu_noise", "contact_release"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InputError(f"chair params: {name} must be ≥ 0, got {value}")


@dataclass(frozen=True)
class ChairState:
    """What the chair reports after a step. ``odometry_pose`` is in the odom frame (ROS: it
    starts at (0, 0, 0) where the chair started)."""

    stamp: float
    pose: np.ndarray  # (x, y, yaw), map frame, ground truth
    velocity: np.ndarray  # (v, w), true
    odometry_pose: np.ndarray
    odometry_velocity: np.ndarray  # (v, w) from the noisy wheel speeds
    imu_yaw_rate: float
    collisions: int
    in_contact: bool


def integrate_arc(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact differential-drive motion at constant (v, w) for dt.

    The chord of the arc has length v·dt·sinc(w·dt/2) and heading yaw + w·dt/2; written this way
    it has no singularity at w = 0 (np.sinc(x) = sin(πx)/(πx)).
    """
    x, y, yaw = pose
    half = 0.5 * w * dt
    chord = v * dt * np.sinc(half / np.pi)
    heading = yaw + half
    return np.array([x + chord * np.cos(heading), y + chord * np.sin(heading), wrap_angle(yaw + w * dt)])


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) wrapped to [−π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@functools.lru_cache(maxsize=32)
def footprint_samples(params: ChairParams, spacing: float, *, interior: bool) -> np.ndarray:
    """(k, 2) body-frame points on the footprint rectangle, at most ``spacing`` apart.

    With ``interior`` the whole rectangle is sampled on a lattice (a collision test that holds
    even for a pose dropped into clutter); otherwise only its outline (for clearance).
    """
    hl, hw = 0.5 * params.length, 0.5 * params.width
    xs = np.linspace(-hl, hl, max(2, math.ceil(params.length / spacing) + 1))
    ys = np.linspace(-hw, hw, max(2, math.ceil(params.width / spacing) + 1))
    if interior:
        gx, gy = np.meshgrid(xs, ys)
        out = np.stack([gx.ravel(), gy.ravel()], axis=-1)
        out.setflags(write=False)  # cached: shared by every caller
        return out
    edges = [
        np.stack([xs, np.full_like(xs, -hw)], -1),
        np.stack([xs, np.full_like(xs, hw)], -1),
        np.stack([np.full_like(ys, -hl), ys], -1),
        np.stack([np.full_like(ys, hl), ys], -1),
    ]
    out = np.concatenate(edges)
    out.setflags(write=False)  # cached: shared by every caller
    return out


def _to_map(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack(
        [pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]], -1
    )


def _collides(grid: OccupancyGrid, body_points: np.ndarray, pose: np.ndarray) -> bool:
    """True when any footprint sample lies in an obstacle cell or off the map.

    Fast accept first: when the distance field at the axle exceeds the body's circumscribed
    radius (plus a cell for the field's centre-to-centre convention), no sample can be inside.
    """
    radius = float(np.sqrt(np.einsum("ij,ij->i", body_points, body_points).max()))
    if float(grid.distance_at(np.asarray(pose[:2]), outside=0.0)) > radius + 1.5 * grid.resolution:
        return False
    cr = grid.world_to_cell(_to_map(body_points, pose))
    inside = grid.in_bounds(cr)
    if not inside.all():
        return True  # the simulated world ends at the map edge
    return bool(grid.occupied[cr[:, 1], cr[:, 0]].any())


def footprint_clearance(grid: OccupancyGrid, pose: np.ndarray, params: ChairParams | None = None) -> float:
    """Distance (m) from the chair's footprint to the nearest obstacle; 0 when touching.

    The outline is sampled at a quarter cell and the distance field (centre to centre) is
    interpolated bilinearly, minus half a cell: this gives the distance to the obstacle cells'
    faces exactly for a face parallel to an axis, and within a fraction of a cell otherwise.
    """
    params = params or ChairParams()
    pose = _as_pose(pose, "footprint_clearance: pose")
    res = grid.resolution
    if not grid.occupied.any():
        return 0.0 if _collides(grid, footprint_samples(params, 0.5 * res, interior=True), pose) else math.inf
    pts = _to_map(footprint_samples(params, 0.25 * res, interior=False), pose)
    x0, y0, yaw0 = grid.origin
    c, s = math.cos(yaw0), math.sin(yaw0)
    u = (c * (pts[:, 0] - x0) + s * (pts[:, 1] - y0)) / res - 0.5  # cell-centre coordinates
    v = (-s * (pts[:, 0] - x0) + c * (pts[:, 1] - y0)) / res - 0.5
    d = ndimage.map_coordinates(grid.distance_field, [v, u], order=1, mode="nearest")
    clearance = max(0.0, float(d.min()) - 0.5 * res)
    # The outline is well clear: nothing can be inside. Only near contact check the interior.
    if clearance <= res and _collides(grid, footprint_samples(params, 0.5 * res, interior=True), pose):
        return 0.0
    return clearance


def _as_pose(pose: np.ndarray, what: str) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise InputError(f"{what} must be a finite (x, y, yaw), got {pose!r}")
    return pose


def _ramp(current: float, target: float, limit: float) -> float:
    return current + min(max(target - current, -limit), limit)


class SimulatedChair:
    """Differential-drive chair on a map: ``step`` it with normalised (linear, angular) commands.

    Pure apart from its own state: all randomness comes from ``rng``. A contact episode starts
    at the first blocked sub-step and ends once the footprint is ``params.contact_release``
    clear of obstacles again, so pushing into (or sliding along) a wall counts once.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        params: ChairParams | None = None,
        *,
        pose: np.ndarray,
        rng: np.random.Generator,
        stamp: float = 0.0,
    ) -> None:
        self.grid = grid
        self.params = params or ChairParams()
        self.rng = rng
        self.stamp = float(stamp)
        self.pose = _as_pose(pose, "chair: pose").copy()
        self.velocity = np.zeros(2)
        self.odometry_pose = np.zeros(3)
        self.odometry_velocity = np.zeros(2)
        self.imu_yaw_rate = 0.0
        self.collisions = 0
        self.in_contact = False
        res = self.grid.resolution
        self._body = footprint_samples(self.params, 0.5 * res, interior=True)
        # Farthest footprint point from the axle: bounds how far any body point moves per turn.
        self._radius = math.hypot(0.5 * self.params.length, 0.5 * self.params.width)
        if _collides(self.grid, self._body, self.pose):
            raise InputError(f"chair: start pose {self.pose.tolist()} is in collision")

    def state(self) -> ChairState:
        return ChairState(
            stamp=self.stamp,
            pose=self.pose.copy(),
            velocity=self.velocity.copy(),
            odometry_pose=self.odometry_pose.copy(),
            odometry_velocity=self.odometry_velocity.copy(),
            imu_yaw_rate=self.imu_yaw_rate,
            collisions=self.collisions,
            in_contact=self.in_contact,
        )

    def teleport(self, pose: np.ndarray) -> None:
        """Move the chair without its sensors noticing (a kidnapped-robot test): odometry and
        IMU see no motion. The target must be free."""
        pose = _as_pose(pose, "chair: teleport pose")
        if _collides(self.grid, self._body, pose):
            raise InputError(f"chair: teleport pose {pose.tolist()} is in collision")
        self.pose = pose.copy()
        self.velocity[:] = 0.0
        self.in_contact = False

    def step(self, command: np.ndarray, dt: float) -> ChairState:
        """Advance ``dt`` seconds under a normalised (linear, angular) command in [−1, 1]."""
        command = np.asarray(command, dtype=float)
        if command.shape != (2,) or not np.isfinite(command).all():
            raise InputError(f"chair: command must be a finite (linear, angular) pair, got {command!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise InputError(f"chair: dt must be > 0, got {dt}")
        p = self.params
        command = np.clip(command, -1.0, 1.0)
        v_goal, w_goal = command[0] * p.v_max, command[1] * p.w_max
        # Sub-steps: no body point may move more than half a cell in one (speeds only approach
        # the goal, so the larger of now and goal bounds them over the whole step).
        v_bound = max(abs(self.velocity[0]), abs(v_goal))
        w_bound = max(abs(self.velocity[1]), abs(w_goal))
        reach = (v_bound + w_bound * self._radius) * dt
        n = max(1, math.ceil(reach / (0.5 * self.grid.resolution)))
        h = dt / n
        # Wheel-speed errors: a fixed scale error (drift) and fresh noise each tick.
        scale = 1.0 + np.asarray(p.wheel_scale_error) + p.wheel_noise * self.rng.standard_normal(2)
        odo_v = odo_w = 0.0
        for _ in range(n):
            v_o, w_o = self._odometry_substep(*self._substep(v_goal, w_goal, h), h, scale)
            odo_v += v_o / n
            odo_w += w_o / n
        self.stamp += dt
        self.odometry_velocity = np.array([odo_v, odo_w])
        self.imu_yaw_rate = float(
            self.velocity[1] + p.imu_bias + p.imu_noise * self.rng.standard_normal()
        )
        return self.state()

    def _substep(self, v_goal: float, w_goal: float, h: float) -> tuple[float, float]:
        """Move one sub-step if the body stays clear; returns the mean (v, w) actually driven."""
        p = self.params
        v0, w0 = self.velocity
        v = _ramp(v0, v_goal, p.a_max * h)
        w = _ramp(w0, w_goal, p.alpha_max * h)
        if v == 0.0 and w == 0.0 and v0 == 0.0 and w0 == 0.0:
            return 0.0, 0.0
        # Mean velocity over the sub-step: exact for a straight ramp, second order otherwise.
        v_mean, w_mean = 0.5 * (v0 + v), 0.5 * (w0 + w)
        candidate = integrate_arc(self.pose, v_mean, w_mean, h)
        if _collides(self.grid, self._body, candidate):
            if not self.in_contact:
                self.collisions += 1  # one per contact episode, not per tick
            self.in_contact = True
            self.velocity[:] = 0.0
            return 0.0, 0.0
        self.pose = candidate
        self.velocity[:] = (v, w)
        if self.in_contact:
            self.in_contact = footprint_clearance(self.grid, self.pose, p) < p.contact_release
        return v_mean, w_mean

    def _odometry_substep(self, v: float, w: float, h: float, scale: np.ndarray) -> tuple[float, float]:
        """Integrate the odometry pose from scaled wheel speeds; returns the measured (v, w)."""
        p = self.params
        wheels = np.array([v - 0.5 * p.track * w, v + 0.5 * p.track * w])  # (left, right) m/s
        left, right = wheels * scale
        v_o, w_o = 0.5 * (left + right), (right - left) / p.track
        self.odometry_pose = integrate_arc(self.odometry_pose, v_o, w_o, h)
        return v_o, w_o
