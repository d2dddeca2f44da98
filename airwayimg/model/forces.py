"""Forces of the tissue model, one function each: ``force(tissue, tess, params) -> (n, 2)``.

All forces act at cell centres (method text, part 2).  The two contact forces are
pair forces along the shared edge of two neighbours ``i < j``; for each edge we
compute a scalar ``f_ij`` and put ``+f_ij n_ij`` on cell i and ``-f_ij n_ij`` on
cell j, with ``n_ij`` the unit normal of the edge pointing from i to j.  So every
contact force obeys action = reaction exactly and sums to zero over the tissue.

Sign convention
---------------
``f_ij > 0`` pulls i towards j (and j towards i): attraction; ``f_ij < 0`` pushes
them apart: repulsion.  With the formulas of ``docs/method.md`` taken literally as the force
on cell i,

* bulk: ``f_ij = 1/2 (p_i + p_j) l_ij`` with ``p_i = k (A_vor,i - A0) / A0``.  A
  compressed pair (``A_vor < A0``, so ``p < 0``) repels and a stretched pair
  attracts, as the method requires ("compressed cells repel").  Summed over one
  cell, its own pressure drops out (``sum_j l_ij n_ij = 0`` around a closed
  polygon), so cell i moves away from compressed neighbours and towards stretched
  ones, which drives every ``A_vor`` back to ``A0``.
* configuration: ``f_ij = C [(dA_i / A_vor,i - A_sec,i / A0) + (dA_j / A_vor,j -
  A_sec,j / A0)]``.  A positive term means the polygon reaches further towards j
  than its ellipse does (the cell has room on that side): i is pulled towards j;
  a negative term (the ellipse is squeezed against j) pushes them apart.

At rest the contact forces vanish: on the affine-hexagonal lattice with
``A_vor = A0`` (see :mod:`.generation`) every ``p = 0`` and every fan holds the
same fraction of its polygon as of its ellipse (1/6 each), so each ``f_ij = 0``.

References
----------
Method text, part 2 "Contact force"; ``docs/method.md``, "Tissue model"; J. Jennings,
"A new computational model for multicellular biological systems" (2014).
"""

from __future__ import annotations

import numpy as np

from .generation import Tissue
from .params import ModelParams

__all__ = [
    "FORCES",
    "bulk_edge_force",
    "bulk_force",
    "config_edge_force",
    "config_force",
    "contact_edge_force",
    "contact_force",
    "edges_to_cells",
    "external_force",
    "pressure",
    "total_force",
]


def pressure(tess, params: ModelParams) -> np.ndarray:
    """Cell pressures ``p_i = k (A_vor,i - A0) / A0`` (F per um), shape (n,)."""
    a0 = params.A0_um2
    return params.stiffness_k * (np.asarray(tess.areas, dtype=float) - a0) / a0


def bulk_edge_force(tess, params: ModelParams) -> np.ndarray:
    """Scalar bulk force ``f_ij = 1/2 (p_i + p_j) l_ij`` of every edge, F, shape (E,).

    Positive attracts the pair, negative repels it (module docstring).
    """
    p = pressure(tess, params)
    return 0.5 * (p[tess.edge_i] + p[tess.edge_j]) * np.asarray(tess.edge_length, dtype=float)


def config_edge_force(tess, params: ModelParams) -> np.ndarray:
    """Scalar local configuration force of every edge, F, shape (E,).

    ``f_ij = C [(dA_i / A_vor,i - A_sec,i / A0) + (dA_j / A_vor,j - A_sec,j / A0)]``;
    positive attracts the pair, negative repels it.
    """
    areas = np.asarray(tess.areas, dtype=float)
    a0 = params.A0_um2
    ti = tess.edge_dA_i / areas[tess.edge_i] - tess.edge_Asec_i / a0
    tj = tess.edge_dA_j / areas[tess.edge_j] - tess.edge_Asec_j / a0
    return params.jamming_C * (ti + tj)


def contact_edge_force(tess, params: ModelParams) -> np.ndarray:
    """Sum of the bulk and configuration edge scalars, F, shape (E,)."""
    return bulk_edge_force(tess, params) + config_edge_force(tess, params)


def edges_to_cells(tess, f_edge, n_cells: int) -> np.ndarray:
    """Turn edge scalars into cell forces: ``+f n_ij`` on i, ``-f n_ij`` on j.

    Parameters
    ----------
    tess : Tessellation
    f_edge : (E,) array_like of float
        Scalar force of each edge (positive = attraction).
    n_cells : int

    Returns
    -------
    (n_cells, 2) ndarray of float
        Force on every cell; the rows sum to zero (action = reaction).
    """
    vec = np.asarray(f_edge, dtype=float)[:, None] * np.asarray(tess.edge_normal, dtype=float)
    out = np.zeros((n_cells, 2))
    i = np.asarray(tess.edge_i, dtype=np.intp)
    j = np.asarray(tess.edge_j, dtype=np.intp)
    for d in range(2):
        out[:, d] = np.bincount(i, weights=vec[:, d], minlength=n_cells) - np.bincount(
            j, weights=vec[:, d], minlength=n_cells
        )
    return out


def bulk_force(tissue: Tissue, tess, params: ModelParams) -> np.ndarray:
    """Bulk (pressure) force on every cell centre, F, shape (n, 2).

    Parameters
    ----------
    tissue : Tissue
    tess : Tessellation
        Tessellation of ``tissue`` (see :func:`airwayimg.model.tessellation.tessellate`).
    params : ModelParams
        Uses ``stiffness_k``, ``a_um``, ``b_um``.

    Returns
    -------
    (n, 2) ndarray of float
        ``sum_j 1/2 (p_i + p_j) l_ij n_ij``; compressed pairs repel, stretched pairs
        attract; zero when every ``A_vor = A0``.
    """
    return edges_to_cells(tess, bulk_edge_force(tess, params), tissue.n)


def config_force(tissue: Tissue, tess, params: ModelParams) -> np.ndarray:
    """Local configuration (jamming) force on every cell centre, F, shape (n, 2).

    Parameters
    ----------
    tissue : Tissue
    tess : Tessellation
    params : ModelParams
        Uses ``jamming_C``, ``a_um``, ``b_um``.

    Returns
    -------
    (n, 2) ndarray of float
    """
    return edges_to_cells(tess, config_edge_force(tess, params), tissue.n)


def contact_force(tissue: Tissue, tess, params: ModelParams) -> np.ndarray:
    """Bulk plus configuration force, F, shape (n, 2)."""
    return edges_to_cells(tess, contact_edge_force(tess, params), tissue.n)


def external_force(tissue: Tissue, tess, params: ModelParams) -> np.ndarray:
    """External longitudinal force: ``+stretch`` on the right ghost column, ``-stretch`` left.

    Each column's total ``stretch`` (F) is spread evenly over its cells, along x.
    ``tess`` is unused (kept for the common force signature).

    Returns
    -------
    (n, 2) ndarray of float
        Sums to zero over the tissue when both columns have cells.
    """
    out = np.zeros((tissue.n, 2))
    if params.stretch == 0:
        return out
    side = tissue.ghost_side
    for s in (-1, 1):
        m = side == s
        out[m, 0] = s * params.stretch / np.count_nonzero(m)
    return out


#: The forces the solver sums (name -> function).
FORCES = {"bulk": bulk_force, "config": config_force, "external": external_force}


def total_force(tissue: Tissue, tess, params: ModelParams) -> np.ndarray:
    """Sum of every force in :data:`FORCES`, F, shape (n, 2)."""
    out = np.zeros((tissue.n, 2))
    for force in FORCES.values():
        out += force(tissue, tess, params)
    return out
