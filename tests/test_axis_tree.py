"""The axis tree of a branched lumen (truth masks of 'ybranch' stacks) and its outputs."""

import numpy as np
import pandas as pd
import pytest
from skimage.measure import find_contours

from airwayimg._geometry import polyline_distance
from airwayimg.reconstruct.axis import compute_axis
from airwayimg.reconstruct.axis.skeleton import skeleton_graph
from airwayimg.reconstruct.types import AXIS_COLUMNS, BRANCH_COLUMNS, Axis, Loop
from airwayimg.synthetic import make_synthetic_stack


def _apical_loops(sl):
    hi = np.array(sl.shape) - 1
    out = []
    for c in find_contours(np.pad(sl, 1).astype(float), 0.5):
        rc = c[:-1] - 1
        border = np.any((rc < 0) | (rc > hi), axis=1)
        out.append(Loop(np.clip(rc, 0, hi), "apical", border))
    return out


def _axis_of(stack):
    lumen = stack.lumen_mask
    return compute_axis([_apical_loops(z) for z in lumen], lumen, lumen | stack.wall_mask,
                        voxel_size_um=stack.voxel_size_um)[0]


def _match(axis, stack):
    """Our branch nearest each truth branch (median distance of our stations)."""
    out = {}
    for b in stack.tree["branches"]:
        tb = stack.branch_points_um(b["branch_id"])
        med = [np.median(polyline_distance(axis.branch(k).points_um, tb))
               for k in range(axis.n_branches)]
        out[b["branch_id"]] = int(np.argmin(med))
    return out


# angle, ratio, voxel size (dz, dy, dx), shape: the corners of the range we claim
TREES = {
    "35deg_0.6": (35.0, 0.6, (1.5, 0.6, 0.6), (48, 240, 320)),
    "70deg_0.9": (70.0, 0.9, (3.0, 1.0, 1.0), (24, 144, 192)),
    "50deg_0.75_roll": (50.0, 0.75, (2.0, 0.8, 0.8), (40, 180, 240)),
}


@pytest.fixture(scope="module", params=list(TREES))
def tree_case(request):
    angle, ratio, voxel, shape = TREES[request.param]
    roll = 25.0 if "roll" in request.param else 0.0
    s = make_synthetic_stack("ybranch", shape=shape, voxel_size_um=voxel, lumen_radius_um=8.0,
                             wall_thickness_um=6.0, branch_angle_deg=angle,
                             branch_ratio=ratio, branch_roll_deg=roll, angle_deg=20.0, seed=2)
    return s, _axis_of(s)


def test_tree_topology(tree_case):
    s, ax = tree_case
    assert ax.n_branches == 3
    t = ax.tree
    assert sorted(t.node_types) == ["branch point", "cap", "face", "face"]
    assert list(t.parent_id) == [-1, 0, 0]
    assert sorted(t.end_type(b) for b in range(3)) == ["branch point", "cap", "face"]
    # the root runs into the branch point; both others leave it
    bp = t.node_types.index("branch point")
    assert t.end_node[0] == bp and t.start_node[1] == bp and t.start_node[2] == bp


def test_branch_point_and_angle(tree_case):
    s, ax = tree_case
    t = ax.tree
    ours = t.nodes_um[t.node_types.index("branch point")]
    truth = np.asarray(s.tree["nodes"][1]["xyz_um"])
    assert np.linalg.norm(ours - truth) <= 3.0
    m = _match(ax, s)
    assert t.angle_to_parent_deg[m[2]] == pytest.approx(s.params["branch_angle_deg"], abs=3.0)
    assert t.angle_to_parent_deg[m[1]] < 5.0


def test_every_branch_covered_and_accurate(tree_case):
    s, ax = tree_case
    bp = np.asarray(s.tree["nodes"][1]["xyz_um"])
    m = _match(ax, s)
    assert sorted(m.values()) == [0, 1, 2]
    for b in s.tree["branches"]:
        tb = s.branch_points_um(b["branch_id"])
        ours = ax.branch(m[b["branch_id"]])
        # coverage: >= 90 % of the truth branch within 5 um of our axis
        cover = np.mean(np.min([polyline_distance(tb, ax.branch(k).points_um)
                                for k in range(3)], axis=0) <= 5.0)
        assert cover >= 0.9, b["branch_id"]
        zone = np.linalg.norm(ours.points_um - bp, axis=1) > s.outer_radius_um
        d = polyline_distance(ours.points_um[zone], tb)
        assert d.mean() <= 1.0 and d.max() <= 3.0, (b["branch_id"], d.mean(), d.max())
        r = ax.branch_medians(m[b["branch_id"]])["lumen_radius_um"]
        assert r == pytest.approx(b["lumen_radius_um"], rel=0.03)


def test_near_branch_point_flags(tree_case):
    s, ax = tree_case
    bp = ax.tree.nodes_um[ax.tree.node_types.index("branch point")]
    d = np.linalg.norm(ax.points_um - bp, axis=1)
    outer = np.nanmax(ax.branches_frame()["outer_radius_um"])
    assert np.all(ax.near_branch_points[d <= 0.95 * outer])
    assert not np.any(ax.near_branch_points[d > 4 * outer])


def test_axis_frame_and_branches_frame(tree_case):
    _s, ax = tree_case
    frame = ax.to_frame()
    assert list(frame.columns) == AXIS_COLUMNS
    for b, g in frame.groupby("branch_id"):
        assert g["station"].tolist() == list(range(len(g)))
        assert g["s_um"].iloc[0] == 0.0
        assert g["s_um"].iloc[-1] == pytest.approx(ax.branch_length_um(b))
    back = Axis.from_frame(frame)
    np.testing.assert_array_equal(back.branch_ids, ax.branch_ids)
    np.testing.assert_allclose(back.s_um, ax.s_um)
    br = ax.branches_frame()
    assert list(br.columns) == BRANCH_COLUMNS and len(br) == 3
    assert br["length_um"].sum() == pytest.approx(ax.length_um)
    assert set(br["end_type"]) == {"branch point", "face", "cap"}


@pytest.mark.parametrize("geometry", ["straight", "banana", "sshape"])
def test_unbranched_tube_gives_one_branch(geometry):
    kw = dict(shape=(24, 128, 128), voxel_size_um=(2.0, 0.8, 0.8), lumen_radius_um=6.0,
              wall_thickness_um=5.0)
    s = make_synthetic_stack(geometry, **kw)
    assert skeleton_graph(s.lumen_mask, s.voxel_size_um).n_junctions == 0
    ax = _axis_of(s)
    assert ax.n_branches == 1 and ax.branch_id is None and not ax.near_branch_points.any()
    want = {"straight": ["face", "face"], "banana": ["cap", "cap"], "sshape": ["cap", "cap"]}
    assert ax.tree.node_types == want[geometry]
    frame = ax.to_frame()
    assert (frame["branch_id"] == 0).all() and not frame["near_branch_point"].any()
    assert frame["station"].tolist() == list(range(len(frame)))


def test_a_lumen_filling_its_tube_skips_the_outer_skeleton(monkeypatch):
    """An unbranched lumen within the wall's thickness of every outer voxel: the outer
    tube's skeleton is not computed (it could not branch where the lumen does not),
    and the axis is the same as with it; a lumen lost from half the tube is seen."""
    import airwayimg.reconstruct.axis.compute as compute
    import airwayimg.reconstruct.axis.skeleton as skeleton
    from airwayimg.reconstruct.axis.pieces import lumen_missing

    s = make_synthetic_stack("banana", shape=(24, 128, 128), voxel_size_um=(2.0, 0.8, 0.8),
                             lumen_radius_um=6.0, wall_thickness_um=5.0)
    filled = []
    real = skeleton.skeleton_graph

    def counting(*a, **k):
        filled.append(bool(k.get("fill_holes")))
        return real(*a, **k)

    monkeypatch.setattr(skeleton, "skeleton_graph", counting)
    ax = _axis_of(s)
    assert filled == [False]  # the lumen's skeleton only
    monkeypatch.setattr(compute, "lumen_missing", lambda *a, **k: True)
    forced = _axis_of(s)
    assert filled == [False, False, True]
    for name in ("points_um", "lumen_radius_um", "outer_radius_um"):
        assert np.array_equal(getattr(ax, name), getattr(forced, name), equal_nan=True)
    outer = s.lumen_mask | s.wall_mask
    x = np.arange(128)[None, None, :] * 0.8
    assert not lumen_missing(s.lumen_mask, outer, s.voxel_size_um, depth_um=5.0 + 5.5)
    assert lumen_missing(s.lumen_mask & (x < 50), outer, s.voxel_size_um, depth_um=10.5)


def test_short_bump_is_pruned():
    """A bud shorter than a lumen radius is a spur, not a branch."""
    zz, yy, xx = np.mgrid[:30, :80, :160]
    tube = (zz - 15) ** 2 + (yy - 30) ** 2 < 64
    bump = ((zz - 15) ** 2 + (xx - 80) ** 2 < 25) & (yy >= 30) & (yy <= 42)
    g = skeleton_graph(tube | bump, (1.0, 1.0, 1.0))
    assert g.n_junctions == 0 and len(g.edges) == 1
    bud = ((zz - 15) ** 2 + (xx - 80) ** 2 < 25) & (yy >= 30) & (yy <= 70)
    g = skeleton_graph(tube | bud, (1.0, 1.0, 1.0))
    assert g.n_junctions == 1 and len(g.edges) == 3
    # an outer mask (tip reach counted): the bump is still a spur, the bud a branch
    g = skeleton_graph(tube | bump, (1.0, 1.0, 1.0), fill_holes=True)
    assert g.n_junctions == 0 and len(g.edges) == 1
    g = skeleton_graph(tube | bud, (1.0, 1.0, 1.0), fill_holes=True)
    assert g.n_junctions == 1 and len(g.edges) == 3


def test_tip_reach_keeps_a_wide_bud_whose_skeleton_stops_short():
    """A terminal edge protruding less than a radius beyond its junction is a spur,
    unless (tip reach) the mask reaches a radius beyond its tip: the thinned outer tube
    of a wide bud at a shallow angle forks far up the bud and stops short of its cap."""
    from airwayimg.reconstruct.axis.skeleton import _prune

    nodes = np.array([[0.0, 0, 0], [-100, 0, 0], [100, 0, 0], [0, 20, 0]])
    node_r = np.array([10.0, 10, 10, 12])
    edges = [(0, 1), (0, 2), (0, 3)]
    paths = [np.linspace(nodes[0], nodes[k], 41) for k in (1, 2, 3)]

    def tip_radius(r_tip):
        # the mask's radius: 10 um along the tube (y = 0), r_tip at the edge's end
        return lambda p: np.where(np.asarray(p)[:, 1] > 19.0, r_tip, 10.0)

    r = 15.0  # 20 um edge - 10 um junction radius = 10 um < r: a spur by length alone
    for reach, r_tip, junctions in ((False, 12.0, 0), (True, 12.0, 1), (True, 1.0, 0)):
        got = _prune(nodes, node_r, edges, paths, r, tip_radius(r_tip), tip_reach=reach)
        assert int(np.count_nonzero(got[1] >= 3)) == junctions, (reach, r_tip)


def test_mesh_axis_lines_carry_branch_id(tree_case):
    from airwayimg.reconstruct.surfaces import build_mesh, surface_from_masks

    s, ax = tree_case
    surf = surface_from_masks(s.lumen_mask, voxel_size_um=s.voxel_size_um)
    mesh, _ = build_mesh(surf, surf, axis_points_um=ax.points_um, axis_branch_id=ax.branch_ids)
    lines = [c for c in mesh.cells if c.type == "line"][0].data
    bid = mesh.cell_data["branch_id"][-1]
    assert len(lines) == len(ax.points_um) - 3  # no line joins two branches
    n0 = len(mesh.points) - len(ax.points_um)
    np.testing.assert_array_equal(ax.branch_ids[lines[:, 0] - n0], bid)
    np.testing.assert_array_equal(ax.branch_ids[lines[:, 1] - n0], bid)
    assert set(np.unique(mesh.cell_data["branch_id"][0])) == {-1}


def test_branches_table_written_by_process(tmp_path):
    from airwayimg.io import Stack
    from airwayimg.process import process_stack

    s = make_synthetic_stack("straight", seed=2, shape=(30, 256, 256))
    stack = Stack(s.image, s.voxel_size_um, source="mem", voxel_size_source="test")
    res = process_stack(stack, out_dir=tmp_path)
    br = pd.read_csv(tmp_path / "branches.csv")
    assert list(br.columns) == BRANCH_COLUMNS and len(br) == 1
    assert br["end_type"].tolist() == ["face"]
    assert res.geometry["n_branches"] == 1
    assert res.geometry["tree"]["branches"][0]["length_um"] == pytest.approx(
        res.geometry["axis_length_um"])


def test_tree_round_trips_through_geometry_json(tree_case):
    from airwayimg.reconstruct.pipeline import branch_figures
    from airwayimg.reconstruct.types import AxisTree

    _s, ax = tree_case
    figures = branch_figures(ax)
    assert [b["branch_id"] for b in figures["branches"]] == [0, 1, 2]
    assert all(b["mid_wall_circumference_um"] > 0 for b in figures["branches"])
    back = AxisTree.from_dict(figures)
    np.testing.assert_allclose(back.nodes_um, ax.tree.nodes_um)
    assert back.node_types == ax.tree.node_types
    np.testing.assert_array_equal(back.parent_id, ax.tree.parent_id)
    np.testing.assert_allclose(back.angle_to_parent_deg, ax.tree.angle_to_parent_deg)


def test_figures_show_the_tree(tree_case):
    from airwayimg.reconstruct.axis import minwidth_axis
    from airwayimg.reconstruct.figures import axis_figure, branch_colour, profile_figure

    s, ax = tree_case
    loops = [_apical_loops(z) for z in s.lumen_mask]
    mw = minwidth_axis(loops, voxel_size_um=s.voxel_size_um, spacing_um=2.0)
    fig = axis_figure(mw, [], axis=ax)
    labels = [ln.get_label() for ln in fig.axes[0].lines]
    assert [lb for lb in labels if lb.startswith("refined axis, branch")] == [
        f"refined axis, branch {b}" for b in range(3)]
    marker = [ln for ln in fig.axes[0].lines if ln.get_label() == "branch point"]
    assert len(marker) == 1 and len(marker[0].get_xdata()) == 1
    colours = {ln.get_color() for ln in fig.axes[0].lines
               if ln.get_label().startswith("refined axis, branch")}
    assert colours == {branch_colour(b) for b in range(3)}
    prof = profile_figure(ax.to_frame())
    top = [ln.get_label() for ln in prof.axes[0].lines]
    assert sum(lb.startswith("branch ") and "lumen" in lb for lb in top) == 3


def test_report_sections_show_the_tree(tree_case, tmp_path):
    from airwayimg.reconstruct.contours import loops_frame
    from airwayimg.reconstruct.pipeline import branch_figures
    from airwayimg.report.sections import _section_axis, _section_profile

    s, ax = tree_case
    loops = [_apical_loops(z) for z in s.lumen_mask]
    loops_frame(loops, voxel_size_um=s.voxel_size_um).to_csv(tmp_path / "contours.csv",
                                                             index=False)
    geometry = {"voxel_size_um": list(s.voxel_size_um), "stack_shape": list(s.shape),
                "axis_method": "refined", "tree": branch_figures(ax)}
    frame = ax.to_frame()
    back = Axis.from_frame(frame)  # as the report reads axis.csv: no tree
    sec = _section_axis(tmp_path, geometry, back)
    titles = [t for t, _ in sec.tables]
    assert "Branches (branches.csv)" in titles
    table = dict(sec.tables)["Branches (branches.csv)"]
    assert list(table["branch_id"]) == [0, 1, 2]
    assert "one colour per branch" in sec.figures[0].caption
    prof = _section_profile(tmp_path, frame)
    assert "Per branch" in prof.figures[0].caption


def test_two_buds_give_five_branches():
    """A parent with two side buds (an axis-aligned tube: a discretisation on which
    Lee's thinning can erase a tube end, so the skeleton grid is retried)."""
    zz, yy, xx = np.mgrid[:40, :120, :260].astype(float)

    def bud(x0, angle_deg, length):
        d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
        px, py = xx - x0, yy - 30
        lam = np.clip(px * d[0] + py * d[1], 0, length)
        return np.sqrt((px - lam * d[0]) ** 2 + (py - lam * d[1]) ** 2 + (zz - 20) ** 2)

    d_tube = np.hypot(zz - 20, yy - 30)
    d1, d2 = bud(70, 55, 70), bud(170, 120, 60)
    lumen = (d_tube < 8) | (d1 < 6) | (d2 < 6)
    outer = (d_tube < 13) | (d1 < 11) | (d2 < 11)
    ax, _ = compute_axis([_apical_loops(z) for z in lumen], lumen, outer,
                         voxel_size_um=(1.0, 1.0, 1.0))
    assert ax.n_branches == 5
    t = ax.tree
    bps = t.nodes_um[[k for k, ty in enumerate(t.node_types) if ty == "branch point"]]
    for truth in ([70, 30, 20], [170, 30, 20]):
        assert np.min(np.linalg.norm(bps - truth, axis=1)) <= 3.0
    caps = t.nodes_um[[k for k, ty in enumerate(t.node_types) if ty == "cap"]]
    for truth in ([70 + 70 * np.cos(np.radians(55)), 30 + 70 * np.sin(np.radians(55)), 20],
                  [170 + 60 * np.cos(np.radians(120)), 30 + 60 * np.sin(np.radians(120)), 20]):
        assert np.min(np.linalg.norm(caps - truth, axis=1)) <= 1.5
    assert sorted(t.node_types).count("face") == 2
    br = ax.branches_frame()
    buds = br[br["end_type"] == "cap"]
    assert np.allclose(buds["lumen_radius_um"], 6.0, rtol=0.03)
    acute = np.sort(np.minimum(buds["angle_to_parent_deg"], 180 - buds["angle_to_parent_deg"]))
    np.testing.assert_allclose(acute, [55.0, 60.0], atol=3.0)


def _same_axis(a, b):
    for name in ("points_um", "tangents", "n_points", "lumen_radius_um", "outer_radius_um",
                 "apical_circumference_um", "basal_circumference_um", "branch_ids",
                 "near_branch_points"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name), float),
                                      np.asarray(getattr(b, name), float), err_msg=name)
    assert a.tree.node_types == b.tree.node_types
    np.testing.assert_array_equal(a.tree.nodes_um, b.tree.nodes_um)


def test_a_box_of_the_masks_gives_the_whole_stacks_tree(tree_case):
    # the pipeline hands compute_axis the box of the tissue: same numbers, to the bit
    s, ax = tree_case
    lumen, outer = s.lumen_mask, s.lumen_mask | s.wall_mask
    loops = [_apical_loops(z) for z in lumen]
    idx = np.argwhere(outer)
    for margin in (0, 3):
        lo = np.maximum(idx.min(0) - margin, 0)
        hi = np.minimum(idx.max(0) + 1 + margin, outer.shape)
        box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
        got, _ = compute_axis(loops, lumen[box], outer[box], voxel_size_um=s.voxel_size_um,
                              origin_px=lo, stack_shape=lumen.shape)
        _same_axis(got, ax)


def test_partition_by_blocks_is_the_voxel_rule(tree_case):
    """Each path's part of the lumen, decided block by block, is exactly the per-voxel
    rule: a voxel leaves path i when it is outside i's tube and relatively nearer
    (distance / radius, infinite beyond the bound) to another path's line."""
    from scipy.spatial import cKDTree

    from airwayimg.reconstruct.axis.tree import _dense, _Partition

    s, axis = tree_case
    voxel = np.asarray(s.voxel_size_um)
    lumen = s.lumen_mask
    parent = np.concatenate([axis.branch(0).points_um, axis.branch(1).points_um[1:]])
    lines = [parent, axis.branch(2).points_um]
    radii = np.array([s.lumen_radius_um, s.lumen_radius_um * 0.8])
    tol = 0.25 * voxel.min()
    part = _Partition(lumen, voxel, lumen.shape, 3.0 * s.lumen_radius_um, (0, 0, 0))
    got = part.fields(lines, radii, tol)
    idx = np.argwhere(lumen)
    xyz = idx[:, ::-1] * voxel[::-1]
    bound = 1.6 * radii.max() + 2.0 * voxel.max()
    d = np.stack([cKDTree(_dense(ln, 0.5 * voxel.min())).query(xyz, distance_upper_bound=bound)[0]
                  for ln in lines]).astype(np.float32)
    rel = d / radii.astype(np.float32)[:, None]
    n_lost = []
    for i, (_, sub, lo) in enumerate(got):
        lose = (d[i] > radii[i] + tol) & (rel[1 - i] < rel[i])
        want = np.zeros(lumen.shape, bool)
        want[tuple(idx[~lose].T)] = True
        hi = lo + np.array(sub.shape)
        np.testing.assert_array_equal(sub, want[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
        n_lost.append(int(np.count_nonzero(lumen[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
                                           & ~sub)))
    assert min(n_lost) > 0  # each path does lose the other's voxels near the junction


def test_stand_in_keeps_clear_of_a_face_its_tube_grazes():
    """A hollow outer tube (its lumen lost) cut along its side by the bottom face: the
    stand-in for the lumen must not run along that face (every section of it would be
    cut by the box and place no station), and stays on the tube's centre line."""
    from airwayimg.reconstruct.axis.pieces import outer_stand_in

    voxel = np.array([2.0, 1.0, 1.0])  # (dz, dy, dx) um
    zz, yy, xx = np.mgrid[:24, :90, :120]
    z_um, y_um = zz * voxel[0], yy * voxel[1]
    centre_z, centre_y, r_lumen, r_outer = 18.0, 45.0, 14.0, 24.0  # bottom of the wall below z=0
    d = np.hypot(z_um - centre_z, y_um - centre_y)
    shell = (d <= r_outer) & (d > r_lumen)  # the outer mask with no lumen in it
    gaps = np.stack([np.arange(20.0, 100.0, 2.0), np.full(40, centre_y),
                     np.full(40, centre_z)], axis=1)  # (x, y, z) um on the centre line
    got = outer_stand_in(shell, gaps, voxel, (0, 0, 0), r_outer - r_lumen, 1.3 * r_outer)
    assert got.sum() > 1000
    assert not got[0].any()  # clear of the face slice
    # still a tube on the centre line: its middle in y on the axis, its top a lumen
    # radius above it
    _, gy, _ = np.nonzero(got)
    assert abs(gy.mean() * voxel[1] - centre_y) < 0.5
    top_um = np.flatnonzero(got.any(axis=(1, 2)))[-1] * voxel[0]
    assert abs(top_um - (centre_z + r_lumen)) <= voxel[0]
