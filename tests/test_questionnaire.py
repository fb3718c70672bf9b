"""The post-session questionnaire: the paper's statements, validation and storage beside the session."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tandem.analysis.questionnaire import (
    STATEMENT_KEYS,
    STATEMENTS,
    answers_markdown,
    load_answers,
    make_answers,
    questionnaire_path,
    save_answers,
)
from tandem.common.errors import InputError


def _ratings(value: int = 4) -> dict[str, int]:
    return {k: value for k in STATEMENT_KEYS}


def test_statements_are_the_papers() -> None:
    """Six NASA-TLX items, six experience items, three control-source items (paper §7.4), in its wording."""
    groups = [s.group for s in STATEMENTS]
    assert (groups.count("NASA-TLX"), groups.count("experience"), groups.count("control source")) == (6, 6, 3)
    assert len(set(STATEMENT_KEYS)) == len(STATEMENTS) == 15
    text = {s.key: s.text for s in STATEMENTS}
    assert text["temporal_demand"] == "I needed to be quick to perform the task."
    assert text["robotic_assistant_control"] == (
        "The robotic wheelchair (i.e. not the experimenter) was interfering with my operation.")
    assert text["assistance_awareness"] == "I got some external assistance during operation."


def test_valid_answers_are_stored_in_statement_order(tmp_path: Path) -> None:
    shuffled = dict(reversed(list({k: 1 + i % 7 for i, k in enumerate(STATEMENT_KEYS)}.items())))
    answers = make_answers(tmp_path / "s1.mcap", subject=3, answers=shuffled, comment="fine")
    assert tuple(answers.answers) == STATEMENT_KEYS
    assert answers.answers["mental_demand"] == 1 and answers.answers["enjoyment"] == 7
    assert answers.session == "s1.mcap" and answers.subject == 3


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda r: r.pop("effort"), "missing ratings for effort"),
        (lambda r: r.update(bonus=3), "unknown statements bonus"),
        (lambda r: r.update(comfort=0), "comfort=0"),
        (lambda r: r.update(comfort=8), "comfort=8"),
        (lambda r: r.update(comfort=3.5), "answers.comfort"),
        (lambda r: r.update(comfort=True), "answers.comfort"),
        (lambda r: r.update(comfort="5"), "answers.comfort"),
    ],
)
def test_bad_forms_are_rejected_with_the_field(tmp_path: Path, change, message: str) -> None:
    ratings = _ratings()
    change(ratings)
    with pytest.raises(InputError, match="questionnaire: ") as info:
        make_answers(tmp_path / "s.mcap", subject=1, answers=ratings)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_storage_beside_the_session_round_trips_and_never_overwrites(tmp_path: Path) -> None:
    session = tmp_path / "runs" / "s03_H.mcap"
    session.parent.mkdir()
    assert questionnaire_path(session) == tmp_path / "runs" / "s03_H.questionnaire.json"
    assert load_answers(session) is None

    first = make_answers(session, subject=3, answers=_ratings(2))
    path = save_answers(first, session)
    assert load_answers(session) == first
    assert json.loads(path.read_text())["answers"]["effort"] == 2

    second = make_answers(session, subject=3, answers=_ratings(6))
    with pytest.raises(InputError, match="already stored"):
        save_answers(second, session)
    assert load_answers(session) == first  # untouched
    save_answers(second, session, force=True)
    assert load_answers(session) == second
    assert sorted(p.name for p in session.parent.iterdir()) == ["s03_H.questionnaire.json"]  # no temp files left


def test_bad_stored_files_raise_input_errors_naming_them(tmp_path: Path) -> None:
    session = tmp_path / "s.mcap"
    path = questionnaire_path(session)
    path.write_text("{not json")
    with pytest.raises(InputError, match="s.questionnaire.json: not a readable"):
        load_answers(session)
    doc = make_answers(session, subject=1, answers=_ratings()).model_dump(mode="json")
    doc["answers"]["comfort"] = 9
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"s.questionnaire.json: answers: .*comfort=9"):
        load_answers(session)


def test_markdown_lists_every_rating() -> None:
    answers = make_answers("s.mcap", subject=1, answers=_ratings(5), comment="bumpy")
    md = answers_markdown(answers)
    assert md.count("| 5 |") == 15 and "Haptic comfort (experience)" in md and "bumpy" in md
