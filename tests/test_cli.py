"""The `tandem` entry point itself."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tandem.common.errors import InputError
from tandem.console import __version__
from tandem.console.cli import COMMAND_MODULES, build_parser


def test_version_prints_and_exits_zero() -> None:
    out = subprocess.run([sys.executable, "-m", "tandem.console", "--version"], capture_output=True, text=True)
    assert out.returncode == 0
    assert out.stdout.strip() == f"tandem {__version__}"


def test_help_lists_every_subcommand() -> None:
    parser = build_parser()
    help_text = parser.format_help()
    names = [m.rsplit(".", 1)[1].removesuffix("_cmd") for m in COMMAND_MODULES]
    for name in names:
        assert name in help_text


def test_nip_damping_reaches_the_runtime_config_and_a_bad_value_is_refused() -> None:
    from tandem.common.errors import InputError
    from tandem.console.chair_cmd import runtime_config
    from tandem.console.cli import build_parser

    parser = build_parser()
    assert runtime_config(parser.parse_args(["chair", "--sim", "--nip-damping", "5"])).negotiation.kd_no == 5.0
    assert runtime_config(parser.parse_args(["demo"])).negotiation.kd_no == 0.2  # the paper's gain
    with pytest.raises(InputError, match="--nip-damping"):
        runtime_config(parser.parse_args(["demo", "--nip-damping", "nan"]))


def test_demo_and_chair_take_the_world_and_track_of_tandem_sim() -> None:
    from tandem.console.chair_cmd import runtime_config

    parser = build_parser()
    for argv in (["demo"], ["chair", "--sim"]):
        session = runtime_config(parser.parse_args([*argv, "--world", "w.yaml", "--track", "rectangle"])).session
        assert (session.world, session.track) == ("w.yaml", "rectangle")
        session = runtime_config(parser.parse_args(argv)).session
        assert (session.world, session.track) == ("lab", "figure8")


def test_the_safety_layer_is_on_for_a_chair_someone_sits_in_and_off_where_the_study_is_rerun() -> None:
    from tandem.console.chair_cmd import runtime_config
    from tandem.console.sim_cmd import session_config

    parser = build_parser()
    for argv in (["demo"], ["chair", "--sim"]):
        assert runtime_config(parser.parse_args(argv)).session.safety_layer is True
        assert runtime_config(parser.parse_args([*argv, "--safety-layer", "off"])).session.safety_layer is False
    assert session_config(parser.parse_args(["sim"])).safety_layer is False
    assert session_config(parser.parse_args(["sim", "--safety-layer", "on"])).safety_layer is True
    assert parser.parse_args(["experiment", "--out", "x"]).safety_layer == "off"


def test_the_robot_chooses_the_body_and_the_lasers_together() -> None:
    from tandem.chair_runtime.sim.lasers import ARTA_RIG, TURTLEBOT3_RIG
    from tandem.console.chair_cmd import runtime_config
    from tandem.console.sim_cmd import session_config

    parser = build_parser()
    chair = session_config(parser.parse_args(["sim"]))
    assert chair.lasers is ARTA_RIG and chair.chair.length == 1.1
    small = session_config(parser.parse_args(["sim", "--robot", "turtlebot3"]))
    assert small.lasers is TURTLEBOT3_RIG and small.chair.length < 0.2
    assert runtime_config(parser.parse_args(["demo", "--robot", "turtlebot3"])).session.lasers is TURTLEBOT3_RIG
    with pytest.raises(InputError, match="robot: must be one of arta, turtlebot3, got 'segway'"):
        session_config(parser.parse_args(["sim", "--robot", "segway"]))


@pytest.mark.parametrize("argv, message", [
    (["demo", "--world", "nope"], "nope: no such world file, and not a built-in world"),
    (["demo", "--track", "nope"], "no track 'nope' (have: figure8, rectangle)"),
    (["chair", "--sim", "--world", "nope"], "nope: no such world file"),
    (["chair", "--sim", "--track", "nope"], "no track 'nope'"),
])
def test_a_bad_world_or_track_is_a_one_line_error(argv: list[str], message: str) -> None:
    out = subprocess.run([sys.executable, "-m", "tandem.console", *argv, "--no-camera", "--duration", "1"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_user_sender_binds_the_network_user_and_needs_it() -> None:
    from tandem.common.errors import InputError
    from tandem.console.chair_cmd import runtime_config

    parser = build_parser()
    config = runtime_config(parser.parse_args(["chair", "--sim", "--user-input", "network", "--user-sender", "rig"]))
    assert config.user_input == "network" and config.user_sender == "rig"
    assert runtime_config(parser.parse_args(["chair", "--sim"])).user_sender is None
    with pytest.raises(InputError, match="--user-sender: binds a network user device"):
        runtime_config(parser.parse_args(["chair", "--sim", "--user-sender", "rig"]))
    with pytest.raises(InputError, match="user_sender"):
        runtime_config(parser.parse_args(["chair", "--sim", "--user-input", "network", "--user-sender", "a/b"]))
