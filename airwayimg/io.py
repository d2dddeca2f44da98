"""All file reading and writing of airwayimg.

Writers are atomic: they write to a temporary file in the destination folder and
rename it into place, so a failed run never leaves a half-written output.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._publish import OutputBatch
from ._validate import check_spacing
from .errors import AirwayImgError, ParameterError, StackReadError, VoxelSizeError

__all__ = [
    "atomic_path",
    "write_csv",
    "write_json",
    "json_value",
    "write_bytes",
    "write_png",
    "write_rgba_png",
    "OutputBatch",
    "write_mesh",
    "MESH_FORMATS",
    "SURFACES_FILE",
    "Stack",
    "StackReader",
    "STACK_READERS",
    "read_stack",
    "open_stack",
    "find_surfaces_mesh",
    "FrameSequence",
    "LazyFrame",
    "check_frame_interval",
    "write_stack_tiff",
    "write_hyperstack_tiff",
    "write_slice_folder",
    "natural_sort_key",
    "IMAGE_SUFFIXES",
    "STACK_SUFFIXES",
    "is_stack_folder",
    "slice_files",
    "content_sha256",
    "read_json",
    "read_process_dir",
    "read_csv_table",
    "folder_file",
    "regular_file_kind",
    "SERIES_FILE",
    "FRAMES_DIR",
    "frame_dir",
    "read_series_dir",
]

#: The apical and basal surfaces and the axis, written into every process folder (VTU,
#: cell data ``surface``: 1 apical, 2 basal, 0 axis lines; coordinates x, y, z in um).
SURFACES_FILE = "surfaces.vtu"

#: Mesh file extensions we write, and the meshio format name of each.
MESH_FORMATS = {
    ".vtu": "vtu",
    ".vtk": "vtk",
    ".stl": "stl",
    ".ply": "ply",
    ".obj": "obj",
    ".xdmf": "xdmf",
    ".off": "off",
}


@contextlib.contextmanager
def atomic_path(path, *, suffix: str | None = None):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    Parameters
    ----------
    path : str or Path
        Final destination. Its folder is created if missing.
    suffix : str, optional
        Suffix of the temporary file (defaults to the destination's suffix, so
        writers that pick a format from the extension still work).

    Yields
    ------
    Path
        Where to write. Removed if the block raises.
    """
    from ._interrupt import check_cancelled, critical
    from ._publish import _make_dirs, _remove_empty
    from .errors import OutputError

    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path} is a folder; an output file cannot replace it")
    created: list = []
    _make_dirs(path.parent, created)
    suffix = path.suffix if suffix is None else suffix
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}",
                                   dir=path.parent)
    except BaseException:
        _remove_empty(created)
        raise
    os.close(fd)
    tmp = Path(tmp)
    _default_mode(tmp)
    try:
        yield tmp
        check_cancelled()  # a run stopped by a signal publishes nothing
        with critical():
            os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        _remove_empty(created)
        raise


def _read_umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


_UMASK = _read_umask()  # read once: os.umask is process-wide, not safe to toggle in threads


def _default_mode(path: Path) -> None:
    """Give a temporary file the permissions of a normally created one (mkstemp uses 0600)."""
    os.chmod(path, 0o666 & ~_UMASK)


def json_value(obj):
    """``obj`` as plain JSON values: the one rule every JSON file of airwayimg follows.

    Dicts, lists and tuples are converted item by item; NumPy scalars and arrays become
    Python numbers and lists; paths become strings; a float that is NaN or infinite
    (an undefined statistic) becomes ``None``, written as ``null``, so the file is
    strict JSON that every parser reads.

    Raises
    ------
    TypeError
        A value JSON cannot hold (e.g. an arbitrary object).

    Examples
    --------
    >>> json_value({"a": np.float64("nan"), "b": (np.int64(2), 0.5), "c": np.ones(2)})
    {'a': None, 'b': [2, 0.5], 'c': [1.0, 1.0]}
    """
    if isinstance(obj, dict):
        return {str(k): json_value(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_value(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_value(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"write_json: cannot encode {type(obj).__name__}")


def write_json(data: dict, path) -> Path:
    """Write ``data`` as indented strict JSON, atomically (values as :func:`json_value`:
    NaN and infinities become ``null``)."""
    text = json.dumps(json_value(data), indent=2, allow_nan=False)
    return write_bytes((text + "\n").encode("utf-8"), path)


def write_csv(table, path, *, float_format: str = "%.6g") -> Path:
    """Write a table as CSV without an index, atomically.

    Parameters
    ----------
    table : pandas.DataFrame or dict of str -> 1-D array_like
        The columns in order (a dict's columns must all have the same length).
    path : str or Path
    float_format : str
        ``%``-format of float cells.

    Returns
    -------
    Path

    Notes
    -----
    The text is that of ``DataFrame.to_csv(index=False, float_format=float_format)``:
    floats through ``float_format`` (``inf``, ``-inf``; NaN as an empty cell), integers
    and ``True`` / ``False`` as they print, text quoted only where it holds a comma, a
    quote or a line break. Columns of numbers, bools and text are formatted here
    (several times faster than pandas, and without importing it for a dict); a frame
    with other column types (dates, categories, nullable types) is written by pandas.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.csv"
    >>> _ = write_csv({"z_index": [0, 1], "x_um": [0.5, float("nan")],
    ...                "kind": ["apical", "a, b"]}, p)
    >>> print(p.read_text(), end="")
    z_index,x_um,kind
    0,0.5,apical
    1,,"a, b"
    """
    text = _csv_text(table, float_format)
    if text is None:  # column types we do not format: pandas does
        if isinstance(table, dict):
            import pandas as pd

            table = pd.DataFrame(table)
        with atomic_path(path) as tmp:
            table.to_csv(tmp, index=False, float_format=float_format)
        return Path(path)
    return write_bytes(text.encode("utf-8"), path)


def _csv_quote(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def _csv_cells(values, float_format):
    """The CSV cells of one column (list of str), or None for a type we do not format.

    Each distinct value is formatted once (floats by bit pattern, so ``-0`` stays).
    """
    kind = values.dtype.kind
    if kind in "fiub":
        values = np.ascontiguousarray(values)
        keys = values.view(f"u{values.dtype.itemsize}") if kind == "f" else values
        distinct, where = np.unique(keys, return_inverse=True)
        if kind == "f":
            distinct = distinct.view(values.dtype)
            text = [float_format % v for v in distinct.tolist()]
            for i in np.flatnonzero(np.isnan(distinct)).tolist():
                text[i] = ""
        else:
            text = [str(v) for v in distinct.tolist()]
        return np.array(text, dtype=object)[where.ravel()].tolist()
    if kind == "O":
        items = values.tolist()
        text = {}
        for v in set(items) - {None}:
            if isinstance(v, str):
                text[v] = _csv_quote(v)
            elif isinstance(v, float) and v != v:
                text[v] = ""
            else:
                return None  # numbers or objects in a text column: as pandas prints them
        text[None] = ""
        return [text[v] for v in items]
    return None


def _csv_text(table, float_format):
    """The CSV text of ``table`` (see :func:`write_csv`), or None to leave it to pandas."""
    if isinstance(table, dict):
        names = list(table)
        columns = [np.asarray(table[n]) for n in names]
        if any(c.ndim != 1 for c in columns) or len({len(c) for c in columns}) > 1:
            raise ParameterError(
                f"write_csv: the columns must be 1-D and of one length, got shapes "
                f"{[c.shape for c in columns]}"
            )
    else:
        names = list(table.columns)
        if not table.columns.is_unique or not all(isinstance(n, str) for n in names):
            return None
        import pandas as pd

        columns = []
        for n, d in zip(names, table.dtypes, strict=True):
            if isinstance(d, np.dtype):
                columns.append(table[n].to_numpy())
            elif isinstance(d, pd.StringDtype):  # text columns (pandas >= 3)
                columns.append(table[n].to_numpy(dtype=object, na_value=None))
            else:
                return None  # other extension types (nullable, categorical, dates)
    if len(names) < 2 or not all(isinstance(n, str) for n in names):
        return None  # one column: csv quotes an empty cell, leave such rules to pandas
    cells = []
    for c in columns:
        col = _csv_cells(c, float_format)
        if col is None:
            return None
        cells.append(col)
    lines = [",".join(_csv_quote(n) for n in names)]
    lines.extend(",".join(row) for row in zip(*cells, strict=True))
    return "\n".join(lines) + "\n"


def write_bytes(data: bytes, path) -> Path:
    """Write raw bytes atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_png(figure, path, *, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically (the figure is not closed)."""
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=dpi)
    return Path(path)


def write_rgba_png(image, path) -> Path:
    """Save an (H, W, 3 or 4) uint8 RGB(A) array (a screenshot) as PNG, atomically."""
    import cv2

    from ._validate import check_ndim

    img = check_ndim("write_rgba_png", "image", image, 3)
    if img.dtype != np.uint8 or img.shape[2] not in (3, 4):
        raise ParameterError(
            f"write_rgba_png: image must be (H, W, 3 or 4) uint8, got {img.shape} {img.dtype}"
        )
    code = cv2.COLOR_RGBA2BGRA if img.shape[2] == 4 else cv2.COLOR_RGB2BGR
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(img), code))
    if not ok:  # pragma: no cover - OpenCV always encodes PNG
        raise ParameterError(f"write_rgba_png: {path}: could not encode the image")
    return write_bytes(buf.tobytes(), path)


def write_mesh(mesh, path, *, tmp_path=None, compress=True) -> Path:
    """Write a ``meshio.Mesh`` atomically, the format chosen from the extension.

    Parameters
    ----------
    mesh : meshio.Mesh
    path : str or Path
        Destination; its extension must be one of :data:`MESH_FORMATS`.
    tmp_path : Path, optional
        Write here instead (used by :class:`OutputBatch`, which renames later).
    compress : bool
        .vtu only: zlib-compress the arrays (meshio's default; about 3x smaller and
        10x slower to write than raw binary).

    Raises
    ------
    ParameterError
        Unknown extension ("Pick one of ...").
    """
    import meshio

    from ._validate import check_choice

    path = Path(path)
    ext = path.suffix.lower()
    check_choice("write_mesh", "file extension", ext, MESH_FORMATS)
    fmt = MESH_FORMATS[ext]
    # XDMF keeps its arrays inline (XML) so the file is self-contained and needs no h5py.
    kwargs = {"data_format": "XML"} if fmt == "xdmf" else {}
    if fmt == "stl":
        kwargs = {"binary": True}  # ~5x smaller than ASCII, and reads back without warnings
    if fmt == "vtu" and not compress:
        kwargs = {"compression": None}
    if tmp_path is not None:
        meshio.write(tmp_path, mesh, file_format=fmt, **kwargs)
        return path
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format=fmt, **kwargs)
    return path


# ---------------------------------------------------------------------------- stacks
#: Suffixes of per-slice image files read from a folder (case-insensitive).
IMAGE_SUFFIXES = (".bmp", ".png", ".tif", ".tiff")
_TIFF_SUFFIXES = (".tif", ".tiff", ".btf", ".tf8", ".tf2")
_SINGLE_IMAGE_SUFFIXES = (".bmp", ".png", ".jpg", ".jpeg", ".gif")
_VOXEL_HINT = "pass --voxel-size Z Y X (in um)"

# Length units (as written by OME, ImageJ and others) -> factor to micrometres.
_UM_PER_UNIT = {
    "um": 1.0, "µm": 1.0, "micron": 1.0, "microns": 1.0, "micrometer": 1.0,
    "micrometre": 1.0, "micrometers": 1.0, "micrometres": 1.0,
    "nm": 1e-3, "nanometer": 1e-3, "nanometre": 1e-3, "nanometers": 1e-3,
    "mm": 1e3, "millimeter": 1e3, "millimetre": 1e3, "millimeters": 1e3,
    "cm": 1e4, "centimeter": 1e4, "m": 1e6, "meter": 1e6, "metre": 1e6,
    "pm": 1e-6, "a": 1e-4, "å": 1e-4, "angstrom": 1e-4,
    "inch": 25400.0, "in": 25400.0,
}
# Units meaning "no physical calibration".
_NO_UNIT = ("", "pixel", "pixels", "px", "none")
# Grey value of an RGB pixel (ITU-R BT.601 luma) when the three channels differ.
_LUMA = (0.299, 0.587, 0.114)


@dataclass
class Stack:
    """An image stack read from disk with its voxel size.

    Attributes
    ----------
    data : (Z, Y, X) ndarray
        Grey values in the file's dtype (uint8, uint16, float32...); a read-only
        ``np.memmap`` when the TIFF is contiguous and uncompressed.
    voxel_size_um : tuple of float
        ``(dz, dy, dx)`` in um.
    source : str
        The path as given.
    voxel_size_source : {'ome', 'imagej', 'override', 'tiff-resolution', 'ome-zarr', 'czi', \
'nd2', 'lif', 'imaris-ims'}
        Where the voxel size came from (for vendor files: their format).
    metadata : dict
        Small JSON-able extras: format, dtype, shape, axes, channel, n_channels,
        channel_names, unit, memmap, n_files, rgb_rule...
    frames : (T, Z, Y, X) array-like
        Every time point of the chosen channel. For vendor files opened with
        :func:`open_stack` a lazy Dask array (nothing read until computed); for
        TIFF and folders ``data[None]`` (one frame).
    frame_interval_min : float or None
        Time between frames in minutes, from the file's metadata.
    reader : dict
        Which reader read the file: ``format``, ``library``, ``library_version``,
        ``metadata_used`` (the metadata fields and the values read from them).
        ``process`` records it in ``geometry.json``.
    """

    data: np.ndarray
    voxel_size_um: tuple
    source: str
    voxel_size_source: str
    metadata: dict = field(default_factory=dict)
    frames: object = None
    frame_interval_min: float | None = None
    reader: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.frames is None:
            self.frames = self.data[None]

    @property
    def shape(self) -> tuple:
        return tuple(self.data.shape)

    @property
    def n_frames(self) -> int:
        """Number of time points (the T axis of :attr:`frames`)."""
        return int(self.frames.shape[0])


def natural_sort_key(name) -> list:
    """Sort key that orders embedded numbers numerically (``z2`` before ``z10``).

    Examples
    --------
    >>> sorted(["z10.bmp", "z2.bmp", "z1.bmp"], key=natural_sort_key)
    ['z1.bmp', 'z2.bmp', 'z10.bmp']
    """
    parts = re.split(r"(\d+)", str(name))
    return [int(p) if i % 2 else p.lower() for i, p in enumerate(parts)]


def _um_per(unit, path) -> float | None:
    """Micrometres per ``unit``; None for uncalibrated ('pixel', empty)."""
    if unit is None:
        return None
    u = str(unit).strip().replace("\\u00B5", "µ").replace("\\u00b5", "µ").replace("μ", "µ")
    u = u.lower()
    if u in _NO_UNIT:
        return None
    if u not in _UM_PER_UNIT:
        raise StackReadError(
            f"{path} gives its voxel size in an unknown unit {unit!r}; {_VOXEL_HINT}"
        )
    return _UM_PER_UNIT[u]


def _check_voxel_override(voxel_size_um) -> tuple:
    """A voxel size given by the caller (``--voxel-size``): 3 plausible numbers, um."""
    from ._limits import check_voxel_size

    return check_voxel_size("", voxel_size_um,
                            name="the voxel size given (--voxel-size Z Y X)",
                            error=VoxelSizeError)


def regular_file_kind(path) -> str | None:
    """None for a regular file, a folder or a missing path; else what ``path`` is instead
    (``'a FIFO (named pipe)'``, ``'a device'``, ``'a socket'``), which no reader may open:
    reading one would block for ever or never end."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"  # pragma: no cover


def _check_regular(path, error=StackReadError) -> None:
    kind = regular_file_kind(path)
    if kind is not None:
        raise error(f"{path} is {kind}, not a file; airwayimg reads regular files and folders")


@contextlib.contextmanager
def _tifffile_log():
    """Collect tifffile's warnings (logged, not raised) instead of printing them; yields the
    list of messages (used to tell a truncated file from a malformed one)."""
    import logging

    messages = []

    class _Collect(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    logger = logging.getLogger("tifffile")
    handler = _Collect(level=logging.WARNING)
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield messages
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _quiet_tifffile(fn):
    """Decorator: run ``fn`` with tifffile's log warnings collected, not printed."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _tifffile_log():
            return fn(*args, **kwargs)

    return wrapper


def _tiff_truncation(tf, series, path, messages, error=None) -> str | None:
    """One sentence when the TIFF is cut short (its structure points past its end, or
    reading it ran out of bytes: ``error``)."""
    import struct

    size = os.path.getsize(path)
    end = None
    short_read = isinstance(error, (struct.error, EOFError)) or "failed to read" in str(error)
    if series is None:
        pass
    elif series.dataoffset is not None:
        end = int(series.dataoffset) + int(series.nbytes)
    else:
        try:
            ends = [int(o) + int(b) for pg in tf.pages
                    for o, b in zip(pg.dataoffsets, pg.databytecounts, strict=False)]
            end = max(ends) if ends else None
        except Exception:
            end = None
    cut = end is not None and end > size
    # tifffile logs these when a page's offset lies at or past the end of the file
    past_end = ("invalid page offset", "invalid offset to page")
    if cut or short_read or any(p in m for m in messages for p in past_end):
        beyond = f" (its image data reach byte {end})" if cut else ""
        return (
            f"{path} is truncated: the file ends at byte {size} but its TIFF structure "
            f"continues beyond it{beyond}; it was probably cut short while copying or saving"
        )
    return None


def _tiff_magic(path) -> bool:
    """True when the file starts like a TIFF (classic or BigTIFF, either byte order)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError:
        return False
    return head in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")


def _declared_zyx(series) -> tuple:
    """(Z, Y, X) of one channel and time point of a tifffile series, from its header."""
    dims = dict(zip(series.axes, series.shape, strict=False))
    ny, nx = int(dims.get("Y", 1)), int(dims.get("X", 1))
    rest = [int(n) for a, n in zip(series.axes, series.shape, strict=False)
            if a not in "YXSCT"]
    return (int(np.prod(rest)) if rest else 1, ny, nx)


def _check_read_memory(path, zyx, dtype, decoded_bytes, work_bytes_per_voxel) -> None:
    """Refuse a stack whose decoding (plus the caller's work) would not fit in memory."""
    from ._limits import check_memory

    voxels = float(np.prod([float(v) for v in zyx]))
    need = float(decoded_bytes) + voxels * float(work_bytes_per_voxel)
    if need <= 0:
        return
    z, y, x = zyx
    doing = "reading and processing" if work_bytes_per_voxel else "reading"
    check_memory(need, f"{path}: {doing} its {z} x {y} x {x} {np.dtype(dtype)} voxels",
                 hint="crop or bin the stack, or free memory")


def _ome_voxel(tf, path):
    """(dz, dy, dx) from OME-XML Pixels PhysicalSize* (None where missing), plus extras."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(tf.ome_metadata)
    except ET.ParseError as exc:
        raise StackReadError(f"{path} has unreadable OME metadata ({exc})") from None
    pixels = next((el for el in root.iter() if el.tag.rsplit("}", 1)[-1] == "Pixels"), None)
    if pixels is None:
        return (None, None, None), {}
    out = []
    for ax in "ZYX":
        val = pixels.get(f"PhysicalSize{ax}")
        if val is None:
            out.append(None)
            continue
        try:
            val = float(val)
        except ValueError:
            raise StackReadError(f"{path} has an unreadable OME PhysicalSize{ax} {val!r}") from None
        f = _um_per(pixels.get(f"PhysicalSize{ax}Unit", "µm"), path)
        out.append(None if f is None or not val > 0 else val * f)
    return tuple(out), {"ome_dimension_order": pixels.get("DimensionOrder")}


def _resolution_um(page, factor):
    """(dy, dx) from X/YResolution (pixels per unit, so inverted) times um per unit."""
    dyx = []
    for tag in ("YResolution", "XResolution"):
        t = page.tags.get(tag)
        if t is None:
            return None
        num, den = t.value if isinstance(t.value, tuple) else (t.value, 1)
        if not num or not den:
            return None
        dyx.append(factor * den / num)
    return tuple(dyx)


def _tiff_voxel(tf, path):
    """Voxel size (dz, dy, dx; None where unknown), its source and the unit."""
    page = tf.pages.first if hasattr(tf.pages, "first") else tf.pages[0]
    if tf.is_ome and tf.ome_metadata:
        (dz, dy, dx), _ = _ome_voxel(tf, path)
        if dy is not None or dx is not None or dz is not None:
            return (dz, dy, dx), "ome", "um"
    if tf.is_imagej:
        md = tf.imagej_metadata or {}
        f = _um_per(md.get("unit"), path)
        if f is not None:
            dyx = _resolution_um(page, f)
            dy, dx = dyx if dyx is not None else (None, None)
            sp = md.get("spacing")
            dz = float(sp) * f if sp is not None and float(sp) > 0 else None
            return (dz, dy, dx), "imagej", md.get("unit")
        return (None, None, None), "imagej", None
    # Plain TIFF: only the resolution tags with a physical ResolutionUnit (2 inch, 3 cm).
    ru = page.tags.get("ResolutionUnit")
    ru = int(ru.value) if ru is not None else 2
    factor = {2: 25400.0, 3: 10000.0}.get(ru)
    if factor is not None:
        dyx = _resolution_um(page, factor)
        if dyx is not None and not (dyx[0] == dyx[1] == factor / 72.0):  # 72 dpi: a default
            return (None, dyx[0], dyx[1]), "tiff-resolution", "um"
    return (None, None, None), "tiff-resolution", None


def _to_grey(data, path, axis):
    """Collapse an RGB(A) sample axis: one channel if all equal, else BT.601 luma (warns)."""
    n = data.shape[axis]
    if n not in (3, 4):
        raise StackReadError(
            f"{path} has {n} samples per pixel; only grey or RGB(A) images are read"
        )
    rgb = [np.take(data, i, axis=axis) for i in range(3)]
    if np.array_equal(rgb[0], rgb[1]) and np.array_equal(rgb[0], rgb[2]):
        return rgb[0], "rgb-equal-channels"
    warnings.warn(
        f"{path} is an RGB image; converted to grey as 0.299 R + 0.587 G + 0.114 B",
        stacklevel=3,
    )
    grey = sum(w * c.astype(np.float32) for w, c in zip(_LUMA, rgb, strict=True))
    if np.issubdtype(data.dtype, np.integer):
        info = np.iinfo(data.dtype)
        grey = np.clip(np.rint(grey), info.min, info.max).astype(data.dtype)
    return grey, "rgb-luma-bt601"


def _select_axes(data, axes, path, channel):
    """Reduce a tifffile series array with ``axes`` to (Z, Y, X); returns (array, extras)."""
    axes = list(axes)
    extra = {"axes": "".join(axes)}
    if "S" in axes:
        i = axes.index("S")
        if data.shape[i] == 1:
            data = np.take(data, 0, axis=i)
        else:
            data, extra["rgb_rule"] = _to_grey(data, path, i)
        axes.pop(i)
    if "T" in axes:
        i = axes.index("T")
        if data.shape[i] > 1:
            raise StackReadError(
                f"{path} is a time series of {data.shape[i]} frames (T axis); read_stack reads "
                "one time point ('airwayimg process' and open_stack read every frame), or, if "
                "the frames are really z-slices, swap them in Fiji Image > Properties"
            )
        data = np.take(data, 0, axis=i)
        axes.pop(i)
    n_channels = 1
    if "C" in axes:
        i = axes.index("C")
        n_channels = data.shape[i]
        if n_channels > 1 and channel is None:
            raise StackReadError(
                f"{path} has {n_channels} channels; pass --channel N (0 to {n_channels - 1})"
            )
        c = 0 if channel is None else channel
        if not 0 <= c < n_channels:
            raise StackReadError(
                f"{path} has {n_channels} channel(s); "
                f"--channel {channel} is not in 0 to {n_channels - 1}"
            )
        data = np.take(data, c, axis=i) if n_channels > 1 else np.take(data, 0, axis=i)
        axes.pop(i)
        extra["channel"] = int(c)
    elif channel not in (None, 0):
        raise StackReadError(f"{path} has 1 channel; --channel {channel} is not available")
    extra["n_channels"] = int(n_channels)
    if axes[-2:] != ["Y", "X"]:
        raise StackReadError(f"{path} has unsupported axes {''.join(axes)!r} (no Y X image plane)")
    # Squeeze every other axis of length 1; one stacking axis (Z, or generic I/Q pages) remains.
    keep = [i for i, a in enumerate(axes[:-2]) if data.shape[i] > 1]
    if len(keep) > 1:
        names = "".join(axes[i] for i in keep)
        raise StackReadError(f"{path} has more than one stacking axis ({names!r}); expected Z only")
    squeeze = tuple(i for i in range(len(axes) - 2) if i not in keep)
    if squeeze:
        data = data.squeeze(axis=squeeze)
    if data.ndim == 2 or (data.ndim == 3 and data.shape[0] == 1):
        raise StackReadError(
            f"{path} is a single 2-D image (1 slice); a Z-stack of at least 2 slices is needed"
        )
    return data, extra


def _read_tiff(path, channel, work_bytes_per_voxel=0.0):
    with _tifffile_log() as messages:
        return _read_tiff_logged(path, channel, work_bytes_per_voxel, messages)


def _read_tiff_logged(path, channel, work_bytes_per_voxel, messages):
    import tifffile

    try:
        tf = tifffile.TiffFile(path)
    except Exception as exc:  # tifffile raises TiffFileError, ValueError, struct.error...
        cut = _tiff_truncation(None, None, path, messages, exc) if _tiff_magic(path) else None
        raise StackReadError(cut or f"{path} is not a readable TIFF image ({exc})") from None
    with tf:
        try:
            series = tf.series[0] if tf.series else None
            axes = series.axes if series is not None else ""
            page = series.pages[0] if series is not None else None
        except Exception as exc:
            cut = _tiff_truncation(tf, None, path, messages, exc)
            raise StackReadError(cut or f"{path} has an unreadable TIFF structure ({exc})") \
                from None
        cut = _tiff_truncation(tf, series, path, messages) if series is not None else None
        if cut:
            raise StackReadError(cut)
        if series is None or page is None:
            raise StackReadError(f"{path} contains no image data")
        try:
            voxel, src, unit = _tiff_voxel(tf, path)
        except StackReadError:
            raise
        except Exception as exc:
            raise StackReadError(f"{path} has unreadable metadata ({exc})") from None
        dims = dict(zip(axes, series.shape, strict=False))
        if int(dims.get("T", 1)) > 1:
            raise StackReadError(
                f"{path} is a time series of {dims['T']} frames (T axis); read_stack reads "
                "one time point ('airwayimg process' and open_stack read every frame), or, if "
                "the frames are really z-slices, swap them in Fiji Image > Properties"
            )
        contiguous = (
            series.dataoffset is not None
            and getattr(page, "compression", 1) == 1
            and not getattr(page, "is_tiled", False)
        )
        _check_read_memory(path, _declared_zyx(series), series.dtype,
                           0 if contiguous else series.nbytes, work_bytes_per_voxel)
        data, mapped = None, False
        if contiguous:
            try:
                data = tifffile.memmap(path, series=0, mode="r")
                mapped = True
            except Exception:
                data = None
        if data is None:
            try:
                data = series.asarray()
            except MemoryError:
                raise StackReadError(f"{path}: its image data do not fit in memory") from None
            except Exception as exc:
                cut = _tiff_truncation(tf, series, path, messages, exc)
                raise StackReadError(cut or f"{path} has unreadable image data ({exc})") \
                    from None
        fmt = "ome-tiff" if tf.is_ome else "imagej-tiff" if tf.is_imagej else "tiff"
        n_series = len(tf.series)
    if data.ndim != len(axes):
        raise StackReadError(f"{path} has inconsistent axes {axes!r} for shape {data.shape}")
    data, extra = _select_axes(data, axes, path, channel)
    extra.update(
        {
            "format": fmt,
            "memmap": isinstance(data, np.memmap) and mapped,
            "unit": unit,
            "n_series": n_series,
        }
    )
    return data, voxel, src, extra


@_quiet_tifffile
def _read_slice_file(p):
    """One 2-D slice (grey) from a BMP/PNG/TIFF file; returns (array, rgb rule or None)."""
    if p.suffix.lower() in (".tif", ".tiff"):
        import tifffile

        try:
            img = tifffile.imread(p)
        except Exception as exc:
            raise StackReadError(f"{p} is not a readable TIFF image ({exc})") from None
        img = np.squeeze(img)
        if img.ndim == 3 and img.shape[-1] in (3, 4):
            return _to_grey(img, p, -1)
    else:
        import cv2

        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise StackReadError(f"{p} is not a readable image")
        if img.ndim == 3 and img.shape[-1] in (3, 4):
            img = img[..., [2, 1, 0]]  # OpenCV gives BGR(A)
            return _to_grey(img, p, -1)
    if img.ndim != 2:
        raise StackReadError(f"{p} is not a 2-D slice (shape {img.shape})")
    return img, None


def slice_files(folder) -> list:
    """The slice images :func:`read_stack` reads from ``folder``, in reading order.

    Files whose suffix is one of :data:`IMAGE_SUFFIXES`, hidden files (``.name``)
    excluded, in natural order (``z2`` before ``z10``).

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    list of Path
    """
    folder = Path(folder)
    files = [
        p
        for p in folder.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES
    ]
    return sorted(files, key=lambda p: natural_sort_key(p.name))


def content_sha256(path, *, chunk_bytes: int = 1 << 22) -> str:
    """SHA-256 (hex) of the bytes :func:`read_stack` would read from ``path``.

    A file: the digest of its bytes.  A folder of slices: the digest of each slice
    file's name, size and bytes, in reading order (:func:`slice_files`), so renaming,
    reordering, adding or editing a slice changes it.  An OME-Zarr folder
    (:func:`is_stack_folder`): the same over every file in it (metadata and chunks,
    hidden ``.zarray``/``.zattrs`` included), by relative path.

    Parameters
    ----------
    path : str or Path
    chunk_bytes : int
        Read size, bytes.

    Returns
    -------
    str
        64 hex digits.

    Raises
    ------
    StackReadError
        ``path`` does not exist.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.bin"
    >>> _ = p.write_bytes(b"abc")
    >>> content_sha256(p)[:16]
    'ba7816bf8f01cfea'
    """
    import hashlib

    path = Path(path)
    if not path.exists():
        raise StackReadError(f"{path} does not exist")
    h = hashlib.sha256()
    if is_stack_folder(path):
        files = sorted((f for f in path.rglob("*") if f.is_file()),
                       key=lambda f: f.relative_to(path).as_posix())
    elif path.is_dir():
        files = slice_files(path)
    else:
        files = [path]
    for f in files:
        if path.is_dir():
            h.update(f"{f.relative_to(path).as_posix()}\0{f.stat().st_size}\0".encode())
        with open(f, "rb") as fh:
            while block := fh.read(chunk_bytes):
                h.update(block)
    return h.hexdigest()


def _read_folder(folder, work_bytes_per_voxel=0.0):
    if not any(p.is_file() and not p.name.startswith(".") for p in folder.iterdir()):
        raise StackReadError(
            f"folder {folder} is empty; expected per-slice images (BMP, PNG or TIFF)"
        )
    files = slice_files(folder)
    if not files:
        raise StackReadError(f"folder {folder} holds no images (BMP, PNG or TIFF slices)")
    if len(files) == 1:
        raise StackReadError(
            f"folder {folder} holds a single 2-D image (1 slice); "
            "a Z-stack of at least 2 slices is needed"
        )
    rules = set()
    data = None
    for z, p in enumerate(files):
        img, rule = _read_slice_file(p)
        if data is None:
            zyx = (len(files), *img.shape)
            _check_read_memory(f"folder {folder}", zyx, img.dtype,
                               float(np.prod(zyx)) * img.dtype.itemsize, work_bytes_per_voxel)
            data = np.empty(zyx, dtype=img.dtype)
        elif img.shape != data.shape[1:]:
            raise StackReadError(
                f"folder {folder} has slices of different sizes: {files[0].name} is "
                f"{data.shape[1]}x{data.shape[2]} "
                f"but {p.name} is {img.shape[0]}x{img.shape[1]}"
            )
        if img.dtype != data.dtype:  # mixed bit depths: the wider type for all
            data = data.astype(np.result_type(data.dtype, img.dtype))
        if rule:
            rules.add(rule)
        data[z] = img
    extra = {
        "format": "folder",
        "n_files": len(files),
        "first_file": files[0].name,
        "last_file": files[-1].name,
        "memmap": False,
        "n_channels": 1,
        "axes": "ZYX",
        "unit": None,
    }
    if rules:
        extra["rgb_rule"] = sorted(rules)[-1]
    return data, extra


# ---------------------------------------------------------------------------- time series
#: Time units (ImageJ ``tunit``, OME ``TimeIncrementUnit``...) -> minutes per unit.
_MIN_PER_UNIT = {
    "s": 1 / 60, "sec": 1 / 60, "secs": 1 / 60, "second": 1 / 60, "seconds": 1 / 60,
    "ms": 1 / 60e3, "msec": 1 / 60e3, "millisecond": 1 / 60e3, "milliseconds": 1 / 60e3,
    "µs": 1 / 60e6, "us": 1 / 60e6, "microsecond": 1 / 60e6, "microseconds": 1 / 60e6,
    "ns": 1 / 60e9, "nanosecond": 1 / 60e9, "nanoseconds": 1 / 60e9,
    "min": 1.0, "mins": 1.0, "minute": 1.0, "minutes": 1.0,
    "h": 60.0, "hr": 60.0, "hrs": 60.0, "hour": 60.0, "hours": 60.0,
    "d": 1440.0, "day": 1440.0, "days": 1440.0,
}
_INTERVAL_HINT = "pass --frame-interval MIN"


def _minutes(value, unit, path, field_name) -> float | None:
    """``value`` in ``unit`` as minutes; None for no value (absent, 0 or not finite)."""
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise StackReadError(
            f"{path} has an unreadable frame interval {field_name}={value!r}; {_INTERVAL_HINT}"
        ) from None
    if not np.isfinite(v) or v <= 0:
        return None
    u = str(unit).strip().replace("\\u00B5", "µ").replace("\\u00b5", "µ").replace("μ", "µ")
    factor = _MIN_PER_UNIT.get(u.lower() if u != "µs" else u)
    if factor is None:
        raise StackReadError(
            f"{path} gives its frame interval in an unknown time unit {unit!r}; {_INTERVAL_HINT}"
        )
    return v * factor


def _plausible_interval(minutes, path, field):
    """``(minutes, field)`` of a frame interval read from metadata, checked plausible."""
    from ._limits import FRAME_INTERVAL_RANGE_MIN

    lo, hi = FRAME_INTERVAL_RANGE_MIN
    if not lo <= minutes <= hi:
        raise StackReadError(
            f"{path}: the frame interval in its metadata ({field}: {minutes:.6g} min) is not "
            f"plausible (outside {lo:g}-{hi:g} min); {_INTERVAL_HINT}"
        )
    return minutes, field


def check_frame_interval(frame_interval_min, *, func="open_stack") -> float | None:
    """A frame interval given by the caller (``--frame-interval``): None or a number > 0, min."""
    if frame_interval_min is None:
        return None
    try:
        v = float(frame_interval_min)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(frame_interval_min, bool) or not np.isfinite(v) or v <= 0:
        raise ParameterError(
            f"{func}: the frame interval given (--frame-interval MIN) must be a number of "
            f"minutes > 0, got {frame_interval_min!r}"
        )
    from ._limits import FRAME_INTERVAL_RANGE_MIN

    lo, hi = FRAME_INTERVAL_RANGE_MIN
    if not lo <= v <= hi:
        raise ParameterError(
            f"{func}: the frame interval given (--frame-interval MIN), {v:g} min, is not "
            f"plausible (outside {lo:g}-{hi:g} min)"
        )
    return v


def _tiff_frame_interval(tf, path):
    """(minutes or None, the metadata field used) of a TIFF time series."""
    import xml.etree.ElementTree as ET

    if tf.is_ome and tf.ome_metadata:
        try:
            root = ET.fromstring(tf.ome_metadata)
        except ET.ParseError as exc:
            raise StackReadError(f"{path} has unreadable OME metadata ({exc})") from None
        pixels = next((el for el in root.iter() if el.tag.rsplit("}", 1)[-1] == "Pixels"), None)
        if pixels is not None:
            unit = pixels.get("TimeIncrementUnit", "s")
            v = _minutes(pixels.get("TimeIncrement"), unit, path, "TimeIncrement")
            if v is not None:
                return _plausible_interval(
                    v, path, f"OME Pixels TimeIncrement ({pixels.get('TimeIncrement')} {unit})")
            # else: the planes' DeltaT of the first slice and channel, median step
            times = []
            for el in pixels:
                if el.tag.rsplit("}", 1)[-1] != "Plane" or el.get("DeltaT") is None:
                    continue
                if int(el.get("TheZ", 0)) == 0 and int(el.get("TheC", 0)) == 0:
                    m = _minutes(el.get("DeltaT"), el.get("DeltaTUnit", "s"), path, "DeltaT")
                    times.append((int(el.get("TheT", 0)), 0.0 if m is None else m))
            if len(times) > 1:
                t = np.array([v for _, v in sorted(times)])
                step = float(np.median(np.diff(t)))
                if step > 0:
                    return _plausible_interval(step, path, "OME Plane DeltaT (median step)")
        return None, None
    if tf.is_imagej:
        md = tf.imagej_metadata or {}
        unit = md.get("tunit") or "sec"
        v = _minutes(md.get("finterval"), unit, path, "finterval")
        if v is not None:
            return _plausible_interval(v, path, f"ImageJ finterval ({md.get('finterval')} {unit})")
    return None, None


class LazyFrame:
    """One frame of a :class:`FrameSequence`: read when turned into an array.

    Small and picklable (a reader and an index), so a worker process reads the
    frame itself. ``np.asarray(frame)`` gives the (Z, Y, X) pixels.
    """

    def __init__(self, reader, index: int, shape: tuple, dtype):
        self.reader = reader
        self.index = int(index)
        self.shape = tuple(int(v) for v in shape)
        self.dtype = np.dtype(dtype)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __array__(self, dtype=None, copy=None):
        data = self.reader(self.index)
        if tuple(data.shape) != self.shape:
            raise StackReadError(
                f"{self.reader.describe(self.index)} is {_zyx_text(data.shape)} but frame 0 is "
                f"{_zyx_text(self.shape)}; every frame of a time series needs the same size"
            )
        return data if dtype is None else np.asarray(data, dtype=dtype)

    def __getitem__(self, key):
        return np.asarray(self)[key]


class FrameSequence:
    """The frames of a time series as a lazy (T, Z, Y, X) array, read one frame at a time.

    ``frames[t]`` reads frame ``t`` as a (Z, Y, X) ndarray, ``frames[t, z]`` one
    slice of it, ``frames[a:b]`` is the sequence of those frames (nothing read);
    :meth:`lazy` gives a picklable handle that a worker process reads.

    Parameters
    ----------
    reader : callable(int) -> (Z, Y, X) ndarray
        Reads frame ``i`` of the file; picklable, with ``describe(i)`` naming it.
    frame_shape : tuple of 3 int
    dtype : numpy dtype
    indices : sequence of int, optional
        Frames of the file in this sequence (default all ``reader.n_frames``).
    """

    ndim = 4

    def __init__(self, reader, frame_shape, dtype, indices=None):
        self.reader = reader
        self.frame_shape = tuple(int(v) for v in frame_shape)
        self.dtype = np.dtype(dtype)
        self.indices = np.arange(reader.n_frames) if indices is None else np.asarray(indices)

    @property
    def shape(self) -> tuple:
        return (len(self.indices), *self.frame_shape)

    def __len__(self) -> int:
        return len(self.indices)

    def lazy(self, t: int) -> LazyFrame:
        """Frame ``t`` of this sequence, unread."""
        return LazyFrame(self.reader, int(self.indices[t]), self.frame_shape, self.dtype)

    def __getitem__(self, key):
        rest = ()
        if isinstance(key, tuple):
            key, rest = key[0], key[1:]
        if isinstance(key, slice):
            sub = FrameSequence(self.reader, self.frame_shape, self.dtype, self.indices[key])
            if not rest:
                return sub
            return np.stack([np.asarray(sub.lazy(i))[rest] for i in range(len(sub))])
        t = int(key)
        if t < 0:
            t += len(self)
        if not 0 <= t < len(self):
            raise IndexError(f"frame {key} is outside 0..{len(self) - 1}")
        data = np.asarray(self.lazy(t))
        return data[rest] if rest else data

    def __array__(self, dtype=None, copy=None):
        out = np.stack([np.asarray(self.lazy(i)) for i in range(len(self))])
        return out if dtype is None else out.astype(dtype)


def _zyx_text(shape) -> str:
    z, y, x = (int(v) for v in shape[-3:]) if len(shape) >= 3 else (1, *shape[-2:])
    return f"{z} slices of {y} x {x} pixels"


class _TiffFrames:
    """Frame ``i`` of a TIFF time series (ImageJ hyperstack, OME-TIFF with T): its pages.

    Uncompressed contiguous files are memory-mapped (the frame is a view); others
    read only the pages of that frame (``TiffFile.asarray(key=...)``).
    """

    def __init__(self, path, axes, shape, channel, contiguous):
        self.path = str(path)
        self.axes = str(axes)
        self.shape = tuple(int(v) for v in shape)
        self.channel = channel
        self.contiguous = bool(contiguous)
        self.n_frames = self.shape[self.axes.index("T")]

    def describe(self, i) -> str:
        return f"frame {i} of {self.path}"

    @_quiet_tifffile
    def __call__(self, i):
        import tifffile

        it = self.axes.index("T")
        rest_axes = self.axes[:it] + self.axes[it + 1 :]
        data = None
        if self.contiguous:
            try:
                mm = tifffile.memmap(self.path, series=0, mode="r")
                data = mm[(slice(None),) * it + (int(i),)]
            except Exception:
                data = None
        if data is None:
            # pages: every axis before the image plane (Y X, and S for RGB samples)
            n_page_axes = self.axes.index("Y")
            page_shape = self.shape[:n_page_axes]
            grid = [np.arange(n) for n in page_shape]
            grid[it] = np.array([int(i)])
            idx = np.stack(np.meshgrid(*grid, indexing="ij"), -1).reshape(-1, n_page_axes)
            keys = np.ravel_multi_index(tuple(idx.T), page_shape).tolist()
            try:
                with tifffile.TiffFile(self.path) as tf:
                    pages = tf.asarray(key=keys, series=0)
            except Exception as exc:
                raise StackReadError(f"{self.describe(i)} has unreadable image data ({exc})") \
                    from None
            sub = list(page_shape)
            sub[it] = 1
            data = pages.reshape(tuple(sub[:it] + sub[it + 1 :]) + self.shape[n_page_axes:])
        frame, _ = _select_axes(data, rest_axes, self.path, self.channel)
        return frame


class _FileFrames:
    """Frame ``i`` of a folder of per-frame stack files (``t000.tif``, ``t001.tif``...)."""

    def __init__(self, files, channel):
        self.files = [str(f) for f in files]
        self.channel = channel
        self.n_frames = len(self.files)

    def describe(self, i) -> str:
        return f"frame {i} ({Path(self.files[i]).name})"

    def __call__(self, i):
        data, _voxel, _src, _extra = _read_tiff(Path(self.files[i]), self.channel)
        return data


class _FolderFrames:
    """Frame ``i`` of a folder of per-frame slice folders (``t000/z0.bmp``...)."""

    def __init__(self, folders):
        self.folders = [str(f) for f in folders]
        self.n_frames = len(self.folders)

    def describe(self, i) -> str:
        return f"frame {i} ({Path(self.folders[i]).name}/)"

    def __call__(self, i):
        data, _extra = _read_folder(Path(self.folders[i]))
        return data


def _frames_stack(frames, *, voxel, src, src_path, interval, interval_field, extra) -> Stack:
    """The Stack of a lazy time series; ``reader`` records the frame-interval field used."""
    extra = {
        **extra,
        "axes": "TZYX",
        "n_frames": int(len(frames)),
        "lazy": True,
        "dtype": str(frames.dtype),
        "shape": list(frames.frame_shape),
    }
    stack = Stack(
        data=frames.lazy(0),
        voxel_size_um=tuple(float(v) for v in voxel),
        source=src_path,
        voxel_size_source=src,
        metadata=extra,
        frames=frames,
        frame_interval_min=interval,
    )
    record = _tiff_reader_record(stack)
    record["metadata_used"]["frame_interval"] = interval_field or "none found"
    stack.reader = record
    return stack


@_quiet_tifffile
def _tiff_series(path: Path, src_path, override, channel, *, read_interval=True):
    """A lazy Stack of a TIFF whose T axis has more than one frame; None otherwise.

    ``read_interval=False`` skips the frame-interval metadata (the caller gives one).
    """
    import tifffile

    try:
        tf = tifffile.TiffFile(path)
    except Exception:
        return None  # not a TIFF: read_stack says what is wrong with it
    with tf:
        try:
            if not tf.series:
                return None
            series = tf.series[0]
            axes, shape = series.axes, tuple(series.shape)
        except Exception:
            return None  # a malformed structure: read_stack says what is wrong with it
        if ("T" not in axes or "Y" not in axes or len(axes) != len(shape)
                or shape[axes.index("T")] <= 1):
            return None
        try:
            voxel, src, unit = _tiff_voxel(tf, path)
        except StackReadError:
            raise
        except Exception as exc:
            raise StackReadError(f"{path} has unreadable metadata ({exc})") from None
        interval, interval_field = (
            _tiff_frame_interval(tf, path) if read_interval else (None, None)
        )
        page = series.pages[0]
        contiguous = (
            series.dataoffset is not None
            and getattr(page, "compression", 1) == 1
            and not getattr(page, "is_tiled", False)
        )
        fmt = "ome-tiff" if tf.is_ome else "imagej-tiff" if tf.is_imagej else "tiff"
        n_series = len(tf.series)
    reader = _TiffFrames(path, axes, shape, channel, contiguous)
    try:
        first = reader(0)  # checks the channel and the axes once, here
    except StackReadError as exc:
        if "single 2-D image" in str(exc):
            raise StackReadError(
                f"{path} is a time series of {reader.n_frames} single 2-D images (axes "
                f"{axes!r}); if the frames are really z-slices, swap them in Fiji Image > "
                "Properties"
            ) from None
        raise
    voxel, overridden = _resolve_voxel(voxel, str(path), override)
    n_channels = int(shape[axes.index("C")]) if "C" in axes else 1
    extra = {"format": fmt, "unit": unit, "n_series": n_series, "memmap": contiguous,
             "n_channels": n_channels}
    if "C" in axes:
        extra["channel"] = 0 if channel is None else int(channel)
    frames = FrameSequence(reader, first.shape, first.dtype)
    return _frames_stack(
        frames, voxel=voxel, src="override" if overridden else src, src_path=src_path,
        interval=interval, interval_field=interval_field, extra=extra,
    )


@_quiet_tifffile
def _is_stack_file(p: Path) -> bool:
    """True for a TIFF holding more than one plane besides its colour samples (a 3-D stack)."""
    import tifffile

    if p.suffix.lower() not in _TIFF_SUFFIXES:
        return False
    try:
        with tifffile.TiffFile(p) as tf:
            if not tf.series:
                return False
            s = tf.series[0]
            planes = [n for a, n in zip(s.axes, s.shape, strict=True) if a not in "YXS"]
    except Exception:
        return False
    return int(np.prod(planes)) > 1 if planes else False


def _subfolders(folder: Path) -> list:
    subs = [p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return sorted(subs, key=lambda p: natural_sort_key(p.name))


def _folder_layout(folder: Path):
    """('stacks', files) for per-frame stack files, ('folders', subfolders) for per-frame
    slice folders, or None for a folder of slices (one stack)."""
    files = slice_files(folder)
    if files:
        return ("stacks", files) if _is_stack_file(files[0]) else None
    subs = [s for s in _subfolders(folder) if slice_files(s)]
    return ("folders", subs) if subs else None


@_quiet_tifffile
def _folder_series(folder: Path, src_path, override, channel):
    """A lazy Stack of a folder of per-frame stacks or per-frame slice folders; None for a
    folder of slices.

    Every frame is checked against frame 0 (slice count, slice size; for stack files
    also pixel type and voxel size) before anything is read, and the first frame that
    differs is named.
    """
    import tifffile

    layout = _folder_layout(folder)
    if layout is None:
        return None
    kind, items = layout
    if kind == "stacks":
        not_stack = [f for f in items if not _is_stack_file(f)]
        if not_stack:
            raise StackReadError(
                f"folder {folder} holds per-frame stacks ({items[0].name} ...) but "
                f"{not_stack[0].name} is not a multi-page TIFF stack; a time-lapse folder "
                "holds one TIFF stack per frame"
            )
        heads = []
        for i, f in enumerate(items):
            try:
                with tifffile.TiffFile(f) as tf:
                    s = tf.series[0]
                    voxel_i, src_i, unit_i = _tiff_voxel(tf, f)
                    heads.append((s.axes, tuple(s.shape), str(s.dtype), voxel_i, src_i, unit_i))
            except StackReadError:
                raise
            except Exception as exc:
                raise StackReadError(f"frame {i} ({f}) is not a readable TIFF ({exc})") from None
            if "T" in s.axes and s.shape[s.axes.index("T")] > 1:
                raise StackReadError(
                    f"frame {i} ({f.name}) of folder {folder} is itself a time series"
                )
        reader = _FileFrames(items, channel)
        first = reader(0)
        axes0, shape0, dtype0, voxel0, src0, unit0 = heads[0]
        for i, (axes_i, shape_i, dtype_i, voxel_i, _, _) in enumerate(heads[1:], start=1):
            if (axes_i, shape_i) != (axes0, shape0):
                other = reader(i)
                raise StackReadError(
                    f"folder {folder}: frame {i} ({items[i].name}) is {_zyx_text(other.shape)} "
                    f"but frame 0 ({items[0].name}) is {_zyx_text(first.shape)}; every frame "
                    "of a time series needs the same size"
                )
            if dtype_i != dtype0:
                raise StackReadError(
                    f"folder {folder}: frame {i} ({items[i].name}) is {dtype_i} but frame 0 "
                    f"({items[0].name}) is {dtype0}; every frame needs the same pixel type"
                )
            if override is None and not np.allclose(
                np.array(voxel_i, dtype=float), np.array(voxel0, dtype=float),
                rtol=1e-6, equal_nan=True,
            ):
                raise StackReadError(
                    f"folder {folder}: frame {i} ({items[i].name}) has voxel size {voxel_i} "
                    f"but frame 0 ({items[0].name}) has {voxel0} (um; z, y, x); "
                    f"{_VOXEL_HINT} to use one for all"
                )
        voxel, overridden = _resolve_voxel(voxel0, f"{items[0]} (frame 0)", override)
        src = "override" if overridden else src0
        extra = {"format": "frame-stacks", "n_files": len(items), "first_file": items[0].name,
                 "last_file": items[-1].name, "memmap": False, "n_channels": 1, "unit": unit0}
    else:
        counts = []
        for i, sub in enumerate(items):
            files = slice_files(sub)
            if len(files) < 2:
                raise StackReadError(
                    f"folder {folder}: frame {i} ({sub.name}/) holds {len(files)} slice image; "
                    "a Z-stack of at least 2 slices is needed"
                )
            img, _ = _read_slice_file(files[0])
            counts.append((len(files), tuple(img.shape), str(img.dtype)))
            n0, shape0, dtype0 = counts[0]
            if (len(files), tuple(img.shape)) != (n0, shape0):
                raise StackReadError(
                    f"folder {folder}: frame {i} ({sub.name}/) is "
                    f"{_zyx_text((len(files), *img.shape))} but frame 0 ({items[0].name}/) is "
                    f"{_zyx_text((n0, *shape0))}; every frame of a time series needs the same "
                    "size"
                )
        if channel not in (None, 0):
            raise StackReadError(
                f"folder {folder} holds grey slices (1 channel); --channel {channel} is not "
                "available"
            )
        reader = _FolderFrames(items)
        first = reader(0)
        voxel, overridden = _resolve_voxel((None, None, None), f"folder {folder}", override)
        src = "override" if overridden else None
        extra = {"format": "frame-folders", "n_files": sum(c[0] for c in counts),
                 "first_file": f"{items[0].name}/", "last_file": f"{items[-1].name}/",
                 "memmap": False, "n_channels": 1, "unit": None}
    frames = FrameSequence(reader, first.shape, first.dtype)
    return _frames_stack(
        frames, voxel=voxel, src=src, src_path=src_path, interval=None, interval_field=None,
        extra=extra,
    )

# ---------------------------------------------------------------------------- vendor files
@dataclass(frozen=True)
class StackReader:
    """One entry of :data:`STACK_READERS`: a vendor format and where its reader lives.

    Attributes
    ----------
    format : str
        Short name, recorded in ``geometry.json`` (``'czi'``).
    label : str
        What a user calls it (``'Zeiss CZI'``).
    function : str
        ``module:function`` of the reader; imported only when a file is opened, so
        the reader's library is needed only for its own format.
    extra : str
        The pip extra that installs the library (``pip install "airwayimg[formats]"``).
    """

    format: str
    label: str
    function: str
    extra: str = "formats"

    def open(self, path):
        """Import the reader and open ``path`` (a :class:`~airwayimg.formats._base.VendorImage`)."""
        import importlib

        module, func = self.function.split(":")
        return getattr(importlib.import_module(module), func)(path)


#: Vendor readers keyed by file suffix (lower case). OME-Zarr is a folder.
STACK_READERS = {
    ".zarr": StackReader("ome-zarr", "OME-Zarr", "airwayimg.formats.omezarr:open_ome_zarr"),
    ".czi": StackReader("czi", "Zeiss CZI", "airwayimg.formats.zeiss:open_czi"),
    ".nd2": StackReader("nd2", "Nikon ND2", "airwayimg.formats.nikon:open_nd2"),
    ".lif": StackReader("lif", "Leica LIF", "airwayimg.formats.leica:open_lif"),
    ".ims": StackReader("imaris-ims", "Imaris IMS", "airwayimg.formats.imaris:open_ims"),
}


#: Suffixes of files (and OME-Zarr folders) :func:`read_stack` reads as one whole stack.
STACK_SUFFIXES = _TIFF_SUFFIXES + tuple(STACK_READERS)


def is_stack_folder(path) -> bool:
    """True for a folder that is one stack by itself (an OME-Zarr group), not a folder of
    slices or of stacks."""
    path = Path(path)
    return path.is_dir() and _vendor_reader(path) is not None


def _vendor_reader(path: Path) -> StackReader | None:
    """The registry entry for ``path`` (by suffix; a zarr group folder is OME-Zarr), or None."""
    entry = STACK_READERS.get(path.suffix.lower())
    if entry is not None:
        return entry
    if path.is_dir() and ((path / "zarr.json").is_file() or (path / ".zattrs").is_file()):
        return STACK_READERS[".zarr"]
    return None


def _resolve_voxel(voxel, where, override):
    """The (dz, dy, dx) voxel size in um and its source, or one sentence saying what is missing."""
    if override is not None:
        return override, True
    from ._limits import check_voxel_size

    dz, dy, dx = voxel
    if dy is None or dx is None:
        raise VoxelSizeError(f"{where} has no voxel size metadata; {_VOXEL_HINT}")
    if dz is None:
        raise VoxelSizeError(
            f"{where} gives the pixel size ({dy:.4g} x {dx:.4g} um) but not the z step of its "
            f"voxel size; {_VOXEL_HINT}"
        )
    voxel = check_voxel_size(where, (dz, dy, dx), name="the voxel size in its metadata",
                             error=VoxelSizeError, hint=_VOXEL_HINT)
    return voxel, False


def _open_vendor(entry: StackReader, path: Path, src_path, override, channel) -> Stack:
    """A lazy :class:`Stack` from a vendor file: choose the channel, check the voxel size."""
    img = entry.open(path)
    t, n_channels, nz, ny, nx = (int(v) for v in img.frames.shape)
    if n_channels > 1 and channel is None:
        raise StackReadError(
            f"{path} has {n_channels} channels; pass --channel N (0 to {n_channels - 1})"
        )
    c = 0 if channel is None else channel
    if not 0 <= c < n_channels:
        raise StackReadError(
            f"{path} has {n_channels} channel(s); --channel {channel} is not in 0 to "
            f"{n_channels - 1}"
        )
    if nz < 2:
        raise StackReadError(
            f"{path} is a single 2-D image (1 slice); a Z-stack of at least 2 slices is needed"
        )
    if img.voxel_error and override is None:
        raise VoxelSizeError(img.voxel_error)
    voxel, overridden = _resolve_voxel(img.voxel_size_um, str(path), override)
    frames = img.frames[:, c]
    extra = {
        "format": entry.format,
        "axes": "TZYX" if t > 1 else "ZYX",
        "n_channels": n_channels,
        "channel": int(c),
        "channel_names": list(img.channel_names),
        "n_frames": t,
        "memmap": False,
        "lazy": True,
        "unit": "um",
        **img.extra,
        "dtype": str(frames.dtype),
        "shape": [nz, ny, nx],
    }
    return Stack(
        data=frames[0],
        voxel_size_um=tuple(float(v) for v in voxel),
        source=src_path,
        voxel_size_source="override" if overridden else entry.format,
        metadata=extra,
        frames=frames,
        frame_interval_min=img.frame_interval_min,
        reader=img.reader,
    )


def _tiff_reader_record(stack: Stack) -> dict:
    """``Stack.reader`` for a TIFF or a folder: the library and the metadata fields used."""
    import tifffile

    used = {
        "ome": "OME-XML Pixels PhysicalSizeX/Y/Z (+ units)",
        "imagej": "ImageJ spacing (z), X/YResolution (pixels per unit), unit",
        "tiff-resolution": "X/YResolution with ResolutionUnit (inch or cm)",
        "override": "none: --voxel-size given",
        None: "none",
    }.get(stack.voxel_size_source, stack.voxel_size_source)
    fmt = stack.metadata.get("format", "tiff")
    lib = "opencv/tifffile" if fmt in ("folder", "frame-folders") else "tifffile"
    return {
        "format": fmt,
        "library": lib,
        "library_version": tifffile.__version__,
        "metadata_used": {"voxel_size": used},
    }


def open_stack(path, *, voxel_size_um=None, channel=None, frame_interval_min=None,
               work_bytes_per_voxel=0.0) -> Stack:
    """Open a stack or a time series without reading its pixels where the format allows.

    Like :func:`read_stack`, but a time series is not refused and comes back lazily:
    ``frames`` is the (T, Z, Y, X) array of every frame of the chosen channel and
    ``data`` its first frame, read when computed. Vendor files (OME-Zarr, CZI, ND2,
    LIF, IMS) give Dask arrays (``np.asarray(stack.data[z])`` reads one slice); a TIFF
    with a T axis (ImageJ hyperstack, OME-TIFF), a folder of per-frame TIFF stacks
    (``t000.tif``, ``t001.tif``... in natural order) and a folder of per-frame slice
    folders (``t000/z0.bmp``...) give a :class:`FrameSequence` that reads one frame at a
    time (an uncompressed TIFF is memory-mapped). A single stack (no T axis) is read as
    by :func:`read_stack`, with ``frames`` its one frame.

    Parameters
    ----------
    path, voxel_size_um, channel
        As :func:`read_stack`.
    frame_interval_min : float, optional
        Time between frames, minutes; overrides the file's metadata (ImageJ
        ``finterval`` in its ``tunit``, seconds when there is none; OME
        ``TimeIncrement`` in its ``TimeIncrementUnit``, or the planes' ``DeltaT``).
    work_bytes_per_voxel : float, optional
        As :func:`read_stack`, for a single stack read into memory.

    Returns
    -------
    Stack
        ``frame_interval_min`` is None when the file gives no interval and none is
        passed; ``reader['metadata_used']['frame_interval']`` names the field used.

    Raises
    ------
    ReaderMissingError
        The format's optional reader is not installed (the message names the extra).
    StackReadError
        As :func:`read_stack`; for a folder series, frames of different slice count,
        slice size, pixel type or voxel size (the first differing frame is named); a
        frame interval in an unknown time unit (unless ``frame_interval_min`` is given).
    VoxelSizeError
        As :func:`read_stack`.
    ParameterError
        ``frame_interval_min`` not a number > 0.

    Examples
    --------
    >>> import tempfile, pathlib, tifffile
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.tif"
    >>> tifffile.imwrite(p, np.zeros((3, 2, 4, 5), np.uint8), imagej=True,
    ...                  resolution=(2.0, 2.0), metadata={"spacing": 1.0, "unit": "um",
    ...                  "axes": "TZYX", "finterval": 90.0})
    >>> s = open_stack(p)
    >>> s.n_frames, s.frames[1].shape, s.frame_interval_min
    (3, (2, 4, 5), 1.5)
    """
    path_ = Path(path)
    interval = check_frame_interval(frame_interval_min)
    _check_regular(path_)
    entry = _vendor_reader(path_) if path_.exists() else None
    override = None if voxel_size_um is None else _check_voxel_override(voxel_size_um)
    channel = _check_channel(channel, path_)
    if entry is not None:
        stack = _open_vendor(entry, path_, str(path), override, channel)
    else:
        stack = None
        if path_.is_dir():
            stack = _folder_series(path_, str(path), override, channel)
        elif path_.is_file():
            stack = _tiff_series(path_, str(path), override, channel,
                                 read_interval=interval is None)
        if stack is None:
            stack = read_stack(path, voxel_size_um=voxel_size_um, channel=channel,
                               work_bytes_per_voxel=work_bytes_per_voxel)
    if interval is not None:
        stack.frame_interval_min = interval
        stack.reader.setdefault("metadata_used", {})["frame_interval"] = (
            "none: --frame-interval given")
    return stack


def _load(lazy) -> np.ndarray:
    """A lazy (Dask) array read into one preallocated array, chunk by chunk (peak ~1x, not
    the 2x of concatenating the chunks)."""
    import dask.array as da

    out = np.empty(lazy.shape, dtype=lazy.dtype)
    da.store(lazy, out, lock=False)
    return out


def _check_channel(channel, path):
    if channel is None:
        return None
    try:
        return int(channel)
    except (TypeError, ValueError):
        raise StackReadError(f"{path}: --channel must be an integer, got {channel!r}") from None


def read_stack(path, *, voxel_size_um=None, channel=None, lazy=False,
               work_bytes_per_voxel=0.0) -> Stack:
    """Read a Z-stack as (Z, Y, X) with its voxel size in um.

    Parameters
    ----------
    path : str or Path
        A multi-page TIFF, OME-TIFF or ImageJ hyperstack, or a folder of per-slice
        BMP/PNG/TIFF images, read in natural order (``z2`` before ``z10``); or a
        microscope file with its optional reader installed (``pip install
        "airwayimg[formats]"``): OME-Zarr folder (``.zarr``), Zeiss ``.czi``, Nikon
        ``.nd2``, Leica ``.lif`` (first image), Imaris ``.ims``. The reader is chosen
        by suffix from :data:`STACK_READERS`.
    voxel_size_um : tuple of 3 float, optional
        ``(dz, dy, dx)`` in um; overrides any metadata.
    channel : int, optional
        Channel index (0-based) of a multi-channel stack (required when it has
        more than one channel).
    lazy : bool, optional
        Keep a microscope file's pixels as its lazy Dask array (read when used, one
        chunk at a time: what ``process`` does, so a big OME-Zarr never sits in memory
        whole) instead of reading them into memory (default).
    work_bytes_per_voxel : float, optional
        Memory the caller will need per voxel once the stack is read (the
        reconstruction passes its working memory): checked, with the bytes the pixels
        take when decoded (none when ``lazy``), against the available memory from the
        file's header, before any pixel is read (see :mod:`airwayimg._limits`).

    Returns
    -------
    Stack
        ``data`` keeps the file's dtype; an uncompressed contiguous TIFF is
        memory-mapped read-only (``np.memmap``), others are read into memory
        (``lazy=True`` or :func:`open_stack` keep a vendor file lazy). ``reader`` says which
        library read the file and which metadata gave the voxel size.

    Raises
    ------
    ReaderMissingError
        A vendor file whose reader is not installed (the message names the extra).
    StackReadError
        Missing path, not an image, a FIFO or device, a truncated file, a single 2-D
        image, an empty folder or one without images, slices of different sizes,
        unreadable metadata, several channels without ``channel``, or a time series
        (T > 1).
    VoxelSizeError
        No voxel size in the file (or only the pixel size, not the z step) and no
        ``voxel_size_um``, or one outside the plausible range (a unit slip).
    ResourceLimitError
        The decoded stack (and ``work_bytes_per_voxel``) would not fit in memory.

    Notes
    -----
    Voxel-size precedence: ``voxel_size_um`` > OME ``PhysicalSizeZ/Y/X`` (with
    their units) > ImageJ ``spacing`` (z) and X/YResolution (pixels per ``unit``,
    inverted) > TIFF resolution tags in inch/cm (x, y only). Units nm, mm, cm...
    are converted to um; 'pixel' means uncalibrated.

    RGB(A) slices become grey: if R, G and B are equal, one of them (silently);
    otherwise ``0.299 R + 0.587 G + 0.114 B`` (ITU-R BT.601) with a warning; the
    alpha channel is ignored. ``metadata['rgb_rule']`` records which.

    Constant (e.g. all-black) stacks are read normally; the pipeline rejects them.
    """
    src_path = str(path)
    path = Path(path)
    override = None if voxel_size_um is None else _check_voxel_override(voxel_size_um)
    channel = _check_channel(channel, path)
    if not path.exists():
        raise StackReadError(f"{path} does not exist")
    _check_regular(path)
    entry = _vendor_reader(path)
    if entry is not None:
        stack = _open_vendor(entry, path, src_path, override, channel)
        if stack.n_frames > 1:
            raise StackReadError(
                f"{path} is a time series of {stack.n_frames} frames (T axis); 'process' reads "
                "one time point: export one time point as its own stack"
            )
        pixels = stack.data
        decoded = 0.0 if lazy else (float(np.prod([float(v) for v in pixels.shape]))
                                    * pixels.dtype.itemsize)
        _check_read_memory(path, tuple(pixels.shape), pixels.dtype, decoded,
                           work_bytes_per_voxel)
        if not lazy:
            stack.data = _load(stack.data)
            stack.frames = stack.data[None]
        stack.metadata["lazy"] = bool(lazy)
        return stack
    if path.is_dir():
        layout = _folder_layout(path)
        if layout is not None:
            what = "TIFF stack" if layout[0] == "stacks" else "slice folder"
            raise StackReadError(
                f"folder {path} is a time series of {len(layout[1])} frames (one {what} "
                "per frame); read_stack reads one stack: 'airwayimg process' and open_stack "
                "read every frame"
            )
        if channel not in (None, 0):
            raise StackReadError(
                f"folder {path} holds grey slices (1 channel); --channel {channel} is not available"
            )
        data, extra = _read_folder(path, work_bytes_per_voxel)
        voxel, src = (None, None, None), None
        where = f"folder {path}"
    else:
        suffix = path.suffix.lower()
        if suffix in _SINGLE_IMAGE_SUFFIXES:
            raise StackReadError(
                f"{path} is a single 2-D image (1 slice); a Z-stack is needed: a multi-page TIFF "
                "or a folder of slices"
            )
        try:
            data, voxel, src, extra = _read_tiff(path, channel, work_bytes_per_voxel)
        except StackReadError as exc:
            if suffix not in _TIFF_SUFFIXES and "not a readable TIFF" in str(exc):
                raise StackReadError(
                    f"{path} is not an image stack (expected a TIFF, OME-TIFF or a folder of "
                    "BMP/PNG/TIFF slices)"
                ) from None
            raise
        where = str(path)
    voxel, overridden = _resolve_voxel(voxel, where, override)
    if overridden:
        src = "override"
    extra.update({"dtype": str(data.dtype), "shape": [int(v) for v in data.shape]})
    stack = Stack(
        data=data,
        voxel_size_um=tuple(float(v) for v in voxel),
        source=src_path,
        voxel_size_source=src,
        metadata=extra,
    )
    stack.reader = _tiff_reader_record(stack)
    return stack


def _stack_for_tiff(data, func):
    from ._validate import check_ndim

    data = check_ndim(func, "data", data, 3)
    if data.dtype == bool:
        return data.astype(np.uint8)
    if data.dtype in (np.uint8, np.uint16, np.float32):
        return data
    if data.dtype == np.float64:
        return data.astype(np.float32)
    raise ParameterError(
        f"{func}: data dtype {data.dtype} is not supported by ImageJ TIFF. Pick one of "
        "bool, uint8, uint16, float32"
    )


def write_stack_tiff(path, data, *, voxel_size_um, compression=None, tmp_path=None) -> Path:
    """Write a (Z, Y, X) stack as an ImageJ hyperstack TIFF with its voxel size, atomically.

    The z step goes in the ImageJ ``spacing``, the pixel size in X/YResolution
    (pixels per um) and the unit is 'um', so Fiji and :func:`read_stack` get the
    voxel size back. The bytes depend only on the data and arguments.

    Parameters
    ----------
    path : str or Path
    data : (Z, Y, X) ndarray of bool, uint8, uint16, float32 (or float64, stored as float32)
        Bool masks are stored as uint8 0/1.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    compression : {None, 'zlib'}, optional
        'zlib' (deflate; read by Fiji and tifffile without extra codecs). Uncompressed
        files are memory-mapped by :func:`read_stack`.
    tmp_path : Path, optional
        Write here instead (used with :class:`OutputBatch`, which renames later).

    Returns
    -------
    Path

    Raises
    ------
    ParameterError
        Data not 3-D, unsupported dtype, bad voxel size or compression.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.tif"
    >>> _ = write_stack_tiff(p, np.zeros((3, 4, 5), np.uint8), voxel_size_um=(2, 0.5, 0.5))
    >>> read_stack(p).voxel_size_um
    (2.0, 0.5, 0.5)
    """
    import tifffile

    from ._validate import check_choice

    func = "write_stack_tiff"
    data = _stack_for_tiff(data, func)
    dz, dy, dx = check_spacing(func, "voxel_size_um", voxel_size_um)
    check_choice(func, "compression", compression, (None, "zlib"))
    kwargs = dict(
        imagej=True,
        resolution=(1.0 / dx, 1.0 / dy),
        metadata={"spacing": dz, "unit": "um", "axes": "ZYX"},
        compression=compression,
    )
    data = np.ascontiguousarray(data)
    if tmp_path is not None:
        tifffile.imwrite(tmp_path, data, **kwargs)
        return Path(path)
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, data, **kwargs)
    return Path(path)


def write_hyperstack_tiff(path, frames, *, shape, dtype, voxel_size_um, frame_interval_min=None,
                          compression=None, tmp_path=None) -> Path:
    """Write a time series as a (T, Z, Y, X) ImageJ hyperstack TIFF, frame by frame, atomically.

    As :func:`write_stack_tiff`, plus the frame interval as ImageJ ``finterval`` with
    ``tunit='min'``, so Fiji and :func:`open_stack` read it back. Frames are taken from
    ``frames`` one at a time (a generator keeps one frame in memory).

    Parameters
    ----------
    path : str or Path
    frames : iterable of (Z, Y, X) ndarray
        ``shape[0]`` frames of ``shape[1:]`` and ``dtype`` (bool is stored as uint8 0/1).
    shape : tuple of 4 int
        (T, Z, Y, X).
    dtype : {'uint8', 'uint16', 'float32', 'bool'}
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    frame_interval_min : float, optional
        Time between frames, minutes (None: no interval recorded).
    compression : {None, 'zlib'}, optional
    tmp_path : Path, optional
        Write here instead (used with :class:`OutputBatch`).

    Returns
    -------
    Path

    Raises
    ------
    ParameterError
        A bad shape, dtype, voxel size, interval or compression, or a frame of another
        shape.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "t.tif"
    >>> f = [np.full((2, 3, 4), t, np.uint8) for t in range(3)]
    >>> _ = write_hyperstack_tiff(p, f, shape=(3, 2, 3, 4), dtype="uint8",
    ...                           voxel_size_um=(2, 0.5, 0.5), frame_interval_min=4.0)
    >>> s = open_stack(p)
    >>> s.n_frames, s.frame_interval_min, int(s.frames[2][0, 0, 0])
    (3, 4.0, 2)
    """
    import tifffile

    from ._validate import check_choice

    func = "write_hyperstack_tiff"
    shape = tuple(int(v) for v in shape)
    if len(shape) != 4 or min(shape) < 1:
        raise ParameterError(f"{func}: shape must be 4 integers >= 1 (T, Z, Y, X), got {shape}")
    check_choice(func, "dtype", str(np.dtype(dtype)), ("uint8", "uint16", "float32", "bool"))
    store = np.dtype(np.uint8) if np.dtype(dtype) == bool else np.dtype(dtype)
    dz, dy, dx = check_spacing(func, "voxel_size_um", voxel_size_um)
    check_choice(func, "compression", compression, (None, "zlib"))
    interval = check_frame_interval(frame_interval_min, func=func)
    metadata = {"spacing": dz, "unit": "um", "axes": "TZYX"}
    if interval is not None:
        metadata.update(finterval=interval, tunit="min")

    def planes():
        n = 0
        for frame in frames:
            frame = np.asarray(frame)
            if frame.shape != shape[1:]:
                raise ParameterError(
                    f"{func}: frame {n} has shape {frame.shape}, expected {shape[1:]}"
                )
            n += 1
            for plane in frame:
                yield np.ascontiguousarray(plane, dtype=store)
        if n != shape[0]:
            raise ParameterError(f"{func}: got {n} frames, expected {shape[0]}")

    kwargs = dict(shape=shape, dtype=store, imagej=True, resolution=(1.0 / dx, 1.0 / dy),
                  metadata=metadata, compression=compression)
    if tmp_path is not None:
        tifffile.imwrite(tmp_path, planes(), **kwargs)
        return Path(path)
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, planes(), **kwargs)
    return Path(path)


def write_slice_folder(folder, data, *, fmt="bmp", prefix="z", batch=None) -> Path:
    """Write a (Z, Y, X) stack as one 8-bit image per slice: ``z0.bmp``, ``z1.bmp``...

    Parameters
    ----------
    folder : str or Path
        Created if missing.
    data : (Z, Y, X) ndarray
        uint8 is written as is; bool as 0/255; any other dtype is mapped linearly
        from the stack's [min, max] to [0, 255] (a constant stack becomes 0).
    fmt : {'bmp', 'png', 'tif'}
    prefix : str
        File-name prefix before the slice index.
    batch : OutputBatch, optional
        Publish the files with this batch (all-or-nothing); otherwise each file is
        written atomically.

    Returns
    -------
    Path
        The folder.
    """
    import cv2

    from ._validate import check_choice, check_ndim

    func = "write_slice_folder"
    check_choice(func, "fmt", fmt, ("bmp", "png", "tif"))
    data = check_ndim(func, "data", data, 3)
    if data.dtype == bool:
        data8 = data.astype(np.uint8) * 255
    elif data.dtype == np.uint8:
        data8 = data
    else:
        lo, hi = float(np.min(data)), float(np.max(data))
        scale = 255.0 / (hi - lo) if hi > lo else 0.0
        data8 = np.clip(np.rint((data.astype(np.float64) - lo) * scale), 0, 255).astype(np.uint8)
    folder = Path(folder)
    for z in range(data8.shape[0]):
        final = folder / f"{prefix}{z}.{fmt}"
        ok, buf = cv2.imencode(f".{fmt}", np.ascontiguousarray(data8[z]))
        if not ok:  # pragma: no cover - OpenCV always encodes these formats
            raise StackReadError(f"{final}: could not encode the slice as {fmt}")
        if batch is not None:
            batch.path(final).write_bytes(buf.tobytes())
        else:
            write_bytes(buf.tobytes(), final)
    return folder


# ----------------------------------------------------------------------------- process folder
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
    from ._limits import check_voxel_size
    from .reconstruct.types import AXIS_COLUMNS, Axis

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
