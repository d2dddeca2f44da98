"""Refinement of the axis by perpendicular cross-section centroids (beyond the text).

Start from the minimal-width axis, resample it every ``spacing_um`` of arc length, cut
the lumen with the plane perpendicular to the local tangent at each station, move the
station to the indicator-weighted centroid of its cross-section, smooth lightly, close
both ends (:mod:`.ends`), and iterate until, in two iterations running, the axis (away
from its ends) moves less than ``tolerance_um`` and its ends less than half a voxel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ends import _close_end
from .polyline import (
    _dedupe,
    _interior_move,
    _is_simple,
    _ordered_along,
    _resample,
    _smooth,
    _tangents,
)
from .sections import _cross_sections, _Field

__all__ = ["Refinement", "refine_axis"]


@dataclass(frozen=True)
class Refinement:
    """What :func:`refine_axis` found.

    Attributes
    ----------
    stations_um : (K, 3) ndarray of float
        The refined axis resampled every ``spacing_um`` (x, y, z) um, in the order of
        the start polyline.
    iterations : int
        Iterations run.
    converged : bool
        True when the last two iterations each moved the axis (apart from one lumen
        radius at each end, which the end rules re-place) less than ``tolerance_um``
        and its ends less than half a voxel; False when it stopped at ``max_iterations`` or
        because the move stagnated (a voxel-scale limit cycle, typically a tip centre
        flipping by ~0.1 voxel).
    final_move_um : float
        Largest displacement of the last iteration kept, um (NaN when none ran).
    lumen_radius_um : float
        The median lumen radius of the last cross-sections (the scale of the
        measurement grids).
    """

    stations_um: np.ndarray
    iterations: int
    converged: bool
    final_move_um: float
    lumen_radius_um: float


def refine_axis(
    start_um,
    lumen_field: _Field,
    box_um,
    *,
    lumen_radius_um: float,
    step_um: float,
    spacing_um: float,
    smoothing_um: float,
    max_iterations: int,
    tolerance_um: float,
    progress=None,
    anchor_start_um=None,
    outer_field: _Field | None = None,
    outer_radius_um: float | None = None,
) -> Refinement:
    """Iterate perpendicular cross-section centroids from the polyline ``start_um``.

    Parameters
    ----------
    start_um : (K, 3) ndarray of float
        First guess (the minimal-width axis points), um.
    lumen_field : _Field
        The lumen mask as a sampled field (:class:`.sections._Field`).
    box_um : (lo, hi)
        The box of pixel centres, (x, y, z) um.
    lumen_radius_um : float
        First estimate of the lumen radius (the scale of the section grids).
    step_um : float
        Smallest voxel size, um.
    spacing_um, smoothing_um, max_iterations, tolerance_um :
        As in :class:`~.compute.AxisParams`.
    progress : callable(done, total), optional
        Called after each iteration.
    anchor_start_um : (3,) array_like, optional
        A branch of a tree that starts at a branch point: its first station is pinned
        there (the end rules close only the other end; centroids within one station
        spacing of the anchor are dropped).
    outer_field : _Field, optional
        The outer mask (tissue | lumen) as a sampled field: a closed tip's centre is
        then placed from the outer cap as well (see :mod:`.ends`).
    outer_radius_um : float, optional
        First estimate of the outer radius (needed with ``outer_field``).

    Returns
    -------
    Refinement
        Never a folded or self-overlapping axis: when the iteration ends on such an
        iterate, the valid one closest to a fixed point is returned (the start when
        none was valid).
    """
    r_lumen = float(lumen_radius_um)
    step = float(step_um)
    it_step = max(step, r_lumen / 12.0)
    p = _dedupe(np.asarray(start_um, float))
    anchor = None if anchor_start_um is None else np.asarray(anchor_start_um, float)
    best_move, stale, calm = np.inf, 0, 0
    # iterates that are simple curves ordered along the tube, with their move;
    # the start (minimal-width axis) is the fallback of last resort
    valid = [(np.inf, float("nan"), p)]
    last_valid = False
    iterations, converged, final_move = 0, False, float("nan")
    for it in range(int(max_iterations)):
        st = _resample(p, spacing_um)
        tg = _tangents(st)
        sec = _cross_sections(lumen_field, st, tg, half_um=2.0 * r_lumen + 2 * it_step,
                              step_um=it_step, search_um=r_lumen)
        # tiny sections near a tip's pole are too noisy to place a station; sections
        # cut by the box are biased (the ends are extrapolated to the face instead)
        ok = (sec.status == 0) & (sec.area >= np.pi * (0.5 * r_lumen) ** 2)
        iterations = it + 1
        if ok.sum() < 2:
            break
        cen = sec.centroid[ok]
        radii = np.sqrt(sec.area[ok] / np.pi)
        # centroids out of order along the stations (an oblique cut meeting the
        # tube farther back) would fold the axis back on itself: drop them
        keep = _ordered_along(cen, st)
        if len(keep) < 2:
            break
        cen, radii = cen[keep], radii[keep]
        q = _smooth(cen, smoothing_um, spacing_um)
        r_lumen = max(float(np.nanmedian(radii)), 2 * step)
        cal = (q, radii)
        kw = {"spacing": spacing_um, "r_lumen": r_lumen, "step": step}
        if outer_field is not None:
            kw.update(outer=outer_field, r_outer=float(outer_radius_um))
        q = _close_end(q, cal, lumen_field, box_um, **kw)
        if anchor is None:
            q = _close_end(q[::-1], cal, lumen_field, box_um, **kw)[::-1]
        else:
            far = np.linalg.norm(q - anchor, axis=1) >= spacing_um
            if not far.any():  # nothing left beyond the anchor: a stub, stop here
                break
            q = np.concatenate([anchor[None], q[far]])
        q = _dedupe(q)
        move, end_move = _interior_move(q, p, r_lumen)
        p = q
        last_valid = _is_simple(p, spacing_um, r_lumen)
        if last_valid:
            valid.append((move, end_move, p))
        if progress is not None:
            progress(it + 1, max_iterations)
        final_move = move
        # a fixed point is confirmed by a second calm iteration: after the end rules
        # trimmed an end far back (a first tip centre placed from a station off the
        # axis), the next iterate's end stretch lies close to the trimmed one although
        # it is still swinging towards the axis (1.4 um off, then 0.45, then 0.04)
        calm = calm + 1 if (move < tolerance_um
                            and end_move < max(tolerance_um, 0.5 * step)) else 0
        if calm >= 2:
            converged = last_valid
            break
        # voxel-scale limit cycles (a tip centre flipping by ~0.1 voxel): stop when
        # a sub-voxel move has not shrunk below 0.9 x its best for 3 iterations
        if move < 0.9 * best_move or end_move > step:
            best_move, stale = move, 0
        else:
            stale += 1
            if stale >= 3:
                break
    if not converged and not last_valid:
        # never return a folded or self-overlapping axis: take the valid iterate
        # closest to a fixed point (the start if none was valid)
        final_move, _, p = min(valid[1:], key=lambda v: v[0]) if len(valid) > 1 else valid[0]
    return Refinement(
        stations_um=_resample(p, spacing_um),
        iterations=iterations,
        converged=converged,
        final_move_um=float(final_move),
        lumen_radius_um=r_lumen,
    )
