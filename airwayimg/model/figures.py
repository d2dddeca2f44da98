"""Figures of a model run (built on ``matplotlib.figure.Figure``, never pyplot).

:func:`tissue_figure` draws the final cells coloured by aspect ratio q (ghosts grey);
:func:`timeseries_figure` (of a run) and :func:`timeseries_frames_figure` (of
``timeseries.csv`` tables, as the report reads them) plot L/H and the fraction of
elongated cells against the step; :func:`division_angles_figure` sets the modelled
division angles beside measured spindle angles in the same bins.  Each returns the
Figure; :func:`airwayimg.io.write_png` saves it.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from .._tables import finite_numbers, numbers

__all__ = [
    "DIVISION_BINS_DEG",
    "bin_fractions",
    "division_angles_figure",
    "timeseries_figure",
    "timeseries_frames_figure",
    "tissue_figure",
]


def tissue_figure(result, *, cmap: str = "viridis", qmax: float | None = None) -> Figure:
    """Final tissue: every Voronoi polygon filled by its aspect ratio q, ghosts grey.

    Parameters
    ----------
    result : ModelResult
    cmap : str
        Colour map of q.
    qmax : float, optional
        Upper end of the colour scale (default the largest q of a real cell).

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = result.tissue
    polys = [np.asarray(p, dtype=float) for p in result.tessellation.polygons]
    ghost = t.is_ghost
    q = np.asarray(result.q, dtype=float)
    hi = float(q[~ghost].max()) if qmax is None and np.any(~ghost) else (qmax or 2.0)
    fig = Figure(figsize=(7.5, 6.0))
    ax = fig.add_subplot(1, 1, 1)
    # Periodic in y: draw each polygon and its copies one period up and down.
    h = t.height_um
    shifts = [np.array([0.0, s * h]) for s in (0, -1, 1)]
    real_polys = [p + d for d in shifts for p, g in zip(polys, ghost, strict=True) if not g]
    real_q = np.tile(q[~ghost], len(shifts))
    real = PolyCollection(real_polys, array=real_q, cmap=cmap, edgecolors="k", linewidths=0.3)
    real.set_clim(1.0, max(hi, 1.0 + 1e-6))
    ax.add_collection(real)
    ax.add_collection(
        PolyCollection(
            [p + d for d in shifts for p, g in zip(polys, ghost, strict=True) if g],
            facecolors="0.75",
            edgecolors="k",
            linewidths=0.3,
        )
    )
    q0 = result.params.q0
    cb = fig.colorbar(real, ax=ax, shrink=0.85)
    cb.set_label("aspect ratio q")
    cb.ax.axhline(q0, color="r", lw=1.0)
    xb = t.x_bounds_um
    ax.set_xlim(xb[0], xb[1])
    ax.set_ylim(0.0, t.height_um)
    ax.set_aspect("equal")
    ax.set_xlabel("x (um, along the tube axis)")
    ax.set_ylabel("y (um, circumferential, periodic)")
    s = result.summary
    ax.set_title(
        f"{result.params.mode} divisions, step {s['steps']}: {t.n_real} cells, "
        f"L/H = {s['final']['L_over_H']:.3f} (q0 = {q0:g} in red)",
        fontsize=9,
    )
    return fig


def timeseries_figure(result, *, others=None) -> Figure:
    """L/H and the fraction of elongated cells (q > q0) against the time step.

    Parameters
    ----------
    result : ModelResult
    others : dict, optional
        ``label -> ModelResult`` drawn on the same axes (e.g. the random-mode control).

    Returns
    -------
    matplotlib.figure.Figure
        As :func:`timeseries_frames_figure` of the runs' time series.
    """
    runs = {result.params.mode: result.timeseries}
    if others:
        runs.update({label: r.timeseries for label, r in others.items()})
    return timeseries_frames_figure(runs, q0=result.params.q0)


def timeseries_frames_figure(timeseries_by_label, *, q0: float) -> Figure:
    """L/H and the fraction of elongated cells against the step, one line per run.

    Parameters
    ----------
    timeseries_by_label : dict of str -> DataFrame
        ``label -> time series`` (``timeseries.csv`` or ``ModelResult.timeseries``:
        columns ``step``, ``L_over_H``, ``fraction_elongated``; text cells count as
        missing).
    q0 : float
        Elongation threshold of the run (for the axis label).

    Returns
    -------
    matplotlib.figure.Figure
        Two panels sharing the step: L/H on top, the fraction elongated (0-1) below.

    Examples
    --------
    >>> import pandas as pd
    >>> ts = pd.DataFrame({"step": [0, 1], "L_over_H": [1.0, 1.1],
    ...                    "fraction_elongated": [0.4, 0.5]})
    >>> len(timeseries_frames_figure({"oriented": ts}, q0=1.53).axes)
    2
    """
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for label, ts in timeseries_by_label.items():
        step = numbers(ts["step"])
        for ax, column in ((ax1, "L_over_H"), (ax2, "fraction_elongated")):
            ax.plot(step, numbers(ts[column]), label=label)
    ax1.set_ylabel("L / H")
    ax2.set_ylabel(f"fraction elongated (q > {q0:g})")
    ax2.set_xlabel("time step")
    ax2.set_ylim(0, 1)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return fig


#: Bins (degrees) of the measured-vs-modelled division angle comparison.
DIVISION_BINS_DEG = np.arange(0.0, 90.0 + 1e-9, 10.0)


def bin_fractions(angles_deg, edges_deg) -> np.ndarray:
    """Fraction of the finite angles in each bin (the last bin closed; NaN when none).

    Examples
    --------
    >>> bin_fractions([5.0, 15.0, 15.0, 90.0, float("nan")], [0.0, 10.0, 90.0]).tolist()
    [0.25, 0.75]
    """
    edges = np.asarray(edges_deg, float)
    a = finite_numbers(angles_deg)
    if a.size == 0:
        return np.full(len(edges) - 1, np.nan)
    counts, _ = np.histogram(np.clip(a, edges[0], edges[-1]), bins=edges)
    return counts / a.size


def division_angles_figure(measured, modelled, *, bins_deg=DIVISION_BINS_DEG):
    """Measured spindle angles and modelled division angles side by side in the same bins.

    Parameters
    ----------
    measured : dict of str -> array_like of float
        Label -> measured angles in degrees in [0, 90] (e.g. ``in_plane_angle_deg``
        and ``angle_to_axis_deg`` of ``angles.csv``); may be empty.
    modelled : array_like of float
        ``division_to_axis_deg`` of the model's ``divisions.csv``, degrees in [0, 90].
    bins_deg : (B + 1,) array_like of float
        Common bin edges (default 0, 10, ..., 90).

    Returns
    -------
    matplotlib.figure.Figure
        Grouped bars of the fraction of each sample per bin, with the uniform
        fraction (in-plane null of a random spindle / random-mode division) dashed.

    Examples
    --------
    >>> f = division_angles_figure({"in-plane": [5.0, 45.0]}, [10.0, 80.0, 85.0])
    >>> len(f.axes)
    1
    """
    edges = np.asarray(bins_deg, float)
    series = [(lbl, np.asarray(finite_numbers(v))) for lbl, v in measured.items()]
    series.append(("model: division to axis", np.asarray(finite_numbers(modelled))))
    colours = ["#4c72b0", "#8fb0de", "#dd8452"]
    width = np.diff(edges)
    centres = edges[:-1] + width / 2
    k = len(series)
    bw = width / (k + 0.5)
    fig = Figure(figsize=(8.0, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for i, (lbl, a) in enumerate(series):
        frac = bin_fractions(a, edges)
        if a.size == 0:
            continue
        ax.bar(
            centres + (i - (k - 1) / 2) * bw,
            frac,
            width=bw,
            color=colours[i % len(colours)],
            edgecolor="white",
            label=f"{lbl} (n={a.size})",
        )
    ax.plot(
        edges,
        np.full(len(edges), 1.0 / (len(edges) - 1)),
        color="#c44e52",
        ls="--",
        lw=1.5,
        label="uniform (random in-plane orientation)",
    )
    ax.set_xlim(edges[0], edges[-1])
    ax.set_xticks(edges)
    ax.set_xlabel("angle to the tube axis (deg)")
    ax.set_ylabel("fraction per bin")
    ax.set_title("measured spindles vs modelled divisions (same bins)", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    ax.grid(axis="y", alpha=0.3)
    return fig
