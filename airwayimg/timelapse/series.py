"""``airwayimg process`` on a time series: every frame as a single stack, then the series.

Layout of the output folder::

    frames/t0000/   contours.csv, axis.csv, geometry.json, surfaces.vtu (and the --export
                    mesh): what 'airwayimg process' writes for that frame alone, in the
                    frame's own image coordinates
    frames/t0001/   ...
    timeseries.csv  one row per frame (TIMESERIES_COLUMNS)
    kymograph.csv   one row per frame and axis station (KYMOGRAPH_COLUMNS)
    surfaces.pvd    the surfaces of every frame as one ParaView time series (series/
                    surfaces_t0000.vtu ..., drift-corrected: the tissue stays put)
    series.json     input, frames, frame interval and its source, drift and how it was
                    measured, the kymograph's landmark, parameters, files

A frame's ``geometry.json`` differs from a single-stack run on the same pixels only in
``input`` (the series), ``reader`` (the series' reader, with the frame-interval field),
``outputs`` (its own paths) and three added entries: ``frame``, ``time_min`` and
``series`` (``{"input", "n_frames"}``).

Frames run in parallel in worker processes (``concurrent.futures.ProcessPoolExecutor``,
at most ``workers`` frames at a time, each worker reading only its own frame); the
outputs of every frame and of the series are published together or not at all.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import AirwayImgError, ParameterError
from ..io import (
    FRAMES_DIR,
    SERIES_FILE,
    OutputBatch,
    Stack,
    frame_dir,
    open_stack,
    write_bytes,
    write_csv,
    write_json,
    write_mesh,
)
from .measures import (
    TIMESERIES_COLUMNS,
    kymograph_arclength,
    kymograph_columns,
    timeseries_row,
)
from .registration import REGISTRATION, CellTracker, axis_end_types, frame_drift
from .worker import FrameJob, run_frame, start_worker

__all__ = [
    "FRAMES_DIR",
    "SERIES_FILE",
    "NoFrameIntervalWarning",
    "SeriesResult",
    "frame_dir_name",
    "parse_frame_range",
    "process_series",
]

_SERIES_MESH_DIR = "series"
_MMAP_ENV = "MALLOC_MMAP_THRESHOLD_"


def frame_dir_name(frame: int) -> str:
    """``t0003`` for frame 3 (0-based, the frame's index in the input)."""
    return frame_dir(".", frame).name


class NoFrameIntervalWarning(UserWarning):
    """A time series without a frame interval: ``time_min`` is left empty."""


@dataclass
class SeriesResult:
    """What :func:`process_series` produced.

    Attributes
    ----------
    timeseries_columns, kymograph_columns : dict of str -> ndarray
        ``timeseries.csv`` and ``kymograph.csv`` as columns (:attr:`timeseries` and
        :attr:`kymograph` give them as DataFrames).
    drift_um : (T, 3) ndarray
    frames : list of int
        The frames processed (indices in the input).
    frame_interval_min : float or None
    series : dict
        ``series.json``.
    files : dict
        Name -> path of the series files; ``frames`` -> list of frame folders.
    notes : list of str
    """

    timeseries_columns: dict
    kymograph_columns: dict
    drift_um: np.ndarray
    frames: list
    frame_interval_min: float | None
    series: dict
    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    @property
    def timeseries(self):
        """``timeseries.csv`` as a DataFrame."""
        import pandas as pd

        return pd.DataFrame(self.timeseries_columns)

    @property
    def kymograph(self):
        """``kymograph.csv`` as a DataFrame."""
        import pandas as pd

        return pd.DataFrame(self.kymograph_columns)


def _discard_pending(pending) -> None:
    scratch = OutputBatch()
    scratch.adopt(pending)
    scratch.discard()


def parse_frame_range(frames, n_frames: int) -> range:
    """The frames to process: ``'START:STOP'`` (0-based, STOP excluded, either may be
    empty), a ``slice``, a ``(start, stop)`` pair, or None for all.

    Raises
    ------
    ParameterError
        Not a range, outside ``0..n_frames``, or empty.

    Examples
    --------
    >>> list(parse_frame_range("2:5", 10)), list(parse_frame_range(":2", 10))
    ([2, 3, 4], [0, 1])
    """
    what = f"--frames {frames!r}" if isinstance(frames, str) else f"frames={frames!r}"
    if frames is None:
        return range(n_frames)
    if isinstance(frames, str):
        parts = frames.split(":")
        if len(parts) != 2:
            raise ParameterError(
                f"process: {what} must be START:STOP (0-based, STOP excluded, e.g. 0:10)"
            )
        try:
            start, stop = (int(p) if p.strip() else None for p in parts)
        except ValueError:
            raise ParameterError(
                f"process: {what} must be START:STOP with whole numbers (e.g. 0:10)"
            ) from None
    elif isinstance(frames, slice):
        if frames.step not in (None, 1):
            raise ParameterError(f"process: {what} must not have a step")
        start, stop = frames.start, frames.stop
    else:
        try:
            start, stop = frames
        except (TypeError, ValueError):
            raise ParameterError(f"process: {what} must be (start, stop)") from None
    start = 0 if start is None else int(start)
    stop = n_frames if stop is None else int(stop)
    if not 0 <= start < stop <= n_frames:
        raise ParameterError(
            f"process: {what} does not select frames of a series of {n_frames} frames "
            f"(0-based START < STOP <= {n_frames})"
        )
    return range(start, stop)


def _map_frames(jobs, workers: int):
    """Yield each job's outcome in order, at most ``workers`` frames being processed at a
    time; a worker that finishes before the frame the caller waits for starts the next
    frame at once (up to ``workers`` finished frames wait for the caller)."""
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield run_frame(job)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")  # no fork of a threaded parent
    # Workers get glibc's MALLOC_MMAP_THRESHOLD_ = 4 MB (unless it is set already): large
    # arrays then come from and go back to the system, so a worker does not grow frame
    # after frame (measured: +35-60 MB per worker from its second frame on without it,
    # at the same CPU time). The variable is set only while the workers start.
    saved = os.environ.get(_MMAP_ENV)
    os.environ.setdefault(_MMAP_ENV, str(4 << 20))
    from .._interrupt import wait_first

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context,
                               initializer=start_worker)
    todo = iter(jobs)
    running = deque()  # submitted and not yet yielded, in frame order
    stopped = False
    waiting = None  # the frame being waited for
    try:
        def top_up():
            busy = sum(not f.done() for f in running)
            while busy < workers and len(running) - busy < workers:
                job = next(todo, None)
                if job is None:
                    return
                fut = pool.submit(run_frame, job)  # starts a worker while fewer than workers
                fut.frame = job.frame
                running.append(fut)
                busy += 1

        top_up()
        if saved is None:
            os.environ.pop(_MMAP_ENV, None)
        while running:
            fut = waiting = running[0]
            while not fut.done():  # short waits: a signal is answered at once
                wait_first([f for f in running if not f.done()])
                top_up()
            running.popleft()
            try:
                outcome = fut.result()
                waiting = None  # its files are the caller's from here
            except BrokenProcessPool:
                raise AirwayImgError(
                    f"process: a worker process stopped abruptly while processing frame "
                    f"{fut.frame} (killed, out of memory, or crashed: a crash leaves a "
                    "traceback above); try fewer --workers"
                ) from None
            top_up()
            yield outcome
    except BaseException:  # interrupted, a frame failed, or the caller stopped early
        stopped = True
        if waiting is not None and (not running or running[0] is not waiting):
            running.appendleft(waiting)  # its files, should it finish, are dropped too
        raise
    finally:
        if saved is None:
            os.environ.pop(_MMAP_ENV, None)
        for f in running:
            f.cancel()
        if stopped:
            _stop_workers(pool, jobs)
        else:
            pool.shutdown(wait=True, cancel_futures=True)
        for f in running:  # frames that finished after a failure: drop their files
            if f.done() and not f.cancelled() and f.exception() is None:
                _discard_pending(f.result().pending)


def _stop_workers(pool, jobs, grace_s: float = 0.5) -> None:
    """Stop a frame pool's workers now (not after their frames): each is told to stop
    (SIGTERM: it removes what it staged), killed when it has not within ``grace_s``, and
    the staging of any that died without its clean-up is removed here.

    The grace is short: a worker inside a long compiled call (loading or compiling its
    numba kernels as it starts) cannot run its handler before the call returns, and the
    run must answer Ctrl-C within a second; what a killed worker staged is removed by
    the parent all the same."""
    import signal
    import time

    from .._publish import remove_staging_of

    # the pool's worker processes (pid -> Process; the executor has no public accessor
    # before Python 3.14's terminate_workers)
    procs = dict(getattr(pool, "_processes", None) or {})
    for proc in procs.values():
        with contextlib.suppress(OSError, ValueError, AttributeError):
            if proc.is_alive():
                os.kill(proc.pid, signal.SIGTERM)
    pool.shutdown(wait=False, cancel_futures=True)  # idle workers are told to exit
    end = time.monotonic() + grace_s
    for proc in procs.values():
        with contextlib.suppress(OSError, ValueError, AttributeError):
            proc.join(max(0.0, end - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(grace_s)
    pool.shutdown(wait=True, cancel_futures=True)
    targets = set()
    for job in jobs:
        targets.add(job.out_dir)
        if job.qc_dir is not None:
            targets.add(job.qc_dir)
    remove_staging_of(procs, targets)


def _shifted_mesh(mesh, drift_um):
    """``mesh`` with its points moved by ``-drift_um`` (into the tissue frame)."""
    mesh.points = (mesh.points - np.asarray(drift_um, float)[None, :]).astype(mesh.points.dtype)
    return mesh


def _pvd_text(entries) -> str:
    """A ParaView collection: ``entries`` of (time, relative file)."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for time, name in entries:
        lines.append(f'    <DataSet timestep="{time:.10g}" group="" part="0" file="{name}"/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    return "\n".join(lines)


def process_series(
    input_path,
    *,
    out_dir=None,
    export=None,
    voxel_size_um=None,
    channel=None,
    params=None,
    seed: int = 0,
    workers: int = 1,
    frames=None,
    frame_interval_min=None,
    qc_dir=None,
    qc_slices=None,
    stack: Stack | None = None,
    progress=None,
    overwrite: bool = False,
) -> SeriesResult:
    """Reconstruct every frame of a time series and measure the tube over time.

    Parameters
    ----------
    input_path : str or Path
        A (T, Z, Y, X) input :func:`~airwayimg.io.open_stack` reads: ImageJ hyperstack,
        OME-TIFF with T, a folder of per-frame stacks or slice folders, a vendor file.
    out_dir : str or Path, optional
        Default :func:`~airwayimg.process.default_output_dir`.
    export : str or Path, optional
        Mesh file name written into every frame's folder (its extension picks the
        format, as ``process --export``).
    voxel_size_um, channel
        As :func:`~airwayimg.io.open_stack`.
    params : ReconstructionParams or dict, optional
        The same for every frame; a dict holds the keywords of
        :func:`~airwayimg.process.process_params` (then this process never imports the
        reconstruction stages: only the workers do).
    seed : int
        The same for every frame.
    workers : int
        Frames processed at once, each in its own process (and reading only its own
        frame); 1 processes them one after the other here.
    frames : str, slice or (int, int), optional
        ``'START:STOP'`` (0-based, STOP excluded); default every frame.
    frame_interval_min : float, optional
        Overrides the file's frame interval, minutes.
    qc_dir : str or Path, optional
        QC panels of every frame, in ``qc_dir/t0000/`` ...
    qc_slices : list of int, optional
    stack : Stack, optional
        The input already opened with :func:`~airwayimg.io.open_stack` (lazy).
    progress : callable(done, total, item), optional
        Called after each frame.
    overwrite : bool
        Replace a result in ``out_dir`` made from another input (as :func:`process_stack`).

    Returns
    -------
    SeriesResult

    Raises
    ------
    AirwayImgError
        A bad input or parameter, or a frame that cannot be reconstructed (the message
        names the frame); nothing is written then.

    Warns
    -----
    NoFrameIntervalWarning
        No frame interval in the file and none given: ``time_min`` is empty.
    """
    from .._validate import check_choice
    from ..io import MESH_FORMATS
    from ..process import default_output_dir

    params = {} if params is None else params
    if export is not None:
        check_choice("process", "--export extension", Path(export).suffix.lower(), MESH_FORMATS)
        if Path(export).name == "surfaces.vtu":
            raise ParameterError(
                "process: --export surfaces.vtu is every frame's own surfaces.vtu; pick "
                "another name"
            )
    if isinstance(workers, bool) or int(workers) != workers or int(workers) < 1:
        raise ParameterError(f"process: --workers must be an integer >= 1, got {workers!r}")
    if stack is None:
        stack = open_stack(input_path, voxel_size_um=voxel_size_um, channel=channel,
                           frame_interval_min=frame_interval_min)
    src = str(input_path)
    selected = list(parse_frame_range(frames, stack.n_frames))
    interval = stack.frame_interval_min
    interval_source = stack.reader.get("metadata_used", {}).get("frame_interval")
    notes = []
    if interval is None:
        msg = (f"{src} gives no frame interval and none was passed (--frame-interval MIN): "
               "time_min is left empty")
        warnings.warn(msg, NoFrameIntervalWarning, stacklevel=2)
        notes.append(msg)
    out = Path(out_dir) if out_dir is not None else default_output_dir(input_path)
    n_proc = max(1, min(int(workers), len(selected)))
    threads = max(1, int(workers) // n_proc)
    from .._limits import BOX_BYTES_PER_VOXEL, STREAM_BYTES_PER_VOXEL, check_memory

    fz, fy, fx = (int(v) for v in stack.frames.shape[1:])
    # the tissue's box may be the whole frame
    check_memory(n_proc * float(fz) * fy * fx * (STREAM_BYTES_PER_VOXEL + BOX_BYTES_PER_VOXEL),
                 f"{src}: {n_proc} frame(s) of {fz} x {fy} x {fx} voxels at a time",
                 hint="use fewer --workers, crop or bin the series, or free memory")
    from ..io import FrameSequence

    def source(t):
        return stack.frames.lazy(t) if isinstance(stack.frames, FrameSequence) \
            else stack.frames[t]

    jobs = [
        FrameJob(
            source=source(t),
            frame=t,
            time_min=None if interval is None else t * interval,
            voxel_size_um=tuple(stack.voxel_size_um),
            voxel_size_source=stack.voxel_size_source,
            reader=stack.reader,
            metadata={k: v for k, v in stack.metadata.items() if k == "channel"},
            input_path=src,
            out_dir=str(out / FRAMES_DIR / frame_dir_name(t)),
            export_name=None if export is None else Path(export).name,
            qc_dir=None if qc_dir is None else str(Path(qc_dir) / frame_dir_name(t)),
            qc_slices=qc_slices,
            params=params,
            seed=seed,
            threads=threads,
            n_frames=stack.n_frames,
        )
        for t in selected
    ]
    dz, dy, dx = stack.voxel_size_um
    nz, ny, nx = stack.frames.shape[1:]
    box_hi = np.array([(nx - 1) * dx, (ny - 1) * dy, (nz - 1) * dz])
    face_tol = 2.0 * max(dz, dy, dx)

    geometries, axis_frames, axes, ends, drift, how = [], [], [], [], [], []
    cells = np.zeros((len(selected), 3))
    times = [None if interval is None else t * interval for t in selected]
    entries = []  # the .pvd: (time, relative file) of each frame's drift-corrected surfaces
    tracker = CellTracker(stack.voxel_size_um)
    branched = []  # whether each frame's axis is a tree
    # the folder is locked from here (a second run refuses), an earlier result of another
    # input refused, and every frame's files published together at the end, or none
    known = Path(src).exists()
    batch = OutputBatch(out, result="process", inputs=[Path(src)] if known else [],
                        input_id=str(Path(src).resolve()) if known else src,
                        overwrite=overwrite, command="process")
    batch.__enter__()
    try:
        outcomes = _map_frames(jobs, n_proc)
    except BaseException:
        batch.__exit__(*sys.exc_info())
        raise
    try:
        for i, outcome in enumerate(outcomes):
            batch.adopt(outcome.pending)
            if i == 0:
                first_params = outcome.params
            geometries.append(outcome.geometry)
            axis_frames.append(outcome.axis)
            pts = np.column_stack([np.asarray(outcome.axis[c], float)
                                   for c in ("x_um", "y_um", "z_um")])
            axes.append(pts)
            ends.append(axis_end_types(pts, box_hi_um=box_hi, tolerance_um=face_tol))
            notes.extend(f"frame {outcome.frame}: {n}" for n in outcome.notes)
            branch_id = outcome.axis.get("branch_id")
            cells[i] = tracker.add(outcome.volume, pts, branch_id)
            branched.append(branch_id is not None and len(np.unique(branch_id)) > 1)
            gap = max(float(geometries[0].get("outer_radius_um") or 0.0), face_tol)
            d, m = (np.zeros(3), "reference") if i == 0 else frame_drift(
                axes[0], ends[0], pts, ends[-1], cells[i], face_gap_um=gap,
                branched=branched[0] or branched[-1])
            drift.append(d)
            how.append(m)
            # this frame's surfaces in the tissue frame, written while the workers go on
            name = f"{_SERIES_MESH_DIR}/surfaces_{frame_dir_name(outcome.frame)}.vtu"
            # uncompressed, as the frame's own surfaces.vtu (zlib: 0.7 s of the parent's
            # CPU per 512 x 512 frame, against 0.14 s, while the workers need the cores)
            write_mesh(_shifted_mesh(outcome.surfaces, d), out / name,
                       tmp_path=batch.path(out / name), compress=False)
            entries.append((outcome.frame if times[i] is None else times[i], name))
            if progress is not None:
                progress(i + 1, len(selected), f"frame {outcome.frame}")
        drift = np.array(drift)
        rows = [timeseries_row(t, tm, g, ax, d)
                for t, tm, g, ax, d in zip(selected, times, geometries, axis_frames, drift,
                                           strict=True)]
        timeseries = {c: np.array([r[c] for r in rows]) for c in TIMESERIES_COLUMNS}
        s_um, landmark = kymograph_arclength([a - d for a, d in zip(axes, drift, strict=True)],
                                             ends)
        kymograph = kymograph_columns(selected, times, axis_frames, s_um)
        files = {
            "timeseries": out / "timeseries.csv",
            "kymograph": out / "kymograph.csv",
            "surfaces_series": out / "surfaces.pvd",
            "series": out / SERIES_FILE,
        }
        write_csv(timeseries, batch.path(files["timeseries"]), float_format="%.8g")
        write_csv(kymograph, batch.path(files["kymograph"]), float_format="%.8g")
        write_bytes(_pvd_text(entries).encode("utf-8"), batch.path(files["surfaces_series"]))
        frame_dirs = [out / FRAMES_DIR / frame_dir_name(t) for t in selected]
        series = {
            "version": __version__,
            "kind": "time series",
            "input": str(Path(src).resolve()) if Path(src).exists() else src,
            "reader": stack.reader,
            "voxel_size_um": [float(v) for v in stack.voxel_size_um],
            "voxel_size_source": stack.voxel_size_source,
            "channel": stack.metadata.get("channel"),
            "n_frames_in_input": int(stack.n_frames),
            "frames": [int(t) for t in selected],
            "frame_interval_min": interval,
            "frame_interval_source": interval_source if interval is not None else None,
            "time_unit": "min",
            "drift": {
                "definition": "position in frame t minus position in frame 0 (the first "
                "frame processed) of the tissue, x, y, z in um",
                "method": REGISTRATION,
                "per_frame": [
                    {"frame": int(t), "drift_um": [float(v) for v in d], "measured_by": m,
                     "cells_only_um": [float(v) for v in c], "axis_ends": list(e),
                     "cells_tiles": f}
                    for t, d, m, c, e, f in zip(selected, drift, how, cells, ends,
                                                tracker.fields, strict=True)
                ],
                "landmark_um": [float(v) for v in tracker.landmark_um],
            },
            "kymograph_landmark": landmark,
            "seed": int(seed),
            "workers": int(workers),
            "parameters": first_params,
            "frame_dirs": [str(p) for p in frame_dirs],
            "outputs": {k: str(v) for k, v in files.items()},
            "notes": notes,
        }
        write_json(series, batch.path(files["series"]))
    except BaseException:
        outcomes.close()  # stop the workers now, dropping what they wrote
        batch.__exit__(*sys.exc_info())  # removes what was staged, releases the folder
        raise
    batch.__exit__(None, None, None)  # publish every frame's files and the series' together
    files["frames"] = frame_dirs
    return SeriesResult(
        timeseries_columns=timeseries,
        kymograph_columns=kymograph,
        drift_um=drift,
        frames=selected,
        frame_interval_min=interval,
        series=series,
        files=files,
        notes=notes,
    )
