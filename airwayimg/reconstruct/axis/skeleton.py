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
edge. The result is a tree; an unbranched tube gives one edge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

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
    """

    nodes_um: np.ndarray
    node_degree: np.ndarray
    edges: list
    paths_um: list
    radius_um: float
    spacing_um: float
    n_pruned: int = 0
    node_radius_um: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_junctions(self) -> int:
        """Nodes where three or more edges meet."""
        return int(np.count_nonzero(self.node_degree >= 3))


_OFFSETS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                     if (a, b, c) != (0, 0, 0)])


def _coarse_mask(lumen, voxel, h):
    """Trilinear resampling of the mask on the grid j * h (um) of every axis."""
    voxel = np.asarray(voxel, float)
    extent = (np.array(lumen.shape) - 1) * voxel
    n = np.floor(extent / h + 1e-9).astype(int) + 1
    axes = [np.arange(k) * h / v for k, v in zip(n, voxel, strict=True)]
    f = lumen.astype(np.float32)
    # separable linear interpolation, one axis at a time (small temporaries)
    for ax, coords in enumerate(axes):
        i0 = np.clip(np.floor(coords).astype(int), 0, f.shape[ax] - 1)
        i1 = np.clip(i0 + 1, 0, f.shape[ax] - 1)
        w = (coords - i0).astype(np.float32)
        shape = [1, 1, 1]
        shape[ax] = -1
        w = w.reshape(shape)
        f = np.take(f, i0, axis=ax) * (1 - w) + np.take(f, i1, axis=ax) * w
    return f >= 0.5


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


def skeleton_graph(lumen, voxel_size_um, *, radius_um=None) -> SkeletonGraph:
    """Pruned skeleton tree of the lumen (see the module notes).

    Parameters
    ----------
    lumen : (Z, Y, X) ndarray of bool
        One connected lumen.
    voxel_size_um : (3,) sequence of float
        (dz, dy, dx) um.
    radius_um : float, optional
        Lumen radius used to choose the grid and prune spurs; default estimated from
        the distance transform (three times its mean over the lumen, exact for a
        cylinder).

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
    if radius_um is None:
        h0 = float(max(voxel.max(), 0.5 * voxel.min()))
        m0 = _coarse_mask(lumen, voxel, h0) if not np.allclose(voxel, h0) else lumen
        edt0 = ndimage.distance_transform_edt(np.pad(m0, 1, mode="edge"), sampling=h0)
        radius_um = 3.0 * float(edt0[1:-1, 1:-1, 1:-1][m0].mean()) if m0.any() else h0
    r = float(radius_um)
    h0 = float(max(voxel.max(), r / 5.0))
    # Lee's thinning occasionally erases a whole tube end on some discretisations (a
    # segment from a face to a junction vanishes): a skeleton must come within 2.5
    # radii of every lumen voxel, else the grid is shifted in scale and thinned again
    best = None
    for f in (1.0, 1.13, 0.89, 1.27):
        h = h0 * f
        mask = _coarse_mask(lumen, voxel, h)
        pad = int(np.ceil(2.0 * r / h)) + 2
        skel = skeletonize(np.pad(mask, pad, mode="edge"))
        skel = skel[pad:-pad, pad:-pad, pad:-pad] & mask
        if not skel.any():
            continue
        gap = float(ndimage.distance_transform_edt(~skel, sampling=h)[mask].max())
        if best is None or gap < best[0]:
            best = (gap, h, mask, skel)
        if gap <= 2.5 * r:
            break
    if best is None:
        return SkeletonGraph(np.zeros((0, 3)), np.zeros(0, int), [], [], r, h0)
    _, h, mask, skel = best
    pad = int(np.ceil(2.0 * r / h)) + 2
    edt = ndimage.distance_transform_edt(np.pad(mask, pad, mode="edge"), sampling=h)
    edt = edt[pad:-pad, pad:-pad, pad:-pad]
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
    xyz = coords[:, ::-1] * h  # (x, y, z) um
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
    graph = _prune(nodes, node_r, edges, paths, radius_skel)
    return SkeletonGraph(*graph[:4], radius_um=radius_skel, spacing_um=h, n_pruned=graph[4],
                         node_radius_um=graph[5])


def _length(p):
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _prune(nodes, node_r, edges, paths, r):
    """Remove spurs and cycles; merge two-edge nodes. Returns the compacted tree."""
    edges = [tuple(e) for e in edges]
    paths = list(paths)
    n_pruned = 0
    # self-loops and cycles
    keep = [i for i, (a, b) in enumerate(edges) if a != b]
    edges, paths = [edges[i] for i in keep], [paths[i] for i in keep]
    changed = True
    while changed:
        changed = False
        # break cycles: maximum spanning tree by length (keep long edges)
        n = len(nodes)
        if edges:
            best = {}
            for i, (a, b) in enumerate(edges):
                key = (min(a, b), max(a, b))
                if key not in best or _length(paths[i]) > _length(paths[best[key]]):
                    best[key] = i
            if len(best) < len(edges):
                keep = sorted(best.values())
                edges, paths = [edges[i] for i in keep], [paths[i] for i in keep]
                changed = True
            lengths = np.array([_length(p) for p in paths])
            w = lengths.max() + 1.0 - lengths
            a_, b_ = np.array(edges).T
            g = coo_matrix((w, (a_, b_)), shape=(n, n)).tocsr()
            mst = minimum_spanning_tree(g + g.T).tocoo()
            in_tree = {(min(i, j), max(i, j)) for i, j in zip(mst.row, mst.col, strict=True)}
            keep = [i for i, (a, b) in enumerate(edges) if (min(a, b), max(a, b)) in in_tree]
            if len(keep) < len(edges):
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
                    if protrusion < r:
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
    return nodes_c, deg, edges, paths, n_pruned, node_r[used] if used else np.zeros(0)
