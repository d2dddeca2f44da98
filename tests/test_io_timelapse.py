"""Reading time series (T, Z, Y, X): ImageJ hyperstacks, OME-TIFF, folders of frames."""

import pickle

import numpy as np
import pytest
import tifffile

from airwayimg.errors import ParameterError, StackReadError, VoxelSizeError
from airwayimg.io import (
    FrameSequence,
    OutputBatch,
    open_stack,
    read_stack,
    write_hyperstack_tiff,
    write_slice_folder,
    write_stack_tiff,
)

VOX = (2.0, 0.8, 0.8)


def _series(shape=(3, 4, 9, 11), dtype=np.uint8, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 200, size=shape).astype(dtype)


@pytest.mark.parametrize("compression", [None, "zlib"])
def test_imagej_hyperstack_lazy_frames(tmp_path, compression):
    d = _series()
    p = tmp_path / "h.tif"
    tifffile.imwrite(p, d, imagej=True, resolution=(1 / 0.8, 1 / 0.8), compression=compression,
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZYX", "finterval": 90.0})
    s = open_stack(p)
    assert isinstance(s.frames, FrameSequence) and s.n_frames == 3
    assert s.shape == (4, 9, 11) and s.voxel_size_um == VOX
    # finterval is in ImageJ's tunit, seconds when there is none
    assert s.frame_interval_min == pytest.approx(1.5)
    assert "finterval" in s.reader["metadata_used"]["frame_interval"]
    np.testing.assert_array_equal(np.asarray(s.frames), d)
    np.testing.assert_array_equal(s.frames[2], d[2])
    np.testing.assert_array_equal(s.frames[1:][1, 3], d[2, 3])  # a slice of a sub-sequence
    np.testing.assert_array_equal(np.asarray(s.data), d[0])
    # a frame handle is small and picklable: a worker process reads the frame itself
    lazy = pickle.loads(pickle.dumps(s.frames.lazy(1)))
    np.testing.assert_array_equal(np.asarray(lazy), d[1])
    assert s.metadata["memmap"] is (compression is None)


@pytest.mark.parametrize(("tunit", "factor"), [("min", 1.0), ("sec", 1 / 60), ("hr", 60.0),
                                               ("ms", 1 / 60000)])
def test_imagej_tunit(tmp_path, tunit, factor):
    p = tmp_path / "h.tif"
    tifffile.imwrite(p, _series(), imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZYX", "finterval": 3.0,
                               "tunit": tunit})
    assert open_stack(p).frame_interval_min == pytest.approx(3.0 * factor)


def test_ome_time_increment_and_delta_t(tmp_path):
    d = _series()
    p = tmp_path / "o.ome.tif"
    tifffile.imwrite(p, d, ome=True, metadata={
        "axes": "TZYX", "PhysicalSizeX": 0.8, "PhysicalSizeY": 0.8, "PhysicalSizeZ": 2.0,
        "TimeIncrement": 2.0, "TimeIncrementUnit": "h"})
    s = open_stack(p)
    assert s.frame_interval_min == pytest.approx(120.0) and s.voxel_size_um == VOX
    np.testing.assert_array_equal(np.asarray(s.frames), d)
    # no TimeIncrement: the DeltaT of the planes (seconds by default)
    planes = [{"TheT": t, "TheZ": z, "TheC": 0, "DeltaT": 45.0 * t}
              for t in range(3) for z in range(4)]
    q = tmp_path / "q.ome.tif"
    tifffile.imwrite(q, d, ome=True, metadata={
        "axes": "TZYX", "PhysicalSizeX": 0.8, "PhysicalSizeY": 0.8, "PhysicalSizeZ": 2.0,
        "Plane": {k: [pl[k] for pl in planes] for k in planes[0]}})
    assert open_stack(q).frame_interval_min == pytest.approx(0.75)


def test_no_interval_and_overrides(tmp_path):
    p = tmp_path / "h.tif"
    tifffile.imwrite(p, _series(), imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZYX"})
    s = open_stack(p)
    assert s.frame_interval_min is None
    assert s.reader["metadata_used"]["frame_interval"] == "none found"
    s = open_stack(p, frame_interval_min=4.0, voxel_size_um=(1, 1, 1))
    assert s.frame_interval_min == 4.0 and s.voxel_size_um == (1.0, 1.0, 1.0)
    assert s.voxel_size_source == "override"
    for bad in (0, -1, float("nan"), "x", True):
        with pytest.raises(ParameterError, match="frame interval"):
            open_stack(p, frame_interval_min=bad)
    # an unknown time unit is one sentence, unless the interval is given
    u = tmp_path / "u.tif"
    tifffile.imwrite(u, _series(), imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZYX", "finterval": 2,
                               "tunit": "fortnight"})
    with pytest.raises(StackReadError, match="unknown time unit 'fortnight'.*--frame-interval"):
        open_stack(u)
    assert open_stack(u, frame_interval_min=2.5).frame_interval_min == 2.5


def test_channels_of_a_hyperstack(tmp_path):
    d = _series((3, 4, 2, 9, 11))
    p = tmp_path / "c.tif"
    tifffile.imwrite(p, d, imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZCYX"})
    with pytest.raises(StackReadError, match="2 channels; pass --channel"):
        open_stack(p)
    s = open_stack(p, channel=1)
    np.testing.assert_array_equal(np.asarray(s.frames), d[:, :, 1])
    assert s.metadata["channel"] == 1 and s.metadata["n_channels"] == 2


def test_read_stack_still_refuses_time_series(tmp_path):
    p = tmp_path / "h.tif"
    tifffile.imwrite(p, _series(), imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TZYX"})
    with pytest.raises(StackReadError, match="time series of 3 frames"):
        read_stack(p)
    # a hyperstack of single images whose frames are really slices: said so
    q = tmp_path / "tyx.tif"
    tifffile.imwrite(q, _series()[:, 0], imagej=True, resolution=(1.25, 1.25),
                     metadata={"spacing": 2.0, "unit": "um", "axes": "TYX"})
    with pytest.raises(StackReadError, match="single 2-D images.*Image > Properties"):
        open_stack(q)


def test_a_single_stack_is_frame_zero(tmp_path):
    a = _series((4, 9, 11))
    p = write_stack_tiff(tmp_path / "s.tif", a, voxel_size_um=VOX)
    s = open_stack(p)
    assert s.n_frames == 1 and s.frame_interval_min is None
    np.testing.assert_array_equal(s.frames[0], a)
    r = read_stack(p)
    assert r.reader == s.reader and r.metadata == s.metadata


def test_folder_of_frame_stacks(tmp_path):
    d = _series()
    f = tmp_path / "frames"
    for t in (0, 1, 2):  # natural order: t2 before t10
        write_stack_tiff(f / f"t{[0, 2, 10][t]}.tif", d[t], voxel_size_um=VOX)
    s = open_stack(f)
    assert s.n_frames == 3 and s.voxel_size_um == VOX and s.metadata["format"] == "frame-stacks"
    np.testing.assert_array_equal(np.asarray(s.frames), d)
    with pytest.raises(StackReadError, match="time series of 3 frames"):
        read_stack(f)
    # a frame with another slice count: one sentence naming the first bad frame
    write_stack_tiff(f / "t11.tif", d[0, :3], voxel_size_um=VOX)
    write_stack_tiff(f / "t12.tif", d[0, :2], voxel_size_um=VOX)
    with pytest.raises(StackReadError, match=r"frame 3 \(t11.tif\) is 3 slices of 9 x 11"):
        open_stack(f)
    (f / "t11.tif").unlink()
    (f / "t12.tif").unlink()
    write_stack_tiff(f / "t11.tif", d[0, :, :8], voxel_size_um=VOX)
    with pytest.raises(StackReadError, match="frame 3.*4 slices of 8 x 11"):
        open_stack(f)
    (f / "t11.tif").unlink()
    write_stack_tiff(f / "t11.tif", d[0], voxel_size_um=(2.0, 0.5, 0.5))
    with pytest.raises(StackReadError, match=r"frame 3 \(t11.tif\) has voxel size"):
        open_stack(f)
    assert open_stack(f, voxel_size_um=VOX).n_frames == 4
    (f / "t11.tif").unlink()
    write_stack_tiff(f / "t11.tif", d[0].astype(np.uint16), voxel_size_um=VOX)
    with pytest.raises(StackReadError, match="frame 3.*uint16.*pixel type"):
        open_stack(f)


def test_folder_of_frame_folders(tmp_path):
    d = _series()
    f = tmp_path / "frames"
    for t in range(3):
        write_slice_folder(f / f"t{t:03d}", d[t], fmt="png")
    with pytest.raises(VoxelSizeError, match="--voxel-size"):
        open_stack(f)
    s = open_stack(f, voxel_size_um=VOX, frame_interval_min=3)
    assert s.n_frames == 3 and s.frame_interval_min == 3.0
    np.testing.assert_array_equal(np.asarray(s.frames), d)
    with pytest.raises(StackReadError, match="time series of 3 frames"):
        read_stack(f, voxel_size_um=VOX)
    write_slice_folder(f / "t003", d[0, :3], fmt="png")
    with pytest.raises(StackReadError, match=r"frame 3 \(t003/\) is 3 slices"):
        open_stack(f, voxel_size_um=VOX)


def test_slice_folder_is_still_one_stack(tmp_path):
    a = _series((4, 9, 11))
    write_slice_folder(tmp_path / "z", a, fmt="tif")
    s = open_stack(tmp_path / "z", voxel_size_um=VOX)
    assert s.n_frames == 1
    np.testing.assert_array_equal(np.asarray(s.data), a)


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32"])
def test_write_hyperstack_round_trip(tmp_path, dtype):
    d = _series(dtype=dtype)
    p = write_hyperstack_tiff(tmp_path / "h.tif", iter(d), shape=d.shape, dtype=dtype,
                              voxel_size_um=VOX, frame_interval_min=2.5, compression="zlib")
    s = open_stack(p)
    np.testing.assert_array_equal(np.asarray(s.frames), d)
    assert s.frame_interval_min == pytest.approx(2.5) and s.voxel_size_um == VOX
    with tifffile.TiffFile(p) as tf:  # Fiji's view: frames and slices, minutes
        md = tf.imagej_metadata
        assert (md["frames"], md["slices"], md["tunit"]) == (3, 4, "min")
    with pytest.raises(ParameterError, match="frame 1 has shape"):
        write_hyperstack_tiff(tmp_path / "bad.tif", [d[0], d[1, :2]], shape=d.shape,
                              dtype=dtype, voxel_size_um=VOX)
    assert not (tmp_path / "bad.tif").exists()


def test_output_batch_detach_adopt(tmp_path):
    worker = OutputBatch()
    worker.path(tmp_path / "a.txt").write_text("a")
    pending = worker.detach()
    with OutputBatch() as parent:
        parent.adopt(pending)
        assert not (tmp_path / "a.txt").exists()
    assert (tmp_path / "a.txt").read_text() == "a"
    # a failed parent removes what it adopted
    worker = OutputBatch()
    worker.path(tmp_path / "b.txt").write_text("b")
    with pytest.raises(RuntimeError), OutputBatch() as parent:
        parent.adopt(worker.detach())
        raise RuntimeError
    assert list(tmp_path.iterdir()) == [tmp_path / "a.txt"]
