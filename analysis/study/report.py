"""The study's outputs: CSV tables, figures, ``summary.json`` and ``report.md``.

Every number in the report comes from this run's tables: the findings are computed into
``summary.json`` first and the Markdown is rendered from that dictionary, so the two always agree.
The paper's own numbers (its F values, 0.06, 0.5) are quotations of the paper, labelled as such.
"""

from __future__ import annotations

import math
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import scipy

from tandem.analysis.study import analysis as A
from tandem.analysis.study.design import EXPERIMENT_TRACKS, experiment_tracks
from tandem.analysis.study.figures import study_figures
from tandem.analysis.study.protocol import MODEL_OPTIONS, plain_json, plan_defaults, write_json_atomic
from tandem.common.version import __version__

RMSE_BOUND = 0.06  # the paper's "relatively low (< 0.06) errors"
MAGNITUDE_TARGET, MAGNITUDE_TOLERANCE = 0.5, 0.1  # "slightly lower than 0.5": we accept 0.5 ± 0.1


def _p(x: float) -> str:
    return "p < .001" if x < 1e-3 else f"p = {x:.3f}"


def _F(e: Mapping) -> str:
    return f"F({int(e['df'])}, {int(e['df_resid'])}) = {e['F']:.3f}, {_p(e['p'])}"


def _g(x: float, digits: int = 3) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _mixed_p(mixed, measure: str, term_prefix: str) -> float:
    rows = mixed[(mixed["measure"] == measure) & (mixed["term"].str.startswith(term_prefix + "["))
                 & ~mixed["term"].str.contains(":")]
    return float(rows["p"].iloc[0]) if len(rows) else math.nan


def _group_finding(key, text, paper, laps, anova, mixed, measure, *, expect: str, explain: Mapping[str, str]) -> dict:
    """A claim about the interaction type's main effect: ``expect`` 'HRI>HHI', 'HRI<HHI' or 'none'."""
    e = A.effect(anova, measure, "group")
    means = A.group_means(laps, measure)
    p_mixed = _mixed_p(mixed, measure, "group")
    significant = e["p"] < A.ALPHA
    direction = "HRI>HHI" if means["HRI"] > means["HHI"] else "HRI<HHI"
    agree = (not significant) if expect == "none" else (significant and direction == expect)
    sim = (f"HHI {_g(means['HHI'], 4)}, HRI {_g(means['HRI'], 4)}; group {_F(e)}; "
           f"mixed model {_p(p_mixed)}")
    why = explain["agree" if agree else ("significant" if expect == "none" else
                                         ("direction" if significant else "ns"))]
    return {"key": key, "finding": text, "paper": paper, "simulation": sim, "agree": bool(agree),
            "values": {"mean_HHI": means["HHI"], "mean_HRI": means["HRI"], "F": e["F"], "df": e["df"],
                       "df_resid": e["df_resid"], "p": e["p"], "p_mixed": p_mixed},
            "explanation": why}


def _user_force_findings(laps, anova, measure: str, symbol: str, what: str) -> list[dict]:
    """The paper's three user-force claims (Fig. 12) on one reading of F_HIP1 (eq. 11).

    The paper's F_HIP1 may be the coupling spring on the NIP (F_H1N, as SPEC §2.3 reads it) or the
    force at the user's device (F_d1, all a Falcon can log): the two differ only under NH, where
    eq. 8 ties the device to the origin. Both are reported; each claim is judged on its own data.
    """
    at_h = A.group_difference_at(laps, measure, feedback="H")
    at_nh = A.group_difference_at(laps, measure, feedback="NH")
    fb = A.effect(anova, measure, "feedback")
    fb_means = A.feedback_means(laps, measure)
    agree_h = at_h["p"] < A.ALPHA and at_h["estimate"] > 0
    agree_nh = at_nh["p"] >= A.ALPHA
    agree_fb = fb["p"] < A.ALPHA and fb_means["NH"] > fb_means["H"]
    device = measure == "FU_device"
    return [{
        "key": f"{measure}_H", "finding": f"user forces ({symbol}) lower with a human assistant under H (Fig. 12)",
        "paper": "simple effect of interaction type under H: F(1, 376) = 34.368, p < .001; HHI lower",
        "simulation": f"{measure}: HRI − HHI under H = {_g(at_h['estimate'])} N, {_F(at_h)}",
        "agree": bool(agree_h), "values": at_h,
        "explanation": (
            f"Under H {what} is the user's spring to the NIP; the human's compliant, resting hand yields "
            "to the user, so the spring stretches less than against the policy's position-held HIP2."
            if agree_h else
            f"Under H {what} depends little on who holds HIP2 in the simulation: the human assistant's "
            "hand holds her intent about as firmly as the policy holds its command."),
    }, {
        "key": f"{measure}_NH", "finding": f"user forces ({symbol}) similar for HHI and HRI under NH (Fig. 12)",
        "paper": "no difference between HHI and HRI under NH (both higher)",
        "simulation": f"{measure}: HRI − HHI under NH = {_g(at_nh['estimate'])} N, {_F(at_nh)}",
        "agree": bool(agree_nh), "values": at_nh,
        "explanation": (
            "Under NH the user's device renders no partner force, so the user's hand feels the same "
            "either way, as in the paper."
            if agree_nh else
            f"Under NH the user feels no partner, but {symbol} still depends on where HIP2 holds the NIP, "
            "which differs between the human and the policy."),
    }, {
        "key": f"{measure}_feedback", "finding": f"user forces ({symbol}) higher under NH than under H (Fig. 12)",
        "paper": "main effect of feedback: F(1, 376) = 132.539, p < .001; NH higher",
        "simulation": f"{measure}: H {_g(fb_means['H'], 4)} N, NH {_g(fb_means['NH'], 4)} N; feedback {_F(fb)}",
        "agree": bool(agree_fb), "values": {"mean_H": fb_means["H"], "mean_NH": fb_means["NH"], **fb},
        "explanation": (
            ("Eq. 8 ties the user's device to the origin under NH, so it renders K‖x_HIP1‖ instead of "
             "K‖x_HIP1 − x_NIP‖: larger whenever the NIP leans the user's way, as it does while driving."
             if device else
             "Without rendered partner forces the user's HIP is not pulled towards the NIP, so it strays "
             "further from it and the spring F_H1N is larger.")
            if agree_fb else
            ("The user's device force barely changes with feedback: the 9 N clamp caps both conditions."
             if device else
             "The NIP dynamics are the same under H and NH (eq. 8 changes only what the user's device "
             "renders), and the simulated users hold their sticks near the end stop in both, so F_H1N — "
             "a function of x_HIP1 and x_NIP alone — barely changes with feedback.")),
    }]


def _ceiling_summary(ceilings: Sequence[Mapping]) -> dict:
    """Median [min–max] of each subject's learnability numbers, and who is under the bound."""
    out: dict = {"subjects": len(ceilings)}
    for key in ("ceiling", "with_aim"):
        for axis in ("linear", "angular"):
            values = np.array([c[f"{key}_{axis}"] for c in ceilings], dtype=float)
            out[f"{key}_{axis}"] = [float(np.median(values)), float(values.min()), float(values.max())]
        out[f"{key}_under_bound"] = sum(
            c[f"{key}_linear"] < RMSE_BOUND and c[f"{key}_angular"] < RMSE_BOUND for c in ceilings)
    return out


def _rmse_explanation(agree: bool, ceiling: Mapping | None) -> str:
    if ceiling is None:
        measured = ("`tandem experiment --ceiling` (or `tandem learnability` on a subject's sessions) measures how far "
                    "any learner of the 20-D feature gets on this data")
    else:
        def spread(key: str, axis: str) -> str:
            median, low, high = ceiling[f"{key}_{axis}"]
            return f"{_g(median)} [{_g(low)}–{_g(high)}]"

        measured = (f"the learnability ceiling (gradient boosting trained in-distribution on each HHI subject's "
                    f"figure-8 sessions, block cross-validated) is linear {spread('ceiling', 'linear')}, angular "
                    f"{spread('ceiling', 'angular')}, under {RMSE_BOUND} on both axes for {ceiling['ceiling_under_bound']} "
                    f"of {ceiling['subjects']} subjects; with the assistant's logged aim added, angular "
                    f"{spread('with_aim', 'angular')} and {ceiling['with_aim_under_bound']} of {ceiling['subjects']}")
    if agree:
        return f"The one-lap GP predicts the simulated assistant within the paper's bound; {measured}."
    return ("The simulated assistant judges the whole scan, with a reaction delay and lag, and her resting hand "
            "rides the NIP, whose angular state depends on the history of the user's stick; "
            f"{measured}. Braking in states the one demonstration lap did not hold drives the linear failures.")


def findings(laps, evals, anova, mixed, ceilings: Sequence[Mapping] | None = None) -> list[dict]:
    """The paper's findings beside the simulation's, each with agreement and an explanation.

    ``ceilings``: per-HHI-subject learnability numbers (``analysis.study.ceiling``), if measured.
    """
    out: list[dict] = []
    trials = A.per_trial(evals) if len(evals) else None
    if trials is not None:
        worst = {f"{axis}_{track}": float(trials.loc[trials["track"] == track, f"rmse_{axis}_mean"].max())
                 for axis in ("linear", "angular") for track in ("figure8", "rectangle")}
        overall = {axis: float(evals[f"rmse_{axis}"].mean()) for axis in ("linear", "angular")}
        # the distribution, not only the mean: per-lap quartiles, and subjects under the bound
        quartiles = {f"{axis}_{track}": [float(q) for q in
                                         evals.loc[evals["track"] == track, f"rmse_{axis}"].quantile([0.25, 0.5, 0.75])]
                     for axis in ("linear", "angular") for track in ("figure8", "rectangle")}
        per_subject = evals.groupby("subject")[["rmse_linear", "rmse_angular"]].median()
        under = {"linear": int((per_subject["rmse_linear"] < RMSE_BOUND).sum()),
                 "angular": int((per_subject["rmse_angular"] < RMSE_BOUND).sum()),
                 "both": int(((per_subject["rmse_linear"] < RMSE_BOUND)
                              & (per_subject["rmse_angular"] < RMSE_BOUND)).sum()),
                 "subjects": int(len(per_subject))}
        spread = "; ".join(
            f"{axis} median [IQR] {_g(quartiles[f'{axis}_figure8'][1])} [{_g(quartiles[f'{axis}_figure8'][0])}–"
            f"{_g(quartiles[f'{axis}_figure8'][2])}] / {_g(quartiles[f'{axis}_rectangle'][1])} "
            f"[{_g(quartiles[f'{axis}_rectangle'][0])}–{_g(quartiles[f'{axis}_rectangle'][2])}]"
            for axis in ("linear", "angular"))
        agree = max(worst.values()) < RMSE_BOUND
        ceiling = _ceiling_summary(ceilings) if ceilings else None
        # the linear baseline on the same lap: does the GP's non-linearity pay for itself?
        ridge_subject = evals.groupby("subject")[["rmse_linear_ridge", "rmse_angular_ridge"]].median()
        ridge = {axis: float(evals[f"rmse_{axis}_ridge"].median()) for axis in ("linear", "angular")}
        gp_median = {axis: float(evals[f"rmse_{axis}"].median()) for axis in ("linear", "angular")}
        ridge_wins = {axis: int((ridge_subject[f"rmse_{axis}_ridge"] < per_subject[f"rmse_{axis}"]).sum())
                      for axis in ("linear", "angular")}
        out.append({
            "key": "rmse", "finding": "model RMSE against the human < 0.06 on both tracks (Fig. 7)",
            "paper": "< 0.06 for linear and angular on both tracks",
            "simulation": (f"worst per-trial mean: linear {_g(worst['linear_figure8'])} / {_g(worst['linear_rectangle'])}, "
                           f"angular {_g(worst['angular_figure8'])} / {_g(worst['angular_rectangle'])} "
                           f"(figure 8 / rectangle); pooled mean linear {_g(overall['linear'])}, "
                           f"angular {_g(overall['angular'])}; per lap {spread}; subjects whose median lap is "
                           f"< {RMSE_BOUND}: linear {under['linear']}, angular {under['angular']}, both "
                           f"{under['both']} of {under['subjects']}; ridge regression on the same lap: per-lap median "
                           f"linear {_g(ridge['linear'])}, angular {_g(ridge['angular'])} (GP {_g(gp_median['linear'])}, "
                           f"{_g(gp_median['angular'])}), lower than the GP's for linear {ridge_wins['linear']}, angular "
                           f"{ridge_wins['angular']} of {under['subjects']} subjects"),
            "agree": bool(agree), "values": {"worst_trial_mean": worst, "mean": overall, "lap_quartiles": quartiles,
                                             "subjects_under_bound": under, "ceiling": ceiling,
                                             "ridge_median": ridge, "ridge_lower_for_subjects": ridge_wins},
            "explanation": _rmse_explanation(bool(agree), ceiling),
        })
        mag = {track: float(evals.loc[evals["track"] == track, "assist_magnitude_human"].mean())
               for track in ("figure8", "rectangle")}
        mag_model = {track: float(evals.loc[evals["track"] == track, "assist_magnitude_model"].mean())
                     for track in ("figure8", "rectangle")}
        agree = all(abs(v - MAGNITUDE_TARGET) <= MAGNITUDE_TOLERANCE for v in mag.values())
        below = all(v < MAGNITUDE_TARGET for v in mag.values())
        out.append({
            "key": "assist_magnitude", "finding": "mean assistance magnitude ≈ 0.5, slightly lower (Fig. 8)",
            "paper": "slightly lower than 0.5 on both tracks",
            "simulation": (f"human {_g(mag['figure8'])} / {_g(mag['rectangle'])}, model {_g(mag_model['figure8'])} / "
                           f"{_g(mag_model['rectangle'])} (figure 8 / rectangle)"),
            "agree": bool(agree), "values": {"human": mag, "model": mag_model, "below_0_5": below,
                                             "tolerance": MAGNITUDE_TOLERANCE},
            "explanation": (
                f"Within 0.5 ± {MAGNITUDE_TOLERANCE} on both tracks"
                + (" and below 0.5, as in the paper." if below else ", but not below 0.5 on both tracks.")
                + " The assistant's resting hand keeps HIP2 near the NIP, so ‖HIP2‖ tracks the driving "
                  "command, not only the interventions."
                if agree else
                f"Outside 0.5 ± {MAGNITUDE_TOLERANCE}: ‖HIP2‖ of the simulated assistant follows the chair's "
                "speed (her resting hand rides the NIP), so it reflects how fast the simulated users drive "
                "rather than how often she intervenes."),
        })
    out.append(_group_finding(
        "lap_time", "HRI laps slower than HHI (Fig. 10)", "F(1, 376) = 11.631, p < .005; HRI slower",
        laps, anova, mixed, "lap_time_s", expect="HRI>HHI", explain={
            "agree": "The learned policy intervenes where the demonstration did, also when the user is not in "
                     "danger, and its command holds the chair back; the human only steps in when needed.",
            "direction": "HRI laps are significantly faster: the learned command pushes along with the user "
                         "where the human assistant would brake.",
            "ns": "The simulated users' speed is set by their own pure-pursuit speed profile; the assistance "
                  "(human or learned) changes it too little to show against the person-to-person spread.",
        }))
    out.append(_group_finding(
        "proximity", "no difference in proximity to obstacles (Fig. 10)", "F(1, 376) = .677, p = .419",
        laps, anova, mixed, "proximity_m", expect="none", explain={
            "agree": "Both assistants keep the chair on the same path between the obstacles; the path is "
                     "set by the track and the users' pure pursuit.",
            "significant": "The learned policy does not reproduce the human's corrections near obstacles "
                           "closely enough, so the mean clearance differs between the groups.",
        }))
    out.append(_group_finding(
        "JU", "user's joystick smoother under HRI (Fig. 11)", "F(1, 376) = 4.317, p < .05; HRI smoother",
        laps, anova, mixed, "JU", expect="HRI<HHI", explain={
            "agree": "The policy's command is a smooth function of the features, the human's carries her "
                     "noise and delayed corrections, which the coupling passes to the user's hand.",
            "direction": "The user's hand is jerkier under HRI: the jerky learned HIP2 is fed back to the user "
                         "through the coupling spring, and nothing in the simulated hand filters it.",
            "ns": "The simulated user's motor noise (Ornstein–Uhlenbeck) dominates JU; the partner changes "
                  "the hand's jerk too little to separate the groups.",
        }))
    out.append(_group_finding(
        "JA", "assistant's joystick jerkier under HRI (Fig. 11)", "F(1, 376) = 13.690, p < .005; HRI jerkier",
        laps, anova, mixed, "JA", expect="HRI>HHI", explain={
            "agree": "Under HRI HIP2 is the policy output, updated at 20 Hz from scans that change at 10 Hz: "
                     "a step-like signal; the human's HIP2 is a hand on a device with mass and damping.",
            "direction": "The learned HIP2 is smoother than the simulated human's: the GP averages her "
                         "noise out and the 10 Hz scan hold does not add enough high-frequency content.",
            "ns": "Both HIP2 signals are low-passed by the 5 Hz jerk filter to similar jerk levels.",
        }))
    out += _user_force_findings(laps, anova, "FU", "F_H1N", "the coupling spring F_H1N (SPEC §2.3)")
    out += _user_force_findings(laps, anova, "FU_device", "F_d1",
                                "the user's device force F_d1 (= −F_H1N up to the clamp)")
    out.append(_group_finding(
        "FA", "assistant forces higher under HRI (Fig. 12)", "F(1, 376) = 104.697, p < .001; HRI higher",
        laps, anova, mixed, "FA", expect="HRI>HHI", explain={
            "agree": "The policy's HIP2 is position-controlled and never yields, so the spring between it "
                     "and the NIP carries more force than the compliant human hand lets it.",
            "direction": "The learned assistant's spring force is lower: its learned HIP2 stays closer to "
                         "the NIP than the human's intervening hand.",
            "ns": "The learned HIP2 sits about as far from the NIP as the human's, so F_H2N is similar.",
        }))
    return out


def _setup(records: Sequence[Mapping], laps, seed: int, timings: Mapping) -> dict:
    import statsmodels  # here for its version only: it loads in ~1 s

    sessions = [s for rec in records for s in rec["sessions"]]
    counts = laps["status"].value_counts().to_dict()
    groups = {}
    for rec in records:
        key = f"{rec['plan']['group']} {rec['plan']['order']}"
        groups[key] = groups.get(key, 0) + 1
    fits = [rec["model"] for rec in records]
    return {
        "subjects": len(records), "cells": groups, "seed": seed, "assistant_id": 0,
        "software_version": __version__, "python": platform.python_version(),
        "numpy": np.__version__, "scipy": scipy.__version__, "statsmodels": statsmodels.__version__,
        "planned_experimental_laps": int(len(laps)),
        "laps_by_status": {s: int(counts.get(s, 0)) for s in A.STATUSES},
        "sessions_timed_out": sum(1 for s in sessions if not s["completed"]),
        "simulated_time_s": float(sum(s["sim_time_s"] for s in sessions)),
        "session_wall_time_s": float(sum(s["wall_time_s"] for s in sessions)),
        "subject_wall_time_s": float(sum(rec["wall_time_s"] for rec in records)),
        "model_samples_mean": float(np.mean([f["n_samples"] for f in fits])),
        "model_fit_time_s_mean": float(np.mean([f["fit_time_s"] for f in fits])),
        # how the models were built (the same for every subject of a study: study.json holds it)
        "model_options": {k: records[0]["plan"].get(k, plan_defaults()[k]) for k in MODEL_OPTIONS} if records else {},
        "rounds": int(records[0]["plan"].get("rounds", 0)) if records else 0,
        "safety_layer": bool(records[0]["plan"].get("safety_layer", False)) if records else False,
        "overrides": {k: v for k, v in records[0]["plan"].get("overrides", [])} if records else {},
        "session_laps": dict(experiment_tracks(records[0]["plan"].get("session_laps")) if records else EXPERIMENT_TRACKS),
        **{k: v for k, v in timings.items()},
    }


def _rounds_summary(records: Sequence[Mapping], laps) -> dict | None:
    """Learning from interventions, per round over the HRI subjects (None without rounds): the
    share of ticks the assistant held HIP₂, take-overs, collisions, time-outs, clearance, lap
    time, the driving model's RMSE against her while she held it; and each group's collisions and
    time-outs in the experimental sessions that followed."""
    hri = [rec for rec in records if rec["plan"]["group"] == "HRI" and rec.get("rounds")]
    if not hri:
        return None

    def mean(values) -> float:
        v = [x for x in values if x is not None and math.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")

    def median(values) -> float:
        v = [x for x in values if x is not None and math.isfinite(x)]
        return float(np.median(v)) if v else float("nan")

    per_round = []
    for r in range(1, max(len(rec["rounds"]) for rec in hri) + 1):
        rows = [row for rec in hri for row in rec["rounds"] if row["round"] == r]
        per_round.append({
            "round": r, "subjects": len(rows),
            "takeover_share": mean(row["takeover_share"] for row in rows),
            "takeovers": int(sum(row["takeovers"] for row in rows)),
            "collisions": int(sum(row["collisions"] for row in rows)),
            "timeouts": int(sum(row["timeouts"] for row in rows)),
            "proximity_m": mean(row["proximity_m"] for row in rows),
            "lap_time_s": mean(row["lap_time_s"] for row in rows),
            "rmse_linear": median(row["rmse_linear"] for row in rows),
            "rmse_angular": median(row["rmse_angular"] for row in rows),
            "n_samples": mean(row["n_samples"] for row in rows),
        })
    after = {}
    for group in ("HHI", "HRI"):
        g = laps[laps["group"] == group]
        after[group] = {"laps_completed": int((g["status"] == "completed").sum()),
                        "collisions": int(np.nansum(g["collisions"].to_numpy(dtype=float))),
                        "laps_with_collisions": int((g["collisions"].to_numpy(dtype=float) > 0).sum()),
                        "timeouts": int((g["status"] == "timed_out").sum())}
    return {"rounds": per_round, "after": after}


def _rounds_markdown(rounds: Mapping) -> list[str]:
    rows = [(str(r["round"]), f"{r['takeover_share']:.1%}", str(r["takeovers"]), str(r["collisions"]),
             str(r["timeouts"]), _g(r["proximity_m"]), _g(r["lap_time_s"], 4), _g(r["rmse_linear"]),
             _g(r["rmse_angular"]), f"{r['n_samples']:.0f}") for r in rounds["rounds"]]
    after = rounds["after"]
    return [
        "## Learning from interventions (`--rounds`)",
        "",
        "Each HRI subject's one-lap model drove rounds of supervised driving (one figure-8 and one rectangle "
        "lap, haptic feedback): the simulated assistant watched with her own judgement of danger, took HIP2 "
        "over when she would have intervened and gave it back when she would have let go; after each round "
        "her take-overs (the features the policy saw, what she did) were added to the model and it was "
        "refitted. The experimental sessions then drove the model of the last round.",
        "",
        _table(("round", "she held HIP2", "take-overs", "collisions", "time-outs", "clearance m", "lap time s",
                "RMSE lin (vs her, median)", "RMSE ang", "model rows"), rows),
        "",
        "Shares, clearance and lap time are means over subjects; take-overs, collisions and time-outs are sums. "
        "The RMSE is the driving model's command against hers while she held HIP2.",
        "",
        f"Experimental sessions after the rounds: HRI {after['HRI']['collisions']} collision(s) in "
        f"{after['HRI']['laps_with_collisions']} lap(s) and {after['HRI']['timeouts']} time-out(s); HHI "
        f"{after['HHI']['collisions']} collision(s) in {after['HHI']['laps_with_collisions']} lap(s) and "
        f"{after['HHI']['timeouts']} time-out(s).",
        "",
    ]


def _resumed(n: int) -> str:
    return f" and took {n} finished subject(s) from an earlier run" if n else ""

def _model_options(options: Mapping) -> str:
    """'input scaling standardise, every sample (the paper), confidence-aware assistance off'."""
    every = int(options.get("every", 1))
    features = options.get("features", "paper")
    return (f"input scaling {options.get('scaling', 'standardise')}, "
            + ("every sample of the lap (the paper)" if every == 1 else f"every {every}th sample of the lap")
            + f", confidence-aware assistance {'on' if options.get('confidence') else 'off'}, feature sets "
            + ("paper (the paper's 20 inputs)" if features == "paper" else f"{features} (`--features`)")
            + f", {options.get('kernel', 'isotropic')} kernel")

def _feature_sets_markdown(table: Sequence[Mapping]) -> list[str]:
    from tandem.analysis.study.feature_sets import markdown_table

    return ["## Which inputs a one-lap model needs (feature_sets.csv)", "",
            "Every HHI subject's one-lap model trained with each feature set on her demonstration and replayed "
            "against the human on every later lap (per-lap RMSE, median over all those laps); the ceiling is "
            "the set's learnability on the subject's figure-8 sessions (`tandem learnability --features`).", "",
            markdown_table(table), ""]


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _anova_markdown(anova) -> str:
    rows = [(r.measure, r.effect, f"{r.F:.3f}", f"{int(r.df)}, {int(r.df_resid)}", _p(r.p), f"{r.partial_eta_sq:.3f}")
            for r in anova.itertuples()]
    return _table(("measure", "effect", "F", "df", "p", "partial η²"), rows)


def _mixed_markdown(mixed) -> str:
    mains = mixed[mixed["term"].str.match(r"^(group|feedback|track)\[\w+\]$")]
    rows = [(r.measure, r.term, f"{r.coef:.4g}", f"{r.se:.3g}", f"{r.z:.2f}", _p(r.p), "yes" if r.converged else "no")
            for r in mains.itertuples()]
    return _table(("measure", "term (sum coding: level − grand mean)", "coef", "SE", "z", "p", "converged"), rows)


def render_markdown(summary: Mapping, anova, mixed, figures: Sequence[str]) -> str:
    s = summary["setup"]
    cells = ", ".join(f"{k}: {v}" for k, v in sorted(s["cells"].items()))
    status = s["laps_by_status"]
    parts = [
        "# Simulated reproduction of the paper's user study",
        "",
        "Kucukyilmaz & Demiris, *Learning Shared Control by Demonstration for Personalized Wheelchair "
        "Assistance*, sections 5–7, run on simulated subjects by `tandem experiment`.",
        "",
        "## Setup",
        "",
        f"- {s['subjects']} simulated subjects (ids 0–{s['subjects'] - 1}), study seed {s['seed']}; cells {cells}. "
        f"One simulated assistant (id {s['assistant_id']}) for everybody.",
        "- Per subject: practice (1 rectangle + 1 figure-8 lap, unassisted), demonstration (1 figure-8 lap, "
        "human assistant, haptic), a GP model trained on it (used live by HRI subjects, evaluated against the "
        "human for HHI subjects), then two experimental sessions in counterbalanced H/NH order, each "
        + " + ".join(f"{n} {track.replace('figure8', 'figure-8')}" for track, n in s["session_laps"].items())
        + " laps (two MCAP logs per session)"
        + ("." if s["session_laps"] == dict(EXPERIMENT_TRACKS) else ": a pilot, not the paper's 5 + 3 (`--session-laps`)."),
        f"- {s['planned_experimental_laps']} planned experimental laps: {status['completed']} completed, "
        f"{status['timed_out']} timed out, {status['not_driven']} not driven after a time-out "
        f"({s['sessions_timed_out']} session(s) stopped by the lap time limit). Only completed laps enter the statistics.",
        f"- {s['simulated_time_s']:.0f} s simulated in {s['session_wall_time_s']:.0f} s of session wall time "
        f"(summed over processes); this run drove {len(s['subjects_computed'])} subject(s) "
        + (f"(in a sweep of {s['sweep_points']} points, whose subjects took {s['subjects_wall_s']:.0f} s together) "
           if s.get("sweep_points") else f"in {s['subjects_wall_s']:.0f} s of wall time ")
        + f"with --jobs {s['jobs']}"
        f"{_resumed(s['subjects'] - len(s['subjects_computed']))}. "
        f"Models: {s['model_samples_mean']:.0f} training samples on average, fitted in {s['model_fit_time_s_mean']:.1f} s; "
        f"{_model_options(s['model_options'])}. "
        + ("Every session drove with the laser safety layer on (`--safety-layer on`)." if s.get("safety_layer")
           else "No safety layer (as in the paper; `--safety-layer on` adds it)."),
        *([f"- **A sweep's point, not the study as designed:** every session ran with "
           + ", ".join(f"`{k}={v:g}`" for k, v in s["overrides"].items())
           + " (the same for every subject; the rest of each simulated person as drawn)."] if s.get("overrides") else []),
        f"- Software: tandem {s['software_version']}, Python {s['python']}, numpy {s['numpy']}, scipy {s['scipy']}, "
        f"statsmodels {s['statsmodels']}.",
        "- Statistics: 2×2×2 between-factors ANOVA on laps (interaction type × feedback × track), OLS with "
        "sum-to-zero contrasts and Type III sums of squares, as the paper's F(1, N − 8); simple effects are "
        "contrasts of the cell means on the same residual. Beside it a linear mixed model with a random "
        "intercept per subject (REML), which does not treat a subject's laps as independent.",
        f"- Questionnaire: {summary['questionnaire']['note']}",
        "",
        "## The paper's findings and the simulation's",
        "",
        _table(("finding", "paper", "simulation", "agrees", "why"),
               [(f["finding"], f["paper"], f["simulation"], "**yes**" if f["agree"] else "**no**", f["explanation"])
                for f in summary["findings"]]),
        "",
        f"{sum(f['agree'] for f in summary['findings'])} of {len(summary['findings'])} findings agree. "
        "Agreement means the same direction and significance at α = 0.05 in the lap-level ANOVA (the paper's "
        "test); the mixed model's p is shown beside it. The 'why' column is our reading of the simulated "
        "people and devices (chair_runtime.sim.people, chair_runtime.hands), not a result of ablations.",
        "",
        *(_rounds_markdown(summary["interventions"]) if summary.get("interventions") else []),
        *(_feature_sets_markdown(summary["feature_sets"]) if summary.get("feature_sets") else []),
        "## ANOVA (anova.csv)",
        "",
        _anova_markdown(anova),
        "",
        "## Mixed model, main effects (mixed.csv)",
        "",
        _mixed_markdown(mixed),
        "",
        "## Figures",
        "",
    ]
    parts += [f"![{Path(f).stem}]({f})" for f in figures]
    parts.append("")
    return "\n".join(parts)


def write_outputs(root: Path, records: Sequence[Mapping], *, seed: int, figures: bool = True,
                  timings: Mapping | None = None, ceilings: Sequence[Mapping] | None = None,
                  feature_sets: Sequence[Mapping] | None = None) -> dict:
    """laps.csv, model_eval.csv, anova.csv, mixed.csv, figures/, summary.json, report.md, with
    ``ceilings`` learnability.csv and with ``feature_sets`` (``analysis.study.feature_sets``)
    feature_sets.csv."""
    root = Path(root)
    laps, evals = A.frames(records)
    laps.to_csv(root / "laps.csv", index=False)
    evals.to_csv(root / "model_eval.csv", index=False)
    anova = A.anova_table(laps)
    anova.to_csv(root / "anova.csv", index=False)
    mixed = A.mixed_table(laps)
    mixed.to_csv(root / "mixed.csv", index=False)
    if ceilings:
        import pandas as pd

        pd.DataFrame(list(ceilings)).to_csv(root / "learnability.csv", index=False)
    if feature_sets:
        import pandas as pd

        pd.DataFrame(list(feature_sets)).to_csv(root / "feature_sets.csv", index=False)
    means = A.condition_means(laps)
    means.to_csv(root / "condition_means.csv", index=False)
    answers = A.questionnaire_answers(root)
    summary = {
        "setup": _setup(records, laps, seed, timings or {}),
        "findings": findings(laps, evals, anova, mixed, ceilings),
        "questionnaire": {
            "answers": len(answers),
            "note": ("simulated subjects answer no questionnaire, and none is made up; "
                     + (f"{len(answers)} answer file(s) found beside the logs and listed in summary.json."
                        if answers else "no answer files were found, so section 7.4 is not reproduced.")),
            "files": [a["file"] for a in answers],
        },
        "anova": anova.to_dict(orient="records"),
        "interventions": _rounds_summary(records, laps),
        "feature_sets": list(feature_sets or []),
    }
    paths = []
    if figures:
        trials = A.per_trial(evals) if len(evals) else None
        paths = [str(p.relative_to(root)) for p in study_figures(root, laps, evals, means, trials)]
    summary["figures"] = paths
    summary = plain_json(summary, finite_only=True)
    write_json_atomic(root / "summary.json", summary)
    (root / "report.md").write_text(render_markdown(summary, anova, mixed, paths))
    return summary
