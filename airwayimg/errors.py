"""Exceptions raised by airwayimg.

Every domain error subclasses :class:`AirwayImgError`, itself a ``ValueError``
(as tifffile's ``TiffFileError``), so callers may catch either.  The command
line turns any of them into one sentence and a non-zero exit.
"""

__all__ = [
    "AirwayImgError",
    "StackReadError",
    "ReaderMissingError",
    "VoxelSizeError",
    "NoTissueError",
    "NoLumenError",
    "SpindleFileError",
    "ParameterError",
    "MissingDependencyError",
    "ResourceLimitError",
    "OutputError",
    "Interrupted",
]


class AirwayImgError(ValueError):
    """Base class of every error airwayimg raises on bad input."""


class StackReadError(AirwayImgError):
    """An image stack could not be read (not an image, wrong shape, mixed sizes...)."""


class VoxelSizeError(AirwayImgError):
    """No usable voxel size in the file and none given on the command line."""


class NoTissueError(AirwayImgError):
    """A reconstruction stage found no tissue (e.g. an all-black stack)."""


class NoLumenError(AirwayImgError):
    """Tissue was found but no lumen (no apical contour) in any slice."""


class SpindleFileError(AirwayImgError):
    """A spindle table is malformed (missing column, missing value, coincident poles)."""


class ParameterError(AirwayImgError):
    """A parameter value is outside its allowed range or choices."""


class MissingDependencyError(AirwayImgError):
    """An optional extra that a command needs is not installed (the message names it)."""


class ReaderMissingError(StackReadError, MissingDependencyError):
    """A microscope file whose optional reader library is not installed."""


class ResourceLimitError(ParameterError):
    """A run would need more memory or work than allowed (the message names the number and
    the limit; :mod:`airwayimg._limits` has the rules)."""


class OutputError(AirwayImgError):
    """An output cannot be written as asked: its place is a folder, an input of the run,
    part of another result, outside the result folder, or the folder is in use by another
    run or holds another input's result."""


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal (SIGINT, SIGTERM, SIGHUP) or cancelled.

    A ``KeyboardInterrupt``, so every cleanup that handles Ctrl-C handles it too; the
    command line exits with ``128 + signum``.
    """

    def __init__(self, signum: int | None = None):
        super().__init__(signum)
        self.signum = signum
