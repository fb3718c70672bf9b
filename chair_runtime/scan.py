"""Laser scans as the chair sees them (the shape of ``sensor_msgs/LaserScan``).

Ranges keep REP-117 meaning: ``+inf`` no return within range, ``-inf`` closer than range_min,
NaN an invalid reading. ``cleaned_ranges`` maps them to finite values the same way everywhere
(fit time and run time alike).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LaserScan:
    """One scan; beam i points at ``angle_min + i * angle_increment`` in ``frame``."""

    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    stamp: float = 0.0
    frame: str = "base_link"

    @property
    def n_beams(self) -> int:
        return int(self.ranges.shape[0])

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.n_beams - 1) * self.angle_increment

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + np.arange(self.n_beams) * self.angle_increment

    def cleaned_ranges(self) -> np.ndarray:
        """REP-117 cleaning: +inf and NaN → range_max, −inf → range_min, then clip."""
        return clean_ranges(self.ranges, self.range_min, self.range_max)

    def valid_mask(self) -> np.ndarray:
        """Beams with a real return: finite and within [range_min, range_max)."""
        r = self.ranges
        return np.isfinite(r) & (r >= self.range_min) & (r < self.range_max)

    def points(self) -> np.ndarray:
        """(k, 2) end points of the valid beams in ``frame``."""
        mask = self.valid_mask()
        cos, sin = _beam_directions(self.angle_min, self.angle_increment, self.n_beams)
        r = self.ranges[mask]
        out = np.empty((r.size, 2))
        np.multiply(r, cos[mask], out=out[:, 0])
        np.multiply(r, sin[mask], out=out[:, 1])
        return out


@functools.lru_cache(maxsize=64)
def _beam_directions(angle_min: float, angle_increment: float, n_beams: int) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) of every beam's angle: a laser's geometry is fixed, its scans are many.
    Elementwise, so taking the valid beams' after the cosine gives the same numbers as before it."""
    angles = angle_min + np.arange(n_beams) * angle_increment
    cos, sin = np.cos(angles), np.sin(angles)
    cos.setflags(write=False)
    sin.setflags(write=False)
    return cos, sin


def clean_ranges(ranges: np.ndarray, range_min: float, range_max: float) -> np.ndarray:
    """REP-117: +inf (no return) → range_max, −inf → range_min, NaN → range_max; clip."""
    r = np.asarray(ranges, dtype=float).copy()
    r[np.isnan(r)] = range_max
    r[np.isposinf(r)] = range_max
    r[np.isneginf(r)] = range_min
    return np.clip(r, range_min, range_max)
