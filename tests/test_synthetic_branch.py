"""The branched synthetic tube ('ybranch') and its truth tree."""

import json

import numpy as np
import pandas as pd
import pytest

from airwayimg.errors import ParameterError
from airwayimg.synthetic import axis_truth_distance, make_spindles, make_synthetic_stack

SMALL = dict(shape=(36, 180, 240), voxel_size_um=(2.0, 0.8, 0.8), lumen_radius_um=8.0,
             wall_thickness_um=6.0)


@pytest.fixture(scope="module")
def ybranch():
    return make_synthetic_stack("ybranch", branch_angle_deg=45.0, branch_ratio=0.7, seed=3,
                                **SMALL)


def test_tree_topology_and_angles(ybranch):
    tree = ybranch.tree
    assert [n["type"] for n in tree["nodes"]] == ["face", "branch point", "face", "cap"]
    br = {b["branch_id"]: b for b in tree["branches"]}
    assert [br[i]["parent_id"] for i in range(3)] == [-1, 0, 0]
    assert [br[i]["end_type"] for i in range(3)] == ["branch point", "face", "cap"]
    assert br[2]["lumen_radius_um"] == pytest.approx(0.7 * 8.0)
    assert br[2]["outer_radius_um"] == pytest.approx(0.7 * 8.0 + 6.0)
    # the per-branch truth lines: directions and the angle between parent and daughter
    t0 = np.diff(ybranch.branch_points_um(0)[[0, -1]], axis=0)[0]
    t2 = np.diff(ybranch.branch_points_um(2)[[0, -1]], axis=0)[0]
    cos = t0 @ t2 / np.linalg.norm(t0) / np.linalg.norm(t2)
    assert np.degrees(np.arccos(cos)) == pytest.approx(45.0, abs=1e-6)
    # branches meet at the branch point; lengths add up
    bp = np.asarray(tree["nodes"][1]["xyz_um"])
    for b in range(3):
        pts = ybranch.branch_points_um(b)
        end = pts[-1] if b == 0 else pts[0]
        np.testing.assert_allclose(end, bp, atol=1e-9)
        assert ybranch.axis_s_um[ybranch.axis_branch_id == b][-1] == pytest.approx(
            br[b]["length_um"], abs=1e-9)
    assert ybranch.axis_length_um == pytest.approx(sum(b["length_um"] for b in br.values()))
    # the parent's ends lie on the box faces
    hi = (np.array(ybranch.shape[::-1]) - 1) * np.array(ybranch.voxel_size_um[::-1])
    for node in (tree["nodes"][0], tree["nodes"][2]):
        p = np.asarray(node["xyz_um"])
        assert np.min(np.minimum(np.abs(p), np.abs(hi - p))) < 1e-9


def test_masks_are_the_union_of_two_tubes(ybranch):
    s = ybranch
    yb = s.centreline
    dz, dy, dx = s.voxel_size_um
    zz, yy, xx = np.nonzero(np.ones(s.shape, bool))
    x, y, z = xx * dx, yy * dy, zz * dz
    dp = yb.parent_distance(x, y, z)
    dd = yb.daughter_distance(x, y, z)
    lumen = (dp < 8.0) | (dd < 5.6)
    outer = (dp < 14.0) | (dd < 11.6)
    # float32 coordinates in the generator: a voxel or two on the boundary may differ
    assert np.count_nonzero(lumen != s.lumen_mask.ravel()) <= 2
    assert np.count_nonzero((outer & ~lumen) != s.wall_mask.ravel()) <= 4
    # the bud cap is closed: its centre is r_d from the lumen's far surface
    c = np.asarray(s.tree["nodes"][3]["xyz_um"])
    assert float(s.centreline_distance_um(c)[0]) == pytest.approx(8.0 - 5.6)


def test_truth_volumes_by_quadrature_match_a_fine_mask():
    kw = dict(SMALL, shape=(72, 360, 480), voxel_size_um=(1.0, 0.4, 0.4))
    s = make_synthetic_stack("ybranch", branch_angle_deg=60.0, branch_ratio=0.8, seed=1,
                             corner_object=False, n_spots=0, psf_sigma_um=0, **kw)
    vox = float(np.prod(s.voxel_size_um))
    # the mask counts whole voxels; the half voxels beyond the two cut faces are the
    # parent's cross-section times half a voxel each
    lumen_mask = s.lumen_mask.sum() * vox
    assert lumen_mask == pytest.approx(s.lumen_volume_um3, rel=0.01)
    wall_mask = s.wall_mask.sum() * vox
    assert wall_mask == pytest.approx(s.wall_volume_um3, rel=0.01)


def test_spindles_on_both_branches(ybranch):
    poles, truth = make_spindles(ybranch, n=30, seed=2)
    assert set(truth["branch_id"]) == {0, 1, 2}
    mid = 0.5 * (poles[["x1", "y1", "z1"]].to_numpy() + poles[["x2", "y2", "z2"]].to_numpy())
    eff = ybranch.centreline_distance_um(mid)
    assert np.all((eff >= 8.0) & (eff < 14.0))  # in the wall of the union
    for b in range(3):
        own = truth["branch_id"].to_numpy() == b
        d_own = axis_truth_distance(mid[own], ybranch)
        from airwayimg._geometry import polyline_distance

        np.testing.assert_allclose(d_own, polyline_distance(mid[own],
                                                            ybranch.branch_points_um(b)))
    # the truth angle is to the spindle's own branch
    v = poles[["x2", "y2", "z2"]].to_numpy() - poles[["x1", "y1", "z1"]].to_numpy()
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for b in range(3):
        pts = ybranch.branch_points_um(b)
        t = (pts[-1] - pts[0]) / np.linalg.norm(pts[-1] - pts[0])
        own = truth["branch_id"].to_numpy() == b
        ang = np.degrees(np.arccos(np.clip(np.abs(v[own] @ t), 0, 1)))
        np.testing.assert_allclose(ang, truth["angle_to_axis_deg"][own], atol=1e-6)


def test_unbranched_truth_has_no_branch_columns():
    s = make_synthetic_stack("straight", shape=(12, 96, 96), lumen_radius_um=6,
                             wall_thickness_um=5)
    assert s.tree is None and s.axis_branch_id is None
    assert "branch_id" not in s.axis_frame().columns
    assert "branch_id" not in make_spindles(s, n=3)[1].columns


@pytest.mark.parametrize("kw, word", [
    ({"branch_angle_deg": 5.0}, "branch_angle_deg"),
    ({"branch_ratio": 1.5}, "branch_ratio"),
    ({"branch_length_um": 500.0}, "does not fit"),
])
def test_bad_branch_parameters(kw, word):
    with pytest.raises(ParameterError, match=word):
        make_synthetic_stack("ybranch", **SMALL, **kw)


def test_cli_synth_ybranch(tmp_path, capsys):
    from airwayimg.cli import main

    out = tmp_path / "yb"
    args = ["synth", "--out", str(out), "--geometry", "ybranch", "--shape", "36", "180", "240",
            "--lumen-radius", "8", "--wall-thickness", "6", "--branch-angle", "40",
            "--branch-ratio", "0.8", "--n-spindles", "8", "--quiet"]
    assert main(args) == 0
    truth = json.loads((out / "truth.json").read_text())
    assert [b["end_type"] for b in truth["tree"]["branches"]] == ["branch point", "face", "cap"]
    assert truth["params"]["branch_angle_deg"] == 40.0
    assert "--branch-angle 40" in truth["command"] and "--branch-ratio 0.8" in truth["command"]
    axis = pd.read_csv(out / "truth_axis.csv")
    assert set(axis["branch_id"]) == {0, 1, 2}
    assert set(pd.read_csv(out / "spindles_truth.csv")["branch_id"]) <= {0, 1, 2}
    assert main(args[:-1] + ["--branch-angle", "95", "--quiet"]) == 2
    assert "branch_angle_deg" in capsys.readouterr().err


def test_ybranch_with_the_hardness_options():
    s = make_synthetic_stack(
        "ybranch", shape=(44, 180, 240), voxel_size_um=(1.5, 0.8, 0.8), lumen_radius_um=8.0,
        wall_thickness_um=6.0, branch_angle_deg=60.0, branch_ratio=0.65, branch_roll_deg=30.0,
        elevation_deg=10.0, margin_slices=(3, 2), background_gradient=0.8, vignetting=0.3,
        attenuation_length_um=120.0, n_wall_specks=8, n_lumen_specks=3,
        dark_cell_fraction=0.3, seed=4)
    assert not s.lumen_mask[:3].any() and not s.lumen_mask[-2:].any()
    assert not s.wall_mask[:3].any() and not s.wall_mask[-2:].any()
    z_lo, z_hi = s.params["tube_z_range_um"]
    for node in s.tree["nodes"]:
        assert z_lo - 1e-9 <= node["xyz_um"][2] <= z_hi + 1e-9
    assert len(s.params["specks_xyzr_um"]["wall"]) == 8
    assert len(s.params["specks_xyzr_um"]["lumen"]) == 3
    # the specks keep their distance to the union of the two tubes
    for x, y, z, r in s.params["specks_xyzr_um"]["lumen"]:
        assert s.centreline_distance_um([x, y, z])[0] <= 8.0 - r - 1.0 + 1e-6
    for x, y, z, r in s.params["specks_xyzr_um"]["wall"]:
        assert s.centreline_distance_um([x, y, z])[0] >= 14.0 + r + 1.0 - 1e-6
    # the daughter leaves the parent at the asked angle, out of the horizontal plane
    d = np.asarray(s.params["centreline"]["daughter_direction"])
    t = np.asarray(s.params["centreline"]["direction"])
    assert np.degrees(np.arccos(d @ t)) == pytest.approx(60.0)
    assert abs(d[2]) > 0.1
