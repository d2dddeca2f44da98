"""Figures of a time series: the tube over time, the radius kymograph, spindle tracks."""

from __future__ import annotations

import numpy as np

__all__ = [
    "CLASS_COLOURS",
    "kymograph_figure",
    "spindle_tracks_figure",
    "tube_over_time_figure",
]

#: Colour of each spindle class in the figures.
CLASS_COLOURS = {"fixed": "tab:blue", "rotating": "tab:red", "unclassified": "0.6"}


def _time_axis(table):
    """(values, label): ``time_min`` when known, else the frame number."""
    t = table["time_min"].to_numpy(float)
    if np.all(np.isfinite(t)):
        return t, "time (min)"
    return table["frame"].to_numpy(float), "frame"


def tube_over_time_figure(timeseries):
    """Axis length, lumen and outer radius, and ``shape_index_rho`` against time.

    Parameters
    ----------
    timeseries : DataFrame
        ``timeseries.csv``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    t, label = _time_axis(timeseries)
    fig = Figure(figsize=(11, 3.2), layout="constrained")
    ax = fig.subplots(1, 3)
    ax[0].plot(t, timeseries["axis_length_um"], "o-", color="k")
    ax[0].set_ylabel("axis length (um)")
    ax[1].plot(t, timeseries["lumen_radius_um"], "o-", color="tab:orange", label="lumen")
    ax[1].plot(t, timeseries["outer_radius_um"], "o-", color="tab:blue", label="outer")
    ax[1].set_ylabel("radius, mean over the axis (um)")
    ax[1].legend(frameon=False)
    ax[2].plot(t, timeseries["shape_index_rho"], "o-", color="tab:green")
    ax[2].set_ylabel("shape index rho\n(mid-wall circumference / length)")
    for a in ax:
        a.set_xlabel(label)
    return fig


def kymograph_figure(kymograph, *, step_um: float = 1.0):
    """The radius kymograph: lumen and outer radius over arc length and time.

    Each frame's stations are interpolated onto a common arc-length grid (``step_um``
    apart) within that frame's own range; elsewhere the image is blank.

    Parameters
    ----------
    kymograph : DataFrame
        ``kymograph.csv``.
    step_um : float
        Spacing of the arc-length grid, um.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    frames = sorted(kymograph["frame"].unique())
    per = [kymograph[kymograph["frame"] == f] for f in frames]
    t, label = _time_axis(kymograph.drop_duplicates("frame").sort_values("frame"))
    s_all = kymograph["s_um"].to_numpy(float)
    s_all = s_all[np.isfinite(s_all)]
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    ax = fig.subplots(1, 2, sharey=True)
    if s_all.size == 0:
        return fig
    grid = np.arange(np.floor(s_all.min()), np.ceil(s_all.max()) + step_um, step_um)
    for a, col, title in ((ax[0], "lumen_radius_um", "lumen radius (um)"),
                          (ax[1], "outer_radius_um", "outer radius (um)")):
        img = np.full((len(frames), len(grid)), np.nan)
        for i, p in enumerate(per):
            p = p[np.isfinite(p[col]) & np.isfinite(p["s_um"])].sort_values("s_um")
            if len(p) < 2:
                continue
            inside = (grid >= p["s_um"].iloc[0]) & (grid <= p["s_um"].iloc[-1])
            img[i, inside] = np.interp(grid[inside], p["s_um"], p[col])
        mesh = a.pcolormesh(grid, t, img, shading="nearest")
        fig.colorbar(mesh, ax=a, label=title)
        a.set_xlabel("arc length from the landmark, s (um)")
    ax[0].set_ylabel(label)
    ax[0].invert_yaxis()
    return fig


def spindle_tracks_figure(angles, dynamics):
    """Each spindle's angle to the axis over time, coloured by its class.

    Parameters
    ----------
    angles : DataFrame
        ``angles.csv`` of a time series (``spindle_id``, ``frame``, ``time_min``,
        ``angle_to_axis_deg``, ``in_plane_angle_deg``).
    dynamics : DataFrame
        ``spindle_dynamics.csv`` (``spindle_id``, ``class``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    classes = dict(zip(dynamics["spindle_id"].astype(str), dynamics["class"], strict=True))
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    ax = fig.subplots(1, 2, sharex=True)
    _, label = _time_axis(angles)
    seen = set()
    for sid, track in angles.groupby(angles["spindle_id"].astype(str), sort=False):
        track = track.sort_values("frame")
        t, _ = _time_axis(track)
        cls = classes.get(sid, "unclassified")
        for a, col in ((ax[0], "angle_to_axis_deg"), (ax[1], "in_plane_angle_deg")):
            a.plot(t, track[col], "-o", ms=3, lw=1, color=CLASS_COLOURS[cls], alpha=0.8,
                   label=cls if (cls not in seen and a is ax[0]) else None)
        seen.add(cls)
    ax[0].set_ylabel("angle to the axis (deg)")
    ax[1].set_ylabel("in-plane angle (deg)")
    for a in ax:
        a.set_xlabel(label)
        a.set_ylim(0, 90)
    if seen:
        ax[0].legend(frameon=False, loc="upper right")
    return fig
