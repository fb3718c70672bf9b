"""`tandem metrics` end to end, through ``python -m tandem.console`` in a subprocess."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tandem.analysis.metrics import LAPS_TABLE_COLUMNS, METRIC_KEYS, session_metrics
from tandem.chair_runtime.policy import AssistancePolicy, FeatureOptions, GPPolicy, save_model
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.recording import read_session
from tests.test_metrics import noisy_session

REPO_ROOT = Path(__file__).resolve().parents[1]


def tandem(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tandem.console", "metrics", *map(str, args)], capture_output=True, text=True, cwd=REPO_ROOT
    )


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("runs")
    paths = [root / "s1.mcap", root / "s2.mcap"]
    for seed, path in enumerate(paths):
        noisy_session(path, seed=seed, scan_every=2)
    return paths


def test_json_lists_every_lap_with_the_metric_keys(sessions: list[Path]) -> None:
    result = tandem(sessions[0], "--json")
    assert result.returncode == 0, result.stderr
    laps = json.loads(result.stdout)
    expected = session_metrics(read_session(sessions[0]))
    assert len(laps) == 3
    for got, want in zip(laps, expected):
        assert set(got) == {"file", "lap", "track", *METRIC_KEYS} - {"rmse_linear", "rmse_angular"}
        assert got["file"] == str(sessions[0]) and got["lap"] == want.lap and got["track"] == want.track
        for key in (k for k in METRIC_KEYS if not k.startswith("rmse")):
            assert got[key] == pytest.approx(getattr(want, key), rel=1e-12)


def test_table_and_csv_cover_all_sessions(sessions: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "laps.csv"
    result = tandem(*sessions, "--csv", out)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert f"{sessions[0]}: 3 laps" in lines and f"{sessions[1]}: 3 laps" in lines
    header = next(line for line in lines if "JU" in line).split()
    assert header[:3] == ["lap", "track", "time"] and "rmse" not in " ".join(header)
    assert any(line.split()[:2] == ["3", "rectangle"] for line in lines)
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == LAPS_TABLE_COLUMNS
    assert [(Path(r["file"]).name, r["lap"], r["track"]) for r in rows] == [
        (name, lap, track) for name in ("s1.mcap", "s2.mcap")
        for lap, track in (("1", "figure8"), ("2", "figure8"), ("3", "rectangle"))
    ]
    assert rows[0]["rmse_linear"] == "" and float(rows[4]["JU"]) > 0


def test_model_replay_adds_rmse(sessions: list[Path], tmp_path: Path) -> None:
    """A GP trained on session 1's replayed features predicts session 2. The RMSE the command reports
    matches replaying the model in-process."""
    train = read_session(sessions[0])
    options = FeatureOptions()
    F = replay_features(train, options)
    keep = np.isfinite(F).all(axis=1)
    policy = AssistancePolicy.fit(F[keep][::4], train.haptics["hip2"][keep][::4], feature_options=options,
                                  gp=GPPolicy(optimize=False, length_scale=3.0))
    model = tmp_path / "model.npz"
    save_model(model, policy)

    result = tandem(sessions[1], "--model", model, "--json")
    assert result.returncode == 0, result.stderr
    laps = json.loads(result.stdout)
    test = read_session(sessions[1])
    pred = policy.predict(replay_features(test, options))
    expected = session_metrics(test, pred)
    for got, want in zip(laps, expected):
        assert got["rmse_linear"] == pytest.approx(want.rmse_linear, rel=1e-9)
        assert got["rmse_angular"] == pytest.approx(want.rmse_angular, rel=1e-9)
        assert 0 < got["rmse_linear"] < 1 and 0 < got["rmse_angular"] < 1


def test_bad_files_give_one_line_errors_and_exit_2(sessions: list[Path], tmp_path: Path) -> None:
    missing = tmp_path / "nope.mcap"
    result = tandem(sessions[0], missing)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.count("\n") == 1 and "nope.mcap" in result.stderr and "tandem metrics: error" in result.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not mcap")
    result = tandem(junk)
    assert result.returncode == 2 and "junk.mcap" in result.stderr and result.stderr.count("\n") == 1
    bad_model = tmp_path / "model.npz"
    bad_model.write_bytes(b"not a zip")
    result = tandem(sessions[0], "--model", bad_model)
    assert result.returncode == 2 and "model.npz" in result.stderr and result.stderr.count("\n") == 1


def test_help_has_examples() -> None:
    result = tandem("--help")
    assert result.returncode == 0
    assert "examples:" in result.stdout and "--model MODEL.npz" in result.stdout and "--csv OUT.csv" in result.stdout
