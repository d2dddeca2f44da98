"""The sections of the report, each built from the files of a process folder."""

from __future__ import annotations

import io as _stdio
import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from .._tables import finite_numbers
from ..errors import AirwayImgError
from ..io import find_surfaces_mesh, folder_file, read_json
from ..model.figures import (
    DIVISION_BINS_DEG,
    bin_fractions,
    division_angles_figure,
    timeseries_frames_figure,
)
from ..reconstruct.contours import loops_from_frame
from ..reconstruct.figures import axis_figure, profile_figure
from .render import compose_image, render_surfaces
from .results import SECTION_TITLES, ReportFigure, Section


def _fig_png(fig, *, dpi: int = 110) -> bytes:
    """Encode a matplotlib Figure as PNG bytes (no file)."""
    buf = _stdio.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _num(v, digits: int = 4):
    """A number for a table: rounded float, int, or the value as text."""
    if v is None:
        return "n/a"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return "n/a"
        return float(f"{v:.{digits}g}")
    if isinstance(v, (list, tuple)):
        return ", ".join(str(_num(x, digits)) for x in v)
    return str(v)


def _kv(rows) -> pd.DataFrame:
    return pd.DataFrame([(k, _num(v)) for k, v in rows], columns=["quantity", "value"])


def _read_csv(path: Path, need=(), numeric=()):
    """A CSV with the columns ``need`` (``numeric`` ones holding numbers), or (None, reason)."""
    from ..io import read_csv_table

    try:
        df = read_csv_table(path, numeric=numeric)
    except AirwayImgError as exc:
        return None, f"unavailable: {path.name} could not be read ({exc})"
    missing = [c for c in need if c not in df.columns]
    if missing:
        return None, f"unavailable: {path.name} lacks column(s) {', '.join(missing)}"
    return df, None


def _read_json(path: Path):
    """A JSON object, or (None, reason)."""
    try:
        return read_json(path), None
    except AirwayImgError as exc:
        return None, f"unavailable: {path.name} could not be read ({exc})"


def _locate(d: Path, recorded) -> Path | None:
    """A file recorded in geometry.json ``outputs``, found inside ``d`` only: as recorded
    relative to it, else by name, else by name in its recorded sub-folder."""
    if not isinstance(recorded, str) or not recorded:
        return None
    p = Path(recorded)
    for cand in (p, Path(p.name), Path(p.parent.name) / p.name):
        found = folder_file(d, cand)
        if found is not None:
            return found
    return None


def _flatten(prefix, obj, out):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out.append((prefix, obj))
    return out


def _stats_rows(name, a):
    a = finite_numbers(a)
    if a.size == 0:
        return {
            "quantity": name,
            "n": 0,
            "median": "n/a",
            "mean": "n/a",
            "min": "n/a",
            "max": "n/a",
        }
    return {
        "quantity": name,
        "n": int(a.size),
        "median": _num(np.median(a)),
        "mean": _num(a.mean()),
        "min": _num(a.min()),
        "max": _num(a.max()),
    }


def _section_input(d, geometry, files):
    s = Section("input", SECTION_TITLES["input"])
    vox = geometry.get("voxel_size_um")
    shape = geometry.get("stack_shape")
    rows = [
        ("process folder", str(d)),
        ("input stack", geometry.get("input", "n/a")),
        ("voxel size dz, dy, dx (um)", vox),
        ("voxel size source", geometry.get("voxel_size_source", "n/a")),
        ("stack shape z, y, x (voxels)", shape),
    ]
    if vox is not None and shape is not None and len(vox) == 3 and len(shape) == 3:
        rows.append(
            (
                "stack extent z, y, x (um)",
                [float(n) * float(v) for n, v in zip(shape, vox, strict=True)],
            )
        )
    rows += [
        ("airwayimg version of the process run", geometry.get("version", "n/a")),
        ("airwayimg version of this report", __version__),
        ("seed", geometry.get("seed", "n/a")),
        ("axis method", geometry.get("axis_method", "n/a")),
        ("axis length (um)", geometry.get("axis_length_um")),
        ("lumen radius, median (um)", geometry.get("lumen_radius_um")),
        ("wall thickness, median (um)", geometry.get("wall_thickness_um")),
        ("lumen volume (um^3)", geometry.get("lumen_volume_um3")),
    ]
    s.tables.append(("Input", _kv(rows)))
    params = _flatten("", geometry.get("parameters", {}), [])
    if params:
        s.tables.append(
            (
                "Parameters of every stage (geometry.json)",
                pd.DataFrame([(k, _num(v, 6)) for k, v in params], columns=["parameter", "value"]),
            )
        )
    s.tables.append(
        (
            "Files found",
            pd.DataFrame(
                [(k, "yes" if v else "no") for k, v in files.items()], columns=["file", "present"]
            ),
        )
    )
    return s


def _qc_paths(d, geometry):
    """The QC panels of the process run: those geometry.json records, inside the folder.

    A folder without a record (written by hand) falls back to the panels found in it; a
    recorded run without panels has none (an earlier run's panels are not this result's).
    """
    outputs = geometry.get("outputs") if isinstance(geometry.get("outputs"), dict) else {}
    rec = outputs.get("qc")
    if isinstance(rec, str):
        rec = [rec]
    if isinstance(rec, list):
        return [p for p in (_locate(d, r) for r in rec) if p is not None]
    if outputs:
        return []
    found = sorted(set(d.glob("qc_slice_*.png")) | set(d.glob("qc/qc_slice_*.png")))
    return [f for f in found if folder_file(d, f.relative_to(d)) is not None]


def _section_stages(d, geometry):
    s = Section("stages", SECTION_TITLES["stages"])
    qc = _qc_paths(d, geometry)
    tv = finite_numbers(geometry.get("threshold_values", []))
    par = geometry.get("parameters", {})
    th, st, sm = par.get("threshold", {}), par.get("sticks", {}), par.get("smoothing", {})
    rows = [
        ("threshold method / scope", f"{th.get('method', 'n/a')} / {th.get('scope', 'n/a')}"),
        (
            "threshold value, median (min-max)",
            f"{np.median(tv):.4g} ({tv.min():.4g}-{tv.max():.4g})" if tv.size else "n/a",
        ),
        ("stick method, length (px)", f"{st.get('method', 'n/a')}, {_num(st.get('length_px'))}"),
        (
            "smoothing",
            (
                f"{sm.get('method', 'n/a')}, time {_num(sm.get('time_px2'))} px^2, "
                f"{_num(sm.get('n_steps'))} steps"
            ),
        ),
        (
            "slices / with tissue / with lumen",
            (
                f"{geometry.get('n_slices', 'n/a')} / "
                f"{geometry.get('n_slices_with_tissue', 'n/a')} / "
                f"{geometry.get('n_slices_with_lumen', 'n/a')}"
            ),
        ),
        (
            "apical / basal loops",
            (f"{geometry.get('n_apical_loops', 'n/a')} / {geometry.get('n_basal_loops', 'n/a')}"),
        ),
    ]
    s.tables.append(("Stages", _kv(rows)))
    if not qc:
        s.absent.append(
            f"absent: the QC panels qc_slice_NNN.png (re-run `airwayimg process "
            f"{geometry.get('input', 'INPUT')} --out {d} --qc {d / 'qc'}` to add them)"
        )
        return s
    for p in qc:
        try:
            data = p.read_bytes()
        except OSError as exc:
            s.absent.append(f"unavailable: {p.name} could not be read ({exc})")
            continue
        if not data.startswith(b"\x89PNG"):
            s.absent.append(f"unavailable: {p.name} is not a PNG image")
            continue
        s.figures.append(
            ReportFigure(
                p.name,
                data,
                f"{p.stem.replace('qc_slice_', 'slice ')}: raw, "
                "threshold, sticks, smoothed, selected (marching start points "
                "red), contours (apical orange, basal blue)",
            )
        )
    return s


def _section_surfaces(d, geometry, render_3d, timeout_s):
    s = Section("surfaces", SECTION_TITLES["surfaces"])
    rows = [
        ("apical surface area (um^2)", geometry.get("apical_area_um2")),
        ("basal surface area (um^2)", geometry.get("basal_area_um2")),
        ("lumen volume (um^3)", geometry.get("lumen_volume_um3")),
        ("wall volume (um^3)", geometry.get("wall_volume_um3")),
    ]
    mesh = find_surfaces_mesh(d, geometry)
    contours = d / "contours.csv"
    has_contours = folder_file(d, "contours.csv") is not None
    rows.append(
        (
            "rendered from",
            mesh.name
            if mesh is not None
            else ("contours.csv (polylines)" if has_contours else "nothing"),
        )
    )
    s.tables.append(("Surfaces", _kv(rows)))
    if mesh is None:
        s.absent.append(
            f"absent: the mesh (re-run `airwayimg process ... --out {d} --export "
            f"{d / 'mesh.vtu'}` to add it); the contours are drawn as polylines instead"
            if has_contours
            else f"absent: the mesh and contours.csv (re-run `airwayimg process ... --out "
            f"{d} --export {d / 'mesh.vtu'}` to add them)"
        )
        if not has_contours:
            return s
    if not render_3d:
        s.absent.append("unavailable: 3-D rendering switched off (render_3d=False)")
        return s
    spec = {
        "mesh": str(mesh) if mesh is not None else None,
        "contours": str(contours),
        "voxel_size_um": [float(v) for v in geometry["voxel_size_um"]],
        "axis": str(d / "axis.csv"),
        "window_size": [900, 700],
    }
    images, reason = render_surfaces(spec, timeout_s)
    if images is None:
        s.absent.append(f"unavailable: {reason}")
        return s
    what = "surfaces" if mesh is not None else "stacked contours"
    for img, view, name in zip(
        images,
        ("oblique view", "view along z (image orientation)"),
        ("surfaces_3d.png", "surfaces_top.png"),
        strict=True,
    ):
        fig = compose_image(
            img, f"{what}: apical orange, basal blue (translucent), axis black (a tree: one "
            f"colour per branch) - {view}"
        )
        s.figures.append(
            ReportFigure(
                name,
                _fig_png(fig, dpi=100),
                f"3-D rendering (pyvista, off-screen) of the {what} and the central axis, {view}.",
            )
        )
    return s


def _section_axis(d, geometry, axis):
    from ..reconstruct.axis import loops_xy_um, minwidth_axis

    s = Section("axis", SECTION_TITLES["axis"])
    rows = [
        ("axis method", geometry.get("axis_method", axis.method)),
        ("axis length (um)", axis.length_um),
        ("stations", len(axis.points_um)),
        ("tube direction xy (process run)", geometry.get("tube_direction_xy")),
        ("minimal width (process run, um)", geometry.get("minimal_width_um")),
        ("axis start x, y, z (um)", [float(v) for v in axis.points_um[0]]),
        ("axis end x, y, z (um)", [float(v) for v in axis.points_um[-1]]),
    ]
    cpath = d / "contours.csv"
    if folder_file(d, "contours.csv") is None:
        s.tables.append(("Axis", _kv(rows)))
        s.absent.append(
            f"absent: contours.csv (re-run `airwayimg process ... --out {d}` to add "
            "it); the minimal-width figure needs the apical contours"
        )
        return s
    cont, reason = _read_csv(cpath, ("z_index", "loop_id", "kind", "x_um", "y_um"),
                             numeric=("z_index", "loop_id", "x_um", "y_um"))
    if cont is None:
        s.tables.append(("Axis", _kv(rows)))
        s.absent.append(reason)
        return s
    vox = geometry["voxel_size_um"]
    spacing = float(geometry.get("parameters", {}).get("axis", {}).get("spacing_um", 2.0))
    n_slices = (geometry.get("stack_shape") or [0])[0]
    loops = [
        [lp for lp in row if lp.kind == "apical"]
        for row in loops_from_frame(cont, voxel_size_um=vox, n_slices=n_slices)
    ]
    try:
        mw = minwidth_axis(loops, voxel_size_um=vox, spacing_um=spacing)
    except AirwayImgError as exc:
        s.tables.append(("Axis", _kv(rows)))
        s.absent.append(f"unavailable: the minimal-width construction failed ({exc})")
        return s
    rows += [
        ("minimal width, recomputed from all apical loops (um)", mw.width_um),
        ("tube direction xy, recomputed", [float(v) for v in mw.direction]),
        ("cutting lines (spacing um)", f"{len(mw.cut_positions_um)} ({spacing:g})"),
        ("minimal-width axis points", len(mw.points_um)),
    ]
    s.tables.append(("Axis", _kv(rows)))
    tree = geometry.get("tree")
    if axis.n_branches > 1 and isinstance(tree, dict) and tree.get("nodes"):
        from ..reconstruct.types import AxisTree

        axis.tree = AxisTree.from_dict(tree)
        s.tables.append(("Branches (branches.csv)", pd.DataFrame(tree.get("branches", []))))
    fig = axis_figure(mw, loops_xy_um(loops, vox), axis=axis)
    s.figures.append(
        ReportFigure(
            "axis.png",
            _fig_png(fig),
            "Projected apical contours (blue), the two parallel lines of "
            "minimal separation (black), the cutting lines perpendicular to "
            "them (dashed), the minimal-width axis points (pink asterisks) and "
            f"the {axis.method} axis of axis.csv (green"
            + ("; one colour per branch, branch points circled)." if axis.n_branches > 1
               else ")."),
        )
    )
    return s


def _section_profile(d, axis_frame):
    s = Section("profile", SECTION_TITLES["profile"])
    df = axis_frame
    if "lumen_radius_um" not in df.columns:
        s.absent.append("unavailable: axis.csv lacks lumen_radius_um")
        return s
    wall = (
        df["wall_thickness_um"]
        if "wall_thickness_um" in df
        else df["outer_radius_um"] - df["lumen_radius_um"]
        if "outer_radius_um" in df
        else []
    )
    rows = [_stats_rows("lumen radius (um)", df["lumen_radius_um"])]
    if "outer_radius_um" in df:
        rows.append(_stats_rows("outer radius (um)", df["outer_radius_um"]))
    rows.append(_stats_rows("wall thickness (um)", wall))
    for c, lbl in (
        ("apical_circumference_um", "apical circumference (um)"),
        ("basal_circumference_um", "basal circumference (um)"),
    ):
        if c in df:
            rows.append(_stats_rows(lbl, df[c]))
    s.tables.append(("Along the axis (per station)", pd.DataFrame(rows)))
    s.figures.append(
        ReportFigure(
            "profile.png",
            _fig_png(profile_figure(df)),
            "Lumen (orange) and outer (blue) radius and wall thickness (green) "
            "against the arc length s along the axis; dashed: medians."
            if df.get("branch_id", pd.Series([0])).nunique() <= 1 else
            "Per branch (colours as in the axis figure): lumen (solid) and outer "
            "(dotted) radius and wall thickness against the arc length s from each "
            "branch's start; grey dots: stations near a branch point, left out of the "
            "medians in the legend.",
        )
    )
    return s


def _angles_hint(d):
    return f"run `airwayimg angles {d} SPINDLES.csv` to add it"


def _inside_folder(d: Path, p: Path) -> bool:
    try:
        p.resolve().relative_to(d.resolve())
    except (OSError, ValueError, RuntimeError):
        return False
    return True


def _recorded_geometry(summary_path):
    """The geometry.json digest a summary records (None when it records none)."""
    if summary_path is None:
        return None
    summary, _ = _read_json(summary_path)
    value = (summary or {}).get("geometry_sha256")
    return value if isinstance(value, str) else None


def _section_angles(d, geometry_sha256=None):
    from .. import spindles as sp

    s = Section("angles", SECTION_TITLES["angles"])
    path = folder_file(d, "angles.csv")
    if path is None:
        s.absent.append(f"absent: angles.csv ({_angles_hint(d)})")
        return s, None
    recorded = _recorded_geometry(folder_file(d, "angles_summary.json"))
    if geometry_sha256 is not None and recorded not in (None, geometry_sha256):
        s.absent.append(
            "stale: angles.csv was measured against an earlier process result of this folder "
            f"(its geometry.json has changed since); re-{_angles_hint(d)}"
        )
        return s, None
    angles, reason = _read_csv(path, sp.ANGLE_NAMES, numeric=sp.ANGLE_NAMES)
    if angles is None:
        s.absent.append(reason)
        return s, None
    summary = sp.angle_summary(angles)
    s.notes.append(
        f"{len(angles)} spindles. Null = isotropic spindle direction: cos(angle to "
        "axis), in-plane angle / 90 and sin(tilt) are U(0, 1); "
        f"test: {summary['test']}. The three tests use the same spindles, so they are "
        "not independent."
    )
    tab = sp.summary_frame(summary)
    keep = [
        "angle",
        "n",
        "mean_deg",
        "median_deg",
        "null_mean_deg",
        "frac_0_30",
        "frac_30_60",
        "frac_60_90",
        "statistic",
        "p_value",
    ]
    tab = tab[keep].rename(columns={"statistic": "KS statistic", "p_value": "p-value"})
    tab.insert(
        1,
        "test",
        [
            summary["angles"][a]["test"].replace("one-sample Kolmogorov-Smirnov", "KS")
            for a in tab["angle"]
        ],
    )
    s.tables.append(("Summary and test against random orientation", tab.map(_num)))
    extra = []
    for c, lbl in (
        ("outside_wall", "spindles outside the wall"),
        ("beyond_axis_end", "spindles beyond an axis end"),
    ):
        if c in angles:
            extra.append((lbl, int(angles[c].astype(str).str.lower().eq("true").sum())))
    if extra:
        s.tables.append(("Flags", _kv(extra)))
    fig = sp.angle_histogram_figure(angles, summary=summary)
    s.figures.append(
        ReportFigure(
            "angles.png",
            _fig_png(fig),
            "Histograms (density per degree) of the angle to the local axis, "
            "the in-plane angle and the apical-basal tilt; red: density of a "
            "randomly oriented spindle; KS p-values in the titles.",
        )
    )
    return s, angles


def _section_model(d, angles, geometry_sha256=None):
    s = Section("model", SECTION_TITLES["model"])
    md = d / "model"
    hint = f"run `airwayimg model --geometry {d / 'geometry.json'} --out {md}` to add it"
    if not md.is_dir():
        s.absent.append(f"absent: the model folder {md.name}/ ({hint})")
        return s
    if folder_file(d, "model") is None and not _inside_folder(d, md):
        s.absent.append(f"unavailable: {md.name}/ is a link to a folder outside {d}")
        return s

    def mf(name):  # a file of the model folder, never one outside the process folder
        return folder_file(d, f"model/{name}")

    recorded = _recorded_geometry(mf("summary.json"))
    if geometry_sha256 is not None and recorded not in (None, geometry_sha256):
        s.absent.append(
            f"stale: model/ was run on an earlier process result of this folder (its "
            f"geometry.json has changed since); re-{hint}"
        )
        return s
    summary, _ = (
        _read_json(mf("summary.json")) if mf("summary.json") is not None else (None, None)
    )
    params = (summary or {}).get("parameters", {})
    q0 = float(params.get("q0", 1.53))
    ts = None
    if mf("timeseries.csv") is not None:
        ts, reason = _read_csv(mf("timeseries.csv"), ("step", "L_over_H", "fraction_elongated"),
                               numeric=("step", "L_over_H", "fraction_elongated", "n_cells"))
        if ts is None:
            s.absent.append(reason)
    else:
        s.absent.append(f"absent: model/timeseries.csv ({hint})")
    div = None
    if mf("divisions.csv") is not None:
        div, reason = _read_csv(mf("divisions.csv"), ("division_to_axis_deg",),
                                numeric=("division_to_axis_deg",))
        if div is None:
            s.absent.append(reason)
    else:
        s.absent.append(f"absent: model/divisions.csv ({hint})")
    if summary is None and not mf("summary.json") is not None:
        s.absent.append(f"absent: model/summary.json ({hint})")
    # numbers
    rows = []
    if summary is not None:
        f0, f1 = summary.get("initial", {}), summary.get("final", {})
        rows += [
            ("division mode", params.get("mode")),
            ("seed", params.get("seed")),
            ("steps (dt)", f"{summary.get('steps', 'n/a')} ({_num(summary.get('dt'))})"),
            ("domain L x H initial (um)", f"{_num(f0.get('L_um'))} x {_num(f0.get('H_um'))}"),
            ("cells initial -> final", f"{f0.get('n_cells', 'n/a')} -> {f1.get('n_cells', 'n/a')}"),
            ("L/H initial -> final", f"{_num(f0.get('L_over_H'))} -> {_num(f1.get('L_over_H'))}"),
            ("L/H ratio final / initial", summary.get("L_over_H_ratio")),
            ("mean q final", f1.get("mean_q")),
            (f"fraction elongated final (q > {q0:g})", f1.get("fraction_elongated")),
            ("divisions", summary.get("n_divisions")),
            ("fraction fixed-spindle divisions", summary.get("fraction_fixed_spindle")),
            ("mean division angle to the axis (deg)", summary.get("mean_division_to_axis_deg")),
        ]
    elif ts is not None and len(ts):
        rows += [
            ("steps", int(ts["step"].iloc[-1])),
            (
                "L/H initial -> final",
                (f"{_num(ts['L_over_H'].iloc[0])} -> {_num(ts['L_over_H'].iloc[-1])}"),
            ),
        ]
        if "n_cells" in ts:
            rows.append(
                ("cells initial -> final", (f"{ts['n_cells'].iloc[0]} -> {ts['n_cells'].iloc[-1]}"))
            )
        rows.append(("fraction elongated final", ts["fraction_elongated"].iloc[-1]))
    if rows:
        s.tables.append(("Model run", _kv(rows)))
    if mf("comparison.csv") is not None:
        comp, reason = _read_csv(mf("comparison.csv"), ("mode",))
        if comp is not None:
            s.tables.append(("Oriented vs random division (comparison.csv)", comp.map(_num)))
    if ts is not None:
        fig = timeseries_frames_figure({params.get("mode") or "model": ts}, q0=q0)
        s.figures.append(
            ReportFigure(
                "model_timeseries.png",
                _fig_png(fig),
                "Model time series (timeseries.csv): tube elongation L/H and "
                f"the fraction of elongated cells (q > {q0:g}) against the step.",
            )
        )
    tissue = mf("tissue_final.png")
    if tissue is not None:
        data = tissue.read_bytes()
        if data.startswith(b"\x89PNG"):
            s.figures.append(
                ReportFigure(
                    "model_tissue_final.png",
                    data,
                    "Final tissue of the model (its own tissue_final.png): "
                    "cells coloured by aspect ratio q, ghost columns grey.",
                )
            )
        else:
            s.absent.append("unavailable: model/tissue_final.png is not a PNG image")
    else:
        s.absent.append(f"absent: model/tissue_final.png ({hint})")
    if div is not None:
        measured = {}
        if angles is not None:
            measured["measured: in-plane angle"] = angles["in_plane_angle_deg"]
            measured["measured: angle to axis (3-D)"] = angles["angle_to_axis_deg"]
        else:
            s.absent.append(
                f"absent: angles.csv for the measured side of the comparison ({_angles_hint(d)})"
            )
        model_a = div["division_to_axis_deg"]
        s.figures.append(
            ReportFigure(
                "division_angles.png",
                _fig_png(division_angles_figure(measured, model_a)),
                "Measured spindle angles vs modelled division angles to the "
                "axis in the same 10-degree bins. The in-plane angle (in the "
                "epithelial plane spanned by the axis tangent and the "
                "circumferential direction) is what the unfolded-sheet model "
                "predicts; the 3-D angle to the axis also includes the "
                "apical-basal tilt.",
            )
        )
        rows = []
        edges = DIVISION_BINS_DEG
        for lbl, a in [*measured.items(), ("model: division to axis", model_a)]:
            a = finite_numbers(a)
            fr = bin_fractions(a, np.array([0.0, 30.0, 60.0, 90.0]))
            rows.append(
                {
                    "sample": lbl,
                    "n": int(a.size),
                    "mean_deg": _num(a.mean()) if a.size else "n/a",
                    "median_deg": _num(np.median(a)) if a.size else "n/a",
                    "frac_0_30": _num(fr[0]),
                    "frac_30_60": _num(fr[1]),
                    "frac_60_90": _num(fr[2]),
                }
            )
        s.tables.append(
            (f"Division angles (bins {edges[1] - edges[0]:g} deg, 0-90)", pd.DataFrame(rows))
        )
        m_in = finite_numbers(measured.get("measured: in-plane angle", []))
        m_mod = finite_numbers(model_a)
        if m_in.size and m_mod.size:
            from scipy import stats

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                res = stats.ks_2samp(m_in, m_mod)
            s.tables.append(
                (
                    "Measured in-plane vs modelled (two-sample KS, scipy.stats.ks_2samp)",
                    _kv([("KS statistic", float(res.statistic)), ("p-value", float(res.pvalue))]),
                )
            )
        if not len(model_a):
            s.notes.append("The model run had no divisions.")
    return s


def _section_time(d, series):
    """The time section of a time-lapse folder: the tube over time, the kymograph, the
    spindle tracks by class and the fixed/rotating fractions (beside the model's)."""
    from ..timelapse.figures import kymograph_figure, spindle_tracks_figure, tube_over_time_figure

    s = Section("time", SECTION_TITLES["time"])
    interval = series.get("frame_interval_min")
    frames = series.get("frames", [])
    s.notes.append(
        f"{len(frames)} frames ({frames[0]}-{frames[-1]} of the input's "
        f"{series.get('n_frames_in_input', '?')}), "
        + ("no frame interval (times are frame numbers)" if interval is None
           else f"{_num(interval)} min apart ({series.get('frame_interval_source')})")
        + ". Every frame was reconstructed alone (frames/t0000/ ...); the sections above "
        f"show frame {frames[0]}. Drift: position of the tissue in each frame minus its "
        "position in the first; the kymograph and the surfaces.pvd animation are drift-"
        "corrected."
    )
    ts = None
    if (d / "timeseries.csv").is_file():
        ts, reason = _read_csv(d / "timeseries.csv", ("frame", "time_min", "axis_length_um",
                                                       "lumen_radius_um", "outer_radius_um",
                                                       "shape_index_rho"))
        if ts is None:
            s.absent.append(reason)
    else:
        s.absent.append("absent: timeseries.csv (run `airwayimg process` on the series)")
    if ts is not None:
        s.tables.append(("Per frame (timeseries.csv)", ts.map(_num)))
        s.figures.append(ReportFigure(
            "time_tube.png", _fig_png(tube_over_time_figure(ts)),
            "Axis length, mean lumen and outer radius, and the shape index rho (mean mid-wall "
            "circumference / axis length) against time."))
    if (d / "kymograph.csv").is_file():
        ky, reason = _read_csv(d / "kymograph.csv", ("frame", "time_min", "s_um",
                                                      "lumen_radius_um", "outer_radius_um"))
        if ky is None:
            s.absent.append(reason)
        else:
            lm = series.get("kymograph_landmark", {}).get("kind", "landmark")
            s.figures.append(ReportFigure(
                "time_kymograph.png", _fig_png(kymograph_figure(ky)),
                f"Radius kymograph: lumen and outer radius along the axis (s from the {lm}, "
                "in the drift-corrected tissue frame) in every frame."))
    else:
        s.absent.append("absent: kymograph.csv (run `airwayimg process` on the series)")
    dyn_path, ang_path = d / "spindle_dynamics.csv", d / "angles.csv"
    hint = f"run `airwayimg angles {d} TRACKS.csv` to add it"
    if dyn_path.is_file() and ang_path.is_file():
        dyn, reason = _read_csv(dyn_path, ("spindle_id", "class", "total_rotation_deg"))
        ang, reason2 = _read_csv(ang_path, ("spindle_id", "frame", "time_min",
                                            "angle_to_axis_deg", "in_plane_angle_deg"))
        if dyn is None or ang is None:
            s.absent.append(reason or reason2)
        else:
            summary, _ = (_read_json(d / "spindle_dynamics_summary.json")
                          if (d / "spindle_dynamics_summary.json").is_file() else (None, None))
            rows = []
            classified = int((dyn["class"] != "unclassified").sum())
            for cls in ("fixed", "rotating", "unclassified"):
                sel = dyn[dyn["class"] == cls]
                rows.append({
                    "class": cls,
                    "n": len(sel),
                    "fraction of all": _num(len(sel) / len(dyn)) if len(dyn) else "n/a",
                    "fraction of classified": (_num(len(sel) / classified)
                                               if classified and cls != "unclassified"
                                               else ""),
                    "total rotation, median (deg)": _num(sel["total_rotation_deg"].median())
                    if len(sel) else "n/a",
                })
            thr = (summary or {}).get("rotation_threshold_deg")
            s.tables.append((
                "Spindle tracks: fixed vs rotating"
                + (f" (rotating above {_num(thr)} deg)" if thr is not None else ""),
                pd.DataFrame(rows)))
            model = (summary or {}).get("model")
            if model is not None:
                s.tables.append(("Measured vs model", _kv([
                    ("measured fraction of fixed spindles (of the classified tracks)",
                     model.get("measured_fixed_fraction")),
                    (f"model ({model.get('mode')}): fraction of fixed-spindle divisions",
                     model.get("fraction_fixed_spindle_divisions")),
                ])))
            elif (d / "model" / "summary.json").is_file():
                s.notes.append("A model run is in model/: run `airwayimg angles` again to "
                               "put its fraction of fixed-spindle divisions beside ours.")
            s.figures.append(ReportFigure(
                "time_spindles.png", _fig_png(spindle_tracks_figure(ang, dyn)),
                "Each spindle's angle to the axis and in-plane angle over time, measured "
                "against the axis of its own frame; blue fixed, red rotating, grey seen "
                "once."))
    else:
        s.absent.append(f"absent: spindle_dynamics.csv ({hint})")
    return s
