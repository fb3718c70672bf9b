"""The headless session runner, end to end: `tandem sim` → MCAP → the one reader."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tandem.chair_runtime.recording import TOPIC_CAMERA, TOPIC_POSE, TOPIC_SCAN, read_session
from tandem.chair_runtime.session import SessionConfig, SimulatedSession, localisation_summary, run_session
from tandem.chair_runtime.sim.lasers import ARTA_RIG, scan_lasers
from tandem.common.errors import InputError
from tandem.map_tools.world import load_world


def tandem(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tandem.console", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sim") / "s.mcap"
    proc = tandem("sim", "--laps", "1", "--subject", "2", "--seed", "1", "--camera", "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


def test_json_summary_has_the_documented_keys(recorded) -> None:
    _, summary = recorded
    assert {"laps", "sim_time_s", "wall_time_s", "session"} <= set(summary)
    (lap,) = summary["laps"]
    assert set(lap) == {"lap_time_s", "collisions", "mean_obstacle_distance_m", "min_obstacle_distance_m"}
    assert 10.0 < lap["lap_time_s"] < 120.0
    assert 0.0 <= lap["min_obstacle_distance_m"] <= lap["mean_obstacle_distance_m"]
    assert summary["session"]["subject"] == 2 and summary["session"]["assist"] == "human"
    assert summary["completed"] is True


def test_log_opens_with_the_mcap_reader_and_uses_foxglove_schemas(recorded) -> None:
    path, _ = recorded
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert schemas[TOPIC_SCAN] == "foxglove.LaserScan"
    assert schemas[TOPIC_POSE] == "foxglove.PoseInFrame"
    assert schemas[TOPIC_CAMERA] == "foxglove.CompressedImage"
    counts = summary.statistics.channel_message_counts
    by_topic = {summary.channels[cid].topic: n for cid, n in counts.items()}
    duration = summary.statistics.message_end_time * 1e-9
    assert by_topic[TOPIC_CAMERA] / duration == pytest.approx(15.0, rel=0.1)  # 15 fps
    assert by_topic[TOPIC_SCAN] / duration == pytest.approx(10.0, rel=0.1)  # combined at 10 Hz


def test_log_holds_everything_at_20_hz(recorded) -> None:
    path, summary = recorded
    log = read_session(path, with_camera=True)
    t = log.haptics["t"]
    np.testing.assert_allclose(np.diff(t), 0.05, atol=1e-9)  # 20 Hz
    for key in ("hip1", "hip1_vel", "hip2", "hip2_vel", "nip", "f_h1n", "f_h2n", "f_on", "f_d1", "f_d2", "command"):
        assert log.haptics[key].shape == (t.size, 2), key
    assert log.chair["pose"].shape == (t.size, 3)
    assert len(log.laps) == 1 and log.laps[0].lap_time_s == pytest.approx(summary["laps"][0]["lap_time_s"], abs=1e-3)
    assert log.info.track == "figure8" and log.info.phase == "session"
    assert log.camera[0][1][:2] == b"\xff\xd8"  # JPEG
    # the rendered forces respect the device limit (9 N)
    assert np.linalg.norm(log.haptics["f_d1"], axis=1).max() <= 9.0 + 1e-9
    # the chair ran the figure-8: it went round both obstacles (x spans the two lobes)
    assert log.chair["pose"][:, 0].min() < 2.5 and log.chair["pose"][:, 0].max() > 6.5


def test_same_subject_and_seed_reproduce_the_session() -> None:
    cfg = SessionConfig(laps=1, subject=4, seed=9, max_lap_time_s=6.0)
    a, b = run_session(cfg), run_session(cfg)
    assert a.sim_time_s == b.sim_time_s
    sa, sb = SimulatedSession(cfg), SimulatedSession(cfg)
    for _ in range(40):
        ta, tb = sa.tick(), sb.tick()
    assert ta.chair == tb.chair and ta.haptics == tb.haptics
    sc = SimulatedSession(SessionConfig(laps=1, subject=4, seed=10))
    for _ in range(40):
        tc = sc.tick()
    assert tc.haptics != ta.haptics  # another seed, other noise


def test_a_lap_that_does_not_finish_stops_at_the_time_limit() -> None:
    result = run_session(SessionConfig(laps=1, subject=1, max_lap_time_s=3.0))
    assert not result.completed and result.laps == []
    assert result.sim_time_s == pytest.approx(3.05, abs=0.06)


def test_batched_unsynchronised_laser_casting_equals_one_laser_at_a_time() -> None:
    grid = load_world("lab").rasterise(0.05)
    poses = [np.array([3.0, 1.8, 0.1]), np.array([3.05, 1.81, 0.12]), np.array([3.1, 1.82, 0.14])]
    batch = scan_lasers(list(ARTA_RIG.lasers), grid, poses, [0.0, 0.025, 0.05], None)
    for laser, pose, stamp, got in zip(ARTA_RIG.lasers, poses, [0.0, 0.025, 0.05], batch):
        want = laser.scan(grid, pose, stamp, None)
        np.testing.assert_array_equal(got.ranges, want.ranges)
        assert got.stamp == stamp and got.frame == laser.mount.frame


def test_localisation_summary_finds_convergence_and_recovery() -> None:
    t = np.arange(0, 60, 0.1)
    pos = np.where(t < 5, 1.0, 0.03)  # converges at 5 s
    pos = np.where((t >= 30) & (t < 40), 2.0, pos)  # kidnapped at 30 s, recovered at 40 s
    errors = [(ti, pi, 0.01) for ti, pi in zip(t, pos)]
    out = localisation_summary(errors, kidnap_at_s=30.0)
    assert out["converged_after_s"] == pytest.approx(5.0, abs=0.11)
    assert out["recovered_after_s"] == pytest.approx(10.0, abs=0.11)
    assert out["position_rmse_m"] == pytest.approx(0.03, abs=1e-9)
    assert out["yaw_rmse_deg"] == pytest.approx(np.degrees(0.01), abs=1e-3)
    assert out["recovered_within_30s"] is True
    late = localisation_summary([(ti, 2.0 if ti >= 30 else pi, 0.01) for ti, pi in zip(t, pos)], kidnap_at_s=30.0)
    assert late["recovered_after_s"] is None and late["recovered_within_30s"] is False


def test_localisation_summary_says_when_the_estimate_diverged_and_how_honest_its_health_was() -> None:
    """The hall of issue #17: tracked to 9 cm, then 4 m away for good while the filter said it was
    fine. converged_after_s stays what it was; the summary now says it diverged, and for how long
    the localiser called a wrong pose converged."""
    t = np.arange(0, 100, 0.1)
    pos = np.where(t < 52, 0.05, 4.0)
    health = np.where(t < 52, "converged", np.where(t < 60, "converged", "lost"))
    out = localisation_summary([(ti, pi, 0.01, hi) for ti, pi, hi in zip(t, pos, health)])
    assert out["converged_after_s"] == pytest.approx(0.0)
    assert out["diverged_after_s"] == pytest.approx(52.0, abs=0.11)
    assert out["max_error_m"] == pytest.approx(4.0)
    assert out["wrong_but_converged_s"] == pytest.approx(8.0, abs=0.11)  # 52 … 60 s: the worst case
    assert out["time_lost_s"] == pytest.approx(40.0, abs=0.11) and out["time_uncertain_s"] == 0.0
    steady = localisation_summary([(ti, 0.03, 0.01, "converged") for ti in t])
    assert steady["diverged_after_s"] is None and steady["wrong_but_converged_s"] == 0.0


def test_localisation_summary_on_the_session_clock() -> None:
    """Scan times as the session makes them, a running sum of PHYSICS_DT: a 2 s window may span
    2 s minus an ulp, which must still count (it once pushed every convergence to 14.4 s)."""
    t, times = 0.0, []
    for k in range(1, 400):
        t += 0.025
        if k % 4 == 0:
            times.append(t)
    t = np.array(times)
    errors = [(ti, 1.0 if ti < 3.6 - 1e-9 else 0.03, 0.01) for ti in t]
    assert localisation_summary(errors)["converged_after_s"] == pytest.approx(3.6)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--map", "x.yaml"], "--map and --path go together"),
        (["--assist", "learned"], "needs --model"),
        (["--laps", "0"], "--laps"),
        (["--unmapped", "-1"], "--unmapped"),
        (["--world", "/nonexistent/world.yaml"], "world.yaml"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(args: list[str], message: str) -> None:
    proc = tandem("sim", *args)
    assert proc.returncode == 2
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_path_off_its_map_is_refused_naming_the_csv(tmp_path) -> None:
    from tandem.map_tools.ros_map import save_map
    from tandem.map_tools.world import load_world

    save_map(load_world("lab").rasterise(resolution=0.05), tmp_path / "lab.yaml")
    (tmp_path / "off.csv").write_text("x,y\n100,100\n101,100\n101,101\n100,101\n")
    with pytest.raises(InputError, match=r"off\.csv: the path leaves the map .*lab\.yaml at \(100\.00, 100\.00\)"):
        run_session(SessionConfig(map_yaml=str(tmp_path / "lab.yaml"), path_csv=str(tmp_path / "off.csv")))
    (tmp_path / "wall.csv").write_text("x,y\n0.0,0.0\n2,0.0\n2,2\n0.0,2\n")  # starts in the corner wall
    with pytest.raises(InputError, match=r"wall\.csv: the chair does not fit at the path's start"):
        run_session(SessionConfig(map_yaml=str(tmp_path / "lab.yaml"), path_csv=str(tmp_path / "wall.csv")))


def test_twin_resolved_after_sums_the_filter_log_odds_of_truth_over_twin() -> None:
    """The scans tell the truth from its twin (the truth's pose moved 10 m along x) once the
    running sum of their log-likelihood difference passes log 9; never, if it does not; at once,
    where the twin stands in a wall (−inf)."""
    from tandem.chair_runtime.session import twin_resolved_after

    def log_likelihood(poses: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        return np.where(poses[:, 0] > 5.0, -endpoints[0, 0], 0.0)  # the twin loses endpoints[0, 0] a scan

    truth, twin = np.zeros(3), np.array([10.0, 0.0, 0.0])

    def steps(evidence: list[float]) -> list:
        return [(float(t), truth, np.array([[a, 0.0]]), 8.0) for t, a in enumerate(evidence)]

    assert twin_resolved_after(steps([0.0, 0.5, 1.0, 1.0, 1.0]), twin, log_likelihood) == 3.0  # 2.5 > log 9 = 2.2
    assert twin_resolved_after(steps([0.0, 0.5, 1.0, -1.0, 1.0]), twin, log_likelihood) is None  # 1.5 at most
    assert twin_resolved_after(steps([0.0, np.inf, 0.0]), twin, log_likelihood) == 1.0


def test_a_world_out_of_date_with_its_map_has_boxes_only_the_lasers_see() -> None:
    """``unmapped``: boxes in the world, off the track, that the chair's map does not have. The
    chair, its lasers and the camera live in the world; AMCL localises on the map."""
    from tandem.chair_runtime.session import UNMAPPED_HEIGHT_M, load_setting
    from tandem.map_tools.generator import PATH_CLEARANCE_M

    plain = load_setting(SessionConfig())
    session = SimulatedSession(SessionConfig(unmapped=6, localise="known", seed=3))
    setting = session.setting
    np.testing.assert_array_equal(setting.map.cells, plain.grid.cells)  # the map as it was
    added = setting.grid.occupied & ~setting.map.occupied
    assert added.sum() >= 6 * 6 * 6 and not (setting.map.occupied & ~setting.grid.occupied).any()
    assert (setting.heights[added] == UNMAPPED_HEIGHT_M).all()  # the camera sees them too
    rows, cols = np.nonzero(added)
    centres = setting.grid.cell_to_world(np.stack([cols, rows], axis=-1).astype(float))
    track = setting.track.point_at(np.linspace(0.0, setting.track.length, 2000))
    nearest = np.min(np.linalg.norm(centres[:, None, :] - track[None, :, :], axis=-1), axis=1)
    assert nearest.min() >= 1.2 * PATH_CLEARANCE_M - 2 * setting.grid.resolution  # off the track
    assert session.localiser.amcl.field.grid is setting.map and session.io.grid is setting.grid
    assert session.session_info().unmapped == 6
    # the lasers see them: the first scan differs from one in the map as it was
    first = SimulatedSession(SessionConfig(localise="known", seed=3)).scan.ranges
    assert not np.allclose(session.scan.ranges, first, equal_nan=True)
    # the same seed, the same boxes; another seed, others
    again = load_setting(SessionConfig(unmapped=6, seed=3))
    np.testing.assert_array_equal(again.grid.cells, setting.grid.cells)
    assert not np.array_equal(load_setting(SessionConfig(unmapped=6, seed=4)).grid.cells, setting.grid.cells)
    with pytest.raises(InputError, match="unmapped"):
        SessionConfig(unmapped=-1)
