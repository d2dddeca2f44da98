"""The topology of the lumen: a pruned skeleton graph (the guide of the tree axis).

The lumen mask is resampled on a coarse isotropic grid (spacing ``h``, a fifth of the
lumen radius but at least the largest voxel size), extended beyond the stack's faces
by repeating the face slices (so that a tube cut by a face is skeletonised as one
that continues, and its skeleton runs to the face instead of forking short of it),
thinned with :func:`skimage.morphology.skeletonize` and cropped back. Skeleton voxels
with one neighbour or three and more (26-connectivity; touching junction voxels form
one junction) are the nodes, the chains of two-neighbour voxels between them the
edges. Terminal edges that protrude less than one lumen radius beyond the lumen at
their junction (``length - EDT(junction) < r``) are spurs of a rough surface, not
branches: they are removed, repeatedly, and nodes left with two edges are merged.
Cycles (a skeleton around a hole in the mask) are broken by dropping their shortest
edge, or, given a guide (the skeleton of the outer tube, which has no such hole), the
edge that strays farthest from the guide: a lobe of lumen beside a junction that joins
a daughter to its parent a second time makes a cycle whose wrong edge is often the
longer one. The result is a tree; an unbranched tube gives one edge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from .sections import _region

__all__ = ["SkeletonGraph", "skeleton_graph"]


@dataclass
class SkeletonGraph:
    """A tree of lumen centre-line guides.

    Attributes
    ----------
    nodes_um : (N, 3) ndarray of float
        Node positions (x, y, z) um.
    node_degree : (N,) ndarray of int
        Edges meeting at each node.
    edges : list of (int, int)
        Node ids of each edge's two ends.
    paths_um : list of (M, 3) ndarray
        The skeleton points of each edge, from its first node to its second, um.
    radius_um : float
        Median lumen radius along the skeleton (distance transform), um.
    spacing_um : float
        The coarse grid spacing ``h``, um.
    n_pruned : int
        Spurs removed.
    node_radius_um : (N,) ndarray of float
        Distance transform of the lumen at each node, um.
    n_cycles : int
        Edges dropped to break cycles.
    """

    nodes_um: np.ndarray
    node_degree: np.ndarray
    edges: list
    paths_um: list
    radius_um: float
    spacing_um: float
    n_pruned: int = 0
    node_radius_um: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_cycles: int = 0
    _raw: tuple | None = field(default=None, repr=False, compare=False)

    def guided(self, guide_um) -> SkeletonGraph:
        """The same skeleton with its cycles broken by a guide (see the module notes).

        Parameters
        ----------
        guide_um : (M, 3) ndarray of float
            Points of a guide line (x, y, z) um, closely spaced: each cycle loses the
            edge whose points lie farthest (on average) from them.

        Returns
        -------
        SkeletonGraph
            ``self`` when it had no cycle.
        """
        if self.n_cycles == 0 or self._raw is None or len(guide_um) == 0:
            return self
        from scipy.spatial import cKDTree

        tree = cKDTree(np.asarray(guide_um, float))

        def cost(path):
            return float(tree.query(path, k=1)[0].mean())

        nodes, node_r, edges, paths, radius_at, tip_reach = self._raw
        graph = _prune(nodes, node_r, edges, paths, self.radius_um, radius_at, cost,
                       tip_reach=tip_reach)
        return SkeletonGraph(*graph[:4], radius_um=self.radius_um, spacing_um=self.spacing_um,
                             n_pruned=graph[4], node_radius_um=graph[5], n_cycles=graph[6],
                             _raw=self._raw)

    def points_um(self, step_um: float) -> np.ndarray:
        """Every edge's points, at most ``step_um`` apart, (M, 3) um."""
        out = [np.zeros((0, 3))]
        for p in self.paths_um:
            if len(p) < 2:
                out.append(np.asarray(p, float).reshape(-1, 3))
                continue
            seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
            n = np.maximum(np.ceil(seg / step_um).astype(int), 1)
            t = np.concatenate([np.arange(k) / k for k in n])
            i = np.repeat(np.arange(len(seg)), n)
            out.append(p[i] + t[:, None] * (p[i + 1] - p[i]))
            out.append(p[-1:])
        return np.concatenate(out)

    @property
    def n_junctions(self) -> int:
        """Nodes where three or more edges meet."""
        return int(np.count_nonzero(self.node_degree >= 3))


_OFFSETS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                     if (a, b, c) != (0, 0, 0)])


def _coarse_mask(lumen, voxel, h, origin=None, shape=None):
    """Trilinear resampling of the mask on the grid j * h (um) of every axis.

    ``lumen`` may be a box of the stack: ``origin`` is the stack index (z, y, x) of its
    first voxel, ``shape`` the stack's shape. The grid is the stack's; only its points
    whose lower interpolation voxel lies in the box are sampled (the others sample
    False voxels when the box keeps a one-voxel False margin round the mask, or ends at
    the stack's face). Returns that part of the coarse mask, the grid index of its first
    point and the number of grid points of the stack, per axis.
    """
    voxel = np.asarray(voxel, float)
    box = np.array(lumen.shape)
    origin = np.zeros(3, int) if origin is None else np.asarray(origin, int)
    shape = box if shape is None else np.asarray(shape, int)
    extent = (shape - 1) * voxel
    n = np.floor(extent / h + 1e-9).astype(int) + 1
    f = lumen.astype(np.float32)
    first = np.zeros(3, int)
    # separable linear interpolation, one axis at a time (small temporaries)
    for ax in range(3):
        coords = np.arange(n[ax]) * h / voxel[ax]
        i0 = np.clip(np.floor(coords).astype(int), 0, shape[ax] - 1)
        i1 = np.clip(i0 + 1, 0, shape[ax] - 1)
        w = (coords - i0).astype(np.float32)
        sel = np.flatnonzero((i0 >= origin[ax]) & (i0 < origin[ax] + box[ax]))
        first[ax] = sel[0] if sel.size else 0
        i0 = i0[sel] - origin[ax]
        i1 = np.minimum(i1[sel] - origin[ax], box[ax] - 1)
        w = w[sel]
        wshape = [1, 1, 1]
        wshape[ax] = -1
        w = w.reshape(wshape)
        f = np.take(f, i0, axis=ax) * (1 - w) + np.take(f, i1, axis=ax) * w
    return f >= 0.5, first, n


def _pad_in_stack(mask, first, n, pad):
    """``mask`` (grid points ``first`` .. of a grid of ``n`` points per axis) padded by
    ``pad`` points: repeating its face where it reaches the grid's face (the tube goes on
    beyond the stack), False elsewhere (the rest of the grid there is False)."""
    out = mask
    for ax in range(3):
        for side, at_face in ((0, first[ax] == 0), (1, first[ax] + mask.shape[ax] == n[ax])):
            widths = [(0, 0)] * 3
            widths[ax] = (pad, 0) if side == 0 else (0, pad)
            out = np.pad(out, widths, mode="edge" if at_face and out.shape[ax] else "constant")
    return out


def _neighbour_graph(coords, shape):
    """Sparse 26-neighbour adjacency of the skeleton voxels ``coords`` (K, 3)."""
    index = np.full(shape, -1, np.int64)
    index[tuple(coords.T)] = np.arange(len(coords))
    rows, cols = [], []
    for off in _OFFSETS:
        q = coords + off
        ok = np.all((q >= 0) & (q < np.array(shape)), axis=1)
        j = np.full(len(coords), -1, np.int64)
        j[ok] = index[tuple(q[ok].T)]
        has = j >= 0
        rows.append(np.flatnonzero(has))
        cols.append(j[has])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    k = len(coords)
    return coo_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(k, k)).tocsr()


def _trace_edges(adj, is_node, node_of):
    """Edges between node clusters: (node a, node b, voxel chain) triples."""
    k = adj.shape[0]
    chain_vox = np.flatnonzero(~is_node)
    edges = []
    if len(chain_vox):
        sub = adj[chain_vox][:, chain_vox]
        n_c, lab = connected_components(sub, directed=False)
        for c in range(n_c):
            vox = chain_vox[lab == c]
            members = set(vox.tolist())
            ends_nodes = []
            for v in vox:
                for u in adj.indices[adj.indptr[v]:adj.indptr[v + 1]]:
                    if is_node[u]:
                        ends_nodes.append((int(node_of[u]), int(v)))
            # order the chain: start at a voxel next to a node (or a free end)
            if ends_nodes:
                start = ends_nodes[0][1]
            else:
                continue  # an isolated loop without nodes: not part of the tree
            order = [start]
            seen = {start}
            cur = start
            while True:
                nxt = [int(u) for u in adj.indices[adj.indptr[cur]:adj.indptr[cur + 1]]
                       if int(u) in members and int(u) not in seen]
                if not nxt:
                    break
                cur = nxt[0]
                order.append(cur)
                seen.add(cur)
            first, last = order[0], order[-1]
            na = [n for n, v in ends_nodes if v == first]
            nb = [n for n, v in ends_nodes if v == last and (len(order) > 1 or len(na) > 1)]
            a = na[0]
            b = nb[-1] if nb else a
            if len(order) == 1 and len(na) > 1:
                b = na[1]
            edges.append((a, b, order))
    # node clusters touching each other directly
    node_vox = np.flatnonzero(is_node)
    pairs = set()
    for v in node_vox:
        for u in adj.indices[adj.indptr[v]:adj.indptr[v + 1]]:
            if is_node[u] and node_of[u] != node_of[v]:
                pairs.add(tuple(sorted((int(node_of[u]), int(node_of[v])))))
    for a, b in sorted(pairs):
        edges.append((a, b, []))
    del k
    return edges


def _fill_across(mask):
    """``mask`` with the holes of its 2-D slices along each axis filled (a tube whose
    inside is missing from the mask, a hollow outer mask where the lumen was not found,
    is enclosed in the slices that cut across it), then its 3-D cavities, with the
    box's faces capped by their filled face slices (the part of a hollow tube near a
    face it leaves through obliquely is enclosed by the cap, not by any slice)."""
    out = mask.copy()
    for ax in range(3):
        st = np.zeros((3, 3, 3), bool)
        plane = [slice(None)] * 3
        plane[ax] = 1
        st[tuple(plane)] = ndimage.generate_binary_structure(2, 1)
        out |= ndimage.binary_fill_holes(mask, structure=st)
    return ndimage.binary_fill_holes(np.pad(out, 1, mode="edge"))[1:-1, 1:-1, 1:-1]


def skeleton_graph(lumen, voxel_size_um, *, radius_um=None, origin_px=None,
                   stack_shape=None, fill_holes=False, tip_reach=None) -> SkeletonGraph:
    """Pruned skeleton tree of the lumen (see the module notes).

    Parameters
    ----------
    lumen : (Z, Y, X) ndarray of bool
        One connected lumen: the stack's mask, or a box of it (``origin_px``).
    voxel_size_um : (3,) sequence of float
        (dz, dy, dx) um.
    radius_um : float, optional
        Lumen radius used to choose the grid and prune spurs; default estimated from
        the distance transform (three times its mean over the lumen, exact for a
        cylinder).
    origin_px : (3,) int, optional
        When ``lumen`` is a box of the stack: the stack index (z, y, x) of its first
        voxel (with ``stack_shape``, the stack's shape). The graph is the one of the
        whole stack's mask (the coarse grid is the stack's, and the tube continues
        beyond the stack's faces only). The box is cut down to the lumen's bounding box
        here anyway: only the lumen's neighbourhood is resampled and thinned.
    fill_holes : bool, optional
        Fill the holes of the coarse mask's 2-D slices along each axis first (for an
        outer mask, whose inside may lack a lumen the segmentation missed: its
        skeleton is then a centre line, not a medial surface of the wall).
    tip_reach : bool, optional
        Measure a terminal edge's protrusion beyond its junction to the mask's end
        (its length plus the mask's radius at its tip) instead of to the skeleton's
        end. Default: ``fill_holes``. The thinned outer tube of a bud that leaves its
        parent at a shallow angle (35-40 degrees, a daughter of 0.9 of the parent's
        radius) forks only where the two outer tubes part, far up the daughter, and
        its end stops about an outer radius short of the cap: the skeleton edge then
        protrudes less than an outer radius although the bud stands out of the
        parent by two. A bump of a rough surface ends at the surface (its tip radius
        is small) and is pruned either way.

    Returns
    -------
    SkeletonGraph

    Examples
    --------
    A T of two tubes of radius 5 um (voxels 1 um): one junction, three edges.

    >>> zz, yy, xx = np.mgrid[:24, :80, :80]
    >>> tube = ((zz - 12) ** 2 + (yy - 20) ** 2 < 25) | (
    ...     ((zz - 12) ** 2 + (xx - 40) ** 2 < 25) & (yy >= 20) & (yy <= 70))
    >>> g = skeleton_graph(tube, (1.0, 1.0, 1.0))
    >>> g.n_junctions, len(g.edges)
    (1, 3)
    """
    from skimage.morphology import skeletonize

    voxel = np.asarray(voxel_size_um, float)
    lumen = np.asarray(lumen, bool)
    origin = np.zeros(3, int) if origin_px is None else np.asarray(origin_px, int)
    shape = np.array(lumen.shape) if stack_shape is None else np.asarray(stack_shape, int)
    # work on the lumen's bounding box plus one False voxel (clipped to the stack): the
    # grid points outside it are False, so every result is the whole stack's
    if lumen.any():
        lo = np.array([int(np.flatnonzero(lumen.any(axis=tuple(a for a in range(3) if a != ax)))
                           [0]) for ax in range(3)])
        hi = np.array([int(np.flatnonzero(lumen.any(axis=tuple(a for a in range(3) if a != ax)))
                           [-1]) + 1 for ax in range(3)])
        lo = np.maximum(lo + origin - 1, 0)
        hi = np.minimum(hi + origin + 1, shape)
        lumen = _region(lumen, origin, lo, hi)
        origin = lo
    if radius_um is None:
        h0 = float(max(voxel.max(), 0.5 * voxel.min()))
        if not np.allclose(voxel, h0):
            m0, first0, n0 = _coarse_mask(lumen, voxel, h0, origin, shape)
        else:
            m0, first0, n0 = lumen, origin, shape
        if fill_holes:
            m0 = _fill_across(m0)
        edt0 = ndimage.distance_transform_edt(_pad_in_stack(m0, first0, n0, 1), sampling=h0)
        radius_um = 3.0 * float(edt0[1:-1, 1:-1, 1:-1][m0].mean()) if m0.any() else h0
    r = float(radius_um)
    h0 = float(max(voxel.max(), r / 5.0))
    # Lee's thinning occasionally erases a whole tube end on some discretisations (a
    # segment from a face to a junction vanishes): a skeleton must come within 2.5
    # radii of every lumen voxel, else the grid is rescaled and thinned again
    best = None
    for f in (1.0, 1.13, 0.89, 1.27):
        h = h0 * f
        mask, first, n = _coarse_mask(lumen, voxel, h, origin, shape)
        if fill_holes:
            mask = _fill_across(mask)
        pad = int(np.ceil(2.0 * r / h)) + 2
        big = _pad_in_stack(mask, first, n, pad)
        skel = skeletonize(big)[pad:-pad, pad:-pad, pad:-pad] & mask
        del big
        if not skel.any():
            continue
        gap = float(ndimage.distance_transform_edt(~skel, sampling=h)[mask].max())
        if best is None or gap < best[0]:
            best = (gap, h, mask, first, n, skel)
        if gap <= 2.5 * r:
            break
    if best is None:
        return SkeletonGraph(np.zeros((0, 3)), np.zeros(0, int), [], [], r, h0)
    _, h, mask, first, n, skel = best
    pad = int(np.ceil(2.0 * r / h)) + 2
    edt = ndimage.distance_transform_edt(_pad_in_stack(mask, first, n, pad),
                                         sampling=h)[pad:-pad, pad:-pad, pad:-pad]
    coords = np.argwhere(skel)
    if len(coords) == 0:
        return SkeletonGraph(np.zeros((0, 3)), np.zeros(0, int), [], [], r, h)
    # keep the largest skeleton component (the coarse grid can split thin necks)
    adj = _neighbour_graph(coords, skel.shape)
    n_c, lab = connected_components(adj, directed=False)
    if n_c > 1:
        keep = lab == np.argmax(np.bincount(lab))
        coords = coords[keep]
        adj = _neighbour_graph(coords, skel.shape)
    deg = np.asarray(adj.sum(axis=1)).ravel()
    is_node = deg != 2
    # junction clusters (touching voxels of degree >= 3) are one node; ends are nodes
    node_of = np.full(len(coords), -1)
    nvox = np.flatnonzero(is_node)
    sub = adj[nvox][:, nvox]
    jn = deg[nvox] >= 3
    # only junction voxels merge with each other
    sub = sub.multiply(coo_matrix(np.outer(jn, jn))).tocsr() if len(nvox) else sub
    n_nodes, nlab = connected_components(sub, directed=False) if len(nvox) else (0, [])
    node_of[nvox] = nlab
    xyz = (coords + first)[:, ::-1] * h  # (x, y, z) um
    if n_nodes == 0:
        # a closed skeleton loop without ends: take its two farthest voxels as nodes
        return SkeletonGraph(np.zeros((0, 3)), np.zeros(0, int), [], [], r, h)
    nodes = np.array([xyz[node_of == i].mean(axis=0) for i in range(n_nodes)])
    node_r = np.array([edt[tuple(coords[node_of == i].T)].max() for i in range(n_nodes)])
    raw = _trace_edges(adj, is_node, node_of)
    edges, paths = [], []
    for a, b, chain in raw:
        pts = np.concatenate([nodes[a][None], xyz[chain], nodes[b][None]])
        edges.append((a, b))
        paths.append(pts)
    radius_skel = float(np.median(edt[tuple(coords.T)])) + 0.5 * h
    top = np.array(edt.shape) - 1

    def radius_at(pts_um):
        idx = np.clip(np.rint(np.asarray(pts_um)[:, ::-1] / h).astype(int) - first, 0, top)
        return edt[tuple(idx.T)] + 0.5 * h

    tip_reach = bool(fill_holes if tip_reach is None else tip_reach)
    graph = _prune(nodes, node_r, edges, paths, radius_skel, radius_at, tip_reach=tip_reach)
    return SkeletonGraph(*graph[:4], radius_um=radius_skel, spacing_um=h, n_pruned=graph[4],
                         node_radius_um=graph[5], n_cycles=graph[6],
                         _raw=(nodes, node_r, edges, paths, radius_at, tip_reach))


def _length(p):
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _thin(path, base_r, r, radius_at):
    """True when the part of a terminal edge beyond its junction (``path`` from the
    junction, whose lumen radius is ``base_r``) is less than 0.45 of the lumen radius
    ``r`` wide: a crevice or a pocket of a noisy mask, not a branch (daughters of
    0.6-0.9 of their parent's radius are far wider)."""
    if radius_at is None or len(path) < 2:
        return False
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    beyond = path[s > base_r]
    return bool(len(beyond) and np.median(radius_at(beyond)) < 0.45 * r)


def _prune(nodes, node_r, edges, paths, r, radius_at=None, cost=None, tip_reach=False):
    """Remove spurs and cycles; merge two-edge nodes. Returns the compacted tree.

    Each cycle loses its edge of the highest ``cost(path)`` (default: the shortest
    edge, i.e. the cost is minus the length). With ``tip_reach`` a terminal edge's
    protrusion counts the mask's radius at its tip (see :func:`skeleton_graph`)."""
    edges = [tuple(e) for e in edges]
    paths = list(paths)
    n_pruned = 0
    n_cycles = 0
    if cost is None:
        def cost(path):
            return -_length(path)
    # self-loops and cycles
    keep = [i for i, (a, b) in enumerate(edges) if a != b]
    edges, paths = [edges[i] for i in keep], [paths[i] for i in keep]
    changed = True
    while changed:
        changed = False
        # break cycles: maximum spanning tree by length (keep long edges)
        n = len(nodes)
        if edges:
            costs = [cost(p) for p in paths]
            best = {}
            for i, (a, b) in enumerate(edges):
                key = (min(a, b), max(a, b))
                if key not in best or costs[i] < costs[best[key]]:
                    best[key] = i
            if len(best) < len(edges):
                keep = sorted(best.values())
                n_cycles += len(edges) - len(keep)
                edges, paths = [edges[i] for i in keep], [paths[i] for i in keep]
                costs = [costs[i] for i in keep]
                changed = True
            # minimum spanning tree of the costs (shifted positive: a sparse matrix
            # drops zero weights)
            w = np.asarray(costs, float)
            w = w - w.min() + 1.0
            a_, b_ = np.array(edges).T
            g = coo_matrix((w, (a_, b_)), shape=(n, n)).tocsr()
            mst = minimum_spanning_tree(g + g.T).tocoo()
            in_tree = {(min(i, j), max(i, j)) for i, j in zip(mst.row, mst.col, strict=True)}
            keep = [i for i, (a, b) in enumerate(edges) if (min(a, b), max(a, b)) in in_tree]
            if len(keep) < len(edges):
                n_cycles += len(edges) - len(keep)
                edges, paths = [edges[i] for i in keep], [paths[i] for i in keep]
                changed = True
        deg = np.bincount(np.array(edges).ravel(), minlength=len(nodes)) if edges else \
            np.zeros(len(nodes), int)
        # spurs: terminal edges at a junction protruding less than r beyond the lumen
        spurs = []
        for i, (a, b) in enumerate(edges):
            for tip, base in ((a, b), (b, a)):
                if deg[tip] == 1 and deg[base] >= 3:
                    protrusion = _length(paths[i]) - node_r[base]
                    from_base = paths[i] if edges[i][0] == base else paths[i][::-1]
                    if tip_reach and radius_at is not None:
                        protrusion += float(radius_at(from_base[-1:])[0])
                    if protrusion < r or _thin(from_base, node_r[base], r, radius_at):
                        spurs.append((protrusion, i))
        if spurs:
            # the shortest spur first: removing it can turn a junction into a chain
            _, i = min(spurs)
            del edges[i], paths[i]
            n_pruned += 1
            changed = True
            continue
        # merge nodes of degree 2
        for v in np.flatnonzero(deg == 2):
            inc = [i for i, e in enumerate(edges) if v in e]
            if len(inc) != 2:
                continue
            i, j = inc
            pi = paths[i] if edges[i][1] == v else paths[i][::-1]
            ai = edges[i][0] if edges[i][1] == v else edges[i][1]
            pj = paths[j] if edges[j][0] == v else paths[j][::-1]
            bj = edges[j][1] if edges[j][0] == v else edges[j][0]
            merged = np.concatenate([pi, pj[1:]])
            for k in sorted((i, j), reverse=True):
                del edges[k], paths[k]
            edges.append((ai, bj))
            paths.append(merged)
            changed = True
            break
    # compact: only nodes still used
    used = sorted({v for e in edges for v in e})
    remap = {v: k for k, v in enumerate(used)}
    edges = [(remap[a], remap[b]) for a, b in edges]
    nodes_c = nodes[used] if used else np.zeros((0, 3))
    deg = np.bincount(np.array(edges).ravel(), minlength=len(used)) if edges else \
        np.zeros(len(used), int)
    return (nodes_c, deg, edges, paths, n_pruned, node_r[used] if used else np.zeros(0),
            n_cycles)
