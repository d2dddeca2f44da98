"""Reading one Z-stack: TIFF / OME-TIFF, slice folders, vendor files, with voxel sizes
(:func:`open_stack` for lazy access, :func:`read_stack` for an array)."""

from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import StackReadError, VoxelSizeError
from .files import _check_regular, natural_sort_key

__all__ = [
    "Stack",
    "StackReader",
    "STACK_READERS",
    "read_stack",
    "open_stack",
    "IMAGE_SUFFIXES",
    "STACK_SUFFIXES",
    "is_stack_folder",
    "slice_files",
    "content_sha256",
]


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
    from .._limits import check_voxel_size

    return check_voxel_size("", voxel_size_um,
                            name="the voxel size given (--voxel-size Z Y X)",
                            error=VoxelSizeError)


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
    from .._limits import check_memory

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
    """Voxel size (dz, dy, dx; None where unknown), its source and the unit.

    Metadata that cannot be read (malformed OME XML or ImageJ tags) is a
    :class:`StackReadError` naming the file.
    """
    try:
        return _tiff_voxel_unchecked(tf, path)
    except StackReadError:
        raise
    except Exception as exc:
        raise StackReadError(f"{path} has unreadable metadata ({exc})") from None


def _tiff_voxel_unchecked(tf, path):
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


def _choose_channel(path, n_channels: int, channel) -> int:
    """The channel index to read: ``channel``, or 0 for a single-channel file; a file with
    several channels needs one named, and it must exist."""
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
    return c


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
        c = _choose_channel(path, n_channels, channel)
        data = np.take(data, c, axis=i)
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
        voxel, src, unit = _tiff_voxel(tf, path)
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
    from .._limits import check_voxel_size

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
    c = _choose_channel(path, n_channels, channel)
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
    from .series import (  # series reads stacks: imported here
        _folder_series,
        _tiff_series,
        check_frame_interval,
    )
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
    from .series import _folder_layout  # series reads stacks: imported here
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
