"""A sensitivity sweep: the same study at several points of the people's and the NIP's parameters.

``tandem experiment --sweep KEY=V1,V2 … --point 'LABEL: KEY=V,KEY=V' …`` asks what the study
(and, with ``--ceiling``, the learnability ceiling) would say with another assistant, user or
NIP. The points are the study as designed (always first: what every other point is read
against), every combination of the ``--sweep`` values (a grid), then each ``--point`` (several
keys at once, e.g. an assistant without delay *and* lag). A point's keys are overrides
(``chair_runtime.sim.overrides``): the people's defaults and draws are never changed.

The sweep directory holds ``points/<slug>/``, each a normal, resumable study directory
(``study.json`` records its overrides), and across the points ``sweep.json`` (the points),
``sweep.csv`` (one row a point), ``figures/sweep.png`` and ``report.md``. All points' subjects
go into one queue (local processes or a Dask cluster), so no worker waits for a point to end.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tandem.analysis.study.protocol import STUDY_FILE, plain_json, write_json_atomic
from tandem.chair_runtime.sim.overrides import Overrides
from tandem.common.errors import InputError

BASELINE_SLUG = "baseline"
BASELINE_LABEL = "as designed"
SWEEP_FILE = "sweep.json"
POINTS_DIR = "points"
_ASSIGNMENT = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*=\s*(.*?)\s*$")


@dataclass(frozen=True)
class Point:
    """One study of a sweep: its label in the report, and what it changes."""

    label: str
    overrides: Overrides

    @property
    def slug(self) -> str:
        """Its directory under ``points/``: ``baseline``, or ``key=value+key=value``."""
        return "+".join(f"{k}={v:g}" for k, v in self.overrides.values) or BASELINE_SLUG


def _values(option: str, key: str, text: str) -> list[str]:
    values = [v.strip() for v in text.split(",")]
    if not all(values):
        raise InputError(f"{option} {key}: expected {key}=V1,V2,…, got {key}={text!r}")
    return values


def _assignment(option: str, text: str) -> tuple[str, str]:
    match = _ASSIGNMENT.match(text)
    if match is None:
        raise InputError(f"{option}: expected KEY=VALUE (e.g. assistant.reaction_delay=0), got {text!r}")
    return match.group(1), match.group(2)


def _label(overrides: Overrides) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in overrides.values)


def grid_points(texts: Sequence[str]) -> list[Point]:
    """Every combination of repeated ``--sweep KEY=V1,V2,…`` (one point per value of a single one)."""
    axes: dict[str, list[str]] = {}
    for text in texts:
        key, values = _assignment("--sweep", text)
        if key in axes:
            raise InputError(f"--sweep {key}: given twice; list all its values in one --sweep {key}=V1,V2,…")
        axes[key] = _values("--sweep", key, values)
    points = []
    for combo in itertools.product(*axes.values()):
        overrides = _overrides("--sweep", zip(axes, combo))
        points.append(Point(_label(overrides), overrides))
    return points if axes else []


def explicit_point(text: str) -> Point:
    """``--point '[LABEL:] KEY=V,KEY=V'``: one point setting several keys at once."""
    label, colon, body = text.rpartition(":") if ":" in text else ("", "", text)
    pairs = [_assignment("--point", part) for part in body.split(",") if part.strip()]
    if not pairs:
        raise InputError(f"--point: expected [LABEL:] KEY=V,KEY=V (e.g. 'no delay: assistant.reaction_delay=0'), "
                         f"got {text!r}")
    overrides = _overrides("--point", pairs)
    return Point(label.strip() or _label(overrides), overrides)


def _overrides(option: str, pairs) -> Overrides:
    try:
        return Overrides.of(list(pairs))
    except InputError as exc:
        raise InputError(f"{option} {exc}") from None


def sweep_points(grid: Sequence[str] = (), points: Sequence[str] = ()) -> list[Point]:
    """The study as designed, then the grid, then the explicit points; a point given twice
    (the same overrides) is one point."""
    out = [Point(BASELINE_LABEL, Overrides())]
    for point in [*grid_points(grid), *(explicit_point(p) for p in points)]:
        if all(point.overrides != p.overrides for p in out):
            out.append(point)
    slugs = [p.slug for p in out]
    if len(set(slugs)) != len(slugs):  # values that differ only past %g's six digits
        raise InputError(f"--sweep: two points would share the directory {max(slugs, key=slugs.count)!r}; "
                         "give values that differ in their first six digits")
    return out


def point_dir(root: Path, point: Point) -> Path:
    return Path(root) / POINTS_DIR / point.slug


def prepare_sweep(root: Path, points: Sequence[Point], study: Mapping) -> None:
    """Create the sweep directory (refusing a plain study's) and record its points."""
    root = Path(root)
    if (root / STUDY_FILE).exists():
        raise InputError(f"--out {root}: holds a study, not a sweep; give the sweep a new directory")
    root.mkdir(parents=True, exist_ok=True)
    write_json_atomic(root / SWEEP_FILE, {
        "study": dict(study),
        "points": [{"label": p.label, "slug": p.slug, "overrides": p.overrides.as_dict()} for p in points],
    })


# ------------------------------------------------------------------------------------------
# Across the points
# ------------------------------------------------------------------------------------------
def _median(values) -> float:
    values = np.asarray([v for v in values if v is not None], dtype=float)
    return float(np.median(values)) if values.size else float("nan")


def point_row(point: Point, root: Path, summary: Mapping, ceilings: Sequence[Mapping] | None) -> dict:
    """One row of ``sweep.csv``: what the point changes, and what its study says."""
    import pandas as pd

    d = point_dir(root, point)
    laps, evals = pd.read_csv(d / "laps.csv"), pd.read_csv(d / "model_eval.csv")
    done = laps[laps["status"] == "completed"]
    row: dict = {"point": point.slug, "label": point.label, **point.overrides.as_dict(),
                 "findings_agree": sum(bool(f["agree"]) for f in summary["findings"]),
                 "findings": len(summary["findings"]),
                 "laps_completed": int(len(done)), "laps_planned": int(len(laps)),
                 "collisions": int(laps["collisions"].fillna(0).sum()),
                 **{f"lap_time_s_{g}": float(done.loc[done["group"] == g, "lap_time_s"].mean()) for g in ("HHI", "HRI")},
                 **{f"gp_rmse_{axis}": _median(evals[f"rmse_{axis}"]) for axis in ("linear", "angular")}}
    if ceilings:
        for key in ("ceiling_linear", "ceiling_angular", "with_aim_linear", "with_aim_angular"):
            values = np.asarray([c[key] for c in ceilings], dtype=float)
            row |= {key: float(np.median(values)), f"{key}_min": float(values.min()), f"{key}_max": float(values.max())}
        row["ceiling_subjects"] = len(ceilings)
    return row


def _f(x: float, digits: int = 3) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def sweep_markdown(rows: Sequence[Mapping], study: Mapping, figure: str | None) -> str:
    """report.md of the sweep: one table across the points (each linked to its own report)."""
    from tandem.analysis.study.report import _table

    ceiling = all("ceiling_angular" in r for r in rows)
    headers = ["point", "changes"]
    if ceiling:
        headers += ["angular ceiling", "with her aim", "linear ceiling"]
    headers += ["one-lap GP angular", "GP linear", "HHI lap (s)", "HRI lap (s)", "collisions", "laps completed",
                "findings reproduced"]
    table = []
    for r in rows:
        changes = ", ".join(f"`{k}={r[k]:g}`" for k in r if "." in k) or "—"
        cells = [f"[{r['label']}]({POINTS_DIR}/{r['point']}/report.md)", changes]
        if ceiling:
            cells += [f"{_f(r['ceiling_angular'])} [{_f(r['ceiling_angular_min'])}–{_f(r['ceiling_angular_max'])}]",
                      _f(r["with_aim_angular"]), _f(r["ceiling_linear"])]
        cells += [_f(r["gp_rmse_angular"]), _f(r["gp_rmse_linear"]), _f(r["lap_time_s_HHI"], 1),
                  _f(r["lap_time_s_HRI"], 1), str(r["collisions"]), f"{r['laps_completed']} / {r['laps_planned']}",
                  f"{r['findings_agree']} / {r['findings']}"]
        table.append(cells)
    laps = study.get("session_laps") or (5, 3)
    parts = [
        "# Sensitivity sweep of the simulated study",
        "",
        f"{len(rows)} points, each the whole study on {study['subjects']} simulated subjects (seed {study['seed']}, "
        f"{laps[0]} figure-8 + {laps[1]} rectangle laps a session), the first as designed and each other with the "
        "people's or the NIP's parameters changed as listed (the same value for every subject; the rest of "
        "each drawn person stays theirs). Each point's own report is linked from its name.",
        "",
        ("Ceilings: `tandem learnability` on each HHI subject's two figure-8 sessions (gradient boosting trained "
         "in-distribution, block cross-validated), median [min–max] over the subjects; 'with her aim' adds the "
         "assistant's logged aim as two more inputs (angular axis). " if ceiling else
         "Add `--ceiling` for each point's learnability ceiling. ")
        + "The one-lap GP columns are the per-lap median RMSE of the HHI subjects' models against the human "
          "(model_eval.csv); lap times are means of completed laps.",
        "",
        _table(headers, table),
        "",
    ]
    if figure:
        parts += [f"![sweep]({figure})", ""]
    return "\n".join(parts)


def write_sweep_outputs(root: Path, rows: Sequence[Mapping], study: Mapping, *, figures: bool = True) -> Path:
    """sweep.csv, figures/sweep.png and report.md across the points; returns report.md's path."""
    import pandas as pd

    root = Path(root)
    keys = sorted({k for r in rows for k in r if "." in k})  # the swept keys beside each point's name
    table = pd.DataFrame(list(rows))
    table[["point", "label", *keys, *(c for c in table.columns if c not in ("point", "label", *keys))]].to_csv(
        root / "sweep.csv", index=False)
    figure = None
    if figures:
        from tandem.analysis.study.figures import sweep_figure

        (root / "figures").mkdir(exist_ok=True)
        figure = str(sweep_figure(rows, root / "figures" / "sweep.png").relative_to(root))
    report = root / "report.md"
    report.write_text(sweep_markdown(plain_json(list(rows)), study, figure))
    return report
