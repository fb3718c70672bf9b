"""The `tandem` entry point itself."""

from __future__ import annotations

import subprocess
import sys

import pytest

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


def test_nip_damping_reaches_the_runtime_config_and_a_bad_value_is_refused() -> None:
    from common.errors import InputError
    from console.chair_cmd import runtime_config
    from console.cli import build_parser

    parser = build_parser()
    assert runtime_config(parser.parse_args(["chair", "--sim", "--nip-damping", "5"])).negotiation.kd_no == 5.0
    assert runtime_config(parser.parse_args(["demo"])).negotiation.kd_no == 0.2  # the paper's gain
    with pytest.raises(InputError, match="--nip-damping"):
        runtime_config(parser.parse_args(["demo", "--nip-damping", "nan"]))
