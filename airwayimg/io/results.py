"""Reading result folders: process and series folders, their JSON and CSV tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .._validate import check_spacing
from ..errors import AirwayImgError
from .files import _check_regular, regular_file_kind
from .stacks import content_sha256

__all__ = [
    "SURFACES_FILE",
    "find_surfaces_mesh",
    "read_json",
    "read_process_dir",
    "read_csv_table",
    "folder_file",
    "SERIES_FILE",
    "FRAMES_DIR",
    "frame_dir",
    "read_series_dir",
]


#: The apical and basal surfaces and the axis, written into every process folder (VTU,
#: cell data ``surface``: 1 apical, 2 basal, 0 axis lines; coordinates x, y, z in um).
SURFACES_FILE = "surfaces.vtu"


#: Largest JSON file read (a geometry.json or a summary is a few kB).
JSON_MAX_BYTES = 64 << 20


def read_json(path) -> dict:
    """Read a JSON object from ``path``.

    Raises
    ------
    AirwayImgError
        The file cannot be read, is not a regular file, is larger than
        :data:`JSON_MAX_BYTES`, is not valid JSON, or holds something other than an
        object (the message names the file).
    """
    path = Path(path)
    _check_regular(path, error=AirwayImgError)
    try:
        if path.stat().st_size > JSON_MAX_BYTES:
            raise AirwayImgError(
                f"{path}: is {path.stat().st_size / 2**20:.0f} MiB, too large for a JSON file "
                f"of airwayimg (at most {JSON_MAX_BYTES >> 20} MiB)"
            )
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise AirwayImgError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AirwayImgError(f"{path}: is not valid JSON ({exc})") from None
    except RecursionError:
        raise AirwayImgError(f"{path}: is not valid JSON (nested too deeply)") from None
    if not isinstance(data, dict):
        raise AirwayImgError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def folder_file(folder, relative) -> Path | None:
    """``folder / relative`` if it is a regular file inside ``folder``, else None.

    A path that leaves the folder (``..``, an absolute path elsewhere, or a symbolic link
    to a file outside) is None: readers of a result folder read only its own files.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "a.csv").write_text("x")
    >>> folder_file(d, "a.csv") == d / "a.csv", folder_file(d, "../a.csv")
    (True, None)
    """
    d = Path(folder)
    rel = Path(relative)
    p = rel if rel.is_absolute() else d / rel
    try:
        real, root = p.resolve(), d.resolve()
        real.relative_to(root)
    except (OSError, ValueError, RuntimeError):
        return None
    return p if p.is_file() and regular_file_kind(p) is None else None


def read_csv_table(path, *, numeric=(), finite=(), what="CSV file"):
    """Read a CSV table; numeric columns checked cell by cell.

    Parameters
    ----------
    path : str or Path
    numeric : sequence of str
        Columns that must hold numbers (empty cells are NaN); present ones are
        converted to float.
    finite : sequence of str
        Of those, the columns where every cell must be a finite number.
    what : str
        What the file is, for the messages.

    Returns
    -------
    DataFrame

    Raises
    ------
    AirwayImgError
        Not a regular file, not readable as CSV, or a cell of a numeric column that is not
        a number (the data row, counted from 1 below the header, and the column named).
    """
    import csv

    import pandas as pd

    path = Path(path)
    _check_regular(path, error=AirwayImgError)
    try:
        frame = pd.read_csv(path, low_memory=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError,
            OverflowError, csv.Error) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise AirwayImgError(f"{path}: is not a readable {what} ({msg})") from None
    for c in numeric:
        if c not in frame.columns:
            continue
        col = frame[c]
        num = pd.to_numeric(col, errors="coerce")
        text = col.astype(str).str.strip()
        bad = num.isna().to_numpy() & col.notna().to_numpy() & (text != "").to_numpy()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise AirwayImgError(
                f"{path}: data row {i + 1}, column '{c}': {str(col.iloc[i])[:40]!r} is not a "
                "number"
            )
        frame[c] = num.astype(float)
        if c in finite and not np.all(np.isfinite(frame[c].to_numpy())):
            i = int(np.flatnonzero(~np.isfinite(frame[c].to_numpy()))[0])
            raise AirwayImgError(
                f"{path}: data row {i + 1} has a missing or infinite value in column '{c}'"
            )
    return frame


def find_surfaces_mesh(folder, geometry: dict | None = None) -> Path | None:
    """The mesh of a process folder: its ``surfaces.vtu``, else the ``--export`` mesh.

    Parameters
    ----------
    folder : str or Path
        An ``airwayimg process`` output folder.
    geometry : dict, optional
        Its ``geometry.json`` (``outputs.mesh`` is looked up as recorded relative to the
        folder, then by name in it, for folders written before ``surfaces.vtu`` existed;
        a mesh outside the folder is never used).

    Returns
    -------
    Path or None
        ``surfaces.vtu`` (both surfaces with their ids, and the axis), else a recorded
        .vtu/.vtk/.xdmf mesh (which keep the ids), else any recorded mesh, else None.
    """
    d = Path(folder)
    own = folder_file(d, SURFACES_FILE)
    if own is not None:
        return own
    rec = ((geometry or {}).get("outputs") or {}).get("mesh")
    if not isinstance(rec, str) or not rec:
        return None
    # only files inside the folder: as recorded relative to it, or by name
    found = [c for c in (folder_file(d, rec), folder_file(d, Path(rec).name)) if c is not None]
    rich = [c for c in found if c.suffix.lower() in (".vtu", ".vtk", ".xdmf")]
    return (rich or found or [None])[0]


def read_process_dir(path):
    """Read the axis, geometry and contours of an ``airwayimg process`` folder.

    Parameters
    ----------
    path : str or Path
        Folder holding ``axis.csv`` and ``geometry.json`` (and, optionally,
        ``contours.csv``).

    Returns
    -------
    axis : Axis
    geometry : dict
        ``geometry.json``; ``geometry["voxel_size_um"]`` is ``[dz, dy, dx]``.
    contours : DataFrame or None
        ``contours.csv``, or None when the folder has none.

    Raises
    ------
    AirwayImgError
        The folder or a required file is missing or malformed (named in the message).
    """
    from .._limits import check_voxel_size
    from ..reconstruct.types import AXIS_COLUMNS, Axis

    d = Path(path)
    if not d.is_dir():
        raise AirwayImgError(
            f"{d}: is not a folder (expected the output folder of 'airwayimg process')"
        )
    axis_path, geo_path, cont_path = d / "axis.csv", d / "geometry.json", d / "contours.csv"
    for f in (axis_path, geo_path):
        if not f.is_file():
            raise AirwayImgError(f"{d}: has no {f.name}; run 'airwayimg process' to create it")
        if folder_file(d, f.name) is None:
            raise AirwayImgError(f"{f}: is a link to a file outside the folder {d}")
    geometry = read_json(geo_path)
    check_voxel_size(str(geo_path), geometry.get("voxel_size_um"),
                     name="its 'voxel_size_um'", error=AirwayImgError)
    shape = geometry.get("stack_shape")
    if shape is not None and not (
        isinstance(shape, list) and len(shape) == 3
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in shape)
    ):
        raise AirwayImgError(f"{geo_path}: 'stack_shape' must be 3 integers >= 1, got {shape!r}")
    _check_recorded_files(d, geometry, geo_path)
    numeric = [c for c in AXIS_COLUMNS if c != "station"] + ["station"]
    frame = read_csv_table(axis_path, numeric=numeric,
                           finite=["x_um", "y_um", "z_um", "tx", "ty", "tz"], what="axis table")
    need = ["x_um", "y_um", "z_um", "tx", "ty", "tz"]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise AirwayImgError(f"{axis_path}: lacks column(s) {', '.join(missing)}")
    if len(frame) == 0:
        raise AirwayImgError(f"{axis_path}: has no axis stations")
    recorded = geometry.get("n_stations")
    if isinstance(recorded, int) and not isinstance(recorded, bool) and recorded != len(frame):
        raise AirwayImgError(
            f"{axis_path}: has {len(frame)} stations but {geo_path.name} records {recorded}; "
            "the folder's files do not belong together (re-run 'airwayimg process')"
        )
    if "n_points" in frame.columns:
        frame["n_points"] = frame["n_points"].fillna(0)
    method = geometry.get("axis_method", "refined")
    axis = Axis.from_frame(frame, method=str(method))
    contours = None
    if cont_path.is_file():
        if folder_file(d, cont_path.name) is None:
            raise AirwayImgError(f"{cont_path}: is a link to a file outside the folder {d}")
        contours = read_csv_table(cont_path, numeric=["z_index", "loop_id", "x_um", "y_um"],
                                  finite=["z_index", "loop_id", "x_um", "y_um"],
                                  what="contour table")
        need = ["z_index", "loop_id", "kind", "x_um", "y_um"]
        missing = [c for c in need if c not in contours.columns]
        if missing:
            raise AirwayImgError(f"{cont_path}: lacks column(s) {', '.join(missing)}")
        kinds = set(contours["kind"].astype(str)) - {"apical", "basal"}
        if kinds:
            raise AirwayImgError(
                f"{cont_path}: column 'kind' holds {sorted(kinds)[0]!r}; expected apical or basal"
            )
    return axis, geometry, contours


def _check_recorded_files(d: Path, geometry: dict, geo_path: Path) -> None:
    """The tables and surfaces of a process folder must be the ones its geometry.json
    records (size and SHA-256, written by 'process' since the ledger): a file that changed
    or comes from another run is refused."""
    recorded = geometry.get("output_files")
    if not isinstance(recorded, dict):
        return
    for name, rec in recorded.items():
        f = folder_file(d, str(name))
        if f is None or not isinstance(rec, dict):
            continue
        size, digest = rec.get("bytes"), rec.get("sha256")
        if (isinstance(size, int) and f.stat().st_size != size) or (
            isinstance(digest, str) and content_sha256(f) != digest
        ):
            raise AirwayImgError(
                f"{f}: is not the file its folder's {geo_path.name} records (it changed after "
                "'airwayimg process' wrote them, or comes from another run); re-run 'airwayimg "
                "process'"
            )


#: The record of a time-series run of ``process``, and where its frames' folders are.
SERIES_FILE = "series.json"


FRAMES_DIR = "frames"


def frame_dir(series_dir, frame: int) -> Path:
    """The folder of frame ``frame`` (0-based, its index in the input) of a series run:
    ``series_dir/frames/t0003``."""
    return Path(series_dir) / FRAMES_DIR / f"t{int(frame):04d}"


def read_series_dir(path):
    """``series.json`` of an ``airwayimg process`` run on a time series, checked.

    Returns
    -------
    dict
        ``series.json``; ``frames`` is the list of processed frames (0-based input
        indices), ``frame_interval_min`` a number or None.

    Raises
    ------
    AirwayImgError
        ``path`` holds no readable ``series.json``, or it lacks the frames, or a frame's
        folder is missing (named in the message).
    """
    d = Path(path)
    f = d / SERIES_FILE
    if not f.is_file():
        raise AirwayImgError(f"{d}: has no {SERIES_FILE} (not the output of 'airwayimg process' "
                             "on a time series)")
    series = read_json(f)
    frames = series.get("frames")
    if not isinstance(frames, list) or not frames or not all(
        isinstance(t, int) and t >= 0 for t in frames
    ):
        raise AirwayImgError(f"{f}: 'frames' must be a non-empty list of frame numbers")
    interval = series.get("frame_interval_min")
    if interval is not None and not (isinstance(interval, (int, float)) and interval > 0):
        raise AirwayImgError(f"{f}: 'frame_interval_min' must be a number > 0 or null")
    check_spacing(str(f), "'voxel_size_um'", series.get("voxel_size_um"), error=AirwayImgError)
    for t in frames:
        if not (frame_dir(d, t) / "axis.csv").is_file():
            raise AirwayImgError(f"{d}: frame {t} has no folder {frame_dir(d, t)} with axis.csv")
    return series
