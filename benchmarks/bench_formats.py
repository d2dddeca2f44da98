"""Opening microscope files: lazy open, one slice, whole stack (time and peak memory).

Run: ``python benchmarks/bench_formats.py [--shape Z Y X]`` (needs ``airwayimg[formats]``
and ome-zarr-py for the OME-Zarr writer). For each format we can write here (OME-Zarr with
one chunk per plane, Imaris IMS, Zeiss CZI) and the same pixels as an uncompressed ImageJ
TIFF, it prints the time and the Python-heap peak (tracemalloc) of

1. ``open_stack`` (metadata only: nothing read),
2. reading one slice of the lazy stack (``np.asarray(stack.data[z])``),
3. ``read_stack`` (the whole stack in memory),

and the peak as a multiple of the stack's size. Timings are noisy on a shared machine.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from airwayimg.io import open_stack, read_stack, write_stack_tiff  # noqa: E402


def _measure(fn):
    tracemalloc.start()
    tracemalloc.reset_peak()
    t = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out, dt, peak


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shape", nargs=3, type=int, default=(64, 1024, 1024))
    args = parser.parse_args(argv)
    from test_formats import write_czi, write_ims, write_ome_zarr

    shape = tuple(args.shape)
    data = np.random.default_rng(0).integers(0, 255, shape, dtype=np.uint8)
    voxel = (2.0, 0.8, 0.8)
    root = Path(tempfile.mkdtemp())
    try:
        files = {}
        files["tiff"] = write_stack_tiff(root / "s.tif", data, voxel_size_um=voxel)
        zarr_path = write_ome_zarr(
            root / "s.ome.zarr", data, axes="zyx", scale=dict(zip("zyx", voxel, strict=True)),
            units={a: "micrometer" for a in "zyx"}, version="0.5",
            chunks=(1, shape[1], shape[2]),
        )
        files["ome-zarr"] = zarr_path
        files["ims"] = write_ims(root / "s.ims", data[None, None], voxel_um=voxel, pad=(0, 0, 0))
        files["czi"] = write_czi(root / "s.czi", data[None, None],
                                 distance_m=tuple(v * 1e-6 for v in voxel))
        mb = data.nbytes / 1e6
        print(f"stack {shape} uint8 = {mb:.0f} MB; peak = Python-heap peak (tracemalloc)")
        print(f"{'format':9s} {'open ms':>8s} {'open MB':>8s} {'slice ms':>9s} {'slice MB':>9s} "
              f"{'read s':>7s} {'read MB':>8s} {'read/stack':>10s}")
        for name, path in files.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                s, t_open, p_open = _measure(lambda p=path: open_stack(p))
                sl, t_sl, p_sl = _measure(lambda s=s: np.asarray(s.data[shape[0] // 2]))
                r, t_read, p_read = _measure(lambda p=path: read_stack(p))
            assert np.array_equal(np.asarray(r.data), data)
            assert np.array_equal(sl, data[shape[0] // 2])
            print(f"{name:9s} {t_open * 1e3:8.1f} {p_open / 1e6:8.1f} {t_sl * 1e3:9.1f} "
                  f"{p_sl / 1e6:9.1f} {t_read:7.2f} {p_read / 1e6:8.1f} {p_read / 1e6 / mb:10.2f}")
        print("(TIFF: uncompressed, memory-mapped, so its read is lazy too and its heap peak ~0)")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
