"""From the study's session logs to the paper's tables and tests (sections 6–7, SPEC §2.5).

- ``laps.csv``: one row per *planned* experimental lap. ``status`` says whether it was driven
  (``completed``), hit the session's lap time limit (``timed_out``; the session stops there) or
  was never reached after a time-out (``not_driven``); metrics are NaN unless completed.
- Model evaluation (Figs. 7–8): for every HHI subject the model trained on their demonstration
  replays their experimental laps; per lap the RMSE against the human's HIP2 per axis and the
  mean ‖HIP2‖ of human and model. (HRI laps have no human to compare with.)
- The paper's F(1, 376) are a 2×2×2 between-factors ANOVA over 384 laps (376 = 384 − 8 cells),
  i.e. laps treated as independent. We fit the same: OLS on interaction type × feedback × track
  with sum-to-zero contrasts and **Type III** sums of squares (SPSS's default, what the paper most
  likely ran; in a balanced design II and III coincide). Simple effects (e.g. interaction type
  under H only) are contrasts of the eight cell means against the same pooled residual, so they
  too are F(1, N − 8).
- Beside it, a linear mixed model with a random intercept per subject (``statsmodels.mixedlm``):
  laps of one subject are not independent, so its tests of the between-subject factor
  (interaction type) are the honest ones. The response is standardised for the fit and the
  coefficients are scaled back.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from tandem.analysis.metrics import METRIC_KEYS, session_metrics
from tandem.analysis.study.design import EXPERIMENT_TRACKS, FEEDBACK_CODE, GROUPS, experiment_tracks
from tandem.chair_runtime.policy.training import evaluate
from tandem.chair_runtime.recording import read_session
from tandem.common.errors import InputError

MEASURES: tuple[str, ...] = ("lap_time_s", "proximity_m", "JU", "JA", "FU", "FA", "FU_device")
FACTORS: tuple[str, ...] = ("group", "feedback", "track")
LEVELS: dict[str, tuple[str, ...]] = {
    "group": GROUPS, "feedback": tuple(FEEDBACK_CODE.values()), "track": tuple(name for name, _ in EXPERIMENT_TRACKS),
}
STATUSES: tuple[str, ...] = ("completed", "timed_out", "not_driven")
ALPHA = 0.05


def laps_columns() -> tuple[str, ...]:
    return ("subject", "group", "feedback", "order", "track", "session", "lap", "trial", "status",
            *METRIC_KEYS, "collisions", "file")


EVAL_COLUMNS: tuple[str, ...] = ("subject", "feedback", "session", "track", "lap", "trial", "n_samples",
                                 "rmse_linear", "rmse_angular", "assist_magnitude_human", "assist_magnitude_model",
                                 "rmse_linear_ridge", "rmse_angular_ridge")


def trial_number(session: int, track: str, lap: int, session_laps: tuple[int, ...] | None = None) -> int:
    """1 … 16: the lap's position in the experiment (5 figure-8 then 3 rectangle laps per session,
    or ``session_laps`` of each)."""
    tracks = experiment_tracks(session_laps)
    offset = 0
    for name, n in tracks:
        if name == track:
            return (session - 1) * sum(m for _, m in tracks) + offset + lap
        offset += n
    raise InputError(f"track: {track!r} is not an experimental track")


# ------------------------------------------------------------------------------------------
# Per subject (runs in the worker that drove the subject)
# ------------------------------------------------------------------------------------------
def subject_results(plan, directory: Path, policy) -> tuple[list[dict], list[dict]]:
    """(lap rows, model-evaluation rows) of one finished subject's experimental sessions."""
    laps: list[dict] = []
    evals: list[dict] = []
    for spec in plan.sessions:
        if not spec.experimental:
            continue
        log = read_session(directory / f"{spec.name}.mcap")
        metrics = {m.lap: m for m in session_metrics(log)} if log.laps else {}
        events = {ev.lap: ev for ev in log.laps}
        scores = {}
        if plan.group == "HHI" and log.laps:
            scores = {s.lap: s for s in evaluate(policy, [log], baseline=True)[0]}
        feedback = FEEDBACK_CODE[spec.feedback]
        k = spec.session_index
        for lap in range(1, spec.laps + 1):
            trial = trial_number(k, spec.track, lap, plan.session_laps)
            m, score = metrics.get(lap), scores.get(lap)
            status = "completed" if m is not None else "timed_out" if lap == len(metrics) + 1 else "not_driven"
            row = {"subject": plan.subject, "group": plan.group, "feedback": feedback, "order": plan.order,
                   "track": spec.track, "session": k, "lap": lap, "trial": trial, "status": status}
            row.update({key: (getattr(m, key) if m is not None else math.nan) for key in METRIC_KEYS})
            if score is not None:
                row.update(rmse_linear=score.rmse_linear, rmse_angular=score.rmse_angular)
                evals.append({"subject": plan.subject, "feedback": feedback, "session": k, "track": spec.track,
                              "lap": lap, "trial": trial, "n_samples": score.n_samples,
                              "rmse_linear": score.rmse_linear, "rmse_angular": score.rmse_angular,
                              "assist_magnitude_human": score.assist_magnitude_human,
                              "assist_magnitude_model": score.assist_magnitude_model,
                              "rmse_linear_ridge": score.rmse_linear_ridge,
                              "rmse_angular_ridge": score.rmse_angular_ridge})
            row["collisions"] = events[lap].collisions if lap in events else math.nan
            row["file"] = f"subjects/{plan.subject:02d}/{spec.name}.mcap"
            laps.append({key: (math.nan if row.get(key) is None else row[key]) for key in laps_columns()})
    return laps, evals


# ------------------------------------------------------------------------------------------
# Tables
# ------------------------------------------------------------------------------------------
def frames(records: Sequence[Mapping]):
    """(laps, model evaluation) DataFrames from the subjects' done records."""
    import pandas as pd

    laps = pd.DataFrame([row for rec in records for row in rec["laps"]], columns=list(laps_columns()))
    evals = pd.DataFrame([row for rec in records for row in rec["model_eval"]], columns=list(EVAL_COLUMNS))
    return laps, evals


def completed(laps):
    return laps[laps["status"] == "completed"]


def _formula(measure: str) -> str:
    return f"{measure} ~ " + " * ".join(f"C({f}, Sum)" for f in FACTORS)


def _clean_term(term: str) -> str:
    """'C(group, Sum):C(track, Sum)' → 'group:track';  'C(group, Sum)[S.HHI]' → 'group[HHI]'."""
    return re.sub(r"C\((\w+), Sum\)(?:\[S\.(\w+)\])?", lambda m: m.group(1) + (f"[{m.group(2)}]" if m.group(2) else ""), term)


def _check_cells(df, measure: str) -> None:
    counts = df.groupby(list(FACTORS)).size()
    if len(counts) < 8:
        raise InputError(f"{measure}: the 2×2×2 design needs laps in all 8 cells, found {len(counts)}")


def anova_table(laps, measures: Sequence[str] = MEASURES):
    """The paper's 2×2×2 ANOVA (Type III, sum contrasts) per measure: one row per effect."""
    import pandas as pd
    import statsmodels.formula.api as smf
    from statsmodels.stats.anova import anova_lm

    df = completed(laps)
    rows = []
    for measure in measures:
        _check_cells(df, measure)
        fit = smf.ols(_formula(measure), data=df).fit()
        table = anova_lm(fit, typ=3)
        ss_resid = float(table.loc["Residual", "sum_sq"])
        for term, r in table.iterrows():
            if term in ("Intercept", "Residual"):
                continue
            rows.append({"measure": measure, "effect": _clean_term(str(term)), "df": int(r["df"]),
                         "df_resid": int(fit.df_resid), "F": float(r["F"]), "p": float(r["PR(>F)"]),
                         "partial_eta_sq": float(r["sum_sq"] / (r["sum_sq"] + ss_resid))})
    return pd.DataFrame(rows)


def mixed_table(laps, measures: Sequence[str] = MEASURES):
    """Linear mixed model per measure, random intercept per subject: fixed effects (Wald z)."""
    import pandas as pd
    import statsmodels.formula.api as smf
    from statsmodels.tools.sm_exceptions import ConvergenceWarning

    df = completed(laps).copy()
    rows = []
    for measure in measures:
        _check_cells(df, measure)
        y = df[measure].astype(float)
        mu, sd = float(y.mean()), float(y.std())
        sd = sd if sd > 0 else 1.0
        df["_y"] = (y - mu) / sd
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            fit = smf.mixedlm(_formula("_y"), df, groups=df["subject"]).fit(reml=True)
        converged = bool(fit.converged) and not any(issubclass(w.category, ConvergenceWarning) for w in caught)
        group_var = float(fit.cov_re.iloc[0, 0]) * sd**2
        for term in fit.fe_params.index:
            # the intercept's z of the standardised fit tests "grand mean = sample mean": not a question
            intercept = term == "Intercept"
            rows.append({"measure": measure, "term": _clean_term(str(term)),
                         "coef": float(fit.fe_params[term]) * sd + (mu if intercept else 0.0),
                         "se": float(fit.bse_fe[term]) * sd,
                         "z": math.nan if intercept else float(fit.tvalues[term]),
                         "p": math.nan if intercept else float(fit.pvalues[term]),
                         "subject_var": group_var, "resid_var": float(fit.scale) * sd**2,
                         "converged": converged})
    return pd.DataFrame(rows)


def cell_contrast(laps, measure: str, weights: Mapping[tuple[str, str, str], float]) -> dict:
    """F(1, N − 8) test of Σ w·μ_cell = 0 against the full factorial model's pooled residual.

    ``weights`` maps (group, feedback, track) → w. statsmodels' ``OLSResults.f_test`` on the
    cell-means model (one indicator per cell, so the coefficients are the eight means): with
    s² = SSE / (N − 8), F = (Σ w μ)² / (s² Σ w²/n), and for a main effect in a balanced design it
    equals the ANOVA's F (both checked by hand in the tests).
    """
    import statsmodels.api as sm

    df = completed(laps)
    _check_cells(df, measure)
    cells = sorted(df.groupby(list(FACTORS)).groups)
    column = {cell: i for i, cell in enumerate(cells)}
    design = np.zeros((len(df), len(cells)))
    design[np.arange(len(df)), [column[cell] for cell in zip(*(df[f] for f in FACTORS))]] = 1.0
    contrast = np.zeros((1, len(cells)))
    for cell, w in weights.items():
        if cell not in column:
            raise InputError(f"{measure}: no completed laps in cell {cell}")
        contrast[0, column[cell]] = w
    fit = sm.OLS(df[measure].to_numpy(dtype=float), design).fit()
    test = fit.f_test(contrast)
    return {"estimate": float(contrast[0] @ fit.params), "F": float(np.squeeze(test.fvalue)), "df": int(test.df_num),
            "df_resid": int(test.df_denom), "p": float(np.squeeze(test.pvalue))}


def group_difference_at(laps, measure: str, *, feedback: str | None = None, track: str | None = None) -> dict:
    """HRI − HHI, averaged over the other factors' levels, optionally at one feedback / track level."""
    fixed = {"feedback": feedback, "track": track}
    weights = {}
    for fb in LEVELS["feedback"]:
        for tr in LEVELS["track"]:
            if (fixed["feedback"] not in (None, fb)) or (fixed["track"] not in (None, tr)):
                continue
            weights[("HRI", fb, tr)] = 1.0
            weights[("HHI", fb, tr)] = -1.0
    m = len(weights) // 2
    return cell_contrast(laps, measure, {cell: w / m for cell, w in weights.items()})


def condition_means(laps, measures: Sequence[str] = MEASURES):
    """Mean and standard error of each measure per (group, feedback, track): Figs. 10–12's bars."""
    df = completed(laps)
    g = df.groupby(list(FACTORS))[list(measures)]
    mean, sem, n = g.mean(), g.sem(), g.size()
    out = mean.add_suffix("_mean").join(sem.add_suffix("_se"))
    out["n"] = n
    return out.reset_index()


def per_trial(evals):
    """Figs. 7–8: per trial and track, mean and sd over HHI subjects of RMSE and assistance magnitude."""
    cols = ["rmse_linear", "rmse_angular", "assist_magnitude_human", "assist_magnitude_model",
            "rmse_linear_ridge", "rmse_angular_ridge"]
    g = evals.groupby(["trial", "track"])[cols]
    return g.mean().add_suffix("_mean").join(g.std().add_suffix("_sd")).reset_index()


def effect(anova, measure: str, name: str) -> dict:
    row = anova[(anova["measure"] == measure) & (anova["effect"] == name)]
    if row.empty:
        raise InputError(f"anova: no {name!r} effect for {measure}")
    return row.iloc[0].to_dict()


def questionnaire_answers(root: Path) -> list[dict]:
    """Answers stored beside the subjects' sessions, if any person ever gave them (never simulated)."""
    rows = []
    for path in sorted(Path(root).glob("subjects/*/*questionnaire*.json")):
        try:
            rows.append({"file": str(path.relative_to(root)), **json.loads(path.read_text())})
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: unreadable questionnaire ({exc})") from None
    return rows


def group_means(laps, measure: str) -> dict[str, float]:
    df = completed(laps)
    return {g: float(df.loc[df["group"] == g, measure].mean()) for g in LEVELS["group"]}


def feedback_means(laps, measure: str, *, group: str | None = None) -> dict[str, float]:
    df = completed(laps)
    if group is not None:
        df = df[df["group"] == group]
    return {fb: float(df.loc[df["feedback"] == fb, measure].mean()) for fb in LEVELS["feedback"]}


def finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None
