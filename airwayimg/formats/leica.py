"""Leica LIF through liffile (BSD-3), read lazily plane by plane.

A LIF file holds several images (series); the first one is read and the count is
recorded (a warning says so when there are more). Sizes, voxel size and frame
interval come from the image's ``ImageDescription/Dimensions/DimensionDescription``
XML elements: ``DimID`` (1 X, 2 Y, 3 Z, 4 T), ``NumberOfElements``, ``Length`` and
``Unit`` (metres and seconds as LAS X writes them); the step is
``Length / (NumberOfElements - 1)``, as Leica defines the length from the first to
the last sample. Channel names are the channels' ``LUTName``. A negative z length
(a stack acquired top-down) gives a positive step.
"""

from __future__ import annotations

import warnings

from ..errors import StackReadError
from ._base import PlaneSource, VendorImage, lazy_planes, library_version, require

__all__ = ["open_lif", "parse_lif_dimensions"]

LABEL = "a Leica LIF file"
_DIM_ID = {1: "X", 2: "Y", 3: "Z", 4: "T"}
_MIN_PER = {"s": 1 / 60, "ms": 1 / 60000, "min": 1.0, "h": 60.0}


def parse_lif_dimensions(xml_element, path) -> dict:
    """Axes, sizes, voxel size (um), frame interval (min) and channel names of a LIF image.

    Parameters
    ----------
    xml_element : xml.etree.ElementTree.Element
        The image's element (``liffile.LifImage.xml_element``).
    path : str
        Named in error messages.

    Returns
    -------
    dict
        ``sizes`` (``{'X': nx, ...}`` with length-1 axes kept), ``voxel_size_um``
        (dz, dy, dx; None where absent), ``frame_interval_min``, ``channel_names``,
        ``dimensions`` (the raw values read).

    Raises
    ------
    StackReadError
        No dimension description, or an unreadable one.

    Examples
    --------
    >>> import xml.etree.ElementTree as ET
    >>> el = ET.fromstring(
    ...     '<Element><Data><Image><ImageDescription><Channels>'
    ...     '<ChannelDescription LUTName="Green"/></Channels><Dimensions>'
    ...     '<DimensionDescription DimID="1" NumberOfElements="5" Length="2e-06" Unit="m"/>'
    ...     '<DimensionDescription DimID="2" NumberOfElements="5" Length="2e-06" Unit="m"/>'
    ...     '<DimensionDescription DimID="3" NumberOfElements="3" Length="-4e-06" Unit="m"/>'
    ...     '</Dimensions></ImageDescription></Image></Data></Element>')
    >>> parse_lif_dimensions(el, "a.lif")["voxel_size_um"]
    (2.0, 0.5, 0.5)
    """
    from ..io.stacks import _um_per

    dims = xml_element.findall("./Data/Image/ImageDescription/Dimensions/DimensionDescription")
    if not dims:
        raise StackReadError(f"{path}: the LIF image has no dimension description")
    sizes, steps, raw = {}, {}, []
    for d in dims:
        try:
            dim_id = int(d.attrib["DimID"])
            n = int(d.attrib["NumberOfElements"])
            length = float(d.attrib.get("Length", "0"))
        except (KeyError, ValueError) as exc:
            raise StackReadError(f"{path}: unreadable LIF dimension ({exc})") from None
        unit = d.attrib.get("Unit", "")
        label = _DIM_ID.get(dim_id, f"dim{dim_id}")
        raw.append({"DimID": dim_id, "NumberOfElements": n, "Length": length, "Unit": unit})
        sizes[label] = n
        if n > 1 and length != 0:
            steps[label] = (abs(length) / (n - 1), unit)
    voxel = []
    for ax in "ZYX":
        if ax not in steps:
            voxel.append(None)
            continue
        step, unit = steps[ax]
        f = _um_per(unit or "m", path)
        voxel.append(None if f is None else step * f)
    interval = None
    if "T" in steps:
        step, unit = steps["T"]
        f = _MIN_PER.get((unit or "s").lower())
        interval = None if f is None else step * f
    names = [
        c.attrib.get("LUTName", "")
        for c in xml_element.findall("./Data/Image/ImageDescription/Channels/ChannelDescription")
    ]
    return {
        "sizes": sizes,
        "voxel_size_um": tuple(voxel),
        "frame_interval_min": interval,
        "channel_names": names,
        "dimensions": raw,
    }


class _LifPlanes(PlaneSource):
    def __init__(self, path, dims=None):
        super().__init__(path)
        self.dims = dims  # which of T, C, Z the image has (liffile rejects unknown keys)

    def __getstate__(self):
        return {"path": self.path, "dims": self.dims}

    def __setstate__(self, state):
        self.__init__(state["path"], state["dims"])

    def _open(self):
        import liffile

        return liffile.LifFile(self.path)

    def _read(self, handle, t, c, z):
        idx = {k: v for k, v in (("T", t), ("C", c), ("Z", z)) if k in self.dims}
        return handle.images[0].frame(**idx)


def open_lif(path) -> VendorImage:
    """Open the first image of a Leica ``.lif`` file lazily.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    VendorImage

    Raises
    ------
    ReaderMissingError
        liffile or dask is not installed.
    StackReadError
        Not a readable LIF file, no image, RGB, or an axis we cannot place.
    """
    liffile = require("liffile", path, LABEL)
    require("dask.array", path, LABEL, package="dask")
    try:
        lif = liffile.LifFile(str(path))
    except Exception as exc:  # LifFileError, OSError...
        raise StackReadError(f"{path} is not a readable LIF file ({exc})") from None
    with lif:
        n_series = len(lif.images)
        if n_series == 0:
            raise StackReadError(f"{path} holds no image")
        image = lif.images[0]
        info = parse_lif_dimensions(image.xml_element, path)
        sizes = dict(image.sizes)
        dtype = image.dtype
        name = str(image.name)
    if "S" in sizes:
        raise StackReadError(f"{path} is an RGB LIF image; airwayimg reads grey channels")
    for k, n in sizes.items():
        if k not in "TCZYX" and n > 1:
            raise StackReadError(
                f"{path} has a LIF axis {k!r} of size {n} that airwayimg cannot place "
                "(expected T, C, Z, Y, X)"
            )
    if n_series > 1:
        warnings.warn(
            f"{path} holds {n_series} images; reading the first, {name!r}", stacklevel=3
        )
    shape_tcz = tuple(sizes.get(k, 1) for k in "TCZ")
    planes = _LifPlanes(str(path), tuple(k for k in "TCZ" if k in sizes))
    frames = lazy_planes(shape_tcz, (sizes["Y"], sizes["X"]), dtype, planes, str(path))
    return VendorImage(
        frames=frames,
        voxel_size_um=info["voxel_size_um"],
        frame_interval_min=info["frame_interval_min"],
        channel_names=info["channel_names"],
        reader={
            "format": "lif",
            "library": "liffile",
            "library_version": library_version(liffile),
            "metadata_used": {"DimensionDescription": info["dimensions"], "image": name},
        },
        extra={"n_series": n_series, "series_name": name},
    )
