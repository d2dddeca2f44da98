"""Division rule: fixed-spindle spread, uniform round cells, placement, records."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from airwayimg.errors import ParameterError
from airwayimg.model.division import (
    DIVISION_COLUMNS,
    divide_cells,
    division_angles,
    divisions_frame,
    draw_division_count,
    fold_to_axis,
)
from airwayimg.model.generation import lattice_tissue
from airwayimg.model.params import ModelParams


def _wrap90(d):
    """Signed difference of undirected angles, in [-90, 90)."""
    return (np.asarray(d) + 90.0) % 180.0 - 90.0


def test_fold_to_axis_values():
    np.testing.assert_allclose(fold_to_axis([0, 45, 90, 135, 179.5, 180, 270]),
                               [0, 45, 90, 45, 0.5, 0, 90])


@given(st.floats(-1e4, 1e4, allow_nan=False))
@settings(max_examples=200, deadline=None)
def test_fold_to_axis_range(a):
    f = float(fold_to_axis(a))
    assert 0.0 <= f <= 90.0


def test_elongated_cells_spread_15_deg_around_long_axis():
    rng = np.random.default_rng(2024)
    n = 5000
    axis = rng.uniform(0, 180, n)
    q = rng.uniform(1.6, 3.0, n)
    ang, el = division_angles(q, axis, q0=1.53, sigma_deg=15.0, mode="oriented", rng=7)
    assert el.all()
    assert np.all((ang >= 0) & (ang < 180))
    dev = _wrap90(ang - axis)
    spread = float(np.std(dev))
    assert abs(float(np.mean(dev))) < 1.0
    assert 13.0 <= spread <= 17.0
    assert spread == pytest.approx(15.0, abs=0.6)  # 5000 draws: SE of the std ~0.15 deg


def test_round_cells_divide_uniformly():
    rng = np.random.default_rng(3)
    n = 3000
    ang, el = division_angles(rng.uniform(1.0, 1.5, n), np.full(n, 0.0), q0=1.53,
                              mode="oriented", rng=11)
    assert not el.any()
    assert stats.kstest(ang, stats.uniform(loc=0, scale=180).cdf).pvalue > 0.05
    # and they ignore the long axis: the folded angle to it is uniform on [0, 90]
    f = fold_to_axis(ang)
    assert stats.kstest(f, stats.uniform(loc=0, scale=90).cdf).pvalue > 0.05


def test_random_mode_is_uniform_even_for_elongated_cells():
    n = 3000
    ang, el = division_angles(np.full(n, 2.5), np.full(n, 0.0), mode="random", rng=5)
    assert el.all()
    assert stats.kstest(ang, stats.uniform(loc=0, scale=180).cdf).pvalue > 0.05


def test_threshold_is_strict_and_sigma_zero_gives_the_axis():
    ang, el = division_angles([1.53, 1.5300001], [40.0, 40.0], q0=1.53, sigma_deg=0.0, rng=0)
    assert el.tolist() == [False, True]
    assert ang[1] == pytest.approx(40.0)


def test_same_seed_same_angles_and_bad_args():
    a1, _ = division_angles([2.0, 1.0], [10.0, 10.0], rng=3)
    a2, _ = division_angles([2.0, 1.0], [10.0, 10.0], rng=3)
    np.testing.assert_array_equal(a1, a2)
    with pytest.raises(ParameterError, match="mode"):
        division_angles([2.0], [0.0], mode="sideways")
    with pytest.raises(ParameterError, match="q0"):
        division_angles([2.0], [0.0], q0=0.5)
    with pytest.raises(ParameterError, match="sigma_deg"):
        division_angles([2.0], [0.0], sigma_deg=-1)


def test_poisson_count_mean_and_cap():
    rng = np.random.default_rng(0)
    counts = np.array([draw_division_count(0.1, 100, rng) for _ in range(20000)])
    assert counts.mean() == pytest.approx(0.1, abs=0.01)
    assert counts.var() == pytest.approx(0.1, abs=0.015)
    assert draw_division_count(50.0, 3, np.random.default_rng(1)) == 3


def test_divide_cells_places_daughters_along_the_division_direction():
    t = lattice_tissue(length_um=60, height_um=40, n_cells=20, seed=0)
    p = ModelParams(sigma_deg=0.0, daughter_offset_um=1.5)
    mothers = np.array([2, 7])
    q = np.array([2.0, 2.0])  # elongated: angle = long axis exactly (sigma 0)
    axis = np.array([30.0, 120.0])
    new, rec = divide_cells(t, mothers, q, axis, p, np.random.default_rng(0), step=4)
    assert new.n == t.n + 2 and new.n_real == t.n_real + 2
    assert new.next_id == t.next_id + 2
    np.testing.assert_array_equal(new.cell_id[-2:], [t.next_id, t.next_id + 1])
    np.testing.assert_array_equal(new.cell_id[mothers], t.cell_id[mothers])
    for k, m in enumerate(mothers):
        th = np.deg2rad(axis[k])
        u = 1.5 * np.array([np.cos(th), np.sin(th)])
        d1 = new.centers[m] - t.centers[m]
        d2 = new.centers[t.n + k] - t.centers[m]
        d1[1] = _wrap_h(d1[1], t.height_um)
        d2[1] = _wrap_h(d2[1], t.height_um)
        np.testing.assert_allclose(d1, u, atol=1e-12)
        np.testing.assert_allclose(d2, -u, atol=1e-12)
    df = divisions_frame(rec)
    assert tuple(df.columns) == DIVISION_COLUMNS
    assert df["step"].tolist() == [4, 4]
    assert df["cell_id"].tolist() == t.cell_id[mothers].tolist()
    np.testing.assert_allclose(df["division_deg"], axis)
    np.testing.assert_allclose(df["division_to_axis_deg"], [30.0, 60.0])
    assert df["elongated"].tolist() == [True, True]
    # the input tissue is untouched
    assert t.n == 20 + (t.ghost_side != 0).sum()


def _wrap_h(dy, h):
    return (dy + 0.5 * h) % h - 0.5 * h


def test_empty_divisions_frame_has_columns_and_dtypes():
    df = divisions_frame([])
    assert tuple(df.columns) == DIVISION_COLUMNS and len(df) == 0
    assert df["elongated"].dtype == bool and df["step"].dtype == np.int64
