"""Time the five 2-D stages on 512 x 512 synthetic slices (ms per slice, per stage).

Run: ``python benchmarks/bench_stages2d.py``. Uses a synthetic banana stack
(12 slices of 512 x 512, voxel 0.8 um in-plane) and the default parameters of every
stage; prints the median over the slices that contain tissue, and the total.
Target (brief C): all five stages <= 60 ms per slice, the stick filter ~30 ms.
"""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from airwayimg.reconstruct.contours import ContourParams, classify_lumen, find_loops
from airwayimg.reconstruct.selection import SelectionParams, select_objects
from airwayimg.reconstruct.smoothing import SmoothingParams, smooth_mask
from airwayimg.reconstruct.sticks import StickParams, stick_filter
from airwayimg.reconstruct.threshold import ThresholdParams, threshold_mask, threshold_value
from airwayimg.synthetic import make_synthetic_stack


def _time(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, 1e3 * (time.perf_counter() - t0)


def main() -> None:
    stack = make_synthetic_stack("banana", shape=(60, 512, 512), voxel_size_um=(2.0, 0.8, 0.8),
                                 seed=0)
    slices = stack.image[18:42:2]
    tp, sp, mp, cp, selp = (ThresholdParams(), StickParams(), SmoothingParams(),
                            ContourParams(), SelectionParams())
    # warm up (numba compilation of the stick filter)
    stick_filter(threshold_mask(slices[0]), **asdict(sp))
    rows = []
    for img in slices:
        value, t_thr_v = _time(threshold_value, img, method=tp.method,
                               despeckle_px=tp.despeckle_px)
        thr, t_thr = _time(threshold_mask, img, value=value * tp.scale,
                           despeckle_px=tp.despeckle_px)
        st, t_st = _time(stick_filter, thr, seed=0, **asdict(sp))
        sm, t_sm = _time(smooth_mask, st, **asdict(mp))
        sel, t_sel = _time(select_objects, sm, **asdict(selp))
        lum, t_lum = _time(classify_lumen, sel, max_border_run_px=cp.max_border_run_px,
                           connectivity=cp.connectivity)
        _, t_loops = _time(find_loops, sel, lum, **asdict(cp))
        rows.append([t_thr_v + t_thr, t_st, t_sm, t_sel, t_lum + t_loops])
    rows = np.array(rows)
    names = ["1 threshold", "2 sticks (grid)", "3 smoothing", "4 selection (2-D)",
             "5 contours (lumen + loops)"]
    med = np.median(rows, axis=0)
    print(f"2-D stages on {len(slices)} synthetic 512x512 slices, median ms per slice:")
    for n, v in zip(names, med, strict=True):
        print(f"  {n:28s} {v:7.1f} ms")
    print(f"  {'total':28s} {np.median(rows.sum(axis=1)):7.1f} ms "
          f"(max {rows.sum(axis=1).max():.1f} ms)")
    sm3 = np.stack([smooth_mask(stick_filter(threshold_mask(s), **asdict(sp)), **asdict(mp))
                    for s in slices])
    _, t3 = _time(select_objects, sm3, **asdict(selp))
    print(f"  3-D selection of the {len(slices)}-slice stack: {t3:.1f} ms "
          f"({t3 / len(slices):.1f} ms per slice)")


if __name__ == "__main__":
    main()
