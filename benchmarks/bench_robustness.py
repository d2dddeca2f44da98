"""Robustness of ``airwayimg process`` on synthetic stacks as hard as real data.

Run:  python benchmarks/bench_robustness.py [--only NAME ...] [--quick] [--json out.json]

Each stack is made by :func:`airwayimg.synthetic.make_synthetic_stack` (seeded; every
parameter printed with ``--show-params``), written to a TIFF and processed by
``airwayimg process`` in a fresh subprocess (2 worker threads), as a user would. The
geometries: straight tubes in the image plane, banana- and S-shaped tubes with closed
tips (in the plane, and with their chord raised 35-50 degrees out of it), long tubes
descending gently (2.5-4 degrees) across the field, straight tubes tilted 35-45 and
steep (70) degrees in z; each at the three voxel sizes 0.6 x 1.5, 0.8 x 2 and
1.0 x 3 um (xy x z). On top of the geometry every stack draws, from its own seed, an
appearance as hard as real stacks are: dim cells (0-30 %), noise, a background rising
towards one corner and vignetting, depth attenuation, specks within a stick length of
the outer wall and inside the lumen, a wider PSF, and (tubes that stay inside the
stack's z range) empty margin slices holding only background and noise.

Printed per stack, against the analytic truth:

- ``ax_mean``, ``ax_max``: distance of our axis stations to the truth centre line, um;
  ``cov_max``: largest distance from the truth centre line (one lumen radius from each
  end excluded) to our axis, um (catches a too-short axis);
- ``dRl%``, ``dRo%``: lumen and outer radius (``geometry.json`` medians) vs truth;
- ``dVl%``, ``dVw%``: lumen and wall volume vs truth;
- ``out5%``: percentage of contour points more than 5 um outside the true tube;
- ``b95``, ``a95``: 95th percentile of the distance of basal / apical contour points
  (not on the image border) to the true outer / lumen surface, um;
- ``empty``: loops found in slices that hold no tube;
- ``s``: wall time of the process (read, reconstruct, write); ``MB``: its peak RSS.

Then the median and the worst (largest magnitude) of every column, and how many
stacks meet each target (axis mean <= 1 um, max <= 3 um; radii within 1.5 %; volumes
within 3 %; out5 <= 0.1 %; b95 <= 2.4 um; no loop in an empty slice). A failed run
(exit status 2) is listed with its message. Timings are of a shared 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# VmHWM of /proc/self/status is the child's own peak RSS (ru_maxrss carries over exec)
_CHILD = (
    "import sys\n"
    "from airwayimg.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]\n"
    "print('peak_rss_kb', hwm.split()[1], file=sys.stderr)\n"
    "sys.exit(rc)\n"
)

#: (xy, z) voxel sizes in um and the stack shape (Z, Y=X) used at each
VOXELS = {
    "v06": ((1.5, 0.6, 0.6), 512),
    "v08": ((2.0, 0.8, 0.8), 384),
    "v10": ((3.0, 1.0, 1.0), 320),
}

#: Geometry families: (geometry, keywords, z extent of the stack in um, margins allowed)
FAMILIES = {
    "straight": ("straight", {}, 96.0, True),
    "banana": ("banana", {}, 96.0, True),
    "sshape": ("sshape", {}, 96.0, True),
    "descend": ("tilted", {"angle_deg": 3.0, "lumen_radius_um": 22.0,
                           "wall_thickness_um": 10.0}, 112.0, True),
    "tilted": ("tilted", {}, 96.0, False),
    "steep70": ("tilted", {"angle_deg": 70.0}, 96.0, False),
    "banana_el": ("banana", {"angle_deg": 15.0, "lumen_radius_um": 10.0,
                             "wall_thickness_um": 8.0}, 150.0, True),
    "sshape_el": ("sshape", {"lumen_radius_um": 10.0, "wall_thickness_um": 8.0},
                  150.0, True),
}

#: name -> (family, voxel key, seed, per-stack keyword overrides)
STACKS = {
    "straight_v08": ("straight", "v08", 101, {}),
    "straight_v06": ("straight", "v06", 102, {"dark_cell_fraction": 0.3}),
    "straight_v10": ("straight", "v10", 103, {}),
    "banana_v08": ("banana", "v08", 104, {}),
    "banana_v06": ("banana", "v06", 105, {}),
    "banana_v10": ("banana", "v10", 106, {"dark_cell_fraction": 0.3}),
    "sshape_v08": ("sshape", "v08", 107, {"dark_cell_fraction": 0.3}),
    "sshape_v06": ("sshape", "v06", 108, {}),
    "sshape_v10": ("sshape", "v10", 109, {}),
    "descend_v08": ("descend", "v08", 110, {"azimuth_deg": 25.0}),
    "descend_v06": ("descend", "v06", 111, {"azimuth_deg": -20.0, "lumen_radius_um": 23.0}),
    "descend_v10": ("descend", "v10", 112, {"azimuth_deg": 60.0, "angle_deg": -4.0}),
    "tilted40_v08": ("tilted", "v08", 113, {"angle_deg": 40.0}),
    "tilted45_v06": ("tilted", "v06", 114, {"angle_deg": 45.0, "azimuth_deg": 120.0}),
    "tilted35_v10": ("tilted", "v10", 115, {"angle_deg": 35.0, "azimuth_deg": 200.0}),
    "steep70_v08": ("steep70", "v08", 116, {}),
    "steep70_v06": ("steep70", "v06", 117, {"azimuth_deg": 75.0}),
    "steep70_v10": ("steep70", "v10", 118, {"azimuth_deg": 150.0}),
    "banana_el40_v08": ("banana_el", "v08", 119, {"elevation_deg": 40.0}),
    "banana_el50_v06": ("banana_el", "v06", 120, {"elevation_deg": 50.0, "azimuth_deg": 30.0}),
    "banana_el35_v10": ("banana_el", "v10", 121, {"elevation_deg": 35.0, "azimuth_deg": 100.0}),
    "sshape_el40_v08": ("sshape_el", "v08", 122, {"elevation_deg": 40.0, "azimuth_deg": 20.0}),
    "sshape_el45_v06": ("sshape_el", "v06", 123, {"elevation_deg": 45.0}),
    "sshape_el35_v10": ("sshape_el", "v10", 124, {"elevation_deg": 35.0, "angle_deg": 20.0}),
    "banana_wide_v08": ("banana", "v08", 125, {"lumen_radius_um": 20.0,
                                                "wall_thickness_um": 10.0}),
    "straight_thin_v06": ("straight", "v06", 126, {"lumen_radius_um": 11.0,
                                                    "wall_thickness_um": 9.0}),
    "banana_photon_v08": ("banana", "v08", 127, {"noise_model": "poisson", "noise": 0.0,
                                                  "background": 0.005, "photons": 60.0}),
    "straight_noisy_v10": ("straight", "v10", 128, {"noise": 0.1}),
}

QUICK = ["straight_v10", "banana_v08", "descend_v06", "steep70_v08", "sshape_el40_v08",
         "tilted45_v06"]


def appearance(seed: int, margins_ok: bool, dz: float) -> dict:
    """The per-stack appearance mix, drawn from the stack's own seed."""
    rng = np.random.default_rng(seed + 7919)
    psf_scale = float(rng.uniform(0.8, 1.6))
    kw = {
        "dark_cell_fraction": float(rng.uniform(0.0, 0.3)),
        "noise": float(rng.uniform(0.03, 0.08)),
        "background": float(rng.uniform(0.05, 0.1)),
        "background_gradient": float(rng.uniform(0.3, 1.5)),
        "gradient_azimuth_deg": float(rng.uniform(0.0, 360.0)),
        "vignetting": float(rng.uniform(0.0, 0.35)),
        "attenuation_length_um": None if rng.random() < 0.3 else float(rng.uniform(100, 300)),
        "n_wall_specks": int(rng.integers(20, 60)),
        "n_lumen_specks": int(rng.integers(5, 20)),
        "psf_sigma_um": (0.8 * psf_scale, 0.4 * psf_scale, 0.4 * psf_scale),
    }
    if margins_ok:
        m = int(round(float(rng.uniform(4.0, 20.0)) / dz * 2))  # 8-40 um of empty slices
        kw["margin_slices"] = (m, int(round(m * rng.uniform(0.5, 1.5))))
    return kw


def stack_params(name: str) -> tuple[str, dict]:
    family, vkey, seed, over = STACKS[name]
    geometry, fam_kw, z_um, margins_ok = FAMILIES[family]
    voxel, n_xy = VOXELS[vkey]
    kw = appearance(seed, margins_ok, voxel[0])
    kw.update(fam_kw)
    kw.update(over)
    nz = int(round(z_um / voxel[0])) + 1
    m = kw.get("margin_slices", (0, 0))
    kw.update(shape=(nz + sum(m), n_xy, n_xy), voxel_size_um=voxel, seed=seed)
    return geometry, kw


def metrics(stack, out: Path) -> dict:
    """Compare the process outputs in ``out`` with the truth of ``stack``."""
    import pandas as pd

    from airwayimg._geometry import polyline_distance
    from airwayimg.synthetic import axis_truth_distance

    geo = json.loads((out / "geometry.json").read_text())
    axis = pd.read_csv(out / "axis.csv")
    cont = pd.read_csv(out / "contours.csv")
    pts = axis[["x_um", "y_um", "z_um"]].to_numpy()
    d_axis = axis_truth_distance(pts, stack)
    truth = stack.axis_points_um
    keep = np.ones(len(truth), bool)
    for end in (truth[0], truth[-1]):
        keep &= np.linalg.norm(truth - end, axis=1) > stack.lumen_radius_um
    cover = polyline_distance(truth[keep], pts) if len(pts) > 1 else np.array([np.inf])
    xyz = cont[["x_um", "y_um", "z_um"]].to_numpy()
    outside = stack.outside_tube_um(xyz) if len(xyz) else np.zeros(0)
    tube_slices = (stack.lumen_mask | stack.wall_mask).any(axis=(1, 2))
    in_tube_slice = tube_slices[cont["z_index"].to_numpy()] if len(cont) else np.zeros(0, bool)
    free = ~cont["on_border"].to_numpy(bool) & in_tube_slice if len(cont) else in_tube_slice
    dist = stack.centreline_distance_um(xyz) if len(xyz) else np.zeros(0)
    basal = free & (cont["kind"].to_numpy() == "basal")
    apical = free & (cont["kind"].to_numpy() == "apical")
    empty = cont.loc[~in_tube_slice, ["z_index", "loop_id"]].drop_duplicates() if len(cont) \
        else cont

    def pct(v, ref):
        return None if v is None else 100.0 * (float(v) / ref - 1.0)

    def p95(v):
        return float(np.percentile(v, 95)) if len(v) else float("nan")

    dropped = geo.get("selection", {})
    return {
        "ax_mean": float(d_axis.mean()) if len(d_axis) else float("inf"),
        "ax_max": float(d_axis.max()) if len(d_axis) else float("inf"),
        "cov_max": float(cover.max()) if len(cover) else float("inf"),
        "dRl%": pct(geo["lumen_radius_um"], stack.lumen_radius_um),
        "dRo%": pct(geo["outer_radius_um"], stack.outer_radius_um),
        "dVl%": pct(geo["lumen_volume_um3"], stack.lumen_volume_um3),
        "dVw%": pct(geo["wall_volume_um3"], stack.wall_volume_um3),
        "out5%": 100.0 * float(np.mean(outside > 5.0)) if len(outside) else 0.0,
        "b95": p95(np.abs(dist[basal] - stack.outer_radius_um)),
        "a95": p95(np.abs(dist[apical] - stack.lumen_radius_um)),
        "empty": int(len(empty)),
        "dropped": dropped,
    }


COLUMNS = [("ax_mean", "{:7.2f}"), ("ax_max", "{:7.2f}"), ("cov_max", "{:7.2f}"),
           ("dRl%", "{:+6.1f}"), ("dRo%", "{:+6.1f}"), ("dVl%", "{:+6.1f}"),
           ("dVw%", "{:+6.1f}"), ("out5%", "{:6.2f}"), ("b95", "{:5.2f}"), ("a95", "{:5.2f}"),
           ("empty", "{:5d}"), ("s", "{:5.1f}"), ("MB", "{:5.0f}")]

#: column -> (limit, compare magnitude) for the targets
TARGETS = {"ax_mean": 1.0, "ax_max": 3.0, "dRl%": 1.5, "dRo%": 1.5, "dVl%": 3.0, "dVw%": 3.0,
           "out5%": 0.1, "b95": 2.4, "empty": 0}


def _fmt(col, fmt, v):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return f"{'-':>{len(fmt.format(0)) if 'd' not in fmt else 5}}"
    s = fmt.format(v)
    lim = TARGETS.get(col)
    return s + ("*" if lim is not None and abs(v) > lim else " ")


def run_one(name: str, tmp: Path, workers: int) -> dict:
    from airwayimg.io import write_stack_tiff
    from airwayimg.synthetic import make_synthetic_stack

    geometry, kw = stack_params(name)
    stack = make_synthetic_stack(geometry, **kw)
    tif = tmp / f"{name}.tif"
    write_stack_tiff(tif, stack.image, voxel_size_um=stack.voxel_size_um)
    out = tmp / f"{name}_out"
    cmd = [sys.executable, "-c", _CHILD, "process", str(tif), "--out", str(out),
           "--workers", str(workers), "--quiet"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = [ln for ln in done.stderr.splitlines() if ln.startswith("peak_rss_kb")]
    row = {"name": name, "geometry": geometry, "s": wall,
           "MB": float(peak[-1].split()[-1]) / 1024 if peak else float("nan"),
           "shape": list(stack.shape), "voxel_size_um": list(stack.voxel_size_um)}
    if done.returncode != 0:
        msg = [ln for ln in done.stderr.splitlines() if not ln.startswith("peak_rss_kb")]
        row["error"] = msg[-1] if msg else f"exit {done.returncode}"
        return row
    row.update(metrics(stack, out))
    tif.unlink()
    return row


def summary(rows) -> list:
    ok = [r for r in rows if "error" not in r]
    lines = []
    for label, fn in (("median", np.median), ("worst", None)):
        cells = []
        for col, fmt in COLUMNS:
            v = np.array([r[col] for r in ok if r.get(col) is not None], float)
            v = v[np.isfinite(v)]
            if v.size == 0:
                cells.append(_fmt(col, fmt, None))
                continue
            val = fn(v) if fn is not None else v[np.argmax(np.abs(v))]
            if "d" in fmt:
                val = int(round(val))
            cells.append(_fmt(col, fmt, float(val) if "d" not in fmt else val))
        lines.append(f"{label:<20} " + " ".join(cells))
    met = []
    for col, lim in TARGETS.items():
        n = sum(1 for r in ok if r.get(col) is not None and abs(r[col]) <= lim)
        met.append(f"{col} {n}/{len(rows)}")
    lines.append("targets met: " + ", ".join(met))
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=list(STACKS), help="run only these stacks")
    ap.add_argument("--quick", action="store_true", help=f"only {len(QUICK)} stacks")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", metavar="PATH", help="also write every row as JSON")
    ap.add_argument("--show-params", action="store_true", help="print each stack's parameters")
    args = ap.parse_args()
    names = args.only or (QUICK if args.quick else list(STACKS))

    header = f"{'stack':<20} " + " ".join(
        f"{c:>{len(f.format(0)) + 1 if 'd' not in f else 6}}" for c, f in COLUMNS)
    print(f"{len(names)} stacks; process --workers {args.workers}; '*' = target missed")
    print(header)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # warm the numba cache so the first timing is of the work, not of compilation
        run_one(names[0], tmp, args.workers)
        for name in names:
            row = run_one(name, tmp, args.workers)
            rows.append(row)
            if args.show_params:
                print(f"  {name}: {stack_params(name)}")
            if "error" in row:
                print(f"{name:<20} FAILED: {row['error']}  ({row['s']:.1f} s)")
            else:
                print(f"{name:<20} " + " ".join(_fmt(c, f, row[c]) for c, f in COLUMNS),
                      flush=True)
    print()
    for line in summary(rows):
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
