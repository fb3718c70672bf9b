"""`tandem demo`: the simulated chair runtime and the browser console, over Zenoh, in one command."""

from __future__ import annotations

import argparse

HELP = "simulated chair + console in the browser (http://127.0.0.1:8080)"
DESCRIPTION = """\
Start the simulated ARTA lab as a chair runtime (negotiation at 1 kHz, lasers, AMCL, camera,
safety watchdogs) and a console connected to it over Zenoh on loopback, then serve the console
at http://127.0.0.1:8080. The simulated user drives the track; the simulated assistant helps
until you press "take over as assistant" and drive the joystick pad. From the page: record a
demonstration, train the policy on it, switch assist to learned.
"""
EPILOG = """\
examples:
  tandem demo                          open http://127.0.0.1:8080
  tandem demo --assist none --subject 5
  tandem demo --port 8090 --duration 60
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    from console.sim_cmd import add_session_arguments

    p = subparsers.add_parser("demo", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_arguments(p)
    p.set_defaults(laps=1_000_000)
    p.add_argument("--chair-id", default="arta", help="the simulated chair's id (default arta)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="console port (default 8080)")
    p.add_argument("--no-camera", action="store_true", help="do not render the front camera")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this many seconds (default: run until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from console.chair_cmd import runtime_config
    from webui.live_sim import run_demo

    return run_demo(runtime_config(args, camera=not args.no_camera), chair_id=args.chair_id, host=args.host,
                    port=args.port, duration_s=args.duration)
