"""Reconstruction stages, one module each, composed in order by :mod:`.pipeline`.

Each stage is a pure function of an array and keyword parameters; its parameters are
a frozen dataclass whose fields are the function's keywords. All are importable from
here (on first use)::

    from airwayimg.reconstruct import threshold_mask, stick_filter, smooth_mask

- stage 1, threshold: :func:`threshold_value`, :func:`threshold_mask`
  (:class:`ThresholdParams`);
- stage 2, stick filter: :func:`stick_filter` (:class:`StickParams`);
- stage 3, gradient-flow smoothing: :func:`smooth_mask` (:class:`SmoothingParams`);
- stage 4, marching selection: :func:`select_objects` (:class:`SelectionParams`);
- stage 5, lumen and contours: :func:`classify_lumen`, :func:`find_loops`
  (:class:`ContourParams`), then the lumen restoration :func:`restore_lumen`
  (:class:`LumenParams`);
- surfaces: :func:`surface_from_masks` (:class:`SurfaceParams`);
- central axis: :func:`compute_axis` (:class:`AxisParams`).

:func:`reconstruct_slice` runs stages 1-5 on one slice, :func:`reconstruct_stack` every
stage on a stack. See ``docs/method.md`` for the method as implemented.
"""

from .._lazy import lazy_attributes

_PUBLIC = {
    "ThresholdParams": ".threshold",
    "threshold_value": ".threshold",
    "threshold_mask": ".threshold",
    "slice_threshold_values": ".threshold",
    "StickParams": ".sticks",
    "stick_filter": ".sticks",
    "SmoothingParams": ".smoothing",
    "smooth_mask": ".smoothing",
    "SelectionParams": ".selection",
    "select_objects": ".selection",
    "march_paths": ".selection",
    "ContourParams": ".contours",
    "classify_lumen": ".contours",
    "find_loops": ".contours",
    "indicator_field": ".contours",
    "loops_frame": ".contours",
    "loops_from_frame": ".contours",
    "LumenParams": ".lumen",
    "restore_lumen": ".lumen",
    "SurfaceParams": ".surfaces",
    "surface_from_masks": ".surfaces",
    "build_mesh": ".surfaces",
    "lumen_volume_um3": ".surfaces",
    "AxisParams": ".axis",
    "compute_axis": ".axis",
    "minwidth_axis": ".axis",
    "preprocess_slice": ".slice",
    "finish_slice": ".slice",
    "reconstruct_slice": ".slice",
    "ReconstructionParams": ".pipeline",
    "Reconstruction": ".pipeline",
    "reconstruct_stack": ".pipeline",
    "Axis": ".types",
    "Loop": ".types",
    "SliceResult": ".types",
}

__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)

__all__ = list(_PUBLIC)
