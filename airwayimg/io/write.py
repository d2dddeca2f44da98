"""Atomic writers: tables, JSON, figures, meshes and stacks (a temporary beside the
destination, renamed into place)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .._validate import check_spacing
from ..errors import ParameterError, StackReadError
from .series import check_frame_interval

__all__ = [
    "atomic_path",
    "write_csv",
    "write_json",
    "json_value",
    "write_bytes",
    "write_png",
    "write_rgba_png",
    "write_mesh",
    "MESH_FORMATS",
    "write_stack_tiff",
    "write_hyperstack_tiff",
    "write_slice_folder",
]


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
    from .._interrupt import check_cancelled, critical
    from .._publish import _make_dirs, _remove_empty
    from ..errors import OutputError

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

    from .._validate import check_ndim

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

    from .._validate import check_choice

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


def _stack_for_tiff(data, func):
    from .._validate import check_ndim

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
    >>> from airwayimg.io import read_stack
    >>> read_stack(p).voxel_size_um
    (2.0, 0.5, 0.5)
    """
    import tifffile

    from .._validate import check_choice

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
    >>> from airwayimg.io import open_stack
    >>> s = open_stack(p)
    >>> s.n_frames, s.frame_interval_min, int(s.frames[2][0, 0, 0])
    (3, 4.0, 2)
    """
    import tifffile

    from .._validate import check_choice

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

    from .._validate import check_choice, check_ndim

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
