"""Overdamped motion of the cell centres and the update of the periodic height H_max.

Motion
------
``x_i' = mu * F_i`` with ``F_i`` the sum of the forces of :mod:`.forces`, integrated
by explicit Euler: ``x_i(t + dt) = x_i(t) + mu dt F_i(t)``.  Ghost cells move too
(free boundary in x), each ghost column as one rigid body (every ghost of a column gets
the column's mean force, :func:`rigid_ghost_columns`); y wraps modulo H.  The ghost
columns are also hard walls: a real centre that would pass one is put back a tenth of a
ghost width inside it (the soft contact forces alone let a squeezed cell slip between
two ghosts now and then).

Stability
---------
Explicit Euler on ``x' = J x`` is stable while ``dt < 2 / rho(J)``, ``rho`` the
spectral radius of the Jacobian of ``mu F``.  :func:`stability_limit` estimates
``rho`` by power iteration with central finite differences of the contact forces
on a rest lattice (:func:`.generation.relaxed_tissue`) with the run's ``a``, ``b``,
``k``, ``C`` and ``mu``, and returns ``dt_max = 2 / rho``.  For the defaults
(``k = 1``, ``C = 2``, ``mu = 1``) ``dt_max`` is about 1.5 (see
``benchmarks/bench_model.py``); the default ``dt = 0.5`` keeps a factor of about 3 in
hand for the stiffer configurations right after a division.  :func:`check_time_step`
refuses a ``dt`` above the estimate.

H_max
-----
After the move, ``H`` changes by ``dH = h_rate mu dt (2 / n) S`` with ``n`` the number
of cells and ``S`` the sum over contact edges of ``|f_ij n_ij,y|`` (rule ``abs``, the
method text: proportional to the sum of the absolute vertical components of the contact
forces) or of ``-f_ij |n_ij,y|`` (rule ``signed``: ``+`` for a pair pushing apart,
``-`` for a pair pulling together).  ``(2 / n) S`` is the mean over cells of the
vertical force summed over the cell's edges, so ``h_rate`` is dimensionless and does
not scale with the tissue size.  Edges between two ghost cells are left out: a
ghost's outer side is an artificial clip, and its ghost-ghost configuration terms
cancel in pairs without being zero even at rest.  The y coordinates are then
rescaled by ``H_new / H`` (the periodic box dilates uniformly), so a tissue at rest
(every contact force zero) keeps its H.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from ..errors import AirwayImgError, ParameterError
from .forces import contact_edge_force, edges_to_cells, external_force
from .generation import Tissue, relaxed_tissue
from .params import ModelParams
from .tessellation import tessellate

__all__ = [
    "StepInfo",
    "advance",
    "rigid_ghost_columns",
    "check_time_step",
    "height_change",
    "stability_limit",
    "tessellate_tissue",
]


@dataclass(frozen=True)
class StepInfo:
    """What one solver step did.

    Attributes
    ----------
    max_displacement_um : float
        Largest distance a centre moved, um.
    dH_um : float
        Change of the periodic height, um.
    sum_abs_Fy : float
        ``S`` of the ``abs`` rule, F (sum over contact edges of ``|F_ij . e_y|``).
    """

    max_displacement_um: float
    dH_um: float
    sum_abs_Fy: float


_HAS_METHOD = "method" in inspect.signature(tessellate).parameters


def tessellate_tissue(tissue: Tissue, params: ModelParams):
    """Tessellation of ``tissue`` with the run's ellipse, clipped at the ghost columns.

    ``params.tessellation`` picks the distance (``affine`` or ``curve``).
    """
    kw = {"method": params.tessellation} if _HAS_METHOD else {}
    if not _HAS_METHOD and params.tessellation != "affine":
        raise ParameterError("tessellate_tissue: this tessellate() has only the affine method")
    return tessellate(tissue.centers, height_um=tissue.height_um, a_um=params.a_um,
                      b_um=params.b_um, x_bounds_um=tissue.x_bounds_um, **kw)


def height_change(tissue: Tissue, tess, f_edge, params: ModelParams) -> tuple[float, float]:
    """The H_max increment of one step and the ``abs`` sum ``S``.

    Parameters
    ----------
    tissue : Tissue
    tess : Tessellation
    f_edge : (E,) ndarray of float
        Contact scalar of every edge (positive = attraction), F.
    params : ModelParams
        Uses ``h_rule``, ``h_rate``, ``mobility_mu``, ``dt``.

    Returns
    -------
    dH_um : float
        ``h_rate mu dt (2 / n) S_rule`` (module docstring), um.
    sum_abs_Fy : float
        Sum of ``|f_ij n_ij,y|`` over the counted edges, F.
    """
    g = tissue.is_ghost
    keep = ~(g[tess.edge_i] & g[tess.edge_j])
    ny = np.abs(np.asarray(tess.edge_normal, dtype=float)[keep, 1])
    f = np.asarray(f_edge, dtype=float)[keep]
    s_abs = float(np.sum(np.abs(f) * ny))
    s = s_abs if params.h_rule == "abs" else float(np.sum(-f * ny))
    dh = params.h_rate * params.mobility_mu * params.dt * 2.0 * s / tissue.n
    return dh, s_abs


def advance(tissue: Tissue, tess, params: ModelParams) -> tuple[Tissue, StepInfo]:
    """One explicit Euler step of every centre, then the H_max update.

    Parameters
    ----------
    tissue : Tissue
        Current state (not modified).
    tess : Tessellation
        Tessellation of ``tissue`` (:func:`tessellate_tissue`).
    params : ModelParams

    Returns
    -------
    tissue : Tissue
        The moved tissue (y wrapped into the new ``[0, H)``).
    info : StepInfo

    Raises
    ------
    AirwayImgError
        When the state becomes non-finite or H would drop to zero (an unstable ``dt``).
    """
    f_edge = contact_edge_force(tess, params)
    force = edges_to_cells(tess, f_edge, tissue.n) + external_force(tissue, tess, params)
    force = rigid_ghost_columns(tissue, force)
    disp = params.mobility_mu * params.dt * force
    centers = _keep_inside(tissue, tissue.centers + disp)
    disp = centers - tissue.centers
    dh, s_abs = height_change(tissue, tess, f_edge, params)
    h_old = tissue.height_um
    h_new = h_old + dh
    if not (np.isfinite(h_new) and h_new > 0 and np.all(np.isfinite(centers))):
        raise AirwayImgError(
            f"model: the state became invalid (H = {h_new!r} um); the time step dt = "
            f"{params.dt} is probably above the stability limit"
        )
    centers[:, 1] *= h_new / h_old
    info = StepInfo(
        max_displacement_um=float(np.sqrt(np.max(np.sum(disp * disp, axis=1)))),
        dH_um=float(dh),
        sum_abs_Fy=s_abs,
    )
    return tissue.with_centers(centers, height_um=h_new), info


def _keep_inside(tissue: Tissue, centers: np.ndarray) -> np.ndarray:
    """Hard walls: no real centre may pass a ghost column (clamped to a tenth of a ghost
    width inside it).  The ghost columns bound the tissue; the soft contact forces alone
    let a squeezed cell slip between two ghosts now and then."""
    g = tissue.ghost_side
    lo = centers[g < 0, 0].mean() + 0.1 * tissue.ghost_width_um
    hi = centers[g > 0, 0].mean() - 0.1 * tissue.ghost_width_um
    real = g == 0
    x = centers[real, 0]
    if np.any(x < lo) or np.any(x > hi):
        centers = centers.copy()
        centers[real, 0] = np.clip(x, lo, hi)
    return centers


def rigid_ghost_columns(tissue: Tissue, force) -> np.ndarray:
    """Give every ghost of a column the column's mean force.

    Each ghost column then moves as one rigid, straight barrier (the method text's
    "two vertical barriers") with the drag of its ``m`` cells: it translates in x (so
    L follows the tissue) and slides along y, but its cells keep their spacing.
    Without it a ghost column can open and let a real cell slip through.  A column's
    total force is unchanged, so the forces still sum to zero over the tissue.
    """
    out = np.array(force, dtype=float)
    for s in (-1, 1):
        m = tissue.ghost_side == s
        out[m] = out[m].mean(axis=0)
    return out


def _contact(tissue: Tissue, params: ModelParams) -> np.ndarray:
    tess = tessellate_tissue(tissue, params)
    return rigid_ghost_columns(tissue, edges_to_cells(tess, contact_edge_force(tess, params),
                                                      tissue.n))


@lru_cache(maxsize=32)
def _stability_limit(a, b, k, c, mu, nx, ny, iters, method) -> float:
    params = ModelParams(a_um=a, b_um=b, stiffness_k=k, jamming_C=c, mobility_mu=mu,
                         tessellation=method)
    base = relaxed_tissue(nx, ny, a_um=a, b_um=b)
    rng = np.random.default_rng(12345)
    v = rng.standard_normal(base.centers.shape)
    v /= np.linalg.norm(v)
    eps = 1e-4 * b
    rho = 0.0
    for _ in range(iters):
        plus = _contact(replace(base, centers=base.centers + eps * v), params)
        minus = _contact(replace(base, centers=base.centers - eps * v), params)
        jv = mu * (plus - minus) / (2.0 * eps)
        norm = float(np.linalg.norm(jv))
        if norm == 0.0:
            return float("inf")
        rho = norm
        v = jv / norm
    return 2.0 / rho


def stability_limit(params: ModelParams, *, nx: int = 6, ny: int = 6, iters: int = 30) -> float:
    """Estimated largest stable explicit Euler time step ``dt_max = 2 / rho(mu dF/dx)``.

    Parameters
    ----------
    params : ModelParams
        Uses ``a_um``, ``b_um``, ``stiffness_k``, ``jamming_C``, ``mobility_mu``.
    nx, ny : int
        Size of the rest lattice the Jacobian is probed on.
    iters : int
        Power iterations.

    Returns
    -------
    float
        ``dt_max`` in model time units (``inf`` when both ``k`` and ``C`` are 0).
    """
    return _stability_limit(float(params.a_um), float(params.b_um), float(params.stiffness_k),
                            float(params.jamming_C), float(params.mobility_mu), int(nx),
                            int(ny), int(iters), params.tessellation)


def check_time_step(params: ModelParams) -> float:
    """Return :func:`stability_limit` after checking ``params.dt`` does not exceed it.

    Raises
    ------
    ParameterError
        ``dt`` above the estimated limit.
    """
    dt_max = stability_limit(params)
    if params.dt > dt_max:
        raise ParameterError(
            f"ModelParams: dt={params.dt} is above the explicit Euler stability limit "
            f"dt_max={dt_max:.3g} for k={params.stiffness_k}, C={params.jamming_C}, "
            f"mu={params.mobility_mu}; use a smaller dt"
        )
    return dt_max
