"""Fixtures shared by the test modules.

``synthetic_stack`` builds each distinct synthetic stack once per session (its arrays
made read-only, so no test can change what another one sees); ``small_stacks`` is the
straight and the banana stack that the contour, slice and threshold tests use.
Geometry helpers (pixel-centre grids, disks, annuli) are in ``shapes.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from airwayimg.synthetic import make_synthetic_stack

#: The small stacks: thick slices keep them quick; the banana needs the wider field.
SMALL_STACKS = {
    "straight": {"shape": (24, 160, 160), "voxel_size_um": (4.0, 0.8, 0.8), "seed": 0},
    "banana": {"shape": (24, 200, 200), "voxel_size_um": (4.0, 0.8, 0.8), "seed": 0},
}


def _key(value):
    if isinstance(value, (list, tuple)):
        return tuple(_key(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _key(v)) for k, v in value.items()))
    return value


@pytest.fixture(scope="session")
def synthetic_stack():
    """``synthetic_stack(geometry, **kw)``: :func:`make_synthetic_stack`, cached per arguments.

    The stack's arrays are read-only; copy one before changing it.
    """
    cache = {}

    def make(geometry, **kw):
        key = (geometry, _key(kw))
        if key not in cache:
            stack = make_synthetic_stack(geometry, **kw)
            for value in vars(stack).values():
                if isinstance(value, np.ndarray):
                    value.flags.writeable = False
            cache[key] = stack
        return cache[key]

    return make


@pytest.fixture(scope="session")
def small_stacks(synthetic_stack):
    """``{'straight': ..., 'banana': ...}`` (:data:`SMALL_STACKS`)."""
    return {name: synthetic_stack(name, **kw) for name, kw in SMALL_STACKS.items()}
