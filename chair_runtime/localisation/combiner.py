"""Merge the chair's lasers into one 360° scan in base_link, compensating for motion.

The common ROS merger keeps the nearest range per angle bin but stamps the result "now" and
ignores that the three scans were taken at different times; at 1 m/s a 100 ms-old URG scan is
then 10 cm off. Here every scan's points are carried through the chair's motion: a point p in
laser frame L, taken when the chair was at pose T_s (odom frame), lands in base_link at the
target time, when the chair is at T_t, as

    p_target = T_t⁻¹ · T_s · T_mount(L) · p

then binned by bearing. Poses at the scan stamps come from odometry (``pose_at`` interpolates a
pose history); the module itself is pure.

**One return per bin, not the nearest of several.** Where fans overlap (the two URGs ahead of
the chair) a 0.5° bin holds two to four returns of the same wall, each with its own noise, and
the nearest of them is the most negative noise draw: measured beside a wall of the generated
room, the merged ranges were 5–10 cm short ahead of the chair (URG σ 3 cm, 3 % of the range),
and AMCL, reading those ranges as truth, held the pose 4–5 cm towards the nearer wall. So returns
within ``SAME_SURFACE_SIGMAS`` · σ(r) of the bin's nearest are taken for one surface (σ the
noisiest laser's at that range; two returns of one surface differ by σ√2, so 4σ is 2.8 of
those: more would merge a table leg into the wall behind it, fewer leaves the bias in), and the bin keeps the one whose bearing is closest to the bin's centre — a choice
that does not look at the noise, so the bin's range is unbiased, and the smallest bearing
rounding besides. Returns further out than that are another surface behind the nearest: the
nearest is kept, as the ROS merger does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError

#: returns within this many σ(r) of a bin's nearest are one surface (module doc)
SAME_SURFACE_SIGMAS = 4.0
#: (σ floor in m, σ as a fraction of the range) of the ARTA chair's noisiest laser, the URG-04LX
ARTA_RANGE_NOISE = (0.03, 0.03)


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
    """All lasers → one 360° ``LaserScan`` in base_link, one return of the nearest surface per
    bearing bin (module doc).

    ``mounts`` maps each laser's frame name to its pose (x, y, yaw) in base_link. Bin i is
    centred on bearing −π + i·2π/n_bins. Only real returns (finite, within the laser's range
    window) are merged; a bin with none is +inf (REP-117 "no return"). ``range_noise`` is the
    (floor m, fraction of range) σ of the noisiest laser, which sets what counts as one surface.
    """

    def __init__(
        self,
        mounts: Mapping[str, Sequence[float]],
        *,
        n_bins: int = 720,
        range_min: float = 0.0,
        range_max: float = 10.0,
        range_noise: tuple[float, float] = ARTA_RANGE_NOISE,
    ) -> None:
        if n_bins < 1:
            raise InputError(f"laser combiner: n_bins must be ≥ 1, got {n_bins}")
        if not 0.0 <= range_min < range_max:
            raise InputError(f"laser combiner: need 0 ≤ range_min < range_max, got {range_min}, {range_max}")
        if len(range_noise) != 2 or not all(math.isfinite(v) and v >= 0 for v in range_noise):
            raise InputError(f"laser combiner: range_noise must be two finite σ ≥ 0 (m, fraction), got {range_noise!r}")
        self.range_noise = (float(range_noise[0]), float(range_noise[1]))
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
        if not keep.all():  # (in a room every return is in the window)
            xy, ranges = xy[keep], ranges[keep]
        out = np.full(self.n_bins, np.inf)
        at = (np.arctan2(xy[:, 1], xy[:, 0]) + math.pi) / self.angle_increment  # in bins
        nearest_bin = np.rint(at)
        off_centre = np.abs(at - nearest_bin)
        bins = nearest_bin.astype(np.int64) % self.n_bins
        np.minimum.at(out, bins, ranges)
        nearest = out[bins]
        floor, fraction = self.range_noise
        same_surface = np.flatnonzero(ranges <= nearest + SAME_SURFACE_SIGMAS * np.maximum(floor, fraction * nearest))
        surface_bins, surface_off = bins[same_surface], off_centre[same_surface]
        closest = np.full(self.n_bins, np.inf)  # per bin, the smallest bearing offset among them
        np.minimum.at(closest, surface_bins, surface_off)
        keep = same_surface[surface_off == closest[surface_bins]]
        out[bins[keep]] = ranges[keep]  # (an exact tie of offsets: the later laser's)
        return LaserScan(
            ranges=out,
            angle_min=-math.pi,
            angle_increment=self.angle_increment,
            range_min=self.range_min,
            range_max=self.range_max,
            stamp=float(stamp),
            frame="base_link",
        )
