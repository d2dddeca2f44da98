"""A lumen broken into pieces or missing from part of the tube, completed along the
outer tube (whose mask stays whole where dim cells break the segmented lumen).

*Pieces.* The largest lumen component alone would lose every branch beyond a break. A
piece of lumen belongs to the tube when the outer tube's skeleton runs through it for
at least one lumen radius (a pocket in the wall lies off that centre line) and it holds
at least 2 % of the largest piece's voxels.

*Gaps.* Where the outer skeleton runs outside the lumen for more than a lumen radius,
from one piece of the lumen to another or from the lumen to a stack face (a parent
whose lumen was lost up to the face), the tube has no lumen there. The outer mask
there is a hollow shell (the lost lumen is a hole of it), so its holes are filled
first (see :func:`.skeleton._fill_across`). The lumen's stand-in there is the part of
the filled outer tube deeper than the wall thickness (the median outer radius of the
outer skeleton minus the lumen's): a tube of the lumen's size on the outer tube's
centre line, within 1.3 outer radii of the gaps' outer skeleton. The topology
(skeleton graph) and the refinement see the lumen plus its stand-in; the radii are
measured on the lumen alone (none in a gap: NaN). The stand-in stays off a stack face the
segmented lumen meets nowhere: the outer tube's depth beyond a face is unknown, and a
stand-in along a face that cuts the outer tube's side has every section cut by the box.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

__all__ = ["lumen_pieces", "lumen_gaps", "lumen_missing", "outer_stand_in"]

#: Smallest piece, as a fraction of the largest piece's voxels.
_MIN_FRACTION = 0.02
#: Reach of the stand-in from the outer skeleton's gap points, outer radii.
_STAND_IN_RADII = 1.3


def lumen_missing(lumen, outer, voxel_size_um, depth_um) -> bool:
    """Whether part of the outer tube lies deeper than ``depth_um`` from every lumen
    voxel: the cheap test of a tube whose lumen the segmentation lost somewhere.

    In a tube with its lumen, every voxel of the outer mask lies within the wall's
    thickness of the lumen; a branch whose lumen was lost, or a stretch of a parent, is
    outer tube whose core is about an outer radius (or more, along the stretch) from
    it. The distance is that of a coarse grid of blocks about ``depth_um / 8`` wide
    (a block is lumen, or outer, when one of its voxels is), so it errs by at most a
    block's diagonal (a fifth of ``depth_um``).

    Parameters
    ----------
    lumen, outer : (Z, Y, X) ndarray of bool
        The same box of the stack.
    voxel_size_um : (3,) float
        (dz, dy, dx) um.
    depth_um : float
        How far from the lumen an outer voxel must lie to count, um.

    Returns
    -------
    bool
        True when some (block of) ``outer`` lies farther than ``depth_um`` from
        ``lumen``, or ``lumen`` is empty and ``outer`` is not.

    Examples
    --------
    A tube of outer radius 10 voxels whose lumen (radius 5) stops half-way:

    >>> import numpy as np
    >>> z, y, x = np.mgrid[0:24, 0:24, 0:80]
    >>> r = np.hypot(z - 11.5, y - 11.5)
    >>> outer, lumen = r < 10, r < 5
    >>> bool(lumen_missing(lumen, outer, (1, 1, 1), depth_um=10.0))
    False
    >>> bool(lumen_missing(lumen & (x < 40), outer, (1, 1, 1), depth_um=10.0))
    True
    """
    voxel = np.asarray(voxel_size_um, float)
    lum = np.asarray(lumen, bool)
    out = np.asarray(outer, bool)
    if not out.any():
        return False
    if not lum.any():
        return True
    block = np.maximum(np.floor(float(depth_um) / 8.0 / voxel), 1).astype(int)

    def coarse(mask):
        pad = [(0, (-n) % b) for n, b in zip(mask.shape, block, strict=True)]
        m = np.pad(mask, pad)
        s = [n // b for n, b in zip(m.shape, block, strict=True)]
        return m.reshape(s[0], block[0], s[1], block[1], s[2], block[2]).any(axis=(1, 3, 5))

    lum_c, out_c = coarse(lum), coarse(out)
    far = out_c & ~lum_c
    if not far.any():
        return False
    dist = ndimage.distance_transform_edt(~lum_c, sampling=block * voxel)
    return bool(dist[far].max() > float(depth_um))


def _edge_points(path, step_um):
    """Points of a polyline at most ``step_um`` apart (its vertices kept)."""
    p = np.asarray(path, float)
    if len(p) < 2:
        return p.reshape(-1, 3)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    n = np.maximum(np.ceil(seg / step_um).astype(int), 1)
    t = np.concatenate([np.arange(k) / k for k in n])
    i = np.repeat(np.arange(len(seg)), n)
    return np.concatenate([p[i] + t[:, None] * (p[i + 1] - p[i]), p[-1:]])


def _point_graph(outer_graph, step_um):
    """The outer skeleton as one graph of points: (points (M, 3) um, rows, cols); the
    first points are the graph's nodes."""
    n_nodes = len(outer_graph.nodes_um)
    pts, rows, cols = [outer_graph.nodes_um], [], []
    base = n_nodes
    for (a, b), path in zip(outer_graph.edges, outer_graph.paths_um, strict=True):
        q = _edge_points(path, step_um)[1:-1]
        k = len(q)
        pts.append(q)
        chain = np.concatenate([[a], np.arange(base, base + k), [b]])
        rows.append(chain[:-1])
        cols.append(chain[1:])
        base += k
    if not rows:
        return np.concatenate(pts), np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(pts), np.concatenate(rows), np.concatenate(cols)


def _gap_components(pts, rows, cols, gap):
    """Connected runs of the points where ``gap`` is True: (component of each point,
    -1 off the gaps; the pairs (gap point, non-gap neighbour) at their ends)."""
    both = gap[rows] & gap[cols]
    g = coo_matrix((np.ones(int(both.sum())), (rows[both], cols[both])),
                   shape=(len(pts), len(pts)))
    _, comp = connected_components(g, directed=False)
    comp = np.where(gap, comp, -1)
    ends = []
    for u, v in ((rows, cols), (cols, rows)):
        edge = gap[u] & ~gap[v]
        ends.extend(zip(u[edge].tolist(), v[edge].tolist(), strict=True))
    return comp, ends


def lumen_gaps(lumen, outer_graph, voxel_size_um, origin_px, stack_shape, min_length_um):
    """Points of the outer skeleton's stretches where the tube has no lumen.

    A stretch of the outer skeleton outside ``lumen`` counts when it runs from one
    piece of the lumen to another (not back into the same piece: near a junction the
    outer skeleton may cut a corner of the lumen), or, longer than ``min_length_um``,
    from the lumen to a free end of the skeleton at a stack face (within an outer radius
    of it; not to a closed bud cap, beyond which the outer skeleton runs out of the
    lumen for a wall's thickness).

    Parameters
    ----------
    lumen : (Z, Y, X) ndarray of bool
        A box of the stack at ``origin_px`` (z, y, x).
    outer_graph : SkeletonGraph
    voxel_size_um : (3,) float
    origin_px, stack_shape : (3,) int
    min_length_um : float

    Returns
    -------
    (M, 3) ndarray of float
        Points (x, y, z) um, at most half the smallest voxel apart.
    """
    voxel = np.asarray(voxel_size_um, float)
    origin = np.asarray(origin_px, int)
    if not outer_graph.paths_um:
        return np.zeros((0, 3))
    step = 0.5 * float(voxel.min())
    pts, rows, cols = _point_graph(outer_graph, step)
    vox = np.rint(pts[:, ::-1] / voxel).astype(int) - origin
    inside = np.all((vox >= 0) & (vox < np.array(lumen.shape)), axis=1)
    piece = np.zeros(len(pts), int)
    piece[inside] = ndimage.label(lumen)[0][tuple(vox[inside].T)]
    comp, ends = _gap_components(pts, rows, cols, piece == 0)
    # the pieces each gap touches, and at how many ends
    touched, contacts = {}, np.bincount([comp[u] for u, _ in ends], minlength=len(pts))
    for u, v in ends:
        touched.setdefault(int(comp[u]), set()).add(int(piece[v]))
    # free ends of the skeleton at a stack face
    hi = (np.asarray(stack_shape, float) - 1)[::-1] * voxel[::-1]
    # (where the lumen was lost up to the face the outer mask there is a shell open at
    # the face, which no hole filling closes: its skeleton ends up to an outer radius short)
    tol = 2.0 * float(voxel.max()) + outer_graph.spacing_um + outer_graph.radius_um
    nodes = outer_graph.nodes_um
    at_face = (outer_graph.node_degree == 1) & (
        np.min(np.minimum(nodes, hi - nodes), axis=1) <= tol)
    face_comp = set(comp[np.flatnonzero(at_face)].tolist()) - {-1}
    length = np.bincount(comp[comp >= 0], minlength=len(pts)) * step
    # between two pieces any length (the pieces are the tube's: .lumen_pieces); to a
    # face longer than min_length_um
    good = [c for c in range(len(pts)) if length[c] > 0 and (
        len(touched.get(c, ())) >= 2
        or (contacts[c] == 1 and c in face_comp and length[c] > min_length_um))]
    return pts[np.isin(comp, good)] if good else np.zeros((0, 3))


def outer_stand_in(outer, gap_um, voxel_size_um, origin_px, wall_um, reach_um, lumen=None):
    """A stand-in for the lumen near the points ``gap_um``: the voxels of the filled
    outer tube deeper than ``wall_um`` inside it and within ``reach_um`` of a point, a
    (Z, Y, X) bool mask of the box of ``outer`` (see the module notes). Given the
    segmented ``lumen`` (the same array as ``outer``), the stand-in stays off each
    face of the array that the lumen does not reach anywhere."""
    from scipy import ndimage

    from .skeleton import _fill_across

    voxel = np.asarray(voxel_size_um, float)
    origin = np.asarray(origin_px, int)
    out = np.zeros(outer.shape, bool)
    if len(gap_um) == 0:
        return out
    shape = np.array(outer.shape)
    c = gap_um[:, ::-1] / voxel - origin
    pad = np.ceil(reach_um / voxel).astype(int) + 2
    lo = np.clip(np.floor(c.min(axis=0)).astype(int) - pad, 0, shape)
    hi = np.clip(np.ceil(c.max(axis=0)).astype(int) + pad + 1, 0, shape)
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    filled = _fill_across(np.asarray(outer[box], bool))
    # depth inside the filled tube; beyond the box it goes on as at the box's faces (a
    # tube cut by a stack face continues; elsewhere the face is False anyway)
    pad_w = [(int(np.ceil(wall_um / v)) + 1,) * 2 for v in voxel]
    depth = ndimage.distance_transform_edt(np.pad(filled, pad_w, mode="edge"), sampling=voxel)
    depth = depth[tuple(slice(a, a + n) for (a, _), n in zip(pad_w, filled.shape,
                                                             strict=True))]
    seeds = np.ones(filled.shape, bool)
    idx = np.clip(np.rint(c).astype(int) - lo, 0, np.array(filled.shape) - 1)
    seeds[tuple(idx.T)] = False
    near = ndimage.distance_transform_edt(seeds, sampling=voxel) <= reach_um
    # the depth beyond a stack face is unknown (the padding above takes the tube on as
    # it is at the face): where the face cuts the outer tube along its side (a parent
    # leaving through an edge of the box) the stand-in would run along the face, where
    # every section of it is cut by the box and places no station. So it stays off a
    # face the segmented lumen meets nowhere (where the lumen meets it, the tube lies
    # against that face and its sections there are cut anyway: left as before)
    clear = np.ones(filled.shape, bool)
    for ax in range(3):
        for at, is_face in ((0, lo[ax] == 0), (-1, hi[ax] == shape[ax])):
            face = [slice(None)] * 3
            face[ax] = at
            if is_face and (lumen is None or not np.take(lumen, at, axis=ax).any()):
                clear[tuple(face)] = False
    out[box] = filled & (depth >= wall_um) & near & clear
    return out


def lumen_pieces(labels, sizes, outer_graph, voxel_size_um, origin_px):
    """The lumen components that belong to the tube (see the module notes).

    Parameters
    ----------
    labels : (Z, Y, X) ndarray of int
        Lumen components (``scipy.ndimage.label``), a box of the stack whose first voxel
        is at ``origin_px`` (z, y, x).
    sizes : (n + 1,) ndarray of int
        Voxels per label (``sizes[0]`` ignored).
    outer_graph : SkeletonGraph
        The skeleton of the outer mask (tissue | lumen).
    voxel_size_um : (3,) float
        (dz, dy, dx) um.
    origin_px : (3,) int

    The lumen radius (the scale of the rules above) is that of a cylinder of the
    largest piece's volume along the outer skeleton's run through it.

    Returns
    -------
    keep : list of int
        The labels kept (the largest first).
    """
    voxel = np.asarray(voxel_size_um, float)
    origin = np.asarray(origin_px, int)
    largest = int(np.argmax(np.where(np.arange(len(sizes)) == 0, -1, sizes)))
    if not outer_graph.paths_um:
        return [largest]
    step = 0.5 * float(voxel.min())
    pts, rows, cols = _point_graph(outer_graph, step)
    vox = np.rint(pts[:, ::-1] / voxel).astype(int) - origin
    inside = np.all((vox >= 0) & (vox < np.array(labels.shape)), axis=1)
    lab = np.zeros(len(pts), int)
    lab[inside] = labels[tuple(vox[inside].T)]
    # the pieces the outer centre line runs through for at least one lumen radius
    run = np.bincount(lab, minlength=len(sizes)) * step
    radius_um = float(np.sqrt(sizes[largest] * np.prod(voxel) / (np.pi * max(run[largest],
                                                                          step))))
    keep = [largest] + [int(v) for v in np.flatnonzero(
        (run >= radius_um) & (sizes >= _MIN_FRACTION * sizes[largest]))
        if v not in (0, largest)]
    return keep
