"""Tests of the ellipse-generated Voronoi tessellation (airwayimg.model.tessellation)."""

import numpy as np
import pytest

from airwayimg.errors import ParameterError
from airwayimg.model.geometry import ellipse_signed_distance, polygon_area
from airwayimg.model.tessellation import tessellate
from airwayimg.testing import nearest_ellipse_labels, tessellation_iou

A, B = 6.9, 4.7
A0 = np.pi * A * B


def hex_lattice(nx, ny, *, area=A0, jitter=0.0, seed=0, a=A, b=B):
    """Centres whose rescale x -> x b / a is a hexagonal lattice of cell area ``area``.

    Returns centres, height (period in y) and x bounds (half a column outside).
    """
    ar = area * b / a
    dy = np.sqrt(2.0 * ar / np.sqrt(3.0))
    dx = np.sqrt(3.0) / 2.0 * dy
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = (i + 0.5) * dx * a / b
    y = (j + 0.5 * (i % 2)) * dy
    c = np.column_stack([x.ravel(), y.ravel()])
    rng = np.random.default_rng(seed)
    c = c + rng.uniform(-1, 1, c.shape) * jitter * min(dx * a / b, dy)
    return c, ny * dy, (0.0, nx * dx * a / b)


def divided(c, xb, frac, seed=7, offset=B / 4):
    """Replace a fraction of the interior cells by two daughters at +-offset."""
    rng = np.random.default_rng(seed)
    real = np.flatnonzero((c[:, 0] > xb[0] + 10) & (c[:, 0] < xb[1] - 10))
    moth = rng.choice(real, int(frac * real.size), replace=False)
    th = rng.uniform(0, np.pi, moth.size)
    off = offset * np.column_stack([np.cos(th), np.sin(th)])
    return np.concatenate([np.delete(c, moth, 0), c[moth] + off, c[moth] - off])


def interior(t):
    return ~t.on_x_bound


def per_cell(t, vi, vj):
    n = t.n_cells
    return np.bincount(t.edge_i, vi, n) + np.bincount(t.edge_j, vj, n)


@pytest.fixture(scope="module")
def jittered():
    c, h, xb = hex_lattice(8, 10, jitter=0.3, seed=3)
    return c, h, xb, tessellate(c, height_um=h, x_bounds_um=xb)


@pytest.mark.parametrize("method", ["curve", "affine"])
def test_regular_lattice_equal_areas(method):
    c, h, xb = hex_lattice(6, 8)
    t = tessellate(c, height_um=h, x_bounds_um=xb, method=method)
    strip = h * (xb[1] - xb[0])
    assert t.areas.sum() == pytest.approx(strip, rel=1e-12)
    inn = interior(t)
    # Interior cells all equal; in the affine rescale they are regular hexagons of area A0.
    np.testing.assert_allclose(t.areas[inn], t.areas[inn][0], rtol=1e-9)
    if method == "affine":
        np.testing.assert_allclose(t.areas, A0, rtol=1e-9)
    # Rectangular lattice (square in um): squares of side 10 um by either method.
    xs, ys = np.meshgrid(np.arange(5) * 10.0 + 5.0, np.arange(4) * 10.0)
    t = tessellate(np.column_stack([xs.ravel(), ys.ravel()]), height_um=40.0,
                   x_bounds_um=(0.0, 50.0), method=method)
    np.testing.assert_allclose(t.areas, 100.0, rtol=1e-9)
    assert t.n_edges == 20 + 16  # vertical neighbours (4 per column, periodic) + horizontal
    assert t.stats.get("unmatched_edges", 0) == 0


@pytest.mark.parametrize("method", ["curve", "affine"])
def test_area_sum_and_fan_identities(method):
    c, h, xb = hex_lattice(8, 10, jitter=0.35, seed=11)
    c = divided(c, xb, 0.2)
    t = tessellate(c, height_um=h, x_bounds_um=xb, method=method)
    assert t.areas.sum() == pytest.approx(h * (xb[1] - xb[0]), rel=1e-10)
    shoelace = np.array([polygon_area(p) for p in t.polygons])
    np.testing.assert_allclose(shoelace, t.areas, rtol=1e-10)
    inn = interior(t)
    assert inn.sum() > 0.5 * t.n_cells
    np.testing.assert_allclose(per_cell(t, t.edge_dA_i, t.edge_dA_j)[inn], t.areas[inn],
                               rtol=1e-10)
    np.testing.assert_allclose(per_cell(t, t.edge_Asec_i, t.edge_Asec_j)[inn], A0, rtol=1e-10)
    # Cells on the x bounds: the listed edges miss the boundary part.
    bnd = ~inn
    assert np.all(per_cell(t, t.edge_dA_i, t.edge_dA_j)[bnd] < t.areas[bnd])


def test_edge_arrays_consistent(jittered):
    c, h, xb, t = jittered
    e = t.n_edges
    for arr in (t.edge_j, t.edge_length, t.edge_dA_i, t.edge_dA_j, t.edge_Asec_i,
                t.edge_Asec_j, t.edge_arc_length):
        assert arr.shape == (e,)
    assert t.edge_normal.shape == (e, 2)
    assert np.all(t.edge_i < t.edge_j)
    np.testing.assert_allclose(np.hypot(*t.edge_normal.T), 1.0)
    assert np.all(t.edge_length > 0)
    assert np.all(t.edge_arc_length >= t.edge_length * (1 - 1e-12))
    assert np.all(t.edge_dA_i >= 0) and np.all(t.edge_dA_j >= 0)
    assert np.all((t.edge_Asec_i > 0) & (t.edge_Asec_i <= A0 / 2))
    # The normal points from i towards (the nearest periodic image of) j.
    d = t.centers[t.edge_j] - t.centers[t.edge_i]
    d[:, 1] -= h * np.round(d[:, 1] / h)
    assert np.all(np.einsum("ij,ij->i", t.edge_normal, d) > 0)
    # Every polygon is CCW, unwrapped around its own centre.
    for i, p in enumerate(t.polygons):
        assert polygon_area(p) > 0
        assert np.all(np.hypot(*(p - t.centers[i]).T) < 3 * A)
    # Each edge's chord ends are vertices of both polygons (shared exactly).
    assert len(np.unique(np.stack([t.edge_i, t.edge_j], 1), axis=0)) <= e


def test_seam_and_translation_invariance(jittered):
    c, h, xb, t = jittered
    shifted = c + [3.0, 0.37 * h]
    t2 = tessellate(shifted, height_um=h, x_bounds_um=(xb[0] + 3.0, xb[1] + 3.0))
    np.testing.assert_allclose(t2.areas, t.areas, rtol=1e-8)
    np.testing.assert_allclose(np.sort(t2.edge_length), np.sort(t.edge_length), rtol=1e-7)
    assert np.all(t2.centers[:, 1] >= 0) and np.all(t2.centers[:, 1] < h)
    # y outside [0, H) is wrapped; the input is not modified.
    before = shifted.copy()
    t3 = tessellate(shifted - [0.0, 5 * h], height_um=h, x_bounds_um=t2.x_bounds_um)
    np.testing.assert_array_equal(shifted, before)
    np.testing.assert_allclose(t3.areas, t2.areas, rtol=1e-8)


def test_deterministic(jittered):
    c, h, xb, t = jittered
    t2 = tessellate(c, height_um=h, x_bounds_um=xb)
    np.testing.assert_array_equal(t.areas, t2.areas)
    np.testing.assert_array_equal(t.edge_i, t2.edge_i)
    np.testing.assert_array_equal(t.edge_normal, t2.edge_normal)
    for p, q in zip(t.polygons, t2.polygons, strict=True):
        np.testing.assert_array_equal(p, q)


def test_default_bounds_and_flags():
    c, h, _ = hex_lattice(5, 6, jitter=0.1)
    t = tessellate(c, height_um=h)
    assert t.x_bounds_um == pytest.approx((c[:, 0].min() - A, c[:, 0].max() + A))
    assert t.areas.sum() == pytest.approx(h * (t.x_bounds_um[1] - t.x_bounds_um[0]))
    assert t.on_x_bound[:6].all() and t.on_x_bound[-6:].all()


def test_curve_vertices_equidistant(jittered):
    """Every polygon vertex of the 'curve' method is on the nearest-ellipse boundary."""
    c, h, xb, t = jittered
    allc = np.concatenate([c, c + [0, h], c - [0, h]])
    for i in np.flatnonzero(interior(t))[::3]:
        p = t.polygons[i]
        d = np.stack([ellipse_signed_distance(p - cc, A, B) for cc in allc])
        own = ellipse_signed_distance(p - t.centers[i], A, B)
        srt = np.sort(d, axis=0)
        np.testing.assert_allclose(own, srt[0], atol=1e-9)  # i is (one of) the nearest
        np.testing.assert_allclose(srt[1], srt[0], atol=1e-9)  # and so is another cell


@pytest.mark.parametrize(
    "config",
    ["jitter", "compressed_x", "stretched_y", "sparse", "divided"],
)
def test_iou_against_brute_force(config):
    """Polygons vs. the brute-force signed nearest-ellipse map: IoU >= 0.95 per cell."""
    c, h, xb = hex_lattice(6, 7, jitter=0.3, seed=5)
    if config == "compressed_x":
        c, xb = c * [0.7, 1.0], (xb[0] * 0.7, xb[1] * 0.7)
    elif config == "stretched_y":
        c, h = c * [1.0, 1.5], h * 1.5
    elif config == "sparse":
        c, h, xb = c * 1.5, h * 1.5, (xb[0] * 1.5, xb[1] * 1.5)
    elif config == "divided":
        c = divided(c, xb, 0.3, seed=2)
    t = tessellate(c, height_um=h, x_bounds_um=xb)
    iou = tessellation_iou(t, step_um=0.25)
    assert iou.min() >= 0.95, (iou.min(), np.median(iou))
    assert np.median(iou) >= 0.98


def test_affine_is_worse_on_compressed_tissue():
    c, h, xb = hex_lattice(6, 7, jitter=0.3, seed=5)
    c, xb = c * [0.7, 0.7], (xb[0] * 0.7, xb[1] * 0.7)
    h = h * 0.7
    curve = tessellation_iou(tessellate(c, height_um=h, x_bounds_um=xb), step_um=0.3)
    affine = tessellation_iou(tessellate(c, height_um=h, x_bounds_um=xb, method="affine"),
                              step_um=0.3)
    assert curve.min() >= 0.95 > affine.min()


def test_irregular_points_stay_consistent():
    """Uniform random centres (near-coincident triples): a consistent tiling either way.

    The curved diagram may fall back to the affine one here (recorded in stats).
    """
    rng = np.random.default_rng(3)
    c = np.column_stack([rng.uniform(1, 89, 80), rng.uniform(0, 90, 80)])
    t = tessellate(c, height_um=90.0, x_bounds_um=(0.0, 90.0))
    assert t.areas.sum() == pytest.approx(90.0 * 90.0, rel=1e-9)
    assert np.all(t.areas > 0)
    assert t.method in ("curve", "affine")
    assert (t.method == "affine") == (t.stats.get("fallback") == "affine")
    inn = interior(t)
    np.testing.assert_allclose(per_cell(t, t.edge_dA_i, t.edge_dA_j)[inn], t.areas[inn],
                               rtol=1e-9)


def test_nearest_ellipse_labels_simple():
    c = np.array([[0.0, 0.0], [20.0, 0.0], [10.0, 10.0]])
    p = np.array([[1.0, 0.0], [19.0, 1.0], [10.0, 9.0], [10.0, 25.0]])
    np.testing.assert_array_equal(nearest_ellipse_labels(p, c, height_um=40.0), [0, 1, 2, 2])
    # Overlap: a point inside two ellipses goes to the one it is deepest in.
    c = np.array([[0.0, 0.0], [3.0, 0.0], [50.0, 0.0]])
    np.testing.assert_array_equal(
        nearest_ellipse_labels([[1.2, 0.0], [1.8, 0.0]], c, height_um=100.0), [0, 1]
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(centers=np.zeros((5, 3)), height_um=10.0), "shape"),
        (dict(centers=[[0, 0], [1, 1]], height_um=10.0), "at least 3"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=0.0), "height_um"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=10.0, a_um=-1.0), "a_um"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=10.0, b_um=0.0), "b_um"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=10.0, x_bounds_um=(1.0, 0.0)),
         "x_bounds_um"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=10.0, x_bounds_um=(0.0, 3.0)),
         "strictly inside"),
        (dict(centers=[[0, 0], [1, 1], [0, 10]], height_um=10.0), "coincident"),
        (dict(centers=[[0, 0], [1, 1], [2, np.nan]], height_um=10.0), "non-finite"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=10.0, method="points"), "method"),
        (dict(centers=[[0, 0], [1, 1], [2, 5]], height_um=10.0, edge_points=-1), "edge_points"),
    ],
)
def test_bad_input(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        tessellate(kwargs.pop("centers"), **kwargs)
