"""npe2 sample data: a small synthetic airway tube with its voxel size."""

from __future__ import annotations

__all__ = ["make_sample_data"]


def make_sample_data():
    """A straight synthetic tube (40 x 192 x 192 voxels of 2 x 0.8 x 0.8 um), as an image
    layer with the voxel size as ``scale``."""
    from ..synthetic import make_synthetic_stack

    voxel = (2.0, 0.8, 0.8)
    s = make_synthetic_stack("straight", shape=(40, 192, 192), voxel_size_um=voxel, seed=0)
    return [(s.image, {"name": "synthetic tube", "scale": voxel}, "image")]
