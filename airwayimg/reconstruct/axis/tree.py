"""The axis of a branched lumen: one refined centre line per branch, meeting at branch points.

Topology comes from the pruned skeleton graph (:mod:`.skeleton`). At every junction
the two edges that continue each other most nearly straight form one *path* through
it (the parent tube runs on through a side bud); every other edge starts a new path
there. Each path is refined as one tube (:func:`~.refinement.refine_axis`: perpendicular
cross-section centroids, the end rules of :mod:`.ends` at its free ends); a path that
starts at a junction is pinned to the refined axis of the path it leaves.

Near a junction a perpendicular cut meets two tubes. Each path is therefore refined
and measured on *its own part of the lumen*: the lumen minus the voxels that lie
outside its tube (farther than its lumen radius from its current centre line) and
nearer, relative to radius, to another path (``d_o / r_o < d_b / r_b``). Its sections
then follow its own surface where another branch opens into it. Two rounds: the
skeleton guide and the distance-transform radii give the first partition, the
refined lines and measured radii the second.

The branch point is where the daughter's centre line, extended straight from its
part beyond the junction zone (up to six daughter lumen radii of it, short of the
cap), comes closest to the parent's refined axis; the daughter starts there
and the parent is split there. Stations within one outer radius (the largest of the
branches meeting) of a branch point are flagged ``near_branch_point``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..._geometry import arc_length, unit_vectors
from ..types import Axis, AxisTree
from .polyline import _resample, _smooth, _tangents
from .refinement import refine_axis
from .sections import _Field, _measure, _region
from .skeleton import SkeletonGraph

__all__ = ["tree_axis", "end_type"]

#: Longest part of a daughter (daughter lumen radii, beyond its junction zone) whose
#: straight line is extended to the branch point: six radii (its whole length short of
#: the cap on the daughters we test) average out the few-um bulges a segmented lumen
#: has near a junction; three radii gave branch points 2-9 um off on pipeline masks
_FIT_RADII = 6.0


@dataclass
class _Path:
    edges: list          # edge ids in order
    nodes: list          # node ids in order (len(edges) + 1)
    guide_um: np.ndarray  # skeleton points along the path
    parent: int = -1     # path it leaves (-1: a root path)
    radius_um: float = 0.0
    outer_radius_um: float = 0.0
    line_um: np.ndarray | None = None
    anchor_um: np.ndarray | None = None
    fit_from_um: float = 0.0


def end_type(point_um, box_um, tolerance_um) -> str:
    """'face' if a free end lies within ``tolerance_um`` of the stack's box, else 'cap'."""
    lo, hi = box_um
    gap = float(np.min(np.minimum(np.asarray(point_um) - lo, hi - np.asarray(point_um))))
    return "face" if gap <= tolerance_um else "cap"


def _edge_direction(path, from_start, reach_um):
    """Unit direction of an edge leaving its node: the chord of its part between
    ``4/3 reach_um`` and ``4 reach_um`` of arc from the node (2 and 6 lumen radii: a
    skeleton's junction node sits off the tubes' axes, up to a few radii into the side
    branch, and the first stretch of every edge bends towards it)."""
    p = path if from_start else path[::-1]
    s = arc_length(p)
    i = int(np.searchsorted(s, min(4.0 * reach_um / 3.0, 0.5 * s[-1])))
    j = int(np.searchsorted(s, min(4.0 * reach_um, s[-1])))
    j = min(max(j, 1), len(p) - 1)
    i = min(i, j - 1)
    return unit_vectors(p[j] - p[i])[0]


def _build_paths(graph: SkeletonGraph):
    """Through-paths of the skeleton tree (see the module notes)."""
    n_nodes = len(graph.nodes_um)
    inc = [[] for _ in range(n_nodes)]
    for i, (a, b) in enumerate(graph.edges):
        inc[a].append(i)
        inc[b].append(i)
    reach = 1.5 * graph.radius_um
    # through-partners at junctions: most nearly opposite directions, greedily
    partner = {}
    for v in range(n_nodes):
        if len(inc[v]) < 3:
            continue
        dirs = {i: _edge_direction(graph.paths_um[i], graph.edges[i][0] == v, reach)
                for i in inc[v]}
        pairs = sorted((float(dirs[i] @ dirs[j]), i, j) for k, i in enumerate(inc[v])
                       for j in inc[v][k + 1:])
        used = set()
        for dot, i, j in pairs:
            if i in used or j in used or dot > -0.3:
                continue
            partner[(v, i)], partner[(v, j)] = j, i
            used |= {i, j}
    lengths = [_length(p) for p in graph.paths_um]
    done = set()
    paths = []

    def walk(start_node, first_edge):
        edges, nodes, pts = [], [start_node], []
        v, e = start_node, first_edge
        while e is not None and e not in done:
            done.add(e)
            a, b = graph.edges[e]
            seg = graph.paths_um[e] if a == v else graph.paths_um[e][::-1]
            nxt = b if a == v else a
            pts.append(seg if not pts else seg[1:])
            edges.append(e)
            nodes.append(nxt)
            v = nxt
            e = partner.get((v, e))
        return _Path(edges, nodes, np.concatenate(pts))

    # root: the end node farthest (along the tree) from the first junction, on the
    # longest chain of through-edges
    ends = [v for v in range(n_nodes) if len(inc[v]) == 1]
    best = None
    for v in ends:
        p = walk(v, inc[v][0])
        for e in p.edges:
            done.discard(e)
        # side branches should leave in the direction of travel (a bud points away
        # from the parent's upstream end): the sum of their cosines
        forward = 0.0
        for k, node in enumerate(p.nodes[1:-1]):
            e_in = p.edges[k]
            travel = -_edge_direction(graph.paths_um[e_in], graph.edges[e_in][0] == node, reach)
            for e2 in inc[node]:
                if e2 not in p.edges:
                    forward += float(travel @ _edge_direction(
                        graph.paths_um[e2], graph.edges[e2][0] == node, reach))
        key = (round(_length(p.guide_um), 6), forward, -v)
        if best is None or key > best[0]:
            best = (key, v)
    root = best[1] if best else 0
    queue = [(root, inc[root][0], -1)]
    while queue:
        v, e, parent = queue.pop(0)
        if e in done:
            continue
        p = walk(v, e)
        p.parent = parent
        idx = len(paths)
        paths.append(p)
        for node in p.nodes[1:-1] + ([p.nodes[-1]] if len(inc[p.nodes[-1]]) >= 3 else []):
            for e2 in sorted(inc[node], key=lambda i: -lengths[i]):
                if e2 not in done:
                    queue.append((node, e2, idx))
    return paths


def _length(p):
    return float(arc_length(p)[-1]) if len(p) > 1 else 0.0


def _dense(line, step):
    """Points along a polyline at most ``step`` apart."""
    return _resample(line, step) if len(line) > 1 else np.asarray(line, float)


class _Partition:
    """Each path's own part of a mask (see the module notes), as sampled fields."""

    def __init__(self, mask, voxel, shape, margin_um, origin=(0, 0, 0)):
        # mask: the stack's, or a box of it whose first voxel is at origin (z, y, x)
        self.mask = mask
        self.voxel = np.asarray(voxel, float)
        self.shape = tuple(int(v) for v in shape)
        self.margin_um = margin_um
        self.origin = np.asarray(origin, int)

    def _box(self, line, pad_um):
        """Stack voxel box [lo, hi) (z, y, x) of the points within ``pad_um`` of the
        bounding box of ``line``."""
        lo = np.maximum(np.floor((line.min(axis=0) - pad_um)[::-1] / self.voxel).astype(int), 0)
        hi = np.minimum(np.ceil((line.max(axis=0) + pad_um)[::-1] / self.voxel).astype(int)
                        + 1, self.shape)
        return lo, np.maximum(hi, lo)

    def fields(self, lines, radii, tol_um):
        """One :class:`_Field` per path: the mask without the voxels that belong to
        another path only.

        A voxel is taken from path i when it lies outside path i's tube (farther than
        its radius plus ``tol_um`` from its line) and is relatively nearer (distance /
        radius) to another path. Beyond 1.6 radii of a line (plus two voxels) a voxel
        is outside every section of that path: its distance counts as infinite.

        The test runs on blocks of about 4 um first: a block whose centre is at
        distance D from a line has every voxel within D +- h of it (h the block's
        half diagonal), so most blocks are kept or taken whole, and only the voxels of
        the blocks the bounds cannot decide are tested one by one (the same voxels
        result as testing every one)."""
        k = len(lines)
        radii = np.asarray(radii, float)
        r32 = radii.astype(np.float32)
        bound = 1.6 * float(np.max(radii)) + 2.0 * float(self.voxel.max())
        trees = [cKDTree(_dense(line, 0.5 * float(self.voxel.min()))) for line in lines]
        nb = np.maximum(np.rint(4.0 / self.voxel).astype(int), 1)
        half = 0.5 * float(np.linalg.norm((nb - 1) * self.voxel))
        out = []
        for i, line in enumerate(lines):
            lo, hi = self._box(line, self.margin_um)
            sub = np.array(_region(self.mask, self.origin, lo, hi), bool)
            if k > 1 and sub.any():
                self._take(sub, lo, i, trees, radii, r32, bound, tol_um, nb, half)
            fld = _Field(sub, self.voxel, (0, 0, 0), sub.shape, self.shape)
            fld.lo = lo.astype(float)  # crop offset in the full stack
            out.append((fld, sub, lo))
        return out

    def _take(self, sub, lo, i, trees, radii, r32, bound, tol_um, nb, half):
        """Clear in ``sub`` (a crop at ``lo``) the voxels path ``i`` loses."""
        shape = np.array(sub.shape)
        nblk = -(-shape // nb)
        padded = np.zeros(tuple(nblk * nb), bool)
        padded[:shape[0], :shape[1], :shape[2]] = sub
        blocks = padded.reshape(nblk[0], nb[0], nblk[1], nb[1], nblk[2], nb[2])
        blk = np.argwhere(blocks.any(axis=(1, 3, 5)))
        centre = lo + blk * nb + 0.5 * (nb - 1)  # stack voxel index (z, y, x)
        xyz = centre[:, ::-1] * self.voxel[::-1]
        others = np.delete(np.arange(len(trees)), i)
        # block centres' distances to each line (inf when surely beyond the bound:
        # outside the line's bounding box grown by it, or farther)
        reach = bound + half + 1.0
        dist = np.full((len(trees), len(blk)), np.inf)
        for j in others:
            box_lo, box_hi = trees[j].mins - reach, trees[j].maxes + reach
            cand = np.flatnonzero(np.all((xyz >= box_lo) & (xyz <= box_hi), axis=1))
            dist[j, cand] = trees[j].query(xyz[cand], k=1, distance_upper_bound=reach,
                                           workers=1)[0]
        near = (dist[others] - half <= bound).any(axis=0)
        blk, xyz, dist, near = blk[near], xyz[near], dist[:, near], near[near]
        dist[i] = trees[i].query(xyz, k=1, distance_upper_bound=reach, workers=1)[0]
        inside = dist[i] + half <= radii[i] + tol_um
        # every voxel lost: outside its tube, and surely nearer (relatively) to a
        # line it is surely within the bound of (1e-4 spares float32 round-off)
        lo_rel_i = (dist[i] - half) / radii[i]
        sure = ((dist[others] + half <= bound)
                & ((dist[others] + half) / radii[others, None] < lo_rel_i - 1e-4)).any(axis=0)
        lost_all = near & (dist[i] - half > radii[i] + tol_um + 1e-4) & sure
        unsure = near & ~inside & ~lost_all
        b = blk[lost_all]
        blocks[b[:, 0], :, b[:, 1], :, b[:, 2], :] = False
        b = blk[unsure]
        if len(b):
            cells = blocks[b[:, 0], :, b[:, 1], :, b[:, 2], :]  # (n, nb0, nb1, nb2)
            j, oz, oy, ox = np.nonzero(cells)
            vox = b[j] * nb + np.stack([oz, oy, ox], axis=1)
            pts = (vox + lo)[:, ::-1] * self.voxel[::-1]
            d = np.stack([tr.query(pts, k=1, distance_upper_bound=bound, workers=1)[0]
                          for tr in trees]).astype(np.float32)
            rel = d / r32[:, None]
            lose = (d[i] > radii[i] + tol_um) & (rel[others].min(axis=0) < rel[i])
            padded[tuple(vox[lose].T)] = False
        sub[...] = padded[:shape[0], :shape[1], :shape[2]]


def _project(points, line):
    """Index of the nearest vertex of ``line`` to each point."""
    return cKDTree(line).query(np.atleast_2d(points), k=1)[1]


def _fit_line(st, s_from, s_to):
    """Least-squares line (centre, unit direction along the polyline) through the
    stations with arc length in [s_from, s_to] (None when fewer than 3)."""
    s = arc_length(st)
    sel = (s >= s_from) & (s <= s_to)
    if sel.sum() < 3:
        return None
    pts = st[sel]
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    u = vt[0]
    return c, (u if u @ (pts[-1] - pts[0]) >= 0 else -u)


def _overlap_um(r_parent, r_child, cos_angle):
    """Arc length from the branch point along the child over which its perpendicular
    cross-sections (radius r_child) still meet the parent's tube (radius r_parent)."""
    sin = np.sqrt(max(1.0 - cos_angle**2, 1e-4))
    return (r_parent + r_child * abs(cos_angle)) / sin


def _extrapolate_child(child, parent_line, r_parent, r_child):
    """The child's line in the junction zone replaced by its straight extension.

    Near the branch point the child's cross-sections meet the parent's lumen and do
    not see the child's own wall: its centre line there is the straight extension of
    its line beyond that zone (fitted over up to six child radii, ``_FIT_RADII``, short
    of its cap), down to where it
    comes closest to the parent's axis (the branch point). Returns the new line, the
    branch point, and the arc length from it where the fitted part starts.
    """
    length = _length(child)
    s_a = r_parent + r_child
    fit = None
    for _ in range(3):
        s_to = min(s_a + _FIT_RADII * r_child, length - r_child)
        got = _fit_line(child, s_a, max(s_to, s_a + 2.0 * r_child))
        if got is None:
            break
        fit = got
        j = _project(fit[0], parent_line)[0]
        t_par = _tangents(parent_line)[j]
        s_a = float(np.clip(_overlap_um(r_parent, r_child, float(fit[1] @ t_par))
                            + 0.5 * r_child, r_parent, 4.0 * r_parent))
    if fit is None:
        a = parent_line[_project(child[0], parent_line)[0]]
        return child, a, 0.0
    c, u = fit
    dense = _dense(parent_line, 0.1)
    rel = dense - c
    along = rel @ u
    perp = np.linalg.norm(rel - along[:, None] * u, axis=1)
    behind = along <= 0  # the branch point lies behind the fitted part
    if not behind.any():
        behind[:] = True
    a = dense[int(np.flatnonzero(behind)[np.argmin(perp[behind])])]
    s = arc_length(child)
    keep = child[s >= s_a]
    return np.concatenate([a[None], keep]), a, s_a


def tree_axis(graph: SkeletonGraph, lumen, outer, *, voxel_size_um, spacing_um, smoothing_um,
              max_iterations, tolerance_um, box_um, progress=None, origin_px=(0, 0, 0),
              stack_shape=None, measure_lumen=None):
    """Refined, measured axis tree of a branched lumen (see the module notes).

    Parameters
    ----------
    graph : SkeletonGraph
        The pruned skeleton tree of ``lumen`` (at least one junction).
    lumen, outer : (Z, Y, X) ndarray of bool
        The main lumen component and its outer mask.
    voxel_size_um : (3,) float
    spacing_um, smoothing_um, max_iterations, tolerance_um :
        As in :class:`~.compute.AxisParams`.
    box_um : (lo, hi)
        The box of pixel centres, (x, y, z) um.
    progress : callable(done, total), optional
    origin_px, stack_shape : optional
        ``lumen`` and ``outer`` are a box of the stack whose first voxel is at
        ``origin_px`` (z, y, x), in a stack of ``stack_shape`` (default: the stack).
    measure_lumen : (Z, Y, X) ndarray of bool, optional
        The lumen the radii and circumferences are measured on, when ``lumen`` (the
        guide of the refinement) holds more (a stand-in for a lumen the segmentation
        lost, :mod:`.pieces`); default ``lumen``.

    Returns
    -------
    axis : Axis
        Stations branch by branch (``branch_id``, ``near_branch_point``, ``tree``).
    info : dict
        ``n_paths``, per-path refinement iterations and convergence, ``n_pruned``.
    """
    voxel = np.asarray(voxel_size_um, float)
    shape = tuple(lumen.shape if stack_shape is None else stack_shape)
    origin = tuple(int(v) for v in origin_px)
    step = float(voxel.min())
    paths = _build_paths(graph)
    r0 = graph.radius_um
    edt_r = graph.node_radius_um
    for p in paths:
        p.radius_um = r0
        p.line_um = _smooth(_resample(p.guide_um, spacing_um), max(smoothing_um, r0 / 2),
                            spacing_um)
    margin = 3.0 * max(r0, 1.0) + 4 * float(voxel.max())
    part_l = _Partition(lumen, voxel, shape, margin, origin)
    part_o = _Partition(outer, voxel, shape, margin, origin)
    part_m = part_l if measure_lumen is None else _Partition(measure_lumen, voxel, shape,
                                                             margin, origin)
    info = {"n_paths": len(paths), "iterations": [], "converged": [],
            "n_pruned": graph.n_pruned}
    # the outer radius scale of the refinement's cap rule: lumen radius + the wall
    # measured on the root's guide
    wall_guide = _wall_estimate(outer, voxel, paths, step, origin, shape)
    n_rounds = 2
    total = n_rounds * len(paths)
    done = 0
    for rnd in range(n_rounds):
        lines = [p.line_um for p in paths]
        flds = part_l.fields(lines, [p.radius_um for p in paths], 0.25 * step)
        flds_o = part_o.fields(lines, [p.radius_um + wall_guide for p in paths], 0.25 * step)
        iters, conv = [], []
        for i, p in enumerate(paths):
            fld, sub, lo = flds[i]
            start = p.line_um
            anchor = None
            if p.parent >= 0:
                par = paths[p.parent].line_um
                anchor = par[_project(start[0], par)[0]] if p.anchor_um is None else p.anchor_um
                start = np.concatenate([anchor[None], start[np.linalg.norm(
                    start - anchor, axis=1) >= spacing_um]])
            ref = refine_axis(start, fld, box_um,
                              lumen_radius_um=p.radius_um, step_um=step, spacing_um=spacing_um,
                              smoothing_um=smoothing_um, max_iterations=max_iterations,
                              tolerance_um=tolerance_um, anchor_start_um=anchor,
                              outer_field=flds_o[i][0],
                              outer_radius_um=p.radius_um + wall_guide)
            p.line_um = ref.stations_um
            iters.append(ref.iterations)
            conv.append(ref.converged)
            done += 1
            if progress is not None:
                progress(done, total)
        info["iterations"], info["converged"] = iters, conv
        # radii of each path from its sections away from the junctions (there the
        # partition of this round is exact enough: it only cuts near junctions)
        junctions = [p.line_um[0] for p in paths if p.parent >= 0]
        flds_m = flds if part_m is part_l else part_m.fields(
            [p.line_um for p in paths], [p.radius_um for p in paths], 0.25 * step)
        for i, p in enumerate(paths):
            st = p.line_um
            far = np.ones(len(st), bool)
            for j in junctions + [paths[k].line_um[0] for k in range(len(paths))
                                  if paths[k].parent == i]:
                far &= np.linalg.norm(st - j, axis=1) > 2.0 * max(p.radius_um, r0)
            if far.sum() < 3:
                far[:] = True
            sec = _measure(flds_m[i][0], st[far], _tangents(st)[far], half_um=1.6 * p.radius_um
                           + 2 * step, step_um=max(step, p.radius_um / 16), search_um=p.radius_um,
                           smooth_um=0.0, max_half_um=4 * p.radius_um)
            r = np.sqrt(sec.area / np.pi)
            r = r[np.isfinite(r)]
            if r.size:
                p.radius_um = float(np.median(r))
        # branch points: each child's straight extension meets its parent's axis
        for p in paths:
            if p.parent < 0:
                continue
            par = paths[p.parent]
            line, p.anchor_um, p.fit_from_um = _extrapolate_child(
                p.line_um, par.line_um, par.radius_um, p.radius_um)
            p.line_um = _resample(line, spacing_um)
        del rnd
    del edt_r

    # outer radii: each path's own part of the outer mask (outer radius = lumen radius
    # + the path's wall, estimated from unrestricted sections first)
    wall0 = _wall_estimate(outer, voxel, paths, step, origin, shape)
    for p in paths:
        p.outer_radius_um = p.radius_um + wall0
    # a child that, refined, stands out of its parent by less than a lumen radius is a
    # spur after all (its skeleton edge ran along the parent's wall): drop it
    parents = {p.parent for p in paths}
    keep = [i for i, p in enumerate(paths)
            if p.parent < 0 or i in parents
            or _length(p.line_um) - paths[p.parent].radius_um >= max(r0, p.radius_um)]
    if len(keep) < len(paths):
        remap = {old: new for new, old in enumerate(keep)}
        info["n_pruned"] += len(paths) - len(keep)
        paths = [paths[i] for i in keep]
        for p in paths:
            p.parent = remap[p.parent] if p.parent >= 0 else -1
        info["n_paths"] = len(paths)
    # the children start at their branch points
    bps = [(p.parent, p.anchor_um) for p in paths if p.parent >= 0]
    # split the paths at their branch points into branches
    return _assemble(paths, bps, part_m, part_o, voxel, step, spacing_um, box_um, info)


def _wall_estimate(outer, voxel, paths, step, origin, shape):
    """Median wall thickness from unrestricted outer sections of the root path."""
    p = paths[0]
    st = p.line_um
    hi = tuple(o + n for o, n in zip(origin, outer.shape, strict=True))
    fld = _Field(outer, voxel, origin, hi, shape, origin=origin)
    sec = _measure(fld, st, _tangents(st), half_um=3.0 * p.radius_um + 2 * step,
                   step_um=max(step, p.radius_um / 12), search_um=p.radius_um, smooth_um=0.0,
                   max_half_um=6 * p.radius_um)
    r = np.sqrt(sec.area / np.pi)
    r = r[np.isfinite(r)]
    return float(max(np.median(r) - p.radius_um, 0.0)) if r.size else p.radius_um


def _assemble(paths, bps, part_l, part_o, voxel, step, spacing_um, box_um, info):
    """Branches, nodes and per-station measurements of the tree."""
    lines_l = [p.line_um for p in paths]
    fl = part_l.fields(lines_l, [p.radius_um for p in paths], 0.25 * step)
    fo = part_o.fields(lines_l, [p.outer_radius_um for p in paths], 0.25 * step)
    nodes, node_types = [], []

    def node(xyz, kind):
        for k, (q, t) in enumerate(zip(nodes, node_types, strict=True)):
            if t == kind == "branch point" and np.linalg.norm(q - xyz) < 1e-6:
                return k
        nodes.append(np.asarray(xyz, float))
        node_types.append(kind)
        return len(nodes) - 1

    tol = max(float(np.max(voxel)), spacing_um,
              0.5 * min(p.radius_um for p in paths))
    branches = []  # (path index, polyline, start node, end node, parent branch)
    path_branches = {}
    for i, p in enumerate(paths):
        line = p.line_um
        cuts = []
        for par, a in bps:
            if par == i:
                s = arc_length(line)
                j = _project(a, line)[0]
                cuts.append((float(s[j]), a))
        cuts.sort(key=lambda c: c[0])
        s = arc_length(line)
        if p.parent >= 0:
            start = node(line[0], "branch point")
        else:
            start = node(line[0], end_type(line[0], box_um, tol))
        pieces = []
        prev_s, prev_node = 0.0, start
        for s_cut, a in cuts:
            if s_cut <= prev_s + spacing_um or s_cut >= s[-1] - spacing_um:
                continue
            nid = node(a, "branch point")
            pieces.append((prev_s, s_cut, prev_node, nid))
            prev_s, prev_node = s_cut, nid
        end = node(line[-1], end_type(line[-1], box_um, tol))
        pieces.append((prev_s, float(s[-1]), prev_node, end))
        ids = []
        for s0, s1, na, nb in pieces:
            inner = (s > s0 + 1e-9) & (s < s1 - 1e-9)
            pts = np.concatenate([[_at(line, s, s0)], line[inner], [_at(line, s, s1)]])
            if na < len(nodes) and node_types[na] == "branch point":
                pts[0] = nodes[na]
            if node_types[nb] == "branch point":
                pts[-1] = nodes[nb]
            ids.append(len(branches))
            branches.append([i, _resample(pts, spacing_um), na, nb, -1])
        path_branches[i] = ids
        for k in range(1, len(ids)):
            branches[ids[k]][4] = ids[k - 1]
    # a child path's first branch: its parent is the parent-path branch ending at its start
    for i, p in enumerate(paths):
        if p.parent < 0:
            continue
        first = path_branches[i][0]
        na = branches[first][2]
        cand = [b for b in path_branches[p.parent] if branches[b][3] == na]
        branches[first][4] = cand[0] if cand else path_branches[p.parent][0]

    pts_all, bid_all, near_all = [], [], []
    meas = {k: [] for k in ("n", "rl", "ro", "ca", "cb", "tan")}
    bp_xyz = [(nodes[k], k) for k in range(len(nodes)) if node_types[k] == "branch point"]
    bp_zone = {}
    for k in range(len(nodes)):
        if node_types[k] == "branch point":
            meeting = [paths[br[0]].outer_radius_um for br in branches if k in (br[2], br[3])]
            bp_zone[k] = max(meeting) if meeting else 0.0
    angles = []
    for b, (i, st, _na, _nb, _parent) in enumerate(branches):
        tg = _tangents(st)
        m_step = max(step, paths[i].radius_um / 16.0)
        smooth_c = 0.5 * float(np.max(voxel))
        diag = float(np.linalg.norm(box_um[1])) + 2 * step
        sec_l = _measure(fl[i][0], st, tg, half_um=1.4 * paths[i].radius_um + 2 * m_step,
                         step_um=m_step, search_um=paths[i].radius_um, smooth_um=smooth_c,
                         max_half_um=diag)
        sec_o = _measure(fo[i][0], st, tg, half_um=1.25 * paths[i].outer_radius_um + 2 * m_step,
                         step_um=m_step, search_um=paths[i].radius_um, smooth_um=smooth_c,
                         max_half_um=diag)
        near = np.zeros(len(st), bool)
        for q, k in bp_xyz:
            near |= np.linalg.norm(st - q, axis=1) <= bp_zone[k]
        # ... and wherever a perpendicular cut of this branch meets another's tube
        for j, other in enumerate(paths):
            if j != i and (other.parent == i or paths[i].parent == j):
                d_o = cKDTree(_dense(other.line_um, 0.5)).query(st, k=1)[0]
                near |= d_o < other.radius_um + paths[i].radius_um
        pts_all.append(st)
        bid_all.append(np.full(len(st), b))
        near_all.append(near)
        meas["n"].append(sec_l.n_samples)
        meas["rl"].append(np.sqrt(sec_l.area / np.pi))
        meas["ro"].append(np.sqrt(sec_o.area / np.pi))
        meas["ca"].append(sec_l.perimeter)
        meas["cb"].append(sec_o.perimeter)
        meas["tan"].append(tg)
        angles.append(float("nan"))
    # angle to the parent: the child's direction where it is fitted (beyond the
    # junction zone), the parent's at the branch point
    for b, (i, st, na, _nb, parent) in enumerate(branches):
        if parent < 0:
            continue
        pst = branches[parent][1]
        r_par = paths[branches[parent][0]].radius_um
        s_a = paths[i].fit_from_um if branches[b][0] != branches[parent][0] else 0.0
        fit = _fit_line(st, s_a, s_a + 3.0 * paths[i].radius_um)
        d_child = fit[1] if fit is not None else unit_vectors(st[-1] - st[0])[0]
        if branches[parent][3] == na:
            fit_p = _fit_line(pst[::-1], 0.0, 2.0 * r_par)
            d_par = -fit_p[1] if fit_p is not None else unit_vectors(pst[-1] - pst[0])[0]
        else:
            fit_p = _fit_line(pst, 0.0, 2.0 * r_par)
            d_par = fit_p[1] if fit_p is not None else unit_vectors(pst[-1] - pst[0])[0]
        angles[b] = float(np.degrees(np.arccos(np.clip(d_child @ d_par, -1.0, 1.0))))
    tree = AxisTree(
        nodes_um=np.array(nodes),
        node_types=node_types,
        start_node=np.array([br[2] for br in branches], int),
        end_node=np.array([br[3] for br in branches], int),
        parent_id=np.array([br[4] for br in branches], int),
        angle_to_parent_deg=np.array(angles, float),
    )
    axis = Axis(
        points_um=np.concatenate(pts_all),
        tangents=np.concatenate(meas["tan"]),
        n_points=np.concatenate(meas["n"]).astype(int),
        lumen_radius_um=np.concatenate(meas["rl"]),
        outer_radius_um=np.concatenate(meas["ro"]),
        apical_circumference_um=np.concatenate(meas["ca"]),
        basal_circumference_um=np.concatenate(meas["cb"]),
        method="refined",
        branch_id=np.concatenate(bid_all).astype(int),
        near_branch_point=np.concatenate(near_all),
        tree=tree,
    )
    return axis, info


def _at(line, s, s_q):
    """Point at arc length s_q on the polyline (line, its arc lengths s)."""
    return np.array([np.interp(s_q, s, line[:, k]) for k in range(3)])
