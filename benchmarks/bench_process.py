"""End-to-end benchmark of ``airwayimg process``: speed, first run, big stacks, accuracy.

Run:  python benchmarks/bench_process.py [--sections speed big accuracy profile] [--workers N]
      [--big-slices 200] [--fields 512 1024 2048] [--zarr]

Every ``process`` runs in a fresh child process, which reports its own peak memory
(VmHWM of /proc/self/status) and CPU time. Timings are of a shared machine: the load
average is printed with each section (wall time grows with it, CPU time much less).

speed (issue 15): a 64 x 512 x 512 synthetic banana (uint8, uncompressed TIFF),
  - first run: a fresh, empty numba cache folder (``NUMBA_CACHE_DIR``), so every kernel
    on the way is compiled; then warm runs on that cache (median of 3). Prints the warm
    end-to-end time against the 3 s target and the first run's extra time (compiling
    and caching the kernels) against the 5 s limit.
profile (issue 15): ``reconstruct_stack`` of the speed section's banana in this process
  (kernels warmed on a smaller crop first) under cProfile with the thread's CPU clock,
  one thread (``--workers`` does not apply): the CPU seconds of each stage, the table
  to compare before and after a speed change (the stages run on the threads
  otherwise, so their wall times on 2 cores are roughly half of the per-slice ones).
big (issue 15): the same kind of banana (Z x 512 x 512) in the middle of a wide field of
  background, noise and speckle (Z x F x F for F in --fields, default 200 slices; 800 MB
  at 2048^2), thresholded with Otsu (Li's threshold falls into the background noise when
  the tube is a few % of the field). Prints the peak memory against 2 x the stack + 1 GB,
  the time, the time per megavoxel and its ratio to the smallest field's (linear time:
  <= 1), and, with --zarr, the largest field read from an OME-Zarr folder.
accuracy (issue 4): for each synthetic 60 x 512 x 512 stack (deterministic stick filter),
  end-to-end time against 10 s and peak against 3 x stack + 500 MB; axis error against
  the analytic truth for the refined and minimal-width axes and for a scikit-image
  ``skeletonize`` centre line of our lumen, and the lumen radius.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# VmHWM of /proc/self/status is the peak RSS of this process image; ru_maxrss is not
# (Linux carries it over exec from the forking parent, here the benchmark itself)
_CHILD = (
    "import sys, resource\n"
    "from airwayimg.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]\n"
    "ru = resource.getrusage(resource.RUSAGE_SELF)\n"
    "print('peak_rss_kb', hwm.split()[1], 'cpu_s', ru.ru_utime + ru.ru_stime, file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def _run_child(args, env=None):
    """Run ``airwayimg ARGS`` in a child: (wall s, CPU s of the child, peak RSS MB)."""
    cmd = [sys.executable, "-c", _CHILD, *[str(a) for a in args]]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"process failed ({done.returncode}): {done.stderr.strip()[-500:]}")
    last = done.stderr.strip().splitlines()[-1].split()
    return wall, float(last[3]), float(last[1]) / 1024


def _load() -> str:
    return "load average " + " ".join(f"{v:.1f}" for v in os.getloadavg())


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


def _accuracy(args):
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
            cmd = ["process", tif, "--out", out, "--export", out / "mesh.vtu",
                   "--workers", args.workers, "--quiet"]
            # warm the numba cache once so the timing is of the work, not of compilation
            if not rows:
                _run_child(cmd)
            wall, _cpu, peak_mb = _run_child(cmd)
            geometry = json.loads((out / "geometry.json").read_text())

        stack_mb = stack.image.nbytes / 2**20
        rec = reconstruct_stack(stack.image, voxel_size_um=stack.voxel_size_um,
                                workers=args.workers)
        ours = _axis_errors(rec.axis.points_um, stack)
        t0 = time.perf_counter()
        mw_axis, _ = compute_axis(rec.loops_by_slice, np.asarray(rec.lumen), np.asarray(rec.outer),
                                  voxel_size_um=stack.voxel_size_um, method="minwidth")
        t_mw = time.perf_counter() - t0
        minwidth = _axis_errors(mw_axis.points_um, stack)
        skel_pts, t_skel = _skeleton_points(np.asarray(rec.lumen), stack.voxel_size_um)
        skel = _axis_errors(_order_points(skel_pts), stack)
        rows.append((geom, wall, peak_mb, stack_mb, ours, minwidth, t_mw, skel, t_skel,
                     geometry["lumen_radius_um"], stack.lumen_radius_um))

    print(f"\n== accuracy (issue 4): stacks 60x512x512 uint8, workers={args.workers}; "
          f"{_load()}")
    print("process end to end (fresh process, deterministic sticks, .vtu export)")
    print(f"{'geometry':<9} {'wall s':>7} {'target':>7} {'peak MB':>8} {'limit MB':>9}")
    for geom, wall, peak, smb, *_ in rows:
        print(f"{geom:<9} {wall:7.2f} {10:7.0f} {peak:8.0f} {3 * smb + 500:9.0f}")
    print("\naxis error vs truth, um: mean/max of our points to truth | mean/max of truth to ours")
    print(f"{'geometry':<9} {'refined':>27} {'minwidth':>27} {'skeleton':>27}")
    for geom, _, _, _, ours, mw, _, sk, *_ in rows:
        f = lambda e: f"{e[0]:5.2f}/{e[1]:5.2f} | {e[2]:5.2f}/{e[3]:5.2f}"  # noqa: E731
        print(f"{geom:<9} {f(ours):>27} {f(mw):>27} {f(sk):>27}")
    print("\nours (refined) / skeleton, ratios (< 1: ours better)")
    timing = "time (ours=process, skel=skeletonize)"
    print(f"{'geometry':<9} {'mean err':>9} {'max err':>8} {timing:>40}")
    for geom, wall, _, _, ours, _, _, sk, t_sk, *_ in rows:
        print(f"{geom:<9} {ours[0] / sk[0]:9.2f} {ours[1] / sk[1]:8.2f} "
              f"{wall:8.2f} s / {t_sk:6.2f} s = {wall / t_sk:5.2f}")
    print("\nlumen radius (median over stations) vs truth")
    for geom, *rest in rows:
        r, rt = rest[-2], rest[-1]
        print(f"{geom:<9} {r:6.2f} um vs {rt:5.2f} um ({100 * (r / rt - 1):+.1f} %)")


def _banana(z, seed):
    from airwayimg.synthetic import make_synthetic_stack

    return make_synthetic_stack("banana", shape=(z, 512, 512), seed=seed, corner_object=False)


def _speed(args, tmp):
    from airwayimg.io import write_stack_tiff

    stack = _banana(64, args.seed)
    tif = write_stack_tiff(tmp / "s64.tif", stack.image, voxel_size_um=stack.voxel_size_um)
    cache = tmp / "numba_cache"  # empty: the first run compiles every kernel it needs
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    cmd = ["process", tif, "--out", tmp / "speed", "--quiet"]
    if args.workers:
        cmd += ["--workers", args.workers]
    first = _run_child(cmd, env=env)
    warm = [_run_child(cmd, env=env) for _ in range(3)]
    w_wall = statistics.median(r[0] for r in warm)
    w_cpu = statistics.median(r[1] for r in warm)
    n_cached = len(list(cache.rglob("*.nbi")))
    workers = args.workers or "the cores"
    print(f"\n== speed (issue 15): process of a 64x512x512 banana, workers={workers}; {_load()}")
    print(f"{'run':<22} {'wall s':>7} {'CPU s':>7} {'peak MB':>8} {'target s':>9} {'ratio':>6}")
    print(f"{'warm (median of 3)':<22} {w_wall:7.2f} {w_cpu:7.2f} "
          f"{statistics.median(r[2] for r in warm):8.0f} {3.0:9.1f} {w_wall / 3.0:6.2f}")
    print(f"{'first (empty cache)':<22} {first[0]:7.2f} {first[1]:7.2f} {first[2]:8.0f}")
    extra, extra_cpu = first[0] - w_wall, first[1] - w_cpu
    print(f"{'first - warm':<22} {extra:7.2f} {extra_cpu:7.2f} {'':8} {5.0:9.1f} "
          f"{extra / 5.0:6.2f}   ({n_cached} kernels cached)")


#: (label, function name as cProfile records it) of the profile section's rows
_PROFILE_ROWS = (
    ("total: reconstruct_stack", "reconstruct_stack"),
    ("threshold values", "slice_threshold_values"),
    ("background fits", "_fit_slice"),
    ("stages 1-3 (per slice)", "preprocess_slice"),
    ("stage 4: marching selection", "select_stack"),
    ("lumen classification", "classify_lumen"),
    ("airway selection", "keep_airway"),
    ("lumen scale (distance map)", "lumen_scale_um"),
    ("lumen restoration", "restore_lumen"),
    ("smoothing (stage 3 + lumen)", "smooth_mask"),
    ("edge stage", "refine_edges"),
    ("  ball closing (outer)", "ball_closing"),
    ("  signed distances", "_signed_distance"),
    ("  edge profiles", "_offsets"),
    ("3-D distance maps (all)", "distance_inside_um"),
    ("contours (per slice)", "find_loops"),
    ("surfaces (2)", "surface_from_masks"),
    ("axis", "compute_axis"),
)


def _profile(args):
    import cProfile
    import pstats

    from airwayimg.reconstruct.pipeline import reconstruct_stack

    stack = _banana(64, args.seed)
    image = np.ascontiguousarray(stack.image)
    reconstruct_stack(image[:, :256, :256], voxel_size_um=stack.voxel_size_um, seed=0)
    prof = cProfile.Profile(time.thread_time)
    t0, c0 = time.perf_counter(), time.process_time()
    prof.enable()
    reconstruct_stack(image, voxel_size_um=stack.voxel_size_um, seed=0, workers=1)
    prof.disable()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    by_name = {}
    for (_file, _line, name), (_cc, nc, _tt, ct, _callers) in stats.items():
        calls, cum = by_name.get(name, (0, 0.0))
        by_name[name] = (calls + nc, cum + ct)
    print(f"\n== profile (issue 15): reconstruct_stack of a 64x512x512 banana, one thread; "
          f"{_load()}")
    print(f"wall {wall:.2f} s, process CPU {cpu:.2f} s (OpenCV's own threads included)")
    print(f"{'stage':<30} {'calls':>6} {'CPU s':>7}")
    for label, name in _PROFILE_ROWS:
        calls, cum = by_name.get(name, (0, 0.0))
        print(f"{label:<30} {calls:6d} {cum:7.2f}")
    print("CPU s: this thread's CPU time inside the function (cumulative; rows overlap)")


def _wide_field_tiff(path, z, field, seed):
    """The banana's Z x 512 x 512 block in the middle of a Z x field x field background
    (the synthetic's background level, noise and speckle), written slice by slice."""
    import tifffile

    from airwayimg import synthetic

    stack = _banana(z, seed)
    rng = np.random.default_rng(seed + 1000)
    bg, noise = stack.params["background"], stack.params["noise"]
    o = (field - 512) // 2

    def planes():
        for k in range(z):
            img = np.float32(bg) + rng.standard_normal((field, field), dtype=np.float32) \
                * np.float32(noise)
            speck = rng.random((field, field), dtype=np.float32) < synthetic._SPECKLE_FRACTION
            img[speck] += rng.uniform(*synthetic._SPECKLE_VALUE,
                                      size=int(speck.sum())).astype(np.float32)
            out = np.rint(np.clip(img, 0, 1) * 255).astype(np.uint8)
            out[o:o + 512, o:o + 512] = stack.image[k]
            yield out

    dz, dy, dx = stack.voxel_size_um
    tifffile.imwrite(path, planes(), shape=(z, field, field), dtype=np.uint8, imagej=True,
                     resolution=(1 / dx, 1 / dy),
                     metadata={"spacing": dz, "unit": "um", "axes": "ZYX"})
    return path, stack.voxel_size_um


def _as_ome_zarr(tif, path, voxel):
    """The TIFF's pixels as an OME-Zarr (NGFF 0.4, one chunk per slice), written slice by
    slice with zarr."""
    import tifffile
    import zarr

    data = tifffile.memmap(tif, mode="r")
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    arr = root.create_array("0", shape=data.shape, dtype=data.dtype,
                            chunks=(1, *data.shape[1:]))
    for z in range(data.shape[0]):
        arr[z] = data[z]
    root.attrs["multiscales"] = [{
        "version": "0.4", "name": "bench",
        "axes": [{"name": a, "type": "space", "unit": "micrometer"} for a in "zyx"],
        "datasets": [{"path": "0", "coordinateTransformations": [
            {"type": "scale", "scale": [float(v) for v in voxel]}]}],
    }]
    return path


def _big(args, tmp):
    rows = []
    for field in args.fields:
        tif, voxel = _wide_field_tiff(tmp / f"wide_{field}.tif", args.big_slices, field,
                                      args.seed)
        cmd = ["process", tif, "--out", tmp / f"big_{field}", "--quiet",
               "--threshold-method", "otsu"]
        if args.workers:
            cmd += ["--workers", args.workers]
        wall, cpu, peak = _run_child(cmd)
        rows.append(("tiff", field, tif.stat().st_size, wall, cpu, peak))
        g = json.loads((tmp / f"big_{field}" / "geometry.json").read_text())
        rows[-1] += (g["lumen_radius_um"], g["axis_length_um"])
        if args.zarr and field == max(args.fields):
            zp = _as_ome_zarr(tif, tmp / f"wide_{field}.zarr", voxel)
            # its own folder: process refuses to replace the TIFF's result with another input's
            zout = tmp / f"big_{field}_zarr"
            wall, cpu, peak = _run_child([*cmd[:1], zp, "--out", zout, *cmd[4:]])
            g = json.loads((zout / "geometry.json").read_text())
            rows.append(("ome-zarr", field, tif.stat().st_size, wall, cpu, peak,
                         g["lumen_radius_um"], g["axis_length_um"]))
            shutil.rmtree(zp)
        tif.unlink()
    workers = args.workers or "the cores"
    print(f"\n== big stacks (issue 15): {args.big_slices} slices, a 512^2 banana in the middle "
          f"of the field, workers={workers}; {_load()}")
    print(f"{'input':<9} {'field':>6} {'stack MB':>9} {'peak MB':>8} {'limit MB':>9} "
          f"{'ratio':>6} {'wall s':>7} {'CPU s':>7} {'s/Mvox':>7} {'linear':>7} "
          f"{'lumen r um':>11} {'axis um':>8}")
    base = None
    for kind, field, size, wall, cpu, peak, r_um, length in rows:
        stack_mb = size / 2**20
        limit = 2 * stack_mb + 1024
        per = wall / (size / 1e6)
        if base is None:
            base = per
        print(f"{kind:<9} {field:>6} {stack_mb:9.0f} {peak:8.0f} {limit:9.0f} "
              f"{peak / limit:6.2f} {wall:7.1f} {cpu:7.1f} {per:7.3f} {per / base:7.2f} "
              f"{r_um:11.3f} {length:8.1f}")
    print("ratio: peak / (2 x stack + 1 GB), target <= 1; linear: wall time per voxel over "
          "the first row's, <= 1 is linear or better")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", nargs="+", default=["speed", "big", "accuracy"],
                    choices=["speed", "big", "accuracy", "profile"])
    ap.add_argument("--geometry", nargs="+", default=["banana", "straight", "tilted"])
    ap.add_argument("--workers", type=int, default=None,
                    help="process --workers (default: process's own, the cores; the "
                    "accuracy section uses 2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--big-slices", type=int, default=200)
    ap.add_argument("--fields", type=int, nargs="+", default=[512, 1024, 2048])
    ap.add_argument("--zarr", action="store_true", help="also the largest field as OME-Zarr")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, {_load()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "profile" in args.sections:
            _profile(args)
        if "speed" in args.sections:
            _speed(args, tmp)
        if "big" in args.sections:
            _big(args, tmp)
        if "accuracy" in args.sections:
            if args.workers is None:
                args.workers = 2
            _accuracy(args)


if __name__ == "__main__":
    main()
