"""GUI panels of the assistant console: status, mode and chair controls, joystick pad, camera.

Panels only draw and report user actions through callbacks; the console app decides what goes on
the wire. Callbacks that run network round trips are plain functions (viser runs them on its
thread pool); the joystick uses ``async`` callbacks so drag phases arrive in order (SPEC §7).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterable

import cv2
import numpy as np
import viser
from scipy.ndimage import gaussian_filter

from analysis.density import DEFAULT_SIGMA_M, DensityGeometry, density_rgba
from chair_runtime.modes import Hip2Source, LocalisationHealth
from chair_runtime.protocol import AssistSource, ChairState, Feedback, LapEvent, StatusReply
from webui.plots import DRIVER_LABELS, HUMAN_COLOUR, MODEL_COLOUR, USER_COLOUR
from webui.scene import MapLayer, handle_names


def hip_from_pad(position_xy: np.ndarray, radius: float) -> np.ndarray:
    """Pad offset (screen x right, y up, metres) → HIP (linear, angular) in [−1, 1]².

    Up is forward (+linear); left turns left (+angular, counter-clockwise), so x enters negated."""
    x, y = float(position_xy[0]), float(position_xy[1])
    return np.clip(np.array([y, -x]) / radius, -1.0, 1.0)


class JoystickPad:
    """A 2-D joystick in the scene: transform controls on two axes, limited to ±``radius``,
    springing back to the centre on release.

    ``on_move(hip)`` gets the HIP while the pad is held and ``None`` once released. The feedback
    force F_d2 is drawn as a segment from the pad's centre in the same axes, one radius at the
    device's force limit, so the assistant sees which way the negotiation pulls."""

    def __init__(self, server: viser.ViserServer, on_move: Callable[[np.ndarray | None], None], *,
                 centre: tuple[float, float], radius: float = 1.0, name: str = "/joystick",
                 force_limit: float = 9.0) -> None:
        self.radius = float(radius)
        self.centre = (float(centre[0]), float(centre[1]))
        self._on_move = on_move
        self.frame = server.scene.add_frame(name, show_axes=False, position=(centre[0], centre[1], 0.1))
        self.base = server.scene.add_box(f"{name}/base", color=(210, 215, 225),
                                         dimensions=(2 * radius, 2 * radius, 0.02), opacity=0.6,
                                         position=(0.0, 0.0, -0.02))
        r = self.radius
        self.controls = server.scene.add_transform_controls(
            f"{name}/pad", scale=0.8 * r, active_axes=(True, True, False), disable_rotations=True,
            translation_limits=((-r, r), (-r, r), (0.0, 0.0)), depth_test=False,
        )
        self.force_limit = float(force_limit)
        self.force = server.scene.add_line_segments(
            f"{name}/force", np.zeros((1, 2, 3), np.float32), (220, 30, 160), thickness=0.06)
        self.held = False

        @self.controls.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                self.release()
                return
            self.held = True
            self._on_move(hip_from_pad(np.asarray(event.target.position), self.radius))

    def nodes(self) -> set[str]:
        return handle_names(self.frame, self.base, self.controls, self.force)

    def move(self, hip_or_xy: np.ndarray, *, as_hip: bool = True) -> None:
        """Drive the pad from code (tests, keyboard): a HIP, or a pad offset with ``as_hip=False``."""
        v = np.asarray(hip_or_xy, dtype=float)
        xy = np.array([-v[1], v[0]]) * self.radius if as_hip else v
        self.held = True
        self._on_move(hip_from_pad(xy, self.radius))  # the input first, its picture after
        self.controls.position = (float(xy[0]), float(xy[1]), 0.0)

    def show_force(self, f_d2: np.ndarray) -> np.ndarray:
        """Draw F_d2 (linear, angular) in N; returns the segment's end point on the pad (x, y)."""
        f = np.asarray(f_d2, dtype=float)
        tip = pad_from_hip(np.clip(f / self.force_limit, -1.0, 1.0), self.radius)
        seg = np.zeros((1, 2, 3), np.float32)
        seg[0, 1, :2] = tip
        self.force.points = seg
        return tip

    def release(self) -> None:
        self.held = False
        self._on_move(None)
        self.controls.position = (0.0, 0.0, 0.0)

    def reset(self, centre: tuple[float, float]) -> None:
        """Another chair: released, no force drawn, moved to ``centre`` (below its map's corner)."""
        self.release()
        self.show_force(np.zeros(2))
        self.centre = (float(centre[0]), float(centre[1]))
        self.frame.position = (self.centre[0], self.centre[1], 0.1)


def driver_line(state: ChairState, *, controller_is_me: bool = False) -> str:
    """Who drives HIP₂ now and what the safety layer does, in one line an assistant reads at a glance."""
    h, source = state.health, Hip2Source(state.hip2_source)
    who = DRIVER_LABELS[source]
    joint = {Hip2Source.REMOTE: " ", Hip2Source.TAKEN_OVER: ": ", Hip2Source.SUPERVISED: " by "}.get(source)
    if joint is not None and h.controller:
        who += joint + h.controller + (" (**you**)" if controller_is_me else "")
    elif source is Hip2Source.REMOTE:
        who += " (nobody in control)"
    if source.assist is AssistSource.HUMAN and h.assistant_released:  # in learned the policy drives on
        who = f"user only ({who} released)"
    if not state.safety_layer:
        layer = "safety layer off"
    elif state.limit_scale < 1.0:
        layer = f"**safety layer LIMITING: {state.limit_scale:.0%} of the command**"
    else:
        layer = "safety layer on, clear"
    return f"HIP2 driven by **{who}** · {layer}"


def localisation_line(state: ChairState) -> str:
    """Where the pose comes from and how far to trust it: a lost localiser stands out."""
    h = state.health
    health = LocalisationHealth(h.localisation)
    if health is LocalisationHealth.NONE:
        return "pose: ground truth (no localiser)"
    std = math.sqrt(max(state.pose_cov[0] + state.pose_cov[4], 0.0))
    said = {LocalisationHealth.CONVERGED: "converged", LocalisationHealth.UNCERTAIN: "**uncertain**",
            LocalisationHealth.LOST: "**⚠ LOST: do not trust the pose**"}[health]
    return f"pose: AMCL {said} · {h.beams_explained:.0%} of beams on the map · spread {std:.2f} m"


class StatusPanel:
    """Mode, laps and lap times, collisions, safety, health and link counters as markdown."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.markdown = server.gui.add_markdown("waiting for the chair…")
        self.laps: list[LapEvent] = []

    def lap(self, event: LapEvent) -> None:
        self.laps.append(event)

    def reset(self) -> None:
        self.laps = []
        self.markdown.content = "waiting for the chair…"

    def update(self, state: ChairState | None, *, connected: bool, rejected: int, state_rate_hz: float,
               controller_is_me: bool) -> None:
        if state is None:
            self.markdown.content = "**chair not connected**" if not connected else "waiting for state…"
            return
        h, c = state.health, state.health.counters
        safety = "E-STOP" if h.estop else "stopped" if h.chair_stopped else "moving"
        laps = ", ".join(f"{e.lap_time_s:.1f} s" for e in self.laps[-5:]) or "—"
        bell = " 🔔" if self.laps and state.t - self.laps[-1].t < 3.0 else ""
        p50, p99 = c.get("haptic_period_err_p50_us"), c.get("haptic_period_err_p99_us")
        rej = sum(v for k, v in c.items() if k.startswith("rejected_"))
        self.markdown.content = "\n".join([
            f"**{'connected' if connected else 'DISCONNECTED'}** · state {state_rate_hz:.0f} Hz · t = {state.t:.1f} s",
            f"assist **{state.assist.value}** · feedback **{state.feedback.value}** · chair **{safety}**",
            driver_line(state, controller_is_me=controller_is_me),
            f"laps **{c.get('laps', 0)}**{bell} ({laps}) · collisions {c.get('collisions', 0)}",
            f"command v = {state.command[0]:+.2f} m/s, ω = {state.command[1]:+.2f} rad/s · "
            f"feedback force F_d2 = ({state.f_d2[0]:+.2f}, {state.f_d2[1]:+.2f})",
            f"1 kHz loop error p50/p99 {p50} / {p99} µs · rejected at chair {rej}, here {rejected}",
            localisation_line(state) + (f" · {h.reason}" if h.reason else ""),
        ])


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
        self.handle = map_layer.set_heatmap(self.KEY, density_rgba(density.density()), visible=self.visible.value)

    def render(self) -> None:
        """Smooth and redraw (about once a second: the Gaussian and PNG encode cost milliseconds)."""
        self.handle.image = density_rgba(self.density.density())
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
