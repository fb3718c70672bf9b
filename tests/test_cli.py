"""The `tandem` entry point itself."""

from __future__ import annotations

import subprocess
import sys

from console import __version__
from console.cli import COMMAND_MODULES, build_parser


def test_version_prints_and_exits_zero() -> None:
    out = subprocess.run([sys.executable, "-m", "console", "--version"], capture_output=True, text=True)
    assert out.returncode == 0
    assert out.stdout.strip() == f"tandem {__version__}"


def test_help_lists_every_subcommand() -> None:
    parser = build_parser()
    help_text = parser.format_help()
    names = [m.rsplit(".", 1)[1].removesuffix("_cmd") for m in COMMAND_MODULES]
    for name in names:
        assert name in help_text
