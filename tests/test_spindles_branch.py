"""Spindles of a branched tube are measured against their own branch."""

import numpy as np
import pandas as pd
import pytest
from test_axis_tree import _axis_of, _match

from airwayimg.spindles.geometry import ANGLE_COLUMNS, spindle_angles
from airwayimg.synthetic import make_spindles, make_synthetic_stack


@pytest.fixture(scope="module")
def branched():
    s = make_synthetic_stack("ybranch", shape=(40, 180, 240), voxel_size_um=(2.0, 0.8, 0.8),
                             lumen_radius_um=8.0, wall_thickness_um=6.0, branch_angle_deg=55.0,
                             branch_ratio=0.8, angle_deg=20.0, seed=5)
    return s, _axis_of(s)


def _table(poles):
    return pd.DataFrame({f"{c}_um": poles[c] for c in ("x1", "y1", "z1", "x2", "y2", "z2")}
                        ).assign(spindle_id=poles["spindle_id"])


def test_each_spindle_on_its_branch(branched):
    s, ax = branched
    poles, truth = make_spindles(s, n=40, seed=1)
    ang = spindle_angles(_table(poles), ax)
    assert list(ang.columns[: len(ANGLE_COLUMNS)]) == ANGLE_COLUMNS
    m = _match(ax, s)
    np.testing.assert_array_equal(ang["branch_id"], truth["branch_id"].map(m))
    err = np.abs(ang["angle_to_axis_deg"] - truth["angle_to_axis_deg"])
    assert err.max() < 2.0
    # the station and s are the branch's own
    for b, g in ang.groupby("branch_id"):
        assert g["s_um"].max() <= ax.branch_length_um(b) + 1e-9
        assert g["station"].max() < np.count_nonzero(ax.branch_ids == b)
    # spindles placed away from the junction are not flagged near it
    assert not ang["near_branch_point"].any()


def test_single_tube_angles_unchanged_by_branch_columns():
    s = make_synthetic_stack("straight", shape=(16, 96, 96), lumen_radius_um=6,
                             wall_thickness_um=5)
    ax = _axis_of(s)
    poles, truth = make_spindles(s, n=6, seed=3)
    ang = spindle_angles(_table(poles), ax)
    assert (ang["branch_id"] == 0).all() and not ang["near_branch_point"].any()
    np.testing.assert_allclose(ang["angle_to_axis_deg"], truth["angle_to_axis_deg"], atol=2.0)


def test_angles_summary_per_branch(branched, tmp_path):
    from airwayimg.io import Stack
    from airwayimg.process import process_stack
    from airwayimg.spindles.outputs import measure_spindle_file

    s, _ = branched
    res = process_stack(Stack(s.image, s.voxel_size_um, source="mem",
                              voxel_size_source="test"), out_dir=tmp_path / "p")
    poles, _truth = make_spindles(s, n=20, seed=2)
    path = tmp_path / "spindles.csv"
    _table(poles).to_csv(path, index=False)
    angles, summary = measure_spindle_file(tmp_path / "p", path)
    n_b = res.reconstruction.axis.n_branches
    assert summary["n_branches"] == n_b
    assert sum(e["n_spindles"] for e in summary["by_branch"]) == len(angles) == 20
    for e in summary["by_branch"]:
        sub = angles[angles["branch_id"] == e["branch_id"]]
        assert e["angles"]["angle_to_axis_deg"]["n"] == len(sub)
