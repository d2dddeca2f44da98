"""The tables of a time series: one row per frame, one row per frame and axis station.

Both are tidy (a ``frame`` column), built from each frame's own ``geometry.json`` and
``axis.csv`` values and the drift of :mod:`.registration`.
"""

from __future__ import annotations

import numpy as np

from .._geometry import arc_length, polyline_projection

__all__ = [
    "KYMOGRAPH_COLUMNS",
    "TIMESERIES_COLUMNS",
    "kymograph_arclength",
    "kymograph_columns",
    "timeseries_row",
]

#: Columns of ``timeseries.csv``.
TIMESERIES_COLUMNS = [
    "frame",
    "time_min",
    "axis_length_um",
    "lumen_radius_um",
    "outer_radius_um",
    "wall_thickness_um",
    "mid_wall_circumference_um",
    "shape_index_rho",
    "lumen_volume_um3",
    "wall_volume_um3",
    "drift_x_um",
    "drift_y_um",
    "drift_z_um",
]

#: Columns of ``kymograph.csv`` (``station``: the row of the frame's own ``axis.csv``).
KYMOGRAPH_COLUMNS = ["frame", "time_min", "s_um", "lumen_radius_um", "outer_radius_um",
                     "station"]


def _mean(values) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def timeseries_row(frame: int, time_min, geometry: dict, axis_frame, drift_um) -> dict:
    """One row of ``timeseries.csv``.

    Radii, wall thickness and mid-wall circumference are means over the frame's axis
    stations (stations whose cross-section the stack cuts are NaN and left out), and
    ``shape_index_rho`` is the mean mid-wall circumference (the mean of the apical and
    basal circumference of each station) divided by the axis length. Length and
    volumes are the frame's ``geometry.json`` values.

    Parameters
    ----------
    frame : int
    time_min : float or None
    geometry : dict
        The frame's ``geometry.json``.
    axis_frame : DataFrame or dict of arrays
        The frame's ``axis.csv`` (columns by name).
    drift_um : (3,) array_like
        Position in this frame minus position in frame 0 (x, y, z), um.

    Returns
    -------
    dict
        Keyed by :data:`TIMESERIES_COLUMNS`.

    Examples
    --------
    >>> ax = {"lumen_radius_um": [10.0, 12.0], "outer_radius_um": [20.0, 22.0],
    ...       "apical_circumference_um": [60.0, 70.0], "basal_circumference_um": [120.0, 130.0]}
    >>> g = {"axis_length_um": 100.0, "lumen_volume_um3": 1.0, "wall_volume_um3": 2.0}
    >>> row = timeseries_row(0, 0.0, g, ax, [0, 0, 0])
    >>> row["mid_wall_circumference_um"], row["shape_index_rho"], row["wall_thickness_um"]
    (95.0, 0.95, 10.0)
    """
    def col(name):
        return np.asarray(axis_frame[name], dtype=float)

    lumen, outer = col("lumen_radius_um"), col("outer_radius_um")
    mid = 0.5 * (col("apical_circumference_um") + col("basal_circumference_um"))
    length = float(geometry["axis_length_um"])
    circ = _mean(mid)
    d = np.asarray(drift_um, float)
    return {
        "frame": int(frame),
        "time_min": np.nan if time_min is None else float(time_min),
        "axis_length_um": length,
        "lumen_radius_um": _mean(lumen),
        "outer_radius_um": _mean(outer),
        "wall_thickness_um": _mean(outer - lumen),
        "mid_wall_circumference_um": circ,
        "shape_index_rho": circ / length if length > 0 else float("nan"),
        "lumen_volume_um3": float(geometry["lumen_volume_um3"]),
        "wall_volume_um3": float(geometry["wall_volume_um3"]),
        "drift_x_um": float(d[0]),
        "drift_y_um": float(d[1]),
        "drift_z_um": float(d[2]),
    }


def kymograph_arclength(axes_tissue, end_types) -> tuple:
    """Arc length of every frame's stations from a landmark that stays put, um.

    Parameters
    ----------
    axes_tissue : list of (K, 3) ndarray
        Each frame's axis stations in the tissue frame (its coordinates minus its
        drift), in the frame's own station order.
    end_types : list of (str, str)
        ``'face'`` or ``'tip'`` for the first and last station of each frame.

    Returns
    -------
    s_um : list of (K,) ndarray
        Per frame, the arc length of each station (in its own order) from the landmark,
        increasing in the direction of frame 0's axis (away from a tip).
    landmark : dict
        ``kind``: ``'closed bud tip'`` (s = 0 at the centre of the tip's cap in every
        frame that shows the tip) or ``'reference end'`` (s = 0 where frame 0's axis
        starts, carried into each frame by the drift); ``frame0_end`` (``'first'`` or
        ``'last'`` station of frame 0), ``position_um`` (frame 0).

    Examples
    --------
    A straight tube leaving the stack, seen 3 um further along in frame 1:

    >>> a = np.column_stack([np.linspace(0, 20, 5), np.zeros(5), np.zeros(5)])
    >>> s, lm = kymograph_arclength([a, a + [3, 0, 0]], [("face", "face")] * 2)
    >>> s[1].tolist(), lm["kind"]
    ([3.0, 8.0, 13.0, 18.0, 23.0], 'reference end')
    """
    p0 = np.asarray(axes_tissue[0], float)
    ends0 = tuple(end_types[0])
    tip_end = 0 if ends0[0] == "tip" else (1 if ends0[1] == "tip" else None)
    ref_end = 0 if tip_end is None else tip_end
    ref_point = p0[0] if ref_end == 0 else p0[-1]
    sign0 = 1.0 if ref_end == 0 else -1.0  # s grows from the landmark into the tube
    out = []
    for pts, ends in zip(axes_tissue, end_types, strict=True):
        pts = np.asarray(pts, float)
        s = arc_length(pts)
        # orientation of this frame's stations along frame 0's axis
        _, arc_ends, _, _ = polyline_projection(pts[[0, -1]], p0)
        same = arc_ends[1] >= arc_ends[0]
        # which end of this frame corresponds to the landmark end of frame 0
        lm_end = ref_end if same else 1 - ref_end
        if tip_end is not None and tuple(ends)[lm_end] == "tip":
            s_lm = 0.0 if lm_end == 0 else s[-1]
        else:
            _, s_ref, _, _ = polyline_projection(ref_point[None], pts)
            s_lm = float(s_ref[0])
        direction = (1.0 if same else -1.0) * sign0
        out.append(direction * (s - s_lm))
    landmark = {
        "kind": "closed bud tip" if tip_end is not None else "reference end",
        "frame0_end": "first" if ref_end == 0 else "last",
        "position_um": [float(v) for v in ref_point],
    }
    return out, landmark


def kymograph_columns(frames, times_min, axis_frames, s_um) -> dict:
    """``kymograph.csv`` as columns: one row per frame and axis station, ordered by frame
    and ``s_um``.

    Parameters
    ----------
    frames : sequence of int
    times_min : sequence of float or None
    axis_frames : sequence of DataFrame or dict of arrays
        Each frame's ``axis.csv``.
    s_um : sequence of ndarray
        :func:`kymograph_arclength` of each frame.

    Returns
    -------
    dict of str -> ndarray
        :data:`KYMOGRAPH_COLUMNS`.
    """
    parts = {c: [] for c in KYMOGRAPH_COLUMNS}
    for f, tm, ax, s in zip(frames, times_min, axis_frames, s_um, strict=True):
        s = np.asarray(s, float)
        order = np.argsort(s, kind="stable")
        n = len(s)
        station = np.asarray(ax["station"], int) if "station" in ax else np.arange(n)
        parts["frame"].append(np.full(n, int(f)))
        parts["time_min"].append(np.full(n, np.nan if tm is None else float(tm)))
        parts["s_um"].append(s[order])
        parts["lumen_radius_um"].append(np.asarray(ax["lumen_radius_um"], float)[order])
        parts["outer_radius_um"].append(np.asarray(ax["outer_radius_um"], float)[order])
        parts["station"].append(station[order])
    return {c: (np.concatenate(v) if v else np.zeros(0)) for c, v in parts.items()}
