"""Tests of airwayimg.synthetic: the generator's analytic ground truth."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from airwayimg.errors import ParameterError
from airwayimg.io import read_stack
from airwayimg.synthetic import (
    SPINDLE_POLE_COLUMNS,
    SPINDLE_TRUTH_COLUMNS,
    axis_truth_distance,
    make_spindles,
    make_synthetic_stack,
)

SMALL = dict(shape=(24, 160, 160), lumen_radius_um=8.0, wall_thickness_um=6.0)
MEDIUM = dict(shape=(40, 256, 256), lumen_radius_um=12.0, wall_thickness_um=9.0)


@pytest.fixture(scope="module", params=["straight", "banana", "tilted"])
def medium(request):
    return make_synthetic_stack(request.param, **MEDIUM)


@pytest.fixture(scope="module")
def banana_small():
    return make_synthetic_stack("banana", **SMALL)


def _trapezoid_volume(mask, spacing):
    """Volume of a mask inside the box of pixel centres (border voxels weigh 1/2 per face)."""
    w = np.ones(mask.shape)
    for ax in range(3):
        for end in (0, -1):
            sl = [slice(None)] * 3
            sl[ax] = end
            w[tuple(sl)] *= 0.5
    return float((mask * w).sum() * np.prod(spacing))


def _mask_area(mask, spacing):
    """Area of a mask's boundary by marching cubes on a slightly smoothed indicator."""
    from skimage.measure import marching_cubes, mesh_surface_area

    sigma = [0.6 * max(spacing) / s for s in spacing]
    f = ndi.gaussian_filter(mask.astype(np.float32), sigma=sigma, mode="nearest")
    verts, faces, _, _ = marching_cubes(f, 0.5, spacing=spacing)
    return mesh_surface_area(verts, faces)


@pytest.mark.parametrize("geometry", ["straight", "banana", "tilted"])
@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32"])
def test_shapes_and_dtypes(geometry, dtype):
    s = make_synthetic_stack(geometry, dtype=dtype, **SMALL)
    assert s.image.shape == SMALL["shape"] and s.image.dtype == np.dtype(dtype)
    for m in (s.lumen_mask, s.wall_mask, s.corner_mask):
        assert m.shape == s.image.shape and m.dtype == bool
    assert not (s.lumen_mask & s.wall_mask).any()
    assert s.outer_radius_um == pytest.approx(14.0)
    if dtype == "float32":
        assert s.image.min() >= 0 and s.image.max() <= 1


def test_volume_and_area_against_masks(medium):
    s = medium
    vol = _trapezoid_volume(s.lumen_mask, s.voxel_size_um)
    assert vol == pytest.approx(s.lumen_volume_um3, rel=0.02)
    area = _mask_area(s.lumen_mask, s.voxel_size_um)
    assert area == pytest.approx(s.apical_area_um2, rel=0.03)
    wall = _trapezoid_volume(s.wall_mask, s.voxel_size_um)
    assert wall == pytest.approx(s.wall_volume_um3, rel=0.02)
    # basal surface: boundary of lumen + wall (the cut faces at the box are open)
    basal = _mask_area(s.wall_mask | s.lumen_mask, s.voxel_size_um)
    assert basal == pytest.approx(s.basal_area_um2, rel=0.03)


def test_straight_volume_analytic():
    # Tube along x (angle 0) fully inside in y and z: the clipped cylinder is exact.
    s = make_synthetic_stack("straight", angle_deg=0.0, **SMALL)
    length = (SMALL["shape"][2] - 1) * 0.8
    assert s.lumen_volume_um3 == pytest.approx(np.pi * 8.0**2 * length, rel=1e-6)
    assert s.apical_area_um2 == pytest.approx(2 * np.pi * 8.0 * length, rel=1e-6)
    assert s.axis_length_um == pytest.approx(length, rel=1e-9)


def test_banana_pappus():
    s = make_synthetic_stack("banana", arc_radius_um=36.0, **SMALL)
    span = np.radians(135.0)
    r = 8.0
    assert s.lumen_volume_um3 == pytest.approx(np.pi * r * r * 36 * span + 4 / 3 * np.pi * r**3)
    assert s.axis_length_um == pytest.approx(36 * span, rel=1e-4)


def test_axis_inside_lumen_and_dense(medium):
    s = medium
    p = s.axis_points_um
    dz, dy, dx = s.voxel_size_um
    idx = np.rint(p[:, ::-1] / [dz, dy, dx]).astype(int)
    assert s.lumen_mask[idx[:, 0], idx[:, 1], idx[:, 2]].all()
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 1.0
    np.testing.assert_allclose(np.linalg.norm(s.axis_tangents, axis=1), 1.0)
    hi = np.array([(s.shape[2] - 1) * dx, (s.shape[1] - 1) * dy, (s.shape[0] - 1) * dz])
    assert (p >= -1e-9).all() and (p <= hi + 1e-9).all()


def test_tube_reaches_border_or_not(medium):
    s = medium
    border = np.zeros(s.shape[1:], bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    touches = (s.lumen_mask & border).any() or s.lumen_mask[[0, -1]].any()
    assert touches == (s.geometry != "banana")


def test_corner_object_separate(medium):
    s = medium
    assert s.corner_mask.any()
    tube = ndi.binary_dilation(s.wall_mask | s.lumen_mask, iterations=2)
    assert not (tube & s.corner_mask).any()
    # it is cut by an image corner: it touches two image borders in every slice
    for z in (0, s.shape[0] // 2, s.shape[0] - 1):
        m = s.corner_mask[z]
        rows = m[0].any() or m[-1].any()
        cols = m[:, 0].any() or m[:, -1].any()
        assert rows and cols


def test_banana_two_lumens_near_tips(banana_small):
    s = banana_small
    caps = np.array(s.params["centreline"]["cap_centres_um"])
    z_tip = int(round(caps[0, 2] / s.voxel_size_um[0]))
    assert ndi.label(s.lumen_mask[z_tip])[1] == 2
    # the middle of the banana is lower: one lumen loop there
    mid = s.axis_points_um[len(s.axis_points_um) // 2]
    assert mid[2] < caps[0, 2]
    assert ndi.label(s.lumen_mask[int(round(mid[2] / s.voxel_size_um[0]))])[1] == 1
    # axis ends at the cap centres
    np.testing.assert_allclose(s.axis_points_um[[0, -1]], caps, atol=1e-9)


def test_banana_closed_tips(banana_small):
    s = banana_small
    # lumen never reaches the box faces; the wall closes around it.
    assert not s.lumen_mask[[0, -1]].any()
    assert not s.lumen_mask[:, [0, -1]].any() and not s.lumen_mask[:, :, [0, -1]].any()
    filled = ndi.binary_fill_holes(s.wall_mask | s.lumen_mask)
    assert (filled >= s.lumen_mask).all()


def test_scaling_with_voxel_size():
    a = make_synthetic_stack("straight", angle_deg=0.0, shape=(24, 160, 160),
                             lumen_radius_um=8, wall_thickness_um=6)
    b = make_synthetic_stack("straight", angle_deg=0.0, shape=(24, 320, 320),
                             voxel_size_um=(2.0, 0.4, 0.4), lumen_radius_um=8,
                             wall_thickness_um=6)
    va = _trapezoid_volume(a.lumen_mask, a.voxel_size_um)
    vb = _trapezoid_volume(b.lumen_mask, b.voxel_size_um)
    assert va / a.axis_length_um == pytest.approx(vb / b.axis_length_um, rel=0.03)


def test_appearance():
    s = make_synthetic_stack("straight", dtype="float32", **MEDIUM)
    img = s.image
    bg = img[~ndi.binary_dilation(s.wall_mask | s.corner_mask, iterations=3)]
    wall = img[s.wall_mask]
    assert np.median(bg) == pytest.approx(0.08, abs=0.02)
    assert np.median(wall) > 0.4
    # some cells are almost as dark as the background
    assert s.params["n_dark_cells"] >= 1
    assert 0.03 < np.mean(wall < 0.25) < 0.35
    # small bright spots outside the tube
    spots = (img > 0.45) & ~ndi.binary_dilation(s.wall_mask | s.corner_mask, iterations=3)
    lab, n = ndi.label(spots)
    assert n >= 5
    sizes = ndi.sum(spots, lab, range(1, n + 1))
    assert sizes.max() < 25


def test_seed_reproducible():
    a = make_synthetic_stack("banana", seed=3, **SMALL)
    b = make_synthetic_stack("banana", seed=3, **SMALL)
    c = make_synthetic_stack("banana", seed=4, **SMALL)
    np.testing.assert_array_equal(a.image, b.image)
    assert not np.array_equal(a.image, c.image)
    np.testing.assert_array_equal(a.lumen_mask, c.lumen_mask)


def test_params_json_able():
    import json

    s = make_synthetic_stack("tilted", **SMALL)
    text = json.dumps(s.params)
    assert "tilted" in text and json.loads(text)["lumen_radius_um"] == 8.0


def test_bad_parameters():
    with pytest.raises(ParameterError, match="geometry"):
        make_synthetic_stack("donut", **SMALL)
    with pytest.raises(ParameterError, match="dtype"):
        make_synthetic_stack("straight", dtype="int8", **SMALL)
    with pytest.raises(ParameterError, match="lumen_radius_um"):
        make_synthetic_stack("straight", shape=(24, 160, 160), lumen_radius_um=-1)
    with pytest.raises(ParameterError, match="fit"):
        make_synthetic_stack("banana", shape=(24, 160, 160))  # default 16 + 12 um too big


def test_axis_truth_distance(medium):
    s = medium
    k = len(s.axis_points_um) // 2
    t = s.axis_tangents[k]
    n = np.cross(t, [0.0, 0.0, 1.0]) if abs(t[2]) < 0.9 else np.cross(t, [1.0, 0, 0])
    n /= np.linalg.norm(n)
    p = s.axis_points_um[k] + 2.5 * n
    assert axis_truth_distance(p[None], s)[0] == pytest.approx(2.5, abs=1e-3)
    np.testing.assert_allclose(axis_truth_distance(s.axis_points_um[::50], s), 0, atol=1e-9)


def test_spindles_truth(medium):
    s = medium
    poles, truth = make_spindles(s, n=30, seed=1)
    assert list(poles.columns) == SPINDLE_POLE_COLUMNS + ["genotype"]
    assert list(truth.columns) == SPINDLE_TRUTH_COLUMNS
    assert len(poles) == len(truth) == 30
    p1 = poles[["x1", "y1", "z1"]].to_numpy()
    p2 = poles[["x2", "y2", "z2"]].to_numpy()
    mid = (p1 + p2) / 2
    # midpoints in the wall
    d = axis_truth_distance(mid, s)
    assert (d > s.lumen_radius_um).all() and (d < s.outer_radius_um).all()
    half = np.linalg.norm(p2 - p1, axis=1) / 2
    assert (half >= 4).all() and (half <= 6).all()
    # recompute the angles from the poles against the truth axis (the definitions of docs/method.md)
    from scipy.spatial import cKDTree

    _, k = cKDTree(s.axis_points_um).query(mid)
    t = s.axis_tangents[k]
    r = mid - s.axis_points_um[k]
    r -= np.einsum("ij,ij->i", r, t)[:, None] * t
    r /= np.linalg.norm(r, axis=1)[:, None]
    e = np.cross(t, r)
    v = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1)[:, None]
    ang = np.degrees(np.arccos(np.abs(np.einsum("ij,ij->i", v, t))))
    inpl = np.degrees(np.arctan2(np.abs(np.einsum("ij,ij->i", v, e)),
                                 np.abs(np.einsum("ij,ij->i", v, t))))
    tilt = np.degrees(np.arcsin(np.abs(np.einsum("ij,ij->i", v, r))))
    np.testing.assert_allclose(ang, truth["angle_to_axis_deg"], atol=0.05)
    np.testing.assert_allclose(inpl, truth["in_plane_angle_deg"], atol=0.05)
    np.testing.assert_allclose(tilt, truth["tilt_deg"], atol=0.05)
    assert truth["angle_to_axis_deg"].between(0, 90).all()
    assert truth["tilt_deg"].max() <= 30.0 + 1e-9
    np.testing.assert_allclose(truth["station_s_um"], s.axis_s_um[k], atol=1.0)
    # same seed -> same table
    again, _ = make_spindles(s, n=30, seed=1)
    assert again.equals(poles)


# ---------------------------------------------------------------------------- CLI
CLI_ARGS = ["--geometry", "straight", "--shape", "12", "96", "96", "--lumen-radius", "6",
            "--wall-thickness", "5", "--n-spindles", "6", "--quiet"]


def test_cli_synth_writes_files(tmp_path, capsys):
    import json

    import pandas as pd

    from airwayimg.cli import main
    from airwayimg.io import read_stack

    out = tmp_path / "syn"
    assert main(["synth", "--out", str(out), "--bmp", *CLI_ARGS]) == 0
    assert capsys.readouterr().out == ""
    names = {p.name for p in out.iterdir()}
    assert names == {"stack.tif", "truth_lumen.tif", "truth_wall.tif", "truth_axis.csv",
                     "truth.json", "spindles.csv", "spindles_truth.csv", "slices",
                     ".airwayimg-results.json"}  # the hidden record of the folder's results
    ref = make_synthetic_stack("straight", shape=(12, 96, 96), lumen_radius_um=6,
                               wall_thickness_um=5)
    st = read_stack(out / "stack.tif")
    assert st.voxel_size_um == pytest.approx((2.0, 0.8, 0.8))
    np.testing.assert_array_equal(st.data, ref.image)
    np.testing.assert_array_equal(read_stack(out / "truth_lumen.tif").data, ref.lumen_mask)
    np.testing.assert_array_equal(read_stack(out / "truth_wall.tif").data, ref.wall_mask)
    sl = read_stack(out / "slices", voxel_size_um=(2, 0.8, 0.8))
    np.testing.assert_array_equal(sl.data, ref.image)
    axis = pd.read_csv(out / "truth_axis.csv")
    assert list(axis.columns[:6]) == ["x_um", "y_um", "z_um", "tx", "ty", "tz"]
    np.testing.assert_allclose(axis[["x_um", "y_um", "z_um"]], ref.axis_points_um, atol=1e-3)
    truth = json.loads((out / "truth.json").read_text())
    assert truth["lumen_volume_um3"] == pytest.approx(ref.lumen_volume_um3)
    assert truth["params"]["seed"] == 0 and truth["airwayimg_version"]
    poles = pd.read_csv(out / "spindles.csv")
    assert list(poles.columns) == SPINDLE_POLE_COLUMNS + ["genotype"] and len(poles) == 6
    assert len(pd.read_csv(out / "spindles_truth.csv")) == 6
    # same command, same bytes
    out2 = tmp_path / "again"
    assert main(["synth", "--out", str(out2), *CLI_ARGS]) == 0
    assert (out / "stack.tif").read_bytes() == (out2 / "stack.tif").read_bytes()


def test_cli_synth_bad_input_no_partial_output(tmp_path, capsys):
    from airwayimg.cli import main

    out = tmp_path / "bad"
    rc = main(["synth", "--out", str(out), "--geometry", "banana", "--shape", "12", "96", "96"])
    assert rc == 2
    assert "fit" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_bundled_sample_reproduces(tmp_path):
    """The command in sample_synthetic/README.md regenerates the bundled files."""
    import re
    from pathlib import Path

    from airwayimg.cli import main

    sample = Path(__file__).resolve().parents[1] / "sample_synthetic"
    readme = (sample / "README.md").read_text()
    cmd = re.search(r"^airwayimg synth .*$", readme, flags=re.MULTILINE).group(0).split()
    i = cmd.index("--out")
    cmd[i + 1] = str(tmp_path / "s")
    assert main([*cmd[1:], "--quiet"]) == 0
    import tifffile

    # TIFFs: the same pixels and voxel metadata (the compressed bytes depend on which
    # zlib tifffile finds: imagecodecs' or Python's)
    for name in ("stack.tif", "truth_lumen.tif", "truth_wall.tif"):
        new, old = read_stack(tmp_path / "s" / name), read_stack(sample / name)
        same = np.array_equal(np.asarray(new.data), np.asarray(old.data))
        assert same and new.data.dtype == old.data.dtype, name
        assert new.voxel_size_um == old.voxel_size_um, name
        with tifffile.TiffFile(sample / name) as tf:
            assert tf.pages[0].compression != 1, f"{name} should be compressed"
    for name in ("truth.json", "truth_axis.csv", "spindles.csv", "spindles_truth.csv"):
        same = (tmp_path / "s" / name).read_bytes() == (sample / name).read_bytes()
        assert same, name  # a bool: no byte-by-byte diff of large files on failure
    assert sum(p.stat().st_size for p in sample.iterdir()) < 5e6


# ---------------------------------------------------------------------------- harder stacks
HARD = dict(shape=(40, 200, 200), voxel_size_um=(1.5, 0.6, 0.6), lumen_radius_um=8.0,
            wall_thickness_um=6.0)


def test_sshape_pappus_and_mask():
    s = make_synthetic_stack("sshape", arc_radius_um=40.0, **MEDIUM)
    span = np.radians(90.0)
    for r, vol in ((12.0, s.lumen_volume_um3), (21.0, s.lumen_volume_um3 + s.wall_volume_um3)):
        assert vol == pytest.approx(np.pi * r * r * 40.0 * 2 * span + 4 / 3 * np.pi * r**3)
    assert _trapezoid_volume(s.lumen_mask, s.voxel_size_um) == pytest.approx(
        s.lumen_volume_um3, rel=0.02)
    assert _trapezoid_volume(s.wall_mask, s.voxel_size_um) == pytest.approx(
        s.wall_volume_um3, rel=0.02)
    # a smooth centre line: tangents continuous, the curvature changes sign at the junction
    t = s.axis_tangents
    assert np.min(np.einsum("ij,ij->i", t[:-1], t[1:])) > np.cos(np.radians(2.0))
    turn = np.cross(t[:-1], t[1:])[:, :]
    n = len(turn)
    assert np.sign(turn[n // 4] @ turn[3 * n // 4]) < 0
    assert s.axis_length_um == pytest.approx(2 * 40.0 * span, rel=1e-3)
    # closed caps, inside the stack
    assert not s.lumen_mask[[0, -1]].any() and not s.lumen_mask[:, [0, -1]].any()
    np.testing.assert_allclose(s.centreline_distance_um(s.axis_points_um[::40]), 0, atol=1e-9)


def test_elevation_raises_the_chord():
    s = make_synthetic_stack("banana", angle_deg=0.0, elevation_deg=40.0, corner_object=False,
                             shape=(80, 256, 256), voxel_size_um=(1.0, 0.8, 0.8),
                             lumen_radius_um=8.0, wall_thickness_um=6.0)
    caps = np.array(s.params["centreline"]["cap_centres_um"])
    chord = caps[1] - caps[0]
    assert np.degrees(np.arcsin(abs(chord[2]) / np.linalg.norm(chord))) == pytest.approx(40.0)
    assert _trapezoid_volume(s.lumen_mask, s.voxel_size_um) == pytest.approx(
        s.lumen_volume_um3, rel=0.02)


def test_margin_slices_hold_only_background_and_noise():
    s = make_synthetic_stack("tilted", angle_deg=45.0, margin_slices=(5, 7), dtype="float32",
                             noise=0.02, **HARD)
    nz = s.shape[0]
    for sl in (slice(0, 5), slice(nz - 7, nz)):
        assert not (s.lumen_mask[sl].any() or s.wall_mask[sl].any() or s.corner_mask[sl].any())
        img = s.image[sl]
        assert np.median(img) == pytest.approx(0.08, abs=0.01)
        assert np.mean(img > 0.3) < 0.003  # only the sparse speckle
    assert s.lumen_mask[5].any() and s.lumen_mask[nz - 8].any()  # cut by the margins
    z_lo, z_hi = s.params["tube_z_range_um"]
    assert (z_lo, z_hi) == pytest.approx((4.5 * 1.5, (nz - 8 + 0.5) * 1.5))
    # truth: the clipped cylinder inside the shortened box, the axis inside it
    assert _trapezoid_volume(s.lumen_mask, s.voxel_size_um) == pytest.approx(
        s.lumen_volume_um3, rel=0.03)
    assert s.axis_points_um[:, 2].min() == pytest.approx(z_lo)
    assert s.axis_points_um[:, 2].max() == pytest.approx(z_hi)
    # an in-plane tube away from the margins: the same truth as without them
    a = make_synthetic_stack("straight", shape=(30, 200, 200), lumen_radius_um=8.0,
                             wall_thickness_um=6.0, voxel_size_um=(1.0, 0.6, 0.6))
    b = make_synthetic_stack("straight", shape=(50, 200, 200), lumen_radius_um=8.0,
                             wall_thickness_um=6.0, voxel_size_um=(1.0, 0.6, 0.6),
                             margin_slices=10)
    assert b.lumen_volume_um3 == pytest.approx(a.lumen_volume_um3, rel=1e-6)
    np.testing.assert_array_equal(b.lumen_mask[10:40], a.lumen_mask)


def test_background_gradient_vignetting_attenuation():
    kw = dict(dtype="float32", noise=0.0, corner_object=False, n_spots=0, **HARD)
    flat = make_synthetic_stack("straight", **kw)
    ramp = make_synthetic_stack("straight", background_gradient=1.5, **kw)
    # background from 0.08 at the first corner to 0.2 at the last (no speckle there)
    assert np.median(ramp.image[0, :8, :8]) == pytest.approx(0.08 * (1 + 1.5 * 0.04), abs=0.01)
    assert np.median(ramp.image[0, -8:, -8:]) == pytest.approx(0.08 * 2.5, rel=0.05)
    vig = make_synthetic_stack("straight", vignetting=0.4, **kw)
    assert np.median(vig.image[0, :4, :4]) == pytest.approx(0.08 * 0.6, rel=0.05)
    assert np.median(vig.image[0, 98:102, 98:102]) == pytest.approx(0.08, rel=0.02)
    att = make_synthetic_stack("tilted", angle_deg=60.0, attenuation_length_um=30.0, **kw)
    ref = make_synthetic_stack("tilted", angle_deg=60.0, **kw)
    dz = HARD["voxel_size_um"][0]
    inner = ndi.binary_erosion(att.wall_mask, iterations=2)  # away from the PSF blur
    for z in (8, 30):
        m = inner[z]
        ratio = np.median((att.image[z][m] - 0.08) / (ref.image[z][m] - 0.08))
        assert ratio == pytest.approx(np.exp(-z * dz / 30.0), rel=0.02)
    # same seed and all of it off: the same image as the plain generator
    np.testing.assert_array_equal(
        make_synthetic_stack("straight", background_gradient=0.0, **kw).image, flat.image)


def test_specks_near_wall_and_in_lumen():
    s = make_synthetic_stack("straight", n_wall_specks=25, n_lumen_specks=10, dtype="float32",
                             noise=0.0, **HARD)
    sp = s.params["specks_xyzr_um"]
    assert len(sp["wall"]) == 25 and len(sp["lumen"]) == 10
    wall = np.array(sp["wall"])
    lumen = np.array(sp["lumen"])
    d_wall = s.centreline_distance_um(wall[:, :3]) - s.outer_radius_um - wall[:, 3]
    assert d_wall.min() >= 1.0 - 1e-3 and d_wall.max() <= 20.0 + 1e-3
    d_lumen = s.lumen_radius_um - s.centreline_distance_um(lumen[:, :3]) - lumen[:, 3]
    assert d_lumen.min() >= 1.0 - 1e-3
    dz, dy, dx = s.voxel_size_um
    for x, y, z, _r in np.concatenate([wall, lumen]):
        k, i, j = int(round(z / dz)), int(round(y / dy)), int(round(x / dx))
        assert s.image[k, i, j] > 0.3  # a bright speck there (blurred by the PSF)
        assert not s.wall_mask[k, i, j] and not s.corner_mask[k, i, j]
    out = s.outside_tube_um(wall[:, :3])
    np.testing.assert_allclose(out, d_wall + wall[:, 3], atol=1e-9)
    assert (s.outside_tube_um(lumen[:, :3]) == 0).all()


def test_cli_synth_harder_flags(tmp_path):
    import json

    from airwayimg.cli import main

    out = tmp_path / "hard"
    args = ["--geometry", "sshape", "--shape", "30", "160", "160", "--lumen-radius", "6",
            "--wall-thickness", "4", "--elevation", "20", "--margin-slices", "3", "4",
            "--background-gradient", "1", "--vignetting", "0.2", "--attenuation-length", "80",
            "--wall-specks", "5", "--lumen-specks", "2", "--dark-cell-fraction", "0.3",
            "--psf-sigma", "1", "0.5", "0.5", "--n-spindles", "4", "--quiet"]
    assert main(["synth", "--out", str(out), *args]) == 0
    truth = json.loads((out / "truth.json").read_text())
    p = truth["params"]
    assert p["geometry"] == "sshape" and p["margin_slices"] == [3, 4]
    assert p["elevation_deg"] == 20.0 and p["dark_cell_fraction"] == 0.3
    assert p["psf_sigma_um"] == [1.0, 0.5, 0.5] and p["attenuation_length_um"] == 80.0
    assert len(p["specks_xyzr_um"]["wall"]) == 5
    for flag in ("--elevation 20", "--margin-slices 3 4", "--wall-specks 5", "--vignetting 0.2"):
        assert flag in truth["command"]
    ref = make_synthetic_stack(
        "sshape", shape=(30, 160, 160), lumen_radius_um=6, wall_thickness_um=4,
        elevation_deg=20, margin_slices=(3, 4), background_gradient=1, vignetting=0.2,
        attenuation_length_um=80, n_wall_specks=5, n_lumen_specks=2, dark_cell_fraction=0.3,
        psf_sigma_um=(1, 0.5, 0.5))
    np.testing.assert_array_equal(read_stack(out / "stack.tif").data, ref.image)


@pytest.mark.parametrize("geometry, kw", [
    ("straight", {}), ("tilted", {}), ("tilted", {"angle_deg": 3.0, "azimuth_deg": 20.0}),
    ("banana", {"elevation_deg": 20.0}), ("sshape", {"angle_deg": 30.0}),
])
def test_masks_are_the_whole_analytic_tube(geometry, kw):
    """Every voxel within the radii of the centre line is in the masks (also where the
    axis has left the box: a tube crossing a face at a slant)."""
    s = make_synthetic_stack(geometry, shape=(40, 256, 256), lumen_radius_um=10.0,
                             wall_thickness_um=8.0, **kw)
    dz, dy, dx = s.voxel_size_um
    z, y, x = np.meshgrid(*(np.arange(n) * d for n, d in zip(s.shape, (dz, dy, dx), strict=True)),
                          indexing="ij")
    d = s.centreline_distance_um(np.column_stack([x.ravel(), y.ravel(), z.ravel()]))
    d = d.reshape(s.shape)
    np.testing.assert_array_equal(s.lumen_mask, d < s.lumen_radius_um)
    np.testing.assert_array_equal(s.wall_mask, (d >= s.lumen_radius_um) & (d < s.outer_radius_um))
