"""Learning from interventions: the supervisor's rule, the logged take-overs, training on them.

The rule is checked tick by tick against its definition (``control.Supervision``); the simulated
supervisor against a reckless policy (full speed ahead, never steering) that she must stop; the
training set against the log it is read from, sample by sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.control import AssistantIntent, ControlStep, Supervision, assistant_grip, hip2_inputs, plan_mode
from tandem.chair_runtime.modes import AssistSource, Hip2Source
from tandem.chair_runtime.policy import load_model
from tandem.chair_runtime.policy.features import FeatureOptions
from tandem.chair_runtime.policy.training import demonstration, intervention_samples
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.common.errors import InputError
from tests.test_train_cli import tandem, tiny_session


class Reckless:
    """A policy that always pushes full speed ahead: what a supervisor is for. Counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def predict_inputs(self, inputs, *, dt: float = 0.0) -> tuple[np.ndarray, bool]:
        self.calls += 1
        return np.array([1.0, 0.0]), True

    def observe(self, inputs) -> None:
        pass

    def reset(self) -> None:
        pass


class _Reading:
    odometry_velocity = np.zeros(2)


def _plan(step: ControlStep, engagement: float | None, **kw):
    assistant = None if engagement is None else AssistantIntent(np.array([-0.5, 0.25]), engagement)
    return step.plan(AssistSource.LEARNED, user_intent=np.zeros(2), hip1=np.zeros(2), reading=_Reading(),
                     scan=object(), assistant=assistant, **kw)


def test_the_supervisor_takes_over_past_her_threshold_and_gives_back_under_the_lower_one() -> None:
    policy = Reckless()
    step = ControlStep(policy=policy, supervision=Supervision(take_over_at=0.1, give_back_at=0.02))
    engagements = [0.0, 0.05, 0.12, 0.5, 0.05, 0.03, 0.01, 0.0, 0.2]
    held = [False, False, True, True, True, True, False, False, True]  # hysteresis, tick by tick
    plans = [_plan(step, e) for e in engagements]
    assert [pl.source is Hip2Source.TAKEN_OVER for pl in plans] == held
    assert {pl.source for pl, h in zip(plans, held) if not h} == {Hip2Source.SUPERVISED}
    assert step.takeovers == 2
    assert policy.calls == held.count(False)  # the policy is not asked while she holds HIP2
    for pl, e in zip(plans, engagements):
        if pl.source is Hip2Source.TAKEN_OVER:  # her hand on her device, as in assist human
            np.testing.assert_array_equal(pl.intent2, [-0.5, 0.25])
            assert pl.grip == pytest.approx(assistant_grip(e)) and pl.hip2_vel is None
            assert plan_mode(pl, AssistSource.LEARNED) is AssistSource.HUMAN
        else:  # the policy's command is x_HIP2, with its velocity
            np.testing.assert_array_equal(pl.intent2, [1.0, 0.0])
            assert pl.hip2_vel is not None and plan_mode(pl, AssistSource.LEARNED) is AssistSource.LEARNED
    with pytest.raises(ValueError, match="give_back_at < take_over_at"):
        Supervision(take_over_at=0.1, give_back_at=0.1)


def test_without_a_supervisor_the_policy_drives_and_a_remote_one_takes_over_at_1_khz() -> None:
    step = ControlStep(policy=Reckless())  # no rule: a simulated assistant present is ignored
    assert _plan(step, 0.9).source is Hip2Source.POLICY
    assert _plan(step, None, remote_supervisor=False).source is Hip2Source.SUPERVISED
    held = _plan(step, None, remote_supervisor=True)
    assert held.source is Hip2Source.TAKEN_OVER and step.takeovers == 1
    np.testing.assert_array_equal(held.intent2, [1.0, 0.0])  # the policy's, for the moment she lets go
    intent2, grip, vel, mode = hip2_inputs(held, AssistSource.LEARNED, remote_hip=np.array([0.3, -0.2]))
    np.testing.assert_array_equal(intent2, [0.3, -0.2])
    assert (grip, vel, mode) == (1.0, None, AssistSource.HUMAN)  # her device, her hand: as in assist human
    intent2, _, vel, mode = hip2_inputs(held, AssistSource.LEARNED, remote_hip=None)  # she let go: the plan
    np.testing.assert_array_equal(intent2, [1.0, 0.0])
    assert mode is AssistSource.LEARNED


@pytest.fixture(scope="module")
def reckless_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    root = tmp_path_factory.mktemp("interventions")
    out = {}
    for supervised in (False, True):
        path = root / f"reckless_{'supervised' if supervised else 'alone'}.mcap"
        config = SessionConfig(track="figure8", laps=1, assist="learned", max_lap_time_s=30.0,
                               supervised=supervised, subject=1, seed=3)
        out[supervised] = (run_session(config, policy=Reckless(), out=path), path)
    out["root"] = root
    return out


def test_the_simulated_supervisor_stops_a_reckless_policy_and_every_take_over_is_logged(reckless_runs) -> None:
    alone, _ = reckless_runs[False]
    supervised, path = reckless_runs[True]
    assert alone.collisions > 0  # the reckless policy alone hits the figure-8's walls
    assert supervised.collisions < alone.collisions
    sup = supervised.extra["supervision"]
    assert sup["takeovers"] >= 1 and 0.0 < sup["takeover_share"] < 1.0
    assert "supervision" not in alone.extra
    log = read_session(path)
    assert log.info.supervised and log.info.assistant == 0
    sources = log.haptics["hip2_source"]
    assert set(sources) == {Hip2Source.SUPERVISED.value, Hip2Source.TAKEN_OVER.value}
    found = intervention_samples(log, FeatureOptions())
    assert len(found.segments) == sup["takeovers"]
    assert found.rows.size == int(np.sum(sources == Hip2Source.TAKEN_OVER.value))
    np.testing.assert_array_equal(found.commands, log.haptics["hip2"][found.rows])  # what she did
    starts = log.haptics["t"][found.rows]
    assert found.segments[0][0] == starts[0] and found.segments[-1][1] == starts[-1]
    assert np.isclose(found.rows.size / len(sources), sup["takeover_share"], atol=0.01)


def test_train_grows_a_model_by_exactly_the_take_over_samples(reckless_runs, capsys) -> None:
    root: Path = reckless_runs["root"]
    _, path = reckless_runs[True]
    tiny_session(root / "demo.mcap", seed=0)
    assert tandem(capsys, "train", root / "demo.mcap", "--out", root / "m0.npz")[0] == 0
    base = load_model(root / "m0.npz")
    code, out, err = tandem(capsys, "train", path, "--append", root / "m0.npz", "--interventions",
                            "--out", root / "m1.npz", "--json")
    assert code == 0, err
    held = intervention_samples(read_session(path), base.feature_options)
    grown = load_model(root / "m1.npz")
    assert grown.gp.X_train_.shape[0] == base.gp.X_train_.shape[0] + held.rows.size
    np.testing.assert_array_equal(grown.gp.Y_train_[-held.rows.size:], held.commands)
    # her demonstration's prior is kept: the same hyper-parameters and input scaling, conditioned on more rows
    assert (grown.gp.length_scale_, grown.gp.signal_variance_, grown.gp.noise_variance_) == (
        base.gp.length_scale_, base.gp.signal_variance_, base.gp.noise_variance_)
    np.testing.assert_array_equal(grown.scaling.scale, base.scaling.scale)
    assert f"{held.rows.size} samples from {len(held.segments)} take-over(s)" in err


def test_interventions_are_refused_where_there_are_none_to_read(reckless_runs, capsys) -> None:
    root: Path = reckless_runs["root"]
    _, path = reckless_runs[True]
    code, _, err = tandem(capsys, "train", path, "--interventions", "--out", root / "x.npz")
    assert code == 2 and "--interventions: they refine a model" in err
    tiny_session(root / "human.mcap", seed=1)
    with pytest.raises(InputError, match=r"human.mcap: session assist is 'human'; interventions come from"):
        demonstration([read_session(root / "human.mcap")], FeatureOptions(), interventions=True)
    assert not (root / "x.npz").exists()
