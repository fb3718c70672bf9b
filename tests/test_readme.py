"""The README's command table names every `tandem` command."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from tandem.console.cli import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"


def test_every_command_has_a_row_in_the_readme_table() -> None:
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    rows = set(re.findall(r"^\| `tandem ([a-z]+)", README.read_text(), flags=re.MULTILINE))
    assert set(commands) - rows == set(), "commands missing from README's CLI reference"
    assert rows - set(commands) == set(), "README rows for commands that do not exist"
