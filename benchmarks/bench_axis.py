"""Central-axis accuracy and speed: 'minwidth' vs 'refined' on synthetic truth masks.

Run ``python benchmarks/bench_axis.py`` (default: 60 x 512 x 512 stacks at
(2.0, 0.8, 0.8) um, as the synthetic default) or ``--small`` for 40 x 256 x 256 at
(2.0, 1.6, 1.6) um. The apical loops are the level-0.5 contours of the perfect
per-slice lumen masks (``airwayimg.reconstruct.contours.find_loops`` on the truth
wall and lumen), so the table isolates the axis stage.

Columns: mean / max distance of the axis stations to the truth centre line (um);
``cover``: largest distance of a truth centre-line point to our axis (a too-short axis
shows here); ``tip``: largest distance of an axis end to its truth end (cap centre
for closed tips, the face point where the tube leaves the stack); ``R err``: median
lumen radius relative error; ``time``: wall time of ``compute_axis`` (best of 3).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from airwayimg._geometry import polyline_distance
from airwayimg.reconstruct.axis import compute_axis
from airwayimg.reconstruct.contours import find_loops
from airwayimg.synthetic import axis_truth_distance, make_synthetic_stack


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="40 x 256 x 256 at 1.6 um xy")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if args.small:
        shape, voxel = (40, 256, 256), (2.0, 1.6, 1.6)
    else:
        shape, voxel = (60, 512, 512), (2.0, 0.8, 0.8)
    print(f"stack {shape} voxel {voxel} um; load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    head = (f"{'geometry':9s} {'method':9s} {'mean':>6s} {'max':>6s} {'cover':>6s} "
            f"{'tip':>6s} {'R err':>7s} {'iter':>4s} {'time s':>7s}")
    print(head)
    print("-" * len(head))
    for geom in ("straight", "banana", "tilted"):
        s = make_synthetic_stack(geom, shape=shape, voxel_size_um=voxel, noise=0.0, n_spots=0,
                                 corner_object=False, psf_sigma_um=0)
        loops = [find_loops(s.wall_mask[z], s.lumen_mask[z]) for z in range(shape[0])]
        outer = s.lumen_mask | s.wall_mask
        truth_ends = s.axis_points_um[[0, -1]]
        for method in ("minwidth", "refined"):
            best = np.inf
            for _ in range(max(1, args.repeat)):
                t0 = time.perf_counter()
                axis, mw = compute_axis(loops, s.lumen_mask, outer, voxel_size_um=voxel,
                                        method=method)
                best = min(best, time.perf_counter() - t0)
            e = axis_truth_distance(axis.points_um, s)
            cover = polyline_distance(s.axis_points_um, axis.points_um).max()
            ends = axis.points_um[[0, -1]]
            d = np.linalg.norm(ends[:, None] - truth_ends[None], axis=2)
            tip = min(max(d[0, 0], d[1, 1]), max(d[0, 1], d[1, 0]))
            r_err = np.nanmedian(axis.lumen_radius_um) / s.lumen_radius_um - 1
            print(f"{geom:9s} {method:9s} {e.mean():6.2f} {e.max():6.2f} {cover:6.2f} "
                  f"{tip:6.2f} {100 * r_err:+6.2f}% {mw.iterations:4d} {best:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
