"""Tests of airwayimg.reconstruct.sticks against analytic truth and the numpy reference."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage as ndi

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.sticks import (
    METHODS,
    StickParams,
    rasterize_stick,
    stick_filter,
    stick_offsets,
)
from airwayimg.testing import grid_stick_filter_reference

# --------------------------------------------------------------------------- fixtures


def _annulus(shape=(256, 256), radius=80.0, width=12.0, n_gaps=6, gap_px=4, seed=0):
    """A bright ring with ``n_gaps`` radial cuts of ``gap_px`` px, and its truth masks.

    Returns (mask, ring, gaps): ``ring`` the uncut ring, ``gaps`` the cut-out pixels.
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    rr, cc = np.mgrid[:h, :w]
    r0, c0 = (h - 1) / 2, (w - 1) / 2
    rad = np.hypot(rr - r0, cc - c0)
    ring = np.abs(rad - radius) <= width / 2
    ang = np.arctan2(rr - r0, cc - c0)
    gaps = np.zeros(shape, dtype=bool)
    for a in rng.uniform(-np.pi, np.pi, n_gaps):
        # perpendicular distance of each pixel to the ray at angle a, on the ray's side
        d = np.abs(-(rr - r0) * np.cos(a) + (cc - c0) * np.sin(a))
        gaps |= ring & (d <= gap_px / 2) & (np.cos(ang - a) > 0)
    return ring & ~gaps, ring, gaps


def _specks(shape, n, seed, max_diam=9, min_sep=45):
    """Isolated random blobs (< 10 px across), centres at least ``min_sep`` px apart.

    With the defaults no two pixels of different blobs are closer than
    45 - 9 * sqrt(2) = 32.3 px > 30 px, and no blob spans 25 px.
    """
    rng = np.random.default_rng(seed)
    mask = np.zeros(shape, dtype=bool)
    centres = []
    while len(centres) < n:
        c = rng.integers(5, np.array(shape) - 5)
        if all(np.hypot(*(c - p)) >= min_sep for p in centres):
            centres.append(c)
    for c in centres:
        blob = rng.random((max_diam, max_diam)) < 0.6
        blob[max_diam // 2, max_diam // 2] = True
        r, q = c - max_diam // 2
        sl = mask[r : r + max_diam, q : q + max_diam]
        sl |= blob[: sl.shape[0], : sl.shape[1]]
    return mask


def _iou(a, b):
    return np.logical_and(a, b).sum() / max(np.logical_or(a, b).sum(), 1)


# --------------------------------------------------------------------------- offsets, rasteriser


def test_offsets_default():
    off = stick_offsets()
    assert off.shape == (440, 2) and off.dtype == np.int64
    length = np.hypot(off[:, 0], off[:, 1])
    assert length.min() >= 25 and length.max() <= 30
    as_set = {tuple(o) for o in off.tolist()}
    assert len(as_set) == len(off)  # no duplicates
    assert not any((-a, -b) in as_set for a, b in as_set)  # no stick counted twice
    # complete: every integer vector of length in [25, 30] is an offset or its negative
    r = np.arange(-30, 31)
    dr, dc = np.meshgrid(r, r, indexing="ij")
    n_all = np.count_nonzero((np.hypot(dr, dc) >= 25) & (np.hypot(dr, dc) <= 30))
    assert 2 * len(off) == n_all
    ang = np.arctan2(off[:, 0], off[:, 1])
    assert ang.min() >= 0 and ang.max() < np.pi


@pytest.mark.parametrize("length_px", [(2, 3), (5.5, 7), (10, 12), (29.9, 30.1)])
def test_offsets_other_lengths(length_px):
    off = stick_offsets(length_px)
    length = np.hypot(off[:, 0], off[:, 1])
    assert ((length >= length_px[0]) & (length <= length_px[1])).all()
    assert len({tuple(o) for o in off.tolist()}) == len(off)


@settings(max_examples=200, deadline=None)
@given(st.integers(-40, 40), st.integers(-40, 40))
def test_rasterize_stick_laws(dr, dc):
    p = rasterize_stick(dr, dc)
    n = max(abs(dr), abs(dc))
    assert p.shape == (n + 1, 2)
    assert p[0].tolist() == [0, 0] and p[-1].tolist() == [dr, dc]
    if n:
        step = np.abs(np.diff(p, axis=0))
        assert step.max() == 1 and (step.max(axis=1) == 1).all()  # 8-connected, no repeats
    # the same pixels from the other end
    q = rasterize_stick(-dr, -dc)[::-1] + np.array([dr, dc])
    assert np.array_equal(p, q)
    # within half a pixel of the true segment
    if n:
        t = np.arange(n + 1) / n
        assert np.abs(p - np.outer(t, [dr, dc])).max() <= 0.5 + 1e-9


def test_rasterize_stick_example():
    assert rasterize_stick(0, 3).tolist() == [[0, 0], [0, 1], [0, 2], [0, 3]]
    assert rasterize_stick(2, -2).tolist() == [[0, 0], [1, -1], [2, -2]]
    with pytest.raises(ParameterError, match="drow, dcol"):
        rasterize_stick(1.5, 2)


# --------------------------------------------------------------------------- grid form


@pytest.mark.parametrize("seed", range(6))
def test_grid_equals_reference_random(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers([3, 3], [90, 150]))
    mask = rng.random(shape) < rng.uniform(0.01, 0.4)
    for length_px in [(25, 30), (2, 3), (6.5, 9)]:
        got = stick_filter(mask, length_px=length_px, border="black")
        assert got.dtype == bool and got.shape == mask.shape
        assert np.array_equal(got, grid_stick_filter_reference(mask, length_px)), (shape, length_px)
        # 'extend' is the reference on the edge-padded mask, cropped
        pad = math.ceil(max(length_px)) + 1
        padded = np.pad(mask, pad, mode="edge")
        ref = grid_stick_filter_reference(padded, length_px)[pad:-pad, pad:-pad]
        assert np.array_equal(stick_filter(mask, length_px=length_px), ref), (shape, length_px)


@pytest.mark.parametrize("shape", [(1, 200), (200, 1), (64, 64), (31, 129)])
def test_grid_equals_reference_shapes(shape):
    rng = np.random.default_rng(7)
    mask = rng.random(shape) < 0.2
    assert np.array_equal(stick_filter(mask, border="black"), grid_stick_filter_reference(mask))


def test_extend_border_keeps_tissue_that_leaves_the_slice():
    # a slanted band 8 px wide running off the right edge, with the edge columns cut dim
    rr, cc = np.mgrid[0:120, 0:120]
    band = np.abs((rr - 60) - 0.5 * (cc - 60)) < 5
    mask = band.copy()
    mask[:, 112:] &= (rr[:, 112:] % 3) != 0  # dim pixels near the edge
    black = stick_filter(mask, border="black")
    extend = stick_filter(mask)
    # with a black border the band is eroded short of the edge; extended, it reaches it
    assert not black[:, -1][band[:, -1]].all()
    assert extend[:, -1][band[:, -1]].all()
    # the extension fills the wedge between the slanted band and its straight
    # continuation beyond the edge a little (< 4 px), and only near the edges
    assert not (extend & ~ndi.binary_dilation(band, iterations=4)).any()
    assert np.array_equal(extend[:, 30:90], (black | band)[:, 30:90])
    with pytest.raises(ParameterError, match="border"):
        stick_filter(mask, border="mirror")


def test_single_stick_and_border():
    mask = np.zeros((40, 70), dtype=bool)
    mask[0, 0] = mask[0, 27] = True  # on the border: inside pixels, so accepted
    mask[39, 69] = True  # alone
    out = stick_filter(mask, border="black")
    expect = np.zeros_like(mask)
    expect[0, :28] = True
    assert np.array_equal(out, expect)
    # two pixels 24 px apart (shorter than a stick) and 31 px apart (longer): nothing
    mask = np.zeros((10, 80), dtype=bool)
    mask[5, [2, 26, 57]] = True
    assert not stick_filter(mask).any()


def test_specks_vanish():
    mask = _specks((256, 256), n=25, seed=3)
    assert mask.sum() > 25 * 10
    for method in METHODS:
        assert not stick_filter(mask, method=method, seed=0).any()


def test_annulus_bridged():
    mask, ring, gaps = _annulus()
    specks = _specks(mask.shape, n=6, seed=5, min_sep=45) & ~ndi.binary_dilation(
        ring, iterations=40
    )
    mask = mask | specks
    assert gaps.sum() > 100 and specks.sum() > 20
    out = stick_filter(mask)
    h, w = mask.shape
    rr, cc = np.mgrid[:h, :w]
    rad = np.hypot(rr - (h - 1) / 2, cc - (w - 1) / 2)
    # The ring, gaps included, comes through whole, except the outermost rim of a
    # gap: a straight stick through a point on the outer circle with both ends in
    # the ring would need ends within the tangent's sag, so the convex rim of a gap
    # stays open by < 1 px (3 of 6036 ring pixels here).
    assert out[ring & (rad <= 80 + 6 - 1)].all()
    assert out[gaps & (rad <= 80 + 6 - 1)].all()
    assert (ring & ~out).sum() <= 10
    _, n = ndi.label(out)
    assert n == 1
    # nothing far from the ring: chords of <= 30 px sag < 2 px inside the inner edge
    assert not out[(rad < 80 - 6 - 2) | (rad > 80 + 6 + 0.5)].any()


def test_all_black_and_dtypes():
    assert not stick_filter(np.zeros((30, 40), bool)).any()
    assert not stick_filter(np.zeros((30, 40), bool), method="montecarlo").any()
    mask, _, _ = _annulus((200, 200), radius=60)
    want = stick_filter(mask)
    for dtype in (np.uint8, np.uint16, np.int32, np.float32, np.float64):
        arr = mask.astype(dtype) * 3  # nonzero is white
        before = arr.copy()
        assert np.array_equal(stick_filter(arr), want)
        assert np.array_equal(arr, before)  # input not modified
    view = mask.T.copy().T  # non-contiguous input
    assert np.array_equal(stick_filter(view), want)


# --------------------------------------------------------------------------- Monte-Carlo form


@pytest.fixture(scope="module")
def tube_slice():
    """256 x 256 annulus with gaps, dim patches (holes) and noise specks."""
    rng = np.random.default_rng(11)
    mask, ring, _ = _annulus((256, 256), radius=80, width=12, n_gaps=8, gap_px=3, seed=2)
    mask = mask & (rng.random(mask.shape) > 0.15)  # dim pixels inside the wall
    mask = mask | (rng.random(mask.shape) < 0.01)  # noise specks
    return mask, ring


def test_montecarlo_subset_and_converges(tube_slice):
    mask, ring = tube_slice
    grid = stick_filter(mask)
    tissue = ndi.binary_dilation(ring, iterations=3)
    ious = []
    for n in (1e7, 1e8):
        mc = stick_filter(mask, method="montecarlo", n_sticks=n, seed=4)
        assert not (mc & ~grid).any()  # an exact subset
        ious.append(_iou(mc & tissue, grid & tissue))
    assert ious[0] >= 0.9
    assert ious[1] > ious[0] and ious[1] >= 0.99


def test_montecarlo_seed(tube_slice):
    mask, _ = tube_slice
    small = mask[:128]
    a = stick_filter(small, method="montecarlo", n_sticks=2e6, seed=1)
    b = stick_filter(small, method="montecarlo", n_sticks=2e6, seed=1)
    c = stick_filter(small, method="montecarlo", n_sticks=2e6, seed=2)
    g = stick_filter(small, method="montecarlo", n_sticks=2e6, seed=np.random.default_rng(1))
    assert a.any() and np.array_equal(a, b) and np.array_equal(a, g)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("shape", [(1, 1), (1, 80), (80, 1), (3, 3), (31, 65)])
def test_all_white_edges(shape):
    # every accepted stick lies inside the slice; sticks near the border are kept
    mask = np.ones(shape, dtype=bool)
    fits = max(shape) >= 26 or (shape[0] - 1) ** 2 + (shape[1] - 1) ** 2 >= 625
    grid = stick_filter(mask, border="black")
    assert grid.all() == fits and grid.any() == fits
    mc = stick_filter(mask, method="montecarlo", n_sticks=1e8, seed=0, border="black")
    assert not (mc & ~grid).any()
    assert np.array_equal(
        stick_filter(mask, length_px=(2, 12), border="black"),
        grid_stick_filter_reference(mask, (2, 12)),
    )
    assert stick_filter(mask).all()  # extended border: an all-white slice stays white


def test_montecarlo_count_scales_with_area():
    # one white stick-length pair; the chance to hit it grows with n_sticks
    mask = np.zeros((64, 64), dtype=bool)
    mask[30, 10] = mask[30, 37] = True
    hits = [stick_filter(mask, method="montecarlo", n_sticks=n, seed=0).any() for n in
            (1e3, 5e8)]  # fmt: skip
    assert hits == [False, True]


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"length_px": (30, 25)}, "length_px"),
        ({"length_px": (1, 5)}, "length_px"),
        ({"length_px": (2.1, 2.2)}, "length_px"),
        ({"length_px": (np.nan, 5)}, "length_px"),
        ({"length_px": 5}, "length_px"),
        ({"method": "random"}, "method.*'grid', 'montecarlo'"),
        ({"n_sticks": 0}, "n_sticks"),
        ({"n_sticks": -1e7}, "n_sticks"),
    ],
)
def test_bad_parameters(kwargs, match):
    mask = np.ones((40, 40), dtype=bool)
    with pytest.raises(ParameterError, match=match):
        stick_filter(mask, **kwargs)
    with pytest.raises(ParameterError, match=match):
        StickParams(**kwargs)


@pytest.mark.parametrize(
    "mask, match",
    [
        (np.ones((3, 40, 40), bool), "mask must be 2-D"),
        (np.ones(40, bool), "mask must be 2-D"),
        (np.ones((0, 40), bool), "mask is empty"),
        (np.full((10, 10), np.nan), "NaN"),
        (np.full((10, 10), "a"), "dtype"),
    ],
)
def test_bad_mask(mask, match):
    with pytest.raises(ParameterError, match=match):
        stick_filter(mask)


def test_bad_seed():
    with pytest.raises(ParameterError, match="seed"):
        stick_filter(np.ones((40, 40), bool), method="montecarlo", seed="abc")


def test_params_dataclass():
    p = StickParams(length_px=[10, 12], n_sticks=1e6)
    assert p.length_px == (10.0, 12.0) and p.method == "grid"
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.method = "montecarlo"
    mask, _, _ = _annulus((200, 200), radius=60)
    assert np.array_equal(
        stick_filter(mask, **dataclasses.asdict(p)), stick_filter(mask, length_px=(10, 12))
    )
    assert dataclasses.asdict(StickParams()) == {
        "length_px": (25.0, 30.0),
        "method": "grid",
        "n_sticks": 1e7,
        "border": "extend",
        "speck_area_px": 47.0,
    }
    assert math.isclose(StickParams(n_sticks=5).n_sticks, 5.0)
