"""``airwayimg model-sweep``: the model over stretch x seed x mode on a real 2-worker Dask
LocalCluster, the summary across seeds and the fixed-fraction match.

The sweep runs a small tissue (60 cells, 82 x 74 um, as ``--geometry`` of a short tube
would give), 300 steps at 0.3 divisions per step (about 85 divisions a run), stretch 0, 15
and 30 (the same stress per um of circumference as 0, 36 and 73 on the default 180-um
tissue) and seeds 0-2.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

distributed = pytest.importorskip("distributed", reason="the sweep runs on dask.distributed")

from airwayimg._dask import local_cluster  # noqa: E402
from airwayimg.cli import main  # noqa: E402
from airwayimg.errors import ParameterError  # noqa: E402
from airwayimg.model.generation import params_from_geometry  # noqa: E402
from airwayimg.model.params import ModelParams  # noqa: E402
from airwayimg.model.sweep import (  # noqa: E402
    SUMMARY_METRICS,
    SWEEP_COLUMNS,
    match_fixed_fraction,
    measured_fixed_fraction,
    run_sweep,
    run_sweep_point,
    summarise_sweep,
    sweep_params,
)

GEOMETRY = {"axis_length_um": 82.3, "mid_wall_circumference_um": 74.3}
STRETCHES = (0.0, 15.0, 30.0)
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def client():
    """A real LocalCluster: 2 worker processes, no dashboard (see ``local_cluster``)."""
    with local_cluster(2) as cluster, distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def base():
    return params_from_geometry(GEOMETRY, ModelParams(steps=300, division_rate=0.3))


@pytest.fixture(scope="module")
def sweep(client, base, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    items = []
    res = run_sweep(base, stretches=STRETCHES, seeds=SEEDS, modes=["oriented"], out_dir=out,
                    match_fraction=0.5, client=client,
                    progress=lambda d, t, item: items.append(item))
    return out, res, items


def test_fixed_spindle_fraction_rises_with_stretch(base, sweep):
    out, res, items = sweep
    assert base.n_cells == 60
    runs = pd.read_csv(out / "sweep.csv")
    assert list(runs.columns) == list(SWEEP_COLUMNS) and len(runs) == 9
    assert (runs["n_divisions"] > 50).all()
    fixed = runs.pivot(index="seed", columns="stretch", values="fraction_fixed_spindle")
    # every seed: more fixed-spindle divisions under the largest stretch than without
    assert (fixed[30.0] > fixed[0.0]).all()
    mean = fixed.mean()
    assert mean[0.0] < mean[15.0] < mean[30.0]
    assert mean[30.0] - mean[0.0] > 0.1
    # the stretch elongates the cells and the tissue
    late = runs.groupby("stretch")["fraction_elongated_late_mean"].mean()
    assert late[0.0] < late[15.0] < late[30.0]
    lh = runs.groupby("stretch")["L_over_H_ratio"].mean()
    assert lh[0.0] < 1.05 < 2.0 < lh[15.0] < lh[30.0]
    assert len(items) == 9 and all("done" in it for it in items)


def test_same_parameters_same_row(base, sweep):
    _, res, _ = sweep
    p = sweep_params(base, stretches=[15.0], seeds=[1], modes=["oriented"])[0]
    here = run_sweep_point(p)["row"]
    there = res.runs[(res.runs["stretch"] == 15.0) & (res.runs["seed"] == 1)].iloc[0]
    for k, v in here.items():
        assert there[k] == v, k


def test_summary_interval(sweep):
    out, res, _ = sweep
    summary = pd.read_csv(out / "sweep_summary.csv")
    assert summary["stretch"].tolist() == list(STRETCHES)
    assert (summary["n_seeds"] == 3).all()
    runs = res.runs
    for m in SUMMARY_METRICS:
        assert (summary[f"{m}_ci95_low"] <= summary[f"{m}_mean"]).all()
        assert (summary[f"{m}_mean"] <= summary[f"{m}_ci95_high"]).all()
    v = runs.loc[runs["stretch"] == 15.0, "fraction_fixed_spindle"].to_numpy()
    half = 4.302652729911275 * v.std(ddof=1) / math.sqrt(3)  # t(0.975, 2)
    row = summary[summary["stretch"] == 15.0].iloc[0]
    assert row["fraction_fixed_spindle_mean"] == pytest.approx(v.mean())
    assert row["fraction_fixed_spindle_ci95_high"] == pytest.approx(v.mean() + half)


def test_match_written(sweep):
    out, res, _ = sweep
    record = json.loads((out / "sweep.json").read_text())
    m = record["match"]
    assert m == res.match
    curve = res.runs.groupby("stretch")["fraction_fixed_spindle"].mean()
    assert m["curve"] == {str(s): pytest.approx(curve[s]) for s in STRETCHES}
    # 0.5 lies between the seed means at stretch 0 and 15: linear interpolation there
    c0, c15 = curve[0.0], curve[15.0]
    assert c0 < 0.5 < c15
    assert m["stretch"] == pytest.approx(15.0 * (0.5 - c0) / (c15 - c0))
    lo, hi = m["stretch_ci95"]
    assert lo is not None and hi is not None and lo <= m["stretch"] <= hi
    assert record["seeds"] == list(SEEDS) and record["parameters"]["n_cells"] == 60
    assert (out / "sweep.png").stat().st_size > 10_000


def test_cli_on_a_scheduler_address(client, tmp_path, capsys):
    geo = tmp_path / "geometry.json"
    geo.write_text(json.dumps(GEOMETRY))
    out = tmp_path / "out"
    measured = tmp_path / "angles_summary.json"  # 45 of 50 in-plane angles below 30 deg
    measured.write_text(json.dumps({"angles": {"in_plane_angle_deg": {"n": 50,
                                                                      "frac_0_30": 0.9}}}))
    rc = main(["model-sweep", "--scheduler", client.scheduler.address, "--geometry", str(geo),
               "--steps", "30", "--division-rate", "0.5", "--stretch", "0", "20", "--seeds", "2",
               "--mode", "random", "--match-angles", str(measured), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0
    assert len([ln for ln in cap.err.splitlines() if ln.startswith("model-sweep: ")]) == 4
    assert "0.9 of 50 in-plane angles in 0-30 deg -> fixed-spindle fraction 0.912" in cap.out
    assert "above the largest stretch" in cap.out
    runs = pd.read_csv(out / "sweep.csv")
    pairs = sorted(zip(runs["stretch"], runs["seed"], strict=True))
    assert pairs == [(0, 0), (0, 1), (20, 0), (20, 1)]
    assert (runs["mode"] == "random").all() and (runs["steps"] == 30).all()
    m = json.loads((out / "sweep.json").read_text())["match"]
    assert m["stretch"] is None and m["mode"] == "random"
    assert m["target_fixed_fraction"] == pytest.approx(m["measured"]["fixed_fraction"])


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--stretch", "0", "0"], "stretch values repeat"),
        (["--seeds", "0"], "--seeds must be >= 1"),
        (["--match-fixed-fraction", "1.5"], "match-fixed-fraction"),
        (["--steps", "-1"], "steps"),
    ],
)
def test_bad_sweep_arguments(tmp_path, capsys, argv, match):
    out = tmp_path / "o"
    assert main(["model-sweep", "--out", str(out), *argv]) == 2
    assert match in capsys.readouterr().err
    assert not out.exists()


# ----------------------------------------------------------------------------- no cluster
def _linear_runs(slopes, offsets, stretches=(0.0, 10.0, 20.0, 40.0)):
    rows = []
    for seed, (a, b) in enumerate(zip(slopes, offsets, strict=True)):
        for s in stretches:
            rows.append({"mode": "oriented", "seed": seed, "stretch": s,
                         "fraction_fixed_spindle": b + a * s})
    return pd.DataFrame(rows)


def test_match_on_known_curves():
    # seed curves 0.2 + 0.01 s, 0.3 + 0.01 s, 0.25 + 0.01 s: the mean 0.25 + 0.01 s is 0.5 at 25
    runs = _linear_runs([0.01] * 3, [0.2, 0.3, 0.25])
    m = match_fixed_fraction(runs, 0.5)
    assert m["stretch"] == pytest.approx(25.0)
    lo, hi = m["stretch_ci95"]
    # the bootstrap means lie between the lowest and highest seed curves (crossings 20, 30)
    assert 20.0 <= lo <= 25.0 <= hi <= 30.0
    assert match_fixed_fraction(runs, 0.5) == m  # seeded resampling
    above = match_fixed_fraction(runs, 0.9)
    assert above["stretch"] is None and "above the largest" in above["direction"]
    assert above["fraction_above_range"] == 1.0
    below = match_fixed_fraction(runs, 0.1)
    assert below["stretch"] is None and "below the smallest" in below["direction"]
    # equal seeds: no spread, a zero-width interval
    same = match_fixed_fraction(_linear_runs([0.01] * 3, [0.2] * 3), 0.5)
    assert same["stretch"] == pytest.approx(30.0) and same["stretch_ci95"] == [
        pytest.approx(30.0), pytest.approx(30.0)]


def test_match_takes_the_first_crossing():
    runs = pd.DataFrame({"mode": "oriented", "seed": 0, "stretch": [0.0, 10.0, 20.0, 30.0],
                         "fraction_fixed_spindle": [0.2, 0.6, 0.4, 0.8]})
    m = match_fixed_fraction(runs, 0.5)
    assert m["stretch"] == pytest.approx(7.5)
    assert m["stretch_ci95"] == [None, None]  # one seed: no interval
    with pytest.raises(ParameterError, match="no 'random' runs"):
        match_fixed_fraction(runs, 0.5, mode="random")


def test_summary_of_a_known_table():
    runs = pd.DataFrame({"mode": ["oriented"] * 4 + ["random"], "stretch": [0.0] * 4 + [0.0],
                         "seed": [0, 1, 2, 3, 0],
                         **{m: [1.0, 2.0, 3.0, np.nan, 5.0] for m in SUMMARY_METRICS}})
    s = summarise_sweep(runs)
    assert s["mode"].tolist() == ["oriented", "random"]
    assert s["n_seeds"].tolist() == [4, 1]
    o = s.iloc[0]
    assert o["fraction_fixed_spindle_mean"] == 2.0  # the NaN run is left out
    assert o["fraction_fixed_spindle_ci95_low"] == pytest.approx(2.0 - 4.302652729911275 / 3**0.5)
    r = s.iloc[1]
    assert r["L_over_H_ratio_mean"] == 5.0 and np.isnan(r["L_over_H_ratio_ci95_low"])


def test_measured_fixed_fraction_recovers_a_known_mixture():
    """Angles drawn from the mixture the estimator assumes: f |N(0, 15 deg)| + (1 - f) U(0, 90)."""
    rng = np.random.default_rng(5)
    n = 4000
    for f in (0.0, 0.3, 0.6, 0.9):
        fixed = rng.random(n) < f
        a = np.where(fixed, np.abs(rng.normal(0.0, 15.0, n)), rng.uniform(0.0, 90.0, n))
        a = np.minimum(a, 180.0 - a)  # fold a rare |eta| > 90 back into [0, 90]
        summary = {"angles": {"in_plane_angle_deg": {"n": n, "frac_0_30": float(np.mean(a < 30))}}}
        m = measured_fixed_fraction(summary, sigma_deg=15.0)
        lo, hi = m["fixed_fraction_ci95"]
        assert m["fixed_fraction"] == pytest.approx(f, abs=0.04)
        assert lo <= f <= hi or f == 0.0
    # the ends of the mapping, and a wider interval for fewer spindles
    c = math.erf(30 / (15 * math.sqrt(2)))
    top = measured_fixed_fraction({"angles": {"in_plane_angle_deg": {"n": 40, "frac_0_30": c}}})
    assert top["fixed_fraction"] == pytest.approx(1.0)
    few = measured_fixed_fraction({"angles": {"in_plane_angle_deg": {"n": 20, "frac_0_30": 0.6}}})
    many = measured_fixed_fraction({"angles": {"in_plane_angle_deg": {"n": 800, "frac_0_30": 0.6}}})
    assert np.ptp(few["fixed_fraction_ci95"]) > 3 * np.ptp(many["fixed_fraction_ci95"])
    with pytest.raises(ParameterError, match="no in_plane_angle_deg"):
        measured_fixed_fraction({"angles": {}})
    with pytest.raises(ParameterError, match="no spindle"):
        measured_fixed_fraction({"angles": {"in_plane_angle_deg": {"n": 0, "frac_0_30": None}}})
