"""Merge the chair's lasers into one 360° scan in base_link, compensating for motion.

The common ROS merger keeps the nearest range per angle bin but stamps the result "now" and
ignores that the three scans were taken at different times; at 1 m/s a 100 ms-old URG scan is
then 10 cm off. Here every scan's points are carried through the chair's motion: a point p in
laser frame L, taken when the chair was at pose T_s (odom frame), lands in base_link at the
target time, when the chair is at T_t, as

    p_target = T_t⁻¹ · T_s · T_mount(L) · p

then binned by bearing, keeping the nearest range per bin. Poses at the scan stamps come from
odometry (``pose_at`` interpolates a pose history); the module itself is pure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from chair_runtime.scan import LaserScan
from common.errors import InputError


def se2(pose: Sequence[float] | np.ndarray) -> np.ndarray:
    """3×3 homogeneous matrix of a 2-D pose (x, y, yaw)."""
    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def pose_at(stamps: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    """A pose history (k,) stamps, (k, 3) poses interpolated at time t (yaw along the short way).

    Outside the history the end pose is held (no extrapolation).
    """
    stamps = np.asarray(stamps, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if stamps.ndim != 1 or poses.shape != (stamps.shape[0], 3) or stamps.size == 0:
        raise ValueError(f"pose_at: need (k,) stamps and (k, 3) poses, got {stamps.shape} and {poses.shape}")
    yaw = np.unwrap(poses[:, 2])
    return np.array([np.interp(t, stamps, poses[:, 0]), np.interp(t, stamps, poses[:, 1]), np.interp(t, stamps, yaw)])


class LaserCombiner:
    """All lasers → one 360° ``LaserScan`` in base_link, nearest return per bearing bin.

    ``mounts`` maps each laser's frame name to its pose (x, y, yaw) in base_link. Bin i is
    centred on bearing −π + i·2π/n_bins. Only real returns (finite, within the laser's range
    window) are merged; a bin with none is +inf (REP-117 "no return").
    """

    def __init__(
        self,
        mounts: Mapping[str, Sequence[float]],
        *,
        n_bins: int = 720,
        range_min: float = 0.0,
        range_max: float = 10.0,
    ) -> None:
        if n_bins < 1:
            raise InputError(f"laser combiner: n_bins must be ≥ 1, got {n_bins}")
        if not 0.0 <= range_min < range_max:
            raise InputError(f"laser combiner: need 0 ≤ range_min < range_max, got {range_min}, {range_max}")
        self.mounts = {frame: se2(pose) for frame, pose in mounts.items()}
        self.n_bins = int(n_bins)
        self.range_min = float(range_min)
        self.range_max = float(range_max)
        self.angle_increment = 2.0 * math.pi / self.n_bins

    def combine(
        self,
        scans: Sequence[LaserScan],
        *,
        scan_poses: Sequence[Sequence[float]] | None = None,
        target_pose: Sequence[float] | None = None,
        stamp: float,
    ) -> LaserScan:
        """Merge ``scans`` into base_link at ``stamp``.

        With ``scan_poses`` (the chair's odom pose at each scan's stamp) and ``target_pose`` (at
        ``stamp``) the motion between them is compensated; without, the scans are merged as if
        all taken at ``stamp`` (the ROS merger's behaviour).
        """
        if scan_poses is not None:
            if len(scan_poses) != len(scans):
                raise ValueError(f"laser combiner: {len(scan_poses)} scan_poses for {len(scans)} scans")
            if target_pose is None:
                raise ValueError("laser combiner: target_pose is needed with scan_poses")
            to_target = np.linalg.inv(se2(target_pose))
        points = []
        for k, scan in enumerate(scans):
            if scan.frame not in self.mounts:
                raise InputError(f"laser combiner: no mount for frame {scan.frame!r}")
            transform = self.mounts[scan.frame]
            if scan_poses is not None:
                transform = to_target @ se2(scan_poses[k]) @ transform
            p = scan.points()
            points.append(p @ transform[:2, :2].T + transform[:2, 2])
        xy = np.concatenate(points) if points else np.zeros((0, 2))
        ranges = np.hypot(xy[:, 0], xy[:, 1])
        keep = (ranges >= self.range_min) & (ranges < self.range_max)
        xy, ranges = xy[keep], ranges[keep]
        bins = np.rint((np.arctan2(xy[:, 1], xy[:, 0]) + math.pi) / self.angle_increment).astype(np.int64)
        out = np.full(self.n_bins, np.inf)
        np.minimum.at(out, bins % self.n_bins, ranges)
        return LaserScan(
            ranges=out,
            angle_min=-math.pi,
            angle_increment=self.angle_increment,
            range_min=self.range_min,
            range_max=self.range_max,
            stamp=float(stamp),
            frame="base_link",
        )
