"""``airwayimg demo``: every command on the bundled synthetic sample.

The demo is a scripted run of the command line (process, angles, model, report),
so what it shows is exactly what a user gets from the same commands.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SAMPLE_SYNTH_ARGS", "find_sample", "demo_commands", "DEMO_FILES"]

#: ``airwayimg synth`` arguments that made ``sample_synthetic/`` (see its README).
SAMPLE_SYNTH_ARGS = [
    "--geometry", "banana", "--shape", "48", "512", "512", "--voxel-size", "2", "0.8", "0.8",
    "--noise", "0", "--noise-model", "poisson", "--background", "0.005", "--photons", "60",
    "--seed", "0",
]  # fmt: skip

#: What each demo output is, for the listing the demo prints.
DEMO_FILES = [
    ("process/contours.csv", "apical and basal contour points of every slice (um)"),
    (
        "process/axis.csv",
        "central-axis stations: arc length, position, tangent, radii, circumferences",
    ),
    ("process/geometry.json", "tube measurements and every parameter used"),
    ("process/surfaces.vtu", "apical + basal surfaces and the axis (every process run)"),
    ("process/mesh.vtu", "apical + basal surfaces and the axis, for ParaView / napari / pyvista"),
    ("process/qc/", "per-stage panels of three slices (raw ... contours)"),
    ("process/angles.csv", "each spindle's angle to the axis, in-plane angle and tilt"),
    ("process/angles_summary.json", "angle statistics and the tests against random orientation"),
    ("process/angles.png", "angle histograms with the random-orientation null"),
    (
        "process/model/",
        "tissue model run on the measured geometry (time series, divisions, final cells)",
    ),
    ("process/report.html", "everything above in one self-contained HTML report"),
]


def find_sample(start=None) -> Path | None:
    """Return the bundled ``sample_synthetic/`` folder, or None if it is not there.

    Looks in the current folder and beside the package source (a clone or an
    editable install).
    """
    here = Path.cwd() if start is None else Path(start)
    for base in (here, Path(__file__).resolve().parent.parent):
        cand = base / "sample_synthetic"
        if (cand / "stack.tif").is_file() and (cand / "spindles.csv").is_file():
            return cand
    return None


def demo_commands(out_dir, sample_dir, *, quiet: bool = True, model_steps: int = 300) -> list:
    """The command lines the demo runs, in order (each a list for ``cli.main``)."""
    out = Path(out_dir)
    proc = out / "process"
    q = ["--quiet"] if quiet else []
    return [
        ["process", str(Path(sample_dir) / "stack.tif"), "--out", str(proc),
         "--export", str(proc / "mesh.vtu"), "--qc", str(proc / "qc"), *q],
        ["angles", str(proc), str(Path(sample_dir) / "spindles.csv"),
         "--plot", str(proc / "angles.png"), *q],
        ["model", "--geometry", str(proc / "geometry.json"), "--steps", str(model_steps),
         "--out", str(proc / "model"), "--compare", *q],
        ["report", str(proc), *q],
    ]  # fmt: skip
