"""Signals sent to a real ``airwayimg process`` at several moments: the run stops at once,
leaves no temporary file and no empty folder, and an earlier result in the folder stays
intact (or, when the signal comes too late, the new result is complete). A run killed
with SIGKILL leaves its lock and staging behind, which the next run clears; a second run
into a folder in use refuses.
"""

from __future__ import annotations

import contextlib
import io as _io
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from airwayimg.cli import main

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

SLOW = ["--stick-method", "montecarlo", "--n-sticks", "1e9"]  # ~1-2 s per 128 x 128 slice


def _snapshot(folder) -> dict:
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else b"dir")
            for p in sorted(folder.rglob("*"))}


def _leftovers(folder) -> list:
    return [p.name for p in Path(folder).rglob("*")
            if ".tmp" in p.name or "staging" in p.name or p.name.endswith(".lock")]


class Run:
    """``python -m airwayimg ARGV`` with its stderr lines collected as they come."""

    def __init__(self, argv, *, new_session: bool = False):
        env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "airwayimg", *map(str, argv)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, env=env, start_new_session=new_session)
        self.lines: queue.Queue = queue.Queue()
        self.err: list = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        with self.proc.stderr:
            for line in self.proc.stderr:
                self.err.append(line)
                self.lines.put(line)

    def wait_for(self, text: str, timeout: float = 120.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                if text in self.lines.get(timeout=0.2):
                    return True
            except queue.Empty:
                if self.proc.poll() is not None:
                    return False
        return False

    def stop(self, signum, timeout: float = 60.0) -> float:
        """Send ``signum``; seconds until the process is gone."""
        t = time.monotonic()
        self.proc.send_signal(signum)
        self.proc.wait(timeout)
        seconds = time.monotonic() - t
        self._reader.join(timeout)
        return seconds


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("signals")
    with contextlib.redirect_stdout(_io.StringIO()):
        assert main(["synth", "--out", str(root / "s"), "--geometry", "straight", "--shape",
                     "12", "128", "128", "--quiet"]) == 0
        earlier = root / "earlier"
        assert main(["process", str(root / "s" / "stack.tif"), "--out", str(earlier),
                     "--export", str(earlier / "mesh.vtu"), "--qc", str(earlier / "qc"),
                     "--quiet"]) == 0
    return {"S": root / "s" / "stack.tif", "earlier": earlier}


def _with_earlier(stack, tmp_path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(stack["earlier"], out)
    return out


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_the_slices_stops_at_once_and_keeps_the_earlier_result(
        stack, tmp_path, signum):
    out = _with_earlier(stack, tmp_path)
    before = _snapshot(out)
    run = Run(["process", stack["S"], "--out", out, "--export", out / "mesh.vtu", "--qc",
               out / "qc", *SLOW])
    assert run.wait_for("process stack.tif: "), "".join(run.err)  # slices under way
    seconds = run.stop(signum)
    assert run.proc.returncode == 128 + signum, "".join(run.err)
    assert f"interrupted ({signal.Signals(signum).name})" in run.err[-1]
    assert not any("Traceback" in ln for ln in run.err)
    # answered within a second on an idle machine (a generous bound for a busy one)
    assert seconds < 5, seconds
    assert _snapshot(out) == before
    assert not _leftovers(out)


@pytest.mark.parametrize("moment", ["starting", "after the slices"])
def test_sigterm_at_other_moments_never_leaves_a_mixed_folder(stack, tmp_path, moment):
    out = _with_earlier(stack, tmp_path)
    before = _snapshot(out)
    run = Run(["process", stack["S"], "--out", out, "--export", out / "mesh.vtu", "--qc",
               out / "qc", "--axis-spacing", "3"])
    if moment == "starting":
        time.sleep(0.5)
    else:
        run.wait_for("(100%)")
    run.stop(signal.SIGTERM)
    # -15: killed while Python was still importing, before the command started (nothing
    # touched yet); 143: stopped by the command; 0: the signal came after the publication
    assert run.proc.returncode in (-signal.SIGTERM, 0, 143), "".join(run.err)
    after = _snapshot(out)
    if run.proc.returncode != 0:
        assert after == before
    else:  # too late: the new result, complete
        assert after != before and b'"spacing_um": 3.0' in after["geometry.json"]
    assert not _leftovers(out)


def test_a_killed_run_is_cleared_by_the_next_and_refuses_a_second_meanwhile(stack, tmp_path):
    out = tmp_path / "out"
    run = Run(["process", stack["S"], "--out", out, "--qc", out / "qc", *SLOW])
    assert run.wait_for("process stack.tif: "), "".join(run.err)
    err = _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(_io.StringIO()):
        rc = main(["process", str(stack["S"]), "--out", str(out), "--quiet"])
    assert rc == 2
    assert "in use by another airwayimg run (process, pid" in err.getvalue()
    run.stop(signal.SIGKILL)
    assert (out / ".airwayimg.lock").exists()  # a crash cannot clean up ...
    with contextlib.redirect_stdout(_io.StringIO()):
        assert main(["process", str(stack["S"]), "--out", str(out), "--quiet"]) == 0
    assert not _leftovers(out)  # ... the next run does
    assert (out / "geometry.json").is_file()


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    """A 3-frame series and an earlier result of it."""
    root = tmp_path_factory.mktemp("series_signals")
    with contextlib.redirect_stdout(_io.StringIO()):
        assert main(["synth", "--out", str(root / "t"), "--geometry", "straight", "--shape",
                     "12", "128", "128", "--frames", "3", "--quiet"]) == 0
        earlier = root / "earlier"
        assert main(["process", str(root / "t" / "stack.tif"), "--out", str(earlier),
                     "--qc", str(earlier / "qc"), "--quiet"]) == 0
    return {"S": root / "t" / "stack.tif", "earlier": earlier}


@pytest.mark.parametrize("how", ["SIGTERM to the run", "Ctrl-C to the process group"])
def test_time_lapse_with_worker_processes_stops_at_once(series, tmp_path, how):
    """The frames' worker processes are stopped with the run, not waited for; what they
    staged goes with them and the earlier series result stays as it was."""
    out = _with_earlier(series, tmp_path)
    before = _snapshot(out)
    run = Run(["process", series["S"], "--out", out, "--qc", out / "qc", "--workers", "2",
               "--overwrite", *SLOW], new_session=True)
    workers = _wait_for_workers(run.proc.pid, 2)
    for pid in workers:  # imported (~3 s of CPU) and inside their frame's slices
        _wait_for_cpu(pid, seconds=5.0)
    if how.startswith("Ctrl-C"):
        t = time.monotonic()
        os.killpg(run.proc.pid, signal.SIGINT)
        run.proc.wait(60)
        seconds, signum = time.monotonic() - t, signal.SIGINT
    else:
        seconds, signum = run.stop(signal.SIGTERM), signal.SIGTERM
    assert run.proc.returncode == 128 + signum, "".join(run.err)
    assert not any("Traceback" in ln for ln in run.err), "".join(run.err)
    # a frame takes minutes at these settings: waiting for the frames would show here
    assert seconds < 8, seconds
    assert _snapshot(out) == before
    assert not _leftovers(out)
    for pid in workers:  # no worker left running
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
        assert not Path(f"/proc/{pid}").exists() or \
            Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


def _wait_for_workers(parent: int, n: int, timeout: float = 120.0) -> list:
    """The pids of ``n`` worker processes of ``parent`` once they are running a frame."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        kids = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            with contextlib.suppress(OSError, IndexError):
                fields = stat.read_text().rsplit(")", 1)[1].split()
                cmd = (stat.parent / "cmdline").read_bytes()
                if int(fields[1]) == parent and b"spawn_main" in cmd:
                    kids.append(int(stat.parent.name))
        if len(kids) >= n:
            return kids
        time.sleep(0.2)
    raise AssertionError(f"no {n} worker processes of {parent} within {timeout} s")


def _wait_for_cpu(pid: int, seconds: float, timeout: float = 180.0) -> None:
    """Until process ``pid`` has used ``seconds`` of CPU time (or it is gone)."""
    tick = os.sysconf("SC_CLK_TCK")
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return
        if (int(fields[11]) + int(fields[12])) / tick >= seconds:
            return
        time.sleep(0.2)
    raise AssertionError(f"process {pid} used under {seconds} s of CPU in {timeout} s")


class _SignalledInAFinaliser:
    """Runs the signal handler inside ``__del__``, where Python swallows its exception
    ("Exception ignored"), as happens when a signal lands in a weakref callback."""

    def __del__(self):
        from airwayimg import _interrupt

        _interrupt._handler(signal.SIGTERM, None)


def test_a_signal_swallowed_in_a_finaliser_still_stops_the_run_with_its_number(
        tmp_path, monkeypatch):
    from airwayimg._interrupt import check_cancelled, handle_signals, thread_pool
    from airwayimg.errors import Interrupted
    from airwayimg.io import atomic_path

    dest = tmp_path / "result.csv"
    with handle_signals():
        swallowed = []
        monkeypatch.setattr(sys, "unraisablehook", swallowed.append)
        obj = _SignalledInAFinaliser()
        del obj  # the handler's Interrupted goes to sys.unraisablehook, not to the run
        assert [type(u.exc_value) for u in swallowed] == [Interrupted]
        with pytest.raises(Interrupted) as stopped:
            check_cancelled()
        assert stopped.value.signum == signal.SIGTERM  # exit 143, not 130
        # nothing is published after the stop, and the temporary is removed
        with pytest.raises(Interrupted), atomic_path(dest) as tmp:
            tmp.write_text("x")
        assert not dest.exists() and not list(tmp_path.iterdir())
        # a main thread waiting on a worker notices it too
        with pytest.raises(Interrupted), thread_pool(1) as pool:
            pool.submit(time.sleep, 0.05).result()
            list(pool.map(abs, [-1]))
    check_cancelled()  # leaving handle_signals clears the stop


def test_an_interrupted_batch_stops_at_once_and_keeps_only_complete_stacks(stack, tmp_path):
    pytest.importorskip("distributed", reason="batch runs on dask.distributed")
    inputs = []
    for i in range(4):
        d = tmp_path / "in" / f"lung{i}"
        d.mkdir(parents=True)
        shutil.copy(stack["S"], d / "stack.tif")
        inputs.append(d / "stack.tif")
    out = tmp_path / "batch"
    run = Run(["batch", *inputs, "--out", out, "--workers", "2"])
    assert run.wait_for("batch: 1/4"), "".join(run.err)
    seconds = run.stop(signal.SIGINT)
    assert run.proc.returncode == 130, "".join(run.err)
    assert "interrupted (SIGINT)" in run.err[-1], "".join(run.err)
    # the workers are killed, not waited for (a graceful Dask close took 4-6 s)
    assert seconds < 3, seconds
    assert not _leftovers(out)
    for d in out.iterdir():  # a stack's folder is there only with its complete result
        assert (d / "batch_record.json").is_file() and (d / "process" / "geometry.json").is_file()
    assert not [d for d in out.rglob("*") if d.is_dir() and not any(d.iterdir())]
