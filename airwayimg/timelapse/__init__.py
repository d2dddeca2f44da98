"""Time-lapse: a (T, Z, Y, X) input processed frame by frame, and the tube over time.

- :mod:`.series`: :func:`process_series` (``airwayimg process`` on a time series);
- :mod:`.registration`: the drift of the tissue between frames;
- :mod:`.measures`: ``timeseries.csv`` and ``kymograph.csv``.

Spindle tracks and their dynamics are in :mod:`airwayimg.spindles.dynamics`.
"""

from .measures import KYMOGRAPH_COLUMNS, TIMESERIES_COLUMNS
from .series import (
    FRAMES_DIR,
    SERIES_FILE,
    NoFrameIntervalWarning,
    SeriesResult,
    frame_dir_name,
    parse_frame_range,
    process_series,
)

__all__ = [
    "FRAMES_DIR",
    "KYMOGRAPH_COLUMNS",
    "SERIES_FILE",
    "TIMESERIES_COLUMNS",
    "NoFrameIntervalWarning",
    "SeriesResult",
    "frame_dir_name",
    "parse_frame_range",
    "process_series",
]
