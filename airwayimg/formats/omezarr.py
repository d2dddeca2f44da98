"""OME-Zarr (OME-NGFF 0.4 and 0.5) through zarr (MIT), read lazily.

The highest-resolution level (the first entry of ``multiscales[0].datasets``) is
opened as a Dask array over the zarr chunks: nothing is read until computed, so a
large stack can be streamed slice by slice. The voxel size is that level's
``scale`` coordinate transformation (times the multiscale-wide ``scale``, when
there is one), converted to um from each axis' ``unit``; the frame interval is the
``t`` axis' scale in its unit. NGFF 0.4 keeps the metadata at the top of the
group's attributes (zarr format 2); 0.5 nests it under ``ome`` (zarr format 3).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import StackReadError
from ._base import VendorImage, library_version, require, to_tczyx

__all__ = ["open_ome_zarr", "parse_multiscales", "is_ome_zarr"]

LABEL = "an OME-Zarr image"

# NGFF time units -> minutes.
_MIN_PER_UNIT = {
    "attosecond": 1e-18 / 60, "femtosecond": 1e-15 / 60, "picosecond": 1e-12 / 60,
    "nanosecond": 1e-9 / 60, "microsecond": 1e-6 / 60, "millisecond": 1e-3 / 60,
    "centisecond": 1e-2 / 60, "decisecond": 0.1 / 60, "second": 1 / 60, "s": 1 / 60,
    "minute": 1.0, "min": 1.0, "hour": 60.0, "h": 60.0, "day": 1440.0,
}


def is_ome_zarr(path) -> bool:
    """True when ``path`` is a folder that looks like a zarr group (any NGFF version)."""
    p = Path(path)
    return p.is_dir() and (
        p.suffix.lower() == ".zarr" or (p / "zarr.json").is_file() or (p / ".zattrs").is_file()
    )


def _ome_attrs(attrs: dict):
    """(version, multiscales, omero) from a group's attributes, NGFF 0.4 or 0.5."""
    if "ome" in attrs and isinstance(attrs["ome"], dict):
        ome = attrs["ome"]
        return str(ome.get("version", "")), ome.get("multiscales"), ome.get("omero")
    ms = attrs.get("multiscales")
    version = ""
    if isinstance(ms, list) and ms and isinstance(ms[0], dict):
        version = str(ms[0].get("version", ""))
    return version, ms, attrs.get("omero")


def _scale_of(transforms, ndim, where):
    """Product of the ``scale`` entries of a coordinateTransformations list (ones if none)."""
    scale = np.ones(ndim)
    for tr in transforms or []:
        if not isinstance(tr, dict):
            raise StackReadError(f"{where}: a coordinate transformation is not an object")
        if tr.get("type") == "scale":
            if "scale" not in tr:
                raise StackReadError(f"{where}: a 'scale' transformation stores its values in a "
                                     "path, which airwayimg does not read")
            s = np.asarray(tr["scale"], dtype=float)
            if s.shape != (ndim,):
                raise StackReadError(
                    f"{where}: scale {tr['scale']!r} has {s.size} values for {ndim} axes"
                )
            scale = scale * s
    return scale


def parse_multiscales(attrs: dict, path) -> dict:
    """Read the NGFF image metadata we use from a group's attributes.

    Parameters
    ----------
    attrs : dict
        The zarr group's attributes.
    path : str or Path
        Named in error messages.

    Returns
    -------
    dict
        ``version``, ``dataset_path`` (the highest resolution), ``axes`` (upper-case
        letters, e.g. ``'TCZYX'``), ``units`` (one per axis, None where absent),
        ``scale`` (one float per axis), ``channel_names``.

    Raises
    ------
    StackReadError
        No ``multiscales``, no dataset, axes of an unknown kind, bad scale.

    Examples
    --------
    >>> md = parse_multiscales({"multiscales": [{"version": "0.4",
    ...     "axes": [{"name": "z", "type": "space", "unit": "micrometer"},
    ...              {"name": "y", "type": "space", "unit": "micrometer"},
    ...              {"name": "x", "type": "space", "unit": "micrometer"}],
    ...     "datasets": [{"path": "0", "coordinateTransformations": [
    ...         {"type": "scale", "scale": [2.0, 0.5, 0.5]}]}]}]}, "a.zarr")
    >>> md["axes"], md["scale"]
    ('ZYX', [2.0, 0.5, 0.5])
    """
    version, ms, omero = _ome_attrs(attrs)
    if not isinstance(ms, list) or not ms or not isinstance(ms[0], dict):
        raise StackReadError(
            f"{path} is a zarr group without OME-NGFF 'multiscales' metadata (not an OME-Zarr "
            "image; a plate or a label group is not read)"
        )
    m = ms[0]
    datasets = m.get("datasets") or []
    if not datasets or not isinstance(datasets[0], dict) or "path" not in datasets[0]:
        raise StackReadError(f"{path}: OME-Zarr 'multiscales' lists no dataset")
    axes_md = m.get("axes")
    if axes_md is None:  # NGFF 0.1/0.2: always 5-D t, c, z, y, x
        axes_md = ["t", "c", "z", "y", "x"]
    names, units = [], []
    for a in axes_md:
        if isinstance(a, str):  # NGFF 0.3
            names.append(a), units.append(None)
        elif isinstance(a, dict) and "name" in a:
            names.append(str(a["name"])), units.append(a.get("unit"))
        else:
            raise StackReadError(f"{path}: OME-Zarr axis {a!r} has no name")
    axes = "".join(n.upper() for n in names)
    if any(len(n) != 1 or n.upper() not in "TCZYX" for n in names):
        raise StackReadError(
            f"{path}: OME-Zarr axes {names!r} are not among t, c, z, y, x"
        )
    ds = datasets[0]
    scale = _scale_of(ds.get("coordinateTransformations"), len(names), f"{path}")
    scale = scale * _scale_of(m.get("coordinateTransformations"), len(names), f"{path}")
    if not np.all(np.isfinite(scale)) or not np.all(scale > 0):
        raise StackReadError(f"{path}: OME-Zarr scale {scale.tolist()!r} is not all positive")
    channel_names = []
    if isinstance(omero, dict):
        channel_names = [
            str(ch.get("label", "")) for ch in omero.get("channels", []) if isinstance(ch, dict)
        ]
    return {
        "version": version or "unknown",
        "dataset_path": str(ds["path"]),
        "axes": axes,
        "units": units,
        "scale": [float(v) for v in scale],
        "channel_names": channel_names,
    }


def _voxel_um(md, path):
    """(dz, dy, dx) in um (None where absent) and the frame interval in minutes."""
    from ..io.stacks import _um_per

    out = {}
    assumed = []
    for ax in "ZYX":
        if ax not in md["axes"]:
            out[ax] = None
            continue
        i = md["axes"].index(ax)
        unit = md["units"][i]
        if unit is None:
            assumed.append(ax.lower())
            f = 1.0
        else:
            f = _um_per(unit, path)
        out[ax] = None if f is None else md["scale"][i] * f
    if assumed:
        warnings.warn(
            f"{path}: the OME-Zarr space axes {', '.join(assumed)} have no unit; their scale is "
            "taken as micrometres",
            stacklevel=4,
        )
    interval = None
    if "T" in md["axes"]:
        i = md["axes"].index("T")
        unit = md["units"][i]
        f = _MIN_PER_UNIT.get(str(unit).lower()) if unit is not None else None
        interval = None if f is None else md["scale"][i] * f
    return (out["Z"], out["Y"], out["X"]), interval, assumed


def open_ome_zarr(path) -> VendorImage:
    """Open the highest-resolution image of an OME-Zarr folder lazily.

    Parameters
    ----------
    path : str or Path
        The ``.zarr`` (or ``.ome.zarr``) folder holding an NGFF image group.

    Returns
    -------
    VendorImage

    Raises
    ------
    ReaderMissingError
        zarr or dask is not installed.
    StackReadError
        Not an NGFF image, or metadata we cannot use.
    """
    zarr = require("zarr", path, LABEL)
    da = require("dask.array", path, LABEL, package="dask")
    try:
        group = zarr.open_group(str(path), mode="r")
    except Exception as exc:  # zarr raises several kinds (GroupNotFoundError, KeyError...)
        raise StackReadError(f"{path} is not a readable zarr group ({exc})") from None
    md = parse_multiscales(dict(group.attrs), path)
    try:
        arr = group[md["dataset_path"]]
    except KeyError:
        raise StackReadError(
            f"{path}: the OME-Zarr dataset {md['dataset_path']!r} is missing"
        ) from None
    if len(arr.shape) != len(md["axes"]):
        raise StackReadError(
            f"{path}: the dataset has {len(arr.shape)} dimensions but the metadata names "
            f"{len(md['axes'])} axes ({md['axes']})"
        )
    voxel, interval, assumed = _voxel_um(md, path)
    frames = to_tczyx(da.from_zarr(arr), md["axes"], path)
    used = {
        "ngff_version": md["version"],
        "dataset": md["dataset_path"],
        "axes": md["axes"],
        "units": md["units"],
        "scale": md["scale"],
    }
    if assumed:
        used["unit_assumed_micrometer"] = assumed
    return VendorImage(
        frames=frames,
        voxel_size_um=voxel,
        frame_interval_min=interval,
        channel_names=md["channel_names"],
        reader={
            "format": "ome-zarr",
            "library": "zarr",
            "library_version": library_version(zarr),
            "metadata_used": used,
        },
        extra={"zarr_format": int(getattr(arr.metadata, "zarr_format", 0) or 0)},
    )
