"""The figures behind the resource limits of ``airwayimg/_limits.py``, measured.

Run: ``python benchmarks/bench_limits.py [--quick]``. It prints

1. the peak resident memory of ``airwayimg process`` (a child process, ``ru_maxrss``) on
   synthetic stacks of two or three sizes, the bytes per voxel of the slope between them and
   the ratio to ``STREAM_BYTES_PER_VOXEL + BOX_BYTES_PER_VOXEL`` (the tissue fills these
   stacks; the estimate must be >= 1x the measure);
2. the same for ``airwayimg synth`` against ``SYNTH_BYTES_PER_VOXEL``;
3. the time of one model step at a few cell counts, extrapolated to ``MODEL_CELLS_MAX``
   (one step must stay near a second: Ctrl-C is answered between steps);
4. how long ``process`` takes to stop after SIGINT in the middle of the stick filter.

Timings and memory are noisy on a shared machine (say so next to any figure).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from airwayimg import _limits

ENV = {**os.environ, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}


def _child_peak(argv) -> tuple[float, float]:
    """(peak RSS in bytes, seconds) of ``python -m airwayimg ARGV`` in a child process."""
    code = (
        "import resource, sys, runpy; sys.argv = ['airwayimg'] + sys.argv[1:]; "
        "from airwayimg.cli import main; rc = main(sys.argv[1:]); "
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); "
        "sys.exit(rc)"
    )
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", code, *map(str, argv)], env=ENV,
                         capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"failed: {argv}\n{res.stderr}")
    kib = float(res.stderr.strip().splitlines()[-1])
    return kib * 1024, time.perf_counter() - t


def _slope(points) -> float:
    (v0, m0), (v1, m1) = points[0], points[-1]
    return (m1 - m0) / (v1 - v0)


def memory(root: Path, quick: bool) -> None:
    shapes = [(24, 256, 256), (48, 512, 512)] if quick else [(24, 256, 256), (48, 512, 512),
                                                            (96, 768, 768)]
    synth_pts, proc_pts = [], []
    for shape in shapes:
        out = root / "x".join(map(str, shape))
        peak, sec = _child_peak(["synth", "--out", out, "--geometry", "banana", "--shape",
                                 *shape, "--quiet"])
        voxels = float(shape[0] * shape[1] * shape[2])
        synth_pts.append((voxels, peak))
        peak_p, sec_p = _child_peak(["process", out / "stack.tif", "--out", out / "p",
                                     "--quiet"])
        proc_pts.append((voxels, peak_p))
        print(f"  {shape}: synth peak {peak / 2**20:.0f} MiB ({sec:.0f} s), process peak "
              f"{peak_p / 2**20:.0f} MiB ({sec_p:.0f} s)")
    for name, pts, est in (("process", proc_pts,
                            _limits.STREAM_BYTES_PER_VOXEL + _limits.BOX_BYTES_PER_VOXEL),
                           ("synth", synth_pts, _limits.SYNTH_BYTES_PER_VOXEL)):
        b = _slope(pts)
        print(f"{name}: {b:.1f} bytes per voxel measured (slope), {est} estimated: "
              f"estimate / measure = {est / b:.2f}")


def model_steps() -> None:
    from airwayimg.model.params import ModelParams
    from airwayimg.model.run import run_model

    pts = []
    for n in (1000, 4000):
        side = (n * 102.0) ** 0.5
        p = ModelParams(length_um=side, height_um=side, n_cells=n, steps=3, seed=0,
                        division_rate=0.0)
        run_model(p, steps=1)  # compile
        t = time.perf_counter()
        run_model(p, steps=3)
        per = (time.perf_counter() - t) / 4  # 3 steps + the final tessellation
        pts.append((n, per))
        print(f"  model, {n} cells: {per * 1e3:.0f} ms per step")
    per_cell = _slope(pts)
    n = _limits.MODEL_CELLS_MAX
    print(f"model: {per_cell * 1e6:.1f} us per cell and step; {n} cells -> "
          f"{pts[-1][1] + per_cell * (n - pts[-1][0]):.2f} s per step")


def interrupt_latency(root: Path) -> None:
    out = root / "lat"
    subprocess.run([sys.executable, "-m", "airwayimg", "synth", "--out", out, "--geometry",
                    "straight", "--shape", "12", "256", "256", "--quiet"], env=ENV, check=True)
    p = subprocess.Popen([sys.executable, "-m", "airwayimg", "process", out / "stack.tif",
                          "--out", out / "p", "--stick-method", "montecarlo", "--n-sticks",
                          "1e9"], env=ENV, stderr=subprocess.PIPE, text=True)
    for line in p.stderr:
        if "process stack.tif:" in line:
            break
    time.sleep(0.5)
    t = time.perf_counter()
    p.send_signal(signal.SIGINT)
    p.wait(60)
    p.stderr.close()
    print(f"SIGINT during the Monte-Carlo stick filter: stopped after "
          f"{time.perf_counter() - t:.2f} s (exit {p.returncode})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two stack sizes only")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} (figures are noisy above ~1.5)")
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        print("memory (peak resident set of a child process):")
        memory(root, args.quick)
        print("model step time:")
        model_steps()
        interrupt_latency(root)


if __name__ == "__main__":
    main()
