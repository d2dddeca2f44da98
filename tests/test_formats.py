"""Microscope files: OME-Zarr, Zeiss CZI, Imaris IMS and OME-TIFF written here and read back
(voxel size and pixels exact); Nikon ND2 and Leica LIF metadata parsing on stand-in objects;
the suffix registry, the missing-extra sentence and ``process`` on a vendor file."""

from __future__ import annotations

import contextlib
import io as _io
import json
import shutil
import sys
import types
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from airwayimg.cli import main
from airwayimg.errors import ReaderMissingError, StackReadError, VoxelSizeError
from airwayimg.io import STACK_READERS, open_stack, read_stack

RNG = np.random.default_rng(16)
TCZYX = RNG.integers(0, 60000, (2, 3, 5, 12, 14), dtype=np.uint16)


def _run(argv):
    o, e = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = main(argv)
    return rc, o.getvalue(), e.getvalue()


# ---------------------------------------------------------------------------- writers
def write_ome_zarr(path, data, *, axes, scale, units, version, chunks=None):
    """An OME-Zarr image written by ome-zarr-py (NGFF ``version`` 0.4 or 0.5)."""
    zarr = pytest.importorskip("zarr", reason="zarr is in the [formats] extra")
    ome_writer = pytest.importorskip("ome_zarr.writer", reason="ome-zarr writes the test files")
    from ome_zarr.format import FormatV04, FormatV05

    fmt = {"0.4": FormatV04(), "0.5": FormatV05()}[version]
    root = zarr.open_group(str(path), mode="w", zarr_format=2 if version == "0.4" else 3)
    scale = {a: scale.get(a, 1.0) for a in axes}  # channel axes get 1.0 (a writer warning)
    ome_writer.write_image(
        data, group=root, axes=list(axes), scale=scale, axes_units=units, scale_factors=[],
        fmt=fmt, storage_options=None if chunks is None else {"chunks": tuple(chunks)},
    )
    return path


def write_ims(path, data_tczyx, *, voxel_um, unit="um", pad=(0, 3, 2), times=None, names=None):
    """An Imaris 5.5 file (HDF5) in the layout Imaris writes: attributes as arrays of 1-byte
    strings, data padded beyond the image size, extents in ``unit``."""
    import h5py

    def text(v):
        return np.array(list(str(v)), dtype="S1")

    t, c, z, y, x = data_tczyx.shape
    dz, dy, dx = voxel_um
    with h5py.File(path, "w") as f:
        f.attrs["ImarisDataSet"] = text("ImarisDataSet")
        f.attrs["ImarisVersion"] = text("5.5.0")
        info = f.create_group("DataSetInfo/Image")
        for k, v in {"X": x, "Y": y, "Z": z, "Unit": unit, "ExtMin0": 10.0, "ExtMin1": -4.0,
                     "ExtMin2": 0.0, "ExtMax0": 10.0 + x * dx, "ExtMax1": -4.0 + y * dy,
                     "ExtMax2": z * dz}.items():
            info.attrs[k] = text(v)
        tinfo = f.create_group("DataSetInfo/TimeInfo")
        tinfo.attrs["DatasetTimePoints"] = text(t)
        for i, stamp in enumerate(times or [f"2026-01-01 10:{i:02d}:00.000" for i in range(t)]):
            tinfo.attrs[f"TimePoint{i + 1}"] = text(stamp)
        for ci in range(c):
            g = f.create_group(f"DataSetInfo/Channel {ci}")
            g.attrs["Name"] = text((names or [f"ch{k}" for k in range(c)])[ci])
        for ti in range(t):
            for ci in range(c):
                g = f.create_group(f"DataSet/ResolutionLevel 0/TimePoint {ti}/Channel {ci}")
                padded = np.zeros((z + pad[0], y + pad[1], x + pad[2]), data_tczyx.dtype)
                padded[:z, :y, :x] = data_tczyx[ti, ci]
                fill = np.iinfo(padded.dtype).max  # padding must never be read
                padded[z:, :, :] = fill
                padded[:, y:, :] = fill
                padded[:, :, x:] = fill
                g.create_dataset("Data", data=padded, chunks=True, compression="gzip")
                for k, v in {"ImageSizeX": x, "ImageSizeY": y, "ImageSizeZ": z}.items():
                    g.attrs[k] = text(v)
    return path


def write_czi(path, data_tczyx, *, distance_m, names=None):
    """A CZI written by pylibCZIrw (the distances as ZEN stores them, in metres)."""
    pyczi = pytest.importorskip("pylibCZIrw.czi", reason="pylibCZIrw writes the CZI test files")
    t, c, z = data_tczyx.shape[:3]
    with pyczi.create_czi(str(path), exist_ok=True) as doc:
        for ti in range(t):
            for ci in range(c):
                for zi in range(z):
                    doc.write(data=data_tczyx[ti, ci, zi], plane={"T": ti, "C": ci, "Z": zi})
        dz, dy, dx = distance_m
        doc.write_metadata(
            document_name="test", channel_names=dict(enumerate(names or [])),
            scale_x=dx, scale_y=dy, scale_z=dz,
        )
    return path


# ---------------------------------------------------------------------------- OME-Zarr
@pytest.mark.parametrize("version", ["0.4", "0.5"])
def test_ome_zarr_round_trip_voxel_size_pixels_time(tmp_path, version):
    p = write_ome_zarr(
        tmp_path / "a.ome.zarr", TCZYX, axes="tczyx",
        scale={"t": 90.0, "z": 2.5, "y": 0.4, "x": 350.0},
        units={"t": "second", "z": "micrometer", "y": "micrometer", "x": "nanometer"},
        version=version,
    )
    s = open_stack(p, channel=1)
    assert s.voxel_size_um[:2] == (2.5, 0.4)  # micrometer: exact
    assert s.voxel_size_um[2] == pytest.approx(0.35, rel=1e-15)  # 350 nanometer
    assert s.voxel_size_source == "ome-zarr"
    assert s.n_frames == 2 and s.frame_interval_min == pytest.approx(1.5)
    import dask.array as da

    assert isinstance(s.frames, da.Array) and isinstance(s.data, da.Array)  # lazy
    np.testing.assert_array_equal(np.asarray(s.frames), TCZYX[:, 1])
    np.testing.assert_array_equal(np.asarray(s.data[3]), TCZYX[0, 1, 3])  # one slice
    assert s.metadata["n_channels"] == 3 and s.metadata["shape"] == [5, 12, 14]
    assert s.reader["library"] == "zarr" and s.reader["metadata_used"]["ngff_version"] == version
    assert s.reader["metadata_used"]["scale"] == [90.0, 1.0, 2.5, 0.4, 350.0]
    with pytest.raises(StackReadError, match="time series of 2 frames"):
        read_stack(p, channel=1)


@pytest.mark.parametrize("version", ["0.4", "0.5"])
def test_ome_zarr_zyx_read_into_memory(tmp_path, version):
    zyx = TCZYX[0, 0]
    p = write_ome_zarr(
        tmp_path / "b.zarr", zyx, axes="zyx", scale={"z": 3.0, "y": 0.5, "x": 0.5},
        units={"z": "micrometer", "y": "micrometer", "x": "micrometer"}, version=version,
    )
    s = read_stack(p)
    assert isinstance(s.data, np.ndarray) and s.data.dtype == np.uint16
    np.testing.assert_array_equal(s.data, zyx)
    assert s.voxel_size_um == (3.0, 0.5, 0.5) and s.n_frames == 1
    with pytest.raises(StackReadError, match="1 channel"):
        read_stack(p, channel=1)


def test_ome_zarr_channels_need_a_choice_and_units_missing_warn(tmp_path):
    p = write_ome_zarr(tmp_path / "c.zarr", TCZYX[0], axes="czyx",
                       scale={"z": 2.0, "y": 1.0, "x": 1.0}, units={}, version="0.4")
    with pytest.warns(UserWarning, match="no unit"), pytest.raises(
        StackReadError, match="3 channels; pass --channel"
    ):
        read_stack(p)
    with pytest.warns(UserWarning, match="taken as micrometres"):
        s = read_stack(p, channel=2)
    assert s.voxel_size_um == (2.0, 1.0, 1.0)
    assert s.reader["metadata_used"]["unit_assumed_micrometer"] == ["z", "y", "x"]


def test_ome_zarr_not_an_image(tmp_path):
    zarr = pytest.importorskip("zarr", reason="zarr is in the [formats] extra")
    zarr.open_group(str(tmp_path / "plain.zarr"), mode="w")
    with pytest.raises(StackReadError, match="without OME-NGFF 'multiscales'"):
        read_stack(tmp_path / "plain.zarr")


# ---------------------------------------------------------------------------- IMS
def test_ims_round_trip(tmp_path):
    pytest.importorskip("dask", reason="dask is in the [formats] extra")
    p = write_ims(tmp_path / "a.ims", TCZYX, voxel_um=(2.0, 0.25, 0.5), names=["a", "b", "c"])
    s = open_stack(p, channel=2)
    assert s.voxel_size_um == pytest.approx((2.0, 0.25, 0.5), rel=1e-12)
    assert s.n_frames == 2 and s.frame_interval_min == pytest.approx(1.0)
    np.testing.assert_array_equal(np.asarray(s.frames), TCZYX[:, 2])  # padding cropped
    assert s.metadata["channel_names"] == ["a", "b", "c"]
    assert s.reader["format"] == "imaris-ims" and s.reader["library"] == "h5py"
    one = write_ims(tmp_path / "b.ims", TCZYX[:1, :1], voxel_um=(1500, 500, 500), unit="nm")
    s1 = read_stack(one)
    np.testing.assert_array_equal(s1.data, TCZYX[0, 0])
    assert s1.voxel_size_um == pytest.approx((1.5, 0.5, 0.5), rel=1e-12)
    # the extents read in um where they are nm: an implausible voxel, refused
    slip = write_ims(tmp_path / "c.ims", TCZYX[:1, :1], voxel_um=(1.5, 0.5, 0.5), unit="nm")
    with pytest.raises(VoxelSizeError, match="not plausible"):
        read_stack(slip)


def test_ims_not_imaris(tmp_path):
    import h5py

    with h5py.File(tmp_path / "x.ims", "w") as f:
        f["a"] = np.zeros(3)
    with pytest.raises(StackReadError, match="without the Imaris layout"):
        read_stack(tmp_path / "x.ims")
    (tmp_path / "y.ims").write_bytes(b"not hdf5")
    with pytest.raises(StackReadError, match="not a readable HDF5"):
        read_stack(tmp_path / "y.ims")


# ---------------------------------------------------------------------------- CZI
def test_czi_round_trip(tmp_path):
    pytest.importorskip("dask", reason="dask is in the [formats] extra")
    p = write_czi(tmp_path / "a.czi", TCZYX, distance_m=(2e-6, 2.5e-7, 4e-7),
                  names=["dapi", "gfp", "rfp"])
    s = open_stack(p, channel=1)
    assert s.voxel_size_um == pytest.approx((2.0, 0.25, 0.4), rel=1e-12)
    assert s.n_frames == 2
    np.testing.assert_array_equal(np.asarray(s.frames), TCZYX[:, 1])
    assert s.metadata["channel_names"] == ["dapi", "gfp", "rfp"]
    assert s.reader["library"] == "pylibCZIrw"
    assert s.reader["metadata_used"]["Scaling/Items/Distance (m)"]["Z"] == pytest.approx(2e-6)
    one = write_czi(tmp_path / "b.czi", TCZYX[:1, :1], distance_m=(1e-6, 5e-7, 5e-7))
    s1 = read_stack(one)
    np.testing.assert_array_equal(s1.data, TCZYX[0, 0])
    assert s1.voxel_size_um == pytest.approx((1.0, 0.5, 0.5), rel=1e-12)


def test_czi_micrometres_written_as_metres_refused_unless_overridden(tmp_path):
    pytest.importorskip("dask", reason="dask is in the [formats] extra")
    p = write_czi(tmp_path / "um.czi", TCZYX[:1, :1], distance_m=(2.0, 0.5, 0.5))
    with pytest.raises(VoxelSizeError, match="looks like micrometres"):
        read_stack(p)
    assert read_stack(p, voxel_size_um=(2, 0.5, 0.5)).voxel_size_source == "override"


def test_czi_garbage(tmp_path):
    pytest.importorskip("pylibCZIrw", reason="pylibCZIrw is in the [formats] extra")
    (tmp_path / "x.czi").write_bytes(b"\0" * 100)
    with pytest.raises(StackReadError, match="not a readable CZI"):
        read_stack(tmp_path / "x.czi")


# ---------------------------------------------------------------------------- OME-TIFF
def test_ome_tiff_channels_round_trip(tmp_path):
    import tifffile

    czyx = TCZYX[0]
    p = tmp_path / "a.ome.tif"
    tifffile.imwrite(p, czyx, ome=True, metadata={
        "axes": "CZYX", "PhysicalSizeX": 0.35, "PhysicalSizeY": 0.4, "PhysicalSizeZ": 2.5,
        "PhysicalSizeXUnit": "µm", "PhysicalSizeYUnit": "µm", "PhysicalSizeZUnit": "µm"})
    s = read_stack(p, channel=2)
    np.testing.assert_array_equal(s.data, czyx[2])
    assert s.voxel_size_um == (2.5, 0.4, 0.35)
    assert s.reader["library"] == "tifffile" and "PhysicalSize" in str(s.reader)


# ---------------------------------------------------------------------------- ND2, LIF
def _nd2_stand_in(sizes, calibrated=(True, True, True), cal=(0.3, 0.3, 1.5), loops=()):
    vol = types.SimpleNamespace(axesCalibrated=calibrated, axesCalibration=cal)
    ch = [types.SimpleNamespace(channel=types.SimpleNamespace(name=f"c{i}"), volume=vol)
          for i in range(sizes.get("C", 1))]
    return types.SimpleNamespace(sizes=sizes, is_rgb=False, experiment=list(loops),
                                 metadata=types.SimpleNamespace(channels=ch))


def test_nd2_metadata_parsing():
    from airwayimg.formats.nikon import parse_nd2

    loop = types.SimpleNamespace(
        type="TimeLoop",
        parameters=types.SimpleNamespace(periodMs=30000.0, periodDiff=types.SimpleNamespace(
            avg=31500.0)),
    )
    info = parse_nd2(_nd2_stand_in({"T": 4, "Z": 9, "C": 2, "Y": 64, "X": 80}, loops=[loop]), "f")
    assert info["axes"] == "TZCYX" and info["voxel_size_um"] == (1.5, 0.3, 0.3)
    assert info["frame_interval_min"] == pytest.approx(31.5 / 60) and info["channel_names"] == [
        "c0", "c1"]
    unz = parse_nd2(_nd2_stand_in({"Z": 9, "Y": 4, "X": 4}, calibrated=(True, True, False)), "f")
    assert unz["voxel_size_um"] == (None, 0.3, 0.3) and unz["frame_interval_min"] is None
    ne = types.SimpleNamespace(type="NETimeLoop", parameters=types.SimpleNamespace(
        periods=[types.SimpleNamespace(periodMs=120000.0)]))
    assert parse_nd2(_nd2_stand_in({"T": 2, "Z": 3, "Y": 4, "X": 4}, loops=[ne]),
                     "f")["frame_interval_min"] == pytest.approx(2.0)
    with pytest.raises(StackReadError, match="3 stage positions"):
        parse_nd2(_nd2_stand_in({"P": 3, "Z": 3, "Y": 4, "X": 4}), "f.nd2")
    rgb = _nd2_stand_in({"Z": 3, "Y": 4, "X": 4, "S": 3})
    with pytest.raises(StackReadError, match="RGB"):
        parse_nd2(rgb, "f.nd2")


def _lif_xml(dims, channels=("Green", "Red")):
    d = "".join(
        f'<DimensionDescription DimID="{i}" NumberOfElements="{n}" Length="{length}" '
        f'Unit="{u}"/>' for i, n, length, u in dims)
    c = "".join(f'<ChannelDescription LUTName="{n}"/>' for n in channels)
    return ET.fromstring(
        f"<Element><Data><Image><ImageDescription><Channels>{c}</Channels><Dimensions>{d}"
        "</Dimensions></ImageDescription></Image></Data></Element>")


def test_lif_metadata_parsing():
    from airwayimg.formats.leica import parse_lif_dimensions

    el = _lif_xml([(1, 512, 511 * 0.2e-6, "m"), (2, 256, 255 * 0.25e-6, "m"),
                   (3, 31, -30 * 1.5e-6, "m"), (4, 5, 4 * 180.0, "s")])
    info = parse_lif_dimensions(el, "f.lif")
    assert info["voxel_size_um"] == pytest.approx((1.5, 0.25, 0.2), rel=1e-12)
    assert info["frame_interval_min"] == pytest.approx(3.0)
    assert info["sizes"] == {"X": 512, "Y": 256, "Z": 31, "T": 5}
    assert info["channel_names"] == ["Green", "Red"]
    flat = parse_lif_dimensions(_lif_xml([(1, 8, 7e-6, "m"), (2, 8, 7e-6, "m")]), "f.lif")
    assert flat["voxel_size_um"] == (None, pytest.approx(1.0), pytest.approx(1.0))
    with pytest.raises(StackReadError, match="no dimension description"):
        parse_lif_dimensions(ET.fromstring("<Element/>"), "f.lif")


# ---------------------------------------------------------------------------- registry
def test_registry_covers_the_formats():
    assert {".zarr", ".czi", ".nd2", ".lif", ".ims"} <= set(STACK_READERS)
    for entry in STACK_READERS.values():
        assert entry.extra == "formats" and ":" in entry.function


@pytest.mark.parametrize(
    ("suffix", "module", "label"),
    [(".nd2", "nd2", "Nikon ND2"), (".lif", "liffile", "Leica LIF"),
     (".czi", "pylibCZIrw", "Zeiss CZI"), (".ims", "dask", "Imaris IMS")],
)
def test_missing_reader_names_the_extra(tmp_path, monkeypatch, suffix, module, label):
    f = tmp_path / f"a{suffix}"
    f.write_bytes(b"x" * 64)
    for name in list(sys.modules):
        if name == module or name.startswith(module + "."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, module, None)  # import now fails as if not installed
    with pytest.raises(ReaderMissingError) as exc:
        read_stack(f)
    msg = str(exc.value)
    assert str(f) in msg and module in msg and "pip install 'airwayimg[formats]'" in msg
    assert label.split()[-1] in msg and msg.count(". ") == 0  # one sentence
    rc, out, err = _run(["process", str(f), "--out", str(tmp_path / "o")])
    assert rc == 2 and 'airwayimg[formats]' in err and not (tmp_path / "o").exists()


def test_garbage_vendor_files_one_sentence(tmp_path):
    pytest.importorskip("nd2", reason="nd2 is in the [formats] extra")
    pytest.importorskip("liffile", reason="liffile is in the [formats] extra")
    for name, what in (("x.nd2", "not a readable ND2"), ("x.lif", "not a readable LIF")):
        (tmp_path / name).write_bytes(b"garbage" * 20)
        with pytest.raises(StackReadError, match=what):
            read_stack(tmp_path / name)


# ---------------------------------------------------------------------------- process
def test_process_reads_a_vendor_file_and_records_the_reader(tmp_path):
    from airwayimg.synthetic import make_synthetic_stack

    syn = make_synthetic_stack("straight", shape=(24, 128, 128), voxel_size_um=(2.0, 0.8, 0.8),
                               seed=3)
    img = syn.image
    p = write_ome_zarr(tmp_path / "tube.ome.zarr", img, axes="zyx",
                       scale={"z": 2.0, "y": 0.8, "x": 0.8},
                       units={a: "micrometer" for a in "zyx"}, version="0.5")
    out = tmp_path / "out"
    rc, _, err = _run(["process", str(p), "--out", str(out), "--quiet"])
    assert rc == 0, err
    g = json.loads((out / "geometry.json").read_text())
    assert g["voxel_size_um"] == [2.0, 0.8, 0.8] and g["voxel_size_source"] == "ome-zarr"
    assert g["reader"]["format"] == "ome-zarr" and g["reader"]["library"] == "zarr"
    assert g["reader"]["metadata_used"]["ngff_version"] == "0.5"
    # the same pixels as a TIFF give the same tube
    from airwayimg.io import write_stack_tiff

    tif = write_stack_tiff(tmp_path / "tube.tif", img, voxel_size_um=(2.0, 0.8, 0.8))
    rc, _, err = _run(["process", str(tif), "--out", str(tmp_path / "out_tif"), "--quiet"])
    assert rc == 0, err
    assert (out / "axis.csv").read_bytes() == (tmp_path / "out_tif" / "axis.csv").read_bytes()
    # a time series is processed frame by frame (each frame as the TIFF above), with the
    # frame interval of the file (60 s)
    t2 = write_ome_zarr(tmp_path / "t2.zarr", np.stack([img, img]), axes="tzyx",
                        scale={"t": 60.0, "z": 2.0, "y": 0.8, "x": 0.8},
                        units={"t": "second", **{a: "micrometer" for a in "zyx"}}, version="0.4")
    rc, _, err = _run(["process", str(t2), "--out", str(tmp_path / "o2"), "--quiet"])
    assert rc == 0, err
    ts = pd.read_csv(tmp_path / "o2" / "timeseries.csv")
    assert ts["time_min"].tolist() == [0.0, 1.0]
    assert ts[["drift_x_um", "drift_y_um", "drift_z_um"]].abs().to_numpy().max() < 1e-6
    for t in (0, 1):
        frame_axis = tmp_path / "o2" / "frames" / f"t000{t}" / "axis.csv"
        assert frame_axis.read_bytes() == (tmp_path / "out_tif" / "axis.csv").read_bytes()
    shutil.rmtree(out)


def test_czi_metadata_parsing_time_channels_and_units():
    from airwayimg.formats.zeiss import parse_czi_metadata

    md = {"ImageDocument": {"Metadata": {
        "Scaling": {"Items": {"Distance": {"@Id": "X", "Value": "4E-07"}}},
        "Information": {"Image": {"Dimensions": {
            "Channels": {"Channel": {"@Id": "Channel:0", "@Name": "EGFP"}},
            "T": {"Positions": {"Interval": {"Start": "0", "Increment": "120"}}}}}}}}}
    info = parse_czi_metadata(md, "a.czi")
    assert info["voxel_size_um"] == (None, None, pytest.approx(0.4))
    assert info["channel_names"] == ["EGFP"] and info["frame_interval_min"] == pytest.approx(2.0)
    assert info["voxel_error"] is None
    bad = parse_czi_metadata({"ImageDocument": {"Metadata": {"Scaling": {"Items": {
        "Distance": [{"@Id": "X", "Value": "0.4"}]}}}}}, "b.czi")
    assert "looks like micrometres" in bad["voxel_error"]


def test_ims_info_without_extent_has_no_voxel_size():
    from airwayimg.formats.imaris import parse_ims_info

    def text(v):
        return np.array(list(str(v)), dtype="S1")

    info = parse_ims_info({"X": text(8), "Y": text(6), "Z": text(4)}, None, "a.ims")
    assert info["size_zyx"] == (4, 6, 8) and info["voxel_size_um"] == (None, None, None)
    with pytest.raises(StackReadError, match="image size Z"):
        parse_ims_info({"X": text(8), "Y": text(6)}, None, "a.ims")
