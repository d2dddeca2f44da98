"""Spindle tracks over a time-lapse: rotation, angular speed, fixed or rotating.

The rows of one ``spindle_id`` over frames are its track. For the unit spindle
directions ``v_i`` of its observations (pole 2 - pole 1, in order of frame):

- ``total_rotation_deg`` = the axial angle between the first and the last direction,
  ``arccos(|v_first . v_last|)`` in [0, 90] (axial: the poles are not told apart);
- ``max_rotation_deg`` = the largest axial angle between the first direction and any
  later one;
- ``mean_angular_speed_deg_per_min`` = the sum of the axial angles between consecutive
  observations over the time from the first to the last (NaN without a frame interval);
- ``class``: ``rotating`` when ``total_rotation_deg`` exceeds the rotation threshold,
  else ``fixed``; a track with one observation is ``unclassified``.

Directions are taken in each frame's own image coordinates: the drift between frames is
a translation, which leaves directions as they are.

The default threshold, :data:`ROTATION_THRESHOLD_DEG` = 17.5 degrees, is ours (the method
text gives none): halfway between the largest turn we call fixed (5 degrees) and the
smallest we call rotating (30 degrees). With a measurement noise of 2 degrees per
component on every observed direction, the observed total rotation of a fixed spindle
exceeds it, or that of a rotating one falls below it, in fewer than 1 in 10 000 tracks
(simulated, 200 000 of each); it stays >= 99 % correct up to 3.5 degrees of noise
(``benchmarks/bench_timelapse.py`` measures it on synthetic series).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .._geometry import unit_vectors
from .._validate import check_range
from ..errors import ParameterError
from .geometry import ANGLE_NAMES
from .reading import POLE_COLUMNS_UM
from .statistics import angle_summary

__all__ = [
    "LINK_DISTANCE_UM",
    "DYNAMICS_COLUMNS",
    "ROTATION_THRESHOLD_DEG",
    "SPINDLE_CLASSES",
    "dynamics_summary",
    "dynamics_summary_frame",
    "link_tracks",
    "spindle_dynamics",
]

#: Largest distance (um) between a spindle's midpoints in consecutive frames, in the
#: tissue frame, for :func:`link_tracks` to join them (ours: well below the spacing of
#: dividing cells, well above a frame's drift residual and growth).
LINK_DISTANCE_UM = 5.0

#: Our default rotation threshold, degrees (see the module notes for why).
ROTATION_THRESHOLD_DEG = 17.5

#: The classes of a track.
SPINDLE_CLASSES = ("fixed", "rotating", "unclassified")

#: Columns of ``spindle_dynamics.csv``.
DYNAMICS_COLUMNS = [
    "spindle_id",
    "n_observations",
    "first_frame",
    "last_frame",
    "first_time_min",
    "last_time_min",
    "angle_to_axis_first_deg",
    "angle_to_axis_last_deg",
    "in_plane_angle_first_deg",
    "in_plane_angle_last_deg",
    "tilt_first_deg",
    "tilt_last_deg",
    "total_rotation_deg",
    "max_rotation_deg",
    "mean_angular_speed_deg_per_min",
    "class",
]


def _axial_deg(a, b) -> np.ndarray:
    """Axial angle (0-90 degrees) between rows of unit vectors a and b."""
    c = np.abs(np.einsum("ij,ij->i", a, b))
    s = np.linalg.norm(np.cross(a, b), axis=1)
    return np.degrees(np.arctan2(s, c))


def spindle_dynamics(spindles, angles, *, rotation_threshold_deg=ROTATION_THRESHOLD_DEG,
                     frame_interval_min=None) -> pd.DataFrame:
    """One row per spindle track: first and last observation, rotation, speed, class.

    Parameters
    ----------
    spindles : DataFrame
        The spindle table (:func:`~.reading.read_spindles`): ``spindle_id``, ``frame``
        and the pole columns, one row per observation.
    angles : DataFrame
        :func:`~.geometry.spindle_angles` of the same rows in the same order (each
        against the axis of its own frame).
    rotation_threshold_deg : float
        A track turning more than this between its first and last observation is
        ``rotating`` (0-90; default :data:`ROTATION_THRESHOLD_DEG`, ours).
    frame_interval_min : float, optional
        Minutes between frames (None: times and speeds are NaN).

    Returns
    -------
    DataFrame
        :data:`DYNAMICS_COLUMNS`, ordered by ``spindle_id`` as first seen.

    Raises
    ------
    ParameterError
        Missing columns, tables of different lengths, a bad threshold, or a spindle
        seen twice in one frame.

    Examples
    --------
    A spindle turning 40 degrees in the xy-plane over three frames, one that keeps its
    direction, and one seen once:

    >>> a = np.radians([0.0, 20.0, 40.0])
    >>> sp = pd.DataFrame({"spindle_id": [1, 1, 1, 2, 2, 3], "frame": [0, 1, 2, 0, 2, 1],
    ...     "x1_um": 0.0, "y1_um": 0.0, "z1_um": 0.0,
    ...     "x2_um": [*np.cos(a), 1.0, 1.0, 1.0], "y2_um": [*np.sin(a), 0.0, 0.0, 0.0],
    ...     "z2_um": 0.0})
    >>> ang = pd.DataFrame({n: np.zeros(6) for n in ("angle_to_axis_deg",
    ...                     "in_plane_angle_deg", "tilt_deg")})
    >>> d = spindle_dynamics(sp, ang, frame_interval_min=5.0)
    >>> d[["spindle_id", "total_rotation_deg", "class"]].round(6).values.tolist()
    [[1, 40.0, 'rotating'], [2, 0.0, 'fixed'], [3, 0.0, 'unclassified']]
    >>> float(d.loc[0, "mean_angular_speed_deg_per_min"])
    4.0
    """
    check_range("spindle_dynamics", "rotation_threshold_deg", rotation_threshold_deg, 0.0, 90.0)
    need = ["spindle_id", "frame", *POLE_COLUMNS_UM]
    missing = [c for c in need if c not in spindles.columns]
    if missing:
        raise ParameterError(f"spindle_dynamics: spindles lacks column(s) {', '.join(missing)}")
    missing = [c for c in ANGLE_NAMES if c not in angles.columns]
    if missing:
        raise ParameterError(f"spindle_dynamics: angles lacks column(s) {', '.join(missing)}")
    if len(spindles) != len(angles):
        raise ParameterError(
            f"spindle_dynamics: {len(spindles)} spindle rows but {len(angles)} angle rows"
        )
    ids = spindles["spindle_id"].to_numpy()
    frames = spindles["frame"].to_numpy(int)
    poles = spindles[POLE_COLUMNS_UM].to_numpy(float)
    v, _ = unit_vectors(poles[:, 3:] - poles[:, :3])
    ang = {n: angles[n].to_numpy(float) for n in ANGLE_NAMES}
    dt = None if frame_interval_min is None else float(frame_interval_min)
    rows = []
    for sid in pd.unique(ids):
        idx = np.flatnonzero(ids == sid)
        idx = idx[np.argsort(frames[idx], kind="stable")]
        f = frames[idx]
        if np.any(np.diff(f) == 0):
            raise ParameterError(
                f"spindle_dynamics: spindle {sid!s} is observed twice in frame "
                f"{int(f[np.flatnonzero(np.diff(f) == 0)[0]])}"
            )
        vi = v[idx]
        n = len(idx)
        if n > 1:
            from_first = _axial_deg(np.repeat(vi[:1], n - 1, axis=0), vi[1:])
            steps = _axial_deg(vi[:-1], vi[1:])
            total, largest = float(from_first[-1]), float(from_first.max())
            elapsed = None if dt is None else (f[-1] - f[0]) * dt
            speed = float(steps.sum() / elapsed) if elapsed else float("nan")
            cls = "rotating" if total > rotation_threshold_deg else "fixed"
        else:
            total = largest = 0.0
            speed = float("nan")
            cls = "unclassified"
        first, last = idx[0], idx[-1]
        rows.append({
            "spindle_id": sid,
            "n_observations": n,
            "first_frame": int(f[0]),
            "last_frame": int(f[-1]),
            "first_time_min": np.nan if dt is None else f[0] * dt,
            "last_time_min": np.nan if dt is None else f[-1] * dt,
            "angle_to_axis_first_deg": ang["angle_to_axis_deg"][first],
            "angle_to_axis_last_deg": ang["angle_to_axis_deg"][last],
            "in_plane_angle_first_deg": ang["in_plane_angle_deg"][first],
            "in_plane_angle_last_deg": ang["in_plane_angle_deg"][last],
            "tilt_first_deg": ang["tilt_deg"][first],
            "tilt_last_deg": ang["tilt_deg"][last],
            "total_rotation_deg": total,
            "max_rotation_deg": largest,
            "mean_angular_speed_deg_per_min": speed,
            "class": cls,
        })
    return pd.DataFrame(rows, columns=DYNAMICS_COLUMNS)


def dynamics_summary(dynamics: pd.DataFrame, *, rotation_threshold_deg, model=None) -> dict:
    """Counts and fractions per class, and each class's angles at its last observation.

    Parameters
    ----------
    dynamics : DataFrame
        :func:`spindle_dynamics`.
    rotation_threshold_deg : float
    model : dict, optional
        A model run's ``summary.json`` (``airwayimg model``): its fraction of
        fixed-spindle divisions is put beside the measured fraction of fixed spindles.

    Returns
    -------
    dict
        ``n_spindles``, ``rotation_threshold_deg``, ``classes`` (per class: ``n``,
        ``fraction`` of all tracks, ``fraction_of_classified``, ``angles``: the
        :func:`~.statistics.angle_summary` of the angles at the last observation, with
        the tests against random orientation), ``fixed_fraction`` (of the classified
        tracks) and ``model`` (``None`` without a model run).
    """
    n = len(dynamics)
    classified = int((dynamics["class"] != "unclassified").sum())
    out = {
        "n_spindles": n,
        "n_classified": classified,
        "rotation_threshold_deg": float(rotation_threshold_deg),
        "rotation_threshold_note": "ours (the method text gives none): halfway between 5 "
        "(fixed) and 30 (rotating) degrees; see airwayimg.spindles.dynamics",
        "rotation": "total_rotation_deg: axial angle between the first and the last "
        "spindle direction of the track",
        "angles_at": "the last observation of each track",
        "classes": {},
    }
    for cls in SPINDLE_CLASSES:
        sel = dynamics[dynamics["class"] == cls]
        last = pd.DataFrame({
            "angle_to_axis_deg": sel["angle_to_axis_last_deg"].to_numpy(float),
            "in_plane_angle_deg": sel["in_plane_angle_last_deg"].to_numpy(float),
            "tilt_deg": sel["tilt_last_deg"].to_numpy(float),
        })
        out["classes"][cls] = {
            "n": int(len(sel)),
            "fraction": float(len(sel) / n) if n else float("nan"),
            "fraction_of_classified": (float(len(sel) / classified)
                                       if classified and cls != "unclassified" else None),
            "angles": angle_summary(last) if len(sel) else None,
        }
    fixed = out["classes"]["fixed"]["fraction_of_classified"]
    out["fixed_fraction"] = fixed
    out["model"] = None
    if model is not None:
        out["model"] = {
            "mode": model.get("parameters", {}).get("mode"),
            "fraction_fixed_spindle_divisions": model.get("fraction_fixed_spindle"),
            "measured_fixed_fraction": fixed,
            "note": "the model divides cells with aspect ratio above q0 as fixed spindles "
            "(fraction_fixed_spindle of its summary.json); measured: fixed tracks among the "
            "classified ones",
        }
    return out


def dynamics_summary_frame(summary: dict) -> pd.DataFrame:
    """The per-class part of :func:`dynamics_summary` as a table (the printed table)."""
    rows = []
    for cls, e in summary["classes"].items():
        row = {"class": cls, "n": e["n"], "fraction": e["fraction"]}
        a = (e["angles"] or {}).get("angles", {})
        for name, short in (("angle_to_axis_deg", "axis"), ("in_plane_angle_deg", "in_plane")):
            v = a.get(name, {})
            row[f"{short}_mean_deg"] = v.get("mean_deg", float("nan"))
            row[f"{short}_ks_p"] = v.get("p_value", float("nan"))
        rows.append(row)
    return pd.DataFrame(rows)


def link_tracks(spindles, drift_um=None, *, max_distance_um=LINK_DISTANCE_UM) -> pd.DataFrame:
    """Join observations of consecutive frames into tracks, for tables without track ids.

    A Fiji multipoint table or a napari points layer of a hyperstack says where each
    spindle is in each frame, not which observations are the same spindle. Each
    observation is joined to one of the previous frame by the optimal one-to-one
    assignment of their midpoints in the tissue frame (midpoint minus the frame's
    drift; ``scipy.optimize.linear_sum_assignment``), when the two are at most
    ``max_distance_um`` apart; an observation without a partner starts a new track.

    Parameters
    ----------
    spindles : DataFrame
        ``frame`` and the pole columns (um), one row per observation.
    drift_um : dict of int -> (3,) array_like, optional
        The drift of each frame (``timeseries.csv``); none means no drift.
    max_distance_um : float

    Returns
    -------
    DataFrame
        ``spindles`` with ``spindle_id`` set to the track number (1-based, in order of
        first appearance); the file's pair number is kept as ``pair_id``.

    Examples
    --------
    Two spindles seen in two frames, the tissue drifting 2 um in x:

    >>> sp = pd.DataFrame({"frame": [0, 0, 1, 1], "x1_um": [0.0, 30, 32, 2],
    ...     "y1_um": 0.0, "z1_um": 0.0, "x2_um": [0.0, 30, 32, 2], "y2_um": 8.0, "z2_um": 0.0})
    >>> link_tracks(sp, {0: [0, 0, 0], 1: [2, 0, 0]})["spindle_id"].tolist()
    [1, 2, 2, 1]
    """
    from scipy.optimize import linear_sum_assignment

    check_range("link_tracks", "max_distance_um", max_distance_um, 0.0, None)
    poles = spindles[POLE_COLUMNS_UM].to_numpy(float)
    mid = 0.5 * (poles[:, :3] + poles[:, 3:])
    frames = spindles["frame"].to_numpy(int)
    if drift_um:
        mid = mid - np.array([np.asarray(drift_um.get(int(f), (0, 0, 0)), float)
                              for f in frames])
    track = np.zeros(len(spindles), int)
    n_tracks = 0
    prev_rows = np.zeros(0, int)
    prev_frame = None
    for f in sorted(set(frames.tolist())):
        rows = np.flatnonzero(frames == f)
        if prev_frame is not None and f == prev_frame + 1 and prev_rows.size:
            cost = np.linalg.norm(mid[rows][:, None] - mid[prev_rows][None], axis=2)
            r, c = linear_sum_assignment(cost)
            ok = cost[r, c] <= max_distance_um
            track[rows[r[ok]]] = track[prev_rows[c[ok]]]
        for i in rows:
            if track[i] == 0:
                n_tracks += 1
                track[i] = n_tracks
        prev_rows, prev_frame = rows, f
    out = spindles.copy()
    if "spindle_id" in out.columns:
        out.insert(int(out.columns.get_loc("spindle_id")) + 1, "pair_id", out["spindle_id"])
    out["spindle_id"] = track
    return out
