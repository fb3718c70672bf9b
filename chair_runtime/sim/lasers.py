"""Simulated lasers: the ARTA chair's three (two Hokuyo URG-04LX-UG01 in front, a SICK LMS-200
behind), and a TurtleBot3's LDS-01 for maps made for that robot (``sim.robots``).

Beam i of a laser points at ``angle_min + i · (angle_max − angle_min) / (n − 1)`` in its own
frame: n beams span [angle_min, angle_max] inclusive. (Spacing by (max − min) / n, as one
popular Python simulator does, shrinks the fan by one beam.) For the URG this gives 4.178 / 682
= 6.1261 mrad, 0.16 % below the 2π/1024 = 6.1359 mrad the datasheet quotes; the driver's
angle_min / angle_max are rounded, and the rule above keeps the stated end angles exact.

Ranges follow REP-117: ``+inf`` for no return within range_max, ``-inf`` below range_min.
Noise is Gaussian with σ(r) = max(σ_abs, σ_rel · r), taking the datasheet's ± accuracy as 1 σ.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.raycast import march_rays
from tandem.common.errors import InputError
from tandem.common.se2 import compose
from tandem.map_tools.grid import OccupancyGrid


@dataclass(frozen=True)
class LaserSpec:
    """A laser model's beam geometry, range window, rate and noise."""

    name: str
    angle_min: float  # rad, first beam, laser frame
    angle_max: float  # rad, last beam
    n_beams: int
    range_min: float  # m
    range_max: float  # m
    rate_hz: float
    noise_abs: float  # m, σ floor
    noise_rel: float = 0.0  # σ as a fraction of range

    def __post_init__(self) -> None:
        if self.n_beams < 2 or not self.angle_max > self.angle_min:
            raise InputError(f"laser spec {self.name}: need n_beams ≥ 2 and angle_max > angle_min")
        if not 0 <= self.range_min < self.range_max:
            raise InputError(f"laser spec {self.name}: need 0 ≤ range_min < range_max")

    @property
    def angle_increment(self) -> float:
        return (self.angle_max - self.angle_min) / (self.n_beams - 1)

    @functools.cached_property
    def angles(self) -> np.ndarray:
        angles = self.angle_min + np.arange(self.n_beams) * self.angle_increment
        angles.setflags(write=False)  # computed once per spec (frozen), shared by every scan
        return angles

    def sigma(self, ranges: np.ndarray) -> np.ndarray:
        """Range noise σ (m) at each true range."""
        return np.maximum(self.noise_abs, self.noise_rel * np.asarray(ranges))


# Hokuyo URG-04LX-UG01: 240°, 683 steps, 20–5600 mm, 100 ms/scan; ±30 mm to 1 m, ±3 % 1–4 m.
URG_04LX = LaserSpec("URG-04LX-UG01", -2.086, 2.092, 683, 0.02, 5.6, 10.0, 0.03, 0.03)
# SICK LMS-200: 180°; 181 beams at 1° (75 Hz) or 361 at 0.5° (interlaced, 37.5 Hz); 8.18 m in
# mm mode; ~10 mm typical noise.
LMS200_1DEG = LaserSpec("LMS-200", -math.pi / 2, math.pi / 2, 181, 0.01, 8.18, 75.0, 0.01)
LMS200_HALF_DEG = LaserSpec("LMS-200", -math.pi / 2, math.pi / 2, 361, 0.01, 8.18, 37.5, 0.01)
# ROBOTIS LDS-01 (TurtleBot3): 360° at 1°, 120–3500 mm, 5 Hz; ±15 mm to 0.5 m, ±5 % 0.5–3.5 m.
LDS_01 = LaserSpec("LDS-01", 0.0, math.radians(359.0), 360, 0.12, 3.5, 5.0, 0.015, 0.05)


@dataclass(frozen=True)
class LaserMount:
    """Where a laser sits: its TF frame name and pose (x, y, yaw) in base_link."""

    frame: str
    pose: tuple[float, float, float]


@dataclass(frozen=True)
class SimulatedLaser:
    """Ray-cast scans of the map from a laser of model ``spec`` mounted on the chair."""

    spec: LaserSpec
    mount: LaserMount

    def scan(
        self, grid: OccupancyGrid, chair_pose: np.ndarray, stamp: float, rng: np.random.Generator | None
    ) -> LaserScan:
        """One scan in the laser's frame with the chair at ``chair_pose``; ``rng=None`` is noiseless."""
        return scan_lasers([self], grid, [chair_pose], [stamp], rng)[0]


def scan_lasers(
    lasers: Sequence[SimulatedLaser],
    grid: OccupancyGrid,
    chair_poses: Sequence[np.ndarray],
    stamps: Sequence[float],
    rng: np.random.Generator | None,
) -> list[LaserScan]:
    """Scans of several lasers, each from its own chair pose and time, in ONE ray-casting call.

    Casting all beams together costs little more than casting one laser's, so unsynchronised
    lasers (each scanning at its own moment along the chair's path) are simulated at the price of
    one. Rays are marched to the farthest range_max; each laser then applies its own window.
    """
    origins, angles = [], []
    for laser, pose in zip(lasers, chair_poses, strict=True):
        at = compose(np.asarray(pose, dtype=float), np.asarray(laser.mount.pose, dtype=float))
        origins.append(np.broadcast_to(at[:2], (laser.spec.n_beams, 2)))
        angles.append(laser.spec.angles + at[2])
    far = max(laser.spec.range_max for laser in lasers)
    all_ranges = march_rays(grid, np.concatenate(origins), np.concatenate(angles), far)
    scans, start = [], 0
    for laser, stamp in zip(lasers, stamps, strict=True):
        spec = laser.spec
        ranges = all_ranges[start : start + spec.n_beams].copy()
        start += spec.n_beams
        hit = np.isfinite(ranges)
        if rng is not None:
            ranges[hit] += spec.sigma(ranges[hit]) * rng.standard_normal(np.count_nonzero(hit))
        ranges[ranges >= spec.range_max] = np.inf  # REP-117: no return within range
        ranges[ranges < spec.range_min] = -np.inf  # REP-117: too close to measure
        scans.append(
            LaserScan(
                ranges=ranges,
                angle_min=spec.angle_min,
                angle_increment=spec.angle_increment,
                range_min=spec.range_min,
                range_max=spec.range_max,
                stamp=float(stamp),
                frame=laser.mount.frame,
            )
        )
    return scans


@dataclass(frozen=True)
class ChairLaserRig:
    """All lasers on a chair."""

    lasers: tuple[SimulatedLaser, ...]

    def poses_by_frame(self) -> dict[str, tuple[float, float, float]]:
        """frame → base_link pose: what ``LaserCombiner`` takes."""
        return {laser.mount.frame: laser.mount.pose for laser in self.lasers}

    @property
    def n_beams(self) -> int:
        return sum(laser.spec.n_beams for laser in self.lasers)

    @property
    def scan_period(self) -> float:
        """Seconds between combined scans: the slowest laser's period (a faster one's scans would
        be superseded before the next combination anyway)."""
        return 1.0 / min(laser.spec.rate_hz for laser in self.lasers)

    @property
    def range_noise(self) -> tuple[float, float]:
        """(σ floor m, σ fraction of range) of the noisiest laser: what ``LaserCombiner`` takes."""
        return (max(laser.spec.noise_abs for laser in self.lasers), max(laser.spec.noise_rel for laser in self.lasers))


# ARTA: URGs at the front corners of the 1.1 m × 0.65 m footprint, turned 45° outward so their
# 240° fans overlap ahead and cover the sides; the LMS-200 (0.5° mode) at the back facing back.
# 683 + 683 + 361 = 1727 beams per round.
ARTA_RIG = ChairLaserRig(
    (
        SimulatedLaser(URG_04LX, LaserMount("laser_front_left", (0.50, 0.28, math.pi / 4))),
        SimulatedLaser(URG_04LX, LaserMount("laser_front_right", (0.50, -0.28, -math.pi / 4))),
        SimulatedLaser(LMS200_HALF_DEG, LaserMount("laser_back", (-0.50, 0.0, math.pi))),
    )
)

# TurtleBot3 Burger: the LDS-01 on top, 32 mm behind the wheel axle (base_scan in its URDF).
TURTLEBOT3_RIG = ChairLaserRig((SimulatedLaser(LDS_01, LaserMount("base_scan", (-0.032, 0.0, 0.0))),))
