"""3-D rendering of the surfaces (or contour polylines) and the axis, off-screen.

pyvista runs in a child Python process (``sys.executable``), so a machine without a
usable OpenGL (where VTK may abort the process) only loses this figure: the caller
then reports the section "unavailable" with the reason.
"""

from __future__ import annotations

import io as _stdio
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from ..reconstruct.contours import loops_from_frame

__all__ = ["compose_image", "render_surfaces"]

def compose_image(img, title) -> Figure:
    """A rendered RGB image inside a matplotlib Figure with a title."""
    h, w = img.shape[:2]
    fig = Figure(figsize=(w / 100.0, h / 100.0 + 0.4), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(img)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    return fig


_RENDER_CHILD = "from airwayimg.report.render import _render_main; _render_main()"


def _render_scene(spec: dict):
    """Render the surfaces (or contour polylines) and the axis with pyvista; RGB images."""
    import meshio
    import pyvista as pv

    try:  # silence VTK's own logger (goes to stderr, not Python warnings)
        from vtkmodules.vtkCommonCore import vtkLogger, vtkObject

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
        vtkObject.GlobalWarningDisplayOff()
    except (ImportError, AttributeError):  # pragma: no cover - older VTK: keep its messages
        pass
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
        dz, dy, dx = spec["voxel_size_um"]
        loops = loops_from_frame(pd.read_csv(spec["contours"]), voxel_size_um=(dz, dy, dx))
        for kind, colour in (("apical", "#e8743b"), ("basal", "#4c72b0")):
            lines, pts, n0 = [], [], 0
            for z, row in enumerate(loops):
                for lp in row:
                    if lp.kind != kind:
                        continue
                    xy = lp.xy_um((dy, dx))
                    pts.append(np.column_stack([xy, np.full(len(xy), z * dz)]))
            for xyz in pts:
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
    bid = ax["branch_id"].to_numpy(int) if "branch_id" in ax else np.zeros(len(ax), int)
    several = len(np.unique(bid)) > 1
    if len(apts) >= 2:
        from ..reconstruct.figures import branch_colour

        span = float(np.ptp(apts, axis=0).max())
        for b in np.unique(bid):  # one line per branch (a tree's in its branch colours)
            pts = apts[bid == b]
            if len(pts) < 2:
                continue
            line = pv.lines_from_points(pts).tube(radius=max(0.006 * span, 0.5))
            actors.append((line, {"color": branch_colour(b) if several else "black"}))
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


def render_surfaces(spec: dict, timeout_s: float):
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
