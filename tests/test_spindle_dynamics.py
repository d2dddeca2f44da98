"""Spindle tracks over a time-lapse: rotation, speed, class, the summary, the kymograph's
landmark; checked against tracks built here with known rotations (no reconstruction)."""

import numpy as np
import pandas as pd
import pytest

from airwayimg.errors import ParameterError
from airwayimg.spindles.dynamics import (
    DYNAMICS_COLUMNS,
    ROTATION_THRESHOLD_DEG,
    dynamics_summary,
    dynamics_summary_frame,
    link_tracks,
    spindle_dynamics,
)
from airwayimg.timelapse.measures import kymograph_arclength

POLES = ["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"]


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotate(v, k, angle_rad):
    """Rodrigues: v rotated about the unit axis k (perpendicular or not) by angle."""
    k = _unit(k)
    return (v * np.cos(angle_rad) + np.cross(k, v) * np.sin(angle_rad)
            + k * np.dot(k, v) * (1 - np.cos(angle_rad)))


def _perpendicular(v, rng):
    w = np.cross(v, _unit(rng.normal(size=3)))
    return _unit(w)


def _tracks(rng, true_rotation_deg, *, noise_deg=2.0, n_obs=(2, 8), swap_poles=True,
            consecutive=False):
    """One track per true rotation: a random first direction turned about a random
    perpendicular axis, by the true rotation spread evenly over the track's frames;
    every observed direction carries ``noise_deg`` of noise in each of its two
    transverse components; poles swapped at random (a spindle's poles are not told apart).
    """
    rows = []
    for sid, rot in enumerate(np.radians(true_rotation_deg), start=1):
        v0 = _unit(rng.normal(size=3))
        k = _perpendicular(v0, rng)
        n = int(rng.integers(n_obs[0], n_obs[1] + 1))
        first = int(rng.integers(0, 5))
        frames = first + (np.arange(n) if consecutive
                          else np.sort(rng.choice(np.arange(12), size=n, replace=False)))
        frac = (frames - frames[0]) / max(frames[-1] - frames[0], 1)
        mid = rng.uniform(20, 200, size=3)
        for f, a in zip(frames, frac * rot, strict=True):
            v = _rotate(v0, k, a)
            e1 = _perpendicular(v, rng)
            e2 = np.cross(v, e1)
            v = _unit(v + np.radians(noise_deg) * (rng.normal() * e1 + rng.normal() * e2))
            if swap_poles and rng.random() < 0.5:
                v = -v
            half = 0.5 * rng.uniform(6, 12) * v
            rows.append((sid, int(f), *(mid - half), *(mid + half)))
    return pd.DataFrame(rows, columns=["spindle_id", "frame", *POLES])


def _no_angles(table):
    return pd.DataFrame({c: np.zeros(len(table))
                         for c in ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")})


def test_analytic_rotation_speed_and_columns():
    """A track turning 0, 30, 50 then back to 20 degrees about z, seen in frames 1, 2, 4, 7
    with poles swapped in frame 4: total 20, largest 50, speed (30+20+30)/(6 x 2.5)."""
    deg = np.radians([0.0, 30.0, 50.0, 20.0])
    sign = np.array([1, 1, -1, 1])
    sp = pd.DataFrame({
        "spindle_id": ["a"] * 4 + ["b"] * 2, "frame": [4, 1, 7, 2, 3, 0],
        "x1_um": 0.0, "y1_um": 0.0, "z1_um": 0.0,
        "x2_um": [*(sign * np.cos(deg))[[2, 0, 3, 1]], 0.0, 0.0],
        "y2_um": [*(sign * np.sin(deg))[[2, 0, 3, 1]], 0.0, 0.0],
        "z2_um": [0.0] * 4 + [1.0, 1.0]})
    ang = pd.DataFrame({"angle_to_axis_deg": np.arange(6.0), "in_plane_angle_deg":
                        10 + np.arange(6.0), "tilt_deg": 20 + np.arange(6.0)})
    d = spindle_dynamics(sp, ang, frame_interval_min=2.5)
    assert list(d.columns) == DYNAMICS_COLUMNS
    a = d.set_index("spindle_id").loc["a"]
    assert (a.n_observations, a.first_frame, a.last_frame) == (4, 1, 7)
    assert (a.first_time_min, a.last_time_min) == (2.5, 17.5)
    assert a.total_rotation_deg == pytest.approx(20.0)
    assert a.max_rotation_deg == pytest.approx(50.0)
    assert a.mean_angular_speed_deg_per_min == pytest.approx(80.0 / 15.0)
    # the angles of the first (frame 1: row 1) and last (frame 7: row 2) observations
    assert (a.angle_to_axis_first_deg, a.angle_to_axis_last_deg) == (1.0, 2.0)
    assert (a.in_plane_angle_first_deg, a.in_plane_angle_last_deg) == (11.0, 12.0)
    assert (a.tilt_first_deg, a.tilt_last_deg) == (21.0, 22.0)
    assert a["class"] == "rotating"
    b = d.set_index("spindle_id").loc["b"]
    assert b.total_rotation_deg == 0.0 and b["class"] == "fixed"
    # the threshold decides: 20 degrees is fixed at 25, rotating at 15
    assert spindle_dynamics(sp, ang, rotation_threshold_deg=25)["class"].tolist() == [
        "fixed", "fixed"]
    none = spindle_dynamics(sp, ang)  # no frame interval: no times, no speed
    assert none[["first_time_min", "mean_angular_speed_deg_per_min"]].isna().all().all()
    with pytest.raises(ParameterError, match="twice in frame 7"):
        spindle_dynamics(sp.assign(frame=[4, 1, 7, 7, 3, 0]), ang)
    for bad in (-1, 91):
        with pytest.raises(ParameterError):
            spindle_dynamics(sp, ang, rotation_threshold_deg=bad)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_classification_with_2_deg_noise(seed):
    """At the default threshold, >= 95 % right on tracks turning <= 5 degrees (fixed) or
    >= 30 degrees (rotating) with 2 degrees of noise, for every seed."""
    rng = np.random.default_rng(seed)
    true_fixed = rng.uniform(0, 5, 300)
    true_rotating = rng.uniform(30, 90, 300)
    table = _tracks(rng, np.concatenate([true_fixed, true_rotating]))
    d = spindle_dynamics(table, _no_angles(table), rotation_threshold_deg=ROTATION_THRESHOLD_DEG)
    truth = np.array(["fixed"] * 300 + ["rotating"] * 300)
    right = d["class"].to_numpy() == truth
    assert right[:300].mean() >= 0.95 and right[300:].mean() >= 0.95
    # the measured total rotation follows the truth (noise of ~2.8 deg on the difference)
    err = d["total_rotation_deg"].to_numpy() - np.concatenate([true_fixed, true_rotating])
    assert np.median(np.abs(err[300:])) < 3.0
    # with no noise the total rotation is the truth
    clean = _tracks(np.random.default_rng(seed), true_rotating[:50], noise_deg=0.0)
    d0 = spindle_dynamics(clean, _no_angles(clean))
    np.testing.assert_allclose(d0["total_rotation_deg"], true_rotating[:50], atol=1e-6)
    np.testing.assert_allclose(d0["max_rotation_deg"], true_rotating[:50], atol=1e-6)


def test_summary_tests_against_random_orientation():
    """Rotating spindles that end along the axis reject random orientation; fixed
    spindles with isotropic directions do not (in most of 20 seeds); counts and fractions."""
    rejected = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        n = 60
        iso = _unit(rng.normal(size=(n, 3)))  # the axis is z
        aligned_deg = np.abs(rng.normal(0, 8, n))  # rotating: end near the axis
        dyn = pd.DataFrame({
            "class": ["fixed"] * n + ["rotating"] * n + ["unclassified"] * 5,
            "angle_to_axis_last_deg": np.concatenate(
                [np.degrees(np.arccos(np.abs(iso[:, 2]))), aligned_deg, np.full(5, 45.0)]),
            "in_plane_angle_last_deg": np.concatenate(
                [rng.uniform(0, 90, n), aligned_deg, np.full(5, 45.0)]),
            "tilt_last_deg": np.concatenate(
                [np.degrees(np.arcsin(np.abs(rng.uniform(-1, 1, n)))), rng.uniform(0, 5, n),
                 np.zeros(5)]),
        })
        s = dynamics_summary(dyn, rotation_threshold_deg=17.5)
        assert s["n_spindles"] == 2 * n + 5 and s["n_classified"] == 2 * n
        assert s["classes"]["fixed"]["fraction"] == pytest.approx(n / (2 * n + 5))
        assert s["fixed_fraction"] == pytest.approx(0.5)
        rot = s["classes"]["rotating"]["angles"]["angles"]["angle_to_axis_deg"]
        assert rot["p_value"] < 1e-6
        fixed = s["classes"]["fixed"]["angles"]["angles"]["angle_to_axis_deg"]
        rejected += fixed["p_value"] < 0.05
        table = dynamics_summary_frame(s)
        assert table["class"].tolist() == ["fixed", "rotating", "unclassified"]
        assert table.loc[1, "axis_ks_p"] == rot["p_value"]
    assert rejected <= 4  # about 1 in 20 expected at the 5 % level


def test_link_tracks_recovers_tracks_under_drift():
    """Observations without ids, shuffled within each frame, drifting 3 um per frame in x
    (more than half the spacing would allow without the drift correction): tracks found."""
    rng = np.random.default_rng(3)
    table = _tracks(rng, rng.uniform(0, 60, 30), n_obs=(2, 6), consecutive=True)
    drift = {f: np.array([3.0 * f, -1.0 * f, 0.5 * f]) for f in range(20)}
    moved = table.copy()
    shift = np.array([drift[f] for f in table["frame"]])
    moved[["x1_um", "y1_um", "z1_um"]] += shift
    moved[["x2_um", "y2_um", "z2_um"]] += shift
    moved = moved.sample(frac=1.0, random_state=0).sort_values("frame", kind="stable")
    linked = link_tracks(moved.drop(columns="spindle_id"), drift)
    pairs = set(zip(moved["spindle_id"], linked["spindle_id"], strict=True))
    assert len(pairs) == 30 == linked["spindle_id"].nunique()
    # without the drift correction the same table is not linked right
    wrong = link_tracks(moved.drop(columns="spindle_id"), None, max_distance_um=2.0)
    assert wrong["spindle_id"].nunique() > 30


def test_kymograph_landmark_is_the_closed_tip():
    """A tube growing at its closed tip (x = 10 - 2t, the other end leaving the stack at
    x = 100), stations in either order: s = 0 at the tip in every frame, growing away."""
    axes, ends = [], []
    for t in range(3):
        tip = 10.0 - 2.0 * t
        x = np.linspace(tip, 100.0, 46)
        pts = np.column_stack([x, np.full_like(x, 30.0), np.full_like(x, 12.0)])
        if t == 1:
            pts, e = pts[::-1], ("face", "tip")
        else:
            e = ("tip", "face")
        axes.append(pts)
        ends.append(e)
    s, landmark = kymograph_arclength(axes, ends)
    assert landmark["kind"] == "closed bud tip" and landmark["frame0_end"] == "first"
    for pts, si in zip(axes, s, strict=True):
        np.testing.assert_allclose(si, pts[:, 0] - pts[:, 0].min(), atol=1e-9)
    # the tip leaves the field of view in frame 2: s = 0 stays where frame 0's tip was
    ends[2] = ("face", "face")
    s, _ = kymograph_arclength(axes, ends)
    np.testing.assert_allclose(s[2], axes[2][:, 0] - 10.0, atol=1e-9)
