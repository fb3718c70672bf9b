"""Small waiting helpers shared by the live-system tests (no fixed sleeps, always bounded)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from chair_runtime import protocol as p
from chair_runtime.transport import ConsoleLink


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
