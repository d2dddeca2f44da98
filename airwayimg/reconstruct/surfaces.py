"""Stage 6: apical and basal surfaces from the stacked slice masks, mesh export, volumes.

The apical surface is the boundary of the lumen, the basal surface the boundary of
the outer region (tissue | lumen). Both are built the same way by
:func:`surface_from_masks`:

1. Each slice's mask is blurred in-plane into the indicator field of
   :func:`.contours.indicator_field`; its 0.5 level set is the slice contour that
   :func:`.contours.find_loops` returns (marching squares, sub-pixel).
2. Each slice's field is turned into an (approximate) signed distance to that
   contour, in um, positive inside: on the pixels next to the contour it is the
   field itself, ``(f - 0.5) * c`` with one constant ``c`` (so the zero crossings on
   the in-plane pixel edges are exactly the 0.5 crossings of ``f``); farther away it
   is the Euclidean distance to the contour, clipped to ``±cap``, ``cap = max(2 dz,
   2 px)``. A slice with no foreground is ``-cap`` everywhere (so a region ending
   between slices closes like one that meets a far-away contour). This is shape-based
   interpolation
   (Raya & Udupa 1990; Herman, Zheng & Bucholtz 1992): linear interpolation of the
   distances in z moves a contour straight from one slice to the next, where linear
   interpolation of the 0/1-like field would put a step half-way between slices.
3. Marching cubes (Lewiner; ``skimage.measure.marching_cubes``) at level 0 on that
   volume. Every z-plane section of the surface through a slice centre is that
   slice's contour (the in-plane vertices are recomputed in float64 from the field,
   exactly as marching squares does); a loop that splits in two between slices is
   handled by the volume topology; where the region is cut by the box of pixel
   centres the surface stays open (no padding, no caps); a region that ends between
   slices (a closed bud tip) closes between them.

Accuracy (``benchmarks/bench_surfaces.py``): on a straight cylinder of radius 15 um
along x sampled at 2 um in z and 0.8 um in x, y the area is within ~0.3 % of
``2 pi r L`` on average (plain marching cubes at 0.5 of the stacked fields: ~2.6 %);
at isotropic 0.8 um voxels both are ~3 % high, because the slice contours of a
pixelated mask themselves step by whole pixels. Synthetic tubes of
:mod:`airwayimg.synthetic` (60 x 512 x 512, 2 x 0.8 x 0.8 um): apical area within 0.5 %
of the analytic value.

Volumes (:func:`lumen_volume_um3`) do not use the mesh: they are Cavalieri
estimates from per-slice areas, see there.

References
----------
Supplementary file S1, section 1: "By stacking the 2D contour lines ... we were
able to obtain the 3D airway shape". Lewiner et al., J. Graphics Tools 8(2), 2003,
doi:10.1080/10867651.2003.10487582. Raya & Udupa, IEEE TMI 9(1), 1990,
doi:10.1109/42.52980. Herman, Zheng & Bucholtz, IEEE CG&A 12(3), 1992,
doi:10.1109/38.135915.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .._validate import (
    as_mask,
    check_choice,
    check_ndim,
    check_nonempty,
    check_positive,
    check_spacing,
    renamed_keyword,
)
from ..errors import ParameterError

__all__ = [
    "MESH_SURFACE_IDS",
    "SurfaceParams",
    "TriSurface",
    "build_mesh",
    "lumen_volume_um3",
    "slice_areas_um2",
    "surface_from_masks",
    "to_pyvista",
    "wall_volume_um3",
]

#: Values of the ``surface`` cell data in exported meshes.
MESH_SURFACE_IDS = {"axis": 0, "apical": 1, "basal": 2}

#: Formats that hold mixed cells and cell data (both surfaces, ids, the axis).
_RICH_FORMATS = (".vtu", ".vtk", ".xdmf")
#: Formats that hold triangles only.
_PLAIN_FORMATS = (".stl", ".ply", ".obj", ".off")


# ----------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class SurfaceParams:
    """Parameters of :func:`surface_from_masks` (field names = its keywords).

    Attributes
    ----------
    sigma_px : float
        In-plane Gaussian sigma of the indicator field, pixels (>= 0). Use the same
        value as the contour stage so the surfaces pass through its contours.
    step_size : int
        Marching-cubes step in voxels (>= 1). 1 (default) keeps every slice; larger
        values are coarser and faster, and the sections then match the contours of
        every ``step_size``-th slice only approximately.
    """

    sigma_px: float = 1.0
    step_size: int = 1

    def __post_init__(self):
        _check_params("SurfaceParams", self.sigma_px, self.step_size)


def _check_params(func, sigma_px, step_size):
    check_positive(func, "sigma_px", sigma_px, allow_zero=True)
    if isinstance(step_size, bool) or not isinstance(step_size, (int, np.integer)) or step_size < 1:
        raise ParameterError(f"{func}: step_size must be an integer >= 1, got {step_size!r}")


# ----------------------------------------------------------------------------- the surface
@dataclass(frozen=True, eq=False)
class TriSurface:
    """A triangle surface in um.

    Attributes
    ----------
    vertices_um : (V, 3) ndarray of float64
        Vertex positions (x, y, z) in um (x = col * dx, y = row * dy, z = slice * dz).
    faces : (F, 3) ndarray of int64
        Vertex indices of each triangle, counter-clockwise seen from outside (the
        right-hand normal points out of the masked region).
    normals : (V, 3) ndarray of float64
        Outward unit vertex normals (area-weighted mean of the adjacent face normals),
        computed on first use when not given (the third argument).

    Notes
    -----
    The surface may be open where the region leaves the box of pixel centres. An
    empty surface (no vertices) is valid: the region's boundary does not cross the box.
    """

    vertices_um: np.ndarray
    faces: np.ndarray
    given_normals: np.ndarray | None = None

    @cached_property
    def normals(self) -> np.ndarray:
        if self.given_normals is not None:
            return self.given_normals
        return _vertex_normals(self.vertices_um, self.faces)

    @classmethod
    def empty(cls) -> TriSurface:
        """A surface with no vertex and no face."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))

    @property
    def n_vertices(self) -> int:
        return len(self.vertices_um)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) outward unit normal of each face."""
        cr = self._cross
        n = np.linalg.norm(cr, axis=1, keepdims=True)
        return np.divide(cr, n, out=np.zeros_like(cr), where=n > 0)

    @cached_property
    def face_areas_um2(self) -> np.ndarray:
        """(F,) area of each face, um^2."""
        return 0.5 * np.linalg.norm(self._cross, axis=1)

    @cached_property
    def area_um2(self) -> float:
        """Total area, um^2."""
        return float(self.face_areas_um2.sum())

    @cached_property
    def enclosed_volume_um3(self) -> float:
        """Signed volume by the divergence theorem, ``sum (c . n) a / 3``, um^3.

        Equals the enclosed volume (> 0, since the normals point outward) for a closed
        surface; for an open one it depends on the origin.
        """
        v = self.vertices_um[self.faces]
        return float(np.einsum("ij,ij->", v[:, 0], np.cross(v[:, 1], v[:, 2])) / 6.0)

    @cached_property
    def edge_face_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique undirected edges ``(E, 2)`` (sorted pairs) and the number of faces using each."""
        f = self.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        e.sort(axis=1)
        edges, counts = np.unique(e, axis=0, return_counts=True)
        return edges, counts

    @property
    def boundary_edges(self) -> np.ndarray:
        """(B, 2) edges used by exactly one face (where the surface is open)."""
        edges, counts = self.edge_face_counts
        return edges[counts == 1]

    @property
    def is_manifold(self) -> bool:
        """True when no edge is shared by more than two faces."""
        return bool(np.all(self.edge_face_counts[1] <= 2))

    @property
    def is_closed(self) -> bool:
        """True when every edge is shared by exactly two faces."""
        return bool(self.n_faces > 0 and np.all(self.edge_face_counts[1] == 2))

    @cached_property
    def _cross(self) -> np.ndarray:
        v = self.vertices_um[self.faces]
        return np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])


# ----------------------------------------------------------------------------- building it
def _indicator(mask, sigma_px):
    from .contours import indicator_field

    return indicator_field(mask, sigma_px=sigma_px)


def _crop_box(mask, margin_yx=2):
    """Slices of the bounding box of ``mask`` plus one slice in z and ``margin_yx`` pixels."""
    box = []
    for ax, m in zip(range(3), (1, margin_yx, margin_yx), strict=True):
        other = tuple(a for a in range(3) if a != ax)
        idx = np.flatnonzero(mask.any(axis=other))
        lo = max(int(idx[0]) - m, 0)
        hi = min(int(idx[-1]) + m + 1, mask.shape[ax])
        # marching cubes needs >= 2 samples per axis
        if hi - lo < 2:
            lo, hi = (lo, lo + 2) if lo + 2 <= mask.shape[ax] else (hi - 2, hi)
        box.append(slice(lo, hi))
    return tuple(box)


def _distance_to(zeros: np.ndarray, dy: float, dx: float) -> np.ndarray:
    """In-plane Euclidean distance (um, float32) of every pixel to the nearest True pixel.

    SciPy's exact transform, not OpenCV's: ``cv2.distanceTransform`` rounds differently
    with the number of threads its pool gives the call, so the same mask gave surfaces
    differing by ~1e-7 um from run to run.
    """
    from scipy import ndimage as ndi

    return ndi.distance_transform_edt(~zeros, sampling=(dy, dx)).astype(np.float32)


def _distance_field(field: np.ndarray, voxel_size_um, sigma_px: float,
                    cap_um: float | None = None) -> np.ndarray:
    """Signed in-plane distance (um, > 0 inside) to each slice's 0.5 contour of ``field``.

    On the *contour pixels* (those with an in-plane 4-neighbour on the other side of
    the level) it is ``(field - 0.5) * c``, ``c = max(sqrt(2 pi) sigma, 1)`` pixels (the
    inverse slope of the blurred edge), so its zero crossings on the pixel edges are
    exactly those of ``field - 0.5``. Elsewhere it is the distance to the nearest
    pixel across the level minus half a pixel (the contour lies about half-way),
    clipped to ``cap = max(2 dz, 2 px)`` (or ``cap_um``). Slices with no pixel above
    the level are ``-cap``, slices with no pixel below it ``+cap``.
    """
    dz, dy, dx = voxel_size_um
    px = float(np.sqrt(dy * dx))
    cap = np.float32(max(2.0 * dz, 2.0 * px) if cap_um is None else cap_um)
    h = field - np.float32(0.5)
    pos = h >= 0  # marching squares / cubes count the level itself as inside
    near = np.zeros_like(pos)
    for ax in (1, 2):
        d = np.diff(pos, axis=ax)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax] = slice(0, -1)
        hi[ax] = slice(1, None)
        near[tuple(lo)] |= d
        near[tuple(hi)] |= d
    g = np.empty(field.shape, np.float32)
    half = np.float32(0.5 * px)
    m_y = int(np.ceil(cap / dy)) + 2
    m_x = int(np.ceil(cap / dx)) + 2

    def one_slice(k):
        pk = pos[k]
        if not near[k].any():  # no contour: all outside or all inside
            g[k] = cap if pk[0, 0] else -cap
            return
        # Only a window around the inside pixels needs distances: farther out every
        # value is -cap. The window keeps >= 1 outside pixel beyond the inside ones (or
        # reaches the image border), so its distances equal the whole slice's.
        rows = np.flatnonzero(pk.any(axis=1))
        cols = np.flatnonzero(pk.any(axis=0))
        r0, r1 = max(rows[0] - m_y, 0), min(rows[-1] + m_y + 1, pk.shape[0])
        c0, c1 = max(cols[0] - m_x, 0), min(cols[-1] + m_x + 1, pk.shape[1])
        w = pk[r0:r1, c0:c1]
        d_in = _distance_to(~w, dy, dx)  # inside pixels: to the nearest outside pixel
        d_out = _distance_to(w, dy, dx)  # outside pixels: to the nearest inside pixel
        d = np.where(w, d_in, d_out)
        d -= half
        np.minimum(d, cap, out=d)
        g[k] = -cap
        g[k, r0:r1, c0:c1] = np.where(w, d, -d)

    n_workers = min(4, os.cpu_count() or 1, field.shape[0])
    if n_workers > 1 and field[0].size >= 65536:  # the transforms release the GIL
        with ThreadPoolExecutor(n_workers) as pool:
            list(pool.map(one_slice, range(field.shape[0])))
    else:
        for k in range(field.shape[0]):
            one_slice(k)
    c = np.float32(max(np.sqrt(2.0 * np.pi) * sigma_px, 1.0) * px)
    g[near] = h[near] * c
    return g


def _snap_in_plane(verts_px: np.ndarray, field: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Recompute, in float64, the vertex positions along their voxel edges.

    Marching cubes returns float32 positions; the vertices on in-plane pixel edges are
    recomputed as marching squares does, ``t = (0.5 - f0) / (f1 - f0)`` on ``field``,
    and those on z edges as ``t = -g0 / (g1 - g0)``. A vertex whose position rounded
    to a grid point is left there.
    """
    v = verts_px.astype(np.float64)
    base = np.floor(v)
    frac = v - base
    isfrac = frac > 0
    one = isfrac.sum(axis=1) == 1
    shape = np.array(field.shape)
    for ax in range(3):
        sel = one & isfrac[:, ax]
        if not np.any(sel):
            continue
        i0 = base[sel].astype(np.intp)
        i1 = i0.copy()
        i1[:, ax] += 1
        ok = i1[:, ax] < shape[ax]
        rows = np.flatnonzero(sel)[ok]
        i0, i1 = i0[ok], i1[ok]
        if ax == 0:
            a = g[tuple(i0.T)].astype(np.float64)
            b = g[tuple(i1.T)].astype(np.float64)
            lvl = 0.0
        else:
            a = field[tuple(i0.T)].astype(np.float64)
            b = field[tuple(i1.T)].astype(np.float64)
            lvl = 0.5
        den = b - a
        good = den != 0
        t = np.where(good, (lvl - a) / np.where(good, den, 1.0), frac[rows, ax])
        good &= (t >= 0) & (t <= 1)
        v[rows[good], ax] = i0[good, ax] + t[good]
    return v


def _vertex_normals(vertices, faces) -> np.ndarray:
    tri = vertices[faces]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |cr| = 2 * area
    nv = len(vertices)
    idx = faces.ravel()
    n = np.column_stack(
        [np.bincount(idx, weights=np.repeat(cr[:, j], 3), minlength=nv) for j in range(3)]
    )
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


@renamed_keyword("spacing_um", "voxel_size_um")
def surface_from_masks(
    mask, *, voxel_size_um, sigma_px: float = 1.0, step_size: int = 1, origin_px=None
) -> TriSurface:
    """Triangulated boundary of a stack of slice masks, through the slice contours.

    Parameters
    ----------
    mask : (Z, Y, X) ndarray of bool
        Per-slice masks of the region (the lumen for the apical surface, tissue | lumen
        for the basal surface); numeric arrays count as ``mask != 0``. Not modified.
    voxel_size_um : tuple of 3 float
        Voxel size ``(dz, dy, dx)`` in um.
    sigma_px : float, optional
        In-plane Gaussian sigma of the indicator field, pixels (>= 0); the same as the
        contour stage's, so every slice section is that slice's contour.
    step_size : int, optional
        Marching-cubes step in voxels (>= 1); see :class:`SurfaceParams`.
    origin_px : (3,) int, optional
        When ``mask`` is a box of the stack: the stack index (z, y, x) of its first voxel,
        so the vertices are in the stack's coordinates (the same numbers as from the
        whole stack's mask, when the box holds every True voxel). Default (0, 0, 0).

    Returns
    -------
    TriSurface
        Vertices (x, y, z) in um, faces oriented outward, outward unit vertex normals.
        Open where the region leaves the box of pixel centres; empty when no slice's
        field reaches 0.5 at a boundary (e.g. the mask fills the whole box).

    Raises
    ------
    ParameterError
        ``mask`` not 3-D, smaller than 2 along an axis, not numeric or all False;
        ``voxel_size_um`` not 3 positive numbers;
        ``sigma_px`` < 0; ``step_size`` not an integer >= 1.

    Notes
    -----
    See the module docstring for the method. The stack is cropped to the bounding box
    of the mask (plus one slice and two pixels) before the work, which changes no
    value. The z-sections through slice centres coincide with
    ``skimage.measure.find_contours(indicator_field(mask[k]), 0.5)`` to float64
    rounding (with ``step_size=1``).

    Examples
    --------
    >>> m = np.zeros((5, 12, 12), bool); m[1:4, 3:9, 3:9] = True
    >>> s = surface_from_masks(m, voxel_size_um=(1.0, 1.0, 1.0), sigma_px=0)
    >>> s.is_closed, s.enclosed_volume_um3 > 0
    (True, True)
    """
    func = "surface_from_masks"
    arr = as_mask(func, "mask", mask, 3)
    if min(arr.shape) < 2:
        raise ParameterError(
            f"{func}: mask must have at least 2 slices, rows and columns, got shape {arr.shape}"
        )
    check_nonempty(func, "mask", arr)
    sp = check_spacing(func, "voxel_size_um", voxel_size_um)
    _check_params(func, sigma_px, step_size)
    from skimage.measure import marching_cubes

    box = _crop_box(arr)
    origin = np.zeros(3, np.int64) if origin_px is None else np.asarray(origin_px, np.int64)
    if origin.shape != (3,) or np.any(origin < 0):
        raise ParameterError(f"{func}: origin_px must be 3 integers >= 0, got {origin_px!r}")
    offset = np.array([b.start for b in box], np.int64) + origin
    offset = offset.astype(np.float64)
    sub = arr[box]
    field = _indicator(sub, float(sigma_px))
    g = _distance_field(field, sp, float(sigma_px))
    if not (g.min() < 0 <= g.max()):  # the boundary does not cross the box
        return TriSurface.empty()
    try:
        verts, faces, _, _ = marching_cubes(
            g, 0.0, spacing=(1.0, 1.0, 1.0), step_size=int(step_size), allow_degenerate=False
        )
    except (ValueError, RuntimeError):  # no crossing of the level
        return TriSurface.empty()
    if len(faces) == 0:
        return TriSurface.empty()
    verts = _snap_in_plane(verts, field, g) if step_size == 1 else verts.astype(np.float64)
    verts_px = verts + offset
    vertices = np.column_stack(
        [verts_px[:, 2] * sp[2], verts_px[:, 1] * sp[1], verts_px[:, 0] * sp[0]]
    )
    # skimage's 'descent' winding, seen in (z, y, x), points into the region (higher
    # values); swapping to (x, y, z) mirrors it, so the faces are outward as they are.
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    return TriSurface(vertices, faces)  # normals computed when first used (a mesh export)


# ----------------------------------------------------------------------------- volumes
@renamed_keyword("spacing_um", "voxel_size_um")
def slice_areas_um2(fields, *, voxel_size_um) -> np.ndarray:
    """Per-slice area of the region, um^2, inside the box of pixel centres.

    Parameters
    ----------
    fields : (Z, Y, X) ndarray of bool or float
        Slice masks (0/1) or indicator fields (values in [0, 1]).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.

    Returns
    -------
    (Z,) ndarray of float64
        ``dy dx`` times the sum of the field over the slice with trapezoid weights
        (1/2 on the first and last row and column, 1/4 at the corners), i.e. the area
        inside ``[0, (Y-1) dy] x [0, (X-1) dx]``. The Gaussian blur conserves mass, so
        a field and its mask give the same area away from the image border, and both
        estimate the area enclosed by the 0.5 contour.

    Raises
    ------
    ParameterError
        Not 3-D or empty; ``voxel_size_um`` not 3 positive numbers.
    """
    func = "slice_areas_um2"
    arr = check_ndim(func, "fields", fields, 3)
    _dz, dy, dx = check_spacing(func, "voxel_size_um", voxel_size_um)
    wy = _trapezoid_weights(arr.shape[1])
    wx = _trapezoid_weights(arr.shape[2])
    a = np.einsum("zyx,y,x->z", arr.astype(np.float64, copy=False), wy, wx)
    return a * (dy * dx)


def _trapezoid_weights(n: int) -> np.ndarray:
    w = np.ones(n)
    if n > 1:
        w[0] = w[-1] = 0.5
    return w


@renamed_keyword("spacing_um", "voxel_size_um")
def lumen_volume_um3(lumen_fields_or_areas, *, voxel_size_um) -> float:
    """Cavalieri (trapezoid) volume of a region from its per-slice areas, um^3.

    Parameters
    ----------
    lumen_fields_or_areas : (Z, Y, X) ndarray of bool or float, or (Z,) array of float
        Slice masks or indicator fields (their areas are :func:`slice_areas_um2`), or
        the per-slice areas in um^2 directly (e.g. polygon areas of the apical loops).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um (only dz is used for areas).

    Returns
    -------
    float
        ``dz * (A_0 / 2 + A_1 + ... + A_{Z-2} + A_{Z-1} / 2)``: the trapezoid rule in z
        over ``[0, (Z-1) dz]``, the box of slice centres (a region cut by the first or
        last slice is counted up to that slice; a region closed inside the stack gets
        ``dz * sum(A)``). With areas inside the box of pixel centres this is the
        volume inside the box spanned by all pixel centres. For the outer (basal)
        region pass ``tissue | lumen``; the wall volume is their difference
        (:func:`wall_volume_um3`). One slice gives 0.

    Raises
    ------
    ParameterError
        Not 1-D or 3-D, empty, negative or non-finite areas; bad ``voxel_size_um``.

    Examples
    --------
    >>> lumen_volume_um3(np.array([0.0, 10.0, 10.0, 0.0]), voxel_size_um=(2, 1, 1))
    40.0
    """
    func = "lumen_volume_um3"
    sp = check_spacing(func, "voxel_size_um", voxel_size_um)
    arr = check_ndim(func, "lumen_fields_or_areas", lumen_fields_or_areas, (1, 3))
    if arr.ndim == 3:
        areas = slice_areas_um2(arr, voxel_size_um=sp)
    else:
        areas = arr.astype(np.float64)
        if not np.all(np.isfinite(areas)) or np.any(areas < 0):
            raise ParameterError(f"{func}: areas must be finite and >= 0, got {areas!r}")
    w = _trapezoid_weights(len(areas))
    if len(areas) == 1:
        w = np.zeros(1)
    return float(np.dot(w, areas) * sp[0])


@renamed_keyword("spacing_um", "voxel_size_um")
def wall_volume_um3(lumen, outer, *, voxel_size_um) -> float:
    """Volume of the wall, ``V(outer) - V(lumen)``, um^3 (see :func:`lumen_volume_um3`).

    Parameters
    ----------
    lumen, outer : (Z, Y, X) ndarray of bool or float, or (Z,) array of float
        The lumen and the outer region (tissue | lumen), masks, fields or areas.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        As :func:`lumen_volume_um3`.
    """
    return lumen_volume_um3(outer, voxel_size_um=voxel_size_um) - lumen_volume_um3(
        lumen, voxel_size_um=voxel_size_um
    )


# ----------------------------------------------------------------------------- export
def build_mesh(apical: TriSurface, basal: TriSurface, *, axis_points_um=None, fmt: str = ".vtu",
               axis_branch_id=None):
    """Both surfaces (and the central axis) as one ``meshio.Mesh`` for the format ``fmt``.

    Parameters
    ----------
    apical, basal : TriSurface
        The lumen and the outer surface (either may be empty).
    axis_points_um : (K, 3) array of float, optional
        Central axis polyline (x, y, z) in um; stored as K - 1 ``line`` cells.
    fmt : {'.vtu', '.vtk', '.xdmf', '.stl', '.ply', '.obj', '.off'}
        Target file extension (with or without the dot, any case).
    axis_branch_id : (K,) array of int, optional
        The branch of each axis point (a tree's stations run branch by branch): lines
        join consecutive points of one branch only, and carry cell data
        ``branch_id`` (-1 on the triangles). Default: one branch, 0.

    Returns
    -------
    mesh : meshio.Mesh
        For .vtu/.vtk/.xdmf: points = apical vertices, basal vertices, axis points;
        cells = apical triangles, basal triangles, axis lines; cell data ``surface``
        (1 apical, 2 basal, 0 axis, see :data:`MESH_SURFACE_IDS`; int32, float64 for
        .vtk because VTK's legacy reader rejects meshio's int32 type name); point data
        ``normals`` (outward unit normals; zero on the axis points); with an axis,
        cell data ``branch_id`` too. For
        .stl/.ply/.obj/.off: the triangles of both surfaces in one block, nothing else.
    note : str
        Empty for the rich formats; otherwise one sentence saying what was left out.

    Raises
    ------
    ParameterError
        Unknown ``fmt``; ``axis_points_um`` not (K, 3) with K >= 2; both surfaces empty.
    """
    import meshio

    func = "build_mesh"
    ext = str(fmt).lower()
    if not ext.startswith("."):
        ext = "." + ext
    check_choice(func, "fmt", ext, _RICH_FORMATS + _PLAIN_FORMATS)
    surfaces = [(apical, MESH_SURFACE_IDS["apical"]), (basal, MESH_SURFACE_IDS["basal"])]
    if all(s.n_faces == 0 for s, _ in surfaces):
        raise ParameterError(f"{func}: both surfaces are empty; there is nothing to export")
    axis = None
    if axis_points_um is not None:
        axis = np.asarray(axis_points_um, dtype=np.float64)
        if axis.ndim != 2 or axis.shape[1] != 3 or len(axis) < 2 or not np.all(np.isfinite(axis)):
            raise ParameterError(
                f"{func}: axis_points_um must be a finite (K, 3) array with K >= 2, "
                f"got shape {axis.shape}"
            )
    points, tri_blocks, ids, normals = [], [], [], []
    n = 0
    for surf, sid in surfaces:
        if surf.n_faces == 0:
            continue
        points.append(surf.vertices_um)
        normals.append(surf.normals)
        tri_blocks.append(surf.faces + n)
        ids.append(sid)
        n += surf.n_vertices
    if ext in _PLAIN_FORMATS:
        tris = np.concatenate(tri_blocks)
        mesh = meshio.Mesh(np.concatenate(points), [("triangle", tris)])
        counts = " + ".join(
            f"{s.n_faces} {name}"
            for (s, _), name in zip(surfaces, ("apical", "basal"), strict=True)
        )
        note = (
            f"{ext} holds only the triangles of both surfaces merged ({counts}); the "
            "surface ids (apical/basal), the normals"
            + (" and the central axis" if axis is not None else "")
            + " are left out: export to .vtu, .vtk or .xdmf to keep them."
        )
        return mesh, note
    # legacy .vtk: meshio writes int32 as 'vtktypeint32', which VTK's legacy reader
    # (ParaView, pyvista) rejects; 'double' is read everywhere.
    id_dtype = np.float64 if ext == ".vtk" else np.int32
    cells = [("triangle", t) for t in tri_blocks]
    cell_ids = [np.full(len(t), sid, id_dtype) for t, sid in zip(tri_blocks, ids, strict=True)]
    cell_data = {"surface": cell_ids}
    if axis is not None:
        points.append(axis)
        normals.append(np.zeros_like(axis))
        k = len(axis)
        bid = np.zeros(k, int) if axis_branch_id is None else np.asarray(axis_branch_id, int)
        if bid.shape != (k,):
            raise ParameterError(f"{func}: axis_branch_id must have one entry per axis point "
                                 f"({k}), got shape {bid.shape}")
        same = np.flatnonzero(bid[1:] == bid[:-1])
        cells.append(("line", np.column_stack([same, same + 1]) + n))
        cell_ids.append(np.full(len(same), MESH_SURFACE_IDS["axis"], id_dtype))
        cell_data["branch_id"] = [np.full(len(t), -1, id_dtype) for t in tri_blocks] + [
            bid[same].astype(id_dtype)]
    mesh = meshio.Mesh(
        np.concatenate(points),
        cells,
        point_data={"normals": np.concatenate(normals)},
        cell_data=cell_data,
    )
    return mesh, ""


def to_pyvista(surface: TriSurface):
    """The surface as a ``pyvista.PolyData`` (point data ``normals``), for rendering.

    Parameters
    ----------
    surface : TriSurface

    Returns
    -------
    pyvista.PolyData
        Points in um (x, y, z); faces as the flat ``[3, i, j, k, 3, ...]`` array.
    """
    import pyvista

    f = surface.faces
    cells = np.hstack([np.full((len(f), 1), 3, np.int64), f]).ravel()
    poly = pyvista.PolyData(np.asarray(surface.vertices_um, float), cells)
    poly.point_data["normals"] = surface.normals
    return poly
