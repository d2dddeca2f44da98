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

__all__ = ["Loop", "SliceResult", "Axis", "AxisTree", "AXIS_COLUMNS", "BRANCH_COLUMNS",
           "END_TYPES"]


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
    "branch_id",
    "near_branch_point",
]

#: Column order of ``branches.csv`` (one row per branch of the axis tree).
BRANCH_COLUMNS = [
    "branch_id",
    "parent_id",
    "start_node",
    "end_node",
    "end_type",
    "length_um",
    "lumen_radius_um",
    "outer_radius_um",
    "wall_thickness_um",
    "angle_to_parent_deg",
]

#: How a branch ends: at a stack face, at the centre of a closed bud cap, or at a
#: branch point (where it meets other branches).
END_TYPES = ("face", "cap", "branch point")


@dataclass
class AxisTree:
    """The topology of the axis: nodes, and each branch's parent and end nodes.

    Attributes
    ----------
    nodes_um : (N, 3) ndarray of float
        Node positions (x, y, z) um: branch ends and branch points.
    node_types : list of str
        :data:`END_TYPES` of each node.
    start_node, end_node : (B,) ndarray of int
        Node ids at each branch's start (s = 0) and end.
    parent_id : (B,) ndarray of int
        The branch each branch leaves (-1 for the root branch).
    angle_to_parent_deg : (B,) ndarray of float
        Angle between the parent's direction at the branch point and the branch's
        initial direction (NaN for the root), degrees.
    """

    nodes_um: np.ndarray
    node_types: list
    start_node: np.ndarray
    end_node: np.ndarray
    parent_id: np.ndarray
    angle_to_parent_deg: np.ndarray

    @property
    def n_branches(self) -> int:
        return int(len(self.start_node))

    def end_type(self, branch_id: int) -> str:
        """How the branch ends (the type of its end node)."""
        return self.node_types[int(self.end_node[int(branch_id)])]

    @classmethod
    def from_dict(cls, tree: dict) -> AxisTree:
        """The inverse of :meth:`to_dict` (``geometry.json``'s ``tree``)."""
        nodes = tree.get("nodes", [])
        edges = tree.get("edges", [])
        angle = {int(b["branch_id"]): b.get("angle_to_parent_deg")
                 for b in tree.get("branches", [])}
        return cls(
            nodes_um=np.array([n["xyz_um"] for n in nodes], float).reshape(-1, 3),
            node_types=[str(n["type"]) for n in nodes],
            start_node=np.array([e["start_node"] for e in edges], int),
            end_node=np.array([e["end_node"] for e in edges], int),
            parent_id=np.array([e["parent_id"] for e in edges], int),
            angle_to_parent_deg=np.array(
                [np.nan if angle.get(int(e["branch_id"])) is None
                 else angle[int(e["branch_id"])] for e in edges], float),
        )

    def to_dict(self) -> dict:
        """JSON-able nodes and edges (as recorded in ``geometry.json``)."""
        return {
            "nodes": [{"node_id": i, "type": t, "xyz_um": [float(v) for v in p]}
                      for i, (p, t) in enumerate(zip(self.nodes_um, self.node_types,
                                                     strict=True))],
            "edges": [{"branch_id": b, "parent_id": int(self.parent_id[b]),
                       "start_node": int(self.start_node[b]),
                       "end_node": int(self.end_node[b])} for b in range(self.n_branches)],
        }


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
    branch_id : (K,) ndarray of int, optional
        The branch of each station (stations run branch by branch, each from its
        start node); None = one branch, 0.
    near_branch_point : (K,) ndarray of bool, optional
        Stations within one outer radius of a branch point (their cross-sections may
        meet two branches; left out of the medians); None = none.
    tree : AxisTree, optional
        Nodes and branch topology (None: one branch whose ends are not classified).
    """

    points_um: np.ndarray
    tangents: np.ndarray
    n_points: np.ndarray
    lumen_radius_um: np.ndarray
    outer_radius_um: np.ndarray
    apical_circumference_um: np.ndarray
    basal_circumference_um: np.ndarray
    method: str = "refined"
    branch_id: np.ndarray | None = None
    near_branch_point: np.ndarray | None = None
    tree: AxisTree | None = None

    @property
    def branch_ids(self) -> np.ndarray:
        """The branch of every station, (K,) int (zeros for one branch)."""
        if self.branch_id is None:
            return np.zeros(len(self.points_um), int)
        return np.asarray(self.branch_id, int)

    @property
    def near_branch_points(self) -> np.ndarray:
        """``near_branch_point`` as a (K,) bool array (all False for one branch)."""
        if self.near_branch_point is None:
            return np.zeros(len(self.points_um), bool)
        return np.asarray(self.near_branch_point, bool)

    @property
    def n_branches(self) -> int:
        """Number of branches (1 for an unbranched tube)."""
        b = self.branch_ids
        return int(b.max()) + 1 if len(b) else 0

    def branch(self, branch_id: int) -> Axis:
        """The stations of one branch as a one-branch :class:`Axis` (s from its start)."""
        sel = self.branch_ids == int(branch_id)
        return Axis(
            points_um=self.points_um[sel],
            tangents=self.tangents[sel],
            n_points=np.asarray(self.n_points)[sel],
            lumen_radius_um=np.asarray(self.lumen_radius_um)[sel],
            outer_radius_um=np.asarray(self.outer_radius_um)[sel],
            apical_circumference_um=np.asarray(self.apical_circumference_um)[sel],
            basal_circumference_um=np.asarray(self.basal_circumference_um)[sel],
            method=self.method,
            near_branch_point=self.near_branch_points[sel],
        )

    @cached_property
    def s_um(self) -> np.ndarray:
        """Arc length of each station from the first one of its branch, um."""
        if self.branch_id is None:
            return arc_length(self.points_um)
        seg = np.linalg.norm(np.diff(self.points_um, axis=0), axis=1)
        b = self.branch_ids
        seg = np.where(b[1:] == b[:-1], seg, 0.0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        first = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
        return s - np.repeat(s[first], np.diff(np.r_[first, len(b)]))

    @property
    def length_um(self) -> float:
        """Total arc length (of every branch together), um."""
        if not len(self.points_um):
            return 0.0
        if self.branch_id is None:
            return float(self.s_um[-1])
        return float(sum(self.branch_length_um(b) for b in range(self.n_branches)))

    def branch_length_um(self, branch_id: int) -> float:
        """Arc length of one branch, um."""
        s = self.s_um[self.branch_ids == int(branch_id)]
        return float(s[-1]) if len(s) else 0.0

    @property
    def longest_branch(self) -> int:
        """Id of the longest branch (the lowest id on ties)."""
        lengths = [self.branch_length_um(b) for b in range(self.n_branches)]
        return int(np.argmax(lengths)) if lengths else 0

    def branch_medians(self, branch_id: int | None = None) -> dict:
        """Median lumen and outer radius and wall thickness over the stations of one
        branch (every branch when None) that are not near a branch point, um."""
        sel = ~self.near_branch_points
        if branch_id is not None:
            sel &= self.branch_ids == int(branch_id)
        out = {}
        for name, v in (("lumen_radius_um", self.lumen_radius_um),
                        ("outer_radius_um", self.outer_radius_um),
                        ("wall_thickness_um", self.wall_thickness_um)):
            v = np.asarray(v, float)[sel]
            v = v[np.isfinite(v)]
            out[name] = float(np.median(v)) if v.size else float("nan")
        return out

    def branches_columns(self) -> dict:
        """One entry per branch in each :data:`BRANCH_COLUMNS` array (``branches.csv``;
        no pandas)."""
        rows = []
        for b in range(self.n_branches):
            med = self.branch_medians(b)
            if self.tree is None:
                parent, start, end, etype, ang = -1, 0, 1, "", float("nan")
            else:
                t = self.tree
                parent, start, end = int(t.parent_id[b]), int(t.start_node[b]), int(t.end_node[b])
                etype, ang = t.end_type(b), float(t.angle_to_parent_deg[b])
            rows.append([b, parent, start, end, etype, self.branch_length_um(b),
                         med["lumen_radius_um"], med["outer_radius_um"],
                         med["wall_thickness_um"], ang])
        types = [np.int64] * 4 + [object] + [np.float64] * 5
        return {
            name: np.array([r[i] for r in rows], dtype=types[i])
            for i, name in enumerate(BRANCH_COLUMNS)
        }

    def branches_frame(self):
        """One row per branch, :data:`BRANCH_COLUMNS` (``branches.csv``)."""
        import pandas as pd

        return pd.DataFrame(self.branches_columns(), columns=BRANCH_COLUMNS)

    @property
    def wall_thickness_um(self) -> np.ndarray:
        return self.outer_radius_um - self.lumen_radius_um

    def to_columns(self) -> dict:
        """The axis as a dict of :data:`AXIS_COLUMNS` arrays (``axis.csv``; no pandas)."""
        p, t = self.points_um, self.tangents
        b = self.branch_ids
        first = np.flatnonzero(np.r_[True, b[1:] != b[:-1]]) if len(b) else np.zeros(0, int)
        station = np.arange(len(p)) - np.repeat(first, np.diff(np.r_[first, len(b)]))
        return {
            "station": station.astype(int),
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
            "branch_id": b,
            "near_branch_point": self.near_branch_points,
        }

    def to_frame(self):
        """Return the axis as a DataFrame with :data:`AXIS_COLUMNS`."""
        import pandas as pd

        return pd.DataFrame(self.to_columns(), columns=AXIS_COLUMNS)

    @classmethod
    def from_frame(cls, frame, *, method: str = "refined") -> Axis:
        """Build an Axis from an ``axis.csv`` DataFrame (extra columns may be absent; the
        tree's nodes are in ``geometry.json``, not here)."""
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
            branch_id=frame["branch_id"].to_numpy(int) if "branch_id" in frame else None,
            near_branch_point=(frame["near_branch_point"].to_numpy(bool)
                               if "near_branch_point" in frame else None),
        )
