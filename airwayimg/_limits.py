"""What a run may ask for: physically plausible values, and the memory it needs.

Every entry point (the command line, :func:`~airwayimg.process.process_stack`,
:func:`~airwayimg.reconstruct.pipeline.reconstruct_stack`, :func:`~airwayimg.io.read_stack`,
the synthetic generator, the model) checks its inputs here *before* it allocates, so a
mistyped value or a crafted file gets one sentence naming the number and the limit
instead of a traceback, an hour-long run or an out-of-memory kill.

The rules (also in the README, *Errors*):

- A voxel size (from ``--voxel-size``, OME ``PhysicalSize*``, ImageJ ``spacing`` and
  resolution, or a vendor file) must lie in :data:`VOXEL_SIZE_RANGE_UM` per axis: a value
  outside is a unit slip (nm or mm read as um), not a microscope.
- Memory: a run needs about :data:`STREAM_BYTES_PER_VOXEL` bytes per voxel of the field
  (the slice stages stream the stack into bit-packed masks), plus the stack itself when it
  must be decoded into memory; once the tissue is found, :data:`BOX_BYTES_PER_VOXEL` bytes
  per voxel of the tissue's box (the 3-D stages: labels, lumen restoration, surfaces, axis;
  ``benchmarks/bench_limits.py`` measures both). It is refused when that exceeds
  the available memory: ``MemAvailable`` of ``/proc/meminfo``, lowered by a cgroup (container)
  limit, or the ``AIRWAYIMG_MEMORY_LIMIT`` environment variable (e.g. ``8G``, ``512M``).
- Work: the longest stick of the stick filter must fit in the slice and be at most
  :data:`STICK_LENGTH_MAX_PX` pixels after scaling to the pixel size (its cost grows with
  the cube of the length); Monte-Carlo sticks at most :data:`N_STICKS_MAX` per 512 x 512
  slice; the axis at most :data:`AXIS_STATIONS_MAX` stations; the model at most
  :data:`MODEL_CELLS_MAX` cells (at the start, and expected after its divisions) and
  :data:`MODEL_STEPS_MAX` steps.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from .errors import ParameterError, ResourceLimitError

__all__ = [
    "VOXEL_SIZE_RANGE_UM",
    "FRAME_INTERVAL_RANGE_MIN",
    "STREAM_BYTES_PER_VOXEL",
    "BOX_BYTES_PER_VOXEL",
    "STICK_LENGTH_MAX_PX",
    "N_STICKS_MAX",
    "AXIS_STATIONS_MAX",
    "MODEL_CELLS_MAX",
    "MODEL_STEPS_MAX",
    "SYNTH_BYTES_PER_VOXEL",
    "SPINDLES_MAX",
    "FRAMES_MAX",
    "SWEEP_RUNS_MAX",
    "STRETCH_MAX",
    "MEMORY_LIMIT_ENV",
    "available_memory_bytes",
    "check_memory",
    "check_voxel_size",
    "format_bytes",
]

#: Smallest and largest plausible voxel edge, um (10 nm: 20x below optical resolution;
#: 100 um: coarser than any image in which an embryonic airway is visible).
VOXEL_SIZE_RANGE_UM = (0.01, 100.0)

#: Smallest and largest plausible time between two frames of a series, minutes (60 us:
#: faster than any volume scan, even of a light sheet; a week: longer than an explant
#: lives). Outside is a unit slip, not a recording.
FRAME_INTERVAL_RANGE_MIN = (1e-6, 1e4)

#: Working memory of the slice stages per voxel of the whole field, bytes: the stack is
#: streamed slice by slice into three bit-packed masks (3/8 B), plus the selection's cached
#: slice labels and the slices in flight, with a margin.
STREAM_BYTES_PER_VOXEL = 2

#: Working memory of the 3-D stages per voxel of the tissue's box, bytes (the lumen
#: restoration, the surfaces and the axis; the whole run measured 15-20 B per voxel at
#: 12-57 million voxels of stacks the tissue fills, by ``benchmarks/bench_limits.py``,
#: with a margin).
BOX_BYTES_PER_VOXEL = 24

#: Longest stick of the stick filter after scaling to the pixel size, px. The grid form's
#: work grows with the cube of the length (a 120 px stick: ~2 s per 512 x 512 slice and a
#: 5 s set-up, 100x the default 30 px); the method's 20-24 um sticks are 128 px at 0.19 um
#: pixels, finer than two-photon stacks are sampled.
STICK_LENGTH_MAX_PX = 128

#: Most Monte-Carlo sticks per 512 x 512 slice (100x the method text's 1e7: ~25 s a slice).
N_STICKS_MAX = 1e9

#: Most stations of a central axis (10 mm of tube at the default 2 um spacing); each
#: station samples a cross-section of the masks.
AXIS_STATIONS_MAX = 5000

#: Most cells of a model run (a 2 mm^2 sheet of the default 102 um^2 cells; one step of
#: 20 000 cells takes about a second).
MODEL_CELLS_MAX = 20_000

#: Most time steps of a model run.
MODEL_STEPS_MAX = 1_000_000

#: Memory of the synthetic generator per voxel, bytes (distance fields, texture and masks;
#: measured ~25 B at 12.6 million voxels).
SYNTH_BYTES_PER_VOXEL = 40

#: Most runs of a model sweep (modes x stretches x seeds).
SWEEP_RUNS_MAX = 10_000

#: Largest external stretch of the model, F per ghost column (250x the default sweep's
#: largest, 40); beyond it one step tears the sheet apart.
STRETCH_MAX = 1e4

#: Most frames of a synthetic time series (hours of imaging at a frame a minute).
FRAMES_MAX = 10_000

#: Most spindles a synthetic stack gets.
SPINDLES_MAX = 100_000

#: Environment variable that caps the memory a run may use (bytes, or with K/M/G/T).
MEMORY_LIMIT_ENV = "AIRWAYIMG_MEMORY_LIMIT"

_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def format_bytes(n) -> str:
    """``n`` bytes as text with a binary unit.

    Examples
    --------
    >>> format_bytes(3 * 2**30), format_bytes(512)
    ('3 GiB', '512 B')
    """
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError  # pragma: no cover


def _parse_bytes(text: str) -> int:
    m = re.fullmatch(r"\s*([0-9.]+(?:e[0-9]+)?)\s*([KMGT]?)(?:I?B)?\s*", str(text), re.I)
    if not m:
        raise ParameterError(
            f"{MEMORY_LIMIT_ENV}={text!r} is not a size (give bytes, or a number with K, M, G "
            "or T, e.g. 8G)"
        )
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()])


def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _meminfo_available() -> int | None:
    try:
        text = Path("/proc/meminfo").read_text()
    except OSError:
        return None
    m = re.search(r"^MemAvailable:\s+(\d+) kB", text, re.M)
    return int(m.group(1)) * 1024 if m else None


def _cgroup_available() -> int | None:
    """What the process's cgroup (a container or a batch job) still allows, bytes."""
    pairs = (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),  # cgroup v2
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
         "/sys/fs/cgroup/memory/memory.usage_in_bytes"),  # v1
    )
    for limit_path, usage_path in pairs:
        limit = _read_int(limit_path)
        if limit is not None and limit < 1 << 60:
            usage = _read_int(usage_path) or 0
            return max(0, limit - usage)
    return None


def available_memory_bytes() -> tuple[int | None, str]:
    """The memory a run may still allocate, bytes, and where that figure comes from.

    The smallest of: ``AIRWAYIMG_MEMORY_LIMIT`` (when set), ``MemAvailable`` of
    ``/proc/meminfo`` and what the cgroup limit leaves. ``(None, 'unknown')`` where none
    is readable (then no memory check is made).

    Returns
    -------
    bytes : int or None
    source : str
        E.g. ``'MemAvailable'``, ``'the cgroup limit'``, ``'AIRWAYIMG_MEMORY_LIMIT=8G'``.

    Examples
    --------
    >>> n, source = available_memory_bytes()
    >>> n is None or n >= 0
    True
    """
    found = []
    env = os.environ.get(MEMORY_LIMIT_ENV)
    if env:
        found.append((_parse_bytes(env), f"{MEMORY_LIMIT_ENV}={env}"))
    meminfo = _meminfo_available()
    if meminfo is not None:
        found.append((meminfo, "MemAvailable"))
    cgroup = _cgroup_available()
    if cgroup is not None:
        found.append((cgroup, "the cgroup limit"))
    if not found:
        return None, "unknown"
    return min(found)


def check_memory(need_bytes, what: str, *, hint: str = "") -> None:
    """Raise :class:`ResourceLimitError` when ``need_bytes`` exceed the available memory.

    Parameters
    ----------
    need_bytes : float
        The estimate.
    what : str
        What needs it, the start of the sentence (``"stack.tif: 16 x 128 x 128 voxels"``).
    hint : str
        What the user can do, appended after a semicolon.

    Raises
    ------
    ResourceLimitError
        ``"<what> need about 21 GiB of memory, but 3.2 GiB is available (MemAvailable;
        AIRWAYIMG_MEMORY_LIMIT sets a limit); <hint>"``.
    """
    avail, source = available_memory_bytes()
    if avail is None or not need_bytes > avail:
        return
    tail = f"; {hint}" if hint else ""
    raise ResourceLimitError(
        f"{what} need about {format_bytes(need_bytes)} of memory, but {format_bytes(avail)} "
        f"is available ({source}; {MEMORY_LIMIT_ENV} sets a limit){tail}"
    )


def check_voxel_size(where: str, value, *, name: str = "the voxel size", error=ParameterError,
                     hint: str = ""):
    """``value`` as 3 floats (dz, dy, dx), um, after checking they are plausible.

    Each must be a finite number in :data:`VOXEL_SIZE_RANGE_UM`; a value outside is a unit
    slip, not a microscope. The one plausibility check of a voxel size, for flags, file
    metadata and ``geometry.json`` alike.

    Parameters
    ----------
    where : str
        Start of the message: the function or the file.
    value : sequence of 3 numbers
    name : str
        What the value is (``"the voxel size given (--voxel-size Z Y X)"``,
        ``"the voxel size in its OME metadata"``).
    error : exception class
        Raised (default :class:`ParameterError`).
    hint : str
        Appended to the message after a semicolon (what to do).

    Examples
    --------
    >>> check_voxel_size("f", [2, 0.8, 0.8])
    (2.0, 0.8, 0.8)
    """
    from ._validate import check_spacing

    sp = check_spacing(where, name, value, error=error)
    lo, hi = VOXEL_SIZE_RANGE_UM
    bad = [(ax, v) for ax, v in zip("zyx", sp, strict=True) if not lo <= v <= hi]
    if bad:
        ax, v = bad[0]
        slip = ""
        if lo <= v / 1000 <= hi:
            slip = " (nm taken for um?)"
        elif lo <= v * 1000 <= hi:
            slip = " (mm taken for um?)"
        tail = f"; {hint}" if hint else ""
        head = f"{where}: " if where else ""
        raise error(
            f"{head}{name} is {' x '.join(f'{s:.4g}' for s in sp)} um (z, y, x), not plausible: "
            f"d{ax} = {v:.4g} um is outside {lo:g}-{hi:g} um{slip}{tail}"
        )
    return sp


def stick_plan(where: str, shape_zyx, voxel_size_um, params) -> dict:
    """Check the stick filter a reconstruction will run; return what it will apply.

    Parameters
    ----------
    where : str
        Start of the message (the input's name).
    shape_zyx : tuple of 3 int
    voxel_size_um : tuple of 3 float
        Already plausible (:func:`check_voxel_size`).
    params : ReconstructionParams

    Returns
    -------
    dict
        ``length_px`` (the longest stick applied), ``scale`` (the pixel-size factor).

    Raises
    ------
    ResourceLimitError
        The longest stick exceeds :data:`STICK_LENGTH_MAX_PX` or the slice; more
        Monte-Carlo sticks than :data:`N_STICKS_MAX`.
    """
    scale = params.pixel_scale(voxel_size_um)
    given = float(params.sticks.length_px[1])
    longest = max(2.0, given * scale)
    _, ny, nx = (int(v) for v in shape_zyx)
    pixel = math.sqrt(float(voxel_size_um[1]) * float(voxel_size_um[2]))
    scaled = (
        f" ({given:g} px at {params.reference_pixel_um:g} um pixels scaled to this stack's "
        f"{pixel:.3g} um pixels)" if scale != 1.0 else ""
    )
    if longest > STICK_LENGTH_MAX_PX:
        if given > STICK_LENGTH_MAX_PX:
            raise ResourceLimitError(
                f"{where}: the stick length given, {given:g} px, is above the "
                f"{STICK_LENGTH_MAX_PX} px limit of the stick filter; set a shorter "
                "--stick-length MIN MAX"
            )
        finest = given * float(params.reference_pixel_um or pixel) / STICK_LENGTH_MAX_PX
        raise ResourceLimitError(
            f"{where}: the longest stick of the stick filter would be {longest:.0f} px{scaled}, "
            f"above the {STICK_LENGTH_MAX_PX} px limit; check the voxel size, bin the stack to "
            f"pixels of at least {finest:.2g} um, or set --stick-length"
        )
    if longest >= min(ny, nx):
        raise ResourceLimitError(
            f"{where}: the longest stick of the stick filter would be {longest:.0f} px{scaled}, "
            f"longer than the {ny} x {nx} px slice; check the voxel size or set --stick-length"
        )
    if params.sticks.method == "montecarlo" and params.sticks.n_sticks > N_STICKS_MAX:
        raise ResourceLimitError(
            f"{where}: --n-sticks {params.sticks.n_sticks:.3g} is above the limit of "
            f"{N_STICKS_MAX:.0e} Monte-Carlo sticks per 512 x 512 slice (the method's number "
            "is 1e7)"
        )
    return {"length_px": longest, "scale": scale}


def check_axis_stations(where: str, length_um, spacing_um, *, what: str = "the axis") -> None:
    """Refuse an axis of more than :data:`AXIS_STATIONS_MAX` stations.

    Parameters
    ----------
    where : str
    length_um : float
        Length to cover, um (the field's diagonal before the run; the axis after it).
    spacing_um : float
        Station spacing, um.
    what : str
        What ``length_um`` is, for the message.
    """
    n = float(length_um) / float(spacing_um)
    if not n <= AXIS_STATIONS_MAX:
        finest = float(length_um) / AXIS_STATIONS_MAX
        raise ResourceLimitError(
            f"{where}: an axis station every {spacing_um:.3g} um along {what} "
            f"({float(length_um):.4g} um) makes {n:.3g} stations, above the limit of "
            f"{AXIS_STATIONS_MAX}; use --axis-spacing {finest:.2g} or more"
        )


def check_reconstruction(where: str, shape_zyx, voxel_size_um, params, *,
                         input_bytes: float = 0.0, workers: int = 1) -> dict:
    """Every check of a reconstruction before it starts: voxel size, sticks, axis, memory.

    Parameters
    ----------
    where : str
        Start of each message (the input file, or the function).
    shape_zyx : tuple of 3 int
    voxel_size_um : tuple of 3 float
    params : ReconstructionParams
    input_bytes : float
        Bytes still to allocate for the stack itself (a compressed file decoded into
        memory); 0 when it is in memory or memory-mapped.
    workers : int
        Stacks reconstructed at the same time (frames of a series in parallel).

    Returns
    -------
    dict
        :func:`stick_plan` and ``memory_bytes`` (the estimate).

    Raises
    ------
    ParameterError
        An implausible voxel size.
    ResourceLimitError
        Sticks, axis stations or memory above their limits.
    """
    voxel = check_voxel_size(where, voxel_size_um)
    nz, ny, nx = (int(v) for v in shape_zyx)
    plan = stick_plan(where, shape_zyx, voxel, params)
    dz, dy, dx = voxel
    diagonal = math.sqrt((nz * dz) ** 2 + (ny * dy) ** 2 + (nx * dx) ** 2)
    check_axis_stations(where, diagonal, params.axis.spacing_um,
                        what="the diagonal of the field")
    voxels = float(nz) * ny * nx
    need = float(input_bytes) + int(workers) * voxels * STREAM_BYTES_PER_VOXEL
    check_memory(
        need,
        f"{where}: {nz} x {ny} x {nx} voxels"
        + (f" in {int(workers)} workers" if int(workers) > 1 else ""),
        hint="crop or bin the stack, or free memory",
    )
    plan["memory_bytes"] = need
    return plan


def check_box_memory(where: str, box_shape_zyx) -> None:
    """Refuse the 3-D stages when the tissue's box needs more memory than is available.

    Parameters
    ----------
    where : str
        Start of the message.
    box_shape_zyx : tuple of 3 int
        The box the 3-D stages work in, voxels.

    Raises
    ------
    ResourceLimitError
        ``box voxels x BOX_BYTES_PER_VOXEL`` above the available memory.
    """
    nz, ny, nx = (int(v) for v in box_shape_zyx)
    check_memory(float(nz) * ny * nx * BOX_BYTES_PER_VOXEL,
                 f"{where}: the tissue's box of {nz} x {ny} x {nx} voxels",
                 hint="crop the stack around the airway, bin it, or free memory")


def model_size(where: str, n_cells, steps, division_rate) -> float:
    """Refuse a model run beyond :data:`MODEL_CELLS_MAX` cells or :data:`MODEL_STEPS_MAX`
    steps; return the expected final cell count (``n_cells + division_rate * steps``).

    Examples
    --------
    >>> model_size("model", 360, 1000, 0.1)
    460.0
    """
    n0 = float(n_cells)
    if not n0 <= MODEL_CELLS_MAX:
        raise ResourceLimitError(
            f"{where}: the tissue would start with {n0:.3g} cells, above the model's limit of "
            f"{MODEL_CELLS_MAX} (about {MODEL_CELLS_MAX * 102 / 1e6:.0f} mm^2 of epithelium)"
        )
    if not float(steps) <= MODEL_STEPS_MAX:
        raise ResourceLimitError(
            f"{where}: {float(steps):.3g} steps are above the model's limit of {MODEL_STEPS_MAX}"
        )
    final = n0 + float(division_rate) * float(steps)
    if not final <= MODEL_CELLS_MAX:
        raise ResourceLimitError(
            f"{where}: {n0:.0f} cells dividing {float(division_rate):g} times a step for "
            f"{float(steps):.0f} steps would reach about {final:.3g} cells, above the model's "
            f"limit of {MODEL_CELLS_MAX}; lower --steps or --division-rate"
        )
    return final


def array_bytes(shape, dtype) -> float:
    """Bytes of an array of ``shape`` and ``dtype`` (float: no overflow on crafted shapes)."""
    return float(np.prod([float(v) for v in shape])) * np.dtype(dtype).itemsize
