"""The one seam between the chair runtime and a chair: the simulated lab or a ROS 2 chair.

The runtime sends a velocity command, lets the world advance, and reads odometry, the combined
scan and why its inputs cannot be trusted — the same five calls whatever is behind them, so the
control code that the study measures in simulation is the code that drives a real chair.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.scan import LaserScan


@dataclass(frozen=True)
class ChairReading:
    """What the chair reports after a step. ``odometry_pose`` is in the odom frame (ROS: it starts
    at (0, 0, 0) where the chair started).

    ``pose`` and ``velocity`` are ground truth in the map frame in simulation; a real chair has no
    ground truth and reports its odometry there (and no collisions or contact)."""

    stamp: float
    pose: np.ndarray  # (x, y, yaw)
    velocity: np.ndarray  # (v, w)
    odometry_pose: np.ndarray
    odometry_velocity: np.ndarray  # (v, w) from the (noisy) wheel speeds
    imu_yaw_rate: float
    collisions: int
    in_contact: bool


@runtime_checkable
class ChairIO(Protocol):
    """A chair as the runtime drives it (``SimChairIO`` for the simulated lab, ``Ros2ChairIO``)."""

    ground_truth: bool  # whether ``reading().pose`` is the true pose (a simulator's) or odometry

    def send_command(self, command: npt.ArrayLike) -> tuple[float, float]:
        """Apply a normalised (linear, angular) command; returns the (v m/s, ω rad/s) sent."""
        ...

    def advance(self, dt: float) -> None:
        """Let ``dt`` seconds pass under the last command (a simulator steps; a real chair does not
        need to: its world moves by itself)."""
        ...

    def reading(self) -> ChairReading | None:
        """The latest odometry (None before the first one)."""
        ...

    def new_scan(self) -> LaserScan | None:
        """The combined scan if one arrived since the last call, else None."""
        ...

    def stale_reason(self) -> str:
        """Why the chair must not move on these inputs ("" while they are fresh)."""
        ...

    def counters(self) -> dict[str, int]:
        """Per-input counters for the chair's health message."""
        ...

    def close(self) -> None:
        """Stop the chair and release the inputs."""
        ...
