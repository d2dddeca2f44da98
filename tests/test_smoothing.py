"""Stage 3: gradient-flow (MBO mean-curvature) smoothing."""

import dataclasses

import numpy as np
import pytest
from skimage.measure import perimeter

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.smoothing import SMOOTHING_METHODS, SmoothingParams, smooth_mask


def noisy_disk(seed=0, radius=50, size=200):
    rng = np.random.default_rng(seed)
    rr, cc = np.mgrid[:size, :size]
    c = (size - 1) / 2
    th = np.arctan2(rr - c, cc - c)
    d = np.hypot(rr - c, cc - c)
    r_edge = radius + 3 * np.sin(7 * th)
    mask = d < r_edge
    mask ^= (rng.random(mask.shape) < 0.05) & (np.abs(d - r_edge) < 3)  # ragged edge
    return mask


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_perimeter_falls_area_kept_within_1_percent(seed):
    mask = noisy_disk(seed)
    out = smooth_mask(mask)
    p0, p1 = perimeter(mask), perimeter(out)
    assert p1 < 0.9 * p0  # measured: 412 -> 340 px for seed 0
    assert abs(int(out.sum()) - int(mask.sum())) <= 0.01 * mask.sum()
    iou = (out & mask).sum() / (out | mask).sum()
    assert iou > 0.9


def test_plain_mbo_shrinks_disk_like_curvature_flow():
    """Plain MBO (level 0.5) is mean-curvature flow: R^2 shrinks by ~2 t."""
    rr, cc = np.mgrid[:120, :120]
    r0 = 30.0
    disk = np.hypot(rr - 59.5, cc - 59.5) < r0
    # steps of dt = 20 px^2 move the edge by dt / R ~ 0.7 px: above the grid pinning
    t = 80.0
    out = smooth_mask(disk, method="mbo-plain", time_px2=t, n_steps=4)
    r1 = np.sqrt(out.sum() / np.pi)
    assert r1 == pytest.approx(np.sqrt(r0**2 - 2 * t), abs=0.2)  # measured 27.20 vs 27.20
    # with small steps (dt / R << 0.5 px) threshold dynamics is pinned by the grid
    pinned = smooth_mask(disk, method="mbo-plain", time_px2=40, n_steps=10)
    assert (pinned ^ disk).sum() <= 0.01 * disk.sum()
    # the area-preserving flow leaves a disk (a fixed point) alone
    kept = smooth_mask(disk, time_px2=t, n_steps=10)
    assert (kept ^ disk).sum() <= 0.01 * disk.sum()


def test_lumen_gap_stays_open():
    for width in (20, 12):
        tissue = np.ones((160, 160), bool)
        tissue[70:70 + width] = False
        out = smooth_mask(tissue)
        assert not out[70:70 + width].any()
    # a ring with a 20 px lumen keeps its lumen
    rr, cc = np.mgrid[:120, :120]
    d = np.hypot(rr - 59.5, cc - 59.5)
    ring = (d >= 10) & (d < 30)
    out = smooth_mask(ring)
    assert not out[d < 8].any()


def test_thin_lines_vanish_area_moves_to_bulk():
    mask = np.zeros((100, 100), bool)
    mask[30:70, 30:70] = True
    mask[10, 5:95] = True  # one-pixel line
    out = smooth_mask(mask)
    assert not out[10].any()
    assert abs(int(out.sum()) - int(mask.sum())) <= 0.01 * mask.sum()


def test_none_and_trivial_inputs():
    mask = noisy_disk()
    before = mask.copy()
    out = smooth_mask(mask, method="none")
    np.testing.assert_array_equal(out, mask)
    assert out is not mask
    smooth_mask(mask)
    np.testing.assert_array_equal(mask, before)  # input not modified
    assert not smooth_mask(np.zeros((10, 10), bool)).any()
    assert smooth_mask(np.ones((10, 10), bool)).all()
    np.testing.assert_array_equal(smooth_mask(mask, time_px2=0), mask)
    assert smooth_mask(mask.astype(np.uint8)).dtype == bool


def test_deterministic():
    mask = noisy_disk(3)
    np.testing.assert_array_equal(smooth_mask(mask), smooth_mask(mask))


def test_params_and_bad_inputs():
    p = SmoothingParams()
    assert p.method == "mbo" and p.method in SMOOTHING_METHODS
    out = smooth_mask(noisy_disk(), **dataclasses.asdict(p))
    assert out.shape == (200, 200)
    with pytest.raises(ParameterError, match="smooth_mask: mask must be 2-D"):
        smooth_mask(np.zeros((2, 4, 4), bool))
    with pytest.raises(ParameterError, match="smooth_mask: mask is empty"):
        smooth_mask(np.zeros((0, 4), bool))
    with pytest.raises(ParameterError, match="method='gauss' is not valid"):
        smooth_mask(np.zeros((4, 4), bool), method="gauss")
    with pytest.raises(ParameterError, match="time_px2 must be >= 0"):
        SmoothingParams(time_px2=-1)
    with pytest.raises(ParameterError, match="n_steps must be an integer >= 1"):
        SmoothingParams(n_steps=0)
    with pytest.raises(ParameterError, match="n_steps"):
        smooth_mask(np.zeros((4, 4), bool), n_steps=1.5)
