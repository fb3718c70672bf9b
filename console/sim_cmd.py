"""`tandem sim`: one whole session of the simulated ARTA lab, faster than real time."""

from __future__ import annotations

import argparse
import json

from tandem.common.errors import InputError

HELP = "run a simulated session headless and record it as MCAP"
DESCRIPTION = """\
Run one session of the simulated chair: chair, three lasers and the combiner, haptic
negotiation at 1 kHz (its exact multi-step form), a simulated user and assistant, lap detection
with the bell — as fast as the machine allows — and record it to an MCAP session log that
Foxglove, `tandem metrics` and `tandem train` read.

Who drives is set by --subject (the simulated person, drawn reproducibly from the id) and
--seed (this run's noise). --assist chooses who helps: nobody, the simulated human assistant,
or a learned policy (--model, HRI: the assistant's device is off).
"""
EPILOG = """\
examples:
  tandem sim --track figure8 --laps 2 --assist human --out s1.mcap
  tandem sim --laps 1 --out s1.mcap --force        replace s1.mcap when this run is done
  tandem sim --assist none --subject 7 --seed 3 --json
  tandem sim --map maps/depot.yaml --path loop.csv --laps 1 --localise
  tandem sim --map turtlebot3_map.yaml --path tb3_loop.csv --robot turtlebot3 --localise global
  tandem sim --laps 1 --localise --unmapped 10 --json   AMCL on a map that lacks 10 boxes the lasers see
  tandem sim --assist learned --model subject7.npz --feedback none
  tandem sim --assist learned --model subject7.npz --safety-layer on   the learned policy, kept off the walls
  tandem sim --assist learned --model subject7.npz --supervised --out r1.mcap   she takes over where it errs
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_arguments(p)
    p.add_argument("--out", metavar="FILE.mcap",
                   help="write the session log here (folder created if missing; written as FILE.mcap.partial "
                        "and renamed when finished, so a killed run leaves FILE.mcap.partial, which every tool reads)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out file once this run's log is finished (a killed run leaves it as it was)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


ROBOT_HELP = ("what drives: arta (the chair, default) or turtlebot3 (a TurtleBot3 Burger with its LDS-01, for "
              "maps made for that robot, where the chair does not fit)")
SAFETY_LAYER_HELP = ("the laser safety layer between the negotiation and the chair: it slows the command so the "
                     "chair can always stop before the nearest laser return on its arc, never speeds it up, "
                     "never steers (default {default}: {why})")


def add_safety_layer_argument(p: argparse.ArgumentParser | argparse._ArgumentGroup, *, default: str) -> None:
    """``--safety-layer on|off``: on for a chair someone sits in, off where the paper's study is rerun."""
    why = "a chair someone sits in" if default == "on" else "the paper's study ran without one"
    p.add_argument("--safety-layer", choices=("on", "off"), default=default,
                   help=SAFETY_LAYER_HELP.format(default=default, why=why))


def add_session_arguments(p: argparse.ArgumentParser, *, safety_layer: str = "off") -> None:
    """The options that choose a session: shared by `sim`, `chair` and `demo` (``safety_layer``:
    the layer's default here)."""
    g = p.add_argument_group("session")
    g.add_argument("--track", default="figure8", help="track name in the world (figure8, rectangle); default figure8")
    g.add_argument("--laps", type=int, default=2, help="laps to drive (default 2)")
    g.add_argument("--assist", choices=("none", "human", "learned"), default="human",
                   help="who assists: nobody, the simulated human, or a learned policy (default human)")
    g.add_argument("--feedback", choices=("haptic", "none"), default="haptic",
                   help="haptic (H) or non-haptic (NH, eq. 8) feedback to the user (default haptic)")
    g.add_argument("--subject", type=int, default=1, help="simulated user id (who drives; default 1)")
    g.add_argument("--assistant", type=int, default=0, help="simulated assistant id (default 0)")
    g.add_argument("--seed", type=int, default=0, help="this run's noise (default 0)")
    g.add_argument("--phase", default="session", help="protocol phase recorded in the log (default session)")
    g.add_argument("--model", metavar="MODEL.npz", help="learned policy for --assist learned")
    g.add_argument("--camera", action="store_true", help="render and record the front camera (off by default)")
    g.add_argument("--localise", nargs="?", const="known", choices=("known", "global"),
                   help="run scan matcher + AMCL; 'global' starts without an initial pose")
    g.add_argument("--kidnap", type=float, default=None, metavar="S",
                   help="teleport the chair to the track's far side at S seconds (tests AMCL recovery)")
    g.add_argument("--max-lap-time", type=float, default=120.0, metavar="S",
                   help="give up a lap after this many simulated seconds (default 120)")
    g.add_argument("--supervised", action="store_true",
                   help="in assist learned the simulated assistant supervises the policy: she takes HIP2 over "
                        "when she would have intervened and gives it back when she would have let go; each "
                        "take-over is logged per tick, for `tandem train --interventions`")
    add_safety_layer_argument(g, default=safety_layer)
    w = p.add_argument_group("world (choose one)")
    w.add_argument("--world", default="lab", help="built-in world name or world YAML (default lab)")
    w.add_argument("--map", dest="map_yaml", metavar="M.yaml", help="any ROS map instead of a world")
    w.add_argument("--path", dest="path_csv", metavar="P.csv",
                   help="with --map: closed waypoint path, CSV header x,y (metres), first point = start")
    w.add_argument("--robot", default="arta", metavar="NAME", help=ROBOT_HELP)
    w.add_argument("--unmapped", type=int, default=0, metavar="N",
                   help="put N boxes (0.3-0.6 m, drawn from --seed) in the world, off the track, that the "
                        "chair's map does not show: a map gone out of date (default 0)")


def session_config(args: argparse.Namespace):
    from tandem.chair_runtime.session import SessionConfig
    from tandem.chair_runtime.sim.robots import robot

    if (args.map_yaml is None) != (args.path_csv is None):
        raise InputError("--map and --path go together: a ROS map needs a waypoint path to drive")
    if args.assist == "learned" and not args.model:
        raise InputError("--assist learned needs --model MODEL.npz (train one with `tandem train`)")
    if args.laps < 1:
        raise InputError(f"--laps: must be at least 1, got {args.laps}")
    if args.unmapped < 0:
        raise InputError(f"--unmapped: must be >= 0, got {args.unmapped}")
    on_robot = robot(args.robot).session_fields()
    return SessionConfig(
        track=args.track if args.path_csv is None else "path",
        laps=args.laps,
        assist=args.assist,
        feedback=args.feedback,
        subject=args.subject,
        assistant_id=args.assistant,
        seed=args.seed,
        phase=args.phase,
        world=args.world,
        map_yaml=args.map_yaml,
        path_csv=args.path_csv,
        camera=args.camera,
        model_path=args.model,
        localise=args.localise,
        max_lap_time_s=args.max_lap_time,
        kidnap_at_s=args.kidnap,
        safety_layer=args.safety_layer == "on",
        supervised=args.supervised,
        unmapped=args.unmapped,
        **on_robot,
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tandem.chair_runtime.session import run_session
    config = session_config(args)
    if args.out and Path(args.out).exists() and not args.force:
        raise InputError(f"{args.out} exists: pass --force to replace it")
    try:
        result = run_session(config, out=args.out, progress=not (args.no_progress or args.json),
                             exist="replace" if args.force else "error")
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the log so far was finished on the way out
        if args.out and Path(args.out).exists():
            print(f"wrote {args.out} (stopped early)", flush=True)
        raise
    summary = result.summary()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(result.describe())
        if args.out:
            print(f"wrote {args.out}")
    return 0
