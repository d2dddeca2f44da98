"""Axis error at the ends of the tube, on stacks other than the robustness set's.

Run:  python benchmarks/bench_axis_ends.py [--only NAME ...] [--quick] [--json out.json]

The axis's largest errors sit at its ends: a closed bud tip (where the segmentation
shortens or narrows the lumen's cap) and a stack face (where the perpendicular sections
are cut by the face and the masks themselves are least reliable). This benchmark draws
stacks the robustness benchmark does not hold, from the same generator and the same
per-stack appearance mix (:func:`bench_robustness.appearance`: dim cells, noise, a
background gradient, vignetting, attenuation, specks, a wider PSF, empty margins):
straight tubes, tubes tilted 30, 40 and 50 degrees in z, flat bananas and S-shapes, and
S-shapes and bananas whose chord rises 30-50 degrees, each at 0.6 x 1.5, 0.8 x 2 and
1 x 3 um voxels (xy x z), with new seeds, every third with 30 % dim cells; and curved
tubes cropped so that they leave the stack through an x, y or z face (a curved tube
at a face, the common case in real stacks and not in the generator's).

Each stack is reconstructed in this process (:func:`reconstruct_stack`, 2 workers).
Printed per stack: the axis mean and max error against the truth centre line (um), the
largest error in the interior (more than two lumen radii from both ends), and for each
end its kind (``cap``: a closed tip inside the stack; ``face``) and the largest error
within two lumen radii of it. Then the distribution of the end errors by kind (median,
90th percentile, max) and how many ends exceed 1, 2 and 3 um. The truth of a cap end is
the cap's centre (the truth centre line ends there: an axis running past it is
counted, one ending short of it only by its lateral offset); of a face end, the point
where the centre line leaves the box of pixel centres.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_robustness as br  # noqa: E402 (the families, voxel sizes and appearance mix)

#: (family, family overrides) of bench_robustness.FAMILIES, each at every voxel size
SWEEP = [("straight", {}), ("sshape", {}), ("banana", {}),
         ("tilted", {"angle_deg": 30.0}), ("tilted", {"angle_deg": 40.0}),
         ("tilted", {"angle_deg": 50.0}), ("sshape_el", {"elevation_deg": 30.0}),
         ("sshape_el", {"elevation_deg": 50.0}), ("banana_el", {"elevation_deg": 45.0})]

#: curved tubes cropped to leave through a face: name -> (sweep stack or robustness
#: stack, axis cropped (0 z, 1 y, 2 x), kept fraction lo, hi)
CROPS = {
    "crop_banana_v08_x": ("banana_v08", 2, 0.0, 0.55),
    "crop_banana_v10_y": ("banana_v10", 1, 0.35, 1.0),
    "crop_sshape_v08_x": ("sshape_v08", 2, 0.3, 1.0),
    "crop_sshape_v06_y": ("sshape_v06", 1, 0.0, 0.6),
    "crop_banana_el40_v08_z": ("banana_el40_v08", 0, 0.0, 0.6),
    "crop_sshape_el45_v06_z": ("sshape_el45_v06", 0, 0.35, 1.0),
    "crop_banana_el35_v10_z": ("banana_el35_v10", 0, 0.0, 0.65),
    "crop_sshape_el40_v08_x": ("sshape_el40_v08", 2, 0.0, 0.6),
    "crop_banana_v06_307_x": ("banana_v06_307", 2, 0.4, 1.0),
    "crop_sshape_el50_v10_324_y": ("sshape_el50_v10_324", 1, 0.0, 0.55),
}


def sweep() -> dict:
    """name -> (geometry, keywords) of the swept stacks (seeds 301...)."""
    out = {}
    seed = 300
    for family, over in SWEEP:
        for vkey in ("v06", "v08", "v10"):
            seed += 1
            geometry, fam_kw, z_um, margins_ok = br.FAMILIES[family]
            voxel, n_xy = br.VOXELS[vkey]
            kw = br.appearance(seed, margins_ok, voxel[0])
            kw.update(fam_kw)
            kw.update(over)
            rng = np.random.default_rng(seed)
            if family == "tilted" or family.endswith("_el"):
                kw["azimuth_deg"] = float(rng.uniform(0.0, 360.0))
            if seed % 3 == 0:
                kw["dark_cell_fraction"] = 0.3
            nz = int(round(z_um / voxel[0])) + 1
            m = kw.get("margin_slices", (0, 0))
            kw.update(shape=(nz + sum(m), n_xy, n_xy), voxel_size_um=voxel, seed=seed)
            tag = family + "".join(f"{int(over[k])}" for k in ("angle_deg", "elevation_deg")
                                   if k in over)
            out[f"{tag}_{vkey}_{seed}"] = (geometry, kw)
    return out


def stack_params(name: str):
    swept = sweep()
    if name in swept:
        return swept[name]
    return br.stack_params(name)


def make(name: str):
    """(image, voxel, truth centre line (K, 3) um, cap centres (C, 3) um, lumen radius)."""
    from airwayimg.synthetic import make_synthetic_stack

    crop = CROPS.get(name)
    geometry, kw = stack_params(crop[0] if crop else name)
    stack = make_synthetic_stack(geometry, **kw)
    image, truth = stack.image, stack.axis_points_um
    caps = np.array(stack.params["centreline"].get("cap_centres_um", []), float).reshape(-1, 3)
    if crop:
        _, ax, f0, f1 = crop
        n = image.shape[ax]
        i0, i1 = int(round(f0 * n)), int(round(f1 * n))
        sl = [slice(None)] * 3
        sl[ax] = slice(i0, i1)
        image = np.ascontiguousarray(image[tuple(sl)])
        c = 2 - ax  # the (x, y, z) column of the cropped axis
        lo_um, hi_um = i0 * stack.voxel_size_um[ax], (i1 - 1) * stack.voxel_size_um[ax]
        truth = truth[(truth[:, c] >= lo_um) & (truth[:, c] <= hi_um)].copy()
        caps = caps[(caps[:, c] >= lo_um) & (caps[:, c] <= hi_um)].copy()
        truth[:, c] -= lo_um
        caps[:, c] -= lo_um
    return image, stack.voxel_size_um, truth, caps, float(stack.lumen_radius_um)


def end_errors(points_um, truth, caps, lumen_radius_um) -> dict:
    """Axis errors overall, in the interior and within two lumen radii of each end."""
    from airwayimg._geometry import arc_length, polyline_distance

    err = polyline_distance(points_um, truth)
    s = arc_length(points_um)
    reach = 2.0 * lumen_radius_um
    ends = []
    for k, from_end in enumerate((s, s[-1] - s)):
        near = from_end <= min(reach, 0.5 * s[-1])
        e = points_um[0 if k == 0 else -1]
        cap = len(caps) and np.min(np.linalg.norm(caps - e, axis=1)) < 1.5 * lumen_radius_um
        j = np.flatnonzero(near)[np.argmax(err[near])]
        ends.append({"kind": "cap" if cap else "face", "max_um": float(err[j]),
                     "at_um": float(from_end[j])})
    inner = err[(s > reach) & (s[-1] - s > reach)]
    return {"ax_mean": float(err.mean()), "ax_max": float(err.max()),
            "interior_max": float(inner.max()) if len(inner) else float("nan"),
            "ends": ends}


def run_one(name: str, workers: int) -> dict:
    from airwayimg.reconstruct.pipeline import reconstruct_stack

    image, voxel, truth, caps, r_um = make(name)
    t0 = time.perf_counter()
    try:
        rec = reconstruct_stack(image, voxel_size_um=voxel, workers=workers)
    except Exception as exc:  # noqa: BLE001 (a failed stack is reported, the run goes on)
        return {"name": name, "error": f"{type(exc).__name__}: {exc}"}
    row = {"name": name, "s": time.perf_counter() - t0}
    row.update(end_errors(rec.axis.points_um, truth, caps, r_um))
    return row


def main():
    names_all = list(sweep()) + list(CROPS)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=names_all, help="run only these stacks")
    ap.add_argument("--quick", action="store_true", help="every third stack only")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", metavar="PATH", help="also write every row as JSON")
    args = ap.parse_args()
    names = args.only or (names_all[::3] if args.quick else names_all)
    print(f"{len(names)} stacks; errors in um; end = largest error within 2 lumen radii "
          "of that end")
    print(f"{'stack':<30} {'mean':>6} {'max':>6} {'inner':>6}   {'end 0':<16} {'end 1':<16}")
    rows = []
    for name in names:
        row = run_one(name, args.workers)
        rows.append(row)
        if "error" in row:
            print(f"{name:<30} FAILED: {row['error']}", flush=True)
            continue
        ends = "   ".join(f"{e['kind']:>4} {e['max_um']:5.2f}{'*' if e['max_um'] > 3 else ' '}"
                          f"@{e['at_um']:4.0f}" for e in row["ends"])
        print(f"{name:<30} {row['ax_mean']:6.2f} {row['ax_max']:6.2f} "
              f"{row['interior_max']:6.2f}   {ends}", flush=True)
    ok = [r for r in rows if "error" not in r]
    print()
    for kind in ("cap", "face"):
        v = np.array([e["max_um"] for r in ok for e in r["ends"] if e["kind"] == kind])
        if len(v) == 0:
            continue
        print(f"{kind:<5} ends {len(v):3d}: median {np.median(v):.2f}, 90th pct "
              f"{np.percentile(v, 90):.2f}, max {v.max():.2f} um; > 1 um {int((v > 1).sum())}"
              f", > 2 um {int((v > 2).sum())}, > 3 um {int((v > 3).sum())}")
    inner = np.array([r["interior_max"] for r in ok if np.isfinite(r["interior_max"])])
    if len(inner):
        print(f"interior max: median {np.median(inner):.2f}, max {inner.max():.2f} um; "
              f"stacks with axis mean <= 1 um {sum(r['ax_mean'] <= 1 for r in ok)}/{len(rows)}"
              f", max <= 3 um {sum(r['ax_max'] <= 3 for r in ok)}/{len(rows)}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
