"""Speed of the tissue model: time per step with 360, 10,000 and 100,000 cells.

Run as ``python benchmarks/bench_model.py [--curve] [--no-100k]``.  A step is what
:func:`airwayimg.model.run.run_model` does per time step: tessellate, shape descriptors
of every polygon (the time-series row and the division rule), forces + Euler move +
H update, divisions.  Targets (issue 6): 360 cells <= 20 ms a step, 10,000 cells <=
0.5 s a step.  Also prints the stability estimate dt_max.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from airwayimg.model.division import divide_cells, draw_division_count
from airwayimg.model.generation import initial_tissue
from airwayimg.model.geometry import shape_descriptors_batch
from airwayimg.model.params import ModelParams
from airwayimg.model.run import _division_rng
from airwayimg.model.solver import advance, stability_limit, tessellate_tissue


def params_for(n: int, base: ModelParams) -> ModelParams:
    """Tissue of n cells with the default aspect 200 x 180 and area A0 per cell."""
    area = n * base.A0_um2
    length = math.sqrt(area * 200.0 / 180.0)
    return replace(base, n_cells=n, length_um=length, height_um=area / length)


def time_steps(params: ModelParams, steps: int) -> dict:
    t = initial_tissue(params)
    rng = _division_rng(params.seed)
    parts = {"tessellate": 0.0, "shapes": 0.0, "forces+move": 0.0, "divide": 0.0}
    tessellate_tissue(t, params)  # warm-up (numba / caches)
    t_all = time.perf_counter()
    for step in range(steps):
        t0 = time.perf_counter()
        tess = tessellate_tissue(t, params)
        t1 = time.perf_counter()
        q, ax = shape_descriptors_batch(tess.polygons)
        t2 = time.perf_counter()
        real = np.flatnonzero(~t.is_ghost)
        k = draw_division_count(params.division_rate, real.size, rng)
        mothers = rng.choice(real, size=k, replace=False) if k else real[:0]
        moved, _ = advance(t, tess, params)
        t3 = time.perf_counter()
        t, _ = divide_cells(moved, mothers, q[mothers], ax[mothers], params, rng, step=step)
        t4 = time.perf_counter()
        parts["tessellate"] += t1 - t0
        parts["shapes"] += t2 - t1
        parts["forces+move"] += t3 - t2
        parts["divide"] += t4 - t3
    total = (time.perf_counter() - t_all) / steps
    return {"n": t.n, "per_step_s": total, **{k: v / steps for k, v in parts.items()}}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--curve", action="store_true", help="also time tessellation='curve'")
    ap.add_argument("--no-100k", action="store_true", help="skip the 100,000-cell tissue")
    args = ap.parse_args()
    base = ModelParams()
    print(f"stability: dt = {base.dt}, estimated dt_max = {stability_limit(base):.3f} "
          f"(k = {base.stiffness_k}, C = {base.jamming_C}, mu = {base.mobility_mu})")
    methods = ["affine"] + (["curve"] if args.curve else [])
    sizes = [(360, 100), (10_000, 5)] + ([] if args.no_100k else [(100_000, 2)])
    rows = []
    for method in methods:
        for n, steps in sizes:
            p = replace(params_for(n, base), tessellation=method)
            r = time_steps(p, steps)
            rows.append((method, n, r))
            print(f"{method:>6} {n:>7} cells ({r['n']} with ghosts), {steps:>3} steps: "
                  f"{1e3 * r['per_step_s']:9.1f} ms/step  [tessellate "
                  f"{1e3 * r['tessellate']:.1f}, shapes {1e3 * r['shapes']:.1f}, forces+move "
                  f"{1e3 * r['forces+move']:.1f}, divide {1e3 * r['divide']:.1f} ms]", flush=True)
    for method in methods:
        rr = [(n, r["per_step_s"]) for m, n, r in rows if m == method]
        for (n0, s0), (n1, s1) in zip(rr, rr[1:], strict=False):
            print(f"{method}: {n0} -> {n1} cells: cost x{s1 / s0:.1f} for x{n1 / n0:.0f} cells "
                  f"(exponent {math.log(s1 / s0) / math.log(n1 / n0):.2f})")


if __name__ == "__main__":
    main()
