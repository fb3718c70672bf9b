"""`tandem screenshot --session`: Debian's headless chromium draws the review's map, trajectory and density."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.console.screenshot_cmd import CHROMIUM, WALL_RGB, colour_fraction, decode_png, with_fixed_dpr
from tandem.console.cli import main

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "screenshots"

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).is_file(),
                                reason=f"{CHROMIUM} missing: `make browser` (apt-get install chromium) installs it")


@pytest.fixture(scope="module")
def shot(tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    session = tmp_path_factory.mktemp("shot") / "s1.mcap"
    run_session(SessionConfig(laps=1, max_lap_time_s=90.0), out=session)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    out = ARTIFACTS / "review_lab_figure8.png"
    assert main(["screenshot", "--session", str(session), "--out", str(out), "--width", "1100", "--height", "720"]) == 0
    rgb = decode_png(out.read_bytes())
    assert rgb.shape == (720, 1100, 3)  # ?fixedDpr=1: exactly the viewport
    return rgb.astype(np.int16)


def test_map_trajectory_and_density_are_visible(shot: np.ndarray) -> None:
    r, g, b = shot[..., 0], shot[..., 1], shot[..., 2]
    free = colour_fraction(shot, (254, 254, 254), tol=0)  # occupancy_image's free colour (the page is 255)
    walls = colour_fraction(shot, WALL_RGB, tol=12)
    heat = float(((r > 200) & (r - g > 50) & (r - b > 50)).mean())  # the "Reds" density
    trajectory = float(((g - r > 30) & (b - r > 30) & (np.abs(b - g) < 40)).mean())  # viridis, lit
    assert free > 0.03 and walls > 0.003 and heat > 0.001 and trajectory > 0.0005, (free, walls, heat, trajectory)


# Where viser's "Software WebGL rendering detected" card sits at 1100 × 720, over the scene's
# top-left: its orange bar is the strip x ≈ 18–22, y ≈ 15–145 (measured on a picture taken with
# toasts on). Nothing else on the page draws an orange strip there.
NOTICE_BAR = (slice(20, 140), slice(18, 22))


def notice_bar(rgb: np.ndarray) -> float:
    """The share of the notice bar's place that is its orange."""
    r, g, b = (rgb[NOTICE_BAR][..., k].astype(np.int16) for k in range(3))
    return float(((r > 200) & (g > 80) & (g < 170) & (b < 80)).mean())


def test_no_notice_over_the_picture(shot: np.ndarray, tmp_path_factory: pytest.TempPathFactory) -> None:
    assert notice_bar(shot) < 0.05
    # … where the same review, photographed with toasts allowed, shows the notice.
    from tandem.console.screenshot_cmd import screenshot_session

    session = next(Path(tmp_path_factory.getbasetemp()).glob("shot*/s1.mcap"))
    noisy = tmp_path_factory.mktemp("noisy") / "with_toasts.png"
    screenshot_session(session, noisy, width=1100, height=720, toasts=True)
    assert notice_bar(decode_png(noisy.read_bytes())) > 0.8


def test_map_is_not_mirrored(shot: np.ndarray) -> None:
    """The lab's desk (x ≈ 7.6, y ≈ 5.55) is in the map's top-right corner in the +y-up view."""
    import cv2

    free = np.all(shot == 254, axis=-1).astype(np.uint8)  # the map's free floor, as one blob
    _, _, stats, _ = cv2.connectedComponentsWithStats(free)
    x, y, w, h = stats[1 + np.argmax(stats[1:, cv2.CC_STAT_AREA]), :4]
    top, bottom, left, right = y, y + h, x, x + w
    dark = np.all(np.abs(shot - np.array(WALL_RGB)) <= 12, axis=-1)
    quarter, mid_x = (bottom - top) // 4, (left + right) // 2
    inset = (bottom - top) // 12  # keep the walls out; the obstacles lie in the middle half
    top_right = dark[top + inset:top + quarter, mid_x:right - inset].mean()
    bottom_right = dark[bottom - quarter:bottom - inset, mid_x:right - inset].mean()
    assert top_right > 0.02 > bottom_right, (top_right, bottom_right)


def test_fixed_dpr_is_added_once() -> None:
    assert with_fixed_dpr("http://h:1/") == "http://h:1/?fixedDpr=1"
    assert with_fixed_dpr("http://h:1/?a=2") == "http://h:1/?a=2&fixedDpr=1"
    assert with_fixed_dpr("http://h:1/?fixedDpr=2") == "http://h:1/?fixedDpr=2"
