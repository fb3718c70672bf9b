"""Overrides of the simulated people's and the NIP's parameters (``chair_runtime.sim.overrides``).

They are a sweep's only lever: a session given none is the session as it always was, the people's
defaults and draws are never changed, and a plan's overrides are part of its study.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tandem.analysis.study.protocol import SubjectPlan, plan_study, prepare_root
from tandem.chair_runtime.control import AssistantIntent, Hip2Plan, assistant_grip
from tandem.chair_runtime.modes import Hip2Source
from tandem.chair_runtime.sim.overrides import Overrides
from tandem.chair_runtime.sim.people import AssistantParams, UserParams
from tandem.common.errors import InputError


def test_no_overrides_is_the_session_as_it_always_was() -> None:
    none = Overrides()
    user, helper = UserParams.draw(3), AssistantParams.draw(0)
    assert none.user(user) is user and none.assistant(helper) is helper and none.negotiation() is None
    plan = Hip2Plan(Hip2Source.ASSISTANT, np.zeros(2), np.zeros(2), grip=assistant_grip(0.4))
    assert none.grip(plan, AssistantIntent(np.zeros(2), 0.4)) == plan.grip


def test_an_override_replaces_one_field_of_each_drawn_person_and_leaves_the_defaults() -> None:
    o = Overrides.of({"user.lapse_rate": 0, "assistant.reaction_delay": 0, "negotiation.kd_no": 5})
    for subject in (0, 7):
        drawn = UserParams.draw(subject)
        changed = o.user(drawn)
        assert changed.lapse_rate == 0.0
        assert {k: v for k, v in vars(changed).items() if k != "lapse_rate"} == \
               {k: v for k, v in vars(drawn).items() if k != "lapse_rate"}
    assert o.assistant(AssistantParams.draw(0)).reaction_delay == 0.0
    assert o.negotiation().kd_no == 5.0 and o.negotiation().kp_no == 15.0
    assert UserParams.draw(0).lapse_rate > 0 and AssistantParams().reaction_delay == 0.3  # the test, not the lever


def test_a_firm_resting_hand_changes_only_the_simulated_assistants_grip() -> None:
    firm = Overrides.of({"assistant.rest_grip": 1.0})
    half = Overrides.of({"assistant.rest_grip": 0.5})
    resting = AssistantIntent(np.zeros(2), 0.0)
    hers = Hip2Plan(Hip2Source.ASSISTANT, np.zeros(2), np.zeros(2), grip=assistant_grip(0.0))
    assert firm.grip(hers, resting) == 1.0 and half.grip(hers, resting) == 0.5
    assert half.grip(hers, AssistantIntent(np.zeros(2), 1.0)) == 1.0  # a full grip once she engages
    taken = Hip2Plan(Hip2Source.TAKEN_OVER, np.zeros(2), np.zeros(2), grip=assistant_grip(0.0), hand=True)
    assert firm.grip(taken, resting) == 1.0
    policy = Hip2Plan(Hip2Source.SUPERVISED, np.zeros(2), np.zeros(2), grip=1.0)
    remote = Hip2Plan(Hip2Source.REMOTE, np.zeros(2), np.zeros(2), grip=0.7)
    assert half.grip(policy, resting) == 1.0 and half.grip(remote, None) == 0.7


def test_a_plans_overrides_are_part_of_its_study(tmp_path: Path) -> None:
    damped = plan_study(4, seed=1, overrides={"negotiation.kd_no": 5})
    assert damped[0].overrides == (("negotiation.kd_no", 5.0),)
    prepare_root(tmp_path / "a", damped)
    prepare_root(tmp_path / "a", plan_study(4, seed=1, overrides={"negotiation.kd_no": 5.0}))  # itself: resumes
    study = json.loads((tmp_path / "a" / "study.json").read_text())
    assert SubjectPlan(**{**study["subjects"][0], "session_laps": None}) == damped[0]  # reads back as itself
    with pytest.raises(InputError, match="different study"):
        prepare_root(tmp_path / "a", plan_study(4, seed=1))
    # a study written before overrides existed is still itself
    prepare_root(tmp_path / "b", plan_study(4, seed=1))
    old = json.loads((tmp_path / "b" / "study.json").read_text())
    for subject in old["subjects"]:
        del subject["overrides"]
    (tmp_path / "b" / "study.json").write_text(json.dumps(old))
    prepare_root(tmp_path / "b", plan_study(4, seed=1))
    with pytest.raises(InputError, match="user.nope"):
        SubjectPlan(subject=0, group="HHI", order="H-NH", study_seed=1, overrides=(("user.nope", 1),))


def test_a_session_given_overrides_drives_with_them_and_one_given_none_as_before() -> None:
    from tandem.chair_runtime.session import SessionConfig, SimulatedSession

    def nips(**kw) -> tuple[SimulatedSession, np.ndarray]:
        session = SimulatedSession(SessionConfig(track="figure8", subject=2, seed=3, **kw))
        return session, np.array([session.tick().haptics.nip for _ in range(60)])

    _, plain = nips()
    _, none = nips(overrides=Overrides())
    np.testing.assert_array_equal(none, plain)
    o = Overrides.of({"negotiation.kd_no": 5, "assistant.rest_grip": 1, "user.noise_std": 0})
    session, damped = nips(overrides=o)
    assert session.negotiate.params.kd_no == 5.0 and session.people.user.params.noise_std == 0.0
    assert session.people.user.params.lookahead == UserParams.draw(2).lookahead
    assert not np.allclose(damped, plain)
