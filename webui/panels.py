"""GUI panels of the assistant console: status, mode and chair controls, joystick pad, camera.

Panels only draw and report user actions through callbacks; the console app decides what goes on
the wire. Callbacks that run network round trips are plain functions (viser runs them on its
thread pool); the joystick uses ``async`` callbacks so drag phases arrive in order (SPEC §7).
"""

from __future__ import annotations

import html
import json
import math
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np
import viser
from scipy.ndimage import gaussian_filter

from tandem.analysis.density import DEFAULT_SIGMA_M, DensityGeometry, density_rgba
from tandem.chair_runtime.modes import Hip2Source, LocalisationHealth
from tandem.chair_runtime.protocol import AssistSource, ChairState, Feedback, LapEvent, StatusReply
from tandem.webui.plots import DRIVER_COLOURS, DRIVER_LABELS, HUMAN_COLOUR, MODEL_COLOUR, REVIEW_LABELS, USER_COLOUR
from tandem.webui.scene import Bounds, MapLayer, handle_names


def hip_from_pad(position_xy: np.ndarray, radius: float) -> np.ndarray:
    """Pad offset (screen x right, y up, metres) → HIP (linear, angular) in [−1, 1]².

    Up is forward (+linear); left turns left (+angular, counter-clockwise), so x enters negated."""
    x, y = float(position_xy[0]), float(position_xy[1])
    return np.clip(np.array([y, -x]) / radius, -1.0, 1.0)


PAD_GAP_M = 0.3  # between the map's known edge and the pad's rim
PAD_RADIUS_SHARE = 0.14  # of the map's shorter side …
PAD_RADIUS_M = (0.6, 2.0)  # … within these


def pad_place(bounds: Bounds) -> tuple[tuple[float, float], float]:
    """(centre, radius) of the pad beside a map with ``bounds``: below its right-hand corner when
    the map is wider than tall, else beside its lower right; next to the control panel either way,
    and framed with the map (``set_top_down_view``) so the assistant sees both at once."""
    x0, x1, y0, y1 = bounds
    w, h = x1 - x0, y1 - y0
    r = float(np.clip(PAD_RADIUS_SHARE * min(w, h), *PAD_RADIUS_M))
    if w >= h:
        return (x1 - r, y0 - PAD_GAP_M - r), r
    return (x1 + PAD_GAP_M + r, y0 + r), r


def pad_bounds(centre: tuple[float, float], radius: float) -> Bounds:
    """The pad's footprint with its labels."""
    cx, cy = centre
    m = 1.25 * radius
    return (cx - m, cx + m, cy - m, cy + m)


def _disc_mesh(radius: float, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    rim = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(segments)])
    vertices = np.vstack([np.zeros((1, 3)), rim]).astype(np.float32)
    faces = np.array([[0, 1 + k, 1 + (k + 1) % segments] for k in range(segments)], dtype=np.uint32)
    return vertices, faces


class JoystickPad:
    """A joystick in the scene beside the map: a round base with forward / back / left / right
    marked, a knob the assistant drags (transform controls on two axes, limited to ±``radius``)
    that springs back to the centre on release, and the feedback force as an arrow.

    ``on_move(hip)`` gets the HIP while the pad is held and ``None`` once released. The feedback
    force F_d2 is drawn from the pad's centre in the same axes, one radius at the device's force
    limit, so the assistant sees which way the negotiation pulls."""

    BASE_RGB, RIM_RGB, KNOB_RGB, FORCE_RGB = (225, 230, 240), (90, 100, 120), (40, 110, 220), (220, 30, 160)

    def __init__(self, server: viser.ViserServer, on_move: Callable[[np.ndarray | None], None], *,
                 centre: tuple[float, float], radius: float = 1.0, name: str = "/joystick",
                 force_limit: float = 9.0) -> None:
        self._server, self._name = server, name
        self._on_move = on_move
        self.force_limit = float(force_limit)
        self.held = False
        self.frame = server.scene.add_frame(name, show_axes=False)
        self.controls: viser.TransformControlsHandle | None = None
        self._drawn: list[viser.SceneNodeHandle] = []
        self.force = server.scene.add_line_segments(
            f"{name}/force", np.zeros((1, 2, 3), np.float32), self.FORCE_RGB, thickness=0.08)
        self.reset(centre, radius)

    def _draw(self) -> None:
        """Base, rim, axes, labels and the knob's controls at the current radius."""
        scene, name, r = self._server.scene, self._name, self.radius
        for handle in self._drawn:
            handle.remove()
        vertices, faces = _disc_mesh(r)
        rim_angles = np.linspace(0.0, 2.0 * math.pi, 49)
        rim = np.column_stack([r * np.cos(rim_angles), r * np.sin(rim_angles), np.full(49, 0.005)])
        cross = np.array([[[-r, 0, 0.005], [r, 0, 0.005]], [[0, -r, 0.005], [0, r, 0.005]]], np.float32)
        label = 1.12 * r
        self._drawn = [
            scene.add_mesh_simple(f"{name}/base", vertices, faces, color=self.BASE_RGB, side="double",
                                  position=(0.0, 0.0, -0.01), cast_shadow=False, receive_shadow=False),
            scene.add_line_segments(f"{name}/rim", np.stack([rim[:-1], rim[1:]], axis=1).astype(np.float32),
                                    self.RIM_RGB, thickness=0.04),
            scene.add_line_segments(f"{name}/axes", cross, self.RIM_RGB, thickness=0.02),
            *(scene.add_label(f"{name}/label_{text}", text, position=(x, y, 0.02), anchor=anchor)
              for text, x, y, anchor in (("forward", 0.0, label, "bottom-center"), ("back", 0.0, -label, "top-center"),
                                         ("left", -label, 0.0, "center-right"), ("right", label, 0.0, "center-left"))),
        ]
        if self.controls is not None:
            self.controls.remove()
        self.controls = scene.add_transform_controls(
            f"{name}/pad", scale=0.8 * r, active_axes=(True, True, False), disable_rotations=True,
            translation_limits=((-r, r), (-r, r), (0.0, 0.0)), depth_test=False,
        )
        self.knob = scene.add_icosphere(f"{name}/pad/knob", radius=0.22 * r, color=self.KNOB_RGB,
                                        position=(0.0, 0.0, 0.05), cast_shadow=False, receive_shadow=False)

        @self.controls.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                self.release()
                return
            self.held = True
            self._on_move(hip_from_pad(np.asarray(event.target.position), self.radius))

    def nodes(self) -> set[str]:
        return handle_names(self.frame, self.controls, self.knob, self.force, *self._drawn)

    @property
    def bounds(self) -> Bounds:
        return pad_bounds(self.centre, self.radius)

    def move(self, hip_or_xy: np.ndarray, *, as_hip: bool = True) -> None:
        """Drive the pad from code (tests, keyboard): a HIP, or a pad offset with ``as_hip=False``."""
        v = np.asarray(hip_or_xy, dtype=float)
        xy = np.array([-v[1], v[0]]) * self.radius if as_hip else v
        self.held = True
        self._on_move(hip_from_pad(xy, self.radius))  # the input first, its picture after
        self.controls.position = (float(xy[0]), float(xy[1]), 0.0)

    def show_force(self, f_d2: np.ndarray) -> np.ndarray:
        """Draw F_d2 (linear, angular) in N; returns the arrow's tip on the pad (x, y)."""
        f = np.asarray(f_d2, dtype=float)
        tip = pad_from_hip(np.clip(f / self.force_limit, -1.0, 1.0), self.radius)
        seg = np.zeros((3, 2, 3), np.float32)
        seg[:, :, 2] = 0.03
        seg[0, 1, :2] = tip
        length = float(np.hypot(*tip))
        if length > 1e-6:  # an arrowhead: two strokes back from the tip at ±25°
            back = -tip / length * min(0.25 * self.radius, length)
            for k, a in enumerate((0.44, -0.44)):
                c, s_ = math.cos(a), math.sin(a)
                seg[1 + k, 0, :2] = tip
                seg[1 + k, 1, :2] = tip + np.array([c * back[0] - s_ * back[1], s_ * back[0] + c * back[1]])
        else:
            seg[1:] = seg[:1]
        self.force.points = seg
        return tip

    def release(self) -> None:
        self.held = False
        self._on_move(None)
        self.controls.position = (0.0, 0.0, 0.0)

    def reset(self, centre: tuple[float, float], radius: float | None = None) -> None:
        """Another chair (or the first): released, no force drawn, at ``centre`` beside its map."""
        self.centre = (float(centre[0]), float(centre[1]))
        self.frame.position = (self.centre[0], self.centre[1], 0.1)
        if radius is not None or self.controls is None:
            self.radius = float(radius if radius is not None else self.radius)
            self._draw()
        self.release()
        self.show_force(np.zeros(2))


class Level(Enum):
    """How much a status row asks for the assistant's eye, and its colour."""

    OK = "#2b8a3e"
    INFO = "#495057"
    WARN = "#e8590c"
    ALARM = "#c92a2a"


#: the live assistance density: one hue, its opacity the amount (no matplotlib on a chair's computers)
HEAT_COLOUR = HUMAN_COLOUR
#: a state stream slower than this is shown as slow (the chair publishes at 20 Hz)
SLOW_STATE_HZ = 15.0


def driver_text(state: ChairState, *, controller_is_me: bool = False) -> str:
    """Who drives HIP₂ now, in words an assistant reads at a glance."""
    h, source = state.health, Hip2Source(state.hip2_source)
    who = DRIVER_LABELS[source]
    joint = {Hip2Source.REMOTE: " ", Hip2Source.TAKEN_OVER: ": ", Hip2Source.SUPERVISED: " by "}.get(source)
    if joint is not None and h.controller:
        who += joint + h.controller + (" (you)" if controller_is_me else "")
    elif source is Hip2Source.REMOTE:
        who += " (nobody in control)"
    if source.assist is AssistSource.HUMAN and h.assistant_released:  # in learned the policy drives on
        who = f"user only ({who} released)"
    return who


def driver_colour(state: ChairState) -> str:
    """The driver's colour, as the review colours the trajectory (grey when the user drives alone)."""
    source = Hip2Source(state.hip2_source)
    if source.assist is AssistSource.HUMAN and state.health.assistant_released:
        source = Hip2Source.NOBODY
    return DRIVER_COLOURS[REVIEW_LABELS[source.value]]


def safety_layer_status(state: ChairState) -> tuple[str, Level]:
    if not state.safety_layer:
        return "off", Level.INFO
    if state.limit_scale < 1.0:
        return f"LIMITING: {state.limit_scale:.0%} of the command", Level.WARN
    return "on, clear", Level.OK


def localisation_status(state: ChairState) -> tuple[str, Level]:
    """Where the pose comes from and how far to trust it: a lost localiser stands out."""
    h = state.health
    health = LocalisationHealth(h.localisation)
    if health is LocalisationHealth.NONE:
        return "ground truth (no localiser)", Level.INFO
    std = math.sqrt(max(state.pose_cov[0] + state.pose_cov[4], 0.0))
    said, level = {LocalisationHealth.CONVERGED: ("AMCL converged", Level.OK),
                   LocalisationHealth.UNCERTAIN: ("AMCL uncertain", Level.WARN),
                   LocalisationHealth.LOST: ("⚠ LOST: do not trust the pose", Level.ALARM)}[health]
    if health is LocalisationHealth.UNCERTAIN and h.twins:
        said += f": {h.twins} other place{'s' if h.twins > 1 else ''} fit{'' if h.twins > 1 else 's'} the scans as well"
    return f"{said} · {h.beams_explained:.0%} of beams on the map · spread {std:.2f} m", level


def rejected_at_chair(state: ChairState) -> int:
    """Messages the chair has refused so far, all kinds."""
    return sum(v for k, v in state.health.counters.items() if k.startswith("rejected_"))


@dataclass(frozen=True)
class StatusView:
    """What the status block says, before it is HTML: the driver, the rows and the warnings."""

    driver: str
    driver_colour: str
    rows: tuple[tuple[str, str, Level], ...]
    details: str = ""

    @property
    def warnings(self) -> tuple[str, ...]:
        """Every row that asks for attention, worst first."""
        order = (Level.ALARM, Level.WARN)
        return tuple(f"{label}: {text}" for level in order for label, text, lv in self.rows if lv is level)

    def row(self, label: str) -> tuple[str, Level]:
        for name, text, level in self.rows:
            if name == label:
                return text, level
        raise KeyError(label)


def status_view(state: ChairState | None, *, connected: bool, rejected: int, state_rate_hz: float,
                controller_is_me: bool, laps: Sequence[LapEvent] = (), rejecting: bool | None = None) -> StatusView:
    """The status block's content for the latest state (None: none received yet). ``rejecting``:
    whether messages were refused lately (the counts only grow; None: any count warns)."""
    link = ("live" if state_rate_hz >= SLOW_STATE_HZ else f"slow: {state_rate_hz:.0f} Hz",
            Level.OK if state_rate_hz >= SLOW_STATE_HZ else Level.WARN)
    if not connected:
        link = ("NO LINK to the chair", Level.ALARM)
    if state is None:
        return StatusView("waiting for the chair…" if connected else "chair not connected", "#868e96",
                          (("link", link[0], link[1] if not connected else Level.INFO),))
    h, c = state.health, state.health.counters
    if connected:
        link = (f"{link[0]} · state {state_rate_hz:.0f} Hz · t = {state.t:.1f} s", link[1])
    rej = rejected_at_chair(state)
    times = [e.lap_time_s for e in laps]
    lap_text = f"{c.get('laps', 0)}" + (f" · last {times[-1]:.1f} s · best {min(times):.1f} s" if times else "")
    collisions = int(c.get("collisions", 0))
    p50, p99 = c.get("haptic_period_err_p50_us"), c.get("haptic_period_err_p99_us")
    rows = (
        ("link", *link),
        ("watchdog", h.reason, Level.WARN) if h.reason else ("watchdog", "inputs fresh", Level.OK),
        ("E-stop", "ENGAGED", Level.ALARM) if h.estop else ("E-stop", "off", Level.OK),
        ("chair", "stopped" if h.chair_stopped else "moving", Level.INFO),
        ("mode", f"assist {state.assist.value} · feedback {state.feedback.value}", Level.INFO),
        ("speed", f"{state.velocity[0]:+.2f} m/s · {state.velocity[1]:+.2f} rad/s", Level.INFO),
        ("laps", lap_text + f" · collisions {collisions}", Level.WARN if collisions else Level.INFO),
        ("safety layer", *safety_layer_status(state)),
        ("pose", *localisation_status(state)),
        ("messages", f"rejected at the chair {rej}, here {rejected}" + (" · refusing now" if rejecting else ""),
         Level.WARN if (rejecting if rejecting is not None else rej or rejected) else Level.OK),
    )
    details = (f"command v {state.command[0]:+.2f} m/s, ω {state.command[1]:+.2f} rad/s · feedback force "
               f"F_d2 ({state.f_d2[0]:+.2f}, {state.f_d2[1]:+.2f}) N · 1 kHz loop error p50/p99 {p50} / {p99} µs")
    return StatusView(driver_text(state, controller_is_me=controller_is_me), driver_colour(state), rows, details)


def status_html(view: StatusView) -> str:
    """The block: the driver big on its colour, warnings on red or orange, then the rows."""
    esc = html.escape
    parts = [f'<div style="font-family:sans-serif;line-height:1.25">',
             f'<div style="background:{view.driver_colour};color:#fff;border-radius:6px;padding:6px 10px;'
             f'margin-bottom:6px"><div style="font-size:11px;opacity:0.85">HIP2 DRIVEN BY</div>'
             f'<div style="font-size:20px;font-weight:700">{esc(view.driver)}</div></div>']
    for level in (Level.ALARM, Level.WARN):
        for label, text, lv in view.rows:
            if lv is level:
                parts.append(f'<div style="background:{level.value};color:#fff;border-radius:4px;padding:3px 8px;'
                             f'margin:3px 0;font-weight:700">⚠ {esc(label)}: {esc(text)}</div>')
    parts.append('<table style="width:100%;font-size:13px;border-collapse:collapse">')
    for label, text, level in view.rows:
        weight = "700" if level in (Level.WARN, Level.ALARM) else "400"
        parts.append(f'<tr><td style="color:#868e96;padding:1px 6px 1px 0;white-space:nowrap">{esc(label)}</td>'
                     f'<td style="color:{level.value};font-weight:{weight}">'
                     f'<span style="font-size:10px">●</span> {esc(text)}</td></tr>')
    parts.append("</table>")
    if view.details:
        parts.append(f'<div style="font-size:11px;color:#868e96;margin-top:4px">{esc(view.details)}</div>')
    parts.append("</div>")
    return "".join(parts)


def page_title_html(title: str) -> str:
    """HTML that names the browser tab. viser 1.1 serves its page as "Viser" and has no call
    for the title; its HTML elements are set as innerHTML, where a failing image's onerror runs,
    so this one-pixel element sets ``document.title`` whenever it is drawn."""
    script = html.escape(f"document.title = {json.dumps(title)}", quote=True)
    return f'<img src="data:," alt="" style="display:none" onerror="{script}">'


def chair_title(chair_id: str) -> str:
    return f"Tandem · chair {chair_id}"


class PageTitle:
    """The browser tab's title (``page_title_html``)."""

    def __init__(self, server: viser.ViserServer, title: str) -> None:
        self.title = title
        self.html = server.gui.add_html(page_title_html(title))

    def set(self, title: str) -> None:
        self.title = title
        self.html.content = page_title_html(title)


class StatusPanel:
    """The status block an assistant reads at a glance (``status_view``, ``status_html``)."""

    REJECTING_S = 5.0  # a rejected message keeps the warning up this long (the counts only grow)

    def __init__(self, server: viser.ViserServer) -> None:
        self.laps: list[LapEvent] = []
        self._rejected_total, self._rejected_at = 0, -math.inf  # state time of the last new rejection
        self.view = status_view(None, connected=True, rejected=0, state_rate_hz=0.0, controller_is_me=False)
        self.html = server.gui.add_html(status_html(self.view))

    @property
    def content(self) -> str:
        return self.html.content

    def lap(self, event: LapEvent) -> None:
        self.laps.append(event)

    def reset(self) -> None:
        self.laps = []
        self._rejected_total, self._rejected_at = 0, -math.inf
        self.view = status_view(None, connected=True, rejected=0, state_rate_hz=0.0, controller_is_me=False)
        self.html.content = status_html(self.view)

    def update(self, state: ChairState | None, *, connected: bool, rejected: int, state_rate_hz: float,
               controller_is_me: bool) -> None:
        rejecting = None
        if state is not None:
            total = rejected + rejected_at_chair(state)
            if total > self._rejected_total:
                self._rejected_total, self._rejected_at = total, state.t
            rejecting = state.t - self._rejected_at <= self.REJECTING_S
        self.view = status_view(state, connected=connected, rejected=rejected, state_rate_hz=state_rate_hz,
                                controller_is_me=controller_is_me, laps=self.laps, rejecting=rejecting)
        content = status_html(self.view)
        if content != self.html.content:
            self.html.content = content


class ControlPanel:
    """Mode and feedback dropdowns, take-over (and the forced override when another assistant is in
    control) and release, E-stop, recording and training buttons."""

    def __init__(self, server: viser.ViserServer, *, on_mode: Callable[[AssistSource, Feedback], None],
                 on_takeover: Callable[[bool], None], on_release: Callable[[], None], on_estop: Callable[[bool], None],
                 on_record: Callable[[bool], None], on_train: Callable[[], None]) -> None:
        gui = server.gui
        self.assist = gui.add_dropdown("assist", [s.value for s in AssistSource], initial_value="human")
        self.feedback = gui.add_dropdown("feedback", [f.value for f in Feedback], initial_value="haptic")
        apply = gui.add_button("apply mode")
        takeover = gui.add_button("take over as assistant", color="blue")
        force = gui.add_button("force take-over (override, logged)")
        release = gui.add_button("release control")
        estop = gui.add_button("E-STOP", color="red")
        reset = gui.add_button("reset E-stop")
        self.record = gui.add_button("start recording")
        train = gui.add_button("train from demonstration")
        self.reply = gui.add_markdown("")
        self._recording = False

        apply.on_click(lambda _: on_mode(AssistSource(self.assist.value), Feedback(self.feedback.value)))
        takeover.on_click(lambda _: on_takeover(False))
        force.on_click(lambda _: on_takeover(True))
        release.on_click(lambda _: on_release())
        estop.on_click(lambda _: on_estop(True))
        reset.on_click(lambda _: on_estop(False))
        train.on_click(lambda _: on_train())

        @self.record.on_click
        def _(_: object) -> None:
            on_record(not self._recording)

    def set_recording(self, recording: bool) -> None:
        self._recording = recording
        self.record.label = "stop recording" if recording else "start recording"

    def show_chair(self, reply: StatusReply | None) -> None:
        """Another chair: its mode and recording from a status reply (defaults without one)."""
        self.reply.content = ""
        self.assist.value = reply.assist.value if reply else AssistSource.HUMAN.value
        self.feedback.value = reply.feedback.value if reply else Feedback.HAPTIC.value
        self.set_recording(bool(reply and reply.recording))


class CameraPanel:
    """The chair's front camera: JPEG frames shown in the GUI."""

    BLANK = np.zeros((240, 320, 3), np.uint8)

    def __init__(self, server: viser.ViserServer) -> None:
        self.image = server.gui.add_image(self.BLANK, label="front camera", format="jpeg")
        self._lock = threading.Lock()

    def reset(self) -> None:
        self.image.image = self.BLANK

    def update(self, jpeg: bytes) -> None:
        frame = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        if frame is not None:
            self.image.image = frame[:, :, ::-1]


def pad_from_hip(hip: np.ndarray, radius: float) -> np.ndarray:
    """Inverse of ``hip_from_pad`` inside the box: (linear, angular) → pad offset (x right, y up)."""
    v = np.asarray(hip, dtype=float)
    return np.array([-v[..., 1], v[..., 0]]) * radius


class LiveDensity:
    """The assistance density (paper Fig. 9) built sample by sample from the state stream.

    ``add`` bins one sample's weight ‖HIP2‖ in O(1); ``density`` smooths the histogram on demand,
    so the Gaussian runs at the redraw rate, not the 20 Hz sample rate. The result equals
    ``analysis.density.assistance_density(..., normalise="none")`` of the same samples."""

    def __init__(self, geometry: DensityGeometry, *, sigma_m: float = DEFAULT_SIGMA_M) -> None:
        self.geometry = geometry
        self.sigma_m = float(sigma_m)
        self.hist = np.zeros(geometry.shape)
        self.samples = 0

    def add(self, xy: np.ndarray, weight: float) -> bool:
        """Add ``weight`` at map point ``xy``; False (nothing added) off the map or for a non-finite sample."""
        if not (math.isfinite(weight) and weight >= 0.0 and np.isfinite(xy[:2]).all()):
            return False
        col, row = self.geometry.bin_index(np.asarray(xy[:2], dtype=float))
        if not (0 <= col < self.geometry.cols and 0 <= row < self.geometry.rows):
            return False
        self.hist[row, col] += weight
        self.samples += 1
        return True

    def density(self) -> np.ndarray:
        """(G_σ ∗ H) in units of weight × samples per bin, zero outside the map."""
        if self.sigma_m <= 0:
            return self.hist.copy()
        return gaussian_filter(self.hist, self.sigma_m / self.geometry.bin_m, mode="constant")


class HeatmapPanel:
    """The live density as an RGBA overlay on the map, with a visibility checkbox."""

    KEY = "assistance"

    def __init__(self, server: viser.ViserServer, map_layer: MapLayer, density: LiveDensity) -> None:
        self.visible = server.gui.add_checkbox("assistance heatmap", initial_value=True)
        self.reset(map_layer, density)
        self.visible.on_update(lambda _: setattr(self.handle, "visible", self.visible.value))
        self.renders = 0

    def reset(self, map_layer: MapLayer, density: LiveDensity) -> None:
        """Draw ``density`` (another chair's, empty) over ``map_layer``'s current map."""
        self.density = density
        self.handle = map_layer.set_heatmap(self.KEY, density_rgba(density.density(), colormap=HEAT_COLOUR),
                                            visible=self.visible.value)

    def render(self) -> None:
        """Smooth and redraw (about once a second: the Gaussian and PNG encode cost milliseconds)."""
        self.handle.image = density_rgba(self.density.density(), colormap=HEAT_COLOUR)
        self.renders += 1


class CommandHistory:
    """The last ``window_s`` seconds of HIP1, HIP2 and NIP, (linear, angular) each, for the live plot."""

    def __init__(self, window_s: float = 20.0, rate_hz: float = 20.0) -> None:
        self.window_s = float(window_s)
        self._rows: deque[tuple[float, ...]] = deque(maxlen=int(math.ceil(window_s * rate_hz * 1.5)))

    def add(self, state: ChairState) -> None:
        self._rows.append((state.t, *state.hip1, *state.hip2, *state.nip))

    def clear(self) -> None:
        self._rows.clear()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t − t_now in s, (n,) ≤ 0; values (n, 3, 2) as [hip1, hip2, nip] × [linear, angular]) in the window."""
        if not self._rows:
            return np.zeros(0), np.zeros((0, 3, 2))
        a = np.asarray(self._rows, dtype=float)
        t = a[:, 0] - a[-1, 0]
        keep = t >= -self.window_s
        return t[keep], a[keep, 1:].reshape(-1, 3, 2)


class CommandPlot:
    """Two uPlots (linear, angular) of the user's HIP1, the assistant's HIP2 and the NIP."""

    AXES = ("linear", "angular")
    SERIES = (("user HIP1", USER_COLOUR), ("assistant HIP2", HUMAN_COLOUR), ("NIP (command)", MODEL_COLOUR))

    def __init__(self, server: viser.ViserServer, history: CommandHistory) -> None:
        self.history = history
        series = ({"label": "t [s]"}, *({"label": n, "stroke": c, "width": 1.5} for n, c in self.SERIES))
        self.handles = [
            server.gui.add_uplot(self._data(axis), series, title=f"{name} (last {history.window_s:g} s)",
                                 aspect=2.0, scales={"x": {"time": False}, "y": {"range": [-1.0, 1.0]}},
                                 axes=({"label": "t [s]"}, {"label": name}))
            for axis, name in enumerate(self.AXES)
        ]

    def _data(self, axis: int) -> tuple[np.ndarray, ...]:
        t, v = self.history.arrays()
        if len(t) < 2:  # uPlot needs an x range
            t, v = np.array([-self.history.window_s, 0.0]), np.zeros((2, 3, 2))
        return (t, *(v[:, k, axis] for k in range(3)))

    def update(self) -> None:
        for axis, handle in enumerate(self.handles):
            handle.data = self._data(axis)


def laps_markdown(laps: list[LapEvent]) -> str:
    """Lap count and a table of the last ten laps (newest first)."""
    if not laps:
        return "**laps 0** · no lap completed yet"
    lines = [f"**laps {len(laps)}** · best {min(e.lap_time_s for e in laps):.1f} s", "",
             "| lap | time s | collisions |", "|--:|--:|--:|"]
    lines += [f"| {e.lap} | {e.lap_time_s:.1f} | {e.collisions} |" for e in reversed(laps[-10:])]
    return "\n".join(lines)


class LapPanel:
    """Lap counter and times; the bell: a notification on every open page at each completed lap."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self.laps: list[LapEvent] = []
        self.markdown = server.gui.add_markdown(laps_markdown(self.laps))
        self.rung = 0

    def reset(self) -> None:
        self.laps = []
        self.markdown.content = laps_markdown(self.laps)

    def lap(self, event: LapEvent) -> None:
        self.laps.append(event)
        self.markdown.content = laps_markdown(self.laps)
        for client in self._server.get_clients().values():
            client.add_notification(f"🔔 Lap {event.lap}", f"{event.lap_time_s:.1f} s on {event.track}, "
                                    f"{event.collisions} collisions", auto_close_seconds=4.0, color="green")
        self.rung += 1


def chair_header(chair_id: str, *, reachable: bool = True, note: str = "") -> str:
    """The page's header: which chair is on show, whether its liveliness token is seen, a note."""
    text = f"## Tandem · chair `{chair_id}`" + ("" if reachable else " · **not reachable**")
    return text + (f"\n\n{note}" if note else "")


class ChairPanel:
    """The header naming the chair on show, and the Chair dropdown of the chairs reachable now
    (their liveliness tokens). Picking another chair calls ``on_select(chair_id)``.

    The dropdown's options always keep the chair on show and the value picked: viser replaces a
    value missing from new options with the first one and fires ``on_update``, which would switch
    chairs by itself when a chair goes away."""

    def __init__(self, server: viser.ViserServer, chair_id: str, on_select: Callable[[str], object]) -> None:
        self.chair_id = chair_id
        self.reachable: tuple[str, ...] = (chair_id,)
        self.note = ""
        self.title = PageTitle(server, chair_title(chair_id))
        self.header = server.gui.add_markdown(chair_header(chair_id))
        self.dropdown = server.gui.add_dropdown("Chair", (chair_id,), initial_value=chair_id,
                                                hint="the chairs this console can reach (liveliness)")

        @self.dropdown.on_update
        def _(_: object) -> None:
            picked = self.dropdown.value  # read now: a switch in progress may set it back before we run
            if picked != self.chair_id:
                on_select(picked)

    def show(self, chair_id: str, reachable: Iterable[str], *, note: str | None = None, select: bool = False) -> None:
        """List ``reachable`` (chairs gone are dropped); ``note`` under the header (None keeps the
        last one); ``select``: the dropdown shows ``chair_id``."""
        self.chair_id = chair_id
        self.note = self.note if note is None else note
        self.reachable = tuple(sorted(set(reachable)))
        options = tuple(sorted({*self.reachable, chair_id, self.dropdown.value}))
        if options != self.dropdown.options:
            self.dropdown.options = options
        if select:
            self.dropdown.value = chair_id  # on_update sees the chair on show: nothing to do
        header = chair_header(chair_id, reachable=chair_id in self.reachable, note=self.note)
        if header != self.header.content:
            self.header.content = header
        if chair_title(chair_id) != self.title.title:
            self.title.set(chair_title(chair_id))
