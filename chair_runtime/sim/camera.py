"""Simulated front camera: a first-person view of the occupancy-grid world by column ray casting.

The world is 2.5-D: every occupied cell is a vertical prism standing on the floor, of the cell's
height and colour. For image column ``i`` (pixel centre ``x_i = i + 0.5 − W/2``) a ray leaves the
camera at bearing ``α_i = atan2(−x_i, f)`` (left of the image is positive yaw, REP-103), with the
pinhole focal length ``f = (W/2) / tan(hfov/2)`` in pixels (square pixels, horizon at ``c_y = H/2``,
no pitch). A prism face at perpendicular distance ``d = t·cos α_i`` (``t`` along the ray; the cosine
removes the fish-eye bulge) with top at ``z_top`` covers the image rows

    y_top = c_y − f (z_top − z_cam) / d,        y_bottom = c_y + f z_cam / d,

so it is ``f · z_top / d`` pixels tall. The floor pixel in row ``y`` lies at ``d = f z_cam / (y − c_y)``.

Rays are cast by ``map_tools.raycast.march_rays``, which returns the exact distance to
the boundary of the first occupied cell; the hit point then tells which cell and which face (x or
y: whichever grid coordinate is integral there) was hit. Lower prisms (a desk) do not hide what
stands behind them: the ray is continued from where it leaves the prism (marched on the complement
grid, where obstacles are free space and free space is obstacle) and the layers, each a vertical
span per column, are painted far to near over the floor and ceiling.
"""

from __future__ import annotations

import cv2
import numpy as np

from tandem.map_tools.raycast import march_rays
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid

DEFAULT_GREY_RGB = (150, 150, 150)
DEFAULT_HEIGHT_M = 2.0
# Light from above: tops brightest, x-faces darker, y-faces darker still, so corners and edges
# read (the classic Wolfenstein cue).
TOP_SHADE = 1.0
X_FACE_SHADE = 0.85
Y_FACE_SHADE = 0.62
# Colours darken linearly to this fraction at max_range (depth cue; keeps hue, so tests can read it).
FAR_SHADE = 0.35
NEAR_PLANE_M = 0.05
FLOOR_TILE_M = 1.0
FLOOR_RGB = ((124, 112, 98), (150, 138, 122))  # checker tones
CEILING_RGB = ((222, 224, 228), (176, 180, 188))  # top of image → horizon
FLOOR_FADE_M = 12.0  # the checker fades to its mean by here (tiles < 2 px would alias)
_NUDGE_M = 1e-6  # restart a ray this far past a boundary so it starts inside the entered cell


class FrontCamera:
    """Renders what a camera on the chair sees, as a BGR image (OpenCV order) or JPEG bytes.

    ``colours`` is (H, W, 3) uint8 **RGB** per grid cell and ``heights`` (H, W) metres per cell, as
    ``World.appearance`` gives them; without them every occupied cell is grey and 2 m tall, so any
    ROS map renders. ``mount`` is the camera's (x, y, z) in base_link; it looks straight ahead.
    ``layers`` bounds how many prisms one ray sees past (desk → partition → wall is three).
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        *,
        colours: np.ndarray | None = None,
        heights: np.ndarray | None = None,
        width: int = 320,
        height: int = 240,
        hfov_deg: float = 70.0,
        mount: tuple[float, float, float] = (0.5, 0.0, 1.1),
        max_range: float = 20.0,
        layers: int = 3,
    ) -> None:
        if not isinstance(grid, OccupancyGrid):
            raise InputError(f"camera: grid must be an OccupancyGrid, got {type(grid).__name__}")
        if int(width) < 8 or int(height) < 8:
            raise InputError(f"camera: width and height must be at least 8 px, got {width}×{height}")
        if not 0.0 < hfov_deg < 180.0:
            raise InputError(f"camera: hfov_deg must lie in (0, 180), got {hfov_deg}")
        mount_arr = np.asarray(mount, dtype=float)
        if mount_arr.shape != (3,) or not np.all(np.isfinite(mount_arr)) or mount_arr[2] <= 0:
            raise InputError(f"camera: mount must be finite (x, y, z) with z > 0, got {mount}")
        if not np.isfinite(max_range) or max_range <= 0:
            raise InputError(f"camera: max_range must be > 0, got {max_range}")
        if int(layers) < 1:
            raise InputError(f"camera: layers must be at least 1, got {layers}")

        self.grid = grid
        self.width, self.height = int(width), int(height)
        self.mount = mount_arr
        self.max_range = float(max_range)
        self.layers = int(layers)
        self._colours_bgr = _cell_colours(grid, colours)[..., ::-1].astype(np.float32)
        self._heights = _cell_heights(grid, heights)
        occupied = grid.occupied
        self._tallest = float(self._heights[occupied].max()) if occupied.any() else 0.0
        self._complement: OccupancyGrid | None = None  # built on the first see-through ray

        # Pinhole geometry, fixed per camera.
        self.focal_px = (self.width / 2) / np.tan(np.radians(hfov_deg) / 2)
        self._cy = self.height / 2
        x_c = np.arange(self.width) + 0.5 - self.width / 2
        self._bearings = np.arctan2(-x_c, self.focal_px)  # (W,) column bearing, + = left
        self._cos_bearings = np.cos(self._bearings)
        self._row_centres = (np.arange(self.height) + 0.5)[:, None]  # (H, 1)
        self._background = self._ceiling_band()
        self._floor = self._floor_geometry(x_c)

    # -- public ----------------------------------------------------------------------------
    def render(self, chair_pose: np.ndarray) -> np.ndarray:
        """The view from ``chair_pose`` = (x, y, yaw) of base_link in the map frame: (H, W, 3) BGR uint8."""
        pose = np.asarray(chair_pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise InputError(f"camera: chair_pose must be a finite (x, y, yaw), got {chair_pose!r}")
        c, s = np.cos(pose[2]), np.sin(pose[2])
        mx, my = self.mount[0], self.mount[1]
        cam_xy = pose[:2] + np.array([c * mx - s * my, s * mx + c * my])

        image = self._background.copy()
        self._paint_floor(image, cam_xy, pose[2])
        self._paint_prisms(image, self._cast(cam_xy, pose[2]))
        return image

    def render_jpeg(self, chair_pose: np.ndarray, quality: int = 80) -> bytes:
        """``render`` encoded as JPEG, for the console's camera panel."""
        if not 1 <= int(quality) <= 100:
            raise InputError(f"camera: JPEG quality must lie in 1 … 100, got {quality}")
        ok, buf = cv2.imencode(".jpg", self.render(chair_pose), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:
            raise RuntimeError("cv2.imencode failed to encode the camera frame")
        return buf.tobytes()

    # -- ray casting -----------------------------------------------------------------------
    def _cast(self, cam_xy: np.ndarray, yaw: float) -> list[tuple[np.ndarray, ...]]:
        """Prism hits per layer, nearest first: (columns, t in, t out, col, row, x_face).

        ``t out`` (where the ray leaves the prism, inf if not traced) is only needed for prisms one
        can see over; it also bounds their visible top face.
        """
        angles = yaw + self._bearings
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        columns = np.arange(self.width)
        start = np.zeros(self.width)  # where along each still-open ray the next march begins
        layers = []
        for layer in range(self.layers):
            t = start + self._march(self.grid, cam_xy, dirs[columns], angles[columns], start)
            hit = t <= self.max_range
            columns, t = columns[hit], t[hit]
            col, row, x_face = self._hit_cells(cam_xy, dirs[columns], t)
            # More of the ray shows over a prism lower than the camera or than the tallest prism
            # (a farther prism can project above its top); anything else hides the rest.
            z_top = self._heights[row, col]
            see_over = (z_top < self.mount[2]) | (z_top < self._tallest)
            if layer == self.layers - 1:
                see_over = z_top < self.mount[2]  # only its top face still needs the exit
            t_out = np.full(t.shape, np.inf)
            over = columns[see_over]
            t_out[see_over] = t[see_over] + self._march(
                self._complement_grid(), cam_xy, dirs[over], angles[over], t[see_over]
            )
            layers.append((columns, t, t_out, col, row, x_face))
            # A prism running off the map edge (t_out = inf) hides the rest of its ray.
            through = np.isfinite(t_out)
            columns, start = columns[through], t_out[through]
            if columns.size == 0:
                break
        return layers

    def _march(
        self, grid: OccupancyGrid, cam_xy: np.ndarray, dirs: np.ndarray, angles: np.ndarray, start: np.ndarray
    ) -> np.ndarray:
        """Distance from ``start`` along each ray to the next obstacle of ``grid`` (inf if none)."""
        origins = cam_xy + (start + _NUDGE_M)[:, None] * dirs
        return _NUDGE_M + march_rays(grid, origins, angles, self.max_range)

    def _hit_cells(self, cam_xy: np.ndarray, dirs: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(col, row, x_face) of the cells the rays enter at distance ``t``.

        On the boundary one grid coordinate is an integer: the u (column) one for an x-face.
        """
        g = self.grid
        cos_o, sin_o = np.cos(g.origin[2]), np.sin(g.origin[2])
        p = cam_xy + t[:, None] * dirs - np.array(g.origin[:2])
        u = (cos_o * p[:, 0] + sin_o * p[:, 1]) / g.resolution
        v = (-sin_o * p[:, 0] + cos_o * p[:, 1]) / g.resolution
        x_face = np.abs(u - np.round(u)) <= np.abs(v - np.round(v))
        colrow = g.world_to_cell(cam_xy + (t + _NUDGE_M)[:, None] * dirs)
        return colrow[:, 0], colrow[:, 1], x_face

    def _complement_grid(self) -> OccupancyGrid:
        """The grid with obstacles and free space swapped: marching it inside a prism finds its exit."""
        if self._complement is None:
            g = self.grid
            cells = np.where(g.occupied, 0, 100).astype(np.int8)
            self._complement = OccupancyGrid(cells, g.resolution, g.origin)
        return self._complement

    # -- painting --------------------------------------------------------------------------
    def _paint_prisms(self, image: np.ndarray, layers: list[tuple[np.ndarray, ...]]) -> None:
        """Painter's algorithm, far layers first so nearer ones cover them.

        Painted as a label image (which palette colour covers each pixel; the palette holds each
        layer's side and top colour per column) so the 3-channel copy happens once.
        """
        y = self._row_centres  # (H, 1)
        label = np.full((self.height, self.width), -1, dtype=np.int32)
        palette = np.zeros((2 * len(layers) * self.width, 3), dtype=np.uint8)
        for i, layer in enumerate(reversed(layers)):
            y_far_top, y_top, y_bottom, side, top = self._project(*layer)
            side_ids = 2 * i * self.width + np.arange(self.width, dtype=np.int32)
            top_ids = side_ids + self.width
            palette[side_ids], palette[top_ids] = side, top
            np.copyto(label, top_ids, where=(y >= y_far_top) & (y < y_top))
            np.copyto(label, side_ids, where=(y >= y_top) & (y < y_bottom))
        covered = label >= 0
        image[covered] = palette[label[covered]]

    def _project(
        self,
        columns: np.ndarray,
        t_in: np.ndarray,
        t_out: np.ndarray,
        col: np.ndarray,
        row: np.ndarray,
        x_face: np.ndarray,
    ) -> tuple[np.ndarray, ...]:
        """One layer's image rows and colours per column (W,): (y_far_top, y_top, y_bottom, side, top).

        The side face spans y_top … y_bottom; a prism lower than the camera also shows its top face
        from y_top up to y_far_top, its far edge at ``t_out``. Columns without a hit get empty spans.
        """
        y_far_top, y_top, y_bottom = (np.full(self.width, np.inf) for _ in range(3))
        side, top = np.zeros((self.width, 3), np.uint8), np.zeros((self.width, 3), np.uint8)
        cos_b = self._cos_bearings[columns]
        d_in = np.maximum(t_in * cos_b, NEAR_PLANE_M)  # perpendicular distance: no fish-eye
        d_out = np.maximum(np.where(np.isfinite(t_out), t_out, t_in) * cos_b, NEAR_PLANE_M)
        rise = self._heights[row, col] - self.mount[2]  # prism top relative to the camera
        y_top[columns] = self._cy - self.focal_px * rise / d_in
        y_far_top[columns] = np.minimum(y_top[columns], self._cy - self.focal_px * rise / d_out)
        y_bottom[columns] = self._cy + self.focal_px * self.mount[2] / d_in
        base = self._colours_bgr[row, col] * self._distance_shade(t_in)[:, None]
        side[columns] = base * np.where(x_face, X_FACE_SHADE, Y_FACE_SHADE)[:, None]
        top[columns] = base * TOP_SHADE
        return y_far_top, y_top, y_bottom, side, top

    def _paint_floor(self, image: np.ndarray, cam_xy: np.ndarray, yaw: float) -> None:
        """Checker floor of 1 m tiles fixed to the grid (aligned with its walls, independent of
        where the map frame is), so turning and driving are visible."""
        first_row, forward, left, base, swing = self._floor
        x0, y0, yaw0 = self.grid.origin
        c0, s0 = np.cos(yaw0), np.sin(yaw0)
        u0 = c0 * (cam_xy[0] - x0) + s0 * (cam_xy[1] - y0)  # camera in the grid frame
        v0 = -s0 * (cam_xy[0] - x0) + c0 * (cam_xy[1] - y0)
        c, s = np.cos(yaw - yaw0), np.sin(yaw - yaw0)
        u = u0 + c * forward - s * left
        v = v0 + s * forward + c * left
        parity = (np.floor(u / FLOOR_TILE_M) + np.floor(v / FLOOR_TILE_M)) % 2  # 0 or 1
        image[first_row:] = (base + (2 * parity - 1)[..., None] * swing).astype(np.uint8)

    def _distance_shade(self, t: np.ndarray) -> np.ndarray:
        return 1.0 - (1.0 - FAR_SHADE) * np.clip(t / self.max_range, 0.0, 1.0)

    # -- fixed per camera ------------------------------------------------------------------
    def _ceiling_band(self) -> np.ndarray:
        """The image background: a ceiling gradient from the top row to the horizon (BGR)."""
        top, horizon = (np.array(c[::-1], dtype=float) for c in CEILING_RGB)
        w = np.clip(self._row_centres / self._cy, 0.0, 1.0)[..., None]  # (H, 1, 1)
        band = (1 - w) * top + w * horizon
        return np.broadcast_to(band, (self.height, self.width, 3)).astype(np.uint8)

    def _floor_geometry(self, x_c: np.ndarray) -> tuple:
        """Per floor pixel: camera-frame (forward, left) of the floor point it sees and its tones.

        Row y below the horizon sees the floor at perpendicular distance d = f z_cam / (y − c_y);
        column x_c sees it ``−x_c d / f`` to the left.
        """
        centres = self._row_centres[:, 0]
        first_row = int(np.searchsorted(centres, self._cy, side="right"))
        forward = self.focal_px * self.mount[2] / (centres[first_row:] - self._cy)  # (R,)
        left = -forward[:, None] * x_c[None, :] / self.focal_px  # (R, W)
        along = forward[:, None] / self._cos_bearings[None, :]  # distance along the ray
        dark, light = (np.array(c[::-1], dtype=float) for c in FLOOR_RGB)
        shade = self._distance_shade(along)[..., None]
        contrast = np.clip(1.0 - along / FLOOR_FADE_M, 0.0, 1.0)[..., None]
        base = (dark + light) / 2 * shade
        swing = (light - dark) / 2 * contrast * shade
        return first_row, forward[:, None], left, base, swing


def _cell_colours(grid: OccupancyGrid, colours: np.ndarray | None) -> np.ndarray:
    if colours is None:
        return np.broadcast_to(np.array(DEFAULT_GREY_RGB, dtype=np.uint8), (grid.height, grid.width, 3))
    colours = np.asarray(colours)
    if colours.shape != (grid.height, grid.width, 3):
        raise InputError(f"camera: colours must be ({grid.height}, {grid.width}, 3) RGB, got {colours.shape}")
    if colours.dtype != np.uint8:
        raise InputError(f"camera: colours must be uint8, got {colours.dtype}")
    return colours


def _cell_heights(grid: OccupancyGrid, heights: np.ndarray | None) -> np.ndarray:
    if heights is None:
        return np.full(grid.cells.shape, DEFAULT_HEIGHT_M)
    heights = np.asarray(heights, dtype=float)
    if heights.shape != grid.cells.shape:
        raise InputError(f"camera: heights must be {grid.cells.shape} metres per cell, got {heights.shape}")
    if not np.all(np.isfinite(heights[grid.occupied])) or np.any(heights[grid.occupied] <= 0):
        raise InputError("camera: heights of occupied cells must be finite and > 0")
    return heights
