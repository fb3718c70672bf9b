"""Procedural test worlds: read back through the normal map code, paths the chair can drive,
the same world from the same seed, and symmetry only where it is meant."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.footprint import ChairParams, footprint_clearance
from tandem.common.errors import InputError
from tandem.console.cli import main
from tandem.map_tools.generator import KINDS, PATH_CLEARANCE_M, generate_world, world_set, write_world
from tandem.map_tools.grid import OCCUPIED, UNKNOWN
from tandem.map_tools.ros_map import load_map
from tandem.map_tools.tracks import Track


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_is_a_ros_map_with_a_closed_path_the_chair_can_drive(kind: str, tmp_path: Path) -> None:
    world = generate_world(kind, 3)
    yaml_path, csv_path = write_world(world, tmp_path)
    grid, track = load_map(yaml_path), Track.from_csv(csv_path)
    np.testing.assert_array_equal(grid.cells, world.grid.cells)  # trinary: written and read exactly
    assert grid.distance_at(track.points).min() >= PATH_CLEARANCE_M - 0.1  # densified along straight edges
    assert footprint_clearance(grid, track.start_pose, ChairParams()) > 0.3
    assert track.length > 20.0
    exterior = grid.cells[0, 0]
    assert exterior in (OCCUPIED, UNKNOWN)
    if exterior == UNKNOWN:  # walls drawn around the free space: the free cells never touch the unknown
        free = grid.free
        for axis in (0, 1):
            for shift in (1, -1):
                assert not (np.roll(free, shift, axis=axis) & (grid.cells == UNKNOWN)).any()


def test_the_same_kind_and_seed_give_the_same_world_and_only_the_symmetric_one_is() -> None:
    a, b, c = generate_world("l_hall", 5), generate_world("l_hall", 5), generate_world("l_hall", 6)
    np.testing.assert_array_equal(a.grid.cells, b.grid.cells)
    assert a.grid.cells.shape != c.grid.cells.shape or not np.array_equal(a.grid.cells, c.grid.cells)
    for kind in KINDS:
        world = generate_world(kind, 0)
        occupied = world.grid.occupied
        half_turn = np.array_equal(occupied, occupied[::-1, ::-1])
        assert half_turn == world.symmetric, kind  # the alcove breaks a plain rectangle's half turn
    assert {k for k, _ in world_set(30)} == set(KINDS) and len(world_set(30)) == 30


def test_bad_kinds_and_seeds_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(InputError, match="kind must be one of"):
        generate_world("castle", 0)
    with pytest.raises(InputError, match="seed must be an integer >= 0"):
        generate_world("room", -1)
    assert main(["map", "generate", "all", "--count", "3", "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{k}_0.{ext}" for k in KINDS[:3] for ext in ("yaml", "pgm", "csv"))
    assert main(["map", "generate", "room", "--seed", "-2", "--out", str(tmp_path)]) == 2
    assert "--seed: must be >= 0" in capsys.readouterr().err


def test_the_sweep_localises_on_generated_worlds_and_judges_each_run(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """The quick sweep: two generated worlds, known start, 25 s each. The verdicts are the issue's
    figures applied to each run's summary; the worlds stay on disk for replay with tandem sim."""
    import json

    from tandem.console.sweep_cmd import Case, verdict

    code = main(["sweep", "--worlds", "2", "--world-seed", "7", "--seeds", "1", "--start", "known",
                 "--max-lap-time", "25", "--out", str(tmp_path), "--no-progress"])
    out = capsys.readouterr().out
    result = json.loads((tmp_path / "sweep.json").read_text())
    assert result["runs"] == 2 and code == (0 if result["passed"] == 2 else 1)
    assert [row["world"] for row in result["rows"]] == [f"{kind}_7" for kind in KINDS[:2]]  # --world-seed
    for row in result["rows"]:
        loc = row["localisation"]
        assert loc["converged_after_s"] is not None and loc["max_error_m"] < 0.5  # tracked, never lost the truth
        assert loc["time_lost_s"] == 0.0 and loc["wrong_but_converged_s"] == 0.0
        assert (tmp_path / "worlds" / f"{row['world']}.yaml").is_file()
    assert "known start:" in out and (tmp_path / "sweep.md").read_text().startswith("| world |")
    known = Case("w", "m.yaml", "p.csv", 0, "known")
    assert verdict(known, {"converged_after_s": 0.1, "position_rmse_m": 0.04, "yaw_rmse_deg": 1.0, "max_error_m": 0.1})[0]
    assert "error reached 0.70 m" in verdict(known, {"converged_after_s": 0.1, "position_rmse_m": 0.04,
                                                     "yaw_rmse_deg": 1.0, "max_error_m": 0.7})[1]
    diverged = Case("w", "m.yaml", "p.csv", 0, "global")
    assert "then the error reached 9.00 m" in verdict(diverged, {"converged_after_s": 3.0, "max_error_m": 9.0,
                                                                 "diverged_after_s": 40.0})[1]
    symmetric = Case("s", "m.yaml", "p.csv", 0, "global", symmetric=True)
    assert verdict(symmetric, {"converged_after_s": None, "wrong_but_converged_s": 0.0})[0]  # said so
    assert not verdict(symmetric, {"converged_after_s": None, "wrong_but_converged_s": 3.0})[0]  # confidently wrong
    assert main(["sweep", "--worlds", "0", "--out", str(tmp_path)]) == 2
    assert "nothing to sweep" in capsys.readouterr().err


REPO_ROOT = Path(__file__).resolve().parents[1]
TURTLEBOT3_MAP = REPO_ROOT.parent / "shared" / "data" / "ros_maps" / "turtlebot3_map.yaml"


@pytest.mark.skipif(not TURTLEBOT3_MAP.is_file(), reason=f"shared ROS maps not found at {TURTLEBOT3_MAP.parent}")
def test_a_map_made_for_a_turtlebot3_is_swept_with_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The chair cannot fit between the turtlebot3 map's pillars (its loop keeps 0.35 m); the
    Burger with its LDS-01 does, and AMCL with the chair's parameters tracks it."""
    from tandem.chair_runtime.sim.robots import robot

    loop = REPO_ROOT / "tests" / "data" / "turtlebot3_loop.csv"
    grid, track = load_map(TURTLEBOT3_MAP), Track.from_csv(loop)
    assert footprint_clearance(grid, track.start_pose, ChairParams()) <= 0.0  # the chair does not fit
    assert footprint_clearance(grid, track.start_pose, robot("turtlebot3").body) > 0.2
    code = main(["sweep", "--worlds", "0", "--robot", "turtlebot3", "--assist", "none", "--start", "known",
                 "--seeds", "1", "--max-lap-time", "40", "--map", f"{TURTLEBOT3_MAP}:{loop}",
                 "--out", str(tmp_path / "new"), "--no-progress", "--json"])  # no worlds written: made all the same
    row = json.loads(capsys.readouterr().out)["rows"][0]
    assert json.loads((tmp_path / "new" / "sweep.json").read_text())["rows"][0] == row
    assert code == 0 and row["ok"] and row["robot"] == "turtlebot3" and row["collisions"] == 0
    loc = row["localisation"]
    assert loc["position_rmse_m"] < 0.05 and loc["max_error_m"] < 0.5 and loc["time_lost_s"] == 0.0
    assert main(["sweep", "--worlds", "1", "--robot", "segway", "--out", str(tmp_path / "x")]) == 2
    assert "robot: must be one of arta, turtlebot3, got 'segway'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_global_start_reports_when_the_scans_told_the_truth_from_its_twins(tmp_path) -> None:
    """In a room symmetric under a half turn the scans never favour the truth over its twin (the
    filter finds it, and it stays unresolved); in a room that is not, they soon do."""
    from tandem.chair_runtime.session import SessionConfig, run_session
    from tandem.console.sweep_cmd import Case, verdict

    found = {}
    for kind in ("symmetric", "room"):
        yaml_path, csv_path = write_world(generate_world(kind, 0), tmp_path)
        config = SessionConfig(track="path", laps=1, assist="human", seed=0, localise="global",
                               map_yaml=str(yaml_path), path_csv=str(csv_path), max_lap_time_s=25.0)
        found[kind] = run_session(config).summary()["localisation"]
    assert found["symmetric"]["twins_found"] >= 1 and found["symmetric"]["twins_resolved_after_s"] is None
    assert found["room"]["twins_found"] >= 1 and found["room"]["twins_resolved_after_s"] < 10.0
    note = verdict(Case("s", "m.yaml", "p.csv", 0, "global"), {"converged_after_s": None, **found["symmetric"]})[1]
    assert note.endswith(f"from the {found['symmetric']['twins_found']} twin(s) the filter found never")
