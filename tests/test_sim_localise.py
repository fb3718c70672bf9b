"""End to end: the simulated chair localising itself (scan matcher / wheel odometry + AMCL) in a
session, scored against ground truth by the session's own summary. The quick tests cut laps
short (max_lap_time_s); the slow ones check issue #4's criteria on full laps: lab kidnap
recovery within 30 s, global localisation within 15 s in the lab and in the nav2 depot, and
≤ 5 cm tracking on the depot loop."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.console.cli import main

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


# -- issue #4's criteria, full laps (slow: about 40 s together) -----------------------------------
def _localisation(**config) -> dict:
    return run_session(SessionConfig(assist="human", **config)).summary()["localisation"]


@pytest.mark.parametrize("seed", [0, 3])
def test_boxes_the_map_does_not_show_do_not_throw_the_estimate_off(seed: int) -> None:
    """A map out of date (``unmapped``: five boxes in the lab, off the track). Before the chair
    left out the beams they stop (``AmclParams.short_beam_skip``), recovery read them as a kidnap
    and in seed 0 a random pose that fitted the boxes better took over at 29.2 s: 5.25 m off,
    said converged."""
    loc = _localisation(laps=1, localise="known", seed=seed, unmapped=5, max_lap_time_s=35.0)
    assert loc["max_error_m"] < 0.2 and loc["wrong_but_converged_s"] == 0.0, loc
    assert loc["position_rmse_m"] < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lab_kidnap_recovers_within_30_s(seed: int) -> None:
    """Teleported at 20 s, in every seed: the first chair pose after 20 s is near the figure-8's
    crossing, so the chair is carried little but turned 70–80°, and the lab is almost the same
    room turned by 180° (only the table and the pillars' shapes tell them apart)."""
    loc = _localisation(laps=2, localise="known", kidnap_at_s=20.0, seed=seed)
    assert loc["recovered_within_30s"], loc
    assert loc["position_rmse_m"] < 0.08 and loc["yaw_rmse_deg"] < 2.0  # incl. the seconds after recovery


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_lab_global_localisation_converges_within_15_s(seed: int) -> None:
    loc = _localisation(laps=1, localise="global", seed=seed, max_lap_time_s=20.0)
    assert loc["converged_after_s"] is not None and loc["converged_after_s"] < 15.0, loc
    assert loc["position_rmse_m"] < 0.05


@pytest.mark.slow
def test_depot_loop_from_the_known_start_tracks_within_5_cm() -> None:
    loc = _localisation(map_yaml=str(DEPOT), path_csv=str(DEPOT_LOOP), laps=1, localise="known")
    assert loc["converged_after_s"] is not None and loc["converged_after_s"] < 1.0
    assert loc["position_rmse_m"] <= 0.05 and loc["yaw_rmse_deg"] <= 2.0, loc


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_depot_global_localisation_converges_within_15_s(seed: int) -> None:
    loc = _localisation(map_yaml=str(DEPOT), path_csv=str(DEPOT_LOOP), laps=1, localise="global", seed=seed,
                        max_lap_time_s=25.0)
    assert loc["converged_after_s"] is not None and loc["converged_after_s"] < 15.0, loc
    assert loc["position_rmse_m"] < 0.06
