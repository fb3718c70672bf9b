"""Assistance density (paper Fig. 9): where on the map assistance was given, and how much.

    D(b) = (G_σ ∗ H)(b),   H(b) = Σᵢ wᵢ · [xᵢ ∈ b],   wᵢ = ‖assistanceᵢ‖

H is a magnitude-weighted 2-D histogram of the chair positions on bins of the map's own frame
(the same origin, yaw and row order as the OccupancyGrid, row 0 at the bottom), but coarser
(0.1 m by default). G_σ is a Gaussian with σ in metres (``scipy.ndimage.gaussian_filter``, zero
outside the map). Samples are uniform in time (20 Hz), so a count is a duration and D is
"assistance × time" per bin.

Compare a ground truth (the human's HIP2) with a model estimate in two ways. *Location*: the
histogram intersection of the two sum-normalised densities (1 = same places, 0 = disjoint).
*Amount*: the ratio of their total masses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.render import grid_image, save_figure

DEFAULT_BIN_M = 0.1
DEFAULT_SIGMA_M = 0.25
NORMALISATIONS: tuple[str, ...] = ("sum", "max", "none")


@dataclass(frozen=True)
class DensityGeometry:
    """Bins of ``bin_m`` metres over a map: ``origin`` (x, y, yaw) of the lower-left corner, (rows, cols)."""

    origin: tuple[float, float, float]
    bin_m: float
    rows: int
    cols: int

    @classmethod
    def from_grid(cls, grid: OccupancyGrid, bin_m: float = DEFAULT_BIN_M) -> DensityGeometry:
        """The grid's footprint cut into bins of ``bin_m``. The last row and column may overhang the map."""
        if not (math.isfinite(bin_m) and bin_m > 0):
            raise InputError(f"density bin size must be > 0 m, got {bin_m!r}")
        cols = math.ceil(grid.width * grid.resolution / bin_m - 1e-9)
        rows = math.ceil(grid.height * grid.resolution / bin_m - 1e-9)
        return cls(origin=tuple(grid.origin), bin_m=float(bin_m), rows=rows, cols=cols)  # type: ignore[arg-type]

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) before the origin yaw, as matplotlib's ``imshow`` wants."""
        x0, y0, _ = self.origin
        return (x0, x0 + self.cols * self.bin_m, y0, y0 + self.rows * self.bin_m)

    def bin_index(self, xy: np.ndarray) -> np.ndarray:
        """Map-frame points (…, 2) → integer (col, row) bins (may lie outside)."""
        xy = np.asarray(xy, dtype=float)
        x0, y0, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = xy[..., 0] - x0, xy[..., 1] - y0
        u = (c * dx + s * dy) / self.bin_m
        v = (-s * dx + c * dy) / self.bin_m
        return np.stack([np.floor(u), np.floor(v)], axis=-1).astype(np.int64)


def _positions(positions: np.ndarray) -> np.ndarray:
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise InputError(f"density positions must be (n, 2) or (n, 3) poses, got shape {p.shape}")
    if not np.isfinite(p[:, :2]).all():
        raise InputError("density positions must be finite")
    return p[:, :2]


def assistance_density(
    positions: np.ndarray,
    weights: np.ndarray,
    geometry: DensityGeometry,
    *,
    sigma_m: float = DEFAULT_SIGMA_M,
    normalise: str = "sum",
) -> np.ndarray:
    """Magnitude-weighted, Gaussian-smoothed density (rows, cols), with row 0 at the map's bottom.

    ``weights`` is ‖assistance‖ per sample (n,), and samples off the map are dropped.
    ``normalise``: "sum" gives Σ = 1 (where assistance went). "max" gives a peak of 1. "none"
    keeps the units, weight × samples per bin, so amounts compare between sessions logged at the
    same rate. With no assistance the density is all zeros.
    """
    xy = _positions(positions)
    w = np.asarray(weights, dtype=float)
    if w.shape != (xy.shape[0],):
        raise InputError(f"density weights must have shape ({xy.shape[0]},), got {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0).all()):
        raise InputError("density weights must be finite and >= 0")
    if not (math.isfinite(sigma_m) and sigma_m >= 0):
        raise InputError(f"density sigma must be >= 0 m, got {sigma_m!r}")
    if normalise not in NORMALISATIONS:
        raise InputError(f"density normalise must be one of {NORMALISATIONS}, got {normalise!r}")

    cr = geometry.bin_index(xy)
    inside = (cr[:, 0] >= 0) & (cr[:, 0] < geometry.cols) & (cr[:, 1] >= 0) & (cr[:, 1] < geometry.rows)
    flat = cr[inside, 1] * geometry.cols + cr[inside, 0]
    hist = np.bincount(flat, weights=w[inside], minlength=geometry.rows * geometry.cols).reshape(geometry.shape)
    density = gaussian_filter(hist, sigma_m / geometry.bin_m, mode="constant") if sigma_m > 0 else hist
    scale = {"sum": density.sum(), "max": density.max(), "none": 1.0}[normalise]
    return density / scale if scale > 0 else density


def density_rgba(
    density: np.ndarray,
    *,
    colormap: str = "Reds",
    alpha_max: float = 0.8,
    vmax: float | None = None,
    threshold: float = 0.02,
) -> np.ndarray:
    """RGBA uint8 overlay (rows, cols, 4), in the same row order as the density (bottom row first).

    Opacity grows with density/vmax (vmax defaults to the peak; share it between densities so
    their amounts compare), and so does the colour, through a matplotlib colormap, or, for a
    ``#rrggbb`` colour, one hue whose opacity alone carries the amount (what the live console
    draws: a chair or an assistant's computer needs no matplotlib). Bins below
    ``threshold``·vmax are fully transparent.
    """
    d = np.asarray(density, dtype=float)
    if d.ndim != 2:
        raise InputError(f"density must be a 2-D array, got shape {d.shape}")
    if not 0.0 <= alpha_max <= 1.0:
        raise InputError(f"alpha_max must lie in [0, 1], got {alpha_max!r}")
    top = float(d.max()) if vmax is None else float(vmax)
    v = np.clip(d / top, 0.0, 1.0) if top > 0 else np.zeros_like(d)
    if colormap.startswith("#"):
        rgba = np.empty(v.shape + (4,))
        rgba[..., :3] = hex_rgb(colormap)
    else:
        import matplotlib

        try:
            cmap = matplotlib.colormaps[colormap]
        except KeyError:
            raise InputError(f"unknown colormap {colormap!r}") from None
        rgba = cmap(v)
    rgba[..., 3] = np.where(v >= threshold, alpha_max * v, 0.0)
    return np.round(rgba * 255.0).astype(np.uint8)


def hex_rgb(colour: str) -> np.ndarray:
    """``#rrggbb`` → (3,) floats in [0, 1]."""
    if len(colour) != 7 or not colour.startswith("#"):
        raise InputError(f"colour must be #rrggbb, got {colour!r}")
    try:
        return np.array([int(colour[k:k + 2], 16) for k in (1, 3, 5)]) / 255.0
    except ValueError:
        raise InputError(f"colour must be #rrggbb, got {colour!r}") from None


@dataclass(frozen=True)
class DensitySimilarity:
    """How well an estimate matches a reference: where (intersection, correlation) and how much (mass_ratio)."""

    intersection: float  # Σ min(â, b̂) of the sum-normalised densities: 1 same places, 0 disjoint
    correlation: float  # Pearson r over bins (NaN if either density is constant)
    mass_ratio: float  # Σ estimate / Σ reference (inf if the reference is empty)


def density_similarity(reference: np.ndarray, estimate: np.ndarray) -> DensitySimilarity:
    """Compare two densities on the same bins (give unnormalised ones for a meaningful mass ratio)."""
    a, b = np.asarray(reference, dtype=float), np.asarray(estimate, dtype=float)
    if a.shape != b.shape:
        raise InputError(f"densities to compare differ in shape: {a.shape} vs {b.shape}")
    sa, sb = a.sum(), b.sum()
    intersection = float(np.minimum(a / sa, b / sb).sum()) if sa > 0 and sb > 0 else float("nan")
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = float(np.corrcoef(a.ravel(), b.ravel())[0, 1]) if a.std() > 0 and b.std() > 0 else float("nan")
        mass_ratio = float(sb / sa) if sa > 0 else (float("nan") if sb == 0 else float("inf"))
    return DensitySimilarity(intersection=intersection, correlation=correlation, mass_ratio=mass_ratio)


def render_density_figure(
    grid: OccupancyGrid,
    densities: Mapping[str, np.ndarray],
    trajectory: np.ndarray | None,
    out_path: str | Path,
    *,
    bin_m: float = DEFAULT_BIN_M,
    colormap: str = "Reds",
    alpha_max: float = 0.85,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Fig. 9: one panel per density (e.g. ground truth | model), each with the map and the trajectory.

    All panels share one colour scale, so a darker red means more assistance in every panel.
    """
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.transforms import Affine2D

    if not densities:
        raise InputError("render_density_figure: no densities to draw")
    geometry = DensityGeometry.from_grid(grid, bin_m)
    for label, d in densities.items():
        if np.shape(d) != geometry.shape:
            raise InputError(f"density {label!r} has shape {np.shape(d)}, the map at {bin_m:g} m gives {geometry.shape}")
    path_xy = _positions(trajectory) if trajectory is not None else None
    vmax = max(float(np.max(d)) for d in densities.values())

    x0, x1, y0, y1 = grid.extent
    n = len(densities)
    panel_w = 5.0
    fig = Figure(figsize=(panel_w * n + 0.8, panel_w * (y1 - y0) / (x1 - x0) + 1.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    rotate = Affine2D().rotate_around(x0, y0, grid.origin[2])
    for ax, (label, d) in zip(axes, densities.items()):
        images = [
            ax.imshow(grid_image(grid), cmap="gray", vmin=0.0, vmax=1.0, origin="lower",
                      extent=(x0, x1, y0, y1), interpolation="nearest"),
            ax.imshow(density_rgba(d, colormap=colormap, alpha_max=alpha_max, vmax=vmax), origin="lower",
                      extent=geometry.extent, interpolation="bilinear"),
        ]
        if grid.origin[2] != 0.0:
            for image in images:
                image.set_transform(rotate + ax.transData)
        if path_xy is not None:
            ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="#1f77b4", lw=1.0, alpha=0.9, label="trajectory")
        ax.set_title(label)
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    axes[0].set_ylabel("y [m]")
    if path_xy is not None:
        axes[0].legend(loc="upper left", fontsize=8, framealpha=0.85)
    mappable = ScalarMappable(norm=Normalize(0.0, vmax), cmap=colormaps[colormap])
    fig.colorbar(mappable, ax=list(axes), shrink=0.8, label="assistance density")
    if title:
        fig.suptitle(title)

    return save_figure(fig, out_path, dpi=dpi)
