"""One stack of a batch, as a Dask worker runs it: process (and angles), the resume record,
the stack's summary row."""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import AirwayImgError
from ..io import content_sha256, write_json
from ..reconstruct.pipeline import ReconstructionParams
from .layout import RECORD_NAME, SUMMARISED_ANGLES

__all__ = ["StackJob", "run_stack_job", "stack_row"]

_GEOMETRY_FIELDS = ("axis_length_um", "lumen_radius_um", "outer_radius_um", "wall_thickness_um",
                    "apical_circumference_um", "basal_circumference_um",
                    "mid_wall_circumference_um", "apical_area_um2", "basal_area_um2",
                    "lumen_volume_um3", "wall_volume_um3", "minimal_width_um", "n_stations",
                    "n_slices", "n_slices_with_tissue", "n_slices_with_lumen", "axis_method",
                    "seed")


@dataclass(frozen=True)
class StackJob:
    """Everything a worker needs to process one stack (small and picklable).

    Attributes
    ----------
    stack_id : str
        Output folder name under ``out_dir``.
    input_path : str
        Stack file or slice folder.
    out_dir : str
        The batch folder; the stack's outputs go to ``out_dir/stack_id/``.
    params : ReconstructionParams
    seed : int
    voxel_size_um : tuple of 3 float or None
        Override of the file's voxel size, um.
    channel : int or None
    spindles_path : str or None
        Spindle CSV; the angles are measured when given.
    spindle_format : str
        Spindle file layout (``'auto'``, ``'poles'``, ``'fiji'``, ``'napari'``).
    spindle_units : str
        ``'um'`` or ``'px'``.
    force : bool
        Redo the stack even when its record matches.
    """

    stack_id: str
    input_path: str
    out_dir: str
    params: ReconstructionParams = field(default_factory=ReconstructionParams)
    seed: int = 0
    voxel_size_um: tuple | None = None
    channel: int | None = None
    spindles_path: str | None = None
    spindle_format: str = "auto"
    spindle_units: str = "um"
    force: bool = False

    @property
    def stack_dir(self) -> Path:
        return Path(self.out_dir) / self.stack_id

    def parameters(self) -> dict:
        """The parameters the resume rule compares (JSON-normalised)."""
        d = {
            "reconstruction": asdict(self.params),
            "seed": int(self.seed),
            "voxel_size_um": None if self.voxel_size_um is None else
            [float(v) for v in self.voxel_size_um],
            "channel": self.channel,
            "spindles": None if self.spindles_path is None else
            {"format": self.spindle_format, "units": self.spindle_units},
        }
        return json.loads(json.dumps(d, default=str))


def _read_record(path: Path) -> dict | None:
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def _record_matches(rec: dict | None, stack_dir: Path, key: dict) -> bool:
    if rec is None:
        return False
    if any(rec.get(k) != v for k, v in key.items()):
        return False
    outputs = rec.get("outputs")
    if not isinstance(outputs, dict) or "process/geometry.json" not in outputs:
        return False
    for rel, digest in outputs.items():
        f = stack_dir / rel
        if not f.is_file() or content_sha256(f) != digest:
            return False
    return True


def _write_angles(process_dir: Path, angles_dir: Path, job: StackJob) -> list:
    """``angles.csv`` and ``angles_summary.json`` of one stack, as ``airwayimg angles``
    writes them."""
    from ..spindles import write_angles

    run = write_angles(process_dir, job.spindles_path, fmt=job.spindle_format,
                       units=job.spindle_units, output=angles_dir / "angles.csv")
    return [run.files["angles"], run.files["summary"]]


def stack_row(stack_dir) -> dict:
    """The ``batch_summary.csv`` figures of one finished stack folder.

    Parameters
    ----------
    stack_dir : str or Path
        ``DIR/<id>`` with ``process/geometry.json`` and, optionally,
        ``angles/angles_summary.json``.

    Returns
    -------
    dict
        The geometry figures (um, um^2, um^3; :data:`_GEOMETRY_FIELDS`), the voxel size
        (``voxel_size_z_um``...), ``n_spindles`` and per angle ``<angle>_mean_deg``,
        ``_median_deg``, ``_std_deg``, ``_frac_0_30``, ``_frac_30_60``, ``_frac_60_90`` and
        ``_ks_p_value`` (one-sample KS against random orientation); NaN without spindles.
    """
    stack_dir = Path(stack_dir)
    geometry = json.loads((stack_dir / "process" / "geometry.json").read_text(encoding="utf-8"))
    row = {k: geometry.get(k) for k in _GEOMETRY_FIELDS}
    for ax, v in zip("zyx", geometry.get("voxel_size_um", [None] * 3), strict=True):
        row[f"voxel_size_{ax}_um"] = v
    summ_path = stack_dir / "angles" / "angles_summary.json"
    summary = None
    if summ_path.is_file():
        summary = json.loads(summ_path.read_text(encoding="utf-8"))
    row["n_spindles"] = summary["n_spindles"] if summary else 0
    for name in SUMMARISED_ANGLES:
        base = name[: -len("_deg")]
        e = summary["angles"][name] if summary else {}
        for k in ("mean_deg", "median_deg", "std_deg", "frac_0_30", "frac_30_60",
                  "frac_60_90"):
            row[f"{base}_{k}"] = e.get(k)
        row[f"{base}_ks_p_value"] = e.get("p_value")
    return {k: (np.nan if v is None else v) for k, v in row.items()}


def run_stack_job(job: StackJob) -> dict:
    """Process one stack (and measure its spindles) into ``out_dir/stack_id/``, or reuse
    the earlier result when the resume rule holds (see the module docstring).

    This is the function the batch maps over the stacks; it runs on a Dask worker.

    Parameters
    ----------
    job : StackJob

    Returns
    -------
    dict
        ``status`` ('done', 'reused' or 'failed'), ``stack_id``, ``elapsed_s``, and either
        ``row`` (:func:`stack_row`) and ``angles_csv`` (path or None), or ``error`` (one
        sentence).  Errors of the input (:class:`~airwayimg.errors.AirwayImgError`, file
        errors) are returned as 'failed'; anything else propagates.
    """
    from ..process import process_stack

    t0 = time.perf_counter()
    stack_dir = job.stack_dir
    record_path = stack_dir / RECORD_NAME
    try:
        key = {
            "airwayimg_version": __version__,
            "input_sha256": content_sha256(job.input_path),
            "spindles_sha256": (None if job.spindles_path is None
                                else content_sha256(job.spindles_path)),
            "parameters": job.parameters(),
        }
        angles_csv = stack_dir / "angles" / "angles.csv"
        if not job.force and _record_matches(_read_record(record_path), stack_dir, key):
            status = "reused"
        else:
            with contextlib.suppress(FileNotFoundError):
                record_path.unlink()
            process_dir = stack_dir / "process"
            res = process_stack(job.input_path, out_dir=process_dir,
                                voxel_size_um=job.voxel_size_um, channel=job.channel,
                                params=job.params, seed=job.seed, workers=1,
                                overwrite=True)  # the stack's folder belongs to the batch
            outputs = [Path(f) for v in res.files.values()
                       for f in (v if isinstance(v, list) else [v])]
            if job.spindles_path is not None:
                outputs += _write_angles(process_dir, stack_dir / "angles", job)
            else:  # no spindles this time: an earlier run's angles are not this result
                for f in ("angles.csv", "angles_summary.json"):
                    with contextlib.suppress(FileNotFoundError):
                        (stack_dir / "angles" / f).unlink()
            record = {
                "stack_id": job.stack_id,
                "input": str(job.input_path),
                "spindles": job.spindles_path,
                **key,
                "outputs": {str(f.relative_to(stack_dir).as_posix()): content_sha256(f)
                            for f in outputs},
                "elapsed_s": time.perf_counter() - t0,
            }
            write_json(record, record_path)
            status = "done"
        return {
            "status": status,
            "stack_id": job.stack_id,
            "row": stack_row(stack_dir),
            "angles_csv": str(angles_csv) if job.spindles_path is not None else None,
            "elapsed_s": time.perf_counter() - t0,
        }
    except AirwayImgError as exc:
        return _failed(job, str(exc), t0)
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return _failed(job, f"{where}{exc.strerror or exc}", t0)


def _failed(job: StackJob, error: str, t0: float) -> dict:
    return {"status": "failed", "stack_id": job.stack_id, "error": error,
            "elapsed_s": time.perf_counter() - t0}

