"""Accuracy and speed of airwayimg.spindles on analytic axes.

Run: ``python benchmarks/bench_spindles.py``. Prints
1. angle errors on a circular-arc axis (R = 150 um, stations 2 um apart) for the
   library (polyline foot refined on the Hermite curve) and, for comparison, the
   simpler "nearest station, its tangent" rule;
2. time for 10 000 spindles on a 200-station axis;
3. the rejection rate at 0.05 of the three KS null tests for isotropic spindles.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from airwayimg.reconstruct.types import Axis
from airwayimg.spindles import angle_summary, spindle_angles

ANG = ["angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg"]


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def arc_axis(R=150.0, phi_max=2.0, step_um=2.0):
    normal = _unit([0.3, -0.4, 1.0])
    e1 = _unit(np.cross(normal, [1.0, 0.0, 0.0]))
    e2 = np.cross(normal, e1)
    phi = np.linspace(0.0, phi_max, round(phi_max * R / step_um) + 1)
    pts = R * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    tan = -np.sin(phi)[:, None] * e1 + np.cos(phi)[:, None] * e2
    k = len(phi)
    ax = Axis(
        points_um=pts,
        tangents=tan,
        n_points=np.ones(k, int),
        lumen_radius_um=np.full(k, 10.0),
        outer_radius_um=np.full(k, 20.0),
        apical_circumference_um=np.full(k, np.nan),
        basal_circumference_um=np.full(k, np.nan),
    )
    return ax, (R, e1, e2, phi_max)


def arc_spindles(geom, n, rng, *, isotropic=False):
    R, e1, e2, phi_max = geom
    phi = rng.uniform(0.05, phi_max - 0.05, n)
    c = R * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    t = -np.sin(phi)[:, None] * e1 + np.cos(phi)[:, None] * e2
    nn = -c / R
    b0 = np.cross(t, nn)
    beta = rng.uniform(0, 2 * np.pi, n)
    r = np.cos(beta)[:, None] * nn + np.sin(beta)[:, None] * b0
    b = np.cross(t, r)
    d = rng.uniform(3.0, 40.0, n)
    alpha = np.radians(rng.uniform(-180, 180, n))
    tau = np.radians(rng.uniform(-85, 85, n))
    if isotropic:
        v = _unit(rng.normal(size=(n, 3)))
    else:
        v = (
            np.cos(tau)[:, None] * (np.cos(alpha)[:, None] * t + np.sin(alpha)[:, None] * b)
            + np.sin(tau)[:, None] * r
        )
    v = v * rng.uniform(2.0, 15.0, n)[:, None]
    m = c + d[:, None] * r
    truth = np.column_stack(
        [
            np.degrees(np.arccos(np.abs(np.cos(tau) * np.cos(alpha)))),
            np.degrees(np.arctan2(np.abs(np.sin(alpha)), np.abs(np.cos(alpha)))),
            np.degrees(np.abs(tau)),
        ]
    )
    df = pd.DataFrame(
        np.column_stack([m - v / 2, m + v / 2]),
        columns=["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"],
    )
    df.insert(0, "spindle_id", np.arange(1, n + 1))
    return df, truth


def nearest_station_angles(df, axis):
    """The simple rule: nearest station in 3-D and its tangent (for comparison only)."""
    p1 = df[["x1_um", "y1_um", "z1_um"]].to_numpy()
    p2 = df[["x2_um", "y2_um", "z2_um"]].to_numpy()
    m, v = (p1 + p2) / 2, _unit(p2 - p1)
    k = np.argmin(((m[:, None] - axis.points_um[None]) ** 2).sum(-1), axis=1)
    t = _unit(axis.tangents[k])
    d = m - axis.points_um[k]
    r = _unit(d - (d * t).sum(1)[:, None] * t)
    b = np.cross(t, r)
    a, c, e = (np.abs((v * x).sum(1)) for x in (t, r, b))
    return np.column_stack(
        [
            np.degrees(np.arctan2(np.hypot(c, e), a)),
            np.degrees(np.arctan2(e, a)),
            np.degrees(np.arctan2(c, np.hypot(a, e))),
        ]
    )


def main():
    rng = np.random.default_rng(0)
    axis, geom = arc_axis()
    df, truth = arc_spindles(geom, 5000, rng)
    got = spindle_angles(df, axis)[ANG].to_numpy()
    simple = nearest_station_angles(df, axis)
    print("1. arc axis R=150 um, stations 2 um apart, 5000 spindles, tilt |tau| <= 85 deg")
    print(
        f"   {'angle':<20}{'library max':>14}{'library mean':>14}{'nearest-station max':>22}"
        f"{'mean':>10}"
    )
    for j, name in enumerate(ANG):
        e1, e2 = np.abs(got[:, j] - truth[:, j]), np.abs(simple[:, j] - truth[:, j])
        print(
            f"   {name:<20}{e1.max():>14.2e}{e1.mean():>14.2e}{e2.max():>22.3f}{e2.mean():>10.3f}"
        )

    big_axis, big_geom = arc_axis(R=300.0, phi_max=1.3, step_um=2.0)
    df10k, _ = arc_spindles(big_geom, 10_000, rng)
    t0 = time.perf_counter()
    spindle_angles(df10k, big_axis)
    dt = time.perf_counter() - t0
    print(f"2. 10 000 spindles on a {len(big_axis.points_um)}-station axis: {dt * 1e3:.0f} ms")

    reps, n = 1000, 50
    p = np.empty((reps, 3))
    for i in range(reps):
        d_iso, _ = arc_spindles(geom, n, rng, isotropic=True)
        s = angle_summary(spindle_angles(d_iso, axis))
        p[i] = [s["angles"][c]["p_value"] for c in ANG]
    rates = (p < 0.05).mean(0)
    print(
        f"3. isotropic spindles, {reps} x {n}: KS rejection rate at 0.05 = "
        + ", ".join(f"{c} {r:.3f}" for c, r in zip(ANG, rates, strict=True))
        + f" (binomial sd {np.sqrt(0.05 * 0.95 / reps):.3f})"
    )

    print("4. spindles of airwayimg.synthetic.make_spindles on the truth axis (cross-check of the")
    print("   two implementations of the definitions in docs/method.md)")
    from airwayimg.synthetic import make_spindles, make_synthetic_stack

    for geo in ("banana", "tilted", "straight"):
        stack = make_synthetic_stack(
            geo,
            shape=(40, 256, 256),
            voxel_size_um=(2.0, 0.8, 0.8),
            lumen_radius_um=10,
            wall_thickness_um=8,
            noise=0.0,
        )
        poles, truth = make_spindles(stack, n=200, seed=1)
        frame = stack.axis_frame()
        frame["n_points"] = 1
        sp = poles.rename(columns={c: c + "_um" for c in ["x1", "y1", "z1", "x2", "y2", "z2"]})
        got = spindle_angles(sp, Axis.from_frame(frame))
        err = np.abs(got[ANG].to_numpy() - truth[ANG].to_numpy()).max(0)
        print(f"   {geo:<9} max |error| (deg): " + ", ".join(f"{e:.1e}" for e in err))


if __name__ == "__main__":
    main()
