"""Reading a time series (TZYX): hyperstacks, per-frame files and folders, frame
intervals; frames are read one at a time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ParameterError, StackReadError
from .files import natural_sort_key
from .stacks import (
    _TIFF_SUFFIXES,
    _VOXEL_HINT,
    Stack,
    _quiet_tifffile,
    _read_folder,
    _read_slice_file,
    _read_tiff,
    _resolve_voxel,
    _select_axes,
    _tiff_reader_record,
    _tiff_voxel,
    slice_files,
)

__all__ = [
    "FrameSequence",
    "LazyFrame",
    "check_frame_interval",
]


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
    from .._limits import FRAME_INTERVAL_RANGE_MIN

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
    from .._limits import FRAME_INTERVAL_RANGE_MIN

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
        voxel, src, unit = _tiff_voxel(tf, path)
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
