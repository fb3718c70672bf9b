"""``tandem sweep``: localisation on maps nobody tuned it for — generated worlds and any ROS map."""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from tandem.common.errors import InputError
from tandem.console.sim_cmd import ROBOT_HELP

HELP = "localisation sweep: AMCL over generated worlds × seeds × known and global start, and ROS maps"

DESCRIPTION = """\
Drive one simulated lap (human-assisted unless --assist none, the simulated people as in
`tandem sim`) on each of N generated worlds (`tandem map generate`: rooms with solid and
unknown exteriors, thick and thin walls, a ring corridor, L and U halls, pillars, clutter, a
symmetric room) and any ROS maps given with a path (`tandem map loop` writes one), for each
seed and start, with the scan matcher and AMCL running, and judge each run against the
simulator's truth:

  known start   position RMSE <= 5 cm, yaw RMSE <= 2 deg, and the error never above 0.5 m
  global start  converged to the truth (0.2 m, 10 deg) within 15 s and never above 0.5 m after;
                on a symmetric world, either that or never a confident wrong pose (it said
                uncertain or lost instead)

A global start that misses says when the scans themselves first favoured the truth 9:1 over
every twin the filter's rival search found (twins_resolved_after_s: the running log-odds under
the filter's own laser model, truth and twin each refined on every scan). Later than 15 s, the
world was ambiguous that long along that path: no filter weighing the scans so could have
known sooner.

Writes DIR/sweep.json (every run's localisation summary and verdict) and DIR/sweep.md (the
table); the worlds are written to DIR/worlds/ so any run can be replayed with `tandem sim`.
"""

EPILOG = """\
examples:
  tandem sweep --worlds 30 --seeds 2 --out sweep/ --jobs 2            the full sweep (about 7 min here)
  tandem sweep --worlds 9 --seeds 1 --start known --out quick/        one world of each kind
  tandem sweep --worlds 30 --world-seed 100 --out unseen/ --jobs 2     30 worlds of seeds 100-103
  tandem sweep --worlds 0 --map depot.yaml:depot_loop.csv --out s/     a ROS map with a path of your own
  tandem sweep --worlds 30 --unmapped 10 --out moved/ --jobs 2        maps that lack 10 boxes the lasers see
  tandem map loop turtlebot3_map.yaml --clearance 0.35 --out tb3_loop.csv
  tandem sweep --worlds 0 --robot turtlebot3 --assist none --map turtlebot3_map.yaml:tb3_loop.csv --out tb3/
                                           a map made for a TurtleBot3, driven by one (the chair cannot fit)
  tandem sim --map sweep/worlds/l_hall_0.yaml --path sweep/worlds/l_hall_0.csv --localise global   replay one
"""

STARTS = ("known", "global")
KNOWN_RMSE_M, KNOWN_YAW_DEG, NEVER_ABOVE_M = 0.05, 2.0, 0.5
GLOBAL_WITHIN_S = 15.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sweep", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worlds", type=int, default=30, metavar="N", help="generated worlds, cycling through every kind (default 30)")
    p.add_argument("--world-seed", type=int, default=0, metavar="S",
                   help="the first generated world's seed, as `tandem map generate --seed` (default 0; "
                        "another S sweeps worlds nobody has looked at)")
    p.add_argument("--seeds", type=int, default=2, metavar="K", help="runs per world and start, seeds 0 … K−1 (default 2)")
    p.add_argument("--start", default="known,global", metavar="S[,S]", help="known, global or both (default both)")
    p.add_argument("--map", action="append", default=[], metavar="M.yaml:P.csv",
                   help="also a ROS map with a closed path CSV of your own (repeatable)")
    p.add_argument("--robot", default="arta", metavar="NAME", help=ROBOT_HELP)
    p.add_argument("--assist", choices=("human", "none"), default="human",
                   help="the simulated assistant helps (default) or the simulated user drives alone (her caution "
                        "is a wheelchair's: with the small turtlebot3 between pillars she holds it back)")
    p.add_argument("--unmapped", type=int, default=0, metavar="N",
                   help="N boxes in each run's world, off its path, that the map does not show (as `tandem sim "
                        "--unmapped`; default 0)")
    p.add_argument("--max-lap-time", type=float, default=150.0, metavar="S", help="give up a lap after S s (default 150)")
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel processes (default 1)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="where the worlds and the results go")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


@dataclass(frozen=True)
class Case:
    """One run: a map and its path, a seed, a start, whether the map is symmetric, and what drives."""

    world: str
    map_yaml: str
    path_csv: str
    seed: int
    start: str
    symmetric: bool = False
    robot: str = "arta"
    assist: str = "human"
    unmapped: int = 0  # boxes in the world its map does not show


def verdict(case: Case, loc: dict) -> tuple[bool, str]:
    """Whether a run's localisation summary meets the sweep's figures, and why not."""
    conv = loc.get("converged_after_s")
    if case.start == "known":
        rmse, yaw, worst = loc.get("position_rmse_m"), loc.get("yaw_rmse_deg"), loc.get("max_error_m")
        if conv is None or rmse is None:
            return False, "never converged to the truth"
        if worst is not None and worst > NEVER_ABOVE_M:
            return False, f"error reached {worst:.2f} m (diverged at {loc.get('diverged_after_s')} s)"
        if rmse > KNOWN_RMSE_M or yaw > KNOWN_YAW_DEG:
            return False, f"RMSE {100 * rmse:.1f} cm / {yaw:.2f}°"
        return True, ""
    worst, diverged = loc.get("max_error_m"), loc.get("diverged_after_s")
    stayed = worst is None or worst <= NEVER_ABOVE_M
    if conv is not None and conv <= GLOBAL_WITHIN_S and stayed:
        return True, ""
    if case.symmetric and loc.get("wrong_but_converged_s", math.inf) == 0.0:  # no pose can be told from its twin
        return True, "ambiguous, said so (never a confident wrong pose)"
    if conv is not None and conv <= GLOBAL_WITHIN_S:
        return False, (f"converged after {conv} s, then the error reached {worst:.2f} m (at {diverged} s)"
                       + _twins_note(loc))
    wrong = loc.get("wrong_but_converged_s")
    return False, (f"converged after {conv} s" if conv is not None else "never converged") + (
        f"; {wrong:.1f} s converged on a wrong pose" if wrong else "") + _twins_note(loc)


def _twins_note(loc: dict) -> str:
    """When the scans themselves told the truth from the twins the filter found (session's
    ``twin_resolved_after``): a miss against a world that stayed ambiguous that long."""
    found = loc.get("twins_found") or 0
    if not found:
        return ""
    resolved = loc.get("twins_resolved_after_s")
    when = "never" if resolved is None else f"only at {resolved} s"
    return f"; the scans told the truth 9:1 from the {found} twin(s) the filter found {when}"


def run_case(case: Case, max_lap_time_s: float) -> dict:
    from tandem.chair_runtime.session import SessionConfig, run_session
    from tandem.chair_runtime.sim.robots import robot

    config = SessionConfig(track="path", laps=1, assist=case.assist, seed=case.seed, localise=case.start,
                           map_yaml=case.map_yaml, path_csv=case.path_csv, max_lap_time_s=max_lap_time_s,
                           unmapped=case.unmapped, **robot(case.robot).session_fields())
    summary = run_session(config).summary()
    loc = summary["localisation"]
    ok, why = verdict(case, loc)
    return {**asdict(case), "ok": ok, "why": why, "completed": summary["completed"],
            "collisions": summary["collisions"], "sim_time_s": summary["sim_time_s"], "localisation": loc}


def _cases(args: argparse.Namespace, worlds_dir: Path) -> list[Case]:
    from tandem.chair_runtime.sim.robots import robot
    from tandem.map_tools.generator import generate_world, world_set, write_world

    robot(args.robot)  # a bad name fails before any world is written
    starts = [s.strip() for s in args.start.split(",") if s.strip()]
    if not starts or any(s not in STARTS for s in starts):
        raise InputError(f"--start: must be known, global or known,global, got {args.start!r}")
    if args.unmapped < 0:
        raise InputError(f"--unmapped: must be >= 0, got {args.unmapped}")
    if args.worlds < 0 or args.seeds < 1:
        raise InputError(f"--worlds must be >= 0 and --seeds >= 1, got {args.worlds} and {args.seeds}")
    maps: list[tuple[str, str, str, bool]] = []
    for kind, seed in (world_set(args.worlds, first_seed=args.world_seed) if args.worlds else []):
        world = generate_world(kind, seed)
        yaml_path, csv_path = write_world(world, worlds_dir)
        maps.append((world.name, str(yaml_path), str(csv_path), world.symmetric))
    for spec in args.map:
        yaml_path, sep, csv_path = spec.rpartition(":")
        if not sep or not yaml_path or not csv_path:
            raise InputError(f"--map: expected M.yaml:P.csv, got {spec!r}")
        for f in (yaml_path, csv_path):
            if not Path(f).is_file():
                raise InputError(f"--map: {f}: no such file")
        maps.append((Path(yaml_path).stem, yaml_path, csv_path, False))
    if not maps:
        raise InputError("nothing to sweep: give --worlds N or --map M.yaml:P.csv")
    return [Case(name, y, c, seed, start, sym, args.robot, args.assist, args.unmapped) for name, y, c, sym in maps
            for start in starts for seed in range(args.seeds)]


def _markdown(rows: list[dict]) -> str:
    lines = ["| world | start | seed | ok | RMSE cm | yaw ° | max m | converged s | lost s | wrong+converged s | note |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        loc = r["localisation"]

        def f(key: str, scale: float = 1.0, digits: int = 2) -> str:
            v = loc.get(key)
            return "—" if v is None else f"{v * scale:.{digits}f}"

        lines.append(f"| {r['world']} | {r['start']} | {r['seed']} | {'yes' if r['ok'] else '**no**'} | "
                     f"{f('position_rmse_m', 100, 1)} | {f('yaw_rmse_deg')} | {f('max_error_m')} | "
                     f"{f('converged_after_s', 1, 1)} | {f('time_lost_s', 1, 1)} | {f('wrong_but_converged_s', 1, 1)} | "
                     f"{r['why']} |")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tandem.chair_runtime.files import atomic_write

    if args.jobs < 1:
        raise InputError(f"--jobs: must be at least 1, got {args.jobs}")
    cases = _cases(args, args.out / "worlds")
    try:  # before the runs, not after: a sweep of ROS maps only writes no worlds that would make it
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {args.out}: cannot create ({exc.strerror or exc})") from None
    rows: list[dict] = []
    bar = tqdm(total=len(cases), desc="runs", unit="run", disable=True if (args.no_progress or args.json) else None)
    if args.jobs == 1:
        for case in cases:
            rows.append(run_case(case, args.max_lap_time))
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=mp.get_context("fork")) as pool:
            for row in pool.map(run_case, cases, [args.max_lap_time] * len(cases)):
                rows.append(row)
                bar.update(1)
    bar.close()
    passed = sum(r["ok"] for r in rows)
    by_start = {s: [r for r in rows if r["start"] == s] for s in STARTS}
    result = {"runs": len(rows), "passed": passed,
              "by_start": {s: {"runs": len(v), "passed": sum(r["ok"] for r in v)} for s, v in by_start.items() if v},
              "rows": rows}
    text = json.dumps(result, indent=1)
    atomic_write(args.out / "sweep.json", lambda stream: stream.write(text.encode()))
    table = _markdown(rows)
    atomic_write(args.out / "sweep.md", lambda stream: stream.write(table.encode()))
    if args.json:
        print(text)
    else:
        print(table, end="")
        for s, v in result["by_start"].items():
            print(f"{s} start: {v['passed']}/{v['runs']} runs meet the figures")
        print(f"wrote {args.out / 'sweep.json'} and {args.out / 'sweep.md'}", file=sys.stderr)
    return 0 if passed == len(rows) else 1
