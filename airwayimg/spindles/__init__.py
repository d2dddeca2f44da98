"""Mitotic-spindle orientation relative to the local tube axis.

- :mod:`.reading`: spindle tables (poles, Fiji, napari CSV) -> poles in um;
- :mod:`.geometry`: :func:`spindle_angles`, the three angles of each spindle to the
  local axis frame (the method is described there);
- :mod:`.statistics`: :func:`angle_summary`, summaries and tests against random
  orientation;
- :mod:`.figures`: :func:`angle_histogram_figure`.

The output folder of ``airwayimg process`` is read by
:func:`airwayimg.io.read_process_dir`.
"""

from ..io import read_process_dir
from .figures import angle_histogram_figure
from .geometry import ANGLE_COLUMNS, ANGLE_NAMES, spindle_angles
from .outputs import AnglesRun, measure_spindle_file, write_angles
from .reading import POLE_COLUMNS_UM, SPINDLE_FORMATS, SPINDLE_UNITS, read_spindles
from .statistics import angle_summary, summary_frame

__all__ = [
    "ANGLE_COLUMNS",
    "ANGLE_NAMES",
    "POLE_COLUMNS_UM",
    "SPINDLE_FORMATS",
    "SPINDLE_UNITS",
    "angle_histogram_figure",
    "AnglesRun",
    "angle_summary",
    "measure_spindle_file",
    "read_process_dir",
    "read_spindles",
    "spindle_angles",
    "summary_frame",
    "write_angles",
]
