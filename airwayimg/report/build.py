"""Collect the sections of a process folder and write the report (``airwayimg report``)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ParameterError
from ..io import (
    SERIES_FILE,
    OutputBatch,
    content_sha256,
    find_surfaces_mesh,
    folder_file,
    frame_dir,
    read_csv_table,
    read_process_dir,
    read_series_dir,
    write_bytes,
)
from .page import report_html
from .results import SECTION_IDS, SERIES_SECTION_IDS, Report, ReportResult
from .sections import (
    _qc_paths,
    _section_angles,
    _section_axis,
    _section_input,
    _section_model,
    _section_profile,
    _section_stages,
    _section_surfaces,
    _section_time,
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
        ``model/`` optional). For a time series (``series.json``): the sections of its
        first frame, the angles and model of the folder, and the time section
        (``timeseries.csv``, ``kymograph.csv``, ``spindle_dynamics.csv``).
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
    from ..reconstruct.types import AXIS_COLUMNS

    d = Path(process_dir)
    series = None
    frame_d = d  # where the single-stack sections read: the folder, or a series' frame
    if folder_file(d, SERIES_FILE) is not None:
        series = read_series_dir(d)  # one-sentence errors
        frame_d = frame_dir(d, series["frames"][0])
    axis, geometry, _ = read_process_dir(frame_d)  # validates the folder; one-sentence errors
    axis_frame = read_csv_table(frame_d / "axis.csv", numeric=AXIS_COLUMNS)
    if "s_um" not in axis_frame.columns:
        axis_frame["s_um"] = axis.s_um
    files = {
        "geometry.json": True,
        "axis.csv": True,
        "contours.csv": folder_file(frame_d, "contours.csv") is not None,
        "mesh": find_surfaces_mesh(frame_d, geometry) is not None,
        "QC panels": bool(_qc_paths(frame_d, geometry)),
        "angles.csv": folder_file(d, "angles.csv") is not None,
        "model/": (d / "model").is_dir(),
    }
    if series is not None:
        files = {f"{k} (frame {series['frames'][0]})" if k in ("geometry.json", "axis.csv",
                 "contours.csv", "mesh", "QC panels") else k: v for k, v in files.items()}
        for name in (SERIES_FILE, "timeseries.csv", "kymograph.csv", "spindle_dynamics.csv"):
            files[name] = folder_file(d, name) is not None
    # the process result the angles and the model must have been made from: the angles
    # record the folder's geometry.json (a series: its series.json), the model the
    # geometry.json it was run on (a series: the first frame's)
    angles_sha256 = content_sha256(d / (SERIES_FILE if series is not None else "geometry.json"))
    model_sha256 = content_sha256(frame_d / "geometry.json")
    total = len(SECTION_IDS if series is None else SERIES_SECTION_IDS)
    done = 0

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    sections = [_section_input(frame_d, geometry, files)]
    tick()
    sections.append(_section_stages(frame_d, geometry))
    tick()
    sections.append(_section_surfaces(frame_d, geometry, render_3d, render_timeout_s))
    tick()
    sections.append(_section_axis(frame_d, geometry, axis))
    tick()
    sections.append(_section_profile(frame_d, axis_frame))
    tick()
    ang_section, angles = _section_angles(d, angles_sha256)
    sections.append(ang_section)
    tick()
    sections.append(_section_model(d, angles, model_sha256))
    tick()
    if series is not None:
        frame = series["frames"][0]
        for sec in sections[:5]:
            sec.notes.insert(0, f"Frame {frame} of the time-lapse ({frame_d}).")
        for sec in sections:  # hints name the series' folder and frame 0's geometry
            sec.absent = [
                a.replace(f"--out {frame_d} ", f"--out {d} ")
                .replace(f"--qc {frame_d / 'qc'}", f"--qc {d / 'qc'}")
                .replace(f"--geometry {d / 'geometry.json'}",
                         f"--geometry {frame_d / 'geometry.json'}")
                for a in sec.absent
            ]
        sections.append(_section_time(d, series))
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
    error nothing is written, and a re-run replaces the earlier report as a whole (its
    figures that this report does not draw are removed). The report reads only files
    inside ``process_dir``; angles or a model run made from an earlier process result of
    the folder are shown as stale, not mixed in.
    """
    d = Path(process_dir)
    out = Path(output) if output is not None else d / "report.html"
    if out.suffix.lower() not in (".html", ".htm"):
        raise ParameterError(f"report: output {out} must end in .html or .htm")
    if out.is_dir():
        raise ParameterError(f"report: output {out} is a folder; give an .html file name")
    fig_dir = out.with_name(out.stem + "_figures")
    # not a process folder: refused before anything is locked or created
    names = ["geometry.json", "axis.csv", "contours.csv", "angles.csv", "angles_summary.json",
             "model"]
    if folder_file(d, SERIES_FILE) is not None:
        series = read_series_dir(d)
        read_process_dir(frame_dir(d, series["frames"][0]))
        names += [SERIES_FILE, "timeseries.csv", "kymograph.csv", "spindle_dynamics.csv"]
    else:
        read_process_dir(d)
    inputs = [d / n for n in names]
    paths = {}
    with OutputBatch(out.parent, result=f"report:{out.stem}", inputs=inputs,
                     command="report") as batch:
        batch.check(out)
        batch.check(fig_dir / "figure.png")
        report = collect_report(
            d, render_3d=render_3d, render_timeout_s=render_timeout_s, progress=progress
        )
        text = report_html(report)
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
