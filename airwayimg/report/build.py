"""Collect the sections of a process folder and write the report (``airwayimg report``)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..errors import ParameterError
from ..io import OutputBatch, find_surfaces_mesh, read_process_dir, write_bytes
from .page import report_html
from .results import SECTION_IDS, Report, ReportResult
from .sections import (
    _qc_paths,
    _section_angles,
    _section_axis,
    _section_input,
    _section_model,
    _section_profile,
    _section_stages,
    _section_surfaces,
)

__all__ = ["build_report", "collect_report"]


def collect_report(
    process_dir, *, render_3d: bool = True, render_timeout_s: float = 300.0, progress=None
) -> Report:
    """Build every section (tables and PNG figures) of the report of a folder; writes nothing.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (``geometry.json`` and ``axis.csv``
        required; ``contours.csv``, the mesh, QC panels, ``angles.csv`` and
        ``model/`` optional).
    render_3d : bool
        Render the 3-D surfaces with pyvista (off-screen, in a child process).
    render_timeout_s : float
        Seconds the rendering may take before it is reported unavailable.
    progress : callable(done, total), optional

    Returns
    -------
    Report

    Raises
    ------
    AirwayImgError
        The folder is not a process output folder (named file missing or malformed).
    """
    d = Path(process_dir)
    axis, geometry, _ = read_process_dir(d)  # validates the folder; one-sentence errors
    axis_frame = pd.read_csv(d / "axis.csv")
    if "s_um" not in axis_frame.columns:
        axis_frame["s_um"] = axis.s_um
    files = {
        "geometry.json": True,
        "axis.csv": True,
        "contours.csv": (d / "contours.csv").is_file(),
        "mesh": find_surfaces_mesh(d, geometry) is not None,
        "QC panels": bool(_qc_paths(d, geometry)),
        "angles.csv": (d / "angles.csv").is_file(),
        "model/": (d / "model").is_dir(),
    }
    total = len(SECTION_IDS)
    done = 0

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    sections = [_section_input(d, geometry, files)]
    tick()
    sections.append(_section_stages(d, geometry))
    tick()
    sections.append(_section_surfaces(d, geometry, render_3d, render_timeout_s))
    tick()
    sections.append(_section_axis(d, geometry, axis))
    tick()
    sections.append(_section_profile(d, axis_frame))
    tick()
    ang_section, angles = _section_angles(d)
    sections.append(ang_section)
    tick()
    sections.append(_section_model(d, angles))
    tick()
    return Report(process_dir=d, sections=sections)


def build_report(
    process_dir,
    *,
    output=None,
    render_3d: bool = True,
    render_timeout_s: float = 300.0,
    progress=None,
) -> ReportResult:
    """Write the HTML report of a process folder and its figures as PNGs beside it.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (may also hold ``angles.csv`` and a
        ``model/`` folder).
    output : str or Path, optional
        HTML file (``.html`` or ``.htm``); default ``process_dir/report.html``. The
        figures go to ``<stem>_figures/`` beside it.
    render_3d : bool
        Render the 3-D surfaces with pyvista (off-screen).
    render_timeout_s : float
        Seconds the 3-D rendering may take.
    progress : callable(done, total), optional

    Returns
    -------
    ReportResult

    Raises
    ------
    AirwayImgError
        Not a process folder (no ``geometry.json`` / ``axis.csv``, or malformed).
    ParameterError
        ``output`` does not end in .html/.htm.

    Notes
    -----
    Files are published all together (:class:`airwayimg.io.OutputBatch`): on an
    error nothing is written. PNGs left in the figures folder by an earlier report
    and not produced now are not deleted.
    """
    d = Path(process_dir)
    out = Path(output) if output is not None else d / "report.html"
    if out.suffix.lower() not in (".html", ".htm"):
        raise ParameterError(f"report: output {out} must end in .html or .htm")
    if out.is_dir():
        raise ParameterError(f"report: output {out} is a folder; give an .html file name")
    report = collect_report(
        d, render_3d=render_3d, render_timeout_s=render_timeout_s, progress=progress
    )
    text = report_html(report)
    fig_dir = out.with_name(out.stem + "_figures")
    paths = {}
    with OutputBatch() as batch:
        for f in report.figures:
            paths[f.name] = fig_dir / f.name
            write_bytes(f.png, batch.path(paths[f.name]))
        write_bytes(text.encode("utf-8"), batch.path(out))
    return ReportResult(
        html_path=out,
        figure_paths=paths,
        present=[s.id for s in report.sections if s.present],
        absent={s.id: list(s.absent) for s in report.sections if s.absent},
        report=report,
    )
