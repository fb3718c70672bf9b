"""``tandem map``: write the built-in lab as a ROS map, describe a map, draw one."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tandem.common.errors import InputError
from tandem.common.extras import require

HELP = "ROS maps: write the ARTA lab, inspect a map, render a map to PNG"

DESCRIPTION = """\
Occupancy maps in ROS map_server format (a YAML file beside a PGM/PNG image).

  lab     write the built-in ARTA lab world as DIR/lab.yaml + DIR/lab.pgm, and its
          world spec (room, obstacles, desk, tracks, start spot) as DIR/lab_world.yaml
  info    size, resolution, origin and free / occupied / unknown cell counts of a map
  render  draw a map to PNG, optionally with a world's objects, tracks and start spot
  generate  procedural test worlds (rooms with solid or unknown exteriors, thin and thick walls,
          corridors, L and U halls, pillars, clutter, a symmetric room), each a map plus a closed
          drivable path CSV: what `tandem sweep` localises on
  loop    a closed path around any map's free space, a given distance from every obstacle
"""

EPILOG = """\
examples:
  tandem map lab --out maps/                      ARTA lab at 5 cm per cell
  tandem map lab --out maps/ --resolution 0.025   the same at 2.5 cm
  tandem map info maps/lab.yaml                   human-readable summary
  tandem map info maps/lab.yaml --json            the same as JSON
  tandem map render maps/lab.yaml --out lab.png --world lab
  tandem map render other.yaml --out other.png --world maps/lab_world.yaml
  tandem map generate l_hall --seed 3 --out worlds/       worlds/l_hall_3.yaml + .pgm + .csv
  tandem map generate all --count 30 --out worlds/        30 worlds cycling through every kind
  tandem sim --map worlds/l_hall_3.yaml --path worlds/l_hall_3.csv --laps 1 --localise
  tandem map loop depot.yaml --out depot_loop.csv          a path of your own on any ROS map
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "map", help=HELP, description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="map_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])

    lab = sub.add_parser(
        "lab",
        help="write the ARTA lab as a ROS map plus its world spec",
        description="Rasterise the built-in ARTA lab world and write DIR/lab.yaml, DIR/lab.pgm and DIR/lab_world.yaml.",
        epilog="example:\n  tandem map lab --out maps/ --resolution 0.05",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    lab.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (created if missing)")
    lab.add_argument("--resolution", type=float, default=0.05, metavar="M", help="metres per cell (default 0.05)")
    lab.set_defaults(func=run_lab)

    info = sub.add_parser(
        "info",
        help="size and cell counts of a ROS map",
        description="Print width, height (cells), resolution (m/cell), origin [x, y, yaw] and how many cells "
        "the chair reads as free (0-19), in between (20-64: neither free nor an obstacle, a scale "
        "map's greys), occupied (65-100) and unknown (-1); every cell is in one count. Also how many free cells "
        "are free only because free_thresh is above 0.196 (unknown_read_as_free): nav2's map_saver writes unknown "
        "as grey 205 with free_thresh 0.25, and such a map reloads its unknown outside as free floor.",
        epilog="examples:\n  tandem map info maps/lab.yaml\n  tandem map info maps/lab.yaml --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    info.add_argument("map", type=Path, metavar="FILE.yaml", help="map YAML (map_server format)")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.set_defaults(func=run_info)

    render = sub.add_parser(
        "render",
        help="draw a ROS map to PNG",
        description="Draw a map to PNG with axes in metres; with --world, also the world's objects, tracks and start spot.",
        epilog="examples:\n  tandem map render maps/lab.yaml --out lab.png --world lab\n"
        "  tandem map render maps/lab.yaml --out lab.png --world maps/lab_world.yaml\n"
        "  tandem map render depot.yaml --path depot_loop.csv --out depot.png   a path of your own, start arrowed",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    render.add_argument("map", type=Path, metavar="FILE.yaml", help="map YAML (map_server format)")
    render.add_argument("--out", required=True, type=Path, metavar="PNG", help="image to write (folder created if missing)")
    render.add_argument("--force", action="store_true", help="replace an existing --out file (never the map's own image)")
    render.add_argument("--world", metavar="W", help="world name (lab, arta_lab) or world YAML path "
                        "(default: MAP_world.yaml beside the map, when there is one)")
    render.add_argument("--path", type=Path, metavar="P.csv",
                        help="also draw a closed path CSV (x,y, as `tandem sim --path` reads it), its start arrowed")
    render.set_defaults(func=run_render)

    from tandem.map_tools.generator import KINDS

    generate = sub.add_parser(
        "generate",
        help="procedural test worlds with drivable paths",
        description="Write procedural ROS maps (map_server YAML + PGM) and a closed path CSV through each, the "
        "path 0.95 m from every obstacle so the chair can drive it. The same kind and seed give the same world.",
        epilog="examples:\n  tandem map generate corridor --seed 0 --out worlds/\n"
        "  tandem map generate all --count 30 --out worlds/",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    generate.add_argument("kind", choices=(*KINDS, "all"), help="the kind of world, or all kinds in turn")
    generate.add_argument("--seed", type=int, default=0, help="the first seed (default 0)")
    generate.add_argument("--count", type=int, default=None, metavar="N",
                          help="how many worlds (default: 1, or one of each kind with 'all')")
    generate.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (created if missing)")
    generate.set_defaults(func=run_generate)

    from tandem.map_tools.generator import PATH_CLEARANCE_M

    loop = sub.add_parser(
        "loop",
        help="a closed drivable path around a map's free space",
        description="Write a closed path CSV (x,y) that goes once around the largest free region of any ROS map, "
        f"every point of it CLEARANCE from any obstacle: by default {PATH_CLEARANCE_M} m, the chair's half "
        "diagonal (0.64 m) and 0.3 m to spare. Its first point is the start, heading along the first segment.",
        epilog="examples:\n  tandem map loop depot.yaml --out depot_loop.csv\n"
        "  tandem map loop turtlebot3_map.yaml --clearance 0.35 --out tb3_loop.csv   for a TurtleBot3 (--robot turtlebot3)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    loop.add_argument("map", type=Path, metavar="FILE.yaml", help="map YAML (map_server format)")
    loop.add_argument("--clearance", type=float, default=PATH_CLEARANCE_M, metavar="M",
                      help=f"metres from every obstacle (default {PATH_CLEARANCE_M})")
    loop.add_argument("--out", required=True, type=Path, metavar="P.csv", help="path CSV to write")
    loop.add_argument("--force", action="store_true", help="replace an existing --out file")
    loop.set_defaults(func=run_loop)


def world_file_beside(map_yaml: Path) -> Path:
    """Where a map's world spec goes: ``lab.yaml`` → ``lab_world.yaml`` (written by ``map lab``,
    found by ``map render``)."""
    return map_yaml.with_name(f"{map_yaml.stem}_world.yaml")


def run_lab(args: argparse.Namespace) -> int:
    from tandem.map_tools.ros_map import save_map
    from tandem.map_tools.world import load_world

    if not args.resolution > 0:
        raise InputError(f"--resolution must be > 0, got {args.resolution}")
    world = load_world("lab")
    grid = world.rasterise(args.resolution)
    out: Path = args.out
    map_yaml = out / "lab.yaml"
    world_yaml = world_file_beside(map_yaml)
    try:
        out.mkdir(parents=True, exist_ok=True)
        save_map(grid, map_yaml)
        world.to_yaml(world_yaml)
    except OSError as exc:
        raise InputError(f"{out}: cannot write ({exc.strerror or exc})") from None
    counts = grid.counts()
    print(
        f"wrote {map_yaml}, {out / 'lab.pgm'} ({grid.width} x {grid.height} cells @ {grid.resolution:g} m, "
        f"{counts['occupied']} occupied) and {world_yaml}"
    )
    return 0


def map_summary(path: Path) -> dict:
    """The ``info`` fields of a map file."""
    from tandem.map_tools.ros_map import load_map, unknown_read_as_free

    grid = load_map(path)
    return {
        "width": grid.width,
        "height": grid.height,
        "resolution": grid.resolution,
        "origin": list(grid.origin),
        **grid.counts(),
        "unknown_read_as_free": unknown_read_as_free(path),
    }


def run_info(args: argparse.Namespace) -> int:
    info = map_summary(args.map)
    if args.json:
        print(json.dumps(info))
        return 0
    w, h, r = info["width"], info["height"], info["resolution"]
    total = w * h
    x, y, yaw = info["origin"]
    print(f"{args.map}")
    print(f"  size        {w} x {h} cells ({w * r:.2f} m x {h * r:.2f} m)")
    print(f"  resolution  {r:g} m/cell")
    print(f"  origin      [{x:g}, {y:g}, {yaw:g}]")
    for key in ("free", "in_between", "occupied", "unknown"):
        print(f"  {key.replace('_', ' '):<11} {info[key]:>9} ({100.0 * info[key] / total:5.1f} %)")
    if info["unknown_read_as_free"]:
        print(f"  note: {info['unknown_read_as_free']} free cells are free only because free_thresh is above "
              "0.196: greys such as map_saver's unknown (205), as nav2 reads them too (its saver writes 0.25); "
              "set free_thresh: 0.196 in the YAML to keep them unknown")
    return 0


def run_render(args: argparse.Namespace) -> int:
    require("figures", purpose="tandem map render")
    from tandem.map_tools.render import render_map
    from tandem.map_tools.ros_map import load_map_with_metadata
    from tandem.map_tools.tracks import Track
    from tandem.map_tools.world import load_world

    grid, meta = load_map_with_metadata(args.map)
    if args.out.resolve() == meta.image.resolve():
        raise InputError(f"--out {args.out} is the image of {args.map} itself: write the picture elsewhere")
    if args.out.exists() and not args.force:
        raise InputError(f"{args.out} exists: pass --force to replace it")
    beside = world_file_beside(args.map)
    found = args.world is None and beside.exists()
    world_arg = str(beside) if found else args.world
    world = load_world(world_arg) if world_arg else None
    tracks, start = [], None
    if args.path is not None:
        path = Track.from_csv(args.path, name=args.path.name)
        tracks, start = [path], path.start_pose
    out = render_map(grid, world=world, tracks=tracks, start=start, out_path=args.out, title=f"{args.map.name}" + (f" + {world.name}" if world else ""))
    print(f"wrote {out}" + (f" (world from {beside}, found beside the map)" if found else ""))
    return 0


def run_generate(args: argparse.Namespace) -> int:
    from tandem.map_tools.generator import KINDS, generate_world, world_set, write_world

    if args.seed < 0:
        raise InputError(f"--seed: must be >= 0, got {args.seed}")
    count = args.count if args.count is not None else (len(KINDS) if args.kind == "all" else 1)
    if count < 1:
        raise InputError(f"--count: must be at least 1, got {count}")
    pairs = world_set(count, first_seed=args.seed) if args.kind == "all" else [
        (args.kind, args.seed + i) for i in range(count)]
    for kind, seed in pairs:
        world = generate_world(kind, seed)
        yaml_path, csv_path = write_world(world, args.out)
        print(f"{yaml_path} {csv_path}{'  (symmetric)' if world.symmetric else ''}")
    return 0


def run_loop(args: argparse.Namespace) -> int:
    from tandem.map_tools.generator import drivable_loop, write_path
    from tandem.map_tools.ros_map import load_map
    from tandem.map_tools.tracks import Track

    if not args.clearance > 0:
        raise InputError(f"--clearance: must be > 0, got {args.clearance}")
    if args.out.exists() and not args.force:
        raise InputError(f"{args.out} exists: pass --force to replace it")
    grid = load_map(args.map)
    try:
        path = drivable_loop(grid, args.clearance)
    except InputError as exc:
        raise InputError(f"{args.map}: {exc}") from None
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_path(path, args.out)
    except OSError as exc:
        raise InputError(f"{args.out}: cannot write ({exc.strerror or exc})") from None
    length = Track.from_csv(args.out).length  # the path as written and as `tandem sim` will read it
    print(f"wrote {args.out}: {len(path)} corners, {length:.1f} m, {args.clearance:g} m from every obstacle")
    return 0
