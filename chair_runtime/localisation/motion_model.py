"""Differential-drive odometry motion model (Probabilistic Robotics, sample_motion_model_odometry).

The odometry step between two odom poses is split into rot1 (turn towards the direction of
travel), trans (drive) and rot2 (final turn). Each part gets zero-mean Gaussian noise whose
standard deviation is, as in nav2_amcl's ``DifferentialMotionModel``, the **square root** of

    σ²_rot1  = α1·rot1² + α2·trans²
    σ²_trans = α3·trans² + α4·rot1² + α4·rot2²
    σ²_rot2  = α1·rot2² + α2·trans²

(ROS 1 amcl's "diff" model uses the bracket itself as σ, which under-spreads small motions.)
The rotations entering the noise are folded to the nearest of 0 and π, so driving backwards is
as noisy as driving forwards. Every particle is sampled at once.
"""

from __future__ import annotations

import numpy as np

from tandem.common.se2 import wrap_angle

#: Below this translation (m) the bearing of travel is meaningless (in-place rotation): rot1 = 0.
MIN_TRANS_FOR_BEARING = 0.01


def odometry_deltas(odom_prev: np.ndarray, odom_now: np.ndarray) -> tuple[float, float, float]:
    """(rot1, trans, rot2) taking ``odom_prev`` to ``odom_now`` (both (x, y, yaw) in odom)."""
    dx, dy = float(odom_now[0] - odom_prev[0]), float(odom_now[1] - odom_prev[1])
    dyaw = float(wrap_angle(odom_now[2] - odom_prev[2]))
    trans = float(np.hypot(dx, dy))
    rot1 = 0.0 if trans < MIN_TRANS_FOR_BEARING else float(wrap_angle(np.arctan2(dy, dx) - odom_prev[2]))
    rot2 = float(wrap_angle(dyaw - rot1))
    return rot1, trans, rot2


def _fold_to_forward(rot: float) -> float:
    """|rot| measured from the nearer of forward (0) and backward (π)."""
    return min(abs(float(wrap_angle(rot))), abs(float(wrap_angle(rot - np.pi))))


def noise_std(
    rot1: float, trans: float, rot2: float, alphas: tuple[float, float, float, float]
) -> tuple[float, float, float]:
    """nav2's σ for (rot1, trans, rot2): the square root of the variance expression."""
    a1, a2, a3, a4 = alphas
    r1, r2 = _fold_to_forward(rot1), _fold_to_forward(rot2)
    return (
        float(np.sqrt(a1 * r1**2 + a2 * trans**2)),
        float(np.sqrt(a3 * trans**2 + a4 * r1**2 + a4 * r2**2)),
        float(np.sqrt(a1 * r2**2 + a2 * trans**2)),
    )


def sample_diff_drive(
    particles: np.ndarray,
    odom_prev: np.ndarray,
    odom_now: np.ndarray,
    *,
    alphas: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> np.ndarray:
    """Move every (x, y, yaw) particle by a noisy copy of the odometry step; returns a new array."""
    rot1, trans, rot2 = odometry_deltas(odom_prev, odom_now)
    s_rot1, s_trans, s_rot2 = noise_std(rot1, trans, rot2, alphas)
    n = particles.shape[0]
    rot1_hat = rot1 - s_rot1 * rng.standard_normal(n)
    trans_hat = trans - s_trans * rng.standard_normal(n)
    rot2_hat = rot2 - s_rot2 * rng.standard_normal(n)
    heading = particles[:, 2] + rot1_hat
    out = np.empty_like(particles, dtype=float)
    out[:, 0] = particles[:, 0] + trans_hat * np.cos(heading)
    out[:, 1] = particles[:, 1] + trans_hat * np.sin(heading)
    out[:, 2] = wrap_angle(heading + rot2_hat)
    return out
