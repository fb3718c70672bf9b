"""GUI panels of the assistant console: status, mode and chair controls, joystick pad, camera.

Panels only draw and report user actions through callbacks; the console app decides what goes on
the wire. Callbacks that run network round trips are plain functions (viser runs them on its
thread pool); the joystick uses ``async`` callbacks so drag phases arrive in order (SPEC §7).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import cv2
import numpy as np
import viser

from chair_runtime.protocol import AssistSource, ChairState, Feedback, LapEvent


def hip_from_pad(position_xy: np.ndarray, radius: float) -> np.ndarray:
    """Pad offset (screen x right, y up, metres) → HIP (linear, angular) in [−1, 1]².

    Up is forward (+linear); left turns left (+angular, counter-clockwise), so x enters negated."""
    x, y = float(position_xy[0]), float(position_xy[1])
    return np.clip(np.array([y, -x]) / radius, -1.0, 1.0)


class JoystickPad:
    """A 2-D joystick in the scene: transform controls on two axes, limited to ±``radius``,
    springing back to the centre on release.

    ``on_move(hip)`` gets the HIP while the pad is held and ``None`` once released."""

    def __init__(self, server: viser.ViserServer, on_move: Callable[[np.ndarray | None], None], *,
                 centre: tuple[float, float], radius: float = 1.0, name: str = "/joystick") -> None:
        self.radius = float(radius)
        self._on_move = on_move
        server.scene.add_frame(name, show_axes=False, position=(centre[0], centre[1], 0.1))
        server.scene.add_box(f"{name}/base", color=(210, 215, 225), dimensions=(2 * radius, 2 * radius, 0.02),
                             opacity=0.6, position=(0.0, 0.0, -0.02))
        r = self.radius
        self.controls = server.scene.add_transform_controls(
            f"{name}/pad", scale=0.8 * r, active_axes=(True, True, False), disable_rotations=True,
            translation_limits=((-r, r), (-r, r), (0.0, 0.0)), depth_test=False,
        )
        self.held = False

        @self.controls.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                self.release()
                return
            self.held = True
            self._on_move(hip_from_pad(np.asarray(event.target.position), self.radius))

    def move(self, hip_or_xy: np.ndarray, *, as_hip: bool = True) -> None:
        """Drive the pad from code (tests, keyboard): a HIP, or a pad offset with ``as_hip=False``."""
        v = np.asarray(hip_or_xy, dtype=float)
        xy = np.array([-v[1], v[0]]) * self.radius if as_hip else v
        self.controls.position = (float(xy[0]), float(xy[1]), 0.0)
        self.held = True
        self._on_move(hip_from_pad(xy, self.radius))

    def release(self) -> None:
        self.held = False
        self.controls.position = (0.0, 0.0, 0.0)
        self._on_move(None)


class StatusPanel:
    """Mode, laps and lap times, collisions, safety, health and link counters as markdown."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.markdown = server.gui.add_markdown("waiting for the chair…")
        self.laps: list[LapEvent] = []

    def lap(self, event: LapEvent) -> None:
        self.laps.append(event)

    def update(self, state: ChairState | None, *, connected: bool, rejected: int, state_rate_hz: float,
               controller_is_me: bool) -> None:
        if state is None:
            self.markdown.content = "**chair not connected**" if not connected else "waiting for state…"
            return
        h, c = state.health, state.health.counters
        safety = "E-STOP" if h.estop else "stopped" if h.chair_stopped else "moving"
        laps = ", ".join(f"{e.lap_time_s:.1f} s" for e in self.laps[-5:]) or "—"
        bell = " 🔔" if self.laps and state.t - self.laps[-1].t < 3.0 else ""
        who = h.controller or "nobody"
        who += " (**you**)" if controller_is_me else ""
        assistant = "released" if h.assistant_released else "engaged"
        p50, p99 = c.get("haptic_period_err_p50_us"), c.get("haptic_period_err_p99_us")
        rej = sum(v for k, v in c.items() if k.startswith("rejected_"))
        self.markdown.content = "\n".join([
            f"**{'connected' if connected else 'DISCONNECTED'}** · state {state_rate_hz:.0f} Hz · t = {state.t:.1f} s",
            f"assist **{state.assist.value}** · feedback **{state.feedback.value}** · chair **{safety}**",
            f"assistant: {who}, HIP2 {assistant}",
            f"laps **{c.get('laps', 0)}**{bell} ({laps}) · collisions {c.get('collisions', 0)}",
            f"command v = {state.command[0]:+.2f} m/s, ω = {state.command[1]:+.2f} rad/s · "
            f"feedback force F_d2 = ({state.f_d2[0]:+.2f}, {state.f_d2[1]:+.2f})",
            f"1 kHz loop error p50/p99 {p50} / {p99} µs · rejected at chair {rej}, here {rejected}",
            f"pose: {'AMCL' if h.localised else 'ground truth (no localiser)'}"
            + (f" · {h.reason}" if h.reason else ""),
        ])


class ControlPanel:
    """Mode and feedback dropdowns, take-over, E-stop, recording and training buttons."""

    def __init__(self, server: viser.ViserServer, *, on_mode: Callable[[AssistSource, Feedback], None],
                 on_takeover: Callable[[], None], on_estop: Callable[[bool], None],
                 on_record: Callable[[bool], None], on_train: Callable[[], None]) -> None:
        gui = server.gui
        self.assist = gui.add_dropdown("assist", [s.value for s in AssistSource], initial_value="human")
        self.feedback = gui.add_dropdown("feedback", [f.value for f in Feedback], initial_value="haptic")
        apply = gui.add_button("apply mode")
        takeover = gui.add_button("take over as assistant", color="blue")
        estop = gui.add_button("E-STOP", color="red")
        reset = gui.add_button("reset E-stop")
        self.record = gui.add_button("start recording")
        train = gui.add_button("train from demonstration")
        self.reply = gui.add_markdown("")
        self._recording = False

        apply.on_click(lambda _: on_mode(AssistSource(self.assist.value), Feedback(self.feedback.value)))
        takeover.on_click(lambda _: on_takeover())
        estop.on_click(lambda _: on_estop(True))
        reset.on_click(lambda _: on_estop(False))
        train.on_click(lambda _: on_train())

        @self.record.on_click
        def _(_: object) -> None:
            on_record(not self._recording)

    def set_recording(self, recording: bool) -> None:
        self._recording = recording
        self.record.label = "stop recording" if recording else "start recording"


class CameraPanel:
    """The chair's front camera: JPEG frames shown in the GUI."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.image = server.gui.add_image(np.zeros((240, 320, 3), np.uint8), label="front camera", format="jpeg")
        self._lock = threading.Lock()

    def update(self, jpeg: bytes) -> None:
        frame = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        if frame is not None:
            self.image.image = frame[:, :, ::-1]
