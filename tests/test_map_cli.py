"""`tandem map` end to end, through ``python -m tandem.console`` in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tandem.map_tools.generator import SIMPLIFY_M
from tandem.map_tools.ros_map import load_map
from tandem.map_tools.world import World, load_world

REPO_ROOT = Path(__file__).resolve().parents[1]


def tandem(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tandem.console", "map", *map(str, args)], capture_output=True, text=True, cwd=REPO_ROOT
    )


@pytest.fixture(scope="module")
def lab_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("maps") / "nested"
    result = tandem("lab", "--out", out, "--resolution", "0.1")
    assert result.returncode == 0, result.stderr
    return out


def test_map_lab_writes_ros_map_and_world_spec(lab_dir: Path) -> None:
    assert sorted(p.name for p in lab_dir.iterdir()) == ["lab.pgm", "lab.yaml", "lab_world.yaml"]
    grid = load_map(lab_dir / "lab.yaml")
    expected = load_world("lab").rasterise(0.1)
    np.testing.assert_array_equal(grid.cells, expected.cells)
    assert grid.resolution == 0.1
    world = World.from_yaml(lab_dir / "lab_world.yaml")
    assert world.spec == load_world("lab").spec


def test_map_info_json_has_exactly_the_documented_keys(lab_dir: Path) -> None:
    result = tandem("info", lab_dir / "lab.yaml", "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert set(info) == {"width", "height", "resolution", "origin", "free", "in_between", "occupied", "unknown",
                         "unknown_read_as_free"}
    grid = load_map(lab_dir / "lab.yaml")
    assert info == {
        "width": grid.width,
        "height": grid.height,
        "resolution": 0.1,
        "origin": [-0.15, -0.15, 0.0],
        **grid.counts(),
        "unknown_read_as_free": 0,  # saved with free_thresh 0.196
    }
    # 9.3 m × 6.3 m at 0.1 m: 93 × 63 cells, none unknown.
    assert (info["width"], info["height"], info["unknown"]) == (93, 63, 0)
    assert info["free"] + info["occupied"] == 93 * 63


def test_map_info_text(lab_dir: Path) -> None:
    result = tandem("info", lab_dir / "lab.yaml")
    assert result.returncode == 0, result.stderr
    for word in ("93 x 63 cells", "0.1 m/cell", "[-0.15, -0.15, 0]", "free", "occupied", "unknown"):
        assert word in result.stdout


def test_map_render_with_world_draws_a_png(lab_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "lab.png"
    result = tandem("render", lab_dir / "lab.yaml", "--out", out, "--world", lab_dir / "lab_world.yaml")
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 300 and image.shape[1] > 500
    # The tracks are drawn in colour on a grey map: saturated pixels exist.
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    assert (hsv[..., 1] > 150).sum() > 500


def test_map_render_finds_the_world_written_beside_the_lab(lab_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "lab.png"
    result = tandem("render", lab_dir / "lab.yaml", "--out", out)
    assert result.returncode == 0, result.stderr
    assert "lab_world.yaml" in result.stdout
    hsv = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2HSV)
    assert (hsv[..., 1] > 150).sum() > 500  # the tracks are there without --world


def test_map_render_draws_a_path_of_your_own(lab_dir: Path, tmp_path: Path) -> None:
    """A copy of the lab map without its world beside it has no colour until --path draws one."""
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in ("lab.yaml", "lab.pgm"):
        (bare / f).write_bytes((lab_dir / f).read_bytes())
    (tmp_path / "loop.csv").write_text("x,y\n1.5,1.5\n7.5,1.5\n7.5,4.5\n1.5,4.5\n")
    plain, drawn = tmp_path / "plain.png", tmp_path / "drawn.png"
    assert tandem("render", bare / "lab.yaml", "--out", plain).returncode == 0
    result = tandem("render", bare / "lab.yaml", "--path", tmp_path / "loop.csv", "--out", drawn)
    assert result.returncode == 0, result.stderr

    def saturated(png: Path) -> int:
        return int((cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2HSV)[..., 1] > 150).sum())

    assert saturated(plain) < 50 < 500 < saturated(drawn)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("info", "{tmp}/broken.yaml"), "broken.yaml"),
        (("render", "{tmp}/broken.yaml", "--out", "{tmp}/x.png"), "broken.yaml"),
        (("info", "{tmp}/absent.yaml"), "absent.yaml"),
        (("render", "{lab}/lab.yaml", "--out", "{tmp}/x.png", "--world", "nowhere"), "nowhere"),
        (("render", "{lab}/lab.yaml", "--out", "{tmp}/x.png", "--path", "{tmp}/none.csv"), "none.csv"),
        (("lab", "--out", "{tmp}/o", "--resolution", "0"), "--resolution"),
        (("loop", "{lab}/lab.yaml", "--clearance", "5", "--out", "{tmp}/p.csv"), "lab.yaml: no loop 5.00 m"),
        (("loop", "{lab}/lab.yaml", "--clearance", "0", "--out", "{tmp}/p.csv"), "--clearance"),
        (("loop", "{tmp}/broken.yaml", "--out", "{tmp}/p.csv"), "broken.yaml"),
    ],
)
def test_bad_input_exits_2_with_one_line_naming_it(lab_dir: Path, tmp_path: Path, args: tuple, needle: str) -> None:
    (tmp_path / "broken.yaml").write_text("image: broken.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                          "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    (tmp_path / "broken.pgm").write_bytes(b"P5\n100 100\n255\n" + bytes(10))  # truncated raster
    result = tandem(*(a.format(tmp=tmp_path, lab=lab_dir) for a in args))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tandem map: error:")
    assert needle in lines[0]


def test_map_loop_writes_a_closed_path_that_far_from_every_obstacle(lab_dir: Path, tmp_path: Path) -> None:
    from tandem.map_tools.tracks import Track

    out = tmp_path / "loop.csv"
    result = tandem("loop", lab_dir / "lab.yaml", "--clearance", "0.5", "--out", out)
    assert result.returncode == 0, result.stderr
    assert f"wrote {out}" in result.stdout and "0.5 m from every obstacle" in result.stdout
    grid, track = load_map(lab_dir / "lab.yaml"), Track.from_csv(out)
    s = np.linspace(0.0, track.length, 400, endpoint=False)
    cells = np.round(grid.world_to_cell(np.array([track.point_at(v) for v in s]))).astype(int)
    # the straight segments cut the eroded boundary's bends by up to SIMPLIFY_M; cells round by one
    assert grid.distance_field[cells[:, 1], cells[:, 0]].min() >= 0.5 - SIMPLIFY_M - grid.resolution
    before = out.read_bytes()
    again = tandem("loop", lab_dir / "lab.yaml", "--out", out)
    assert again.returncode == 2 and "exists: pass --force" in again.stderr and out.read_bytes() == before


def test_help_has_examples() -> None:
    result = tandem("--help")
    assert result.returncode == 0
    assert "examples:" in result.stdout and "tandem map lab --out maps/" in result.stdout
    for sub in ("lab", "info", "render"):
        assert sub in result.stdout


def test_map_loop_keeps_its_clearance_from_the_map_edge(tmp_path: Path) -> None:
    """Free space that runs off the image (a map cropped inside a building, or an unknown
    outside read as free by its thresholds): beyond the edge nothing is known, so the loop keeps
    the clearance from it as from a wall (it used to run along the edge itself)."""
    from tandem.map_tools.grid import FREE, OCCUPIED, OccupancyGrid
    from tandem.map_tools.ros_map import save_map
    from tandem.map_tools.tracks import Track

    cells = np.full((120, 160), FREE, np.int8)  # 8 m × 6 m at 5 cm, free to the edge
    cells[50:70, 70:90] = OCCUPIED  # one crate in the middle
    save_map(OccupancyGrid(cells, 0.05, origin=(-2.0, -1.0, 0.0)), tmp_path / "open.yaml")
    out = tmp_path / "loop.csv"
    result = tandem("loop", tmp_path / "open.yaml", "--clearance", "0.8", "--out", out)
    assert result.returncode == 0, result.stderr
    track = Track.from_csv(out)
    x, y = track.points[:, 0], track.points[:, 1]
    to_edge = np.minimum(np.minimum(x + 2.0, 6.0 - x), np.minimum(y + 1.0, 5.0 - y))
    assert to_edge.min() >= 0.8 - SIMPLIFY_M - 0.05  # corners cut by up to SIMPLIFY_M, a cell's rounding
    assert track.length > 0.9 * 2 * (8.0 + 6.0 - 4 * 0.8)  # still the loop round the crate, inset 0.8 m


def test_map_render_never_overwrites_without_force_nor_the_map_itself(lab_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "lab.png"
    out.write_bytes(b"someone's picture")
    refused = tandem("render", lab_dir / "lab.yaml", "--out", out)
    assert refused.returncode == 2 and "exists: pass --force" in refused.stderr
    assert out.read_bytes() == b"someone's picture"
    assert tandem("render", lab_dir / "lab.yaml", "--out", out, "--force").returncode == 0
    assert cv2.imread(str(out)) is not None
    # a map saved as PNG: rendering onto its own image would destroy the map, --force or not
    from tandem.map_tools.ros_map import save_map

    save_map(load_map(lab_dir / "lab.yaml"), tmp_path / "own.yaml", image_name="own.png")
    before = (tmp_path / "own.png").read_bytes()
    own = tandem("render", tmp_path / "own.yaml", "--out", tmp_path / "own.png", "--force")
    assert own.returncode == 2 and "is the image of" in own.stderr and (tmp_path / "own.png").read_bytes() == before


def test_a_rotated_map_is_drawn_whole() -> None:
    """The picture's limits hold the map turned by its origin's yaw, not the unturned extent."""
    from tandem.map_tools.grid import FREE, OccupancyGrid
    from tandem.map_tools.render import _drawn_limits

    grid = OccupancyGrid(np.full((40, 100), FREE, np.int8), 0.1, origin=(1.0, 2.0, 0.4))  # 10 m × 4 m
    c, s = np.cos(0.4), np.sin(0.4)
    corners = np.array([[1.0, 2.0], [1.0 + 10 * c, 2.0 + 10 * s], [1.0 + 10 * c - 4 * s, 2.0 + 10 * s + 4 * c],
                        [1.0 - 4 * s, 2.0 + 4 * c]])
    np.testing.assert_allclose(_drawn_limits(grid), (corners[:, 0].min(), corners[:, 0].max(),
                                                     corners[:, 1].min(), corners[:, 1].max()))
    assert _drawn_limits(OccupancyGrid(np.full((40, 100), FREE, np.int8), 0.1)) == (0.0, 10.0, 0.0, 4.0)


def test_map_info_says_when_unknown_grey_reads_as_free(tmp_path: Path) -> None:
    """nav2's map_saver writes unknown as 205 with free_thresh 0.25, under which 205 reloads as
    free (in nav2 as here): `map info` says how many cells that turns into floor."""
    pixels = np.full((20, 30), 205, np.uint8)  # unknown all round
    pixels[5:15, 5:25] = 254  # a free room
    pixels[5, 5:25] = 0
    cv2.imwrite(str(tmp_path / "m.pgm"), pixels)
    for thresh, expected in (("0.25", 600 - 200), ("0.196", 0)):
        (tmp_path / "m.yaml").write_text(f"image: m.pgm\nmode: trinary\nresolution: 0.05\norigin: [0, 0, 0]\n"
                                         f"negate: 0\noccupied_thresh: 0.65\nfree_thresh: {thresh}\n")
        info = json.loads(tandem("info", tmp_path / "m.yaml", "--json").stdout)
        assert info["unknown_read_as_free"] == expected
        text = tandem("info", tmp_path / "m.yaml").stdout
        assert ("set free_thresh: 0.196" in text) == bool(expected)
