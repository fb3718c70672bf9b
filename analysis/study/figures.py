"""The paper's Figs. 6–12 drawn from a simulated study (PNG, matplotlib's Agg canvas, no pyplot).

Figs. 6 and 9 show one representative HHI subject (the lowest id), read back from its logs;
Figs. 7–8 pool the HHI group's model evaluation per trial; Figs. 10–12 are the condition means
with standard errors of the means, as in the paper.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tandem.analysis.density import DensityGeometry, assistance_density, render_density_figure
from tandem.analysis.study.analysis import completed
from tandem.analysis.study.protocol import MODEL_FILE, subject_dir
from tandem.chair_runtime.policy import load_model
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.session import SessionConfig, load_setting

CONDITIONS: tuple[tuple[str, str], ...] = (("HHI", "H"), ("HHI", "NH"), ("HRI", "H"), ("HRI", "NH"))
COLOURS = {("HHI", "H"): "#1f77b4", ("HHI", "NH"): "#9ecae1", ("HRI", "H"): "#d62728", ("HRI", "NH"): "#fc9272"}
LABELS = {"lap_time_s": "lap time [s]", "proximity_m": "proximity to obstacles [m]", "JU": "JU (user jerk cost)",
          "JA": "JA (assistant jerk cost)", "FU": "FU (user force, ‖F_H1N‖) [N]", "FA": "FA (assistant force) [N]",
          "FU_device": "user force at the device, ‖F_d1‖ [N]"}
DPI = 110


def _figure(width: float, height: float, rows: int = 1, cols: int = 1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, squeeze=False)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def bar_figure(means, measures: tuple[str, ...], path: Path, title: str) -> Path:
    """Figs. 10–12: per track, one bar per (interaction type, feedback) with ± 1 SE."""
    fig, axes = _figure(5 * len(measures), 4, 1, len(measures))
    tracks = ("figure8", "rectangle")
    width = 0.2
    for ax, measure in zip(axes[0], measures):
        for k, (group, fb) in enumerate(CONDITIONS):
            rows = [means[(means["group"] == group) & (means["feedback"] == fb) & (means["track"] == t)] for t in tracks]
            y = [float(r[f"{measure}_mean"].iloc[0]) if len(r) else np.nan for r in rows]
            e = [float(r[f"{measure}_se"].iloc[0]) if len(r) else np.nan for r in rows]
            x = np.arange(len(tracks)) + (k - 1.5) * width
            ax.bar(x, y, width, yerr=e, capsize=3, color=COLOURS[(group, fb)], label=f"{group} {fb}")
        ax.set_xticks(np.arange(len(tracks)), ["figure 8", "rectangle"])
        ax.set_ylabel(LABELS.get(measure, measure))
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def trial_figure(trials, path: Path) -> Path:
    """Fig. 7: RMSE of the model against the human per trial (mean ± sd over HHI subjects), with
    the ridge baseline on the same lap dotted beside it."""
    fig, axes = _figure(9, 5)
    ax = axes[0][0]
    last_trial = int(trials["trial"].max()) if len(trials) else 0
    for axis, marker in (("linear", "o"), ("angular", "s")):
        for track, colour in (("figure8", "#d62728"), ("rectangle", "#1f77b4")):
            # NaN rows between this track's blocks of trials break the line at the other track's laps
            d = trials[trials["track"] == track].set_index("trial").reindex(range(1, last_trial + 1)).reset_index()
            ax.errorbar(d["trial"], d[f"rmse_{axis}_mean"], yerr=d[f"rmse_{axis}_sd"], fmt=marker + "-",
                        color=colour, alpha=0.85 if axis == "linear" else 0.55, capsize=2,
                        label=f"{axis}, {track}")
            # the linear baseline fit on the same lap (tandem evaluate --baseline), mean only
            ax.plot(d["trial"], d[f"rmse_{axis}_ridge_mean"], ls=":", marker="x", ms=4, color=colour,
                    alpha=0.85 if axis == "linear" else 0.55, label=f"{axis}, {track}, ridge baseline")
    ax.axhline(0.06, ls="--", color="k", lw=0.8, label="paper's bound 0.06")
    ax.set_xlabel("trial (lap of the experiment)")
    ax.set_ylabel("RMSE (model vs human HIP2)")
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, ncol=3, loc="outside lower center")
    ax.grid(alpha=0.3)
    fig.suptitle("Fig. 7: model estimation error over the trials (HHI group)")
    return _save(fig, path)


def magnitude_figure(trials, path: Path) -> Path:
    """Fig. 8: mean ‖assistance‖ per trial, human and model (mean ± sd over HHI subjects)."""
    fig, axes = _figure(9, 4)
    ax = axes[0][0]
    for who, colour, shift in (("human", "#333333", -0.12), ("model", "#d62728", 0.12)):
        ax.errorbar(trials["trial"] + shift, trials[f"assist_magnitude_{who}_mean"],
                    yerr=trials[f"assist_magnitude_{who}_sd"], fmt="o", color=colour, capsize=2, label=who)
    ax.axhline(0.5, ls="--", color="k", lw=0.8)
    ax.set_xlabel("trial (lap of the experiment; 1-5, 9-13 figure 8; 6-8, 14-16 rectangle)")
    ax.set_ylabel("mean ‖HIP2‖")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle("Fig. 8: mean magnitude of assistance over the trials (HHI group)")
    return _save(fig, path)


def _replay(log, policy) -> np.ndarray:
    return policy.predict(replay_features(log, policy.feature_options))


def assistance_figure(logs, policy, path: Path, subject: int, laps: int = 2) -> Path:
    """Fig. 6: human HIP2 and the model's estimate over the first ``laps`` laps of each track."""
    fig, axes = _figure(11, 5.5, 2, len(logs))
    for col, log in enumerate(logs):
        t = np.asarray(log.haptics["t"], dtype=float)
        end = sorted(log.laps, key=lambda ev: ev.t)[: laps][-1].t if log.laps else t[-1]
        m = t <= end
        pred, hip2 = _replay(log, policy), np.asarray(log.haptics["hip2"], dtype=float)
        for row, axis in enumerate(("linear", "angular")):
            ax = axes[row][col]
            ax.plot(t[m], hip2[m, row], color="#333333", lw=1.0, label="human")
            ax.plot(t[m], pred[m, row], color="#d62728", lw=1.0, alpha=0.85, label="model")
            ax.set_ylabel(f"{axis} assistance")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{log.info.track} ({log.info.phase}, feedback {log.info.feedback.value})")
        axes[1][col].set_xlabel("t [s]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Fig. 6: assistance of the human and of the model, subject {subject:02d}")
    return _save(fig, path)


def _positions_at(log, t: np.ndarray) -> np.ndarray:
    ct = np.asarray(log.chair["t"], dtype=float)
    pose = np.asarray(log.chair["pose"], dtype=float)
    return np.column_stack([np.interp(t, ct, pose[:, 0]), np.interp(t, ct, pose[:, 1])])


def density_figures(demo, sessions: dict[str, list], policy, out_dir: Path, subject: int) -> list[Path]:
    """Fig. 9: (a) the demonstration's assistance density; (b, c) human vs model under H and NH."""
    grid = load_setting(SessionConfig()).grid
    geometry = DensityGeometry.from_grid(grid)

    def dens(positions, assistance):
        return assistance_density(positions, np.linalg.norm(assistance, axis=1), geometry, normalise="none")

    t = np.asarray(demo.haptics["t"], dtype=float)
    xy = _positions_at(demo, t)
    paths = [render_density_figure(grid, {"demonstration (human)": dens(xy, np.asarray(demo.haptics["hip2"]))},
                                   xy, out_dir / "fig9a_density_demonstration.png",
                                   title=f"Fig. 9a: assistance in the demonstration, subject {subject:02d}")]
    for letter, fb in (("b", "H"), ("c", "NH")):
        logs = sessions.get(fb, [])
        if not logs:
            continue
        xys, human, model = [], [], []
        for log in logs:
            t = np.asarray(log.haptics["t"], dtype=float)
            xys.append(_positions_at(log, t))
            human.append(np.asarray(log.haptics["hip2"], dtype=float))
            model.append(_replay(log, policy))
        xy = np.vstack(xys)
        panels = {"ground truth (human)": dens(xy, np.vstack(human)), "estimate (model)": dens(xy, np.vstack(model))}
        paths.append(render_density_figure(grid, panels, xy, out_dir / f"fig9{letter}_density_{fb}.png",
                                           title=f"Fig. 9{letter}: assistance under {fb}, subject {subject:02d}"))
    return paths


def study_figures(root: Path, laps, evals, means, trials) -> list[Path]:
    """Every figure into ``root/figures``; Figs. 6–9 only if the study has an HHI subject."""
    out = Path(root) / "figures"
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        bar_figure(means, ("lap_time_s", "proximity_m"), out / "fig10_lap_time_proximity.png",
                   "Fig. 10: lap completion time and proximity to obstacles (± SE)"),
        bar_figure(means, ("JU", "JA"), out / "fig11_jerk.png", "Fig. 11: jerk cost of user and assistant (± SE)"),
        bar_figure(means, ("FU", "FU_device", "FA"), out / "fig12_forces.png", "Fig. 12: forces of user and assistant (± SE)"),
    ]
    if len(evals):
        paths += [trial_figure(trials, out / "fig7_rmse_per_trial.png"),
                  magnitude_figure(trials, out / "fig8_assistance_magnitude.png")]
    hhi = completed(laps)
    hhi = sorted(set(hhi.loc[hhi["group"] == "HHI", "subject"]))
    if hhi:
        subject = int(hhi[0])
        d = subject_dir(root, subject)
        policy = load_model(d / MODEL_FILE)
        rows = laps[(laps["subject"] == subject)]
        first = int(rows["session"].min())
        logs = {(s, tr): read_session(Path(root) / f)
                for (s, tr, f) in rows[["session", "track", "file"]].drop_duplicates().itertuples(index=False)}
        paths.append(assistance_figure([logs[(first, "figure8")], logs[(first, "rectangle")]], policy,
                                       out / "fig6_assistance_over_time.png", subject))
        by_feedback: dict[str, list] = {}
        for (s, tr), log in logs.items():
            by_feedback.setdefault("H" if log.info.feedback.value == "haptic" else "NH", []).append(log)
        paths += density_figures(read_session(d / "demonstration.mcap"), by_feedback, policy, out, subject)
    return paths


def sweep_figure(rows, path: Path) -> Path:
    """A sweep across its points: per point the learnability ceiling (median, min–max over the HHI
    subjects; when measured), with the assistant's aim, and the one-lap GP's median, against
    the paper's 0.06."""
    fig, axes = _figure(9.0, 1.4 + 0.45 * len(rows))
    ax = axes[0][0]
    y = np.arange(len(rows))[::-1]
    series = [("gp_rmse_angular", "one-lap GP, angular", "#7f7f7f", "s"), ("ceiling_angular", "ceiling, angular",
              "#d62728", "o"), ("with_aim_angular", "ceiling with her aim, angular", "#ff9896", "o"),
              ("ceiling_linear", "ceiling, linear", "#1f77b4", "D")]
    for key, label, colour, marker in series:
        if not all(key in r for r in rows):
            continue
        x = np.array([r[key] for r in rows], dtype=float)
        if f"{key}_min" in rows[0]:
            spread = np.array([[r[key] - r[f"{key}_min"], r[f"{key}_max"] - r[key]] for r in rows]).T
            ax.errorbar(x, y, xerr=spread, fmt=marker, color=colour, capsize=3, label=label)
        else:
            ax.plot(x, y, marker, color=colour, label=label)
    ax.axvline(0.06, color="k", ls="--", lw=0.8, label="the paper's 0.06")
    ax.set_yticks(y, [r["label"] for r in rows], fontsize=8)
    ax.set_xlabel("RMSE (normalised command)")
    ax.set_xlim(left=0.0)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)
