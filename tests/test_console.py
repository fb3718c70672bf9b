"""The console against a running chair runtime, in-process over Zenoh on loopback."""

from __future__ import annotations

import importlib.util
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import viser
from websockets.sync.client import connect

from chair_runtime.runtime import ChairRuntime, RuntimeConfig
from chair_runtime.session import SessionConfig
from chair_runtime.transport import TransportConfig, free_tcp_port
from webui.console_app import ConsoleApp
from webui.panels import hip_from_pad

CHAIR = f"con-{os.getpid()}"  # unique: other test runs on this machine use their own chairs
CHROMIUM = Path("/usr/bin/chromium")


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
    assert _until(lambda: "/trajectory" in app.server.scene._handle_from_node_name)  # drawn from the states
    with connect(f"ws://127.0.0.1:{app.port}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5.0) as ws:
        first = ws.recv(timeout=5.0)  # the scene and GUI state are streamed on connect
        assert isinstance(first, bytes) and len(first) > 1000  # the map image travels in it
        nodes = set(app.server.scene._handle_from_node_name)
        assert {"/map/occupancy", "/chair", "/chair/body", "/scan", "/trajectory", "/joystick/pad"} <= nodes
    assert app.camera.get().jpeg[:2] == b"\xff\xd8"
    pose = np.asarray(app.state.get().pose)
    np.testing.assert_allclose(app.chair.frame.position[:2], pose[:2], atol=1.0)  # drawn where the chair is
    assert len(app.scan_layer.cloud.points) > 10
    assert "assist **human**" in app.status_panel.markdown.content


def test_the_joystick_drives_hip2_until_released(system: tuple[ChairRuntime, ConsoleApp]) -> None:
    chair, app = system
    assert "ot1 took over" in app.take_over()
    app.pad.move(np.array([0.7, -0.4]))
    assert _until(lambda: chair.safety.controller == "ot1" and not chair.health().assistant_released)
    assert _until(lambda: np.allclose(chair._inputs.remote_hip, [0.7, -0.4]))
    assert _until(lambda: app.state.get().health.controller == "ot1")
    sent = app.inputs_sent
    app.pad.release()
    np.testing.assert_array_equal(app.pad.controls.position, [0.0, 0.0, 0.0])  # springs back
    released = [e for e in list(chair.events) if e.kind == "assistant_released"]
    assert _until(lambda: len([e for e in list(chair.events) if e.kind == "assistant_released"]) > len(released))
    assert app.inputs_sent - sent <= 2  # stopped publishing on release
    assert "released" in app.status_panel.markdown.content or _until(
        lambda: "released" in app.status_panel.markdown.content)


@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium is not installed at /usr/bin/chromium")
@pytest.mark.skipif(importlib.util.find_spec("playwright") is None,
                    reason="the playwright Python package is not installed in the venv")
def test_the_page_loads_in_headless_chromium(system: tuple[ChairRuntime, ConsoleApp], tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    _, app = system
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=[
            "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"{app.url}/?fixedDpr=1", timeout=30_000)
            assert _until(lambda: len(app.server.get_clients()) >= 1, timeout_s=30.0)
            page.wait_for_timeout(2000)
            page.screenshot(path=str(tmp_path / "console.png"))
        finally:
            browser.close()
    assert (tmp_path / "console.png").stat().st_size > 10_000
