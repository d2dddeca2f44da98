"""Compose the central axis: main lumen component, minimal width, refinement, measurement.

:func:`compute_axis` keeps the largest lumen component, builds the method text's
minimal-width axis (:mod:`.minwidth`), refines it (:func:`~.refinement.refine_axis`)
unless ``method='minwidth'``, and measures the lumen and outer cross-sections at every
station (:mod:`.sections`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..._geometry import arc_length
from ..._validate import check_choice, check_positive, check_range, check_spacing
from ...errors import NoLumenError, ParameterError
from ..types import Axis, AxisTree
from .minwidth import MinWidthResult, minwidth_axis
from .pieces import (
    _MIN_FRACTION,
    _STAND_IN_RADII,
    lumen_gaps,
    lumen_missing,
    lumen_pieces,
    outer_stand_in,
)
from .polyline import _tangents
from .refinement import Refinement, refine_axis
from .sections import _IN_PLANE, _box_um, _Field, _measure, _region

__all__ = ["AXIS_METHODS", "AxisDiagnostics", "AxisParams", "compute_axis"]

from ..choices import AXIS_METHODS  # noqa: E402 (valid values of AxisParams.method)


@dataclass(frozen=True)
class AxisParams:
    """Parameters of :func:`compute_axis` (field names equal its keywords).

    Attributes
    ----------
    method : {'refined', 'minwidth'}
        'refined' (default) iterates perpendicular cross-section centroids from the
        minimal-width axis; 'minwidth' is the method text's unrefined axis.
    spacing_um : float
        Station spacing, um (> 0). 2 um is about one to two xy pixels of a typical
        stack, so the nearest station to a spindle is never more than 1 um away along
        the tube, while a 300 um tube still has only ~150 stations (cheap).
    smoothing_um : float
        Gaussian sigma (arc length, um) of the light smoothing applied to the refined
        stations after each iteration (>= 0, 0 = none). The default 4 um (about a
        quarter of a lumen radius) damps the station jitter that rough segmented
        surfaces cause (without it the refinement of pipeline masks keeps moving by
        ~0.5 um and does not converge), while it pulls a bend of radius R_c inwards by
        only ~sigma^2 / (2 R_c), 0.09 um for R_c = 90 um.
    max_iterations : int
        Maximum number of refinement iterations (>= 1).
    tolerance_um : float
        Stop when no station moves more than this from the previous axis, um (> 0).
    """

    method: str = "refined"
    spacing_um: float = 2.0
    smoothing_um: float = 4.0
    max_iterations: int = 20
    tolerance_um: float = 0.05

    def __post_init__(self):
        _check_params("AxisParams", self.method, self.spacing_um, self.smoothing_um,
                      self.max_iterations, self.tolerance_um)


def _check_params(func, method, spacing_um, smoothing_um, max_iterations, tolerance_um):
    check_choice(func, "method", method, AXIS_METHODS)
    check_positive(func, "spacing_um", spacing_um)
    check_positive(func, "smoothing_um", smoothing_um, allow_zero=True)
    check_positive(func, "tolerance_um", tolerance_um)
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations:
        raise ParameterError(f"{func}: max_iterations must be an integer, got {max_iterations!r}")
    check_range(func, "max_iterations", max_iterations, 1, None)


@dataclass
class AxisDiagnostics(MinWidthResult):
    """The minimal-width construction plus what :func:`compute_axis` did after it.

    Attributes
    ----------
    iterations : int
        Refinement iterations run (0 for 'minwidth').
    converged : bool
        See :class:`~.refinement.Refinement` (False for 'minwidth').
    final_move_um : float
        Largest displacement of the last iteration, um (NaN for 'minwidth').
    n_ignored_lumen_components, n_ignored_loops : int
        Lumen components other than the largest one, and apical loops not on the
        largest one, that :func:`compute_axis` ignored.
    n_branches : int
        Branches of the axis tree (1 for an unbranched tube).
    n_pruned_spurs : int
        Skeleton spurs removed before the topology was read (see :mod:`.skeleton`).
    tree_failure : str or None
        Why a lumen whose skeleton branches gave the one-tube axis: the outer tube's
        skeleton does not branch (pockets of a noisy lumen mask), or the tree could not
        be refined; None otherwise.

    The other attributes are those of :class:`MinWidthResult`.
    """

    iterations: int = 0
    converged: bool = False
    final_move_um: float = float("nan")
    n_ignored_lumen_components: int = 0
    n_ignored_loops: int = 0
    n_branches: int = 1
    n_pruned_spurs: int = 0
    tree_failure: str | None = None


def _main_component(loops_by_slice, lumen, outer, origin, stack_shape, voxel=None):
    """Keep the largest 6-connected lumen component, its outer component and its loops.

    ``lumen`` and ``outer`` are a box of the stack whose first voxel is at ``origin``;
    the components returned are in the same box (loops are in stack coordinates).
    Given ``voxel``, the other pieces of the tube's lumen are kept too (:mod:`.pieces`):
    ``(lumen, outer, loops, n_ignored_components, n_ignored_loops, outer_graph)``, the
    outer mask's skeleton graph when pieces were joined (else None).
    """
    lab, n = ndimage.label(lumen)
    if n <= 1:
        return lumen, outer, loops_by_slice, 0, 0, None
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    sizes[0] = 0
    keep, outer_graph = [int(np.argmax(sizes))], None
    if voxel is not None and np.sort(sizes)[-2] >= _MIN_FRACTION * sizes.max():
        # a second sizeable piece: does the outer tube's centre line run through it?
        from .skeleton import skeleton_graph

        outer_graph = skeleton_graph(outer, voxel, origin_px=origin, stack_shape=stack_shape,
                                     fill_holes=True)
        keep = lumen_pieces(lab, sizes, outer_graph, voxel, origin)
        if len(keep) == 1:
            outer_graph = None
    main = lab == keep[0] if len(keep) == 1 else np.isin(lab, keep)
    n = n + 1 - len(keep)
    del lab
    lab_o, n_o = ndimage.label(outer | main)
    if n_o > 1:
        keep = np.unique(lab_o[main])
        outer_main = np.isin(lab_o, keep[keep > 0])
    else:
        outer_main = outer | main
    del lab_o
    # loops: most vertices within 2 px (in-plane) of the main lumen; the box grown by
    # those 2 px holds every such vertex
    o = np.asarray(origin, int)
    grow = np.array([0, 2, 2])
    n_lo = np.maximum(o - grow, 0)
    n_hi = np.minimum(o + np.array(main.shape) + grow, stack_shape)
    near = ndimage.binary_dilation(_region(main, o, n_lo, n_hi), structure=_IN_PLANE,
                                   iterations=2)
    m_y, m_x = int(stack_shape[1]) - 1, int(stack_shape[2]) - 1
    kept, dropped = [], 0
    for z, lps in enumerate(loops_by_slice):
        row = []
        for lp in lps:
            if lp.kind != "apical":
                continue
            rc = np.rint(np.asarray(lp.points_rc, float)).astype(int)
            r = np.clip(rc[:, 0], 0, m_y) - n_lo[1]
            c = np.clip(rc[:, 1], 0, m_x) - n_lo[2]
            zb = z - n_lo[0]
            ok = (r >= 0) & (r < near.shape[1]) & (c >= 0) & (c < near.shape[2])
            on = np.zeros(len(rc), bool)
            if 0 <= zb < near.shape[0]:
                on[ok] = near[zb, r[ok], c[ok]]
            if len(rc) and on.mean() >= 0.5:
                row.append(lp)
            else:
                dropped += 1
        kept.append(row)
    if not any(kept):  # loops inconsistent with the mask: keep them all
        return main, outer_main, loops_by_slice, n - 1, 0, outer_graph
    return main, outer_main, kept, n - 1, dropped, outer_graph


def _tube_box(mask, origin, stack_shape):
    """The bounding box of ``mask`` (a box of the stack at ``origin``) plus one voxel,
    clipped to the stack: (lo, hi) in stack voxels (z, y, x)."""
    lo, hi = [], []
    for ax in range(3):
        idx = np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))
        lo.append(max(int(idx[0]) + int(origin[ax]) - 1, 0))
        hi.append(min(int(idx[-1]) + int(origin[ax]) + 2, int(stack_shape[ax])))
    return tuple(lo), tuple(hi)


def _check_box(func, origin_px, stack_shape, box_shape):
    """The origin and the stack shape of a box of masks (defaults: the box is the stack)."""
    if origin_px is None and stack_shape is None:
        return (0, 0, 0), tuple(int(v) for v in box_shape)
    try:
        origin = tuple(int(v) for v in (origin_px if origin_px is not None else (0, 0, 0)))
        shape = tuple(int(v) for v in (stack_shape if stack_shape is not None else box_shape))
    except (TypeError, ValueError):
        origin, shape = (), ()
    if (len(origin) != 3 or len(shape) != 3 or min(origin) < 0
            or any(o + b > n for o, b, n in zip(origin, box_shape, shape, strict=True))):
        raise ParameterError(
            f"{func}: origin_px {origin_px!r} and stack_shape {stack_shape!r} must place the "
            f"masks' box of shape {tuple(box_shape)} inside the stack")
    return origin, shape


def compute_axis(
    apical_loops_by_slice,
    lumen,
    outer,
    *,
    voxel_size_um,
    method: str = "refined",
    spacing_um: float = 2.0,
    smoothing_um: float = 4.0,
    max_iterations: int = 20,
    tolerance_um: float = 0.05,
    progress=None,
    origin_px=None,
    stack_shape=None,
    workers: int = 1,
):
    """Central axis of the tube with per-station radii and circumferences.

    Parameters
    ----------
    apical_loops_by_slice : list of list of Loop
        Index = z slice; loops whose ``kind`` is not 'apical' are skipped.
    lumen : (Z, Y, X) ndarray of bool
        Lumen mask.
    outer : (Z, Y, X) ndarray of bool
        Outer mask (tissue | lumen), same shape as ``lumen``.
    voxel_size_um : (3,) sequence of float
        ``(dz, dy, dx)`` in um.
    method : {'refined', 'minwidth'}, optional
        See :mod:`airwayimg.reconstruct.axis`. The result records it in ``Axis.method``.
    spacing_um : float, optional
        Station spacing (um). For 'minwidth', the cutting-line spacing.
    smoothing_um : float, optional
        Gaussian sigma (um of arc length) of the per-iteration smoothing, 0 = none.
    max_iterations : int, optional
        Maximum number of refinement iterations.
    tolerance_um : float, optional
        Convergence: largest displacement of the axis between iterations, um (away
        from the ends; the ends must also move less than half a voxel), in two
        iterations running. A sub-voxel
        limit cycle that stops improving for 3 iterations also ends the iteration
        (``minwidth.converged`` is then False).
    progress : callable(done, total), optional
        Called after each refinement iteration.
    origin_px : (3,) int, optional
        ``lumen`` and ``outer`` may be a box of the stack: the stack index (z, y, x) of
        its first voxel, with ``stack_shape`` the stack's (Z, Y, X) (the loops stay in
        stack coordinates, one list per stack slice). The result is that of the whole
        stack's masks (the box must hold every True voxel; the stack's faces, not the
        box's, are where a tube leaves the stack). Default: the masks are the stack.
    stack_shape : (3,) int, optional
        See ``origin_px``.
    workers : int, optional
        Threads: the stations' cross-sections are split between them (the result does
        not depend on them).

    Returns
    -------
    axis : Axis
        Stations ordered along the minimal-width direction (``s`` increases with
        ``p . direction``); unit tangents towards increasing ``s`` (central
        differences); ``n_points`` = contour intersections ('minwidth') or lumen
        cross-section samples ('refined'); ``lumen_radius_um`` / ``outer_radius_um`` =
        ``sqrt(area / pi)`` of the perpendicular cross-section; circumferences = its
        perimeter. NaN where the cross-section is cut by the stack's box or not found.
    diagnostics : AxisDiagnostics
        The minimal-width construction (a :class:`MinWidthResult`), plus
        ``iterations``, ``converged`` and ``final_move_um`` of the refinement
        (:func:`~.refinement.refine_axis`) and the number of ignored lumen components
        / apical loops (see :mod:`airwayimg.reconstruct.axis`).

    Raises
    ------
    NoLumenError
        If no slice has an apical contour, or the lumen mask is empty.
    ParameterError
        On a wrong ``ndim``, mismatched shapes, a bad voxel size or parameter.

    References
    ----------
    Supplementary file S1, Fig. 1.6; ``docs/method.md``, "Central axis".

    Examples
    --------
    A tube of radius 4 um along x that leaves the stack through both x faces:

    >>> from skimage.measure import find_contours
    >>> from airwayimg.reconstruct.types import Loop
    >>> zz, yy, xx = np.mgrid[:9, :24, :48]
    >>> lumen = (yy - 11.5) ** 2 + (zz - 4) ** 2 < 16
    >>> outer = (yy - 11.5) ** 2 + (zz - 4) ** 2 < 49
    >>> def apical_loops(sl):
    ...     hi = np.array(sl.shape) - 1
    ...     out = []
    ...     for c in find_contours(np.pad(sl, 1).astype(float), 0.5):
    ...         rc = c[:-1] - 1
    ...         border = np.any((rc < 0) | (rc > hi), axis=1)
    ...         out.append(Loop(np.clip(rc, 0, hi), "apical", border))
    ...     return out
    >>> axis, mw = compute_axis([apical_loops(s) for s in lumen], lumen, outer,
    ...                         voxel_size_um=(1.0, 1.0, 1.0))
    >>> axis.method, mw.direction.tolist(), round(axis.length_um, 6)
    ('refined', [1.0, 0.0], 47.0)
    >>> bool(np.allclose(axis.points_um[:, 1:], [11.5, 4.0], atol=1e-3))
    True
    >>> bool(abs(np.nanmedian(axis.lumen_radius_um) - 4.0) < 0.15)
    True
    """
    func = "compute_axis"
    _check_params(func, method, spacing_um, smoothing_um, max_iterations, tolerance_um)
    lumen = np.asarray(lumen)
    outer = np.asarray(outer)
    for name, arr in (("lumen", lumen), ("outer", outer)):
        if arr.ndim != 3:
            raise ParameterError(f"{func}: {name} must be 3-D (Z, Y, X), got shape {arr.shape}")
    if lumen.shape != outer.shape:
        raise ParameterError(
            f"{func}: lumen and outer must have the same shape, got {lumen.shape} and "
            f"{outer.shape}")
    voxel = check_spacing(func, "voxel_size_um", voxel_size_um)
    origin, stack_shape = _check_box(func, origin_px, stack_shape, lumen.shape)
    if len(apical_loops_by_slice) != stack_shape[0]:
        raise ParameterError(
            f"{func}: apical_loops_by_slice must have one list per slice "
            f"({stack_shape[0]}), got {len(apical_loops_by_slice)}")
    lumen = lumen.astype(bool, copy=False)
    outer = outer.astype(bool, copy=False)
    if not lumen.any():
        raise NoLumenError("no lumen: compute_axis found an empty lumen mask and no apical "
                           "contour in any slice")
    spacing_um, smoothing_um = float(spacing_um), float(smoothing_um)
    tolerance_um, max_iterations = float(tolerance_um), int(max_iterations)

    # everything below works in the box of the tube (its bounding box plus one voxel),
    # in stack coordinates: the same numbers as on the whole stack, in less time
    lo, hi = _tube_box(outer | lumen, origin, stack_shape)
    lumen, outer = _region(lumen, origin, lo, hi), _region(outer, origin, lo, hi)
    origin = lo
    # the tube's lumen is the largest connected lumen component; other components
    # (holes in unrelated tissue) and their apical loops would drag the axis off
    lumen, outer, loops, n_comp, n_loops, outer_graph = _main_component(
        apical_loops_by_slice, lumen, outer, origin, stack_shape,
        voxel if method == "refined" else None)
    mw = minwidth_axis(loops, voxel_size_um=voxel, spacing_um=spacing_um)
    if len(mw.points_um) == 0:
        raise NoLumenError("no lumen: compute_axis found no cutting line meeting two apical "
                           "contour points (no apical contour in any slice?)")

    shape = stack_shape
    lo, hi = _tube_box(outer | lumen, origin, shape)
    f_lumen = _Field(lumen, voxel, lo, hi, shape, origin=origin, workers=workers)
    f_outer = _Field(outer, voxel, lo, hi, shape, origin=origin, workers=workers)
    box = _box_um(shape, voxel)
    step = min(voxel)

    # radius scales for the section grids: volume / length of a cylinder
    pts0 = mw.points_um
    length0 = max(float(arc_length(pts0)[-1]) if len(pts0) > 1 else 0.0, spacing_um)
    vvox = float(np.prod(voxel))
    r_lumen = float(np.sqrt(np.count_nonzero(lumen) * vvox / (np.pi * length0)))
    r_lumen = float(np.clip(r_lumen, 2 * step, max(0.5 * mw.width_um, 2 * step)))
    r_outer = float(np.sqrt(np.count_nonzero(outer | lumen) * vvox / (np.pi * length0)))
    r_outer = max(r_outer, r_lumen)

    graph = None
    if method == "refined":
        from .skeleton import skeleton_graph

        graph = skeleton_graph(lumen, voxel, origin_px=origin, stack_shape=shape)
        # a lumen that fills its outer tube (every outer voxel within the wall's thickness
        # and half an outer radius of it) has no branch the outer skeleton would find:
        # that skeleton is then needed only if the lumen's branches
        if graph is not None and outer_graph is None and (graph.n_junctions > 0 or lumen_missing(
                lumen, outer, voxel, max(r_outer - r_lumen, 0.0) + 0.5 * r_outer)):
            # the outer tube's skeleton: a branch of the lumen must be one of the tube,
            # and a branch of the tube whose lumen the segmentation lost is found along it
            # (after the lumen's, not beside it: the two at once raised the run's peak
            # memory by a fifth)
            outer_graph = skeleton_graph(outer, voxel, origin_px=origin, stack_shape=shape,
                                         fill_holes=True)
    tree_failure = None
    lumen_axis, gaps = lumen, np.zeros((0, 3))
    if graph is not None and (graph.n_junctions > 0 or (
            outer_graph is not None and outer_graph.n_junctions > 0)):
        # where the tube has no lumen (the segmentation lost it, or broke it into
        # pieces), the outer tube stands in for it (.pieces): a lumen-sized tube for
        # the topology, the outer tube's sections for the refinement
        gaps = lumen_gaps(lumen, outer_graph, voxel, origin, shape, graph.radius_um)
        if len(gaps):
            wall_um = max(outer_graph.radius_um - graph.radius_um, 0.0)
            lumen_axis = lumen | outer_stand_in(outer, gaps, voxel, origin, wall_um,
                                                _STAND_IN_RADII * outer_graph.radius_um,
                                                lumen=lumen)
            graph = skeleton_graph(lumen_axis, voxel, origin_px=origin, stack_shape=shape,
                                   radius_um=graph.radius_um)
    if graph is not None and graph.n_junctions > 0:
        # a branch of the lumen must be a branch of the tube: pockets and crevices of a
        # noisy lumen mask branch its skeleton, but not the outer tube's
        if outer_graph.n_junctions == 0:
            tree_failure = ("the lumen's skeleton branches but the outer tube's does not: "
                            "one tube")
            graph = None
        else:
            # cycles (a lobe of lumen joining two branches twice) are cut where the
            # lumen's skeleton strays from the outer tube's
            graph = graph.guided(outer_graph.points_um(0.5 * graph.spacing_um))
    if graph is not None and graph.n_junctions > 0:
        from .tree import tree_axis

        try:
            axis, info = tree_axis(graph, lumen_axis, outer, voxel_size_um=voxel,
                                   spacing_um=spacing_um, smoothing_um=smoothing_um,
                                   max_iterations=max_iterations, tolerance_um=tolerance_um,
                                   box_um=box, progress=progress, origin_px=origin,
                                   stack_shape=shape,
                                   measure_lumen=lumen if len(gaps) else None)
        except (ValueError, IndexError, np.linalg.LinAlgError) as exc:
            # a degenerate tree (a branch that collapses to a stub while refined): the
            # one-tube axis instead, with the reason recorded
            tree_failure = f"{type(exc).__name__}: {exc}"
            graph = None
    if graph is not None and graph.n_junctions > 0:
        diagnostics = AxisDiagnostics(
            **vars(mw),
            iterations=int(max(info["iterations"])),
            converged=bool(all(info["converged"])),
            final_move_um=float("nan"),
            n_ignored_lumen_components=n_comp,
            n_ignored_loops=n_loops,
            n_branches=axis.n_branches,
            n_pruned_spurs=graph.n_pruned,
        )
        return axis, diagnostics
    if method == "refined":
        ref = refine_axis(pts0, f_lumen, box, lumen_radius_um=r_lumen, step_um=step,
                          spacing_um=spacing_um, smoothing_um=smoothing_um,
                          max_iterations=max_iterations, tolerance_um=tolerance_um,
                          progress=progress, outer_field=f_outer, outer_radius_um=r_outer)
        stations, r_lumen = ref.stations_um, ref.lumen_radius_um
        tangents = _tangents(stations)
    else:
        ref = Refinement(pts0, 0, False, float("nan"), r_lumen)
        stations = pts0.copy()
        tangents = _tangents(stations) if len(stations) > 1 else np.tile(
            np.r_[mw.direction, 0.0], (len(stations), 1))
    n_mw = mw.n_points.copy()
    # orientation: s increases along +direction (xy)
    if len(stations) > 1 and (stations[-1, :2] - stations[0, :2]) @ mw.direction < 0:
        stations, tangents = stations[::-1].copy(), -tangents[::-1]
        n_mw = n_mw[::-1]

    # per-station measurements: radii from the section areas, circumferences the
    # perimeters of the sections' moment-equivalent ellipses (see .sections)
    diag = float(np.linalg.norm(box[1])) + 2 * step
    m_step = max(step, r_lumen / 16.0)
    sec_l = _measure(f_lumen, stations, tangents, half_um=1.4 * r_lumen + 2 * m_step,
                     step_um=m_step, search_um=r_lumen, max_half_um=diag)
    sec_o = _measure(f_outer, stations, tangents, half_um=1.25 * r_outer + 2 * m_step,
                     step_um=m_step, search_um=r_lumen, max_half_um=diag)
    r_l = np.sqrt(sec_l.area / np.pi)
    r_o = np.sqrt(sec_o.area / np.pi)
    n_points = sec_l.n_samples if method == "refined" else n_mw
    from .tree import end_type

    # a face end is extrapolated onto the face; a cap centre lies a radius inside
    tol = max(float(max(voxel)), spacing_um, 0.5 * r_lumen)
    ends = stations[[0, -1]] if len(stations) else np.zeros((2, 3))
    tree = AxisTree(
        nodes_um=ends.copy(),
        node_types=[end_type(e, box, tol) for e in ends],
        start_node=np.array([0]),
        end_node=np.array([1]),
        parent_id=np.array([-1]),
        angle_to_parent_deg=np.array([np.nan]),
    )
    axis = Axis(
        points_um=stations,
        tangents=tangents,
        n_points=np.asarray(n_points, dtype=int),
        lumen_radius_um=r_l,
        outer_radius_um=r_o,
        apical_circumference_um=sec_l.perimeter,
        basal_circumference_um=sec_o.perimeter,
        method=method,
        tree=tree,
    )
    diagnostics = AxisDiagnostics(
        **vars(mw),
        iterations=ref.iterations,
        converged=ref.converged,
        final_move_um=ref.final_move_um,
        n_ignored_lumen_components=n_comp,
        n_ignored_loops=n_loops,
        n_pruned_spurs=0 if graph is None else graph.n_pruned,
        tree_failure=tree_failure,
    )
    return axis, diagnostics
