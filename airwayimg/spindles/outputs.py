"""``airwayimg angles`` as a library call: spindle angles of a process folder, written.

:func:`measure_spindle_file` computes what the command writes; :func:`write_angles`
writes it, all files of one run published together (:class:`airwayimg.io.OutputBatch`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .._validate import check_range
from ..errors import ParameterError, SpindleFileError
from ..io import OutputBatch, read_json, read_process_dir, write_csv, write_json, write_png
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
        ``'angles'``, ``'summary'`` and (with ``plot``) ``'plot'``; for a time series
        also ``'dynamics'`` and ``'dynamics_summary'``.
    dynamics : DataFrame or None
        Time series: ``spindle_dynamics.csv`` (:func:`~.dynamics.spindle_dynamics`).
    dynamics_summary : dict or None
        Time series: ``spindle_dynamics_summary.json``
        (:func:`~.dynamics.dynamics_summary`).
    """

    angles: pd.DataFrame
    summary: dict
    files: dict = field(default_factory=dict)
    dynamics: pd.DataFrame | None = None
    dynamics_summary: dict | None = None


def _time_min(frames, interval):
    frames = np.asarray(frames, float)
    return frames * interval if interval is not None else np.full(len(frames), np.nan)


def _with_time(angles, frames, interval):
    """``angles`` with ``time_min`` right after its ``frame`` column."""
    out = angles.copy()
    out.insert(int(out.columns.get_loc("frame")) + 1, "time_min", _time_min(frames, interval))
    return out


def _measure_series(pdir, spindles_path, fmt, units):
    """Angles of every observation against the axis of its own frame (a series folder)."""
    from ..io import frame_dir, read_series_dir

    series = read_series_dir(pdir)
    vox = series["voxel_size_um"]
    first = read_json(frame_dir(pdir, series["frames"][0]) / "geometry.json") \
        if (frame_dir(pdir, series["frames"][0]) / "geometry.json").is_file() else {}
    table = read_spindles(spindles_path, fmt=fmt, units=units, voxel_size_um=vox,
                          field_um=_field_um(first))
    if "frame" not in table.columns:
        raise SpindleFileError(
            f"{spindles_path}: has no frame of each spindle (a 'frame' or 't' column, Fiji's "
            f"'Frame', napari's axis-0), but {pdir} is a time series of "
            f"{len(series['frames'])} frames"
        )
    known = set(series["frames"])
    frames = table["frame"].to_numpy(int)
    unknown = np.flatnonzero(~np.isin(frames, sorted(known)))
    if unknown.size:
        i = int(unknown[0])
        raise SpindleFileError(
            f"{spindles_path}: spindle {table['spindle_id'].iloc[i]!s} (row {i + 1}) is in frame "
            f"{frames[i]}, which {pdir} has no result for (frames {min(known)}-{max(known)})"
        )
    linked = None
    if table.attrs.get("format") in ("fiji", "napari") and not table.attrs.get("ids_from_file"):
        # no track ids in the file: join consecutive frames' observations into tracks
        from .dynamics import LINK_DISTANCE_UM, link_tracks

        drift = {}
        ts_path = Path(pdir) / "timeseries.csv"
        if ts_path.is_file():
            ts = pd.read_csv(ts_path)
            drift = {int(r.frame): (r.drift_x_um, r.drift_y_um, r.drift_z_um)
                     for r in ts.itertuples()}
        attrs = dict(table.attrs)
        table = link_tracks(table, drift)
        table.attrs.update(attrs)
        linked = (f"the file has no track ids: observations of consecutive frames joined by "
                  f"the nearest midpoint in the tissue frame, within {LINK_DISTANCE_UM:g} um "
                  "(spindle_id = track, pair_id = the file's pair)")
    parts, n_branches = [], 0
    for f in sorted(set(frames.tolist())):
        rows = np.flatnonzero(frames == f)
        axis, geometry, contours = read_process_dir(frame_dir(pdir, f))
        n_branches = max(n_branches, int(axis.n_branches))
        part = spindle_angles(table.iloc[rows], axis, contours=contours,
                              z_step_um=float(geometry["voxel_size_um"][0]))
        part.index = rows
        parts.append(part)
    angles = pd.concat(parts).sort_index().reset_index(drop=True)
    series = {**series, "_tracks_linked": linked}
    return table, angles, series, contours is not None, n_branches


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
    angles, summary, _, _ = _measure(process_dir, spindles_path, fmt=fmt, units=units)
    return angles, summary


def _field_um(geometry) -> list | None:
    """The imaged box (x, y, z), um, from 0 to the last voxel centre: poles outside it are
    refused by :func:`~.reading.read_spindles`."""
    shape, vox = geometry.get("stack_shape"), geometry.get("voxel_size_um")
    if not shape or not vox:
        return None
    return [(shape[2] - 1) * vox[2], (shape[1] - 1) * vox[1], (shape[0] - 1) * vox[0]]


def _result_sha256(pdir: Path) -> str | None:
    """SHA-256 of the process result the angles are measured against (geometry.json, or
    series.json of a time series): the report tells stale angles by it."""
    from ..io import SERIES_FILE, content_sha256

    for name in ("geometry.json", SERIES_FILE):
        if (pdir / name).is_file():
            return content_sha256(pdir / name)
    return None


def _measure(process_dir, spindles_path, *, fmt, units):
    """(angles, summary, spindle table, series record or None) of a process folder."""
    from .. import __version__
    from ..io import SERIES_FILE

    pdir = Path(process_dir)
    series = None
    if (pdir / SERIES_FILE).is_file():
        table, angles, series, has_contours, n_branches = _measure_series(
            pdir, spindles_path, fmt, units)
        vox = series["voxel_size_um"]
        angles = _with_time(angles, table["frame"], series["frame_interval_min"])
        # each track once: its last observation (observations of one spindle are not
        # independent samples)
        last = angles.assign(_f=table["frame"].to_numpy()).sort_values("_f", kind="stable")
        sample = last.drop_duplicates("spindle_id", keep="last").drop(columns="_f")
        contours = True if has_contours else None
    else:
        axis, geometry, contours = read_process_dir(pdir)
        n_branches = int(axis.n_branches)
        vox = geometry["voxel_size_um"]
        table = read_spindles(spindles_path, fmt=fmt, units=units, voxel_size_um=vox,
                              field_um=_field_um(geometry))
        if "frame" in table.columns:
            bad = np.flatnonzero(table["frame"].to_numpy(int) != 0)
            if bad.size:
                i = int(bad[0])
                raise SpindleFileError(
                    f"{spindles_path}: spindle {table['spindle_id'].iloc[i]!s} (row {i + 1}) is "
                    f"in frame {int(table['frame'].iloc[i])}, but {pdir} holds one stack "
                    "(frame 0)"
                )
        angles = spindle_angles(table, axis, contours=contours, z_step_um=float(vox[0]))
        if "frame" in table.columns:
            angles = _with_time(angles, table["frame"], None)
        sample = angles
    meta = {
        "version": __version__,
        "process_dir": str(pdir),
        "spindles_file": str(spindles_path),
        "format": table.attrs.get("format", fmt),
        "units": units,
        "voxel_size_um": [float(v) for v in vox],
        "geometry_sha256": _result_sha256(pdir),
        "axis_location": _AXIS_LOCATION,
        "contours_used": contours is not None,
        "n_outside_wall": int(angles["outside_wall"].sum()) if contours is not None else None,
        "n_radial_undefined": int((~angles["radial_defined"]).sum()),
        "n_beyond_axis_end": int(angles["beyond_axis_end"].sum()),
        "n_branches": n_branches,
        "n_near_branch_point": int(angles["near_branch_point"].sum()),
    }
    if series is not None:
        meta.update(
            time_series=True,
            n_observations=len(angles),
            frames=sorted({int(f) for f in table["frame"]}),
            frame_interval_min=series["frame_interval_min"],
            measured_against="the axis of each observation's own frame",
            summary_of="the last observation of each spindle",
            tracks=series.get("_tracks_linked") or "rows of one spindle_id over frames",
        )
    # the summary of every branch's spindles too (each against its own branch)
    by_branch = []
    for bid, sub in sample.groupby("branch_id", sort=True):
        by_branch.append({"branch_id": int(bid), "n_spindles": int(len(sub)),
                          **angle_summary(sub)})
    summary = {**meta, **angle_summary(sample), "by_branch": by_branch}
    return angles, summary, table, series


def write_angles(
    process_dir,
    spindles_file,
    *,
    fmt: str = "auto",
    units: str = "um",
    output=None,
    plot=None,
    rotation_threshold_deg=None,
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
    rotation_threshold_deg : float, optional
        Time series: the threshold between fixed and rotating spindles (default
        :data:`~.dynamics.ROTATION_THRESHOLD_DEG`, ours).

    Returns
    -------
    AnglesRun
        For a process folder of a time series, also ``dynamics``
        (``spindle_dynamics.csv``) and ``dynamics_summary``
        (``spindle_dynamics_summary.json``), written beside the angles table.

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
    from ..io import SERIES_FILE, read_series_dir
    from .dynamics import ROTATION_THRESHOLD_DEG, dynamics_summary, spindle_dynamics

    threshold = ROTATION_THRESHOLD_DEG if rotation_threshold_deg is None \
        else rotation_threshold_deg
    check_range("angles", "--rotation-threshold (deg)", threshold, 0.0, 90.0)
    if rotation_threshold_deg is not None and not (pdir / SERIES_FILE).is_file():
        raise ParameterError(
            f"angles: --rotation-threshold applies to a time series; {pdir} holds one stack"
        )
    if (pdir / SERIES_FILE).is_file():  # not a process folder: refused before any lock
        read_series_dir(pdir)
    else:
        read_process_dir(pdir)
    inputs = [*(pdir / n for n in ("axis.csv", "geometry.json", "contours.csv", SERIES_FILE)),
              Path(spindles_file)]
    publication = OutputBatch(out.parent, result=f"angles:{out.stem}", inputs=inputs,
                              command="angles")
    with publication as batch:
        for f in [*files.values(), out.with_name("spindle_dynamics.csv"),
                  out.with_name("spindle_dynamics_summary.json")]:
            batch.check(f)  # a folder or an input in the way: refused before measuring
        angles, summary, table, series = _measure(pdir, spindles_file, fmt=fmt, units=units)
        figure = angle_histogram_figure(angles, summary=summary) if plot else None
        dynamics = dyn_summary = None
        if series is not None:
            dynamics = spindle_dynamics(table, angles, rotation_threshold_deg=threshold,
                                        frame_interval_min=series["frame_interval_min"])
            model = pdir / "model" / "summary.json"
            dyn_summary = dynamics_summary(
                dynamics, rotation_threshold_deg=threshold,
                model=read_json(model) if model.is_file() else None,
            )
            dyn_summary = {"version": summary["version"], "process_dir": str(pdir),
                           "spindles_file": str(spindles_file),
                           "frame_interval_min": series["frame_interval_min"], **dyn_summary}
            files["dynamics"] = out.with_name("spindle_dynamics.csv")
            files["dynamics_summary"] = out.with_name("spindle_dynamics_summary.json")
        write_csv(angles, batch.path(files["angles"]), float_format="%.10g")
        write_json(summary, batch.path(files["summary"]))
        if figure is not None:
            write_png(figure, batch.path(files["plot"]))
        if dynamics is not None:
            write_csv(dynamics, batch.path(files["dynamics"]), float_format="%.10g")
            write_json(dyn_summary, batch.path(files["dynamics_summary"]))
    return AnglesRun(angles=angles, summary=summary, files=files, dynamics=dynamics,
                     dynamics_summary=dyn_summary)
