"""npe2 reader: a stack any airwayimg reader reads, or an ``airwayimg process`` folder.

``get_reader(path)`` returns a reader function when airwayimg can open ``path`` and None
otherwise (napari then asks its other readers). The layers are built in
:mod:`._layers` (no napari import there).
"""

from __future__ import annotations

from pathlib import Path

from ._layers import is_process_dir, process_dir_layers, stack_layers

__all__ = ["get_reader", "read_process_folder", "read_stack_layers"]

_SUFFIXES = (".tif", ".tiff", ".czi", ".nd2", ".lif", ".ims", ".zarr")


def _one_path(path):
    if isinstance(path, (list, tuple)):
        return Path(path[0]) if len(path) == 1 else None
    return Path(path)


def get_reader(path):
    """The reader for ``path`` (a str, or a list of one), or None when it is not ours.

    A folder holding ``geometry.json`` and ``axis.csv`` is read as a process folder; a
    ``.zarr`` folder, a folder of slice images, and TIFF/CZI/ND2/LIF/IMS files as stacks.
    """
    p = _one_path(path)
    if p is None:
        return None
    if is_process_dir(p):
        return read_process_folder
    if p.suffix.lower() in _SUFFIXES:
        return read_stack_layers
    if p.is_dir():
        from ..io import IMAGE_SUFFIXES

        if any(f.suffix.lower() in IMAGE_SUFFIXES for f in p.iterdir() if f.is_file()):
            return read_stack_layers
    return None


def read_stack_layers(path):
    """Image layer data of a stack, with the voxel size (um) as ``scale``."""
    return stack_layers(_one_path(path))


def read_process_folder(path):
    """Every layer of a process folder: the input image, surfaces, contours, axis, spindles."""
    return process_dir_layers(_one_path(path))
