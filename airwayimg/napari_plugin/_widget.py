"""Dock widgets: run ``process`` on an image layer, and measure clicked spindle poles.

Both are magicgui containers that take the viewer (napari passes it, from the annotation;
a ``ViewerModel`` works too, which is how the tests drive them). The science is the library's:
``process_stack`` for the reconstruction and ``spindle_angles`` for the angles.
"""

from __future__ import annotations

import os
import queue
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import napari
import numpy as np
import pandas as pd
from magicgui.widgets import (
    ComboBox,
    Container,
    FileEdit,
    FloatSpinBox,
    Label,
    ProgressBar,
    PushButton,
    SpinBox,
    Table,
)

from ..errors import AirwayImgError
from ._layers import LAYER_NAMES, poles_frame, process_dir_layers

__all__ = ["ProcessWidget", "SpindleWidget", "add_layer_data", "TABLE_COLUMNS"]

#: Columns of the spindle widget's table (the rest of the angles stay in the export).
TABLE_COLUMNS = [
    "spindle_id",
    "angle_to_axis_deg",
    "in_plane_angle_deg",
    "tilt_deg",
    "distance_to_axis_um",
    "s_um",
    "outside_wall",
]
POLES_LAYER = "spindle poles"


def add_layer_data(viewer, layer_data) -> list:
    """Add layer-data tuples to ``viewer``, replacing layers of the same name.

    Returns the new layers.
    """
    from napari.layers import Layer

    added = []
    for data, kwargs, kind in layer_data:
        name = kwargs.get("name")
        if name in viewer.layers:
            viewer.layers.remove(name)
        layer = Layer.create(data, kwargs, kind)
        viewer.layers.append(layer)
        added.append(layer)
    return added


def _layer_source(layer):
    src = getattr(getattr(layer, "source", None), "path", None)
    return src or (layer.metadata or {}).get("airwayimg_source")


# ---------------------------------------------------------------------------- process
class ProcessWidget(Container):
    """Run ``airwayimg process`` on the selected image layer without freezing the viewer.

    The voxel size is taken from the layer's ``scale`` (editable); the reconstruction
    runs in a worker thread (``napari.qt.threading``) and reports per-slice progress on
    the bar; when it finishes, the surfaces, contours and axis of the output folder are
    added as layers (``apical surface``, ``basal surface``, ``contours``, ``axis``).
    """

    def __init__(self, viewer: napari.viewer.Viewer):
        from ..reconstruct.sticks import METHODS as STICK_METHODS
        from ..reconstruct.threshold import THRESHOLD_METHODS

        self.viewer = viewer
        self.image = ComboBox(label="image layer", choices=self._image_choices)
        self.dz = FloatSpinBox(label="dz (um)", min=1e-4, max=1e4, step=0.01, value=1.0)
        self.dy = FloatSpinBox(label="dy (um)", min=1e-4, max=1e4, step=0.01, value=1.0)
        self.dx = FloatSpinBox(label="dx (um)", min=1e-4, max=1e4, step=0.01, value=1.0)
        self.threshold = ComboBox(label="threshold", choices=list(THRESHOLD_METHODS),
                                  value="otsu" if "otsu" in THRESHOLD_METHODS else None)
        self.scope = ComboBox(label="threshold per", choices=["slice", "stack"], value="slice")
        self.sticks = ComboBox(label="stick filter", choices=list(STICK_METHODS), value="grid")
        self.axis_method = ComboBox(label="axis", choices=["refined", "minwidth"],
                                    value="refined")
        self.seed = SpinBox(label="seed", min=0, max=2**31 - 1, value=0)
        self.workers = SpinBox(label="workers", min=1, max=max(1, os.cpu_count() or 1),
                               value=1)
        self.out_dir = FileEdit(label="output folder", mode="d")
        self.run_button = PushButton(text="Run process")
        self.progress = ProgressBar(label="slices", min=0, max=1, value=0)
        self.status = Label(value="")
        super().__init__(
            widgets=[self.image, self.dz, self.dy, self.dx, self.threshold, self.scope,
                     self.sticks, self.axis_method, self.seed, self.workers, self.out_dir,
                     self.run_button, self.progress, self.status],
        )
        self.worker = None
        self.result = None
        self.error = None
        self.image.changed.connect(self._on_image)
        self.run_button.changed.connect(self.run)
        viewer.layers.events.inserted.connect(self._refresh)
        viewer.layers.events.removed.connect(self._refresh)
        self._on_image()

    # -- layer list
    def _image_choices(self, *_):
        from napari.layers import Image

        return [ly.name for ly in self.viewer.layers if isinstance(ly, Image) and ly.ndim == 3]

    def _refresh(self, *_):
        self.image.reset_choices()

    def _on_image(self, *_):
        layer = self._layer()
        if layer is None:
            return
        dz, dy, dx = (float(v) for v in layer.scale[-3:])
        self.dz.value, self.dy.value, self.dx.value = dz, dy, dx
        src = _layer_source(layer)
        if src and not str(self.out_dir.value).strip("."):
            from ..process import default_output_dir

            self.out_dir.value = default_output_dir(src)

    def _layer(self):
        name = self.image.value
        return self.viewer.layers[name] if name and name in self.viewer.layers else None

    # -- running
    def _job(self):
        """What to run: (Stack, out_dir, params, seed, workers), checked here in the GUI
        thread so a bad choice is one sentence before any work starts."""
        from ..errors import ParameterError
        from ..io import Stack
        from ..process import process_params

        layer = self._layer()
        if layer is None:
            raise ParameterError("process widget: add or select a 3-D image layer first")
        out = str(self.out_dir.value)
        if not out or out == ".":
            raise ParameterError("process widget: choose an output folder")
        data = np.asarray(layer.data)
        src = _layer_source(layer) or f"napari layer {layer.name!r}"
        voxel = (float(self.dz.value), float(self.dy.value), float(self.dx.value))
        stack = Stack(
            data=data,
            voxel_size_um=voxel,
            source=str(src),
            voxel_size_source="napari layer scale",
            metadata={"format": "napari-layer", "shape": list(data.shape),
                      "dtype": str(data.dtype), "channel": None},
            reader={"format": "napari-layer", "library": "napari",
                    "metadata_used": {"layer": layer.name, "scale": list(voxel)}},
        )
        params = process_params(
            threshold_method=self.threshold.value,
            threshold_scope=self.scope.value,
            stick_method=self.sticks.value,
            axis_method=self.axis_method.value,
        )
        return stack, Path(out), params, int(self.seed.value), int(self.workers.value)

    def run(self, *_):
        """Start the reconstruction in a worker thread (returns the worker)."""
        from napari.qt.threading import thread_worker

        try:
            job = self._job()
        except AirwayImgError as exc:
            self._failed(exc)
            return None
        self.result, self.error = None, None
        self.run_button.enabled = False
        self.status.value = "running..."
        # errors are shown in the status line and as a napari notification, not re-raised
        worker = thread_worker(_process_with_progress, ignore_errors=True)(*job)
        worker.yielded.connect(self._on_progress)
        worker.returned.connect(self._on_done)
        worker.errored.connect(self._failed)
        worker.finished.connect(self._finished)
        self.worker = worker
        worker.start()
        return worker

    def _on_progress(self, done_total):
        done, total = done_total
        self.progress.max = max(1, int(total))
        self.progress.value = min(int(done), int(total))

    def _on_done(self, out_dir):
        self.result = Path(out_dir)
        add_layer_data(self.viewer, process_dir_layers(out_dir, with_image=False))
        self.status.value = f"done: {out_dir}"

    def _failed(self, exc):
        self.error = exc
        self.status.value = str(exc)
        try:
            from napari.utils.notifications import show_error

            show_error(str(exc))
        except ImportError:  # pragma: no cover - napari always has it
            pass

    def _finished(self, *_):
        self.run_button.enabled = True


def _process_with_progress(stack, out_dir, params, seed, workers):
    """Generator run by the worker thread: ``process_stack`` in a helper thread, yielding
    its ``(done, total)`` progress as it comes; returns the output folder."""
    from ..process import process_stack

    updates = queue.Queue()
    with ThreadPoolExecutor(max_workers=1) as pool:
        fut = pool.submit(
            process_stack, stack, out_dir=out_dir, params=params, seed=seed, workers=workers,
            progress=lambda done, total: updates.put((done, total)),
        )
        while not (fut.done() and updates.empty()):
            try:
                yield updates.get(timeout=0.05)
            except queue.Empty:
                continue
        fut.result()  # re-raises the library's one-sentence error in the worker
    return str(out_dir)


# ---------------------------------------------------------------------------- spindles
class SpindleWidget(Container):
    """Click spindle poles; read their angles to the tube axis as you go; export them.

    Click the two poles of each spindle, one after the other, in the ``spindle poles``
    Points layer (consecutive points pair up). The table updates whenever a point is
    added, moved or deleted. Positions are taken in world coordinates (um), whatever
    the layer's scale, so clicking on an image with its voxel size as ``scale`` gives
    um. ``Export`` writes ``spindle_poles.csv`` (``x1_um ... z2_um``), which
    ``airwayimg angles DIR spindle_poles.csv`` reads back to the same angles, and
    ``angles.csv`` with ``angles_summary.json`` exactly as that command writes them.
    """

    def __init__(self, viewer: napari.viewer.Viewer):
        self.viewer = viewer
        self.process_dir = FileEdit(label="process folder", mode="d")
        self.points = ComboBox(label="poles layer", choices=self._points_choices)
        self.new_layer = PushButton(text="New poles layer")
        self.table = Table(value=pd.DataFrame(columns=TABLE_COLUMNS))
        self.export_dir = FileEdit(label="export to", mode="d")
        self.export_button = PushButton(text="Export angles.csv + poles")
        self.status = Label(value="")
        super().__init__(
            widgets=[self.process_dir, self.points, self.new_layer, self.table,
                     self.export_dir, self.export_button, self.status],
        )
        self._folder = None  # (path, axis, geometry, contours) of the loaded folder
        self._watched = None
        self.angles = None
        self.poles = None
        self.process_dir.changed.connect(self._on_folder)
        self.points.changed.connect(self._watch)
        self.new_layer.changed.connect(self.add_poles_layer)
        self.export_button.changed.connect(self.export)
        viewer.layers.events.inserted.connect(self._on_layers)
        viewer.layers.events.removed.connect(self._on_layers)
        self._on_layers()

    # -- layers and folder
    def _points_choices(self, *_):
        from napari.layers import Points

        return [ly.name for ly in self.viewer.layers
                if isinstance(ly, Points) and ly.name != LAYER_NAMES["spindles"]]

    def _on_layers(self, *_):
        self.points.reset_choices()
        if self._folder is None:
            for ly in self.viewer.layers:
                pdir = (ly.metadata or {}).get("process_dir")
                if pdir:
                    self.process_dir.value = pdir
                    break
        self._watch()

    def _on_folder(self, *_):
        from ..io import read_process_dir

        path = Path(self.process_dir.value)
        try:
            axis, geometry, contours = read_process_dir(path)
        except AirwayImgError as exc:
            self._folder = None
            self.status.value = str(exc)
            return
        self._folder = (path, axis, geometry, contours)
        if not str(self.export_dir.value).strip("."):
            self.export_dir.value = path
        self.update_table()

    def add_poles_layer(self, *_):
        """Add an empty 3-D ``spindle poles`` Points layer (data in um) and select it."""
        if POLES_LAYER not in self.viewer.layers:
            self.viewer.add_points(np.zeros((0, 3)), name=POLES_LAYER, ndim=3, size=3.0,
                                   face_color="yellow", scale=(1.0, 1.0, 1.0))
        self.points.reset_choices()
        self.points.value = POLES_LAYER
        layer = self.viewer.layers[POLES_LAYER]
        self.viewer.layers.selection.active = layer
        layer.mode = "add"
        return layer

    def _watch(self, *_):
        name = self.points.value
        layer = self.viewer.layers[name] if name and name in self.viewer.layers else None
        if layer is self._watched:
            return
        if self._watched is not None:
            self._watched.events.data.disconnect(self.update_table)
        self._watched = layer
        if layer is not None:
            layer.events.data.connect(self.update_table)
        self.update_table()

    # -- measuring
    def world_points(self) -> np.ndarray:
        """The poles layer's points in world coordinates (um), (N, D)."""
        layer = self._watched
        if layer is None or len(layer.data) == 0:
            return np.zeros((0, 3))
        return np.array([layer.data_to_world(p) for p in np.asarray(layer.data)], float)

    def update_table(self, *_):
        """Recompute the angles of every complete pole pair against the folder's axis."""
        from ..spindles import spindle_angles

        self.poles = poles_frame(self.world_points()) if self._watched is not None else None
        if self._folder is None or self.poles is None or len(self.poles) == 0:
            self.angles = None
            self.table.value = pd.DataFrame(columns=TABLE_COLUMNS)
            n = 0 if self._watched is None else len(self._watched.data)
            self.status.value = (
                "choose a process folder" if self._folder is None
                else f"{n} point(s): click two poles per spindle"
            )
            return
        _, axis, geometry, contours = self._folder
        try:
            self.angles = spindle_angles(
                self.poles, axis, contours=contours, z_step_um=float(geometry["voxel_size_um"][0])
            )
        except AirwayImgError as exc:
            self.angles = None
            self.status.value = str(exc)
            return
        shown = self.angles[TABLE_COLUMNS].copy()
        shown["outside_wall"] = shown["outside_wall"].astype(object)
        self.table.value = shown.round(3)
        pending = len(self._watched.data) % 2
        self.status.value = f"{len(self.angles)} spindle(s)" + (
            "; waiting for the second pole of the last one" if pending else ""
        )

    def export(self, *_):
        """Write ``spindle_poles.csv``, ``angles.csv`` and ``angles_summary.json``; returns the
        folder, or None (with the reason in the status line)."""
        from ..errors import ParameterError
        from ..io import OutputBatch, write_csv, write_json
        from ..spindles import measure_spindle_file

        try:
            if self._folder is None:
                raise ParameterError("spindle widget: choose a process folder first")
            if self.poles is None or len(self.poles) == 0:
                raise ParameterError("spindle widget: no complete pole pair to export")
            out = Path(self.export_dir.value or self._folder[0])
            poles_path = out / "spindle_poles.csv"
            with OutputBatch() as batch:  # all three files, or none
                tmp = batch.path(poles_path)
                write_csv(self.poles, tmp, float_format="%.10g")
                angles, summary = measure_spindle_file(self._folder[0], tmp, units="um")
                summary["spindles_file"] = str(poles_path)
                write_csv(angles, batch.path(out / "angles.csv"), float_format="%.10g")
                write_json(summary, batch.path(out / "angles_summary.json"))
        except AirwayImgError as exc:
            self.status.value = str(exc)
            return None
        self.status.value = f"exported {len(angles)} spindle(s) to {out}"
        return out
