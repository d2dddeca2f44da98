"""Zeiss CZI through pylibCZIrw (Zeiss' libCZI; LGPL-3), read lazily plane by plane.

Dimensions come from the file's bounding box (T, C, Z and the X/Y rectangle, which
may start away from 0 in stage coordinates); the voxel size from the XML metadata
``Metadata/Scaling/Items/Distance`` (``Id`` X, Y, Z), whose ``Value`` is in metres
as ZEN writes it; channel names from ``Information/Image/Dimensions/Channels``; the
frame interval, when ZEN records a regular one, from
``Information/Image/Dimensions/T/Positions/Interval/Increment`` (seconds).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import StackReadError
from ._base import PlaneSource, VendorImage, lazy_planes, library_version, require

__all__ = ["open_czi", "parse_czi_metadata"]

LABEL = "a Zeiss CZI file"
_DTYPES = {"Gray8": np.uint8, "Gray16": np.uint16, "Gray32Float": np.float32}
# A CZI Distance above this (metres) is no microscope voxel: most likely um written as m.
_MAX_DISTANCE_M = 1e-3


def _as_list(v):
    if v is None:
        return []
    return v if isinstance(v, list) else [v]


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def parse_czi_metadata(metadata: dict, path) -> dict:
    """Voxel size (um), channel names and frame interval from CZI metadata.

    Parameters
    ----------
    metadata : dict
        The XML metadata as a dict (pylibCZIrw's ``CziReader.metadata``; attributes
        keyed with ``@``).
    path : str
        Named in error messages.

    Returns
    -------
    dict
        ``voxel_size_um`` (dz, dy, dx; None where absent), ``distance_m`` (the raw
        values read), ``channel_names``, ``frame_interval_min`` (or None),
        ``voxel_error``: a sentence when a distance is above 1 mm per pixel (a value
        in um written where metres belong), else None.

    Examples
    --------
    >>> md = {"ImageDocument": {"Metadata": {"Scaling": {"Items": {"Distance": [
    ...     {"@Id": "X", "Value": "2.5E-07"}, {"@Id": "Y", "Value": "2.5E-07"},
    ...     {"@Id": "Z", "Value": "1E-06"}]}}}}}
    >>> parse_czi_metadata(md, "a.czi")["voxel_size_um"]
    (1.0, 0.25, 0.25)
    """
    root = _get(metadata, "ImageDocument", "Metadata") or {}
    distances = {}
    for d in _as_list(_get(root, "Scaling", "Items", "Distance")):
        if not isinstance(d, dict):
            continue
        ax = str(d.get("@Id", "")).upper()
        try:
            val = float(d.get("Value"))
        except (TypeError, ValueError):
            continue
        if ax in ("X", "Y", "Z") and np.isfinite(val) and val > 0:
            distances[ax] = val
    big = {k: v for k, v in distances.items() if v > _MAX_DISTANCE_M}
    problem = None
    if big:
        ax, val = next(iter(big.items()))
        problem = (
            f"{path} gives a pixel size of {val:g} m along {ax} (CZI distances are in metres), "
            "which looks like micrometres; pass --voxel-size Z Y X (in um)"
        )
    voxel = tuple(distances[a] * 1e6 if a in distances else None for a in "ZYX")
    image = _get(root, "Information", "Image") or {}
    names = []
    for ch in _as_list(_get(image, "Dimensions", "Channels", "Channel")):
        if isinstance(ch, dict):
            names.append(str(ch.get("@Name", ch.get("@Id", ""))))
    interval = None
    inc = _get(image, "Dimensions", "T", "Positions", "Interval", "Increment")
    try:
        inc = float(inc) if inc is not None else None
    except (TypeError, ValueError):
        inc = None
    if inc is not None and np.isfinite(inc) and inc > 0:
        interval = inc / 60.0
    return {
        "voxel_size_um": voxel,
        "distance_m": distances,
        "channel_names": names,
        "frame_interval_min": interval,
        "voxel_error": problem,
    }


class _CziPlanes(PlaneSource):
    def __init__(self, path, origin=None, roi=None, scene=None):
        super().__init__(path)
        self.origin, self.roi, self.scene = origin, roi, scene

    def __getstate__(self):
        return {"path": self.path, "origin": self.origin, "roi": self.roi, "scene": self.scene}

    def __setstate__(self, state):
        self.__init__(state["path"], state["origin"], state["roi"], state["scene"])

    def _open(self):
        from pylibCZIrw import czi as pyczi

        return pyczi.CziReader(self.path)

    def _read(self, handle, t, c, z):
        t0, c0, z0 = self.origin
        kw = {"plane": {"T": t0 + t, "C": c0 + c, "Z": z0 + z}, "roi": self.roi}
        if self.scene is not None:
            kw["scene"] = self.scene
        plane = handle.read(**kw)
        return plane[..., 0] if plane.ndim == 3 else plane


def open_czi(path) -> VendorImage:
    """Open a Zeiss ``.czi`` file lazily (the first scene when there are several).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    VendorImage

    Raises
    ------
    ReaderMissingError
        pylibCZIrw or dask is not installed.
    StackReadError
        Unreadable file, RGB or unsupported pixel type, or channels of different types.
    """
    pyczi = require("pylibCZIrw.czi", path, LABEL, package="pylibCZIrw")
    require("dask.array", path, LABEL, package="dask")
    import pylibCZIrw

    try:
        reader = pyczi.CziReader(str(path))
    except Exception as exc:  # libCZI raises RuntimeError for a non-CZI file
        raise StackReadError(f"{path} is not a readable CZI file ({exc})") from None
    try:
        box = reader.total_bounding_box
        types = reader.pixel_types
        scenes = reader.scenes_bounding_rectangle
        info = parse_czi_metadata(reader.metadata, path)
        rect = reader.total_bounding_rectangle
    finally:
        reader.close()
    kinds = set(types.values())
    if len(kinds) > 1:
        raise StackReadError(f"{path} has channels of different pixel types {sorted(kinds)}")
    kind = kinds.pop() if kinds else "Gray8"
    if kind not in _DTYPES:
        raise StackReadError(
            f"{path} has pixel type {kind}; airwayimg reads grey images "
            f"({', '.join(_DTYPES)})"
        )
    for dim, (lo, hi) in box.items():
        if dim not in "TCZXY" and hi - lo > 1:
            raise StackReadError(
                f"{path} has a CZI dimension {dim} of size {hi - lo} that airwayimg cannot "
                "place (expected T, C, Z)"
            )
    scene = None
    if len(scenes) > 1:
        scene = min(scenes)
        rect = scenes[scene]
        warnings.warn(
            f"{path} holds {len(scenes)} scenes; reading scene {scene} only", stacklevel=3
        )
    span = {d: box.get(d, (0, 1)) for d in "TCZ"}
    origin = tuple(int(span[d][0]) for d in "TCZ")
    shape_tcz = tuple(int(span[d][1] - span[d][0]) for d in "TCZ")
    roi = (int(rect.x), int(rect.y), int(rect.w), int(rect.h))
    planes = _CziPlanes(str(path), origin, roi, scene)
    frames = lazy_planes(shape_tcz, (roi[3], roi[2]), _DTYPES[kind], planes, str(path))
    return VendorImage(
        frames=frames,
        voxel_size_um=info["voxel_size_um"],
        frame_interval_min=info["frame_interval_min"],
        channel_names=info["channel_names"],
        reader={
            "format": "czi",
            "library": "pylibCZIrw",
            "library_version": library_version(pylibCZIrw),
            "metadata_used": {
                "Scaling/Items/Distance (m)": info["distance_m"],
                "bounding box": {k: list(v) for k, v in box.items()},
                "pixel type": kind,
                "T/Positions/Interval/Increment (s)": None
                if info["frame_interval_min"] is None
                else info["frame_interval_min"] * 60.0,
            },
        },
        extra={"n_series": max(1, len(scenes)), "scene": scene},
        voxel_error=info["voxel_error"],
    )
