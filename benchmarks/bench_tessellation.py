"""Speed and accuracy of the ellipse-generated Voronoi tessellation.

Run ``python benchmarks/bench_tessellation.py`` (add ``--quick`` to skip the
accuracy part, ``--no-100k`` to skip the largest size).  Prints:

1. wall time per ``tessellate`` call (median of a few runs) for 360, 10,000 and
   100,000 cells, for the default 'curve' method and the 'affine' option, on a
   jittered lattice at the model density (one cell per A0) with 5 % freshly
   divided pairs;
2. per-cell intersection over union of the polygons with the brute-force
   nearest-ellipse map (signed distance to the ellipse curves) for lattice-like,
   compressed, stretched, divided and uniform-random tissues, both methods.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from airwayimg.model.tessellation import tessellate
from airwayimg.testing import tessellation_iou

A, B = 6.9, 4.7
A0 = np.pi * A * B


def hex_lattice(nx, ny, *, jitter=0.0, seed=0):
    ar = A0 * B / A
    dy = np.sqrt(2.0 * ar / np.sqrt(3.0))
    dx = np.sqrt(3.0) / 2.0 * dy
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    c = np.column_stack([((i + 0.5) * dx * A / B).ravel(), ((j + 0.5 * (i % 2)) * dy).ravel()])
    rng = np.random.default_rng(seed)
    c = c + rng.uniform(-1, 1, c.shape) * jitter * min(dx * A / B, dy)
    return c, ny * dy, (0.0, nx * dx * A / B)


def divide(c, xb, frac, seed=7):
    rng = np.random.default_rng(seed)
    real = np.flatnonzero((c[:, 0] > xb[0] + 10) & (c[:, 0] < xb[1] - 10))
    moth = rng.choice(real, int(frac * real.size), replace=False)
    th = rng.uniform(0, np.pi, moth.size)
    off = B / 4 * np.column_stack([np.cos(th), np.sin(th)])
    return np.concatenate([np.delete(c, moth, 0), c[moth] + off, c[moth] - off])


def tissue(n_target, seed=1):
    nx = max(3, int(round(np.sqrt(n_target * 200 / 180 * 0.9))))
    ny = max(3, int(round(n_target / nx)))
    c, h, xb = hex_lattice(nx, ny, jitter=0.3, seed=seed)
    return divide(c, xb, 0.05, seed=seed), h, xb


def time_it(fn, repeat):
    fn()  # warm-up (numba kernels are compiled or loaded from cache on first use)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def speed(sizes):
    try:
        import numba

        threads = numba.get_num_threads()
    except (ImportError, AttributeError):  # pragma: no cover
        threads = "?"
    print(f"cpu count {os.cpu_count()}, numba threads {threads}, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'cells':>8} {'method':>7} {'median ms':>10} {'min ms':>8} {'us/cell':>8}  stats")
    for n in sizes:
        c, h, xb = tissue(n)
        rep = 7 if len(c) < 1000 else (5 if len(c) < 20000 else 2)
        for method in ("curve", "affine"):
            def run(c=c, h=h, xb=xb, method=method):
                return tessellate(c, height_um=h, x_bounds_um=xb, method=method)

            med, best = time_it(run, rep)
            t = tessellate(c, height_um=h, x_bounds_um=xb, method=method)
            st = {k: v for k, v in t.stats.items() if v}
            print(f"{len(c):8d} {method:>7} {med * 1e3:10.1f} {best * 1e3:8.1f} "
                  f"{best / len(c) * 1e6:8.2f}  {st}")


def configs():
    c, h, xb = hex_lattice(8, 10, jitter=0.3, seed=3)
    yield "jittered lattice", c, h, xb
    yield "lattice, no jitter", *hex_lattice(8, 10)
    yield "compressed x0.7", c * [0.7, 1.0], h, (xb[0] * 0.7, xb[1] * 0.7)
    yield "compressed 0.7x0.7", c * 0.7, h * 0.7, (xb[0] * 0.7, xb[1] * 0.7)
    yield "stretched y1.5", c * [1.0, 1.5], h * 1.5, xb
    yield "stretched 1.5x1.5", c * 1.5, h * 1.5, (xb[0] * 1.5, xb[1] * 1.5)
    yield "30% divided pairs", divide(c, xb, 0.3, seed=2), h, xb
    rng = np.random.default_rng(3)
    yield "uniform random", np.column_stack(
        [rng.uniform(1, 89, 80), rng.uniform(0, 90, 80)]), 90.0, (0.0, 90.0)


def accuracy(step):
    print(f"\nIoU per cell vs brute-force signed nearest-ellipse map (grid {step} um)")
    print(f"{'configuration':>20} {'method':>7} {'cells':>5} {'min':>7} {'p5':>7} "
          f"{'median':>7} {'<0.95':>6}  notes")
    for name, c, h, xb in configs():
        for method in ("curve", "affine"):
            t = tessellate(c, height_um=h, x_bounds_um=xb, method=method)
            iou = tessellation_iou(t, step_um=step)
            note = "fell back to affine" if t.stats.get("fallback") else ""
            print(f"{name:>20} {method:>7} {len(c):5d} {iou.min():7.4f} "
                  f"{np.percentile(iou, 5):7.4f} {np.median(iou):7.4f} "
                  f"{np.mean(iou < 0.95):6.3f}  {note}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="speed only")
    ap.add_argument("--no-100k", action="store_true", help="skip 100,000 cells")
    ap.add_argument("--step", type=float, default=0.2, help="IoU grid spacing, um")
    args = ap.parse_args(argv)
    sizes = [360, 10_000] + ([] if args.no_100k else [100_000])
    speed(sizes)
    if not args.quick:
        accuracy(args.step)
    return 0


if __name__ == "__main__":
    sys.exit(main())
