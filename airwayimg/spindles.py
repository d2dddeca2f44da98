"""Mitotic-spindle orientation relative to the local tube axis.

A spindle is two pole positions (um). For its midpoint ``m`` we find the nearest
point ``f`` on the central axis, not merely the nearest station: first the foot
of the perpendicular on the nearest segment of the station polyline, then a few
Newton steps on the cubic Hermite curve through that segment's two stations and
their tangents (exact for a straight axis; on a curved axis this removes the
chord error). The unit tangent ``t`` is that curve's direction at ``f``. The
radial unit vector ``r`` is ``m - f`` made orthogonal to ``t``; ``b = t x r``
completes the local frame, so ``(t, b)`` spans the
epithelial plane. With the unit spindle vector ``v`` (pole 2 - pole 1)

- ``angle_to_axis_deg`` = arccos(|v.t|), in [0, 90];
- ``in_plane_angle_deg`` = angle between t and the projection of v on the
  epithelial plane, arctan(|v.b| / |v.t|), in [0, 90];
- ``tilt_deg`` = arcsin(|v.r|), the apical-basal tilt, in [0, 90].

All three use absolute values, so the order of the poles does not matter.
(Numerically the angles are computed with ``arctan2`` of the frame components,
which is exact near 0 and 90 degrees where arccos/arcsin lose precision.)

When the midpoint lies on the axis (``|r| < 1e-6`` um) the radial direction is
undefined: we then use the unit vector orthogonal to ``t`` built from the
coordinate axis least aligned with ``t`` (x before y before z on ties) and set
``radial_defined`` to False. When the projection of ``v`` on the epithelial
plane vanishes (a purely radial spindle), ``in_plane_angle_deg`` is NaN.

Null distributions for an isotropic (uniformly random 3-D) spindle direction:
cos(angle_to_axis) ~ U(0, 1), sin(tilt) ~ U(0, 1) and in_plane_angle ~ U(0, 90)
(the projection of an isotropic direction on a plane has a uniform polar angle).
:func:`angle_summary` tests each with a one-sample Kolmogorov-Smirnov test.

References
----------
Supplementary file S1 (3D airway tube reconstruction), ``seed/000_32dca862a0d153b8.txt``;
``DESIGN.md`` section "Spindle orientation".
"""

from __future__ import annotations

import io as _io
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ._validate import check_choice
from .errors import AirwayImgError, ParameterError, SpindleFileError
from .reconstruct.types import Axis

__all__ = [
    "ANGLE_COLUMNS",
    "ANGLE_NAMES",
    "SPINDLE_FORMATS",
    "SpindleParams",
    "angle_histogram_figure",
    "angle_summary",
    "measure_spindle_file",
    "read_process_dir",
    "read_spindles",
    "spindle_angles",
    "summary_frame",
]

#: Accepted spindle file layouts (``fmt`` of :func:`read_spindles`).
SPINDLE_FORMATS = ("auto", "poles", "fiji", "napari")
_UNITS = ("px", "um")

_POLE_COLUMNS = ["x1", "y1", "z1", "x2", "y2", "z2"]
_POLE_UM = ["x1_um", "y1_um", "z1_um", "x2_um", "y2_um", "z2_um"]
_FIJI_COLUMNS = ["X", "Y", "Slice"]
_NAPARI_COLUMNS = ["axis-0", "axis-1", "axis-2"]

_LAYOUTS = (
    "poles (spindle_id, x1, y1, z1, x2, y2, z2; spindle_id optional), "
    "Fiji Results (X, Y, Slice, optional Counter; consecutive points pair up), "
    "napari points (index, axis-0, axis-1, axis-2 = z, y, x; consecutive points pair up)"
)

#: The three angles, in the order they are reported.
ANGLE_NAMES = ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")

#: Leading columns of :func:`spindle_angles` (carried input columns follow).
ANGLE_COLUMNS = [
    "spindle_id",
    "x_um",
    "y_um",
    "z_um",
    "station",
    "s_um",
    "distance_to_axis_um",
    "angle_to_axis_deg",
    "in_plane_angle_deg",
    "tilt_deg",
    "outside_wall",
    "spindle_length_um",
    "radial_defined",
    "beyond_axis_end",
]

_RADIAL_TOL_UM = 1e-6

# Null model of each angle for an isotropic spindle: the transform that is U(0, 1).
_NULLS = {
    "angle_to_axis_deg": {
        "transform": "cos(angle_to_axis)",
        "null": "cos(angle_to_axis) ~ U(0, 1) (isotropic 3-D direction)",
        "cdf": lambda a: 1.0 - np.cos(np.radians(a)),
        "pdf_per_deg": lambda a: np.sin(np.radians(a)) * np.pi / 180.0,
        "to_uniform": lambda a: np.cos(np.radians(a)),
        "mean_deg": math.degrees(1.0),
    },
    "in_plane_angle_deg": {
        "transform": "in_plane_angle / 90",
        "null": "in_plane_angle ~ U(0, 90) (isotropic direction projected on the epithelial plane)",
        "cdf": lambda a: np.asarray(a, float) / 90.0,
        "pdf_per_deg": lambda a: np.full_like(np.asarray(a, float), 1.0 / 90.0),
        "to_uniform": lambda a: np.asarray(a, float) / 90.0,
        "mean_deg": 45.0,
    },
    "tilt_deg": {
        "transform": "sin(tilt)",
        "null": "sin(tilt) ~ U(0, 1) (isotropic 3-D direction)",
        "cdf": lambda a: np.sin(np.radians(a)),
        "pdf_per_deg": lambda a: np.cos(np.radians(a)) * np.pi / 180.0,
        "to_uniform": lambda a: np.sin(np.radians(a)),
        "mean_deg": 90.0 - math.degrees(1.0),
    },
}
_BINS = ((0.0, 30.0), (30.0, 60.0), (60.0, 90.0))


@dataclass(frozen=True)
class SpindleParams:
    """How to read a spindle file (keywords of :func:`read_spindles`).

    Attributes
    ----------
    fmt : {'auto', 'poles', 'fiji', 'napari'}
        File layout; 'auto' detects it from the header.
    units : {'px', 'um'}
        Units of the coordinates in the file.
    """

    fmt: str = "auto"
    units: str = "um"

    def __post_init__(self):
        check_choice("SpindleParams", "fmt", self.fmt, SPINDLE_FORMATS)
        check_choice("SpindleParams", "units", self.units, _UNITS)


# ----------------------------------------------------------------------------- reading
def _read_table(path: Path) -> pd.DataFrame:
    """Read a delimited text file as strings; raise SpindleFileError if it is not one."""
    if not path.exists():
        raise SpindleFileError(f"{path}: spindle file does not exist")
    if path.is_dir():
        raise SpindleFileError(f"{path}: is a folder, not a spindle CSV file")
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
    if all(_find(cols, _POLE_UM, case=True).values()):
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
    vox = np.asarray(voxel_size_um, float).ravel()
    if vox.shape != (3,) or not np.all(np.isfinite(vox)) or np.any(vox <= 0):
        raise ParameterError(
            f"read_spindles: voxel_size_um must be three positive numbers (dz, dy, dx), "
            f"got {voxel_size_um!r}"
        )
    return vox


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


def read_spindles(path, *, fmt="auto", units="um", voxel_size_um=None) -> pd.DataFrame:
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

        Other columns (time, genotype, label, ...) are carried into the output;
        for the paired layouts they are taken from the first point of a pair.
    fmt : {'auto', 'poles', 'fiji', 'napari'}
        Layout; 'auto' detects it from the header.
    units : {'px', 'um'}
        Units of the coordinates in the file. Pixels become um as
        ``x * dx, y * dy, z * dz``.
    voxel_size_um : (3,) sequence of float, optional
        ``(dz, dy, dx)`` in um. Needed for ``units='px'`` and for Fiji files.

    Returns
    -------
    DataFrame
        One row per spindle: ``spindle_id`` (for Fiji/napari the 1-based pair
        number), ``x1_um, y1_um, z1_um, x2_um, y2_um, z2_um``, then the carried
        columns. ``frame.attrs['format']`` holds the layout that was read.

    Raises
    ------
    SpindleFileError
        The file is missing, empty, not a CSV, of an unknown layout, lacks a
        column, has a missing or non-numeric coordinate (the message names the
        data row, counted from 1 below the header, and the column), has an odd
        number of points in a paired layout, or a spindle whose poles coincide.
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
    check_choice("read_spindles", "units", units, _UNITS)
    path = Path(path)
    frame = _read_table(path)
    cols = list(frame.columns)
    if fmt == "auto":
        fmt = _detect(path, cols)

    if fmt == "poles":
        mapping = _find(cols, _POLE_COLUMNS, case=True)
        um_mapping = _find(cols, _POLE_UM, case=True)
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
        first, second = _pair_rows(path, len(frame), groups)
        pts = np.column_stack([x, y, z])
        xyz = np.column_stack([pts[first], pts[second]])
        ids = pd.Series(np.arange(1, len(first) + 1))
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

    same = np.all(xyz[:, :3] == xyz[:, 3:], axis=1)
    if np.any(same):
        k = int(np.flatnonzero(same)[0])
        raise SpindleFileError(f"{path}: {labels[k]} has coincident poles (a zero-length spindle)")

    out = pd.DataFrame({"spindle_id": ids.to_numpy()})
    for j, name in enumerate(_POLE_UM):
        out[name] = xyz[:, j]
    for name, series in carried.items():
        out[name if name not in out.columns else f"input_{name}"] = series.to_numpy()
    dup = out["spindle_id"].duplicated(keep=False)
    if dup.any():
        warnings.warn(
            f"read_spindles: {path}: spindle_id {out['spindle_id'][dup].iloc[0]!r} appears more "
            "than once",
            stacklevel=2,
        )
    out.attrs["format"] = fmt
    return out


# ----------------------------------------------------------------------------- geometry
def _unit(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n, n[..., 0]


def _axis_arrays(axis: Axis):
    """Validated station points (K, 3), unit tangents (K, 3), arc length (K,)."""
    P = np.asarray(axis.points_um, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise ParameterError(
            f"spindle_angles: axis.points_um must have shape (K, 3) with K >= 1, got {P.shape}"
        )
    if not np.all(np.isfinite(P)):
        raise ParameterError("spindle_angles: axis.points_um contains NaN or infinite values")
    T = np.asarray(axis.tangents, float).reshape(P.shape)
    T, tn = _unit(T)
    bad = ~np.isfinite(tn) | (tn < 1e-12)
    if np.any(bad):
        if len(P) < 2:
            raise ParameterError("spindle_angles: the single axis station has no usable tangent")
        fd, fn = _unit(np.gradient(P, axis=0))
        if np.any(bad & (~np.isfinite(fn) | (fn < 1e-12))):
            raise ParameterError(
                "spindle_angles: axis tangents are zero or NaN and cannot be "
                "estimated from the stations"
            )
        T[bad] = fd[bad]
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return P, T, s


def _hermite_foot(m, P, T, D, L2, j, u, n_iter=8):
    """Newton search of the nearest point to ``m`` on the Hermite curve of segment ``j``.

    Returns (u, foot, unit tangent, squared distance, j).
    """
    L = np.sqrt(L2[j])
    p0, p1 = P[j], P[j + 1]
    s0 = np.where(np.einsum("ij,ij->i", T[j], D[j]) < 0, -1.0, 1.0)
    s1 = np.where(np.einsum("ij,ij->i", T[j + 1], D[j]) < 0, -1.0, 1.0)
    m0 = T[j] * (s0 * L)[:, None]
    m1 = T[j + 1] * (s1 * L)[:, None]

    def curve(uu):
        u2, u3 = uu * uu, uu * uu * uu
        h = [2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + uu, -2 * u3 + 3 * u2, u3 - u2]
        dh = [6 * u2 - 6 * uu, 3 * u2 - 4 * uu + 1, -6 * u2 + 6 * uu, 3 * u2 - 2 * uu]
        ddh = [12 * uu - 6, 6 * uu - 4, -12 * uu + 6, 6 * uu - 2]
        basis = (p0, m0, p1, m1)
        return [sum(w[:, None] * b for w, b in zip(hh, basis, strict=True)) for hh in (h, dh, ddh)]

    for _ in range(n_iter):  # Newton steps on (c(u) - m) . c'(u) = 0
        c, c1, c2 = curve(u)
        w = c - m
        f = np.einsum("ij,ij->i", w, c1)
        fp = np.einsum("ij,ij->i", c1, c1) + np.einsum("ij,ij->i", w, c2)
        step = np.where(fp > 0, f / np.where(fp > 0, fp, 1.0), 0.0)
        u = np.clip(u - np.clip(step, -0.5, 0.5), 0.0, 1.0)
    foot, c1, _ = curve(u)
    t, tn = _unit(c1 * s0[:, None])
    flat = ~np.isfinite(tn) | (tn < 1e-9 * np.maximum(L, 1e-300))
    if np.any(flat):  # zero-length segment: keep the station tangent
        t[flat] = T[j[flat]]
    d2 = np.einsum("ij,ij->i", m - foot, m - foot)
    return u, foot, t, d2, j


def _project(m, P, T, s, chunk=512):
    """Nearest point on the axis curve for each row of ``m``.

    The nearest point on the station polyline is found first (foot of the
    perpendicular on the nearest segment), then refined by Newton steps on the
    cubic Hermite curve through the two stations of that segment and their
    tangents; the tangent is that curve's unit derivative there.

    Returns foot (M, 3), tangent (M, 3), arc length (M,), nearest station (M,),
    beyond_end (M,) bool.
    """
    M, K = len(m), len(P)
    if K == 1:
        return (
            np.repeat(P, M, 0),
            np.repeat(T, M, 0),
            np.zeros(M),
            np.zeros(M, int),
            np.ones(M, bool),
        )
    A, D = P[:-1], np.diff(P, axis=0)
    L2 = np.einsum("ij,ij->i", D, D)
    safe = np.where(L2 > 0, L2, 1.0)
    j_all = np.empty(M, int)
    u_all = np.empty(M)
    uraw_all = np.empty(M)
    for lo in range(0, M, chunk):
        c = m[lo : lo + chunk]
        w = c[:, None, :] - A[None]
        uraw = np.where(L2 > 0, np.einsum("mkj,kj->mk", w, D) / safe, 0.0)
        u = np.clip(uraw, 0.0, 1.0)
        foot = A[None] + u[..., None] * D[None]
        d2 = np.einsum("mkj,mkj->mk", c[:, None, :] - foot, c[:, None, :] - foot)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(c))
        j_all[lo : lo + chunk] = j
        u_all[lo : lo + chunk] = u[rows, j]
        uraw_all[lo : lo + chunk] = uraw[rows, j]
    # Refine on the cubic Hermite curve through the stations with their tangents (exact for a
    # straight axis; on a circle of radius R with stations h apart the chord would misplace
    # the foot by up to h^2 / (8 R), which tilts r by that over the distance to the axis).
    # The refined foot may lie on a neighbouring segment: try j - 1, j, j + 1, keep the nearest.
    best = None
    for shift, u0 in ((0, u_all), (-1, np.ones(M)), (1, np.zeros(M))):
        jj = np.clip(j_all + shift, 0, K - 2)
        cand = _hermite_foot(m, P, T, D, L2, jj, u0.copy())
        if best is None:
            best = cand
            continue
        better = cand[3] < best[3] - 1e-12
        best = tuple(
            np.where(better.reshape((-1,) + (1,) * (np.ndim(x) - 1)), y, x)
            for x, y in zip(best, cand, strict=True)
        )
    u, foot, t, _, j = best
    j = j.astype(int)
    arc = s[j] + u * np.sqrt(L2[j])
    station = j + (u >= 0.5)
    beyond = ((j_all == 0) & (uraw_all < -1e-9)) | ((j_all == K - 2) & (uraw_all > 1 + 1e-9))
    return foot, t, arc, station.astype(int), beyond


def _fallback_radial(t):
    """Deterministic unit vector orthogonal to each t: from the least aligned coordinate axis."""
    e = np.zeros_like(t)
    e[np.arange(len(t)), np.argmin(np.abs(t), axis=1)] = 1.0
    r = e - np.einsum("ij,ij->i", e, t)[:, None] * t
    return _unit(r)[0]


def _loops_by_slice(contours: pd.DataFrame):
    """{z_index: [(kind, matplotlib Path), ...]} from a contours.csv frame."""
    from matplotlib.path import Path as MplPath

    need = ["z_index", "loop_id", "kind", "x_um", "y_um"]
    missing = [c for c in need if c not in contours.columns]
    if missing:
        raise ParameterError(
            f"spindle_angles: contours lacks column(s) {', '.join(missing)} "
            "(expected the contours.csv layout: "
            "z_index, z_um, loop_id, kind, point_index, x_um, y_um)"
        )
    df = contours
    if "point_index" in df.columns:
        df = df.sort_values(["z_index", "loop_id", "point_index"], kind="stable")
    out = {}
    for (z, _lid), g in df.groupby(["z_index", "loop_id"], sort=True):
        xy = g[["x_um", "y_um"]].to_numpy(float)
        if len(xy) < 3:
            continue
        kind = str(g["kind"].iloc[0]).strip().lower()
        out.setdefault(int(z), []).append((kind, MplPath(xy)))
    return out


def _z_step(contours, z_step_um):
    if z_step_um is not None:
        return float(z_step_um)
    if "z_um" in contours.columns:
        zi = contours["z_index"].to_numpy(float)
        zu = contours["z_um"].to_numpy(float)
        ok = zi > 0
        if np.any(ok):
            return float(np.median(zu[ok] / zi[ok]))
    return None


def _outside_wall(mid, contours, z_step_um):
    """Nullable-boolean array: True when a midpoint is not in the wall of its nearest slice."""
    by_slice = _loops_by_slice(contours)
    dz = _z_step(contours, z_step_um)
    if dz is not None:
        k = np.rint(mid[:, 2] / dz).astype(int)
    else:  # no z step known: nearest slice that has contours
        present = np.array(sorted(by_slice) or [0])
        k = present[np.argmin(np.abs(present[None, :] - mid[:, 2:3]), axis=1)]
    out = np.ones(len(mid), bool)
    for kk in np.unique(k):
        sel = np.flatnonzero(k == kk)
        loops = by_slice.get(int(kk), [])
        if not loops:
            continue
        pts = mid[sel, :2]
        n_basal = np.zeros(len(sel), int)
        n_apical = np.zeros(len(sel), int)
        for kind, path in loops:
            inside = path.contains_points(pts)
            if kind == "apical":
                n_apical += inside
            else:
                n_basal += inside
        # in the wall: inside a basal loop and not inside an apical loop nested in it
        # (n_basal > n_apical also handles a tissue island inside a lumen).
        out[sel] = ~(n_basal > n_apical)
    return out


def spindle_angles(spindles, axis: Axis, *, contours=None, z_step_um=None) -> pd.DataFrame:
    """Angles of each spindle to the local tube axis.

    Parameters
    ----------
    spindles : DataFrame
        As :func:`read_spindles` returns: ``spindle_id`` (optional) and
        ``x1_um, y1_um, z1_um, x2_um, y2_um, z2_um``; other columns are carried.
    axis : Axis
        The central axis (stations in um, unit tangents).
    contours : DataFrame, optional
        ``contours.csv`` of the process folder (``z_index, z_um, loop_id, kind,
        point_index, x_um, y_um``), used for ``outside_wall``. Without it that
        column is missing-valued (<NA>).
    z_step_um : float, optional
        Slice spacing dz, to find the slice nearest each midpoint
        (``rint(z_um / dz)``). Default: inferred from ``contours``' ``z_um /
        z_index``; if that is impossible, the nearest slice that has contours.

    Returns
    -------
    DataFrame
        One row per spindle, columns :data:`ANGLE_COLUMNS` then the carried ones:
        ``x_um, y_um, z_um`` the midpoint; ``station`` the axis station nearest the
        foot point; ``s_um`` the arc length of the foot point (the nearest point
        on the axis curve, see the module notes); ``distance_to_axis_um`` from the midpoint to it;
        the three angles in degrees, each in [0, 90]; ``outside_wall`` True when
        the midpoint is not in the wall of the nearest slice (inside a basal loop
        and not inside an apical one; also True when that slice has no contours);
        ``spindle_length_um``; ``radial_defined`` False when the midpoint is on
        the axis (see module notes); ``beyond_axis_end`` True when the midpoint
        projects past the first or last station (the foot is then the end station).

    Raises
    ------
    ParameterError
        Missing pole columns, non-finite coordinates, or an unusable axis.
    SpindleFileError
        A spindle with coincident poles (named by its id).

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> from airwayimg.reconstruct.types import Axis
    >>> z = np.arange(0.0, 50.0, 5.0)
    >>> ax = Axis(points_um=np.column_stack([0 * z, 0 * z, z]),
    ...           tangents=np.tile([0.0, 0.0, 1.0], (len(z), 1)), n_points=np.ones(len(z), int),
    ...           lumen_radius_um=z * 0 + 10, outer_radius_um=z * 0 + 20,
    ...           apical_circumference_um=z * 0, basal_circumference_um=z * 0)
    >>> sp = pd.DataFrame({"x1_um": [15.0], "y1_um": [-2.5], "z1_um": [20.0],
    ...                    "x2_um": [15.0], "y2_um": [2.5], "z2_um": [25.0]})
    >>> row = spindle_angles(sp, ax).iloc[0]
    >>> [round(float(row[c]), 3) for c in ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")]
    [45.0, 45.0, 0.0]
    """
    if not isinstance(spindles, pd.DataFrame):
        raise ParameterError(
            f"spindle_angles: spindles must be a DataFrame, got {type(spindles).__name__}"
        )
    missing = [c for c in _POLE_UM if c not in spindles.columns]
    if missing:
        raise ParameterError(
            f"spindle_angles: spindles lacks column(s) {', '.join(missing)} "
            "(use read_spindles to build the table)"
        )
    n = len(spindles)
    poles = spindles[_POLE_UM].to_numpy(float)
    if not np.all(np.isfinite(poles)):
        i = int(np.flatnonzero(~np.all(np.isfinite(poles), axis=1))[0])
        raise ParameterError(
            f"spindle_angles: spindle row {i + 1} has a NaN or infinite coordinate"
        )
    if "spindle_id" in spindles.columns:
        ids = spindles["spindle_id"].to_numpy()
    else:
        ids = np.arange(1, n + 1)
    p1, p2 = poles[:, :3], poles[:, 3:]
    v = p2 - p1
    length = np.linalg.norm(v, axis=1)
    if np.any(length == 0):
        k = int(np.flatnonzero(length == 0)[0])
        raise SpindleFileError(f"spindle {ids[k]!s} has coincident poles (a zero-length spindle)")
    mid = (p1 + p2) * 0.5

    P, T, s = _axis_arrays(axis)
    if n:
        foot, t, arc, station, beyond = _project(mid, P, T, s)
    else:
        foot, t = np.zeros((0, 3)), np.zeros((0, 3))
        arc, station, beyond = np.zeros(0), np.zeros(0, int), np.zeros(0, bool)
    d = mid - foot
    dist = np.linalg.norm(d, axis=1)
    r = d - np.einsum("ij,ij->i", d, t)[:, None] * t
    rn = np.linalg.norm(r, axis=1)
    radial_ok = rn > _RADIAL_TOL_UM
    r = np.where(radial_ok[:, None], r / np.where(radial_ok, rn, 1.0)[:, None], 0.0)
    if np.any(~radial_ok):
        r[~radial_ok] = _fallback_radial(t[~radial_ok])
    b = np.cross(t, r)
    vn = v / length[:, None]
    a_t = np.abs(np.einsum("ij,ij->i", vn, t))
    a_r = np.abs(np.einsum("ij,ij->i", vn, r))
    a_b = np.abs(np.einsum("ij,ij->i", vn, b))
    plane = np.hypot(a_t, a_b)
    angle_axis = np.degrees(np.arctan2(np.hypot(a_r, a_b), a_t))
    tilt = np.degrees(np.arctan2(a_r, plane))
    with np.errstate(invalid="ignore"):
        in_plane = np.where(plane > 1e-9, np.degrees(np.arctan2(a_b, a_t)), np.nan)

    if contours is not None and n:
        outside = pd.array(_outside_wall(mid, contours, z_step_um), dtype="boolean")
    else:
        outside = pd.array([pd.NA] * n, dtype="boolean")

    out = pd.DataFrame(
        {
            "spindle_id": ids,
            "x_um": mid[:, 0],
            "y_um": mid[:, 1],
            "z_um": mid[:, 2],
            "station": station.astype(int),
            "s_um": arc,
            "distance_to_axis_um": dist,
            "angle_to_axis_deg": angle_axis,
            "in_plane_angle_deg": in_plane,
            "tilt_deg": tilt,
            "outside_wall": outside,
            "spindle_length_um": length,
            "radial_defined": radial_ok,
            "beyond_axis_end": beyond.astype(bool),
        },
        columns=ANGLE_COLUMNS,
    )
    skip = set(_POLE_UM) | {"spindle_id"}
    for c in spindles.columns:
        if c in skip:
            continue
        out[c if c not in out.columns else f"input_{c}"] = spindles[c].to_numpy()
    return out


# ----------------------------------------------------------------------------- statistics
def angle_summary(angles) -> dict:
    """Summary statistics of the three angles and a test against random orientation.

    For each angle: count (non-NaN values), mean, median and standard deviation
    (degrees), the fractions in [0, 30), [30, 60) and [60, 90] degrees beside the
    fractions and mean expected for an isotropic spindle direction, and a
    two-sided one-sample Kolmogorov-Smirnov test (``scipy.stats.kstest``) of the
    transform that is U(0, 1) under that null: cos(angle_to_axis), sin(tilt) and
    in_plane_angle / 90. (The angle to an axis of a random 3-D direction is NOT
    uniform on [0, 90]: its cosine is.) The three tests are marginal tests on the
    same spindles, so they are not independent of each other.

    Parameters
    ----------
    angles : DataFrame
        As :func:`spindle_angles` returns (at least the columns of :data:`ANGLE_NAMES`).

    Returns
    -------
    dict
        ``{"n_spindles": int, "test": str, "angles": {name: {...}}}`` with, per
        angle, keys ``n, mean_deg, median_deg, std_deg, frac_0_30, frac_30_60,
        frac_60_90, null, null_mean_deg, null_frac_0_30, null_frac_30_60,
        null_frac_60_90, test, statistic, p_value`` (NaN when n = 0). JSON-ready
        (plain Python floats).

    Examples
    --------
    >>> import pandas as pd
    >>> s = angle_summary(pd.DataFrame({"angle_to_axis_deg": [10.0, 20.0],
    ...     "in_plane_angle_deg": [10.0, 20.0], "tilt_deg": [1.0, 2.0]}))
    >>> s["angles"]["angle_to_axis_deg"]["frac_0_30"]
    1.0
    """
    from scipy import stats

    missing = [c for c in ANGLE_NAMES if c not in getattr(angles, "columns", [])]
    if missing:
        raise ParameterError(f"angle_summary: angles lacks column(s) {', '.join(missing)}")
    result = {
        "n_spindles": len(angles),
        "test": "one-sample Kolmogorov-Smirnov, two-sided (scipy.stats.kstest) of the "
        "transformed angle against U(0, 1)",
        "bins_deg": [list(b) for b in _BINS],
        "angles": {},
    }
    for name in ANGLE_NAMES:
        a = pd.to_numeric(angles[name], errors="coerce").to_numpy(float)
        a = a[np.isfinite(a)]
        null = _NULLS[name]
        entry = {"n": int(a.size)}
        nan = float("nan")
        if a.size:
            entry.update(
                mean_deg=float(a.mean()),
                median_deg=float(np.median(a)),
                std_deg=float(a.std(ddof=1)) if a.size > 1 else nan,
            )
        else:
            entry.update(mean_deg=nan, median_deg=nan, std_deg=nan)
        for lo, hi in _BINS:
            key = f"{int(lo)}_{int(hi)}"
            inb = (a >= lo) & ((a < hi) if hi < 90 else (a <= hi))
            entry[f"frac_{key}"] = float(inb.mean()) if a.size else nan
        entry["null"] = null["null"]
        entry["null_mean_deg"] = float(null["mean_deg"])
        for lo, hi in _BINS:
            key = f"{int(lo)}_{int(hi)}"
            entry[f"null_frac_{key}"] = float(null["cdf"](hi) - null["cdf"](lo))
        entry["test"] = f"one-sample Kolmogorov-Smirnov of {null['transform']} vs U(0, 1)"
        if a.size:
            u = np.clip(null["to_uniform"](a), 0.0, 1.0)
            res = stats.kstest(u, "uniform")
            entry["statistic"] = float(res.statistic)
            entry["p_value"] = float(res.pvalue)
        else:
            entry["statistic"] = nan
            entry["p_value"] = nan
        result["angles"][name] = entry
    return result


def summary_frame(summary: dict) -> pd.DataFrame:
    """The per-angle part of :func:`angle_summary` as a tidy DataFrame (one row per angle)."""
    rows = []
    for name, e in summary["angles"].items():
        rows.append({"angle": name, **{k: v for k, v in e.items() if k not in ("null", "test")}})
    cols = [
        "angle",
        "n",
        "mean_deg",
        "median_deg",
        "std_deg",
        "frac_0_30",
        "frac_30_60",
        "frac_60_90",
        "null_mean_deg",
        "null_frac_0_30",
        "null_frac_30_60",
        "null_frac_60_90",
        "statistic",
        "p_value",
    ]
    return pd.DataFrame(rows, columns=cols)


# ----------------------------------------------------------------------------- figure
def angle_histogram_figure(angles, *, bin_width_deg=10.0, summary=None, title=None):
    """Histograms of the three angles with the isotropic-null density drawn on each.

    Parameters
    ----------
    angles : DataFrame
        As :func:`spindle_angles` returns.
    bin_width_deg : float
        Histogram bin width in degrees (must divide 90 into at least one bin).
    summary : dict, optional
        :func:`angle_summary` of ``angles`` (computed when omitted), for the
        KS p-values in the panel titles.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Three panels (angle to axis, in-plane angle, tilt); bars are densities
        per degree, the red curve the null density (sin, uniform, cos).
    """
    from matplotlib.figure import Figure

    if not (np.isfinite(bin_width_deg) and 0 < bin_width_deg <= 90):
        raise ParameterError(
            f"angle_histogram_figure: bin_width_deg must lie in (0, 90], got {bin_width_deg!r}"
        )
    if summary is None:
        summary = angle_summary(angles)
    labels = {
        "angle_to_axis_deg": "angle to axis (deg)",
        "in_plane_angle_deg": "in-plane angle (deg)",
        "tilt_deg": "apical-basal tilt (deg)",
    }
    nb = max(1, round(90.0 / bin_width_deg))
    edges = np.linspace(0.0, 90.0, nb + 1)
    grid = np.linspace(0.0, 90.0, 181)
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    axes = fig.subplots(1, 3, sharey=False)
    for ax, name in zip(axes, ANGLE_NAMES, strict=True):
        a = pd.to_numeric(angles[name], errors="coerce").to_numpy(float)
        a = a[np.isfinite(a)]
        if a.size:
            ax.hist(
                a,
                bins=edges,
                density=True,
                color="#4c72b0",
                edgecolor="white",
                label=f"spindles (n={a.size})",
            )
        ax.plot(
            grid,
            _NULLS[name]["pdf_per_deg"](grid),
            color="#c44e52",
            lw=2,
            label="random orientation",
        )
        e = summary["angles"][name]
        p = e["p_value"]
        ptxt = "n/a" if not np.isfinite(p) else (f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}")
        ax.set_title(f"{labels[name]}\nKS p = {ptxt}", fontsize=10)
        ax.set_xlim(0, 90)
        ax.set_xticks(np.arange(0, 91, 30))
        ax.set_xlabel(labels[name])
        ax.set_ylabel("density (1/deg)")
    handles = [h for ax in axes for h in ax.get_legend_handles_labels()[0]]
    labels_ = [lb for ax in axes for lb in ax.get_legend_handles_labels()[1]]
    seen = {}
    for h, lb in zip(handles, labels_, strict=True):
        seen.setdefault(lb, h)
    fig.legend(
        list(seen.values()),
        list(seen.keys()),
        loc="outside lower center",
        ncols=2,
        fontsize=9,
        frameon=False,
    )
    if title:
        fig.suptitle(title)
    return fig


# ----------------------------------------------------------------------------- process folder
# These readers belong in io.py (STYLE: only io touches files); they live here until the
# io owner moves them.
def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AirwayImgError(f"{path}: is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise AirwayImgError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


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
    d = Path(path)
    if not d.is_dir():
        raise AirwayImgError(
            f"{d}: is not a folder (expected the output folder of 'airwayimg process')"
        )
    axis_path, geo_path, cont_path = d / "axis.csv", d / "geometry.json", d / "contours.csv"
    for f in (axis_path, geo_path):
        if not f.is_file():
            raise AirwayImgError(f"{d}: has no {f.name}; run 'airwayimg process' to create it")
    geometry = _read_json(geo_path)
    vox = geometry.get("voxel_size_um")
    try:
        vox_arr = np.asarray(vox, float).ravel()
        ok = vox_arr.shape == (3,) and np.all(np.isfinite(vox_arr)) and np.all(vox_arr > 0)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise AirwayImgError(
            f"{geo_path}: 'voxel_size_um' must be three positive numbers [dz, dy, dx], got {vox!r}"
        )
    try:
        frame = pd.read_csv(axis_path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise AirwayImgError(f"{axis_path}: is not a readable CSV file ({exc})") from None
    need = ["x_um", "y_um", "z_um", "tx", "ty", "tz"]
    missing = [c for c in need if c not in frame.columns]
    if missing:
        raise AirwayImgError(f"{axis_path}: lacks column(s) {', '.join(missing)}")
    if len(frame) == 0:
        raise AirwayImgError(f"{axis_path}: has no axis stations")
    pts = frame[["x_um", "y_um", "z_um"]].apply(pd.to_numeric, errors="coerce").to_numpy(float)
    if not np.all(np.isfinite(pts)):
        i = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise AirwayImgError(f"{axis_path}: data row {i + 1} has a missing or non-numeric position")
    method = str(geometry.get("axis_method", "refined"))
    axis = Axis.from_frame(frame, method=method)
    contours = None
    if cont_path.is_file():
        try:
            contours = pd.read_csv(cont_path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise AirwayImgError(f"{cont_path}: is not a readable CSV file ({exc})") from None
        need = ["z_index", "loop_id", "kind", "x_um", "y_um"]
        missing = [c for c in need if c not in contours.columns]
        if missing:
            raise AirwayImgError(f"{cont_path}: lacks column(s) {', '.join(missing)}")
    return axis, geometry, contours


def measure_spindle_file(process_dir, spindles_path, *, fmt="auto", units="um"):
    """What ``airwayimg angles`` computes: the angles of a spindle file and their summary.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (axis, geometry, contours).
    spindles_path : str or Path
        Spindle poles in any layout :func:`read_spindles` reads.
    fmt : {'auto', 'poles', 'fiji', 'napari'}
    units : {'px', 'um'}

    Returns
    -------
    angles : DataFrame
        :func:`spindle_angles` of the file against the folder's axis (``angles.csv``).
    summary : dict
        The run's provenance (version, files, format, units, voxel size, counts) and
        :func:`angle_summary` (``angles_summary.json``).

    Raises
    ------
    AirwayImgError
        A bad folder or spindle file (one sentence naming it).
    """
    from . import __version__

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
        "axis_location": "nearest point on the axis: polyline foot refined on the cubic "
        "Hermite curve through the stations and their tangents",
        "contours_used": contours is not None,
        "n_outside_wall": int(angles["outside_wall"].sum()) if contours is not None else None,
        "n_radial_undefined": int((~angles["radial_defined"]).sum()),
        "n_beyond_axis_end": int(angles["beyond_axis_end"].sum()),
    }
    return angles, {**meta, **angle_summary(angles)}
