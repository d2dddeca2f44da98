"""``airwayimg model`` as a library call: run the model and write its files.

All files of one run are published together (:class:`airwayimg.io.OutputBatch`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..io import OutputBatch, write_csv, write_json, write_mesh, write_png
from .figures import timeseries_figure, tissue_figure
from .params import MODES, ModelParams
from .run import ModelResult, compare_modes, final_cells_mesh, run_model

__all__ = ["MODEL_FILES", "ModelRun", "write_model_run"]

#: The files of a model folder (``comparison.csv`` only with ``compare=True``).
MODEL_FILES = (
    "divisions.csv",
    "timeseries.csv",
    "cells_final.vtk",
    "tissue_final.png",
    "timeseries.png",
    "comparison.csv",
    "summary.json",
)


@dataclass
class ModelRun:
    """What :func:`write_model_run` ran and wrote.

    Attributes
    ----------
    result : ModelResult
        The run in ``params.mode``.
    control : ModelResult or None
        The run in the other mode (``compare=True``), same tissue and seed.
    comparison : DataFrame or None
        ``comparison.csv`` (one row per mode).
    summary : dict
        ``summary.json``: the run's summary, the geometry file it came from and the
        comparison rows.
    files : dict of str -> Path
        File name -> path written.
    """

    result: ModelResult
    control: ModelResult | None
    comparison: pd.DataFrame | None
    summary: dict
    files: dict = field(default_factory=dict)


def write_model_run(
    params: ModelParams,
    out_dir,
    *,
    compare: bool = False,
    geometry_file=None,
    progress=None,
    branch_id: int | None = None,
) -> ModelRun:
    """Run the model and write its folder: tables, final cells, figures, summary.

    Parameters
    ----------
    params : ModelParams
        Every model parameter (``seed=None`` draws one; the summary records it).
    out_dir : str or Path
        Output folder (created).
    compare : bool, optional
        Also run the other division mode with the same tissue and seed and write
        ``comparison.csv`` (oriented vs random tube elongation L/H).
    geometry_file : str or Path, optional
        The ``geometry.json`` the dimensions came from (recorded in the summary).
    branch_id : int, optional
        The branch of that geometry's axis tree the dimensions are of (recorded in the
        summary as ``branch_id``).
    progress : callable(done, total), optional
        Called after each step (over both runs with ``compare``).

    Returns
    -------
    ModelRun

    Raises
    ------
    ParameterError
        A bad parameter (e.g. ``dt`` above the stability limit).

    Examples
    --------
    >>> import tempfile
    >>> p = ModelParams(length_um=40, height_um=40, n_cells=16, steps=2, seed=1)
    >>> run = write_model_run(p, tempfile.mkdtemp())
    >>> sorted(run.files) == sorted(set(MODEL_FILES) - {"comparison.csv"})
    True
    """
    from ..io import content_sha256

    out = Path(out_dir)
    files = {name: out / name for name in MODEL_FILES}
    if not compare:
        del files["comparison.csv"]
    publication = OutputBatch(out, result="model", command="model",
                              inputs=[geometry_file] if geometry_file is not None else [])
    with publication as batch:
        for f in files.values():  # refused now, not after the run: a folder or an input
            batch.check(f)
        return _run_and_write(params, files, batch, compare=compare,
                              geometry_file=geometry_file, progress=progress,
                              branch_id=branch_id,
                              geometry_sha256=(None if geometry_file is None
                                               else content_sha256(geometry_file)))


def _run_and_write(params, files, batch, *, compare, geometry_file, progress, branch_id,
                   geometry_sha256):
    if compare:
        other = next(m for m in MODES if m != params.mode)
        results, comparison = compare_modes(params, progress=progress, modes=(params.mode, other))
        result, control = results[params.mode], results[other]
    else:
        result = run_model(params, progress=progress)
        control, comparison = None, None
    summary = dict(result.summary)
    summary["geometry"] = None if geometry_file is None else str(geometry_file)
    summary["geometry_sha256"] = geometry_sha256
    summary["branch_id"] = None if branch_id is None else int(branch_id)
    if comparison is not None:
        summary["comparison"] = comparison.to_dict(orient="records")
    others = {control.params.mode: control} if control is not None else None
    figures = {
        "tissue_final.png": tissue_figure(result),
        "timeseries.png": timeseries_figure(result, others=others),
    }
    write_csv(result.divisions, batch.path(files["divisions.csv"]))
    write_csv(result.timeseries, batch.path(files["timeseries.csv"]))
    vtk = files["cells_final.vtk"]
    write_mesh(final_cells_mesh(result), vtk, tmp_path=batch.path(vtk))
    for name, fig in figures.items():
        write_png(fig, batch.path(files[name]))
    if comparison is not None:
        write_csv(comparison, batch.path(files["comparison.csv"]))
    write_json(summary, batch.path(files["summary.json"]))
    return ModelRun(result=result, control=control, comparison=comparison, summary=summary,
                    files=files)
