"""``airwayimg angles`` as a library call: the spindle angles of a process folder."""

from __future__ import annotations

from pathlib import Path

from ..io import read_process_dir
from .geometry import spindle_angles
from .reading import read_spindles
from .statistics import angle_summary

__all__ = ["measure_spindle_file"]

#: How the foot point on the axis is found (recorded in the summary).
_AXIS_LOCATION = (
    "nearest point on the axis: polyline foot refined on the cubic Hermite curve through "
    "the stations and their tangents"
)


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
        :func:`~.statistics.angle_summary` (``angles_summary.json``) over every spindle,
        and per branch of the axis tree under ``by_branch`` (a list, one entry per
        branch holding spindles).

    Raises
    ------
    AirwayImgError
        A bad folder or spindle file (one sentence naming it).
    """
    from .. import __version__

    pdir = Path(process_dir)
    axis, geometry, contours = read_process_dir(pdir)
    vox = geometry["voxel_size_um"]
    table = read_spindles(spindles_path, fmt=fmt, units=units, voxel_size_um=vox)
    angles = spindle_angles(table, axis, contours=contours, z_step_um=float(vox[0]))
    meta = {
        "version": __version__,
        "process_dir": str(pdir),
        "spindles_file": str(spindles_path),
        "format": table.attrs.get("format", fmt),
        "units": units,
        "voxel_size_um": [float(v) for v in vox],
        "axis_location": _AXIS_LOCATION,
        "contours_used": contours is not None,
        "n_outside_wall": int(angles["outside_wall"].sum()) if contours is not None else None,
        "n_radial_undefined": int((~angles["radial_defined"]).sum()),
        "n_beyond_axis_end": int(angles["beyond_axis_end"].sum()),
        "n_branches": int(axis.n_branches),
        "n_near_branch_point": int(angles["near_branch_point"].sum()),
    }
    # the summary of every branch's spindles too (each against its own branch)
    by_branch = []
    for bid, sub in angles.groupby("branch_id", sort=True):
        by_branch.append({"branch_id": int(bid), "n_spindles": int(len(sub)),
                          **angle_summary(sub)})
    return angles, {**meta, **angle_summary(angles), "by_branch": by_branch}
