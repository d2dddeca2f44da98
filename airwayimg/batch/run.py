"""Running a batch on Dask and writing its tables."""

from __future__ import annotations

import contextlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import pandas as pd

from .. import __version__
from .._limits import check_voxel_size
from .._optional import import_optional
from .._validate import resolve_seed
from ..errors import ParameterError
from ..io import OutputBatch, write_csv, write_json
from ..reconstruct.pipeline import ReconstructionParams
from .compare import group_tests
from .inputs import collect_stacks
from .job import StackJob, run_stack_job
from .layout import BATCH_FILES

__all__ = ["BatchResult", "run_batch"]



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
    from .._publish import folder_lock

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
    from .._dask import dask_client, map_as_completed
    from .._validate import check_choice
    from ..spindles import SPINDLE_FORMATS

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
    from .._publish import sweep_stale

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
    from ..spindles import ANGLE_COLUMNS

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

