"""The one error type for bad user input (files, fields, keys), and reading a user's file with it.

The CLI turns it into a one-line message and exit code 2; anything else is a bug and keeps
its traceback.
"""

from __future__ import annotations

import functools
import re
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


def read_text_file(path: str | Path, what: str) -> str:
    """A UTF-8 text file's contents; a missing or unreadable file is one InputError line naming it.

    ``what`` names the kind of file in the message (e.g. "map YAML", "track CSV").
    """
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.__class__.__name__})") from None


def read_yaml_file(path: str | Path, what: str) -> Any:
    """Parse a YAML file, turning every failure into one InputError line naming the file."""
    import yaml  # ~60 ms, and this module is on the ``tandem --help`` path: only when reading

    text = read_text_file(path, what)
    try:
        return yaml.load(text, Loader=_yaml_loader())  # noqa: S506 — a SafeLoader, see below
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise InputError(f"{path}: invalid YAML{at}: {problem}") from None


@functools.cache
def _yaml_loader() -> type:
    """PyYAML's SafeLoader that also reads ``1e-9`` as a float.

    PyYAML follows YAML 1.1, whose floats need a dot: ``resolution: 1e-9`` would be the string
    "1e-9". YAML 1.2 (and map_server's yaml-cpp) read it as a number, so do we; a quoted "1e-9"
    stays a string."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))
    return Loader

