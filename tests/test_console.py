"""The console against a running chair runtime, in-process over Zenoh on loopback."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
from websockets.sync.client import connect

from tandem.analysis.density import DensityGeometry, assistance_density
from tandem.chair_runtime.protocol import ChairState, LapEvent
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.transport import TransportConfig, free_tcp_port
from tandem.console.benchmarks.runtime import joystick_latency, zenoh_put_latency
from tandem.map_tools.grid import OccupancyGrid
from tests.helpers import launch_chromium, needs_chromium
from tandem.webui.console_app import ConsoleApp
from tandem.webui.panels import CommandHistory, LiveDensity, Level, driver_text, hip_from_pad, laps_markdown, pad_from_hip

CHAIR = f"con-{os.getpid()}"  # unique: other test runs on this machine use their own chairs
ARTIFACT = Path(__file__).resolve().parents[1] / "artifacts" / "screenshots" / "console.png"


def _until(done: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if done():
            return True
        time.sleep(0.02)
    return done()


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ChairRuntime, ConsoleApp]]:
    zport, wport = free_tcp_port(), free_tcp_port()
    config = RuntimeConfig(session=SessionConfig(laps=1000), camera=True, localise=False,
                           recordings_dir=tmp_path_factory.mktemp("rec"))
    with ChairRuntime(config, TransportConfig.loopback(CHAIR, listen_port=zport)) as chair, \
            ConsoleApp(TransportConfig.loopback(CHAIR, connect_port=zport), port=wport, sender="ot1",
                       connect_timeout_s=10.0) as app:
        yield chair, app


def test_pad_axes_map_to_linear_and_angular() -> None:
    np.testing.assert_allclose(hip_from_pad(np.array([0.0, 0.5]), 1.0), [0.5, 0.0])  # up: forward
    np.testing.assert_allclose(hip_from_pad(np.array([-0.4, 0.0]), 2.0), [0.0, 0.2])  # left: turn left
    np.testing.assert_allclose(hip_from_pad(np.array([3.0, -3.0]), 1.0), [-1.0, -1.0])  # clipped


def test_a_connected_client_gets_the_map_chair_and_scan(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    chair, app = system
    np.testing.assert_array_equal(app.grid.cells, chair.grid.cells)
    assert _until(lambda: app.state.count > 5 and app.scan.count > 1 and app.camera.count > 1, 10.0), (
        app.state.count, app.scan.count, app.camera.count, chair.last_loop_error)
    assert _until(lambda: "/trajectory" in app.scene_nodes())  # drawn from the states
    with connect(f"ws://127.0.0.1:{app.port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5.0) as ws:
        first = ws.recv(timeout=5.0)  # the scene and GUI state are streamed on connect
        assert isinstance(first, bytes) and len(first) > 1000  # the map image travels in it
        nodes = app.scene_nodes()
        assert {"/map/occupancy", "/chair", "/chair/body", "/scan", "/trajectory", "/joystick/pad"} <= nodes
    assert app.camera.get().jpeg[:2] == b"\xff\xd8"
    pose = np.asarray(app.state.get().pose)
    np.testing.assert_allclose(app.chair.frame.position[:2], pose[:2], atol=1.0)  # drawn where the chair is
    assert len(app.scan_layer.cloud.points) > 10
    assert app.status_panel.view.row("mode")[0] == "assist human · feedback haptic"
    assert "assist human · feedback haptic" in app.status_panel.content


def test_the_joystick_drives_hip2_until_released(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    chair, app = system
    assert "ot1 took over" in app.take_over()
    app.pad.move(np.array([0.7, -0.4]))
    assert _until(lambda: chair.safety.controller == "ot1" and not chair.health().assistant_released)
    assert _until(lambda: np.allclose(chair.remote_hip, [0.7, -0.4]))
    assert _until(lambda: app.state.get().health.controller == "ot1")
    sent = app.inputs_sent
    app.pad.release()
    np.testing.assert_array_equal(app.pad.controls.position, [0.0, 0.0, 0.0])  # springs back
    released = [e for e in list(chair.events) if e.kind == "assistant_released"]
    assert _until(lambda: len([e for e in list(chair.events) if e.kind == "assistant_released"]) > len(released))
    assert app.inputs_sent - sent <= 2  # stopped publishing on release
    assert _until(lambda: "released" in app.status_panel.view.driver)


def _state(t: float, hip1=(0.0, 0.0), hip2=(0.0, 0.0), nip=(0.0, 0.0)) -> ChairState:
    z = [0.0, 0.0]
    return ChairState(t=t, seq=0, pose=[0.0, 0.0, 0.0], pose_cov=[0.0] * 9, hip1=list(hip1), hip2=list(hip2),
                      nip=list(nip), f_h1n=z, f_h2n=z, f_on=z, f_d1=z, f_d2=z, command=z, velocity=z,
                      assist="human", feedback="haptic")


def test_the_driver_says_who_drives_hip2_and_the_safety_layer_what_it_does() -> None:
    from tandem.chair_runtime.protocol import ChairHealth
    from tandem.webui.panels import safety_layer_status

    def state_of(source: str, *, released=False, controller="", layer=False, scale=1.0) -> ChairState:
        health = ChairHealth(assistant_released=released, controller=controller)
        return _state(0.0).model_copy(update=dict(hip2_source=source, safety_layer=layer, limit_scale=scale,
                                                  health=health))

    def who(source: str, me=False, **kw) -> str:
        return driver_text(state_of(source, **kw), controller_is_me=me)

    assert who("nobody") == "user only" and safety_layer_status(state_of("nobody")) == ("off", Level.INFO)
    assert who("policy") == "learned policy"
    assert safety_layer_status(state_of("policy", layer=True)) == ("on, clear", Level.OK)
    assert who("remote", controller="ot1", me=True) == "human assistant ot1 (you)"
    assert who("remote", controller="ot1", released=True) == "user only (human assistant ot1 released)"
    assert safety_layer_status(state_of("policy", layer=True, scale=0.45)) == ("LIMITING: 45% of the command", Level.WARN)
    assert who("assistant") == "simulated assistant"
    # learning from interventions: who watches the policy, and who took HIP2 from it
    assert who("supervised", controller="ot1", me=True) == "learned under supervision by ot1 (you)"
    assert who("taken_over", controller="ot1") == "assistant took over: ot1"
    assert who("supervised", controller="ot1", released=True) == "learned under supervision by ot1"


def test_the_status_block_puts_the_driver_first_and_makes_warnings_stand_out() -> None:
    from tandem.chair_runtime.protocol import ChairHealth
    from tandem.webui.panels import status_html, status_view
    from tandem.webui.plots import HUMAN_COLOUR, USER_COLOUR

    calm = _state(3.0).model_copy(update=dict(hip2_source="remote", health=ChairHealth(controller="ot1")))
    view = status_view(calm, connected=True, rejected=0, state_rate_hz=20.0, controller_is_me=True)
    assert view.driver == "human assistant ot1 (you)" and view.driver_colour == HUMAN_COLOUR
    assert view.warnings == ()
    assert view.row("link") == ("live · state 20 Hz · t = 3.0 s", Level.OK)
    assert view.row("E-stop") == ("off", Level.OK) and view.row("mode")[0] == "assist human · feedback haptic"
    page = status_html(view)
    assert page.index("HIP2 DRIVEN BY") < page.index("human assistant ot1 (you)") < page.index("link")
    assert "⚠" not in page
    trouble = calm.model_copy(update=dict(health=ChairHealth(
        estop=True, reason="assistant ot1 input stale (600 ms > 150 ms)", assistant_released=True, controller="ot1",
        localisation="lost", beams_explained=0.1, counters={"rejected_payload": 3})))
    view = status_view(trouble, connected=True, rejected=2, state_rate_hz=9.0, controller_is_me=True)
    assert view.driver_colour == USER_COLOUR  # released: the user drives alone
    assert view.warnings[:2] == ("E-stop: ENGAGED", "pose: ⚠ LOST: do not trust the pose · 10% of beams on the map "
                                 "· spread 0.00 m")
    assert {"link: slow: 9 Hz · state 9 Hz · t = 3.0 s", "watchdog: assistant ot1 input stale (600 ms > 150 ms)",
            "messages: rejected at the chair 3, here 2"} <= set(view.warnings)
    page = status_html(view)
    assert page.index("⚠ E-stop: ENGAGED") < page.index("<table")  # the banners come before the rows
    # the counts only grow: the warning is for messages refused lately
    quiet_since = status_view(trouble, connected=True, rejected=2, state_rate_hz=20.0, controller_is_me=True,
                              rejecting=False)
    assert quiet_since.row("messages") == ("rejected at the chair 3, here 2", Level.OK)
    gone = status_view(None, connected=False, rejected=0, state_rate_hz=0.0, controller_is_me=False)
    assert gone.driver == "chair not connected" and gone.warnings == ("link: NO LINK to the chair",)


def test_the_localisation_row_says_how_far_to_trust_the_pose() -> None:
    from tandem.chair_runtime.protocol import ChairHealth
    from tandem.webui.panels import localisation_status

    def row(health: str, explained: float = 0.9, cov: float = 0.01, twins: int = 0) -> tuple[str, Level]:
        state = _state(0.0).model_copy(update=dict(
            pose_cov=[cov, 0, 0, 0, cov, 0, 0, 0, 0.001],
            health=ChairHealth(localisation=health, beams_explained=explained, twins=twins)))
        return localisation_status(state)

    assert row("none") == ("ground truth (no localiser)", Level.INFO)
    assert row("converged") == ("AMCL converged · 90% of beams on the map · spread 0.14 m", Level.OK)
    assert row("uncertain")[1] is Level.WARN and row("uncertain")[0].startswith("AMCL uncertain ·")
    assert row("uncertain", twins=1)[0].startswith("AMCL uncertain: 1 other place fits the scans as well ·")
    assert row("uncertain", twins=2)[0].startswith("AMCL uncertain: 2 other places fit the scans as well ·")
    assert row("lost", explained=0.1) == ("⚠ LOST: do not trust the pose · 10% of beams on the map · spread 0.14 m",
                                         Level.ALARM)


def test_pad_from_hip_inverts_hip_from_pad() -> None:
    for hip in ([0.5, 0.0], [0.0, 0.2], [-0.3, 0.9]):
        np.testing.assert_allclose(hip_from_pad(pad_from_hip(np.array(hip), 2.0), 2.0), hip)
    np.testing.assert_allclose(pad_from_hip(np.array([1.0, 0.0]), 1.5), [0.0, 1.5])  # forward is up


def test_live_density_equals_the_batch_density_of_the_same_samples() -> None:
    grid = OccupancyGrid(np.zeros((40, 60), np.int8), 0.05, (-1.0, 0.5, 0.3))
    geometry = DensityGeometry.from_grid(grid, 0.1)
    rng = np.random.default_rng(3)
    xy = rng.uniform([-2.0, -0.5], [3.0, 3.0], size=(300, 2))  # some fall off the rotated map
    w = rng.uniform(0.0, 1.0, 300)
    live = LiveDensity(geometry, sigma_m=0.2)
    added = [live.add(p, wi) for p, wi in zip(xy, w)]
    assert 0 < sum(added) < 300  # off-map samples are dropped, as in the batch version
    assert not live.add(np.array([np.nan, 0.0]), 1.0) and not live.add(xy[0], float("inf"))
    np.testing.assert_allclose(live.density(), assistance_density(xy, w, geometry, sigma_m=0.2, normalise="none"),
                               atol=1e-12)
    col, row = geometry.bin_index(xy[np.flatnonzero(added)[0]])
    assert live.hist[row, col] >= w[np.flatnonzero(added)[0]]  # the weight went into its own bin


def test_command_history_keeps_the_last_window_in_linear_angular_order() -> None:
    h = CommandHistory(window_s=1.0)
    for k in range(10):  # 2.25 s at 4 Hz (binary-exact times, so the window's edge is exact)
        h.add(_state(0.25 * k, hip1=(0.1, 0.2), hip2=(0.3, -0.4), nip=(0.5, 0.6)))
    t, v = h.arrays()
    np.testing.assert_array_equal(t, [-1.0, -0.75, -0.5, -0.25, 0.0])  # the edge sample is kept
    np.testing.assert_allclose(v[-1], [[0.1, 0.2], [0.3, -0.4], [0.5, 0.6]])


def test_laps_markdown_counts_and_lists_newest_first() -> None:
    assert laps_markdown([]).startswith("**laps 0**")
    laps = [LapEvent(t=40.0 * k, lap=k, track="fig8", start_t=40.0 * (k - 1), lap_time_s=t, collisions=k - 1)
            for k, t in ((1, 41.25), (2, 38.5))]
    text = laps_markdown(laps)
    assert text.splitlines()[0] == "**laps 2** · best 38.5 s"
    assert text.index("| 2 | 38.5 | 1 |") < text.index("| 1 | 41.2 | 0 |")


def test_the_feedback_force_is_drawn_on_the_pad(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    _, app = system
    r = app.pad.radius  # in radii: half forward, full right
    np.testing.assert_allclose(app.pad.show_force(np.array([4.5, -9.0])), [r, 0.5 * r])
    np.testing.assert_allclose(app.pad.force.points[0, 1, :2], [r, 0.5 * r])
    assert np.hypot(*(app.pad.force.points[1, 1, :2] - [r, 0.5 * r])) > 0.1 * r  # with an arrowhead
    np.testing.assert_allclose(app.pad.show_force(np.array([30.0, 0.0])), [0.0, r])  # beyond the limit: clipped


def test_density_plot_and_laps_follow_the_state_stream(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    _, app = system
    assert _until(lambda: app.density.samples > 20 and app.heatmap.renders >= 1, 10.0)
    assert app.heatmap.handle.image.shape == app.density.geometry.shape + (4,)
    app.heatmap.visible.value = False
    assert _until(lambda: app.heatmap.handle.visible is False)
    app.heatmap.visible.value = True
    assert _until(lambda: app.heatmap.handle.visible is True)
    t, _ = app.history.arrays()
    assert len(t) > 20 and t[0] >= -app.history.window_s
    assert _until(lambda: len(app.command_plot.handles[0].data[0]) > 20)
    assert len(app.command_plot.handles[1].data) == 4  # t, HIP1, HIP2, NIP
    rung = app.lap_panel.rung
    app.laps(LapEvent(t=1.0, lap=99, track="fig8", start_t=0.0, lap_time_s=37.25, collisions=0))
    assert _until(lambda: app.lap_panel.rung == rung + 1)
    assert "| 99 | 37.2 | 0 |" in app.lap_panel.markdown.content


def test_joystick_latency_benchmark_measures_every_move(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    chair, app = system
    app.take_over()
    lat = joystick_latency(chair, app, 5)
    assert np.isfinite(lat).all() and (lat > 0).all()
    put = zenoh_put_latency(5)
    assert np.isfinite(put).all() and (put > 0).all()


def _project(client: viser.ClientHandle, point: np.ndarray) -> np.ndarray:
    """A world point → canvas pixel (x right, y down) through the client's pinhole camera."""
    cam = client.camera
    eye, target, up = (np.asarray(v, float) for v in (cam.position, cam.look_at, cam.up_direction))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    d = np.asarray(point, float) - eye
    x, y, z = d @ right, d @ true_up, d @ forward
    f = 0.5 * cam.image_height / np.tan(0.5 * cam.fov)
    return np.array([0.5 * cam.image_width + f * x / z, 0.5 * cam.image_height - f * y / z])


@needs_chromium
def test_a_drag_on_the_pad_in_chromium_reaches_the_chair(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    """Load the page, see map, pose and scan drawn and framed, drag the pad's forward arrow with the mouse."""
    from playwright.sync_api import sync_playwright

    from tandem.webui.panels import chair_title
    from tandem.webui.scene import PANEL_PX, map_bounds

    chair, app = system
    assert "ot1" in app.take_over()
    app.pad.move(np.zeros(2))  # earlier tests left HIP2 forward: start from the centre
    assert _until(lambda: np.allclose(chair.remote_hip, 0.0))
    app.pad.release()
    with sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"{app.url}/?fixedDpr=1", timeout=30_000)
            assert _until(lambda: len(app.server.get_clients()) >= 1, timeout_s=30.0)
            client = next(iter(app.server.get_clients().values()))
            assert _until(lambda: client.camera.image_width > 0, timeout_s=30.0)
            page.wait_for_timeout(3000)  # the scene streams in after load
            nodes = app.scene_nodes()
            assert {"/map/occupancy", "/chair", "/scan", "/map/heatmap_assistance", "/joystick/pad"} <= nodes
            assert page.title() == chair_title(CHAIR)  # the tab names the chair, not "Viser"
            # Framed on load: the map and the pad fill the canvas left of the control panel.
            x0, x1, y0, y1 = map_bounds(app.grid)
            corners = np.array([_project(client, np.array([x, y, 0.0])) for x in (x0, x1) for y in (y0, y1)])
            pad = _project(client, np.array([*app.pad.centre, 0.1]))
            free_w = client.camera.image_width - PANEL_PX
            assert corners.min() >= 0 and corners[:, 0].max() <= free_w and corners[:, 1].max() <= 800
            assert np.ptp(corners[:, 0]) > 0.7 * free_w or np.ptp(corners[:, 1]) > 0.7 * 800, corners
            assert 0 < pad[0] < free_w and 0 < pad[1] < 800
            box = page.evaluate("""() => { const c = [...document.querySelectorAll('canvas')]
                .sort((a, b) => b.width * b.height - a.width * a.height)[0].getBoundingClientRect();
                return [c.left, c.top, c.width, c.height]; }""")
            centre = np.array([*app.pad.centre, 0.1])
            hit = None
            for along in (0.6, 0.75, 0.45, 0.9):  # points on the +y (forward) arrow of the handle
                start = np.array(box[:2]) + _project(client, centre + [0.0, along * 0.8 * app.pad.radius, 0.0])
                page.mouse.move(*start)
                page.mouse.down()
                for k in range(1, 11):
                    page.mouse.move(start[0], start[1] - 6 * k)
                    page.wait_for_timeout(30)
                reached = _until(lambda: chair.remote_hip[0] > 0.05 and app.pad.held, 1.5)
                page.mouse.up()
                if reached:
                    hit = along
                    break
            page.wait_for_timeout(500)
            ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACT))
        finally:
            browser.close()
    assert hit is not None, "no drag on the pad's forward arrow reached the chair"
    assert abs(chair.remote_hip[1]) < 0.2  # a forward drag: little turn
    assert _until(lambda: not app.pad.held)  # released: springs back, stops publishing
    np.testing.assert_array_equal(app.pad.controls.position, [0.0, 0.0, 0.0])
    assert ARTIFACT.stat().st_size > 10_000


def test_the_chair_dropdown_lists_the_one_chair_and_switching_to_it_changes_nothing(
        system: tuple[ChairRuntime, ConsoleApp]) -> None:
    from tandem.webui.panels import chair_header

    _, app = system
    assert _until(lambda: CHAIR in app.chair_panel.dropdown.options)
    assert app.chair_panel.dropdown.value == CHAIR and app.chair_panel.header.content.startswith(chair_header(CHAIR))
    assert app.switch_chair(CHAIR) == f"already on chair {CHAIR}" and app.switches == 0
    assert chair_header(CHAIR, reachable=False, note="x") == f"## Tandem · chair `{CHAIR}` · **not reachable**\n\nx"


def test_the_status_panel_warns_of_rejected_messages_while_they_come() -> None:
    from tandem.chair_runtime.protocol import ChairHealth
    from tandem.console.screenshot_cmd import free_port
    from tandem.webui.panels import StatusPanel

    server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        panel = StatusPanel(server)

        def at(t: float, refused: int) -> Level:
            state = _state(t).model_copy(update=dict(health=ChairHealth(counters={"rejected_payload": refused})))
            panel.update(state, connected=True, rejected=0, state_rate_hz=20.0, controller_is_me=False)
            return panel.view.row("messages")[1]

        assert at(1.0, 0) is Level.OK
        assert at(2.0, 4) is Level.WARN and "refusing now" in panel.content
        assert at(6.5, 4) is Level.WARN  # within 5 s of the last one
        assert at(7.5, 4) is Level.OK  # quiet again: the count stays, the warning goes
        assert at(8.0, 5) is Level.WARN
    finally:
        server.stop()
