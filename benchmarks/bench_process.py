"""End-to-end benchmark of ``airwayimg process`` and a skeleton centre-line baseline.

Run:  python benchmarks/bench_process.py [--geometry banana straight tilted] [--workers 2]

For each synthetic 60 x 512 x 512 stack (deterministic stick filter) this prints:
- wall time of ``airwayimg process`` end to end in a fresh subprocess (read TIFF,
  reconstruct, write contours/axis/geometry and a .vtu mesh), and its peak memory
  (max RSS of the child) against the target 3 x stack + 500 MB;
- axis error against the analytic truth (mean / max distance of our stations to the
  truth line, and of the truth line to our axis: a too-short axis shows there), for the
  refined axis and the faithful minimal-width axis;
- the same for a skeleton-based centre line: scikit-image ``skeletonize`` of our filled
  lumen (3-D), scaled to um, with its time; then ours / skeleton as ratios.
Targets (issue 4): <= 10 s end to end on the 2-core machine; peak <= 3x stack + 500 MB.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


# VmHWM of /proc/self/status is the peak RSS of this process image; ru_maxrss is not
# (Linux carries it over exec from the forking parent, here the benchmark itself)
_CHILD = (
    "import sys\n"
    "from airwayimg.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]\n"
    "print('peak_rss_kb', hwm.split()[1], file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def _axis_errors(points_um, stack):
    from airwayimg.synthetic import axis_truth_distance

    d_ours = axis_truth_distance(points_um, stack)
    truth = stack.axis_points_um
    # distance from each truth point to our polyline (coverage)
    seg_a, seg_b = points_um[:-1], points_um[1:]
    ab = seg_b - seg_a
    L2 = np.maximum((ab**2).sum(1), 1e-12)
    best = np.full(len(truth), np.inf)
    for i in range(0, len(truth), 2000):
        q = truth[i : i + 2000, None, :]
        t = np.clip(((q - seg_a) * ab).sum(-1) / L2, 0, 1)
        foot = seg_a + t[..., None] * ab
        best[i : i + 2000] = np.sqrt(((q - foot) ** 2).sum(-1)).min(1)
    return float(d_ours.mean()), float(d_ours.max()), float(best.mean()), float(best.max())


def _skeleton_points(lumen, voxel_size_um):
    from skimage.morphology import skeletonize

    zz, yy, xx = np.nonzero(lumen)
    lo = np.array([zz.min(), yy.min(), xx.min()])
    hi = np.array([zz.max(), yy.max(), xx.max()]) + 1
    crop = lumen[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    t0 = time.perf_counter()
    skel = skeletonize(crop)
    dt = time.perf_counter() - t0
    z, y, x = np.nonzero(skel)
    dz, dy, dx = voxel_size_um
    pts = np.column_stack([(x + lo[2]) * dx, (y + lo[1]) * dy, (z + lo[0]) * dz])
    return pts, dt


def _order_points(pts):
    """Order skeleton voxels along their first principal direction (for coverage)."""
    c = pts - pts.mean(0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    return pts[np.argsort(c @ vt[0])]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--geometry", nargs="+", default=["banana", "straight", "tilted"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    from airwayimg.io import write_stack_tiff
    from airwayimg.reconstruct.axis import compute_axis
    from airwayimg.reconstruct.pipeline import reconstruct_stack
    from airwayimg.synthetic import make_synthetic_stack

    rows = []
    for geom in args.geometry:
        stack = make_synthetic_stack(geom, shape=(60, 512, 512), seed=args.seed)
        with tempfile.TemporaryDirectory() as tmp:
            tif = Path(tmp) / "stack.tif"
            write_stack_tiff(tif, stack.image, voxel_size_um=stack.voxel_size_um)
            out = Path(tmp) / "out"
            # the child reports its own peak RSS
            cmd = [sys.executable, "-c", _CHILD, "process", str(tif), "--out", str(out),
                   "--export", str(out / "mesh.vtu"), "--workers", str(args.workers), "--quiet"]
            # warm the numba cache once so the timing is of the work, not of compilation
            if not rows:
                subprocess.run(cmd, check=True, capture_output=True)
            t0 = time.perf_counter()
            done = subprocess.run(cmd, check=True, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            peak_mb = float(done.stderr.strip().splitlines()[-1].split()[-1]) / 1024
            geometry = json.loads((out / "geometry.json").read_text())

        stack_mb = stack.image.nbytes / 2**20
        rec = reconstruct_stack(stack.image, voxel_size_um=stack.voxel_size_um,
                                workers=args.workers)
        ours = _axis_errors(rec.axis.points_um, stack)
        t0 = time.perf_counter()
        mw_axis, _ = compute_axis(rec.loops_by_slice, rec.lumen, rec.outer,
                                  voxel_size_um=stack.voxel_size_um, method="minwidth")
        t_mw = time.perf_counter() - t0
        minwidth = _axis_errors(mw_axis.points_um, stack)
        skel_pts, t_skel = _skeleton_points(rec.lumen, stack.voxel_size_um)
        skel = _axis_errors(_order_points(skel_pts), stack)
        rows.append((geom, wall, peak_mb, stack_mb, ours, minwidth, t_mw, skel, t_skel,
                     geometry["lumen_radius_um"], stack.lumen_radius_um))

    print(f"machine: {os.cpu_count()} cores; workers={args.workers}; stacks 60x512x512 uint8")
    print("\nprocess end to end (fresh process, deterministic sticks, .vtu export)")
    print(f"{'geometry':<9} {'wall s':>7} {'target':>7} {'peak MB':>8} {'limit MB':>9}")
    for geom, wall, peak, smb, *_ in rows:
        print(f"{geom:<9} {wall:7.2f} {10:7.0f} {peak:8.0f} {3 * smb + 500:9.0f}")
    print("\naxis error vs truth, um: mean/max of our points to truth | mean/max of truth to ours")
    print(f"{'geometry':<9} {'refined':>27} {'minwidth':>27} {'skeleton':>27}")
    for geom, _, _, _, ours, mw, _, sk, *_ in rows:
        f = lambda e: f"{e[0]:5.2f}/{e[1]:5.2f} | {e[2]:5.2f}/{e[3]:5.2f}"  # noqa: E731
        print(f"{geom:<9} {f(ours):>27} {f(mw):>27} {f(sk):>27}")
    print("\nours (refined) / skeleton, ratios (< 1: ours better)")
    print(f"{'geometry':<9} {'mean err':>9} {'max err':>8} {'time (ours=process, skel=skeletonize)':>40}")
    for geom, wall, _, _, ours, _, _, sk, t_sk, *_ in rows:
        print(f"{geom:<9} {ours[0] / sk[0]:9.2f} {ours[1] / sk[1]:8.2f} "
              f"{wall:8.2f} s / {t_sk:6.2f} s = {wall / t_sk:5.2f}")
    print("\nlumen radius (median over stations) vs truth")
    for geom, *rest in rows:
        r, rt = rest[-2], rest[-1]
        print(f"{geom:<9} {r:6.2f} um vs {rt:5.2f} um ({100 * (r / rt - 1):+.1f} %)")


if __name__ == "__main__":
    main()
