"""Quality-control panels of the 2-D stages of one slice.

One row of panels, as Fig. S1-1.1 to S1-1.4 of the method text: the raw slice, the
thresholded mask, the stick image, the smoothed mask, the selected tissue with the
marching paths and their start points (red), and the classified contours over the raw
slice (apical orange, basal blue).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..errors import ParameterError
from .types import SliceResult

__all__ = ["APICAL_COLOUR", "BASAL_COLOUR", "stage_panels_figure"]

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
