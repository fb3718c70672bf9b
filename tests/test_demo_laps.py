"""`tandem demo` end to end: the real CLI in a subprocess, the page in headless chromium, and the
console's lap panel counting the laps the simulated user drives.

A figure-8 of the ARTA lab takes about a minute of real time, so the demo drives a small room
(5 m × 4 m, one crate in the middle) on a rectangle round the crate: about 18 s a lap in
`tandem sim`.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tandem.chair_runtime.transport import free_tcp_port
from tests.helpers import launch_chromium, needs_chromium, sigint_as_at_a_terminal

REPO = Path(__file__).resolve().parents[1]
ARTIFACT = REPO / "artifacts" / "screenshots" / "demo-laps.png"
LAP_WAIT_S = 240.0  # from the page's load; a 2-core machine under load serves and draws slowly

SMALL_WORLD = """\
# A 5 m x 4 m room with one crate in the middle and a rounded rectangle round it (about 8.6 m).
name: small_room
room:
  size: [5.0, 4.0]
  wall_thickness: 0.15
obstacles:
  - name: crate
    type: box
    center: [2.5, 2.0]
    size: [0.6, 0.6]
    height: 0.9
    colour: [230, 126, 34]
start: [2.0, 1.1, 0.0]
tracks:
  loop:
    type: rectangle
    center: [2.5, 2.0]
    size: [3.0, 1.8]
    corner_radius: 0.6
"""


def _lines(stream) -> queue.Queue[str]:
    """The stream's lines on a queue, read by a daemon thread (no blocking reads in the test)."""
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in stream:
            q.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return q


def _console_url(proc: subprocess.Popen, lines: queue.Queue[str], timeout_s: float) -> str:
    """The URL from the demo's "console at http://…" line, or fail with what it printed."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        seen.append(line)
        match = re.search(r"console at (http://\S+)", line)
        if match:
            return match.group(1)
    raise AssertionError(f"no 'console at' line from tandem demo (exit {proc.poll()}): {''.join(seen)!r}")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15.0)


@pytest.mark.browser
@pytest.mark.slow
@needs_chromium
def test_the_lap_panel_counts_the_laps_driven_in_tandem_demo(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    world = tmp_path / "small.yaml"
    world.write_text(SMALL_WORLD, encoding="utf-8")
    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tandem.console.cli", "demo", "--world", str(world), "--track", "loop",
         "--port", str(port), "--no-camera", "--duration", "600"],
        cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=sigint_as_at_a_terminal)
    try:
        url = _console_url(proc, _lines(proc.stdout), timeout_s=120.0)
        with sync_playwright() as pw:
            browser = launch_chromium(pw)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.goto(f"{url}/?fixedDpr=1", timeout=90_000)
                deadline = time.monotonic() + LAP_WAIT_S
                text = page.inner_text("body", timeout=LAP_WAIT_S * 1000)
                # the lap panel ("laps N · best …") and the status block's row ("laps ● N · last …") both count one
                while not (re.search(r"laps [1-9]\d* · best", text) and re.search(r"laps\s+●\s+[1-9]\d* · last", text)):
                    assert proc.poll() is None, f"tandem demo exited with {proc.returncode}"
                    assert time.monotonic() < deadline, f"no lap on the page within {LAP_WAIT_S:g} s:\n{text}"
                    page.wait_for_timeout(1000)
                    text = page.inner_text("body", timeout=LAP_WAIT_S * 1000)
                ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(ARTIFACT))
            finally:
                browser.close()
    finally:
        _stop(proc)
    assert "no lap completed yet" not in text  # the lap panel: "laps N · best … s" and its table
    assert "laps 0" not in text and not re.search(r"laps\s+●\s+0 ", text)  # neither says no laps any more
    assert re.search(r"\n1\t\d+\.\d\t\d+\n", text), text  # lap 1's row in the lap table: lap, time s, collisions
    assert ARTIFACT.stat().st_size > 10_000
