"""Tests of the stack readers and TIFF/slice writers of airwayimg.io."""

import json
from pathlib import Path

import numpy as np
import pytest
import tifffile

from airwayimg.errors import ParameterError, StackReadError, VoxelSizeError
from airwayimg.io import (
    OutputBatch,
    natural_sort_key,
    read_stack,
    write_slice_folder,
    write_stack_tiff,
)

DTYPES = ["uint8", "uint16", "float32"]


def _stack(dtype, shape=(6, 9, 11), seed=0):
    rng = np.random.default_rng(seed)
    if dtype == "float32":
        return rng.random(shape, dtype=np.float32)
    hi = np.iinfo(dtype).max
    return rng.integers(0, hi, size=shape, endpoint=True).astype(dtype)


# ---------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("compression", [None, "zlib"])
def test_imagej_round_trip(tmp_path, dtype, compression):
    a = _stack(dtype)
    p = write_stack_tiff(tmp_path / "s.tif", a, voxel_size_um=(2.0, 0.8, 0.6),
                         compression=compression)
    s = read_stack(p)
    assert s.data.dtype == a.dtype and s.data.shape == a.shape
    np.testing.assert_array_equal(s.data, a)
    assert s.voxel_size_um == pytest.approx((2.0, 0.8, 0.6))
    assert s.voxel_size_source == "imagej"
    assert s.source == str(p)
    assert s.metadata["format"] == "imagej-tiff"
    # uncompressed contiguous files are memory-mapped, compressed ones read normally
    assert isinstance(s.data, np.memmap) == (compression is None)
    assert s.metadata["memmap"] == (compression is None)
    # Fiji-compatible tags: spacing, unit, resolution in pixels per unit
    with tifffile.TiffFile(p) as tf:
        assert tf.is_imagej
        md = tf.imagej_metadata
        assert md["spacing"] == pytest.approx(2.0) and md["unit"] == "um"
        num, den = tf.pages[0].tags["XResolution"].value
        assert num / den == pytest.approx(1 / 0.6)


def test_write_bool_mask_and_no_tmp_left(tmp_path):
    m = np.zeros((4, 5, 6), bool)
    m[1:3, 2:4, 2:5] = True
    write_stack_tiff(tmp_path / "m.tif", m, voxel_size_um=(1, 1, 1), compression="zlib")
    s = read_stack(tmp_path / "m.tif")
    assert s.data.dtype == np.uint8 and s.data.max() == 1
    np.testing.assert_array_equal(s.data.astype(bool), m)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.tif"]


def test_write_deterministic_bytes(tmp_path):
    a = _stack("uint8")
    write_stack_tiff(tmp_path / "a.tif", a, voxel_size_um=(2, 0.8, 0.8), compression="zlib")
    write_stack_tiff(tmp_path / "b.tif", a, voxel_size_um=(2, 0.8, 0.8), compression="zlib")
    assert (tmp_path / "a.tif").read_bytes() == (tmp_path / "b.tif").read_bytes()


def test_write_bad_input(tmp_path):
    with pytest.raises(ParameterError, match="3-D"):
        write_stack_tiff(tmp_path / "a.tif", np.zeros((4, 5)), voxel_size_um=(1, 1, 1))
    with pytest.raises(ParameterError, match="dtype"):
        write_stack_tiff(tmp_path / "a.tif", np.zeros((2, 4, 5), np.int64), voxel_size_um=(1, 1, 1))
    with pytest.raises(ParameterError, match="voxel_size_um"):
        write_stack_tiff(tmp_path / "a.tif", np.zeros((2, 4, 5), np.uint8), voxel_size_um=(1, 0, 1))
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("dtype", DTYPES)
def test_ome_round_trip_units(tmp_path, dtype):
    a = _stack(dtype)
    p = tmp_path / "s.ome.tif"
    tifffile.imwrite(p, a, ome=True, metadata={
        "axes": "ZYX",
        "PhysicalSizeX": 650.0, "PhysicalSizeXUnit": "nm",
        "PhysicalSizeY": 0.7, "PhysicalSizeYUnit": "µm",
        "PhysicalSizeZ": 0.0025, "PhysicalSizeZUnit": "mm",
    })
    s = read_stack(p)
    np.testing.assert_array_equal(s.data, a)
    assert s.voxel_size_um == pytest.approx((2.5, 0.7, 0.65))
    assert s.voxel_size_source == "ome" and s.metadata["format"] == "ome-tiff"
    assert isinstance(s.data, np.memmap)


def test_ome_multichannel_needs_channel(tmp_path):
    a = _stack("uint16", (4, 2, 9, 11))
    p = tmp_path / "c.ome.tif"
    tifffile.imwrite(p, a, ome=True, metadata={"axes": "ZCYX", "PhysicalSizeX": 0.5,
                                                 "PhysicalSizeY": 0.5, "PhysicalSizeZ": 2.0})
    with pytest.raises(StackReadError, match=r"2 channels.*--channel"):
        read_stack(p)
    s = read_stack(p, channel=1)
    np.testing.assert_array_equal(s.data, a[:, 1])
    assert s.metadata["channel"] == 1 and s.metadata["n_channels"] == 2
    with pytest.raises(StackReadError, match="--channel 5"):
        read_stack(p, channel=5)


def test_imagej_hyperstack_channels(tmp_path):
    a = _stack("uint8", (5, 3, 9, 11))
    p = tmp_path / "h.tif"
    tifffile.imwrite(p, a, imagej=True, resolution=(2.0, 2.0),
                     metadata={"spacing": 1.5, "unit": "micron", "axes": "ZCYX"})
    with pytest.raises(StackReadError, match=r"3 channels; pass --channel"):
        read_stack(p)
    s = read_stack(p, channel=2)
    np.testing.assert_array_equal(s.data, a[:, 2])
    assert s.voxel_size_um == pytest.approx((1.5, 0.5, 0.5))


def test_voxel_size_precedence(tmp_path):
    a = _stack("uint8")
    p = write_stack_tiff(tmp_path / "s.tif", a, voxel_size_um=(2.0, 0.8, 0.8))
    s = read_stack(p, voxel_size_um=(3.0, 1.0, 1.25))
    assert s.voxel_size_um == (3.0, 1.0, 1.25) and s.voxel_size_source == "override"
    q = tmp_path / "o.ome.tif"
    tifffile.imwrite(q, a, ome=True, metadata={"axes": "ZYX", "PhysicalSizeX": 0.5,
                                                "PhysicalSizeY": 0.5, "PhysicalSizeZ": 2.0})
    s = read_stack(q, voxel_size_um=[1, 2, 3])
    assert s.voxel_size_um == (1.0, 2.0, 3.0) and s.voxel_size_source == "override"
    with pytest.raises(VoxelSizeError, match="--voxel-size"):
        read_stack(p, voxel_size_um=(1.0, -1.0, 1.0))
    with pytest.raises(VoxelSizeError, match="--voxel-size"):
        read_stack(p, voxel_size_um=(1.0, 1.0))


def test_imagej_nm_unit(tmp_path):
    a = _stack("uint8")
    p = tmp_path / "nm.tif"
    tifffile.imwrite(p, a, imagej=True, resolution=(1 / 400.0, 1 / 500.0),
                     metadata={"spacing": 2000.0, "unit": "nm", "axes": "ZYX"})
    assert read_stack(p).voxel_size_um == pytest.approx((2.0, 0.5, 0.4))


def test_folder_bmp_natural_order(tmp_path):
    a = _stack("uint8", (12, 9, 11))
    write_slice_folder(tmp_path / "slices", a, fmt="bmp")
    names = sorted(p.name for p in (tmp_path / "slices").iterdir())
    assert "z10.bmp" in names and "z2.bmp" in names
    s = read_stack(tmp_path / "slices", voxel_size_um=(2, 0.8, 0.8))
    np.testing.assert_array_equal(s.data, a)  # z2 before z10
    assert s.data.dtype == np.uint8 and s.metadata["format"] == "folder"
    assert s.metadata["first_file"] == "z0.bmp" and s.metadata["last_file"] == "z11.bmp"
    assert s.voxel_size_source == "override"


def test_folder_png_16bit(tmp_path):
    import cv2

    a = _stack("uint16", (11, 7, 8))
    d = tmp_path / "png"
    d.mkdir()
    for z in range(len(a)):
        cv2.imwrite(str(d / f"slice_{z}.png"), a[z])
    (d / "notes.txt").write_text("ignored")
    s = read_stack(d, voxel_size_um=(1, 1, 1))
    assert s.data.dtype == np.uint16
    np.testing.assert_array_equal(s.data, a)


def test_folder_float_tiff_slices(tmp_path):
    a = _stack("float32", (10, 7, 8))
    d = tmp_path / "tif"
    d.mkdir()
    for z in range(len(a)):
        tifffile.imwrite(d / f"img{z}.tif", a[z])
    s = read_stack(d, voxel_size_um=(1, 1, 1))
    assert s.data.dtype == np.float32
    np.testing.assert_array_equal(s.data, a)


def test_write_slice_folder_scaling_and_batch(tmp_path):
    a = np.arange(2 * 3 * 4, dtype=np.uint16).reshape(2, 3, 4) * 100
    with OutputBatch() as batch:
        write_slice_folder(tmp_path / "s", a, fmt="png", prefix="p", batch=batch)
        assert not (tmp_path / "s" / "p0.png").exists()
    s = read_stack(tmp_path / "s", voxel_size_um=(1, 1, 1))
    assert s.data.dtype == np.uint8 and s.data.min() == 0 and s.data.max() == 255
    np.testing.assert_array_equal(s.data, np.rint(a / a.max() * 255).astype(np.uint8))


def test_natural_sort_key():
    names = ["z10.bmp", "z2.bmp", "Z1.bmp", "z0.bmp", "z100.bmp"]
    assert sorted(names, key=natural_sort_key) == ["z0.bmp", "Z1.bmp", "z2.bmp", "z10.bmp",
                                                   "z100.bmp"]


def test_rgb_slices(tmp_path):
    import cv2

    grey = _stack("uint8", (3, 6, 7))
    d = tmp_path / "equal"
    d.mkdir()
    for z in range(3):
        cv2.imwrite(str(d / f"z{z}.png"), np.repeat(grey[z][..., None], 3, axis=2))
    s = read_stack(d, voxel_size_um=(1, 1, 1))  # equal channels: silent, exact
    np.testing.assert_array_equal(s.data, grey)
    assert s.metadata["rgb_rule"] == "rgb-equal-channels"
    rgb = np.zeros((3, 6, 7, 3), np.uint8)
    rgb[..., 0] = 100  # R
    rgb[..., 1] = 200  # G
    p = tmp_path / "rgb.tif"
    tifffile.imwrite(p, rgb, photometric="rgb")
    with pytest.warns(UserWarning, match="RGB"):
        s = read_stack(p, voxel_size_um=(1, 1, 1))
    assert s.data.shape == (3, 6, 7)
    assert (s.data == round(0.299 * 100 + 0.587 * 200)).all()


def test_constant_stack_reads(tmp_path):
    p = write_stack_tiff(tmp_path / "black.tif", np.zeros((4, 8, 8), np.uint8),
                         voxel_size_um=(1, 1, 1))
    assert read_stack(p).data.max() == 0


# ---------------------------------------------------------------------------- bad input
def test_missing_path(tmp_path):
    with pytest.raises(StackReadError, match="does not exist"):
        read_stack(tmp_path / "nope.tif")


def test_not_an_image(tmp_path):
    (tmp_path / "a.tif").write_text("hello")
    with pytest.raises(StackReadError, match="not a readable TIFF"):
        read_stack(tmp_path / "a.tif")
    (tmp_path / "a.dat").write_text("hello")
    with pytest.raises(StackReadError, match="not an image stack"):
        read_stack(tmp_path / "a.dat")


def test_2d_inputs(tmp_path):
    import cv2

    tifffile.imwrite(tmp_path / "one.tif", np.zeros((8, 9), np.uint8))
    with pytest.raises(StackReadError, match="2-D"):
        read_stack(tmp_path / "one.tif", voxel_size_um=(1, 1, 1))
    cv2.imwrite(str(tmp_path / "one.bmp"), np.zeros((8, 9), np.uint8))
    with pytest.raises(StackReadError, match="2-D"):
        read_stack(tmp_path / "one.bmp", voxel_size_um=(1, 1, 1))
    d = tmp_path / "single"
    d.mkdir()
    cv2.imwrite(str(d / "z0.png"), np.zeros((8, 9), np.uint8))
    with pytest.raises(StackReadError, match="2-D"):
        read_stack(d, voxel_size_um=(1, 1, 1))


def test_folder_errors(tmp_path):
    import cv2

    (tmp_path / "empty").mkdir()
    with pytest.raises(StackReadError, match="empty"):
        read_stack(tmp_path / "empty", voxel_size_um=(1, 1, 1))
    d = tmp_path / "text"
    d.mkdir()
    (d / "a.txt").write_text("x")
    with pytest.raises(StackReadError, match="no images"):
        read_stack(d, voxel_size_um=(1, 1, 1))
    d = tmp_path / "mixed"
    d.mkdir()
    cv2.imwrite(str(d / "z0.bmp"), np.zeros((8, 9), np.uint8))
    cv2.imwrite(str(d / "z1.bmp"), np.zeros((8, 10), np.uint8))
    with pytest.raises(StackReadError, match="different sizes"):
        read_stack(d, voxel_size_um=(1, 1, 1))
    d = tmp_path / "corrupt"
    d.mkdir()
    cv2.imwrite(str(d / "z0.bmp"), np.zeros((8, 9), np.uint8))
    (d / "z1.bmp").write_bytes(b"not a bmp")
    with pytest.raises(StackReadError, match="z1.bmp is not a readable image"):
        read_stack(d, voxel_size_um=(1, 1, 1))


def test_no_voxel_size(tmp_path):
    a = _stack("uint8")
    tifffile.imwrite(tmp_path / "plain.tif", a)
    with pytest.raises(VoxelSizeError, match=r"plain.tif has no voxel size.*--voxel-size Z Y X"):
        read_stack(tmp_path / "plain.tif")
    write_slice_folder(tmp_path / "bmp", a)
    with pytest.raises(VoxelSizeError, match=r"voxel size.*--voxel-size"):
        read_stack(tmp_path / "bmp")
    # ImageJ calibrated in xy but without a z spacing: z is unknown
    tifffile.imwrite(tmp_path / "noz.tif", a, imagej=True, resolution=(2.0, 2.0),
                     metadata={"unit": "um", "axes": "ZYX"})
    with pytest.raises(VoxelSizeError, match=r"not the z step.*--voxel-size"):
        read_stack(tmp_path / "noz.tif")
    # plain TIFF with physical resolution (cm): xy known, z not
    tifffile.imwrite(tmp_path / "cm.tif", a, resolution=(2e4, 2e4), resolutionunit="CENTIMETER")
    with pytest.raises(VoxelSizeError, match=r"0.5 x 0.5 um.*not the z step"):
        read_stack(tmp_path / "cm.tif")
    # ImageJ uncalibrated ('pixel' unit)
    tifffile.imwrite(tmp_path / "px.tif", a, imagej=True,
                     metadata={"spacing": 1.0, "unit": "pixel", "axes": "ZYX"})
    with pytest.raises(VoxelSizeError, match="no voxel size"):
        read_stack(tmp_path / "px.tif")
    # override rescues all of them
    assert read_stack(tmp_path / "noz.tif", voxel_size_um=(2, 1, 1)).voxel_size_um == (2, 1, 1)


def test_unknown_unit(tmp_path):
    tifffile.imwrite(tmp_path / "u.tif", _stack("uint8"), imagej=True, resolution=(2.0, 2.0),
                     metadata={"spacing": 1.0, "unit": "furlong", "axes": "ZYX"})
    with pytest.raises(StackReadError, match="unknown unit 'furlong'"):
        read_stack(tmp_path / "u.tif")


def test_corrupt_ome(tmp_path):
    a = _stack("uint8", (4, 6, 7))
    head = '<?xml version="1.0" encoding="UTF-8"?><OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06">'
    bad_value = (head + '<Image ID="Image:0"><Pixels DimensionOrder="XYZCT" ID="Pixels:0" '
                 'PhysicalSizeX="abc" SizeC="1" SizeT="1" SizeX="7" SizeY="6" SizeZ="4" '
                 'Type="uint8"><Channel ID="Channel:0:0" SamplesPerPixel="1"/><TiffData/>'
                 '</Pixels></Image></OME>')
    tifffile.imwrite(tmp_path / "v.ome.tif", a, description=bad_value, metadata=None,
                     photometric="minisblack")
    with pytest.raises(StackReadError, match="unreadable OME PhysicalSizeX"):
        read_stack(tmp_path / "v.ome.tif")


def test_time_series_refused(tmp_path):
    p = tmp_path / "t.tif"
    tifffile.imwrite(p, _stack("uint8", (2, 4, 6, 7)), imagej=True, resolution=(2.0, 2.0),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZYX"})
    with pytest.raises(StackReadError, match="time series of 2 frames"):
        read_stack(p)


def test_imagej_fiji_micro_sign_unit(tmp_path):
    # Fiji writes the micro sign escaped in the ASCII ImageJ description.
    p = tmp_path / "mu.tif"
    tifffile.imwrite(p, _stack("uint8"), imagej=True, resolution=(2.0, 4.0),
                     metadata={"spacing": 3.0, "unit": "\\u00B5m", "axes": "ZYX"})
    s = read_stack(p)
    assert s.voxel_size_um == pytest.approx((3.0, 0.25, 0.5))
    assert s.metadata["n_series"] == 1


def test_write_json_is_strict_nan_and_inf_become_null(tmp_path):
    from airwayimg.io import write_json

    p = write_json({"a": float("nan"), "b": [np.float32(np.inf), 1.5], "c": np.arange(2),
                    "d": {"e": np.float64(-np.inf), "f": Path("x/y")}}, tmp_path / "s.json")
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": [0, 1],
                                "d": {"e": None, "f": "x/y"}}
    with pytest.raises(TypeError, match="write_json: cannot encode object"):
        write_json({"x": object()}, tmp_path / "t.json")
    assert not (tmp_path / "t.json").exists()


def test_find_surfaces_mesh_prefers_the_folder_surfaces(tmp_path):
    from airwayimg.io import SURFACES_FILE, find_surfaces_mesh

    d = tmp_path / "run"
    d.mkdir()
    assert find_surfaces_mesh(d, {}) is None
    elsewhere = tmp_path / "export.vtk"
    elsewhere.write_text("x")
    g = {"outputs": {"mesh": str(elsewhere)}}
    assert find_surfaces_mesh(d, g) is None  # a mesh outside the folder is never read
    (d / "sub").mkdir()
    (d / "sub" / "export.vtk").write_text("x")
    inside = {"outputs": {"mesh": "sub/export.vtk"}}  # recorded relative to the folder
    assert find_surfaces_mesh(d, inside) == d / "sub" / "export.vtk"
    moved = {"outputs": {"mesh": str(tmp_path / "gone" / "m.stl")}}
    (d / "m.stl").write_text("x")
    assert find_surfaces_mesh(d, moved) == d / "m.stl"  # found by name in the folder
    (d / SURFACES_FILE).write_text("x")
    assert find_surfaces_mesh(d, g) == d / SURFACES_FILE


# ---------------------------------------------------------------------------- CSV tables
def _csv_cases():
    import pandas as pd

    rng = np.random.default_rng(3)
    x = rng.normal(size=200) * 10.0 ** rng.integers(-8, 9, size=200)
    x[[3, 7]] = np.nan
    x[[4, 5, 6]] = [np.inf, -np.inf, -0.0]
    yield "numbers", pd.DataFrame({
        "i": rng.integers(-5, 5, 200), "u": np.arange(200, dtype=np.uint16),
        "x": x, "f32": rng.normal(size=200).astype(np.float32),
        "b": rng.random(200) < 0.5, "kind": rng.choice(["apical", "basal"], 200)})
    yield "text", pd.DataFrame({
        "a": ["plain", "com,ma", 'q"uote', "new\nline", "", None, np.nan, "x"],
        "b": np.arange(8.0) / 3})
    yield "empty", pd.DataFrame({"a": np.zeros(0), "b": np.zeros(0, int)})
    # left to pandas: mixed object column, nullable ints, a single column
    yield "mixed", pd.DataFrame({"a": [1, "x"], "b": [1.5, 2.5]})
    yield "nullable", pd.DataFrame({"a": pd.array([1, None], dtype="Int64"), "b": [0.1, 0.2]})
    yield "one", pd.DataFrame({"a": ["", "x"]})


@pytest.mark.parametrize("float_format", ["%.6g", "%.10g"])
def test_write_csv_writes_what_pandas_writes(tmp_path, float_format):
    from airwayimg.io import write_csv

    for name, frame in _csv_cases():
        ours = write_csv(frame, tmp_path / f"{name}.csv", float_format=float_format)
        frame.to_csv(tmp_path / "pd.csv", index=False, float_format=float_format)
        assert ours.read_bytes() == (tmp_path / "pd.csv").read_bytes(), name
        # the same table as a dict of columns (no pandas on our side)
        columns = {k: frame[k].to_numpy(dtype=object if frame[k].dtype.kind in "OT" or
                                        str(frame[k].dtype) == "str" else None)
                   for k in frame.columns}
        write_csv(columns, tmp_path / "d.csv", float_format=float_format)
        assert (tmp_path / "d.csv").read_bytes() == ours.read_bytes(), name


def test_write_csv_columns_of_one_length(tmp_path):
    from airwayimg.io import write_csv

    with pytest.raises(ParameterError, match="one length"):
        write_csv({"a": [1, 2], "b": [1.0]}, tmp_path / "x.csv")
    assert not (tmp_path / "x.csv").exists()
