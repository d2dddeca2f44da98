"""Render a process folder in a headless napari viewer and save the canvas as PNG.

The README's napari picture is made with::

    xvfb-run -a -s "-screen 0 1280x1024x24" \\
        python -m airwayimg.napari_plugin.screenshot docs/napari.png

which builds a synthetic tilted tube with spindles, runs ``process`` and ``angles`` on it in a
temporary folder, opens that folder with the plugin's reader and saves the 3-D view. Give a
process folder as second argument to render that one instead. It needs a display (Xvfb): the
window is shown on it, since napari renders nothing into a canvas that was never shown.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

__all__ = ["render_process_folder", "make_example_folder", "main"]


def make_example_folder(root) -> Path:
    """A process folder of a synthetic tilted tube with six spindles measured (``angles``)."""
    from ..cli import main as cli
    from ..io import write_stack_tiff
    from ..synthetic import make_spindles, make_synthetic_stack

    root = Path(root)
    voxel = (2.0, 0.8, 0.8)
    syn = make_synthetic_stack("tilted", shape=(30, 144, 176), voxel_size_um=voxel,
                               angle_deg=30, azimuth_deg=35, seed=5)
    tif = write_stack_tiff(root / "tube.tif", syn.image, voxel_size_um=voxel)
    out = root / "tube_airwayimg"
    if cli(["process", str(tif), "--out", str(out), "--quiet"]) != 0:
        raise RuntimeError("process failed on the synthetic tube")
    poles, _ = make_spindles(syn, n=8, seed=2)
    poles.to_csv(root / "poles.csv", index=False)
    if cli(["angles", str(out), str(root / "poles.csv"), "--quiet"]) != 0:
        raise RuntimeError("angles failed on the synthetic spindles")
    return out


def render_process_folder(folder, png, *, viewer=None, size=(900, 650)):
    """Open ``folder`` with the plugin's reader in a napari viewer, show it in 3-D, save PNG.

    Parameters
    ----------
    folder : str or Path
        An ``airwayimg process`` folder.
    png : str or Path
        Where to write the canvas screenshot.
    viewer : napari.Viewer, optional
        Use this viewer (tests pass ``make_napari_viewer(show=True)``); default a new one,
        shown (on the virtual display) and closed afterwards.
    size : (int, int)
        Canvas width and height in pixels.

    Returns
    -------
    (H, W, 4) ndarray of uint8
        The screenshot.
    """
    import napari

    from ..io import write_rgba_png

    own = viewer is None
    if own:
        viewer = napari.Viewer(show=True)
    try:
        viewer.open(str(folder), plugin="airwayimg")
        for name in ("contours",):
            if name in viewer.layers:
                viewer.layers[name].visible = False
        image = next((ly for ly in viewer.layers if ly._type_string == "image"), None)
        if image is not None:
            image.rendering = "mip"
            image.opacity = 0.5
        if "basal surface" in viewer.layers:
            viewer.layers["basal surface"].opacity = 0.2
        for name in ("spindles", "spindle angles", "axis"):  # drawn over the surfaces
            if name in viewer.layers:
                viewer.layers[name].blending = "translucent_no_depth"
        if "spindle angles" in viewer.layers:
            viewer.layers["spindle angles"].edge_width = 3.0
        viewer.dims.ndisplay = 3
        viewer.reset_view()
        camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera
        camera.angles = (0.0, -35.0, 60.0)
        shot = viewer.screenshot(size=(size[1], size[0]), canvas_only=True, flash=False)
    finally:
        if own:
            viewer.close()
    write_rgba_png(shot, png)
    return shot


def main(argv=None) -> int:
    """``python -m airwayimg.napari_plugin.screenshot OUT.png [PROCESS_DIR]``."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or len(argv) > 2:
        print(__doc__, file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(argv[1]) if len(argv) == 2 else make_example_folder(tmp)
        render_process_folder(folder, argv[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
