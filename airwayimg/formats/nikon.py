"""Nikon ND2 through the ``nd2`` package (BSD-3), read lazily.

``nd2.ND2File`` gives the axes (``sizes``: T, P, Z, C, Y, X, S, length-1 axes
dropped), a Dask array over the frames (``to_dask``), the voxel size from the first
channel's ``volume.axesCalibration`` (x, y, z in um, used only where
``axesCalibrated`` is true), the channel names (``channel.name``) and the frame
interval of the experiment's time loop (``TimeLoop.parameters.periodDiff.avg`` when
recorded, else ``periodMs``; for an ``NETimeLoop`` the first period's ``periodMs``).
"""

from __future__ import annotations

from ..errors import StackReadError
from ._base import VendorImage, library_version, require, to_tczyx

__all__ = ["open_nd2", "parse_nd2"]

LABEL = "a Nikon ND2 file"


def _interval_min(experiment) -> float | None:
    for loop in experiment or []:
        kind = getattr(loop, "type", type(loop).__name__)
        par = getattr(loop, "parameters", None)
        if par is None:
            continue
        if kind == "TimeLoop":
            avg = getattr(getattr(par, "periodDiff", None), "avg", 0) or 0
            ms = avg if avg > 0 else getattr(par, "periodMs", 0) or 0
        elif kind == "NETimeLoop":
            periods = getattr(par, "periods", None) or []
            ms = getattr(periods[0], "periodMs", 0) if periods else 0
        else:
            continue
        if ms and ms > 0:
            return float(ms) / 60000.0
    return None


def parse_nd2(f, path) -> dict:
    """What we use from an open ``nd2.ND2File`` (or any object with its attributes).

    Parameters
    ----------
    f : nd2.ND2File
        Uses ``sizes``, ``is_rgb``, ``metadata.channels`` (``channel.name``,
        ``volume.axesCalibrated`` and ``volume.axesCalibration``), ``voxel_size()``
        when there is no channel metadata, and ``experiment``.
    path : str
        Named in error messages.

    Returns
    -------
    dict
        ``axes`` (e.g. ``'TZCYX'``), ``voxel_size_um`` (dz, dy, dx; None where not
        calibrated), ``channel_names``, ``frame_interval_min``, ``metadata_used``.

    Raises
    ------
    StackReadError
        An RGB file, or several stage positions (P axis).
    """
    sizes = dict(f.sizes)
    if getattr(f, "is_rgb", False) or "S" in sizes:
        raise StackReadError(
            f"{path} is an RGB ND2 image; airwayimg reads grey (fluorescence) channels"
        )
    if sizes.get("P", 1) > 1:
        raise StackReadError(
            f"{path} holds {sizes['P']} stage positions (P axis); export one position per file "
            "(NIS-Elements: File > Split Multipoints)"
        )
    axes = "".join(a for a in sizes if a != "P")
    channels = list(getattr(getattr(f, "metadata", None), "channels", None) or [])
    names = [str(getattr(getattr(ch, "channel", None), "name", "")) for ch in channels]
    used = {}
    if channels and getattr(channels[0], "volume", None) is not None:
        vol = channels[0].volume
        cal = tuple(float(v) for v in vol.axesCalibration)
        ok = tuple(bool(v) for v in vol.axesCalibrated)
        dx, dy, dz = (c if k and c > 0 else None for c, k in zip(cal, ok, strict=True))
        used["channels[0].volume.axesCalibration (x, y, z um)"] = list(cal)
        used["channels[0].volume.axesCalibrated"] = list(ok)
    else:
        vs = f.voxel_size()
        dx, dy, dz = (float(v) if v and v > 0 else None for v in (vs.x, vs.y, vs.z))
        used["voxel_size() (x, y, z um)"] = [vs.x, vs.y, vs.z]
    if "Z" not in sizes:
        dz = None
    interval = _interval_min(getattr(f, "experiment", None))
    used["time loop period (min)"] = interval
    used["sizes"] = sizes
    return {
        "axes": axes,
        "voxel_size_um": (dz, dy, dx),
        "channel_names": names,
        "frame_interval_min": interval,
        "metadata_used": used,
    }


def open_nd2(path) -> VendorImage:
    """Open a Nikon ``.nd2`` file lazily.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    VendorImage

    Raises
    ------
    ReaderMissingError
        nd2 or dask is not installed.
    StackReadError
        Not a readable ND2 file, RGB, or several positions.
    """
    nd2 = require("nd2", path, LABEL)
    require("dask.array", path, LABEL, package="dask")
    try:
        f = nd2.ND2File(str(path))
    except Exception as exc:  # nd2 raises OSError/ValueError for other files
        raise StackReadError(f"{path} is not a readable ND2 file ({exc})") from None
    try:
        info = parse_nd2(f, path)
        arr = f.to_dask()
        if "P" in f.sizes:
            arr = arr[tuple(0 if a == "P" else slice(None) for a in f.sizes)]
    finally:
        f.close()
    frames = to_tczyx(arr, info["axes"], path)
    return VendorImage(
        frames=frames,
        voxel_size_um=info["voxel_size_um"],
        frame_interval_min=info["frame_interval_min"],
        channel_names=info["channel_names"],
        reader={
            "format": "nd2",
            "library": "nd2",
            "library_version": library_version(nd2),
            "metadata_used": info["metadata_used"],
        },
        extra={"n_series": 1},
    )
