"""Worlds: the ARTA lab spec, its tracks' clearance for the chair, rasters and appearance."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from tandem.common.errors import InputError
from tandem.map_tools.ros_map import load_map, save_map
from tandem.map_tools.world import World, builtin_world_path, load_world

CHAIR_LENGTH, CHAIR_WIDTH = 1.1, 0.65  # SPEC §3; rotation centre at the middle
MARGIN = 0.3


@pytest.fixture(scope="module")
def lab() -> World:
    return load_world("lab")


# -- independent geometry (numbers straight from the YAML, not the World's shapes) -----------------
def rect_boundary(center, size, yaw: float, step: float = 0.01) -> np.ndarray:
    """Points every ``step`` m along a rectangle's outline."""
    hx, hy = size[0] / 2, size[1] / 2
    corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
    pts = []
    for a, b in zip(corners[:-1], corners[1:]):
        n = int(math.ceil(np.linalg.norm(b - a) / step))
        pts.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    c, s = math.cos(yaw), math.sin(yaw)
    return np.asarray(center) + np.concatenate(pts) @ np.array([[c, -s], [s, c]]).T


def dist_to_rect(p: np.ndarray, center, size, yaw: float) -> np.ndarray:
    """Distance from points to a filled rectangle (0 inside)."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = p - np.asarray(center)
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    excess = np.maximum(np.abs(local) - np.asarray(size) / 2, 0.0)
    return np.linalg.norm(excess, axis=-1)


def test_lab_spec_as_described(lab: World) -> None:
    assert load_world("arta_lab").spec == lab.spec
    spec = yaml.safe_load(builtin_world_path("lab").read_text())
    sx, sy = spec["room"]["size"]
    assert 8.0 <= sx <= 10.0 and 5.0 <= sy <= 7.0
    assert len(lab.obstacles) == 2 and lab.desk is not None
    assert set(lab.tracks) == {"figure8", "rectangle"}


def winding_number(track, point) -> int:
    d = np.r_[track.points, track.points[:1]] - point
    angles = np.arctan2(d[:, 1], d[:, 0])
    return int(round(np.sum(np.angle(np.exp(1j * np.diff(angles)))) / (2 * math.pi)))


def test_figure8_weaves_between_and_rectangle_goes_round_both(lab: World) -> None:
    a, b = (np.asarray(o.center) for o in lab.obstacles)
    f8, rect = lab.tracks["figure8"], lab.tracks["rectangle"]
    # A figure-8 winds once round each obstacle, in opposite senses; the rectangle once round both.
    assert sorted([winding_number(f8, a), winding_number(f8, b)]) == [-1, 1]
    assert winding_number(rect, a) == winding_number(rect, b) == 1
    assert f8.distance_to((a + b) / 2) < 0.01  # the crossing lies midway between the obstacles


def test_start_spot_lies_on_both_tracks(lab: World) -> None:
    for track in lab.tracks.values():
        assert track.distance_to(lab.start[:2]) < 0.005
        s = track.project(lab.start[:2])
        assert min(s, track.length - s) < 0.005  # it is the track's start, so the lap gate sits on it
        heading_error = (track.heading_at(s) - lab.start[2] + math.pi) % (2 * math.pi) - math.pi
        assert abs(heading_error) < 0.03


@pytest.mark.parametrize("track_name", ["figure8", "rectangle"])
def test_chair_footprint_swept_along_track_keeps_margin(lab: World, track_name: str) -> None:
    spec = yaml.safe_load(builtin_world_path("lab").read_text())
    track = lab.tracks[track_name]
    s = np.arange(0.0, track.length, 0.02)
    centres, headings = track.point_at(s), track.heading_at(s)
    local = rect_boundary((0.0, 0.0), (CHAIR_LENGTH, CHAIR_WIDTH), 0.0)
    c, sn = np.cos(headings)[:, None], np.sin(headings)[:, None]
    outline = np.stack(
        [centres[:, None, 0] + c * local[:, 0] - sn * local[:, 1], centres[:, None, 1] + sn * local[:, 0] + c * local[:, 1]],
        axis=-1,
    )  # (poses, boundary points, 2)

    clearances = {}
    sx, sy = spec["room"]["size"]
    x, y = outline[..., 0], outline[..., 1]
    clearances["walls"] = np.min(np.minimum(np.minimum(x, sx - x), np.minimum(y, sy - y)))
    boxes = [o for o in spec["obstacles"] if o["type"] == "box"] + [spec["desk"]]
    for o in boxes:
        clearances[o["name"]] = dist_to_rect(outline, o["center"], o["size"], o.get("yaw", 0.0)).min()
        # No part of the object may sit inside the footprint either (distance between convex sets).
        edge = rect_boundary(o["center"], o["size"], o.get("yaw", 0.0))
        rel = edge[None] - centres[:, None]
        along = rel[..., 0] * c + rel[..., 1] * sn
        across = -rel[..., 0] * sn + rel[..., 1] * c
        inside = (np.abs(along) <= CHAIR_LENGTH / 2) & (np.abs(across) <= CHAIR_WIDTH / 2)
        assert not inside.any(), o["name"]
    for o in (o for o in spec["obstacles"] if o["type"] == "cylinder"):
        # Nearest point of the (filled) footprint to the centre, then minus the radius.
        rel = np.asarray(o["center"]) - centres
        along = np.clip(rel[:, 0] * c[:, 0] + rel[:, 1] * sn[:, 0], -CHAIR_LENGTH / 2, CHAIR_LENGTH / 2)
        across = np.clip(-rel[:, 0] * sn[:, 0] + rel[:, 1] * c[:, 0], -CHAIR_WIDTH / 2, CHAIR_WIDTH / 2)
        gap = np.hypot(rel[:, 0] * c[:, 0] + rel[:, 1] * sn[:, 0] - along, -rel[:, 0] * sn[:, 0] + rel[:, 1] * c[:, 0] - across)
        clearances[o["name"]] = gap.min() - o["radius"]
    assert min(clearances.values()) >= MARGIN, clearances
    # The World's own signed distance agrees with the independent geometry.
    assert lab.signed_distance(outline).min() == pytest.approx(min(clearances.values()), abs=0.005)


def test_rasterise_counts_walls_and_objects(lab: World) -> None:
    grid = lab.rasterise(0.05)
    # 9 m × 6 m inside walls of 0.15 m: 186 × 126 cells, of which the 180 × 120 interior is not wall.
    assert (grid.width, grid.height) == (186, 126)
    assert grid.origin == (-0.15, -0.15, 0.0)
    assert set(np.unique(grid.cells)) == {0, 100}
    interior = grid.cells[3:-3, 3:-3]
    assert (grid.cells == 100).sum() - (interior == 100).sum() == 186 * 126 - 180 * 120
    areas = {"crate": 0.6 * 0.6, "barrel": math.pi * 0.3**2, "desk": 1.6 * 0.8}
    assert (interior == 100).sum() == pytest.approx(sum(areas.values()) / 0.05**2, rel=0.03)
    for shape in lab.objects:
        assert grid.distance_at(np.asarray(shape.center)) == 0.0
    # Nearest obstacle to the start spot: the crate's lowest corner, 0.3 (cos 0.3 + sin 0.3) below its centre.
    expected = (3.0 - 0.3 * (math.cos(0.3) + math.sin(0.3))) - lab.start[1]
    assert grid.distance_at(lab.start[:2]) == pytest.approx(expected, abs=0.05)


def test_rasterised_lab_round_trips_through_a_ros_map(lab: World, tmp_path: Path) -> None:
    grid = lab.rasterise(0.1)
    save_map(grid, tmp_path / "lab.yaml")
    back = load_map(tmp_path / "lab.yaml")
    np.testing.assert_array_equal(back.cells, grid.cells)
    assert back.origin == grid.origin


def test_appearance_colours_and_heights(lab: World) -> None:
    grid = lab.rasterise(0.05)
    colours, heights = lab.appearance(grid)
    assert colours.shape == (grid.height, grid.width, 3) and colours.dtype == np.uint8
    assert heights.shape == grid.cells.shape

    def at(xy):
        col, row = grid.world_to_cell(np.asarray(xy))
        return colours[row, col].tolist(), heights[row, col]

    spec = yaml.safe_load(builtin_world_path("lab").read_text())
    for o in spec["obstacles"] + [spec["desk"]]:
        assert at(o["center"]) == (o["colour"], o["height"])
    assert at(lab.start[:2]) == (spec["room"]["floor_colour"], 0.0)
    assert at((-0.1, 3.0)) == (spec["room"]["wall_colour"], spec["room"]["wall_height"])
    # Exactly the occupied cells stand above the floor.
    np.testing.assert_array_equal(heights > 0, grid.occupied)


def test_to_yaml_round_trip(lab: World, tmp_path: Path) -> None:
    lab.to_yaml(tmp_path / "w.yaml")
    again = World.from_yaml(tmp_path / "w.yaml")
    assert again.spec == lab.spec
    for name, track in lab.tracks.items():
        np.testing.assert_allclose(again.tracks[name].points, track.points)


def test_waypoint_and_csv_tracks(tmp_path: Path) -> None:
    (tmp_path / "loop.csv").write_text("x,y\n1,1\n3,1\n3,2\n1,2\n")
    doc = {
        "room": {"size": [4, 3], "wall_thickness": 0.1},
        "start": [2.0, 1.0, math.pi],
        "tracks": {
            "square": {"type": "waypoints", "points": [[1, 1], [3, 1], [3, 2], [1, 2]]},
            "loop": {"type": "csv", "file": "loop.csv"},
        },
    }
    (tmp_path / "w.yaml").write_text(yaml.safe_dump(doc))
    world = World.from_yaml(tmp_path / "w.yaml")
    for track in world.tracks.values():
        np.testing.assert_allclose(track.start_pose[:2], [2.0, 1.0], atol=1e-9)
        np.testing.assert_allclose(track.direction, [-1.0, 0.0], atol=1e-9)  # driven along the start yaw
        assert track.length == pytest.approx(6.0)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d.pop("room"), "room: missing"),
        (lambda d: d["room"].update(size=[9.0]), "room.size"),
        (lambda d: d["obstacles"][0].update(colour=[300, 0, 0]), r"obstacles\[0\].colour"),
        (lambda d: d["obstacles"][1].update(type="cone"), r"obstacles\[1\].type"),
        (lambda d: d["obstacles"][1].update(radius=-1), r"obstacles\[1\].radius"),
        (lambda d: d["desk"].pop("height"), "desk.height: missing"),
        (lambda d: d["tracks"]["figure8"].update(around=["crate", "sofa"]), "no obstacle named 'sofa'"),
        (lambda d: d["tracks"]["figure8"].update(lobe_radius=2.0), "tracks.figure8"),
        (lambda d: d["tracks"]["rectangle"].update(corner_radius=5), "tracks.rectangle"),
        (lambda d: d.update(start=[20.0, 1.0, 0.0]), "start: must lie inside"),
    ],
)
def test_bad_world_specs_name_file_and_key(tmp_path: Path, edit, needle: str) -> None:
    doc = yaml.safe_load(builtin_world_path("lab").read_text())
    edit(doc)
    path = tmp_path / "bad_world.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=needle) as err:
        World.from_yaml(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_unknown_world_name() -> None:
    with pytest.raises(InputError, match="not a built-in world"):
        load_world("mars_base")
