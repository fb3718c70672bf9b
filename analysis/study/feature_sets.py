"""Which inputs a one-lap policy needs: every feature set on the study's HHI subjects.

``tandem experiment --compare-features SETS[:KERNEL] …``: for each subject assisted by the simulated human,
a one-lap model per feature set (and kernel) is trained on its demonstration lap exactly as the
study trains its own (same builder, scaling and thinning), then replayed against her on every
later lap (the model_eval of the study, per set); and the set's learnability ceiling is measured
on the subject's figure-8 sessions (the ``--ceiling`` of the study, per set). The HHI sessions do
not depend on the model, so one study's logs serve every set; only the HRI half — how safely a
model of a set drives — needs a study run with ``--features``.

Each subject's rows are cached beside its logs per (sets, kernel, every, scaling) and its
ceilings per set: a finished subject's logs never change.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tandem.analysis.study.ceiling import SESSIONS as CEILING_SESSIONS
from tandem.analysis.study.protocol import subject_dir, write_json_atomic
from tandem.chair_runtime.policy.features import FeatureOptions, parse_sets
from tandem.chair_runtime.policy.gp import KERNELS
from tandem.chair_runtime.policy.training import demonstration, evaluate, learnability, train_policy
from tandem.chair_runtime.recording import read_session
from tandem.common.errors import InputError

CACHE_VERSION = 1  # bump when what a cached file holds changes
TRACKS: tuple[str, ...] = ("figure8", "rectangle")


def _cached(path: Path, compute) -> dict:
    """``compute()``'s dict, kept in ``path`` with a version (an old version is computed again)."""
    if path.exists():
        cached = json.loads(path.read_text())
        if cached.pop("cache_version", None) == CACHE_VERSION:
            return cached
    result = compute()
    write_json_atomic(path, {"cache_version": CACHE_VERSION, **result})
    return result


def subject_laps(directory: Path, plan: Mapping, options: FeatureOptions, *, kernel: str) -> list[dict]:
    """One HHI subject's one-lap model of ``options``' sets, per-lap RMSE on every later lap."""
    every = int(plan["every"])

    def compute() -> dict:
        demo = demonstration([read_session(directory / "demonstration.mcap")], options, every=every)
        policy = train_policy(demo, feature_options=options, kernel=kernel)
        laps, _ = evaluate(policy, [read_session(p) for p in sorted(directory.glob("session*_*.mcap"))])
        return {"laps": [{"track": s.track, "lap": s.lap, "rmse_linear": s.rmse_linear,
                          "rmse_angular": s.rmse_angular} for s in laps]}

    name = f"features_{'+'.join(options.sets)}_{kernel}_every{every}_{options.scaling}.json"
    return _cached(directory / name, compute)["laps"]


def subject_ceiling(directory: Path, options: FeatureOptions) -> dict:
    """The set's learnability ceiling on the subject's figure-8 sessions (boosting and ridge are
    blind to the input scaling, so it is of the sets alone); no with-aim row, a third fewer fits."""
    def compute() -> dict:
        logs = [read_session(directory / f"{name}.mcap") for name in CEILING_SESSIONS]
        found = learnability(logs, options, with_aim=False)
        return {"ceiling_linear": float(found.ceiling[0]), "ceiling_angular": float(found.ceiling[1])}

    return _cached(directory / f"ceiling_{'+'.join(options.sets)}.json", compute)


def parse_spec(text: str) -> tuple[tuple[str, ...], str]:
    """``"nip,history:ard"`` → (the canonical sets, the kernel); the kernel is isotropic unless named."""
    sets, _, kernel = str(text).partition(":")
    kernel = kernel.strip() or "isotropic"
    if kernel not in KERNELS:
        raise InputError(f"--compare-features {text!r}: the kernel after ':' must be one of {', '.join(KERNELS)}")
    return parse_sets(sets), kernel


def compare_feature_sets(root: Path, records: Sequence[Mapping], specs: Sequence[tuple[tuple[str, ...], str]], *,
                         ceiling: bool = False, progress: bool = True) -> list[dict]:
    """One row per (feature sets, kernel) of ``specs``: the per-lap median (and quartiles) of the
    one-lap models' RMSE on each track over every HHI subject's later laps; with ``ceiling``, the
    median of the subjects' ceilings (the costly part: gradient boosting, minutes a subject; of the
    inputs alone, so one per set whatever the kernel)."""
    from threadpoolctl import threadpool_limits

    hhi = [r["plan"] for r in records if r["plan"]["group"] == "HHI"]
    table = []
    # one thread for BLAS and OpenMP (the boosting's): on a shared machine spinning threads wait
    # on preempted ones, and a minute's work takes ten
    with threadpool_limits(limits=1), tqdm(total=len(specs) * len(hhi) * (2 if ceiling else 1), desc="feature sets",
                                           unit="step", file=sys.stderr, disable=None if progress else True) as bar:
        for sets, kernel in specs:
            options = FeatureOptions(scaling=str(hhi[0]["scaling"]) if hhi else "standardise", sets=sets)
            laps = []
            for plan in hhi:
                laps += subject_laps(subject_dir(Path(root), int(plan["subject"])), plan, options, kernel=kernel)
                bar.update()
            out: dict[str, object] = {"features": options.label, "kernel": kernel, "subjects": len(hhi)}
            for track in TRACKS:
                for axis in ("linear", "angular"):
                    values = np.array([lap[f"rmse_{axis}"] for lap in laps if lap["track"] == track])
                    q1, med, q3 = np.percentile(values, [25, 50, 75]) if values.size else (np.nan,) * 3
                    out.update({f"{track}_{axis}": float(med), f"{track}_{axis}_q1": float(q1),
                                f"{track}_{axis}_q3": float(q3), f"{track}_laps": int(values.size)})
            for axis in ("linear", "angular"):
                out[f"ceiling_{axis}"] = float("nan")
            table.append(out)
        if ceiling:
            for out, (sets, _) in zip(table, specs):
                options = FeatureOptions(sets=sets)
                rows = []
                for plan in hhi:
                    rows.append(subject_ceiling(subject_dir(Path(root), int(plan["subject"])), options))
                    bar.update()
                for axis in ("linear", "angular"):
                    out[f"ceiling_{axis}"] = float(np.median([r[f"ceiling_{axis}"] for r in rows]))
    return table


def markdown_table(table: Sequence[Mapping]) -> str:
    """The comparison as report.md shows it."""
    lines = ["| features | kernel | figure 8 lin / ang, median [IQR] | rectangle lin / ang, median [IQR] | "
             "ceiling lin / ang (median of subjects) |", "|---|---|---|---|---|"]
    for r in table:
        cells = [f"{r[f'{t}_linear']:.3f} / {r[f'{t}_angular']:.3f} [{r[f'{t}_angular_q1']:.3f}–{r[f'{t}_angular_q3']:.3f}]"
                 for t in TRACKS]
        measured = r["ceiling_angular"] is not None and np.isfinite(r["ceiling_angular"])  # JSON keeps NaN as None
        ceiling = f"{r['ceiling_linear']:.3f} / {r['ceiling_angular']:.3f}" if measured else "not measured (`--ceiling`)"
        lines.append(f"| {r['features']} | {r['kernel']} | {cells[0]} | {cells[1]} | {ceiling} |")
    return "\n".join(lines)
