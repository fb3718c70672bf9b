"""Policy model files: exact round trip, no pickle, every bad file named, atomic writes."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

import tandem.chair_runtime.policy.model_file as model_file
from tandem.chair_runtime.policy.features import FeatureOptions
from tandem.chair_runtime.policy.gp import GPPolicy
from tandem.chair_runtime.policy.model_file import REQUIRED_KEYS, checksum, load_model, policy_arrays, save_model, write_arrays
from tandem.chair_runtime.policy.policy import AssistancePolicy, ConfidenceOptions
from tandem.common.errors import InputError
from tandem.console.benchmarks.gp import synthetic_demonstration


@pytest.fixture(scope="module")
def policy() -> AssistancePolicy:
    F, Y = synthetic_demonstration(90, np.random.default_rng(11))
    Y = np.clip(Y, -1.0, 1.0)  # targets are joystick positions
    return AssistancePolicy.fit(
        F,
        Y,
        feature_options=FeatureOptions(sampling="sector_min", scaling="standardise"),
        gp=GPPolicy(n_starts=2),
        confidence=ConfidenceOptions(enabled=True, t0=0.4, t1=0.8),
        smoothing_time_constant=0.3,
    )


def test_round_trip_is_exact(policy: AssistancePolicy, tmp_path: Path) -> None:
    path = tmp_path / "policy.npz"
    save_model(path, policy)
    loaded = load_model(path)
    Fq, _ = synthetic_demonstration(25, np.random.default_rng(12))
    np.testing.assert_array_equal(loaded.predict(Fq), policy.predict(Fq))
    np.testing.assert_array_equal(loaded.gp.predict(policy.gp.X_train_[:5], return_std=True)[1],
                                  policy.gp.predict(policy.gp.X_train_[:5], return_std=True)[1])
    assert loaded.feature_options == policy.feature_options
    assert loaded.confidence == policy.confidence
    assert loaded.smoother.time_constant == 0.3
    assert loaded.gp.theta.tolist() == policy.gp.theta.tolist()
    assert loaded.gp.log_marginal_likelihood == pytest.approx(policy.gp.log_marginal_likelihood, rel=1e-12)
    np.testing.assert_array_equal(loaded.scaling.mean, policy.scaling.mean)


def test_file_is_plain_arrays_with_a_valid_checksum(policy: AssistancePolicy, tmp_path: Path) -> None:
    path = tmp_path / "policy.npz"
    save_model(path, policy)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    assert set(REQUIRED_KEYS) <= set(arrays)
    assert all(a.dtype.kind != "O" for a in arrays.values())
    assert arrays["X"].shape == (90, 20) and arrays["Y"].shape == (90, 2)
    assert str(arrays["feature_sampling"]) == "sector_min" and int(arrays["format_version"]) == 1
    assert str(arrays["checksum"]) == checksum(arrays) and len(str(arrays["checksum"])) == 64
    # the checksum covers values, names and dtypes
    for edit in ({"length_scale": arrays["length_scale"] + 1e-12}, {"X": arrays["X"].astype(np.float32)}):
        assert checksum({**arrays, **edit}) != checksum(arrays)


def _write_edited(path: Path, policy: AssistancePolicy, *, rehash: bool = True, drop: str | None = None, **edits) -> Path:
    arrays = policy_arrays(policy)
    arrays.update({k: np.asarray(v) for k, v in edits.items()})
    if rehash:
        arrays["checksum"] = np.array(checksum(arrays))
    if drop:
        del arrays[drop]
    write_arrays(path, arrays)
    return path


@pytest.mark.parametrize(
    ("edits", "message"),
    [
        ({"drop": "Y"}, "missing field 'Y'"),
        ({"drop": "checksum"}, "missing field 'checksum'"),
        ({"Y": np.zeros((90, 3))}, r"field 'Y' has shape \(90, 3\)"),
        ({"input_mean": np.zeros(19)}, "field 'input_mean' has shape"),
        ({"X": np.zeros((90, 18))}, "field 'X' has shape"),
        ({"noise_variance": np.array(np.nan)}, "field 'noise_variance' has non-finite"),
        ({"length_scale": np.array(-1.0)}, "field 'length_scale' must be positive"),
        ({"feature_sampling": np.array("mean")}, "sampling"),
        ({"feature_n_sectors": np.array(2.5)}, "field 'feature_n_sectors' has dtype"),
        ({"format_version": np.array(2)}, "field 'format_version' is 2"),
    ],
)
def test_bad_fields_are_named(policy: AssistancePolicy, tmp_path: Path, edits: dict, message: str) -> None:
    path = _write_edited(tmp_path / "bad.npz", policy, **edits)
    with pytest.raises(InputError, match=message) as info:
        load_model(path)
    assert str(path) in str(info.value)


def test_non_finite_training_data_is_rejected(policy: AssistancePolicy, tmp_path: Path) -> None:
    X = policy_arrays(policy)["X"].copy()
    X[4, 2] = np.inf
    with pytest.raises(InputError, match="field 'X' has non-finite"):
        load_model(_write_edited(tmp_path / "bad.npz", policy, X=X))


def test_tampered_value_fails_the_checksum(policy: AssistancePolicy, tmp_path: Path) -> None:
    Y = policy_arrays(policy)["Y"].copy()
    Y[10, 0] += 0.25  # a plausible edit: only the checksum can tell
    path = _write_edited(tmp_path / "tampered.npz", policy, rehash=False, Y=Y)
    with pytest.raises(InputError, match="field 'checksum' does not match"):
        load_model(path)


def test_not_a_zip_missing_file_and_pickled_objects(policy: AssistancePolicy, tmp_path: Path) -> None:
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip archive")
    with pytest.raises(InputError, match="not a model file"):
        load_model(junk)
    with pytest.raises(InputError, match="no such model file"):
        load_model(tmp_path / "absent.npz")
    pickled = tmp_path / "pickled.npz"
    arrays = policy_arrays(policy)
    arrays["feature_sampling"] = np.array(["point", None], dtype=object)
    np.savez(pickled, **arrays)  # np.savez pickles object arrays; loading must refuse
    with pytest.raises(InputError, match="'feature_sampling' cannot be read without pickle"):
        load_model(pickled)
    truncated = tmp_path / "truncated.npz"
    save_model(truncated, policy)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(InputError, match="not a model file"):
        load_model(truncated)
    assert zipfile.is_zipfile(pickled)
    single = tmp_path / "single.npz"
    with single.open("wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(InputError, match="single array"):
        load_model(single)


def test_failed_save_keeps_the_existing_model(policy: AssistancePolicy, tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "policy.npz"
    save_model(path, policy)
    before = path.read_bytes()

    def broken_savez(file, **arrays):
        file.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(model_file.np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        save_model(path, policy)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]  # no temp file left behind


@pytest.mark.parametrize(
    ("edits", "message"),
    [
        ("Y×1e6", "field 'Y' must hold joystick positions in \\[-1, 1\\]"),
        ({"length_scale": np.array(1e-300)}, "field 'length_scale' is 1e-300, outside the fitted range"),
        ({"noise_variance": np.array(1e9)}, "field 'noise_variance' .* outside the fitted range"),
        ({"y_std": np.array([5.0, 1.0])}, "field 'y_std' must be at most 1"),
        ({"y_mean": np.array([0.0, 3.0])}, "field 'y_mean' must lie in"),
        ({"signal_variance": np.array(1e4), "noise_variance": np.array(1e-6)}, "ill-conditioned"),
    ],
)
def test_a_model_with_a_valid_checksum_is_still_checked_for_meaning(policy: AssistancePolicy, tmp_path: Path,
                                                                   edits, message: str) -> None:
    """The checksum proves the file is intact, not that it is sane: targets out of the joystick's
    range (they saturate the chair), hyper-parameters the fit could never give, a kernel that
    cannot be factorised — each is refused in one line naming the file and the field."""
    if edits == "Y×1e6":
        edits = {"Y": policy_arrays(policy)["Y"] * 1e6}
    path = _write_edited(tmp_path / "insane.npz", policy, **edits)
    with pytest.raises(InputError, match=message) as info:
        load_model(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_an_insane_model_is_a_one_line_cli_error(policy: AssistancePolicy, tmp_path: Path, capsys) -> None:
    from tandem.console.cli import main

    path = _write_edited(tmp_path / "tiny.npz", policy, length_scale=np.array(1e-300))
    assert main(["sim", "--laps", "1", "--assist", "learned", "--model", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "length_scale" in err and "Traceback" not in err
