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

    def __init__(self, argv):
        env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "airwayimg", *map(str, argv)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True, env=env)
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
