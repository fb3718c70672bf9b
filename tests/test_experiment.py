"""``tandem experiment``: the study protocol, its statistics, and the end-to-end smoke run.

Fast tests check the design (counterbalancing, the per-subject protocol, seeds), the statistics
against statsmodels and hand-worked values, and the resume bookkeeping. The two ``slow`` tests
run the real 4-subject study (one subject per group × order cell; the full protocol, 19 laps per
subject) and then resume it after deleting one subject's done.json; the last ones run it again
on a two-worker Dask ``LocalCluster`` (the same laps.csv as the local run) and a sweep of it.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tandem.analysis.study import analysis as A
from tandem.analysis.study.design import GROUPS, ORDERS
from tandem.analysis.study.protocol import (
    DONE_FILE,
    SubjectPlan,
    plan_study,
    prepare_root,
    subject_dir,
    write_json_atomic,
)
from tandem.common.errors import InputError
from tandem.console.cli import main


# ------------------------------------------------------------------------------------------
# Design
# ------------------------------------------------------------------------------------------
def test_24_subjects_are_balanced_6_per_group_and_order_and_reproducible() -> None:
    plans = plan_study(24, seed=3)
    assert [p.subject for p in plans] == list(range(24))
    cells = pd.Series([(p.group, p.order) for p in plans]).value_counts()
    assert set(cells.index) == {(g, o) for g in GROUPS for o in ORDERS}
    assert (cells == 6).all()
    assert plan_study(24, seed=3) == plans
    assert [(p.group, p.order) for p in plan_study(24, seed=4)] != [(p.group, p.order) for p in plans]


@pytest.mark.parametrize("n", [0, 2, 6, 25])
def test_subject_counts_that_cannot_be_counterbalanced_are_refused(n: int) -> None:
    with pytest.raises(InputError, match="--subjects"):
        plan_study(n, seed=0)


def test_a_subjects_protocol_is_the_papers_table_1() -> None:
    hri = SubjectPlan(subject=5, group="HRI", order="NH-H", study_seed=1)
    s = hri.sessions
    assert [(x.name, x.phase, x.track, x.laps, x.assist, x.feedback) for x in s] == [
        ("practice_rectangle", "practice", "rectangle", 1, "none", "haptic"),
        ("practice_figure8", "practice", "figure8", 1, "none", "haptic"),
        ("demonstration", "demonstration", "figure8", 1, "human", "haptic"),
        ("session1_figure8", "session1", "figure8", 5, "learned", "none"),
        ("session1_rectangle", "session1", "rectangle", 3, "learned", "none"),
        ("session2_figure8", "session2", "figure8", 5, "learned", "haptic"),
        ("session2_rectangle", "session2", "rectangle", 3, "learned", "haptic"),
    ]
    assert hri.total_laps == 19
    hhi = SubjectPlan(subject=5, group="HHI", order="H-NH", study_seed=1)
    assert [x.assist for x in hhi.sessions[3:]] == ["human"] * 4
    assert [x.feedback for x in hhi.sessions[3:]] == ["haptic", "haptic", "none", "none"]
    # every session of every subject draws its own noise
    seeds = [x.seed for p in plan_study(8, seed=1) for x in p.sessions]
    assert len(set(seeds)) == len(seeds)
    assert [x.session_index for x in s] == [None, None, None, 1, 1, 2, 2]


def test_trial_numbers_run_1_to_16_over_the_experiment() -> None:
    got = [A.trial_number(k, track, lap) for k in (1, 2) for track, n in (("figure8", 5), ("rectangle", 3))
           for lap in range(1, n + 1)]
    assert got == list(range(1, 17))


def test_a_pilot_runs_fewer_laps_of_each_track_and_numbers_its_trials_on() -> None:
    pilot = SubjectPlan(subject=1, group="HRI", order="H-NH", study_seed=1, session_laps=(2, 1))
    assert [(x.track, x.laps) for x in pilot.sessions[3:]] == [("figure8", 2), ("rectangle", 1)] * 2
    assert pilot.total_laps == 3 + 6
    got = [A.trial_number(k, track, lap, (2, 1)) for k in (1, 2) for track, n in (("figure8", 2), ("rectangle", 1))
           for lap in range(1, n + 1)]
    assert got == list(range(1, 7))
    paper = SubjectPlan(subject=1, group="HRI", order="H-NH", study_seed=1, session_laps=[5, 3])
    assert paper.session_laps is None and paper == SubjectPlan(subject=1, group="HRI", order="H-NH", study_seed=1)
    for bad in ((1,), (0, 1), (1.5, 1), (True, 1)):
        with pytest.raises(InputError, match="session_laps"):
            SubjectPlan(subject=1, group="HRI", order="H-NH", study_seed=1, session_laps=bad)


@pytest.mark.parametrize("text", ["1", "1,0", "a,b", "1,2,3"])
def test_bad_session_laps_are_a_cli_error(tmp_path: Path, text: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "--subjects", "4", "--session-laps", text, "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "--session-laps" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_pilot_and_the_full_study_are_different_studies(tmp_path: Path) -> None:
    prepare_root(tmp_path, plan_study(4, seed=1, session_laps=(1, 1)))
    prepare_root(tmp_path, plan_study(4, seed=1, session_laps=(1, 1)))  # itself: resumes
    with pytest.raises(InputError, match="different study"):
        prepare_root(tmp_path, plan_study(4, seed=1))


def test_a_directory_holding_another_study_is_refused(tmp_path: Path) -> None:
    prepare_root(tmp_path, plan_study(4, seed=1))
    prepare_root(tmp_path, plan_study(4, seed=1))  # the same study: resumable
    with pytest.raises(InputError, match="different study"):
        prepare_root(tmp_path, plan_study(4, seed=2))
    with pytest.raises(InputError, match="different study"):
        prepare_root(tmp_path, plan_study(4, seed=1, every=4))  # models fitted on other samples


def test_a_study_written_before_a_plan_field_existed_is_still_itself(tmp_path: Path) -> None:
    prepare_root(tmp_path, plan_study(4, seed=1))
    path = tmp_path / "study.json"
    old = json.loads(path.read_text())
    for subject in old["subjects"]:
        del subject["every"]  # as written before --every existed (it ran with every = 1)
    path.write_text(json.dumps(old))
    prepare_root(tmp_path, plan_study(4, seed=1))
    with pytest.raises(InputError, match="different study"):
        prepare_root(tmp_path, plan_study(4, seed=1, every=2))
    with pytest.raises(InputError, match="every"):
        SubjectPlan(subject=0, group="HHI", order="H-NH", study_seed=1, every=0)
    with pytest.raises(InputError, match="confidence"):
        SubjectPlan(subject=0, group="HHI", order="H-NH", study_seed=1, confidence="yes")
    with pytest.raises(InputError, match="different study"):
        prepare_root(tmp_path, plan_study(4, seed=1, confidence=True))


def test_json_is_written_atomically_and_leaves_no_temporary(tmp_path: Path) -> None:
    write_json_atomic(tmp_path / "done.json", {"a": [1, 2.5]})
    assert json.loads((tmp_path / "done.json").read_text()) == {"a": [1, 2.5]}
    assert [p.name for p in tmp_path.iterdir()] == ["done.json"]


# ------------------------------------------------------------------------------------------
# Statistics
# ------------------------------------------------------------------------------------------
CELL_EFFECTS = {"group": 2.0, "feedback": 0.0, "track": -3.0}


def synthetic_laps(n_per_cell: int = 6, seed: int = 0) -> pd.DataFrame:
    """Balanced laps with known effects (HRI +2 s, rectangle −3 s, no feedback effect)."""
    rng = np.random.default_rng(seed)
    rows = []
    subject = 0
    for g in A.LEVELS["group"]:
        for fb in A.LEVELS["feedback"]:
            for tr in A.LEVELS["track"]:
                for _ in range(n_per_cell):
                    y = 30.0 + 2.0 * (g == "HRI") - 3.0 * (tr == "rectangle") + rng.normal(0, 1.0)
                    rows.append({"subject": subject % 8, "group": g, "feedback": fb, "track": tr,
                                 "status": "completed", **{m: y + rng.normal(0, 0.1) for m in A.MEASURES}})
                    subject += 1
    return pd.DataFrame(rows)


def test_anova_has_n_minus_8_residual_df_and_finds_the_planted_effects() -> None:
    laps = synthetic_laps()
    table = A.anova_table(laps, ["lap_time_s"])
    assert set(table["df_resid"]) == {len(laps) - 8}
    p = table.set_index("effect")["p"]
    assert p["group"] < 1e-4 and p["track"] < 1e-6 and p["feedback"] > 0.01


def test_a_main_effect_contrast_equals_the_anovas_F_in_a_balanced_design() -> None:
    laps = synthetic_laps()
    table = A.anova_table(laps, ["lap_time_s"]).set_index("effect")
    c = A.group_difference_at(laps, "lap_time_s")
    np.testing.assert_allclose(c["F"], table.loc["group", "F"], rtol=1e-9)
    # the estimate is HRI − HHI of the means: hand-check against pandas
    means = laps.groupby("group")["lap_time_s"].mean()
    np.testing.assert_allclose(c["estimate"], means["HRI"] - means["HHI"], rtol=1e-12)
    assert c["df_resid"] == len(laps) - 8


def test_a_simple_effect_uses_only_its_cells_but_the_pooled_residual() -> None:
    laps = synthetic_laps()
    c = A.group_difference_at(laps, "FU", feedback="H", track="figure8")
    cell = laps[(laps["feedback"] == "H") & (laps["track"] == "figure8")].groupby("group")["FU"]
    diff = cell.mean()["HRI"] - cell.mean()["HHI"]
    resid = laps["FU"] - laps.groupby(list(A.FACTORS))["FU"].transform("mean")
    s2 = float((resid**2).sum()) / (len(laps) - 8)
    np.testing.assert_allclose(c["F"], diff**2 / (s2 * (2 / 6)), rtol=1e-9)


def test_not_completed_laps_are_kept_out_of_the_statistics() -> None:
    laps = synthetic_laps()
    extra = laps.iloc[:1].copy()
    extra["status"], extra["lap_time_s"] = "timed_out", np.nan
    table = A.anova_table(pd.concat([laps, extra]), ["lap_time_s"])
    assert set(table["df_resid"]) == {len(laps) - 8}


def test_the_mixed_model_recovers_the_group_effect_in_original_units() -> None:
    laps = synthetic_laps()
    mixed = A.mixed_table(laps, ["lap_time_s"]).set_index("term")
    # sum coding: coef of group[HHI] is HHI − grand mean = −(HRI − HHI)/2 ≈ −1
    np.testing.assert_allclose(mixed.loc["group[HHI]", "coef"], -1.0, atol=0.3)
    np.testing.assert_allclose(mixed.loc["Intercept", "coef"], laps["lap_time_s"].mean(), atol=1e-6)


def test_the_anova_needs_all_eight_cells() -> None:
    laps = synthetic_laps()
    with pytest.raises(InputError, match="8 cells"):
        A.anova_table(laps[laps["group"] == "HHI"], ["lap_time_s"])


def test_bad_subject_count_is_a_cli_error(tmp_path: Path, capsys) -> None:
    assert main(["experiment", "--subjects", "6", "--out", str(tmp_path / "x")]) == 2
    assert "--subjects" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# End to end (the CI smoke test): the real protocol as a pilot (1 lap of each track a session), 4 subjects
# ------------------------------------------------------------------------------------------
SMOKE = ["--subjects", "4", "--seed", "1", "--session-laps", "1,1"]


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("study") / "smoke"
    assert main(["experiment", *SMOKE, "--out", str(out), "--jobs", "2", "--no-progress"]) == 0
    return out


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_smoke_study_writes_every_table_figure_and_the_findings(study: Path) -> None:
    rows = _rows(study / "laps.csv")
    assert len(rows) == 4 * 2 * 2
    assert {"subject", "group", "feedback", "order", "track", "session", "lap", "status", "lap_time_s",
            "proximity_m", "JU", "JA", "FU", "FA", "assist_magnitude", "rmse_linear", "rmse_angular"} <= set(rows[0])
    per_subject = pd.DataFrame(rows).groupby("subject").size()
    assert (per_subject == 4).all()
    assert sum(r["status"] == "completed" for r in rows) > 8
    for name in ("anova.csv", "mixed.csv"):
        measures = set(pd.read_csv(study / name)["measure"])
        assert measures == set(A.MEASURES), name
    for k in range(4):
        d = subject_dir(study, k)
        assert (d / DONE_FILE).exists() and (d / "model.npz").exists()
        assert {p.name for p in d.glob("*.mcap")} >= {"demonstration.mcap", "session1_figure8.mcap",
                                                       "session1_rectangle.mcap", "session2_figure8.mcap",
                                                       "session2_rectangle.mcap"}
    figures = {p.name for p in (study / "figures").glob("*.png")}
    assert {"fig6_assistance_over_time.png", "fig7_rmse_per_trial.png", "fig8_assistance_magnitude.png",
            "fig9a_density_demonstration.png", "fig10_lap_time_proximity.png", "fig11_jerk.png",
            "fig12_forces.png"} <= figures
    summary = json.loads((study / "summary.json").read_text())
    report = (study / "report.md").read_text()
    assert len(summary["findings"]) == 13
    keys = {f["key"] for f in summary["findings"]}
    assert {f"{m}_{c}" for m in ("FU", "FU_device") for c in ("H", "NH", "feedback")} <= keys
    fb = next(f for f in summary["findings"] if f["key"] == "FU_device_feedback")["values"]
    done = [r for r in rows if r["status"] == "completed"]
    for cond in ("H", "NH"):
        want = np.mean([float(r["FU_device"]) for r in done if r["feedback"] == cond])
        np.testing.assert_allclose(fb[f"mean_{cond}"], want, rtol=1e-9)
    assert "| finding | paper | simulation | agrees | why |" in report
    for f in summary["findings"]:
        assert f["simulation"] in report  # the table is rendered from summary.json
        assert any(ch.isdigit() for ch in f["simulation"])
    evals = pd.read_csv(study / "model_eval.csv")
    assert evals[["rmse_linear_ridge", "rmse_angular_ridge"]].notna().all().all()  # the baseline beside the GP
    rmse = next(f for f in summary["findings"] if f["key"] == "rmse")["values"]
    np.testing.assert_allclose(rmse["ridge_median"]["angular"], evals["rmse_angular_ridge"].median(), rtol=1e-9)
    lap_time = next(f for f in summary["findings"] if f["key"] == "lap_time")["values"]
    hhi = [float(r["lap_time_s"]) for r in rows if r["group"] == "HHI" and r["status"] == "completed"]
    np.testing.assert_allclose(lap_time["mean_HHI"], np.mean(hhi), rtol=1e-9)
    assert "questionnaire" in report.lower()
    assert summary["setup"]["model_options"] == {"scaling": "standardise", "every": 1, "confidence": False,
                                                 "features": "paper", "kernel": "isotropic"}
    assert "every sample of the lap (the paper), confidence-aware assistance off" in report  # how models were built



@pytest.mark.slow
def test_resume_rescores_a_subject_scored_by_an_older_version(study: Path) -> None:
    # A done.json from before FU_device existed: the subject is scored again from its logs (the
    # same numbers as the other lap columns say), not driven again and not left with NaN; likewise an
    # HHI subject scored before the ridge baseline existed.
    path = subject_dir(study, 1) / DONE_FILE
    record = json.loads(path.read_text())
    for row in record["laps"]:
        del row["FU_device"]
    path.write_text(json.dumps(record))
    hhi = next(k for k in range(4) if json.loads((subject_dir(study, k) / DONE_FILE).read_text())["model_eval"])
    hhi_path = subject_dir(study, hhi) / DONE_FILE
    hhi_record = json.loads(hhi_path.read_text())
    for row in hhi_record["model_eval"]:  # from before the ridge baseline existed
        del row["rmse_angular_ridge"]
    hhi_path.write_text(json.dumps(hhi_record))
    laps_before, evals_before = pd.read_csv(study / "laps.csv"), pd.read_csv(study / "model_eval.csv")
    logs = {p.name: p.stat().st_mtime_ns for p in subject_dir(study, 1).glob("*.mcap")}
    assert main(["experiment", *SMOKE, "--out", str(study), "--no-progress", "--no-figures"]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in subject_dir(study, 1).glob("*.mcap")} == logs  # not redriven
    assert all("FU_device" in row for row in json.loads(path.read_text())["laps"])
    assert all("rmse_angular_ridge" in row for row in json.loads(hhi_path.read_text())["model_eval"])
    # equal up to the last bits of a GP replay in another process (BLAS warm-up)
    pd.testing.assert_frame_equal(pd.read_csv(study / "laps.csv"), laps_before, rtol=1e-9)
    pd.testing.assert_frame_equal(pd.read_csv(study / "model_eval.csv"), evals_before, rtol=1e-9)


@pytest.mark.slow
def test_ceiling_measures_each_hhi_subject_once_and_the_report_cites_it(study: Path) -> None:
    args = ["experiment", *SMOKE, "--out", str(study), "--no-progress", "--no-figures"]
    assert main([*args, "--ceiling"]) == 0
    rows = _rows(study / "learnability.csv")
    hhi = sorted({int(r["subject"]) for r in _rows(study / "laps.csv") if r["group"] == "HHI"})
    assert [int(r["subject"]) for r in rows] == hhi
    for r in rows:
        assert 0.0 < float(r["with_aim_angular"]) < float(r["ceiling_angular"]) < float(r["target_std_angular"])
    rmse = next(f for f in json.loads((study / "summary.json").read_text())["findings"] if f["key"] == "rmse")
    ceiling = rmse["values"]["ceiling"]
    np.testing.assert_allclose(ceiling["ceiling_angular"][0], np.median([float(r["ceiling_angular"]) for r in rows]))
    assert ceiling["subjects"] == len(hhi) and "learnability ceiling" in rmse["explanation"]
    cached = {k: (subject_dir(study, k) / "learnability.json").stat().st_mtime_ns for k in hhi}
    assert main([*args, "--ceiling"]) == 0  # a re-analysis reads the cache
    assert {k: (subject_dir(study, k) / "learnability.json").stat().st_mtime_ns for k in hhi} == cached
    stale = subject_dir(study, hhi[0]) / "learnability.json"
    stale.write_text(json.dumps({**json.loads(stale.read_text()), "cache_version": 0, "ceiling_angular": -1.0}))
    assert main([*args, "--ceiling"]) == 0  # an old cache is measured again, not trusted
    np.testing.assert_allclose(json.loads(stale.read_text())["ceiling_angular"], float(rows[0]["ceiling_angular"]), rtol=1e-6)
    assert main(args) == 0  # without --ceiling the report says how to measure it
    rmse = next(f for f in json.loads((study / "summary.json").read_text())["findings"] if f["key"] == "rmse")
    assert rmse["values"]["ceiling"] is None and "--ceiling" in rmse["explanation"]


@pytest.mark.slow
def test_compare_features_scores_each_set_like_the_study_scores_its_own_model(study: Path) -> None:
    args = ["experiment", *SMOKE, "--out", str(study), "--no-progress", "--no-figures"]
    assert main([*args, "--compare-features", "paper", "history,nip", "--ceiling"]) == 0
    table = {r["features"]: r for r in _rows(study / "feature_sets.csv")}
    assert set(table) == {"paper", "paper,nip,history"}
    # the paper's set is the study's own model: the same laps, the same medians
    evals = pd.read_csv(study / "model_eval.csv")
    for track in ("figure8", "rectangle"):
        laps = evals[evals.track == track]
        assert int(table["paper"][f"{track}_laps"]) == len(laps)
        for axis in ("linear", "angular"):
            assert float(table["paper"][f"{track}_{axis}"]) == pytest.approx(laps[f"rmse_{axis}"].median(), rel=1e-9)
    assert float(table["paper,nip,history"]["ceiling_angular"]) > 0
    # the paper's ceiling is --ceiling's (same sessions and folds), measured without the with-aim row
    study_ceiling = np.median([float(r["ceiling_angular"]) for r in _rows(study / "learnability.csv")])
    assert float(table["paper"]["ceiling_angular"]) == pytest.approx(study_ceiling, rel=1e-9)
    report = (study / "report.md").read_text()
    assert "Which inputs a one-lap model needs" in report and "| paper,nip,history | isotropic |" in report
    assert main([*args, "--compare-features", "nip,aim"]) == 2  # one-line error, nothing rewritten


@pytest.mark.slow
def test_resume_recomputes_only_the_subject_without_done_json(study: Path) -> None:
    before = _rows(study / "laps.csv")
    stamps = {k: (subject_dir(study, k) / DONE_FILE).stat().st_mtime_ns for k in range(4)}
    (subject_dir(study, 2) / DONE_FILE).unlink()
    (subject_dir(study, 2) / "stale.tmp").write_text("an interrupted run")
    assert main(["experiment", *SMOKE, "--out", str(study), "--jobs", "2", "--no-progress", "--no-figures"]) == 0
    after = {k: (subject_dir(study, k) / DONE_FILE).stat().st_mtime_ns for k in range(4)}
    assert [k for k in range(4) if after[k] != stamps[k]] == [2]
    assert not (subject_dir(study, 2) / "stale.tmp").exists()  # redone from scratch
    after_rows = _rows(study / "laps.csv")
    assert [r for r in after_rows if r["subject"] != "2"] == [r for r in before if r["subject"] != "2"]
    redone = [(r["session"], r["track"], r["lap"]) for r in after_rows if r["subject"] == "2"]
    assert redone == [(r["session"], r["track"], r["lap"]) for r in before if r["subject"] == "2"]
    # Not asserted: the redone laps equal the first run's to the bit. The first GP fit in a process
    # differs from later ones in the last bits (BLAS warm-up), and the closed loop amplifies that.


# ------------------------------------------------------------------------------------------
# On a Dask cluster, and a sweep (the pilot again: a two-worker LocalCluster)
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c.scheduler_address


@pytest.mark.slow
def test_a_two_worker_cluster_gives_the_local_runs_laps(study: Path, cluster: str, tmp_path: Path) -> None:
    out = tmp_path / "on_cluster"
    assert main(["experiment", *SMOKE, "--out", str(out), "--scheduler", cluster, "--no-progress", "--no-figures"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out / "laps.csv"), pd.read_csv(study / "laps.csv"))
    pd.testing.assert_frame_equal(pd.read_csv(out / "model_eval.csv"), pd.read_csv(study / "model_eval.csv"))


@pytest.mark.slow
def test_a_cluster_that_cannot_see_the_study_says_so(cluster: str, tmp_path: Path, capsys,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from tandem.analysis.study import cluster as C

    monkeypatch.setattr(C, "_worker_view", lambda files: {"version": C.__version__, "missing": list(files)})
    out = tmp_path / "unshared"
    assert main(["experiment", *SMOKE, "--out", str(out), "--scheduler", cluster, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "cannot see" in err and "shared by the workers" in err
    assert not (out / "subjects").exists()
    monkeypatch.setattr(C, "CONNECT_TIMEOUT_S", 2.0)
    assert main(["experiment", *SMOKE, "--out", str(out), "--scheduler", "tcp://127.0.0.1:9", "--no-progress"]) == 2
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in capsys.readouterr().err


@pytest.mark.slow
def test_a_sweep_runs_one_study_a_point_and_tabulates_them(study: Path, cluster: str, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    shutil.copytree(study, out / "points" / "baseline")  # the study as designed is the pilot itself: resumed
    args = ["experiment", *SMOKE, "--out", str(out), "--scheduler", cluster, "--no-progress", "--ceiling",
            "--point", "never intervenes: assistant.tolerance=0.95"]
    assert main(args) == 0
    rows = pd.read_csv(out / "sweep.csv")
    assert list(rows["point"]) == ["baseline", "assistant.tolerance=0.95"]
    assert list(rows["label"]) == ["as designed", "never intervenes"]
    for point in rows["point"]:
        d = out / "points" / point
        assert (d / "report.md").exists() and (d / "learnability.csv").exists()
        ceiling = pd.read_csv(d / "learnability.csv")
        got = rows.loc[rows["point"] == point].iloc[0]
        np.testing.assert_allclose(got["ceiling_angular"], ceiling["ceiling_angular"].median())
    plan = json.loads((out / "points" / "assistant.tolerance=0.95" / "study.json").read_text())["subjects"][0]
    assert plan["overrides"] == [["assistant.tolerance", 0.95]]
    report = (out / "report.md").read_text()
    assert "| point | changes | angular ceiling | with her aim | linear ceiling |" in report
    assert "[never intervenes](points/assistant.tolerance=0.95/report.md)" in report
    assert (out / "figures" / "sweep.png").stat().st_size > 0
    stamps = {p.name: (p / "subjects" / "00" / DONE_FILE).stat().st_mtime_ns for p in (out / "points").iterdir()}
    assert main([*args, "--no-figures"]) == 0  # resumed: nothing driven again
    assert {p.name: (p / "subjects" / "00" / DONE_FILE).stat().st_mtime_ns for p in (out / "points").iterdir()} == stamps
