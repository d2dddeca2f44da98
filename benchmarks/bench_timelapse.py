"""Time-lapse benchmark: ``airwayimg process`` and ``angles`` on a synthetic series.

Run:  python benchmarks/bench_timelapse.py [--frames 10] [--shape 60 512 512] [--workers 2]
                                          [--geometry banana] [--tracks 200] [--seed 0]
                                          [--class-seeds 5] [--keep DIR] [--drift-sweep]

It writes a synthetic series with ``airwayimg synth --frames N`` (a tube that lengthens 1 %
and widens 0.25 um per frame and drifts 1.2, -0.8, 0.4 um per frame, spindle tracks of known
rotation with 2 degrees of noise per component), then prints:

- speed: wall time of ``airwayimg process`` on the series with ``--workers`` processes, in
  a fresh subprocess, against the target of 60 s for 10 frames of 60 x 512 x 512; the wall
  time of one frame alone for comparison; the CPU time of both (which a loaded machine
  changes far less than the wall time);
- memory: the peak of the summed RSS of the whole process tree (the parent and its
  workers, sampled every 50 ms from /proc: Linux only) against the target
  ``workers x the single-frame peak + 200 MB`` (the single-frame peak is VmHWM of a
  single-stack run on frame 0);
- accuracy per frame against the analytic truth: axis error (mean / max distance of our
  stations to the truth centre line; targets 1 / 3 um), drift error (target 1 um),
  ``shape_index_rho`` error (target 2 %), lumen radius error;
- spindle classification at the default threshold: on the processed series (every track
  measured end to end), and on 4000 further synthetic tracks per seed, for
  ``--class-seeds`` seeds (2000 fixed with true
  rotation <= 5 deg, 2000 rotating with >= 30 deg, 2 deg noise; directions only), target
  >= 95 % correct.

Timings depend on the machine's load: the load average is printed before and after.

``--drift-sweep`` instead runs ``process`` on series of 10 frames of 40 x 256 x 256 (unless
``--shape`` is given) that vary the geometry, seed, drift speed and direction, voxel size and
orientation, and prints for each the worst drift error over the frames (target 1 um), the
last frame's error and the cells-only estimate's, and how the drift was measured. The
Y-branch (which ``synth --frames`` does not make) is one synthetic Y-branch stack, larger
than the field, warped frame by frame by the series' own map (scaled 1 % per frame about
frame 0's axis centroid, moved by the drift) and cropped to the field; its truth drift is
the drift of that map.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

_CHILD = (
    "import sys\n"
    "from airwayimg.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]\n"
    "print('peak_rss_kb', hwm.split()[1], file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def _tree_rss_kb(root: int) -> int:
    """Summed VmRSS (kB) of ``root`` and all its descendants, from /proc."""
    children = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, []))
        try:
            with open(f"/proc/{pid}/status") as fh:
                for line in fh:
                    if line.startswith("VmRSS"):
                        total += int(line.split()[1])
                        break
        except OSError:
            pass
    return total


def _run(argv, *, sample=False):
    """Run ``airwayimg argv`` in a subprocess: (seconds, own peak kB, tree peak kB, CPU
    seconds of the subprocess and its workers)."""
    import resource

    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    peak = [0]
    done = threading.Event()

    def watch():
        while not done.is_set():
            peak[0] = max(peak[0], _tree_rss_kb(proc.pid))
            time.sleep(0.05)

    watcher = threading.Thread(target=watch, daemon=True)
    if sample:
        watcher.start()
    out, err = proc.communicate()
    seconds = time.perf_counter() - t0
    done.set()
    if sample:
        watcher.join()
    if proc.returncode:
        raise SystemExit(f"airwayimg {' '.join(argv)} failed:\n{err}")
    own = int(next(ln.split()[1] for ln in err.splitlines() if ln.startswith("peak_rss_kb")))
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return seconds, own, peak[0], cpu


def _classification_only(n_each: int, noise_deg: float, seed: int = 11) -> dict:
    """Accuracy of the default threshold on directions alone (no reconstruction)."""
    from airwayimg.spindles.dynamics import ROTATION_THRESHOLD_DEG, spindle_dynamics
    from airwayimg.synthetic_timelapse import make_synthetic_series

    out = {}
    for cls, rot in (("fixed", (0.0, 5.0)), ("rotating", (30.0, 80.0))):
        s = make_synthetic_series(
            "straight", n_frames=6, shape=(24, 160, 160), voxel_size_um=(4.0, 0.8, 0.8),
            n_tracks=n_each, fixed_fraction=1.0 if cls == "fixed" else 0.0,
            fixed_rotation_deg=rot, rotating_rotation_deg=rot, angle_noise_deg=noise_deg,
            single_fraction=0.0, seed=seed)
        table = s.tracks.rename(columns={c: f"{c}_um" for c in
                                         ("x1", "y1", "z1", "x2", "y2", "z2")})
        dummy = pd.DataFrame({c: np.zeros(len(table)) for c in
                              ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")})
        d = spindle_dynamics(table, dummy, rotation_threshold_deg=ROTATION_THRESHOLD_DEG)
        out[cls] = float((d["class"] == cls).mean())
    return out


#: The drift sweep: (name, geometry, synth options); 40 x 256 x 256, 2 x 0.8 x 0.8 um unless set.
DRIFT_SWEEP = [
    ("straight", "straight", []),
    ("straight, along y, fast", "straight",
     ["--seed", "1", "--angle", "80", "--drift", "-0.6", "2.5", "0.3"]),
    ("straight, fast", "straight", ["--seed", "3", "--drift", "2.5", "-2.0", "0.8"]),
    ("straight, 0.5 um pixels", "straight",
     ["--seed", "5", "--voxel-size", "1.5", "0.5", "0.5", "--shape", "50", "384", "384"]),
    ("straight, 3 um slices", "straight",
     ["--seed", "8", "--voxel-size", "3", "1", "1", "--shape", "30", "200", "200",
      "--drift", "0.8", "1.2", "0.6"]),
    ("tilted (leaves through z)", "tilted", ["--seed", "2"]),
    ("tilted 60, z drift", "tilted", ["--seed", "4", "--angle", "60",
                                      "--drift", "0.3", "0.5", "1.5"]),
    ("banana (closed)", "banana", ["--seed", "6", "--shape", "60", "320", "320"]),
    ("s-shape (closed)", "sshape", ["--seed", "7"]),
    ("y-branch (warped)", "ybranch", ["--seed", "1"]),
]


def _warped_ybranch(out, *, n_frames, shape, voxel_size_um, seed, drift_um_per_frame,
                    growth_per_frame=0.01, pad=40):
    """A Y-branch series: one larger synthetic Y-branch stack warped frame by frame by the
    series' map (see the module notes); returns the truth drift (T, 3), um."""
    from scipy import ndimage

    from airwayimg.io import write_hyperstack_tiff
    from airwayimg.synthetic import make_synthetic_stack
    from airwayimg.timelapse.registration import axis_centroid_um

    nz, ny, nx = shape
    big = make_synthetic_stack("ybranch", shape=(nz, ny + 2 * pad, nx + 2 * pad),
                               voxel_size_um=voxel_size_um, lumen_radius_um=10.0,
                               wall_thickness_um=8.0, seed=seed)
    vox = np.asarray(voxel_size_um, float)  # z, y, x
    crop_um = np.array([pad * vox[2], pad * vox[1], 0.0])
    pts = big.axis_points_um - crop_um
    hi = np.array([(nx - 1) * vox[2], (ny - 1) * vox[1], (nz - 1) * vox[0]])
    inside = np.all((pts >= 0) & (pts <= hi), axis=1)
    landmark = axis_centroid_um(pts[inside], big.axis_branch_id[inside])
    drift = np.arange(n_frames)[:, None] * np.asarray(drift_um_per_frame, float)[None]
    growth = 1.0 + growth_per_frame * np.arange(n_frames)
    at = (landmark + crop_um)[::-1] / vox  # the landmark, big-stack voxels (z, y, x)
    image = big.image.astype(np.float32)

    def frames():
        for t in range(n_frames):
            # output voxel i (field) shows the big stack's voxel at + (i + crop - at - d) / g
            offset = at + (np.array([0, pad, pad]) - at - drift[t][::-1] / vox) / growth[t]
            img = ndimage.affine_transform(image, np.full(3, 1.0 / growth[t]), offset=offset,
                                           output_shape=tuple(shape), order=1, mode="nearest")
            yield np.clip(np.round(img), 0, 255).astype(np.uint8)

    out.mkdir(parents=True, exist_ok=True)
    write_hyperstack_tiff(out / "stack.tif", frames(), shape=(n_frames, *shape),
                          dtype="uint8", voxel_size_um=tuple(voxel_size_um),
                          frame_interval_min=5.0)
    return drift


def _drift_sweep(args, work) -> int:
    from airwayimg.cli import main as cli

    print("drift sweep: 10 frames each; errors = |measured - true drift|, um (target 1)")
    print(f"{'series':<28} {'worst':>6} {'last':>6} {'cells-only worst':>17}  measured by")
    worst = 0.0
    for name, geometry, extra in DRIFT_SWEEP:
        opts = list(extra)
        if "--shape" not in opts:
            opts += ["--shape", *map(str, args.shape or (40, 256, 256))]
        if "--voxel-size" not in opts:
            opts += ["--voxel-size", "2", "0.8", "0.8"]
        series = work / name.replace(" ", "_").replace(",", "").replace("(", "").replace(")", "")
        if geometry == "ybranch":
            shape = [int(v) for v in opts[opts.index("--shape") + 1:][:3]]
            voxel = [float(v) for v in opts[opts.index("--voxel-size") + 1:][:3]]
            seed = int(opts[opts.index("--seed") + 1])
            true = _warped_ybranch(series, n_frames=10, shape=shape, voxel_size_um=voxel,
                                   seed=seed, drift_um_per_frame=(1.2, -0.8, 0.4))
        else:
            assert cli(["synth", "--out", str(series), "--frames", "10", "--geometry",
                        geometry, "--n-spindles", "0", "--quiet", *opts]) == 0
            true = pd.read_csv(series / "truth_timeseries.csv")[
                ["drift_x_um", "drift_y_um", "drift_z_um"]].to_numpy(float)
        out = series / "out"
        assert cli(["process", str(series / "stack.tif"), "--out", str(out), "--workers",
                    str(args.workers), "--quiet"]) == 0
        ts = pd.read_csv(out / "timeseries.csv")
        got = ts[["drift_x_um", "drift_y_um", "drift_z_um"]].to_numpy(float)
        info = json.loads((out / "series.json").read_text())["drift"]["per_frame"]
        cells = np.array([p["cells_only_um"] for p in info])
        err = np.linalg.norm(got - true, axis=1)
        err_cells = np.linalg.norm(cells - true, axis=1)
        how = ", ".join(sorted({p["measured_by"] for p in info} - {"reference"}))
        print(f"{name:<28} {err.max():6.2f} {err[-1]:6.2f} {err_cells.max():17.2f}  {how}",
              flush=True)
        worst = max(worst, float(err.max()))
    print(f"worst drift error {worst:.2f} um (target 1: {'met' if worst <= 1 else 'NOT met'})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--shape", type=int, nargs=3, default=None,
                    help="frame shape (default 60 512 512; the drift sweep 40 256 256)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--geometry", default="banana")
    ap.add_argument("--tracks", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--class-seeds", type=int, default=5,
                    help="seeds of the directions-only classification check")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR and keep the files")
    ap.add_argument("--drift-sweep", action="store_true",
                    help="drift only, on series of several geometries, seeds, drifts and "
                    "voxel sizes (see the module notes)")
    args = ap.parse_args(argv)

    from airwayimg.cli import main as cli
    from airwayimg.io import open_stack, write_stack_tiff
    from airwayimg.synthetic_timelapse import make_synthetic_series

    load0 = os.getloadavg()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_tl_"))
    if args.drift_sweep:
        try:
            return _drift_sweep(args, work)
        finally:
            if not args.keep:
                import shutil

                shutil.rmtree(work, ignore_errors=True)
    args.shape = args.shape or [60, 512, 512]
    syn = work / "series"
    synth = ["synth", "--out", str(syn), "--frames", str(args.frames), "--geometry",
             args.geometry, "--shape", *map(str, args.shape), "--n-spindles", str(args.tracks),
             "--seed", str(args.seed), "--quiet"]
    t0 = time.perf_counter()
    if not (syn / "truth.json").is_file():
        assert cli(synth) == 0
    print(f"series: {args.geometry}, {args.frames} frames of {tuple(args.shape)} "
          f"(written in {time.perf_counter() - t0:.0f} s), {args.tracks} spindle tracks")
    series = make_synthetic_series(args.geometry, n_frames=args.frames,
                                   shape=tuple(args.shape), n_tracks=args.tracks,
                                   seed=args.seed)

    # one frame alone: the single-stack reference
    stack = open_stack(syn / "stack.tif")
    frame0 = write_stack_tiff(work / "frame0.tif", stack.frames[0],
                              voxel_size_um=stack.voxel_size_um)
    t_one, peak_one, _, cpu_one = _run(["process", str(frame0), "--out", str(work / "frame0"),
                               "--quiet"])
    # the series
    out = work / "out"
    t_series, _, peak_tree, cpu_series = _run(["process", str(syn / "stack.tif"), "--out", str(out),
                                   "--workers", str(args.workers), "--quiet"], sample=True)
    target_s = 60.0 * args.frames / 10 * (args.shape[0] * args.shape[1] * args.shape[2]
                                          / (60 * 512 * 512))
    limit_kb = args.workers * peak_one + 200 * 1024
    print(f"speed: {args.frames} frames with --workers {args.workers}: {t_series:.1f} s "
          f"(target {target_s:.0f} s: {'met' if t_series <= target_s else 'NOT met'}); "
          f"one frame alone {t_one:.1f} s; {t_series / args.frames:.1f} s per frame")
    print(f"CPU time (user + sys, the process and its workers; hardly depends on the load): "
          f"series {cpu_series:.1f} s, one frame alone {cpu_one:.1f} s; on an idle machine "
          f"the series takes at least {cpu_series / min(args.workers, os.cpu_count() or 1):.0f}"
          f" s of wall time with {args.workers} workers")
    print(f"memory: peak of the process tree {peak_tree / 1024:.0f} MB; one frame alone "
          f"{peak_one / 1024:.0f} MB; limit {args.workers} x {peak_one / 1024:.0f} + 200 = "
          f"{limit_kb / 1024:.0f} MB ({'met' if peak_tree <= limit_kb else 'NOT met'})")

    # accuracy per frame
    ts = pd.read_csv(out / "timeseries.csv")
    truth = series.truth
    rows = []
    for t in range(args.frames):
        ax = pd.read_csv(out / "frames" / f"t{t:04d}" / "axis.csv")
        err = series.axis_error_um(t, ax[["x_um", "y_um", "z_um"]].to_numpy(float))
        d = ts.loc[t, ["drift_x_um", "drift_y_um", "drift_z_um"]].to_numpy(float)
        dt = truth.loc[t, ["drift_x_um", "drift_y_um", "drift_z_um"]].to_numpy(float)
        rows.append({
            "frame": t,
            "axis_mean_um": err.mean(),
            "axis_max_um": err.max(),
            "drift_error_um": float(np.linalg.norm(d - dt)),
            "rho_error_pct": 100 * (ts.loc[t, "shape_index_rho"]
                                    / truth.loc[t, "shape_index_rho"] - 1),
            "length_error_pct": 100 * (ts.loc[t, "axis_length_um"]
                                       / truth.loc[t, "axis_length_um"] - 1),
            "lumen_radius_error_pct": 100 * (ts.loc[t, "lumen_radius_um"]
                                             / truth.loc[t, "lumen_radius_um"] - 1),
        })
    acc = pd.DataFrame(rows)
    print(acc.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"axis: mean of the frames' means {acc['axis_mean_um'].mean():.2f} um (worst "
          f"{acc['axis_mean_um'].max():.2f}, target 1), worst max {acc['axis_max_um'].max():.2f}"
          f" um (target 3); drift: worst {acc['drift_error_um'].max():.2f} um (target 1); "
          f"rho: worst {acc['rho_error_pct'].abs().max():.2f} % (target 2)")
    series_json = json.loads((out / "series.json").read_text())
    how = {p["measured_by"] for p in series_json["drift"]["per_frame"]}
    true_drift = truth[["drift_x_um", "drift_y_um", "drift_z_um"]].to_numpy(float)
    cells_only = max(float(np.linalg.norm(np.subtract(p["cells_only_um"], true_drift[i])))
                     for i, p in enumerate(series_json["drift"]["per_frame"]))
    print(f"drift measured by: {', '.join(sorted(how))}; cells-only worst error "
          f"{cells_only:.2f} um")

    # spindle tracks, end to end
    t0 = time.perf_counter()
    assert cli(["angles", str(out), str(syn / "spindle_tracks.csv"), "--quiet"]) == 0
    t_angles = time.perf_counter() - t0
    dyn = pd.read_csv(out / "spindle_dynamics.csv").set_index("spindle_id")
    true = pd.read_csv(syn / "spindle_tracks_truth.csv").groupby("spindle_id").first()
    j = dyn.join(true[["class"]].rename(columns={"class": "true"}))
    j = j[j["true"] != "unclassified"]
    print(f"tracks (end to end, {len(j)} with >= 2 observations, angles in {t_angles:.1f} s): "
          f"{100 * (j['class'] == j['true']).mean():.1f} % classified right "
          f"(fixed {100 * (j.loc[j.true == 'fixed', 'class'] == 'fixed').mean():.1f} %, "
          f"rotating {100 * (j.loc[j.true == 'rotating', 'class'] == 'rotating').mean():.1f} %)")
    for noise in (2.0, 3.0):
        per_seed = [_classification_only(2000, noise, seed=seed)
                    for seed in range(args.seed + 11, args.seed + 11 + args.class_seeds)]
        fixed = [c["fixed"] for c in per_seed]
        rotating = [c["rotating"] for c in per_seed]
        print(f"tracks (directions only, {noise:g} deg noise, 2000 + 2000 per seed, "
              f"{len(per_seed)} seeds): fixed {100 * min(fixed):.2f}-{100 * max(fixed):.2f} %, "
              f"rotating {100 * min(rotating):.2f}-{100 * max(rotating):.2f} % right "
              "(worst to best seed; target >= 95 %)")
    load1 = os.getloadavg()
    print(f"machine load (1, 5, 15 min): before {load0[0]:.1f} {load0[1]:.1f} {load0[2]:.1f}, "
          f"after {load1[0]:.1f} {load1[1]:.1f} {load1[2]:.1f} on {os.cpu_count()} cores")
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
