"""Forces and solver of the tissue model: contract checks, signs, rest state, stability."""

from dataclasses import replace

import numpy as np
import pytest

from airwayimg.errors import ParameterError
from airwayimg.model import forces as F
from airwayimg.model.generation import lattice_tissue, relaxed_tissue
from airwayimg.model.params import ModelParams
from airwayimg.model.solver import (
    advance,
    check_time_step,
    height_change,
    rigid_ghost_columns,
    stability_limit,
    tessellate_tissue,
)

# the affine (ellipse-norm) tessellation makes the relaxed lattice an exact rest state;
# the default 'curve' tessellation is checked with both below
PARAMS = ModelParams(stretch=3.0, tessellation="affine")


@pytest.fixture(scope="module")
def jittered():
    t = lattice_tissue(length_um=80, height_um=60, n_cells=48, jitter=0.2, seed=4)
    return t, tessellate_tissue(t, PARAMS)


@pytest.fixture(scope="module")
def relaxed():
    t = relaxed_tissue(5, 6)
    return t, tessellate_tissue(t, PARAMS)


# ------------------------------------------------------------------ contract (effector_tester)
@pytest.mark.parametrize("method", ["affine", "curve"])
@pytest.mark.parametrize("name", list(F.FORCES))
def test_force_contract(name, method):
    params = replace(PARAMS, tessellation=method)
    force = F.FORCES[name]
    t = lattice_tissue(length_um=80, height_um=60, n_cells=48, jitter=0.2, seed=4)
    tess = tessellate_tissue(t, params)
    f = force(t, tess, params)
    assert f.shape == (t.n, 2)
    assert np.all(np.isfinite(f))
    assert np.abs(f).max() > 0  # not trivially zero on a disordered tissue
    # internal sum zero: action = reaction (external: opposite columns)
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-10 * max(1.0, np.abs(f).max()) * t.n)
    # zero at rest (external force only when there is no stretch): exact for the affine
    # tessellation; with curved edges the hexagonal lattice is only nearly at rest
    tr = relaxed_tissue(5, 6)
    rest = force(tr, tessellate_tissue(tr, params), replace(params, stretch=0.0))
    atol = 1e-12 if method == "affine" else 0.01 * np.abs(f).max()
    np.testing.assert_allclose(rest, 0.0, atol=atol)


def test_rest_lattice_areas_and_edge_forces_vanish(relaxed):
    t, tess = relaxed
    np.testing.assert_allclose(tess.areas, PARAMS.A0_um2, rtol=1e-12)
    np.testing.assert_allclose(F.pressure(tess, PARAMS), 0.0, atol=1e-13)
    np.testing.assert_allclose(F.bulk_edge_force(tess, PARAMS), 0.0, atol=1e-12)
    # configuration terms vanish on every edge touching a real cell (each fan holds 1/6
    # of its hexagon and of its ellipse); ghost-ghost terms cancel in pairs per cell.
    g = t.is_ghost
    touch_real = ~(g[tess.edge_i] & g[tess.edge_j])
    np.testing.assert_allclose(F.config_edge_force(tess, PARAMS)[touch_real], 0.0, atol=1e-12)


def test_edges_to_cells_action_reaction(jittered):
    t, tess = jittered
    f_edge = np.random.default_rng(0).normal(size=len(tess.edge_i))
    cells = F.edges_to_cells(tess, f_edge, t.n)
    np.testing.assert_allclose(cells.sum(axis=0), 0.0, atol=1e-10)
    # one edge alone: +f n on i, -f n on j
    one = np.zeros_like(f_edge)
    one[3] = 2.0
    c1 = F.edges_to_cells(tess, one, t.n)
    i, j = tess.edge_i[3], tess.edge_j[3]
    np.testing.assert_allclose(c1[i], 2.0 * tess.edge_normal[3])
    np.testing.assert_allclose(c1[j], -2.0 * tess.edge_normal[3])


def test_pressure_formula(jittered):
    t, tess = jittered
    p = F.pressure(tess, replace(PARAMS, stiffness_k=3.0))
    np.testing.assert_allclose(p, 3.0 * (tess.areas - PARAMS.A0_um2) / PARAMS.A0_um2)
    fb = F.bulk_edge_force(tess, PARAMS)
    pp = F.pressure(tess, PARAMS)
    e = 5
    assert fb[e] == pytest.approx(0.5 * (pp[tess.edge_i[e]] + pp[tess.edge_j[e]])
                                  * tess.edge_length[e])


# ------------------------------------------------------------------ signs
@pytest.mark.parametrize("scale, sign", [(1.1, -1), (0.9, 1)])
def test_compressed_tissue_repels_stretched_attracts(relaxed, scale, sign):
    """Bigger ellipses (A0 > A_vor): compressed, every pair repels and the ghost columns
    are pushed outwards; smaller ellipses: stretched, pairs attract, ghosts pulled in."""
    t, tess = relaxed
    p = replace(PARAMS, a_um=PARAMS.a_um * scale, b_um=PARAMS.b_um * scale, stretch=0.0)
    fb = F.bulk_edge_force(tess, p)
    assert np.all(np.sign(fb) == sign)
    f = F.contact_force(t, tess, p)
    left = f[t.ghost_side < 0, 0]
    right = f[t.ghost_side > 0, 0]
    assert np.all(np.sign(right) == -sign) and np.all(np.sign(left) == sign)


def _neighbour_pair(t, tess):
    """A real-real edge roughly along x in the middle of the tissue."""
    real = ~t.is_ghost
    ok = real[tess.edge_i] & real[tess.edge_j] & (np.abs(tess.edge_normal[:, 0]) > 0.5)
    e = np.flatnonzero(ok)[len(np.flatnonzero(ok)) // 2]
    return tess.edge_i[e], tess.edge_j[e]


@pytest.mark.parametrize("delta, expect", [(-1.0, "repel"), (1.0, "attract")])
def test_pair_pushed_together_repels_pulled_apart_attracts(relaxed, delta, expect):
    t0, tess0 = relaxed
    i, j = _neighbour_pair(t0, tess0)
    c = t0.centers.copy()
    u = c[j] - c[i]
    u /= np.linalg.norm(u)
    c[i] -= 0.5 * delta * u
    c[j] += 0.5 * delta * u
    t = t0.with_centers(c)
    tess = tessellate_tissue(t, PARAMS)
    f = F.contact_force(t, tess, replace(PARAMS, stretch=0.0))
    rel = np.dot(f[j] - f[i], u)  # > 0: pushed apart
    assert (rel > 0) if expect == "repel" else (rel < 0)
    # the bulk part alone has the same sign
    fb = F.bulk_force(t, tess, PARAMS)
    relb = np.dot(fb[j] - fb[i], u)
    assert (relb > 0) if expect == "repel" else (relb < 0)


def test_external_force_values(jittered):
    t, tess = jittered
    f = F.external_force(t, tess, replace(PARAMS, stretch=6.0))
    assert f[t.ghost_side > 0, 0].sum() == pytest.approx(6.0)
    assert f[t.ghost_side < 0, 0].sum() == pytest.approx(-6.0)
    assert np.all(f[~t.is_ghost] == 0) and np.all(f[:, 1] == 0)


# ------------------------------------------------------------------ solver
@pytest.mark.parametrize("rule", ["abs", "signed"])
def test_rest_state_is_a_fixed_point(relaxed, rule):
    t, tess = relaxed
    p = replace(PARAMS, stretch=0.0, h_rule=rule, h_rate=1.0)
    new, info = advance(t, tess, p)
    assert info.dH_um == pytest.approx(0.0, abs=1e-12)
    assert new.height_um == pytest.approx(t.height_um, rel=1e-13)
    np.testing.assert_allclose(new.centers, t.centers, atol=1e-11)


def test_height_rules(jittered):
    t, tess = jittered
    p = replace(PARAMS, h_rate=0.5, dt=0.2)
    f = F.contact_edge_force(tess, p)
    dh_abs, s = height_change(t, tess, f, replace(p, h_rule="abs"))
    dh_signed, _ = height_change(t, tess, f, replace(p, h_rule="signed"))
    assert dh_abs > 0 and dh_abs == pytest.approx(0.5 * 1.0 * 0.2 * 2 * s / t.n)
    assert abs(dh_signed) <= dh_abs
    # a compressed tissue widens under the signed rule, a stretched one narrows
    tr = relaxed_tissue(5, 6)
    tess_r = tessellate_tissue(tr, p)
    for scale, sign in [(1.1, 1), (0.9, -1)]:
        q = replace(p, a_um=p.a_um * scale, b_um=p.b_um * scale, h_rule="signed")
        dh, _ = height_change(tr, tess_r, F.contact_edge_force(tess_r, q), q)
        assert np.sign(dh) == sign


def test_euler_step_moves_by_mu_dt_force(jittered):
    t, tess = jittered
    p = replace(PARAMS, h_rate=0.0, dt=0.3, mobility_mu=2.0)
    new, info = advance(t, tess, p)
    f = rigid_ghost_columns(t, F.total_force(t, tess, p))
    for side in (-1, 1):  # each ghost column moves as a rigid body
        assert np.ptp(f[t.ghost_side == side], axis=0).max() == 0.0
    expected = t.centers + 0.6 * f
    expected[:, 1] = np.mod(expected[:, 1], t.height_um)
    d = new.centers - expected
    d[:, 1] = (d[:, 1] + 0.5 * t.height_um) % t.height_um - 0.5 * t.height_um
    np.testing.assert_allclose(d, 0.0, atol=1e-12)
    assert info.max_displacement_um == pytest.approx(np.sqrt((0.36 * (f ** 2).sum(1)).max()))


def test_stability_limit_separates_decay_from_growth():
    p = ModelParams(tessellation="affine")  # the relaxed lattice is an exact rest state
    dt_max = stability_limit(p)
    assert 0.5 < dt_max < 3.0 and p.dt < dt_max
    assert check_time_step(p) == dt_max
    with pytest.raises(ParameterError, match="dt"):
        check_time_step(replace(p, dt=1.5 * dt_max))
    base = relaxed_tissue(6, 6)
    rng = np.random.default_rng(1)
    pert = rng.normal(scale=0.01, size=base.centers.shape)

    def growth(dt):
        q = replace(p, dt=dt, h_rate=0.0)
        t = base.with_centers(base.centers + pert)
        for _ in range(40):
            t, _ = advance(t, tessellate_tissue(t, q), q)
        d = t.centers - base.centers
        d[:, 1] = (d[:, 1] + 0.5 * t.height_um) % t.height_um - 0.5 * t.height_um
        return np.abs(d).max() / np.abs(pert).max()

    assert growth(0.8 * dt_max) < 1.0
    assert growth(1.25 * dt_max) > 10.0
