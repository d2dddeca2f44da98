"""``airwayimg batch``: :func:`~airwayimg.process.process_stack` (and the spindle angles)
over many stacks on Dask, resumable, with one summary table for the study.

The science stays in the single-stack functions; this module finds the stacks, names
their output folders, maps one plain function (:func:`run_stack_job`) over them with
:mod:`airwayimg._dask` and assembles the tables.

Layout of ``DIR`` (``--out``)::

    DIR/<id>/process/       contours.csv, axis.csv, geometry.json, surfaces.vtu
                            (as 'airwayimg process' writes them)
    DIR/<id>/angles/        angles.csv, angles_summary.json         (when a spindle file is given)
    DIR/<id>/batch_record.json                                      (the resume record)
    DIR/batch_summary.csv   one row per finished stack
    DIR/batch_angles.csv    every spindle of every stack
    DIR/batch_failures.csv  one row per failed stack, with its error
    DIR/batch_tests.json    --group tests (``{"group_column": null}`` without --group)
    DIR/batch_run.json      what the run was: inputs, parameters, counts, version

Resume rule
-----------
A stack is skipped (its earlier result reused) when ``DIR/<id>/batch_record.json``
exists and records (1) the SHA-256 of the same input bytes (the file, or every slice
file's name, size and bytes of a slice folder: :func:`airwayimg.io.content_sha256`),
(2) the SHA-256 of the same spindle file (or none), (3) the same parameters (every
reconstruction parameter, seed, voxel size override, channel, spindle format and units)
(4) the same airwayimg version (a summary table never mixes results of two versions)
and (5) the SHA-256 of every output file it lists, each still matching the file on disk.
The record is written last, after the outputs are published, and removed before a stack
is redone, so a batch killed at any point leaves either a complete matching record or
none.  ``--force`` redoes every stack.

The four tables are written together at the end (:class:`airwayimg.io.OutputBatch`) from
this run's stacks only, so they never mix two runs; a run that is interrupted writes none
of them (the finished stacks' folders and records stay, and a rerun reuses them).
"""

from __future__ import annotations

import contextlib
import glob
import json
import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from ._limits import check_voxel_size
from ._optional import import_optional
from ._validate import resolve_seed
from .errors import AirwayImgError, ParameterError
from .io import (
    STACK_SUFFIXES,
    OutputBatch,
    content_sha256,
    is_stack_folder,
    natural_sort_key,
    regular_file_kind,
    write_csv,
    write_json,
)
from .reconstruct.pipeline import ReconstructionParams

__all__ = [
    "BATCH_FILES",
    "GROUP_TESTS",
    "MANIFEST_COLUMNS",
    "BatchResult",
    "StackJob",
    "collect_stacks",
    "group_tests",
    "read_manifest",
    "run_batch",
    "run_stack_job",
    "stack_row",
    "group_tests_frame",
]

#: Manifest columns with a meaning; any other column is carried into every table.
MANIFEST_COLUMNS = ("path", "id", "voxel_size_z", "voxel_size_y", "voxel_size_x", "channel",
                    "spindles")
#: Files of a batch output folder.
BATCH_FILES = ("batch_summary.csv", "batch_angles.csv", "batch_failures.csv",
               "batch_tests.json", "batch_run.json")
#: The tests of ``--group`` (see :func:`group_tests`).
GROUP_TESTS = {
    "two groups": "Mann-Whitney U, two-sided (scipy.stats.mannwhitneyu), and the two-sample "
                  "Kolmogorov-Smirnov test, two-sided (scipy.stats.ks_2samp)",
    "three or more groups": "Kruskal-Wallis H (scipy.stats.kruskal), and Mann-Whitney U between "
                            "each pair with Holm's correction",
}
RECORD_NAME = "batch_record.json"
_ANGLES = ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")
_GEOMETRY_FIELDS = ("axis_length_um", "lumen_radius_um", "outer_radius_um", "wall_thickness_um",
                    "apical_circumference_um", "basal_circumference_um",
                    "mid_wall_circumference_um", "apical_area_um2", "basal_area_um2",
                    "lumen_volume_um3", "wall_volume_um3", "minimal_width_um", "n_stations",
                    "n_slices", "n_slices_with_tissue", "n_slices_with_lumen", "axis_method",
                    "seed")
_ID_FORBIDDEN = re.compile(r'[/\\:*?"<>|\x00-\x1f]')


# ----------------------------------------------------------------------------- inputs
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
    from .io import slice_files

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


# ----------------------------------------------------------------------------- one stack
@dataclass(frozen=True)
class StackJob:
    """Everything a worker needs to process one stack (small and picklable).

    Attributes
    ----------
    stack_id : str
        Output folder name under ``out_dir``.
    input_path : str
        Stack file or slice folder.
    out_dir : str
        The batch folder; the stack's outputs go to ``out_dir/stack_id/``.
    params : ReconstructionParams
    seed : int
    voxel_size_um : tuple of 3 float or None
        Override of the file's voxel size, um.
    channel : int or None
    spindles_path : str or None
        Spindle CSV; the angles are measured when given.
    spindle_format : str
        Spindle file layout (``'auto'``, ``'poles'``, ``'fiji'``, ``'napari'``).
    spindle_units : str
        ``'um'`` or ``'px'``.
    force : bool
        Redo the stack even when its record matches.
    """

    stack_id: str
    input_path: str
    out_dir: str
    params: ReconstructionParams = field(default_factory=ReconstructionParams)
    seed: int = 0
    voxel_size_um: tuple | None = None
    channel: int | None = None
    spindles_path: str | None = None
    spindle_format: str = "auto"
    spindle_units: str = "um"
    force: bool = False

    @property
    def stack_dir(self) -> Path:
        return Path(self.out_dir) / self.stack_id

    def parameters(self) -> dict:
        """The parameters the resume rule compares (JSON-normalised)."""
        d = {
            "reconstruction": asdict(self.params),
            "seed": int(self.seed),
            "voxel_size_um": None if self.voxel_size_um is None else
            [float(v) for v in self.voxel_size_um],
            "channel": self.channel,
            "spindles": None if self.spindles_path is None else
            {"format": self.spindle_format, "units": self.spindle_units},
        }
        return json.loads(json.dumps(d, default=str))


def _read_record(path: Path) -> dict | None:
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _record_matches(rec: dict | None, stack_dir: Path, key: dict) -> bool:
    if rec is None:
        return False
    if any(rec.get(k) != v for k, v in key.items()):
        return False
    outputs = rec.get("outputs")
    if not isinstance(outputs, dict) or "process/geometry.json" not in outputs:
        return False
    for rel, digest in outputs.items():
        f = stack_dir / rel
        if not f.is_file() or content_sha256(f) != digest:
            return False
    return True


def _write_angles(process_dir: Path, angles_dir: Path, job: StackJob) -> list:
    """``angles.csv`` and ``angles_summary.json`` of one stack, as ``airwayimg angles``
    writes them."""
    from .spindles import write_angles

    run = write_angles(process_dir, job.spindles_path, fmt=job.spindle_format,
                       units=job.spindle_units, output=angles_dir / "angles.csv")
    return [run.files["angles"], run.files["summary"]]


def stack_row(stack_dir) -> dict:
    """The ``batch_summary.csv`` figures of one finished stack folder.

    Parameters
    ----------
    stack_dir : str or Path
        ``DIR/<id>`` with ``process/geometry.json`` and, optionally,
        ``angles/angles_summary.json``.

    Returns
    -------
    dict
        The geometry figures (um, um^2, um^3; :data:`_GEOMETRY_FIELDS`), the voxel size
        (``voxel_size_z_um``...), ``n_spindles`` and per angle ``<angle>_mean_deg``,
        ``_median_deg``, ``_std_deg``, ``_frac_0_30``, ``_frac_30_60``, ``_frac_60_90`` and
        ``_ks_p_value`` (one-sample KS against random orientation); NaN without spindles.
    """
    stack_dir = Path(stack_dir)
    geometry = json.loads((stack_dir / "process" / "geometry.json").read_text(encoding="utf-8"))
    row = {k: geometry.get(k) for k in _GEOMETRY_FIELDS}
    for ax, v in zip("zyx", geometry.get("voxel_size_um", [None] * 3), strict=True):
        row[f"voxel_size_{ax}_um"] = v
    summ_path = stack_dir / "angles" / "angles_summary.json"
    summary = None
    if summ_path.is_file():
        summary = json.loads(summ_path.read_text(encoding="utf-8"))
    row["n_spindles"] = summary["n_spindles"] if summary else 0
    for name in _ANGLES:
        base = name[: -len("_deg")]
        e = summary["angles"][name] if summary else {}
        for k in ("mean_deg", "median_deg", "std_deg", "frac_0_30", "frac_30_60",
                  "frac_60_90"):
            row[f"{base}_{k}"] = e.get(k)
        row[f"{base}_ks_p_value"] = e.get("p_value")
    return {k: (np.nan if v is None else v) for k, v in row.items()}


def run_stack_job(job: StackJob) -> dict:
    """Process one stack (and measure its spindles) into ``out_dir/stack_id/``, or reuse
    the earlier result when the resume rule holds (see the module docstring).

    This is the function the batch maps over the stacks; it runs on a Dask worker.

    Parameters
    ----------
    job : StackJob

    Returns
    -------
    dict
        ``status`` ('done', 'reused' or 'failed'), ``stack_id``, ``elapsed_s``, and either
        ``row`` (:func:`stack_row`) and ``angles_csv`` (path or None), or ``error`` (one
        sentence).  Errors of the input (:class:`~airwayimg.errors.AirwayImgError`, file
        errors) are returned as 'failed'; anything else propagates.
    """
    from .process import process_stack

    t0 = time.perf_counter()
    stack_dir = job.stack_dir
    record_path = stack_dir / RECORD_NAME
    try:
        key = {
            "airwayimg_version": __version__,
            "input_sha256": content_sha256(job.input_path),
            "spindles_sha256": (None if job.spindles_path is None
                                else content_sha256(job.spindles_path)),
            "parameters": job.parameters(),
        }
        angles_csv = stack_dir / "angles" / "angles.csv"
        if not job.force and _record_matches(_read_record(record_path), stack_dir, key):
            status = "reused"
        else:
            with contextlib.suppress(FileNotFoundError):
                record_path.unlink()
            process_dir = stack_dir / "process"
            res = process_stack(job.input_path, out_dir=process_dir,
                                voxel_size_um=job.voxel_size_um, channel=job.channel,
                                params=job.params, seed=job.seed, workers=1,
                                overwrite=True)  # the stack's folder belongs to the batch
            outputs = [Path(f) for v in res.files.values()
                       for f in (v if isinstance(v, list) else [v])]
            if job.spindles_path is not None:
                outputs += _write_angles(process_dir, stack_dir / "angles", job)
            else:  # no spindles this time: an earlier run's angles are not this result
                for f in ("angles.csv", "angles_summary.json"):
                    with contextlib.suppress(FileNotFoundError):
                        (stack_dir / "angles" / f).unlink()
            record = {
                "stack_id": job.stack_id,
                "input": str(job.input_path),
                "spindles": job.spindles_path,
                **key,
                "outputs": {str(f.relative_to(stack_dir).as_posix()): content_sha256(f)
                            for f in outputs},
                "elapsed_s": time.perf_counter() - t0,
            }
            write_json(record, record_path)
            status = "done"
        return {
            "status": status,
            "stack_id": job.stack_id,
            "row": stack_row(stack_dir),
            "angles_csv": str(angles_csv) if job.spindles_path is not None else None,
            "elapsed_s": time.perf_counter() - t0,
        }
    except AirwayImgError as exc:
        return _failed(job, str(exc), t0)
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return _failed(job, f"{where}{exc.strerror or exc}", t0)


def _failed(job: StackJob, error: str, t0: float) -> dict:
    return {"status": "failed", "stack_id": job.stack_id, "error": error,
            "elapsed_s": time.perf_counter() - t0}


# ----------------------------------------------------------------------------- statistics
def _holm(pvalues) -> list:
    """Holm step-down adjusted p-values (same order as given)."""
    p = np.asarray(pvalues, float)
    order = np.argsort(p)
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


def _test_groups(samples: dict) -> list:
    """The tests of :data:`GROUP_TESTS` on ``{group: 1-D array}`` (groups with data only)."""
    from scipy import stats

    names = [g for g, v in samples.items() if len(v) > 0]
    out = []
    if len(names) < 2:
        return out
    if len(names) == 2:
        a, b = (samples[g] for g in names)
        mw = stats.mannwhitneyu(a, b, alternative="two-sided")
        ks = stats.ks_2samp(a, b, alternative="two-sided")
        out.append({"test": "Mann-Whitney U, two-sided", "groups": names,
                    "statistic": float(mw.statistic), "p_value": float(mw.pvalue)})
        out.append({"test": "two-sample Kolmogorov-Smirnov, two-sided", "groups": names,
                    "statistic": float(ks.statistic), "p_value": float(ks.pvalue)})
        return out
    if np.ptp(np.concatenate([samples[g] for g in names])) == 0:
        kw_stat, kw_p = float("nan"), float("nan")  # every value equal: nothing to rank
    else:
        kw = stats.kruskal(*(samples[g] for g in names))
        kw_stat, kw_p = float(kw.statistic), float(kw.pvalue)
    out.append({"test": "Kruskal-Wallis H", "groups": names, "statistic": kw_stat,
                "p_value": kw_p})
    pairs = [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]
    raw = [stats.mannwhitneyu(samples[a], samples[b], alternative="two-sided") for a, b in pairs]
    adj = _holm([r.pvalue for r in raw])
    for (a, b), r, pa in zip(pairs, raw, adj, strict=True):
        out.append({"test": "Mann-Whitney U, two-sided, Holm-adjusted over the pairs",
                    "groups": [a, b], "statistic": float(r.statistic),
                    "p_value": float(pa), "p_value_unadjusted": float(r.pvalue)})
    return out


def group_tests(angles: pd.DataFrame, summary: pd.DataFrame, column: str) -> dict:
    """Compare the spindle angles between the groups of ``column`` (e.g. genotype).

    Two units of observation, because spindles of one lung are not independent of each
    other: ``spindle`` pools every spindle of a group (many values; its p-values overstate
    the evidence when lungs differ among themselves), ``stack`` uses one value per stack,
    its mean angle (the lung is the replicate; few values, so little power).  Rank tests,
    because the angles are bounded (0-90 deg) and far from normal: for two groups the
    Mann-Whitney U test (a shift of one group's angles against the other's) and the
    two-sample Kolmogorov-Smirnov test (any difference of the distributions, e.g. a
    bimodal group with the same median); for three or more the Kruskal-Wallis H test
    (the Mann-Whitney U test generalised) and Mann-Whitney U between each pair, Holm
    adjusted.  The three angles are tested separately (no correction across them).

    Parameters
    ----------
    angles : DataFrame
        ``batch_angles.csv``: one row per spindle with ``id``, ``column`` and the angles.
    summary : DataFrame
        ``batch_summary.csv``: one row per stack with ``id``, ``column`` and
        ``<angle>_mean_deg``.
    column : str

    Returns
    -------
    dict
        ``group_column``, ``groups`` (``n_stacks``, ``n_spindles`` per group),
        ``tests`` (list of ``angle``, ``unit``, ``test``, ``groups``, ``statistic``,
        ``p_value``; ``n`` per group), ``n_stacks_without_group`` and ``note``.

    Raises
    ------
    ParameterError
        ``column`` is missing from the tables.

    Examples
    --------
    >>> import pandas as pd
    >>> a = pd.DataFrame({"id": list("aabb"), "g": ["x", "x", "y", "y"],
    ...                   "angle_to_axis_deg": [5.0, 10.0, 60.0, 80.0],
    ...                   "in_plane_angle_deg": [1.0, 2.0, 3.0, 4.0], "tilt_deg": [1.0] * 4})
    >>> s = pd.DataFrame({"id": ["a", "b"], "g": ["x", "y"], "angle_to_axis_mean_deg": [7.5, 70],
    ...                   "in_plane_angle_mean_deg": [1.5, 3.5], "tilt_mean_deg": [1.0, 1.0]})
    >>> t = group_tests(a, s, "g")
    >>> t["tests"][0]["test"], t["tests"][0]["unit"], t["tests"][0]["p_value"]
    ('Mann-Whitney U, two-sided', 'spindle', 0.333...)
    """
    for name, frame in (("batch_angles", angles), ("batch_summary", summary)):
        if len(frame) and column not in frame.columns:
            raise ParameterError(f"batch: --group {column!r} is not a column of {name}")

    def key(v):
        return str(v)

    summ = summary[summary[column].notna()] if len(summary) else summary
    ang = angles[angles[column].notna()] if len(angles) else angles
    groups = sorted({key(v) for v in summ[column]} if len(summ) else set(), key=natural_sort_key)
    info = {}
    for g in groups:
        ids = set(summ.loc[summ[column].map(key) == g, "id"])
        n_sp = int(ang["id"].isin(ids).sum()) if len(ang) else 0
        info[g] = {"n_stacks": len(ids), "n_spindles": n_sp}
    tests = []
    for name in _ANGLES:
        base = name[: -len("_deg")]
        for unit in ("spindle", "stack"):
            if unit == "spindle":
                src, col = ang, name
            else:
                src, col = summ, f"{base}_mean_deg"
            samples = {}
            for g in groups:
                if not len(src) or col not in src.columns:
                    samples[g] = np.array([])
                    continue
                v = pd.to_numeric(src.loc[src[column].map(key) == g, col], errors="coerce")
                samples[g] = v[np.isfinite(v)].to_numpy(float)
            for t in _test_groups(samples):
                tests.append({"angle": name, "unit": unit, **t,
                              "n": [int(len(samples[g])) for g in t["groups"]]})
    n_without = int(summary[column].isna().sum()) if len(summary) else 0
    return {
        "group_column": column,
        "groups": info,
        "tests_used": GROUP_TESTS,
        "tests": tests,
        "n_stacks_without_group": n_without,
        "note": "unit 'spindle' pools the spindles of a group (not independent within a "
                "lung: p-values are optimistic when lungs differ); unit 'stack' uses each "
                "stack's mean angle. No correction across the three angles.",
    }


def group_tests_frame(tests: dict) -> pd.DataFrame:
    """The ``tests`` of :func:`group_tests` as a table (one row per test), for printing."""
    rows = [{"angle": t["angle"], "unit": t["unit"], "test": t["test"],
             "groups": " vs ".join(t["groups"]), "n": "/".join(map(str, t["n"])),
             "statistic": t["statistic"], "p_value": t["p_value"]}
            for t in tests.get("tests", [])]
    return pd.DataFrame(rows, columns=["angle", "unit", "test", "groups", "n", "statistic",
                                       "p_value"])


# ----------------------------------------------------------------------------- the batch
@dataclass
class BatchResult:
    """What :func:`run_batch` produced.

    Attributes
    ----------
    summary, angles, failures : pandas.DataFrame
        The tables written to ``batch_summary.csv``, ``batch_angles.csv`` and
        ``batch_failures.csv``.
    tests : dict
        ``batch_tests.json`` (``group_column`` None without a group).
    files : dict
        Name -> path of every table written.
    n_done, n_reused, n_failed : int
        Stacks processed now, reused from an earlier run, failed.
    """

    summary: pd.DataFrame
    angles: pd.DataFrame
    failures: pd.DataFrame
    tests: dict
    files: dict
    n_done: int
    n_reused: int
    n_failed: int

    @property
    def ok(self) -> bool:
        """True when no stack failed."""
        return self.n_failed == 0


def _batch_lock(out: Path):
    """Refuse a second run writing into the same folder at the same time (the shared folder
    lock: POSIX flock, released when the process ends, so a killed batch never leaves a
    stale lock)."""
    from ._publish import folder_lock

    return folder_lock(out, command="batch")


def _carry(frame: pd.DataFrame, table: pd.DataFrame, lead: list) -> pd.DataFrame:
    """``table`` with ``lead`` columns of ``frame`` (matched on id) in front; a carried
    column whose name the table already uses is renamed ``manifest_<name>``."""
    keep = frame[lead].copy()
    keep.columns = [c if c == "id" or c not in table.columns else f"manifest_{c}"
                    for c in lead]
    merged = keep.merge(table, on="id", how="right", validate="one_to_many")
    return merged


def run_batch(
    inputs,
    out_dir,
    *,
    params: ReconstructionParams | None = None,
    seed: int = 0,
    voxel_size_um=None,
    channel=None,
    spindle_format: str = "auto",
    spindle_units: str = "um",
    group: str | None = None,
    workers: int = 2,
    scheduler: str | None = None,
    force: bool = False,
    client=None,
    progress=None,
) -> BatchResult:
    """Process many stacks on Dask and write the batch tables (see the module docstring).

    Parameters
    ----------
    inputs : sequence of str or Path
        Stack files, folders, glob patterns and manifest CSVs (:func:`collect_stacks`).
    out_dir : str or Path
        The batch folder ``DIR``.
    params : ReconstructionParams, optional
        Reconstruction parameters of every stack.
    seed : int
        Seed of every random step (each stack's run uses it).
    voxel_size_um : tuple of 3 float, optional
        Voxel size (dz, dy, dx) in um for stacks whose manifest row gives none (overrides
        their metadata).
    channel : int, optional
        Channel of multi-channel stacks whose manifest row gives none.
    spindle_format, spindle_units : str
        Layout and units of the manifest's spindle files (as ``airwayimg angles``).
    group : str, optional
        Manifest column whose groups are compared (:func:`group_tests`).
    workers : int
        Worker processes of the LocalCluster (at most one per stack is started).
    scheduler : str, optional
        Address (or scheduler-file path) of a running Dask scheduler instead.
    force : bool
        Redo every stack, ignoring earlier records.
    client : distributed.Client, optional
        Run on this client (not closed afterwards) instead of a new cluster.
    progress : callable, optional
        ``progress(done, total, item)`` after each stack, ``item`` a short text
        (``"lung1: done (3.2 s)"``).

    Returns
    -------
    BatchResult

    Raises
    ------
    ParameterError
        Bad inputs or manifest, ``group`` not a manifest column, a bad spindle format or
        units, the scheduler unreachable, or another batch writing into ``out_dir``.
    MissingDependencyError
        ``distributed`` (the ``dask`` extra) is not installed.
    """
    from ._dask import dask_client, map_as_completed
    from ._validate import check_choice
    from .spindles import SPINDLE_FORMATS

    import_optional("distributed", extra="dask", needed_for="airwayimg batch")
    params = ReconstructionParams() if params is None else params
    seed = resolve_seed("batch", seed)
    check_choice("batch", "spindle format", spindle_format, SPINDLE_FORMATS)
    check_choice("batch", "spindle units", spindle_units, ("um", "px"))
    if voxel_size_um is not None:
        voxel_size_um = check_voxel_size("batch", voxel_size_um, name="--voxel-size")
    out = Path(out_dir)
    stacks = collect_stacks(inputs, exclude=out)
    manifest_cols = stacks.attrs["manifest_columns"]
    if group is not None and group not in manifest_cols:
        raise ParameterError(
            f"batch: --group {group!r} is not a manifest column"
            + (f" (columns: {', '.join(manifest_cols)})" if manifest_cols else
               " (give a manifest CSV with that column)")
        )
    jobs = []
    for r in stacks.to_dict("records"):
        vox, ch = _given(r["voxel_size_um"]), _given(r["channel_index"])
        jobs.append(StackJob(
            stack_id=r["id"],
            input_path=r["path"],
            out_dir=str(out.resolve()),
            params=params,
            seed=seed,
            voxel_size_um=tuple(vox) if vox is not None else voxel_size_um,
            channel=int(ch) if ch is not None else channel,
            spindles_path=_given(r["spindles_path"]),
            spindle_format=spindle_format,
            spindle_units=spindle_units,
            force=force,
        ))
    n = len(jobs)
    results: list = [None] * n
    t_start = time.perf_counter()
    existed = {d for d in _job_folders(jobs) if d.is_dir()}
    with _batch_lock(out):
        try:
            with dask_client(workers=min(workers, n), scheduler=scheduler,
                             client=client) as c:
                finished = map_as_completed(c, run_stack_job, jobs)
                for done, (i, res, exc) in enumerate(finished, start=1):
                    if exc is not None:
                        res = {"status": "failed", "stack_id": jobs[i].stack_id,
                               "error": _worker_error(exc), "elapsed_s": float("nan")}
                    results[i] = res
                    if progress is not None:
                        progress(done, n, _progress_item(res))
        except BaseException:
            # interrupted: the workers are gone; what they were staging is removed (the
            # stacks they finished keep their complete folders and records)
            _sweep_jobs(jobs, existed)
            raise
        elapsed = time.perf_counter() - t_start
        run_parameters = {
            "reconstruction": asdict(params), "seed": int(seed),
            "voxel_size_um": None if voxel_size_um is None else list(voxel_size_um),
            "channel": channel, "spindle_format": spindle_format,
            "spindle_units": spindle_units, "group": group, "force": bool(force),
        }
        return _write_tables(out, stacks, jobs, results, group=group, elapsed_s=elapsed,
                             cluster=_cluster_name(client, scheduler, min(workers, n)),
                             parameters=run_parameters)


def _job_folders(jobs) -> list:
    """The folders a stack's job writes into, innermost first."""
    return [d for job in jobs
            for d in (job.stack_dir / "process", job.stack_dir / "angles", job.stack_dir)]


def _sweep_jobs(jobs, existed=()) -> None:
    """After an interrupted batch: remove what the workers were staging, and the folders
    of this run that are left empty (none that existed before it)."""
    from ._publish import sweep_stale

    for job in jobs:
        for sub in ("process", "angles"):
            sweep_stale(job.stack_dir / sub)
    for d in _job_folders(jobs):
        if d not in existed:
            with contextlib.suppress(OSError):
                d.rmdir()  # only an empty one


def _cluster_name(client, scheduler, workers) -> str:
    if client is not None:
        return f"given client ({client.scheduler.address})"
    return scheduler if scheduler is not None else f"LocalCluster({workers} processes)"


def _given(value):
    """None for a missing table value (None or NaN), else the value."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return value


def _worker_error(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return ("the worker processing it died (out of memory, or a crash); it was tried "
                "on several workers")
    return f"internal error ({name}: {exc}); please report it"


def _progress_item(res: dict) -> str:
    sid, st = res["stack_id"], res["status"]
    t = res.get("elapsed_s")
    tt = f" ({t:.1f} s)" if isinstance(t, float) and math.isfinite(t) else ""
    if st == "failed":
        return f"{sid}: FAILED: {res['error']}"
    if st == "reused":
        return f"{sid}: unchanged, earlier result reused{tt}"
    return f"{sid}: done{tt}"


def _write_tables(out, stacks, jobs, results, *, group, elapsed_s, cluster, parameters):
    carried = ["path"] + stacks.attrs["manifest_columns"]
    lead = ["id"] + carried
    ok = [r for r in results if r["status"] != "failed"]
    bad = [r for r in results if r["status"] == "failed"]
    summary = pd.DataFrame([{"id": r["stack_id"], "reused": r["status"] == "reused",
                             **r["row"]} for r in ok])
    if summary.empty:
        summary = pd.DataFrame(columns=["id", "reused"])
    summary = _carry(stacks, summary, lead)
    from .spindles import ANGLE_COLUMNS

    parts = []
    for r in ok:
        if r.get("angles_csv"):
            a = pd.read_csv(r["angles_csv"])
            # a spindle file's own column named like a manifest column yields to it
            a = a.rename(columns={c: f"spindles_{c}" for c in a.columns
                                  if c in lead and c not in ANGLE_COLUMNS})
            a.insert(0, "id", r["stack_id"])
            parts.append(a)
    if parts:
        angles = pd.concat(parts, ignore_index=True)
    else:
        angles = pd.DataFrame(columns=["id", *ANGLE_COLUMNS])
    angles = _carry(stacks, angles, lead)
    failures = pd.DataFrame([{"id": r["stack_id"], "error": r["error"]} for r in bad],
                            columns=["id", "error"])
    failures = _carry(stacks, failures, lead)
    order = {sid: i for i, sid in enumerate(stacks["id"])}
    summary, failures = (
        t.sort_values("id", key=lambda s: s.map(order), kind="stable").reset_index(drop=True)
        for t in (summary, failures)
    )
    if group is not None:
        tests = group_tests(angles, summary, group)
    else:
        tests = {"group_column": None, "tests": []}
    run = {
        "airwayimg_version": __version__,
        "out_dir": str(out.resolve()),
        "n_stacks": len(results),
        "n_done": sum(r["status"] == "done" for r in results),
        "n_reused": sum(r["status"] == "reused" for r in results),
        "n_failed": len(bad),
        "elapsed_s": elapsed_s,
        "cluster": cluster,
        "stacks": [{"id": j.stack_id, "path": j.input_path, "spindles": j.spindles_path,
                    "status": r["status"]} for j, r in zip(jobs, results, strict=True)],
        "parameters": json.loads(json.dumps(parameters, default=str)),
        "resume_rule": "a stack is reused when DIR/<id>/batch_record.json records the same "
                       "input SHA-256, spindle-file SHA-256, parameters and airwayimg version, "
                       "and every output it lists still has its recorded SHA-256",
    }
    files = {name: out / name for name in BATCH_FILES}
    with OutputBatch(out, result="batch", command="batch") as b:
        write_csv(summary, b.path(files["batch_summary.csv"]), float_format="%.10g")
        write_csv(angles, b.path(files["batch_angles.csv"]), float_format="%.10g")
        write_csv(failures, b.path(files["batch_failures.csv"]))
        write_json(tests, b.path(files["batch_tests.json"]))
        write_json(run, b.path(files["batch_run.json"]))
    return BatchResult(summary=summary, angles=angles, failures=failures, tests=tests,
                       files=files, n_done=run["n_done"], n_reused=run["n_reused"],
                       n_failed=len(bad))

