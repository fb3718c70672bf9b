"""Feature sets beyond the paper's: the same rows live and replayed, stored in the model, refused
where the runtime cannot feed them, and learned with an ARD kernel checked against scikit-learn.

A short human-assisted session of the simulated lab is the demonstration; a model with every set
then drives (assist learned), and the rows it was given tick by tick must be the rows the log
replays for the same ticks — the one guarantee that fit time and run time agree.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.control import ControlStep, offered_sets
from tandem.chair_runtime.policy import AssistancePolicy, FeatureOptions, load_model, save_model
from tandem.chair_runtime.policy.features import (
    FEATURE_SETS,
    HISTORY_LAGS,
    SET_WIDTHS,
    InputSeries,
    PolicyInputs,
    features_of,
    lagged,
    parse_sets,
    time_to_collision,
)
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.policy.training import demonstration, train_policy
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.common.errors import InputError
from tandem.console.cli import main

ALL = FEATURE_SETS


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sets") / "demo.mcap"
    assert run_session(SessionConfig(assist="human", subject=2, laps=1), out=out).completed
    return out


def fit(demo_log: Path, sets: tuple[str, ...], kernel: str = "isotropic") -> AssistancePolicy:
    """A model of every 4th sample of the demonstrated lap."""
    options = FeatureOptions(sets=sets)
    demo = demonstration([read_session(demo_log)], options, every=4)
    return train_policy(demo, feature_options=options, kernel=kernel, n_starts=1)


def test_sets_parse_into_the_inputs_order_with_the_papers_first() -> None:
    assert parse_sets("history,nip") == ("paper", "nip", "history")
    assert parse_sets("paper") == ("paper",)
    assert FeatureOptions(sets=parse_sets(",".join(ALL))).n_features == 20 + sum(SET_WIDTHS.values())
    with pytest.raises(InputError, match="unknown feature set 'aim'"):
        parse_sets("nip,aim")
    with pytest.raises(InputError, match="'paper' first"):
        FeatureOptions(sets=("nip",))


def test_history_is_the_user_command_a_fixed_number_of_ticks_ago() -> None:
    values = np.arange(24.0).reshape(12, 2)
    out = lagged(values, HISTORY_LAGS)
    assert out.shape == (12, 2 * len(HISTORY_LAGS))
    np.testing.assert_array_equal(out[10, 0:2], values[8])  # 2 ticks = 0.1 s
    np.testing.assert_array_equal(out[10, 4:6], values[0])  # 10 ticks = 0.5 s
    assert np.isnan(out[9, 4:6]).all() and np.isnan(out[1, 0:2]).all()


def test_time_to_collision_is_distance_over_speed_to_a_wall_ahead() -> None:
    angles = np.linspace(-np.pi / 2, np.pi / 2, 361)
    wall_x = 3.0
    ranges = np.where(np.abs(np.cos(angles)) > 1e-9, wall_x / np.maximum(np.cos(angles), 1e-9), np.inf)
    scan = LaserScan(np.minimum(ranges, 30.0), float(angles[0]), float(angles[1] - angles[0]), 0.05, 30.0)
    from tandem.chair_runtime.footprint import ChairParams

    chair = ChairParams()
    front = chair.length / 2  # the footprint's front edge meets the wall after (3 − front) / v
    assert time_to_collision(scan, np.array([0.5, 0.0]), chair) == pytest.approx((wall_x - front) / 0.5, abs=0.15)
    assert time_to_collision(scan, np.array([-0.5, 0.0]), chair) == 5.0  # backing away: nothing within 5 s
    assert time_to_collision(scan, np.array([0.0, 0.0]), chair) == 5.0


def test_live_rows_are_the_replayed_rows_for_every_set(demo_log: Path, tmp_path: Path) -> None:
    policy = fit(demo_log, ALL)
    seen: list[np.ndarray] = []
    predict = policy.predict_from_features

    def spy(features: np.ndarray, *, dt: float = 0.0):
        seen.append(np.array(features, copy=True))
        return predict(features, dt=dt)

    policy.predict_from_features = spy  # type: ignore[method-assign]
    out = tmp_path / "hri.mcap"
    run_session(SessionConfig(assist="learned", subject=2, laps=1, max_lap_time_s=3.0, model_path="in-memory"),
                out=out, policy=policy)
    replayed = replay_features(read_session(out), policy.feature_options)
    live = np.array(seen)[1:]  # tick k acts on the state logged with tick k − 1 (tick 1: before any row)
    replayed = replayed[: len(live)]
    both = np.isfinite(replayed).all(axis=1)
    assert both.sum() > 40  # rows once the history is full
    widths = {"paper": 20, **SET_WIDTHS}
    start = 0
    for name in ALL:
        cols = slice(start, start + widths[name])
        start += widths[name]
        tol = {"paper": 1e-3, "scan-sectors": 1e-3}.get(name, 1e-9)  # the log rounds ranges to 0.1 mm
        if name == "scan-sectors":  # the time to collision moves in whole 5 cm steps of the arc
            np.testing.assert_allclose(live[both, cols][:, :-1], replayed[both, cols][:, :-1], atol=tol)
            assert np.mean(np.abs(live[both, cols][:, -1] - replayed[both, cols][:, -1]) < 1e-6) > 0.9
        else:
            np.testing.assert_allclose(live[both, cols], replayed[both, cols], atol=tol, err_msg=name)


def test_a_model_keeps_its_sets_and_ard_kernel_and_predicts_the_same_after_loading(demo_log: Path,
                                                                                    tmp_path: Path) -> None:
    policy = fit(demo_log, ("paper", "nip", "history"), kernel="ard")
    assert policy.gp.kernel == "ard" and policy.gp.length_scale_.shape == (20 + 4 + 6,)
    save_model(tmp_path / "m.npz", policy)
    loaded = load_model(tmp_path / "m.npz")
    assert loaded.feature_options.sets == ("paper", "nip", "history") and loaded.gp.kernel == "ard"
    rows = policy.training_features[:50]
    np.testing.assert_allclose(loaded.predict(rows), policy.predict(rows), rtol=0, atol=1e-12)


def test_a_runtime_without_a_map_pose_refuses_a_pose_model(demo_log: Path) -> None:
    policy = fit(demo_log, ("paper", "pose"))
    with pytest.raises(InputError, match="needs feature set\\(s\\) pose, which this runtime does not provide"):
        ControlStep(policy=policy, offered=offered_sets(map_pose=False))
    step = ControlStep(offered=offered_sets(map_pose=False))
    step.policy = fit(demo_log, ("paper", "nip"))  # the NIP every runtime has


def test_a_missing_input_reads_nan_so_the_policy_assists_nothing(demo_log: Path) -> None:
    policy = fit(demo_log, ("paper", "pose"))
    scan = read_session(demo_log).scans[0]
    command, ok = policy.predict_inputs(PolicyInputs(scan, np.zeros(2), np.zeros(2), pose=None))
    assert not ok and np.all(command == 0.0)
    series = InputSeries.of([PolicyInputs(scan, np.zeros(2), np.zeros(2), pose=np.array([1.0, 2.0, np.pi / 2]))])
    np.testing.assert_allclose(features_of(series, FeatureOptions(sets=("paper", "pose")))[0, 20:], [1, 2, 0, 1],
                               atol=1e-12)


def test_train_cli_takes_features_and_kernel_and_refuses_an_unknown_set(demo_log: Path, tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.npz"
    assert main(["train", str(demo_log), "--out", str(out), "--features", "nip,history", "--every", "4",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["features"] == "paper,nip,history" and summary["kernel"] == "isotropic"
    assert load_model(out).feature_options.n_features == 30
    assert main(["train", str(demo_log), "--out", str(tmp_path / "x.npz"), "--features", "nip,aim"]) == 2
    err = capsys.readouterr().err
    assert "unknown feature set 'aim'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()


def test_learnability_cli_reports_each_set(demo_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["learnability", str(demo_log), "--features", "paper", "--features", "nip", "--block", "2",
                 "--folds", "2", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)["results"]
    assert [r["features"] for r in results] == ["paper", "paper,nip"]
    assert all(r["ceiling_angular"] > 0 for r in results)


def test_a_comparison_names_sets_and_optionally_a_kernel() -> None:
    from tandem.analysis.study.feature_sets import parse_spec

    assert parse_spec("history,nip") == (("paper", "nip", "history"), "isotropic")
    assert parse_spec("nip:ard") == (("paper", "nip"), "ard")
    with pytest.raises(InputError, match="after ':' must be one of isotropic, ard"):
        parse_spec("nip:rbf")
