"""End to end: the simulated chair localising itself (scan matcher / wheel odometry + AMCL) in a
session, scored against ground truth by the session's own summary. Laps are cut short
(max_lap_time_s) to keep this fast; full-lap numbers are in the issue report."""

from __future__ import annotations

import json
from pathlib import Path

from chair_runtime.session import SessionConfig, run_session
from console.cli import main

DEPOT = Path("/work/shared/data/ros_maps/nav2_depot.yaml")
DEPOT_LOOP = Path(__file__).parent / "data" / "depot_loop.csv"


def test_lab_figure8_from_the_known_start_tracks_within_centimetres() -> None:
    result = run_session(SessionConfig(assist="none", laps=1, localise="known", max_lap_time_s=15.0))
    loc = result.summary()["localisation"]
    assert result.sim_time_s > 14.0  # it drove (and was cut short), it did not stop at once
    assert loc["converged_after_s"] is not None and loc["converged_after_s"] < 1.0
    assert loc["position_rmse_m"] < 0.06  # full laps measure 2.5–3.5 cm
    assert loc["yaw_rmse_deg"] < 1.5


def test_cli_localises_on_a_ros_map_with_a_csv_path(capsys) -> None:
    code = main(["sim", "--map", str(DEPOT), "--path", str(DEPOT_LOOP), "--localise", "--laps", "1",
                 "--assist", "none", "--max-lap-time", "12", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    loc = summary["localisation"]
    assert summary["collisions"] == 0
    assert loc["converged_after_s"] is not None and loc["converged_after_s"] < 1.0
    assert loc["position_rmse_m"] < 0.1 and loc["yaw_rmse_deg"] < 2.0
