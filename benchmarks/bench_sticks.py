"""Speed and accuracy of the stick filter on a realistic 512 x 512 slice.

Run ``python benchmarks/bench_sticks.py``.  Prints, on one thread (median of
several runs after a warm-up):

- ms per slice of the grid form (fast bit-packed kernel) and of the numpy
  reference, and s per slice of the Monte-Carlo form with 1e7 sticks;
- the number of grid offsets and of shifted ORs the kernel does;
- how the grid cost grows with the stick length (number of directions);
- IoU(Monte-Carlo, grid) inside the tissue (truth wall dilated by 3 px) and
  in the whole slice, for 1e6 ... 1e8 sticks.

The slice is the middle slice of ``airwayimg.synthetic.make_synthetic_stack``
('straight', 512 x 512), thresholded low (keeps dim cells and noise specks);
when that module is missing, an annulus with dim patches and specks.
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy import ndimage as ndi  # noqa: E402

from airwayimg.reconstruct import sticks  # noqa: E402
from airwayimg.reconstruct.sticks import stick_filter, stick_offsets  # noqa: E402


def realistic_slice(seed=0):
    """Return (thresholded mask, truth wall mask) of a 512 x 512 slice."""
    try:
        from airwayimg.synthetic import make_synthetic_stack
    except ImportError:
        make_synthetic_stack = None
    if make_synthetic_stack is not None:
        st = make_synthetic_stack("straight", shape=(3, 512, 512), seed=seed, dtype="float32")
        img = st.image[1].astype(np.float64)
        thr = 0.25  # low: keeps dim cells, lets speckle through (the stick filter's job)
        return img > thr, st.wall_mask[1] | st.corner_mask[1]
    rng = np.random.default_rng(seed)
    rr, cc = np.mgrid[:512, :512]
    rad = np.hypot(rr - 256, cc - 256)
    wall = (rad > 110) & (rad < 130)
    ang = np.arctan2(rr - 256, cc - 256)
    dim = wall & (np.sin(7 * ang) > 0.9) & (rng.random((512, 512)) < 0.7)
    noise = rng.random((512, 512)) < 0.01
    return (wall & ~dim) | noise, wall


def timeit(fn, repeat=7, warmup=1):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def iou(a, b):
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else np.logical_and(a, b).sum() / u


def main():
    mask, wall = realistic_slice()
    print(f"slice 512 x 512, white fraction {mask.mean():.3f}, numba threads "
          f"{os.environ.get('NUMBA_NUM_THREADS')}")
    k = stick_offsets().shape[0]
    prog = sticks._grid_program(25.0, 30.0)
    n_ops = prog.qr.size
    n_px = sum(sticks.rasterize_stick(*o).shape[0] for o in stick_offsets())
    print(f"offsets K = {k}; shifted ORs: {n_ops} (+ {2 * k} AND maps) vs {n_px} naive")

    t_grid = timeit(lambda: stick_filter(mask), repeat=21)
    print(f"grid (25, 30)       : {1e3 * t_grid:7.2f} ms / slice")
    t_full = timeit(lambda: stick_filter(np.ones((512, 512), bool)), repeat=11)
    print(f"grid, all-white     : {1e3 * t_full:7.2f} ms / slice (worst case)")
    t_ref = timeit(lambda: sticks._grid_reference(mask), repeat=3)
    print(f"numpy reference     : {1e3 * t_ref:7.1f} ms / slice")
    grid = stick_filter(mask)
    assert np.array_equal(grid, sticks._grid_reference(mask))

    t_mc = timeit(lambda: stick_filter(mask, method="montecarlo", seed=1), repeat=5)
    print(f"Monte-Carlo 1e7     : {t_mc:7.3f} s / slice")
    rng = np.random.default_rng(0)
    t_rng = timeit(lambda: rng.random((10**7, 4)), repeat=3)
    print(f"  (of which drawing 4e7 uniforms alone: {t_rng:.3f} s)")

    print("grid cost vs stick length:")
    for lp in [(5.0, 6.0), (10.0, 12.0), (25.0, 30.0), (50.0, 60.0)]:
        t = timeit(lambda lp=lp: stick_filter(mask, length_px=lp), repeat=7)
        kk = stick_offsets(lp).shape[0]
        ops = sticks._grid_program(*lp).qr.size
        print(f"  length {lp}: K = {kk:5d} offsets, {ops:6d} shifted ORs, "
              f"{1e3 * t:8.2f} ms / slice")

    tissue = ndi.binary_dilation(wall, iterations=3)
    print("Monte-Carlo vs grid (seed 1):")
    for n in [1e6, 1e7, 3e7, 1e8]:
        mc = stick_filter(mask, method="montecarlo", n_sticks=n, seed=1)
        assert not (mc & ~grid).any()
        per_pair = n / (512 * 512 * k)
        print(f"  N = {n:7.0e}: samples per (start, offset) pair {per_pair:6.3f}; "
              f"IoU in tissue {iou(mc & tissue, grid & tissue):.4f}, "
              f"whole slice {iou(mc, grid):.4f}, outside tissue "
              f"{(grid & ~tissue).sum()} grid px vs {(mc & ~tissue).sum()} MC px")


if __name__ == "__main__":
    main()
