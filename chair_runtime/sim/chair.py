"""The simulated ARTA chair: a mid-wheel-drive differential-drive base with a rectangular body.

Kinematics are integrated exactly along arcs; the body is checked against the occupancy grid at
sub-steps no longer than half a cell, so it cannot tunnel through a one-cell wall at any speed or
``dt``. A sub-step that would collide is not taken: the chair stops, as a real chair's bumper or
its user would stop it. Wheel odometry and the IMU are simulated from the true motion with noise,
so the localisation stack sees what it would see on the real chair.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from tandem.chair_runtime.chair_io import ChairReading
from tandem.chair_runtime.footprint import (
    ChairParams,
    as_pose,
    body_radius,
    collides,
    footprint_clearance,
    footprint_samples,
)
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid


def integrate_arc(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact differential-drive motion at constant (v, w) for dt.

    The chord of the arc has length v·dt·sinc(w·dt/2) and heading yaw + w·dt/2; written this way
    it has no singularity at w = 0 (np.sinc(x) = sin(πx)/(πx)). One pose per call, so in Python
    floats: the same operations as numpy's (``_sinc`` is ``np.sinc``'s formula).
    """
    x, y, yaw = pose
    half = 0.5 * w * dt
    chord = v * dt * _sinc(half / math.pi)
    heading = yaw + half
    return np.array([x + chord * math.cos(heading), y + chord * math.sin(heading), _wrap(yaw + w * dt)])


def _sinc(x: float) -> float:
    """np.sinc for one number, its operations: sin(πx)/(πx), with πx = 0 taken as the float epsilon."""
    y = math.pi * x
    if y == 0:
        y = sys.float_info.epsilon
    return math.sin(y) / y


def _wrap(a: float) -> float:
    """``common.se2.wrap_angle`` for one Python float (the same operations, no array: the 1 kHz step)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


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
        self.pose = as_pose(pose, "chair: pose").copy()
        self.velocity = np.zeros(2)
        self.odometry_pose = np.zeros(3)
        self.odometry_velocity = np.zeros(2)
        self.imu_yaw_rate = 0.0
        self.collisions = 0
        self.in_contact = False
        res = self.grid.resolution
        self._body = footprint_samples(self.params, 0.5 * res, interior=True)
        self._body_radius = body_radius(self._body)
        # Farthest footprint point from the axle: bounds how far any body point moves per turn.
        self._radius = math.hypot(0.5 * self.params.length, 0.5 * self.params.width)
        if collides(self.grid, self._body, self.pose):
            raise InputError(f"chair: start pose {self.pose.tolist()} is in collision")

    def state(self) -> ChairReading:
        return ChairReading(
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
        pose = as_pose(pose, "chair: teleport pose")
        if collides(self.grid, self._body, pose):
            raise InputError(f"chair: teleport pose {pose.tolist()} is in collision")
        self.pose = pose.copy()
        self.velocity[:] = 0.0
        self.in_contact = False

    def step(self, command: np.ndarray, dt: float) -> ChairReading:
        """Advance ``dt`` seconds under a normalised (linear, angular) command in [−1, 1]."""
        self.move(command, dt)
        return self.state()

    def move(self, command: np.ndarray, dt: float) -> None:
        """``step`` without making a reading (the lab takes one when someone asks for it)."""
        command = np.asarray(command, dtype=float)
        if command.shape != (2,) or not np.isfinite(command).all():
            raise InputError(f"chair: command must be a finite (linear, angular) pair, got {command!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise InputError(f"chair: dt must be > 0, got {dt}")
        p = self.params
        linear, angular = command.tolist()
        v_goal, w_goal = min(max(linear, -1.0), 1.0) * p.v_max, min(max(angular, -1.0), 1.0) * p.w_max
        # Sub-steps: no body point may move more than half a cell in one (speeds only approach
        # the goal, so the larger of now and goal bounds them over the whole step).
        v_bound = max(abs(self.velocity[0]), abs(v_goal))
        w_bound = max(abs(self.velocity[1]), abs(w_goal))
        reach = (v_bound + w_bound * self._radius) * dt
        n = max(1, math.ceil(reach / (0.5 * self.grid.resolution)))
        h = dt / n
        # Wheel-speed errors: a fixed scale error (drift) and fresh noise each tick.
        scale = (1.0 + np.asarray(p.wheel_scale_error) + p.wheel_noise * self.rng.standard_normal(2)).tolist()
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
        if collides(self.grid, self._body, candidate, radius=self._body_radius):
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

    def _odometry_substep(self, v: float, w: float, h: float, scale: list[float]) -> tuple[float, float]:
        """Integrate the odometry pose from scaled wheel speeds; returns the measured (v, w)."""
        p = self.params
        left, right = (v - 0.5 * p.track * w) * scale[0], (v + 0.5 * p.track * w) * scale[1]  # wheels, m/s
        v_o, w_o = 0.5 * (left + right), (right - left) / p.track
        self.odometry_pose = integrate_arc(self.odometry_pose, v_o, w_o, h)
        return v_o, w_o
