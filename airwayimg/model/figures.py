"""Figures of a model run (built on ``matplotlib.figure.Figure``, never pyplot).

:func:`tissue_figure` draws the final cells coloured by aspect ratio q (ghosts grey);
:func:`timeseries_figure` plots L/H and the fraction of elongated cells against the
step.  Both return the Figure; :func:`airwayimg.io.write_png` saves it.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

__all__ = ["timeseries_figure", "tissue_figure"]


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
    """
    runs = {result.params.mode: result}
    if others:
        runs.update(others)
    fig = Figure(figsize=(7.0, 5.5))
    ax1 = fig.add_subplot(2, 1, 1)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    for label, r in runs.items():
        ts = r.timeseries
        ax1.plot(ts["step"], ts["L_over_H"], label=label)
        ax2.plot(ts["step"], ts["fraction_elongated"], label=label)
    ax1.set_ylabel("L / H")
    ax2.set_ylabel(f"fraction elongated (q > {result.params.q0:g})")
    ax2.set_xlabel("time step")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
    return fig
