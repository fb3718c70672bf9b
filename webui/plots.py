"""Review panels that are not 3-D: colour scales, the Fig. 6 assistance plots, the metrics table.

Plots use viser's uPlot widget (plotly is not a dependency): it draws thousands of samples in
the browser without a server-side renderer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import viser
import viser.uplot as uplot

from tandem.analysis.metrics import LapMetrics
from tandem.chair_runtime.modes import Hip2Source

HUMAN_COLOUR = "#d62728"  # ground truth HIP2 (red, like the human density)
MODEL_COLOUR = "#1f77b4"  # the model's estimate (blue, like the model density)
USER_COLOUR = "#7f7f7f"


def magnitude_colours(values: np.ndarray, *, vmax: float, colormap: str = "viridis") -> np.ndarray:
    """(n, 3) uint8 colours of ``values / vmax`` clipped to [0, 1] in a matplotlib colormap."""
    import matplotlib

    v = np.clip(np.asarray(values, dtype=float) / vmax, 0.0, 1.0) if vmax > 0 else np.zeros(np.shape(values))
    return np.round(matplotlib.colormaps[colormap](v)[:, :3] * 255.0).astype(np.uint8)


LAYER_COLOUR = "#ff7f0e"  # the safety layer slowing the command (orange)
DRIVER_LABELS = {Hip2Source.NOBODY: "user only", Hip2Source.ASSISTANT: "simulated assistant",
                 Hip2Source.REMOTE: "human assistant", Hip2Source.POLICY: "learned policy",
                 Hip2Source.SUPERVISED: "learned under supervision", Hip2Source.TAKEN_OVER: "assistant took over"}
"""Who drives HIP₂, as the console and review say it."""
LAYER_LABEL = "safety layer limiting"
SUPERVISED_COLOUR, TAKEN_OVER_COLOUR = "#17becf", "#9467bd"  # cyan: the policy watched; purple: she took over
# A review colours by these (a simulated assistant reads as the human assistant she stands for).
DRIVER_COLOURS = {DRIVER_LABELS[Hip2Source.NOBODY]: USER_COLOUR, DRIVER_LABELS[Hip2Source.REMOTE]: HUMAN_COLOUR,
                  DRIVER_LABELS[Hip2Source.POLICY]: MODEL_COLOUR,
                  DRIVER_LABELS[Hip2Source.SUPERVISED]: SUPERVISED_COLOUR,
                  DRIVER_LABELS[Hip2Source.TAKEN_OVER]: TAKEN_OVER_COLOUR, LAYER_LABEL: LAYER_COLOUR}
DRIVER_COLOUR_NAMES = {USER_COLOUR: "grey", HUMAN_COLOUR: "red", MODEL_COLOUR: "blue", SUPERVISED_COLOUR: "cyan",
                       TAKEN_OVER_COLOUR: "purple", LAYER_COLOUR: "orange"}
"""The colours' names, for a hint that says which is which."""
REVIEW_LABELS = {source.value: DRIVER_LABELS[Hip2Source.REMOTE if source is Hip2Source.ASSISTANT else source]
                 for source in Hip2Source}
"""Who drove, per logged source, as a review and the console's status block colour it (a simulated
assistant reads as the human assistant she stands for)."""
# A log from before per-tick drivers keeps only the mode: a human-assisted one reads as the human assistant.
_MODE_DRIVER = {"none": DRIVER_LABELS[Hip2Source.NOBODY], "human": DRIVER_LABELS[Hip2Source.REMOTE],
                "learned": DRIVER_LABELS[Hip2Source.POLICY]}


def driver_labels(assist: str, limit_scale: np.ndarray, hip2_source: np.ndarray | None = None) -> np.ndarray:
    """Per sample, who drove HIP₂ as a session log tells it: the logged source of each tick (the
    session's mode where the log has none), except where the safety layer slowed the command
    (its scale below 1)."""
    labels = np.full(np.shape(limit_scale), _MODE_DRIVER[str(assist)], dtype=object)
    if hip2_source is not None:
        logged = np.asarray(hip2_source) != ""
        labels[logged] = [REVIEW_LABELS[v] for v in np.asarray(hip2_source)[logged]]
    labels[np.asarray(limit_scale) < 1.0] = LAYER_LABEL
    return labels


def driver_colours(labels: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colours of ``driver_labels``."""
    import matplotlib.colors

    table = {k: np.round(np.array(matplotlib.colors.to_rgb(v)) * 255).astype(np.uint8) for k, v in DRIVER_COLOURS.items()}
    return np.stack([table[k] for k in labels]) if len(labels) else np.zeros((0, 3), np.uint8)


def colourbar_image(*, vmax: float, colormap: str = "viridis", label: str = "‖HIP2‖",
                    width: int = 320, height: int = 56) -> np.ndarray:
    """A horizontal colour scale 0 … vmax with ticks, as an RGB array for ``gui.add_image``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.04, 0.55, 0.92, 0.3))
    fig.colorbar(ScalarMappable(norm=Normalize(0.0, vmax), cmap=colormap), cax=ax, orientation="horizontal")
    ax.tick_params(labelsize=7, length=2, pad=1)
    ax.set_title(label, fontsize=8, pad=2)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _series(label: str, colour: str, *, dash: Sequence[int] | None = None) -> uplot.Series:
    s: uplot.Series = {"label": label, "stroke": colour, "width": 1.5}
    if dash is not None:
        s["dash"] = list(dash)
    return s


def assistance_plot_data(t: np.ndarray, human: np.ndarray, model: np.ndarray | None,
                         axis: int) -> tuple[tuple[np.ndarray, ...], tuple[uplot.Series, ...]]:
    """uPlot data and series for one axis (0 linear, 1 angular): time from the lap start, HIP2, model."""
    t = np.asarray(t, dtype=float)
    data: list[np.ndarray] = [t - t[0] if t.size else t, np.asarray(human, dtype=float)[:, axis]]
    series = [{"label": "t [s]"}, _series("human HIP2", HUMAN_COLOUR)]
    if model is not None:
        data.append(np.nan_to_num(np.asarray(model, dtype=float)[:, axis]))
        series.append(_series("model", MODEL_COLOUR, dash=(6, 3)))
    return tuple(data), tuple(series)  # type: ignore[return-value]


class AssistancePlots:
    """Fig. 6: human vs estimated assistance over one lap, linear and angular, as two uPlots."""

    AXES = ("linear", "angular")

    def __init__(self, gui: viser.GuiApi, *, has_model: bool) -> None:
        self._has_model = has_model
        empty = np.zeros((2, 2))
        self.handles = []
        for axis, name in enumerate(self.AXES):
            data, series = assistance_plot_data(np.array([0.0, 1.0]), empty, empty if has_model else None, axis)
            self.handles.append(gui.add_uplot(
                data, series, title=f"{name} assistance", aspect=2.0,
                scales={"x": {"time": False}, "y": {"range": [-1.0, 1.0]}},
                axes=({"label": "t [s]"}, {"label": name}),
            ))

    def update(self, t: np.ndarray, human: np.ndarray, model: np.ndarray | None) -> None:
        for axis, handle in enumerate(self.handles):
            handle.data = assistance_plot_data(t, human, model if self._has_model else None, axis)[0]


_METRIC_COLUMNS = (  # (attribute, header, format)
    ("lap_time_s", "time s", "{:.1f}"),
    ("proximity_m", "prox m", "{:.2f}"),
    ("JU", "JU", "{:.3g}"),
    ("JA", "JA", "{:.3g}"),
    ("FU", "FU", "{:.3f}"),
    ("FA", "FA", "{:.3f}"),
    ("assist_magnitude", "‖HIP2‖", "{:.3f}"),
    ("rmse_linear", "RMSE lin", "{:.3f}"),
    ("rmse_angular", "RMSE ang", "{:.3f}"),
)


def _cell(fmt: str, value: float | None) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else fmt.format(value)


def metrics_markdown(laps: Sequence[LapMetrics], *, selected: int | None = None) -> str:
    """The per-lap metrics as a Markdown table; the selected lap in bold, RMSE only with a model."""
    if not laps:
        return "*No completed laps in this session.*"
    with_model = any(lap.rmse_linear is not None for lap in laps)
    columns = [c for c in _METRIC_COLUMNS if with_model or not c[0].startswith("rmse")]
    lines = ["| lap | track | " + " | ".join(h for _, h, _ in columns) + " |",
             "|--:|:--|" + "--:|" * len(columns)]
    for lap in laps:
        cells = [str(lap.lap), lap.track, *(_cell(fmt, getattr(lap, key)) for key, _, fmt in columns)]
        if lap.lap == selected:
            cells = [f"**{c}**" for c in cells]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
