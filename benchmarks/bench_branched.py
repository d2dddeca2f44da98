"""Branched airways: our axis tree against a skeleton tree (scikit-image + skan).

Run:  python benchmarks/bench_branched.py [--mask pipeline|truth] [--set old|wide|all]
      [--quick] [--cache DIR] [--json out.json]

Needs the ``bench`` extra for the peer (``pip install "airwayimg[bench]"``: skan, BSD-3).

Stacks: ``make_synthetic_stack('ybranch')`` at branch angles 35-70 degrees, daughter /
parent lumen ratios 0.6-0.9, several seeds and orientations, at the three voxel sizes
0.6 x 1.5, 0.8 x 2 and 1.0 x 3 um (xy x z), with dim cells, noise and specks (``--set
old``, the default); ``--set wide`` twelve more of other seeds, voxel sizes (also 0.7 x 1.75,
0.9 x 2.5 and 1.2 x 3 um), dim-cell fractions (0.05-0.35), lumen radii (14-18 um), walls
(10-14 um), parent directions, elevations and daughter rolls; ``--set all`` both. Both
methods work on the same lumen mask: ``--mask pipeline`` (default) the one
``reconstruct_stack`` segments from the image (as a user's run), ``--mask truth`` the
truth lumen (the centre-line methods alone, without the segmentation's losses).

- ours: :func:`airwayimg.reconstruct.axis.compute_axis` (skeleton topology, per-branch
  refinement by perpendicular cross-sections, branch points by extension);
- skeleton: ``skimage.morphology.skeletonize`` of the mask, ``skan.Skeleton`` with the
  voxel size, one pass of pruning of junction-to-end branches shorter than the parent
  lumen radius (the same rule as ours), junction nodes as branch points.

Printed per stack and method, against the truth tree: per truth branch the coverage
(fraction of its length within 5 um of the method's axis) and the mean / max distance
of the method's points nearest that branch, outside the junction zone (one outer radius
around the true branch point); the branch-point error (nearest junction node, um);
``spur``: method branches with more than one lumen radius of length farther than 5 um
from every true branch; ``dR%``: our per-branch lumen radius (median) against the truth
(the skeleton gives no radius), ``dRm%`` the same against the radius of the mask's own
sections on the truth axis (the measurement's error alone) and ``mask%`` that mask
radius against the truth (the segmentation's error); ``s``: wall-clock seconds of the
centre-line step on the mask (the segmentation is not timed), ``cpu_s`` its CPU seconds
(steadier than wall time on a loaded machine). Then, per method, how many stacks meet each target:
every branch covered >= 90 %, per-branch mean <= 1 um and max <= 3 um, branch point
within 3 um, no spurious branch, radius within 3 %. Timings are of a shared 2-core
machine: compare the two methods' columns, not runs on different days.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from airwayimg._geometry import polyline_distance
from airwayimg.synthetic import make_synthetic_stack

#: (xy, z) voxel size (um) -> stack shape (Z, Y, X): about 130 x 260 x 330 um (the tube's
#: wall, 56 um across, clear of the top and bottom slices)
VOXELS = {
    "0.6x1.5": ((1.5, 0.6, 0.6), (88, 430, 550)),
    "0.8x2": ((2.0, 0.8, 0.8), (66, 325, 410)),
    "1.0x3": ((3.0, 1.0, 1.0), (44, 260, 330)),
    # the wider set's other voxel sizes, the same box
    "0.7x1.75": ((1.75, 0.7, 0.7), (75, 372, 472)),
    "0.9x2.5": ((2.5, 0.9, 0.9), (53, 289, 367)),
    "1.2x3": ((3.0, 1.2, 1.2), (44, 217, 275)),
}

#: name -> (voxel key, branch angle, ratio, seed, parent direction, roll[, elevation])
STACKS = {
    "a35_r0.6_0.8x2": ("0.8x2", 35.0, 0.6, 1, 10.0, 0.0),
    "a50_r0.75_0.8x2": ("0.8x2", 50.0, 0.75, 2, -20.0, 15.0),
    "a70_r0.9_0.8x2": ("0.8x2", 70.0, 0.9, 3, 35.0, 0.0),
    "a45_r0.9_0.6x1.5": ("0.6x1.5", 45.0, 0.9, 4, 0.0, -20.0),
    "a60_r0.7_0.6x1.5": ("0.6x1.5", 60.0, 0.7, 5, 25.0, 10.0),
    "a40_r0.8_1.0x3": ("1.0x3", 40.0, 0.8, 6, -10.0, 0.0),
    "a65_r0.85_1.0x3": ("1.0x3", 65.0, 0.85, 7, 15.0, 20.0),
    "a48_r0.65_0.6x1.5": ("0.6x1.5", 48.0, 0.65, 8, -35.0, 30.0),
    "a55_r0.8_1.0x3": ("1.0x3", 55.0, 0.8, 9, 5.0, -15.0, 4.0),
    "a38_r0.7_0.8x2": ("0.8x2", 38.0, 0.7, 10, 40.0, -30.0),
    "a68_r0.6_0.8x2": ("0.8x2", 68.0, 0.6, 11, -5.0, 25.0, -4.0),
    "a58_r0.9_0.6x1.5": ("0.6x1.5", 58.0, 0.9, 12, -30.0, 5.0),
}
#: the wider set: other seeds, voxel sizes (0.6-1.2 um in xy, 1.5-3 um in z), dim-cell
#: fractions 0.05-0.35, parent directions all round the field, elevations -8..8 degrees,
#: daughter rolls -45..50 degrees, lumen radii 14-18 um and walls 10-14 um.
#: name -> (voxel key, branch angle, ratio, seed, parent direction, roll, elevation,
#: dim-cell fraction, lumen radius, wall thickness)
WIDE = {
    "w21_a42_r0.62_0.7x1.75": ("0.7x1.75", 42.0, 0.62, 21, 70.0, -10.0, 0.0, 0.05, 16, 12),
    "w22_a63_r0.83_0.9x2.5": ("0.9x2.5", 63.0, 0.83, 22, -55.0, 35.0, 6.0, 0.30, 17, 11),
    "w23_a52_r0.7_1.2x3": ("1.2x3", 52.0, 0.70, 23, 120.0, 0.0, -3.0, 0.20, 16, 12),
    "w24_a36_r0.88_0.6x1.5": ("0.6x1.5", 36.0, 0.88, 24, 85.0, -40.0, 0.0, 0.25, 16, 12),
    "w25_a69_r0.66_0.8x2": ("0.8x2", 69.0, 0.66, 25, 160.0, 20.0, 8.0, 0.15, 16, 12),
    "w26_a45_r0.6_1.0x3": ("1.0x3", 45.0, 0.60, 26, -80.0, -25.0, 0.0, 0.35, 15, 14),
    "w27_a58_r0.77_0.7x1.75": ("0.7x1.75", 58.0, 0.77, 27, 5.0, 50.0, -6.0, 0.10, 16, 12),
    "w28_a39_r0.72_0.9x2.5": ("0.9x2.5", 39.0, 0.72, 28, 50.0, -5.0, 0.0, 0.28, 14, 10),
    "w29_a55_r0.9_0.8x2": ("0.8x2", 55.0, 0.90, 29, -100.0, 10.0, 3.0, 0.22, 16, 12),
    "w30_a66_r0.8_1.2x3": ("1.2x3", 66.0, 0.80, 30, 30.0, -35.0, 0.0, 0.12, 16, 12),
    "w31_a48_r0.6_0.6x1.5": ("0.6x1.5", 48.0, 0.60, 31, -150.0, 0.0, 5.0, 0.18, 18, 13),
    "w32_a61_r0.68_1.0x3": ("1.0x3", 61.0, 0.68, 32, 100.0, 45.0, -8.0, 0.08, 16, 12),
}
#: a cheap cross-section of both sets (each voxel size class, a wide shallow daughter)
QUICK = ["a50_r0.75_0.8x2", "a40_r0.8_1.0x3", "w24_a36_r0.88_0.6x1.5", "w30_a66_r0.8_1.2x3"]
SETS = {"old": list(STACKS), "wide": list(WIDE), "all": list(STACKS) + list(WIDE)}


def stack_params(name):
    """The keyword arguments of ``make_synthetic_stack('ybranch', ...)`` for a named stack."""
    if name in STACKS:
        vk, angle, ratio, seed, direction, roll, *rest = STACKS[name]
        elevation, dim, lumen_r, wall = (rest[0] if rest else 0.0), 0.1 + 0.02 * seed, 16, 12
    else:
        vk, angle, ratio, seed, direction, roll, elevation, dim, lumen_r, wall = WIDE[name]
    voxel, shape = VOXELS[vk]
    return dict(
        shape=shape, voxel_size_um=voxel, lumen_radius_um=float(lumen_r),
        wall_thickness_um=float(wall), angle_deg=direction, elevation_deg=elevation,
        branch_angle_deg=angle, branch_ratio=ratio, branch_roll_deg=roll,
        dark_cell_fraction=dim, n_wall_specks=10, n_lumen_specks=4, seed=seed,
    )


def make_stack(name):
    return make_synthetic_stack("ybranch", **stack_params(name))


def _truth_loops(lumen):
    from skimage.measure import find_contours

    from airwayimg.reconstruct.types import Loop

    out = []
    for sl in lumen:
        hi = np.array(sl.shape) - 1
        row = []
        for c in find_contours(np.pad(sl, 1).astype(float), 0.5):
            rc = c[:-1] - 1
            row.append(Loop(np.clip(rc, 0, hi), "apical",
                            np.any((rc < 0) | (rc > hi), axis=1)))
        out.append(row)
    return out


def _pipeline_masks(stack, name, cache_dir):
    """The pipeline's lumen and outer masks and loops of a stack (cached by name)."""
    import pickle
    from pathlib import Path

    path = Path(cache_dir) / f"{name}.pkl" if cache_dir else None
    if path is not None and path.exists():
        with open(path, "rb") as fh:
            return pickle.load(fh)
    from airwayimg.reconstruct.pipeline import reconstruct_stack

    rec = reconstruct_stack(stack.image, voxel_size_um=stack.voxel_size_um, seed=0)
    got = (rec.lumen, rec.outer, rec.loops_by_slice)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump(got, fh)
        tmp.replace(path)
    return got


def ours(loops, lumen, outer, voxel):
    from airwayimg.reconstruct.axis import compute_axis

    t0, c0 = time.perf_counter(), time.process_time()
    axis, _ = compute_axis(loops, lumen, outer, voxel_size_um=voxel)
    sec, cpu = time.perf_counter() - t0, time.process_time() - c0
    branches = [axis.branch(b).points_um for b in range(axis.n_branches)]
    radii = [axis.branch_medians(b)["lumen_radius_um"] for b in range(axis.n_branches)]
    bps = axis.tree.nodes_um[[t == "branch point" for t in axis.tree.node_types]]
    return branches, radii, bps, sec, cpu


def skeleton_tree(lumen, voxel, prune_um):
    from skan import Skeleton, summarize
    from skimage.morphology import skeletonize

    t0, c0 = time.perf_counter(), time.process_time()
    skel = skeletonize(lumen)
    sk = Skeleton(skel, spacing=voxel)
    table = summarize(sk, separator="_")
    # one pass: drop junction-to-end spurs shorter than the lumen radius
    spur = (table["branch_type"] == 1) & (table["branch_distance"] < prune_um)
    keep = np.flatnonzero(~spur.to_numpy())
    branches = [sk.path_coordinates(int(i))[:, ::-1] * np.asarray(voxel)[::-1] for i in keep]
    deg = np.asarray(sk.degrees)
    junction_px = np.flatnonzero(deg >= 3)
    coords = np.asarray(sk.coordinates)[junction_px] * np.asarray(voxel)
    # merge touching junction pixels into one node each
    bps = []
    for c in coords[:, ::-1]:
        if not any(np.linalg.norm(c - q) < 3 * max(voxel) for q in bps):
            bps.append(c)
    sec, cpu = time.perf_counter() - t0, time.process_time() - c0
    return (branches, [float("nan")] * len(branches), np.asarray(bps).reshape(-1, 3), sec,
            cpu)


def mask_radii(stack, lumen):
    """Per truth branch, the median radius (sqrt(area / pi)) of ``lumen``'s sections
    perpendicular to the truth axis, two outer radii or more from the branch point:
    what a faithful measurement of that mask gives (its difference from the truth is
    the segmentation's)."""
    from airwayimg.reconstruct.axis.polyline import _tangents
    from airwayimg.reconstruct.axis.sections import _Field, _measure

    voxel = stack.voxel_size_um
    fld = _Field(lumen, voxel, (0, 0, 0), lumen.shape, lumen.shape)
    bp = np.asarray(stack.tree["nodes"][1]["xyz_um"])
    out = []
    for b in stack.tree["branches"]:
        line = stack.branch_points_um(b["branch_id"])
        far = np.linalg.norm(line - bp, axis=1) > 2 * stack.outer_radius_um
        r_t = b["lumen_radius_um"]
        sec = _measure(fld, line[far], _tangents(line)[far], half_um=1.6 * r_t + 2,
                       step_um=max(min(voxel), r_t / 16), search_um=r_t, smooth_um=0.0,
                       max_half_um=4 * r_t)
        r = np.sqrt(sec.area / np.pi)
        out.append(float(np.nanmedian(r)) if np.isfinite(r).any() else float("nan"))
    return out


def score(stack, branches, radii, bps, mask_r=None):
    truth_bp = np.asarray(stack.tree["nodes"][1]["xyz_um"])
    zone = stack.outer_radius_um
    r = stack.lumen_radius_um
    tb = {b["branch_id"]: stack.branch_points_um(b["branch_id"]) for b in stack.tree["branches"]}
    pts = np.concatenate(branches) if branches else np.zeros((0, 3))
    row = {}
    d_all = np.stack([polyline_distance(pts, tb[k]) for k in tb]) if len(pts) else None
    for k, line in tb.items():
        cov = np.min([polyline_distance(line, b) for b in branches], axis=0) if branches \
            else np.full(len(line), np.inf)
        row[f"cov{k}"] = float(np.mean(cov <= 5.0))
        if d_all is None:
            row[f"mean{k}"] = row[f"max{k}"] = float("nan")
            continue
        mine = (np.argmin(d_all, axis=0) == list(tb).index(k)) & (
            np.linalg.norm(pts - truth_bp, axis=1) > zone)
        d = d_all[list(tb).index(k)][mine]
        row[f"mean{k}"] = float(d.mean()) if d.size else float("nan")
        row[f"max{k}"] = float(d.max()) if d.size else float("nan")
    row["bp"] = float(np.min(np.linalg.norm(bps - truth_bp, axis=1))) if len(bps) else np.inf
    spurious = 0
    for b in branches:
        far = np.min([polyline_distance(b, tb[k]) for k in tb], axis=0) > 5.0
        seg = np.linalg.norm(np.diff(b, axis=0), axis=1)
        if (seg * far[1:]).sum() > r:
            spurious += 1
    row["spur"] = spurious
    dr = []
    for k, line in tb.items():
        med = [np.median(polyline_distance(b, line)) for b in branches]
        j = int(np.argmin(med)) if med else -1
        truth_r = stack.tree["branches"][k]["lumen_radius_um"]
        dr.append(100 * (radii[j] / truth_r - 1) if j >= 0 else float("nan"))
    row["dR%"] = float(np.nanmax(np.abs(dr))) if np.isfinite(dr).any() else float("nan")
    if mask_r is not None:
        # against the mask's own radius on the truth axis (the measurement's error)
        dm = []
        for k, line in tb.items():
            med = [np.median(polyline_distance(b, line)) for b in branches]
            j = int(np.argmin(med)) if med else -1
            dm.append(100 * (radii[j] / mask_r[k] - 1) if j >= 0 else float("nan"))
        row["dRm%"] = float(np.nanmax(np.abs(dm))) if np.isfinite(dm).any() else float("nan")
        row["mask%"] = float(np.nanmax(np.abs([100 * (m / stack.tree["branches"][k][
            "lumen_radius_um"] - 1) for k, m in enumerate(mask_r)])))
    return row


def _or_inf(values):
    return [v if np.isfinite(v) else np.inf for v in values]


#: The targets, each a test of one scored row (a branch without a figure, not found,
#: fails)
TARGETS = {
    "covered>=90%": lambda r: min(r["cov0"], r["cov1"], r["cov2"]) >= 0.9,
    "mean<=1": lambda r: max(_or_inf([r["mean0"], r["mean1"], r["mean2"]])) <= 1.0,
    "max<=3": lambda r: max(_or_inf([r["max0"], r["max1"], r["max2"]])) <= 3.0,
    "bp<=3": lambda r: r["bp"] <= 3.0,
    "no spur": lambda r: r["spur"] == 0,
    "radius<=3%": lambda r: r["dR%"] <= 3.0,
    "radius<=3% of the mask's": lambda r: r.get("dRm%", np.nan) <= 3.0,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mask", choices=["pipeline", "truth"], default="pipeline")
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    ap.add_argument("--set", choices=list(SETS), default="old",
                    help="old: the first twelve stacks; wide: twelve more of other seeds, "
                         "voxel sizes, dim-cell fractions, radii and orientations; all: both")
    ap.add_argument("--only", nargs="+", choices=SETS["all"])
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--no-peer", action="store_true", help="score our tree only")
    ap.add_argument("--cache", metavar="DIR",
                    help="keep each stack's pipeline masks here (reused by later runs: the "
                         "centre-line methods re-scored without re-segmenting)")
    args = ap.parse_args(argv)
    try:
        if not args.no_peer:
            import skan  # noqa: F401
    except ImportError:
        print("bench_branched: the skeleton peer needs skan: pip install \"airwayimg[bench]\"",
              file=sys.stderr)
        return 2
    names = args.only or (QUICK if args.quick else SETS[args.set])
    rows = []
    cols = ["cov0", "cov1", "cov2", "mean0", "max0", "mean1", "max1", "mean2", "max2", "bp",
            "spur", "dR%", "dRm%", "mask%", "s", "cpu_s"]
    print(f"mask: {args.mask}; ours first, then the skeleton tree (skan)")
    print(f"{'stack':20s} {'method':8s} " + " ".join(f"{c:>6s}" for c in cols))
    for name in names:
        stack = make_stack(name)
        voxel = stack.voxel_size_um
        if args.mask == "truth":
            lumen = stack.lumen_mask
            outer = lumen | stack.wall_mask
            loops = _truth_loops(lumen)
        else:
            lumen, outer, loops = _pipeline_masks(stack, name, args.cache)
            lumen, outer = np.asarray(lumen, bool), np.asarray(outer, bool)
        from scipy import ndimage

        lab, n = ndimage.label(lumen)
        main_lumen = lab == np.argmax(np.bincount(lab.ravel())[1:]) + 1 if n > 1 else lumen
        mask_r = mask_radii(stack, lumen)
        for method in ("ours",) if args.no_peer else ("ours", "skeleton"):
            try:
                if method == "ours":
                    got = ours(loops, lumen, outer, voxel)
                else:
                    got = skeleton_tree(main_lumen, voxel, stack.lumen_radius_um)
                row = {"stack": name, "method": method, **score(stack, *got[:3], mask_r),
                       "s": got[3], "cpu_s": got[4]}
            except Exception as exc:  # a failed run is a row, not the end of the table
                row = {"stack": name, "method": method, "error": str(exc)}
            rows.append(row)
            if "error" in row:
                print(f"{name:20s} {method:8s} failed: {row['error']}")
                continue
            print(f"{name:20s} {method:8s} " + " ".join(
                f"{row[c]:6.2f}" if isinstance(row[c], float) else f"{row[c]:6d}" for c in cols),
                flush=True)
    print("\ntargets met (stacks):")
    for method in ("ours",) if args.no_peer else ("ours", "skeleton"):
        mine = [r for r in rows if r["method"] == method and "error" not in r]
        checks = TARGETS
        print(f"  {method:8s} " + ", ".join(
            f"{k} {sum(bool(f(r)) for r in mine)}/{len(names)}" for k, f in checks.items()))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"mask": args.mask, "rows": rows}, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
