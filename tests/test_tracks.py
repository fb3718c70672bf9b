"""Tracks (arc length, projection, parametric shapes, CSV) and the lap counter."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tandem.common.errors import InputError
from tandem.map_tools.tracks import LapCounter, Track, figure8_vertices, rectangle_vertices

SQUARE = [(0.0, 0.0), (4.0, 0.0), (4.0, 2.0), (0.0, 2.0)]  # 12 m, counter-clockwise


def test_polyline_is_densified_and_arc_length_is_exact() -> None:
    track = Track(SQUARE)
    assert track.length == pytest.approx(12.0)
    steps = np.linalg.norm(np.diff(np.r_[track.points, track.points[:1]], axis=0), axis=1)
    assert steps.max() <= 0.05 + 1e-12 and steps.min() > 0.04
    np.testing.assert_allclose(track.point_at(5.0), [4.0, 1.0])  # 4 m along x, then 1 m up
    np.testing.assert_allclose(track.point_at(12.0 + 5.0), [4.0, 1.0])  # wraps
    assert track.heading_at(5.0) == pytest.approx(math.pi / 2)
    assert track.heading_at(7.0) == pytest.approx(math.pi)
    np.testing.assert_allclose(track.start_pose, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(track.direction, [1.0, 0.0])


def test_project_returns_arc_length_of_nearest_point() -> None:
    track = Track(SQUARE)
    assert track.project((2.3, -0.4)) == pytest.approx(2.3)
    assert track.project((4.5, 1.2)) == pytest.approx(5.2)
    assert track.project((-0.2, 1.5)) == pytest.approx(12.0 - 1.5)
    assert track.distance_to(np.array([[2.3, -0.4], [2.0, 1.0]])) == pytest.approx([0.4, 1.0])


def figure8() -> Track:
    return Track(figure8_vertices((-1.5, 0.0), (1.5, 0.0), 1.2), name="f8")


def test_figure8_geometry_matches_the_tangent_construction() -> None:
    r, d = 1.2, 3.0
    theta = math.acos(2 * r / d)
    expected = 2 * (2 * math.pi - 2 * theta) * r + 2 * math.sqrt(d**2 - 4 * r**2)
    track = figure8()
    assert track.length == pytest.approx(expected, rel=2e-4)  # chords of 5 cm arcs fall short by ~1e-4
    # Lobes at distance R from each centre, legs tangent (distance R) and crossing at the midpoint.
    dist = np.minimum(np.linalg.norm(track.points - (-1.5, 0.0), axis=1), np.linalg.norm(track.points - (1.5, 0.0), axis=1))
    assert dist.min() == pytest.approx(r, abs=1e-3)
    assert track.distance_to(np.zeros(2)) < 1e-9


def test_projection_hint_keeps_the_branch_at_the_figure8_crossing() -> None:
    track = figure8()
    s_cross = sorted(s for s in np.linspace(0, track.length, 4000, endpoint=False) if np.linalg.norm(track.point_at(s)) < 0.01)
    s1, s2 = s_cross[0], s_cross[-1]  # the two passes through the crossing
    assert abs(s2 - s1) > 3.0
    for s_branch in (s1, s2):
        for offset in (-0.3, 0.0, 0.3):
            s = track.project(np.zeros(2) + 0.02, hint_s=s_branch + offset)
            assert abs(s - s_branch) < 0.1



def test_single_arc_length_lookups_equal_the_array_ones() -> None:
    """The Python-float paths for one arc length (point, heading, the hinted projection's
    window) give the array paths' numbers bit for bit, wrap-around included."""
    track = figure8()
    rng = np.random.default_rng(2)
    for s in [0.0, track.length, -0.3, 2.5 * track.length, *rng.uniform(-5.0, track.length + 5.0, 300)]:
        i, f = track._locate(np.asarray(s))
        assert track.heading_at(float(s)) == float(np.arctan2(track._seg[i, 1], track._seg[i, 0]))
        np.testing.assert_array_equal(track.point_at(float(s)), track.points[i] + f * track._seg[i])
        for window in (0.2, 1.5, 0.45 * track.length):
            seg_len = track._seg_len
            gap = np.abs((track._s[:-1] + 0.5 * seg_len - s + 0.5 * track.length) % track.length - 0.5 * track.length)
            np.testing.assert_array_equal(track._near(s, window), np.flatnonzero(gap <= window + 0.5 * seg_len))

def test_rounded_rectangle_length_and_corners() -> None:
    track = Track(rectangle_vertices((1.0, 2.0), (5.0, 3.0), 0.8))
    assert track.length == pytest.approx(2 * (5.0 - 1.6) + 2 * (3.0 - 1.6) + 2 * math.pi * 0.8, rel=1e-4)
    lo, hi = track.points.min(axis=0), track.points.max(axis=0)
    np.testing.assert_allclose(np.r_[lo, hi], [-1.5, 0.5, 3.5, 3.5], atol=1e-9)
    assert track.distance_to(np.array([-1.5, 0.5])) == pytest.approx(0.8 * (math.sqrt(2) - 1), abs=1e-3)


def test_starting_at_reanchors_and_follows_yaw() -> None:
    track = Track(SQUARE)
    forward = track.starting_at((2.0, -0.1, 0.1))
    np.testing.assert_allclose(forward.start_pose, [2.0, 0.0, 0.0], atol=1e-12)
    assert forward.length == pytest.approx(12.0)
    backward = track.starting_at((2.0, 0.1, math.pi))
    np.testing.assert_allclose(backward.direction, [-1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(backward.point_at(2.0), [0.0, 0.0], atol=1e-12)


def test_csv_round_trip_and_first_point_is_start(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("x,y\n1,1\n3,1\n3,2\n1,2\n")
    track = Track.from_csv(path)
    assert track.name == "t" and track.length == pytest.approx(6.0)
    np.testing.assert_allclose(track.start_pose, [1.0, 1.0, 0.0])
    track.to_csv(tmp_path / "back.csv")
    again = Track.from_csv(tmp_path / "back.csv")
    np.testing.assert_allclose(again.points, track.points, atol=1e-4)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("a,b\n0,0\n1,0\n1,1\n", "t.csv:1: header"),
        ("x,y\n0,0\n1,zero\n1,1\n", "t.csv:3: not a number"),
        ("x,y\n0,0\n1,0,5\n1,1\n", "t.csv:3: expected 2 values"),
        ("x,y\n0,0\n1,nan\n1,1\n", "t.csv:3: coordinates must be finite"),
        ("x,y\n0,0\n1,0\n", "at least 3 points"),
        ("", "t.csv:1: header"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=needle.replace(".", r"\.")):
        Track.from_csv(path)


def test_missing_csv(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="none.csv: track CSV not found"):
        Track.from_csv(tmp_path / "none.csv")


# -- laps ------------------------------------------------------------------------------------------
def drive(track: Track, s: np.ndarray, *, dt: float = 0.1, lateral: float = 0.0) -> list:
    """Feed positions at arc lengths ``s`` (offset sideways by ``lateral`` m) to a fresh counter."""
    counter = LapCounter(track)
    normal = track.tangent_at(s) @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    xy = track.point_at(s) + lateral * normal
    events = [counter.update(k * dt, p) for k, p in enumerate(xy)]
    return [e for e in events if e is not None]


@pytest.mark.parametrize("lateral", [0.0, 0.3])
def test_three_laps_of_the_figure8_are_counted_with_their_times(lateral: float) -> None:
    track = figure8()
    v, dt = 1.0, 0.1
    s = np.arange(0.0, 3 * track.length + 1.0, v * dt)  # start on the gate, finish just past it
    laps = drive(track, s, dt=dt, lateral=lateral)
    assert [e.lap for e in laps] == [1, 2, 3]
    for e in laps:
        assert e.lap_time == pytest.approx(track.length / v, abs=0.02)
    assert laps[0].start_time == pytest.approx(0.0, abs=dt)
    assert laps[2].end_time == pytest.approx(3 * track.length / v, abs=0.02)


def test_reverse_driving_is_never_a_lap() -> None:
    track = figure8()
    s = -np.arange(0.0, 3 * track.length, 0.1)
    assert drive(track, s) == []


def test_back_and_forth_over_the_gate_is_not_a_lap() -> None:
    track = Track(SQUARE)
    wiggle = 0.5 * np.sin(np.linspace(0.0, 20 * math.pi, 400))  # ten ±0.5 m swings over the gate
    assert drive(track, wiggle) == []
    # A real lap ending in the same dithering counts once.
    s = np.r_[np.arange(0.0, 12.0, 0.1), 12.0 + wiggle]
    assert [e.lap for e in drive(track, s)] == [1]


def test_starting_mid_track_waits_for_a_full_lap() -> None:
    track = Track(SQUARE)
    s = np.arange(0.4 * 12.0, 12.0 + 12.0 + 0.5, 0.1)  # 0.6 of a lap, then one full lap
    laps = drive(track, s)
    assert len(laps) == 1
    assert laps[0].start_time == pytest.approx(0.6 * 12.0 / 1.0, abs=0.02)
    assert laps[0].lap_time == pytest.approx(12.0, abs=0.02)


def test_a_track_that_starts_at_a_corner_counts_a_chair_that_cuts_it() -> None:
    """The square starts at its corner (0, 0); the chair drives a loop 0.4 m inside it with the
    corners rounded (radius 0.5 m), never reaching the first segment's perpendicular."""
    track = Track(SQUARE)
    inner = Track(rectangle_vertices((2.0, 1.0), (3.2, 1.2), corner_radius=0.5))
    assert np.allclose(track.points[0], (0.0, 0.0))
    s = inner.project(track.point_at(0.0)) + np.arange(0.0, 3 * inner.length + 0.5, 0.05)
    counter = LapCounter(track)
    laps = [e for k, p in enumerate(inner.point_at(s)) if (e := counter.update(0.05 * k, p)) is not None]
    assert [e.lap for e in laps] == [1, 2, 3]
    assert laps[1].lap_time == pytest.approx(inner.length, rel=0.01)


def test_crossing_outside_the_gate_width_does_not_count() -> None:
    track = Track(SQUARE)
    counter = LapCounter(track, gate_half_width=1.0)
    s = np.arange(0.1, 11.0, 0.1)  # almost a lap …
    for k, p in enumerate(track.point_at(s)):
        counter.update(0.1 * k, p)
    assert counter.update(20.0, (-0.2, 1.5)) is None  # … then cross the gate's line 1.5 m to the side
    assert counter.update(21.0, (0.3, 1.5)) is None
    assert counter.laps == []


def project_reference(track: Track, xy: np.ndarray, hint_s: float | None = None, *, window: float = 1.5) -> float:
    """``Track.project`` as one vectorised expression over the segments, as it was first written:
    the compiled search must return exactly (bitwise) its arc length."""
    p = np.asarray(xy, dtype=float)
    a, d, seg_len2 = track.points, track._seg, track._seg_len2
    if hint_s is not None and 2.0 * window < track.length:
        sel = track._near(hint_s, window)
        a, d, seg_len2 = a[sel], d[sel], seg_len2[sel]
    else:
        sel = np.arange(len(a))
    t = np.minimum(np.maximum(np.einsum("ij,ij->i", p - a, d) / seg_len2, 0.0), 1.0)
    dist2 = ((a + t[:, None] * d - p) ** 2).sum(axis=1)
    k = int(dist2.argmin())
    return float((track._s[sel[k]] + t[k] * track._seg_len[sel[k]]) % track.length)


def test_project_is_bitwise_the_vectorised_expression() -> None:
    rng = np.random.default_rng(2)
    tracks = [Track(figure8_vertices((0.0, 0.0), (4.0, 0.0), 1.6)), Track(rectangle_vertices((0.0, 0.0), (6.0, 3.0), 1.0)),
              Track([[0.0, 0.0], [3.0, 0.0], [0.0, 2.0]], spacing=0.4)]
    for track in tracks:
        for _ in range(500):
            xy = track.point_at(float(rng.uniform(0.0, track.length))) + rng.normal(0.0, 0.5, 2)
            hint = None if rng.random() < 0.3 else float(rng.uniform(0.0, track.length))
            assert track.project(xy, hint_s=hint) == project_reference(track, xy, hint_s=hint)
        corner = track.points[3]  # equidistant from two segments: the first wins, as argmin's
        assert track.project(corner) == project_reference(track, corner)
