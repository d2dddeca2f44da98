"""Tests of stage 6: surfaces from stacked slice masks, volumes, mesh export."""

from __future__ import annotations

from dataclasses import asdict

import meshio
import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from shapes import pixel_centres_um
from skimage.measure import find_contours

from airwayimg._geometry import polyline_distance
from airwayimg.errors import ParameterError
from airwayimg.io import write_mesh
from airwayimg.reconstruct.contours import indicator_field
from airwayimg.reconstruct.surfaces import (
    MESH_SURFACE_IDS,
    SurfaceParams,
    TriSurface,
    build_mesh,
    lumen_volume_um3,
    slice_areas_um2,
    surface_from_masks,
    to_pyvista,
    wall_volume_um3,
)

SPACING = (2.0, 0.8, 0.8)  # dz, dy, dx in um


# ----------------------------------------------------------------------------- fixtures
_grid = pixel_centres_um


CYL_R = 15.0
CYL_SHAPE = (24, 52, 40)
CYL_CENTRE_ZY = (23.0 + 0.31, 20.4 + 0.13)


def _cylinder(shape=CYL_SHAPE, spacing=SPACING, r=CYL_R, centre_zy=CYL_CENTRE_ZY):
    """Straight cylinder along x through the whole box (open at x = 0 and x = max)."""
    z, y, _ = _grid(shape, spacing)
    m = (z - centre_zy[0]) ** 2 + (y - centre_zy[1]) ** 2 < r * r
    return np.broadcast_to(m, shape).copy()


# An arch (banana): a torus section in the x-z plane (axis of revolution along y),
# spine radius R0, tube radius r, spanning phi in [-30, 210] degrees, with
# hemispherical caps at both ends (two closed bud tips inside the box).
ARCH = {"R0": 28.0, "r": 10.0, "phi0": np.deg2rad(-30.0), "phi1": np.deg2rad(210.0)}
ARCH_SHAPE = (35, 36, 100)
ARCH_CENTRE = (26.3, 14.1, 39.7)  # z, y, x of the torus centre, um


def _arch_distance(
    shape=ARCH_SHAPE,
    spacing=SPACING,
    centre=ARCH_CENTRE,
    R0=ARCH["R0"],
    phi0=ARCH["phi0"],
    phi1=ARCH["phi1"],
):
    """Distance (um) of every voxel centre to the arch's spine (circular arc)."""
    z, y, x = _grid(shape, spacing)
    u, w, v = x - centre[2], y - centre[1], z - centre[0]
    u, v, w = np.broadcast_arrays(u, v, w)
    phi = np.arctan2(v, u)
    # angles measured from phi0 in [0, 2 pi)
    rel = np.mod(phi - phi0, 2 * np.pi)
    on_arc = rel <= (phi1 - phi0)
    rho = np.hypot(u, v)
    d_arc = np.sqrt((rho - R0) ** 2 + w**2)
    ends = []
    for p in (phi0, phi1):
        ex, ez = R0 * np.cos(p), R0 * np.sin(p)
        ends.append(np.sqrt((u - ex) ** 2 + (v - ez) ** 2 + w**2))
    return np.where(on_arc, d_arc, np.minimum(*ends))


def _arch(r=ARCH["r"], **kw):
    return _arch_distance(**kw) < r


def _arch_truth(R0=ARCH["R0"], r=ARCH["r"], phi0=ARCH["phi0"], phi1=ARCH["phi1"]):
    dphi = phi1 - phi0
    area = 2 * np.pi * r * R0 * dphi + 4 * np.pi * r**2  # Pappus + two hemispheres
    volume = np.pi * r**2 * R0 * dphi + 4.0 / 3.0 * np.pi * r**3
    return area, volume


def _y_tube(shape=(26, 40, 64), spacing=SPACING, r=5.0):
    """A Y along z: two branches at the bottom merge into one trunk at the top."""
    z, y, x = np.broadcast_arrays(*_grid(shape, spacing))
    p = np.stack([x, y, z], axis=-1)
    fork = np.array([25.3, 15.7, 26.0])
    top = np.array([25.3, 15.7, 60.0])  # leaves the box through the last slice
    left = np.array([8.0, 15.7, -10.0])  # leave through the first slice
    right = np.array([42.0, 15.7, -10.0])
    d = np.minimum.reduce(
        [polyline_distance(p.reshape(-1, 3), [fork, q]).reshape(p.shape[:-1])
         for q in (top, left, right)]
    )
    return d < r


@pytest.fixture(scope="module")
def cylinder():
    mask = _cylinder()
    return mask, surface_from_masks(mask, voxel_size_um=SPACING)


@pytest.fixture(scope="module")
def arch():
    mask = _arch()
    return mask, surface_from_masks(mask, voxel_size_um=SPACING)


@pytest.fixture(scope="module")
def ytube():
    mask = _y_tube()
    return mask, surface_from_masks(mask, voxel_size_um=SPACING)


# ----------------------------------------------------------------------------- helpers
def _section_vertices(surf: TriSurface, k: int, dz: float) -> np.ndarray:
    return surf.vertices_um[surf.vertices_um[:, 2] == k * dz]


def _section_loops(surf: TriSurface, k: int, dz: float) -> int:
    """Number of connected polylines of the mesh edges lying in the plane z = k dz."""
    on = surf.vertices_um[:, 2] == k * dz
    edges, _ = surf.edge_face_counts
    e = edges[on[edges[:, 0]] & on[edges[:, 1]]]
    idx = np.flatnonzero(on)
    if idx.size == 0:
        return 0
    remap = -np.ones(surf.n_vertices, np.int64)
    remap[idx] = np.arange(idx.size)
    g = coo_matrix((np.ones(len(e)), (remap[e[:, 0]], remap[e[:, 1]])), shape=(idx.size,) * 2)
    return connected_components(g, directed=False)[0]


def _max_section_error(mask, surf, spacing, sigma_px=1.0):
    """Largest distance (um) between each slice's find_contours points and the
    surface vertices in that slice's plane, both ways; and loop counts per slice."""
    dz, dy, dx = spacing
    field = indicator_field(mask, sigma_px=sigma_px)
    worst = 0.0
    counts = []
    for k in range(mask.shape[0]):
        contours = find_contours(field[k], 0.5)
        v = _section_vertices(surf, k, dz)[:, :2]
        counts.append((len(contours), _section_loops(surf, k, dz)))
        if not contours:
            assert len(v) == 0
            continue
        p = np.concatenate(contours)
        p_um = np.column_stack([p[:, 1] * dx, p[:, 0] * dy])
        d1 = cKDTree(p_um).query(v)[0]
        d2 = cKDTree(v).query(p_um)[0]
        worst = max(worst, float(d1.max()), float(d2.max()))
    return worst, counts


def _on_box(points, shape, spacing, tol=1e-9):
    hi = np.array(
        [(shape[2] - 1) * spacing[2], (shape[1] - 1) * spacing[1], (shape[0] - 1) * spacing[0]]
    )
    return np.any((np.abs(points) < tol) | (np.abs(points - hi) < tol), axis=1)


# ----------------------------------------------------------------------------- cylinder
def test_cylinder_area_volume_normals(cylinder):
    mask, s = cylinder
    length = (CYL_SHAPE[2] - 1) * SPACING[2]
    area_truth = 2 * np.pi * CYL_R * length
    vol_truth = np.pi * CYL_R**2 * length
    assert s.area_um2 == pytest.approx(area_truth, rel=0.03)
    assert abs(s.area_um2 / area_truth - 1) < 0.01  # measured ~0.4 %
    vol = lumen_volume_um3(mask, voxel_size_um=SPACING)
    assert vol == pytest.approx(vol_truth, rel=0.03)
    # outward normals: along the radial direction in the y-z plane
    radial = s.vertices_um[:, [1, 2]] - np.array(CYL_CENTRE_ZY)[::-1]
    dots = np.einsum("ij,ij->i", radial, s.normals[:, [1, 2]])
    assert np.mean(dots > 0) > 0.99
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    # no caps: the surface is open exactly where it meets x = 0 and x = max
    assert s.is_manifold and not s.is_closed
    b = s.vertices_um[np.unique(s.boundary_edges)]
    assert np.all(np.isclose(b[:, 0], 0.0) | np.isclose(b[:, 0], length))
    assert s.vertices_um[:, 0].min() == 0.0 and s.vertices_um[:, 0].max() == pytest.approx(length)


def test_cylinder_sections_are_the_slice_contours(cylinder):
    mask, s = cylinder
    err, counts = _max_section_error(mask, s, SPACING)
    assert err < 1e-6
    assert all(a == b for a, b in counts)


def test_anisotropic_pixels_use_exact_distances():
    spacing = (2.0, 0.8, 0.6)
    shape = (24, 52, 40)
    mask = _cylinder(shape=shape, spacing=spacing)
    s = surface_from_masks(mask, voxel_size_um=spacing)
    truth = 2 * np.pi * CYL_R * (shape[2] - 1) * spacing[2]
    assert s.area_um2 == pytest.approx(truth, rel=0.03)
    assert _max_section_error(mask, s, spacing)[0] < 1e-6


# ----------------------------------------------------------------------------- closed arch
def test_arch_area_volume_and_closed(arch):
    mask, s = arch
    area_truth, vol_truth = _arch_truth()
    assert not mask[[0, -1]].any() and not mask[:, [0, -1]].any() and not mask[..., [0, -1]].any()
    assert s.area_um2 == pytest.approx(area_truth, rel=0.03)
    assert lumen_volume_um3(mask, voxel_size_um=SPACING) == pytest.approx(vol_truth, rel=0.03)
    # closed (inside the box): every edge shared by exactly two faces
    assert s.is_closed
    # divergence theorem: outward normals give + the enclosed volume
    assert s.enclosed_volume_um3 == pytest.approx(vol_truth, rel=0.03)
    centroids = s.vertices_um[s.faces].mean(axis=1)
    flux = np.sum(np.einsum("ij,ij->i", centroids, s.face_normals) * s.face_areas_um2) / 3
    assert flux == pytest.approx(s.enclosed_volume_um3, rel=1e-9)
    assert flux > 0


def test_arch_splits_and_follows_contours(arch):
    mask, s = arch
    err, counts = _max_section_error(mask, s, SPACING)
    assert err < 1e-6
    assert all(a == b for a, b in counts)
    loops = [b for _, b in counts]
    assert 2 in loops and 1 in loops  # two arms below the inner top of the arch, one above
    assert loops[0] == 0 and loops[-1] == 0  # the caps close between slices


def test_arch_cut_by_box_is_open_only_on_the_box():
    # cut off the two tips: the arms leave through the first slice
    mask = _arch()[8:]
    s = surface_from_masks(mask, voxel_size_um=SPACING)
    assert s.is_manifold and not s.is_closed
    b = s.vertices_um[np.unique(s.boundary_edges)]
    assert np.all(_on_box(b, mask.shape, SPACING))
    assert np.all(b[:, 2] == 0.0)


def test_synthetic_banana_truth():
    from airwayimg.synthetic import make_synthetic_stack

    st = make_synthetic_stack(
        "banana",
        shape=(40, 128, 128),
        voxel_size_um=SPACING,
        lumen_radius_um=10.0,
        wall_thickness_um=6.0,
        noise=0.0,
        n_spots=0,
        corner_object=False,
    )
    s = surface_from_masks(st.lumen_mask, voxel_size_um=st.voxel_size_um)
    assert s.area_um2 == pytest.approx(st.apical_area_um2, rel=0.03)
    vol = lumen_volume_um3(st.lumen_mask, voxel_size_um=st.voxel_size_um)
    assert vol == pytest.approx(st.lumen_volume_um3, rel=0.03)
    assert s.is_closed
    outer = st.lumen_mask | st.wall_mask
    basal = surface_from_masks(outer, voxel_size_um=st.voxel_size_um)
    assert basal.is_manifold and basal.area_um2 > s.area_um2
    assert wall_volume_um3(st.lumen_mask, outer, voxel_size_um=SPACING) == pytest.approx(
        lumen_volume_um3(outer, voxel_size_um=SPACING) - vol
    )


# ----------------------------------------------------------------------------- split / Y
def test_y_split_is_manifold_and_matches_slices(ytube):
    mask, s = ytube
    assert s.is_manifold
    err, counts = _max_section_error(mask, s, SPACING)
    assert err < 1e-6
    assert all(a == b for a, b in counts)
    loops = [b for _, b in counts]
    assert loops[0] == 2 and loops[-1] == 1
    b = s.vertices_um[np.unique(s.boundary_edges)]
    assert np.all(_on_box(b, mask.shape, SPACING))


# ----------------------------------------------------------------------------- behaviour
def test_deterministic_and_input_untouched(ytube):
    mask, s = ytube
    before = mask.copy()
    s2 = surface_from_masks(mask, voxel_size_um=SPACING)
    assert np.array_equal(mask, before)
    assert np.array_equal(s.vertices_um, s2.vertices_um) and np.array_equal(s.faces, s2.faces)


def test_shift_moves_the_surface_exactly(arch):
    m, a = arch
    big = np.zeros((m.shape[0] + 4, m.shape[1] + 7, m.shape[2] + 11), bool)
    big[3 : 3 + m.shape[0], 5 : 5 + m.shape[1], 9 : 9 + m.shape[2]] = m
    b = surface_from_masks(big, voxel_size_um=SPACING)
    shift = np.array([9 * SPACING[2], 5 * SPACING[1], 3 * SPACING[0]])
    assert b.n_faces == a.n_faces
    assert b.area_um2 == pytest.approx(a.area_um2, rel=1e-9)
    assert np.allclose(b.vertices_um - shift, a.vertices_um, atol=1e-9)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_numeric_masks_count_nonzero(arch, dtype):
    mask, s = arch
    s2 = surface_from_masks(mask.astype(dtype) * 3, voxel_size_um=SPACING)
    assert np.array_equal(s2.vertices_um, s.vertices_um) and np.array_equal(s2.faces, s.faces)


def test_params_feed_the_stage(arch):
    mask, s = arch
    p = SurfaceParams()
    s2 = surface_from_masks(mask, voxel_size_um=SPACING, **asdict(p))
    assert s2.area_um2 == s.area_um2
    coarse = surface_from_masks(mask, voxel_size_um=SPACING, step_size=2)
    assert coarse.n_faces < s.n_faces / 2
    assert coarse.area_um2 == pytest.approx(_arch_truth()[0], rel=0.06)
    sharp = surface_from_masks(mask, voxel_size_um=SPACING, sigma_px=0.0)
    assert _max_section_error(mask, sharp, SPACING, sigma_px=0.0)[0] < 1e-6


def test_degenerate_masks_give_empty_surface():
    full = np.ones((4, 10, 10), bool)
    assert surface_from_masks(full, voxel_size_um=SPACING).n_faces == 0
    speck = np.zeros((4, 10, 10), bool)
    speck[2, 5, 5] = True  # blurred below 0.5: no contour in any slice
    e = surface_from_masks(speck, voxel_size_um=SPACING)
    assert e.n_vertices == 0 and e.area_um2 == 0.0


def test_slice_areas_and_trapezoid():
    m = np.zeros((3, 5, 6), bool)
    m[1] = True
    a = slice_areas_um2(m, voxel_size_um=(2.0, 0.5, 0.25))
    assert np.allclose(a, [0.0, 4 * 0.5 * 5 * 0.25, 0.0])  # the box of pixel centres
    assert lumen_volume_um3(m, voxel_size_um=(2.0, 0.5, 0.25)) == pytest.approx(2.0 * a[1])
    assert lumen_volume_um3(np.array([1.0, 3.0]), voxel_size_um=(2, 1, 1)) == pytest.approx(4.0)
    assert lumen_volume_um3(np.array([5.0]), voxel_size_um=(2, 1, 1)) == 0.0


# ----------------------------------------------------------------------------- export
@pytest.fixture(scope="module")
def two_surfaces(ytube):
    mask, apical = ytube
    from scipy import ndimage as ndi

    outer = ndi.binary_dilation(mask, iterations=3)
    basal = surface_from_masks(outer, voxel_size_um=SPACING)
    axis = np.column_stack([np.full(8, 25.3), np.full(8, 15.7), np.linspace(26, 50, 8)])
    return apical, basal, axis


@pytest.mark.parametrize("ext", [".vtu", ".vtk", ".xdmf", ".stl", ".ply", ".obj", ".off"])
def test_mesh_round_trip(two_surfaces, tmp_path, ext):
    apical, basal, axis = two_surfaces
    mesh, note = build_mesh(apical, basal, axis_points_um=axis, fmt=ext)
    path = write_mesh(mesh, tmp_path / f"tube{ext}")
    # meshio's STL reader first tries the binary layout and multiplies a uint32 header
    # count (numpy 2 warns on that overflow for the ASCII file it then reads correctly)
    with np.errstate(over="ignore"):
        back = meshio.read(path)
    tris = np.concatenate([c.data for c in back.cells if c.type == "triangle"])
    assert len(tris) == apical.n_faces + basal.n_faces
    want = np.concatenate([apical.vertices_um, basal.vertices_um])
    if ext == ".stl":  # STL stores float32 corners of each facet
        got = back.points[tris].reshape(-1, 3)
        ref = np.concatenate([apical.vertices_um[apical.faces], basal.vertices_um[basal.faces]])
        assert np.allclose(got, ref.reshape(-1, 3), atol=1e-4)
    else:
        assert np.allclose(back.points[: len(want)], want, atol=1e-5)
    if ext in (".vtu", ".vtk", ".xdmf"):
        assert note == ""
        ids = np.concatenate(back.cell_data["surface"]).astype(int)
        assert set(np.unique(ids)) == {0, 1, 2}
        assert np.count_nonzero(ids == MESH_SURFACE_IDS["apical"]) == apical.n_faces
        assert np.count_nonzero(ids == MESH_SURFACE_IDS["basal"]) == basal.n_faces
        assert np.count_nonzero(ids == MESH_SURFACE_IDS["axis"]) == len(axis) - 1
        lines = np.concatenate([c.data for c in back.cells if c.type == "line"])
        assert np.allclose(back.points[lines[:, 0]], axis[:-1], atol=1e-5)
        assert back.point_data["normals"].shape == (len(back.points), 3)
    else:
        assert "left out" in note and "axis" in note and ext in note


@pytest.mark.parametrize("ext", [".vtu", ".vtk"])
def test_mesh_opens_in_pyvista(two_surfaces, tmp_path, ext):
    import pyvista

    pyvista.OFF_SCREEN = True
    apical, basal, axis = two_surfaces
    mesh, _ = build_mesh(apical, basal, axis_points_um=axis, fmt=ext)
    grid = pyvista.read(write_mesh(mesh, tmp_path / f"tube{ext}"))
    ids = np.asarray(grid.cell_data["surface"])
    assert grid.n_cells == apical.n_faces + basal.n_faces + len(axis) - 1
    assert np.count_nonzero(ids == 1) == apical.n_faces
    assert np.count_nonzero(ids == 2) == basal.n_faces
    assert np.count_nonzero(ids == 0) == len(axis) - 1


def test_to_pyvista_area(two_surfaces):
    apical, _, _ = two_surfaces
    poly = to_pyvista(apical)
    assert poly.n_points == apical.n_vertices and poly.n_cells == apical.n_faces
    assert poly.area == pytest.approx(apical.area_um2, rel=1e-9)


def test_build_mesh_without_axis_or_one_surface(two_surfaces):
    apical, basal, _ = two_surfaces
    mesh, _ = build_mesh(TriSurface.empty(), basal, fmt="vtu")
    assert set(np.concatenate(mesh.cell_data["surface"])) == {2}
    _, note = build_mesh(apical, basal, fmt=".STL")
    assert "axis" not in note


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mask": np.ones((5, 5), bool)}, "mask must be 3-D"),
        ({"mask": np.zeros((3, 5, 5), bool)}, "mask has no foreground"),
        ({"mask": np.zeros((0, 5, 5), bool)}, "mask is empty"),
        ({"mask": np.ones((1, 5, 5), bool)}, "at least 2 slices"),
        ({"mask": np.full((3, 5, 5), "a")}, "mask must be a boolean mask"),
        ({"voxel_size_um": (1.0, 1.0)}, "voxel_size_um must be 3 positive"),
        ({"voxel_size_um": (1.0, -1.0, 1.0)}, "voxel_size_um must be 3 positive"),
        ({"voxel_size_um": "abc"}, "voxel_size_um must be 3 positive"),
        ({"voxel_size_um": (1.0, np.nan, 1.0)}, "voxel_size_um must be 3 positive"),
        ({"sigma_px": -1.0}, "sigma_px"),
        ({"step_size": 0}, "step_size"),
        ({"step_size": 1.5}, "step_size"),
    ],
)
def test_surface_bad_input(kwargs, match):
    args = {"mask": _cylinder(shape=(6, 52, 8)), "voxel_size_um": SPACING}
    args.update(kwargs)
    mask = args.pop("mask")
    with pytest.raises(ParameterError, match=match):
        surface_from_masks(mask, **args)


def test_other_bad_input(two_surfaces):
    apical, basal, _ = two_surfaces
    with pytest.raises(ParameterError, match="sigma_px"):
        SurfaceParams(sigma_px=float("inf"))
    with pytest.raises(ParameterError, match="step_size"):
        SurfaceParams(step_size=True)
    with pytest.raises(ParameterError, match="fmt='.foo' is not valid. Pick one of"):
        build_mesh(apical, basal, fmt=".foo")
    with pytest.raises(ParameterError, match="axis_points_um"):
        build_mesh(apical, basal, axis_points_um=np.zeros((1, 3)))
    with pytest.raises(ParameterError, match="both surfaces are empty"):
        build_mesh(TriSurface.empty(), TriSurface.empty())
    with pytest.raises(ParameterError, match="lumen_volume_um3: lumen_fields_or_areas must be"):
        lumen_volume_um3(np.ones((4, 4)), voxel_size_um=SPACING)
    with pytest.raises(ParameterError, match="areas must be finite"):
        lumen_volume_um3(np.array([1.0, -1.0]), voxel_size_um=SPACING)
    with pytest.raises(ParameterError, match="voxel_size_um"):
        lumen_volume_um3(np.array([1.0, 1.0]), voxel_size_um=(1, 1))
