"""Batch speed-up: N stacks on a 2-worker Dask LocalCluster vs one after another.

Run as ``python benchmarks/bench_batch.py [--n 8] [--shape 32 256 256] [--workers 2]
[--repeat R]``.
Target (issue 15): >= 1.7x with 8 stacks on 2 workers.

Three timings of the same N synthetic stacks (straight tubes at different angles):

- ``sequential``: ``process_stack`` on each stack in turn in this process (what a script
  looping over the files does), after one untimed warm-up stack;
- ``batch, warm cluster``: :func:`airwayimg.batch.run_batch` on an already running
  LocalCluster whose workers have processed one warm-up stack each (imports and numba
  kernels loaded), i.e. the steady state of a long batch;
- ``batch, end to end``: ``run_batch`` starting and closing its own LocalCluster, as
  ``airwayimg batch --workers 2`` does (cluster start, worker imports included).

The speed-ups are sequential / batch; with ``--repeat R`` the sequential and warm-cluster
runs alternate R times and the fastest of each is used (less sensitive to other jobs). The
machine's load average is printed before and after: other processes on a 2-core machine
take cores from the workers, so the figures are only meaningful when the load is below ~1.5.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path


def cpu_s() -> float:
    """CPU seconds (user + system) this process has used."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def make_stacks(root: Path, n: int, shape) -> list:
    from airwayimg.io import write_stack_tiff
    from airwayimg.synthetic import make_synthetic_stack

    # angles away from the image diagonal (a straight tube at 40-50 deg in a square field is
    # a known reconstruction failure, not what this benchmark measures)
    angles = [10.0, 18.0, 26.0, 34.0, 56.0, 64.0, 72.0, 80.0]
    paths = []
    for i in range(n):
        s = make_synthetic_stack("straight", shape=tuple(shape), voxel_size_um=(2.0, 0.8, 0.8),
                                 angle_deg=angles[i % len(angles)], seed=100 + i)
        p = root / f"lung{i}" / "stack.tif"
        write_stack_tiff(p, s.image, voxel_size_um=s.voxel_size_um)
        paths.append(p)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=8, help="number of stacks (default 8)")
    ap.add_argument("--shape", type=int, nargs=3, default=[32, 256, 256],
                    metavar=("Z", "Y", "X"), help="stack shape (default 32 256 256)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--repeat", type=int, default=1, help="alternate runs, keep the fastest")
    args = ap.parse_args(argv)

    import distributed

    from airwayimg._dask import local_cluster
    from airwayimg.batch import run_batch
    from airwayimg.process import process_stack

    load0 = os.getloadavg()
    root = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        paths = make_stacks(root / "in", args.n + 2, args.shape)
        warm, paths = paths[: 2], paths[2:]

        process_stack(warm[0], out_dir=root / "warm_seq")
        t0 = time.perf_counter()
        with local_cluster(args.workers) as cluster, distributed.Client(cluster) as client:
            t_start = time.perf_counter() - t0
            run_batch(warm, root / "warm_batch", client=client)
            seq_runs, warm_runs, seq_cpu, worker_cpu = [], [], [], []
            for _ in range(max(1, args.repeat)):
                t0, c0 = time.perf_counter(), cpu_s()
                per_stack = []
                for i, p in enumerate(paths):
                    t = time.perf_counter()
                    process_stack(p, out_dir=root / "seq" / f"lung{i}")
                    per_stack.append(time.perf_counter() - t)
                seq_runs.append((time.perf_counter() - t0, per_stack))
                seq_cpu.append(cpu_s() - c0)
                before = client.run(cpu_s)
                t0 = time.perf_counter()
                res = run_batch(paths, root / "batch", client=client, force=True)
                warm_runs.append(time.perf_counter() - t0)
                after = client.run(cpu_s)
                worker_cpu.append(sum(after[w] - before[w] for w in after))
                assert res.ok and res.n_done == len(paths), res.failures
        t_seq, per_stack = min(seq_runs, key=lambda r: r[0])
        t_warm = min(warm_runs)

        t0 = time.perf_counter()
        res2 = run_batch(paths, root / "batch2", workers=args.workers)
        t_e2e = time.perf_counter() - t0
        assert res2.ok and res2.n_done == len(paths)

        same = all(
            (root / "seq" / f"lung{i}" / "contours.csv").read_bytes()
            == (root / "batch" / sid / "process" / "contours.csv").read_bytes()
            for i, sid in enumerate(res.summary["id"])
        )
        load1 = os.getloadavg()
        z, y, x = args.shape
        print(f"bench_batch: {len(paths)} stacks of {z} x {y} x {x} uint8, "
              f"{args.workers} worker processes")
        print(f"  load average before {load0[0]:.2f}, after {load1[0]:.2f} "
              f"(on {os.cpu_count()} cores; figures are noisy above ~1.5)")
        if args.repeat > 1:
            print(f"  fastest of {args.repeat} alternating runs; sequential "
                  f"{', '.join(f'{r[0]:.1f}' for r in seq_runs)} s, warm batch "
                  f"{', '.join(f'{t:.1f}' for t in warm_runs)} s")
        print(f"  sequential process_stack:   {t_seq:7.2f} s  "
              f"({t_seq / len(paths):.2f} s per stack, min {min(per_stack):.2f}, "
              f"max {max(per_stack):.2f})")
        print(f"  batch, warm cluster:        {t_warm:7.2f} s  speed-up {t_seq / t_warm:.2f}x "
              "(target >= 1.7x)")
        print(f"  batch, end to end:          {t_e2e:7.2f} s  speed-up {t_seq / t_e2e:.2f}x "
              f"(cluster start alone {t_start:.2f} s)")
        print(f"  CPU per stack (load-independent): sequential {min(seq_cpu) / len(paths):.2f} s, "
              f"batch workers {min(worker_cpu) / len(paths):.2f} s")
        print(f"  contours.csv identical to the sequential run: {same}")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
