"""reconstruct_slice (stages 1-5 on one slice), the stack helpers, and the QC panels."""

import dataclasses

import numpy as np
import pytest
from matplotlib.figure import Figure
from scipy import ndimage as ndi

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.contours import ContourParams, classify_lumen, find_loops
from airwayimg.reconstruct.figures import stage_panels_figure
from airwayimg.reconstruct.selection import march_paths, select_objects
from airwayimg.reconstruct.slice import finish_slice, preprocess_slice, reconstruct_slice
from airwayimg.reconstruct.sticks import StickParams
from airwayimg.reconstruct.threshold import ThresholdParams
from airwayimg.reconstruct.types import SliceResult

SIZE = 160
C = (SIZE - 1) / 2
R_IN, R_OUT = 32.0, 52.0


def annulus_image(dtype="uint8", *, dim_patches=True, specks=True, seed=0):
    """A bright annulus (r 32-52 px) with dim patches, specks and noise; and its truth."""
    rng = np.random.default_rng(seed)
    rr, cc = np.mgrid[:SIZE, :SIZE]
    d = np.hypot(rr - C, cc - C)
    th = np.arctan2(rr - C, cc - C)
    wall = (d >= R_IN) & (d < R_OUT)
    img = np.full((SIZE, SIZE), 0.08) + rng.normal(0, 0.03, (SIZE, SIZE))
    img[wall] = 0.7 + rng.normal(0, 0.05, wall.sum())
    if dim_patches:
        for a in (0.3, 2.2, 4.0):  # three dim cells, ~10 px, inside the wall
            patch = wall & (np.abs(np.angle(np.exp(1j * (th - a)))) < 0.2) & (d > 38) & (d < 48)
            img[patch] = 0.12
    if specks:
        for r, c in [(10, 10), (150, 20), (20, 140), (80, 80), (140, 145)]:
            img[r - 1:r + 2, c - 1:c + 2] = 0.9  # 3x3 specks (survive the median)
    img = np.clip(img, 0, 1)
    full = {"uint8": 255, "uint16": 65535, "float32": 1.0}[dtype]
    out = img * full
    return (np.rint(out) if dtype != "float32" else out).astype(dtype), wall


def max_radial_error(loop, radius):
    r = np.hypot(loop.points_rc[:, 0] - C, loop.points_rc[:, 1] - C)
    return np.abs(r - radius).max()


@pytest.fixture(scope="module")
def synthetic(small_stacks):
    out = {}
    for geom, st in small_stacks.items():
        pre = [preprocess_slice(s, seed=z) for z, s in enumerate(st.image)]
        smoothed = np.stack([p.smoothed for p in pre])
        out[geom] = (st, pre, select_objects(smoothed))
    return out


# ------------------------------------------------------------------ annulus


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32"])
def test_annulus_with_dim_patches_comes_through_whole(dtype):
    img, wall = annulus_image(dtype)
    res = reconstruct_slice(img, seed=0)
    assert isinstance(res, SliceResult)
    # the dim patches are lost by the threshold, bridged by the sticks
    assert res.threshold[wall].mean() < 0.97
    assert res.sticks[wall].mean() > 0.995
    assert res.selected[wall].mean() > 0.995
    rr, cc = np.mgrid[:SIZE, :SIZE]
    d = np.hypot(rr - C, cc - C)
    assert not (res.selected & (d >= R_OUT + 1.5)).any()
    # sticks cut chords into the lumen: a 32 px lumen shrinks to >= 32 - 4 = 28 px
    assert not (res.selected & (d < R_IN - 5.0)).any()
    # specks smaller than a stick vanish (and none is selected)
    for r, c in [(10, 10), (150, 20), (20, 140), (80, 80), (140, 145)]:
        assert res.threshold[r, c] and not res.sticks[r, c] and not res.selected[r, c]
    assert [lp.kind for lp in res.loops] == ["basal", "apical"]
    basal, apical = res.loops
    # sticks (25-30 px) cut chords into the lumen: an r = 32 px lumen shrinks by
    # r - sqrt(r^2 - (L/2)^2) <~ 4 px where sticks cross it; the outline stays
    assert max_radial_error(basal, R_OUT) < 1.5
    r_ap = np.hypot(apical.points_rc[:, 0] - C, apical.points_rc[:, 1] - C)
    assert r_ap.max() < R_IN + 1.0 and r_ap.min() > R_IN - 5.0
    np.testing.assert_array_equal(res.raw, img)


def test_annulus_contours_exact_on_clean_image():
    """Without dim patches or specks, and with sticks short enough not to cut into the
    lumen, the loops lie within 0.5 px of the true circles."""
    img, _wall = annulus_image(dim_patches=False, specks=False)
    res = reconstruct_slice(img, sticks=StickParams(length_px=(6.0, 8.0)), seed=0)
    basal, apical = res.loops
    assert (basal.kind, apical.kind) == ("basal", "apical")
    assert max_radial_error(basal, R_OUT) < 0.5 + 0.3
    assert max_radial_error(apical, R_IN) < 0.5 + 0.3


def test_specks_only_give_empty_result():
    img = np.zeros((100, 100), np.uint8)
    img[10:13, 10:13] = 200
    img[60:62, 70:75] = 180
    res = reconstruct_slice(img, threshold=ThresholdParams(despeckle_px=0), seed=0)
    assert res.threshold.any() and not res.sticks.any() and not res.selected.any()
    assert res.loops == [] and not res.lumen.any()


def test_constant_image_no_exception():
    for value in (0, 17):
        res = reconstruct_slice(np.full((64, 64), value, np.uint8), seed=0)
        assert not res.threshold.any() and not res.selected.any() and res.loops == []


def test_same_seed_identical_result():
    img, _ = annulus_image()
    for sticks in (StickParams(), StickParams(method="montecarlo", n_sticks=2e6)):
        a = reconstruct_slice(img, sticks=sticks, seed=5)
        b = reconstruct_slice(img, sticks=sticks, seed=5)
        for name in ("threshold", "sticks", "smoothed", "selected", "lumen"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.threshold_value == b.threshold_value
        assert len(a.loops) == len(b.loops)
        for la, lb in zip(a.loops, b.loops, strict=True):
            assert la.kind == lb.kind
            np.testing.assert_array_equal(la.points_rc, lb.points_rc)
            np.testing.assert_array_equal(la.on_border, lb.on_border)


def test_threshold_value_override_and_helpers():
    img, _ = annulus_image()
    res = reconstruct_slice(img, threshold_value=100.0, seed=0)
    assert res.threshold_value == 100.0
    pre = preprocess_slice(img, threshold_value=100.0, seed=0)
    np.testing.assert_array_equal(pre.smoothed, res.smoothed)
    lumen, loops = finish_slice(res.selected, contours=ContourParams())
    np.testing.assert_array_equal(lumen, res.lumen)
    assert [lp.kind for lp in loops] == [lp.kind for lp in res.loops]


# ------------------------------------------------------------------ synthetic stacks


@pytest.mark.parametrize("geom", ["straight", "banana"])
def test_synthetic_corner_dropped_tube_kept(synthetic, geom):
    """Stages 1-3 per slice and the 3-D selection, against the truth masks
    (measured: wall kept 0.996 / 0.98, corner 0, IoU with the wall 0.88 / 0.84)."""
    st, pre, sel = synthetic[geom]
    wall, corner = st.wall_mask, st.corner_mask
    assert corner.sum() > 1000
    thr = np.stack([p.threshold for p in pre])
    sticks = np.stack([p.sticks for p in pre])
    assert thr[wall].mean() >= 0.85  # default threshold, before the sticks
    assert sticks[wall].mean() >= 0.97  # dark cells bridged
    assert thr[corner].mean() > 0.8  # the corner object is bright ...
    assert not sel[corner].any()  # ... and dropped by the selection
    assert sel[wall].mean() >= 0.97
    iou = (sel & wall).sum() / (sel | wall).sum()
    assert iou >= 0.8


def test_synthetic_banana_two_lumen_loops_near_tips(synthetic):
    st, _pre, sel = synthetic["banana"]
    found = []
    for z in range(st.shape[0]):
        labels, n = ndi.label(st.lumen_mask[z])
        sizes = np.bincount(labels.ravel())[1:]
        if n == 2 and sizes.min() >= 1000:
            _lumen, loops = finish_slice(sel[z])
            found.append(sum(lp.kind == "apical" for lp in loops))
    assert found and all(k == 2 for k in found), found


def test_synthetic_straight_lumen_leaving_border_is_apical(synthetic):
    """The straight tube's lumen reaches the image border; where the wall was
    reconstructed closed against the border, the lumen is classified apical."""
    st, _pre, sel = synthetic["straight"]
    ok = 0
    checked = 0
    for z in range(st.shape[0]):
        truth = st.lumen_mask[z]
        if truth.sum() < 5000:  # lumen band narrower than a stick: sticks fill it
            continue
        checked += 1
        lumen, loops = finish_slice(sel[z])
        apical = [lp for lp in loops if lp.kind == "apical"]
        if apical and (lumen & truth).sum() / (lumen | truth).sum() > 0.8:
            ok += 1
            assert any(lp.on_border.any() for lp in apical)
    # measured: 5 of 6 such slices, lumen IoU 0.96-0.97; in the middle slice a dark cell at
    # the border opens the lumen onto the exterior (a documented failure of the 2-D rule)
    assert checked >= 5 and ok >= checked - 1
    # the stack form bridges that slice from its neighbours: every such slice has lumen
    lumen3 = classify_lumen(sel)
    for z in range(st.shape[0]):
        truth = st.lumen_mask[z]
        if truth.sum() >= 5000:
            assert (lumen3[z] & truth).sum() / (lumen3[z] | truth).sum() > 0.8, z
            loops = find_loops(sel[z], lumen3[z])
            assert any(lp.kind == "apical" and lp.on_border.any() for lp in loops)


# ------------------------------------------------------------------ QC figure


def test_stage_panels_figure(tmp_path):
    from airwayimg.io import write_png

    img, _ = annulus_image()
    res = reconstruct_slice(img, seed=0)
    fig = stage_panels_figure(res, title="annulus", march_paths=march_paths(img.shape))
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 6
    assert "1 apical, 1 basal" in fig.axes[5].get_title()
    path = tmp_path / "qc.png"
    write_png(fig, path)
    assert path.stat().st_size > 1000
    fig2 = stage_panels_figure(reconstruct_slice(np.zeros((30, 40), np.uint8)))
    assert len(fig2.axes) == 6
    with pytest.raises(ParameterError, match="stage_panels_figure: result must be a SliceResult"):
        stage_panels_figure(img)


# ------------------------------------------------------------------ validation


def test_bad_inputs():
    with pytest.raises(ParameterError, match="reconstruct_slice: image must be 2-D"):
        reconstruct_slice(np.zeros((2, 8, 8), np.uint8))
    with pytest.raises(ParameterError, match="reconstruct_slice: image is empty"):
        reconstruct_slice(np.zeros((0, 8), np.uint8))
    with pytest.raises(ParameterError, match="image must be numeric"):
        reconstruct_slice(np.array([["a"]]))
    with pytest.raises(ParameterError, match="threshold must be a ThresholdParams"):
        reconstruct_slice(np.zeros((8, 8)), threshold="otsu")
    with pytest.raises(ParameterError, match="contours must be a ContourParams"):
        finish_slice(np.zeros((8, 8), bool), contours={})
    with pytest.raises(ParameterError, match="finish_slice: tissue must be 2-D"):
        finish_slice(np.zeros((8,), bool))


def test_param_fields_match_stage_keywords():
    import inspect

    from airwayimg.reconstruct import contours, selection, smoothing, threshold

    pairs = [
        (threshold.ThresholdParams, threshold.threshold_mask),
        (smoothing.SmoothingParams, smoothing.smooth_mask),
        (selection.SelectionParams, selection.select_objects),
        (contours.ContourParams, contours.find_loops),
    ]
    for cls, fn in pairs:
        names = set(inspect.signature(fn).parameters)
        for f in dataclasses.fields(cls):
            assert f.name in names, (cls.__name__, f.name)


def _wall_with_a_narrow_gap():
    """Two walls of a tube cut lengthwise, the upper one broken by a 4-px gap."""
    tissue = np.zeros((80, 120), bool)
    tissue[20:28, :] = True
    tissue[20:28, 30:34] = False
    tissue[48:56, :] = True
    return tissue


def test_finish_slice_uses_leak_radius():
    # regression: finish_slice passed only two of ContourParams' lumen fields on, so
    # leak_radius_px=0 still closed the leak (classify_lumen alone found no lumen)
    tissue = _wall_with_a_narrow_gap()
    assert not classify_lumen(tissue, leak_radius_px=0).any()
    lumen, loops = finish_slice(tissue, contours=ContourParams(leak_radius_px=0))
    assert not lumen.any()
    assert [lp.kind for lp in loops] == ["basal"] * len(loops)
    lumen, loops = finish_slice(tissue, contours=ContourParams())
    assert lumen[28:48].all() and "apical" in [lp.kind for lp in loops]


def test_contour_params_fields_all_reach_a_stage():
    p = ContourParams(sigma_px=0.5, min_loop_area_px=3.0, max_border_run_px=40.0,
                      connectivity=2, leak_radius_px=1)
    passed = {**p.lumen_kwargs(), **p.loop_kwargs()}
    assert passed == dataclasses.asdict(p)
