"""Dim cells (airwayimg.reconstruct.dimcells) against constructed tubes with known cells."""

import numpy as np

from airwayimg.reconstruct.dimcells import dark_window_mean, dim_cells_outside


def _tube_with_dents(seed=0, excess=0.05, noise=0.05):
    """A tube along x (2 x 1 x 1 um voxels, outer radius 20 um, lumen 11 um), bright
    (0.6) with two dents 16 x 16 um wide and 6 um deep in its outer surface (wider than
    the edge stage's 8 um closing ball), as the sticks leave where a cluster of cells is
    dark: one holding dim cells (``excess`` above the
    background), one holding background. Gaussian noise ``noise`` everywhere."""
    z, y, x = np.mgrid[0:30, 0:70, 0:100]
    zu, yu = z * 2.0 - 29.0, y - 34.5
    r = np.hypot(zu, yu)
    tube = r < 20
    lumen = r < 11
    rng = np.random.default_rng(seed)
    image = np.where(tube & ~lumen, 0.6, 0.0) + rng.normal(0, noise, tube.shape)
    cap = (r >= 14) & (r < 20) & (yu < -8) & (np.abs(zu) < 8)
    dim_dent = cap & (x >= 10) & (x < 26)
    empty_dent = cap & (x >= 60) & (x < 76)
    image[dim_dent] = excess + rng.normal(0, noise, int(dim_dent.sum()))
    image[empty_dent] = rng.normal(0, noise, int(empty_dent.sum()))
    outer = tube & ~dim_dent & ~empty_dent
    return outer, dim_dent, empty_dent, image.astype(np.float32)


def test_dim_cluster_is_added_background_dent_is_not():
    outer, dim_dent, empty_dent, image = _tube_with_dents()
    added = dim_cells_outside(outer, image=image, bright=image > 0.3,
                              voxel_size_um=(2.0, 1.0, 1.0), outer_reach_um=20.0)
    assert added[dim_dent].mean() > 0.5, f"{added[dim_dent].mean():.0%} of the dim cells"
    assert not added[empty_dent].any()
    assert not (added & ~dim_dent).sum() > 0.02 * dim_dent.sum()  # nothing else


def test_off_and_nothing_to_add():
    outer, dim_dent, _empty, image = _tube_with_dents()
    kw = dict(image=image, bright=image > 0.3, voxel_size_um=(2.0, 1.0, 1.0))
    assert not dim_cells_outside(outer, outer_reach_um=0.0, **kw).any()
    # every dent background: nothing is added
    _o, _d, _e, flat = _tube_with_dents(excess=0.0)
    assert not dim_cells_outside(outer, outer_reach_um=20.0, image=flat, bright=flat > 0.3,
                                 voxel_size_um=(2.0, 1.0, 1.0)).sum() > 0.02 * dim_dent.sum()


def test_window_mean_ignores_unweighted_voxels():
    img = np.zeros((3, 30, 30), np.float32)
    img[:, :, 15:] = 10.0  # bright, not weighted
    w = np.zeros(img.shape, bool)
    w[:, :, :15] = True
    mean, fill = dark_window_mean(img, w, voxel_size_um=(2.0, 1.0, 1.0))
    assert np.allclose(mean[w], 0.0)
    assert fill[1, 15, 14] < 1.0 and fill[1, 15, 3] == 1.0


def test_pockets_judged_against_the_lumen_beside_them():
    """Two pockets of 240 voxels beside a lumen whose level rises from 0 to 0.05 across
    the field (background left by the flattening): the one 0.02 above the lumen next to
    it (under noise 0.05) is dim, the one at the lumen's level is not, although it is
    brighter than the lumen's mean over the field."""
    from airwayimg.reconstruct.dimcells import dim_pockets

    rng = np.random.default_rng(3)
    shape = (4, 60, 120)
    ramp = np.linspace(0.0, 0.05, shape[2])[None, None, :]
    img = (ramp + rng.normal(0, 0.05, shape)).astype(np.float32)
    labels = np.zeros(shape, int)
    labels[:, 40:52, 10:15] = 1   # dim, where the lumen is darkest
    labels[:, 40:52, 100:105] = 2  # lumen-level, where it is brightest
    img[labels == 1] += 0.02
    core = labels == 0
    far = np.ones(shape, bool)
    dim = dim_pockets(img, labels, far, core, 2.5, voxel_size_um=(2.0, 1.0, 1.0))
    assert dim.tolist() == [False, True, False]


def _lumen_beside_cell(seed, excess, noise=0.05, bulge_px=2):
    """A lumen (level 0, x < 30) beside a dim cell (``excess`` above it, x >= 30),
    1 x 1 um pixels, 2 um slices, gaussian noise; the recovered lumen reaches
    ``bulge_px`` into the cell, as the recovery's balls bulge into a cell's mouth."""
    rng = np.random.default_rng(seed)
    img = rng.normal(0, noise, (6, 48, 60)).astype(np.float32)
    img[:, :, 30:] += excess
    reached = np.zeros(img.shape, bool)
    reached[:, :, : 30 + bulge_px] = True
    core = np.zeros(img.shape, bool)
    core[:, :, :26] = True
    near = np.full(img.shape, 3.0, np.float32)  # nothing bright anywhere near
    return img, reached, np.ones(img.shape, bool), near, core


def test_dim_interface_gives_the_skin_back_to_the_cell():
    """The cell is brighter than the lumen by less than the noise of a voxel (0.04 under
    0.05): the profile across the interface, pooled over its whole stretch, puts the
    edge at the half-way intensity; the 2 px the lumen took go back, none beyond."""
    from airwayimg.reconstruct.dimcells import dim_interface

    for seed in range(3):
        img, reached, dark, near, core = _lumen_beside_cell(seed, 0.04)
        skin = dim_interface(reached, dark, img, near, core, 2.5,
                             voxel_size_um=(2.0, 1.0, 1.0))
        assert skin[:, :, 30:32].mean() > 0.95, f"{skin[:, :, 30:32].mean():.0%} of the skin"
        assert not skin[:, :, :30].any()
        assert not (skin & ~reached).any()


def test_dim_interface_leaves_a_lumen_level_neighbour_alone():
    """Dark voxels beside the lumen at the lumen's own level (lumen the balls did not
    reach, not a cell): nothing is taken out of the lumen."""
    from airwayimg.reconstruct.dimcells import dim_interface

    for seed in range(3):
        img, reached, dark, near, core = _lumen_beside_cell(seed, 0.0)
        skin = dim_interface(reached, dark, img, near, core, 2.5,
                             voxel_size_um=(2.0, 1.0, 1.0))
        assert skin.sum() <= 0.02 * reached[:, :, 30:32].sum()
