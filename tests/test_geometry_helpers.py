"""The shared geometry helpers (airwayimg._geometry) against analytic values."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from airwayimg._geometry import polyline_distance, shoelace_area, unit_vectors


def test_polyline_distance_helper():
    line = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    d = polyline_distance([[5.0, 3.0, 4.0], [-3.0, 0, 4.0], [12.0, 0, 0]], line)
    np.testing.assert_allclose(d, [5.0, 5.0, 2.0])


def test_polyline_distance_corners_points_and_chunks():
    # an L: the corner region is nearest the vertex; one vertex is a point
    ell = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    np.testing.assert_allclose(polyline_distance([[5.0, -1.0], [2.0, 1.0], [3.0, 2.0]], ell),
                               [np.sqrt(2.0), 1.0, 1.0])
    np.testing.assert_allclose(polyline_distance([[3.0, 4.0]], [[0.0, 0.0]]), [5.0])
    assert polyline_distance(np.zeros((0, 2)), ell).shape == (0,)
    # many points x many segments (several chunks): a circle of radius 10, points at r = 13
    t = np.linspace(0, 2 * np.pi, 2001)
    circle = np.column_stack([10 * np.cos(t), 10 * np.sin(t)])
    phi = np.linspace(0, 2 * np.pi, 700, endpoint=False)
    q = np.column_stack([13 * np.cos(phi), 13 * np.sin(phi)])
    np.testing.assert_allclose(polyline_distance(q, circle), 3.0, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50)),
                min_size=2, max_size=6),
       st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(-60, 60)))
def test_polyline_distance_matches_dense_sampling(vertices, point):
    p = np.array(vertices)
    s = np.linspace(0, 1, 4001)[:, None]
    dense = np.concatenate([a + s * (b - a) for a, b in zip(p[:-1], p[1:], strict=True)])
    brute = np.linalg.norm(dense - np.array(point), axis=1).min()
    got = polyline_distance([point], p)[0]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1).max()
    assert got <= brute + 1e-9 and brute - got <= seg / 4000 + 1e-9


def test_shoelace_area_sign_and_offset():
    square = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
    assert shoelace_area(square) == 9.0 and shoelace_area(square[::-1]) == -9.0
    # far from the origin: the same area to rounding
    assert shoelace_area(square + 1e7) == pytest.approx(9.0, abs=1e-6)
    t = np.linspace(0, 2 * np.pi, 10000, endpoint=False)
    ellipse = np.column_stack([6.9 * np.cos(t), 4.7 * np.sin(t)])
    assert shoelace_area(ellipse) == pytest.approx(np.pi * 6.9 * 4.7, rel=1e-6)
    assert shoelace_area(square[:2]) == 0.0


def test_unit_vectors():
    u, n = unit_vectors([[0.0, 3.0, 4.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    np.testing.assert_allclose(u, [[0, 0.6, 0.8], [0, 0, 0], [1, 0, 0]])
    np.testing.assert_allclose(n, [5.0, 0.0, 2.0])
    u, n = unit_vectors([3.0, 4.0])
    np.testing.assert_allclose(u, [0.6, 0.8])
    assert float(n) == 5.0
    u, n = unit_vectors(np.array([[3.0, 0.0], [4.0, 1.0]]), axis=0)
    np.testing.assert_allclose(u[:, 0], [0.6, 0.8])
    np.testing.assert_allclose(n, [5.0, 1.0])


def test_arc_length():
    from airwayimg._geometry import arc_length

    np.testing.assert_allclose(arc_length([[0, 0, 0], [0, 3, 4], [0, 3, 4], [1, 3, 4]]),
                               [0.0, 5.0, 5.0, 6.0])
    assert arc_length(np.zeros((1, 3))).tolist() == [0.0]
    assert arc_length(np.zeros((0, 3))).shape == (0,)
    t = np.linspace(0, np.pi, 20001)
    arc = np.column_stack([10 * np.cos(t), 10 * np.sin(t)])
    assert arc_length(arc)[-1] == pytest.approx(10 * np.pi, rel=1e-7)
