"""Tests of airwayimg.model.geometry against analytic formulas."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from airwayimg.errors import ParameterError
from airwayimg.model.geometry import (
    ellipse_parametric_angle,
    ellipse_polygon,
    ellipse_sector_area,
    ellipse_signed_distance,
    moment_tensor,
    polygon_area,
    polygon_centroid,
    second_moment,
    shape_descriptors,
    shape_descriptors_batch,
)

A, B = 6.9, 4.7


def test_polygon_area_orientation_and_centroid():
    sq = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0], [0.0, 3.0]])
    assert polygon_area(sq) == pytest.approx(6.0)
    assert polygon_area(sq[::-1]) == pytest.approx(-6.0)
    np.testing.assert_allclose(polygon_centroid(sq + [100.0, -50.0]), [101.0, -48.5])
    np.testing.assert_allclose(polygon_centroid(sq[::-1]), [1.0, 1.5])


def test_ellipse_polygon_moments_match_formulas():
    # Fine polygon of an ellipse: int x^2 = pi a^3 b / 4, int y^2 = pi a b^3 / 4.
    poly = ellipse_polygon(A, B, 4096, center=(12.0, -3.0))
    assert polygon_area(poly) == pytest.approx(np.pi * A * B, rel=1e-6)
    s = second_moment(poly)
    np.testing.assert_allclose(s[0, 0], np.pi * A**3 * B / 4, rtol=1e-5)
    np.testing.assert_allclose(s[1, 1], np.pi * A * B**3 / 4, rtol=1e-5)
    assert abs(s[0, 1]) < 1e-9 * s[0, 0]
    i = moment_tensor(poly)
    np.testing.assert_allclose(i, np.trace(s) * np.eye(2) - s)
    np.testing.assert_allclose(i[0, 0], np.pi * A * B**3 / 4, rtol=1e-5)
    q, ang = shape_descriptors(poly)
    assert q == pytest.approx(A / B, rel=1e-5)
    assert min(ang, 180.0 - ang) < 1e-6  # long axis along x (major axis)


@pytest.mark.parametrize("angle", [0.0, 17.0, 45.0, 90.0, 123.4, 179.0])
def test_rotated_ellipse_long_axis_recovered(angle):
    poly = ellipse_polygon(A, B, 2048, center=(3.0, 4.0), angle_deg=angle)
    q, ang = shape_descriptors(poly)
    assert q == pytest.approx(A / B, rel=1e-5)
    d = abs(ang - angle) % 180.0
    assert min(d, 180.0 - d) < 1e-6
    # The moment tensor's largest eigenvector is the SHORT axis (the text's slip).
    w, v = np.linalg.eigh(moment_tensor(poly))
    short = np.degrees(np.arctan2(v[1, 1], v[0, 1])) % 180.0
    d = abs(short - (angle + 90.0)) % 180.0
    assert min(d, 180.0 - d) < 1e-6


def test_square_and_rectangle():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    q, _ = shape_descriptors(sq)
    assert q == pytest.approx(1.0)
    rect = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0], [0.0, 3.0]])
    q, ang = shape_descriptors(rect)
    assert q == pytest.approx(3.0)  # sqrt(w^3 h / (w h^3)) = h / w
    assert ang == pytest.approx(90.0)
    np.testing.assert_allclose(second_moment(rect, about=(0.0, 0.0)), [[1.0, 2.25], [2.25, 9.0]])


def test_batch_matches_single():
    rng = np.random.default_rng(0)
    polys = [
        ellipse_polygon(rng.uniform(1, 5), rng.uniform(1, 5), int(rng.integers(5, 40)),
                        center=rng.uniform(-50, 50, 2), angle_deg=rng.uniform(0, 180))
        for _ in range(30)
    ]
    polys[3] = polys[3][::-1]  # clockwise too
    q, ang = shape_descriptors_batch(polys)
    for k, p in enumerate(polys):
        qs, a_s = shape_descriptors(p)
        assert q[k] == pytest.approx(qs, rel=1e-9)
        d = abs(ang[k] - a_s) % 180.0
        assert min(d, 180 - d) < 1e-7


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(
        st.tuples(st.floats(-100, 100), st.floats(-100, 100)), min_size=3, max_size=25
    )
)
def test_random_convex_polygons_q_and_angle_ranges(pts):
    from scipy.spatial import ConvexHull, QhullError

    p = np.array(pts, dtype=float)
    try:
        hull = ConvexHull(p)
    except (QhullError, ValueError):
        return
    poly = p[hull.vertices]
    if abs(polygon_area(poly)) < 1e-6:
        return
    q, ang = shape_descriptors(poly)
    assert q >= 1.0
    assert 0.0 <= ang < 180.0


def test_ellipse_sector_area():
    ab = np.pi * A * B
    assert ellipse_sector_area(A, B, 0.0, np.pi / 2) == pytest.approx(ab / 4)
    assert ellipse_sector_area(A, B, 0.0, 2 * np.pi) == pytest.approx(ab)
    assert ellipse_sector_area(A, B, 0.3, 0.3 + np.pi) == pytest.approx(ab / 2)
    assert ellipse_sector_area(A, B, 1.0, 0.5) < 0
    # Against a fine polygon fan between the two rays.
    phi0, phi1 = 0.4, 1.9
    t = np.linspace(ellipse_parametric_angle(A, B, phi0), ellipse_parametric_angle(A, B, phi1),
                    20001)
    fan = np.vstack([[0.0, 0.0], np.column_stack([A * np.cos(t), B * np.sin(t)])])
    assert ellipse_sector_area(A, B, phi0, phi1) == pytest.approx(polygon_area(fan), rel=1e-7)
    # The ray at phi meets the ellipse point of parametric angle T(phi).
    tt = ellipse_parametric_angle(A, B, 1.2)
    assert np.arctan2(B * np.sin(tt), A * np.cos(tt)) == pytest.approx(1.2)


def test_signed_distance_against_dense_curve():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(1)
    near_axis = 10.0 ** rng.uniform(-16, -3, 200)  # ill-conditioned next to an axis
    p = np.concatenate([rng.uniform(-15, 15, (800, 2)),
                        np.column_stack([rng.uniform(-8, 8, 200), near_axis]),
                        np.column_stack([near_axis, rng.uniform(-8, 8, 200)]),
                        [[0, 0], [3, 0], [7, 0], [0, 2], [0, 9], [-2.5, 0]]])
    t = np.linspace(0, 2 * np.pi, 100001)
    for a, b in [(A, B), (B, A), (3.0, 3.0)]:
        curve = np.column_stack([a * np.cos(t), b * np.sin(t)])
        d, _ = cKDTree(curve).query(p)
        inside = (p[:, 0] / a) ** 2 + (p[:, 1] / b) ** 2 < 1
        ref = np.where(inside, -d, d)
        np.testing.assert_allclose(ellipse_signed_distance(p, a, b), ref, atol=3e-4)
    np.testing.assert_allclose(ellipse_signed_distance([[0, 0]], A, B), [-B])
    # The compiled kernel used by the tessellation agrees with the numpy reference.
    from airwayimg.testing import ellipse_signed_distance_compiled

    for a, b in [(A, B), (B, A)]:
        np.testing.assert_allclose(ellipse_signed_distance_compiled(p, a, b),
                                   ellipse_signed_distance(p, a, b),
                                   atol=1e-9)


@pytest.mark.parametrize(
    "call",
    [
        lambda: polygon_area([[0, 0], [1, 1]]),
        lambda: polygon_area(np.zeros((4, 3))),
        lambda: polygon_centroid([[0, 0], [1, 0], [2, 0]]),
        lambda: ellipse_sector_area(-1.0, 1.0, 0, 1),
        lambda: ellipse_polygon(1.0, 0.0),
        lambda: ellipse_polygon(1.0, 1.0, n=2),
        lambda: shape_descriptors_batch([]),
        lambda: ellipse_signed_distance(np.zeros(3), 1.0, 1.0),
    ],
)
def test_bad_input_raises(call):
    with pytest.raises(ParameterError):
        call()
