"""``airwayimg process`` end to end through ``main([...])``: files, formats, errors, determinism.

One small synthetic stack (straight tube, 30 x 256 x 256 at 2 x 0.8 x 0.8 um) is written
once as an ImageJ TIFF and as a BMP folder; each distinct command line is run once per
module (cached) and the tests inspect its output folder.
"""

from __future__ import annotations

import contextlib
import io as _io
import json
import os
import stat
import warnings
from pathlib import Path

import meshio
import numpy as np
import pandas as pd
import pytest
import tifffile

import airwayimg
from airwayimg.cli import main
from airwayimg.io import write_slice_folder, write_stack_tiff
from airwayimg.reconstruct.types import AXIS_COLUMNS

VOXEL = (2.0, 0.8, 0.8)
SHAPE = (30, 256, 256)
CONTOUR_COLUMNS = ["z_index", "z_um", "loop_id", "kind", "point_index", "x_um", "y_um"]
AXIS_CONTRACT_COLUMNS = ["station", "s_um", "x_um", "y_um", "z_um", "tx", "ty", "tz", "n_points",
                       "lumen_radius_um", "outer_radius_um"]
STAGES = ["threshold", "sticks", "smoothing", "selection", "contours", "lumen", "surfaces", "axis"]
GEOMETRY_KEYS = ["version", "input", "voxel_size_um", "parameters", "axis_length_um",
                 "lumen_radius_um", "outer_radius_um", "wall_thickness_um",
                 "apical_circumference_um", "basal_circumference_um", "apical_area_um2",
                 "basal_area_um2", "lumen_volume_um3", "tube_direction_xy", "axis_method", "seed"]
MC = ["--stick-method", "montecarlo", "--n-sticks", "2e6"]


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def inputs(tmp_path_factory, synthetic_stack):
    root = tmp_path_factory.mktemp("inputs")
    stack = synthetic_stack("straight", shape=SHAPE, voxel_size_um=VOXEL, seed=2)
    tif = write_stack_tiff(root / "stack.tif", stack.image, voxel_size_um=VOXEL)
    bmp = write_slice_folder(root / "slices", stack.image, fmt="bmp")
    return {"tif": tif, "bmp": bmp, "stack": stack}


class _Runner:
    """Run ``main(["process", ...])`` once per distinct command line; keep rc/stdout/stderr."""

    def __init__(self, root: Path, inputs):
        self.root = root
        self.inputs = inputs
        self.cache = {}

    def __call__(self, key, *extra, source="tif", export=None, qc=False):
        args = (source, export, qc) + tuple(extra)
        if args not in self.cache:
            out = self.root / f"run{len(self.cache)}_{key}"
            argv = ["process", str(self.inputs[source]), "--out", str(out)]
            if export is not None:
                argv += ["--export", str(out / f"tube{export}")]
            if qc:
                argv += ["--qc", str(out / "qc")]
            argv += list(extra)
            o, e = _io.StringIO(), _io.StringIO()
            with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
                rc = main(argv)
            self.cache[args] = {"rc": rc, "out": out, "stdout": o.getvalue(),
                                "stderr": e.getvalue(), "argv": argv}
        return self.cache[args]


@pytest.fixture(scope="module")
def run(tmp_path_factory, inputs):
    return _Runner(tmp_path_factory.mktemp("runs"), inputs)


@pytest.fixture(scope="module")
def base(run):
    """The reference run: TIFF input, .vtu export, QC panels, quiet."""
    r = run("base", "--quiet", export=".vtu", qc=True)
    assert r["rc"] == 0, r["stderr"]
    return r


def _read_geometry(out):
    return json.loads((Path(out) / "geometry.json").read_text(encoding="utf-8"))


def _bytes(out, name):
    return (Path(out) / name).read_bytes()


def _all_files(folder):
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*") if p.is_file())


# ---------------------------------------------------------------------------- outputs
def test_base_run_files(base):
    out = base["out"]
    files = _all_files(out)
    qc = [f for f in files if f.startswith("qc")]
    assert sorted(set(files) - set(qc)) == [  # the hidden record of the folder's results
        ".airwayimg-results.json", "axis.csv", "branches.csv", "contours.csv", "geometry.json",
        "surfaces.vtu", "tube.vtu"
    ]
    assert len(qc) == 3, qc
    for f in qc:
        assert Path(f).name.startswith("qc_slice_") and f.endswith(".png")
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [f for f in files if ".tmp" in f]


def test_output_files_readable_like_normal_files(base):
    """Outputs get the permissions of an ordinary new file (0666 & ~umask), not mkstemp's 0600."""
    umask = os.umask(0)
    os.umask(umask)
    expected = 0o666 & ~umask
    for f in ("contours.csv", "axis.csv", "geometry.json", "tube.vtu"):
        mode = stat.S_IMODE((base["out"] / f).stat().st_mode)
        assert mode == expected, f"{f}: mode {mode:o}, expected {expected:o}"


def test_quiet_success_prints_nothing(base):
    assert base["stderr"] == ""
    assert base["stdout"] == ""


def test_contours_csv(base, inputs):
    df = pd.read_csv(base["out"] / "contours.csv")
    cols = list(df.columns)
    assert cols[: len(CONTOUR_COLUMNS)] == CONTOUR_COLUMNS
    assert set(cols[len(CONTOUR_COLUMNS):]) <= {"on_border"}
    assert set(df["kind"]) == {"apical", "basal"}
    np.testing.assert_allclose(df["z_um"], df["z_index"] * VOXEL[0])
    assert df["z_index"].between(0, SHAPE[0] - 1).all()
    assert df["x_um"].between(0, (SHAPE[2] - 1) * VOXEL[2]).all()
    assert df["y_um"].between(0, (SHAPE[1] - 1) * VOXEL[1]).all()
    # point_index runs 0..n-1 within each loop
    for _, g in df.groupby(["z_index", "loop_id"]):
        assert list(g["point_index"]) == list(range(len(g)))
        assert g["kind"].nunique() == 1


def test_axis_csv(base):
    df = pd.read_csv(base["out"] / "axis.csv")
    cols = list(df.columns)
    assert cols[: len(AXIS_CONTRACT_COLUMNS)] == AXIS_CONTRACT_COLUMNS
    assert cols == AXIS_COLUMNS
    assert list(df["station"]) == list(range(len(df)))
    assert np.all(np.diff(df["s_um"]) > 0)
    np.testing.assert_allclose(np.linalg.norm(df[["tx", "ty", "tz"]], axis=1), 1.0, atol=1e-5)
    seg = np.linalg.norm(np.diff(df[["x_um", "y_um", "z_um"]].to_numpy(), axis=0), axis=1)
    # axis.csv keeps 6 significant digits, so allow for the rounding of x, y, z and s
    np.testing.assert_allclose(df["s_um"].iloc[1:], np.cumsum(seg), atol=5e-3)
    g = _read_geometry(base["out"])
    assert g["axis_length_um"] == pytest.approx(df["s_um"].iloc[-1], abs=1e-3)


def test_geometry_json(base, inputs):
    g = _read_geometry(base["out"])
    for key in GEOMETRY_KEYS:
        assert key in g, key
    assert g["version"] == airwayimg.__version__
    assert g["input"] == str(Path(inputs["tif"]).resolve())
    assert g["voxel_size_um"] == list(VOXEL)
    assert g["voxel_size_source"] == "imagej"
    assert g["axis_method"] == "refined"
    assert g["parameters"]["axis"]["method"] == "refined"
    for stage in STAGES:
        assert isinstance(g["parameters"][stage], dict) and g["parameters"][stage], stage
    assert g["seed"] == 0
    stack = inputs["stack"]
    assert g["lumen_radius_um"] == pytest.approx(stack.lumen_radius_um, rel=0.05)
    assert g["lumen_volume_um3"] == pytest.approx(stack.lumen_volume_um3, rel=0.05)


@pytest.mark.parametrize("ext", [".vtu", ".vtk", ".stl", ".ply", ".obj", ".xdmf"])
def test_mesh_reads_back(run, base, ext):
    r = base if ext == ".vtu" else run(f"mesh{ext[1:]}", "--quiet", export=ext)
    assert r["rc"] == 0, r["stderr"]
    path = r["out"] / f"tube{ext}"
    assert path.is_file()
    with warnings.catch_warnings():
        # meshio's STL reader first tries binary and multiplies a uint32 read from the
        # ASCII text: numpy 2 warns on that overflow before meshio falls back to ASCII
        warnings.filterwarnings("ignore", "overflow encountered", RuntimeWarning, "meshio")
        mesh = meshio.read(path)
    pts = np.asarray(mesh.points, float)
    assert np.isfinite(pts).all()
    hi = np.array([(SHAPE[2] - 1) * VOXEL[2], (SHAPE[1] - 1) * VOXEL[1], (SHAPE[0] - 1) * VOXEL[0]])
    assert (pts.min(axis=0) >= -1.0).all() and (pts.max(axis=0) <= hi + 1.0).all()
    tris = sum(len(c.data) for c in mesh.cells if c.type == "triangle")
    assert tris > 1000
    if ext in (".vtu", ".vtk", ".xdmf"):
        surface = np.concatenate([np.asarray(v).ravel() for v in mesh.cell_data["surface"]])
        types = np.concatenate([[c.type] * len(c.data) for c in mesh.cells])
        assert set(np.unique(surface[types == "triangle"]).astype(int)) == {1, 2}
        n_axis = len(pd.read_csv(r["out"] / "axis.csv"))
        lines = [c for c in mesh.cells if c.type == "line"]
        assert sum(len(c.data) for c in lines) == n_axis - 1
        assert set(np.unique(surface[types == "line"]).astype(int)) == {0}


# ---------------------------------------------------------------------------- same outputs
def test_bmp_folder_equals_tiff(run, base, inputs):
    r = run("bmp", "--quiet", "--voxel-size", *map(str, VOXEL), source="bmp")
    assert r["rc"] == 0, r["stderr"]
    for name in ("contours.csv", "axis.csv"):
        assert _bytes(r["out"], name) == _bytes(base["out"], name), name
    g_bmp, g_tif = _read_geometry(r["out"]), _read_geometry(base["out"])
    assert g_bmp["input"] == str(Path(inputs["bmp"]).resolve())
    assert g_bmp["voxel_size_source"] == "override"
    skip = {"input", "outputs", "voxel_size_source", "reader"}
    assert {k: v for k, v in g_bmp.items() if k not in skip} == {
        k: v for k, v in g_tif.items() if k not in skip
    }


def test_same_input_same_outputs(run, base):
    r = run("repeat", "--quiet", export=".vtk")  # another run of the same input and seed
    assert r["rc"] == 0, r["stderr"]
    for name in ("contours.csv", "axis.csv"):
        assert _bytes(r["out"], name) == _bytes(base["out"], name), name


def test_workers_2_same_as_1_and_progress_bar(run, base):
    r = run("workers2", "--workers", "2")  # not quiet: progress bar on stderr
    assert r["rc"] == 0, r["stderr"]
    for name in ("contours.csv", "axis.csv"):
        assert _bytes(r["out"], name) == _bytes(base["out"], name), name
    err = r["stderr"]
    assert "process stack.tif" in err and f"{2 * SHAPE[0]}/{2 * SHAPE[0]}" in err
    assert "axis:" in r["stdout"] and "wrote" in r["stdout"]


def test_montecarlo_seeded(run):
    a = run("mc3a", "--quiet", *MC, "--seed", "3")
    b = run("mc3b", "--quiet", *MC, "--seed", "3", "--workers", "2")
    c = run("mc4", "--quiet", *MC, "--seed", "4")
    for r in (a, b, c):
        assert r["rc"] == 0, r["stderr"]
    for name in ("contours.csv", "axis.csv"):
        assert _bytes(a["out"], name) == _bytes(b["out"], name), name
    assert _bytes(a["out"], "contours.csv") != _bytes(c["out"], "contours.csv")
    g = _read_geometry(a["out"])
    assert g["parameters"]["sticks"]["method"] == "montecarlo"
    assert g["parameters"]["sticks"]["n_sticks"] == 2e6
    assert g["seed"] == 3 and _read_geometry(c["out"])["seed"] == 4


def test_minwidth_axis_recorded(run, base):
    r = run("minwidth", "--quiet", "--axis-method", "minwidth")
    assert r["rc"] == 0, r["stderr"]
    g = _read_geometry(r["out"])
    assert g["axis_method"] == "minwidth"
    assert g["parameters"]["axis"]["method"] == "minwidth"
    assert _bytes(r["out"], "axis.csv") != _bytes(base["out"], "axis.csv")
    # the reconstruction before the axis is the same
    assert _bytes(r["out"], "contours.csv") == _bytes(base["out"], "contours.csv")


# ---------------------------------------------------------------------------- bad input
def _bad(tmp_path, capsys, input_path, *extra):
    out = tmp_path / "out"
    before = _all_files(tmp_path)
    argv = ["process", str(input_path), "--out", str(out), "--export", str(out / "tube.vtu"),
            "--qc", str(out / "qc"), "--quiet", *extra]
    rc = main(argv)
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert rc != 0
    assert err, "no message on stderr"
    assert "\n" not in err, f"more than one line on stderr: {cap.err!r}"
    assert cap.out == ""
    # no output files and no temporary files anywhere
    assert not out.exists() or _all_files(out) == [], _all_files(out)
    assert _all_files(tmp_path) == before
    default_out = Path(input_path).parent / (Path(input_path).name.split(".")[0] + "_airwayimg")
    assert not default_out.exists()
    return err


def test_bad_not_an_image(tmp_path, capsys):
    p = tmp_path / "notes.tif"
    p.write_text("this is not an image\n")
    err = _bad(tmp_path, capsys, p)
    assert "notes.tif" in err and "TIFF" in err


def test_bad_2d_image(tmp_path, capsys):
    p = tmp_path / "plane.tif"
    tifffile.imwrite(p, np.zeros((64, 64), np.uint8))
    err = _bad(tmp_path, capsys, p, "--voxel-size", "2", "0.8", "0.8")
    assert "plane.tif" in err and "2-D" in err


def test_bad_missing_voxel_size(tmp_path, capsys, inputs):
    p = tmp_path / "bare.tif"
    tifffile.imwrite(p, inputs["stack"].image)  # no resolution, no ImageJ/OME metadata
    err = _bad(tmp_path, capsys, p)
    assert "bare.tif" in err and "--voxel-size" in err


def test_bad_empty_folder(tmp_path, capsys):
    p = tmp_path / "emptydir"
    p.mkdir()
    err = _bad(tmp_path, capsys, p, "--voxel-size", "2", "0.8", "0.8")
    assert "emptydir" in err and "empty" in err


def test_bad_all_black(tmp_path, capsys):
    p = tmp_path / "black.tif"
    write_stack_tiff(p, np.zeros((8, 96, 96), np.uint8), voxel_size_um=VOXEL)
    err = _bad(tmp_path, capsys, p)
    assert "threshold" in err  # the stage that found nothing
    assert "tissue" in err
    assert "black.tif" in err, f"message does not name the input file: {err!r}"


def test_bad_no_lumen_solid_rod(tmp_path, capsys):
    z, y, x = np.ogrid[:16, :128, :128]
    rod = ((y - 64) ** 2 + (z - 8) ** 2 * (VOXEL[0] / VOXEL[1]) ** 2) < 30**2
    data = np.where(rod & (x >= 0), 200, 10).astype(np.uint8)
    p = tmp_path / "rod.tif"
    write_stack_tiff(p, data, voxel_size_um=VOXEL)
    err = _bad(tmp_path, capsys, p)
    assert "lumen" in err
    assert "rod.tif" in err, f"message does not name the input file: {err!r}"


def test_bad_export_extension(tmp_path, capsys, inputs):
    out = tmp_path / "out"
    rc = main(["process", str(inputs["tif"]), "--out", str(out), "--export",
               str(out / "tube.foo"), "--quiet"])
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert rc != 0 and err and "\n" not in err
    assert ".foo" in err and "export" in err and ".vtu" in err
    assert not out.exists() or _all_files(out) == []


def test_bad_qc_slice_leaves_nothing(tmp_path, capsys, inputs):
    """A failure while outputs are being written (QC slice out of range) leaves no files."""
    err = _bad(tmp_path, capsys, inputs["tif"], "--qc-slices", "999")
    assert "999" in err and "qc" in err.lower()
