"""``airwayimg angles`` as a library call: spindle angles of a process folder, written.

All files of one run are published together (:class:`airwayimg.io.OutputBatch`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..errors import ParameterError
from ..io import OutputBatch, read_process_dir, write_csv, write_json, write_png
from .figures import angle_histogram_figure
from .geometry import spindle_angles
from .reading import read_spindles
from .statistics import angle_summary

__all__ = ["AnglesRun", "write_angles"]

#: How the foot point on the axis is found (recorded in the summary).
_AXIS_LOCATION = (
    "nearest point on the axis: polyline foot refined on the cubic Hermite curve through "
    "the stations and their tangents"
)


@dataclass
class AnglesRun:
    """What :func:`write_angles` computed and wrote.

    Attributes
    ----------
    angles : DataFrame
        ``angles.csv`` (:func:`~.geometry.spindle_angles`).
    summary : dict
        ``<stem>_summary.json``: the run's inputs and counts, then
        :func:`~.statistics.angle_summary`.
    files : dict of str -> Path
        ``'angles'``, ``'summary'`` and (with ``plot``) ``'plot'``.
    """

    angles: pd.DataFrame
    summary: dict
    files: dict = field(default_factory=dict)


def write_angles(
    process_dir, spindles_file, *, fmt: str = "auto", units: str = "um", output=None, plot=None
) -> AnglesRun:
    """Measure the spindles of a file against the axis of a process folder; write the tables.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (``axis.csv``, ``geometry.json``, and
        ``contours.csv`` for ``outside_wall``).
    spindles_file : str or Path
        Spindle poles (:func:`~.reading.read_spindles`).
    fmt, units : str, optional
        Layout and coordinate units of ``spindles_file``.
    output : str or Path, optional
        The angles table (default ``process_dir/angles.csv``); the summary
        ``<stem>_summary.json`` is written beside it.
    plot : str or Path, optional
        A ``.png`` of the angle histograms with the random-orientation density.

    Returns
    -------
    AnglesRun

    Raises
    ------
    ParameterError
        An output path is the spindle file itself, or ``plot`` is not a ``.png``.
    AirwayImgError
        The folder or the spindle file is missing or malformed (named in the message).
    """
    pdir = Path(process_dir)
    out = Path(output) if output else pdir / "angles.csv"
    files = {"angles": out, "summary": out.with_name(out.stem + "_summary.json")}
    if plot:
        files["plot"] = Path(plot)
    src = Path(spindles_file).resolve()
    if any(p.resolve() == src for p in files.values()):
        raise ParameterError(
            f"angles: an output path is the spindle file {spindles_file}; pick another "
            "-o/--plot"
        )
    if plot and Path(plot).suffix.lower() != ".png":
        raise ParameterError(f"angles: --plot {plot} must end in .png")
    from .. import __version__

    axis, geometry, contours = read_process_dir(pdir)
    vox = geometry["voxel_size_um"]
    table = read_spindles(spindles_file, fmt=fmt, units=units, voxel_size_um=vox)
    angles = spindle_angles(table, axis, contours=contours, z_step_um=float(vox[0]))
    stats = angle_summary(angles)
    summary = {
        "version": __version__,
        "process_dir": str(pdir),
        "spindles_file": str(spindles_file),
        "format": table.attrs.get("format", fmt),
        "units": units,
        "voxel_size_um": [float(v) for v in vox],
        "axis_location": _AXIS_LOCATION,
        "contours_used": contours is not None,
        "n_outside_wall": int(angles["outside_wall"].sum()) if contours is not None else None,
        "n_radial_undefined": int((~angles["radial_defined"]).sum()),
        "n_beyond_axis_end": int(angles["beyond_axis_end"].sum()),
        **stats,
    }
    figure = angle_histogram_figure(angles, summary=stats) if plot else None
    with OutputBatch() as batch:
        write_csv(angles, batch.path(files["angles"]), float_format="%.10g")
        write_json(summary, batch.path(files["summary"]))
        if figure is not None:
            write_png(figure, batch.path(files["plot"]))
    return AnglesRun(angles=angles, summary=summary, files=files)
