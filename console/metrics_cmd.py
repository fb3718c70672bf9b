"""``tandem metrics``: the paper's per-lap measures of recorded sessions (SPEC §2.5)."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

from tandem.common.errors import InputError, make_parent

HELP = "per-lap metrics of session logs: lap time, proximity, jerk, forces, assistance, model RMSE"

DESCRIPTION = """\
Compute the paper's per-lap measures (sections 6-7) from session logs (.mcap):

  lap_time_s        lap completion time [s]
  proximity_m       mean clearance of the chair footprint to the nearest obstacle [m]
  JU, JA            jerk cost (1/T) integral |d3x/dt3|^2 dt of the user's (HIP1) and the
                    assistant's (HIP2) joystick, after a 4th-order 5 Hz Butterworth run
                    forwards and backwards [1/s^6]
  FU, FA            mean |F_H1N|, |F_H2N| (the coupling springs on the NIP) [N]
  FU_device         mean |F_d1|: the force the user's device renders, which the hand holds
                    against (H: |F_H1N| up to the clamp; NH: eq. 8, |K x_HIP1 + D v_HIP1|) [N]
  assist_magnitude  mean |HIP2|
  rmse_linear, rmse_angular
                    with --model: RMSE per axis between the model's replayed prediction and
                    the logged HIP2
  safety_layer_share
                    the fraction of the lap's 20 Hz ticks in which the laser safety layer slowed
                    the command (0 without the layer, or in logs from before it existed)
"""

EPILOG = """\
examples:
  tandem metrics runs/s03_H.mcap                          per-lap table
  tandem metrics runs/*.mcap --csv laps.csv               every lap of many sessions as CSV
  tandem metrics runs/s03_H.mcap --json                   JSON list of laps
  tandem metrics runs/s03_H.mcap --model s03_demo.npz     add the model's RMSE vs HIP2
"""

_TABLE = (  # (key, header, format); columns are right-aligned to their widest cell
    ("lap", "lap", "{:d}"),
    ("track", "track", "{}"),
    ("lap_time_s", "time s", "{:.2f}"),
    ("proximity_m", "prox m", "{:.3f}"),
    ("JU", "JU", "{:.4g}"),
    ("JA", "JA", "{:.4g}"),
    ("FU", "FU", "{:.4f}"),
    ("FA", "FA", "{:.4f}"),
    ("FU_device", "FU dev", "{:.4f}"),
    ("assist_magnitude", "|HIP2|", "{:.3f}"),
    ("rmse_linear", "rmse lin", "{:.4f}"),
    ("rmse_angular", "rmse ang", "{:.4f}"),
    ("safety_layer_share", "layer", "{:.1%}"),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "metrics", help=HELP, description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.mcap", help="session log(s)")
    p.add_argument("--model", type=Path, metavar="MODEL.npz", help="policy model to replay for the RMSE columns")
    p.add_argument("--json", action="store_true", help="print a JSON list of laps instead of the table")
    p.add_argument("--csv", type=Path, metavar="OUT.csv", help="also write every lap of every session as CSV (folder created if missing)")
    p.set_defaults(func=run)


def _finite_or_none(value: object) -> object:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _cell(fmt: str, value: object) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return fmt.format(value)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from tandem.analysis.metrics import LAPS_TABLE_COLUMNS, METRIC_KEYS, laps_table
    from tandem.chair_runtime.policy.replay import replay_features
    from tandem.chair_runtime.recording import read_session
    logs = [read_session(path) for path in args.sessions]
    predictions: list[np.ndarray | None] = [None] * len(logs)
    if args.model is not None:
        try:
            from tandem.chair_runtime.policy import load_model
        except ImportError as exc:
            raise InputError(f"--model: the policy module is not available ({exc})") from None
        policy = load_model(args.model)
        predictions = [policy.predict(replay_features(log, policy.feature_options)) for log in logs]
    rows = laps_table(logs, predictions=predictions)

    if args.csv is not None:
        try:
            with open(make_parent(args.csv), "w", newline="") as stream:
                writer = csv.DictWriter(stream, fieldnames=LAPS_TABLE_COLUMNS)
                writer.writeheader()
                writer.writerows(rows)
        except OSError as exc:
            raise InputError(f"{args.csv}: cannot write ({exc.strerror or exc})") from None

    keys = ("file", "lap", "track", *(k for k in METRIC_KEYS if args.model is not None or not k.startswith("rmse")))
    if args.json:
        print(json.dumps([{k: _finite_or_none(row[k]) for k in keys} for row in rows], indent=2))
        return 0

    columns = [c for c in _TABLE if c[0] in keys]
    for path in args.sessions:
        laps = [row for row in rows if row["file"] == str(path)]
        print(f"{path}: {len(laps)} lap{'s' if len(laps) != 1 else ''}")
        if not laps:
            continue
        cells = [[_cell(fmt, row[key]) for key, _, fmt in columns] for row in laps]
        widths = [max(len(header), *(len(r[i]) for r in cells)) for i, (_, header, _) in enumerate(columns)]
        print("  " + "  ".join(f"{header:>{w}}" for (_, header, _), w in zip(columns, widths)))
        for r in cells:
            print("  " + "  ".join(f"{c:>{w}}" for c, w in zip(r, widths)))
    if args.csv is not None:
        print(f"wrote {args.csv} ({len(rows)} laps)")
    return 0
