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

os.environ["NUMBA_NUM_THREADS"] = "1"  # one thread (the kernels are serial anyway)

import statistics
import time

import numpy as np
from scipy import ndimage as ndi

from airwayimg.reconstruct import sticks
from airwayimg.reconstruct.sticks import stick_filter, stick_offsets
from airwayimg.testing import grid_stick_filter_reference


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
    """Median wall time and median CPU time (s) of ``fn()`` after ``warmup`` calls.

    The CPU time (``time.process_time``) is the fairer figure on a shared machine.
    """
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def naive_opencv(mask, length_px=(25.0, 30.0)):
    """The naive grid form: one OpenCV dilation per offset (for comparison)."""
    import cv2

    h, w = mask.shape
    r = int(np.floor(length_px[1]))
    pm = np.zeros((h + 2 * r, w + 2 * r), dtype=np.uint8)
    pm[r : r + h, r : r + w] = mask
    out = np.zeros((h, w), dtype=np.uint8)
    m8 = mask.astype(np.uint8)
    for dr, dc in stick_offsets(length_px):
        acc = m8 & pm[r + dr : r + dr + h, r + dc : r + dc + w]
        path = sticks.rasterize_stick(dr, dc)
        # cv2.dilate: out(x) = max over k(y) = 1 of acc(x + y - anchor); we want the
        # max over the stick's pixels q of acc(x - q), so k(anchor - q) = 1
        k = np.zeros((2 * r + 1, 2 * r + 1), dtype=np.uint8)
        k[r - path[:, 0], r - path[:, 1]] = 1
        out |= cv2.dilate(acc, k, anchor=(r, r), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool)


def iou(a, b):
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else np.logical_and(a, b).sum() / u


def main():
    mask, wall = realistic_slice()
    print(
        f"slice 512 x 512, white fraction {mask.mean():.3f}, numba threads "
        f"{os.environ.get('NUMBA_NUM_THREADS')}"
    )
    k = stick_offsets().shape[0]
    prog = sticks._grid_program(25.0, 30.0)
    n_ops = prog.qr.size
    n_px = sum(sticks.rasterize_stick(*o).shape[0] for o in stick_offsets())
    print(f"offsets K = {k}; shifted ORs: {n_ops} (+ {2 * k} AND maps) vs {n_px} naive")

    def show(label, t, unit="ms"):
        f = 1e3 if unit == "ms" else 1.0
        print(f"{label:<22}: {f * t[0]:8.2f} {unit} / slice (CPU {f * t[1]:8.2f} {unit})")

    show("grid (25, 30)", timeit(lambda: stick_filter(mask), repeat=21))
    show("grid, all-white", timeit(lambda: stick_filter(np.ones((512, 512), bool)), repeat=11))
    show("naive OpenCV dilations", timeit(lambda: naive_opencv(mask), repeat=5))
    show("numpy reference", timeit(lambda: grid_stick_filter_reference(mask), repeat=3))
    grid = stick_filter(mask)
    assert np.array_equal(grid, grid_stick_filter_reference(mask))
    assert np.array_equal(grid, naive_opencv(mask))

    show("Monte-Carlo 1e7", timeit(lambda: stick_filter(mask, method="montecarlo", seed=1),
                                   repeat=5), unit="s")  # fmt: skip
    rng = np.random.default_rng(0)
    buf = np.empty((sticks._MC_CHUNK, 4))

    def draw():  # the same chunked draws the Monte-Carlo form makes
        for _ in range(-(-(10**7) // sticks._MC_CHUNK)):
            rng.random(out=buf)

    show("  of which 4e7 uniforms", timeit(draw, repeat=3), unit="s")

    print("grid cost vs stick length:")
    for lp in [(5.0, 6.0), (10.0, 12.0), (25.0, 30.0), (50.0, 60.0)]:
        t = timeit(lambda lp=lp: stick_filter(mask, length_px=lp), repeat=7)
        kk = stick_offsets(lp).shape[0]
        ops = sticks._grid_program(*lp).qr.size
        print(
            f"  length {lp!s:<12}: K = {kk:5d} offsets, {ops:6d} shifted ORs, "
            f"{1e3 * t[0]:8.2f} ms / slice (CPU {1e3 * t[1]:8.2f} ms)"
        )

    tissue = ndi.binary_dilation(wall, iterations=3)
    print("Monte-Carlo vs grid (seed 1):")
    for n in [1e6, 1e7, 3e7, 1e8]:
        mc = stick_filter(mask, method="montecarlo", n_sticks=n, seed=1)
        assert not (mc & ~grid).any()
        per_pair = n / (512 * 512 * k)
        print(
            f"  N = {n:7.0e}: samples per (start, offset) pair {per_pair:6.3f}; "
            f"IoU in tissue {iou(mc & tissue, grid & tissue):.4f}, "
            f"whole slice {iou(mc, grid):.4f}, outside tissue "
            f"{(grid & ~tissue).sum()} grid px vs {(mc & ~tissue).sum()} MC px"
        )


if __name__ == "__main__":
    main()
