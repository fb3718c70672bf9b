"""Poses in the plane, (x, y, yaw): the rigid-body algebra every layer shares.

One place for it: the simulator's lasers, the scan matcher, AMCL's twins and the session's
truth all compose the same way, and an angle is wrapped the same way everywhere.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles folded into [−π, π)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b: pose b (3,) — or each of poses (n, 3) — expressed in a's frame, taken to a's parent frame."""
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.stack([a[0] + c * b[..., 0] - s * b[..., 1], a[1] + s * b[..., 0] + c * b[..., 1],
                     wrap_angle(a[2] + b[..., 2])], axis=-1)


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a⁻¹ ⊕ b: pose b in a's frame."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])


def invert(pose: np.ndarray) -> np.ndarray:
    """T⁻¹ of an SE(2) pose, so that compose(T, invert(T)) = identity."""
    return between(np.asarray(pose, dtype=float), np.zeros(3))
