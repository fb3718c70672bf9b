"""`tandem train` and `tandem evaluate` end to end on tiny recorded sessions (in process)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.policy import FeatureOptions, load_model
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.policy.training import (
    BASELINE_KEYS,
    SCORE_KEYS,
    RidgeBaseline,
    demonstration,
    lap_mask,
    lap_samples,
    model_path_for,
    train_from_recording,
)
from tandem.chair_runtime.protocol import AssistSource
from tandem.chair_runtime.recording import read_session
from tandem.common.errors import InputError
from tandem.console.cli import main
from tandem.console.train_cmd import JSON_KEYS
from tests.test_metrics import INFO, write_session

FS = 20.0
LAPS = [(0.5, 4.0, "figure8"), (4.0, 9.0, "rectangle")]
# samples with 0.5 <= t <= 9.0 at t = i / 20: i = 10 … 180
N_LAP_SAMPLES = 171


def tiny_session(path: Path, *, seed: int, assist: str = "human") -> None:
    """10 s at 20 Hz with a scan every sample; HIP2 a smooth function of time (so of the features)."""
    rng = np.random.default_rng(seed)
    t = np.arange(200) / FS
    hip1 = np.column_stack([0.6 + 0.2 * np.sin(0.5 * t), 0.3 * np.cos(0.8 * t)])
    hip2 = np.column_stack([0.2 * np.sin(0.9 * t), -0.3 * np.cos(0.6 * t)]) + 0.01 * rng.standard_normal((t.size, 2))
    zeros = np.zeros((t.size, 2))
    write_session(path, t, hip1=hip1, hip2=hip2, f_h1n=zeros, f_h2n=zeros, clearance=np.ones(t.size),
                  laps=LAPS, info=INFO.model_copy(update={"assist": AssistSource(assist)}), scan_every=1)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("train")
    paths = {"demo": root / "demo.mcap", "later": root / "later.mcap", "none": root / "none.mcap"}
    tiny_session(paths["demo"], seed=0)
    tiny_session(paths["later"], seed=1)
    tiny_session(paths["none"], seed=2, assist="none")
    return paths


def tandem(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def model(runs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m.npz"
    assert main(["train", str(runs["demo"]), "--out", str(out), "--json"]) == 0
    return out


def test_lap_mask_takes_every_sample_inside_a_lap_window(runs: dict[str, Path]) -> None:
    log = read_session(runs["demo"])
    mask = lap_mask(log)
    t = log.haptics["t"]
    assert mask.sum() == N_LAP_SAMPLES
    assert t[mask].min() == pytest.approx(0.5) and t[mask].max() == pytest.approx(9.0)
    demo = demonstration([log], FeatureOptions())
    assert demo.n_samples == N_LAP_SAMPLES and demo.n_laps == 2
    np.testing.assert_array_equal(demo.commands, log.haptics["hip2"][mask])


def test_every_keeps_each_kth_lap_sample(runs: dict[str, Path], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    log = read_session(runs["demo"])
    rows = np.flatnonzero(lap_mask(log))[::4]
    demo = demonstration([log], FeatureOptions(), every=4)
    assert demo.n_samples == len(rows) == (N_LAP_SAMPLES + 3) // 4
    np.testing.assert_array_equal(demo.commands, log.haptics["hip2"][rows])
    np.testing.assert_array_equal(demo.features, replay_features(log, FeatureOptions())[rows])
    for bad in (0, -2, 1.5, True):
        with pytest.raises(InputError, match="every"):
            demonstration([log], FeatureOptions(), every=bad)
    out = tmp_path / "m.npz"
    code, stdout, _ = tandem(capsys, "train", runs["demo"], "--out", out, "--json", "--every", "4")
    assert code == 0 and json.loads(stdout)["n_samples"] == len(rows)
    code, _, stderr = tandem(capsys, "train", runs["demo"], "--out", tmp_path / "n.npz", "--every", "0")
    assert code == 2 and "--every" in stderr and not (tmp_path / "n.npz").exists()

def test_train_prints_the_summary_keys_and_writes_a_loadable_model(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.npz"
    code, stdout, stderr = tandem(capsys, "train", runs["demo"], "--out", out, "--json")
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert tuple(summary) == JSON_KEYS
    assert summary["n_samples"] == N_LAP_SAMPLES
    assert "fitting the GP" in stderr and "wrote" in stderr  # progress goes to stderr, not stdout
    policy = load_model(out)
    gp = policy.gp
    assert gp.X_train_.shape == (N_LAP_SAMPLES, 20)
    for key in ("length_scale", "signal_variance", "noise_variance"):
        assert summary[key] == pytest.approx(getattr(gp, key + "_"), rel=1e-12)
    # the stored likelihood is recomputed on load from the stored state: the fit's optimum
    assert summary["log_marginal_likelihood"] == pytest.approx(gp.log_marginal_likelihood, rel=1e-9)
    assert policy.feature_options == FeatureOptions() and not policy.confidence.enabled


def test_evaluate_reports_per_lap_and_pooled_scores(
    runs: dict[str, Path], model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = model
    code, stdout, stderr = tandem(capsys, "evaluate", path, runs["later"], "--json")
    assert code == 0, stderr
    report = json.loads(stdout)
    assert [lap["lap"] for lap in report["laps"]] == [1, 2]
    assert [lap["track"] for lap in report["laps"]] == ["figure8", "rectangle"]
    for row in (*report["laps"], report["overall"]):
        assert set(SCORE_KEYS) <= set(row)
    # independent: predict the whole replay, then pool the lap-window samples by hand
    log, policy = read_session(runs["later"]), load_model(path)
    pred = policy.predict(replay_features(log, policy.feature_options))
    t, hip2 = log.haptics["t"], log.haptics["hip2"]
    inside = (t >= 0.5) & (t <= 9.0)
    overall = report["overall"]
    assert overall["n_samples"] == N_LAP_SAMPLES
    assert overall["rmse_linear"] == pytest.approx(np.sqrt(np.mean((pred[inside, 0] - hip2[inside, 0]) ** 2)), rel=1e-9)
    assert overall["rmse_angular"] == pytest.approx(np.sqrt(np.mean((pred[inside, 1] - hip2[inside, 1]) ** 2)), rel=1e-9)
    assert overall["assist_magnitude_human"] == pytest.approx(np.linalg.norm(hip2[inside], axis=1).mean(), rel=1e-9)
    assert overall["assist_magnitude_model"] == pytest.approx(np.linalg.norm(pred[inside], axis=1).mean(), rel=1e-9)
    lap1 = (t >= 0.5) & (t <= 4.0)
    assert report["laps"][0]["n_samples"] == lap1.sum()
    # the model learned something: well below predicting no assistance
    assert overall["rmse_linear"] < 0.5 * np.sqrt(np.mean(hip2[inside, 0] ** 2))
    # the table form prints both laps and the pooled row
    code, stdout, _ = tandem(capsys, "evaluate", path, runs["later"])
    assert code == 0 and "rmse lin" in stdout and any(line.split()[:1] == ["all"] for line in stdout.splitlines())


def test_evaluate_baseline_is_sklearns_ridge_on_the_models_own_rows(
    runs: dict[str, Path], model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sklearn.linear_model import Ridge
    from sklearn.preprocessing import StandardScaler

    code, stdout, stderr = tandem(capsys, "evaluate", model, runs["later"], "--json", "--baseline")
    assert code == 0, stderr
    report = json.loads(stdout)
    for row in (*report["laps"], report["overall"]):
        assert set(BASELINE_KEYS) <= set(row)
    # reference: standardise the model's training rows by hand, fit sklearn's Ridge, replay
    policy, log = load_model(model), read_session(runs["later"])
    scaler = StandardScaler().fit(policy.training_features)
    ridge = Ridge(alpha=RidgeBaseline.ALPHA).fit(scaler.transform(policy.training_features), policy.gp.Y_train_)
    features = replay_features(log, policy.feature_options)
    ok = np.isfinite(features).all(axis=1)
    pred = np.zeros((features.shape[0], 2))
    pred[ok] = np.clip(ridge.predict(scaler.transform(features[ok])), -1.0, 1.0)
    t, hip2 = log.haptics["t"], log.haptics["hip2"]
    inside = (t >= 0.5) & (t <= 9.0)
    want = np.sqrt(np.mean((pred[inside] - hip2[inside]) ** 2, axis=0))
    np.testing.assert_allclose([report["overall"][k] for k in BASELINE_KEYS], want, rtol=1e-9)
    # the model's own numbers do not change with the baseline beside them, nor without it
    code, stdout, _ = tandem(capsys, "evaluate", model, runs["later"], "--json")
    plain = json.loads(stdout)
    assert not set(BASELINE_KEYS) & set(plain["overall"])
    assert {k: plain["overall"][k] for k in SCORE_KEYS} == {k: report["overall"][k] for k in SCORE_KEYS}
    code, stdout, _ = tandem(capsys, "evaluate", model, runs["later"], "--baseline")
    assert code == 0 and "ridge ang" in stdout


def test_a_session_without_assistance_is_refused_and_out_is_untouched(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.npz"
    out.write_bytes(b"previous model")
    code, stdout, stderr = tandem(capsys, "train", runs["none"], "--out", out)
    assert code == 2 and stdout == ""
    assert "assist is 'none'" in stderr and str(runs["none"]) in stderr
    assert out.read_bytes() == b"previous model"
    code, _, stderr = tandem(capsys, "train", tmp_path / "missing.mcap", "--out", out)
    assert code == 2 and "no such session log" in stderr
    assert out.read_bytes() == b"previous model"
    code, _, stderr = tandem(capsys, "evaluate", out, runs["later"])
    assert code == 2 and "not a model file" in stderr
    with pytest.raises(InputError, match="human assistance"):
        demonstration([read_session(runs["none"])], FeatureOptions())


def test_append_grows_the_model_and_keeps_its_options(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = tmp_path / "base.npz"
    code, _, stderr = tandem(capsys, "train", runs["demo"], "--out", base, "--scaling", "standardise",
                             "--confidence", "--smoothing", "0.2")
    assert code == 0, stderr
    grown = tmp_path / "grown.npz"
    code, stdout, stderr = tandem(capsys, "train", runs["later"], "--append", base, "--out", grown, "--json")
    assert code == 0, stderr
    assert json.loads(stdout)["n_samples"] == 2 * N_LAP_SAMPLES
    b, g = load_model(base), load_model(grown)
    np.testing.assert_array_equal(g.training_features[:N_LAP_SAMPLES], b.training_features)
    assert g.feature_options == b.feature_options == FeatureOptions(scaling="standardise")
    assert g.confidence.enabled and g.smoother.time_constant == 0.2
    # asking for other features than the model's is refused, and nothing is written
    code, _, stderr = tandem(capsys, "train", runs["later"], "--append", base, "--out", tmp_path / "x.npz",
                             "--sampling", "sector_min")
    assert code == 2 and "feature options" in stderr and not (tmp_path / "x.npz").exists()


# --- one builder: `tandem train`, the chair's train service and `tandem evaluate` -----------------


def test_the_chairs_train_path_writes_the_model_tandem_train_writes(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recording = tmp_path / "demo.mcap"
    recording.write_bytes(runs["demo"].read_bytes())
    cli = tmp_path / "cli.npz"
    code, _, stderr = tandem(capsys, "train", recording, "--out", cli)
    assert code == 0, stderr
    messages: list[str] = []
    policy, what = train_from_recording(recording, progress=messages.append)
    chair = tmp_path / "demo.model.npz"  # beside the recording, where the chair keeps it
    assert chair == model_path_for(recording) and chair.is_file()
    assert what == f"{N_LAP_SAMPLES} samples of 2 assisted lap(s) of demo.mcap; model saved to {chair}"
    assert messages == [f"reading {recording}", f"{N_LAP_SAMPLES} samples from 2 assisted lap(s); fitting the GP"]
    with np.load(cli) as a, np.load(chair) as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_array_equal(policy.training_features, load_model(cli).training_features)


def test_lap_picks_one_logged_lap_in_both_paths(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = read_session(runs["demo"])
    t = log.haptics["t"]
    lap2 = (t >= 4.0) & (t <= 9.0)
    code, stdout, stderr = tandem(capsys, "train", runs["demo"], "--out", tmp_path / "l2.npz", "--lap", "2", "--json")
    assert code == 0, stderr
    assert json.loads(stdout)["n_samples"] == lap2.sum()
    policy, what = train_from_recording(runs["demo"], lap=2, out=tmp_path / "c2.npz")
    np.testing.assert_array_equal(policy.gp.Y_train_, log.haptics["hip2"][lap2])
    assert what.startswith(f"{lap2.sum()} samples of lap 2 of demo.mcap;")
    code, _, stderr = tandem(capsys, "train", runs["demo"], "--out", tmp_path / "l3.npz", "--lap", "3")
    message = f"{runs['demo']}: no lap 3 in the session (its laps: 1, 2)"
    assert code == 2 and message in stderr and not (tmp_path / "l3.npz").exists()
    with pytest.raises(InputError) as refused:
        train_from_recording(runs["demo"], lap=3, out=tmp_path / "c3.npz")
    assert str(refused.value) == message and not (tmp_path / "c3.npz").exists()
    code, _, stderr = tandem(capsys, "train", runs["demo"], "--out", tmp_path / "l0.npz", "--lap", "0")
    assert code == 2 and "--lap" in stderr


def test_an_unassisted_recording_is_refused_with_one_message_by_both(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, stderr = tandem(capsys, "train", runs["none"], "--out", tmp_path / "m.npz")
    with pytest.raises(InputError) as refused:
        train_from_recording(runs["none"], out=tmp_path / "c.npz")
    message = str(refused.value)
    assert code == 2 and message in stderr and "assist is 'none'" in message and "\n" not in message
    assert not (tmp_path / "m.npz").exists() and not (tmp_path / "c.npz").exists()


def test_evaluate_scores_the_samples_the_builder_gives_training(
    runs: dict[str, Path], model: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import tandem.chair_runtime.policy.training as training

    built: list[training.LapSamples] = []

    def spy(*args: object, **kwargs: object) -> training.LapSamples:
        built.append(lap_samples(*args, **kwargs))  # type: ignore[arg-type]
        return built[-1]

    monkeypatch.setattr(training, "lap_samples", spy)
    code, stdout, stderr = tandem(capsys, "evaluate", model, runs["later"], "--json")
    assert code == 0, stderr
    assert len(built) == 1
    policy = load_model(model)
    demo = demonstration([read_session(runs["later"])], policy.feature_options)
    np.testing.assert_array_equal(built[0].features, demo.features)
    np.testing.assert_array_equal(built[0].commands, demo.commands)
    assert json.loads(stdout)["overall"]["n_samples"] == demo.n_samples
