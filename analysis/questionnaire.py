"""The paper's post-session questionnaire (section 7.4): statements rated on a 7-point Likert scale.

Six statements are NASA-TLX items [47]; the rest were written for the study. The paper lists
fifteen: six TLX items, enjoyment, haptic enjoyment, comfort, haptic comfort, responsiveness,
assistance awareness and three control-source items (the "13" quoted elsewhere is the number of
the paper's figure of the answers, Fig. 13, not a count of statements). The wording is the
paper's.

Answers are a participant's: nothing here makes them up. A form must have every statement
explicitly rated before it validates, and answers are stored beside their session as
``SESSION.questionnaire.json``. The file is written atomically and never replaced unless asked.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator

from tandem.chair_runtime.files import atomic_write
from tandem.common.errors import InputError

LIKERT_MIN, LIKERT_MAX = 1, 7
LIKERT_ANCHORS = {1: "totally disagree", 4: "neutral", 7: "totally agree"}
QUESTIONNAIRE_VERSION = 1
SUFFIX = ".questionnaire.json"


@dataclass(frozen=True)
class Statement:
    key: str
    label: str
    text: str
    group: str  # "NASA-TLX" | "experience" | "control source"


STATEMENTS: tuple[Statement, ...] = (
    Statement("mental_demand", "Mental demand",
              "The task required a large amount of mental and perceptual activity (e.g. thinking, deciding, "
              "calculating, remembering, looking, searching, etc.)", "NASA-TLX"),
    Statement("physical_demand", "Physical demand",
              "The task required a large amount of physical activity (e.g. pulling, pushing, turning, "
              "controlling, activating, etc.)", "NASA-TLX"),
    Statement("temporal_demand", "Temporal demand", "I needed to be quick to perform the task.", "NASA-TLX"),
    Statement("performance", "Performance",
              "I was successful in accomplishing the goals of the task set by the experimenter (or myself).",
              "NASA-TLX"),
    Statement("effort", "Effort", "I had to work hard (mentally and physically) to accomplish the task.", "NASA-TLX"),
    Statement("frustration", "Frustration level", "I felt irritated / stressed / annoyed during the task.", "NASA-TLX"),
    Statement("enjoyment", "Enjoyment", "I enjoyed driving the wheelchair.", "experience"),
    Statement("haptic_enjoyment", "Haptic enjoyment",
              "I enjoyed driving the wheelchair particularly because I was using the haptic joystick.", "experience"),
    Statement("comfort", "Comfort", "I felt comfortable driving the wheelchair.", "experience"),
    Statement("haptic_comfort", "Haptic comfort",
              "Using the haptic joystick improved my comfort level during the experiment.", "experience"),
    Statement("responsiveness", "Responsiveness", "Wheelchair responded to my actions.", "experience"),
    Statement("assistance_awareness", "Assistance awareness", "I got some external assistance during operation.",
              "experience"),
    Statement("user_control", "User control", "The robotic wheelchair moved under my command.", "control source"),
    Statement("human_assistant_control", "Human assistant control",
              "The robotic wheelchair was operated remotely by the experimenter.", "control source"),
    Statement("robotic_assistant_control", "Robotic assistant control",
              "The robotic wheelchair (i.e. not the experimenter) was interfering with my operation.", "control source"),
)
STATEMENT_KEYS: tuple[str, ...] = tuple(s.key for s in STATEMENTS)


class QuestionnaireAnswers(BaseModel):
    """One participant's ratings after one session; every statement rated 1 … 7, no extras."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    version: int = QUESTIONNAIRE_VERSION
    session: str = Field(description="file name of the session log the answers belong to")
    subject: StrictInt
    answers: dict[str, StrictInt]
    comment: str = ""
    answered_unix: float = Field(default_factory=time.time)

    @field_validator("answers")
    @classmethod
    def _complete_and_on_scale(cls, answers: dict[str, int]) -> dict[str, int]:
        missing = [k for k in STATEMENT_KEYS if k not in answers]
        unknown = sorted(set(answers) - set(STATEMENT_KEYS))
        if missing:
            raise ValueError(f"missing ratings for {', '.join(missing)}")
        if unknown:
            raise ValueError(f"unknown statements {', '.join(unknown)}")
        off = [f"{k}={v}" for k, v in answers.items() if not LIKERT_MIN <= v <= LIKERT_MAX]
        if off:
            raise ValueError(f"ratings must be integers {LIKERT_MIN} … {LIKERT_MAX}: {', '.join(off)}")
        return {k: answers[k] for k in STATEMENT_KEYS}  # canonical order


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"])
    return f"{where}: {err['msg']}" if where else err["msg"]


def make_answers(session_path: str | Path, *, subject: int, answers: dict[str, int],
                 comment: str = "") -> QuestionnaireAnswers:
    """Validated answers for a session; a bad form raises InputError naming the field."""
    try:
        return QuestionnaireAnswers(session=Path(session_path).name, subject=subject, answers=answers,
                                    comment=comment)
    except ValidationError as exc:
        raise InputError(f"questionnaire: {_first_error(exc)}") from None


def questionnaire_path(session_path: str | Path) -> Path:
    """``runs/s03.mcap`` → ``runs/s03.questionnaire.json``."""
    p = Path(session_path)
    return p.with_name(p.stem + SUFFIX)


def save_answers(answers: QuestionnaireAnswers, session_path: str | Path, *, force: bool = False) -> Path:
    """Write the answers beside the session, atomically: a reader sees the old file or the new one.

    Without ``force`` an existing file is never replaced; the hard link that publishes the new
    file fails if one appeared meanwhile, so two consoles cannot overwrite each other.
    """
    path = questionnaire_path(session_path)
    if path.exists() and not force:
        raise InputError(f"{path}: answers already stored (use --force to replace them)")
    text = json.dumps(answers.model_dump(mode="json"), indent=2) + "\n"
    try:
        atomic_write(path, lambda stream: stream.write(text.encode()), replace=force)
    except FileExistsError:
        raise InputError(f"{path}: answers already stored (use --force to replace them)") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot write answers ({exc.strerror or exc})") from None
    return path


def load_answers(session_path: str | Path) -> QuestionnaireAnswers | None:
    """The answers stored beside a session, or None when there are none."""
    path = questionnaire_path(session_path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable questionnaire file ({exc})".splitlines()[0]) from None
    try:
        return QuestionnaireAnswers.model_validate(doc)
    except ValidationError as exc:
        raise InputError(f"{path}: {_first_error(exc)}") from None


def answers_markdown(answers: QuestionnaireAnswers) -> str:
    """A Markdown table of the ratings, grouped as in the paper."""
    lines = ["| statement | rating |", "|:--|--:|"]
    for s in STATEMENTS:
        lines.append(f"| {s.label} ({s.group}) | {answers.answers[s.key]} |")
    text = "\n".join(lines)
    if answers.comment:
        text += f"\n\n*Comment:* {answers.comment}"
    return text
