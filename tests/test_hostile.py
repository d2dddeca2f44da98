"""Hostile and mistaken input for every command: one sentence and exit 2, never a traceback;
refusals before allocating; all-or-nothing outputs; results never mixed; staying inside the
folder; the right diagnosis; implausible data refused.

Every case runs the real command line in-process (``main([...])``) on one small synthetic
stack (``synth --geometry straight --shape 16 128 128``) and checks the exit status, that
stderr is one line without a traceback, and the folder's content before and after. The
signal tests (a real subprocess) are in ``test_interrupts.py``; the fuzz tests of the
readers in ``test_fuzz_readers.py``.
"""

from __future__ import annotations

import contextlib
import hashlib
import io as _io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile

from airwayimg import _limits
from airwayimg.cli import main
from airwayimg.errors import AirwayImgError, OutputError, ParameterError, ResourceLimitError

SHAPE = ("16", "128", "128")


# ---------------------------------------------------------------------------- helpers
def run(*argv):
    """``main(argv)`` in-process: (exit status, stdout, stderr)."""
    o, e = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = main([str(a) for a in argv])
    return rc, o.getvalue(), e.getvalue()


def refused(rc, err, *fragments):
    """Exit 2 with one line on stderr, no traceback, every fragment in it."""
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for f in fragments:
        assert f in err, (f, err)
    return lines[0]


def snapshot(folder) -> dict:
    """Every file and folder under ``folder`` (hidden ones too): path -> digest or 'dir'."""
    folder = Path(folder)
    if not folder.exists():
        return {}
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def no_leftovers(folder):
    """No temporary file, staging folder or lock file anywhere under ``folder``."""
    names = [p.name for p in Path(folder).rglob("*")]
    assert not [n for n in names if ".tmp" in n or "staging" in n or n.endswith(".lock")], names


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    """``synth --out in/s128 --geometry straight --shape 16 128 128`` and one process run
    of it (with --export and --qc) as a read-only reference folder."""
    root = tmp_path_factory.mktemp("hostile")
    s128 = root / "in" / "s128"
    rc, _, err = run("synth", "--out", s128, "--geometry", "straight", "--shape", *SHAPE,
                     "--quiet")
    assert rc == 0, err
    proc = root / "proc"
    rc, _, err = run("process", s128 / "stack.tif", "--out", proc, "--export",
                     proc / "mesh.vtu", "--qc", proc / "qc", "--quiet")
    assert rc == 0, err
    return {"root": root, "S": s128 / "stack.tif", "dir": s128, "proc": proc}


@pytest.fixture
def proc_copy(sample, tmp_path):
    """A writable copy of the reference process folder."""
    d = tmp_path / "proc"
    shutil.copytree(sample["proc"], d)
    return d


# ------------------------------------------------- 1. one sentence, exit 2, no traceback
@pytest.mark.parametrize("voxel", [
    ("2", "1e9", "1e9"), ("1e300", "1e300", "1e300"), ("1e-9", "1e-9", "1e-9"),
    ("2", "1e-300", "1e-300"), ("2", "1e4", "1e4"), ("1e6", "0.8", "0.8"),
])
def test_process_implausible_voxel_size_flag(sample, tmp_path, voxel):
    out = tmp_path / "out"
    rc, _, err = run("process", sample["S"], "--out", out, "--voxel-size", *voxel, "--quiet")
    refused(rc, err, "--voxel-size", "not plausible", "0.01-100 um")
    assert not out.exists()


@pytest.mark.parametrize("voxel", [(2.0, 1e9, 1e9), (1e6, 0.8, 0.8), (2.0, 1e-300, 1e-300)])
def test_process_implausible_voxel_size_in_ome_metadata(sample, tmp_path, voxel):
    data = tifffile.imread(sample["S"])
    p = tmp_path / "ome.ome.tif"
    tifffile.imwrite(p, data, ome=True, metadata={
        "axes": "ZYX", "PhysicalSizeZ": voxel[0], "PhysicalSizeY": voxel[1],
        "PhysicalSizeX": voxel[2]})
    out = tmp_path / "out"
    rc, _, err = run("process", p, "--out", out, "--quiet")
    refused(rc, err, str(p), "voxel size in its metadata", "not plausible", "--voxel-size")
    assert not out.exists()


def test_process_stick_length_beyond_any_field(sample, tmp_path):
    rc, _, err = run("process", sample["S"], "--out", tmp_path / "o", "--stick-length", "1e6",
                     "1e6", "--quiet")
    refused(rc, err, "stick length given, 1e+06 px", "128 px limit")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("cmd", ["process", "synth", "model"])
def test_negative_seed(sample, tmp_path, cmd):
    out = tmp_path / "o"
    argv = {"process": ["process", sample["S"]], "synth": ["synth", "--shape", *SHAPE],
            "model": ["model", "--steps", "2"]}[cmd]
    rc, _, err = run(*argv, "--out", out, "--seed", "-1", "--quiet")
    refused(rc, err, "seed must be")
    assert not out.exists()


def test_compressed_tiff_cut_short(sample, tmp_path):
    data = sample["S"].read_bytes()  # synth writes zlib-compressed ImageJ TIFFs
    for frac in (0.1, 0.5, 0.97):
        p = tmp_path / f"cut{frac}.tif"
        p.write_bytes(data[: int(len(data) * frac)])
        rc, _, err = run("process", p, "--out", tmp_path / "o", "--quiet")
        refused(rc, err, str(p), "is truncated")
    assert not (tmp_path / "o").exists()


def test_model_geometry_beyond_any_tube(proc_copy, tmp_path):
    g = json.loads((proc_copy / "geometry.json").read_text())
    g.pop("tree", None)  # one tube: the model takes the top-level length and circumference
    g.update(axis_length_um=1e300, mid_wall_circumference_um=1e300)
    geo = tmp_path / "g.json"
    geo.write_text(json.dumps(g))
    rc, _, err = run("model", "--geometry", geo, "--out", tmp_path / "m", "--quiet")
    refused(rc, err, str(geo), "axis_length_um", "not a plausible tube dimension")
    assert not (tmp_path / "m").exists()


def test_report_text_in_a_number_column(proc_copy):
    axis = pd.read_csv(proc_copy / "axis.csv")
    axis["lumen_radius_um"] = axis["lumen_radius_um"].astype(object)
    axis.loc[3, "lumen_radius_um"] = "abc"
    axis.to_csv(proc_copy / "axis.csv", index=False)
    before = snapshot(proc_copy)
    rc, _, err = run("report", proc_copy, "--quiet", "--no-3d")  # geometry.json records it
    refused(rc, err, "axis.csv", "is not the file its folder's geometry.json records")
    g = json.loads((proc_copy / "geometry.json").read_text())
    g.pop("output_files")  # a folder written before the record: the cell itself is named
    (proc_copy / "geometry.json").write_text(json.dumps(g))
    before = snapshot(proc_copy)
    rc, _, err = run("report", proc_copy, "--quiet", "--no-3d")
    refused(rc, err, "axis.csv", "data row 4, column 'lumen_radius_um'", "'abc' is not a number")
    assert snapshot(proc_copy) == before


@pytest.mark.parametrize("flags, fragment", [
    (["--angle", "nan"], "angle_deg"),
    (["--seed", "-1"], "seed must be"),
    (["--voxel-size", "1e9", "1", "1"], "not plausible"),
    (["--voxel-size", "1e-9", "1e-9", "1e-9"], "not plausible"),
    (["--shape", "100000", "100000", "100000"], "of memory"),
    (["--shape", "16", "-5", "128"], "shape must be"),
    (["--n-spindles", "1000000000"], "limit of 100000"),
])
def test_synth_bad_flags(tmp_path, flags, fragment):
    argv = ["synth", "--out", tmp_path / "s", "--geometry", "straight", "--quiet"]
    if "--shape" not in flags:
        argv += ["--shape", *SHAPE]
    rc, _, err = run(*argv, *flags)
    refused(rc, err, fragment)
    assert not (tmp_path / "s").exists()


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    """``synth --frames 3`` (12 x 64 x 64 per frame)."""
    root = tmp_path_factory.mktemp("series")
    rc, _, err = run("synth", "--out", root / "t", "--geometry", "straight", "--shape", "12",
                     "64", "64", "--frames", "3", "--quiet")
    assert rc == 0, err
    return root / "t" / "stack.tif"


@pytest.mark.parametrize("flags, fragment", [
    (["--frame-interval", "1e300"], "1e+300 min, is not plausible (outside 1e-06-10000 min)"),
    (["--frame-interval", "nan"], "must be a number of minutes > 0"),
    (["--frames", "2:1"], "does not select frames of a series of 3 frames"),
    (["--frames", "0:99"], "does not select frames"),
    (["--voxel-size", "2", "1e9", "1e9"], "not plausible"),
    (["--qc", "QC", "--qc-slices", "40"], "--qc-slices 40 is outside the stack's slices 0..11"),
])
def test_time_lapse_bad_flags_refused_before_any_frame(series, tmp_path, flags, fragment):
    out = tmp_path / "o"
    flags = [str(out / "qc") if f == "QC" else f for f in flags]
    rc, _, err = run("process", series, "--out", out, *flags, "--quiet")
    refused(rc, err, fragment)
    assert not out.exists()


def test_implausible_frame_interval_in_metadata_and_synth(tmp_path):
    p = tmp_path / "t.tif"
    tifffile.imwrite(p, np.zeros((3, 4, 32, 32), np.uint8), imagej=True,
                     metadata={"axes": "TZYX", "finterval": 1e300, "spacing": 2.0})
    rc, _, err = run("process", p, "--out", tmp_path / "o", "--voxel-size", "2", "0.8", "0.8",
                     "--quiet")
    refused(rc, err, str(p), "ImageJ finterval", "is not plausible", "--frame-interval")
    assert not (tmp_path / "o").exists()
    rc, _, err = run("synth", "--out", tmp_path / "s", "--frames", "3", "--shape", "8", "32",
                     "32", "--frame-interval", "1e300", "--quiet")
    refused(rc, err, "is not plausible")
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["model-sweep", "--seeds", "100000000"], "limit of 10000 runs"),
    (["model-sweep", "--stretch", *map(str, range(2000))], "= 20000 runs, above the limit"),
    (["model-sweep", "--first-seed", "-1"], "seed must be"),
    (["model-sweep", "--stretch", "nan"], "stretch must"),
    (["model-sweep", "--workers", "0"], "--workers must"),
    (["model", "--stretch", "1e308"], "stretch must lie in [-10000.0, 10000.0]"),
])
def test_model_and_sweep_bad_flags_refused_before_running(tmp_path, argv, fragment):
    rc, _, err = run(*argv, "--out", tmp_path / "o", "--quiet")
    refused(rc, err, fragment)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flags, fragment", [
    (["--seed", "-1"], "seed must be"),
    (["--voxel-size", "2", "1e9", "1e9"], "not plausible"),
    (["--workers", "0"], "--workers must"),
])
def test_batch_bad_flags_refused_before_any_stack(sample, tmp_path, flags, fragment):
    pytest.importorskip("distributed", reason="batch needs the dask extra")
    rc, _, err = run("batch", sample["S"], "--out", tmp_path / "o", *flags, "--quiet")
    refused(rc, err, fragment)
    assert not (tmp_path / "o").exists()


def test_argparse_errors_are_one_line(tmp_path):
    for argv in (["process"], ["process", "x.tif", "--seed", "abc"], ["synth"],
                 ["model", "--steps", "1.5"]):
        with pytest.raises(SystemExit) as exc, contextlib.redirect_stderr(_io.StringIO()) as e:
            main(argv)
        assert exc.value.code == 2
        assert len(e.getvalue().strip().splitlines()) == 1, e.getvalue()


# ----------------------------------------- 2. bounded time and memory: refused up front
def test_fine_pixels_refused_before_the_stick_filter(sample, tmp_path):
    rc, _, err = run("process", sample["S"], "--out", tmp_path / "o", "--voxel-size", "2",
                     "0.05", "0.05", "--quiet")
    refused(rc, err, "480 px", "128 px limit", "bin the stack")


def test_axis_spacing_refused_by_station_count(sample, tmp_path):
    rc, _, err = run("process", sample["S"], "--out", tmp_path / "o", "--axis-spacing", "1e-6",
                     "--quiet")
    refused(rc, err, "stations", f"limit of {_limits.AXIS_STATIONS_MAX}", "--axis-spacing")


def test_monte_carlo_stick_count_refused(sample, tmp_path):
    rc, _, err = run("process", sample["S"], "--out", tmp_path / "o", "--stick-method",
                     "montecarlo", "--n-sticks", "1e15", "--quiet")
    refused(rc, err, "--n-sticks 1e+15", "limit of 1e+09")


@pytest.mark.parametrize("length, height, fragment", [
    (1e5, 1e5, "9.82e+07 cells"),  # ~1e8 cells (the 1e12 of a bigger tube is refused too)
    (3e4, 4e3, "1.18e+06 cells"),
])
def test_model_cell_count_refused(tmp_path, length, height, fragment):
    geo = tmp_path / "g.json"
    geo.write_text(json.dumps({"axis_length_um": length, "mid_wall_circumference_um": height}))
    rc, _, err = run("model", "--geometry", geo, "--out", tmp_path / "m", "--quiet")
    refused(rc, err, fragment, f"limit of {_limits.MODEL_CELLS_MAX}")


def test_model_growth_and_steps_refused(tmp_path):
    rc, _, err = run("model", "--division-rate", "1000", "--out", tmp_path / "m", "--quiet")
    refused(rc, err, "would reach about", "--division-rate")
    rc, _, err = run("model", "--steps", "100000000", "--out", tmp_path / "m", "--quiet")
    refused(rc, err, "steps are above the model's limit")


def _inflate_tiff(src: Path, dst: Path, width: int, height: int) -> None:
    """Copy a TIFF and rewrite every page's ImageWidth/ImageLength: a small file whose
    header declares a huge stack."""
    data = bytearray(src.read_bytes())
    with tifffile.TiffFile(src) as tf:
        order = tf.byteorder
        for page in tf.pages:
            for name, value in (("ImageWidth", width), ("ImageLength", height)):
                tag = page.tags[name]
                fmt = {3: "H", 4: "I"}[int(tag.dtype)]
                data[tag.valueoffset: tag.valueoffset + (2 if fmt == "H" else 4)] = \
                    np.array([value], dtype=order + fmt).tobytes()
    dst.write_bytes(bytes(data))


def test_header_declaring_a_huge_stack_refused_before_reading(sample, tmp_path, monkeypatch):
    monkeypatch.setenv(_limits.MEMORY_LIMIT_ENV, "4G")
    big = tmp_path / "big.tif"
    _inflate_tiff(sample["S"], big, 20000, 20000)  # 16 x 20000 x 20000 declared, 240 kB file
    rc, _, err = run("process", big, "--out", tmp_path / "o", "--quiet")
    line = refused(rc, err, str(big))
    assert "of memory" in line or "truncated" in line, line
    from airwayimg.io import read_stack

    with pytest.raises(AirwayImgError):
        read_stack(big)


def test_memory_limit_refuses_a_run_that_does_not_fit(sample, tmp_path, monkeypatch):
    monkeypatch.setenv(_limits.MEMORY_LIMIT_ENV, "1M")  # the 262 144-voxel stack needs ~6 MB
    rc, _, err = run("process", sample["S"], "--out", tmp_path / "o", "--quiet")
    refused(rc, err, "16 x 128 x 128", "of memory", "AIRWAYIMG_MEMORY_LIMIT=1M")
    assert not (tmp_path / "o").exists()
    monkeypatch.setenv(_limits.MEMORY_LIMIT_ENV, "lots")
    rc, _, err = run("process", sample["S"], "--out", tmp_path / "o", "--quiet")
    refused(rc, err, "is not a size")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_fifo_and_device_refused_not_read(tmp_path, proc_copy):
    fifo = tmp_path / "pipe.tif"
    os.mkfifo(fifo)
    rc, _, err = run("process", fifo, "--out", tmp_path / "o", "--quiet")
    refused(rc, err, "FIFO")
    if Path("/dev/zero").exists():
        rc, _, err = run("process", "/dev/zero", "--out", tmp_path / "o", "--quiet")
        refused(rc, err, "a device")
    spindle_fifo = tmp_path / "spindles.csv"
    os.mkfifo(spindle_fifo)
    rc, _, err = run("angles", proc_copy, spindle_fifo, "--quiet")
    refused(rc, err, "FIFO")
    geo_fifo = tmp_path / "geometry.json"
    os.mkfifo(geo_fifo)
    rc, _, err = run("model", "--geometry", geo_fifo, "--out", tmp_path / "m", "--quiet")
    refused(rc, err, "FIFO")
    for flag in ("--geometry", "--match-angles"):  # (the second one used to wait for ever)
        rc, _, err = run("model-sweep", flag, geo_fifo, "--out", tmp_path / "m", "--quiet")
        refused(rc, err, "FIFO")
    import importlib.util

    if importlib.util.find_spec("distributed") is not None:  # batch needs the dask extra
        rc, _, err = run("batch", fifo, "--out", tmp_path / "b", "--quiet")
        refused(rc, err, "is a FIFO (named pipe), not a stack file or folder")
    assert not (tmp_path / "m").exists() and not (tmp_path / "b").exists()


def test_grid_stick_filter_in_interruptible_chunks_gives_the_same_mask(monkeypatch):
    from airwayimg.reconstruct import sticks

    rng = np.random.default_rng(3)
    mask = rng.random((96, 80)) < 0.35
    whole = sticks.stick_filter(mask, length_px=(12, 15))
    monkeypatch.setattr(sticks, "_GRID_CHUNK_WORD_OPS", 64)  # hundreds of kernel calls
    prog = sticks._grid_program(12.0, 15.0)
    assert len(sticks._grid_chunks(prog, 200)) > 50
    np.testing.assert_array_equal(sticks.stick_filter(mask, length_px=(12, 15)), whole)


def test_cancelled_pool_stops_its_running_tasks():
    import threading
    import time

    from airwayimg._interrupt import check_cancelled, thread_pool

    started = threading.Event()

    def long_task(_):
        started.set()
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 30:
            check_cancelled()
            time.sleep(0.001)
        return "finished"

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt), thread_pool(2) as pool:
        results = pool.map(long_task, range(8))
        started.wait(5)
        raise KeyboardInterrupt
        next(results)
    assert time.perf_counter() - t0 < 5  # the two running tasks stopped, six never ran


# ------------------------------------------------------------------ 3. all or nothing
def test_export_onto_an_existing_folder(sample, proc_copy):
    before = snapshot(proc_copy)
    (proc_copy / "mesh_dir.vtu").mkdir()
    rc, _, err = run("process", sample["S"], "--out", proc_copy, "--export",
                     proc_copy / "mesh_dir.vtu", "--quiet")
    refused(rc, err, "mesh_dir.vtu is a folder")
    (proc_copy / "mesh_dir.vtu").rmdir()
    assert snapshot(proc_copy) == before
    no_leftovers(proc_copy)


def test_geometry_json_is_a_folder(sample, tmp_path):
    out = tmp_path / "out"
    (out / "geometry.json").mkdir(parents=True)
    before = snapshot(out)
    rc, _, err = run("process", sample["S"], "--out", out, "--quiet")
    refused(rc, err, "geometry.json is a folder")
    assert snapshot(out) == before  # neither contours.csv nor axis.csv was published
    no_leftovers(out)


def test_angles_plot_onto_a_folder(sample, proc_copy):
    (proc_copy / "plot.png").mkdir()
    before = snapshot(proc_copy)
    rc, _, err = run("angles", proc_copy, sample["dir"] / "spindles.csv", "--plot",
                     proc_copy / "plot.png", "--quiet")
    refused(rc, err, "plot.png is a folder")
    assert snapshot(proc_copy) == before
    no_leftovers(proc_copy)


def test_model_cells_final_is_a_folder(tmp_path):
    out = tmp_path / "m"
    (out / "cells_final.vtk").mkdir(parents=True)
    before = snapshot(out)
    rc, _, err = run("model", "--steps", "3", "--out", out, "--quiet")
    refused(rc, err, "cells_final.vtk is a folder")
    assert snapshot(out) == before
    no_leftovers(out)


def test_failure_after_staging_publishes_nothing(tmp_path):
    """A failure while the result is being staged leaves no file and no folder."""
    from airwayimg.io import OutputBatch, write_csv

    out = tmp_path / "new" / "deeper"
    with pytest.raises(RuntimeError), OutputBatch(out, result="x") as batch:
        write_csv(pd.DataFrame({"a": [1]}), batch.path(out / "sub" / "a.csv"))
        raise RuntimeError
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------- 4. interrupted: bad --qc
def test_bad_qc_slices_leave_no_folder(sample, tmp_path):
    out = tmp_path / "out"
    rc, _, err = run("process", sample["S"], "--out", out, "--qc", out / "qc", "--qc-slices",
                     "999", "--quiet")
    refused(rc, err, "--qc-slices 999", "0..15")
    assert not out.exists()
    rc, _, err = run("process", sample["S"], "--out", out, "--qc-slices", "3", "--quiet")
    refused(rc, err, "--qc-slices needs --qc")
    (tmp_path / "qcfile").write_text("x")
    rc, _, err = run("process", sample["S"], "--out", out, "--qc", tmp_path / "qcfile",
                     "--quiet")
    refused(rc, err, "is a file, not a folder")
    assert not out.exists()


def test_demo_is_all_or_nothing(sample, tmp_path, monkeypatch):
    import airwayimg.demo as demo

    def failing(out_dir, sample_dir, *, quiet=True, model_steps=300):
        proc = Path(out_dir) / "process"
        return [["process", str(sample["S"]), "--out", str(proc), "--quiet"],
                ["angles", str(proc), str(tmp_path / "missing.csv"), "--quiet"]]

    monkeypatch.setattr(demo, "demo_commands", failing)
    out = tmp_path / "demo"
    rc, _, err = run("demo", "--out", out, "--quiet")
    assert rc == 2 and "nothing of the demo was published" in err
    assert not out.exists()
    assert Path.cwd() != out


# ------------------------------------------------------------- 5. results never mixed
def test_rerun_replaces_the_result_as_a_whole(sample, tmp_path):
    out = tmp_path / "out"
    assert run("process", sample["S"], "--out", out, "--qc", out / "qc", "--export",
               out / "m.vtu", "--quiet")[0] == 0
    assert len(list((out / "qc").glob("*.png"))) == 3
    assert run("process", sample["S"], "--out", out, "--quiet")[0] == 0
    assert not (out / "qc").exists() and not (out / "m.vtu").exists()  # the first run's
    g = json.loads((out / "geometry.json").read_text())
    assert set(g["outputs"]) == {"contours", "axis", "branches", "geometry", "surfaces"}
    rc, _, err = run("report", out, "--quiet", "--no-3d")
    assert rc == 0, err
    assert not list((out / "report_figures").glob("qc_slice_*"))
    no_leftovers(out)


def test_a_replaced_result_leaves_no_folder_of_the_earlier_one(sample, series, tmp_path):
    out = tmp_path / "out"
    assert run("process", series, "--out", out, "--qc", out / "qc", "--quiet")[0] == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["t0000", "t0001", "t0002"]
    assert run("process", series, "--out", out, "--frames", "0:2", "--quiet")[0] == 0
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["t0000", "t0001"]
    assert not (out / "qc").exists()  # the first run's QC panels and their folders
    assert run("process", sample["S"], "--out", out, "--overwrite", "--quiet")[0] == 0
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    assert left == sorted([".airwayimg-results.json", "axis.csv", "branches.csv",
                           "contours.csv", "geometry.json", "surfaces.vtu"]), left


def test_an_interrupted_batch_leaves_no_empty_folder(sample, tmp_path, monkeypatch):
    pytest.importorskip("distributed", reason="batch needs the dask extra")
    from airwayimg import _dask
    from airwayimg.errors import Interrupted

    def interrupted(client, fn, jobs):  # the workers had begun the stacks' folders
        for job in jobs:
            stage = job.stack_dir / "process" / ".airwayimg-staging-999999-x"
            stage.mkdir(parents=True)
            (stage / "0-axis.csv").write_text("half")
        raise Interrupted(2)
        yield

    monkeypatch.setattr(_dask, "dask_client", lambda **kw: contextlib.nullcontext())
    monkeypatch.setattr(_dask, "map_as_completed", interrupted)
    kept = tmp_path / "b" / "s128_stack" / "angles"  # a folder that was there before stays
    kept.mkdir(parents=True)
    with pytest.raises(KeyboardInterrupt):
        from airwayimg.batch import run_batch

        run_batch([sample["S"], sample["S"].with_name("truth_lumen.tif")], tmp_path / "b")
    left = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    assert left == ["b", "b/s128_stack", "b/s128_stack/angles"], left


def test_another_input_is_refused_without_overwrite(sample, tmp_path):
    out = tmp_path / "out"
    other = tmp_path / "other.tif"
    shutil.copy(sample["S"], other)
    assert run("process", sample["S"], "--out", out, "--quiet")[0] == 0
    before = snapshot(out)
    rc, _, err = run("process", other, "--out", out, "--quiet")
    refused(rc, err, "holds the process result of", "--overwrite")
    assert snapshot(out) == before
    rc, _, err = run("process", other, "--out", out, "--quiet", "--overwrite")
    assert rc == 0, err
    assert json.loads((out / "geometry.json").read_text())["input"] == str(other.resolve())


def test_report_rerun_without_angles_drops_the_old_figure(sample, proc_copy):
    rc, _, err = run("angles", proc_copy, sample["dir"] / "spindles.csv", "--quiet")
    assert rc == 0, err
    assert run("report", proc_copy, "--quiet", "--no-3d")[0] == 0
    assert (proc_copy / "report_figures" / "angles.png").is_file()
    for f in ("angles.csv", "angles_summary.json"):
        (proc_copy / f).unlink()
    assert run("report", proc_copy, "--quiet", "--no-3d")[0] == 0
    assert not (proc_copy / "report_figures" / "angles.png").exists()
    assert "angles.png" not in (proc_copy / "report.html").read_text()


def test_synth_bmp_over_an_older_sample_leaves_no_stale_slice(tmp_path):
    out = tmp_path / "s"
    argv = ["synth", "--out", out, "--geometry", "straight", "--bmp", "--quiet"]
    assert run(*argv, "--shape", "16", "64", "64")[0] == 0
    assert run(*argv, "--shape", "12", "64", "64")[0] == 0
    from airwayimg.io import read_stack

    assert sorted(p.name for p in (out / "slices").iterdir()) == sorted(
        f"z{z}.bmp" for z in range(12))
    assert read_stack(out / "slices", voxel_size_um=(2, 0.8, 0.8)).shape[0] == 12


def test_a_second_run_into_a_locked_folder_refuses(sample, tmp_path):
    import threading

    from airwayimg._publish import folder_lock

    out = tmp_path / "out"
    held, release = threading.Event(), threading.Event()

    def holder():  # another run (here: another thread) holding the folder
        with folder_lock(out, command="process"):
            held.set()
            release.wait(30)

    t = threading.Thread(target=holder)
    t.start()
    try:
        held.wait(10)
        rc, _, err = run("process", sample["S"], "--out", out, "--quiet")
        refused(rc, err, "is in use by another airwayimg run")
    finally:
        release.set()
        t.join()
    assert not out.exists()  # the lock's folder went with the lock


@pytest.mark.parametrize("cmd", ["angles", "report", "model", "synth", "model-sweep", "batch",
                                 "demo"])
def test_every_command_refuses_a_folder_in_use(sample, proc_copy, tmp_path, cmd):
    import threading

    from airwayimg._publish import folder_lock

    if cmd in ("batch", "model-sweep"):
        pytest.importorskip("distributed", reason=f"{cmd} needs the dask extra")
    folder = proc_copy if cmd in ("angles", "report") else tmp_path / "out"
    argv = {
        "angles": ["angles", proc_copy, sample["dir"] / "spindles.csv"],
        "report": ["report", proc_copy, "--no-3d"],
        "model": ["model", "--steps", "2", "--out", folder],
        "synth": ["synth", "--shape", "8", "64", "64", "--out", folder],
        "model-sweep": ["model-sweep", "--steps", "2", "--seeds", "1", "--stretch", "0",
                        "--workers", "1", "--out", folder],
        "batch": ["batch", sample["S"], "--workers", "1", "--out", folder],
        "demo": ["demo", "--out", folder],
    }[cmd]
    before = snapshot(folder)
    held, release = threading.Event(), threading.Event()

    def holder():  # another run holding the folder
        with folder_lock(folder.resolve(), command="process"):
            held.set()
            release.wait(30)

    t = threading.Thread(target=holder)
    t.start()
    try:
        held.wait(10)
        rc, _, err = run(*argv, "--quiet")
        refused(rc, err, "is in use by another airwayimg run")
    finally:
        release.set()
        t.join()
    assert snapshot(folder) == before


def test_stale_lock_and_staging_of_a_killed_run_are_cleared(sample, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".airwayimg.lock").write_text('{"command": "process", "pid": 999999}')
    (out / ".airwayimg-staging-999999-abc").mkdir()
    (out / ".airwayimg-staging-999999-abc" / "0-axis.csv").write_text("half")
    rc, _, err = run("process", sample["S"], "--out", out, "--quiet")
    assert rc == 0, err
    no_leftovers(out)


# ----------------------------------------------------------- 6. stay inside the folder
def test_report_reads_only_files_inside_its_folder(sample, tmp_path, monkeypatch):
    other = tmp_path / "other"
    shutil.copytree(sample["proc"], other)  # holds QC panels and a mesh
    d = tmp_path / "d"
    shutil.copytree(sample["proc"], d)
    shutil.rmtree(d / "qc")
    (d / "mesh.vtu").unlink()
    (d / "surfaces.vtu").unlink()
    g = json.loads((d / "geometry.json").read_text())
    g["outputs"]["qc"] = [str(other / "qc" / "qc_slice_004.png"), "../other/qc/qc_slice_008.png"]
    g["outputs"]["mesh"] = str(other / "mesh.vtu")
    g.pop("output_files")
    (d / "geometry.json").write_text(json.dumps(g))
    monkeypatch.chdir(tmp_path)  # recorded relative paths must not resolve from here
    rc, out, err = run("report", d, "--no-3d")
    assert rc == 0, err
    html = (d / "report.html").read_text()
    assert not list((d / "report_figures").glob("qc_slice_*"))
    assert "absent: the QC panels" in html and "absent: the mesh" in html


def test_outputs_do_not_follow_a_symlinked_folder_out(sample, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "qc").symlink_to(outside, target_is_directory=True)
    rc, _, err = run("process", sample["S"], "--out", out, "--qc", out / "qc", "--quiet")
    refused(rc, err, "symbolic link leads out of the result folder")
    assert list(outside.iterdir()) == []


def test_no_output_into_an_input_folder_of_slices(tmp_path):
    src = tmp_path / "s"
    assert run("synth", "--out", src, "--geometry", "straight", "--shape", "12", "64", "64",
               "--bmp", "--quiet")[0] == 0
    before = snapshot(src / "slices")
    rc, _, err = run("process", src / "slices", "--out", src / "slices", "--voxel-size", "2",
                     "0.8", "0.8", "--quiet")
    refused(rc, err, "into the input folder", "changing the input")
    assert snapshot(src / "slices") == before


def test_default_output_folders_are_unique_per_input(tmp_path):
    from airwayimg.process import default_output_dir

    names = ["embryo.E12.5.lung1.tif", "embryo.E12.5.lung2.tif", "a.ome.tif", "b.tiff",
             "slices", "x.zarr"]
    dirs = [default_output_dir(tmp_path / n).name for n in names]
    assert dirs == ["embryo.E12.5.lung1_airwayimg", "embryo.E12.5.lung2_airwayimg",
                    "a_airwayimg", "b_airwayimg", "slices_airwayimg", "x_airwayimg"]


# --------------------------------------------------------------- 7. the right diagnosis
def test_one_nan_pixel_is_named_not_called_constant(sample, tmp_path):
    data = tifffile.imread(sample["S"]).astype(np.float32)
    data[3, 5, 7] = np.nan
    p = tmp_path / "nan.tif"
    tifffile.imwrite(p, data, imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "ZYX"})
    rc, _, err = run("process", p, "--out", tmp_path / "o", "--quiet")
    line = refused(rc, err, "1 non-finite pixel", "z=3, y=5, x=7")
    assert "constant" not in line


def test_truncated_uncompressed_tiff_is_called_truncated(sample, tmp_path):
    data = tifffile.imread(sample["S"])
    p = tmp_path / "u.tif"
    tifffile.imwrite(p, data, imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "ZYX"})
    raw = p.read_bytes()
    for frac in (0.3, 0.9, 0.99):  # cut inside the pixel data (IFDs lost after it are no harm)
        cut = tmp_path / f"cut{frac}.tif"
        cut.write_bytes(raw[: int(len(raw) * frac)])
        rc, _, err = run("process", cut, "--out", tmp_path / "o", "--quiet")
        line = refused(rc, err, "is truncated")
        assert "2-D image" not in line


def test_boolean_axis_length_is_a_type_error(proc_copy, tmp_path):
    g = json.loads((proc_copy / "geometry.json").read_text())
    g.pop("tree", None)
    g["axis_length_um"] = True
    geo = tmp_path / "g.json"
    geo.write_text(json.dumps(g))
    rc, _, err = run("model", "--geometry", geo, "--out", tmp_path / "m", "--quiet")
    line = refused(rc, err, "axis_length_um must be a number", "got true")
    assert "stability" not in line


# ---------------------------------------------------- 8. implausible data is not counted
def test_spindles_far_outside_the_stack_refused_with_the_row(sample, proc_copy, tmp_path):
    sp = pd.read_csv(sample["dir"] / "spindles.csv")
    sp.loc[5, ["x1", "x2"]] = [1e6, 1e6 + 5]
    f = tmp_path / "far.csv"
    sp.to_csv(f, index=False)
    before = snapshot(proc_copy)
    rc, _, err = run("angles", proc_copy, f, "--quiet")
    refused(rc, err, "data row 6", "outside the imaged stack", "1 of 40 spindles")
    assert snapshot(proc_copy) == before


def test_spindles_in_pixels_taken_for_um_get_the_hint(sample, proc_copy, tmp_path):
    sp = pd.read_csv(sample["dir"] / "spindles.csv")
    cols = ["x1", "y1", "x2", "y2"]
    sp[cols] = sp[cols] / 0.8
    sp[["z1", "z2"]] = sp[["z1", "z2"]] / 2.0
    f = tmp_path / "px.csv"
    sp.to_csv(f, index=False)
    rc, _, err = run("angles", proc_copy, f, "--quiet")
    if rc == 2:  # some poles land outside in um
        refused(rc, err, "--units px")


def test_fiji_slice_beyond_the_stack_refused(proc_copy, tmp_path):
    f = tmp_path / "fiji.csv"
    f.write_text(" ,X,Y,Slice\n1,40,50,3\n2,44,52,4\n3,60,60,9999\n4,62,61,9998\n")
    rc, _, err = run("angles", proc_copy, f, "--quiet")
    refused(rc, err, "spindle 2 (points on data rows 3 and 4)", "outside the imaged stack")


def test_truncated_axis_csv_refused(proc_copy):
    lines = (proc_copy / "axis.csv").read_text().splitlines()
    n = len(lines) - 1
    (proc_copy / "axis.csv").write_text("\n".join(lines[: 1 + n // 2]) + "\n")
    rc, _, err = run("angles", proc_copy, proc_copy.parent / "none.csv", "--quiet")
    refused(rc, err, "axis.csv", "re-run 'airwayimg process'")
    g = json.loads((proc_copy / "geometry.json").read_text())
    g.pop("output_files")  # an older folder: the station count still tells
    (proc_copy / "geometry.json").write_text(json.dumps(g))
    rc, _, err = run("report", proc_copy, "--quiet", "--no-3d")
    refused(rc, err, f"has {n // 2} stations but geometry.json records {n}")


def test_time_lapse_spindles_outside_the_series_refused(series, tmp_path):
    out = tmp_path / "out"
    assert run("process", series, "--out", out, "--quiet")[0] == 0
    tracks = pd.read_csv(series.with_name("spindle_tracks.csv"))
    before = snapshot(out)
    bad = tracks.copy()
    bad.loc[2, "frame"] = 99
    bad.to_csv(tmp_path / "frame.csv", index=False)
    rc, _, err = run("angles", out, tmp_path / "frame.csv", "--quiet")
    refused(rc, err, "(row 3) is in frame 99", "has no result for (frames 0-2)")
    bad = tracks.copy()
    bad.loc[2, ["x1", "x2"]] = [1e6, 1e6 + 3]
    bad.to_csv(tmp_path / "far.csv", index=False)
    rc, _, err = run("angles", out, tmp_path / "far.csv", "--quiet")
    refused(rc, err, "data row 3", "outside the imaged stack")
    for target in ("series.json", "timeseries.csv", "frames/t0001/axis.csv"):
        rc, _, err = run("angles", out, series.with_name("spindle_tracks.csv"), "-o",
                         out / target, "--quiet")
        refused(rc, err, target)
    assert snapshot(out) == before


def test_the_innermost_ledger_owns_a_file(tmp_path):
    """A file listed by the ledger of a folder above (a series' frame file) is refused to a
    result of a folder below, unless the folder's own ledger lists it (the demo's folder
    lists what its process folder's results list: those results may still re-run)."""
    from airwayimg._publish import LEDGER_NAME, OutputBatch

    def ledger(folder, **results):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / LEDGER_NAME).write_text(json.dumps({"version": 1, "results": {
            name: {"command": name.split(":")[0], "input": None, "files": files}
            for name, files in results.items()}}))

    top = tmp_path / "top"
    ledger(top, process=["frames/t0001/axis.csv"], demo=["p/angles.csv"])
    ledger(top / "p", **{"angles:angles": ["angles.csv"]})
    (top / "frames" / "t0001").mkdir(parents=True)
    with OutputBatch(top / "frames" / "t0001", result="angles:axis", command="angles") as b, \
            pytest.raises(OutputError, match="belongs to the process result in"):
        b.check(top / "frames" / "t0001" / "axis.csv")
    with OutputBatch(top / "p", result="angles:angles", command="angles") as b:
        b.check(top / "p" / "angles.csv")


def test_angles_output_onto_a_process_file_refused(sample, proc_copy):
    before = snapshot(proc_copy)
    for target in ("axis.csv", "geometry.json", "surfaces.vtu"):
        rc, _, err = run("angles", proc_copy, sample["dir"] / "spindles.csv", "-o",
                         proc_copy / target, "--quiet")
        line = refused(rc, err, target)
        assert "input of this run" in line or "belongs to the process result" in line
    assert snapshot(proc_copy) == before


def test_stale_angles_are_not_mixed_into_the_report(sample, proc_copy):
    assert run("angles", proc_copy, sample["dir"] / "spindles.csv", "--quiet")[0] == 0
    assert run("process", sample["S"], "--out", proc_copy, "--quiet", "--axis-spacing",
               "3")[0] == 0  # a new process result: the angles are of the old axis
    assert run("report", proc_copy, "--quiet", "--no-3d")[0] == 0
    html = (proc_copy / "report.html").read_text()
    assert "stale: angles.csv was measured against an earlier process result" in html


# -------------------------------------------------------------- library entry points
def test_library_entry_points_share_the_checks(sample):
    from airwayimg.io import read_stack
    from airwayimg.model.params import ModelParams
    from airwayimg.reconstruct.pipeline import reconstruct_stack

    data = np.zeros((4, 24, 24), np.uint8)
    with pytest.raises(ParameterError, match="not plausible"):
        reconstruct_stack(data, voxel_size_um=(2, 1e9, 1e9))
    with pytest.raises(ResourceLimitError, match="longer than the 24 x 24 px slice"):
        reconstruct_stack(data, voxel_size_um=(2, 0.8, 0.8))
    with pytest.raises(ResourceLimitError, match="cells"):
        ModelParams(n_cells=10**7)
    with pytest.raises(AirwayImgError, match="not plausible"):
        read_stack(sample["S"], voxel_size_um=(1, 1, 1e5))
    with pytest.raises(OutputError):
        from airwayimg.io import OutputBatch

        with OutputBatch(sample["dir"], inputs=[sample["S"]]) as b:
            b.path(sample["S"])
