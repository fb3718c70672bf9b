"""Assistance density (Fig. 9): binning, smoothing, overlays, similarity and the figure."""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest

from tandem.analysis.density import (
    DensityGeometry,
    assistance_density,
    density_rgba,
    density_similarity,
    render_density_figure,
)
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid


def lab_grid(origin: tuple[float, float, float] = (-1.0, -0.5, 0.0)) -> OccupancyGrid:
    """6 m × 4 m at 5 cm with a wall border and two pillars (a figure-8's obstacles)."""
    cells = np.zeros((80, 120), dtype=np.int8)
    cells[[0, -1], :] = 100
    cells[:, [0, -1]] = 100
    cells[35:45, 30:40] = 100
    cells[35:45, 80:90] = 100
    return OccupancyGrid(cells, 0.05, origin)


def circle(n: int = 400, centre: tuple[float, float] = (2.0, 1.5), r: float = 1.2) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)])


def test_geometry_covers_the_map_in_coarser_bins() -> None:
    g = DensityGeometry.from_grid(lab_grid(), 0.1)
    assert g.shape == (40, 60)
    assert g.extent == pytest.approx((-1.0, 5.0, -0.5, 3.5))
    np.testing.assert_array_equal(g.bin_index(np.array([[-0.95, -0.45], [4.99, 3.49], [0.05, 0.0]])),
                                  [[0, 0], [59, 39], [10, 5]])
    # a rotated map: the point 1 m along the map's x axis (yaw 90° → world +y) is bin column 10
    r = DensityGeometry.from_grid(lab_grid((1.0, 2.0, np.pi / 2)), 0.1)
    np.testing.assert_array_equal(r.bin_index(np.array([1.0 - 0.25, 2.0 + 1.05])), [10, 2])
    assert DensityGeometry.from_grid(lab_grid(), 0.07).shape == (58, 86)  # ceil(4/0.07), ceil(6/0.07)


def test_unsmoothed_density_is_numpys_weighted_histogram() -> None:
    rng = np.random.default_rng(0)
    g = DensityGeometry.from_grid(lab_grid(), 0.1)
    xy = rng.uniform([-1, -0.5], [5, 3.5], (500, 2))
    w = rng.uniform(0, 1, 500)
    d = assistance_density(xy, w, g, sigma_m=0.0, normalise="none")
    x0, x1, y0, y1 = g.extent
    ref, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[np.linspace(x0, x1, 61), np.linspace(y0, y1, 41)], weights=w)
    np.testing.assert_allclose(d, ref.T, atol=1e-12)  # rows are y (bottom first), columns x


def test_density_mass_and_normalisations() -> None:
    g = DensityGeometry.from_grid(lab_grid(), 0.1)
    xy = circle(r=0.8)  # ≥ 1.2 m from the map's edges, beyond the Gaussian's 4σ truncation
    w = np.abs(np.sin(np.linspace(0, 3, 400)))
    raw = assistance_density(xy, w, g, sigma_m=0.25, normalise="none")
    assert raw.sum() == pytest.approx(w.sum(), rel=1e-12)  # smoothing moves mass, it does not make any
    assert assistance_density(xy, w, g).sum() == pytest.approx(1.0)
    assert assistance_density(xy, w, g, normalise="max").max() == pytest.approx(1.0)
    assert not assistance_density(xy, np.zeros(400), g).any()  # no assistance: no density, no NaN
    # samples off the map are dropped, not clipped onto the border
    off = assistance_density(np.array([[10.0, 10.0], [2.0, 1.5]]), np.array([5.0, 1.0]), g, sigma_m=0, normalise="none")
    assert off.sum() == 1.0


def test_density_peaks_where_assistance_was_given() -> None:
    """Assistance only on the circle's upper-right quarter: the mass is there and nowhere else."""
    g = DensityGeometry.from_grid(lab_grid(), 0.1)
    xy = circle()
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    w = np.where(a < np.pi / 2, np.sin(2 * a), 0.0)  # peaks at 45°
    d = assistance_density(xy, w, g, sigma_m=0.2)
    row, col = np.unravel_index(np.argmax(d), d.shape)
    centre = np.array([-1.0 + (col + 0.5) * 0.1, -0.5 + (row + 0.5) * 0.1])
    assert np.linalg.norm(centre - (2.0 + 1.2 * np.cos(np.pi / 4), 1.5 + 1.2 * np.sin(np.pi / 4))) < 0.15
    lower_left = d[: int((1.5 + 0.5) / 0.1), : int((2.0 + 1.0) / 0.1)]
    assert lower_left.max() < 1e-6 * d.max()


def test_rgba_overlay_is_transparent_where_there_is_no_assistance() -> None:
    d = np.zeros((5, 4))
    d[1, 2], d[3, 0], d[0, 0] = 2.0, 1.0, 0.01
    img = density_rgba(d, colormap="Reds", alpha_max=0.8)
    assert img.shape == (5, 4, 4) and img.dtype == np.uint8
    assert img[1, 2, 3] == round(255 * 0.8) and img[3, 0, 3] == round(255 * 0.4)
    assert img[0, 0, 3] == 0 and img[4, 3, 3] == 0  # below the threshold and empty: transparent
    expected_rgb = np.round(np.array(matplotlib.colormaps["Reds"](1.0)[:3]) * 255)
    np.testing.assert_array_equal(img[1, 2, :3], expected_rgb)
    # a shared vmax keeps amounts comparable: half the peak density is half as opaque
    assert density_rgba(d, vmax=4.0, alpha_max=1.0)[1, 2, 3] == round(255 * 0.5)
    with pytest.raises(InputError, match="colormap"):
        density_rgba(d, colormap="no-such-map")


def test_one_hue_density_carries_the_amount_in_its_opacity() -> None:
    d = np.array([[0.0, 1.0, 2.0, 4.0]])
    img = density_rgba(d, colormap="#d62728", alpha_max=0.8)
    assert (img[0, :, :3] == [214, 39, 40]).all()  # one colour everywhere
    assert img[0, :, 3].tolist() == [0, round(255 * 0.8 * 0.25), round(255 * 0.8 * 0.5), round(255 * 0.8)]
    with pytest.raises(InputError, match="#rrggbb"):
        density_rgba(d, colormap="#d6272")


def test_similarity_scores_location_and_amount() -> None:
    a = np.array([[1.0, 1.0], [0.0, 0.0]])
    b = np.array([[1.0, 0.0], [1.0, 0.0]])
    s = density_similarity(a, b)  # â = b̂ on one bin of two: half the mass overlaps
    assert s.intersection == pytest.approx(0.5)
    assert s.correlation == pytest.approx(0.0, abs=1e-12)
    assert s.mass_ratio == 1.0
    g = DensityGeometry.from_grid(lab_grid(), 0.1)
    truth = assistance_density(circle(), np.ones(400), g, normalise="none")
    same = density_similarity(truth, 0.5 * truth)  # same places, half the amount
    assert (same.intersection, same.correlation, same.mass_ratio) == pytest.approx((1.0, 1.0, 0.5))
    far = assistance_density(np.full((10, 2), [4.5, 3.0]), np.ones(10), g, sigma_m=0.05, normalise="none")
    assert density_similarity(truth, far).intersection == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InputError, match="shape"):
        density_similarity(truth, truth[:-1])


def test_bad_density_input_raises_input_error() -> None:
    g = DensityGeometry.from_grid(lab_grid(), 0.1)
    with pytest.raises(InputError, match="weights"):
        assistance_density(circle(10), -np.ones(10), g)
    with pytest.raises(InputError, match="weights must have shape"):
        assistance_density(circle(10), np.ones(9), g)
    with pytest.raises(InputError, match="positions"):
        assistance_density(np.full((3, 2), np.nan), np.ones(3), g)
    with pytest.raises(InputError, match="normalise"):
        assistance_density(circle(10), np.ones(10), g, normalise="area")


def test_render_density_figure_draws_panels_side_by_side(tmp_path: Path) -> None:
    grid = lab_grid()
    g = DensityGeometry.from_grid(grid, 0.1)
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    path = circle()
    truth = assistance_density(path, np.clip(np.sin(a), 0, None), g, normalise="none")
    model = assistance_density(path, 0.6 * np.clip(np.sin(a + 0.3), 0, None), g, normalise="none")
    out = render_density_figure(grid, {"ground truth (HIP2)": truth, "model": model}, path, tmp_path / "fig9.png",
                                title="assistance density")
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] > 1.8 * img.shape[0]  # two map panels side by side
    b, gr, r = (img[..., k].astype(int) for k in range(3))
    assert np.count_nonzero((r > 150) & (r - gr > 80) & (r - b > 80)) > 500  # red density is drawn
    with pytest.raises(InputError, match="shape"):
        render_density_figure(grid, {"x": truth[:-1]}, path, tmp_path / "bad.png")
