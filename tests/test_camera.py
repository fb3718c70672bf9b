"""The simulated front camera against the pinhole model, worked by hand per test."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tandem.chair_runtime.sim.camera import FrontCamera
from tandem.common.errors import InputError
from tandem.console.benchmarks.camera import demo_world
from tandem.map_tools.grid import OCCUPIED, OccupancyGrid

RES = 0.05
MOUNT = (0.5, 0.0, 1.1)
CHAIR = np.array([0.5, 4.0, 0.0])  # camera at (1.0, 4.0), looking along +x
CAM_X = 1.0
W, H = 320, 240
F = (W / 2) / np.tan(np.radians(70.0) / 2)  # pinhole focal length in px
CY = H / 2
RED, BLUE, BROWN = (200, 30, 30), (40, 60, 210), (150, 100, 50)

Block = tuple[float, float, float, float, tuple[int, int, int], float]  # x0, y0, x1, y1, rgb, height


def world(*blocks: Block, size: tuple[float, float] = (14.0, 8.0)) -> tuple[OccupancyGrid, np.ndarray, ...]:
    """An open floor with axis-aligned prisms (edges on cell boundaries)."""
    shape = (int(round(size[1] / RES)), int(round(size[0] / RES)))
    cells, colours, heights = np.zeros(shape, np.int8), np.zeros(shape + (3,), np.uint8), np.zeros(shape)
    for x0, y0, x1, y1, rgb, z in blocks:
        sl = np.s_[int(round(y0 / RES)): int(round(y1 / RES)), int(round(x0 / RES)): int(round(x1 / RES))]
        cells[sl], colours[sl], heights[sl] = OCCUPIED, rgb, z
    return OccupancyGrid(cells, RES), colours, heights


def wall_at(distance: float, rgb: tuple[int, int, int] = RED, z: float = 2.0) -> Block:
    """A wall across the whole map whose near face is ``distance`` ahead of the camera."""
    return (CAM_X + distance, 0.0, CAM_X + distance + 0.3, 8.0, rgb, z)


def camera(*blocks: Block, **options) -> FrontCamera:
    grid, colours, heights = world(*blocks)
    return FrontCamera(grid, colours=colours, heights=heights, mount=MOUNT, **options)


def is_colour(bgr: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """Pixels that are ``rgb`` under some shading factor (shading scales, so hue is kept)."""
    want = np.array(rgb[::-1], dtype=float)
    px = bgr.astype(float)
    cos = px @ want / (np.linalg.norm(px, axis=-1) * np.linalg.norm(want) + 1e-9)
    return cos > 0.999


def rows_where(mask: np.ndarray) -> tuple[int, int]:
    rows = np.flatnonzero(mask)
    assert rows.size, "colour not found in the column"
    assert np.all(np.diff(rows) == 1), "expected one contiguous span"
    return int(rows[0]), int(rows[-1])


def expected_rows(z_bottom_or_top: float, distance: float) -> float:
    """Image row (continuous) of a point at height z, ``distance`` ahead: c_y − f (z − z_cam) / d."""
    return CY - F * (z_bottom_or_top - MOUNT[2]) / distance


def test_image_shape_and_dtype() -> None:
    for width, height in [(320, 240), (400, 300)]:
        image = camera(wall_at(4.0), width=width, height=height).render(CHAIR)
        assert image.shape == (height, width, 3) and image.dtype == np.uint8


def test_wall_height_matches_pinhole_in_every_column() -> None:
    """A 2 m wall 4 m ahead spans c_y − f·0.9/4 … c_y + f·1.1/4, i.e. f·2/4 ≈ 114 px.

    A flat wall is at the same perpendicular distance in every column, so with the fish-eye
    correction its height is the same at the image edge (cos 35° would make it 18 % shorter).
    """
    image = camera(wall_at(4.0)).render(CHAIR)
    top, bottom = expected_rows(2.0, 4.0), expected_rows(0.0, 4.0)
    for column in [W // 2, 5, W - 6]:
        first, last = rows_where(is_colour(image[:, column], RED))
        assert abs(first - top) <= 1.0 and abs(last + 1 - bottom) <= 1.0
        assert abs((last + 1 - first) - F * 2.0 / 4.0) <= 2.0


def test_nearer_wall_looks_taller_in_proportion() -> None:
    heights = {}
    for distance in (3.0, 6.0):
        first, last = rows_where(is_colour(camera(wall_at(distance)).render(CHAIR)[:, W // 2], RED))
        heights[distance] = last + 1 - first
    assert heights[3.0] > heights[6.0]
    assert abs(heights[3.0] - F * 2.0 / 3.0) <= 2.0 and abs(heights[6.0] - F * 2.0 / 6.0) <= 2.0


def test_obstacle_ahead_is_centred_in_its_colour_and_bgr() -> None:
    box = (CAM_X + 4.0, 3.8, CAM_X + 4.4, 4.2, BLUE, 1.0)  # 0.4 m wide, 4 m ahead
    image = camera(box, wall_at(9.0)).render(CHAIR)
    row = int(expected_rows(0.5, 4.0))  # half-way up the box's face
    blue_columns = np.flatnonzero(is_colour(image[row], BLUE))
    # ±0.2 m at 4 m → ±f·0.05 ≈ ±11.4 px around the centre.
    half = F * 0.2 / 4.0
    assert abs(blue_columns.min() - (W / 2 - half)) <= 1.5
    assert abs(blue_columns.max() + 1 - (W / 2 + half)) <= 1.5
    b, g, r = image[row, W // 2].astype(int)
    assert b > r and b > g  # BGR output of an RGB cell colour


def test_turning_left_moves_the_world_right() -> None:
    """REP-103: yaw +0.3 rad (left) puts an obstacle ahead at the bearing it now has, to the right.

    The camera swings with the chair (0.5 m ahead of the axle), so the bearing is recomputed from
    its new position; column = W/2 − f tan(bearing).
    """
    box = (CAM_X + 4.0, 3.8, CAM_X + 4.4, 4.2, BLUE, 1.0)
    cam = camera(box, wall_at(9.0))
    yaw = 0.3
    cam_xy = CHAIR[:2] + 0.5 * np.array([np.cos(yaw), np.sin(yaw)])
    bearing = np.arctan2(4.0 - cam_xy[1], CAM_X + 4.0 - cam_xy[0]) - yaw
    column = int(W / 2 - F * np.tan(bearing))
    straight, turned = cam.render(CHAIR), cam.render(CHAIR + [0.0, 0.0, yaw])
    row = int(expected_rows(0.5, 4.0))
    assert is_colour(straight[row, W // 2], BLUE) and not is_colour(turned[row, W // 2], BLUE)
    assert column > W / 2 + 60 and is_colour(turned[row, column], BLUE)
    assert np.mean(np.abs(straight.astype(int) - turned.astype(int))) > 5


def test_wall_shows_over_a_desk_and_desk_top_is_drawn() -> None:
    """Desk 0.75 m high, front face 2 m and back edge 2.8 m ahead; 2 m wall 5 m ahead.

    Centre column, top to bottom: wall from c_y − f·0.9/5 down to where the desk top's far edge
    hides it, c_y + f·0.35/2.8; then the desk (top, then front face) to the image bottom.
    """
    desk = (CAM_X + 2.0, 3.0, CAM_X + 2.8, 5.0, BROWN, 0.75)
    image = camera(desk, wall_at(5.0)).render(CHAIR)
    column = image[:, W // 2]
    wall_first, wall_last = rows_where(is_colour(column, RED))
    desk_first, desk_last = rows_where(is_colour(column, BROWN))
    assert abs(wall_first - expected_rows(2.0, 5.0)) <= 1.0
    assert abs(wall_last + 1 - expected_rows(0.75, 2.8)) <= 1.0
    assert desk_first == wall_last + 1 and desk_last == H - 1
    # The desk's front face starts at c_y + f·0.35/2; above it, the (brighter) top face.
    front = np.flatnonzero(np.diff(column[desk_first:, 0].astype(int)))
    assert front.size == 1 and abs(desk_first + front[0] + 1 - expected_rows(0.75, 2.0)) <= 1.0
    assert column[desk_first, 0] > column[H - 1, 0]


def test_plain_ros_map_renders_grey_two_metre_walls() -> None:
    grid, _, _ = world(wall_at(4.0))
    image = FrontCamera(grid, mount=MOUNT).render(CHAIR)
    column = image[:, W // 2].astype(int)
    grey = (column[:, 0] == column[:, 1]) & (column[:, 1] == column[:, 2])
    first, last = rows_where(grey)
    assert abs((last + 1 - first) - F * 2.0 / 4.0) <= 2.0


def test_jpeg_decodes_to_the_same_picture() -> None:
    cam = camera(wall_at(4.0))
    decoded = cv2.imdecode(np.frombuffer(cam.render_jpeg(CHAIR, quality=90), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (H, W, 3)
    assert np.mean(np.abs(decoded.astype(int) - cam.render(CHAIR).astype(int))) < 4.0


def test_bad_input_is_named() -> None:
    grid, colours, heights = world(wall_at(4.0))
    with pytest.raises(InputError, match="colours"):
        FrontCamera(grid, colours=colours[:-1])
    with pytest.raises(InputError, match="heights"):
        FrontCamera(grid, heights=heights[:, :-1])
    with pytest.raises(InputError, match="hfov_deg"):
        FrontCamera(grid, hfov_deg=180.0)
    cam = FrontCamera(grid)
    with pytest.raises(InputError, match="chair_pose"):
        cam.render(np.array([1.0, 2.0]))
    with pytest.raises(InputError, match="quality"):
        cam.render_jpeg(CHAIR, quality=0)


def test_sample_render_of_the_demo_room() -> None:
    """Kept at /tmp/camera_sample.png for a look; ceiling above the horizon, floor below."""
    grid, colours, heights = demo_world()
    image = FrontCamera(grid, colours=colours, heights=heights).render(np.array([1.5, 3.0, 0.15]))
    assert cv2.imwrite("/tmp/camera_sample.png", image)
    assert np.all(image[0, :, 0] > 200)  # light ceiling across the top row
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50


def test_image_is_invariant_to_moving_map_and_chair_together() -> None:
    """The map frame is arbitrary: a rotated, shifted grid origin with the chair moved alike sees the same."""
    box = (CAM_X + 3.0, 3.6, CAM_X + 3.6, 4.4, BLUE, 0.8)
    grid, colours, heights = world(box, wall_at(6.0))
    yaw, shift = 0.7, np.array([-2.0, 3.0])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    moved = OccupancyGrid(grid.cells, RES, (*shift, yaw))
    pose = np.array([*(rot @ CHAIR[:2] + shift), CHAIR[2] + yaw])
    options = dict(colours=colours, heights=heights, mount=MOUNT)
    here = FrontCamera(grid, **options).render(CHAIR).astype(int)
    there = FrontCamera(moved, **options).render(pose).astype(int)
    assert np.mean(np.abs(here - there) > 2) < 0.001  # float rounding may flip a boundary pixel


def test_the_live_camera_renders_in_a_process_of_its_own_the_same_frame() -> None:
    """The runtime's camera view renders in a child process (its ray casting off the chair's GIL):
    the same JPEG as rendering here, the process gone once closed, a dead renderer an error."""
    import multiprocessing as mp

    from tandem.chair_runtime.session import SessionConfig, load_setting
    from tandem.chair_runtime.sim.lab import SimChairIO, session_rngs

    lab = SimChairIO(load_setting(SessionConfig()), chair=SessionConfig().chair, rngs=session_rngs(0, 1), camera=True)
    view = lab.camera_view()
    try:
        assert view.render_jpeg() == lab.render_jpeg()  # same camera, same pose, same encoder
        (child,) = mp.active_children()
        assert child.name == "tandem-camera"
        child.kill()
        child.join()
        with pytest.raises(RuntimeError, match="camera renderer process exited"):
            view.render_jpeg()
        assert view.render_jpeg()[:2] == b"\xff\xd8"  # the next frame starts a new renderer
    finally:
        view.close()
    assert not mp.active_children()
