"""The Dask layer shared by ``batch`` and ``model-sweep``: a client, and a map whose
results arrive as they finish.

The library functions stay plain functions of one input (one stack, one model run);
this module only maps them over many inputs with ``Client.map`` and
``distributed.as_completed``, on a ``LocalCluster`` of worker processes or on an
existing scheduler (``tcp://host:8786``, e.g. one started by dask-jobqueue's
``SLURMCluster``).  Workers return small results (dicts of numbers and paths), never
arrays.  ``distributed`` is the optional extra ``airwayimg[dask]``.
"""

from __future__ import annotations

import contextlib
import logging

from ._optional import import_optional
from .errors import ParameterError

__all__ = ["dask_client", "local_cluster", "map_as_completed", "exit_after_interrupt"]


def local_cluster(workers: int, *, command: str = "batch"):
    """A ``distributed.LocalCluster`` of ``workers`` single-threaded worker processes.

    No dashboard (``dashboard_address=None``); the scheduler's remaining HTTP endpoint
    (health, metrics) listens on a free local port instead of its default 8787, so two
    clusters on one machine (two batches, parallel test runs) neither clash nor warn.
    Logs below CRITICAL are silenced: failures are recorded by the caller.  The workers
    keep Dask's one thread for OpenMP/BLAS but not its ``MALLOC_TRIM_THRESHOLD_=65536``:
    that setting returns freed memory to the system at once, and for a reconstruction,
    which allocates and frees large temporaries all the time, it costs about 20-40 % more
    CPU (10x the page faults; measured on 32 x 256 x 256 stacks).  Set the variable in the
    environment to get it back.

    Parameters
    ----------
    workers : int
        Number of worker processes (>= 1).
    command : str
        Name used in error messages.

    Returns
    -------
    distributed.LocalCluster
        Use it as a context manager so that it is closed.
    """
    distributed = import_optional("distributed", extra="dask", needed_for=f"airwayimg {command}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ParameterError(f"{command}: --workers must be an integer >= 1, got {workers!r}")
    import os

    import dask

    key = "distributed.nanny.pre-spawn-environ"
    # the nannies run in this process and set their workers' variables in os.environ
    # before spawning them; put ours back afterwards
    saved = {k: os.environ.get(k) for k in [*dask.config.get(key), "PYTHONHASHSEED"]}
    try:
        with dask.config.set({f"{key}.MALLOC_TRIM_THRESHOLD_": None}):
            return distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.CRITICAL,
            )
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def dask_client(*, workers: int = 2, scheduler: str | None = None, client=None,
                command: str = "batch"):
    """A ``distributed.Client`` on a new LocalCluster, or on ``scheduler``; closed on exit.

    Parameters
    ----------
    workers : int
        Worker processes of the LocalCluster (one thread each); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) or the path of its
        scheduler file (``.json``); its workers must see the same files as this process.
    client : distributed.Client, optional
        Use this client as it is (it is not closed); ``workers`` and ``scheduler`` are
        then ignored.
    command : str
        Name used in error messages.

    Yields
    ------
    distributed.Client

    Raises
    ------
    MissingDependencyError
        ``distributed`` is not installed.
    ParameterError
        ``workers`` < 1, or the scheduler cannot be reached.
    """
    distributed = import_optional("distributed", extra="dask", needed_for=f"airwayimg {command}")
    if client is not None:
        yield client
        return
    if scheduler is not None:
        kw = {"scheduler_file": scheduler} if str(scheduler).endswith(".json") else {
            "address": scheduler}
        try:
            client = distributed.Client(timeout="20s", **kw)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ParameterError(
                f"{command}: cannot connect to the Dask scheduler {scheduler} ({exc})"
            ) from None
        with client:
            yield client
        return
    cluster = local_cluster(workers, command=command)
    try:
        c = distributed.Client(cluster)
    except BaseException:
        cluster.close()
        raise
    try:
        yield c
    except KeyboardInterrupt:
        # Ctrl-C or a signal: the workers are ours, so they are killed and reaped at once
        # (the caller then removes what they were staging); a graceful close would wait
        # 4-10 s for workers inside a long task.  The client and the cluster are left to
        # the process's exit (exit_after_interrupt), which is what comes next.
        _kill_workers(cluster)
        _ABANDONED.append((c, cluster))
        raise
    except BaseException:
        c.close()
        cluster.close()
        raise
    c.close()
    cluster.close()


#: Seconds without a new worker process before the killing stops, and at most in all.
_SETTLE_S, _KILL_WITHIN_S = 0.15, 3.0

#: (client, cluster) pairs whose workers were killed by an interrupt; not closed.
_ABANDONED: list = []


def _kill_workers(cluster) -> None:
    """Kill a LocalCluster's worker processes and wait until they are gone.

    The nannies are stopped from restarting them; the workers are this process's
    ``multiprocessing`` children (the nannies spawn them), and a LocalCluster is the only
    thing that starts such children here.
    """
    import multiprocessing
    import time

    from distributed.core import Status

    # a nanny whose worker dies restarts it unless the nanny is no longer running; marking
    # it failed stops that (and nothing else runs on it: this process exits next)
    for nanny in list(getattr(cluster, "workers", {}).values()):
        with contextlib.suppress(Exception):
            nanny.status = Status.failed
    # a nanny may be spawning its worker right now (a worker still starting when the
    # interrupt came): that child joins active_children() only when its spawn returns, and
    # if this process exits first it prints an EOFError traceback; so kill until no child
    # has appeared for _SETTLE_S
    deadline = time.monotonic() + _KILL_WITHIN_S
    quiet_since = None
    while time.monotonic() < deadline:
        children = multiprocessing.active_children()
        if children:
            quiet_since = None
            for child in children:
                with contextlib.suppress(Exception):
                    child.kill()
            for child in children:
                with contextlib.suppress(Exception):
                    child.join(2.0)
            continue
        now = time.monotonic()
        if quiet_since is None:
            quiet_since = now
        elif now - quiet_since >= _SETTLE_S:
            break
        time.sleep(0.02)


def exit_after_interrupt(status: int) -> None:
    """End the process now when an interrupted ``batch`` or ``model-sweep`` killed its
    LocalCluster's workers; return otherwise.

    Every clean-up of the run has already happened as the interrupt travelled up (staging
    removed, locks released); what remains is the cluster's own graceful teardown, which
    waits 5-10 s on the workers it can no longer reach.  This runs ``multiprocessing``'s
    exit hook (it releases the semaphores of the nannies' queues, so its resource tracker
    has nothing to warn about), flushes the standard streams and leaves with ``status``.
    Only the command line calls it, as the last thing before exiting.
    """
    if not _ABANDONED:
        return
    import multiprocessing.util
    import os
    import sys

    with contextlib.suppress(Exception):
        multiprocessing.util._exit_function()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(int(status))


def map_as_completed(client, func, items):
    """Run ``func(item)`` for every item on the cluster; yield results as they finish.

    Parameters
    ----------
    client : distributed.Client
    func : callable
        A module-level function (workers import it by name).
    items : sequence
        One argument per task (small, picklable).

    Yields
    ------
    index : int
        Position of the item in ``items``.
    result : object or None
        ``func(item)``, or None when it raised.
    error : BaseException or None
        The exception ``func`` raised (or the worker's death, ``KilledWorker``).

    Notes
    -----
    Tasks are impure (``pure=False``): each call runs, even for equal items.  Futures not
    yet finished when the consumer stops (an exception, Ctrl-C) are cancelled.
    """
    distributed = import_optional("distributed", extra="dask", needed_for="airwayimg")
    futures = client.map(func, list(items), pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    try:
        for fut in distributed.as_completed(futures):
            i = index[fut.key]
            if fut.status == "error":
                yield i, None, fut.exception()
            else:
                yield i, fut.result(), None
            fut.release()
    finally:
        client.cancel(futures)
