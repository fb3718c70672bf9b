"""``tandem screenshot``: a picture of the viser console from Debian's headless chromium.

Chromium is driven by playwright's Python package but is the system's ``/usr/bin/chromium``
(``apt-get install chromium``); playwright never downloads a browser here. WebGL runs on
SwiftShader (SPEC §7). The page is ready when the map's walls are drawn and consecutive
screenshots agree, or, for a live console whose chair never holds still, when the walls have
been drawn for LIVE_SETTLE_S: viser streams the scene after the page loads, so "load" is not enough.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tandem.common.errors import InputError, make_parent
from tandem.common.extras import require

HELP = "save a picture of the console (a session's review, or any URL) from headless chromium"
DESCRIPTION = """\
Render the viser console in Debian's headless chromium (software WebGL) and save a PNG.
With --session the review server is started on a free port for the picture and stopped after.
"""
EPILOG = """\
examples:
  tandem screenshot --session runs/s03_H.mcap --out s03.png
  tandem screenshot --session runs/s03_H.mcap --model s03.npz --out s03.png --width 1600 --height 1000
  tandem screenshot --url http://127.0.0.1:8080 --out console.png
"""

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--no-first-run", "--disable-sync",
    "--disable-quic",
)
WALL_RGB = (30, 30, 30)  # webui.scene.occupancy_image's occupied colour
POLL_S = 0.5
CHROMIUM_HINT = " and Debian's chromium (apt-get install chromium)"
LIVE_SETTLE_S = 4.0  # a page that is ready but never still (a moving chair) is taken after this
# No toast over a picture. viser warns "Software WebGL rendering detected" (an orange-barred card
# over the scene's top-left) when the WebGL renderer string names SwiftShader, which it reads
# through WEBGL_debug_renderer_info: without that extension it skips the check (its own log says
# so). Any other toast (Mantine's notifications) is hidden by style.
NO_RENDERER_PROBE_JS = """
for (const Context of [WebGLRenderingContext, WebGL2RenderingContext]) {
  const getExtension = Context.prototype.getExtension;
  Context.prototype.getExtension = function (name) {
    return name === "WEBGL_debug_renderer_info" ? null : getExtension.call(this, name);
  };
}
"""
NO_TOASTS_CSS = '[class*="mantine-Notifications"], [class*="mantine-Notification-root"] { display: none !important; }'


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("screenshot", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--session", type=Path, metavar="S.mcap", help="review this session log")
    src.add_argument("--url", help="a running console's address")
    p.add_argument("--model", type=Path, metavar="MODEL.npz", help="with --session: the model's estimate too")
    p.add_argument("--out", type=Path, required=True, metavar="PNG", help="picture to write (folder created if missing)")
    p.add_argument("--width", type=int, default=1280, help="viewport width in px (default 1280)")
    p.add_argument("--height", type=int, default=800, help="viewport height in px (default 800)")
    p.add_argument("--timeout", type=float, default=60.0, metavar="S", help="give up after S seconds (default 60)")
    p.set_defaults(func=run)


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def with_fixed_dpr(url: str) -> str:
    """The console URL with ``fixedDpr=1``, so a picture has exactly the viewport's pixels."""
    if "fixedDpr=" in url:
        return url
    return url + ("&" if "?" in url else "?") + "fixedDpr=1"


def decode_png(png: bytes) -> np.ndarray:
    """PNG bytes → RGB uint8 array."""
    import cv2

    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]


def colour_fraction(rgb: np.ndarray, colour: tuple[int, int, int], *, tol: int = 12) -> float:
    """Share of pixels within ``tol`` of ``colour`` on every channel."""
    return float(np.all(np.abs(rgb.astype(np.int16) - np.array(colour)) <= tol, axis=-1).mean())


def map_drawn(rgb: np.ndarray, *, min_fraction: float = 1e-3) -> bool:
    """The scene has arrived once the map's walls are on screen."""
    return colour_fraction(rgb, WALL_RGB) >= min_fraction


def take_screenshot(url: str, out: str | Path, *, width: int = 1280, height: int = 800, timeout_s: float = 60.0,
                    ready: Callable[[np.ndarray], bool] | None = None, settle_s: float = 1.0,
                    toasts: bool = False) -> Path:
    """Open ``url`` in headless chromium and save a PNG once ``ready`` holds and the picture is stable.

    Without ``ready``, any non-uniform picture counts. Notices and toasts are kept off the picture
    unless ``toasts``. Raises InputError when chromium is missing or the page is not ready within
    ``timeout_s``.
    """
    require("screenshot", purpose="tandem screenshot", hint=CHROMIUM_HINT)
    if not Path(CHROMIUM).is_file():
        raise InputError(f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)")
    if width < 16 or height < 16:
        raise InputError(f"--width/--height must be at least 16 px, got {width}×{height}")
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    out = Path(out)
    ready = ready or (lambda rgb: bool(rgb.std() > 0))
    with tempfile.TemporaryDirectory(prefix="tandem-chromium-") as profile, sync_playwright() as pw:
        try:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, headless=False, args=list(CHROMIUM_ARGS),
                viewport={"width": width, "height": height}, device_scale_factor=1,
            )
        except PlaywrightError as exc:
            raise InputError(f"{CHROMIUM} did not start: {str(exc).splitlines()[0]}") from None
        try:
            if not toasts:
                context.add_init_script(NO_RENDERER_PROBE_JS)
            page = context.pages[0] if context.pages else context.new_page()
            page.goto(with_fixed_dpr(url), wait_until="load", timeout=timeout_s * 1000)
            if not toasts:
                page.add_style_tag(content=NO_TOASTS_CSS)
            deadline = time.monotonic() + timeout_s
            previous: np.ndarray | None = None
            stable_since: float | None = None
            ready_since: float | None = None
            while True:
                png = page.screenshot(timeout=timeout_s * 1000)
                rgb = decode_png(png)
                now = time.monotonic()
                is_ready = ready(rgb)
                ready_since = (ready_since if ready_since is not None else now) if is_ready else None
                if is_ready and previous is not None and np.array_equal(rgb, previous):
                    stable_since = stable_since if stable_since is not None else now
                    if now - stable_since >= settle_s:
                        break
                else:
                    stable_since = None
                if ready_since is not None and now - ready_since >= LIVE_SETTLE_S:
                    break  # a live console never holds still: drawn for this long is drawn
                if now > deadline:
                    raise InputError(f"{url}: the scene was not drawn within {timeout_s:g} s")
                previous = rgb
                time.sleep(POLL_S)
        except PlaywrightError as exc:
            raise InputError(f"{url}: {str(exc).splitlines()[0]}") from None
        finally:
            context.close()
    try:
        make_parent(out).write_bytes(png)
    except OSError as exc:
        raise InputError(f"{out}: cannot write ({exc.strerror or exc})") from None
    return out


def screenshot_session(session: str | Path, out: str | Path, *, model: str | Path | None = None,
                       width: int = 1280, height: int = 800, timeout_s: float = 60.0, toasts: bool = False) -> Path:
    """Serve the session's review on a free port, photograph it, stop the server."""
    require("screenshot", purpose="tandem screenshot", hint=CHROMIUM_HINT)
    from tandem.webui.review_app import open_review

    port = free_port()
    app = open_review(session, model=model, port=port)
    try:
        return take_screenshot(f"http://127.0.0.1:{port}/", out, width=width, height=height,
                               timeout_s=timeout_s, ready=map_drawn, toasts=toasts)
    finally:
        app.server.stop()


def run(args: argparse.Namespace) -> int:
    if args.session is not None:
        path = screenshot_session(args.session, args.out, model=args.model, width=args.width, height=args.height,
                                  timeout_s=args.timeout)
    else:
        path = take_screenshot(args.url, args.out, width=args.width, height=args.height, timeout_s=args.timeout,
                               ready=map_drawn)
    print(f"wrote {path}")
    return 0
