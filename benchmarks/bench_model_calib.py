"""Oriented vs random division on the default tissue with the default division rate.

Runs :func:`airwayimg.model.run.compare_modes` (same tissue, seed and division events in
both modes) on the default 200 x 180 um, 360-cell tissue with ``division_rate = 0.1``
and prints, per seed, the tube elongation ``L/H final / initial`` of each mode and the
margin oriented - random.  Usage::

    python benchmarks/bench_model_calib.py [steps] [seed ...]

(default 800 steps, seeds 0 1 2 3; about 35 s per seed on one core).
"""

import sys
import time
import warnings

import numpy as np

from airwayimg.model.params import ModelParams
from airwayimg.model.run import compare_modes


def main(argv):
    steps = int(argv[0]) if argv else 800
    seeds = [int(s) for s in argv[1:]] or [0, 1, 2, 3]
    p = ModelParams()
    print(f"h_rate={p.h_rate} h_rule={p.h_rule} division_rate={p.division_rate} "
          f"{p.length_um:g} x {p.height_um:g} um, {p.n_cells} cells, {steps} steps")
    margins = []
    for seed in seeds:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, cmp = compare_modes(ModelParams(seed=seed), steps=steps)
        c = cmp.set_index("mode")
        o, r = c.loc["oriented"], c.loc["random"]
        m = o.L_over_H_ratio - r.L_over_H_ratio
        margins.append(m)
        print(f"seed {seed}: {int(o.n_divisions)} divisions, angle to axis "
              f"{o.mean_division_to_axis_deg:.1f} / {r.mean_division_to_axis_deg:.1f} deg; "
              f"L/H x{o.L_over_H_ratio:.4f} oriented (L x{o.L_ratio:.4f}, H x{o.H_ratio:.4f}), "
              f"x{r.L_over_H_ratio:.4f} random (L x{r.L_ratio:.4f}, H x{r.H_ratio:.4f}); "
              f"margin {m:+.4f}  [{time.perf_counter() - t0:.0f} s]", flush=True)
    margins = np.array(margins)
    print(f"margin oriented - random: mean {margins.mean():+.4f}, "
          f"sd {margins.std(ddof=1) if len(margins) > 1 else float('nan'):.4f}, "
          f"{np.count_nonzero(margins > 0)}/{len(margins)} seeds positive")


if __name__ == "__main__":
    main(sys.argv[1:])
