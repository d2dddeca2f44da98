"""``airwayimg angles`` as a library call: spindle angles of a process folder, written.

:func:`measure_spindle_file` computes what the command writes; :func:`write_angles`
writes it, all files of one run published together (:class:`airwayimg.io.OutputBatch`).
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

__all__ = ["AnglesRun", "measure_spindle_file", "write_angles"]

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


def measure_spindle_file(process_dir, spindles_path, *, fmt="auto", units="um"):
    """What ``airwayimg angles`` computes: the angles of a spindle file and their summary.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (axis, geometry, contours).
    spindles_path : str or Path
        Spindle poles in any layout :func:`~.reading.read_spindles` reads.
    fmt : {'auto', 'poles', 'fiji', 'napari'}
    units : {'px', 'um'}

    Returns
    -------
    angles : DataFrame
        :func:`~.geometry.spindle_angles` of the file against the folder's axis
        (``angles.csv``).
    summary : dict
        The run's provenance (version, files, format, units, voxel size, counts) and
        :func:`~.statistics.angle_summary` (``angles_summary.json``).

    Raises
    ------
    AirwayImgError
        A bad folder or spindle file (one sentence naming it).
    """
    from .. import __version__
    from ..io import content_sha256

    pdir = Path(process_dir)
    axis, geometry, contours = read_process_dir(pdir)
    vox = geometry["voxel_size_um"]
    shape = geometry.get("stack_shape")
    field = None
    if shape is not None:  # the imaged box, x y z um: poles outside it are refused
        field = [(shape[2] - 1) * vox[2], (shape[1] - 1) * vox[1], (shape[0] - 1) * vox[0]]
    table = read_spindles(spindles_path, fmt=fmt, units=units, voxel_size_um=vox,
                          field_um=field)
    angles = spindle_angles(table, axis, contours=contours, z_step_um=float(vox[0]))
    meta = {
        "version": __version__,
        "process_dir": str(pdir),
        "spindles_file": str(spindles_path),
        "format": table.attrs.get("format", fmt),
        "units": units,
        "voxel_size_um": [float(v) for v in vox],
        "geometry_sha256": content_sha256(pdir / "geometry.json"),
        "axis_location": _AXIS_LOCATION,
        "contours_used": contours is not None,
        "n_outside_wall": int(angles["outside_wall"].sum()) if contours is not None else None,
        "n_radial_undefined": int((~angles["radial_defined"]).sum()),
        "n_beyond_axis_end": int(angles["beyond_axis_end"].sum()),
    }
    return angles, {**meta, **angle_summary(angles)}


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
    read_process_dir(pdir)  # not a process folder: refused before anything is locked
    inputs = [*(pdir / n for n in ("axis.csv", "geometry.json", "contours.csv")),
              Path(spindles_file)]
    with OutputBatch(out.parent, result=f"angles:{out.stem}", inputs=inputs,
                     command="angles") as batch:
        for f in files.values():  # a folder or an input in the way: refused before measuring
            batch.check(f)
        angles, summary = measure_spindle_file(pdir, spindles_file, fmt=fmt, units=units)
        figure = angle_histogram_figure(angles, summary=summary) if plot else None
        write_csv(angles, batch.path(files["angles"]), float_format="%.10g")
        write_json(summary, batch.path(files["summary"]))
        if figure is not None:
            write_png(figure, batch.path(files["plot"]))
    return AnglesRun(angles=angles, summary=summary, files=files)
