"""The learnability ceiling: block folds, cross-validation against sklearn, and `tandem learnability`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.linear_model import LinearRegression
from sklearn.model_selection import PredefinedSplit, cross_val_predict

from tandem.chair_runtime.policy.learnability import assess_learnability, block_folds, cross_validated_rmse, n_fits
from tandem.common.errors import InputError
from tandem.console.cli import main
from tests.test_train_cli import N_LAP_SAMPLES, tiny_session


def test_block_folds_deal_contiguous_blocks_round_robin_and_never_span_sessions() -> None:
    t = np.concatenate([np.arange(0.0, 3.0, 0.5), np.arange(0.0, 2.0, 0.5)])  # two sessions from t = 0
    group = np.array([0] * 6 + [1] * 4)
    folds = block_folds(t, group, block_s=1.0, n_folds=3)
    # session 0: blocks [0,1) [1,2) [2,3) → folds 0 1 2; session 1 continues the deal: 0 1
    assert folds.tolist() == [0, 0, 1, 1, 2, 2, 0, 0, 1, 1]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"block_s": 0.0, "n_folds": 3}, "block_s"), ({"block_s": 1.0, "n_folds": 1}, "n_folds"),
     ({"block_s": 1.0, "n_folds": True}, "n_folds")],
)
def test_block_folds_reject_bad_options(kwargs: dict, message: str) -> None:
    with pytest.raises(InputError, match=message):
        block_folds(np.arange(4.0), np.zeros(4), **kwargs)


def test_cross_validated_rmse_equals_sklearns_predefined_split() -> None:
    rng = np.random.default_rng(0)
    X = rng.standard_normal((120, 3))
    Y = np.column_stack([X @ [1.0, -2.0, 0.5], np.sin(X[:, 0])]) + 0.1 * rng.standard_normal((120, 2))
    folds = block_folds(np.arange(120) / 20.0, np.zeros(120), block_s=1.0, n_folds=4)
    ours = cross_validated_rmse(X, Y, folds, LinearRegression)
    split = PredefinedSplit(folds)
    ref = [np.sqrt(np.mean((cross_val_predict(LinearRegression(), X, Y[:, k], cv=split) - Y[:, k]) ** 2)) for k in range(2)]
    np.testing.assert_allclose(ours, ref, rtol=1e-12)


def test_cross_validated_rmse_needs_two_folds() -> None:
    with pytest.raises(InputError, match="only 1 fold"):
        cross_validated_rmse(np.zeros((10, 1)), np.zeros((10, 2)), np.zeros(10, dtype=int), LinearRegression)


def test_a_target_driven_by_a_hidden_state_shows_as_a_gap_the_aim_closes() -> None:
    """y = smooth(x) + hidden: the feature-only ceiling keeps the hidden part, the aim removes it."""
    rng = np.random.default_rng(1)
    n = 1200
    t = np.arange(n) / 20.0
    X = np.column_stack([np.sin(0.3 * t), np.cos(0.2 * t), rng.standard_normal(n)])
    hidden = np.zeros(n)  # smooth noise (OU, τ = 0.5 s, std 0.3) the feature knows nothing of
    a = np.exp(-0.05 / 0.5)
    for i in range(1, n):
        hidden[i] = a * hidden[i - 1] + 0.3 * np.sqrt(1 - a * a) * rng.standard_normal()
    Y = np.column_stack([0.5 * X[:, 0], X[:, 1] ** 2 + hidden])
    aim = np.column_stack([np.zeros(n), hidden])
    calls = []
    result = assess_learnability(X, Y, block_folds(t, np.zeros(n), block_s=5.0, n_folds=4), aim=aim, block_s=5.0,
                                 on_fit=lambda: calls.append(1))
    assert len(calls) == n_fits(4, True)
    assert result.linear[0] < 1e-2  # linear axis: exactly linear in the feature
    assert result.with_aim[1] < 0.5 * result.ceiling[1]  # the hidden walk is what the feature lacks
    assert result.ceiling[1] > 0.5 * hidden.std()
    np.testing.assert_allclose(result.target_std, Y.std(axis=0))


def test_assess_learnability_rejects_non_finite_rows() -> None:
    X = np.ones((10, 2))
    X[3, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        assess_learnability(X, np.zeros((10, 2)), np.arange(10) % 2)


def test_cli_reports_every_row_and_refuses_unassisted_sessions(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    demo, none = tmp_path / "demo.mcap", tmp_path / "none.mcap"
    tiny_session(demo, seed=0)
    tiny_session(none, seed=1, assist="none")
    assert main(["learnability", str(demo), "--block", "1", "--folds", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_samples"] == N_LAP_SAMPLES and out["n_folds"] == 3
    for key in ("ceiling", "linear", "with_aim", "target_std"):
        assert all(np.isfinite(out[f"{key}_{axis}"]) for axis in ("linear", "angular"))
    assert main(["learnability", str(demo), "--block", "1", "--folds", "3", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "ceiling" in text and "with_aim" in text and f"{N_LAP_SAMPLES} lap samples" in text
    assert main(["learnability", str(none)]) == 2
    assert "human assistance" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [(["--folds", "1"], "--folds: must be at least 2"), (["--block", "0"], "--block: must be > 0"),
     (["--block", "1000"], "fill only 1 of 5 folds of 1000 s blocks")],
)
def test_cli_names_the_bad_option(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str) -> None:
    demo = tmp_path / "demo.mcap"
    tiny_session(demo, seed=0)
    assert main(["learnability", str(demo), "--no-progress", *args]) == 2
    assert message in capsys.readouterr().err
