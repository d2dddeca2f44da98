"""Bitplane Imaris IMS (HDF5) through h5py (BSD), read lazily plane by plane.

The Imaris 5.5 layout: pixels in ``/DataSet/ResolutionLevel 0/TimePoint t/Channel
c/Data`` as (Z, Y, X), possibly padded beyond the image size; the image size and
the physical extent in ``/DataSetInfo/Image`` attributes ``X, Y, Z`` (voxels) and
``ExtMin0..2``, ``ExtMax0..2`` (x, y, z, in ``Unit``, um when absent), so the
voxel size is ``(ExtMax - ExtMin) / size``; channel names in ``/DataSetInfo/Channel
c`` ``Name``; time stamps in ``/DataSetInfo/TimeInfo`` ``TimePoint1..N``
(``YYYY-MM-DD HH:MM:SS.fff``). Imaris stores every attribute as an array of
one-byte strings.
"""

from __future__ import annotations

import datetime as _dt
import re

import numpy as np

from ..errors import StackReadError
from ._base import PlaneSource, VendorImage, lazy_planes, library_version, require

__all__ = ["open_ims", "ims_attr", "parse_ims_info"]

LABEL = "an Imaris IMS file"
_LEVEL0 = "DataSet/ResolutionLevel 0"


def ims_attr(attrs, name, default=None):
    """An Imaris attribute as text (Imaris writes arrays of single bytes).

    Examples
    --------
    >>> import numpy as np
    >>> ims_attr({"X": np.array([b"5", b"1", b"2"])}, "X")
    '512'
    """
    if name not in attrs:
        return default
    v = attrs[name]
    if isinstance(v, bytes):
        return v.decode("latin-1")
    if isinstance(v, str):
        return v
    arr = np.asarray(v)
    if arr.dtype.kind == "S":
        return b"".join(arr.ravel().tolist()).decode("latin-1")
    if arr.dtype.kind in "U":
        return "".join(arr.ravel().tolist())
    if arr.size == 1:
        return str(arr.ravel()[0])
    return str(arr.tolist())


def _float(attrs, name, where):
    text = ims_attr(attrs, name)
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise StackReadError(f"{where} has an unreadable Imaris {name} {text!r}") from None


def _times_min(time_attrs) -> list:
    """Time stamps of TimePoint1..N in minutes from the first (empty if unreadable)."""
    stamps = []
    i = 1
    while f"TimePoint{i}" in time_attrs:
        text = ims_attr(time_attrs, f"TimePoint{i}").strip()
        m = re.match(r"(\d{4}-\d{2}-\d{2})[ T](\d{2}:\d{2}:\d{2}(?:\.\d+)?)", text)
        if not m:
            return []
        stamps.append(_dt.datetime.fromisoformat(f"{m.group(1)} {m.group(2)}"))
        i += 1
    return [(s - stamps[0]).total_seconds() / 60.0 for s in stamps]


def parse_ims_info(image_attrs, time_attrs, path) -> dict:
    """Size, voxel size (um) and frame interval (min) from ``/DataSetInfo`` attributes.

    Parameters
    ----------
    image_attrs : mapping
        Attributes of ``/DataSetInfo/Image``.
    time_attrs : mapping or None
        Attributes of ``/DataSetInfo/TimeInfo``.
    path : str
        Named in error messages.

    Returns
    -------
    dict
        ``size_zyx``, ``voxel_size_um`` (dz, dy, dx; None where the extent is
        missing), ``unit``, ``frame_interval_min`` (median step, None for one frame),
        ``extent`` (the ExtMin/ExtMax values read).

    Raises
    ------
    StackReadError
        Missing or unreadable image size.
    """
    from ..io.stacks import _um_per

    size = []
    for ax in "ZYX":
        v = _float(image_attrs, ax, path)
        if v is None or v < 1 or v != int(v):
            raise StackReadError(f"{path}: the Imaris image size {ax} is missing or not a count")
        size.append(int(v))
    unit = ims_attr(image_attrs, "Unit") or "um"
    f = _um_per(unit, path)
    voxel, extent = [], {}
    for ax, k in zip("ZYX", (2, 1, 0), strict=True):
        lo = _float(image_attrs, f"ExtMin{k}", path)
        hi = _float(image_attrs, f"ExtMax{k}", path)
        extent[f"ExtMin{k}"], extent[f"ExtMax{k}"] = lo, hi
        n = size["ZYX".index(ax)]
        if lo is None or hi is None or f is None or not hi > lo:
            voxel.append(None)
        else:
            voxel.append((hi - lo) / n * f)
    times = _times_min(time_attrs) if time_attrs is not None else []
    interval = float(np.median(np.diff(times))) if len(times) > 1 else None
    return {
        "size_zyx": tuple(size),
        "voxel_size_um": tuple(voxel),
        "unit": unit,
        "frame_interval_min": interval,
        "extent": extent,
    }


class _ImsPlanes(PlaneSource):
    def __init__(self, path, size_zyx=None):
        super().__init__(path)
        self.size_zyx = size_zyx

    def __getstate__(self):
        return {"path": self.path, "size_zyx": self.size_zyx}

    def __setstate__(self, state):
        self.__init__(state["path"], state["size_zyx"])

    def _open(self):
        import h5py

        return h5py.File(self.path, "r")

    def _read(self, handle, t, c, z):
        _, y, x = self.size_zyx
        return handle[f"{_LEVEL0}/TimePoint {t}/Channel {c}/Data"][z, :y, :x]


def open_ims(path) -> VendorImage:
    """Open an Imaris ``.ims`` file lazily (resolution level 0).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    VendorImage

    Raises
    ------
    ReaderMissingError
        h5py or dask is not installed.
    StackReadError
        Not an HDF5 file, or not in the Imaris layout.
    """
    h5py = require("h5py", path, LABEL)
    require("dask.array", path, LABEL, package="dask")
    try:
        fh = h5py.File(str(path), "r")
    except OSError as exc:
        raise StackReadError(f"{path} is not a readable HDF5 (Imaris) file ({exc})") from None
    with fh:
        if _LEVEL0 not in fh or "DataSetInfo/Image" not in fh:
            raise StackReadError(
                f"{path} is an HDF5 file without the Imaris layout (DataSet/ResolutionLevel 0 "
                "and DataSetInfo/Image)"
            )
        info = parse_ims_info(
            fh["DataSetInfo/Image"].attrs,
            fh["DataSetInfo/TimeInfo"].attrs if "DataSetInfo/TimeInfo" in fh else None,
            path,
        )
        level = fh[_LEVEL0]
        times = sorted(
            (int(k.split()[-1]) for k in level if k.startswith("TimePoint ")),
        )
        if not times or times != list(range(len(times))):
            raise StackReadError(f"{path}: Imaris time points are missing or not numbered 0..N-1")
        chans = sorted(int(k.split()[-1]) for k in level["TimePoint 0"] if k.startswith("Channel "))
        if not chans or chans != list(range(len(chans))):
            raise StackReadError(f"{path}: Imaris channels are missing or not numbered 0..N-1")
        data0 = level["TimePoint 0/Channel 0/Data"]
        dtype = data0.dtype
        z, y, x = info["size_zyx"]
        if data0.ndim != 3 or any(s < n for s, n in zip(data0.shape, (z, y, x), strict=True)):
            raise StackReadError(
                f"{path}: Imaris data of shape {data0.shape} is smaller than the image size "
                f"{(z, y, x)} in DataSetInfo/Image"
            )
        names = []
        for c in chans:
            key = f"DataSetInfo/Channel {c}"
            names.append(ims_attr(fh[key].attrs, "Name", "") if key in fh else "")
        version = ims_attr(fh.attrs, "ImarisVersion")
    planes = _ImsPlanes(str(path), (z, y, x))
    frames = lazy_planes((len(times), len(chans), z), (y, x), dtype, planes, str(path))
    return VendorImage(
        frames=frames,
        voxel_size_um=info["voxel_size_um"],
        frame_interval_min=info["frame_interval_min"],
        channel_names=names,
        reader={
            "format": "imaris-ims",
            "library": "h5py",
            "library_version": library_version(h5py),
            "metadata_used": {
                "DataSetInfo/Image X,Y,Z": list(info["size_zyx"][::-1]),
                "DataSetInfo/Image ExtMin/ExtMax": info["extent"],
                "DataSetInfo/Image Unit": info["unit"],
                "DataSetInfo/TimeInfo TimePoint1..N": info["frame_interval_min"] is not None,
                "ImarisVersion": version,
            },
        },
        extra={"n_series": 1},
    )
