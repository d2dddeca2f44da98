"""airwayimg: reconstruct embryonic airway tubes from two-photon Z-stacks.

The package reads a stack (:mod:`airwayimg.io`), reconstructs the apical and
basal surfaces slice by slice (:mod:`airwayimg.reconstruct`), finds the curved
central axis, measures spindle angles to it (:mod:`airwayimg.spindles`) and runs
a cell-based model of the unfolded epithelium (:mod:`airwayimg.model`).
"""

__version__ = "0.1.0"

from .errors import (  # noqa: E402
    AirwayImgError,
    MissingDependencyError,
    NoLumenError,
    NoTissueError,
    ParameterError,
    SpindleFileError,
    StackReadError,
    VoxelSizeError,
)

__all__ = [
    "__version__",
    "AirwayImgError",
    "MissingDependencyError",
    "NoLumenError",
    "NoTissueError",
    "ParameterError",
    "SpindleFileError",
    "StackReadError",
    "VoxelSizeError",
]
