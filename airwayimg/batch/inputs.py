"""Finding a batch's stacks: files, folders, globs and manifest CSVs, each with a unique id
(the name of its output folder)."""

from __future__ import annotations

import glob
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from .._limits import check_voxel_size
from ..errors import ParameterError
from ..io import (
    STACK_SUFFIXES,
    is_stack_folder,
    natural_sort_key,
    regular_file_kind,
)
from .layout import BATCH_FILES

__all__ = ["MANIFEST_COLUMNS", "collect_stacks", "read_manifest"]

#: Manifest columns with a meaning; any other column is carried into every table.
MANIFEST_COLUMNS = ("path", "id", "voxel_size_z", "voxel_size_y", "voxel_size_x", "channel",
                    "spindles")
_ID_FORBIDDEN = re.compile(r'[/\\:*?"<>|\x00-\x1f]')


def _is_glob(text: str) -> bool:
    return any(c in text for c in "*?[")


def _stack_stem(path: Path) -> str:
    """File name without its stack suffix (``a.ome.tif`` -> ``a``, ``E12.5.tif`` -> ``E12.5``)."""
    name = path.name
    low = name.lower()
    for ext in (".ome.tiff", ".ome.tif"):
        if low.endswith(ext):
            return name[: -len(ext)]
    return path.stem if path.suffix else name


def _tiff_pages(path: Path) -> int | None:
    """Number of image planes of a TIFF (None when it cannot be read)."""
    import tifffile

    try:
        with tifffile.TiffFile(path) as tf:
            series = tf.series[0]
            shape = [n for n, a in zip(series.shape, series.axes, strict=True) if a not in "YXS"]
            return int(np.prod(shape)) if shape else 1
    except Exception:
        return None


def _is_slice_folder(folder: Path) -> bool:
    """A folder of 2-D slices (one stack): >= 2 slice images and no multi-plane TIFF."""
    from ..io import slice_files

    files = slice_files(folder)
    if len(files) < 2:
        return False
    for f in files:
        if f.suffix.lower() in STACK_SUFFIXES:
            n = _tiff_pages(f)
            if n is not None and n > 1:
                return False
    return True


def _scan_folder(folder: Path, exclude: Path | None) -> list:
    """Stacks in ``folder``: the folder itself when it is one stack (slices, OME-Zarr),
    else every stack in it and in its sub-folders (hidden entries and ``exclude`` skipped),
    in natural order."""
    if exclude is not None and folder.resolve() == exclude:
        return []
    if is_stack_folder(folder) or _is_slice_folder(folder):
        return [folder]
    found = []
    entries = sorted(
        (p for p in folder.iterdir() if not p.name.startswith(".")),
        key=lambda p: natural_sort_key(p.name),
    )
    for p in entries:
        if p.is_file() and p.suffix.lower() in STACK_SUFFIXES:
            found.append(p)
        elif p.is_dir():
            found.extend(_scan_folder(p, exclude))
    return found


def _as_float(value) -> float | None:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    if isinstance(value, str) and not value.strip():
        return None
    return float(value)


def read_manifest(path) -> pd.DataFrame:
    """Read and check a batch manifest CSV.

    Parameters
    ----------
    path : str or Path
        CSV with a ``path`` column (stack file or slice folder, relative to the manifest's
        folder or absolute) and optionally ``id`` (output folder name, unique),
        ``voxel_size_z``, ``voxel_size_y``, ``voxel_size_x`` (um, all three or none),
        ``channel`` (0-based), ``spindles`` (spindle CSV, relative like ``path``) and any
        other columns (``genotype``, ``age``...), which are carried into every table.

    Returns
    -------
    pandas.DataFrame
        One row per stack; ``path`` and ``spindles`` resolved to absolute paths (a missing
        file is reported when its stack runs, not here); ``voxel_size_um`` a tuple or
        None; ``channel`` an int or None.  ``attrs["manifest_columns"]`` lists the
        manifest's own columns in file order.

    Raises
    ------
    ParameterError
        Not a readable CSV, no ``path`` column, no rows, a row without a path, only some
        of the voxel-size columns or values, a value that is not a positive number (voxel
        sizes) or an integer >= 0 (channel), an empty, duplicated or unusable ``id``.
    """
    path = Path(path)
    text_cols = {"id": str, "path": str, "spindles": str, "channel": str}
    try:
        frame = pd.read_csv(path, dtype=text_cols, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: is not a readable manifest CSV ({exc})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    if "path" not in frame.columns:
        raise ParameterError(
            f"{path}: the manifest has no 'path' column (columns: {', '.join(frame.columns)})"
        )
    if len(frame) == 0:
        raise ParameterError(f"{path}: the manifest lists no stacks")
    base = path.resolve().parent
    vox_cols = ["voxel_size_z", "voxel_size_y", "voxel_size_x"]
    have_vox = [c in frame.columns for c in vox_cols]
    if any(have_vox) and not all(have_vox):
        missing = [c for c, h in zip(vox_cols, have_vox, strict=True) if not h]
        raise ParameterError(
            f"{path}: the manifest gives some voxel-size columns but not {', '.join(missing)}; "
            "give voxel_size_z, voxel_size_y and voxel_size_x together"
        )
    rows = []
    for i, rec in enumerate(frame.to_dict("records")):
        line = i + 2  # the header is line 1
        p = rec.get("path")
        if not isinstance(p, str) or not p.strip():
            raise ParameterError(f"{path}: line {line} has no path")
        row = dict(rec)
        row["path"] = str((base / p.strip()).resolve())
        vox = None
        if all(have_vox):
            try:
                vals = [_as_float(rec[c]) for c in vox_cols]
            except (TypeError, ValueError):
                raise ParameterError(
                    f"{path}: line {line}: voxel_size_z/y/x must be numbers in um, got "
                    f"{[rec[c] for c in vox_cols]}"
                ) from None
            given = [v is not None for v in vals]
            if any(given) and not all(given):
                raise ParameterError(
                    f"{path}: line {line} gives only some of voxel_size_z/y/x; give all three "
                    "or none (then the file's metadata or --voxel-size is used)"
                )
            if all(given):
                vox = check_voxel_size(f"{path}: line {line}", vals, name="voxel_size_z/y/x")
        row["voxel_size_um"] = vox
        ch = rec.get("channel")
        if isinstance(ch, str) and ch.strip():
            try:
                chv = float(ch)
            except ValueError:
                chv = -1.0
            if not (chv.is_integer() and chv >= 0):
                raise ParameterError(
                    f"{path}: line {line}: channel must be an integer >= 0, got {ch!r}"
                )
            row["channel_index"] = int(chv)
        else:
            row["channel_index"] = None
        sp = rec.get("spindles")
        row["spindles_path"] = (
            str((base / sp.strip()).resolve()) if isinstance(sp, str) and sp.strip() else None
        )
        if "id" in frame.columns:
            sid = rec.get("id")
            sid = sid.strip() if isinstance(sid, str) else ""
            if not sid:
                raise ParameterError(f"{path}: line {line} has an empty id")
            _check_id(sid, f"{path}: line {line}")
            row["id"] = sid
        rows.append(row)
    out = pd.DataFrame(rows)
    out.attrs["manifest_columns"] = list(frame.columns)
    return out


def _check_id(sid: str, where: str) -> None:
    if sid.startswith(".") or _ID_FORBIDDEN.search(sid) or sid != sid.strip():
        raise ParameterError(
            f"{where}: id {sid!r} cannot be a folder name (no / \\ : * ? \" < > |, no leading "
            "dot or surrounding spaces)"
        )
    if sid.lower() in BATCH_FILES:
        raise ParameterError(f"{where}: id {sid!r} is the name of a batch table; pick another")


def _unique_ids(paths: list, taken: set) -> list:
    """Folder names for stacks without a manifest id: the stem, then as many parent folder
    names as needed to tell stacks apart (``lung1_stack``), then ``-2``, ``-3`` suffixes."""
    paths = [Path(p) for p in paths]
    stems = [re.sub(r"[^\w.\-]+", "_", _stack_stem(p)).lstrip(".") or "stack" for p in paths]
    parents = [[re.sub(r"[^\w.\-]+", "_", q.name) for q in p.parents if q.name] for p in paths]
    depth = [0] * len(paths)

    def name(i):
        parts = list(reversed(parents[i][: depth[i]])) + [stems[i]]
        return "_".join(parts)

    for _ in range(max((len(p) for p in parents), default=0) + 1):
        names = [name(i) for i in range(len(paths))]
        counts = {}
        for n in names:
            counts[n.lower()] = counts.get(n.lower(), 0) + 1
        clash = [i for i, n in enumerate(names)
                 if (counts[n.lower()] > 1 or n.lower() in taken) and depth[i] < len(parents[i])]
        if not clash:
            break
        for i in clash:
            depth[i] += 1
    out, used = [], {t.lower() for t in taken}
    for i in range(len(paths)):
        base = name(i)
        cand, k = base, 2
        while cand.lower() in used:
            cand, k = f"{base}-{k}", k + 1
        used.add(cand.lower())
        out.append(cand)
    return out


def collect_stacks(inputs, *, exclude=None) -> pd.DataFrame:
    """The stacks named by ``inputs``: files, folders, glob patterns and manifest CSVs.

    Parameters
    ----------
    inputs : sequence of str or Path
        A ``.csv`` file is a manifest (:func:`read_manifest`).  A folder of 2-D slices or
        an OME-Zarr folder is one stack; any other folder is searched (with its
        sub-folders) for stack files (:data:`airwayimg.io.STACK_SUFFIXES`: TIFF, CZI, ND2,
        LIF, IMS) and OME-Zarr folders.  A pattern with ``*``, ``?`` or ``[`` is
        expanded (``**`` recursive) to files and folders.  A file is a stack.  The same
        stack file named twice (outside manifests) is taken once.
    exclude : str or Path, optional
        A folder never searched (the batch's own output folder).

    Returns
    -------
    pandas.DataFrame
        One row per stack: ``id`` (output folder name), ``path``, ``voxel_size_um``,
        ``channel_index``, ``spindles_path``, then the manifests' columns.
        ``attrs["manifest_columns"]`` lists the carried manifest columns.

    Raises
    ------
    ParameterError
        An input that does not exist, a pattern that matches nothing, no stack found, or
        a bad manifest.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    inputs = [str(p) for p in inputs]
    if not inputs:
        raise ParameterError("batch: no inputs given")
    exclude = Path(exclude).resolve() if exclude is not None else None
    rows, manifest_cols, seen = [], [], set()

    def add_plain(p: Path):
        key = str(p.resolve())
        if key in seen:
            return
        seen.add(key)
        rows.append({"path": key, "voxel_size_um": None, "channel_index": None,
                     "spindles_path": None})

    for arg in inputs:
        p = Path(arg)
        if p.is_file() and p.suffix.lower() == ".csv":
            man = read_manifest(p)
            for c in man.attrs["manifest_columns"]:
                if c not in manifest_cols:
                    manifest_cols.append(c)
            rows.extend(man.to_dict("records"))
        elif p.is_dir():
            found = _scan_folder(p, exclude)
            if not found:
                raise ParameterError(f"batch: folder {p} holds no stack (TIFF file or slices)")
            for f in found:
                add_plain(f)
        elif p.is_file():
            add_plain(p)
        elif _is_glob(arg):
            matches = sorted(glob.glob(arg, recursive=True), key=natural_sort_key)
            found = []
            for m in map(Path, matches):
                if m.is_dir():
                    found.extend(_scan_folder(m, exclude))
                elif m.is_file() and m.suffix.lower() != ".csv":
                    found.append(m)
            if not found:
                raise ParameterError(f"batch: the pattern {arg!r} matches no stack")
            for f in found:
                add_plain(f)
        elif p.exists():  # a FIFO, a device or a socket: never read
            raise ParameterError(
                f"batch: input {arg} is {regular_file_kind(p)}, not a stack file or folder")
        else:
            raise ParameterError(f"batch: input {arg} does not exist")
    if not rows:
        raise ParameterError("batch: the inputs name no stack")
    frame = pd.DataFrame(rows)
    if "id" not in frame.columns:
        frame["id"] = None
    given = frame["id"].where(frame["id"].notna(), None).tolist()
    taken = {}
    for sid, p in zip(given, frame["path"], strict=True):
        if sid is None:
            continue
        if sid.lower() in taken:
            raise ParameterError(
                f"batch: the manifest id {sid!r} is used twice ({taken[sid.lower()]} and {p}); "
                "ids name the output folders and must differ (ignoring case)"
            )
        taken[sid.lower()] = p
    free = [i for i, s in enumerate(given) if s is None]
    names = _unique_ids([frame["path"].iloc[i] for i in free], set(taken) | set(BATCH_FILES))
    for i, n in zip(free, names, strict=True):
        given[i] = n
    frame["id"] = given
    carried = [c for c in manifest_cols if c != "id"]
    lead = ["id", "path", "voxel_size_um", "channel_index", "spindles_path"]
    frame = frame[lead + [c for c in carried if c not in lead]]
    frame.attrs["manifest_columns"] = [c for c in carried if c != "path"]
    return frame

