"""`tandem demo`: the simulated chair driving the ARTA lab, watched in the browser console."""

from __future__ import annotations

import argparse

HELP = "simulated chair + console in the browser (http://127.0.0.1:8080)"
DESCRIPTION = """\
Start the simulated ARTA lab and serve the console: the map, the chair, its laser returns, the
track, the trajectory and the front camera, live in a browser. The simulated user drives the
chosen track; the simulated assistant (or nobody) assists; the session runs in real time
(or faster with --speed) until you stop it with Ctrl-C.
"""
EPILOG = """\
examples:
  tandem demo                          open http://127.0.0.1:8080
  tandem demo --assist none --subject 5
  tandem demo --port 8090 --speed 4    four times real time
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    from console.sim_cmd import add_session_arguments

    p = subparsers.add_parser("demo", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_arguments(p)
    p.set_defaults(laps=1000, camera=True)
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="console port (default 8080)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per real second (default 1)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this many real seconds (default: run until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from console.sim_cmd import session_config
    from webui.live_sim import run_live_simulation

    return run_live_simulation(session_config(args), host=args.host, port=args.port,
                               speed=args.speed, duration_s=args.duration)
