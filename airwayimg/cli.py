"""Command line of airwayimg: argparse only, no science.

Each subcommand has ``_add_<name>_args(parser)`` and ``_run_<name>(args) -> int``;
``main(argv)`` turns any :class:`~airwayimg.errors.AirwayImgError` (and file errors)
into one sentence on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from . import __version__
from .errors import AirwayImgError

__all__ = ["main", "get_arg_parser"]


class NotBuiltError(AirwayImgError):
    """A subcommand listed in --help whose capability is not built yet."""


def _not_built(name: str):
    raise NotBuiltError(f"'airwayimg {name}' is not built yet in version {__version__}")


# ---------------------------------------------------------------------------- process
def _add_process_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="multi-page TIFF / OME-TIFF / ImageJ stack, or a folder of slices")
    p.add_argument("--out", metavar="DIR", help="output folder (default: <input>_airwayimg beside the input)")
    p.add_argument("--export", metavar="MESH", help="mesh file to write; format from the extension "
                   "(.vtu .vtk .stl .ply .obj .xdmf)")
    p.add_argument("--voxel-size", nargs=3, type=float, metavar=("Z", "Y", "X"),
                   help="voxel size in um, overrides the file's metadata")
    p.add_argument("--channel", type=int, help="channel index of a multi-channel stack")
    p.add_argument("--qc", metavar="DIR", help="write per-stage QC panels (PNG) for a few slices here")
    p.add_argument("--qc-slices", type=int, nargs="+", metavar="Z",
                   help="slice indices for --qc (default: three spread through the stack)")
    p.add_argument("--threshold-method", default=None,
                   help="otsu, li, triangle, ... or a number (fixed intensity)")
    p.add_argument("--threshold-scope", choices=["slice", "stack"], default=None,
                   help="threshold computed per slice or once for the stack")
    p.add_argument("--stick-method", choices=["grid", "montecarlo"], default=None,
                   help="deterministic grid of all sticks (default) or the seeded Monte-Carlo form")
    p.add_argument("--n-sticks", type=float, default=None,
                   help="Monte-Carlo sticks per 512x512 slice (scaled by slice area; default 1e7)")
    p.add_argument("--stick-length", nargs=2, type=float, metavar=("MIN", "MAX"), default=None,
                   help="stick length range in pixels (default 25 30)")
    p.add_argument("--axis-method", choices=["refined", "minwidth"], default=None,
                   help="central-axis method (default refined)")
    p.add_argument("--axis-spacing", type=float, default=None, metavar="UM",
                   help="spacing of the axis stations in um")
    p.add_argument("--seed", type=int, default=0, help="seed for every random step (default 0)")
    p.add_argument("--workers", type=int, default=1, help="slices processed in parallel")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _run_process(args) -> int:
    _not_built("process")


# ---------------------------------------------------------------------------- angles
def _add_angles_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("process_dir", metavar="PROCESS_DIR", help="output folder of 'airwayimg process'")
    p.add_argument("spindles", metavar="SPINDLES", help="CSV of spindle poles (poles, Fiji or napari)")
    p.add_argument("--units", choices=["px", "um"], default="um", help="units of the pole coordinates")
    p.add_argument("--format", choices=["auto", "poles", "fiji", "napari"], default="auto",
                   help="spindle file layout (default: detected from the header)")
    p.add_argument("-o", "--output", metavar="CSV", help="output table (default PROCESS_DIR/angles.csv)")
    p.add_argument("--plot", metavar="PNG", help="write a histogram / rose diagram of the angles")
    p.add_argument("--quiet", action="store_true", help="do not print the summary table")


def _run_angles(args) -> int:
    _not_built("angles")


# ---------------------------------------------------------------------------- model
def _add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--geometry", metavar="JSON", help="geometry.json of 'process' (sets L, H, cells)")
    p.add_argument("--steps", type=int, default=None, help="number of time steps")
    p.add_argument("--mode", choices=["oriented", "random"], default="oriented",
                   help="division-angle rule (random is the control)")
    p.add_argument("--stretch", type=float, default=None, help="external longitudinal force on each ghost column")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", metavar="DIR", default="airwayimg_model", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _run_model(args) -> int:
    _not_built("model")


# ---------------------------------------------------------------------------- report
def _add_report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="a 'process' output folder")
    p.add_argument("-o", "--output", metavar="HTML", help="report file (default DIR/report.html)")
    p.add_argument("--quiet", action="store_true")


def _run_report(args) -> int:
    _not_built("report")


# ---------------------------------------------------------------------------- synth
def _add_synth_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")


def _run_synth(args) -> int:
    _not_built("synth")


# ---------------------------------------------------------------------------- demo
def _add_demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", default="airwayimg_demo", help="output folder (default ./airwayimg_demo)")
    p.add_argument("--quiet", action="store_true")


def _run_demo(args) -> int:
    _not_built("demo")


_COMMANDS = {
    "process": (_add_process_args, _run_process,
                "reconstruct the tube, its axis and measurements from a stack"),
    "angles": (_add_angles_args, _run_angles, "spindle angles to the local tube axis"),
    "model": (_add_model_args, _run_model, "run the cell-based epithelium model"),
    "report": (_add_report_args, _run_report, "one HTML report of a process folder"),
    "synth": (_add_synth_args, _run_synth, "write a synthetic stack with ground truth"),
    "demo": (_add_demo_args, _run_demo, "run everything on the bundled synthetic sample"),
}


def get_arg_parser() -> argparse.ArgumentParser:
    """Build the argument parser (a function, so docs and tests can render it)."""
    parser = argparse.ArgumentParser(
        prog="airwayimg",
        description="Reconstruct embryonic airway tubes from two-photon Z-stacks, measure "
        "spindle angles to the tube axis and model the epithelium.",
    )
    parser.add_argument("--version", action="version", version=f"airwayimg {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (add_args, run, help_text) in _COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        add_args(sp)
        sp.set_defaults(_run=run)
    return parser


def main(argv=None) -> int:
    """Run the command line; return the exit status (0 success, 2 bad input)."""
    parser = get_arg_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except AirwayImgError as exc:
        print(f"airwayimg {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        name = getattr(exc, "filename", None) or ""
        print(f"airwayimg {args.command}: error: {name}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("airwayimg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
