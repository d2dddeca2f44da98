"""airwayimg: reconstruct embryonic airway tubes from two-photon Z-stacks.

The package reads a stack (:mod:`airwayimg.io`), reconstructs the apical and
basal surfaces slice by slice (:mod:`airwayimg.reconstruct`), finds the curved
central axis, measures spindle angles to it (:mod:`airwayimg.spindles`) and runs
a cell-based model of the unfolded epithelium (:mod:`airwayimg.model`).

The functions a user starts from are importable from the package itself::

    from airwayimg import read_stack, reconstruct_stack, spindle_angles, run_model

(imported on first use, so the command line starts quickly).
"""

__version__ = "0.1.0"

from ._numba_cache import ensure_numba_cache  # noqa: E402

ensure_numba_cache()  # before numba is imported: a read-only install still caches kernels

from ._lazy import lazy_attributes  # noqa: E402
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

#: The public functions and classes of the subpackages, by the module that defines them.
_PUBLIC = {
    "read_stack": ".io",
    "Stack": ".io",
    "process_stack": ".process",
    "reconstruct_stack": ".reconstruct.pipeline",
    "Reconstruction": ".reconstruct.pipeline",
    "ReconstructionParams": ".reconstruct.pipeline",
    "read_process_dir": ".io",
    "read_spindles": ".spindles",
    "spindle_angles": ".spindles",
    "angle_summary": ".spindles",
    "run_model": ".model.run",
    "compare_modes": ".model.run",
    "ModelParams": ".model.params",
    "make_synthetic_stack": ".synthetic",
}

__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)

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
    *_PUBLIC,
]
