"""`tandem demo`: the simulated chair runtime and the browser console, over Zenoh, in one command."""

from __future__ import annotations

import argparse

from tandem.common.errors import InputError
from tandem.console.chair_cmd import add_nip_damping_argument, runtime_config
from tandem.console.sim_cmd import add_session_arguments

HELP = "simulated chair + console in the browser (http://127.0.0.1:8080)"
DESCRIPTION = """\
Start the simulated ARTA lab as a chair runtime (negotiation at 1 kHz, lasers, AMCL, camera,
safety watchdogs) and a console connected to it over Zenoh on loopback, then serve the console
at http://127.0.0.1:8080. The simulated user drives the track; the simulated assistant helps
until you press "take over as assistant" and drive the joystick pad. From the page: record a
demonstration, train the policy on it, switch assist to learned.

A gamepad (Linux evdev; read access to /dev/input/event*, group input) can be either agent:
--gamepad user drives HIP1 instead of the simulated user (the chair stops 80 ms after the pad
goes silent or is unplugged); --gamepad assistant takes over HIP2 from the simulated assistant
at start (a centred stick is a released hand: HIP2 is let go after 150 ms until the stick moves;
the page's take-over button takes it back). For two pads, bind each role by identity with a
device file (docs/deployment.md):

  devices:
    user:      {kind: evdev, match: {phys: "usb-0000:00:14.0-1/input0"}}
    assistant: {kind: evdev, match: {phys: "usb-0000:00:14.0-2/input0"},
                linear: {axis: ABS_RY, invert: true}, angular: {axis: ABS_RX, invert: true}}
"""
EPILOG = """\
examples:
  tandem demo                          open http://127.0.0.1:8080
  tandem demo --assist none --subject 5
  tandem demo --port 8090 --duration 60
  tandem demo --gamepad user           the first gamepad drives the chair as its user
  tandem demo --gamepad assistant --gamepad-name xbox
  tandem demo --devices rig.yaml       roles bound by USB port or serial
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_arguments(p, safety_layer="on")
    p.set_defaults(laps=1_000_000)
    p.add_argument("--chair-id", default="arta", help="the simulated chair's id (default arta)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="console port (default 8080)")
    p.add_argument("--no-camera", action="store_true", help="do not render the front camera")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this many seconds (default: run until Ctrl-C)")
    dev = p.add_argument_group("input devices (docs/deployment.md)")
    which = dev.add_mutually_exclusive_group()
    which.add_argument("--gamepad", choices=("user", "assistant"),
                       help="the first gamepad (joystick axes and buttons) is this agent; left stick, 5%% deadzone")
    which.add_argument("--devices", metavar="FILE.yaml",
                       help="device file binding evdev gamepads or network drivers to user/assistant by identity")
    dev.add_argument("--gamepad-name", metavar="SUBSTR",
                     help="with --gamepad: the first gamepad whose name contains SUBSTR (case-insensitive)")
    dev.add_argument("--device-rate", type=float, default=200.0, metavar="HZ",
                     help="device publish rate (≤ 1000 Hz, default 200)")
    add_nip_damping_argument(dev)
    p.set_defaults(func=run)


def device_rig(args: argparse.Namespace):
    """The devices the options name, opened now (a missing or unreadable pad fails before the chair
    starts), or None for the simulated agents only."""
    from tandem.chair_runtime.devices import DeviceRig, load_device_file, open_gamepad

    if args.gamepad_name is not None and args.gamepad is None:
        raise InputError("--gamepad-name needs --gamepad user or --gamepad assistant")
    if args.devices:
        return DeviceRig.from_specs(load_device_file(args.devices), rate_hz=args.device_rate)
    if args.gamepad:
        return DeviceRig({args.gamepad: open_gamepad(args.gamepad_name)}, rate_hz=args.device_rate)
    return None


def run(args: argparse.Namespace) -> int:
    from tandem.webui.live_sim import run_demo

    config = runtime_config(args, camera=not args.no_camera)
    return run_demo(config, chair_id=args.chair_id, host=args.host, port=args.port, duration_s=args.duration,
                    rig=device_rig(args))
