"""``tandem experiment --sweep/--point``: the points and their checks at the command line.

Each key and value is checked before anything is written. The end-to-end sweep and the cluster
run are the slow tests in tests/test_experiment.py; the overrides themselves tests/test_overrides.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tandem.analysis.study.protocol import plan_study, prepare_root
from tandem.analysis.study.sweep import BASELINE_SLUG, explicit_point, grid_points, sweep_points
from tandem.chair_runtime.sim.overrides import valid_keys
from tandem.console.cli import main


def test_a_grid_is_every_combination_after_the_study_as_designed() -> None:
    points = sweep_points(["negotiation.kd_no=0.2,5", "assistant.tolerance=0.15,0.95"])
    assert points[0].slug == BASELINE_SLUG and not points[0].overrides
    assert [p.overrides.as_dict() for p in points[1:]] == [
        {"negotiation.kd_no": 0.2, "assistant.tolerance": 0.15}, {"negotiation.kd_no": 0.2, "assistant.tolerance": 0.95},
        {"negotiation.kd_no": 5.0, "assistant.tolerance": 0.15}, {"negotiation.kd_no": 5.0, "assistant.tolerance": 0.95}]
    assert points[2].slug == "assistant.tolerance=0.95+negotiation.kd_no=0.2"  # sorted by key: one directory per point
    assert len(grid_points(["user.lapse_rate=0,0.01,0.1"])) == 3


def test_a_point_sets_several_keys_and_may_carry_a_label() -> None:
    p = explicit_point("no delay, no lag: assistant.reaction_delay=0, assistant.smoothing_tau=0")
    assert p.label == "no delay, no lag"
    assert p.overrides.as_dict() == {"assistant.reaction_delay": 0.0, "assistant.smoothing_tau": 0.0}
    q = explicit_point("assistant.smoothing_tau=0,assistant.reaction_delay=0")
    assert q.overrides == p.overrides and q.label == "assistant.reaction_delay 0, assistant.smoothing_tau 0"
    # the same point twice is one point
    points = sweep_points(["assistant.reaction_delay=0"], ["again: assistant.reaction_delay=0"])
    assert [p.label for p in points] == ["as designed", "assistant.reaction_delay 0"]


@pytest.mark.parametrize("args, names", [
    (["--sweep", "assistant.grip=1"], "assistant.grip: not a parameter"),
    (["--sweep", "assistant.reaction_delay=-1"], "assistant.reaction_delay: must lie in [0.0, 2.0]"),
    (["--sweep", "negotiation.kd_no=soft"], "negotiation.kd_no: expected a number"),
    (["--sweep", "negotiation.dt=0.002"], "negotiation.dt: not a parameter"),
    (["--sweep", "assistant.rest_grip=1.5"], "assistant.rest_grip: must lie in [0, 1]"),
    (["--point", "label: user.noise_std=0.01,user.noise_std=0.02"], "user.noise_std: given twice"),
    (["--point", "label only:"], "--point: expected [LABEL:] KEY=V"),
    (["--sweep", "user.lapse_rate=0,,1"], "--sweep user.lapse_rate: expected"),
])
def test_a_bad_key_or_value_is_one_line_naming_it_and_nothing_is_written(tmp_path: Path, capsys, args, names) -> None:
    out = tmp_path / "sweep"
    assert main(["experiment", "--subjects", "4", "--out", str(out), "--no-progress", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and names in err, err
    if "not a parameter" in names:
        assert "valid keys: user.preferred_speed" in err and "negotiation.kd_no" in err
    assert not out.exists()


def test_every_valid_key_is_in_the_help(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["experiment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(key in text for key in valid_keys())
    assert "--sweep KEY=V1,V2,..." in text and "--point" in text and "--scheduler ADDRESS" in text


def test_a_sweep_never_writes_into_a_plain_study_nor_a_study_into_a_sweep(tmp_path: Path, capsys) -> None:
    prepare_root(tmp_path / "study", plan_study(4, seed=1))
    before = (tmp_path / "study" / "study.json").read_text()
    assert main(["experiment", "--subjects", "4", "--out", str(tmp_path / "study"), "--no-progress",
                 "--sweep", "assistant.tolerance=0.95"]) == 2
    assert "holds a study, not a sweep" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "study").iterdir()) == ["study.json"]
    assert (tmp_path / "study" / "study.json").read_text() == before
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "sweep.json").write_text("{}")
    assert main(["experiment", "--subjects", "4", "--out", str(tmp_path / "sweep"), "--no-progress"]) == 2
    assert "holds a sweep" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "sweep").iterdir()) == ["sweep.json"]
