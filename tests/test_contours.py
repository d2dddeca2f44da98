"""Stage 5: indicator field, lumen classification, apical/basal loops, contours table."""

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst
from scipy import ndimage as ndi
from shapes import annulus

from airwayimg._geometry import shoelace_area
from airwayimg.errors import ParameterError
from airwayimg.reconstruct.contours import (
    CONTOUR_COLUMNS,
    ContourParams,
    classify_lumen,
    find_loops,
    indicator_field,
    loops_frame,
    loops_from_frame,
)
from airwayimg.reconstruct.types import Loop


def radial_error(loop, centre, radius, keep=None):
    r = np.hypot(loop.points_rc[:, 0] - centre[0], loop.points_rc[:, 1] - centre[1])
    if keep is not None:
        r = r[keep]
    return np.abs(r - radius).max()


def signed_area(points_rc):
    """Shoelace area in (x=col, y=row): positive when counter-clockwise."""
    return shoelace_area(points_rc[:, ::-1])


@pytest.fixture(scope="module")
def straight(small_stacks):
    return small_stacks["straight"]


@pytest.fixture(scope="module")
def banana(small_stacks):
    return small_stacks["banana"]


# ------------------------------------------------------------------ indicator field


def test_indicator_field_2d_3d_consistent():
    m = np.zeros((3, 20, 20), bool)
    m[1, 5:15, 5:15] = True
    f3 = indicator_field(m, sigma_px=1.5)
    assert f3.dtype == np.float32 and f3.shape == m.shape
    for z in range(3):
        np.testing.assert_array_equal(f3[z], indicator_field(m[z], sigma_px=1.5))
    assert f3[0].max() == 0  # in-plane only: nothing leaks between slices
    assert f3.min() >= 0 and f3.max() <= 1
    np.testing.assert_array_equal(indicator_field(m[1], sigma_px=0), m[1].astype(np.float32))


def test_indicator_field_does_not_modify_input():
    m = np.zeros((10, 10), bool)
    m[3:6, 3:6] = True
    before = m.copy()
    indicator_field(m)
    np.testing.assert_array_equal(m, before)


# ------------------------------------------------------------------ annulus accuracy


@pytest.mark.parametrize("centre", [(100.0, 100.0), (100.3, 99.6), (97.5, 101.25)])
def test_annulus_loops_within_half_pixel(centre):
    tissue = annulus((200, 200), centre, 40, 60)
    loops = find_loops(tissue)
    assert [lp.kind for lp in loops] == ["basal", "apical"]
    basal, apical = loops
    # a rasterised edge is only known to +-0.5 px (exactly 0.5 on the axes of an
    # integer centre, where the last pixel inside is at r - 1)
    assert radial_error(basal, centre, 60) <= 0.5 + 1e-6
    assert radial_error(apical, centre, 40) <= 0.5 + 1e-6
    for lp in loops:
        assert signed_area(lp.points_rc) > 0  # counter-clockwise in (x=col, y=row)
        assert not lp.on_border.any()
        assert not np.allclose(lp.points_rc[0], lp.points_rc[-1])  # not repeated
    assert basal.area_px == pytest.approx(np.pi * 60**2, rel=0.01)
    assert apical.area_px == pytest.approx(np.pi * 40**2, rel=0.01)


def test_annulus_on_image_edge_lumen_still_apical():
    centre = (0.0, 99.6)  # the image border cuts the annulus through its centre
    tissue = annulus((140, 200), centre, 40, 60)
    lumen = classify_lumen(tissue)
    rr, cc = np.mgrid[:140, :200]
    truth = np.hypot(rr - centre[0], cc - centre[1]) < 40
    np.testing.assert_array_equal(lumen, truth)
    loops = find_loops(tissue)
    assert [lp.kind for lp in loops] == ["basal", "apical"]
    for lp, radius in zip(loops, (60, 40), strict=True):
        assert lp.on_border.any()
        pts = lp.points_rc
        assert pts[:, 0].min() >= 0 and pts[:, 0].max() <= 139
        assert pts[:, 1].min() >= 0 and pts[:, 1].max() <= 199
        # the vertices clamped onto the border are on row 0
        np.testing.assert_array_equal(pts[lp.on_border, 0], 0.0)
        away = pts[:, 0] >= 2.0
        assert radial_error(lp, centre, radius, keep=away) < 0.5
        assert signed_area(pts) > 0


def test_bands_leaving_through_two_borders():
    """A tube cut lengthwise: two wall bands, the lumen between them reaches both sides."""
    tissue = np.zeros((120, 160), bool)
    tissue[20:40] = True
    tissue[70:90] = True
    lumen = classify_lumen(tissue)
    expected = np.zeros_like(tissue)
    expected[40:70] = True
    np.testing.assert_array_equal(lumen, expected)
    kinds = [lp.kind for lp in find_loops(tissue)]
    assert kinds == ["basal", "apical"]


def test_z_bridge_repairs_a_slice_with_an_open_wall():
    ring = annulus((100, 100), (50, 50), 25, 40)
    stack = np.stack([ring, ring.copy(), ring])
    stack[1, 45:55, 60:100] = False  # a gap through the wall of the middle slice
    per_slice = classify_lumen(stack, z_bridge=False)
    assert per_slice[0].any() and not per_slice[1].any()
    bridged = classify_lumen(stack)
    expected = per_slice[0] & ~stack[1]
    np.testing.assert_array_equal(bridged[1], expected)
    np.testing.assert_array_equal(bridged[0], per_slice[0])
    assert not (bridged & stack).any()
    for z in range(3):  # 3-D input == slice by slice without the bridge
        np.testing.assert_array_equal(per_slice[z], classify_lumen(stack[z]))


def test_exterior_with_corner_is_not_lumen():
    tissue = np.zeros((100, 100), bool)
    tissue[40:60, 20:80] = True  # solid block, no lumen
    assert not classify_lumen(tissue).any()
    loops = find_loops(tissue)
    assert [lp.kind for lp in loops] == ["basal"]


def test_wide_border_opening_is_exterior():
    """A bay opening onto the border over more than max_border_run_px is exterior."""
    tissue = np.zeros((100, 100), bool)
    tissue[10:90, 10:20] = True
    tissue[10:20, 10:] = True
    tissue[80:90, 10:] = True  # a U open to the right border over 60 px
    assert classify_lumen(tissue).sum() == 60 * 80  # default: no tighter than the image
    assert not classify_lumen(tissue, max_border_run_px=40).any()


def test_two_lumen_loops_and_cap():
    rr, cc = np.mgrid[:120, :160]
    tissue = np.hypot((rr - 60) / 50.0, (cc - 80) / 70.0) < 1
    tissue &= np.hypot(rr - 60, cc - 50) >= 15
    tissue &= np.hypot(rr - 60, cc - 110) >= 12
    loops = find_loops(tissue)
    assert [lp.kind for lp in loops] == ["basal", "apical", "apical"]
    assert loops[1].area_px > loops[2].area_px  # sorted by area
    # a cap: a solid disk has only a basal loop
    cap = np.hypot(rr - 60, cc - 80) < 30
    assert [lp.kind for lp in find_loops(cap)] == ["basal"]


def test_small_loops_dropped():
    tissue = annulus((100, 100), (50, 50), 20, 35)
    tissue[5:8, 5:8] = True  # a 9 px speck
    loops = find_loops(tissue, min_loop_area_px=20)
    assert [lp.kind for lp in loops] == ["basal", "apical"]
    assert len(find_loops(tissue, min_loop_area_px=0)) == 3


def test_empty_tissue_no_loops():
    assert find_loops(np.zeros((30, 30), bool)) == []
    assert not classify_lumen(np.zeros((30, 30), bool)).any()


def test_given_lumen_is_used_without_tissue():
    tissue = annulus((100, 100), (50, 50), 20, 35)
    lumen = np.ones_like(tissue)
    loops = find_loops(tissue, lumen)
    apical = [lp for lp in loops if lp.kind == "apical"]
    assert len(apical) == 2  # the inner disk and the exterior ring (cut by the border)


# ------------------------------------------------------------------ synthetic truth


def test_classify_lumen_matches_truth_straight_and_banana(straight, banana):
    """On the truth wall, the rule recovers the truth lumen in every slice
    (straight: the lumen leaves through the image border)."""
    for stack in (straight, banana):
        lum = classify_lumen(stack.wall_mask)
        truth = stack.lumen_mask
        inter = (lum & truth).sum()
        union = (lum | truth).sum()
        assert inter / union > 0.999
    border = straight.lumen_mask[:, [0, -1], :].any() or straight.lumen_mask[:, :, [0, -1]].any()
    assert border


def test_banana_tip_slices_two_apical_loops(banana):
    n_truth = [ndi.label(banana.lumen_mask[z])[1] for z in range(banana.shape[0])]
    sizes = [np.bincount(ndi.label(banana.lumen_mask[z])[0].ravel())[1:]
             for z in range(banana.shape[0])]
    twos = [z for z, (n, sz) in enumerate(zip(n_truth, sizes, strict=True))
            if n == 2 and sz.min() >= 100]
    assert twos
    for z in twos:
        loops = find_loops(banana.wall_mask[z])
        big = [lp for lp in loops if lp.kind == "apical"]
        assert len(big) == 2, z
    # slices through the closed caps: wall without lumen gives basal loops only
    caps = [z for z in range(banana.shape[0])
            if banana.wall_mask[z].sum() > 200 and not banana.lumen_mask[z].any()]
    assert caps
    for z in caps:
        kinds = {lp.kind for lp in find_loops(banana.wall_mask[z])}
        assert kinds == {"basal"}, z


# ------------------------------------------------------------------ loops_frame


def test_loops_frame_columns_and_units():
    tissue = annulus((100, 100), (50, 50), 20, 35)
    loops = find_loops(tissue)
    frame = loops_frame([[], loops, loops[:1]], voxel_size_um=(2.0, 0.5, 0.25))
    assert list(frame.columns) == CONTOUR_COLUMNS
    assert list(frame.columns[:7]) == ["z_index", "z_um", "loop_id", "kind", "point_index",
                                       "x_um", "y_um"]
    assert set(frame["z_index"]) == {1, 2}
    np.testing.assert_allclose(frame["z_um"], frame["z_index"] * 2.0)
    one = frame[(frame.z_index == 1) & (frame.loop_id == 0)]
    np.testing.assert_allclose(one["x_um"], loops[0].points_rc[:, 1] * 0.25)
    np.testing.assert_allclose(one["y_um"], loops[0].points_rc[:, 0] * 0.5)
    np.testing.assert_array_equal(one["point_index"], np.arange(len(one)))
    assert list(frame[frame.z_index == 1].groupby("loop_id")["kind"].first()) == ["basal",
                                                                                    "apical"]
    assert frame["on_border"].dtype == bool


def test_loops_from_frame_inverts_loops_frame(tmp_path):
    tissue = annulus((100, 100), (50, 99), 20, 35)  # cut by the right border
    loops = find_loops(tissue)
    assert any(lp.on_border.any() for lp in loops)
    by_slice = [[], loops, [], loops[:1]]
    vox = (2.0, 0.5, 0.25)
    frame = loops_frame(by_slice, voxel_size_um=vox)
    for table in (frame, frame.sample(frac=1.0, random_state=0)):  # any row order
        back = loops_from_frame(table, voxel_size_um=vox, n_slices=6)
        assert len(back) == 6 and back[4:] == [[], []]
        for got, want in zip(back, by_slice + [[], []], strict=True):
            assert [lp.kind for lp in got] == [lp.kind for lp in want]
            for a, b in zip(got, want, strict=True):
                np.testing.assert_allclose(a.points_rc, b.points_rc, rtol=1e-12, atol=1e-12)
                np.testing.assert_array_equal(a.on_border, b.on_border)
    # through the file: CSV text, on_border read back as text
    frame.to_csv(tmp_path / "c.csv", index=False)
    back = loops_from_frame(pd.read_csv(tmp_path / "c.csv", dtype={"on_border": str}),
                            voxel_size_um=vox)
    np.testing.assert_array_equal(back[1][0].on_border, loops[0].on_border)
    with pytest.raises(ParameterError, match="lacks column.s. kind"):
        loops_from_frame(frame.drop(columns="kind"), voxel_size_um=vox)


def test_loops_frame_empty_has_dtypes():
    frame = loops_frame([[], []], voxel_size_um=(1, 1, 1))
    assert list(frame.columns) == CONTOUR_COLUMNS and len(frame) == 0
    assert frame["z_index"].dtype == np.int64 and frame["x_um"].dtype == float
    assert pd.api.types.is_object_dtype(frame["kind"])


# ------------------------------------------------------------------ validation


def test_bad_inputs():
    with pytest.raises(ParameterError, match="find_loops: tissue must be 2-D"):
        find_loops(np.zeros((2, 5, 5), bool))
    with pytest.raises(ParameterError, match="find_loops: tissue is empty"):
        find_loops(np.zeros((0, 5), bool))
    with pytest.raises(ParameterError, match="find_loops: lumen shape"):
        find_loops(np.zeros((5, 5), bool), np.zeros((4, 5), bool))
    with pytest.raises(ParameterError, match="sigma_px"):
        find_loops(np.zeros((5, 5), bool), sigma_px=-1)
    with pytest.raises(ParameterError, match="indicator_field: mask must be 2-D or 3-D"):
        indicator_field(np.zeros(5, bool))
    with pytest.raises(ParameterError, match="classify_lumen: connectivity"):
        classify_lumen(np.zeros((5, 5), bool), connectivity=3)
    with pytest.raises(ParameterError, match="max_border_run_px"):
        classify_lumen(np.zeros((5, 5), bool), max_border_run_px=0)
    with pytest.raises(ParameterError, match="min_loop_area_px"):
        ContourParams(min_loop_area_px=-1)
    with pytest.raises(ParameterError, match="loops_frame: voxel_size_um"):
        loops_frame([], voxel_size_um=(1, 1))
    with pytest.raises(ParameterError, match="loops_frame: voxel_size_um"):
        loops_frame([], voxel_size_um=(1, 0, 1))


def test_params_match_function_keywords():
    import dataclasses
    import inspect

    names = set(inspect.signature(find_loops).parameters)
    for f in dataclasses.fields(ContourParams):
        assert f.name in names
    loops = find_loops(annulus((80, 80), (40, 40), 15, 30),
                       **dataclasses.asdict(ContourParams()))
    assert [lp.kind for lp in loops] == ["basal", "apical"]
    assert isinstance(loops[0], Loop)


# ------------------------------------------------------------------ laws (hypothesis)


@settings(max_examples=25, deadline=None)
@given(
    cr=hst.floats(70, 90),
    cc=hst.floats(70, 90),
    r_in=hst.floats(12, 30),
    wall=hst.floats(8, 25),
)
def test_annulus_law(cr, cc, r_in, wall):
    """Any rasterised annulus: one basal and one apical loop, each within 0.5 px of its
    circle (+ the sigma^2 / 2r curvature bias of the blurred edge), CCW, and encloses
    the area of the rasterised disk (its pixel count)."""
    r_out = r_in + wall
    tissue = annulus((160, 160), (cr, cc), r_in, r_out)
    loops = find_loops(tissue)
    assert [lp.kind for lp in loops] == ["basal", "apical"]
    for lp, radius in zip(loops, (r_out, r_in), strict=True):
        assert radial_error(lp, (cr, cc), radius) <= 0.5 + 1.0 / (2 * radius) + 1e-6
        assert signed_area(lp.points_rc) > 0
        rr, cc_ = np.mgrid[:160, :160]
        n_px = np.count_nonzero(np.hypot(rr - cr, cc_ - cc) < radius)
        assert lp.area_px == pytest.approx(n_px, rel=0.02)


@settings(max_examples=15, deadline=None)
@given(dr=hst.integers(-20, 20), dc=hst.integers(-20, 20))
def test_loops_move_with_the_tissue(dr, dc):
    base = annulus((160, 160), (80.3, 79.6), 20, 34)
    shifted = np.roll(base, (dr, dc), axis=(0, 1))
    a, b = find_loops(base), find_loops(shifted)
    assert [lp.kind for lp in a] == [lp.kind for lp in b]
    for la, lb in zip(a, b, strict=True):
        assert la.points_rc.shape == lb.points_rc.shape
        np.testing.assert_allclose(np.sort(lb.points_rc[:, 0]), np.sort(la.points_rc[:, 0]) + dr,
                                   atol=1e-9)
        np.testing.assert_allclose(np.sort(lb.points_rc[:, 1]), np.sort(la.points_rc[:, 1]) + dc,
                                   atol=1e-9)


def test_leak_through_a_narrow_wall_gap_is_closed():
    # a horizontal tube cut lengthwise: two walls, lumen between, all reaching the borders;
    # the upper wall has a 4-px gap (a dim cell) 30 px from the left border
    tissue = np.zeros((80, 120), bool)
    tissue[20:28, :] = True    # upper wall
    tissue[20:28, 30:34] = False  # the gap
    tissue[48:56, :] = True    # lower wall
    lumen_true = np.zeros_like(tissue)
    lumen_true[28:48, :] = True
    plain = classify_lumen(tissue, leak_radius_px=0)
    assert not plain[28:48, 20:100].any()  # the leak makes it all exterior
    closed = classify_lumen(tissue)
    assert closed[28:48].all()
    assert not closed[:20].any() and not closed[56:].any()  # the exterior stays exterior
    with pytest.raises(ParameterError, match="leak_radius_px"):
        classify_lumen(tissue, leak_radius_px=-1)


def test_spacing_um_is_a_deprecated_alias_of_voxel_size_um():
    from airwayimg.reconstruct.surfaces import lumen_volume_um3

    lp = Loop(np.array([[0.0, 0.0], [0.0, 2.0], [2.0, 2.0]]), "basal", np.zeros(3, bool))
    new = loops_frame([[lp]], voxel_size_um=(2.0, 0.5, 0.25))
    with pytest.warns(DeprecationWarning, match="spacing_um is deprecated, use voxel_size_um"):
        old = loops_frame([[lp]], spacing_um=(2.0, 0.5, 0.25))
    assert old.equals(new)
    with pytest.warns(DeprecationWarning):
        assert lumen_volume_um3(np.ones(3), spacing_um=(2, 1, 1)) == 4.0
    with pytest.raises(ParameterError, match="pass voxel_size_um only"):
        loops_frame([], voxel_size_um=(1, 1, 1), spacing_um=(1, 1, 1))


def test_masks_with_nan_or_text_are_refused():
    m = np.zeros((6, 6))
    m[2, 2] = np.nan
    with pytest.raises(ParameterError, match="find_loops: tissue contains NaN"):
        find_loops(m)
    with pytest.raises(ParameterError, match="classify_lumen: tissue must be a boolean mask"):
        classify_lumen(np.full((4, 4), "x"))
