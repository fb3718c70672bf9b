"""Laser odometry: incremental point-to-line ICP against a keyframe, giving odom → base_link.

Each combined 360° scan (base_link) is registered to the last keyframe scan. Unknown: x = (tx, ty,
θ), the current base pose in the keyframe's frame, so a current point p maps to q = R(θ)p + t.
Each q is paired with its nearest keyframe point m (cKDTree), whose normal n comes from a PCA of
its neighbours; the residual is the point-to-line distance e = nᵀ(q − m). Gauss–Newton on

    Σ ρ(eᵢ)/σ² + (x − x̂)ᵀ Λ (x − x̂),        ∂e/∂x = [n_x, n_y, nᵀ(q − t)⊥],  (a, b)⊥ = (−b, a)

with Huber weights ρ and a weak prior x̂ (IMU yaw rate × dt for the rotation, the previous
velocity × dt for the translation; Λ from ``prior_sigma_*``) that also keeps a corridor's
unobservable direction finite. The covariance is the inverse Hessian with σ² re-estimated from
the final residuals (floored at ``range_sigma``): the uncertainty of this registration, rotated
into odom; drift accumulated over past keyframes is not included.

A new keyframe is taken once the pose has moved ``keyframe_distance`` or turned
``keyframe_angle`` from the current one: matching scan-to-keyframe rather than scan-to-scan stops
a standing chair's odometry from random-walking.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.spatial import cKDTree

from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError
from tandem.common.se2 import between, compose, wrap_angle


@dataclass(frozen=True)
class ScanMatcherParams:
    max_iterations: int = 30
    max_correspondence_dist: float = 0.3  # m: farther pairs are not the same surface
    normal_neighbours: int = 5  # points in each normal's PCA (the point itself included)
    normal_radius: float = 0.3  # m: neighbours farther than this make the normal invalid
    max_flatness: float = 0.1  # smallest / largest PCA eigenvalue: above this it is no line
    huber_delta: float = 0.05  # m
    range_sigma: float = 0.01  # m: floor of the residual σ (the lasers' noise)
    prior_sigma_xy: float = 0.2  # m: trust in the constant-velocity translation guess
    prior_sigma_yaw: float = 0.05  # rad: trust in the integrated IMU yaw
    tolerance: float = 1e-5  # m and rad: Gauss–Newton step below which it has converged
    keyframe_distance: float = 0.25  # m
    keyframe_angle: float = 0.17  # rad (≈ 10°)
    min_points: int = 20  # valid beams / usable keyframe lines needed to match at all

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"scan matcher params: {f.name} must be > 0, got {value}")
        if self.normal_neighbours < 3:
            raise InputError(f"scan matcher params: normal_neighbours must be ≥ 3, got {self.normal_neighbours}")


# -- registration ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Reference:
    """A keyframe: its points, a kd-tree over them, and per-point line normals (``usable`` mask)."""

    points: np.ndarray  # (k, 2)
    normals: np.ndarray  # (k, 2) unit
    usable: np.ndarray  # (k,) bool: the neighbourhood is a line
    tree: cKDTree

    @classmethod
    def from_points(cls, points: np.ndarray, params: ScanMatcherParams) -> Reference:
        tree = cKDTree(points)
        k = min(params.normal_neighbours, points.shape[0])
        dist, nn = tree.query(points, k=k, distance_upper_bound=params.normal_radius)
        complete = np.isfinite(dist).all(axis=1)
        nbr = points[np.where(complete[:, None], nn, np.arange(points.shape[0])[:, None])]  # (k, n, 2)
        d = nbr - nbr.mean(axis=1, keepdims=True)
        cxx, cyy, cxy = (d[..., 0] ** 2).mean(1), (d[..., 1] ** 2).mean(1), (d[..., 0] * d[..., 1]).mean(1)
        # 2×2 symmetric eigen-decomposition in closed form: the line's direction is the major axis.
        half_gap = np.hypot((cxx - cyy) / 2.0, cxy)
        mid = (cxx + cyy) / 2.0
        phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
        normals = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
        usable = complete & (mid - half_gap <= params.max_flatness * (mid + half_gap)) & (mid > 0)
        return cls(points=points, normals=normals, usable=usable, tree=tree)


@dataclass(frozen=True)
class Registration:
    pose: np.ndarray  # (3,) current scan frame in the reference frame
    covariance: np.ndarray  # (3, 3)
    n_pairs: int
    iterations: int


def register(
    reference: Reference,
    points: np.ndarray,
    prior: np.ndarray,
    params: ScanMatcherParams,
) -> Registration:
    """Point-to-line ICP of ``points`` onto ``reference``, starting at and regularised by ``prior``."""
    prior_info = np.diag([params.prior_sigma_xy**-2, params.prior_sigma_xy**-2, params.prior_sigma_yaw**-2])
    inv_var = params.range_sigma**-2
    x = np.asarray(prior, dtype=float).copy()
    n_pairs, iterations = 0, 0
    for iterations in range(1, params.max_iterations + 1):
        J, e, w = _linearise(reference, points, x, params)
        n_pairs = e.size
        r_prior = x - prior
        r_prior[2] = wrap_angle(r_prior[2])
        H = inv_var * (J.T * w) @ J + prior_info
        g = inv_var * (J.T * w) @ e + prior_info @ r_prior
        step = -np.linalg.solve(H, g)
        x = x + step
        x[2] = wrap_angle(x[2])
        if np.abs(step).max() < params.tolerance:
            break
    J, e, w = _linearise(reference, points, x, params)
    n_pairs = e.size
    dof = max(n_pairs - 3, 1)
    sigma2 = max(float(w @ e**2) / dof, params.range_sigma**2)
    covariance = np.linalg.inv((J.T * w) @ J / sigma2 + prior_info)
    return Registration(pose=x, covariance=(covariance + covariance.T) / 2, n_pairs=n_pairs, iterations=iterations)


def _linearise(
    reference: Reference, points: np.ndarray, x: np.ndarray, params: ScanMatcherParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Jacobian (k, 3), point-to-line residuals (k,) and Huber weights (k,) of the kept pairs."""
    c, s = np.cos(x[2]), np.sin(x[2])
    q = points @ np.array([[c, s], [-s, c]]) + x[:2]
    dist, j = reference.tree.query(q, distance_upper_bound=params.max_correspondence_dist)
    paired = np.isfinite(dist)
    paired[paired] = reference.usable[j[paired]]
    q, j = q[paired], j[paired]
    n = reference.normals[j]
    e = np.einsum("ij,ij->i", n, q - reference.points[j])
    lever = q - x[:2]  # R·p, whose derivative in θ is its perpendicular
    J = np.column_stack([n, n[:, 1] * lever[:, 0] - n[:, 0] * lever[:, 1]])
    abs_e = np.abs(e)
    w = np.where(abs_e <= params.huber_delta, 1.0, params.huber_delta / np.maximum(abs_e, 1e-12))
    return J, e, w


# -- the odometry ---------------------------------------------------------------------------------
class ScanMatcher:
    """odom → base_link from successive combined scans (the first scan defines odom)."""

    def __init__(self, params: ScanMatcherParams | None = None) -> None:
        self.params = params or ScanMatcherParams()
        self._pose = np.zeros(3)
        self._velocity = np.zeros(3)  # (vx, vy, ω) in the base frame, from the last two poses
        self._keyframe: Reference | None = None
        self._keyframe_pose = np.zeros(3)

    @property
    def pose(self) -> np.ndarray:
        return self._pose.copy()

    def update(self, scan: LaserScan, *, dt: float, imu_yaw_rate: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Register ``scan`` (``dt`` s after the previous one); returns (odom pose, 3×3 covariance)."""
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"scan matcher: dt must be a finite number > 0 s, got {dt}")
        if imu_yaw_rate is not None and not np.isfinite(imu_yaw_rate):
            raise InputError(f"scan matcher: imu_yaw_rate must be finite, got {imu_yaw_rate}")
        p = self.params
        points = scan.points()
        if self._keyframe is None:
            if points.shape[0] >= p.min_points:
                self._keyframe = Reference.from_points(points, p)
                self._keyframe_pose = self._pose.copy()
            return self.pose, np.zeros((3, 3))

        yaw_step = (imu_yaw_rate if imu_yaw_rate is not None else self._velocity[2]) * dt
        predicted = compose(self._pose, np.array([self._velocity[0] * dt, self._velocity[1] * dt, yaw_step]))
        prior = between(self._keyframe_pose, predicted)
        if points.shape[0] < p.min_points or np.count_nonzero(self._keyframe.usable) < p.min_points:
            # Nothing to match: dead-reckon on the prior and say how little that is worth.
            relative = prior
            covariance = np.diag([p.prior_sigma_xy**2, p.prior_sigma_xy**2, p.prior_sigma_yaw**2])
        else:
            reg = register(self._keyframe, points, prior, p)
            relative, covariance = reg.pose, reg.covariance
        new_pose = compose(self._keyframe_pose, relative)
        self._velocity = between(self._pose, new_pose) / dt
        self._pose = new_pose

        c, s = np.cos(self._keyframe_pose[2]), np.sin(self._keyframe_pose[2])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        covariance = rot @ covariance @ rot.T
        moved = np.hypot(relative[0], relative[1]) > p.keyframe_distance or abs(relative[2]) > p.keyframe_angle
        if (moved or np.count_nonzero(self._keyframe.usable) < p.min_points) and points.shape[0] >= p.min_points:
            self._keyframe = Reference.from_points(points, p)
            self._keyframe_pose = new_pose.copy()
        return self.pose, covariance
