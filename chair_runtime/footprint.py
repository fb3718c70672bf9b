"""The chair's body as the control layer sees it: its limits and its footprint on a map.

The footprint decides collisions in the simulator, clearance in the metrics and stopping room for a
safety check alike, so it lives here, below the simulator, once.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid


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


def to_map(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack(
        [pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]], -1
    )


def body_radius(body_points: np.ndarray) -> float:
    """The farthest footprint sample from the axle (m): the body's circumscribed radius."""
    return float(np.sqrt(np.einsum("ij,ij->i", body_points, body_points).max()))


def collides(grid: OccupancyGrid, body_points: np.ndarray, pose: np.ndarray, *, radius: float | None = None) -> bool:
    """True when any footprint sample lies in an obstacle cell or off the map.

    Fast accept first: when the distance field at the axle exceeds the body's circumscribed
    radius (plus a cell for the field's centre-to-centre convention), no sample can be inside.
    ``radius`` is ``body_radius(body_points)``, for a caller that checks one body often.
    """
    if radius is None:
        radius = body_radius(body_points)
    if grid.distance_at_xy(float(pose[0]), float(pose[1]), outside=0.0) > radius + 1.5 * grid.resolution:
        return False
    cr = grid.world_to_cell(to_map(body_points, pose))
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
    pose = as_pose(pose, "footprint_clearance: pose")
    res = grid.resolution
    if not grid.has_obstacles:
        return 0.0 if collides(grid, footprint_samples(params, 0.5 * res, interior=True), pose) else math.inf
    outline = footprint_samples(params, 0.25 * res, interior=False)
    ca, sa = math.cos(pose[2]), math.sin(pose[2])  # to_map, one coordinate at a time
    dx = pose[0] + ca * outline[:, 0] - sa * outline[:, 1] - grid.origin[0]
    dy = pose[1] + sa * outline[:, 0] + ca * outline[:, 1] - grid.origin[1]
    c, s = math.cos(grid.origin[2]), math.sin(grid.origin[2])
    u = (c * dx + s * dy) / res - 0.5  # cell-centre coordinates
    v = (-s * dx + c * dy) / res - 0.5
    d = ndimage.map_coordinates(grid.distance_field, [v, u], order=1, mode="nearest")
    clearance = max(0.0, float(d.min()) - 0.5 * res)
    # The outline is well clear: nothing can be inside. Only near contact check the interior.
    if clearance <= res and collides(grid, footprint_samples(params, 0.5 * res, interior=True), pose):
        return 0.0
    return clearance


def as_pose(pose: np.ndarray, what: str) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise InputError(f"{what} must be a finite (x, y, yaw), got {pose!r}")
    return pose
