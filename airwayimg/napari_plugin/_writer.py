"""npe2 writer: a Points layer of clicked spindle poles as a poles CSV in um.

napari's own points CSV stores the layer's data coordinates (voxels when the layer has the
image's scale) and drops the scale. This writer maps the points to world coordinates (um)
first, with the layer's full transform, so ``airwayimg angles DIR poles.csv`` reads the
numbers back as they were clicked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_poles", "points_to_world"]


def points_to_world(data, attributes: dict) -> np.ndarray:
    """(N, D) layer data coordinates -> world coordinates with the layer's scale, translate,
    rotate, shear and affine (``attributes`` as napari passes them to a writer)."""
    from napari.utils.transforms import Affine, CompositeAffine

    data = np.asarray(data, dtype=float)
    ndim = data.shape[1] if data.ndim == 2 else 3
    composite = CompositeAffine(
        scale=attributes.get("scale", np.ones(ndim)),
        translate=attributes.get("translate", np.zeros(ndim)),
        rotate=attributes.get("rotate"),
        shear=attributes.get("shear"),
        ndim=ndim,
    )
    affine = attributes.get("affine")
    if affine is not None and not isinstance(affine, Affine):
        affine = Affine(affine_matrix=np.asarray(affine, float), ndim=ndim)
    world = composite(data) if len(data) else data
    if affine is not None and len(data):
        world = affine(world)
    return np.asarray(world, dtype=float)


def write_poles(path, data, attributes) -> list:
    """Write consecutive point pairs as ``spindle_id, x1_um, y1_um, z1_um, x2_um, y2_um, z2_um``.

    Raises
    ------
    SpindleFileError
        An odd number of points (a spindle without its second pole).
    """
    from ..errors import SpindleFileError
    from ..io import write_csv
    from ._layers import poles_frame

    world = points_to_world(data, attributes)
    if len(world) % 2:
        raise SpindleFileError(
            f"{path}: the layer has {len(world)} points, an odd count; click both poles of "
            "every spindle (consecutive points pair up)"
        )
    write_csv(poles_frame(world), path, float_format="%.10g")
    return [str(Path(path))]
