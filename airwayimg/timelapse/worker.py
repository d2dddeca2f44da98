"""What a worker process runs for one frame of a time series (``process_series``).

Kept apart from :mod:`.series` so that a worker imports only what a frame needs (not the
tables of the series: no pandas), and the job and its outcome stay small to pickle.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import AirwayImgError
from ..io import OutputBatch, Stack
from .registration import registration_volume

__all__ = ["FrameJob", "FrameOutcome", "run_frame", "start_worker"]

_in_worker = False  # this process is a worker of a frame pool (start_worker ran)


@dataclass
class FrameJob:
    """Everything a worker needs for one frame (small and picklable)."""

    source: object  # LazyFrame or a lazy Dask array of the frame
    frame: int
    time_min: float | None
    voxel_size_um: tuple
    voxel_size_source: str | None
    reader: dict
    metadata: dict
    input_path: str
    out_dir: str
    export_name: str | None
    qc_dir: str | None
    qc_slices: list | None
    params: object
    seed: int
    threads: int
    n_frames: int


@dataclass
class FrameOutcome:
    params: dict
    frame: int
    geometry: dict
    axis: dict  # axis.csv's columns (no pandas)
    volume: np.ndarray
    pending: list
    surfaces: object  # the meshio.Mesh of the frame's surfaces.vtu
    notes: list


def start_worker() -> None:
    """Set up a worker process (the pool's initializer).

    A worker that crashes (a fault in compiled code) writes the Python traceback of every
    thread to stderr before it dies, so the parent's "stopped abruptly" is not all there
    is to go on. Ctrl-C reaches the whole process group: a worker ignores SIGINT and is
    stopped by its parent (SIGTERM). While it processes a frame, SIGTERM (and SIGINT)
    stop the frame and remove what it staged (:func:`~airwayimg._interrupt.handle_signals`);
    between frames the default SIGTERM ends it at once, with nothing staged.
    """
    import faulthandler
    import signal
    import sys

    global _in_worker
    _in_worker = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not faulthandler.is_enabled() and sys.stderr is not None:
        faulthandler.enable(file=sys.stderr)


def _release_memory() -> None:
    """Give the freed heap back to the system (glibc ``malloc_trim``), so a worker that
    has processed a frame starts the next one as small as a fresh process would."""
    import contextlib
    import ctypes

    # (not ctypes.util.find_library: it forks ldconfig, a copy of this process); not
    # glibc: nothing to do
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def run_frame(job: FrameJob) -> FrameOutcome:
    """Process one frame into a detached batch (module level: worker processes import it)."""
    if not _in_worker:  # the caller's process: its own signal handling applies
        return _run_frame(job)
    from .._interrupt import handle_signals

    with handle_signals():
        return _run_frame(job)


def _run_frame(job: FrameJob) -> FrameOutcome:
    from ..process import process_params, process_stack

    params = process_params(**job.params) if isinstance(job.params, dict) else job.params
    data = np.asarray(job.source)
    stack = Stack(
        data=data,
        voxel_size_um=tuple(job.voxel_size_um),
        source=job.input_path,
        voxel_size_source=job.voxel_size_source,
        metadata=dict(job.metadata),
        reader=dict(job.reader),
    )
    batch = OutputBatch()
    out = Path(job.out_dir)
    try:
        res = process_stack(
            stack,
            out_dir=out,
            export=None if job.export_name is None else out / job.export_name,
            params=params,
            seed=job.seed,
            workers=job.threads,
            qc_dir=job.qc_dir,
            qc_slices=job.qc_slices,
            batch=batch,
            extra_geometry={
                "frame": job.frame,
                "time_min": job.time_min,
                "series": {"input": job.input_path, "n_frames": job.n_frames},
            },
        )
        rec = res.reconstruction
        volume = registration_volume(data, rec.tissue, voxel_size_um=job.voxel_size_um)
        axis = rec.axis.to_columns()
    except AirwayImgError as exc:
        batch.discard()
        msg = str(exc)
        prefix = f"{job.input_path}: "
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
        raise type(exc)(f"{job.input_path}, frame {job.frame}: {msg}") from None
    except BaseException:
        batch.discard()
        raise
    del rec, data
    pending = batch.detach()
    result = FrameOutcome(
        params=params.to_dict(),
        frame=job.frame,
        geometry=res.geometry,
        axis=axis,
        volume=volume,
        pending=pending,
        surfaces=res.surfaces,
        notes=list(res.notes),
    )
    del res
    _release_memory()
    return result
