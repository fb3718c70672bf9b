"""The one error type for bad user input (files, fields, keys).

The CLI turns it into a one-line message and exit code 2; anything else is a bug and keeps
its traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class InputError(ValueError):
    """Bad input from a user: a file, field or key. The message names it."""


class InputWarning(UserWarning):
    """Input that was usable only in part (e.g. a session log cut short by a kill, read up to the
    cut). The CLI prints it as one line on stderr and goes on."""


def make_parent(path: str | Path) -> Path:
    """Create the folder an output file goes in, if missing (every ``--out``/``--csv`` does: the
    same rule as an output folder); a folder that cannot be made is an InputError naming it."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path}: cannot create its folder {path.parent} ({exc.strerror or exc})") from None
    return path


def read_yaml_file(path: str | Path, what: str) -> Any:
    """Parse a YAML file, turning every failure into one InputError line naming the file.

    ``what`` names the kind of file in the message (e.g. "map YAML", "world file").
    """
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.__class__.__name__})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise InputError(f"{path}: invalid YAML{at}: {problem}") from None
