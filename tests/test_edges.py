"""Tests of airwayimg.reconstruct.edges: surfaces moved to the half-way intensity, and
the outer surface's dim stretches to the half-way edge of the dim tissue."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.edges import EdgeParams, refine_edges

VOXEL = (2.0, 0.8, 0.8)
R_OUT_UM, R_LUM_UM = 28.0, 16.0


def _tube(dim_level, *, recess_um=2.0, sector_deg=(0.0, 70.0), seed=0, n_z=12, size=160):
    """A tube along z: a bright wall ring (0.7) with one sector of dim tissue
    (``dim_level`` above the background 0), blurred in-plane by 0.5 um, noise 0.03.

    Returns the image, the outer mask (the true disc, recessed by ``recess_um`` over
    the dim sector, as the sticks' chord leaves it), the true lumen mask, the bright
    (thresholded) tissue and the true outer area per slice (pixels).
    """
    rng = np.random.default_rng(seed)
    _dz, dy, dx = VOXEL
    yy, xx = np.mgrid[:size, :size]
    c = (size - 1) / 2.0
    r_um = np.hypot((yy - c) * dy, (xx - c) * dx)
    ang = np.degrees(np.arctan2(yy - c, xx - c)) % 360.0
    in_sector = (ang >= sector_deg[0]) & (ang < sector_deg[1])
    wall = (r_um >= R_LUM_UM) & (r_um < R_OUT_UM)
    signal = np.where(wall, np.where(in_sector, dim_level, 0.7), 0.0)
    plane = ndi.gaussian_filter(signal, 0.5 / dy)
    image = np.stack([plane + rng.normal(0.0, 0.03, plane.shape) for _ in range(n_z)])
    outer2d = (r_um < R_OUT_UM) & ~(in_sector & (r_um >= R_OUT_UM - recess_um))
    outer = np.repeat(outer2d[None], n_z, axis=0)
    lumen = np.repeat((r_um < R_LUM_UM)[None], n_z, axis=0)
    bright = image > 0.35
    true_area = float(np.count_nonzero(r_um < R_OUT_UM))
    return image.astype(np.float32), outer, lumen, bright, true_area


def _outer_area(outer, z):
    return float(np.count_nonzero(outer[z]))


KW = dict(voxel_size_um=VOXEL, min_pixels=200)


def test_dim_stretch_moves_to_the_dim_tissue_edge():
    """A dim sector (0.06 above the background, 2 noise sigmas) whose boundary the
    sticks left 2 um inside the tube: the dim-stretch edge puts it back on the true
    surface (area within 1 % of the true disc; off, 2.8 % short)."""
    image, outer, lumen, bright, true_area = _tube(0.06)
    on, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0, **KW)
    off, _l, _ = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=0.0, **KW)
    z = image.shape[0] // 2
    err_on = _outer_area(on, z) / true_area - 1.0
    err_off = _outer_area(off, z) / true_area - 1.0
    print(f"outer area vs truth: dim edge {err_on:+.2%}, without {err_off:+.2%}")
    assert abs(err_on) < 0.01
    assert err_off < -0.02
    measured = [v for v in rep["basal_dim_offset_um"] if v is not None]
    assert rep["basal_dim_slices_measured"] >= 6 and len(measured) == image.shape[0]
    # the dim stretch moved outwards by about the recess (2 um; the step is placed on
    # the edges of 0.25 um bins)
    assert 1.4 < float(np.median(measured)) < 2.3
    # the bright stretches: on the true edge too
    yy, xx = np.mgrid[:image.shape[1], :image.shape[2]]
    c = (image.shape[1] - 1) / 2.0
    ang = np.degrees(np.arctan2(yy - c, xx - c)) % 360.0
    bright_half = (ang >= 180.0) & (ang < 360.0)
    r = np.hypot(yy - c, xx - c) * VOXEL[1]
    ring = bright_half & (r > R_OUT_UM - 3) & (r < R_OUT_UM + 3)
    assert abs(float(np.count_nonzero(on[z] & ring)) / np.count_nonzero((r < R_OUT_UM) & ring)
               - 1.0) < 0.02


def test_dent_of_background_is_not_filled():
    """The same dent holding only background (no dim tissue): nothing is measured
    there, nothing is added (no tissue from nothing)."""
    image, outer, lumen, bright, true_area = _tube(0.0)
    on, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0, **KW)
    off, _l, _ = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=0.0, **KW)
    z = image.shape[0] // 2
    added = np.count_nonzero(on[z] & ~off[z])
    print(f"added in the background dent: {added} px; measured slices "
          f"{rep['basal_dim_slices_measured']}")
    assert added <= 5


def test_dim_edges_are_reported_and_apical_is_opt_in():
    image, outer, lumen, bright, _ = _tube(0.06)
    _o, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0, **KW)
    assert "basal_dim_offset_um" in rep and "apical_dim_offset_um" not in rep
    _o, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0,
                               dim_apical=True, **KW)
    assert "apical_dim_offset_um" in rep
    # without the bright mask there are no stretches to tell apart: no dim step
    _o, _l, rep = refine_edges(image, outer, lumen, dim_margin_um=3.0, **KW)
    assert "basal_dim_offset_um" not in rep


@pytest.mark.parametrize("bad", [dict(dim_margin_um=-1.0), dict(dim_min_snr=-2.0)])
def test_edge_params_checked(bad):
    with pytest.raises(ParameterError):
        EdgeParams(**bad)


def test_a_tube_along_the_pixel_diagonal_keeps_its_edges():
    """A tube at exactly 45 degrees in the image plane: its edge pixels sit at a few
    distances from the boundary only, and the stray pixels at other distances (ends,
    bends) must not set the edge (they moved the lumen edge out by ~0.5 um: lumen
    volume +3.8 %, wall -4.0 % on this stack)."""
    from airwayimg.reconstruct.pipeline import reconstruct_stack
    from airwayimg.synthetic import make_synthetic_stack

    s = make_synthetic_stack("straight", seed=3, voxel_size_um=(2.0, 0.8, 0.8),
                             shape=(30, 256, 256), angle_deg=45.0)
    g = reconstruct_stack(s.image, voxel_size_um=s.voxel_size_um, seed=0, workers=2).geometry()
    assert abs(g["edges"]["apical_offset_median_um"]) < 0.25
    assert abs(g["lumen_volume_um3"] / s.lumen_volume_um3 - 1) < 0.02
    assert abs(g["wall_volume_um3"] / s.wall_volume_um3 - 1) < 0.025


def test_a_dim_dent_deeper_than_the_move_limit_comes_back():
    """A dim sector whose boundary the sticks left 6 um inside the tube (three times
    the 2 um limit of the bright edge's move): its step to the background is searched
    up to ``dim_reach_um`` beyond the boundary and found there (the notch's square
    corners stay: their nearest boundary is the bright wall beside)."""
    image, outer, lumen, bright, true_area = _tube(0.06, recess_um=6.0)
    on, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0, **KW)
    near, _l, _ = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0,
                               dim_reach_um=3.0, **KW)
    z = image.shape[0] // 2
    err_on, err_near = (_outer_area(m, z) / true_area - 1.0 for m in (on, near))
    print(f"outer area vs truth: reach 10 um {err_on:+.2%}, reach 3 um {err_near:+.2%}")
    assert abs(err_on) < 0.025
    assert err_near < -0.06
    measured = [v for v in rep["basal_dim_offset_um"] if v is not None]
    assert len(measured) == image.shape[0] and 5.0 < float(np.median(measured)) < 6.8


def test_a_deep_dent_of_background_is_not_filled():
    """A 6 um dent holding only background: the search 10 um out finds no step."""
    image, outer, lumen, bright, _ = _tube(0.0, recess_um=6.0)
    on, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0, **KW)
    off, _l, _ = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=0.0, **KW)
    added = int(np.count_nonzero(on & ~off))
    print(f"added in the background dent: {added} px in {image.shape[0]} slices")
    assert added <= 5 * image.shape[0]


def test_specks_beyond_a_dim_stretch_do_not_pull_its_edge():
    """Four specks (bright, but not tissue: the despeckled bright mask leaves them out) 7-9
    um beyond a dim stretch, within the step's search: each bin's median ignores them
    and the dim stretch moves by its recess, not towards them."""
    image, outer, lumen, bright, true_area = _tube(0.06, recess_um=2.0)
    _dz, dy, dx = VOXEL
    c = (image.shape[1] - 1) / 2.0
    rng = np.random.default_rng(5)
    for ang in np.radians(rng.uniform(5.0, 65.0, 4)):
        r = (R_OUT_UM + rng.uniform(7.0, 9.0)) / dy
        y, x = int(round(c + r * np.sin(ang))), int(round(c + r * np.cos(ang)))
        image[:, y - 1:y + 2, x - 1:x + 2] = 0.7
    # (``bright`` was thresholded before the specks were drawn)
    on, _l, rep = refine_edges(image, outer, lumen, bright=bright, dim_margin_um=3.0, **KW)
    measured = [v for v in rep["basal_dim_offset_um"] if v is not None]
    print("dim offsets:", measured)
    assert len(measured) >= image.shape[0] - 2 and 1.3 < float(np.median(measured)) < 2.4
    z = image.shape[0] // 2
    assert abs(_outer_area(on, z) / true_area - 1.0) < 0.012
