"""Tests of airwayimg.spindles and ``airwayimg angles``.

Spindles are placed by construction in the local frame (t, r, b) of an analytic
axis (a straight tube along an oblique 3-D direction, and a circular arc), so the
three angles are known exactly.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from airwayimg._geometry import unit_vectors
from airwayimg.cli import main
from airwayimg.errors import AirwayImgError, ParameterError, SpindleFileError
from airwayimg.reconstruct.types import Axis
from airwayimg.spindles import (
    ANGLE_COLUMNS,
    angle_histogram_figure,
    angle_summary,
    read_process_dir,
    read_spindles,
    spindle_angles,
    summary_frame,
)

ANG = ["angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg"]
VOX = (2.0, 0.5, 0.4)  # dz, dy, dx in um


# ----------------------------------------------------------------------------- analytic axes
def _unit(v):
    return unit_vectors(v)[0]


def _perp_pair(t):
    """Two unit vectors completing t to a right-handed orthonormal frame."""
    e = np.zeros(3)
    e[np.argmin(np.abs(t))] = 1.0
    n = _unit(e - e.dot(t) * t)
    return n, np.cross(t, n)


def _axis(points, tangents):
    k = len(points)
    return Axis(
        points_um=np.asarray(points, float),
        tangents=np.asarray(tangents, float),
        n_points=np.full(k, 10),
        lumen_radius_um=np.full(k, 10.0),
        outer_radius_um=np.full(k, 20.0),
        apical_circumference_um=np.full(k, 2 * np.pi * 10),
        basal_circumference_um=np.full(k, 2 * np.pi * 20),
    )


class Straight:
    """Straight axis through C along an oblique direction, stations every 2 um."""

    T = _unit([1.0, 0.5, 2.0])
    C = np.array([50.0, 60.0, 40.0])

    def __init__(self, half_length=60.0, step=2.0):
        self.s = np.arange(-half_length, half_length + 1e-9, step)
        self.axis = _axis(self.C + self.s[:, None] * self.T, np.tile(self.T, (len(self.s), 1)))
        self.N, self.B = _perp_pair(self.T)

    def frame(self, u):
        """Point, tangent and two normals at parameter u in [0, 1] along the axis."""
        s = self.s[0] + u * (self.s[-1] - self.s[0])
        return self.C + s * self.T, self.T, self.N, self.B


class Arc:
    """Circular arc of radius R in a tilted plane, ~115 degrees, stations every ~2 um."""

    R = 150.0
    C = np.array([200.0, 150.0, 60.0])
    NORMAL = _unit([0.3, -0.4, 1.0])

    def __init__(self, phi_max=2.0, step_um=2.0):
        self.e1, self.e2 = _perp_pair(self.NORMAL)
        self.phi = np.linspace(0.0, phi_max, round(phi_max * self.R / step_um) + 1)
        self.phi_max = phi_max
        pts = np.array([self._c(p) for p in self.phi])
        tan = np.array([self._t(p) for p in self.phi])
        self.axis = _axis(pts, tan)

    def _c(self, p):
        return self.C + self.R * (np.cos(p) * self.e1 + np.sin(p) * self.e2)

    def _t(self, p):
        return -np.sin(p) * self.e1 + np.cos(p) * self.e2

    def frame(self, u):
        p = 0.05 + u * (self.phi_max - 0.1)
        n = -(np.cos(p) * self.e1 + np.sin(p) * self.e2)  # toward the centre
        t = self._t(p)
        return self._c(p), t, n, np.cross(t, n)


def _place(geom, u, beta, d, alpha_deg, tilt_deg, length):
    """Poles of a spindle at distance d from the axis, radial angle beta, given angles."""
    c, t, n, b0 = geom.frame(u)
    r = np.cos(beta) * n + np.sin(beta) * b0
    b = np.cross(t, r)
    a, tau = np.radians(alpha_deg), np.radians(tilt_deg)
    v = length * (np.cos(tau) * (np.cos(a) * t + np.sin(a) * b) + np.sin(tau) * r)
    m = c + d * r
    return m - v / 2, m + v / 2


def _truth(alpha_deg, tilt_deg):
    a, tau = np.radians(alpha_deg), np.radians(tilt_deg)
    axis = np.degrees(np.arccos(min(1.0, abs(np.cos(tau) * np.cos(a)))))
    in_plane = np.degrees(np.arctan2(abs(np.sin(a)), abs(np.cos(a))))
    return axis, in_plane, abs(tilt_deg)


def _table(p1, p2, ids=None):
    p1, p2 = np.atleast_2d(p1), np.atleast_2d(p2)
    df = pd.DataFrame(
        np.column_stack([p1, p2]), columns=["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"]
    )
    df.insert(0, "spindle_id", np.arange(1, len(df) + 1) if ids is None else ids)
    return df


def _random_spindles(geom, rng, n, *, isotropic=True):
    u = rng.uniform(0.05, 0.95, n)
    beta = rng.uniform(0, 2 * np.pi, n)
    d = rng.uniform(11.0, 19.0, n)
    p1, p2 = [], []
    for i in range(n):
        c, t, nn, b0 = geom.frame(u[i])
        r = np.cos(beta[i]) * nn + np.sin(beta[i]) * b0
        m = c + d[i] * r
        v = _unit(rng.normal(size=3) if isotropic else t + rng.normal(scale=0.05, size=3))
        v = v * rng.uniform(4.0, 10.0)
        p1.append(m - v / 2)
        p2.append(m + v / 2)
    return _table(np.array(p1), np.array(p2))


STRAIGHT = Straight()
ARC = Arc()


# ----------------------------------------------------------------------------- known angles
angle_cases = st.tuples(
    st.floats(0.0, 1.0),  # position along the axis
    st.floats(0.0, 2 * np.pi),  # radial direction around the axis
    st.floats(3.0, 40.0),  # distance of the midpoint from the axis, um
    st.floats(-180.0, 180.0),  # in-plane angle before folding
    st.floats(-85.0, 85.0),  # tilt before folding
    st.floats(2.0, 15.0),  # spindle length, um
)


@pytest.mark.parametrize("geom", [STRAIGHT, ARC], ids=["straight-oblique", "arc"])
@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(case=angle_cases)
def test_known_angles_recovered(geom, case):
    u, beta, d, alpha, tilt, length = case
    p1, p2 = _place(geom, u, beta, d, alpha, tilt, length)
    row = spindle_angles(_table(p1, p2), geom.axis).iloc[0]
    want = _truth(alpha, tilt)
    got = [row[c] for c in ANG]
    # brief asks for 0.5 deg; the polyline foot + interpolated tangent does far better
    assert np.allclose(got, want, atol=1e-3), (got, want)
    assert row["distance_to_axis_um"] == pytest.approx(d, abs=1e-4)
    assert row["spindle_length_um"] == pytest.approx(length)
    assert bool(row["radial_defined"]) and not bool(row["beyond_axis_end"])


def test_arc_many_spindles_max_error_small():
    rng = np.random.default_rng(3)
    rows, truth = [], []
    for _ in range(300):
        alpha, tilt = rng.uniform(-180, 180), rng.uniform(-89, 89)
        p1, p2 = _place(
            ARC,
            rng.uniform(),
            rng.uniform(0, 2 * np.pi),
            rng.uniform(3, 40),
            alpha,
            tilt,
            rng.uniform(2, 15),
        )
        rows.append(np.concatenate([p1, p2]))
        truth.append(_truth(alpha, tilt))
    df = _table(np.array(rows)[:, :3], np.array(rows)[:, 3:])
    got = spindle_angles(df, ARC.axis)[ANG].to_numpy()
    err = np.abs(got - np.array(truth))
    # in-plane angle is ill-conditioned for near-radial spindles (tilt -> 90), still < 0.5 deg
    assert np.nanmax(err) < 0.05


def test_straight_s_and_station():
    p1, p2 = _place(STRAIGHT, 0.5, 0.3, 12.0, 20.0, 10.0, 6.0)
    row = spindle_angles(_table(p1, p2), STRAIGHT.axis).iloc[0]
    assert row["s_um"] == pytest.approx(60.0)
    assert row["station"] == 30
    assert list(spindle_angles(_table(p1, p2), STRAIGHT.axis).columns) == ANGLE_COLUMNS


@settings(max_examples=40, deadline=None)
@given(
    m=st.tuples(*[st.floats(-100, 300)] * 3),
    v=st.tuples(*[st.floats(-10, 10)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3),
)
def test_angle_laws(m, v):
    """Angles lie in [0, 90] and cos(angle_to_axis) = cos(tilt) cos(in_plane)."""
    m, v = np.array(m), np.array(v)
    row = spindle_angles(_table(m - v / 2, m + v / 2), ARC.axis).iloc[0]
    a, ip, tl = (row[c] for c in ANG)
    assert 0 <= a <= 90 and 0 <= tl <= 90
    if np.isfinite(ip):
        assert 0 <= ip <= 90
        assert np.cos(np.radians(a)) == pytest.approx(
            np.cos(np.radians(tl)) * np.cos(np.radians(ip)), abs=1e-9
        )


def test_pole_order_does_not_matter():
    rng = np.random.default_rng(7)
    df = _random_spindles(ARC, rng, 40)
    swapped = df.copy()
    swapped[["x1_um", "y1_um", "z1_um"]] = df[["x2_um", "y2_um", "z2_um"]].to_numpy()
    swapped[["x2_um", "y2_um", "z2_um"]] = df[["x1_um", "y1_um", "z1_um"]].to_numpy()
    pd.testing.assert_frame_equal(spindle_angles(df, ARC.axis), spindle_angles(swapped, ARC.axis))


def test_same_input_same_output_and_input_unchanged():
    df = _random_spindles(STRAIGHT, np.random.default_rng(1), 10)
    before = df.copy()
    a = spindle_angles(df, STRAIGHT.axis)
    b = spindle_angles(df, STRAIGHT.axis)
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(df, before)


def test_midpoint_on_axis_uses_fallback_radial():
    c, t, _, _ = STRAIGHT.frame(0.5)
    v = 5.0 * _unit(np.cos(np.radians(30)) * t + np.sin(np.radians(30)) * STRAIGHT.N)
    rows = spindle_angles(_table(c - v / 2, c + v / 2), STRAIGHT.axis)
    row = rows.iloc[0]
    assert not row["radial_defined"]
    assert row["distance_to_axis_um"] == pytest.approx(0.0, abs=1e-9)
    assert row["angle_to_axis_deg"] == pytest.approx(30.0)
    # deterministic: same call, same numbers
    pd.testing.assert_frame_equal(rows, spindle_angles(_table(c - v / 2, c + v / 2), STRAIGHT.axis))


def test_radial_spindle_has_nan_in_plane_angle():
    p1, p2 = _place(STRAIGHT, 0.4, 1.0, 15.0, 0.0, 90.0, 6.0)
    row = spindle_angles(_table(p1, p2), STRAIGHT.axis).iloc[0]
    assert row["tilt_deg"] == pytest.approx(90.0)
    assert row["angle_to_axis_deg"] == pytest.approx(90.0)
    assert np.isnan(row["in_plane_angle_deg"])


def test_beyond_axis_end_flag_and_single_station_axis():
    end = STRAIGHT.axis.points_um[-1]
    m = end + 10 * STRAIGHT.T + 12 * STRAIGHT.N
    row = spindle_angles(_table(m, m + STRAIGHT.T * 5), STRAIGHT.axis).iloc[0]
    assert row["beyond_axis_end"]
    assert row["angle_to_axis_deg"] == pytest.approx(0.0, abs=1e-6)
    one = _axis(STRAIGHT.axis.points_um[:1], STRAIGHT.axis.tangents[:1])
    row1 = spindle_angles(_table(m, m + STRAIGHT.N * 5), one).iloc[0]
    assert row1["angle_to_axis_deg"] == pytest.approx(90.0)


def test_coincident_poles_in_frame():
    df = _table([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]], [[2.0, 2.0, 3.0], [0.0, 0.0, 0.0]], ids=[5, 9])
    with pytest.raises(SpindleFileError, match="spindle 9 has coincident poles"):
        spindle_angles(df, STRAIGHT.axis)


# ----------------------------------------------------------------------------- null tests
def _pvalues(geom, reps, n, seed, isotropic=True):
    rng = np.random.default_rng(seed)
    out = np.empty((reps, 3))
    for k in range(reps):
        s = angle_summary(
            spindle_angles(_random_spindles(geom, rng, n, isotropic=isotropic), geom.axis)
        )
        out[k] = [s["angles"][c]["p_value"] for c in ANG]
    return out


def test_null_pvalues_uniform_for_isotropic_spindles():
    # 400 repetitions of 50 isotropic spindles (200 gave an in-plane rejection rate of 0.10 with
    # this seed, a 3-sigma draw; 3000 repetitions give rates ~0.05 for all three angles)
    p = _pvalues(ARC, 400, 50, seed=2024)
    for j, name in enumerate(ANG):
        ks = stats.kstest(p[:, j], "uniform")
        rate = float(np.mean(p[:, j] < 0.05))
        assert ks.pvalue > 0.01, (name, ks)
        assert 0.02 <= rate <= 0.09, (name, rate)


def test_null_rejected_for_spindles_along_axis():
    p = _pvalues(STRAIGHT, 3, 50, seed=5, isotropic=False)
    assert np.all(p < 1e-6)


def test_uniform_angle_to_axis_is_not_the_null():
    """Angles uniform on [0, 90] (the wrong null) are detected as non-isotropic."""
    a = np.linspace(0.5, 89.5, 400)
    s = angle_summary(
        pd.DataFrame({"angle_to_axis_deg": a, "in_plane_angle_deg": a, "tilt_deg": a})
    )
    assert s["angles"]["angle_to_axis_deg"]["p_value"] < 1e-6
    assert s["angles"]["tilt_deg"]["p_value"] < 1e-6
    assert s["angles"]["in_plane_angle_deg"]["p_value"] > 0.5


def test_summary_numbers():
    df = pd.DataFrame(
        {
            "angle_to_axis_deg": [10.0, 40.0, 70.0, 90.0],
            "in_plane_angle_deg": [0.0, 30.0, 60.0, np.nan],
            "tilt_deg": [5.0, 5.0, 5.0, 5.0],
        }
    )
    s = angle_summary(df)
    e = s["angles"]["angle_to_axis_deg"]
    assert e["n"] == 4 and e["mean_deg"] == pytest.approx(52.5) and e["median_deg"] == 55.0
    assert (e["frac_0_30"], e["frac_30_60"], e["frac_60_90"]) == (0.25, 0.25, 0.5)
    assert e["null_frac_0_30"] == pytest.approx(1 - np.cos(np.radians(30)))
    assert e["null_mean_deg"] == pytest.approx(np.degrees(1.0))
    assert s["angles"]["in_plane_angle_deg"]["n"] == 3
    assert s["angles"]["tilt_deg"]["null_frac_0_30"] == pytest.approx(0.5)
    assert "Kolmogorov-Smirnov" in e["test"]
    json.dumps(s)  # JSON-ready
    tab = summary_frame(s)
    assert list(tab["angle"]) == ANG and tab.loc[0, "n"] == 4


# ----------------------------------------------------------------------------- readers
def _write(path, text):
    path.write_text(text)
    return path


def _poles_csv(path, df, *, scale=(1.0, 1.0, 1.0), extra=None):
    """Write a poles CSV from an um table, dividing by (dx, dy, dz) for pixels."""
    dx, dy, dz = scale
    out = pd.DataFrame(
        {
            "spindle_id": df["spindle_id"],
            "x1": df["x1_um"] / dx,
            "y1": df["y1_um"] / dy,
            "z1": df["z1_um"] / dz,
            "x2": df["x2_um"] / dx,
            "y2": df["y2_um"] / dy,
            "z2": df["z2_um"] / dz,
        }
    )
    if extra:
        for k, v in extra.items():
            out[k] = v
    out.to_csv(path, index=False, float_format="%.12g")
    return path


def test_px_and_um_poles_agree(tmp_path):
    dz, dy, dx = VOX
    df = _random_spindles(STRAIGHT, np.random.default_rng(0), 12)
    um = read_spindles(_poles_csv(tmp_path / "um.csv", df), units="um")
    px = read_spindles(
        _poles_csv(tmp_path / "px.csv", df, scale=(dx, dy, dz)), units="px", voxel_size_um=VOX
    )
    assert um.attrs["format"] == "poles"
    np.testing.assert_allclose(px.iloc[:, 1:7].to_numpy(), um.iloc[:, 1:7].to_numpy(), rtol=1e-10)
    a = spindle_angles(um, STRAIGHT.axis)[ANG].to_numpy()
    b = spindle_angles(px, STRAIGHT.axis)[ANG].to_numpy()
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_poles_without_id_and_carried_columns(tmp_path):
    f = _write(
        tmp_path / "p.csv", "X1,Y1,Z1,X2,Y2,Z2,genotype,time\n0,0,0,1,0,0,wt,3\n0,0,0,0,1,0,ko,4\n"
    )
    df = read_spindles(f)
    assert list(df["spindle_id"]) == [1, 2]
    assert list(df["genotype"]) == ["wt", "ko"] and list(df["time"]) == [3, 4]
    out = spindle_angles(df, STRAIGHT.axis)
    assert list(out.columns[-2:]) == ["genotype", "time"]


FIJI = (
    " ,Area,Mean,Min,Max,X,Y,Ch,Slice,Frame,Counter,Count\n"
    "1,0.16,120,120,120,{x0},{y0},1,{s0},1,0,1\n"
    "2,0.16,99,99,99,{x1},{y1},1,{s1},1,0,2\n"
    "3,0.16,80,80,80,{x2},{y2},1,{s2},1,1,1\n"
    "4,0.16,81,81,81,{x3},{y3},1,{s3},1,1,2\n"
)


def _fiji_text(pts_um, *, units, sep=","):
    dz, dy, dx = VOX
    vals = {}
    for i, (x, y, z) in enumerate(pts_um):
        vals[f"x{i}"] = x / dx if units == "px" else x
        vals[f"y{i}"] = y / dy if units == "px" else y
        vals[f"s{i}"] = round(z / dz) + 1
    return FIJI.format(**vals).replace(",", sep)


def test_fiji_parses_and_pairs(tmp_path):
    pts = np.array([[10.0, 20.0, 4.0], [13.0, 24.0, 8.0], [50.0, 60.0, 10.0], [50.0, 61.0, 10.0]])
    for units in ("px", "um"):
        f = _write(tmp_path / f"fiji_{units}.csv", _fiji_text(pts, units=units))
        df = read_spindles(f, units=units, voxel_size_um=VOX)
        assert df.attrs["format"] == "fiji"
        assert list(df["spindle_id"]) == [1, 2]
        np.testing.assert_allclose(df[["x1_um", "y1_um", "z1_um"]].to_numpy(), pts[[0, 2]])
        np.testing.assert_allclose(df[["x2_um", "y2_um", "z2_um"]].to_numpy(), pts[[1, 3]])
        assert list(df["Mean"]) == [120, 80]  # carried from the first point
        assert " " not in df.columns and "X" not in df.columns
    tab = _write(tmp_path / "fiji.xls", _fiji_text(pts, units="um", sep="\t"))
    assert len(read_spindles(tab, fmt="fiji", voxel_size_um=VOX)) == 2


def test_fiji_pairs_within_counter(tmp_path):
    text = (
        "X,Y,Slice,Counter\n"
        "0,0,1,0\n"  # counter 0 pole 1
        "100,0,1,1\n"  # counter 1 pole 1
        "5,0,1,0\n"  # counter 0 pole 2
        "100,7,1,1\n"
    )  # counter 1 pole 2
    df = read_spindles(_write(tmp_path / "c.csv", text), voxel_size_um=VOX)
    assert df[["x1_um", "x2_um"]].to_numpy().tolist() == [[0, 5], [100, 100]]
    assert list(df["Counter"]) == [0, 1]


def test_napari_parses_px_and_um(tmp_path):
    dz, dy, dx = VOX
    pts = np.array([[4.0, 20.0, 10.0], [8.0, 24.0, 13.0], [10.0, 60.0, 50.0], [10.0, 61.0, 50.0]])
    um = pd.DataFrame(
        {
            "index": range(4),
            "axis-0": pts[:, 0],
            "axis-1": pts[:, 1],
            "axis-2": pts[:, 2],
            "label": ["a", "a", "b", "b"],
        }
    )
    um.to_csv(tmp_path / "n_um.csv", index=False)
    px = um.copy()
    px["axis-0"] /= dz
    px["axis-1"] /= dy
    px["axis-2"] /= dx
    px.to_csv(tmp_path / "n_px.csv", index=False, float_format="%.12g")
    a = read_spindles(tmp_path / "n_um.csv")
    b = read_spindles(tmp_path / "n_px.csv", units="px", voxel_size_um=VOX)
    assert a.attrs["format"] == "napari" and list(a["spindle_id"]) == [1, 2]
    assert list(a["label"]) == ["a", "b"] and "index" not in a.columns
    np.testing.assert_allclose(a[["x1_um", "y1_um", "z1_um"]].to_numpy(), pts[[0, 2]][:, ::-1])
    np.testing.assert_allclose(a.iloc[:, 1:7].to_numpy(), b.iloc[:, 1:7].to_numpy(), rtol=1e-10)


def test_napari_4d_leading_axis_is_the_frame(tmp_path):
    # a 4-D points layer of a time-lapse: axis-0 = t (frames), then z, y, x
    f = _write(tmp_path / "n4.csv", "index,axis-0,axis-1,axis-2,axis-3\n0,7,1,2,3\n1,7,1,2,9\n")
    df = read_spindles(f)
    assert df[["x1_um", "y1_um", "z1_um", "x2_um"]].to_numpy().tolist() == [[3, 2, 1, 9]]
    assert list(df["frame"]) == [7] and "axis-0" not in df


BAD = [
    (
        "coincident.csv",
        "spindle_id,x1,y1,z1,x2,y2,z2\n1,0,0,0,1,1,1\n2,5,5,5,5,5,5\n",
        {},
        r"spindle 2 \(data row 2\) has coincident poles",
    ),
    (
        "missing.csv",
        "x1,y1,z1,x2,y2,z2\n0,0,0,1,1,1\n1,1,1,2,2,2\n0,0,0,1,1,\n",
        {},
        r"data row 3 has no value in column 'z2'",
    ),
    (
        "text.csv",
        "x1,y1,z1,x2,y2,z2\n0,0,0,1,abc,1\n",
        {},
        r"data row 1, column 'y2': 'abc' is not a number",
    ),
    (
        "unknown.csv",
        "a,b,c\n1,2,3\n",
        {},
        r"unknown spindle file layout, columns found: 'a', 'b', 'c'; accepted layouts",
    ),
    (
        "odd.csv",
        " ,X,Y,Slice\n1,0,0,1\n2,1,1,1\n3,2,2,2\n",
        {"voxel_size_um": VOX},
        r"has 3 points, an odd count",
    ),
    (
        "oddcounter.csv",
        "X,Y,Slice,Counter\n0,0,1,0\n1,1,1,0\n2,2,2,1\n",
        {"voxel_size_um": VOX},
        r"counter '1' has 1 points, an odd count",
    ),
    (
        "fijicoinc.csv",
        "X,Y,Slice\n0,0,1\n4,4,3\n2,2,2\n2,2,2\n",
        {"voxel_size_um": VOX},
        r"spindle 2 \(points on data rows 3 and 4\) has coincident poles",
    ),
    ("slice0.csv", "X,Y,Slice\n0,0,0\n4,4,3\n", {"voxel_size_um": VOX}, r"data row 1.*below 1"),
    ("empty.csv", "", {}, r"spindle file is empty"),
    ("header.csv", "x1,y1,z1,x2,y2,z2\n", {}, r"has a header but no spindle rows"),
    ("nocol.csv", "x1,y1,z1,x2,y2\n0,0,0,1,1\n", {"fmt": "poles"}, r"needs column\(s\) 'z2'"),
]


@pytest.mark.parametrize("name,text,kw,match", BAD, ids=[b[0] for b in BAD])
def test_bad_spindle_files(tmp_path, name, text, kw, match):
    f = _write(tmp_path / name, text)
    with pytest.raises(SpindleFileError, match=match) as info:
        read_spindles(f, **kw)
    assert name in str(info.value)


def test_not_a_csv(tmp_path):
    f = tmp_path / "stack.tif"
    f.write_bytes(b"II*\x00" + bytes(range(256)) * 4)
    with pytest.raises(SpindleFileError, match="is not a CSV text file"):
        read_spindles(f)
    g = _write(tmp_path / "words.txt", "just some words\nand more\n")
    with pytest.raises(SpindleFileError, match="is not a CSV file"):
        read_spindles(g)
    with pytest.raises(SpindleFileError, match="does not exist"):
        read_spindles(tmp_path / "nope.csv")


def test_parameter_errors(tmp_path):
    f = _write(tmp_path / "p.csv", "x1,y1,z1,x2,y2,z2\n0,0,0,1,1,1\n")
    with pytest.raises(ParameterError, match="needs voxel_size_um"):
        read_spindles(f, units="px")
    with pytest.raises(ParameterError, match="Pick one of"):
        read_spindles(f, fmt="excel")
    with pytest.raises(ParameterError, match="units"):
        read_spindles(f, units="mm")


# ----------------------------------------------------------------------------- process folder + CLI
ZS = 60


def _process_dir(tmp_path, *, contours=True):
    """Folder with an oblique straight tube: lumen radius 10 um, outer radius 20 um."""
    d = tmp_path / "proc"
    d.mkdir()
    STRAIGHT.axis.to_frame().to_csv(d / "axis.csv", index=False)
    geo = {
        "voxel_size_um": list(VOX),
        "stack_shape": [ZS, 300, 300],
        "version": "test",
        "input": "synthetic",
    }
    (d / "geometry.json").write_text(json.dumps(geo))
    if contours:
        t = STRAIGHT.T
        upar = _unit([t[0], t[1]])
        uperp = np.array([-upar[1], upar[0]])
        th = np.linspace(0, 2 * np.pi, 96, endpoint=False)
        rows = []
        for k in range(ZS):
            z = k * VOX[0]
            centre = STRAIGHT.C[:2] + (z - STRAIGHT.C[2]) / t[2] * t[:2]
            for loop_id, (kind, rad) in enumerate([("basal", 20.0), ("apical", 10.0)]):
                xy = (
                    centre
                    + rad * np.cos(th)[:, None] * uperp
                    + rad / abs(t[2]) * np.sin(th)[:, None] * upar
                )
                for i, (x, y) in enumerate(xy):
                    rows.append((k, z, loop_id, kind, i, x, y))
        pd.DataFrame(
            rows, columns=["z_index", "z_um", "loop_id", "kind", "point_index", "x_um", "y_um"]
        ).to_csv(d / "contours.csv", index=False)
    return d


def _cli_spindles(tmp_path):
    """Spindles in the lumen (d=5), the wall (d=15) and outside (d=30): known angles."""
    rows = []
    for i, (d, alpha, tilt) in enumerate(
        [(5.0, 10.0, 0.0), (15.0, 80.0, 20.0), (30.0, 45.0, 60.0), (15.0, 30.0, 5.0)]
    ):
        p1, p2 = _place(STRAIGHT, 0.3 + 0.1 * i, 0.7 * i, d, alpha, tilt, 8.0)
        rows.append((i + 1, *p1, *p2, ["wt", "ko", "wt", "ko"][i]))
    df = pd.DataFrame(rows, columns=["spindle_id", "x1", "y1", "z1", "x2", "y2", "z2", "genotype"])
    f = tmp_path / "spindles.csv"
    df.to_csv(f, index=False, float_format="%.12g")
    return f


def test_read_process_dir(tmp_path):
    d = _process_dir(tmp_path)
    axis, geo, cont = read_process_dir(d)
    np.testing.assert_allclose(axis.points_um, STRAIGHT.axis.points_um)
    assert geo["voxel_size_um"] == list(VOX) and len(cont) == ZS * 2 * 96
    (d / "geometry.json").write_text(json.dumps({"voxel_size_um": [1, 0, 1]}))
    with pytest.raises(AirwayImgError, match="voxel_size_um"):
        read_process_dir(d)
    (d / "axis.csv").unlink()
    with pytest.raises(AirwayImgError, match="has no axis.csv"):
        read_process_dir(d)


def test_outside_wall_from_contours(tmp_path):
    d = _process_dir(tmp_path)
    axis, _geo, cont = read_process_dir(d)
    df = read_spindles(_cli_spindles(tmp_path))
    out = spindle_angles(df, axis, contours=cont, z_step_um=VOX[0])
    assert out["outside_wall"].tolist() == [True, False, True, False]
    # z step inferred from contours gives the same answer
    assert spindle_angles(df, axis, contours=cont)["outside_wall"].tolist() == [
        True,
        False,
        True,
        False,
    ]
    assert spindle_angles(df, axis)["outside_wall"].isna().all()


def test_cli_angles_writes_outputs(tmp_path, capsys):
    d = _process_dir(tmp_path)
    f = _cli_spindles(tmp_path)
    assert main(["angles", str(d), str(f), "--plot", str(tmp_path / "rose.png")]) == 0
    printed = capsys.readouterr().out
    assert "angle_to_axis_deg" in printed and "Kolmogorov-Smirnov" in printed
    out = pd.read_csv(d / "angles.csv")
    assert list(out.columns) == ANGLE_COLUMNS + ["genotype"]
    want = [_truth(a, t) for a, t in [(10, 0), (80, 20), (45, 60), (30, 5)]]
    np.testing.assert_allclose(out[ANG].to_numpy(), np.array(want), atol=1e-6)  # %.10g
    assert out["outside_wall"].tolist() == [True, False, True, False]
    np.testing.assert_allclose(out["distance_to_axis_um"], [5, 15, 30, 15], atol=1e-4)
    summ = json.loads((d / "angles_summary.json").read_text())
    assert summ["n_spindles"] == 4 and summ["format"] == "poles"
    assert set(summ["angles"]) == set(ANG)
    assert 0 <= summ["angles"]["tilt_deg"]["p_value"] <= 1
    from matplotlib.image import imread

    img = imread(tmp_path / "rose.png")
    assert img.shape[0] > 100 and img.shape[1] > 300
    assert img[..., :3].std() > 0.05
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 20


def test_cli_output_option_and_quiet(tmp_path, capsys):
    d = _process_dir(tmp_path, contours=False)
    f = _cli_spindles(tmp_path)
    o = tmp_path / "res" / "mine.csv"
    assert main(["angles", str(d), str(f), "-o", str(o), "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert o.exists() and (o.parent / "mine_summary.json").exists()
    assert pd.read_csv(o)["outside_wall"].isna().all()


def test_cli_px_units(tmp_path):
    d = _process_dir(tmp_path, contours=False)
    um = read_spindles(_cli_spindles(tmp_path))
    dz, dy, dx = VOX
    px = _poles_csv(tmp_path / "px.csv", um, scale=(dx, dy, dz))
    assert (
        main(["angles", str(d), str(px), "--units", "px", "-o", str(tmp_path / "a.csv"), "--quiet"])
        == 0
    )
    want = spindle_angles(um, STRAIGHT.axis)[ANG].to_numpy()
    np.testing.assert_allclose(pd.read_csv(tmp_path / "a.csv")[ANG].to_numpy(), want, atol=1e-5)


@pytest.mark.parametrize("name,text,kw,match", BAD[:8], ids=[b[0] for b in BAD[:8]])
def test_cli_bad_input_nonzero_and_no_outputs(tmp_path, capsys, name, text, kw, match):
    d = _process_dir(tmp_path, contours=False)
    f = _write(tmp_path / name, text)
    png = tmp_path / "rose.png"
    assert main(["angles", str(d), str(f), "--plot", str(png)]) != 0
    err = capsys.readouterr().err
    assert name in err and err.count("\n") == 1
    assert not (d / "angles.csv").exists() and not (d / "angles_summary.json").exists()
    assert not png.exists()
    leftovers = [p.name for p in list(d.iterdir()) + list(tmp_path.iterdir()) if ".tmp" in p.name]
    assert leftovers == []


def test_cli_missing_process_files(tmp_path, capsys):
    d = _process_dir(tmp_path)
    (d / "axis.csv").unlink()
    assert main(["angles", str(d), str(_cli_spindles(tmp_path))]) == 2
    assert "axis.csv" in capsys.readouterr().err
    assert not (d / "angles.csv").exists()


def test_cli_refuses_to_overwrite_input(tmp_path):
    d = _process_dir(tmp_path, contours=False)
    f = _cli_spindles(tmp_path)
    before = f.read_text()
    assert main(["angles", str(d), str(f), "-o", str(f)]) == 2
    assert f.read_text() == before


def test_histogram_figure_has_three_panels():
    df = spindle_angles(_random_spindles(ARC, np.random.default_rng(4), 30), ARC.axis)
    fig = angle_histogram_figure(df, title="test")
    assert len(fig.axes) == 3
    assert all(len(ax.lines) == 1 for ax in fig.axes)  # the null density
    with pytest.raises(ParameterError):
        angle_histogram_figure(df, bin_width_deg=0)


def test_fiji_unnamed_index_and_semicolons(tmp_path):
    f = _write(tmp_path / "f.csv", ",X,Y,Slice\n1,0,0,1\n2,3,4,1\n")
    df = read_spindles(f, voxel_size_um=VOX)
    assert list(df.columns) == ["spindle_id", *[f"{a}{i}_um" for i in (1, 2) for a in "xyz"]]
    g = _write(tmp_path / "g.csv", "x1;y1;z1;x2;y2;z2;note\n0;0;0;1;1;1;a\n")
    assert read_spindles(g)["note"].tolist() == ["a"]


def test_cli_summary_json_is_strict(tmp_path):
    """A purely radial spindle has no in-plane angle: its statistics are null, not NaN."""
    d = _process_dir(tmp_path, contours=False)
    p1, p2 = _place(STRAIGHT, 0.4, 1.0, 15.0, 0.0, 90.0, 6.0)
    f = tmp_path / "radial.csv"
    pd.DataFrame([[*p1, *p2]], columns=["x1", "y1", "z1", "x2", "y2", "z2"]).to_csv(f, index=False)
    assert main(["angles", str(d), str(f), "--quiet"]) == 0
    text = (d / "angles_summary.json").read_text()
    assert "NaN" not in text
    summ = json.loads(text)
    assert summ["angles"]["in_plane_angle_deg"]["n"] == 0
    assert summ["angles"]["in_plane_angle_deg"]["p_value"] is None


def test_no_spindles_gives_empty_frame_with_columns():
    empty = _table(np.zeros((0, 3)), np.zeros((0, 3)))
    out = spindle_angles(empty, STRAIGHT.axis)
    assert list(out.columns) == ANGLE_COLUMNS and len(out) == 0
    assert out["angle_to_axis_deg"].dtype == float
    s = angle_summary(out)
    assert s["n_spindles"] == 0 and np.isnan(s["angles"]["tilt_deg"]["p_value"])
