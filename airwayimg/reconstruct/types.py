"""Small result bundles passed between reconstruction stages.

Coordinates: pixel coordinates are (row, col) floats, as scikit-image returns them;
physical coordinates are micrometres with x = col * dx, y = row * dy, z = slice * dz,
so the centre of the first pixel of the first slice is the origin.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .._geometry import arc_length, shoelace_area

__all__ = ["Loop", "SliceResult", "Axis", "AXIS_COLUMNS"]


@dataclass(frozen=True)
class Loop:
    """One closed contour line of a slice, classified apical or basal.

    Attributes
    ----------
    points_rc : (N, 2) ndarray of float
        Sub-pixel (row, col) vertices in pixels, closed implicitly (first != last).
    kind : {'apical', 'basal'}
        'apical' bounds the lumen (inner surface); 'basal' bounds the tissue from
        outside (outer surface).
    on_border : (N,) ndarray of bool
        True for vertices lying on the image border (where the tissue or lumen is
        cut by the field of view, the loop runs along the border).
    """

    points_rc: np.ndarray
    kind: str
    on_border: np.ndarray

    @cached_property
    def area_px(self) -> float:
        """Enclosed area in pixels^2 (shoelace formula, always >= 0)."""
        return abs(shoelace_area(self.points_rc[:, ::-1]))

    def xy_um(self, spacing_yx_um) -> np.ndarray:
        """Vertices as (N, 2) array of (x_um, y_um) given ``(dy, dx)`` in um."""
        dy, dx = spacing_yx_um
        return np.column_stack([self.points_rc[:, 1] * dx, self.points_rc[:, 0] * dy])


@dataclass
class SliceResult:
    """Everything the 2-D stages produce for one slice.

    Attributes
    ----------
    raw : (M, N) ndarray
        The input slice, unchanged.
    threshold, sticks, smoothed, selected : (M, N) ndarray of bool
        Output mask of each stage in order; ``selected`` is the tissue of the airway.
    lumen : (M, N) ndarray of bool
        Background pixels classified as lumen (enclosed by, or between, tissue).
    loops : list of Loop
        Classified contours (apical and basal), in a deterministic order.
    threshold_value : float
        The intensity threshold that was applied.
    """

    raw: np.ndarray
    threshold: np.ndarray
    sticks: np.ndarray
    smoothed: np.ndarray
    selected: np.ndarray
    lumen: np.ndarray
    loops: list = field(default_factory=list)
    threshold_value: float = float("nan")

    @property
    def apical(self) -> list:
        return [lp for lp in self.loops if lp.kind == "apical"]

    @property
    def basal(self) -> list:
        return [lp for lp in self.loops if lp.kind == "basal"]


#: Column order of ``axis.csv`` (the file contract of ``docs/method.md``, extended at the end).
AXIS_COLUMNS = [
    "station",
    "s_um",
    "x_um",
    "y_um",
    "z_um",
    "tx",
    "ty",
    "tz",
    "n_points",
    "lumen_radius_um",
    "outer_radius_um",
    "wall_thickness_um",
    "apical_circumference_um",
    "basal_circumference_um",
]


@dataclass
class Axis:
    """The curved central axis of the tube, as ordered stations.

    Attributes
    ----------
    points_um : (K, 3) ndarray of float
        Station positions (x_um, y_um, z_um), ordered along the tube.
    tangents : (K, 3) ndarray of float
        Unit tangent at each station, pointing towards increasing ``s_um``.
    n_points : (K,) ndarray of int
        Number of contour/cross-section samples that defined each station.
    lumen_radius_um, outer_radius_um : (K,) ndarray of float
        Mean lumen (apical) and outer (basal) radius of the cross-section, um.
    apical_circumference_um, basal_circumference_um : (K,) ndarray of float
        Perimeter of the apical and basal cross-section, um (NaN where unknown).
    method : str
        'refined' or 'minwidth'.
    """

    points_um: np.ndarray
    tangents: np.ndarray
    n_points: np.ndarray
    lumen_radius_um: np.ndarray
    outer_radius_um: np.ndarray
    apical_circumference_um: np.ndarray
    basal_circumference_um: np.ndarray
    method: str = "refined"

    @cached_property
    def s_um(self) -> np.ndarray:
        """Arc length of each station from the first one, um."""
        return arc_length(self.points_um)

    @property
    def length_um(self) -> float:
        """Total arc length, um."""
        return float(self.s_um[-1]) if len(self.points_um) else 0.0

    @property
    def wall_thickness_um(self) -> np.ndarray:
        return self.outer_radius_um - self.lumen_radius_um

    def to_columns(self) -> dict:
        """The axis as a dict of :data:`AXIS_COLUMNS` arrays (``axis.csv``; no pandas)."""
        p, t = self.points_um, self.tangents
        return {
            "station": np.arange(len(p), dtype=int),
            "s_um": self.s_um,
            "x_um": p[:, 0],
            "y_um": p[:, 1],
            "z_um": p[:, 2],
            "tx": t[:, 0],
            "ty": t[:, 1],
            "tz": t[:, 2],
            "n_points": np.asarray(self.n_points, dtype=int),
            "lumen_radius_um": self.lumen_radius_um,
            "outer_radius_um": self.outer_radius_um,
            "wall_thickness_um": self.wall_thickness_um,
            "apical_circumference_um": self.apical_circumference_um,
            "basal_circumference_um": self.basal_circumference_um,
        }

    def to_frame(self):
        """Return the axis as a DataFrame with :data:`AXIS_COLUMNS`."""
        import pandas as pd

        return pd.DataFrame(self.to_columns(), columns=AXIS_COLUMNS)

    @classmethod
    def from_frame(cls, frame, *, method: str = "refined") -> Axis:
        """Build an Axis from an ``axis.csv`` DataFrame (extra columns may be absent)."""
        k = len(frame)
        nan = np.full(k, np.nan)

        def col(name):
            return frame[name].to_numpy(float) if name in frame else nan.copy()

        return cls(
            points_um=frame[["x_um", "y_um", "z_um"]].to_numpy(float),
            tangents=frame[["tx", "ty", "tz"]].to_numpy(float),
            n_points=frame["n_points"].to_numpy(int) if "n_points" in frame else np.zeros(k, int),
            lumen_radius_um=col("lumen_radius_um"),
            outer_radius_um=col("outer_radius_um"),
            apical_circumference_um=col("apical_circumference_um"),
            basal_circumference_um=col("basal_circumference_um"),
            method=method,
        )
