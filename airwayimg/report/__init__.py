"""One self-contained HTML report of an ``airwayimg process`` folder (``airwayimg report``).

The report is built from the FILES of a folder, whatever it holds:

========  =================================================  ==============================
id        content                                            needs
========  =================================================  ==============================
input     input stack, voxel size, stack size, versions,     ``geometry.json``
          every stage parameter
stages    per-slice stage panels (raw, threshold, sticks,    the QC PNGs of ``process --qc``
          smoothed, selected, contours)
surfaces  3-D rendering of the apical and basal surfaces     ``surfaces.vtu`` or the ``--export``
          with the axis (pyvista, off-screen)                mesh (else contour polylines)
axis      projected apical contours, the two minimal-width   ``contours.csv``, ``axis.csv``
          lines, the cutting lines, the axis points
profile   lumen radius and wall thickness along the axis     ``axis.csv``
angles    spindle angle histograms with the random-          ``angles.csv`` (``airwayimg
          orientation null, KS tests                         angles``)
model     L/H and fraction elongated against the step, the   ``model/`` (``airwayimg model
          final tissue, measured vs modelled division        --out DIR/model``)
          angles in the same 0-90 degree bins
time      a time-lapse folder only: axis length, radii and   ``timeseries.csv``,
          shape index over time, the radius kymograph, each  ``kymograph.csv``,
          spindle's angle over time by class, fixed vs       ``spindle_dynamics.csv``
          rotating fractions (beside the model's)            (``airwayimg angles``)
========  =================================================  ==============================

For a time-lapse folder (``series.json``) the first five sections show its first frame
(``frames/t0000/``); ``angles`` and ``model`` read the folder itself.

A missing optional file is reported in its section as ``absent: <file> (run ... to add
it)``, never as an error; only a folder without ``geometry.json`` and ``axis.csv`` is
rejected.  Every figure is embedded in the HTML as a ``data:image/png;base64,`` URI (no
link to any local file) and also written as a PNG into ``<html stem>_figures/`` beside
it; all files are published together (:class:`airwayimg.io.OutputBatch`).

Choices
-------
- Stage panels are the PNGs ``process --qc`` wrote (paths in ``geometry.json``
  ``outputs['qc']``, or ``qc_slice_*.png`` in the folder or its ``qc/``).  They are
  not regenerated from the input stack: that would re-run the stack-level pipeline
  (minutes on a 512x512x100 stack, and with today's defaults rather than the recorded
  ones), so without them the section says absent with the hint ``--qc``.
- The 3-D rendering runs pyvista in a child Python process (``sys.executable``), so a
  machine without a usable OpenGL (where VTK may abort the process) only loses that
  figure: the section then says "unavailable" with the reason.
- The axis figure is recomputed with :func:`~airwayimg.reconstruct.axis.minwidth_axis`
  from every apical loop of ``contours.csv`` (the process run used the largest lumen
  component only, so the minimal width may differ slightly; both are tabulated).

Modules: :mod:`.results` (sections, figures, the report), :mod:`.sections` (one
builder per section), :mod:`.render` (the 3-D rendering), :mod:`.page` (the HTML) and
:mod:`.build` (:func:`collect_report`, :func:`build_report`). The figures are those
of the subpackages (:mod:`airwayimg.reconstruct.figures`,
:mod:`airwayimg.spindles.figures`, :mod:`airwayimg.model.figures`).
"""

from ..model.figures import DIVISION_BINS_DEG, division_angles_figure
from ..reconstruct.figures import profile_figure
from .build import build_report, collect_report
from .page import report_html
from .results import (
    SECTION_IDS,
    SECTION_TITLES,
    SERIES_SECTION_IDS,
    Report,
    ReportFigure,
    ReportResult,
    Section,
)

__all__ = [
    "DIVISION_BINS_DEG",
    "SECTION_IDS",
    "SECTION_TITLES",
    "SERIES_SECTION_IDS",
    "Report",
    "ReportFigure",
    "ReportResult",
    "Section",
    "build_report",
    "collect_report",
    "division_angles_figure",
    "profile_figure",
    "report_html",
]
