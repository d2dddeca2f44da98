"""One self-contained HTML report of an ``airwayimg process`` folder (``airwayimg report``).

The report is built from the FILES of a folder, whatever it holds:

========  =================================================  ==============================
id        content                                            needs
========  =================================================  ==============================
input     input stack, voxel size, stack size, versions,     ``geometry.json``
          every stage parameter
stages    per-slice stage panels (raw, threshold, sticks,    the QC PNGs of ``process --qc``
          smoothed, selected, contours)
surfaces  3-D rendering of the apical and basal surfaces     the mesh of ``process --export``
          with the axis (pyvista, off-screen)                (else contour polylines)
axis      projected apical contours, the two minimal-width   ``contours.csv``, ``axis.csv``
          lines, the cutting lines, the axis points
profile   lumen radius and wall thickness along the axis     ``axis.csv``
angles    spindle angle histograms with the random-          ``angles.csv`` (``airwayimg
          orientation null, KS tests                         angles``)
model     L/H and fraction elongated against the step, the   ``model/`` (``airwayimg model
          final tissue, measured vs modelled division        --out DIR/model``)
          angles in the same 0-90 degree bins
========  =================================================  ==============================

A missing optional file is reported in its section as ``absent: <file> (run ... to add
it)``, never as an error; only a folder without ``geometry.json`` and ``axis.csv`` is
rejected.  Every figure is embedded in the HTML as a ``data:image/png;base64,`` URI (no
link to any local file) and also written as a PNG into ``<html stem>_figures/`` beside
it; all files are published together (:class:`airwayimg.io.OutputBatch`).

Choices
-------
- Stage panels are the PNGs ``process --qc`` wrote (paths in ``geometry.json``
  ``outputs['qc']``, or ``qc_slice_*.png`` in the folder or its ``qc/``).  They are
  not regenerated from the input stack: that would re-run the stack-level pipeline
  (minutes on a 512x512x100 stack, and with today's defaults rather than the recorded
  ones), so without them the section says absent with the hint ``--qc``.
- The 3-D rendering runs pyvista in a child Python process (``sys.executable``), so a
  machine without a usable OpenGL (where VTK may abort the process) only loses that
  figure: the section then says "unavailable" with the reason.
- The axis figure is recomputed with :func:`~airwayimg.reconstruct.axis.minwidth_axis`
  from every apical loop of ``contours.csv`` (the process run used the largest lumen
  component only, so the minimal width may differ slightly; both are tabulated).
"""

from __future__ import annotations

import base64
import html
import io as _stdio
import json
import math
import os
import subprocess
import sys
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from .errors import AirwayImgError, ParameterError

__all__ = [
    "SECTION_IDS",
    "SECTION_TITLES",
    "Report",
    "ReportFigure",
    "ReportResult",
    "Section",
    "build_report",
    "collect_report",
    "division_angles_figure",
    "profile_figure",
    "report_html",
    "timeseries_csv_figure",
]

#: Section ids of the HTML, in order.
SECTION_IDS = ("input", "stages", "surfaces", "axis", "profile", "angles", "model")

#: Heading of each section.
SECTION_TITLES = {
    "input": "Input and parameters",
    "stages": "Stage panels",
    "surfaces": "Apical and basal surfaces (3-D)",
    "axis": "Central axis (minimal-width construction)",
    "profile": "Lumen radius and wall thickness along the axis",
    "angles": "Spindle angles",
    "model": "Tissue model",
}

#: Bins (degrees) of the measured-vs-modelled division angle comparison.
DIVISION_BINS_DEG = np.arange(0.0, 90.0 + 1e-9, 10.0)


# ----------------------------------------------------------------------------- results
@dataclass
class ReportFigure:
    """One figure of the report as PNG bytes.

    Attributes
    ----------
    name : str
        File name in the figures folder (``surfaces_3d.png``).
    png : bytes
        The encoded image.
    caption : str
    """

    name: str
    png: bytes
    caption: str = ""


@dataclass
class Section:
    """One section of the report.

    Attributes
    ----------
    id : str
        One of :data:`SECTION_IDS`.
    title : str
    tables : list of (str, DataFrame)
        Titled tables of numbers.
    figures : list of ReportFigure
    absent : list of str
        What is missing, as ``"absent: <file> (run ... to add it)"`` or
        ``"unavailable: <reason>"``.
    notes : list of str
        Free text shown under the heading.
    """

    id: str
    title: str
    tables: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    absent: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def present(self) -> bool:
        """True when the section shows at least one figure or table."""
        return bool(self.tables or self.figures)


@dataclass
class Report:
    """Everything of one report, before it is written.

    Attributes
    ----------
    process_dir : Path
    sections : list of Section
        In :data:`SECTION_IDS` order.
    """

    process_dir: Path
    sections: list

    def section(self, sid: str) -> Section:
        """The section with id ``sid``."""
        for s in self.sections:
            if s.id == sid:
                return s
        raise KeyError(sid)

    @property
    def figures(self) -> list:
        return [f for s in self.sections for f in s.figures]


@dataclass
class ReportResult:
    """What :func:`build_report` wrote.

    Attributes
    ----------
    html_path : Path
    figure_paths : dict of str -> Path
        Figure file name -> PNG written beside the HTML.
    present : list of str
        Section ids that show at least one figure or table.
    absent : dict of str -> list of str
        Section id -> what is missing or unavailable there (sections that are
        complete are not listed).
    report : Report
    """

    html_path: Path
    figure_paths: dict
    present: list
    absent: dict
    report: Report


# ----------------------------------------------------------------------------- helpers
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


def _read_csv(path: Path, need=()):
    """A CSV with the columns ``need``, or (None, reason)."""
    try:
        df = pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        return None, f"unavailable: {path.name} could not be read ({exc})"
    missing = [c for c in need if c not in df.columns]
    if missing:
        return None, f"unavailable: {path.name} lacks column(s) {', '.join(missing)}"
    return df, None


def _read_json(path: Path):
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        return None, f"unavailable: {path.name} could not be read ({exc})"
    if not isinstance(data, dict):
        return None, f"unavailable: {path.name} is not a JSON object"
    return data, None


def _locate(d: Path, recorded) -> Path | None:
    """A file recorded in geometry.json ``outputs``: as recorded, else by name in ``d``."""
    if not recorded:
        return None
    p = Path(recorded)
    for cand in (p, d / p.name, d / p.parent.name / p.name):
        if cand.is_file():
            return cand
    return None


def _flatten(prefix, obj, out):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out.append((prefix, obj))
    return out


def _finite(a) -> np.ndarray:
    a = pd.to_numeric(pd.Series(a), errors="coerce").to_numpy(float)
    return a[np.isfinite(a)]


def _stats_rows(name, a):
    a = _finite(a)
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


# ----------------------------------------------------------------------------- figures
def profile_figure(axis_frame):
    """Lumen (and outer) radius and wall thickness against arc length, with medians.

    Parameters
    ----------
    axis_frame : DataFrame
        ``axis.csv`` (columns ``s_um``, ``lumen_radius_um``, ``outer_radius_um``;
        ``wall_thickness_um`` is derived when absent).

    Returns
    -------
    matplotlib.figure.Figure
        Two panels sharing s (um): radii on top, wall thickness below; dashed
        lines at the medians (NaN stations ignored).

    Examples
    --------
    >>> import pandas as pd
    >>> f = profile_figure(pd.DataFrame({"s_um": [0.0, 2.0], "lumen_radius_um": [3.0, 4.0],
    ...                                  "outer_radius_um": [5.0, 7.0]}))
    >>> len(f.axes)
    2
    """
    from matplotlib.figure import Figure

    df = axis_frame
    s = pd.to_numeric(df["s_um"], errors="coerce").to_numpy(float)
    r_in = pd.to_numeric(df["lumen_radius_um"], errors="coerce").to_numpy(float)
    r_out = (
        pd.to_numeric(df["outer_radius_um"], errors="coerce").to_numpy(float)
        if "outer_radius_um" in df
        else np.full(len(df), np.nan)
    )
    wall = (
        pd.to_numeric(df["wall_thickness_um"], errors="coerce").to_numpy(float)
        if "wall_thickness_um" in df
        else r_out - r_in
    )
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for ax, y, colour, label in (
        (ax1, r_in, "tab:orange", "lumen radius"),
        (ax1, r_out, "tab:blue", "outer radius"),
        (ax2, wall, "tab:green", "wall thickness"),
    ):
        ok = np.isfinite(y) & np.isfinite(s)
        if not ok.any():
            continue
        med = float(np.median(y[ok]))
        ax.plot(s[ok], y[ok], color=colour, lw=1.5, label=label)
        ax.axhline(med, color=colour, ls="--", lw=1.0, label=f"median {label} {med:.2f} um")
    ax1.set_ylabel("radius (um)")
    ax2.set_ylabel("wall thickness (um)")
    ax2.set_xlabel("arc length along the axis s (um)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    ax1.set_ylim(bottom=0)
    ax2.set_ylim(bottom=0)
    return fig


def timeseries_csv_figure(timeseries, *, q0: float = 1.53, label: str | None = None):
    """L/H and the fraction of elongated cells against the step, from ``timeseries.csv``.

    The file-based twin of :func:`airwayimg.model.figures.timeseries_figure`.

    Parameters
    ----------
    timeseries : DataFrame
        Columns ``step``, ``L_over_H``, ``fraction_elongated``.
    q0 : float
        Elongation threshold of the run (for the axis label).
    label : str, optional
        Legend label (e.g. the division mode).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    ts = timeseries
    fig = Figure(figsize=(7.5, 5.5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    step = pd.to_numeric(ts["step"], errors="coerce").to_numpy(float)
    ax1.plot(
        step,
        pd.to_numeric(ts["L_over_H"], errors="coerce"),
        color="tab:purple",
        label=label or "model",
    )
    ax2.plot(
        step,
        pd.to_numeric(ts["fraction_elongated"], errors="coerce"),
        color="tab:red",
        label=label or "model",
    )
    ax1.set_ylabel("L / H")
    ax2.set_ylabel(f"fraction elongated (q > {q0:g})")
    ax2.set_xlabel("time step")
    ax2.set_ylim(0, 1)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return fig


def _bin_fractions(a, edges):
    a = _finite(a)
    if a.size == 0:
        return np.full(len(edges) - 1, np.nan)
    counts, _ = np.histogram(np.clip(a, edges[0], edges[-1]), bins=edges)
    return counts / a.size


def division_angles_figure(measured, modelled, *, bins_deg=DIVISION_BINS_DEG):
    """Measured spindle angles and modelled division angles side by side in the same bins.

    Parameters
    ----------
    measured : dict of str -> array_like of float
        Label -> measured angles in degrees in [0, 90] (e.g. ``in_plane_angle_deg``
        and ``angle_to_axis_deg`` of ``angles.csv``); may be empty.
    modelled : array_like of float
        ``division_to_axis_deg`` of the model's ``divisions.csv``, degrees in [0, 90].
    bins_deg : (B + 1,) array_like of float
        Common bin edges (default 0, 10, ..., 90).

    Returns
    -------
    matplotlib.figure.Figure
        Grouped bars of the fraction of each sample per bin, with the uniform
        fraction (in-plane null of a random spindle / random-mode division) dashed.

    Examples
    --------
    >>> f = division_angles_figure({"in-plane": [5.0, 45.0]}, [10.0, 80.0, 85.0])
    >>> len(f.axes)
    1
    """
    from matplotlib.figure import Figure

    edges = np.asarray(bins_deg, float)
    series = [(lbl, np.asarray(_finite(v))) for lbl, v in measured.items()]
    series.append(("model: division to axis", np.asarray(_finite(modelled))))
    colours = ["#4c72b0", "#8fb0de", "#dd8452"]
    width = np.diff(edges)
    centres = edges[:-1] + width / 2
    k = len(series)
    bw = width / (k + 0.5)
    fig = Figure(figsize=(8.0, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    for i, (lbl, a) in enumerate(series):
        frac = _bin_fractions(a, edges)
        if a.size == 0:
            continue
        ax.bar(
            centres + (i - (k - 1) / 2) * bw,
            frac,
            width=bw,
            color=colours[i % len(colours)],
            edgecolor="white",
            label=f"{lbl} (n={a.size})",
        )
    ax.plot(
        edges,
        np.full(len(edges), 1.0 / (len(edges) - 1)),
        color="#c44e52",
        ls="--",
        lw=1.5,
        label="uniform (random in-plane orientation)",
    )
    ax.set_xlim(edges[0], edges[-1])
    ax.set_xticks(edges)
    ax.set_xlabel("angle to the tube axis (deg)")
    ax.set_ylabel("fraction per bin")
    ax.set_title("measured spindles vs modelled divisions (same bins)", fontsize=10)
    ax.legend(fontsize=8, loc="best")
    ax.grid(axis="y", alpha=0.3)
    return fig


def _compose_image(img, title):
    """A rendered RGB image inside a matplotlib Figure with a title."""
    from matplotlib.figure import Figure

    h, w = img.shape[:2]
    fig = Figure(figsize=(w / 100.0, h / 100.0 + 0.4), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(img)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    return fig


# ----------------------------------------------------------------------------- 3-D rendering
_RENDER_CHILD = "from airwayimg.report import _render_main; _render_main()"


def _render_scene(spec: dict):
    """Render the surfaces (or contour polylines) and the axis with pyvista; RGB images."""
    import meshio
    import pyvista as pv

    try:  # silence VTK's own logger (goes to stderr, not Python warnings)
        from vtkmodules.vtkCommonCore import vtkLogger, vtkObject

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
        vtkObject.GlobalWarningDisplayOff()
    except (ImportError, AttributeError):  # pragma: no cover - older VTK: keep its messages
        vtkLogger = None
    pv.OFF_SCREEN = True
    actors = []  # (dataset, kwargs)
    if spec.get("mesh"):
        m = meshio.read(spec["mesh"])
        tri, lab = [], []
        surf = m.cell_data.get("surface")
        for i, block in enumerate(m.cells):
            if block.type != "triangle":
                continue
            tri.append(block.data)
            lab.append(
                np.asarray(surf[i]).ravel() if surf is not None else np.zeros(len(block.data), int)
            )
        if not tri:
            raise RuntimeError(f"{spec['mesh']} holds no triangles")
        tri, lab = np.concatenate(tri), np.concatenate(lab)
        pts = np.asarray(m.points, float)[:, :3]
        for value, kw in (
            (1, {"color": "#e8743b", "opacity": 0.55}),
            (2, {"color": "#4c72b0", "opacity": 0.25}),
            (0, {"color": "#bbbbbb", "opacity": 1.0}),
        ):
            sel = tri[lab == value]
            if len(sel):
                faces = np.column_stack([np.full(len(sel), 3), sel]).ravel()
                actors.append((pv.PolyData(pts, faces), dict(kw, smooth_shading=True)))
    else:
        cont = pd.read_csv(spec["contours"])
        cont = cont.sort_values(["z_index", "loop_id", "point_index"], kind="stable")
        for kind, colour in (("apical", "#e8743b"), ("basal", "#4c72b0")):
            lines, pts, n0 = [], [], 0
            for _, g in cont[cont["kind"] == kind].groupby(["z_index", "loop_id"]):
                xyz = np.column_stack([g["x_um"], g["y_um"], g["z_um"]]).astype(float)
                if len(xyz) < 2:
                    continue
                pts.append(xyz)
                idx = list(range(n0, n0 + len(xyz))) + [n0]
                lines.extend([len(idx)] + idx)
                n0 += len(xyz)
            if pts:
                poly = pv.PolyData(np.vstack(pts), lines=np.asarray(lines))
                actors.append(
                    (
                        poly,
                        {
                            "color": colour,
                            "line_width": 1.0,
                            "opacity": 0.8 if kind == "apical" else 0.3,
                        },
                    )
                )
    ax = pd.read_csv(spec["axis"])
    apts = ax[["x_um", "y_um", "z_um"]].to_numpy(float)
    if len(apts) >= 2:
        span = float(np.ptp(apts, axis=0).max()) if len(apts) else 1.0
        line = pv.lines_from_points(apts).tube(radius=max(0.006 * span, 0.5))
        actors.append((line, {"color": "black"}))
    w, h = spec.get("window_size", (900, 700))
    images = []
    for view in ("iso", "xy"):
        p = pv.Plotter(off_screen=True, window_size=(int(w), int(h)))
        p.set_background("white")
        for ds, kw in actors:
            p.add_mesh(ds, **kw)
        if view == "iso":
            p.view_isometric()
        else:  # seen from -z with y down: x right, y down, as the image is shown
            p.view_xy(negative=True)
            p.camera.up = (0.0, -1.0, 0.0)
        p.reset_camera()
        p.camera.zoom(1.1)
        p.add_axes(color="black")
        images.append(np.asarray(p.screenshot(return_img=True))[..., :3].copy())
        p.close()
    return images


def _render_main():
    """Child-process entry: JSON spec on stdin, one .npz of the images on stdout."""
    spec = json.loads(sys.stdin.read())
    images = _render_scene(spec)
    buf = _stdio.BytesIO()
    np.savez_compressed(buf, *images)
    sys.stdout.buffer.write(buf.getvalue())
    sys.stdout.buffer.flush()


def _render_surfaces(spec: dict, timeout_s: float):
    """Run :func:`_render_scene` in a child process; (images, None) or (None, reason)."""
    env = dict(os.environ, PYVISTA_OFF_SCREEN="true")
    # the child must import this very package, installed or not
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _RENDER_CHILD],
            input=json.dumps(spec).encode(),
            capture_output=True,
            timeout=timeout_s,
            env=env,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return None, f"the pyvista rendering did not finish within {timeout_s:g} s"
    except OSError as exc:
        return None, f"the pyvista rendering could not start ({exc})"
    if proc.returncode != 0 or not proc.stdout:
        err = proc.stderr.decode("utf-8", "replace").strip().splitlines()
        tail = next((ln for ln in reversed(err) if ln.strip()), f"exit status {proc.returncode}")
        return None, f"the pyvista rendering failed ({tail.strip()[:300]})"
    try:
        with np.load(_stdio.BytesIO(proc.stdout)) as z:
            images = [z[k] for k in sorted(z.files, key=lambda s: int(s.split("_")[-1]))]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        return None, f"the pyvista rendering returned no image ({exc})"
    return images, None


# ----------------------------------------------------------------------------- sections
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
    rec = geometry.get("outputs", {}).get("qc") or []
    if isinstance(rec, str):
        rec = [rec]
    found = [p for p in (_locate(d, r) for r in rec) if p is not None]
    if not found:
        found = sorted(set(d.glob("qc_slice_*.png")) | set(d.glob("qc/qc_slice_*.png")))
    return found


def _section_stages(d, geometry):
    s = Section("stages", SECTION_TITLES["stages"])
    qc = _qc_paths(d, geometry)
    tv = _finite(geometry.get("threshold_values", []))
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
    mesh = _locate(d, geometry.get("outputs", {}).get("mesh"))
    contours = d / "contours.csv"
    rows.append(
        (
            "rendered from",
            mesh.name
            if mesh is not None
            else ("contours.csv (polylines)" if contours.is_file() else "nothing"),
        )
    )
    s.tables.append(("Surfaces", _kv(rows)))
    if mesh is None:
        s.absent.append(
            f"absent: the mesh (re-run `airwayimg process ... --out {d} --export "
            f"{d / 'mesh.vtu'}` to add it); the contours are drawn as polylines instead"
            if contours.is_file()
            else f"absent: the mesh and contours.csv (re-run `airwayimg process ... --out "
            f"{d} --export {d / 'mesh.vtu'}` to add them)"
        )
        if not contours.is_file():
            return s
    if not render_3d:
        s.absent.append("unavailable: 3-D rendering switched off (render_3d=False)")
        return s
    spec = {
        "mesh": str(mesh) if mesh is not None else None,
        "contours": str(contours),
        "axis": str(d / "axis.csv"),
        "window_size": [900, 700],
    }
    images, reason = _render_surfaces(spec, timeout_s)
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
        fig = _compose_image(
            img, f"{what}: apical orange, basal blue (translucent), axis black - {view}"
        )
        s.figures.append(
            ReportFigure(
                name,
                _fig_png(fig, dpi=100),
                f"3-D rendering (pyvista, off-screen) of the {what} and the central axis, {view}.",
            )
        )
    return s


def _loops_from_contours(cont, vox, n_slices):
    from .reconstruct.types import Loop

    _dz, dy, dx = (float(v) for v in vox)
    df = cont[cont["kind"].astype(str).str.strip().str.lower() == "apical"]
    if "point_index" in df.columns:
        df = df.sort_values(["z_index", "loop_id", "point_index"], kind="stable")
    zmax = int(df["z_index"].max()) + 1 if len(df) else 0
    loops = [[] for _ in range(max(int(n_slices or 0), zmax))]
    for (z, _lid), g in df.groupby(["z_index", "loop_id"], sort=True):
        rc = np.column_stack([g["y_um"].to_numpy(float) / dy, g["x_um"].to_numpy(float) / dx])
        if "on_border" in g:
            ob = g["on_border"].astype(str).str.strip().str.lower().isin(["true", "1"]).to_numpy()
        else:
            ob = np.zeros(len(g), bool)
        if len(rc) >= 3:
            loops[int(z)].append(Loop(points_rc=rc, kind="apical", on_border=ob))
    return loops


def _section_axis(d, geometry, axis):
    from .reconstruct.axis import axis_figure, loops_xy_um, minwidth_axis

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
    if not cpath.is_file():
        s.tables.append(("Axis", _kv(rows)))
        s.absent.append(
            f"absent: contours.csv (re-run `airwayimg process ... --out {d}` to add "
            "it); the minimal-width figure needs the apical contours"
        )
        return s
    cont, reason = _read_csv(cpath, ("z_index", "loop_id", "kind", "x_um", "y_um"))
    if cont is None:
        s.tables.append(("Axis", _kv(rows)))
        s.absent.append(reason)
        return s
    vox = geometry["voxel_size_um"]
    spacing = float(geometry.get("parameters", {}).get("axis", {}).get("spacing_um", 2.0))
    loops = _loops_from_contours(cont, vox, (geometry.get("stack_shape") or [0])[0])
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
    fig = axis_figure(mw, loops_xy_um(loops, vox), axis=axis)
    s.figures.append(
        ReportFigure(
            "axis.png",
            _fig_png(fig),
            "Projected apical contours (blue), the two parallel lines of "
            "minimal separation (black), the cutting lines perpendicular to "
            "them (dashed), the minimal-width axis points (pink asterisks) and "
            f"the {axis.method} axis of axis.csv (green).",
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
            "against the arc length s along the axis; dashed: medians.",
        )
    )
    return s


def _angles_hint(d):
    return f"run `airwayimg angles {d} SPINDLES.csv` to add it"


def _section_angles(d):
    from . import spindles as sp

    s = Section("angles", SECTION_TITLES["angles"])
    path = d / "angles.csv"
    if not path.is_file():
        s.absent.append(f"absent: angles.csv ({_angles_hint(d)})")
        return s, None
    angles, reason = _read_csv(path, sp.ANGLE_NAMES)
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


def _section_model(d, angles):
    s = Section("model", SECTION_TITLES["model"])
    md = d / "model"
    hint = f"run `airwayimg model --geometry {d / 'geometry.json'} --out {md}` to add it"
    if not md.is_dir():
        s.absent.append(f"absent: the model folder {md.name}/ ({hint})")
        return s
    summary, _ = (
        _read_json(md / "summary.json") if (md / "summary.json").is_file() else (None, None)
    )
    params = (summary or {}).get("parameters", {})
    q0 = float(params.get("q0", 1.53))
    ts = None
    if (md / "timeseries.csv").is_file():
        ts, reason = _read_csv(md / "timeseries.csv", ("step", "L_over_H", "fraction_elongated"))
        if ts is None:
            s.absent.append(reason)
    else:
        s.absent.append(f"absent: model/timeseries.csv ({hint})")
    div = None
    if (md / "divisions.csv").is_file():
        div, reason = _read_csv(md / "divisions.csv", ("division_to_axis_deg",))
        if div is None:
            s.absent.append(reason)
    else:
        s.absent.append(f"absent: model/divisions.csv ({hint})")
    if summary is None and not (md / "summary.json").is_file():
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
    if (md / "comparison.csv").is_file():
        comp, reason = _read_csv(md / "comparison.csv", ("mode",))
        if comp is not None:
            s.tables.append(("Oriented vs random division (comparison.csv)", comp.map(_num)))
    if ts is not None:
        fig = timeseries_csv_figure(ts, q0=q0, label=params.get("mode"))
        s.figures.append(
            ReportFigure(
                "model_timeseries.png",
                _fig_png(fig),
                "Model time series (timeseries.csv): tube elongation L/H and "
                f"the fraction of elongated cells (q > {q0:g}) against the step.",
            )
        )
    tissue = md / "tissue_final.png"
    if tissue.is_file():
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
            a = _finite(a)
            fr = _bin_fractions(a, np.array([0.0, 30.0, 60.0, 90.0]))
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
        m_in, m_mod = _finite(measured.get("measured: in-plane angle", [])), _finite(model_a)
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


# ----------------------------------------------------------------------------- assemble
def collect_report(
    process_dir, *, render_3d: bool = True, render_timeout_s: float = 300.0, progress=None
) -> Report:
    """Build every section (tables and PNG figures) of the report of a folder; writes nothing.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (``geometry.json`` and ``axis.csv``
        required; ``contours.csv``, the mesh, QC panels, ``angles.csv`` and
        ``model/`` optional).
    render_3d : bool
        Render the 3-D surfaces with pyvista (off-screen, in a child process).
    render_timeout_s : float
        Seconds the rendering may take before it is reported unavailable.
    progress : callable(done, total), optional

    Returns
    -------
    Report

    Raises
    ------
    AirwayImgError
        The folder is not a process output folder (named file missing or malformed).
    """
    from . import spindles as sp

    d = Path(process_dir)
    axis, geometry, _ = sp.read_process_dir(d)  # validates the folder; one-sentence errors
    axis_frame = pd.read_csv(d / "axis.csv")
    if "s_um" not in axis_frame.columns:
        axis_frame["s_um"] = axis.s_um
    files = {
        "geometry.json": True,
        "axis.csv": True,
        "contours.csv": (d / "contours.csv").is_file(),
        "mesh": _locate(d, geometry.get("outputs", {}).get("mesh")) is not None,
        "QC panels": bool(_qc_paths(d, geometry)),
        "angles.csv": (d / "angles.csv").is_file(),
        "model/": (d / "model").is_dir(),
    }
    total = len(SECTION_IDS)
    done = 0

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    sections = [_section_input(d, geometry, files)]
    tick()
    sections.append(_section_stages(d, geometry))
    tick()
    sections.append(_section_surfaces(d, geometry, render_3d, render_timeout_s))
    tick()
    sections.append(_section_axis(d, geometry, axis))
    tick()
    sections.append(_section_profile(d, axis_frame))
    tick()
    ang_section, angles = _section_angles(d)
    sections.append(ang_section)
    tick()
    sections.append(_section_model(d, angles))
    tick()
    return Report(process_dir=d, sections=sections)


_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}
h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}
h3{font-size:1em;margin:1.2em 0 .4em}
table{border-collapse:collapse;font-size:.85em;margin:.4em 0 1em}
th,td{border:1px solid #ccc;padding:.2em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}
.absent{color:#8a4b00;background:#fff4e5;border-left:4px solid #f0a030;padding:.3em .6em}
.status-present{color:#1a7f37}.status-absent{color:#8a4b00}.status-partial{color:#7a6a00}
nav ul{columns:2}code{background:#f3f3f3;padding:0 .2em}
"""


def _table_html(df: pd.DataFrame) -> str:
    out = ["<table><thead><tr>"]
    out += [f"<th>{html.escape(str(c))}</th>" for c in df.columns]
    out.append("</tr></thead><tbody>")
    for row in df.itertuples(index=False):
        out.append("<tr>")
        for v in row:
            cls = ' class="num"' if isinstance(v, (int, float, np.integer, np.floating)) else ""
            out.append(f"<td{cls}>{html.escape(str(v))}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _inline_code(text: str) -> str:
    """Escape ``text``; spans between backticks become <code>."""
    parts = str(text).split("`")
    return "".join(
        f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts)
    )


def _status(s: Section) -> str:
    return "present" if s.present and not s.absent else ("partial" if s.present else "absent")


def report_html(report: Report) -> str:
    """The report as one self-contained HTML page (figures as PNG data URIs, no JS).

    Parameters
    ----------
    report : Report

    Returns
    -------
    str
        HTML5 text; every section is a ``<section id="...">`` with an id of
        :data:`SECTION_IDS`; images only as ``data:image/png;base64,`` sources.
    """
    d = report.process_dir
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>airwayimg report: {html.escape(d.name or str(d))}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>airwayimg report: {html.escape(d.name or str(d))}</h1>",
        (
            f"<p>Built by airwayimg {html.escape(__version__)} from the files of the folder "
            f"<code>{html.escape(str(d))}</code>. Coordinates in um: x = column x dx, "
            "y = row x dy, z = slice x dz (the centre of the first voxel is the origin).</p>"
        ),
        "<nav><ul>",
    ]
    for s in report.sections:
        st = _status(s)
        out.append(
            f'<li><a href="#{s.id}">{html.escape(s.title)}</a> '
            f'<span class="status-{st}">({st})</span></li>'
        )
    out.append("</ul></nav>")
    for s in report.sections:
        out.append(f'<section id="{s.id}"><h2>{html.escape(s.title)}</h2>')
        for msg in s.absent:
            out.append(f'<p class="absent">{_inline_code(msg)}</p>')
        for note in s.notes:
            out.append(f"<p>{_inline_code(note)}</p>")
        for title, df in s.tables:
            out.append(f"<h3>{html.escape(title)}</h3>")
            out.append(_table_html(df))
        for f in s.figures:
            b64 = base64.b64encode(f.png).decode("ascii")
            out.append(
                f'<figure><img alt="{html.escape(f.name)}" '
                f'src="data:image/png;base64,{b64}">'
                f"<figcaption>{html.escape(f.caption)} "
                f"(<code>{html.escape(f.name)}</code>)</figcaption></figure>"
            )
        out.append("</section>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def build_report(
    process_dir,
    *,
    output=None,
    render_3d: bool = True,
    render_timeout_s: float = 300.0,
    progress=None,
) -> ReportResult:
    """Write the HTML report of a process folder and its figures as PNGs beside it.

    Parameters
    ----------
    process_dir : str or Path
        Output folder of ``airwayimg process`` (may also hold ``angles.csv`` and a
        ``model/`` folder).
    output : str or Path, optional
        HTML file (``.html`` or ``.htm``); default ``process_dir/report.html``. The
        figures go to ``<stem>_figures/`` beside it.
    render_3d : bool
        Render the 3-D surfaces with pyvista (off-screen).
    render_timeout_s : float
        Seconds the 3-D rendering may take.
    progress : callable(done, total), optional

    Returns
    -------
    ReportResult

    Raises
    ------
    AirwayImgError
        Not a process folder (no ``geometry.json`` / ``axis.csv``, or malformed).
    ParameterError
        ``output`` does not end in .html/.htm.

    Notes
    -----
    Files are published all together (:class:`airwayimg.io.OutputBatch`): on an
    error nothing is written. PNGs left in the figures folder by an earlier report
    and not produced now are not deleted.
    """
    from .io import OutputBatch, write_bytes

    d = Path(process_dir)
    out = Path(output) if output is not None else d / "report.html"
    if out.suffix.lower() not in (".html", ".htm"):
        raise ParameterError(f"report: output {out} must end in .html or .htm")
    if out.is_dir():
        raise ParameterError(f"report: output {out} is a folder; give an .html file name")
    report = collect_report(
        d, render_3d=render_3d, render_timeout_s=render_timeout_s, progress=progress
    )
    text = report_html(report)
    fig_dir = out.with_name(out.stem + "_figures")
    paths = {}
    with OutputBatch() as batch:
        for f in report.figures:
            paths[f.name] = fig_dir / f.name
            write_bytes(f.png, batch.path(paths[f.name]))
        write_bytes(text.encode("utf-8"), batch.path(out))
    return ReportResult(
        html_path=out,
        figure_paths=paths,
        present=[s.id for s in report.sections if s.present],
        absent={s.id: list(s.absent) for s in report.sections if s.absent},
        report=report,
    )
