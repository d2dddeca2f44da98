"""Run the tissue model: initial tissue, then per time step tessellate, record, move, divide.

One step ``s = 0 .. steps - 1``:

1. tessellate the current tissue (:func:`.solver.tessellate_tissue`);
2. record the time-series row of step ``s`` (shapes from the polygons);
3. draw the division events of the step (``Poisson(division_rate)`` distinct random
   non-ghost mothers, shapes from the same polygons);
4. move every centre by one explicit Euler step and update H (:func:`.solver.advance`);
5. split each mother around its moved centre (:func:`.division.divide_cells`).

After the last step the final tissue is tessellated once more and recorded as step
``steps``.  One tessellation per step; the same parameters and seed give identical
results.  The initial lattice uses ``default_rng(seed)``, the division events an
independent child stream of ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from .. import __version__
from .._validate import check_choice, resolve_seed
from ..errors import ParameterError
from .division import divide_cells, draw_division_count
from .generation import Tissue, initial_tissue
from .geometry import shape_descriptors_batch
from .history import History
from .params import MODES, ModelParams
from .solver import advance, check_time_step, tessellate_tissue

__all__ = [
    "COMPARISON_COLUMNS",
    "ModelResult",
    "cells_frame",
    "compare_modes",
    "final_cells_mesh",
    "run_model",
]

#: Columns of ``comparison.csv`` (one row per division mode).
COMPARISON_COLUMNS = ("mode", "steps", "n_divisions", "n_cells_final", "L_over_H_initial",
                      "L_over_H_final", "L_over_H_ratio", "L_ratio", "H_ratio", "mean_q_final",
                      "fraction_elongated_final", "fraction_fixed_spindle",
                      "mean_division_to_axis_deg")


@dataclass
class ModelResult:
    """Everything a model run produces.

    Attributes
    ----------
    params : ModelParams
        The parameters of the run (``steps`` set to the steps actually run).
    tissue : Tissue
        Final tissue.
    tessellation : Tessellation
        Tessellation of the final tissue.
    q, long_axis_deg : (n,) ndarray of float
        Final aspect ratio and long-axis angle (degrees to +x, [0, 180)) of every cell.
    divisions : pandas.DataFrame
        One row per division (``divisions.csv``).
    timeseries : pandas.DataFrame
        One row per step 0..steps (``timeseries.csv``).
    summary : dict
        Every parameter, the version, the stability estimate and headline numbers
        (``summary.json``).
    """

    params: ModelParams
    tissue: Tissue
    tessellation: object
    q: np.ndarray
    long_axis_deg: np.ndarray
    divisions: pd.DataFrame
    timeseries: pd.DataFrame
    summary: dict


def _division_rng(seed) -> np.random.Generator:
    """Stream of the division events: a child of ``seed`` independent of the lattice's."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])


def run_model(params: ModelParams | None = None, *, steps: int | None = None,
              progress=None, tissue: Tissue | None = None) -> ModelResult:
    """Run the cell-based model of the unfolded epithelium.

    Parameters
    ----------
    params : ModelParams, optional
        Every model parameter (default :class:`ModelParams`).
    steps : int, optional
        Number of time steps (default ``params.steps``; >= 0).
    progress : callable, optional
        ``progress(done, total)`` after every step.
    tissue : Tissue, optional
        Start from this tissue instead of the lattice ``params`` describes.

    Returns
    -------
    ModelResult

    Raises
    ------
    ParameterError
        Negative ``steps`` or a ``dt`` above the stability limit.

    Examples
    --------
    >>> p = ModelParams(length_um=40, height_um=40, n_cells=16, division_rate=1.0, seed=3)
    >>> r = run_model(p, steps=5)
    >>> len(r.timeseries), int(r.timeseries.n_cells.iloc[-1]) == 16 + len(r.divisions)
    (6, True)
    """
    params = ModelParams() if params is None else params
    if steps is None:
        steps = params.steps
    # validates steps; a fresh seed is drawn now, so the one used is recorded
    params = replace(params, steps=steps, seed=resolve_seed("run_model", params.seed))
    steps = params.steps
    dt_max = check_time_step(params)
    rng = _division_rng(params.seed)
    if tissue is None:
        tissue = initial_tissue(params)
    hist = History()
    max_disp = 0.0
    for step in range(steps + 1):
        tess = tessellate_tissue(tissue, params)
        q, axis = shape_descriptors_batch(tess.polygons)
        hist.record(step, tissue, q, q0=params.q0)
        if step == steps:
            break
        real = np.flatnonzero(~tissue.is_ghost)
        k = draw_division_count(params.division_rate, real.size, rng)
        mothers = rng.choice(real, size=k, replace=False) if k else real[:0]
        moved, info = advance(tissue, tess, params)
        max_disp = max(max_disp, info.max_displacement_um)
        tissue, records = divide_cells(moved, mothers, q[mothers], axis[mothers], params, rng,
                                       step=step)
        hist.add_divisions(records)
        if progress is not None:
            progress(step + 1, steps)
    if progress is not None and steps == 0:
        progress(0, 0)
    ts = hist.timeseries()
    div = hist.divisions()
    summary = _summary(params, ts, div, dt_max, max_disp)
    return ModelResult(params=params, tissue=tissue, tessellation=tess, q=q, long_axis_deg=axis,
                       divisions=div, timeseries=ts, summary=summary)


def _summary(params, ts, div, dt_max, max_disp) -> dict:
    first, last = ts.iloc[0], ts.iloc[-1]

    def state(row):
        return {k: (int(row[k]) if k in ("step", "n_cells") else float(row[k]))
                for k in ts.columns}

    return {
        "airwayimg_version": __version__,
        "model": "ellipse-generated Voronoi cells, bulk + local configuration forces, "
                 "overdamped explicit Euler",
        "parameters": params.to_dict(),
        "units": {
            "length": "um", "time": "model time unit (one step = dt)",
            "force": "model force unit F (k in F/um, C in F, stretch in F per ghost column, "
                     "mu in um/(time x F))",
            "angles": "degrees to the longitudinal axis (+x)",
        },
        "steps": int(params.steps),
        "dt": float(params.dt),
        "dt_max_estimate": float(dt_max),
        "max_displacement_per_step_um": float(max_disp),
        "initial": state(first),
        "final": state(last),
        "L_over_H_ratio": float(last["L_over_H"] / first["L_over_H"]),
        "L_ratio": float(last["L_um"] / first["L_um"]),
        "H_ratio": float(last["H_um"] / first["H_um"]),
        "n_divisions": len(div),
        "fraction_fixed_spindle": float(div["elongated"].mean()) if len(div) else float("nan"),
        "mean_division_to_axis_deg": (float(div["division_to_axis_deg"].mean()) if len(div)
                                      else float("nan")),
    }


def _comparison_row(mode: str, res: ModelResult) -> dict:
    s = res.summary
    return {
        "mode": mode,
        "steps": s["steps"],
        "n_divisions": s["n_divisions"],
        "n_cells_final": s["final"]["n_cells"],
        "L_over_H_initial": s["initial"]["L_over_H"],
        "L_over_H_final": s["final"]["L_over_H"],
        "L_over_H_ratio": s["L_over_H_ratio"],
        "L_ratio": s["L_ratio"],
        "H_ratio": s["H_ratio"],
        "mean_q_final": s["final"]["mean_q"],
        "fraction_elongated_final": s["final"]["fraction_elongated"],
        "fraction_fixed_spindle": s["fraction_fixed_spindle"],
        "mean_division_to_axis_deg": s["mean_division_to_axis_deg"],
    }


def compare_modes(params: ModelParams | None = None, *, steps: int | None = None,
                  progress=None, modes=MODES) -> tuple[dict, pd.DataFrame]:
    """Run the same tissue and seed once per division mode (oriented vs random).

    Parameters
    ----------
    params : ModelParams, optional
        Shared parameters; ``mode`` is overridden per run.
    steps : int, optional
        Steps of each run (default ``params.steps``).
    progress : callable, optional
        ``progress(done, total)`` over all runs together.
    modes : sequence of str
        Modes to run (default both).

    Returns
    -------
    results : dict
        ``mode -> ModelResult``.
    comparison : pandas.DataFrame
        One row per mode, columns :data:`COMPARISON_COLUMNS`; ``L_over_H_ratio`` is the
        tube elongation final/initial L/H.
    """
    params = ModelParams() if params is None else params
    # one seed for every mode (the same tissue), drawn fresh when params.seed is None
    params = replace(params, seed=resolve_seed("compare_modes", params.seed))
    steps = params.steps if steps is None else steps
    if len(modes) == 0:
        raise ParameterError("compare_modes: modes is empty")
    for m in modes:
        check_choice("compare_modes", "mode", m, MODES)
    results, rows = {}, []
    for i, m in enumerate(modes):
        sub = None
        if progress is not None:
            def sub(done, total, _i=i):
                progress(_i * total + done, len(modes) * total)
        res = run_model(replace(params, mode=m), steps=steps, progress=sub)
        results[m] = res
        rows.append(_comparison_row(m, res))
    return results, pd.DataFrame.from_records(rows, columns=list(COMPARISON_COLUMNS))


def cells_frame(result: ModelResult) -> pd.DataFrame:
    """Final cells as a table: cell_id, x_um, y_um, is_ghost, area_um2, q, long_axis_deg."""
    t = result.tissue
    return pd.DataFrame({
        "cell_id": t.cell_id,
        "x_um": t.centers[:, 0],
        "y_um": t.centers[:, 1],
        "is_ghost": t.is_ghost,
        "area_um2": np.asarray(result.tessellation.areas, dtype=float),
        "q": result.q,
        "long_axis_deg": result.long_axis_deg,
    })


def final_cells_mesh(result: ModelResult):
    """The final cells as a ``meshio.Mesh`` of polygons in the plane z = 0.

    Polygons are grouped into one ``polygon`` cell block per vertex count (VTK stores
    mixed sizes fine; meshio reads them back as blocks).  Cell data per cell:
    ``cell_id``, ``q``, ``long_axis_deg``, ``is_ghost`` (0/1) and ``area_um2``.  Points
    are ``(x_um, y_um, 0)``; a polygon crossing the periodic seam is drawn unwrapped
    around its centre (it reaches just beyond ``[0, H)``).

    Parameters
    ----------
    result : ModelResult

    Returns
    -------
    meshio.Mesh
    """
    import meshio

    polys = result.tessellation.polygons
    t = result.tissue
    sizes = np.array([len(p) for p in polys])
    points, offset = [], 0
    start = np.zeros(len(polys), dtype=np.int64)
    for i, p in enumerate(polys):
        start[i] = offset
        points.append(np.asarray(p, dtype=float))
        offset += len(p)
    pts = np.vstack(points)
    pts = np.column_stack([pts, np.zeros(len(pts))])
    cells = []
    data = {"cell_id": [], "q": [], "long_axis_deg": [], "is_ghost": [], "area_um2": []}
    areas = np.asarray(result.tessellation.areas, dtype=float)
    for m in np.unique(sizes):
        idx = np.flatnonzero(sizes == m)
        conn = start[idx, None] + np.arange(m)[None, :]
        cells.append(("polygon", conn))
        data["cell_id"].append(t.cell_id[idx].astype(np.int64))
        data["q"].append(result.q[idx].astype(float))
        data["long_axis_deg"].append(result.long_axis_deg[idx].astype(float))
        data["is_ghost"].append(t.is_ghost[idx].astype(np.int64))
        data["area_um2"].append(areas[idx])
    return meshio.Mesh(pts, cells, cell_data=data)
