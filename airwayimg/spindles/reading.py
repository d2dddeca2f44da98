"""Reading spindle tables: pole pairs in um from poles, Fiji or napari CSV files."""

from __future__ import annotations

import io as _io
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from .._validate import check_choice, check_spacing
from ..errors import ParameterError, SpindleFileError

__all__ = ["POLE_COLUMNS_UM", "SPINDLE_FORMATS", "SPINDLE_UNITS", "read_spindles"]

#: Accepted spindle file layouts (``fmt`` of :func:`read_spindles`).
SPINDLE_FORMATS = ("auto", "poles", "fiji", "napari")
#: Accepted coordinate units (``units`` of :func:`read_spindles`).
SPINDLE_UNITS = ("px", "um")

#: Largest spindle file read (a million spindles take about 60 MiB).
SPINDLE_FILE_MAX_BYTES = 512 << 20

_POLE_COLUMNS = ["x1", "y1", "z1", "x2", "y2", "z2"]
#: The pole columns of a spindle table, um (what :func:`read_spindles` returns).
POLE_COLUMNS_UM = ["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"]
_FIJI_COLUMNS = ["X", "Y", "Slice"]
_NAPARI_COLUMNS = ["axis-0", "axis-1", "axis-2"]

_LAYOUTS = (
    "poles (spindle_id, x1, y1, z1, x2, y2, z2; spindle_id optional), "
    "Fiji Results (X, Y, Slice, optional Counter; consecutive points pair up), "
    "napari points (index, axis-0, axis-1, axis-2 = z, y, x; consecutive points pair up)"
)


def _read_table(path: Path) -> pd.DataFrame:
    """Read a delimited text file as strings; raise SpindleFileError if it is not one."""
    from ..io import regular_file_kind

    if not path.exists():
        raise SpindleFileError(f"{path}: spindle file does not exist")
    if path.is_dir():
        raise SpindleFileError(f"{path}: is a folder, not a spindle CSV file")
    kind = regular_file_kind(path)
    if kind is not None:
        raise SpindleFileError(f"{path}: is {kind}, not a spindle CSV file")
    if path.stat().st_size > SPINDLE_FILE_MAX_BYTES:
        raise SpindleFileError(
            f"{path}: is {path.stat().st_size / 2**20:.0f} MiB, too large for a spindle table "
            f"(at most {SPINDLE_FILE_MAX_BYTES >> 20} MiB)"
        )
    data = path.read_bytes()
    if not data.strip():
        raise SpindleFileError(f"{path}: spindle file is empty")
    if b"\x00" in data[:8192]:
        raise SpindleFileError(f"{path}: is not a CSV text file (it contains binary data)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    header = next((ln for ln in text.splitlines() if ln.strip()), "")
    counts = {sep: header.count(sep) for sep in (",", "\t", ";")}
    sep = max(counts, key=counts.get)
    if counts[sep] == 0:
        raise SpindleFileError(
            f"{path}: is not a CSV file (no comma, tab or semicolon in its header line "
            f"{header[:60]!r}); accepted layouts: {_LAYOUTS}"
        )
    try:
        frame = pd.read_csv(
            _io.StringIO(text), sep=sep, dtype=str, keep_default_na=False, skip_blank_lines=True
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise SpindleFileError(f"{path}: is not a readable CSV file ({msg})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    if len(frame) == 0:
        raise SpindleFileError(f"{path}: has a header but no spindle rows")
    return frame


def _is_index_column(name: str) -> bool:
    return name == "" or name.startswith("Unnamed:")


def _numeric(path, frame, column, what="column") -> np.ndarray:
    """Column as float; a missing or non-numeric cell raises naming its row and column."""
    out = np.empty(len(frame), float)
    for i, raw in enumerate(frame[column].tolist()):
        cell = "" if raw is None else str(raw).strip()
        if cell == "" or cell.lower() in ("nan", "na", "n/a", "null", "none"):
            raise SpindleFileError(f"{path}: data row {i + 1} has no value in {what} '{column}'")
        try:
            val = float(cell)
        except ValueError:
            raise SpindleFileError(
                f"{path}: data row {i + 1}, {what} '{column}': {cell!r} is not a number"
            ) from None
        if not np.isfinite(val):
            raise SpindleFileError(
                f"{path}: data row {i + 1}, {what} '{column}': {cell!r} is not a finite number"
            )
        out[i] = val
    return out


def _carry(series: pd.Series) -> pd.Series:
    """An extra input column, numeric when every non-empty cell is a number."""
    s = series.reset_index(drop=True)
    stripped = s.astype(str).str.strip()
    if (stripped == "").all():
        return s
    try:
        return pd.to_numeric(stripped.where(stripped != "", None))
    except (ValueError, TypeError):
        return s


def _find(frame_cols, wanted, *, case=False):
    """Map each wanted name to the frame's column name (case-insensitive if ``case``)."""
    if case:
        lower = {c.lower(): c for c in frame_cols}
        return {w: lower.get(w.lower()) for w in wanted}
    return {w: (w if w in frame_cols else None) for w in wanted}


def _detect(path, cols) -> str:
    if all(_find(cols, _POLE_COLUMNS, case=True).values()):
        return "poles"
    if all(_find(cols, POLE_COLUMNS_UM, case=True).values()):
        return "poles"
    if all(c in cols for c in _NAPARI_COLUMNS):
        return "napari"
    if all(_find(cols, _FIJI_COLUMNS, case=True).values()):
        return "fiji"
    shown = ", ".join(repr(c) for c in cols)
    raise SpindleFileError(
        f"{path}: unknown spindle file layout, columns found: {shown}; accepted layouts: {_LAYOUTS}"
    )


def _require(path, fmt, mapping):
    missing = [w for w, c in mapping.items() if c is None]
    if missing:
        raise SpindleFileError(
            f"{path}: {fmt} layout needs column(s) {', '.join(repr(m) for m in missing)}, "
            f"which are missing; accepted layouts: {_LAYOUTS}"
        )


def _voxel(voxel_size_um, why, path):
    if voxel_size_um is None:
        raise ParameterError(
            f"read_spindles: {path}: {why} needs voxel_size_um=(dz, dy, dx) (the process "
            "folder's geometry.json records it)"
        )
    return check_spacing("read_spindles", "voxel_size_um", voxel_size_um)


def _frame_numbers(path, frame, column, *, first: int) -> np.ndarray:
    """A time column as 0-based frame numbers (``first`` is the file's first frame: 0 or 1)."""
    values = _numeric(path, frame, column)
    whole = np.rint(values)
    bad = np.flatnonzero((np.abs(values - whole) > 1e-6) | (whole < first))
    if bad.size:
        i = int(bad[0])
        raise SpindleFileError(
            f"{path}: data row {i + 1}, column '{column}': {values[i]:g} is not a frame "
            f"number (whole numbers from {first})"
        )
    return whole.astype(int) - first


def _pair_frames(path, frames, first_rows, second_rows, column):
    """The frame of each pair; both points of a pair must be in the same frame."""
    a, b = frames[first_rows], frames[second_rows]
    bad = np.flatnonzero(a != b)
    if bad.size:
        k = int(bad[0])
        raise SpindleFileError(
            f"{path}: the poles of spindle {k + 1} (data rows {first_rows[k] + 1} and "
            f"{second_rows[k] + 1}) are in different frames ({column} {a[k]} and {b[k]})"
        )
    return a


def _pair_rows(path, n_rows, groups=None):
    """Consecutive rows pair up (within each group); return (first, second) row indices."""
    if groups is None:
        if n_rows % 2:
            raise SpindleFileError(
                f"{path}: has {n_rows} points, an odd count; consecutive points pair up as "
                "spindle poles, so the count must be even"
            )
        idx = np.arange(n_rows)
        return idx[0::2], idx[1::2]
    firsts, seconds = [], []
    for key in pd.unique(groups):
        idx = np.flatnonzero(groups == key)
        if len(idx) % 2:
            raise SpindleFileError(
                f"{path}: counter {key!r} has {len(idx)} points, an odd count; points pair up "
                "as spindle poles within each counter, so each count must be even"
            )
        firsts.append(idx[0::2])
        seconds.append(idx[1::2])
    first = np.concatenate(firsts)
    second = np.concatenate(seconds)
    order = np.argsort(first, kind="stable")
    return first[order], second[order]


def read_spindles(path, *, fmt="auto", units="um", voxel_size_um=None,
                  field_um=None) -> pd.DataFrame:
    """Read a table of spindle poles and return the poles in um.

    Parameters
    ----------
    path : str or Path
        A comma-, tab- or semicolon-separated text file in one of three layouts:

        - ``poles``: columns ``spindle_id`` (optional; default the row number,
          1-based), ``x1, y1, z1, x2, y2, z2`` (header case ignored). In pixels
          ``x`` is the column, ``y`` the row and ``z`` the 0-based slice index.
          Columns named ``x1_um, y1_um, z1_um, x2_um, y2_um, z2_um`` (as the napari
          spindle widget writes them) are in um whatever the file's other columns.
        - ``fiji``: an ImageJ/Fiji multi-point Results table with ``X``, ``Y``
          and ``Slice`` (1-based) and optionally ``Counter``; a leading unnamed
          index column is ignored. Consecutive points pair up as the two poles
          (within each counter when ``Counter`` is present). ``X``/``Y`` are in
          pixels for ``units='px'`` or in calibrated units (um) for ``'um'``;
          ``Slice`` is always a slice number, z_um = (Slice - 1) * dz.
        - ``napari``: a napari points CSV with ``index, axis-0, axis-1, axis-2``
          (z, y, x; in pixels, or um when the layer's ``scale`` was the voxel
          size). With more than three ``axis-*`` columns the last three are
          z, y, x and the leading ones are carried. Consecutive points pair up.

        Time (a time-lapse): a ``frame`` column (0-based; or ``t``) in ``poles``;
        ``Frame`` (1-based, as Fiji numbers the frames of a hyperstack) in ``fiji``;
        ``axis-0`` of a 4-D napari layer (``axis-0`` = t in frames, then z, y, x). Both
        poles of a pair must be in the same frame. Rows of one ``spindle_id`` over
        frames form a track; ``fiji`` and ``napari`` tables may carry the track in a
        ``spindle_id`` or ``track_id`` column (else each pair is its own spindle).
        Other columns (genotype, label, ...) are carried into the output; for the
        paired layouts they are taken from the first point of a pair.
    fmt : {'auto', 'poles', 'fiji', 'napari'}
        Layout; 'auto' detects it from the header.
    units : {'px', 'um'}
        Units of the coordinates in the file. Pixels become um as
        ``x * dx, y * dy, z * dz``.
    voxel_size_um : (3,) sequence of float, optional
        ``(dz, dy, dx)`` in um. Needed for ``units='px'`` and for Fiji files.
    field_um : (3,) sequence of float, optional
        The imaged box ``(x, y, z)`` in um, from 0 to the last voxel centre (the
        process folder's ``stack_shape`` times its voxel size). A pole more than one
        voxel outside it is refused, naming the row: a spindle outside the stack is a
        unit or file mix-up, never counted in the statistics.

    Returns
    -------
    DataFrame
        One row per spindle (per spindle and frame for a time-lapse): ``spindle_id``
        (for Fiji/napari without an id column the 1-based pair number), ``frame``
        (0-based, only when the file has time), ``x1_um, y1_um, z1_um, x2_um, y2_um,
        z2_um``, then the carried columns. ``frame.attrs['format']`` holds the layout
        that was read.

    Raises
    ------
    SpindleFileError
        The file is missing, empty, not a CSV, of an unknown layout, lacks a
        column, has a missing or non-numeric coordinate (the message names the
        data row, counted from 1 below the header, and the column), has an odd
        number of points in a paired layout, a spindle whose poles coincide, or one
        outside ``field_um``.
    ParameterError
        Bad ``fmt``/``units``, or a voxel size needed but not given.

    Notes
    -----
    ImageJ's pixel ``i`` spans ``[i, i + 1)``, so it may report a clicked pixel's
    centre as ``i + 0.5``, while airwayimg puts pixel centres at integers. No
    half-pixel offset is applied: it moves both poles equally, so the angles are
    unchanged; only the midpoint (distance to the axis, ``outside_wall``) moves by
    at most half a pixel.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "poles.csv"
    >>> _ = f.write_text("x1,y1,z1,x2,y2,z2\\n0,0,0,1,0,0\\n")
    >>> read_spindles(f)[["spindle_id", "x1_um", "x2_um"]].to_numpy().tolist()
    [[1.0, 0.0, 1.0]]
    """
    check_choice("read_spindles", "fmt", fmt, SPINDLE_FORMATS)
    check_choice("read_spindles", "units", units, SPINDLE_UNITS)
    path = Path(path)
    frame = _read_table(path)
    cols = list(frame.columns)
    if fmt == "auto":
        fmt = _detect(path, cols)

    if fmt == "poles":
        mapping = _find(cols, _POLE_COLUMNS, case=True)
        um_mapping = _find(cols, POLE_COLUMNS_UM, case=True)
        if not all(mapping.values()) and all(um_mapping.values()):
            # x1_um ... z2_um: the header states the unit (the napari spindle widget writes it)
            if units != "um":
                raise ParameterError(
                    f"read_spindles: {path}: the columns x1_um ... z2_um are in um, but "
                    f"units={units!r} was asked for; use units='um' (--units um)"
                )
            mapping = dict(zip(_POLE_COLUMNS, um_mapping.values(), strict=True))
        _require(path, fmt, mapping)
        xyz = np.column_stack([_numeric(path, frame, mapping[c]) for c in _POLE_COLUMNS])
        id_col = _find(cols, ["spindle_id"], case=True)["spindle_id"]
        if id_col is not None:
            ids = _carry(frame[id_col])
            if ids.astype(str).str.strip().eq("").any():
                i = int(np.flatnonzero(ids.astype(str).str.strip().eq(""))[0])
                raise SpindleFileError(
                    f"{path}: data row {i + 1} has no value in column '{id_col}'"
                )
        else:
            ids = pd.Series(np.arange(1, len(frame) + 1))
        used = set(mapping.values()) | {id_col}
        time_col = _find(cols, ["frame"], case=True)["frame"] or _find(cols, ["t"], case=True)["t"]
        frames = None
        if time_col is not None:
            frames = _frame_numbers(path, frame, time_col, first=0)
            used.add(time_col)
        carried = {c: _carry(frame[c]) for c in cols if c not in used and not _is_index_column(c)}
        if units == "px":
            dz, dy, dx = _voxel(voxel_size_um, "units='px'", path)
            xyz = xyz * np.array([dx, dy, dz, dx, dy, dz])
        labels = [f"spindle {ids.iloc[i]!s} (data row {i + 1})" for i in range(len(frame))]
    else:
        if fmt == "fiji":
            mapping = _find(cols, _FIJI_COLUMNS + ["Counter"], case=True)
            counter_col = mapping.pop("Counter")
            _require(path, fmt, mapping)
            x = _numeric(path, frame, mapping["X"])
            y = _numeric(path, frame, mapping["Y"])
            sl = _numeric(path, frame, mapping["Slice"])
            if np.any(sl < 1):
                i = int(np.flatnonzero(sl < 1)[0])
                raise SpindleFileError(
                    f"{path}: data row {i + 1}, column '{mapping['Slice']}': Slice "
                    f"{sl[i]:g} is below 1 (Fiji slices are numbered from 1)"
                )
            dz, dy, dx = _voxel(voxel_size_um, "a Fiji table (Slice -> z)", path)
            z = (sl - 1.0) * dz
            if units == "px":
                x, y = x * dx, y * dy
            groups = None
            if counter_col is not None:
                groups = frame[counter_col].astype(str).str.strip().to_numpy()
            used = set(mapping.values())
            time_col = _find(cols, ["Frame"], case=True)["Frame"]
            point_frames = None
            if time_col is not None:  # Fiji numbers frames from 1
                point_frames = _frame_numbers(path, frame, time_col, first=1)
                used.add(time_col)
        else:  # napari
            axis_cols = sorted(
                (c for c in cols if c.startswith("axis-") and c[5:].isdigit()),
                key=lambda c: int(c[5:]),
            )
            mapping = {w: (w if w in cols else None) for w in _NAPARI_COLUMNS}
            _require(path, fmt, mapping)
            zc, yc, xc = axis_cols[-3:]
            z = _numeric(path, frame, zc)
            y = _numeric(path, frame, yc)
            x = _numeric(path, frame, xc)
            if units == "px":
                dz, dy, dx = _voxel(voxel_size_um, "units='px'", path)
                x, y, z = x * dx, y * dy, z * dz
            groups = None
            used = {zc, yc, xc, "index"}
            time_col, point_frames = None, None
            if len(axis_cols) == 4:  # a 4-D layer: axis-0 is time, in frames
                time_col = axis_cols[0]
                point_frames = _frame_numbers(path, frame, time_col, first=0)
                used.add(time_col)
        first, second = _pair_rows(path, len(frame), groups)
        pts = np.column_stack([x, y, z])
        xyz = np.column_stack([pts[first], pts[second]])
        ids = pd.Series(np.arange(1, len(first) + 1))
        frames = None
        if point_frames is not None:
            frames = _pair_frames(path, point_frames, first, second, time_col)
        id_col = next((c for c in (_find(cols, [n], case=True)[n]
                                   for n in ("spindle_id", "track_id")) if c is not None), None)
        if id_col is not None:  # tracks: the id of each pair's first point (both must agree)
            a = frame[id_col].iloc[first].astype(str).str.strip().to_numpy()
            b = frame[id_col].iloc[second].astype(str).str.strip().to_numpy()
            bad = np.flatnonzero((a != b) | (a == ""))
            if bad.size:
                k = int(bad[0])
                raise SpindleFileError(
                    f"{path}: the poles of spindle {k + 1} (data rows {first[k] + 1} and "
                    f"{second[k] + 1}) have {id_col} {a[k]!r} and {b[k]!r}; both poles of a "
                    "spindle need the same, non-empty id"
                )
            ids = _carry(frame[id_col].iloc[first])
            used.add(id_col)
        carried = {
            c: _carry(frame[c].iloc[first])
            for c in cols
            if c not in used and not _is_index_column(c)
        }
        pairs_rows = list(zip(first.tolist(), second.tolist(), strict=True))
        labels = [
            f"spindle {k + 1} (points on data rows {a + 1} and {b + 1})"
            for k, (a, b) in enumerate(pairs_rows)
        ]

    if field_um is not None:
        _check_inside(path, xyz, labels, field_um, voxel_size_um, units)
    same = np.all(xyz[:, :3] == xyz[:, 3:], axis=1)
    if np.any(same):
        k = int(np.flatnonzero(same)[0])
        raise SpindleFileError(f"{path}: {labels[k]} has coincident poles (a zero-length spindle)")

    out = pd.DataFrame({"spindle_id": ids.to_numpy()})
    if frames is not None:
        out["frame"] = frames
    for j, name in enumerate(POLE_COLUMNS_UM):
        out[name] = xyz[:, j]
    for name, series in carried.items():
        out[name if name not in out.columns else f"input_{name}"] = series.to_numpy()
    key = ["spindle_id"] if frames is None else ["spindle_id", "frame"]
    dup = out.duplicated(key, keep=False)
    if dup.any():
        where = "" if frames is None else f" in frame {out['frame'][dup].iloc[0]}"
        warnings.warn(
            f"read_spindles: {path}: spindle_id {out['spindle_id'][dup].iloc[0]!r} appears more "
            f"than once{where}",
            stacklevel=2,
        )
    out.attrs["format"] = fmt
    out.attrs["ids_from_file"] = id_col is not None
    return out


def _check_inside(path, xyz, labels, field_um, voxel_size_um, units) -> None:
    """Refuse poles outside the imaged box (more than one voxel beyond it)."""
    ext = np.asarray(field_um, float).reshape(3)
    if voxel_size_um is not None:
        dz, dy, dx = (float(v) for v in voxel_size_um)
        tol = np.array([dx, dy, dz])
    else:
        tol = 0.01 * np.maximum(ext, 1.0)
    poles = xyz.reshape(-1, 2, 3)
    out = np.any((poles < -tol) | (poles > ext + tol), axis=(1, 2))
    if not np.any(out):
        return
    k = int(np.flatnonzero(out)[0])
    pole = poles[k][int(np.any((poles[k] < -tol) | (poles[k] > ext + tol), axis=1).argmax())]
    hint = ""
    if voxel_size_um is not None:
        scale = np.array([dx, dy, dz])
        other = poles * scale if units == "um" else poles / scale
        if np.all((other >= -tol) & (other <= ext + tol)):
            hint = (" (they fit if the coordinates are pixels: pass --units px)" if units == "um"
                    else " (they fit if the coordinates are um: pass --units um)")
    raise SpindleFileError(
        f"{path}: {labels[k]} has a pole at x, y, z = "
        f"{', '.join(f'{v:.4g}' for v in pole)} um, outside the imaged stack (0-{ext[0]:.4g}, "
        f"0-{ext[1]:.4g}, 0-{ext[2]:.4g} um); {int(out.sum())} of {len(out)} spindles lie "
        f"outside{hint}"
    )
