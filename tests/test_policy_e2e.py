"""The learned policy in the simulated HRI loop: what it commands is what the log replays.

A policy trained on a tiny synthetic demonstration drives a few seconds of the simulated lab
(``--assist learned``: the assistant's device is off and HIP2 is the policy's command). The
logged command at tick i must equal the policy's offline prediction from the replayed features
of tick i − 1 (the observation a tick acts on is the state at its start), up to the log's
rounding of ranges to 0.1 mm.

"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.policy import AssistancePolicy, FeatureOptions, load_model
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.policy.training import demonstration, train_policy
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.session import CONTROL_DT, SessionConfig, run_session
from tandem.console.cli import main
from tests.test_train_cli import tiny_session

SIM_SECONDS = 3.0


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> AssistancePolicy:
    root = tmp_path_factory.mktemp("e2e")
    tiny_session(root / "demo.mcap", seed=0)
    return train_policy(demonstration([read_session(root / "demo.mcap")], FeatureOptions()))


def learned_run(policy: AssistancePolicy, out: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw offline predictions from tick i − 1's replayed features, logged command, logged HIP2) for ticks 1…

    The scan of t = 0 is logged with the first tick, so every row has a scan to replay.
    """
    config = SessionConfig(assist="learned", laps=1, max_lap_time_s=SIM_SECONDS, model_path="in-memory")
    result = run_session(config, out=out, policy=policy)
    assert not result.completed and result.sim_time_s > SIM_SECONDS
    log = read_session(out)
    assert log.info.assist.value == "learned"
    offline = policy.predict(replay_features(log, policy.feature_options))
    return offline[:-1], log.haptics["assistant_intent"][1:], log.haptics["hip2"][1:]


def test_the_policy_command_becomes_hip2_and_matches_the_replay(policy: AssistancePolicy, tmp_path: Path) -> None:
    expected, command, hip2 = learned_run(policy, tmp_path / "hri.mcap")
    assert np.abs(command).max() > 0.05  # it did assist
    np.testing.assert_allclose(command[1:], expected[1:], atol=2e-3)
    # HRI: the device is off, so HIP2 sits where the policy puts it
    np.testing.assert_allclose(hip2, command, atol=1e-6)


def test_smoothing_filters_the_live_command_at_the_control_rate(policy: AssistancePolicy, tmp_path: Path) -> None:
    tau = 0.2
    smooth = AssistancePolicy(policy.gp, feature_options=policy.feature_options, scaling=policy.scaling,
                              smoothing_time_constant=tau, training_features=policy.training_features)
    raw, command, _ = learned_run(smooth, tmp_path / "smooth.mcap")
    k = -np.expm1(-CONTROL_DT / tau)
    y, want = command[0], np.empty_like(raw[1:])  # tick 1 acted on the unlogged scan: start there
    for i, u in enumerate(raw[1:]):
        y = y + k * (u - y)
        want[i] = y
    assert np.abs(np.diff(command, axis=0)).max() < k * 2.0 + 1e-9  # a lag, not a pass-through
    np.testing.assert_allclose(command[1:], want, atol=2e-3)


def test_sim_cli_drives_with_a_trained_model_file(policy: AssistancePolicy, tmp_path: Path) -> None:
    from tandem.chair_runtime.policy import save_model

    model = tmp_path / "m.npz"
    save_model(model, policy)
    assert load_model(model).gp.X_train_.shape == policy.gp.X_train_.shape
    out = tmp_path / "cli.mcap"
    code = main(["sim", "--assist", "learned", "--model", str(model), "--laps", "1",
                 "--max-lap-time", "1", "--out", str(out), "--json"])
    assert code == 0
    log = read_session(out)
    assert log.info.model == str(model) and np.abs(log.haptics["hip2"]).max() > 0.0


