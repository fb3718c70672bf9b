"""Small helpers shared by the live-system tests: bounded waits (no fixed sleeps), headless chromium."""

from __future__ import annotations

import importlib.util
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import pytest

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.transport import ConsoleLink
from tandem.console.screenshot_cmd import CHROMIUM_ARGS

CHROMIUM = Path("/usr/bin/chromium")
Test = TypeVar("Test", bound=Callable[..., Any])


def needs_chromium(test: Test) -> Test:
    """Mark a test that drives Debian's headless chromium with playwright; skipped without either."""
    marks = (
        pytest.mark.browser,
        pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium is not installed at /usr/bin/chromium"),
        pytest.mark.skipif(importlib.util.find_spec("playwright") is None,
                           reason="the playwright Python package is not installed in the venv"),
    )
    for mark in marks:
        test = mark(test)
    return test


def launch_chromium(pw: Any) -> Any:
    """Headless chromium from a ``sync_playwright()`` handle, started as the project's screenshots are."""
    return pw.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS))


def sigint_as_at_a_terminal() -> None:
    """``preexec_fn`` for a child that a test interrupts: SIGINT back to its default action. A suite
    started in the background (CI, ``cmd &``) runs with SIGINT ignored, and a child inherits that:
    Python then installs no KeyboardInterrupt handler and the interrupt is lost."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def until(done: Callable[[], bool], timeout_s: float = 5.0, send: Callable[[], None] | None = None) -> bool:
    """Poll ``done`` (calling ``send`` first each round) until it holds or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if send is not None:
            send()
        if done():
            return True
        time.sleep(0.01)
    return done()


def ask(console: ConsoleLink, name: str, request: p.Message, timeout_s: float = 5.0) -> p.StatusReply:
    """Query the chair, retrying short timeouts until the chair's queryable has come up."""
    return console.query_retry(name, request, timeout_s=timeout_s, attempt_s=0.5)


@dataclass
class EvdevInfo:
    """``evdev.InputDevice.info`` of an Xbox-style USB pad, for fake device nodes."""

    bustype: int = 3
    vendor: int = 0x045E
    product: int = 0x028E
    version: int = 0x110
