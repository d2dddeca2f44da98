"""Speed and truth accuracy of the synthetic generator.

Run: ``python benchmarks/bench_synthetic.py``. For each geometry and two sizes it prints
the generation time and the relative difference between the analytic truth (lumen and
wall volume, apical and basal area) and the voxel masks (volume: trapezoid-weighted
voxel count over the box of pixel centres; area: marching cubes on the mask smoothed
by a gaussian of 0.6 x the largest voxel size).
"""

import time

import numpy as np
from scipy import ndimage as ndi
from skimage.measure import marching_cubes, mesh_surface_area

from airwayimg.synthetic import make_synthetic_stack


def trapezoid_volume(mask, spacing):
    w = np.ones(mask.shape)
    for ax in range(3):
        for end in (0, -1):
            sl = [slice(None)] * 3
            sl[ax] = end
            w[tuple(sl)] *= 0.5
    return float((mask * w).sum() * np.prod(spacing))


def mask_area(mask, spacing):
    sigma = [0.6 * max(spacing) / s for s in spacing]
    f = ndi.gaussian_filter(mask.astype(np.float32), sigma=sigma, mode="nearest")
    v, f_, _, _ = marching_cubes(f, 0.5, spacing=spacing)
    return mesh_surface_area(v, f_)


CASES = [
    ("full (60, 512, 512), r 16 + 12 um", dict(shape=(60, 512, 512))),
    ("small (24, 160, 160), r 8 + 6 um",
     dict(shape=(24, 160, 160), lumen_radius_um=8.0, wall_thickness_um=6.0)),
]

if __name__ == "__main__":
    print(f"{'case':36s} {'geometry':9s} {'time s':>7s} {'dV lum':>8s} {'dV wall':>8s} "
          f"{'dA apic':>8s} {'dA bas':>8s}")
    for label, kw in CASES:
        for g in ("straight", "banana", "tilted"):
            t = time.perf_counter()
            s = make_synthetic_stack(g, **kw)
            dt = time.perf_counter() - t
            sp = s.voxel_size_um
            rel = [
                trapezoid_volume(s.lumen_mask, sp) / s.lumen_volume_um3 - 1,
                trapezoid_volume(s.wall_mask, sp) / s.wall_volume_um3 - 1,
                mask_area(s.lumen_mask, sp) / s.apical_area_um2 - 1,
                mask_area(s.wall_mask | s.lumen_mask, sp) / s.basal_area_um2 - 1,
            ]
            print(f"{label:36s} {g:9s} {dt:7.2f} " + " ".join(f"{100 * r:+7.2f}%" for r in rel))
