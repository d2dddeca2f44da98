"""Geometry helpers shared by the tests: pixel-centre grids and analytic masks.

Import them as ``from shapes import annulus, disk, pixel_centres_um`` (pytest puts this
folder on ``sys.path``); ``conftest.py`` builds the shared synthetic stacks.
"""

from __future__ import annotations

import numpy as np


def pixel_centres_um(shape, voxel_size_um):
    """Pixel-centre coordinates ``(z, y, x)`` in um, broadcastable to ``shape`` (Z, Y, X)."""
    dz, dy, dx = voxel_size_um
    z = np.arange(shape[0])[:, None, None] * dz
    y = np.arange(shape[1])[None, :, None] * dy
    x = np.arange(shape[2])[None, None, :] * dx
    return z, y, x


def disk(shape, centre, radius):
    """(M, N) bool mask of the pixels whose centre is within ``radius`` of ``centre`` (r, c)."""
    rr, cc = np.mgrid[: shape[0], : shape[1]]
    return np.hypot(rr - centre[0], cc - centre[1]) < radius


def annulus(shape, centre, r_in, r_out):
    """(M, N) bool mask of the pixels with ``r_in <= distance to centre < r_out``."""
    rr, cc = np.mgrid[: shape[0], : shape[1]]
    d = np.hypot(rr - centre[0], cc - centre[1])
    return (d >= r_in) & (d < r_out)
