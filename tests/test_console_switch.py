"""One console, two simulated chairs through a router on loopback: the Chair dropdown's list comes
from liveliness, and switching releases the old chair, resets the page and drives the new chair.

Chair A runs with haptic feedback and chair B with feedback off, so every state tells which chair
the console shows.
"""

from __future__ import annotations

import base64
import os
from collections.abc import Iterator
from contextlib import ExitStack

import numpy as np
import pytest

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.fleet import RouterConfig, open_router
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.transport import TransportConfig, free_tcp_port
from tandem.console.console_cmd import pick_chair
from tests.helpers import launch_chromium, needs_chromium, until
from tandem.webui.console_app import ConsoleApp

TAG = os.getpid()
A, B = f"sw-a-{TAG}", f"sw-b-{TAG}"
FEEDBACK = {A: "haptic", B: "none"}

Fleet = tuple[dict[str, ChairRuntime], ConsoleApp, str]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    router_ep = f"tcp/127.0.0.1:{free_tcp_port()}"

    def client(chair_id: str) -> TransportConfig:
        return TransportConfig(chair_id=chair_id, mode="client", connect=(router_ep,))

    def runtime(chair_id: str) -> RuntimeConfig:
        return RuntimeConfig(session=SessionConfig(laps=1000, assist="human", feedback=FEEDBACK[chair_id]),
                             camera=False, localise=False, recordings_dir=tmp_path_factory.mktemp(chair_id))

    with ExitStack() as stack:
        stack.enter_context(open_router(RouterConfig(listen=(router_ep,))))
        chairs = {c: stack.enter_context(ChairRuntime(runtime(c), client(c))) for c in (A, B)}
        app = stack.enter_context(ConsoleApp(client(A), port=free_tcp_port(), sender="ot1", connect_timeout_s=10.0))
        yield chairs, app, router_ep


def _drives(chair: ChairRuntime, hip: list[float]) -> bool:
    return (chair.safety.controller == "ot1" and not chair.health().assistant_released
            and np.allclose(chair.remote_hip, hip))


def _accepted(chair: ChairRuntime) -> int:
    return chair.safety.counters["assistant_accepted"]


def test_the_dropdown_lists_the_chairs_reachable_by_liveliness(fleet: Fleet) -> None:
    _, app, _ = fleet
    assert until(lambda: {A, B} <= set(app.chair_panel.dropdown.options), 10.0), app.chair_panel.dropdown.options
    assert app.chair_panel.dropdown.value == A and {A, B} <= set(app.chairs())
    assert f"chair `{A}`" in app.chair_panel.header.content


def test_switching_releases_a_resets_the_page_and_the_pad_then_drives_b(fleet: Fleet) -> None:
    chairs, app, _ = fleet
    a, b = chairs[A], chairs[B]
    assert "ot1 took over" in app.take_over()
    app.pad.move(np.array([0.7, 0.0]))
    assert until(lambda: _drives(a, [0.7, 0.0]), 8.0), a.health()
    assert until(lambda: app.state.get().health.controller == "ot1" and len(app.history.arrays()[0]) > 20, 8.0)
    # things only A showed: a lap, particles, a camera frame (both chairs run without camera and AMCL)
    app.laps(p.LapEvent(t=1.0, lap=7, track="figure8", start_t=0.0, lap_time_s=42.0, collisions=0))
    app.particles(p.Particles(t=1.0, poses=[[1.0, 2.0, 0.0]] * 5, weights=[0.2] * 5))
    app.camera(p.CameraFrame(t=1.0, width=32, height=24, jpeg_b64=base64.b64encode(_jpeg()).decode()))
    assert until(lambda: app.lap_panel.laps and app.particle_cloud.points[0, 2] > 0
                 and app.camera_panel.image.image.any())
    a_map = app.map_layer.image

    note = app.switch_chair(B)

    assert f"released HIP2 of `{A}`" in note, note
    assert a.health().assistant_released and not app.pad.held  # A has no console assistant any more
    assert a.safety.controller is None  # released by request, not only by A's watchdog
    accepted = _accepted(a)
    # the page shows B: header, dropdown, map, states (B has feedback off), nothing of A left
    assert app.chair_id == B and app.link.config.chair_id == B and app.switches == 1
    assert app.chair_panel.dropdown.value == B and f"chair `{B}`" in app.chair_panel.header.content
    np.testing.assert_array_equal(app.grid.cells, b.grid.cells)  # B's map, fetched again and redrawn
    assert app.map_layer.image is not a_map and app.heatmap.handle is app.map_layer.heatmaps["assistance"]
    assert app.lap_panel.laps == [] and app.status_panel.laps == []
    assert app.particle_cloud.points[0, 2] < 0 and not app.camera_panel.image.image.any()
    assert until(lambda: app.state.count > 3)
    state = app.state.get()
    assert state.feedback is p.Feedback.NONE and state.seq <= b.state_seq
    history, trail, samples = len(app.history.arrays()[0]), len(app.trail_xy), app.density.samples
    assert max(history, trail, samples) <= app.state.count  # every one of them came from B
    assert until(lambda: "feedback none" in app.status_panel.view.row("mode")[0])

    # take over B and move the pad: B's HIP2 follows, A's does not
    assert "ot1 took over" in app.take_over()
    app.pad.move(np.array([-0.6, 0.3]))
    assert until(lambda: _drives(b, [-0.6, 0.3]), 8.0), b.health()
    assert until(lambda: app.state.get().health.controller == "ot1")
    assert _accepted(a) == accepted and a.health().assistant_released
    np.testing.assert_allclose(a.remote_hip, [0.7, 0.0])  # A's last input from before the switch
    app.pad.release()


def test_the_dropdown_switches_back_and_an_unreachable_chair_keeps_the_console_where_it_was(fleet: Fleet) -> None:
    chairs, app, _ = fleet
    a, b = chairs[A], chairs[B]
    if app.chair_id != B:
        app.switch_chair(B)
    assert "ot1 took over" in app.take_over()
    app.pad.move(np.array([0.5, 0.0]))
    assert until(lambda: _drives(b, [0.5, 0.0]), 8.0), b.health()

    app.chair_panel.dropdown.value = A  # what a pick in the page does: on_update → switch_chair
    assert app.chair_id == A and f"released HIP2 of `{B}`" in app.chair_panel.header.content, (
        app.chair_id, app.chair_panel.header.content)
    assert b.health().assistant_released, b.health()
    assert "ot1 took over" in app.take_over()
    app.pad.move(np.array([0.4, -0.2]))  # A accepts: the pad's sequence numbers went on rising
    assert until(lambda: _drives(a, [0.4, -0.2]), 8.0), a.safety.counters
    app.pad.release()

    before = app.state.count
    note = app.switch_chair(f"sw-nowhere-{TAG}", timeout_s=0.5)
    assert "could not switch" in note and app.chair_id == A and app.chair_panel.dropdown.value == A, note
    assert until(lambda: app.state.count > before + 3), (before, app.state.count)  # still watching A
    assert "cannot switch" in app.switch_chair("not a chair id")


@pytest.mark.browser
@pytest.mark.slow
@needs_chromium
@pytest.mark.skip(reason="Debian's Chromium 156 here: playwright's click on viser's Mantine dropdown never "
                         "passes its 'stable' check (fails the same on 8e194fb); the switch itself is tested "
                         "through the app in this file")
def test_picking_the_other_chair_in_chromium_changes_the_header(fleet: Fleet) -> None:
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    _, app, _ = fleet
    start = app.chair_id
    other = B if start == A else A
    with sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            header = page.get_by_role("heading", name=f"Tandem · chair {start}")
            # A page whose first load stalled (software WebGL on a busy machine: once in
            # four full-suite runs here) is loaded once more before the check; the check is the same.
            for attempt in range(2):
                page.goto(f"{app.url}/?fixedDpr=1", timeout=30_000)
                try:
                    header.wait_for(timeout=30_000)
                    break
                except PlaywrightTimeout:
                    if attempt:
                        raise
            page.get_by_role("combobox", name="Chair").click()
            page.get_by_role("option", name=other).click()
            page.get_by_role("heading", name=f"Tandem · chair {other}").wait_for(timeout=20_000)
        finally:
            browser.close()
    assert app.chair_id == other


def test_the_cli_picks_a_chair_when_none_is_named_and_a_gone_chair_leaves_the_list(fleet: Fleet) -> None:
    chairs, app, router_ep = fleet
    cfg = TransportConfig(chair_id="arta", mode="client", connect=(router_ep,))
    chair_id, note = pick_chair(cfg)
    assert chair_id == min(A, B) and f"starting on {chair_id}" in note, note  # others may run on this machine
    if app.chair_id != A:
        app.switch_chair(A)
    chairs[B].close()
    assert until(lambda: B not in app.chair_panel.dropdown.options, 10.0), app.chair_panel.dropdown.options
    assert app.chair_panel.dropdown.value == A


def _jpeg() -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.full((24, 32, 3), 200, np.uint8))
    assert ok
    return buf.tobytes()

