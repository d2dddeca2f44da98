"""The napari plugin without a window: manifest, readers' layer data, and both widgets driven
on a ``ViewerModel`` (Qt offscreen unless a display is there, e.g. pytest-xvfb's).

The process folder comes from a tilted synthetic tube on an anisotropic grid (dz = 2.5 x dx)
and a non-square field, so a mesh turned by 90 degrees (x, y, z vs z, y, x) or a scale
dropped (voxels vs um) shows as a large error.
"""

from __future__ import annotations

import contextlib
import io as _io
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import ndimage as ndi

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

napari = pytest.importorskip(
    "napari", reason='napari is not installed (pip install "airwayimg[napari]", Python >= 3.11)'
)
pytest.importorskip("magicgui", reason="magicgui comes with the [napari] extra")
pytest.importorskip("pytestqt", reason="pytest-qt is in the [napari-test] extra")

from napari.components import ViewerModel  # noqa: E402
from napari.layers import Layer  # noqa: E402

from airwayimg.cli import main  # noqa: E402
from airwayimg.io import write_stack_tiff  # noqa: E402
from airwayimg.napari_plugin import _layers, _reader  # noqa: E402
from airwayimg.synthetic import make_spindles, make_synthetic_stack  # noqa: E402

VOXEL = (2.0, 0.8, 0.8)
MANIFEST = Path(_layers.__file__).with_name("napari.yaml")


def _run(argv):
    o, e = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
        rc = main(argv)
    return rc, o.getvalue(), e.getvalue()


@pytest.fixture(scope="module")
def tube(tmp_path_factory):
    """A tilted tube, its TIFF and its process folder."""
    root = tmp_path_factory.mktemp("napari")
    syn = make_synthetic_stack("tilted", shape=(30, 144, 176), voxel_size_um=VOXEL,
                               angle_deg=30, azimuth_deg=35, seed=5)
    tif = write_stack_tiff(root / "tube.tif", syn.image, voxel_size_um=VOXEL)
    out = root / "tube_out"
    rc, _, err = _run(["process", str(tif), "--out", str(out), "--quiet"])
    assert rc == 0, err
    return {"syn": syn, "tif": tif, "out": out, "root": root}


def _model(layer_data):
    viewer = ViewerModel()
    for t in layer_data:
        viewer.layers.append(Layer.create(*t))
    return viewer


def _world(layer, data):
    return np.array([layer.data_to_world(p) for p in np.asarray(data)], float)


# ---------------------------------------------------------------------------- manifest
def test_manifest_is_valid_and_registered():
    npe2 = pytest.importorskip("npe2", reason="npe2 comes with the [napari] extra")
    from importlib.metadata import entry_points

    pm = npe2.PluginManifest.from_file(MANIFEST)
    assert pm.name == "airwayimg"
    commands = {c.id for c in pm.contributions.commands}
    assert {"airwayimg.get_reader", "airwayimg.make_process_widget",
            "airwayimg.make_spindle_widget"} <= commands
    for c in pm.contributions.commands:  # every python_name resolves
        mod, name = c.python_name.split(":")
        assert callable(getattr(__import__(mod, fromlist=[name]), name))
    eps = [e for e in entry_points(group="napari.manifest") if e.name == "airwayimg"]
    assert eps and eps[0].value == "airwayimg.napari_plugin:napari.yaml"


def test_library_never_imports_napari():
    """Only the plugin subpackage may import napari (so the library works without it)."""
    pkg = Path(_layers.__file__).parents[1]
    for py in pkg.rglob("*.py"):
        if "napari_plugin" in py.parts:
            continue
        text = py.read_text(encoding="utf-8")
        assert "import napari" not in text and "from napari" not in text, py


# ---------------------------------------------------------------------------- readers
def test_get_reader_dispatch(tube, tmp_path):
    assert _reader.get_reader(str(tube["out"])) is _reader.read_process_folder
    assert _reader.get_reader([str(tube["tif"])]) is _reader.read_stack_layers
    assert _reader.get_reader(str(tmp_path / "x.czi")) is _reader.read_stack_layers
    (tmp_path / "notes.txt").write_text("x")
    assert _reader.get_reader(str(tmp_path / "notes.txt")) is None
    assert _reader.get_reader(str(tmp_path)) is None  # a folder of no images
    assert _reader.get_reader([str(tube["tif"]), str(tube["tif"])]) is None


def test_stack_reader_scale_is_the_voxel_size(tube):
    (data, kwargs, kind), = _reader.read_stack_layers(str(tube["tif"]))
    assert kind == "image" and kwargs["scale"] == VOXEL and kwargs["name"] == "tube"
    np.testing.assert_array_equal(np.asarray(data), tube["syn"].image)
    assert kwargs["metadata"]["voxel_size_source"] == "imagej"


def test_stack_reader_channels_and_time(tmp_path):
    """A 2-channel time series (OME-Zarr): one lazy layer per channel, (T, Z, Y, X), with
    scale (1, dz, dy, dx) and the channel names."""
    pytest.importorskip("ome_zarr", reason="ome-zarr writes the test file")
    from test_formats import write_ome_zarr

    data = np.random.default_rng(0).integers(0, 255, (3, 2, 4, 10, 12), dtype=np.uint8)
    p = write_ome_zarr(tmp_path / "t.zarr", data, axes="tczyx",
                       scale={"t": 60.0, "z": 2.0, "y": 0.5, "x": 0.5},
                       units={"t": "second", "z": "micrometer", "y": "micrometer",
                              "x": "micrometer"}, version="0.5")
    assert _reader.get_reader(str(p)) is _reader.read_stack_layers
    layers = _reader.read_stack_layers(str(p))
    assert [k["name"] for _, k, _ in layers] == ["t [ch0]", "t [ch1]"]
    for c, (d, k, kind) in enumerate(layers):
        assert kind == "image" and k["scale"] == (1.0, 2.0, 0.5, 0.5) and d.shape == (3, 4, 10, 12)
        assert k["metadata"]["frame_interval_min"] == pytest.approx(1.0)
        np.testing.assert_array_equal(np.asarray(d), data[:, c])
    viewer = _model(layers)
    assert viewer.dims.ndim == 4


def test_sample_data_has_the_voxel_size():
    from airwayimg.napari_plugin._sample_data import make_sample_data

    ((data, kwargs, kind),) = make_sample_data()
    assert kind == "image" and data.shape == (40, 192, 192) and kwargs["scale"] == VOXEL


def test_process_folder_layers(tube):
    layers = _reader.read_process_folder(str(tube["out"]))
    names = [k["name"] for _, k, _ in layers]
    assert names == ["tube", "basal surface", "apical surface", "contours", "axis"]
    kinds = {k["name"]: t for _, k, t in layers}
    assert kinds["apical surface"] == kinds["basal surface"] == "surface"
    assert kinds["axis"] == kinds["contours"] == "shapes"
    by = {k["name"]: (d, k) for d, k, _ in layers}
    (verts, faces), k = by["apical surface"]
    assert verts.shape[1] == 3 and faces.shape[1] == 3 and faces.max() < len(verts)
    assert k["scale"] == (1.0, 1.0, 1.0)
    np.testing.assert_allclose(k["vertex_colors"][0], _layers.APICAL_RGBA)
    np.testing.assert_allclose(by["basal surface"][1]["vertex_colors"][0], _layers.BASAL_RGBA)
    # the axis path is axis.csv reversed to (z, y, x)
    axis = pd.read_csv(tube["out"] / "axis.csv")
    (path,), _ = by["axis"]
    np.testing.assert_allclose(path, axis[["z_um", "y_um", "x_um"]].to_numpy())
    # contours: each polygon lies in its slice's plane, coloured by kind
    polys, kc = by["contours"]
    feats = kc["features"]
    for poly, z in zip(polys, feats["z_index"], strict=True):
        np.testing.assert_allclose(poly[:, 0], z * VOXEL[0])
    apical = feats["kind"].to_numpy() == "apical"
    assert apical.any() and (~apical).any()
    np.testing.assert_allclose(kc["edge_color"][apical][0], _layers.APICAL_RGBA)


def test_apical_surface_sits_on_the_lumen_boundary_in_world_coordinates(tube):
    """The surface and the image meet in napari's world coordinates: apical vertices mapped
    through both layers' transforms land on the truth lumen boundary of the image."""
    viewer = _model(_reader.read_process_folder(str(tube["out"])))
    image, apical = viewer.layers["tube"], viewer.layers["apical surface"]
    world = _world(apical, apical.data[0][::5])  # every 5th vertex: napari maps one by one
    idx = np.array([image.world_to_data(p) for p in world])  # image voxel indices (z, y, x)
    lumen = tube["syn"].lumen_mask
    # signed distance to the truth lumen boundary (um), interpolated between voxel centres
    sd = ndi.distance_transform_edt(~lumen, sampling=VOXEL) - ndi.distance_transform_edt(
        lumen, sampling=VOXEL)
    shape = np.array(lumen.shape)

    def distances(ix):
        inside = np.all((ix > 1) & (ix < shape - 2), axis=1)  # drop the cut faces at the box
        return np.abs(ndi.map_coordinates(sd, ix[inside].T, order=1)), inside.mean()

    d, frac = distances(idx)
    assert frac > 0.8
    assert np.median(d) < 1.0 and np.percentile(d, 95) < 3.0, (np.median(d), d.max())
    # the same check catches a mesh turned by 90 degrees (x, y, z taken as z, y, x)
    turned = idx[:, ::-1] * np.array([VOXEL[2] / VOXEL[0], 1.0, VOXEL[0] / VOXEL[2]])
    d_turned, _ = distances(turned)
    assert np.median(d_turned) > 5.0


def test_axis_one_path_per_branch():
    frame = pd.DataFrame({
        "branch_id": [0, 0, 0, 1, 1],
        "x_um": [0.0, 1, 2, 2, 3], "y_um": [0.0, 0, 0, 1, 2], "z_um": [5.0, 5, 5, 5, 5],
    })
    paths, kwargs, kind = _layers.axis_layer(frame)
    assert kind == "shapes" and kwargs["shape_type"] == "path" and len(paths) == 2
    assert kwargs["features"]["branch_id"].tolist() == [0, 1]
    np.testing.assert_allclose(paths[1], [[5, 1, 2], [5, 2, 3]])
    np.testing.assert_allclose(kwargs["features"]["length_um"], [2.0, np.sqrt(2)])


def test_angles_as_points_and_vectors(tube, tmp_path):
    out = tmp_path / "folder"
    import shutil

    shutil.copytree(tube["out"], out)
    poles, _ = make_spindles(tube["syn"], n=6, seed=1)
    poles.to_csv(out / "poles.csv", index=False)
    rc, _, err = _run(["angles", str(out), str(out / "poles.csv"), "--quiet"])
    assert rc == 0, err
    layers = {k["name"]: (d, k, t) for d, k, t in _reader.read_process_folder(str(out))}
    angles = pd.read_csv(out / "angles.csv")
    pts, kp, tp = layers["spindles"]
    assert tp == "points"
    np.testing.assert_allclose(pts, angles[["z_um", "y_um", "x_um"]].to_numpy())
    assert list(kp["features"].columns) == list(angles.columns)
    vec, kv, tv = layers["spindle angles"]
    assert tv == "vectors" and vec.shape == (6, 2, 3)
    p1 = poles[["z1", "y1", "x1"]].to_numpy()
    p2 = poles[["z2", "y2", "x2"]].to_numpy()
    np.testing.assert_allclose(vec[:, 0], p1)
    np.testing.assert_allclose(vec[:, 0] + vec[:, 1], p2)
    assert kv["edge_color"] == "angle_to_axis_deg"
    viewer = _model(layers[n] for n in ("spindles", "spindle angles"))  # napari accepts them
    np.testing.assert_allclose(viewer.layers["spindle angles"].features["angle_to_axis_deg"],
                               angles["angle_to_axis_deg"])


def test_reader_errors_are_one_sentence(tmp_path):
    from airwayimg.errors import AirwayImgError

    d = tmp_path / "bad"
    d.mkdir()
    (d / "geometry.json").write_text("{not json")
    (d / "axis.csv").write_text("x_um\n1\n")
    with pytest.raises(AirwayImgError, match="not valid JSON"):
        _reader.read_process_folder(str(d))


# ---------------------------------------------------------------------------- widgets
def test_process_widget_runs_in_a_thread_and_adds_layers(qtbot, tmp_path):
    from airwayimg.napari_plugin._widget import ProcessWidget

    syn = make_synthetic_stack("straight", shape=(24, 128, 128), voxel_size_um=VOXEL, seed=3)
    viewer = ViewerModel()
    viewer.add_image(syn.image, name="raw", scale=VOXEL)
    w = ProcessWidget(viewer)
    assert w.image.value == "raw"
    assert (w.dz.value, w.dy.value, w.dx.value) == VOXEL  # from the layer scale
    w.out_dir.value = tmp_path / "out"
    seen = []
    worker = w.run()
    assert worker is not None and not w.run_button.enabled
    worker.yielded.connect(seen.append)
    # run() returned at once: the reconstruction goes on while the event loop turns
    qtbot.waitUntil(lambda: w.result is not None or w.error is not None, timeout=180_000)
    assert w.error is None, w.error
    assert seen and seen[-1][0] == seen[-1][1]  # progress reached its total
    assert w.progress.value == w.progress.max
    names = [ly.name for ly in viewer.layers]
    assert {"apical surface", "basal surface", "contours", "axis"} <= set(names)
    import json

    g = json.loads((tmp_path / "out" / "geometry.json").read_text())
    assert g["voxel_size_um"] == list(VOXEL) and g["voxel_size_source"] == "napari layer scale"
    qtbot.waitUntil(lambda: w.run_button.enabled, timeout=10_000)


def test_process_widget_errors(qtbot, tmp_path):
    from airwayimg.napari_plugin._widget import ProcessWidget

    viewer = ViewerModel()
    w = ProcessWidget(viewer)
    assert w.run() is None and "select a 3-D image layer" in w.status.value
    viewer.add_image(np.zeros((6, 40, 40), np.uint8), name="black", scale=VOXEL)
    assert w.run() is None and "output folder" in w.status.value
    w.out_dir.value = tmp_path / "o"
    w.run()
    qtbot.waitUntil(lambda: w.error is not None, timeout=60_000)
    assert "\n" not in str(w.error) and not (tmp_path / "o").exists()


def test_spindle_widget_clicks_to_angles_and_back_through_the_cli(qtbot, tube, tmp_path):
    """Poles clicked on a layer with the image's voxel scale (data in voxels) give the same
    angles, through the exported poles CSV and ``airwayimg angles``, within 0.01 deg."""
    import shutil

    from airwayimg.napari_plugin._widget import TABLE_COLUMNS, SpindleWidget

    folder = tmp_path / "folder"
    shutil.copytree(tube["out"], folder)
    viewer = _model(_reader.read_process_folder(str(folder)))
    w = SpindleWidget(viewer)
    assert Path(w.process_dir.value) == folder  # found from the layers' metadata
    poles, truth = make_spindles(tube["syn"], n=5, seed=4)
    layer = viewer.add_points(np.zeros((0, 3)), name="clicks", ndim=3, scale=VOXEL)
    w.points.reset_choices()
    w.points.value = "clicks"
    vox = np.asarray(VOXEL)
    n_rows = []
    for _, row in poles.iterrows():  # click pole 1 then pole 2, in voxel data coordinates
        for k in ("1", "2"):
            layer.add(np.array([row[f"z{k}"], row[f"y{k}"], row[f"x{k}"]]) / vox)
            n_rows.append(len(w.table.value["data"]))
    assert n_rows == [0, 1, 1, 2, 2, 3, 3, 4, 4, 5]  # the table updates with each pair
    assert list(w.table.value["columns"]) == TABLE_COLUMNS
    # the widget's angles are the library's on the um poles
    from airwayimg.spindles import read_process_dir, spindle_angles

    axis, geometry, contours = read_process_dir(folder)
    direct = spindle_angles(
        poles.rename(columns={c: f"{c}_um" for c in ["x1", "y1", "z1", "x2", "y2", "z2"]}),
        axis, contours=contours, z_step_um=VOXEL[0])
    for c in ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg"):
        np.testing.assert_allclose(w.angles[c], direct[c], atol=1e-9)
        np.testing.assert_allclose(w.angles[c], truth[c], atol=6.0)  # the measured axis
    # moving a point updates the table
    before = w.angles["angle_to_axis_deg"].iloc[0]
    data = layer.data.copy()
    data[1] += np.array([3.0, 0.0, 0.0])  # pole 2 of spindle 1, three slices deeper
    layer.data = data
    assert w.angles["angle_to_axis_deg"].iloc[0] != pytest.approx(before, abs=1e-6)
    # export, then read the poles back through the command line
    w.export_dir.value = tmp_path / "export"
    out = w.export()
    assert out is not None, w.status.value
    exported = pd.read_csv(out / "angles.csv")
    poles_csv = pd.read_csv(out / "spindle_poles.csv")
    assert list(poles_csv.columns) == ["spindle_id", "x1_um", "y1_um", "z1_um", "x2_um",
                                       "y2_um", "z2_um"]
    np.testing.assert_allclose(poles_csv["z2_um"].iloc[0], poles["z2"].iloc[0] + 3 * VOXEL[0])
    rc, _, err = _run(["angles", str(folder), str(out / "spindle_poles.csv"),
                       "-o", str(tmp_path / "cli_angles.csv"), "--quiet"])
    assert rc == 0, err
    cli = pd.read_csv(tmp_path / "cli_angles.csv")
    for c in ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg"):
        assert np.max(np.abs(cli[c] - w.angles[c])) < 0.01
        assert np.max(np.abs(cli[c] - exported[c])) < 0.01
    assert (out / "angles_summary.json").is_file()


def test_spindle_widget_without_folder_or_pairs(tmp_path):
    from airwayimg.napari_plugin._widget import SpindleWidget

    viewer = ViewerModel()
    w = SpindleWidget(viewer)
    assert w.export() is None and "process folder" in w.status.value
    layer = w.add_poles_layer()
    assert layer.name == "spindle poles" and tuple(layer.scale) == (1.0, 1.0, 1.0)


def test_poles_writer_keeps_the_scale(tmp_path):
    """napari's own points CSV drops the layer scale; the plugin's writer does not."""
    from airwayimg.napari_plugin._writer import write_poles
    from airwayimg.spindles import read_spindles

    layer = napari.layers.Points(np.array([[1.0, 10.0, 20.0], [2.0, 12.0, 24.0]]),
                                 scale=VOXEL, translate=(0.0, 5.0, 0.0))
    (path,) = write_poles(str(tmp_path / "p.csv"), layer.data, layer._get_state())
    table = read_spindles(path)  # default units: um
    np.testing.assert_allclose(table[["x1_um", "y1_um", "z1_um"]].to_numpy()[0],
                               [20 * 0.8, 10 * 0.8 + 5, 2.0])
    np.testing.assert_allclose(table[["x2_um", "y2_um", "z2_um"]].to_numpy()[0],
                               [24 * 0.8, 12 * 0.8 + 5, 4.0])
    from airwayimg.errors import SpindleFileError

    with pytest.raises(SpindleFileError, match="odd count"):
        write_poles(str(tmp_path / "q.csv"), layer.data[:1], layer._get_state())


# ---------------------------------------------------------------------------- full viewer
needs_display = pytest.mark.skipif(
    not os.environ.get("DISPLAY") or os.environ.get("QT_QPA_PLATFORM") == "offscreen",
    reason="a full napari viewer needs an X display: apt-get install xvfb and "
    'pip install "airwayimg[napari-test]" (pytest-xvfb starts one)',
)


@needs_display
def test_viewer_opens_a_process_folder_and_renders_it(make_napari_viewer, tube, tmp_path):
    """Through napari's own plugin machinery (the npe2 manifest), in a real Qt window."""
    from airwayimg.napari_plugin.screenshot import render_process_folder

    viewer = make_napari_viewer(show=True)  # a canvas never shown renders black
    shot = render_process_folder(tube["out"], tmp_path / "shot.png", viewer=viewer,
                                 size=(400, 300))
    names = [ly.name for ly in viewer.layers]
    assert names == ["tube", "basal surface", "apical surface", "contours", "axis"]
    assert shot.shape == (300, 400, 4)
    assert (tmp_path / "shot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rgb = shot[..., :3].astype(int)
    orange = (rgb[..., 0] > 150) & (rgb[..., 1] > 50) & (rgb[..., 1] < 170) & (rgb[..., 2] < 90)
    blueish = (rgb[..., 2] > rgb[..., 0] + 40) & (rgb[..., 2] > 90)
    assert orange.sum() > 200 and blueish.sum() > 200, (orange.sum(), blueish.sum())


@needs_display
def test_viewer_docks_both_widgets(make_napari_viewer, tube):
    viewer = make_napari_viewer()
    viewer.open(str(tube["out"]), plugin="airwayimg")
    _, spindle = viewer.window.add_plugin_dock_widget("airwayimg", "Spindle angles")
    _, proc = viewer.window.add_plugin_dock_widget("airwayimg", "Process (reconstruct the tube)")
    assert Path(spindle.process_dir.value) == tube["out"]
    assert proc.image.value == "tube" and proc.dz.value == VOXEL[0]
    layer = spindle.add_poles_layer()
    layer.add([20.0, 60.0, 70.0])
    layer.add([24.0, 62.0, 75.0])
    assert len(spindle.angles) == 1 and 0 <= spindle.angles["tilt_deg"].iloc[0] <= 90
