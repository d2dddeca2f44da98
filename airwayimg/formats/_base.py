"""What every vendor-format reader returns, and the helpers they share.

A reader opens a file and returns a :class:`VendorImage`: a lazy ``(T, C, Z, Y, X)``
array (Dask) whose planes are read only when computed, the voxel size and frame
interval it found in the file's own metadata, the channel names, and a record of
which library read the file and which metadata fields it used. :mod:`airwayimg.io`
turns that into a :class:`~airwayimg.io.Stack` (channel choice, voxel-size checks).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ReaderMissingError, StackReadError

__all__ = ["VendorImage", "require", "library_version", "lazy_planes", "to_tczyx"]

#: Canonical axis order of :attr:`VendorImage.frames`.
TCZYX = "TCZYX"


@dataclass
class VendorImage:
    """A microscope file opened lazily.

    Attributes
    ----------
    frames : (T, C, Z, Y, X) dask.array.Array
        Grey values in the file's dtype; nothing is read until computed.
    voxel_size_um : tuple of 3 (float or None)
        ``(dz, dy, dx)`` in um from the file; None where the file has none.
    frame_interval_min : float or None
        Time between frames in minutes (None when the file has one frame or no
        time metadata).
    channel_names : list of str
        One name per channel (may be empty strings).
    reader : dict
        ``format``, ``library``, ``library_version`` and ``metadata_used`` (the
        metadata fields and the values read from them), for ``geometry.json``.
    extra : dict
        Small JSON-able extras (``n_series``, ``series_name``...).
    voxel_error : str or None
        A sentence saying why the file's voxel size cannot be trusted; raised as a
        ``VoxelSizeError`` unless the user gives the voxel size.
    """

    frames: Any
    voxel_size_um: tuple
    frame_interval_min: float | None
    channel_names: list
    reader: dict
    extra: dict = field(default_factory=dict)
    voxel_error: str | None = None


def require(module: str, path, label: str, *, package: str | None = None):
    """Import ``module`` or raise one sentence naming the file and the extra to install.

    Parameters
    ----------
    module : str
        Module to import (``'nd2'``, ``'pylibCZIrw.czi'``...).
    path : str or Path
        The file being read (named in the message).
    label : str
        What the file is (``'a Nikon ND2 file'``).
    package : str, optional
        The pip name when it differs from the module's name.

    Returns
    -------
    module

    Raises
    ------
    ReaderMissingError
        The module cannot be imported: ``"reading a.nd2 (a Nikon ND2 file) needs nd2, which
        is not installed; pip install 'airwayimg[formats]'"``.
    """
    from .._optional import import_optional

    return import_optional(
        module, extra="formats", needed_for=f"reading {path} ({label})", package=package,
        error=ReaderMissingError,
    )


def library_version(module) -> str | None:
    """``module.__version__`` (or its distribution's version), None when unknown."""
    v = getattr(module, "__version__", None)
    if v is None:
        from importlib import metadata

        try:
            v = metadata.version(module.__name__.split(".")[0])
        except metadata.PackageNotFoundError:
            return None
    return str(v)


def lazy_planes(shape_tcz, shape_yx, dtype, read_plane, path):
    """A ``(T, C, Z, Y, X)`` dask array whose chunks are single planes.

    Parameters
    ----------
    shape_tcz : tuple of 3 int
        Number of frames, channels and slices.
    shape_yx : tuple of 2 int
        Plane size (rows, columns).
    dtype : numpy dtype
    read_plane : callable(t, c, z) -> (Y, X) ndarray
        Reads one plane. Called from Dask worker threads: it must be thread-safe
        (see :class:`PlaneSource`).
    path : str
        Named in the error when a plane has the wrong shape.

    Returns
    -------
    dask.array.Array
    """
    import dask.array as da

    t, c, z = (int(v) for v in shape_tcz)
    y, x = (int(v) for v in shape_yx)
    dtype = np.dtype(dtype)

    def block(block_id=None):
        bt, bc, bz = block_id[:3]
        plane = np.asarray(read_plane(bt, bc, bz))
        if plane.shape != (y, x):
            raise StackReadError(
                f"{path}: plane t={bt} c={bc} z={bz} has shape {plane.shape}, "
                f"expected ({y}, {x})"
            )
        return plane.astype(dtype, copy=False)[None, None, None]

    chunks = ((1,) * t, (1,) * c, (1,) * z, (y,), (x,))
    return da.map_blocks(block, chunks=chunks, dtype=dtype, meta=np.empty((0,) * 5, dtype))


class PlaneSource:
    """Base of the per-format plane readers: one open handle per process, behind a lock.

    Subclasses implement ``_open()`` (returns a handle) and ``_read(handle, t, c, z)``.
    The handle is opened on first use and dropped when pickled, so a Dask worker
    in another process opens its own.
    """

    def __init__(self, path: str):
        self.path = str(path)
        self._handle = None
        self._lock = threading.Lock()

    def __call__(self, t: int, c: int, z: int) -> np.ndarray:
        with self._lock:
            if self._handle is None:
                self._handle = self._open()
            return self._read(self._handle, t, c, z)

    def __getstate__(self):
        return {"path": self.path}

    def __setstate__(self, state):
        self.__init__(state["path"])

    def _open(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _read(self, handle, t, c, z):  # pragma: no cover - abstract
        raise NotImplementedError


def to_tczyx(array, axes: str, path):
    """Reorder a dask array with named ``axes`` to (T, C, Z, Y, X), adding missing axes.

    Parameters
    ----------
    array : dask.array.Array
    axes : str
        One letter per dimension of ``array`` (upper case), e.g. ``'ZCYX'``.
    path : str
        Named in the error for an axis we cannot place.

    Returns
    -------
    dask.array.Array of 5 dimensions

    Raises
    ------
    StackReadError
        An axis other than T, C, Z, Y, X (of length > 1), or no Y X plane.

    Examples
    --------
    >>> import dask.array as da
    >>> to_tczyx(da.zeros((3, 2, 4, 5)), "ZCYX", "f").shape
    (1, 2, 3, 4, 5)
    """
    axes = axes.upper()
    if len(axes) != array.ndim:
        raise StackReadError(f"{path} has axes {axes!r} for an array of {array.ndim} dimensions")
    if "Y" not in axes or "X" not in axes:
        raise StackReadError(f"{path} has axes {axes!r}: no Y X image plane")
    for i, a in enumerate(axes):
        if a not in TCZYX and array.shape[i] != 1:
            raise StackReadError(
                f"{path} has an axis {a!r} of length {array.shape[i]} that airwayimg cannot "
                "place (expected T, C, Z, Y, X)"
            )
    keep = [i for i, a in enumerate(axes) if a in TCZYX]
    drop = tuple(i for i, a in enumerate(axes) if a not in TCZYX)
    if drop:
        array = array.squeeze(axis=drop)
        axes = "".join(axes[i] for i in keep)
    if len(set(axes)) != len(axes):
        raise StackReadError(f"{path} has a repeated axis in {axes!r}")
    for a in TCZYX:
        if a not in axes:
            array = array[None]
            axes = a + axes
    return array.transpose([axes.index(a) for a in TCZYX])
