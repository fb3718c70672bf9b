"""Closed driving tracks and the lap counter of the study protocol.

A ``Track`` is a closed polyline densified to about 5 cm so that arc length ``s`` (metres from
the start spot, in the driving direction) is a good coordinate along it. The first point is the
start spot; the start gate for lap counting is the segment through it perpendicular to the
track.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tandem.common.compiled import F64, I64, IVEC, MAT, MAT_READONLY, VEC, Tuple, compiled
from tandem.common.errors import InputError, read_text_file

DEFAULT_SPACING = 0.05


class Track:
    """A closed track: ``points (n, 2)`` about ``spacing`` apart, the last joined to the first."""

    def __init__(self, vertices: np.ndarray | Sequence[Sequence[float]], *, spacing: float = DEFAULT_SPACING, name: str = "") -> None:
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or not np.isfinite(v).all():
            raise InputError(f"track {name!r}: vertices must be finite (n, 2) metres, got shape {v.shape}")
        if len(v) > 1 and np.allclose(v[0], v[-1]):
            v = v[:-1]  # closing vertex given explicitly
        keep = np.r_[True, np.linalg.norm(np.diff(v, axis=0), axis=1) > 1e-9]
        v = v[keep]
        if len(v) < 3:
            raise InputError(f"track {name!r}: needs at least 3 distinct vertices, got {len(v)}")
        if not spacing > 0:
            raise InputError(f"track {name!r}: spacing must be > 0, got {spacing}")
        self.name = name
        self.spacing = float(spacing)
        # Densify every edge (including the closing one) into ceil(len / spacing) equal pieces.
        nxt = np.roll(v, -1, axis=0)
        edge_len = np.linalg.norm(nxt - v, axis=1)
        pieces = np.maximum(1, np.ceil(edge_len / spacing - 1e-9).astype(int))
        t = np.concatenate([np.arange(k) / k for k in pieces])
        idx = np.repeat(np.arange(len(v)), pieces)
        self.points: np.ndarray = v[idx] + t[:, None] * (nxt[idx] - v[idx])
        self.points.setflags(write=False)
        seg = np.roll(self.points, -1, axis=0) - self.points
        self._seg = seg
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._s = np.concatenate([[0.0], np.cumsum(self._seg_len)])  # s at each point, plus s = L
        self.length: float = float(self._s[-1])
        # The same numbers as Python floats, for one point at a time (people and the lap counter
        # ask for single arc lengths every tick; numpy's per-call cost is most of such a lookup).
        self._s_list: list[float] = self._s.tolist()
        self._seg_list: list[list[float]] = seg.tolist()
        self._seg_len_list: list[float] = self._seg_len.tolist()
        self._points_list: list[list[float]] = self.points.tolist()
        self._headings: list[float] = np.arctan2(seg[:, 1], seg[:, 0]).tolist()
        self._mid = self._s[:-1] + 0.5 * self._seg_len  # s at each segment's middle, ascending
        self._seg_len2 = self._seg_len**2
        self._half_seg_max = float(0.5 * self._seg_len.max())
        self._all_segments = np.arange(len(self.points))

    def __repr__(self) -> str:
        return f"Track({self.name!r}, {len(self.points)} points, {self.length:.2f} m)"

    # -- along-track geometry --------------------------------------------------------------
    def _locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.mod(np.asarray(s, dtype=float), self.length)
        i = np.clip(np.searchsorted(self._s, s, side="right") - 1, 0, len(self.points) - 1)
        return i, (s - self._s[i]) / self._seg_len[i]

    def _locate_one(self, s: float) -> tuple[int, float]:
        """``_locate`` for one arc length, in Python floats (the same operations)."""
        s = float(s) % self.length
        i = min(max(bisect.bisect_right(self._s_list, s) - 1, 0), len(self._s_list) - 2)
        return i, (s - self._s_list[i]) / self._seg_len_list[i]

    def point_at(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) at arc length ``s`` (wrapped to one lap), shape (…, 2)."""
        if isinstance(s, (float, int)):
            i, f = self._locate_one(s)
            (x, y), (dx, dy) = self._points_list[i], self._seg_list[i]
            return np.array([x + f * dx, y + f * dy])
        i, f = self._locate(s)
        return self.points[i] + f[..., None] * self._seg[i]

    def heading_at(self, s: float | np.ndarray) -> np.ndarray | float:
        """Heading (rad) of the track at arc length ``s``."""
        if isinstance(s, (float, int)):
            return self._headings[self._locate_one(s)[0]]
        i, _ = self._locate(s)
        h = np.arctan2(self._seg[i, 1], self._seg[i, 0])
        return float(h) if np.ndim(h) == 0 else h

    def tangent_at(self, s: float | np.ndarray) -> np.ndarray:
        """Unit tangent (driving direction) at arc length ``s``, shape (…, 2)."""
        i, _ = self._locate(s)
        return self._seg[i] / self._seg_len[i][..., None]

    @property
    def start_pose(self) -> np.ndarray:
        """(x, y, yaw) of the start spot, facing the driving direction."""
        return np.array([*self.points[0], self.heading_at(0.0)])

    @property
    def direction(self) -> np.ndarray:
        """Unit driving direction at the start spot (along the first segment)."""
        return self.tangent_at(0.0)

    def project(self, xy: Sequence[float] | np.ndarray, hint_s: float | None = None, *, window: float = 1.5) -> float:
        """Arc length of the track point nearest to ``xy``.

        With ``hint_s`` only the stretch within ``window`` metres of it is searched, so that a
        point near the figure-8's crossing stays on the branch it was on.
        """
        p = np.asarray(xy, dtype=float)
        if p.shape != (2,):
            raise ValueError(f"track {self.name!r}: project takes one (x, y), got shape {p.shape}")
        if hint_s is not None and 2.0 * window < self.length:
            sel = self._near(hint_s, window)
        else:
            sel = self._all_segments
        i, t = _nearest_on_segments(float(p[0]), float(p[1]), self.points, self._seg, self._seg_len2, sel)
        return float((self._s[i] + t * self._seg_len[i]) % self.length)

    def _near(self, hint_s: float, window: float) -> np.ndarray:
        """Indices (ascending) of the segments whose middle is within ``window`` (plus half the
        segment) of arc length ``hint_s`` along the closed track.

        The test is evaluated only on the segments bisection finds within a slightly wider arc
        (a margin for rounding), so the selection is the full scan's at a fraction of its cost.
        """
        mid, length = self._mid, self.length
        reach = window + self._half_seg_max + 1e-6 * length + 1e-9
        if 2.0 * reach >= length:
            candidates = np.arange(mid.size)
            return candidates[np.abs((mid - hint_s + 0.5 * length) % length - 0.5 * length)
                              <= window + 0.5 * self._seg_len]
        lo = (hint_s - reach) % length
        hi = (hint_s + reach) % length
        i_lo, i_hi = int(np.searchsorted(mid, lo, side="left")), int(np.searchsorted(mid, hi, side="right"))
        if lo <= hi:
            candidates = np.arange(i_lo, i_hi)
        else:  # the arc wraps past the start: its two ends, in ascending order
            candidates = np.concatenate([np.arange(0, i_hi), np.arange(i_lo, mid.size)])
        gap = np.abs((mid[candidates] - hint_s + 0.5 * length) % length - 0.5 * length)
        return candidates[gap <= window + 0.5 * self._seg_len[candidates]]

    def distance_to(self, xy: np.ndarray) -> np.ndarray:
        """Euclidean distance from points (…, 2) to the track polyline."""
        p = np.asarray(xy, dtype=float)[..., None, :]
        t = np.clip(np.sum((p - self.points) * self._seg, axis=-1) / self._seg_len**2, 0.0, 1.0)
        return np.min(np.linalg.norm(self.points + t[..., None] * self._seg - p, axis=-1), axis=-1)

    # -- re-anchoring ----------------------------------------------------------------------
    def reversed(self) -> Track:
        """The same track driven the other way from the same start spot."""
        return Track(np.r_[self.points[:1], self.points[:0:-1]], spacing=self.spacing, name=self.name)

    def starting_at(self, pose: Sequence[float] | np.ndarray) -> Track:
        """This track re-anchored at the point nearest ``pose`` (x, y, yaw), driven along yaw."""
        x, y, yaw = (float(v) for v in pose)
        s0 = self.project((x, y))
        tangent = self.tangent_at(s0)
        # Rebuild from the exact projected point through every point after it, dropping a
        # neighbour that would leave a vanishing first or last edge.
        start = self.point_at(s0)
        i = int(np.searchsorted(self._s, s0, side="right") - 1)
        rest = np.roll(self.points, -(i + 1), axis=0)
        rest = rest[np.linalg.norm(rest - start, axis=1) > 1e-3 * self.spacing]
        ring = np.r_[[start], rest]
        track = Track(ring, spacing=self.spacing, name=self.name)
        if tangent @ np.array([math.cos(yaw), math.sin(yaw)]) < 0:
            track = track.reversed()
        return track

    # -- files -----------------------------------------------------------------------------
    @classmethod
    def from_csv(cls, path: str | Path, *, spacing: float = DEFAULT_SPACING, name: str | None = None) -> Track:
        """Read a CSV with header ``x,y`` (metres); the first row is the start spot."""
        path = Path(path)
        text = read_text_file(path, "track CSV")
        rows = csv.reader(text.splitlines())
        header = next(rows, None)
        if header is None or [h.strip().lower() for h in header] != ["x", "y"]:
            raise InputError(f"{path}:1: header must be 'x,y', got {','.join(header or [])!r}")
        points = []
        for line_no, row in enumerate(rows, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 2:
                raise InputError(f"{path}:{line_no}: expected 2 values (x,y), got {len(row)}")
            try:
                xy = (float(row[0]), float(row[1]))
            except ValueError:
                raise InputError(f"{path}:{line_no}: not a number in {','.join(row)!r}") from None
            if not all(math.isfinite(c) for c in xy):
                raise InputError(f"{path}:{line_no}: coordinates must be finite, got {','.join(row)!r}")
            points.append(xy)
        if len(points) < 3:
            raise InputError(f"{path}: a track needs at least 3 points, got {len(points)}")
        try:
            return cls(points, spacing=spacing, name=path.stem if name is None else name)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None

    def to_csv(self, path: str | Path) -> None:
        """Write the densified points as ``x,y`` CSV (start spot first)."""
        lines = ["x,y", *(f"{x:.4f},{y:.4f}" for x, y in self.points)]
        Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# -- parametric tracks -------------------------------------------------------------------------
def _arc(centre: np.ndarray, radius: float, a0: float, a1: float, spacing: float) -> np.ndarray:
    """Points on a circular arc from angle a0 to a1 (either sense), both ends included."""
    n = max(2, int(math.ceil(abs(a1 - a0) * radius / spacing)))
    a = a0 + (a1 - a0) * np.arange(n + 1) / n
    return centre + radius * np.stack([np.cos(a), np.sin(a)], axis=-1)


def figure8_vertices(c1: Sequence[float], c2: Sequence[float], lobe_radius: float, *, spacing: float = DEFAULT_SPACING) -> np.ndarray:
    """Figure-8: a circle of ``lobe_radius`` round each centre, joined by the crossing tangents.

    The lobe round ``c1`` is driven counter-clockwise, the one round ``c2`` clockwise; the two
    straight legs are the internal common tangents, which cross at the midpoint. With centre
    distance D the legs touch each circle at ±θ from the line of centres, cos θ = 2R / D.
    """
    c1, c2 = np.asarray(c1, float), np.asarray(c2, float)
    d = float(np.linalg.norm(c2 - c1))
    r = float(lobe_radius)
    if not r > 0 or d <= 2 * r:
        raise InputError(f"figure8: needs 0 < lobe_radius < half the centre distance ({d / 2:.3f} m), got {r}")
    theta = math.acos(2 * r / d)
    # Local frame: x along c1 → c2, origin at the midpoint.
    left = _arc(np.array([-d / 2, 0.0]), r, theta, 2 * math.pi - theta, spacing)  # CCW, via west
    right = _arc(np.array([d / 2, 0.0]), r, math.pi - theta, -math.pi + theta, spacing)  # CW, via east
    local = np.r_[left, right]  # the legs are the chords from each arc's end to the next start
    u = (c2 - c1) / d
    rot = np.array([[u[0], -u[1]], [u[1], u[0]]])
    return (c1 + c2) / 2 + local @ rot.T


def rectangle_vertices(
    center: Sequence[float], size: Sequence[float], corner_radius: float, *, yaw: float = 0.0, spacing: float = DEFAULT_SPACING
) -> np.ndarray:
    """Counter-clockwise rectangle of ``size`` (x, y) with quarter-circle corners of ``corner_radius``."""
    sx, sy = (float(v) for v in size)
    r = float(corner_radius)
    if not (sx > 0 and sy > 0) or not 0 <= r <= min(sx, sy) / 2:
        raise InputError(f"rectangle: needs size > 0 and 0 ≤ corner_radius ≤ {min(sx, sy) / 2:.3f}, got {r}")
    hx, hy = sx / 2 - r, sy / 2 - r
    parts = []
    for k, (cx, cy) in enumerate([(hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)]):
        a0 = -math.pi / 2 + k * math.pi / 2
        if r > 0:
            parts.append(_arc(np.array([cx, cy]), r, a0, a0 + math.pi / 2, spacing))
        else:
            parts.append(np.array([[cx, cy]]))
    local = np.concatenate(parts)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.asarray(center, float) + local @ np.array([[c, -s], [s, c]]).T


# -- laps --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LapEvent:
    """One completed lap; times are those of the interpolated gate crossings."""

    lap: int
    start_time: float
    end_time: float

    @property
    def lap_time(self) -> float:
        return self.end_time - self.start_time


class LapCounter:
    """Counts laps: a forward crossing of the start gate after covering most of the track.

    The gate is the segment through the start spot perpendicular to the track (to the bisector
    of its last and first segments, should it start at a corner), ``gate_half_width`` either
    side. Progress is the signed arc length driven since the last forward crossing
    (projection with a hint, so the figure-8's crossing does not jump branches); a forward
    crossing with progress ≥ ``min_fraction`` · length completes a lap. Reversing across the gate
    or dithering over it therefore never counts.
    """

    def __init__(self, track: Track, *, gate_half_width: float = 1.0, min_fraction: float = 0.8) -> None:
        if not gate_half_width > 0:
            raise InputError(f"lap counter: gate_half_width must be > 0, got {gate_half_width}")
        if not 0 < min_fraction <= 1:
            raise InputError(f"lap counter: min_fraction must lie in (0, 1], got {min_fraction}")
        self.track = track
        self.gate_half_width = float(gate_half_width)
        self.min_fraction = float(min_fraction)
        self._gate_point = track.points[0].copy()
        # Square to the bisector of the segments that meet at the start, not to the first one: on
        # a track that starts at a corner (a polygon drawn from its corners) a gate square to the
        # first segment lies along the last, and a chair that cuts the corner never crosses it
        # (measured: 17 of 64 generated loops timed out). Where the track is straight at the
        # start (every built-in track) the two are the same.
        bisector = track.tangent_at(0.0) + track.tangent_at(track.length - 1e-9)
        self._gate_normal = bisector / np.linalg.norm(bisector)
        self.reset()

    def reset(self) -> None:
        self.laps: list[LapEvent] = []
        self.progress = 0.0  # metres along the track since the last forward gate crossing
        self._lap_start: float | None = None
        self._prev: tuple[float, np.ndarray, float] | None = None  # (t, xy, s)
        self._offset: float | None = None  # the along-track offset of _prev's xy from the gate

    def _gate_offset(self, xy: np.ndarray) -> float:
        return float((xy - self._gate_point) @ self._gate_normal)

    def update(self, t: float, xy: Sequence[float] | np.ndarray) -> LapEvent | None:
        """Feed one position at time ``t``; returns the lap it completes, if any."""
        p = np.asarray(xy, dtype=float)
        if self._prev is None:
            s = self.track.project(p)
            self._prev = (float(t), p, s)
            self._lap_start = float(t)
            return None
        t0, p0, s0 = self._prev
        s = self.track.project(p, hint_s=s0)
        half = 0.5 * self.track.length
        self.progress += (s - s0 + half) % self.track.length - half
        self._prev = (float(t), p, s)

        # Forward gate crossing: the along-track offset from the gate goes from ≤ 0 to > 0 and
        # the crossing point lies within the gate's half width.
        a0 = self._offset if self._offset is not None else self._gate_offset(p0)  # (p0's, from last time)
        a1 = self._offset = self._gate_offset(p)
        if not (a0 <= 0.0 < a1):
            return None
        f = -a0 / (a1 - a0)
        cross = p0 + f * (p - p0)
        lateral = cross - self._gate_point
        lateral -= (lateral @ self._gate_normal) * self._gate_normal
        if np.linalg.norm(lateral) > self.gate_half_width:
            return None
        t_cross = t0 + f * (float(t) - t0)
        event = None
        if self.progress >= self.min_fraction * self.track.length and self._lap_start is not None:
            event = LapEvent(lap=len(self.laps) + 1, start_time=self._lap_start, end_time=t_cross)
            self.laps.append(event)
        self._lap_start = t_cross
        self.progress = (s + half) % self.track.length - half  # the bit already driven past the gate
        return event


@compiled(Tuple((I64, F64))(F64, F64, MAT_READONLY, MAT, VEC, IVEC))
def _nearest_on_segments(px: float, py: float, points: np.ndarray, seg: np.ndarray, seg_len2: np.ndarray,
                         which: np.ndarray) -> tuple[int, float]:
    """(i, t): of the segments ``which`` (ascending), the one nearest to (px, py) (the first on a
    tie) and where on it, t ∈ [0, 1] from points[i] along seg[i].

    Compiled: people and the lap counter ask for one arc length each tick, and numpy's per-call
    cost on a dozen segments was most of it. The same float operations as the vectorised
    expression tests/test_tracks.py keeps as the reference, bitwise.
    """
    best_i, best_t, best_d2 = -1, 0.0, np.inf
    for i in which:
        ax, ay, dx, dy = points[i, 0], points[i, 1], seg[i, 0], seg[i, 1]
        t = min(max(((px - ax) * dx + (py - ay) * dy) / seg_len2[i], 0.0), 1.0)
        ex, ey = ax + t * dx - px, ay + t * dy - py
        d2 = ex * ex + ey * ey
        if d2 < best_d2:
            best_i, best_t, best_d2 = i, t, d2
    return best_i, best_t
