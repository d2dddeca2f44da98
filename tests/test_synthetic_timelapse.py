"""The synthetic time-lapse: known growth, drift and spindle rotation, frame by frame."""

import json

import numpy as np
import pandas as pd
import pytest

from airwayimg.errors import ParameterError
from airwayimg.io import open_stack
from airwayimg.synthetic_timelapse import make_synthetic_series

SMALL = dict(shape=(24, 120, 120), voxel_size_um=(2.0, 0.8, 0.8), lumen_radius_um=6.0,
             wall_thickness_um=5.0)


def _centroid_um(mask, voxel):
    z, y, x = np.nonzero(mask)
    return np.array([x.mean() * voxel[2], y.mean() * voxel[1], z.mean() * voxel[0]])


@pytest.mark.parametrize("geometry", ["banana", "straight", "sshape", "tilted"])
def test_truth_growth_and_drift(geometry):
    s = make_synthetic_series(geometry, n_frames=3, length_growth_per_frame=0.02,
                              radius_growth_um_per_frame=0.5, drift_um_per_frame=(1.5, -1, 0.3),
                              n_tracks=6, **SMALL)
    t = s.truth
    np.testing.assert_allclose(t[["drift_x_um", "drift_y_um", "drift_z_um"]].to_numpy(),
                               [[0, 0, 0], [1.5, -1, 0.3], [3, -2, 0.6]])
    np.testing.assert_allclose(t["lumen_radius_um"], [6.0, 6.5, 7.0])
    np.testing.assert_allclose(t["wall_thickness_um"], 5.0)
    np.testing.assert_allclose(t["shape_index_rho"],
                               np.pi * (t["lumen_radius_um"] + t["outer_radius_um"])
                               / t["axis_length_um"])
    np.testing.assert_allclose(t["time_min"], [0, 5, 10])
    if geometry in ("banana", "sshape"):  # a curve inside the stack lengthens at the rate
        np.testing.assert_allclose(t["axis_length_um"] / t["axis_length_um"][0], [1, 1.02, 1.04],
                                   rtol=1e-5)
    f0, f2 = s.frame(0), s.frame(2)
    assert f2.lumen_radius_um == pytest.approx(7.0)
    # the truth masks follow the frame's centre line
    assert f2.axis_points_um == pytest.approx(s.truth_axis(2)[0])
    if geometry in ("banana", "sshape"):
        # growth is about the tissue's centroid: the tube's centroid moves by the drift only
        shift = _centroid_um(f2.wall_mask, s.voxel_size_um) - _centroid_um(f0.wall_mask,
                                                                          s.voxel_size_um)
        assert np.abs(shift - s.drift_um[2]).max() < 0.35


def test_cells_move_with_the_tissue():
    s = make_synthetic_series("straight", n_frames=2, length_growth_per_frame=0.0,
                              radius_growth_um_per_frame=0.0, drift_um_per_frame=(2.4, 0, 0),
                              noise=0.0, psf_sigma_um=0, n_tracks=0, **SMALL)
    a, b = s.frame(0), s.frame(1)
    # the texture of frame 1 is frame 0's moved by 3 pixels in x (2.4 um / 0.8 um)
    both = a.wall_mask[:, :, :-3] & b.wall_mask[:, :, 3:]
    same = a.image[:, :, :-3][both] == b.image[:, :, 3:][both]
    assert same.mean() > 0.97
    # frames draw their own noise
    s2 = make_synthetic_series("straight", n_frames=2, n_tracks=0, **SMALL)
    assert not np.array_equal(s2.frame(0).image, s2.frame(1).image)


def test_spindle_tracks_truth():
    s = make_synthetic_series("banana", n_frames=5, n_tracks=60, angle_noise_deg=2.0,
                              position_noise_um=0.0, single_fraction=0.1, seed=3, **SMALL)
    tr, tt = s.tracks, s.tracks_truth
    assert list(tr.columns) == ["spindle_id", "frame", "x1", "y1", "z1", "x2", "y2", "z2"]
    assert tr["spindle_id"].nunique() == 60 and len(tr) == len(tt)
    per = tt.groupby("spindle_id").agg(cls=("class", "first"), n=("frame", "size"),
                                       total=("total_rotation_deg", "first"),
                                       last=("rotation_from_first_deg", "last"))
    assert set(per["cls"]) == {"fixed", "rotating", "unclassified"}
    assert (per.loc[per.cls == "unclassified", "n"] == 1).all()
    assert (per.loc[per.cls != "unclassified", "n"] >= 2).all()
    assert per.loc[per.cls == "fixed", "total"].between(0, 5).all()
    assert per.loc[per.cls == "rotating", "total"].between(30, 80).all()
    np.testing.assert_allclose(per["last"], per["total"])
    # consecutive frames; each observation inside its frame's wall
    for _, g in tr.groupby("spindle_id"):
        assert np.all(np.diff(g["frame"]) == 1)
    mid = 0.5 * (tr[["x1", "y1", "z1"]].to_numpy() + tr[["x2", "y2", "z2"]].to_numpy())
    for t in range(5):
        sel = tr["frame"].to_numpy() == t
        d = s.axis_error_um(t, mid[sel])
        lumen = s.truth.loc[t, "lumen_radius_um"]
        assert np.all(d > lumen) and np.all(d < lumen + 5.0)
    # the measurement noise: observed vs true direction, per-component 2 deg
    v = tr[["x2", "y2", "z2"]].to_numpy() - tr[["x1", "y1", "z1"]].to_numpy()
    v /= np.linalg.norm(v, axis=1)[:, None]
    # compare with the true angle to the axis of a straight-enough station: the mean
    # absolute difference of the angle to the axis is of the order of the noise
    from airwayimg.reconstruct.types import Axis
    from airwayimg.spindles import spindle_angles

    diffs = []
    for t in range(5):
        p, tan = s.truth_axis(t)
        ax = Axis(points_um=p, tangents=tan, n_points=np.ones(len(p), int),
                  lumen_radius_um=p[:, 0] * 0, outer_radius_um=p[:, 0] * 0,
                  apical_circumference_um=p[:, 0] * 0, basal_circumference_um=p[:, 0] * 0)
        sel = tr["frame"] == t
        poles = tr.loc[sel, ["x1", "y1", "z1", "x2", "y2", "z2"]].set_axis(
            ["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"], axis=1)
        a = spindle_angles(poles, ax)["angle_to_axis_deg"].to_numpy()
        diffs.append(a - tt.loc[sel.to_numpy(), "angle_to_axis_deg"].to_numpy())
    diffs = np.concatenate(diffs)
    assert 0.5 < np.sqrt(np.mean(diffs**2)) < 3.5


def test_same_seed_same_series():
    a = make_synthetic_series("banana", n_frames=2, n_tracks=5, seed=4, **SMALL)
    b = make_synthetic_series("banana", n_frames=2, n_tracks=5, seed=4, **SMALL)
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    np.testing.assert_array_equal(a.frame(1).image, b.frame(1).image)


def test_hard_options_pass_through():
    s = make_synthetic_series("banana", n_frames=2, n_tracks=0, margin_slices=2,
                              background_gradient=0.5, n_wall_specks=4, dark_cell_fraction=0.3,
                              **SMALL)
    f = s.frame(1)
    assert f.params["margin_slices"] == [2, 2] and not f.lumen_mask[:2].any()
    assert len(f.params["specks_xyzr_um"]["wall"]) == 4
    assert f.params["background_gradient"] == 0.5


def test_bad_series_arguments():
    with pytest.raises(ParameterError, match="n_frames"):
        make_synthetic_series(n_frames=1, **SMALL)
    with pytest.raises(ParameterError, match="geometry"):
        make_synthetic_series("ybranch", **SMALL)
    with pytest.raises(ParameterError, match="drift_um_per_frame"):
        make_synthetic_series(drift_um_per_frame=(1, 2), **SMALL)
    with pytest.raises(ParameterError, match="seed, offset_um|offset_um"):
        make_synthetic_series(offset_um=(1, 1, 1), **SMALL)
    with pytest.raises(ParameterError, match="fits the stack|leaves the stack"):
        make_synthetic_series("banana", n_frames=30, drift_um_per_frame=(5, 5, 0), **SMALL)


def test_cli_synth_frames(tmp_path, capsys):
    from airwayimg.cli import main

    out = tmp_path / "s"
    args = ["synth", "--out", str(out), "--frames", "3", "--frame-interval", "4",
            "--shape", "24", "120", "120", "--lumen-radius", "6", "--wall-thickness", "5",
            "--n-spindles", "8", "--drift", "1", "0.5", "0", "--quiet"]
    assert main(args) == 0
    s = open_stack(out / "stack.tif")
    assert s.n_frames == 3 and s.frame_interval_min == pytest.approx(4.0)
    lumen = open_stack(out / "truth_lumen.tif")
    assert np.asarray(lumen.frames[2]).any()
    truth = pd.read_csv(out / "truth_timeseries.csv")
    np.testing.assert_allclose(truth["drift_x_um"], [0, 1, 2])
    tracks = pd.read_csv(out / "spindle_tracks.csv")
    assert tracks["spindle_id"].nunique() == 8 and "frame" in tracks
    meta = json.loads((out / "truth.json").read_text())
    assert meta["command"].endswith("--frames 3 --frame-interval 4 --drift 1 0.5 0")
    assert len(meta["frames"]) == 3 and meta["frames"][1]["frame"] == 1
    axis = pd.read_csv(out / "truth_axis.csv")
    assert sorted(axis["frame"].unique()) == [0, 1, 2]
    # the recorded command gives the same files
    again = tmp_path / "again"
    cmd = meta["command"].split()[1:]
    assert main([*cmd, "--out", str(again), "--quiet"]) == 0
    for name in ("truth_timeseries.csv", "spindle_tracks.csv", "truth_axis.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name
    np.testing.assert_array_equal(np.asarray(open_stack(again / "stack.tif").frames),
                                  np.asarray(s.frames))
    # without an interval
    assert main([*args[:5], "--no-frame-interval", *args[7:], "--out", str(tmp_path / "n")]) == 0
    assert open_stack(tmp_path / "n" / "stack.tif").frame_interval_min is None


def test_cli_synth_series_flags_need_frames(tmp_path, capsys):
    from airwayimg.cli import main

    rc = main(["synth", "--out", str(tmp_path / "x"), "--drift", "1", "1", "1"])
    assert rc == 2 and "--drift applies to a time series; add --frames" in capsys.readouterr().err
    rc = main(["synth", "--out", str(tmp_path / "x"), "--frames", "1"])
    assert rc == 2 and "--frames must be >= 2" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
