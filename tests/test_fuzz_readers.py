"""Property-based fuzzing of the readers: random bytes, truncations and header edits of
valid TIFFs for ``read_stack``/``open_stack``; random edits of spindle CSVs, axis tables and
``geometry.json`` for the spindle and process-folder readers. The only exceptions allowed
are the project's own (:class:`~airwayimg.errors.AirwayImgError` and its subclasses), which
the command line turns into one sentence.
"""

from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import tifffile
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from airwayimg._limits import MEMORY_LIMIT_ENV
from airwayimg.errors import AirwayImgError
from airwayimg.io import open_stack, read_process_dir, read_stack
from airwayimg.model.generation import geometry_dimensions
from airwayimg.spindles import read_spindles

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module", autouse=True)
def small_memory_limit():
    """A crafted header may declare a huge stack: the reader must refuse it, not try."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(MEMORY_LIMIT_ENV, "256M")
        yield


def _only_our_errors(fn, *args, **kwargs):
    """Call ``fn``; an AirwayImgError is fine, anything else fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. an RGB image read as grey: a warning, not a bug
        try:
            return fn(*args, **kwargs)
        except AirwayImgError:
            return None


def _tiffs() -> dict:
    """A few small valid TIFFs, as bytes."""
    rng = np.random.default_rng(0)
    a = (rng.random((4, 16, 16)) * 255).astype(np.uint8)
    ij = {"spacing": 2.0, "unit": "um", "axes": "ZYX"}
    out = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        tifffile.imwrite(d / "ij.tif", a, imagej=True, resolution=(1.25, 1.25), metadata=ij)
        tifffile.imwrite(d / "zlib.tif", a, imagej=True, resolution=(1.25, 1.25), metadata=ij,
                         compression="zlib")
        tifffile.imwrite(d / "ome.tif", a.astype(np.uint16), ome=True,
                         metadata={"axes": "ZYX", "PhysicalSizeX": 0.5, "PhysicalSizeY": 0.5,
                                   "PhysicalSizeZ": 2.0})
        tifffile.imwrite(d / "pages.tif", a.astype(np.float32), metadata=None,
                         photometric="minisblack")
        tifffile.imwrite(d / "tiled.tif", np.repeat(a, 2, axis=1), tile=(16, 16),
                         compression="zlib", photometric="minisblack")
        tifffile.imwrite(d / "t.tif", np.stack([a, a]), imagej=True, metadata={
            **ij, "axes": "TZYX", "finterval": 2.0})
        for f in d.iterdir():
            out[f.name] = f.read_bytes()
    return out


TIFFS = _tiffs()
NAMES = sorted(TIFFS)


def _read_both(path):
    _only_our_errors(read_stack, path)
    _only_our_errors(read_stack, path, voxel_size_um=(2, 0.8, 0.8))
    s = _only_our_errors(open_stack, path, voxel_size_um=(2, 0.8, 0.8))
    if s is not None and s.n_frames > 1:
        _only_our_errors(lambda: np.asarray(s.frames[s.n_frames - 1]))


@FUZZ
@given(data=st.binary(max_size=2048), suffix=st.sampled_from([".tif", ".tiff", ".bin", ".png"]))
def test_read_stack_random_bytes(data, suffix):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"x{suffix}"
        p.write_bytes(data)
        _read_both(p)


@FUZZ
@given(name=st.sampled_from(NAMES), frac=st.floats(0.0, 1.0))
def test_read_stack_truncated_tiffs(name, frac):
    raw = TIFFS[name]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(raw[: int(len(raw) * frac)])
        _read_both(p)


@FUZZ
@given(name=st.sampled_from(NAMES),
       edits=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1,
                      max_size=12),
       in_header=st.booleans())
def test_read_stack_header_edits(name, edits, in_header):
    raw = bytearray(TIFFS[name])
    span = 512 if in_header else len(raw)  # the header and first IFD, or anywhere
    for pos, byte in edits:
        raw[pos % min(span, len(raw))] = byte
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(bytes(raw))
        _read_both(p)


# ---------------------------------------------------------------------------- spindles
POLES = "spindle_id,x1,y1,z1,x2,y2,z2,genotype\n" + "".join(
    f"{i},{10 + i},{20 + i},{4 + i % 5},{14 + i},{22 + i},{6 + i % 5},wt\n" for i in range(6))
FIJI = " ,X,Y,Slice,Counter\n" + "".join(
    f"{i + 1},{30 + i},{40 - i},{1 + i % 8},{i % 2}\n" for i in range(8))
NAPARI = "index,axis-0,axis-1,axis-2\n" + "".join(
    f"{i},{i % 8},{20 + i},{30 + i}\n" for i in range(6))

_CELL = st.one_of(
    st.sampled_from(["", "nan", "inf", "-inf", "1e309", "-1", "0", "x", "NaN", " ", '"',
                     "1,5", "9999", "1e6", "true", "\x00", "é"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6),
)


@FUZZ
@given(base=st.sampled_from([POLES, FIJI, NAPARI]),
       edits=st.lists(st.tuples(st.sampled_from(["cell", "drop", "dup", "insert", "sep"]),
                                st.integers(0, 100), st.integers(0, 10), _CELL),
                      max_size=6),
       units=st.sampled_from(["um", "px"]))
def test_read_spindles_random_edits(base, edits, units):
    lines = base.splitlines()
    for kind, row, col, text in edits:
        i = row % len(lines)
        if kind == "cell":
            cells = lines[i].split(",")
            cells[col % len(cells)] = text
            lines[i] = ",".join(cells)
        elif kind == "drop" and len(lines) > 1:
            del lines[i]
        elif kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "insert":
            lines.insert(i, text)
        else:
            lines[i] = lines[i].replace(",", text[:1] or ";")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "spindles.csv"
        p.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogateescape")
        _only_our_errors(read_spindles, p, units=units, voxel_size_um=(2.0, 0.8, 0.8),
                         field_um=(100.0, 100.0, 30.0))


# ------------------------------------------------------------ geometry and process folder
GEOMETRY = {
    "version": "0.1.0", "input": "stack.tif", "voxel_size_um": [2.0, 0.8, 0.8],
    "stack_shape": [16, 128, 128], "axis_method": "refined", "axis_length_um": 117.0,
    "n_stations": 3, "lumen_radius_um": 15.6, "mid_wall_circumference_um": 140.0,
    "apical_circumference_um": 98.0, "basal_circumference_um": 180.0,
    "parameters": {"axis": {"spacing_um": 2.0}}, "outputs": {"axis": "axis.csv"},
}
AXIS = ("station,s_um,x_um,y_um,z_um,tx,ty,tz,n_points,lumen_radius_um,outer_radius_um\n"
        "0,0,10,50,15,1,0,0,40,15.5,\n1,2,12,50,15,1,0,0,40,15.6,27\n"
        "2,4,14,50,15,1,0,0,40,15.7,27.1\n")
_JSON = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
              st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=8,
)
_TREE = st.fixed_dictionaries({"branches": st.lists(st.dictionaries(
    st.sampled_from(["branch_id", "length_um", "mid_wall_circumference_um",
                     "apical_circumference_um"]),
    st.one_of(_JSON, st.integers(0, 3), st.floats(1, 500))), max_size=3)})


@FUZZ
@given(changes=st.dictionaries(st.sampled_from(sorted(GEOMETRY) + ["output_files", "tree",
                                                                   "main_branch_id", "x"]),
                               st.one_of(_JSON, _TREE, st.just("<drop>")), max_size=5),
       axis_edits=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 10), _CELL),
                           max_size=3),
       raw_json=st.one_of(st.none(), st.binary(max_size=64)))
def test_process_folder_readers_random_edits(changes, axis_edits, raw_json):
    g = dict(GEOMETRY)
    for k, v in changes.items():
        if v == "<drop>":
            g.pop(k, None)
        else:
            g[k] = v
    lines = AXIS.splitlines()
    for row, col, text in axis_edits:
        cells = lines[row % len(lines)].split(",")
        cells[col % len(cells)] = text
        lines[row % len(lines)] = ",".join(cells)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "geometry.json").write_bytes(
            raw_json if raw_json is not None else json.dumps(g).encode())
        (d / "axis.csv").write_text("\n".join(lines) + "\n", encoding="utf-8",
                                    errors="surrogateescape")
        _only_our_errors(read_process_dir, d)
    _only_our_errors(geometry_dimensions, g)


def test_the_fuzzed_valid_inputs_are_read():
    """The seeds of the fuzzing are themselves valid: the properties above are not vacuous."""
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for name in ("ij.tif", "zlib.tif", "ome.tif"):
            (d / name).write_bytes(TIFFS[name])
            assert read_stack(d / name).shape == (4, 16, 16)
        for text in (POLES, FIJI, NAPARI):
            (d / "s.csv").write_text(text)
            assert len(read_spindles(d / "s.csv", voxel_size_um=(2, 0.8, 0.8),
                                     field_um=(100, 100, 30))) >= 3
        (d / "geometry.json").write_text(json.dumps(GEOMETRY))
        (d / "axis.csv").write_text(AXIS)
        axis, geometry, _ = read_process_dir(d)
        assert len(axis.points_um) == 3
        assert geometry_dimensions(geometry)["n_cells"] > 2
