"""Drift of a time series from the cells: tiles, the linear field, the landmark tracker.

The truth is the synthetic series' own: ``drift_um[t]`` is where the tissue point that
growth is about (frame 0's axis centroid) is in frame t minus where it is in frame 0, and
the wall's cells are drawn in tissue coordinates and carried by the same growth and
drift, so a tile of cells far from that point moves by the drift plus its share of the
growth. The tests register the synthetic images inside their truth wall masks (the
registration alone, without the reconstruction's masks and axes).
"""

import numpy as np
import pytest

from airwayimg.synthetic_timelapse import make_synthetic_series
from airwayimg.timelapse.registration import (
    CellTracker,
    axis_centroid_um,
    fit_field,
    frame_drift,
    register_translation,
    registration_bin,
    registration_volume,
)


def _track(series):
    """The tracker's drift of every frame, and the rigid whole-field estimate summed."""
    tracker = CellTracker(series.voxel_size_um)
    b = registration_bin(series.voxel_size_um)
    dz, dy, dx = series.voxel_size_um
    rigid, prev = [np.zeros(3)], None
    for t in range(series.n_frames):
        frame = series.frame(t)
        vol = registration_volume(frame.image, frame.wall_mask,
                                  voxel_size_um=series.voxel_size_um)
        tracker.add(vol, series.truth_axis(t)[0])
        if prev is not None:
            rigid.append(rigid[-1] + register_translation(prev, vol,
                                                          spacing_um=(dz, dy * b, dx * b)))
        prev = vol
    return np.array(tracker.drift_um), np.array(rigid), tracker


# a tube leaving the field while it lengthens 1.5 % per frame (growth is about the field's
# centre, and the cells at the faces move about 1 um per frame more than the drift):
# flat along x-y, tilted out of the slices (drift along the axis has a z part), thin and
# thick slices, drift of 1-3 um per frame
CASES = {
    "straight": dict(geometry="straight", drift_um_per_frame=(1.2, -0.8, 0.4),
                     shape=(20, 256, 256), voxel_size_um=(4.0, 0.8, 0.8), seed=1),
    "straight_along_y_fast": dict(geometry="straight", drift_um_per_frame=(-0.6, 2.5, 0.3),
                                  angle_deg=80.0, shape=(20, 256, 256),
                                  voxel_size_um=(4.0, 0.8, 0.8), seed=2),
    "tilted_through_z": dict(geometry="tilted", drift_um_per_frame=(0.8, 0.5, 1.2),
                             angle_deg=35.0, shape=(30, 200, 200),
                             voxel_size_um=(3.0, 1.0, 1.0), seed=3),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_cells_follow_the_landmark_of_a_growing_tube(case):
    kw = dict(CASES[case])
    s = make_synthetic_series(kw.pop("geometry"), n_frames=6, n_tracks=0,
                              length_growth_per_frame=0.015, **kw)
    drift, rigid, tracker = _track(s)
    # the landmark is the point growth is about
    np.testing.assert_allclose(tracker.landmark_um, s.anchor_um, atol=0.3)
    tangent = s.truth_axis(0)[1][0]
    err, rigid_err = drift - s.drift_um, rigid - s.drift_um
    along, rigid_along = np.abs(err @ tangent), np.abs(rigid_err @ tangent)
    # along the tube, where only the cells tell: within 0.35 um (measured 0.01-0.24 um
    # by frame 5); a rigid registration of the whole field reads the growth of the cells
    # it sees as drift (a tube drifting along its axis shows more cells on one side of
    # the landmark): 0.8-1.5 um by frame 5
    assert along.max() < 0.35, (case, np.round(err, 3))
    assert rigid_along[-1] > 2 * along[-1] + 0.3, (case, np.round(rigid_err, 3))
    # across the tube the pipeline takes the axis (``frame_drift``); the cells alone,
    # whose radial growth (0.25 um per frame) is not quite symmetric, stay within 0.5 um
    assert np.linalg.norm(err, axis=1).max() < 0.5, (case, np.round(err, 3))
    # every step's field holds the stretch along the tube: 1.5 % per frame
    stretch = [tangent @ np.asarray(f["gradient"]) @ tangent for f in tracker.fields[1:]]
    np.testing.assert_allclose(stretch, 0.015 / (1 + 0.015 * np.arange(5)), atol=0.004)


def test_fit_field_is_linear_and_drops_outliers():
    rng = np.random.default_rng(0)
    # tiles along a curve in the x-y plane: the gradient is fitted in x and y, not z
    phi = np.linspace(0, np.pi, 9)
    c = np.column_stack([60 * np.cos(phi), 60 * np.sin(phi), np.full(9, 10.0)])
    grad = np.array([[0.01, 0.002, 0.0], [0.0, 0.01, 0.0], [0.003, 0.0, 0.0]])
    origin = np.array([5.0, 20.0, 10.0])
    u = np.array([1.0, -2.0, 0.5]) + (c - origin) @ grad.T + rng.normal(0, 0.01, (9, 3))
    u[4] += [0.0, 1.5, 0.0]  # one tile registered on the wrong peak
    f = fit_field(c, u, origin_um=origin)
    assert (f.n_tiles, f.n_used) == (9, 8)
    np.testing.assert_allclose(f.at_origin_um, [1.0, -2.0, 0.5], atol=0.03)
    np.testing.assert_allclose(f.gradient[:, :2], grad[:, :2], atol=0.002)
    np.testing.assert_allclose(f([[5.0, 20.0, 40.0]]), [f.at_origin_um], atol=1e-12)
    # one tile: its displacement, no gradient; no tiles: None
    one = fit_field(c[:1], u[:1], origin_um=origin)
    np.testing.assert_allclose(one.at_origin_um, u[0])
    assert not one.gradient.any()
    assert fit_field(np.zeros((0, 3)), np.zeros((0, 3)), origin_um=origin) is None


def test_axis_centroid_of_a_tree_skips_the_jumps_between_branches():
    parent = np.column_stack([np.linspace(0, 100, 101), np.zeros(101), np.zeros(101)])
    daughter = np.column_stack([np.full(51, 50.0), np.linspace(0, 50, 51), np.zeros(51)])
    pts = np.vstack([parent, daughter])
    ids = np.r_[np.zeros(101, int), np.ones(51, int)]
    # 100 um at (50, 0) and 50 um at (50, 25): the centroid is at y = 25 / 3
    np.testing.assert_allclose(axis_centroid_um(pts, ids), [50.0, 25.0 / 3, 0.0], atol=1e-9)


def test_a_branched_axis_takes_the_cells():
    a = np.column_stack([np.linspace(0, 100, 51), np.full(51, 20.0), np.full(51, 8.0)])
    cells = [1.0, -0.5, 0.25]
    d, how = frame_drift(a, ("face", "face"), a + [3, 0, 0], ("face", "face"), cells,
                         face_gap_um=5.0, branched=True)
    assert how == "cells"
    np.testing.assert_array_equal(d, cells)
    # one straight tube: across it the axis decides (here y and z), along it the cells
    d, how = frame_drift(a, ("face", "face"), a + [3, 2, 1], ("face", "face"), cells,
                         face_gap_um=5.0)
    assert how == "cells + axis"
    np.testing.assert_allclose(d, [1.0, 2.0, 1.0], atol=1e-9)
