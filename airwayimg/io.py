"""All file reading and writing of airwayimg.

Writers are atomic: they write to a temporary file in the destination folder and
rename it into place, so a failed run never leaves a half-written output.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = [
    "atomic_path",
    "write_csv",
    "write_json",
    "write_bytes",
    "write_png",
    "OutputBatch",
    "write_mesh",
    "MESH_FORMATS",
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"write_json: cannot encode {type(obj).__name__}")


def write_json(data: dict, path) -> Path:
    """Write ``data`` as indented JSON, atomically. NumPy scalars and arrays are converted."""
    text = json.dumps(data, indent=2, default=_json_default, allow_nan=True)
    return write_bytes((text + "\n").encode("utf-8"), path)


def write_csv(frame, path, *, float_format: str = "%.6g") -> Path:
    """Write a pandas DataFrame as CSV without its index, atomically."""
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False, float_format=float_format)
    return Path(path)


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


def write_mesh(mesh, path, *, tmp_path=None) -> Path:
    """Write a ``meshio.Mesh`` atomically, the format chosen from the extension.

    Parameters
    ----------
    mesh : meshio.Mesh
    path : str or Path
        Destination; its extension must be one of :data:`MESH_FORMATS`.
    tmp_path : Path, optional
        Write here instead (used by :class:`OutputBatch`, which renames later).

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
    if tmp_path is not None:
        meshio.write(tmp_path, mesh, file_format=fmt, **kwargs)
        return path
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format=fmt, **kwargs)
    return path


class OutputBatch:
    """Collect several outputs and publish them together, or none at all.

    Use as a context manager: each ``path(final)`` call returns a temporary path
    to write; when the block ends without error every temporary is renamed onto
    its destination, otherwise all are removed. This is how a command avoids
    leaving partial outputs when a later stage fails.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with OutputBatch() as batch:
    ...     _ = batch.path(d / "a.txt").write_text("x")
    >>> (d / "a.txt").read_text()
    'x'
    """

    def __init__(self):
        self._pending: list[tuple[Path, Path]] = []

    def path(self, final) -> Path:
        """Return a temporary path to write now; it becomes ``final`` on success."""
        final = Path(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{final.stem}.", suffix=f".tmp{final.suffix}", dir=final.parent
        )
        os.close(fd)
        self._pending.append((Path(tmp), final))
        return Path(tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            for tmp, final in self._pending:
                os.replace(tmp, final)
        else:
            for tmp, _ in self._pending:
                with contextlib.suppress(FileNotFoundError):
                    tmp.unlink()
        self._pending.clear()
        return False
