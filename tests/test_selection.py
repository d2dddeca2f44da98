"""Stage 4: marching object selection, 2-D and 3-D."""

import dataclasses

import numpy as np
import pytest
from shapes import disk

from airwayimg.errors import ParameterError
from airwayimg.reconstruct.selection import (
    SelectionParams,
    default_start_points,
    march_hits,
    march_paths,
    select_objects,
)


def test_central_object_kept_corner_object_dropped():
    centre = disk((100, 120), (50, 60), 25)
    corner = disk((100, 120), (95, 5), 15)
    out = select_objects(centre | corner)
    np.testing.assert_array_equal(out, centre)


def test_nothing_hit_selects_nothing():
    corner = disk((100, 100), (5, 5), 10)
    assert not select_objects(corner).any()
    assert not select_objects(np.zeros((10, 10), bool)).any()


def test_first_hit_only():
    """A path stops at the first white pixel: an object behind another is not selected."""
    ring = disk((101, 101), (50, 50), 40) & ~disk((101, 101), (50, 50), 30)
    core = disk((101, 101), (50, 50), 10)
    out = select_objects(ring | core)
    np.testing.assert_array_equal(out, ring)
    assert march_hits(ring | core)[0] == (11, 50)  # top path meets the ring at row 11


def test_each_path_selects_its_own_component():
    m = np.zeros((60, 60), bool)
    m[5:10, 27:33] = True  # on the top path
    m[27:33, 50:55] = True  # on the right path
    m[50:55, 0:5] = True  # off every path
    out = select_objects(m)
    assert out[5:10, 27:33].all() and out[27:33, 50:55].all() and not out[50:55, 0:5].any()


def test_custom_start_points_and_target():
    m = disk((80, 80), (10, 10), 6) | disk((80, 80), (40, 40), 10)
    out = select_objects(m, start_points_rc=[(0, 0)])
    assert out[10, 10] and not out[40, 40]  # the corner object is the first hit
    out = select_objects(m, start_points_rc=[(79, 0)], target_rc=(79, 79))
    assert not out.any()  # along the bottom row nothing is white


def test_connectivity():
    m = np.zeros((21, 21), bool)
    m[8:13, 8:13] = True
    m[0:8, 10] = True
    m[13, 13] = m[14, 14] = True  # diagonal tail, beyond 4-connectivity
    assert select_objects(m, connectivity=2)[14, 14]
    assert not select_objects(m, connectivity=1)[14, 14]


def test_march_paths_default():
    paths = march_paths((9, 11))
    np.testing.assert_array_equal(default_start_points((9, 11)),
                                  [[0, 5], [8, 5], [4, 0], [4, 10]])
    assert len(paths) == 4
    for p in paths:
        assert tuple(p[-1]) == (4, 5)
    np.testing.assert_array_equal(paths[2], [[4, c] for c in range(6)])


def test_3d_selection_keeps_off_path_pieces_of_the_tube():
    """Two small pieces off every path in one slice belong to the tube in 3-D."""
    z, m, n = 5, 80, 80
    stack = np.zeros((z, m, n), bool)
    stack[0:3] = disk((m, n), (40, 40), 30) & ~disk((m, n), (40, 40), 20)  # ring on paths
    piece = disk((m, n), (15, 15), 6) | disk((m, n), (65, 65), 6)  # off the paths
    stack[3] = piece
    stack[2] |= piece  # connects in 3-D through slice 2
    stack[4] = disk((m, n), (8, 72), 6)  # unrelated object, never touches the tube
    out3 = select_objects(stack)
    assert out3[3].sum() == piece.sum()
    assert not out3[4].any()
    # per slice (2-D) selection misses the pieces in slice 3
    assert not select_objects(stack[3]).any()
    assert out3.shape == stack.shape and out3.dtype == bool


def test_input_not_modified_and_deterministic():
    m = disk((50, 50), (25, 25), 10) | disk((50, 50), (3, 3), 3)
    before = m.copy()
    a = select_objects(m)
    np.testing.assert_array_equal(m, before)
    np.testing.assert_array_equal(a, select_objects(m))


def test_params_and_bad_inputs():
    p = SelectionParams(start_points_rc=[[0, 5], [9, 5]])
    assert p.start_points_rc == ((0.0, 5.0), (9.0, 5.0))
    m = np.zeros((10, 10), bool)
    m[4:6, 4:6] = True
    assert select_objects(m, **dataclasses.asdict(p)).sum() == 4
    with pytest.raises(ParameterError, match="select_objects: mask must be 2-D or 3-D"):
        select_objects(np.zeros(5, bool))
    with pytest.raises(ParameterError, match="select_objects: mask is empty"):
        select_objects(np.zeros((0, 5), bool))
    with pytest.raises(ParameterError, match="connectivity must be an integer in \\[1, 2\\]"):
        select_objects(m, connectivity=3)
    with pytest.raises(ParameterError, match="lies outside the image"):
        select_objects(m, start_points_rc=[(20, 0)])
    with pytest.raises(ParameterError, match="start_points_rc must be \\(row, col\\) pairs"):
        SelectionParams(start_points_rc=[(1, 2, 3)])
    with pytest.raises(ParameterError, match="connectivity"):
        SelectionParams(connectivity=0)
