"""What a report is made of, before it is written: sections of tables and figures."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "SECTION_IDS",
    "SERIES_SECTION_IDS",
    "SECTION_TITLES",
    "Report",
    "ReportFigure",
    "ReportResult",
    "Section",
]

#: Section ids of the HTML, in order.
SECTION_IDS = ("input", "stages", "surfaces", "axis", "profile", "angles", "model")
#: Section ids of the report of a time-lapse folder: the same, and the time section.
SERIES_SECTION_IDS = (*SECTION_IDS, "time")

#: Heading of each section.
SECTION_TITLES = {
    "input": "Input and parameters",
    "stages": "Stage panels",
    "surfaces": "Apical and basal surfaces (3-D)",
    "axis": "Central axis (minimal-width construction)",
    "profile": "Lumen radius and wall thickness along the axis",
    "angles": "Spindle angles",
    "model": "Tissue model",
    "time": "Time-lapse: the tube and its spindles over time",
}


@dataclass
class ReportFigure:
    """One figure of the report as PNG bytes.

    Attributes
    ----------
    name : str
        File name in the figures folder (``surfaces_3d.png``).
    png : bytes
        The encoded image.
    caption : str
    """

    name: str
    png: bytes
    caption: str = ""


@dataclass
class Section:
    """One section of the report.

    Attributes
    ----------
    id : str
        One of :data:`SECTION_IDS`.
    title : str
    tables : list of (str, DataFrame)
        Titled tables of numbers.
    figures : list of ReportFigure
    absent : list of str
        What is missing, as ``"absent: <file> (run ... to add it)"`` or
        ``"unavailable: <reason>"``.
    notes : list of str
        Free text shown under the heading.
    """

    id: str
    title: str
    tables: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    absent: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def present(self) -> bool:
        """True when the section shows at least one figure or table."""
        return bool(self.tables or self.figures)


@dataclass
class Report:
    """Everything of one report, before it is written.

    Attributes
    ----------
    process_dir : Path
    sections : list of Section
        In :data:`SECTION_IDS` order.
    """

    process_dir: Path
    sections: list

    def section(self, sid: str) -> Section:
        """The section with id ``sid``."""
        for s in self.sections:
            if s.id == sid:
                return s
        raise KeyError(sid)

    @property
    def figures(self) -> list:
        return [f for s in self.sections for f in s.figures]


@dataclass
class ReportResult:
    """What :func:`build_report` wrote.

    Attributes
    ----------
    html_path : Path
    figure_paths : dict of str -> Path
        Figure file name -> PNG written beside the HTML.
    present : list of str
        Section ids that show at least one figure or table.
    absent : dict of str -> list of str
        Section id -> what is missing or unavailable there (sections that are
        complete are not listed).
    report : Report
    """

    html_path: Path
    figure_paths: dict
    present: list
    absent: dict
    report: Report
