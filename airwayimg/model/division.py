"""Cell division: Poisson events, the fixed-spindle / random angle rule, daughter placement.

Per time step the number of division events is ``Poisson(division_rate)`` (the text:
rate 0.1 per time step over the tissue).  Each event picks a different random
non-ghost cell.  The mother's aspect ratio ``q`` and long axis come from its Voronoi
polygon (:func:`airwayimg.model.geometry.shape_descriptors_batch`).

Angle rule (method text, "Orientated cell divisions")
----------------------------------------------------
* ``mode='oriented'``: an *elongated* cell (``q > q0``, a fixed spindle) divides at
  ``theta = long-axis angle + eta``, ``eta ~ N(0, sigma)``; a *round* cell
  (``q <= q0``) at ``theta ~ U[0, 180)`` degrees.
* ``mode='random'`` (the control): every ``theta ~ U[0, 180)``.

Angles are measured from +x, the longitudinal axis of the tube, and reported in
``[0, 180)``; ``division_to_axis_deg`` folds them to ``[0, 90]``.  The two daughters
sit at ``c +- offset (cos theta, sin theta)`` around the mother's centre ``c``,
both with the standard ellipse; the first keeps the mother's ``cell_id``, the second
gets the tissue's ``next_id``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .._validate import check_choice, check_positive, check_range
from .generation import Tissue
from .geometry import shape_descriptors_batch
from .params import MODES, ModelParams

__all__ = [
    "DIVISION_COLUMNS",
    "cell_shapes",
    "divide_cells",
    "division_angles",
    "divisions_frame",
    "draw_division_count",
    "fold_to_axis",
]

#: Columns of ``divisions.csv``, in order.
DIVISION_COLUMNS = (
    "step",
    "cell_id",
    "q",
    "long_axis_deg",
    "division_deg",
    "division_to_axis_deg",
    "elongated",
)


def fold_to_axis(angle_deg) -> np.ndarray:
    """Fold an undirected angle to the axis into ``[0, 90]`` degrees.

    Examples
    --------
    >>> fold_to_axis([10.0, 170.0, 95.0, -20.0])
    array([10., 10., 85., 20.])
    """
    d = np.mod(np.asarray(angle_deg, dtype=float), 180.0)
    return np.minimum(d, 180.0 - d)


def division_angles(q, long_axis_deg, *, q0: float = 1.53, sigma_deg: float = 15.0,
                    mode: str = "oriented", rng=None) -> tuple[np.ndarray, np.ndarray]:
    """Division angles of cells with aspect ratios ``q`` and long axes ``long_axis_deg``.

    Parameters
    ----------
    q : (k,) array_like of float
        Aspect ratios (>= 1).
    long_axis_deg : (k,) array_like of float
        Long-axis angles to +x, degrees.
    q0 : float
        Elongation threshold: ``q > q0`` is a fixed spindle.
    sigma_deg : float
        Standard deviation of the fixed-spindle noise, degrees.
    mode : {'oriented', 'random'}
    rng : numpy.random.Generator or int, optional
        Source of randomness (a seed is passed to ``np.random.default_rng``).

    Returns
    -------
    division_deg : (k,) ndarray of float
        Division angles in ``[0, 180)`` degrees.
    elongated : (k,) ndarray of bool
        ``q > q0`` (recorded in both modes; only used by ``oriented``).

    Raises
    ------
    ParameterError
        Bad ``mode``, ``q0 < 1`` or ``sigma_deg < 0``.

    Examples
    --------
    >>> ang, el = division_angles([2.0, 2.0], [30.0, 30.0], sigma_deg=0.0, rng=0)
    >>> ang.tolist(), el.tolist()
    ([30.0, 30.0], [True, True])
    """
    check_choice("division_angles", "mode", mode, MODES)
    check_range("division_angles", "q0", q0, 1.0, None)
    check_positive("division_angles", "sigma_deg", sigma_deg, allow_zero=True)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    q = np.atleast_1d(np.asarray(q, dtype=float))
    axis = np.atleast_1d(np.asarray(long_axis_deg, dtype=float))
    elongated = q > q0
    # Draw both kinds for every cell so the stream of random numbers does not depend
    # on which cells are elongated (same seed -> comparable runs across modes).
    uniform = rng.uniform(0.0, 180.0, size=q.shape)
    noise = rng.normal(0.0, sigma_deg, size=q.shape) if sigma_deg > 0 else np.zeros(q.shape)
    ang = np.where(elongated, axis + noise, uniform) if mode == "oriented" else uniform
    ang = np.mod(ang, 180.0)
    ang[ang >= 180.0] = 0.0
    return ang, elongated


def draw_division_count(rate: float, n_real: int, rng) -> int:
    """Number of dividing cells this step: ``Poisson(rate)``, at most ``n_real``."""
    return int(min(rng.poisson(rate), n_real))


def divide_cells(tissue: Tissue, mothers, q, long_axis_deg, params: ModelParams, rng, *,
                 step: int = 0) -> tuple[Tissue, list[dict]]:
    """Split the cells ``mothers`` into two daughters each.

    Parameters
    ----------
    tissue : Tissue
        State whose centres are the mothers' current positions (not modified).
    mothers : (k,) array_like of int
        Row indices of distinct non-ghost cells.
    q, long_axis_deg : (k,) array_like of float
        Shape of each mother (from its polygon).
    params : ModelParams
        Uses ``q0``, ``sigma_deg``, ``mode``, ``daughter_offset_um``.
    rng : numpy.random.Generator
    step : int
        Time step recorded in the table.

    Returns
    -------
    tissue : Tissue
        With ``k`` more cells (new daughters appended, ids from ``next_id``).
    records : list of dict
        One row per division with the keys of :data:`DIVISION_COLUMNS`.
    """
    mothers = np.asarray(mothers, dtype=np.intp)
    if mothers.size == 0:
        return tissue, []
    ang, elong = division_angles(q, long_axis_deg, q0=params.q0, sigma_deg=params.sigma_deg,
                                 mode=params.mode, rng=rng)
    th = np.deg2rad(ang)
    off = params.daughter_offset_um * np.column_stack([np.cos(th), np.sin(th)])
    c = tissue.centers.copy()
    mother_xy = c[mothers].copy()
    c[mothers] = mother_xy + off
    new_xy = mother_xy - off
    k = mothers.size
    new_ids = tissue.next_id + np.arange(k)
    centers = np.vstack([c, new_xy])
    side = np.concatenate([tissue.ghost_side, np.zeros(k, dtype=np.int8)])
    ids = np.concatenate([tissue.cell_id, new_ids])
    out = Tissue(centers=centers, ghost_side=side, cell_id=ids,
                 height_um=tissue.height_um, ghost_width_um=tissue.ghost_width_um,
                 next_id=int(tissue.next_id + k)).with_centers(centers)
    axis = np.mod(np.asarray(long_axis_deg, dtype=float), 180.0)
    records = [
        {
            "step": int(step),
            "cell_id": int(tissue.cell_id[m]),
            "q": float(qq),
            "long_axis_deg": float(la),
            "division_deg": float(a),
            "division_to_axis_deg": float(fold_to_axis(a)),
            "elongated": bool(e),
        }
        for m, qq, la, a, e in zip(
            mothers, np.asarray(q, dtype=float), axis, ang, elong, strict=True
        )
    ]
    return out, records


def divisions_frame(records) -> pd.DataFrame:
    """The divisions table (columns :data:`DIVISION_COLUMNS`, right dtypes even when empty)."""
    df = pd.DataFrame.from_records(list(records), columns=list(DIVISION_COLUMNS))
    return df.astype(
        {
            "step": "int64",
            "cell_id": "int64",
            "q": "float64",
            "long_axis_deg": "float64",
            "division_deg": "float64",
            "division_to_axis_deg": "float64",
            "elongated": "bool",
        }
    )


def cell_shapes(tess) -> tuple[np.ndarray, np.ndarray]:
    """``(q, long_axis_deg)`` of every polygon of a tessellation."""
    return shape_descriptors_batch(tess.polygons)
