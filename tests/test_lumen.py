"""Lumen restoration (airwayimg.reconstruct.lumen) against constructed masks."""

import numpy as np
import pytest

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.lumen import (
    LumenParams,
    restore_lumen,
    smooth_volume_preserving,
    wide_background,
)
from airwayimg.reconstruct.sticks import stick_filter


def _strip_stack(width_px=16, n=5):
    """Two walls with a lumen strip between them, in n slices; sticks fill the strip."""
    t = np.zeros((n, 100, 140), bool)
    t[:, 30:42, :] = True
    t[:, 42 + width_px : 54 + width_px, :] = True
    sticks = np.stack([stick_filter(s) for s in t])
    return t, sticks


def test_sticks_fill_a_narrow_lumen_and_restoration_brings_it_back():
    t, sticks = _strip_stack(width_px=16)
    truth = np.zeros_like(t)
    truth[:, 42:58, :] = True
    assert sticks[:, 42:58, 20:120].all()  # the stick filter bridged the 16-px lumen
    seed = np.zeros_like(t)
    seed[0] = truth[0]  # one slice kept its lumen
    out = restore_lumen(seed, thresholded=t, sticks=sticks, steps=4, smooth_sigma_um=(0, 0, 0),
                        method="grow")
    assert np.array_equal(out, truth)  # the other 4 slices are reached within 4 z-steps


def test_growth_is_bounded_by_steps():
    t, sticks = _strip_stack(width_px=16, n=8)
    seed = np.zeros_like(t)
    seed[0, 42:58, :] = True
    out = restore_lumen(seed, thresholded=t, sticks=sticks, steps=3, smooth_sigma_um=(0, 0, 0),
                        method="grow")
    assert out[:4, 42:58].all() and not out[4:].any()


def test_dim_gap_narrower_than_the_disk_stays_bridged():
    # a wall with a dim cell 10 px wide: not wide background for radius 7
    t = np.zeros((1, 80, 120), bool)
    t[0, 30:42, :] = True
    t[0, 30:42, 50:60] = False
    sticks = stick_filter(t[0])[None]
    assert sticks[0, 30:42, 50:60].all()
    wide = wide_background(t, sticks, radius_px=7)
    # only the gap's outer rows, touched by disks in the open background, are wide
    assert not wide[0, 32:40, 50:60].any()
    lumen = np.zeros_like(t)
    lumen[0, 42:80, :] = True  # the lumen below the wall
    out = restore_lumen(lumen, thresholded=t, sticks=sticks, method="grow")
    assert not out[0, 32:40, 50:60].any()  # the dim cell is not taken into the lumen
    assert not out[0, :30].any()  # and the lumen does not leak through it


def test_smoothing_preserves_volume_and_reduces_roughness():
    rng = np.random.default_rng(0)
    z, y, x = np.mgrid[0:20, 0:60, 0:60]
    r = np.hypot(y - 30, x - 30)
    rough = r < 15 + rng.normal(0, 1.0, r.shape)
    out = smooth_volume_preserving(rough, sigma_vox=(1.0, 2.0, 2.0))
    assert abs(int(out.sum()) - int(rough.sum())) <= 0.002 * rough.sum()
    # fewer boundary faces: a smoother surface
    def faces(m):
        return sum(int(np.count_nonzero(np.diff(m.astype(np.int8), axis=a))) for a in (1, 2))
    assert faces(out) < 0.8 * faces(rough)


def test_restore_off_and_2d_input():
    t, sticks = _strip_stack(n=1)
    lum = np.zeros(t.shape[1:], bool)
    lum[45:50, :] = True
    unchanged = restore_lumen(lum, thresholded=t[0], sticks=sticks[0], restore=False)
    assert np.array_equal(unchanged, lum)
    out = restore_lumen(lum, thresholded=t[0], sticks=sticks[0], steps=20)
    assert out[42:58].all()


def test_bad_parameters():
    with pytest.raises(ParameterError, match="radius_px"):
        LumenParams(radius_px=0)
    with pytest.raises(ParameterError, match="steps"):
        LumenParams(steps=-1)
    with pytest.raises(ParameterError, match="smooth_sigma_um"):
        LumenParams(smooth_sigma_um=(1, 2))
    with pytest.raises(ParameterError, match="lumen"):
        restore_lumen(np.zeros(5, bool), thresholded=np.zeros(5, bool), sticks=np.zeros(5, bool))


def _tube_with_dim_cells(dim_region, *, shape, dz_um, seed, excess, noise):
    """A tube along x (dz x 1 x 1 um voxels, lumen radius 14 um, wall 10 um, centred in
    the (Z, Y, X) field ``shape``) whose lumen the sticks filled above and below 8 um from
    its centre; the wall voxels where ``dim_region(zu, yu, x)`` holds (um from the axis,
    x in voxels) are dim cells brighter than the lumen by ``excess`` under gaussian noise
    of ``noise`` (the wall is 0.6). Returns (lumen, dim, classified, tissue, bright wall,
    image)."""
    z, y, x = np.mgrid[0:shape[0], 0:shape[1], 0:shape[2]]
    zu, yu = z * dz_um - (shape[0] - 1) * dz_um / 2.0, y - (shape[1] - 1) / 2.0
    r = np.hypot(zu, yu)
    lumen = r < 14
    wall = (r >= 14) & (r < 24)
    dim = wall & dim_region(zu, yu, x)
    rng = np.random.default_rng(seed)
    image = np.where(wall, 0.6, 0.0) + rng.normal(0, noise, lumen.shape)
    image[dim] = excess + rng.normal(0, noise, int(dim.sum()))
    classified = lumen & (np.abs(zu) < 8)
    tissue = (wall | lumen) & ~classified
    return lumen, dim, classified, tissue, wall & ~dim, image.astype(np.float32)


def _tube_with_dim_patch(seed=0, excess=0.03, noise=0.05):
    """2 x 1 x 1 um voxels; a patch of dim cells (16 x 14 um, the wall's whole depth) on
    the lumen's top."""
    return _tube_with_dim_cells(
        lambda zu, yu, x: (zu > 0) & (np.abs(yu) < 7) & (x >= 16) & (x < 32),
        shape=(26, 64, 48), dz_um=2.0, seed=seed, excess=excess, noise=noise)


def test_dim_cells_wider_than_the_ball_stay_tissue():
    """The ball fits into a patch of dim cells on the lumen wider than its diameter; their
    local mean (dark voxels only, ~75 of them) tells them from the lumen even when they
    are brighter by less than the noise (0.03 under 0.05), and the lumen is recovered."""
    from airwayimg.reconstruct.lumen import recover_lumen

    lumen, dim, classified, tissue, bright, image = _tube_with_dim_patch()
    kw = dict(tissue=tissue, thresholded=bright, voxel_size_um=(2.0, 1.0, 1.0),
              ball_radius_um=5.0, image=image)
    blind = recover_lumen(classified, dim_sigma=0.0, **kw)
    assert blind[dim].mean() > 0.5  # without the intensity test the ball takes the patch
    median = recover_lumen(classified, dim_sigma=2.5, dim_test="median", **kw)
    assert median[dim].mean() > 0.3  # the 5 x 5 median (the earlier default) takes much
    out = recover_lumen(classified, dim_sigma=2.5, dim_test="mean", **kw)
    assert out[dim].mean() < 0.1, f"{out[dim].mean():.1%} of the dim patch taken as lumen"
    assert out[lumen].mean() > 0.97, f"lumen recovered {out[lumen].mean():.1%}"
    assert not out[bright].any()


def test_dim_cell_test_keeps_clear_of_specks():
    """A bright speck in the lumen (removed from the threshold mask, as the pipeline does
    before the sticks) does not make a hole: ``bright`` holds it."""
    from airwayimg.reconstruct.lumen import recover_lumen

    lumen, _dim, classified, tissue, bright, image = _tube_with_dim_patch()
    speck = np.zeros_like(lumen)
    speck[12:14, 30:33, 40:43] = True  # inside the lumen, 1 um from nothing bright
    image[speck] = 0.9
    kw = dict(tissue=tissue, thresholded=bright, voxel_size_um=(2.0, 1.0, 1.0),
              ball_radius_um=5.0, image=image, dim_sigma=2.5, dim_test="mean")
    out = recover_lumen(classified, bright=bright | speck, **kw)
    assert out[lumen & ~speck].mean() > 0.97


def test_pockets_see_dim_cells_the_window_does_not():
    """A dim patch brighter than the lumen by 0.3 of the noise (0.015 under 0.05): the
    6 um window's mean does not see it, the pocket the ball bulges into, judged as a
    whole ('local', the default), does."""
    from airwayimg.reconstruct.lumen import recover_lumen

    for seed in (0, 1):
        lumen, dim, classified, tissue, bright, image = _tube_with_dim_patch(seed=seed,
                                                                             excess=0.015)
        kw = dict(tissue=tissue, thresholded=bright, voxel_size_um=(2.0, 1.0, 1.0),
                  ball_radius_um=5.0, image=image, dim_sigma=2.5)
        window = recover_lumen(classified, dim_test="mean", **kw)
        out = recover_lumen(classified, **kw)
        assert window[dim].mean() > 0.3
        assert out[dim].mean() < 0.2, f"{out[dim].mean():.1%} of the dim patch taken"
        assert out[lumen].mean() > 0.97, f"lumen recovered {out[lumen].mean():.1%}"
        assert not out[bright].any()


def test_dim_test_holds_under_photon_noise():
    """Poisson noise (60 photons at full scale; the noise grows with the brightness) on
    a blurred tube: the tails of the wall's blur in the lumen are noisier than the
    lumen's middle; the default test measures the noise where it judges and keeps the
    lumen, while the 5 x 5 median takes 7-9 % of it for dim cells."""
    from scipy import ndimage as ndi

    from airwayimg.reconstruct.lumen import recover_lumen

    for seed in (0, 1):
        lumen, dim, classified, tissue, bright, _ = _tube_with_dim_patch(seed=seed)
        clean = np.where(bright, 0.6, 0.0) + np.where(dim, 0.05, 0.0) + 0.005
        clean = ndi.gaussian_filter(clean, sigma=(0.6, 0.8, 0.8))
        rng = np.random.default_rng(seed)
        image = (rng.poisson(clean * 60.0) / 60.0).astype(np.float32)
        kw = dict(tissue=tissue, thresholded=bright, voxel_size_um=(2.0, 1.0, 1.0),
                  ball_radius_um=5.0, image=image, dim_sigma=2.5)
        median = recover_lumen(classified, dim_test="median", **kw)
        out = recover_lumen(classified, **kw)
        assert median[lumen].mean() < 0.95
        assert out[lumen].mean() > 0.98, f"lumen recovered {out[lumen].mean():.1%}"
        assert out[dim].mean() < 0.05


def _tube_with_side_cell(seed=0, excess=0.03, noise=0.05):
    """3 x 1 x 1 um voxels; a dim cell (12 um along x, 16 um in z, the wall's whole depth)
    in the side wall: in the slices across it the cell lies beside the lumen."""
    return _tube_with_dim_cells(
        lambda zu, yu, x: (np.abs(zu) < 8) & (yu > 0) & (x >= 20) & (x < 32),
        shape=(19, 64, 60), dz_um=3.0, seed=seed, excess=excess, noise=noise)


def test_the_skin_of_a_cell_beside_the_lumen_stays_tissue():
    """The balls bulge into the mouth of a dim cell beside the lumen, and the window
    test does not see the cell's skin there (its window straddles lumen and cell): the
    recovery took 9-10 % of the cell (53-60 of its 600 voxels on each of 4 seeds); the
    half-way edge across the interface gives back all but 3-7 %."""
    from airwayimg.reconstruct.lumen import recover_lumen

    taken = []
    for seed in range(4):
        lumen, dim, classified, tissue, bright, image = _tube_with_side_cell(seed=seed)
        out = recover_lumen(classified, tissue=tissue, thresholded=bright,
                            voxel_size_um=(3.0, 1.0, 1.0), ball_radius_um=5.0, image=image,
                            dim_sigma=2.5)
        taken.append(out[dim].mean())
        assert out[lumen].mean() > 0.99, f"lumen recovered {out[lumen].mean():.1%}"
        assert not out[bright].any()
    assert max(taken) < 0.08 and np.median(taken) < 0.05, \
        f"cell taken {np.round(taken, 3).tolist()}"


def _channel_with_bright_band(seed=0):
    """A tube along x (lumen radius 9 um, 2 x 1 x 1 um voxels) classified only at its
    start (x < 10), whose lumen holds a band 8 um long, across the whole channel,
    brighter by 0.06 under noise 0.03 (as the blur of a wall makes it where the lumen
    narrows): the dim-cell test flags it."""
    z, y, x = np.mgrid[0:16, 0:40, 0:64]
    r = np.hypot(z * 2.0 - 15.0, y - 19.5)
    lumen, wall = r < 9, (r >= 9) & (r < 15)
    band = lumen & (x >= 28) & (x < 36)
    rng = np.random.default_rng(seed)
    image = np.where(wall, 0.6, 0.0) + np.where(band, 0.06, 0.0) + rng.normal(0, 0.03, r.shape)
    classified = lumen & (x < 10)
    tissue = (wall | lumen) & ~classified
    return lumen, band, classified, tissue, wall, image.astype(np.float32), x


def test_a_dim_blob_never_cuts_the_lumen_channel():
    from airwayimg.reconstruct.lumen import recover_lumen

    lumen, band, classified, tissue, wall, image, x = _channel_with_bright_band()
    kw = dict(tissue=tissue, thresholded=wall, voxel_size_um=(2.0, 1.0, 1.0),
              ball_radius_um=3.6, image=image, dim_sigma=2.5)
    cut = recover_lumen(classified, spare_channel=False, **kw)
    assert not cut[lumen & (x >= 40)].any()  # the band stopped every ball
    out = recover_lumen(classified, **kw)
    assert out[lumen].mean() > 0.99, f"lumen recovered {out[lumen].mean():.1%}"
    assert not out[wall].any()


def test_envelope_closed_across_the_slices_a_side_wall_gap_opened():
    """A tube lying in the image plane (1 x 1 x 3 um voxels, lumen radius 16 um, wall
    12 um) whose side wall is broken (a dim cell: dark in the threshold, no tissue) in
    its middle slices, so that no lumen was classified there, while the sticks filled
    the lumen in the slices above: the envelope has a 15 um gap in z that the 12 um
    bridging does not close; ``envelope_bridge_um`` closes it and the lumen comes back,
    without going out of the tube."""
    z, y, x = np.mgrid[0:24, 0:80, 0:60]
    zu, yu = (z - 11.5) * 3.0, y - 39.5
    r = np.hypot(zu, yu)
    lumen = r < 16
    wall = (r >= 16) & (r < 28)
    gap = wall & (yu > 0) & (np.abs(zu) < 9) & (x >= 20) & (x < 44)
    leaked = (zu > -6) & (zu < 9)  # these slices' lumen joined the exterior
    filled = lumen & (zu >= 9)  # the sticks filled the lumen above
    classified = lumen & ~leaked & ~filled
    thresholded = wall & ~gap
    tissue = thresholded | filled
    kw = dict(thresholded=thresholded, sticks=tissue, voxel_size_um=(3.0, 1.0, 1.0),
              tissue=tissue, bridge_slices=4, ball_radius_um=6.0, z_extend_um=0.0)
    before = restore_lumen(classified, envelope_bridge_um=0.0, **kw)
    assert before[lumen & leaked].mean() < 0.5  # the 12 um bridging alone leaves it out
    out = restore_lumen(classified, **kw)
    assert out[lumen & leaked].mean() > 0.95, f"{out[lumen & leaked].mean():.1%}"
    assert not out[~(lumen | wall)].any()  # nothing outside the tube


def test_only_gaps_with_the_lumen_at_one_end_are_closed():
    """Along z: a gap between lumen and tissue is closed, one between two walls (a bay of
    exterior inside a bend) is not, nor a gap longer than the limit."""
    from airwayimg.reconstruct.lumen import _close_lumen_gaps

    col = np.array([1, 1, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 1], bool)
    lum = np.array([0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1], bool)
    out = _close_lumen_gaps(col[:, None, None], lum[:, None, None], 4)[:, 0, 0]
    assert out[2:5].all()  # lumen below, tissue above
    assert not out[6:8].any()  # tissue at both ends
    assert not out[9:15].any()  # six slices: longer than 4
    out = _close_lumen_gaps(col[:, None, None], lum[:, None, None], 6)[:, 0, 0]
    assert out[9:15].all() and not out[6:8].any()
