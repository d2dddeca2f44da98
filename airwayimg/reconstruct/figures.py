"""Figures of the reconstruction (matplotlib, built without pyplot).

- :func:`stage_panels_figure`: the quality-control panels of the 2-D stages of one
  slice, one row as Fig. S1-1.1 to S1-1.4 of the method text: the raw slice, the
  thresholded mask, the stick image, the smoothed mask, the selected tissue with the
  marching paths and their start points (red), and the classified contours over the
  raw slice (apical orange, basal blue);
- :func:`axis_figure`: the method text's Fig. 1.6, the projected apical contours with
  the minimal-width lines, the cutting lines and the axis;
- :func:`profile_figure`: lumen and outer radius and wall thickness along the axis
  (from ``axis.csv``).

The report (:mod:`airwayimg.report`) draws these same figures.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from .._tables import numbers
from ..errors import ParameterError
from .types import SliceResult

if TYPE_CHECKING:
    from .axis.minwidth import MinWidthResult

__all__ = [
    "APICAL_COLOUR",
    "BASAL_COLOUR",
    "axis_figure",
    "profile_figure",
    "stage_panels_figure",
]

#: Colours of the loops (method text: inner boundaries orange, outer blue).
APICAL_COLOUR = "tab:orange"
BASAL_COLOUR = "tab:blue"


def stage_panels_figure(
    result: SliceResult,
    *,
    title: str | None = None,
    march_paths=None,
    panel_size_in: float = 2.6,
) -> Figure:
    """Figure with one panel per 2-D stage of one slice.

    Parameters
    ----------
    result : SliceResult
        Output of :func:`~.slice.reconstruct_slice` (or assembled by the pipeline).
    title : str, optional
        Figure title (e.g. the file name and slice index).
    march_paths : list of (L, 2) ndarray of int, optional
        Marching paths (row, col) drawn on the 'selected' panel, e.g. from
        :func:`~.selection.march_paths`; each is drawn from its start (red dot) up to
        its first white pixel, or whole when it hits nothing.
    panel_size_in : float, optional
        Width of one panel, inches.

    Returns
    -------
    matplotlib.figure.Figure
        Built without pyplot; save it with :func:`airwayimg.io.write_png`.

    Raises
    ------
    ParameterError
        ``result`` is not a SliceResult.
    """
    if not isinstance(result, SliceResult):
        raise ParameterError(
            f"stage_panels_figure: result must be a SliceResult, got {type(result).__name__}"
        )
    panels = [
        ("raw", result.raw, "gray"),
        (_threshold_label(result.threshold_value), result.threshold, "gray"),
        ("sticks", result.sticks, "gray"),
        ("smoothed", result.smoothed, "gray"),
        ("selected", result.selected, "gray"),
        ("contours", result.raw, "gray"),
    ]
    m, n = np.shape(result.raw)
    aspect = m / max(n, 1)
    fig = Figure(figsize=(panel_size_in * len(panels), panel_size_in * aspect + 0.6))
    axes = fig.subplots(1, len(panels))
    for ax, (label, img, cmap) in zip(axes, panels, strict=True):
        data = np.asarray(img)
        if data.dtype == bool:
            data = data.astype(np.uint8)
        ax.imshow(data, cmap=cmap, interpolation="nearest")
        ax.set_title(label, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlim(-0.5, n - 0.5)
        ax.set_ylim(m - 0.5, -0.5)
    sel_ax, con_ax = axes[4], axes[5]
    if march_paths is not None:
        sel = np.asarray(result.selected, dtype=bool)
        for p in march_paths:
            p = np.asarray(p)
            if p.size == 0:
                continue
            on = sel[p[:, 0], p[:, 1]]
            stop = int(np.argmax(on)) + 1 if on.any() else len(p)
            sel_ax.plot(p[:stop, 1], p[:stop, 0], color="lime", lw=1)
            sel_ax.plot(p[0, 1], p[0, 0], "o", color="red", ms=5)
    for lp in result.loops:
        pts = np.vstack([lp.points_rc, lp.points_rc[:1]])
        colour = APICAL_COLOUR if lp.kind == "apical" else BASAL_COLOUR
        con_ax.plot(pts[:, 1], pts[:, 0], color=colour, lw=1.2)
    n_ap, n_ba = len(result.apical), len(result.basal)
    con_ax.set_title(f"contours ({n_ap} apical, {n_ba} basal)", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _threshold_label(value) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "threshold"
    return "threshold" if not np.isfinite(v) else f"threshold > {v:.4g}"


def axis_figure(minwidth: MinWidthResult, loops_xy_um, *, axis=None):
    """The method text's Fig. 1.6: projected contours, minimal-width lines and axis.

    Parameters
    ----------
    minwidth : MinWidthResult
        From :func:`~.axis.compute_axis` or :func:`~.axis.minwidth_axis`.
    loops_xy_um : list of (N, 2) array_like of float
        Projected apical contours, (x, y) um (see :func:`~.axis.loops_xy_um`).
    axis : Axis, optional
        Refined axis, drawn as a green line; a tree's branches in colours of their
        own (labelled by ``branch_id``), its branch points as black circles (when
        ``axis.tree`` is known).

    Returns
    -------
    matplotlib.figure.Figure
        Blue projected contours, the two black minimal-width lines, dashed cutting
        lines, pink-asterisk axis points; y grows downwards as in the image.
    """
    fig = Figure(figsize=(6.4, 6.4))
    ax = fig.add_subplot(1, 1, 1)
    for lp in loops_xy_um:
        lp = np.asarray(lp, float)
        if len(lp):
            closed = np.vstack([lp, lp[:1]])
            ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=0.6, alpha=0.6)
    for line in minwidth.cut_lines_xy_um:
        ax.plot(line[:, 0], line[:, 1], color="black", lw=0.5, ls="--", alpha=0.5)
    for line in minwidth.support_lines_xy_um:
        ax.plot(line[:, 0], line[:, 1], color="black", lw=1.5)
    pts = minwidth.points_um
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], ls="none", marker="*", ms=7, color="hotpink",
                label="minimal-width axis")
    if axis is not None and len(axis.points_um) and axis.n_branches > 1:
        for b in range(axis.n_branches):
            p = axis.branch(b).points_um
            ax.plot(p[:, 0], p[:, 1], color=branch_colour(b), lw=2,
                    label=f"{axis.method} axis, branch {b}")
        if axis.tree is not None:
            bp = [q for q, t in zip(axis.tree.nodes_um, axis.tree.node_types, strict=True)
                  if t == "branch point"]
            if bp:
                bp = np.asarray(bp)
                ax.plot(bp[:, 0], bp[:, 1], ls="none", marker="o", ms=9, mfc="none",
                        mec="black", mew=2, label="branch point")
    elif axis is not None and len(axis.points_um):
        ax.plot(axis.points_um[:, 0], axis.points_um[:, 1], color="tab:green", lw=2,
                label=f"{axis.method} axis")
    ax.set_aspect("equal")
    allxy = [np.asarray(lp, float) for lp in loops_xy_um if len(lp)]
    if allxy:
        xy = np.vstack(allxy)
        pad = 0.1 * max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1.0)
        ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
        ax.set_ylim(xy[:, 1].max() + pad, xy[:, 1].min() - pad)
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_title(f"minimal width {minwidth.width_um:.1f} um, "
                 f"direction ({round(float(minwidth.direction[0]), 2) + 0.0:.2f}, "
                 f"{round(float(minwidth.direction[1]), 2) + 0.0:.2f})")
    if len(pts) or axis is not None:
        ax.legend(loc="best", fontsize=8)
    return fig


def branch_colour(branch_id: int) -> str:
    """The colour of one branch in every figure (matplotlib's tab10 cycle, green first:
    the colour of an unbranched axis)."""
    cycle = ["tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan",
             "tab:red", "tab:gray"]
    return cycle[int(branch_id) % len(cycle)]


def profile_figure(axis_frame):
    """Lumen (and outer) radius and wall thickness against arc length, with medians.

    Parameters
    ----------
    axis_frame : DataFrame
        ``axis.csv`` (columns ``s_um``, ``lumen_radius_um``, ``outer_radius_um``;
        ``wall_thickness_um`` is derived when absent).

    Returns
    -------
    matplotlib.figure.Figure
        Two panels sharing s (um): radii on top, wall thickness below; dashed
        lines at the medians (NaN stations ignored). With a ``branch_id`` column of
        several branches: one line per branch in its colour (lumen radius solid,
        outer radius dotted), s from each branch's start, stations flagged
        ``near_branch_point`` as grey dots and left out of the medians.

    Examples
    --------
    >>> import pandas as pd
    >>> f = profile_figure(pd.DataFrame({"s_um": [0.0, 2.0], "lumen_radius_um": [3.0, 4.0],
    ...                                  "outer_radius_um": [5.0, 7.0]}))
    >>> len(f.axes)
    2
    """
    df = axis_frame
    s = numbers(df["s_um"])
    r_in = numbers(df["lumen_radius_um"])
    r_out = (
        numbers(df["outer_radius_um"])
        if "outer_radius_um" in df
        else np.full(len(df), np.nan)
    )
    wall = (
        numbers(df["wall_thickness_um"])
        if "wall_thickness_um" in df
        else r_out - r_in
    )
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    bid = numbers(df["branch_id"]) if "branch_id" in df else np.zeros(len(df))
    if len(np.unique(bid[np.isfinite(bid)])) > 1:
        near = (df["near_branch_point"].to_numpy(bool) if "near_branch_point" in df
                else np.zeros(len(df), bool))
        for b in np.unique(bid[np.isfinite(bid)]).astype(int):
            sel = bid == b
            colour = branch_colour(b)
            for ax, y, ls, label in ((ax1, r_in, "-", "lumen"), (ax1, r_out, ":", "outer"),
                                     (ax2, wall, "-", "wall")):
                yb = np.where(near[sel], np.nan, y[sel])
                ok = np.isfinite(yb)
                if not ok.any():
                    continue
                med = float(np.median(yb[ok]))
                ax.plot(s[sel], yb, color=colour, ls=ls, lw=1.5,
                        label=f"branch {b} {label} (median {med:.2f} um)")
                ax.plot(s[sel][near[sel]], y[sel][near[sel]], ls="none", marker=".",
                        color="0.6")
        ax1.set_ylabel("radius (um)")
        ax2.set_ylabel("wall thickness (um)")
        ax2.set_xlabel("arc length along each branch s (um); grey: near a branch point")
        for ax in (ax1, ax2):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="best")
        ax1.set_ylim(bottom=0)
        ax2.set_ylim(bottom=0)
        return fig
    for ax, y, colour, label in (
        (ax1, r_in, "tab:orange", "lumen radius"),
        (ax1, r_out, "tab:blue", "outer radius"),
        (ax2, wall, "tab:green", "wall thickness"),
    ):
        ok = np.isfinite(y) & np.isfinite(s)
        if not ok.any():
            continue
        med = float(np.median(y[ok]))
        ax.plot(s[ok], y[ok], color=colour, lw=1.5, label=label)
        ax.axhline(med, color=colour, ls="--", lw=1.0, label=f"median {label} {med:.2f} um")
    ax1.set_ylabel("radius (um)")
    ax2.set_ylabel("wall thickness (um)")
    ax2.set_xlabel("arc length along the axis s (um)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    ax1.set_ylim(bottom=0)
    ax2.set_ylim(bottom=0)
    return fig
