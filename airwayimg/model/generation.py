"""Initial tissue of the model: cell centres on a jittered lattice plus two ghost columns.

The unfolded epithelium is the rectangle ``x in [L_min, L_max]`` (longitudinal, the
tube axis) by ``y in [0, H)`` (circumferential, periodic).  It is bounded in x by
one column of *ghost cells* on each side; ``L_min`` and ``L_max`` are the mean x
of the left and right ghost columns (``docs/method.md``, "Tissue model").

Lattice
-------
The sites form the lattice that the affine map ``x -> x b / a`` turns into a
hexagonal one: columns along y (so the ghost columns are straight), alternate
columns shifted by half a row, and a column spacing over row spacing near
``(sqrt(3) / 2) (a / b)``.  In the rescaled frame every ellipse is a circle and
every Voronoi cell a regular hexagon, so a regular lattice with cell area ``A0``
is a rest state of both forces.  The ``n`` real cells fill ``nx`` columns of
spacing ``dx = L / nx`` covering ``[0, L]`` (``nx ny >= n``; surplus sites, if any,
are dropped at random), so each real cell starts with the area ``L H / n``, which
is ``A0`` when ``n = round(L H / A0)``: the tissue starts (nearly) relaxed.  The
ghost columns sit half a spacing outside, at ``x = -dx / 2`` and ``L + dx / 2``, so
the reported section length ``L_max - L_min`` starts at ``L + dx`` (centre to
centre of the ghost columns).  Each site is then moved by a uniform random offset of
at most ``jitter`` times the smaller lattice spacing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ParameterError
from .params import ModelParams

__all__ = [
    "Tissue",
    "geometry_dimensions",
    "initial_tissue",
    "lattice_tissue",
    "params_from_geometry",
    "relaxed_tissue",
    "tissue_from_geometry",
]


@dataclass(frozen=True)
class Tissue:
    """State of the cell sheet: centres, ghost flags, ids and the periodic height.

    Attributes
    ----------
    centers : (n, 2) ndarray of float
        Cell centres ``(x, y)`` in um, ``0 <= y < height_um``.
    ghost_side : (n,) ndarray of int8
        ``-1`` for a cell of the left ghost column, ``+1`` for the right one, ``0``
        for a real (non-ghost) cell.
    cell_id : (n,) ndarray of int64
        Stable identifier of each cell (a daughter gets ``next_id``).
    height_um : float
        Periodic height H_max in um (``H_min = 0``).
    ghost_width_um : float
        Width of a ghost cell: the Voronoi regions of the ghost columns are clipped
        half this far outside their columns' mean x (so a ghost at rest has about
        the area ``A0``), um.
    next_id : int
        Identifier the next new cell gets.
    """

    centers: np.ndarray
    ghost_side: np.ndarray
    cell_id: np.ndarray
    height_um: float
    ghost_width_um: float
    next_id: int = field(default=-1)

    def __post_init__(self):
        c = np.asarray(self.centers, dtype=float)
        if c.ndim != 2 or c.shape[1] != 2:
            raise ParameterError(f"Tissue: centers must have shape (n, 2), got {c.shape}")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "ghost_side", np.asarray(self.ghost_side, dtype=np.int8))
        object.__setattr__(self, "cell_id", np.asarray(self.cell_id, dtype=np.int64))
        if self.next_id < 0:
            nxt = int(self.cell_id.max()) + 1 if self.cell_id.size else 0
            object.__setattr__(self, "next_id", nxt)
        if not (np.any(self.ghost_side < 0) and np.any(self.ghost_side > 0)):
            raise ParameterError("Tissue: needs at least one ghost cell on each side")

    @property
    def n(self) -> int:
        """Number of cells, ghosts included."""
        return self.centers.shape[0]

    @property
    def is_ghost(self) -> np.ndarray:
        """(n,) bool, True for the cells of the two ghost columns."""
        return self.ghost_side != 0

    @property
    def n_real(self) -> int:
        """Number of non-ghost cells."""
        return int(np.count_nonzero(self.ghost_side == 0))

    @property
    def L_min(self) -> float:
        """Mean x of the left ghost column, um."""
        return float(self.centers[self.ghost_side < 0, 0].mean())

    @property
    def L_max(self) -> float:
        """Mean x of the right ghost column, um."""
        return float(self.centers[self.ghost_side > 0, 0].mean())

    @property
    def length_um(self) -> float:
        """Section length ``L = L_max - L_min``, um."""
        return self.L_max - self.L_min

    @property
    def x_bounds_um(self) -> tuple[float, float]:
        """Where the ghost cells' outer sides are clipped, um.

        Half a ghost width outside each ghost column's mean x, widened when needed so
        that every centre lies at least a quarter ghost width inside.
        """
        h = 0.5 * self.ghost_width_um
        x = self.centers[:, 0]
        lo = min(self.L_min - h, float(x.min()) - 0.5 * h)
        hi = max(self.L_max + h, float(x.max()) + 0.5 * h)
        return (lo, hi)

    def with_centers(self, centers, *, height_um=None) -> Tissue:
        """A copy with new centres (y wrapped into ``[0, H)``) and optionally a new H."""
        h = self.height_um if height_um is None else float(height_um)
        c = np.array(centers, dtype=float)
        c[:, 1] = np.mod(c[:, 1], h)
        c[c[:, 1] >= h, 1] = 0.0  # mod may round up to h
        return replace(self, centers=c, height_um=h)


def _lattice_shape(n: int, length: float, height: float, ratio: float) -> tuple[int, int]:
    """Pick (nx, ny): nx real columns, ny rows, with nx ny >= n and dx/dy near ratio."""
    best = None
    for ny in range(1, max(2, n) + 1):
        nx = math.ceil(n / ny)
        dx = length / nx
        dy = height / ny
        cost = abs(math.log((dx / dy) / ratio)) + 5.0 * (nx * ny - n) / n
        if best is None or cost < best[0]:
            best = (cost, nx, ny)
    return best[1], best[2]


def lattice_tissue(
    *,
    length_um: float = 200.0,
    height_um: float = 180.0,
    n_cells: int = 360,
    a_um: float = ModelParams.a_um,
    b_um: float = ModelParams.b_um,
    jitter: float = 0.0,
    seed=None,
    shape: tuple[int, int] | None = None,
) -> Tissue:
    """Cells on an (optionally jittered) affine-hexagonal lattice between two ghost columns.

    Parameters
    ----------
    length_um, height_um : float
        Length L covered by the real cells (the ghost columns are centred half a column
        spacing outside it) and periodic height H, um.
    n_cells : int
        Number of real cells.
    a_um, b_um : float
        Ellipse semi-axes, um (set the lattice's aspect ``(sqrt 3 / 2) a / b``; default
        those of :class:`ModelParams`).
    jitter : float
        Maximum random displacement of a site as a fraction of the smaller spacing.
    seed : int, optional
        Seed of the jitter and of the choice of dropped surplus sites.
    shape : (nx, ny), optional
        Force ``nx`` real columns and ``ny`` rows (then ``n_cells`` must equal
        ``nx * ny`` or be smaller).

    Returns
    -------
    Tissue
        Real cells first (column by column), then the left and the right ghost column.

    Raises
    ------
    ParameterError
        On a non-positive size or a ``shape`` too small for ``n_cells``.

    Examples
    --------
    >>> t = lattice_tissue(length_um=60, height_um=40, n_cells=20)
    >>> t.n_real, t.length_um, t.height_um
    (20, 72.0, 40.0)
    """
    if not (length_um > 0 and height_um > 0):
        raise ParameterError(f"lattice_tissue: length_um and height_um must be > 0, got "
                             f"{length_um!r}, {height_um!r}")
    n_cells = int(n_cells)
    if n_cells < 1:
        raise ParameterError(f"lattice_tissue: n_cells must be >= 1, got {n_cells}")
    ratio = 0.5 * math.sqrt(3.0) * a_um / b_um
    if shape is None:
        nx, ny = _lattice_shape(n_cells, length_um, height_um, ratio)
    else:
        nx, ny = (int(v) for v in shape)
        if nx * ny < n_cells:
            raise ParameterError(f"lattice_tissue: shape {shape} has fewer than {n_cells} sites")
    dx = length_um / nx
    dy = height_um / ny
    rng = np.random.default_rng(seed)
    cols = np.arange(nx + 2)  # 0 and nx + 1 are the ghost columns
    cx, ry = np.meshgrid(cols, np.arange(ny), indexing="ij")
    x = (cx - 0.5) * dx
    y = (ry + 0.5 * (cx % 2)) * dy
    side = np.zeros(cx.shape, dtype=np.int8)
    side[0] = -1
    side[-1] = 1
    x, y, side = x.ravel(), y.ravel(), side.ravel()
    real = np.flatnonzero(side == 0)
    if real.size > n_cells:
        drop = rng.choice(real, size=real.size - n_cells, replace=False)
        keep = np.ones(x.size, dtype=bool)
        keep[drop] = False
        x, y, side = x[keep], y[keep], side[keep]
    # real first, then left ghosts, then right ghosts
    order = np.concatenate([np.flatnonzero(side == 0), np.flatnonzero(side < 0),
                            np.flatnonzero(side > 0)])
    x, y, side = x[order], y[order], side[order]
    centers = np.column_stack([x, y])
    if jitter > 0:
        h = jitter * min(dx, dy)
        centers = centers + rng.uniform(-h, h, size=centers.shape)
    centers[:, 1] = np.mod(centers[:, 1], height_um)
    return Tissue(
        centers=centers,
        ghost_side=side,
        cell_id=np.arange(centers.shape[0]),
        height_um=float(height_um),
        ghost_width_um=float(_ghost_width(dx)),
    )


def _ghost_width(dx: float) -> float:
    """Clip width of a ghost cell: the column spacing ``dx``.

    A ghost has no neighbour outside, so its region is its inner half-hexagon plus a
    rectangle of height ``dy`` out to the clip line.  Clipping ``dx / 2`` outside the
    column gives that rectangle the area ``dx dy / 2``, so on the rest lattice a
    ghost has exactly the area ``A0`` of a real cell.
    """
    return float(dx)


def relaxed_tissue(
    nx: int, ny: int, *, a_um: float = ModelParams.a_um, b_um: float = ModelParams.b_um
) -> Tissue:
    """The rest state: an exact affine-hexagonal lattice whose cells all have area ``A0``.

    Parameters
    ----------
    nx, ny : int
        Real columns and rows (``nx * ny`` real cells; ``ny`` >= 2).
    a_um, b_um : float
        Ellipse semi-axes, um (default those of :class:`ModelParams`).

    Returns
    -------
    Tissue
        Column spacing ``dx`` and row spacing ``dy`` with ``dx / dy = (sqrt 3 / 2) a / b``
        and ``dx dy = A0 = pi a b``; real cells cover ``nx dx``, ``H = ny dy``.

    Examples
    --------
    >>> t = relaxed_tissue(4, 4)
    >>> t.n_real, t.n
    (16, 24)
    """
    ratio = 0.5 * math.sqrt(3.0) * a_um / b_um
    dy = math.sqrt(math.pi * a_um * b_um / ratio)
    dx = ratio * dy
    return lattice_tissue(length_um=nx * dx, height_um=ny * dy, n_cells=nx * ny,
                          a_um=a_um, b_um=b_um, shape=(nx, ny))


def initial_tissue(params: ModelParams) -> Tissue:
    """The starting tissue of a run: :func:`lattice_tissue` with the run's parameters.

    Parameters
    ----------
    params : ModelParams
        Uses ``length_um``, ``height_um``, ``n_cells``, ``a_um``, ``b_um``, ``jitter``
        and ``seed``.

    Returns
    -------
    Tissue
    """
    return lattice_tissue(
        length_um=params.length_um,
        height_um=params.height_um,
        n_cells=params.n_cells,
        a_um=params.a_um,
        b_um=params.b_um,
        jitter=params.jitter,
        seed=params.seed,
    )


def _number(geometry: dict, key: str):
    if key not in geometry or geometry[key] is None:
        return None
    value = geometry[key]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        shown = str(value).lower() if isinstance(value, bool) else repr(value)
        raise ParameterError(
            f"geometry: {key} must be a number (um), got {shown} ({type(value).__name__})"
        )
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(f"geometry: {key} must be a finite number > 0, got {geometry[key]!r}")
    from .params import LENGTH_MAX_UM

    if v > LENGTH_MAX_UM:
        raise ParameterError(
            f"geometry: {key} = {v:.4g} um is not a plausible tube dimension (above "
            f"{LENGTH_MAX_UM:g} um, 10 cm)"
        )
    return v


def branch_geometry(geometry: dict, branch_id: int | None = None) -> dict:
    """The length and circumferences of one branch of a ``geometry.json``'s axis tree.

    Parameters
    ----------
    geometry : dict
        Parsed ``geometry.json``.
    branch_id : int, optional
        The branch (``branches.csv``'s ``branch_id``); default the longest branch
        (``main_branch_id``). A ``geometry.json`` written before axis trees is one
        tube: branch 0.

    Returns
    -------
    dict
        ``axis_length_um`` (the branch's length), ``mid_wall_circumference_um``,
        ``apical_circumference_um``, ``basal_circumference_um`` (its medians away from
        branch points) and ``branch_id``.

    Raises
    ------
    ParameterError
        No such branch (the message lists the ones there are).

    Examples
    --------
    >>> g = {"axis_length_um": 300, "mid_wall_circumference_um": 150, "main_branch_id": 1,
    ...      "tree": {"branches": [{"branch_id": 0, "length_um": 100,
    ...                             "mid_wall_circumference_um": 120},
    ...                            {"branch_id": 1, "length_um": 200,
    ...                             "mid_wall_circumference_um": 160}]}}
    >>> branch_geometry(g)["axis_length_um"], branch_geometry(g, 0)["axis_length_um"]
    (200, 100)
    """
    if not isinstance(geometry, dict):
        raise ParameterError("geometry: expected a JSON object (dict)")
    tree = geometry.get("tree")
    rows = tree.get("branches") if isinstance(tree, dict) else None
    if not rows:
        if branch_id not in (None, 0):
            raise ParameterError(f"geometry: branch {branch_id} asked for, but the axis is one "
                                 "tube (branch 0)")
        return {**geometry, "branch_id": 0}
    try:
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise TypeError
        ids = [_integer(r.get("branch_id", -1)) for r in rows]
        lengths = [float(_number({"v": r.get("length_um")}, "v") or 0) for r in rows]
        if branch_id is None:
            branch_id = _integer(geometry.get("main_branch_id",
                                              ids[int(np.argmax(lengths))]))
    except (TypeError, ValueError):
        raise ParameterError(
            "geometry: 'tree' must hold 'branches', objects with an integer 'branch_id' and a "
            "'length_um' in um (as 'airwayimg process' writes them)"
        ) from None
    if int(branch_id) not in ids:
        raise ParameterError(f"geometry: no branch {branch_id}; the axis tree has branches "
                             f"{', '.join(map(str, ids))}")
    row = rows[ids.index(int(branch_id))]
    return {
        "axis_length_um": row.get("length_um"),
        "mid_wall_circumference_um": row.get("mid_wall_circumference_um"),
        "apical_circumference_um": row.get("apical_circumference_um"),
        "basal_circumference_um": row.get("basal_circumference_um"),
        "branch_id": int(branch_id),
    }


def _integer(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(value)
    return int(value)


def geometry_dimensions(
    geometry: dict, *, a_um: float = ModelParams.a_um, b_um: float = ModelParams.b_um,
    branch_id: int | None = None,
) -> dict:
    """L, H and the cell count of the model from a ``geometry.json`` of ``process``.

    Parameters
    ----------
    geometry : dict
        Parsed ``geometry.json``: ``axis_length_um`` gives L; ``mid_wall_circumference_um``
        gives H, or, when it is missing, the mean of ``apical_circumference_um`` and
        ``basal_circumference_um``. For an axis tree these are the chosen branch's
        (:func:`branch_geometry`).
    a_um, b_um : float
        Ellipse semi-axes (``A0 = pi a b``), um (default those of :class:`ModelParams`).
    branch_id : int, optional
        Branch of the axis tree whose length and circumference are used (default: the
        longest).

    Returns
    -------
    dict
        ``length_um``, ``height_um`` and ``n_cells = round(L H / A0)``.

    Raises
    ------
    ParameterError
        A missing or non-positive key (the message names it), or fewer than 2 cells.

    Examples
    --------
    >>> geometry_dimensions({"axis_length_um": 200, "mid_wall_circumference_um": 180})
    {'length_um': 200.0, 'height_um': 180.0, 'n_cells': 353}
    """
    geometry = branch_geometry(geometry, branch_id)
    length = _number(geometry, "axis_length_um")
    if length is None:
        raise ParameterError("geometry: key 'axis_length_um' (section length L) is missing")
    height = _number(geometry, "mid_wall_circumference_um")
    if height is None:
        ap = _number(geometry, "apical_circumference_um")
        ba = _number(geometry, "basal_circumference_um")
        if ap is None or ba is None:
            raise ParameterError(
                "geometry: key 'mid_wall_circumference_um' is missing (and so is "
                "'apical_circumference_um' or 'basal_circumference_um' to fall back on)"
            )
        height = 0.5 * (ap + ba)
    from .._limits import model_size

    n_float = length * height / (math.pi * a_um * b_um)
    model_size(f"geometry: L x H = {length:.4g} x {height:.4g} um", n_float, 0, 0)
    n = int(round(n_float))
    if n < 2:
        raise ParameterError(
            f"geometry: L x H = {length:.3g} x {height:.3g} um holds only {n} cell(s); need >= 2"
        )
    return {"length_um": length, "height_um": height, "n_cells": n}


def params_from_geometry(geometry: dict, params: ModelParams | None = None, *,
                         branch_id: int | None = None) -> ModelParams:
    """``params`` (default :class:`ModelParams`) with L, H and n_cells from a geometry dict
    (of branch ``branch_id`` of an axis tree; default the longest branch)."""
    params = ModelParams() if params is None else params
    dims = geometry_dimensions(geometry, a_um=params.a_um, b_um=params.b_um,
                               branch_id=branch_id)
    return replace(params, **dims)


def tissue_from_geometry(geometry: dict, params: ModelParams | None = None) -> Tissue:
    """Initial tissue sized by a ``geometry.json`` dict (see :func:`geometry_dimensions`)."""
    return initial_tissue(params_from_geometry(geometry, params))
