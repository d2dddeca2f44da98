"""Figures of the spindle angles (matplotlib, built without pyplot)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .._tables import finite_numbers
from ..errors import ParameterError
from .geometry import ANGLE_NAMES
from .statistics import NULL_MODELS, angle_summary

__all__ = ["angle_histogram_figure"]


def angle_histogram_figure(angles, *, bin_width_deg=10.0, summary=None, title=None):
    """Histograms of the three angles with the isotropic-null density drawn on each.

    Parameters
    ----------
    angles : DataFrame
        As :func:`spindle_angles` returns.
    bin_width_deg : float
        Histogram bin width in degrees (must divide 90 into at least one bin).
    summary : dict, optional
        :func:`angle_summary` of ``angles`` (computed when omitted), for the
        KS p-values in the panel titles.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels (angle to axis, in-plane angle, tilt); bars are densities
        per degree, the red curve the null density (sin, uniform, cos).
    """
    if not (np.isfinite(bin_width_deg) and 0 < bin_width_deg <= 90):
        raise ParameterError(
            f"angle_histogram_figure: bin_width_deg must lie in (0, 90], got {bin_width_deg!r}"
        )
    if summary is None:
        summary = angle_summary(angles)
    labels = {
        "angle_to_axis_deg": "angle to axis (deg)",
        "in_plane_angle_deg": "in-plane angle (deg)",
        "tilt_deg": "apical-basal tilt (deg)",
    }
    nb = max(1, round(90.0 / bin_width_deg))
    edges = np.linspace(0.0, 90.0, nb + 1)
    grid = np.linspace(0.0, 90.0, 181)
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    axes = fig.subplots(1, 3, sharey=False)
    for ax, name in zip(axes, ANGLE_NAMES, strict=True):
        a = finite_numbers(angles[name])
        if a.size:
            ax.hist(
                a,
                bins=edges,
                density=True,
                color="#4c72b0",
                edgecolor="white",
                label=f"spindles (n={a.size})",
            )
        ax.plot(
            grid,
            NULL_MODELS[name]["pdf_per_deg"](grid),
            color="#c44e52",
            lw=2,
            label="random orientation",
        )
        e = summary["angles"][name]
        p = e["p_value"]
        ptxt = "n/a" if not np.isfinite(p) else (f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}")
        ax.set_title(f"{labels[name]}\nKS p = {ptxt}", fontsize=10)
        ax.set_xlim(0, 90)
        ax.set_xticks(np.arange(0, 91, 30))
        ax.set_xlabel(labels[name])
        ax.set_ylabel("density (1/deg)")
    handles = [h for ax in axes for h in ax.get_legend_handles_labels()[0]]
    labels_ = [lb for ax in axes for lb in ax.get_legend_handles_labels()[1]]
    seen = {}
    for h, lb in zip(handles, labels_, strict=True):
        seen.setdefault(lb, h)
    fig.legend(
        list(seen.values()),
        list(seen.keys()),
        loc="outside lower center",
        ncols=2,
        fontsize=9,
        frameon=False,
    )
    if title:
        fig.suptitle(title)
    return fig
