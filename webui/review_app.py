"""``tandem review``: a recorded session in the viser console.

Everything the page shows is computed once when it opens (:class:`ReviewData`): the chair pose
at every haptics sample, the scans in the map frame, which scan / particle set / camera frame is
current at each sample, and the densities and metrics of every lap. The time slider's callback
then only indexes those arrays, so scrubbing is as fast as the client can draw. Camera frames
are the exception: they stay JPEG in memory and are decoded on demand (a 10-lap session has
thousands of them).

The master clock is the haptics log (20 Hz); the chair sample of the same tick shares its time,
and anything else is looked up by "the newest one at or before t".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import viser

from tandem.analysis.density import DensityGeometry, assistance_density, density_rgba
from tandem.analysis.metrics import LapMetrics, session_metrics
from tandem.analysis.questionnaire import (
    LIKERT_ANCHORS,
    LIKERT_MAX,
    LIKERT_MIN,
    STATEMENTS,
    QuestionnaireAnswers,
    answers_markdown,
    load_answers,
    make_answers,
    save_answers,
)
from tandem.chair_runtime.protocol import LapEvent, SessionInfo
from tandem.chair_runtime.recording import SessionLog, read_session
from tandem.chair_runtime.samples import window_mask
from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.session import SessionConfig, load_setting
from tandem.common.errors import InputError, make_parent
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.ros_map import load_map
from tandem.webui.plots import (
    DRIVER_COLOUR_NAMES,
    DRIVER_COLOURS,
    AssistancePlots,
    colourbar_image,
    driver_colours,
    driver_labels,
    magnitude_colours,
    metrics_markdown,
)
from tandem.webui.panels import PageTitle
from tandem.webui.scene import (
    Z_TRAJECTORY,
    ChairLayer,
    MapLayer,
    ParticlesLayer,
    PolylineLayer,
    ScanLayer,
    map_bounds,
    set_top_down_view,
)

ALL_LAPS = "all laps"
DENSITY_MODES = ("human", "model", "both", "none")
TRAJECTORY_COLORMAP = "viridis"
TRAJECTORY_COLOURINGS = ("‖HIP2‖", "who drives")
HUMAN_COLORMAP, MODEL_COLORMAP = "Reds", "Blues"


# ------------------------------------------------------------------------------------------
# Loading
# ------------------------------------------------------------------------------------------
def session_grid(info: SessionInfo, session_path: str | Path) -> OccupancyGrid:
    """The map a session was driven on: its ROS map (relative paths tried from the log's folder too)
    or its built-in / YAML world rasterised exactly as the simulator did."""
    if info.map_yaml:
        candidates = [Path(info.map_yaml), Path(session_path).parent / info.map_yaml]
        for path in candidates:
            if path.is_file():
                return load_map(path)
        raise InputError(f"{session_path}: its map {info.map_yaml} is not found")
    if not info.world:
        raise InputError(f"{session_path}: the session names neither a world nor a map")
    return load_setting(SessionConfig(world=info.world, track=info.track)).grid


def model_predictions(log: SessionLog, model_path: str | Path) -> np.ndarray:
    """The model's assistance at every haptics sample, replayed as ``tandem metrics --model`` does."""
    from tandem.chair_runtime.policy import load_model
    from tandem.chair_runtime.policy.replay import replay_features

    policy = load_model(model_path)
    return np.asarray(policy.predict(replay_features(log, policy.feature_options)), dtype=float)


def _interp_poses(t: np.ndarray, tp: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Poses at times ``t`` by linear interpolation of x, y and the unwrapped yaw."""
    yaw = np.unwrap(poses[:, 2])
    out = np.column_stack([np.interp(t, tp, poses[:, 0]), np.interp(t, tp, poses[:, 1]), np.interp(t, tp, yaw)])
    out[:, 2] = np.arctan2(np.sin(out[:, 2]), np.cos(out[:, 2]))
    return out


def _held_index(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For each t, the index of the newest event at or before it (−1 before the first)."""
    return np.searchsorted(times, t, side="right") - 1


def _to_map(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.column_stack([pose[0] + c * points[:, 0] - s * points[:, 1],
                            pose[1] + s * points[:, 0] + c * points[:, 1]])


class _ScanPointsInMap(Sequence):
    """Scan returns in the map frame, computed when the slider shows them (opening stays fast)."""

    def __init__(self, scans: Sequence[LaserScan], order: np.ndarray, poses: np.ndarray) -> None:
        self._scans, self._order, self._poses = scans, order, poses

    def __len__(self) -> int:
        return len(self._order)

    def __getitem__(self, j):  # type: ignore[override]
        if isinstance(j, slice):
            return [self[i] for i in range(*j.indices(len(self)))]
        j = range(len(self))[j]
        return _to_map(self._scans[int(self._order[j])].points(), self._poses[j])


@dataclass(frozen=True)
class Selection:
    """One lap (or the whole session): its label, sample range and densities."""

    label: str
    lap: int | None
    window: tuple[float, float]
    samples: slice
    human_density: np.ndarray
    model_density: np.ndarray | None


@dataclass(eq=False)
class ReviewData:
    """Per-sample arrays of a session, precomputed so the page only indexes them."""

    path: Path
    info: SessionInfo
    grid: OccupancyGrid
    t: np.ndarray  # (n,) haptics clock
    pose: np.ndarray  # (n, 3) chair pose at t
    hip1: np.ndarray
    hip2: np.ndarray
    drivers: np.ndarray  # (n,) who drove HIP2 (``plots.driver_labels``)
    predicted: np.ndarray | None
    laps: list[LapEvent]
    metrics: list[LapMetrics]
    selections: dict[str, Selection]
    scan_index: np.ndarray  # (n,) into scan_points, −1 before the first scan
    scan_points: Sequence[np.ndarray]
    particle_index: np.ndarray
    particles: list[np.ndarray]
    camera_index: np.ndarray
    camera_jpegs: list[bytes]
    density_vmax: float
    magnitude_vmax: float
    geometry: DensityGeometry

    @classmethod
    def from_log(cls, log: SessionLog, grid: OccupancyGrid, *, predictions: np.ndarray | None = None,
                 bin_m: float | None = None) -> ReviewData:
        h, c = log.haptics, log.chair
        if not h or "pose" not in c or len(c["t"]) < 2:
            raise InputError(f"{log.path}: too few haptics or chair samples to review")
        t = np.asarray(h["t"], dtype=float)
        pose = _interp_poses(t, np.asarray(c["t"], float), np.asarray(c["pose"], float))
        hip2 = np.asarray(h["hip2"], float)
        if predictions is not None and np.shape(predictions) != hip2.shape:
            raise InputError(f"{log.path}: model predictions have shape {np.shape(predictions)}, need {hip2.shape}")

        order = np.argsort(log.scan_times, kind="stable")
        scan_t = log.scan_times[order]
        scan_pose = _interp_poses(scan_t, t, pose) if len(order) else np.zeros((0, 3))
        scan_points = _ScanPointsInMap(log.scans, order, scan_pose)
        particles = sorted(log.particles, key=lambda item: item[0])
        camera = sorted(log.camera, key=lambda item: item[0])

        # Bins of two map cells: the density then overhangs the map by at most one cell.
        geometry = DensityGeometry.from_grid(grid, bin_m if bin_m is not None else 2 * grid.resolution)
        human_w = np.linalg.norm(hip2, axis=1)
        model_w = np.linalg.norm(np.nan_to_num(predictions), axis=1) if predictions is not None else None
        laps = sorted(log.laps, key=lambda ev: ev.t)
        windows = {ALL_LAPS: (None, (float(t[0]), float(t[-1])))}
        windows.update({f"lap {ev.lap} ({ev.track})": (ev.lap, (ev.start_t, ev.t)) for ev in laps})
        selections: dict[str, Selection] = {}
        for label, (lap, window) in windows.items():
            m = window_mask(t, window)
            idx = np.flatnonzero(m)
            dens = lambda w: assistance_density(pose[m], w[m], geometry, normalise="none")  # noqa: E731
            selections[label] = Selection(
                label=label, lap=lap, window=window, samples=slice(int(idx[0]), int(idx[-1]) + 1),
                human_density=dens(human_w), model_density=dens(model_w) if model_w is not None else None,
            )
        peaks = [float(s.human_density.max()) for s in selections.values()]
        peaks += [float(s.model_density.max()) for s in selections.values() if s.model_density is not None]
        return cls(
            path=log.path, info=log.info, grid=grid, t=t, pose=pose, hip1=np.asarray(h["hip1"], float), hip2=hip2,
            drivers=driver_labels(log.info.assist.value, np.asarray(h.get("limit_scale", np.ones(t.size)), float),
                                  h.get("hip2_source")),
            predicted=predictions, laps=laps, metrics=session_metrics(log, predictions) if laps else [],
            selections=selections,
            scan_index=_held_index(scan_t, t), scan_points=scan_points,
            particle_index=_held_index(np.array([p[0] for p in particles]), t), particles=[p[1] for p in particles],
            camera_index=_held_index(np.array([f[0] for f in camera]), t), camera_jpegs=[f[1] for f in camera],
            density_vmax=max(peaks), magnitude_vmax=max(float(np.ceil(human_w.max() * 10) / 10), 0.1),
            geometry=geometry,
        )

    @classmethod
    def load(cls, path: str | Path, *, model: str | Path | None = None) -> ReviewData:
        log = read_session(path, with_camera=True, lazy_scans=True)
        predictions = model_predictions(log, model) if model is not None else None
        return cls.from_log(log, session_grid(log.info, path), predictions=predictions)

    def index_at(self, t: float) -> int:
        """The sample shown at time t: the newest one at or before it."""
        return int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 1))


# ------------------------------------------------------------------------------------------
# Questionnaire panel (review and live console)
# ------------------------------------------------------------------------------------------
_UNANSWERED = "–"
_RATINGS = tuple(f"{v} · {LIKERT_ANCHORS[v]}" if v in LIKERT_ANCHORS else str(v)
                 for v in range(LIKERT_MIN, LIKERT_MAX + 1))


class QuestionnairePanel:
    """The paper's statements as dropdowns that start unanswered, so nothing is stored that the
    participant did not choose. Saving needs every statement rated."""

    def __init__(self, gui: viser.GuiApi, session_path: str | Path, *, subject: int, force: bool = False,
                 on_saved: Callable[[QuestionnaireAnswers], None] | None = None) -> None:
        self.session_path, self.subject, self.force, self.on_saved = Path(session_path), subject, force, on_saved
        gui.add_markdown(f"Rate each statement from {LIKERT_MIN} (totally disagree) to {LIKERT_MAX} (totally agree).")
        self.inputs = {
            s.key: gui.add_dropdown(s.label, (_UNANSWERED, *_RATINGS), initial_value=_UNANSWERED, hint=s.text)
            for s in STATEMENTS
        }
        self.comment = gui.add_text("Comment", initial_value="")
        self.submit = gui.add_button("Save answers", icon=viser.Icon.DEVICE_FLOPPY)
        self.status = gui.add_markdown("")
        self.submit.on_click(lambda _: self.save())

    def ratings(self) -> dict[str, int]:
        """The statements rated so far (unanswered ones left out)."""
        return {k: int(h.value.split(" ")[0]) for k, h in self.inputs.items() if h.value != _UNANSWERED}

    def save(self) -> QuestionnaireAnswers | None:
        ratings = self.ratings()
        missing = [s.label for s in STATEMENTS if s.key not in ratings]
        if missing:
            self.status.content = f"**Not saved:** {len(missing)} statements unanswered ({', '.join(missing)})."
            return None
        try:
            answers = make_answers(self.session_path, subject=self.subject, answers=ratings,
                                   comment=self.comment.value.strip())
            path = save_answers(answers, self.session_path, force=self.force)
        except InputError as exc:
            self.status.content = f"**Not saved:** {exc}"
            return None
        self.status.content = f"Saved to `{path.name}`."
        self.submit.disabled = True
        if self.on_saved is not None:
            self.on_saved(answers)
        return answers


def add_questionnaire_panel(server: viser.ViserServer, session_path: str | Path, *, subject: int,
                            force: bool = False) -> QuestionnairePanel:
    """For the live console: a "Questionnaire" folder that stores the answers beside the session."""
    with server.gui.add_folder("Questionnaire"):
        return QuestionnairePanel(server.gui, session_path, subject=subject, force=force)


# ------------------------------------------------------------------------------------------
# The page
# ------------------------------------------------------------------------------------------
class ReviewApp:
    """The review page on a viser server: scene layers, playback, densities, plots and tables."""

    def __init__(self, server: viser.ViserServer, data: ReviewData) -> None:
        self.server, self.data = server, data
        d = data
        self.map = MapLayer(server, d.grid)
        has_model = d.predicted is not None
        self.trajectory = PolylineLayer(server, "/trajectory", z=Z_TRAJECTORY, thickness=0.06)
        self.scan = ScanLayer(server)
        self.particles = ParticlesLayer(server) if d.particles else None
        self.chair = ChairLayer(server)
        self._shown = {"scan": -2, "particles": -2, "camera": -2}

        gui = server.gui
        info = d.info
        self.title = PageTitle(server, f"Tandem review · {d.path.name}")
        gui.add_markdown(f"## Review: `{d.path.name}`\nsubject {info.subject} · assist **{info.assist.value}** · "
                         f"feedback **{info.feedback.value}** · {info.world or info.map_yaml} · "
                         f"{len(d.laps)} laps" + (f" · model `{Path(info.model).name}`" if info.model else ""))
        with gui.add_folder("Playback"):
            self.lap = gui.add_dropdown("Lap", tuple(d.selections), initial_value=ALL_LAPS)
            sel = d.selections[ALL_LAPS]
            self.slider = gui.add_slider("Time [s]", min=sel.window[0], max=sel.window[1], step=0.05,
                                         initial_value=sel.window[0])
            self.status = gui.add_markdown("")
            self.camera = (gui.add_image(self._camera_frame(0), label="front camera", format="jpeg")
                           if d.camera_jpegs else None)
        with gui.add_folder("Assistance"):
            modes = DENSITY_MODES if has_model else ("human", "none")
            self.density = gui.add_dropdown("Density", modes, initial_value="both" if has_model else "human",
                                            hint="magnitude-weighted assistance density: human HIP2 (red), "
                                                 "model estimate (blue)")
            self.colour_by = gui.add_dropdown("Trajectory colour", TRAJECTORY_COLOURINGS, initial_value="‖HIP2‖",
                                              hint="‖HIP2‖ on the scale below, or who drove HIP2: "
                                                   + ", ".join(f"{k} ({DRIVER_COLOUR_NAMES[v]})"
                                                               for k, v in DRIVER_COLOURS.items()))
            gui.add_image(colourbar_image(vmax=d.magnitude_vmax, colormap=TRAJECTORY_COLORMAP,
                                          label="trajectory colour: ‖HIP2‖"), label="scale", format="png")
            self.drivers = gui.add_markdown("")
            self.plots = AssistancePlots(gui, has_model=has_model)
        with gui.add_folder("Metrics"):
            self.table = gui.add_markdown("")
        with gui.add_folder("Questionnaire", expand_by_default=False):
            answers = load_answers(d.path)
            self.answers = gui.add_markdown(answers_markdown(answers) if answers else "")
            self.questionnaire = None
            if answers is None:
                self.questionnaire = QuestionnairePanel(gui, d.path, subject=info.subject,
                                                        on_saved=self._answers_saved)

        self.lap.on_update(lambda _: self.select(self.lap.value))
        self.slider.on_update(lambda _: self.show_time(self.slider.value))
        self.density.on_update(lambda _: self.set_density(self.density.value))
        self.colour_by.on_update(lambda _: self.select(self.lap.value))

        @server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            set_top_down_view(server, map_bounds(d.grid), client)

        self.select(ALL_LAPS)
        self.set_density(self.density.value)

    def scene_nodes(self) -> set[str]:
        """Names of the scene nodes the page has drawn: map and heatmaps, trajectory, scan,
        particles (when the session has them) and chair."""
        layers = (self.map, self.trajectory, self.scan, self.particles, self.chair)
        return set().union(*(layer.nodes() for layer in layers if layer is not None))

    # -- callbacks ----------------------------------------------------------------------------
    def select(self, label: str) -> None:
        """Show one lap (or all): its trajectory, densities, plots and slider range."""
        d = self.data
        sel = d.selections[label]
        s = sel.samples
        if self.colour_by.value == "who drives":
            colours = driver_colours(d.drivers[s][:-1])
        else:
            mags = np.linalg.norm(d.hip2[s], axis=1)
            colours = magnitude_colours(mags[:-1], vmax=d.magnitude_vmax, colormap=TRAJECTORY_COLORMAP)
        self.trajectory.update(d.pose[s, :2], colors=colours)
        shares = {k: float(np.mean(d.drivers[s] == k)) for k in DRIVER_COLOURS if np.any(d.drivers[s] == k)}
        self.drivers.content = "who drove HIP2: " + " · ".join(f"{k} {v:.0%}" for k, v in shares.items())
        self.map.set_heatmap("human", density_rgba(sel.human_density, colormap=HUMAN_COLORMAP,
                                                   vmax=d.density_vmax, alpha_max=0.75))
        if sel.model_density is not None:
            self.map.set_heatmap("model", density_rgba(sel.model_density, colormap=MODEL_COLORMAP,
                                                       vmax=d.density_vmax, alpha_max=0.6))
        self.set_density(self.density.value if hasattr(self, "density") else "human")
        self.plots.update(d.t[s], d.hip2[s], d.predicted[s] if d.predicted is not None else None)
        self.table.content = metrics_markdown(d.metrics, selected=sel.lap)
        self.selected = sel
        lo, hi = sel.window
        self.slider.min, self.slider.max = lo, hi
        self.slider.value = lo
        self.show_time(lo)

    def set_density(self, mode: str) -> None:
        for key, handle in self.map.heatmaps.items():
            handle.visible = mode == "both" or mode == key

    def show_time(self, t: float) -> None:
        self.show_sample(self.data.index_at(t))

    def show_sample(self, i: int) -> None:
        """Pose the chair and show the scan, particles and camera frame current at sample i."""
        d = self.data
        self.chair.update(d.pose[i])
        j = int(d.scan_index[i])
        if j != self._shown["scan"]:
            self.scan.cloud.visible = j >= 0  # before the first scan: nothing (not a parked placeholder)
            if j >= 0:
                self.scan.update(d.scan_points[j])
            self._shown["scan"] = j
        if self.particles is not None:
            j = int(d.particle_index[i])
            if j != self._shown["particles"]:
                self.particles.update(d.particles[j] if j >= 0 else np.zeros((0, 3)))
                self._shown["particles"] = j
        if self.camera is not None:
            j = int(d.camera_index[i])
            if j != self._shown["camera"]:
                self.camera.image = self._camera_frame(j)
                self._shown["camera"] = j
        model = f" · model ({d.predicted[i, 0]:+.2f}, {d.predicted[i, 1]:+.2f})" if d.predicted is not None else ""
        self.status.content = (f"t = {d.t[i]:.2f} s · HIP1 ({d.hip1[i, 0]:+.2f}, {d.hip1[i, 1]:+.2f}) · "
                               f"HIP2 ({d.hip2[i, 0]:+.2f}, {d.hip2[i, 1]:+.2f}){model}")
        self.index = i

    def _camera_frame(self, j: int) -> np.ndarray:
        return _decode_jpeg(self.data.camera_jpegs[j]) if j >= 0 else np.zeros((240, 320, 3), np.uint8)

    def _answers_saved(self, answers: QuestionnaireAnswers) -> None:
        self.answers.content = answers_markdown(answers)


@lru_cache(maxsize=64)
def _decode_jpeg(jpeg: bytes) -> np.ndarray:
    import cv2

    frame = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(frame[:, :, ::-1])


def open_review(session: str | Path, *, model: str | Path | None = None, host: str = "127.0.0.1",
                port: int = 8080, verbose: bool = False) -> ReviewApp:
    """Load a session and build its review page on a new viser server (the caller stops it)."""
    data = ReviewData.load(session, model=model)
    server = viser.ViserServer(host=host, port=port, label="Tandem review", verbose=verbose)
    try:
        return ReviewApp(server, data)
    except BaseException:
        server.stop()
        raise


def export_html(app: ReviewApp, out: str | Path) -> Path:
    """Write the 3-D scene (map, densities, trajectory, chair) as one self-contained HTML file.

    viser's ``as_html`` serialises the scene only; the GUI panels are not part of it (SPEC §7).
    """
    out = make_parent(out)
    try:
        out.write_text(app.server.scene.as_html())
    except OSError as exc:
        raise InputError(f"{out}: cannot write ({exc.strerror or exc})") from None
    return out


def serve_forever(app: ReviewApp) -> None:
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.server.stop()


__all__ = [
    "ALL_LAPS", "DENSITY_MODES", "QuestionnairePanel", "ReviewApp", "ReviewData", "Selection",
    "add_questionnaire_panel", "export_html", "model_predictions", "open_review", "serve_forever", "session_grid",
]
