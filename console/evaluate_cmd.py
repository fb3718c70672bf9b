"""``tandem evaluate``: how closely a trained policy predicts the human assistant, lap by lap."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "replay sessions through a trained policy: per-lap RMSE against the human assistant's HIP2"

DESCRIPTION = """\
Replay the inputs of sessions recorded with --assist human (scans, chair velocity, the user's
joystick) through a trained policy, offline, and compare its command with what the assistant
did (HIP2), per lap and over all laps pooled:

  rmse_linear, rmse_angular   sqrt(mean((prediction - HIP2)^2)) per axis (paper: < 0.06)
  assist_magnitude_human      mean |HIP2|
  assist_magnitude_model      mean |prediction|

With --baseline, also a ridge regression fit on the model's own training rows (same lap, same
20-D feature): the linear baseline a GP should beat.

  rmse_linear_ridge, rmse_angular_ridge

Offline replay applies the model's confidence scaling but not its live smoothing.
"""

EPILOG = """\
examples:
  tandem evaluate s3.npz later3.mcap                  per-lap table and the pooled row
  tandem evaluate s3.npz fig8.mcap rect.mcap --json   several sessions, JSON
  tandem evaluate s3.npz later3.mcap --baseline       beside a ridge regression on the same lap
"""

_TABLE = (  # (key, header, format)
    ("lap", "lap", "{}"),
    ("track", "track", "{}"),
    ("n_samples", "n", "{:d}"),
    ("rmse_linear", "rmse lin", "{:.4f}"),
    ("rmse_angular", "rmse ang", "{:.4f}"),
    ("assist_magnitude_human", "|HIP2|", "{:.3f}"),
    ("assist_magnitude_model", "|model|", "{:.3f}"),
)
_BASELINE_TABLE = (
    ("rmse_linear_ridge", "ridge lin", "{:.4f}"),
    ("rmse_angular_ridge", "ridge ang", "{:.4f}"),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate", help=HELP, description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("model", type=Path, metavar="MODEL.npz", help="trained policy (tandem train)")
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.mcap", help="session log(s) with human assistance")
    p.add_argument("--baseline", action="store_true",
                   help="also score ridge regression fit on the model's own training rows (the linear baseline)")
    p.add_argument("--json", action="store_true", help='print {"model", "laps": [...], "overall": {...}} as JSON')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tandem.chair_runtime.policy import load_model
    from tandem.chair_runtime.policy.training import evaluate
    from tandem.chair_runtime.recording import read_session

    policy = load_model(args.model)
    logs = [read_session(path) for path in args.sessions]
    laps, overall = evaluate(policy, logs, baseline=args.baseline)
    if args.json:
        out = {"model": str(args.model), "laps": [s.as_dict() for s in laps], "overall": overall.as_dict()}
        print(json.dumps(out, indent=2))
        return 0

    columns = (*_TABLE, *_BASELINE_TABLE) if args.baseline else _TABLE
    if len(logs) > 1:
        columns = (("file", "file", "{}"), *columns)
    rows = [s.as_dict() for s in laps] + [{**overall.as_dict(), "file": "", "lap": "all", "track": ""}]
    cells = [[fmt.format(row[key]) for key, _, fmt in columns] for row in rows]
    widths = [max(len(header), *(len(r[i]) for r in cells)) for i, (_, header, _) in enumerate(columns)]
    print(f"{args.model} on {', '.join(map(str, args.sessions))}")
    print("  " + "  ".join(f"{header:>{w}}" for (_, header, _), w in zip(columns, widths)))
    for k, r in enumerate(cells):
        if k == len(laps):
            print("  " + "  ".join("-" * w for w in widths))
        print("  " + "  ".join(f"{c:>{w}}" for c, w in zip(r, widths)))
    return 0
