"""Speed and accuracy of the stage-6 surfaces (airwayimg.reconstruct.surfaces).

Run: ``python benchmarks/bench_surfaces.py``. Prints

1. wall time of :func:`surface_from_masks` for the apical (lumen) and basal
   (tissue | lumen) surfaces of 60 x 512 x 512 synthetic truth masks (best of 3);
2. area and volume errors against the analytic truth of the synthetic tubes;
3. area error on a straight cylinder (r = 15 um, along x) for several z steps, of
   this method (shape-based interpolation) and of plain marching cubes at 0.5 on the
   stacked indicator fields.
"""

from __future__ import annotations

import time

import numpy as np
from skimage.measure import marching_cubes, mesh_surface_area

from airwayimg.reconstruct.contours import indicator_field
from airwayimg.reconstruct.surfaces import lumen_volume_um3, surface_from_masks
from airwayimg.synthetic import make_synthetic_stack


def best_of(n, fn):
    times = []
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def bench_synthetic():
    print("== 60 x 512 x 512 synthetic truth masks, voxel (2, 0.8, 0.8) um ==")
    print(
        f"{'geometry':9s} {'apical s':>9s} {'basal s':>8s} {'faces':>8s} "
        f"{'area err':>9s} {'vol err':>8s} {'closed':>6s}"
    )
    for geo in ("straight", "tilted", "banana"):
        st = make_synthetic_stack(
            geo, shape=(60, 512, 512), noise=0.0, n_spots=0, corner_object=False
        )
        sp = st.voxel_size_um
        lumen = st.lumen_mask
        outer = st.lumen_mask | st.wall_mask
        ta, a = best_of(3, lambda m=lumen, sp=sp: surface_from_masks(m, voxel_size_um=sp))
        tb, b = best_of(3, lambda m=outer, sp=sp: surface_from_masks(m, voxel_size_um=sp))
        area_err = a.area_um2 / st.apical_area_um2 - 1
        vol_err = lumen_volume_um3(lumen, voxel_size_um=sp) / st.lumen_volume_um3 - 1
        print(
            f"{geo:9s} {ta:9.3f} {tb:8.3f} {a.n_faces + b.n_faces:8d} "
            f"{100 * area_err:8.2f}% {100 * vol_err:7.2f}% {a.is_closed!s:>6s}"
        )


def bench_cylinder():
    print("\n== straight cylinder r = 15 um along x, dx = dy = 0.8 um: area error ==")
    print(f"{'dz um':>6s} {'this method':>12s} {'plain MC':>9s}   (mean |err| over 5 offsets)")
    r = 15.0
    for dz in (0.8, 1.0, 2.0, 3.0):
        sp = (dz, 0.8, 0.8)
        shape = (int(40 / dz) + 2, 52, 40)
        truth = 2 * np.pi * r * (shape[2] - 1) * sp[2]
        ours, plain = [], []
        for off in (0.0, 0.37, 0.9, 1.3, 1.7):
            z = np.arange(shape[0])[:, None, None] * dz
            y = np.arange(shape[1])[None, :, None] * 0.8
            cz, cy = (shape[0] - 1) * dz / 2 + off, 20.4 + off / 3
            m = np.broadcast_to((z - cz) ** 2 + (y - cy) ** 2 < r * r, shape).copy()
            ours.append(surface_from_masks(m, voxel_size_um=sp).area_um2 / truth - 1)
            v, f, _, _ = marching_cubes(indicator_field(m), 0.5, spacing=sp, allow_degenerate=False)
            plain.append(mesh_surface_area(v, f) / truth - 1)
        print(
            f"{dz:6.1f} {100 * np.mean(np.abs(ours)):11.2f}% {100 * np.mean(np.abs(plain)):8.2f}%"
        )


if __name__ == "__main__":
    bench_synthetic()
    bench_cylinder()
