"""run_model, parameters, geometry sizing, outputs and the `airwayimg model` command."""

import json
from dataclasses import replace

import meshio
import numpy as np
import pandas as pd
import pytest

from airwayimg.cli import main
from airwayimg.errors import ParameterError
from airwayimg.model.division import DIVISION_COLUMNS
from airwayimg.model.generation import (
    geometry_dimensions,
    initial_tissue,
    params_from_geometry,
    relaxed_tissue,
)
from airwayimg.model.history import TIMESERIES_COLUMNS
from airwayimg.model.params import ModelParams
from airwayimg.model.run import COMPARISON_COLUMNS, compare_modes, final_cells_mesh, run_model

SMALL = dict(length_um=60.0, height_um=50.0, n_cells=30, jitter=0.05)


@pytest.fixture(scope="module")
def small_run():
    return run_model(ModelParams(**SMALL, division_rate=0.3, seed=5), steps=40)


# ------------------------------------------------------------------ parameters
@pytest.mark.parametrize("field, value", [
    ("steps", -1), ("q0", 0.99), ("sigma_deg", -1.0), ("dt", 0.0), ("mode", "sideways"),
    ("h_rule", "up"), ("n_cells", 1), ("division_rate", -0.1), ("a_um", -6.9),
    ("stretch", float("nan")), ("jitter", 0.7), ("steps", 2.5), ("tessellation", "pixels"),
])
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ParameterError, match=field):
        ModelParams(**{field: value})


def test_params_defaults_and_record():
    p = ModelParams()
    assert (p.a_um, p.b_um, p.q0, p.sigma_deg, p.division_rate) == (6.9, 4.7, 1.53, 15.0, 0.1)
    assert p.A0_um2 == pytest.approx(np.pi * 6.9 * 4.7)
    assert p.daughter_offset_um == pytest.approx(4.7 / 4)
    d = p.to_dict()
    for key in ("a_um", "b_um", "stiffness_k", "jamming_C", "mobility_mu", "dt",
                "division_rate", "q0", "sigma_deg", "stretch", "seed", "h_rule", "h_rate"):
        assert key in d


def test_geometry_sizing():
    g = {"axis_length_um": 150.0, "mid_wall_circumference_um": 120.0}
    d = geometry_dimensions(g)
    assert d == {"length_um": 150.0, "height_um": 120.0,
                 "n_cells": round(150 * 120 / (np.pi * 6.9 * 4.7))}
    g2 = {"axis_length_um": 150.0, "apical_circumference_um": 100.0,
          "basal_circumference_um": 140.0}
    assert geometry_dimensions(g2)["height_um"] == 120.0
    with pytest.raises(ParameterError, match="axis_length_um"):
        geometry_dimensions({"mid_wall_circumference_um": 120.0})
    with pytest.raises(ParameterError, match="mid_wall_circumference_um"):
        geometry_dimensions({"axis_length_um": 150.0})
    with pytest.raises(ParameterError, match="axis_length_um"):
        geometry_dimensions({"axis_length_um": -3, "mid_wall_circumference_um": 1})
    p = params_from_geometry(g, ModelParams(seed=3))
    assert (p.length_um, p.height_um, p.seed) == (150.0, 120.0, 3)
    t = initial_tissue(p)
    assert t.n_real == p.n_cells and t.height_um == 120.0
    # real cells fill [0, L] with about A0 each
    assert 150 * 120 / t.n_real == pytest.approx(p.A0_um2, rel=0.01)


# ------------------------------------------------------------------ run
def test_run_outputs_shape(small_run):
    r = small_run
    assert tuple(r.timeseries.columns) == TIMESERIES_COLUMNS
    assert tuple(r.divisions.columns) == DIVISION_COLUMNS
    assert r.timeseries["step"].tolist() == list(range(41))
    n = r.timeseries["n_cells"].to_numpy()
    assert n[0] == 30 and n[-1] == 30 + len(r.divisions) and np.all(np.diff(n) >= 0)
    np.testing.assert_allclose(r.timeseries.L_over_H, r.timeseries.L_um / r.timeseries.H_um)
    assert r.divisions["division_to_axis_deg"].between(0, 90).all()
    assert r.divisions["long_axis_deg"].between(0, 180).all()
    assert (r.divisions["q"] >= 1).all()
    np.testing.assert_array_equal(r.divisions["elongated"], r.divisions["q"] > 1.53)
    assert len(r.q) == r.tissue.n and len(r.tessellation.polygons) == r.tissue.n
    t = r.tissue  # every real cell between the two ghost columns
    x = t.centers[~t.is_ghost, 0]
    assert x.min() > t.L_min and x.max() < t.L_max
    s = r.summary
    assert s["parameters"]["seed"] == 5 and s["steps"] == 40
    assert s["n_divisions"] == len(r.divisions)
    assert 0 < s["dt"] <= s["dt_max_estimate"]
    json.dumps(s)  # plain JSON types


def test_same_seed_identical_different_seed_differs(small_run):
    again = run_model(ModelParams(**SMALL, division_rate=0.3, seed=5), steps=40)
    pd.testing.assert_frame_equal(again.timeseries, small_run.timeseries)
    pd.testing.assert_frame_equal(again.divisions, small_run.divisions)
    np.testing.assert_array_equal(again.tissue.centers, small_run.tissue.centers)
    assert again.summary == small_run.summary
    other = run_model(ModelParams(**SMALL, division_rate=0.3, seed=6), steps=40)
    assert not np.array_equal(other.timeseries.L_um, small_run.timeseries.L_um)


def test_zero_steps_and_rest_tissue_stays_put():
    # the affine tessellation makes the relaxed lattice an exact rest state
    p = ModelParams(division_rate=0.0, tessellation="affine")
    t = relaxed_tissue(5, 6)
    r = run_model(p, steps=30, tissue=t)
    np.testing.assert_allclose(r.timeseries.H_um, t.height_um, rtol=1e-12)
    np.testing.assert_allclose(r.timeseries.L_um, t.length_um, rtol=1e-12)
    np.testing.assert_allclose(r.tissue.centers, t.centers, atol=1e-9)
    r0 = run_model(ModelParams(**SMALL), steps=0)
    assert len(r0.timeseries) == 1 and len(r0.divisions) == 0


def test_without_divisions_the_solver_reaches_equilibrium():
    """Jittered start, no division, no stretch: forces decay and the drift of H and L
    slows down geometrically (a slow exchange between L and H remains: the tissue's
    aspect relaxes with a time constant of several hundred steps)."""
    from airwayimg.model.forces import total_force

    p = ModelParams(**{**SMALL, "jitter": 0.2}, division_rate=0.0, seed=2)
    r = run_model(p, steps=400)
    h = r.timeseries.H_um.to_numpy()
    length = r.timeseries.L_um.to_numpy()
    for x in (h, length):
        early, late = abs(x[200] - x[100]), abs(x[400] - x[300])
        assert late < 0.8 * early
    from airwayimg.model.solver import rigid_ghost_columns, tessellate_tissue

    t0 = initial_tissue(p)
    f0 = np.abs(rigid_ghost_columns(t0, total_force(t0, tessellate_tissue(t0, p), p))).max()
    f = np.abs(rigid_ghost_columns(r.tissue, total_force(r.tissue, r.tessellation, p))).max()
    assert f < 0.02 * f0


def test_oriented_divisions_elongate_the_tube_more_than_random():
    """Same tissue, steps and seeds: L/H rises more with oriented divisions (the method's
    qualitative result).  Deterministic: fixed seeds."""
    diffs = []
    for seed in range(6):
        _, cmp = compare_modes(ModelParams(**SMALL, division_rate=0.25, seed=seed), steps=300)
        assert tuple(cmp.columns) == COMPARISON_COLUMNS
        c = cmp.set_index("mode")
        assert c.loc["oriented", "n_divisions"] == c.loc["random", "n_divisions"] > 50
        # oriented divisions are aligned with the axis more than random ones
        assert (c.loc["oriented", "mean_division_to_axis_deg"]
                < c.loc["random", "mean_division_to_axis_deg"] - 5)
        diffs.append(c.loc["oriented", "L_over_H_ratio"] - c.loc["random", "L_over_H_ratio"])
    # a 30-cell tissue is noisy: the effect holds on average and in most seeds
    assert np.mean(diffs) > 0.015, diffs
    assert np.count_nonzero(np.array(diffs) > 0) >= 5, diffs


def test_stretch_elongates_cells_and_raises_fixed_spindles():
    q_mean, elong, fixed = {}, {}, {}
    for s in (0.0, 4.0):
        qs, es, fx, nd = [], [], 0, 0
        for seed in (0, 1, 2):
            r = run_model(ModelParams(**SMALL, division_rate=0.1, stretch=s, seed=seed),
                          steps=300)
            ts = r.timeseries.iloc[50:]
            qs.append(ts.mean_q.mean())
            es.append(ts.fraction_elongated.mean())
            fx += int(r.divisions.elongated.sum())
            nd += len(r.divisions)
        q_mean[s], elong[s], fixed[s] = np.array(qs), np.array(es), fx / nd
    assert np.all(q_mean[4.0] > q_mean[0.0])
    assert q_mean[4.0].mean() > q_mean[0.0].mean() + 0.02
    assert elong[4.0].mean() > elong[0.0].mean() + 0.05
    assert fixed[4.0] > fixed[0.0] + 0.05


def test_cells_mesh_round_trips_through_vtk(small_run, tmp_path):
    from airwayimg.io import write_mesh

    mesh = final_cells_mesh(small_run)
    path = write_mesh(mesh, tmp_path / "cells_final.vtk")
    back = meshio.read(path)
    ids = np.concatenate(back.cell_data["cell_id"])
    q = np.concatenate(back.cell_data["q"])
    ghost = np.concatenate(back.cell_data["is_ghost"])
    order = {int(c): k for k, c in enumerate(small_run.tissue.cell_id)}
    k = np.array([order[int(c)] for c in ids])
    assert sorted(ids.tolist()) == sorted(small_run.tissue.cell_id.tolist())
    np.testing.assert_allclose(q, small_run.q[k])
    np.testing.assert_array_equal(ghost.astype(bool), small_run.tissue.is_ghost[k])
    np.testing.assert_allclose(back.points[:, :2], mesh.points[:, :2])
    assert all(b.type == "polygon" for b in back.cells)


# ------------------------------------------------------------------ CLI
def test_cli_model_writes_every_output(tmp_path, capsys):
    geo = tmp_path / "geometry.json"
    geo.write_text(json.dumps({"axis_length_um": 50.0, "mid_wall_circumference_um": 45.0}))
    out = tmp_path / "out"
    rc = main(["model", "--geometry", str(geo), "--steps", "20", "--seed", "1",
               "--out", str(out), "--quiet", "--compare"])
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"divisions.csv", "timeseries.csv", "cells_final.vtk", "summary.json",
                     "tissue_final.png", "timeseries.png", "comparison.csv",
                     ".airwayimg-results.json"}  # the hidden record of the folder's results
    s = json.loads((out / "summary.json").read_text())
    assert s["parameters"]["length_um"] == 50.0 and s["parameters"]["n_cells"] == 22
    assert s["parameters"]["seed"] == 1 and s["steps"] == 20
    assert [row["mode"] for row in s["comparison"]] == ["oriented", "random"]
    ts = pd.read_csv(out / "timeseries.csv")
    assert tuple(ts.columns) == TIMESERIES_COLUMNS and len(ts) == 21
    div = pd.read_csv(out / "divisions.csv")
    assert tuple(div.columns) == DIVISION_COLUMNS
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("argv, word", [
    (["--steps", "-1"], "steps"),
    (["--steps", "5", "--stretch", "nan"], "stretch"),
    (["--steps", "5", "--dt", "50"], "dt"),
])
def test_cli_model_bad_parameters(tmp_path, capsys, argv, word):
    out = tmp_path / "out"
    rc = main(["model", *argv, "--out", str(out), "--quiet"])
    assert rc != 0
    err = capsys.readouterr().err
    assert word in err and err.count("\n") == 1
    assert not out.exists() or not any(out.iterdir())


def test_cli_model_bad_geometry(tmp_path, capsys):
    geo = tmp_path / "geometry.json"
    geo.write_text(json.dumps({"axis_length_um": 50.0}))
    out = tmp_path / "out"
    assert main(["model", "--geometry", str(geo), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "geometry.json" in err and "mid_wall_circumference_um" in err
    assert not out.exists() or not any(out.iterdir())
    assert main(["model", "--geometry", str(tmp_path / "nope.json"), "--out", str(out)]) == 2


def test_compare_modes_rejects_bad_mode():
    with pytest.raises(ParameterError, match="mode"):
        compare_modes(ModelParams(**SMALL), steps=1, modes=("oriented", "diagonal"))
    assert replace(ModelParams(), mode="random").mode == "random"


def test_isotropic_compression_relaxes_L_and_H_by_the_same_amount():
    """Calibration of h_rate (ModelParams docstring): the default tissue, every coordinate
    and H scaled by 0.95 (all cells about 10 % below A0), no divisions, relaxes back by
    the same relative amount in L and H.  Measured with the default h_rate = 0.2:
    100 ln(L/L0) = 6.05, 100 ln(H/H0) = 6.32 (4 % apart); with the former 0.1: 7.64 and
    4.74 (47 % apart).  Tolerance 12 % of the mean: h_rate 0.1 -> 0.2 moves the split by
    about 50 %, so this pins h_rate to about +-0.025 around the balance."""
    from airwayimg.model.solver import advance, tessellate_tissue

    p = ModelParams(division_rate=0.0, seed=1, jitter=0.05)
    t = initial_tissue(p)
    s = 0.95
    t = replace(t, centers=t.centers * s, height_um=t.height_um * s,
                ghost_width_um=t.ghost_width_um * s)
    l0, h0 = t.length_um, t.height_um
    for _ in range(400):
        t, _ = advance(t, tessellate_tissue(t, p), p)
    dl, dh = np.log(t.length_um / l0), np.log(t.height_um / h0)
    assert dl > 0.04 and dh > 0.04  # both expand towards the uncompressed size
    assert abs(dl - dh) < 0.12 * 0.5 * (dl + dh), (dl, dh)


def _strict_json(path):
    """Parse as strict JSON: NaN / Infinity are not JSON."""
    def refuse(token):
        raise ValueError(f"{path.name}: {token} is not valid JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_cli_model_without_divisions_writes_strict_json(tmp_path):
    # regression: --division-rate 0 gave undefined means, written as bare NaN
    geo = tmp_path / "geometry.json"
    geo.write_text(json.dumps({"axis_length_um": 50.0, "mid_wall_circumference_um": 45.0}))
    out = tmp_path / "out"
    rc = main(["model", "--geometry", str(geo), "--steps", "4", "--division-rate", "0",
               "--out", str(out), "--quiet"])
    assert rc == 0
    s = _strict_json(out / "summary.json")
    undefined = [k for k, v in s.items() if v is None]
    assert undefined, "with no division some statistics are undefined (null)"


def test_seed_none_draws_one_seed_records_it_and_shares_it_between_modes():
    """seed=None: the run draws a seed, uses it for every draw and records it (regression:
    summary.json said seed None, and compare_modes gave each mode its own fresh tissue)."""
    p = ModelParams(length_um=40, height_um=40, n_cells=16, division_rate=1.0, seed=None)
    r = run_model(p, steps=4)
    assert isinstance(r.params.seed, int) and r.summary["parameters"]["seed"] == r.params.seed
    again = run_model(replace(p, seed=r.params.seed), steps=4)
    pd.testing.assert_frame_equal(again.timeseries, r.timeseries)
    pd.testing.assert_frame_equal(again.divisions, r.divisions)
    results, _ = compare_modes(p, steps=2)
    seeds = {m: res.params.seed for m, res in results.items()}
    assert len(set(seeds.values())) == 1 and isinstance(seeds["oriented"], int)
    first = [res.timeseries.iloc[0] for res in results.values()]
    pd.testing.assert_series_equal(first[0], first[1])  # the same initial tissue
