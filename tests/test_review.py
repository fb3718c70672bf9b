"""The review page built from a recorded session: layers, slider, laps, densities, exports."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import pytest
import viser
import zstandard

from tandem.analysis.density import assistance_density
from tandem.analysis.metrics import session_metrics
from tandem.analysis.questionnaire import load_answers
from tandem.chair_runtime.policy import AssistancePolicy, FeatureOptions, GPPolicy
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.console.cli import main
from tandem.webui.plots import magnitude_colours, metrics_markdown
from tandem.webui.review_app import ALL_LAPS, ReviewApp, ReviewData, session_grid
from tandem.webui.scene import occupancy_image


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("review") / "s1.mcap"
    run_session(SessionConfig(laps=1, max_lap_time_s=90.0), out=path)
    return path


def _with_camera(log):
    """Camera frames at 15 fps, each a flat grey of its index, without the (slow) renderer."""
    import cv2

    t = np.arange(0.0, log.haptics["t"][-1], 1.0 / 15.0)
    log.camera = [(float(ti), cv2.imencode(".jpg", np.full((240, 320, 3), i % 250, np.uint8))[1].tobytes())
                  for i, ti in enumerate(t)]
    return log


@pytest.fixture(scope="module")
def data(session: Path) -> ReviewData:
    """With a model's estimate: a GP fitted to this session's own replayed features."""
    log = _with_camera(read_session(session))
    F = replay_features(log, FeatureOptions())
    keep = np.isfinite(F).all(axis=1)
    policy = AssistancePolicy.fit(F[keep][::4], log.haptics["hip2"][keep][::4], feature_options=FeatureOptions(),
                                  gp=GPPolicy(optimize=False, length_scale=3.0))
    return ReviewData.from_log(log, session_grid(log.info, session), predictions=policy.predict(F))


@pytest.fixture()
def app(data: ReviewData):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield ReviewApp(server, data)
    finally:
        server.stop()


def test_data_lines_up_with_the_log(session: Path, data: ReviewData) -> None:
    log = _with_camera(read_session(session))
    assert data.t.shape == (len(log.haptics["t"]),) and data.pose.shape == (data.t.size, 3)
    np.testing.assert_allclose(data.pose, log.chair["pose"], atol=1e-9)  # same 20 Hz ticks
    # Newest scan at or before each sample, −1 before the first.
    stamps = np.array([s.stamp for s in sorted(log.scans, key=lambda s: s.stamp)])
    k = data.t.size // 2
    j = data.scan_index[k]
    assert stamps[j] <= data.t[k] < stamps[j + 1]
    assert (data.scan_index[data.t < stamps[0]] == -1).all()
    cam_t = np.array([t for t, _ in sorted(log.camera, key=lambda f: f[0])])
    c = data.camera_index[k]
    assert len(data.camera_jpegs) == cam_t.size > 0 and cam_t[c] <= data.t[k] < cam_t[c + 1]
    # The scan in the map frame ends on walls or obstacles: the grid is occupied near its points.
    pts = data.scan_points[j]
    assert np.median(data.grid.distance_at(pts)) < 0.1
    # Lap selection windows and densities.
    (event,) = log.laps
    sel = data.selections[f"lap 1 ({event.track})"]
    assert sel.window == (event.start_t, event.t)
    m = (data.t >= event.start_t) & (data.t <= event.t)
    np.testing.assert_allclose(sel.human_density, assistance_density(
        data.pose[m], np.linalg.norm(data.hip2[m], axis=1), data.geometry, normalise="none"))
    assert sel.model_density is not None and sel.model_density.sum() > 0
    assert data.density_vmax == pytest.approx(max(
        s.human_density.max() if s.model_density is None else max(s.human_density.max(), s.model_density.max())
        for s in data.selections.values()))
    assert data.metrics == session_metrics(log, data.predicted)


def test_page_shows_map_trajectory_and_densities(app: ReviewApp, data: ReviewData) -> None:
    # Image rows in the grid's order (row 0 = the map's bottom): viser lays rows toward +y.
    img, cells, occupied = occupancy_image(data.grid, upsample=1), data.grid.cells, data.grid.occupied_threshold
    assert (img[cells >= occupied] == 30).all() and (img[(cells >= 0) & (cells < occupied)] == 254).all()
    seg = app.trajectory.handle.points
    assert seg.shape == (data.t.size - 1, 2, 3)
    np.testing.assert_allclose(seg[:, 0, :2], data.pose[:-1, :2], atol=1e-5)
    colours = app.trajectory.handle.colors
    expected = magnitude_colours(np.linalg.norm(data.hip2[:-1], axis=1), vmax=data.magnitude_vmax)
    np.testing.assert_array_equal(colours[:, 0], expected)
    assert set(app.map.heatmaps) == {"human", "model"}
    assert {"/map/occupancy", "/map/heatmap_human", "/map/heatmap_model", "/trajectory", "/scan", "/chair",
            "/chair/body"} <= app.scene_nodes()
    assert app.density.options == ("human", "model", "both", "none") and app.density.value == "both"
    for mode, visible in (("human", (True, False)), ("model", (False, True)), ("none", (False, False))):
        app.set_density(mode)
        assert (app.map.heatmaps["human"].visible, app.map.heatmaps["model"].visible) == visible
    assert "RMSE lin" in app.table.content and "| 1 |" in app.table.content


def test_the_trajectory_can_be_coloured_by_who_drove_hip2(app: ReviewApp, data: ReviewData) -> None:
    from tandem.webui.plots import DRIVER_COLOURS, driver_colours, driver_labels

    assert (data.drivers == "human assistant").all()  # a human-assisted session without the layer
    app.colour_by.value = "who drives"
    app.select(ALL_LAPS)
    red = np.array([0xd6, 0x27, 0x28], np.uint8)
    assert (app.trajectory.handle.colors[:, 0] == red).all()
    assert "human assistant 100%" in app.drivers.content
    # the layer's ticks, whatever the mode, are its own colour
    labels = driver_labels("learned", np.array([1.0, 0.4, 1.0, 0.0]))
    assert list(labels) == ["learned policy", "safety layer limiting", "learned policy", "safety layer limiting"]
    assert len({tuple(c) for c in driver_colours(np.array(list(DRIVER_COLOURS), dtype=object))}) == len(DRIVER_COLOURS)
    # a log that keeps who drove each tick is coloured by it: the supervised policy, her take-over
    labels = driver_labels("learned", np.array([1.0, 1.0, 0.5, 1.0]),
                           np.array(["supervised", "taken_over", "taken_over", ""]))
    assert list(labels) == ["learned under supervision", "assistant took over", "safety layer limiting",
                            "learned policy"]
    assert list(driver_labels("human", np.ones(2), np.array(["assistant", "nobody"]))) == ["human assistant",
                                                                                        "user only"]


def test_slider_moves_the_chair_scan_and_camera(app: ReviewApp, data: ReviewData) -> None:
    k = 2 * data.t.size // 3
    app.slider.value = float(data.t[k])
    app.show_time(app.slider.value)  # what the slider's callback runs
    assert app.index == k
    np.testing.assert_allclose(app.chair.frame.position, (*data.pose[k, :2], 0.0), atol=1e-6)
    yaw = data.pose[k, 2]
    np.testing.assert_allclose(app.chair.frame.wxyz, (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)), atol=1e-6)
    # viser keeps point clouds in float16
    np.testing.assert_allclose(app.scan.cloud.points[:, :2], data.scan_points[data.scan_index[k]], rtol=1e-3, atol=1e-6)
    c = data.camera_index[k]
    assert app.camera is not None and app.camera.image.shape == (240, 320, 3)
    assert abs(float(app.camera.image.mean()) - c % 250) < 2  # the frame current at t, decoded
    assert f"t = {data.t[k]:.2f} s" in app.status.content
    # Between samples the newest one at or before t is shown.
    app.show_time(float(data.t[k]) + 0.01)
    assert app.index == k


def test_lap_selection_narrows_slider_trajectory_plots_and_table(app: ReviewApp, data: ReviewData) -> None:
    label = next(k for k in data.selections if k != ALL_LAPS)
    sel = data.selections[label]
    app.lap.value = label
    app.select(label)  # what the dropdown's callback runs
    n = sel.samples.stop - sel.samples.start
    assert (app.slider.min, app.slider.max, app.slider.value) == (*sel.window, sel.window[0])
    assert app.trajectory.handle.points.shape[0] == n - 1
    for axis, handle in enumerate(app.plots.handles):
        t, human, model = handle.data
        assert t.size == n and t[0] == 0.0
        np.testing.assert_allclose(human, data.hip2[sel.samples, axis])
        np.testing.assert_allclose(model, data.predicted[sel.samples, axis])
    assert app.table.content == metrics_markdown(data.metrics, selected=1) and "**1**" in app.table.content
    app.select(ALL_LAPS)
    assert app.trajectory.handle.points.shape[0] == data.t.size - 1


def test_questionnaire_in_review(session: Path, data: ReviewData, tmp_path: Path) -> None:
    """No answers: a form that refuses to save until every statement is rated, then stores them."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        copy = tmp_path / "s1.mcap"
        copy.write_bytes(session.read_bytes())
        app = ReviewApp(server, ReviewData(**{**data.__dict__, "path": copy}))
        panel = app.questionnaire
        assert panel is not None and app.answers.content == ""
        assert panel.save() is None and load_answers(copy) is None and "15 statements unanswered" in panel.status.content
        for i, handle in enumerate(panel.inputs.values()):
            handle.value = handle.options[1 + i % 7]
        saved = panel.save()
        assert saved is not None and load_answers(copy) == saved
        assert saved.answers["mental_demand"] == 1 and saved.answers["frustration"] == 6
        assert "| Mental demand (NASA-TLX) | 1 |" in app.answers.content
    finally:
        server.stop()
    # With answers stored, the review shows them and offers no form.
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        app = ReviewApp(server, ReviewData(**{**data.__dict__, "path": copy}))
        assert app.questionnaire is None and "| Frustration level (NASA-TLX) | 6 |" in app.answers.content
    finally:
        server.stop()


def test_export_html_holds_the_scene(session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scene.html"
    assert main(["review", str(session), "--export-html", str(out), "--port", "0"]) == 0
    html = out.read_text()
    match = re.search(r'window.__VISER_EMBED_DATA__="([^"]+)"', html)
    assert html.startswith("<!doctype html>") and match
    payload = base64.b64decode(match.group(1))  # viser: 8-byte length, then a zstd frame of msgpack messages
    scene = zstandard.ZstdDecompressor().decompress(payload[8:], max_output_size=int.from_bytes(payload[:8], "little"))
    for name in (b"/map/occupancy", b"/map/heatmap_human", b"/trajectory", b"/chair"):
        assert name in scene
    assert "wrote" in capsys.readouterr().out


def test_bad_session_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not an mcap file")
    assert main(["review", str(junk), "--no-serve"]) == 2
    err = capsys.readouterr().err
    assert "junk.mcap" in err and err.count("\n") == 1
