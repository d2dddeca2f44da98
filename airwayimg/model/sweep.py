"""Model sweeps: :func:`~airwayimg.model.run.run_model` over stretch x seed x division mode
on Dask, the dose-response summary across seeds, and the stretch that matches a measured
fixed-spindle fraction.

One run is a plain function of its :class:`~airwayimg.model.params.ModelParams`
(:func:`run_sweep_point`, run on a Dask worker; it returns one small row, never the
tissue).  :func:`run_sweep` maps it over the grid with :mod:`airwayimg._dask` and writes

- ``sweep.csv``: one row per run (:data:`SWEEP_COLUMNS`);
- ``sweep_summary.csv``: per mode and stretch the number of seeds and, for each of
  :data:`SUMMARY_METRICS`, the mean across seeds and its 95 % Student-t interval
  (``mean +- t(0.975, n - 1) s / sqrt(n)``; NaN with one seed);
- ``sweep.png``: the dose-response curves with those intervals and every seed's value;
- ``sweep.json``: the grid, every other parameter, the column definitions and, when asked,
  the stretch matching a fixed-spindle fraction (:func:`match_fixed_fraction`).

``stretch`` is :attr:`ModelParams.stretch`: the external force on each ghost column, in
model force units F per column (see :mod:`airwayimg.model.params`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from .._validate import check_choice, check_range
from ..errors import AirwayImgError, ParameterError, ResourceLimitError
from .params import MODES, ModelParams

__all__ = [
    "LATE_FRACTION",
    "SUMMARY_METRICS",
    "SWEEP_COLUMNS",
    "SweepResult",
    "match_fixed_fraction",
    "measured_fixed_fraction",
    "run_sweep",
    "run_sweep_point",
    "summarise_sweep",
    "sweep_figure",
    "sweep_params",
    "sweep_row",
]

#: Columns of ``sweep.csv``, in order.
SWEEP_COLUMNS = ("stretch", "seed", "mode", "steps", "n_divisions", "n_cells_final",
                 "fraction_elongated_final", "fraction_elongated_late_mean",
                 "fraction_fixed_spindle", "mean_division_to_axis_deg", "L_over_H_ratio",
                 "L_over_H_final")
#: The columns summarised across seeds in ``sweep_summary.csv``.
SUMMARY_METRICS = ("fraction_elongated_final", "fraction_elongated_late_mean",
                   "fraction_fixed_spindle", "mean_division_to_axis_deg", "L_over_H_ratio")
#: ``fraction_elongated_late_mean`` averages the time series over this last part of the run.
LATE_FRACTION = 0.25
_COLUMN_DOCS = {
    "stretch": "external force on each ghost column, model force units F per column",
    "fraction_elongated_final": "fraction of non-ghost cells with q > q0 at the last step",
    "fraction_elongated_late_mean": "mean over the steps >= 0.75 x steps of the fraction of "
                                    "non-ghost cells with q > q0",
    "fraction_fixed_spindle": "fraction of all divisions of the run whose mother had q > q0 "
                              "(a fixed spindle)",
    "mean_division_to_axis_deg": "mean angle of the division direction to the longitudinal "
                                 "axis, folded to [0, 90] deg",
    "L_over_H_ratio": "final L/H over initial L/H (tube elongation)",
}


def sweep_params(base: ModelParams, *, stretches, seeds, modes=MODES) -> list:
    """The parameters of every run of the grid, ordered mode, stretch, seed.

    Parameters
    ----------
    base : ModelParams
        Everything but ``stretch``, ``seed`` and ``mode``.
    stretches : sequence of float
        Stretch values (F per ghost column; distinct).
    seeds : sequence of int
        Seeds (distinct, >= 0).
    modes : sequence of {'oriented', 'random'}

    Returns
    -------
    list of ModelParams

    Raises
    ------
    ParameterError
        An empty or repeated grid value, or a value :class:`ModelParams` refuses.

    Examples
    --------
    >>> runs = sweep_params(ModelParams(), stretches=[0, 10], seeds=[0, 1], modes=["random"])
    >>> [(p.mode, p.stretch, p.seed) for p in runs][:3]
    [('random', 0.0, 0), ('random', 0.0, 1), ('random', 10.0, 0)]
    """
    stretches = [float(s) for s in stretches]
    seeds = list(seeds)
    modes = list(modes)
    for name, values in (("stretch", stretches), ("seeds", seeds), ("mode", modes)):
        if not values:
            raise ParameterError(f"model-sweep: no {name} given")
        if len(set(values)) != len(values):
            raise ParameterError(f"model-sweep: {name} values repeat: {values}")
    for m in modes:
        check_choice("model-sweep", "mode", m, MODES)
    from .._limits import SWEEP_RUNS_MAX

    n = len(modes) * len(stretches) * len(seeds)
    if n > SWEEP_RUNS_MAX:
        raise ResourceLimitError(
            f"model-sweep: {len(modes)} mode(s) x {len(stretches)} stretch(es) x {len(seeds)} "
            f"seed(s) = {n} runs, above the limit of {SWEEP_RUNS_MAX}"
        )
    return [replace(base, mode=m, stretch=s, seed=int(seed))
            for m in modes for s in stretches for seed in seeds]


def sweep_row(result) -> dict:
    """The ``sweep.csv`` row of one :class:`~airwayimg.model.run.ModelResult`.

    Examples
    --------
    >>> from airwayimg.model.run import run_model
    >>> p = ModelParams(length_um=40, height_um=40, n_cells=16, division_rate=1.0, seed=3)
    >>> row = sweep_row(run_model(p, steps=4))
    >>> row["steps"], 0 <= row["fraction_fixed_spindle"] <= 1
    (4, True)
    """
    p, s, ts = result.params, result.summary, result.timeseries
    late = ts[ts["step"] >= (1.0 - LATE_FRACTION) * p.steps]
    return {
        "stretch": float(p.stretch),
        "seed": int(p.seed),
        "mode": p.mode,
        "steps": int(p.steps),
        "n_divisions": int(s["n_divisions"]),
        "n_cells_final": int(s["final"]["n_cells"]),
        "fraction_elongated_final": float(s["final"]["fraction_elongated"]),
        "fraction_elongated_late_mean": float(late["fraction_elongated"].mean()),
        "fraction_fixed_spindle": float(s["fraction_fixed_spindle"]),
        "mean_division_to_axis_deg": float(s["mean_division_to_axis_deg"]),
        "L_over_H_ratio": float(s["L_over_H_ratio"]),
        "L_over_H_final": float(s["final"]["L_over_H"]),
    }


def run_sweep_point(params: ModelParams) -> dict:
    """One run of the sweep (on a Dask worker): ``{"row": ..., "elapsed_s": ...}``, or
    ``{"error": sentence}`` when the model refuses the parameters."""
    from .run import run_model

    t0 = time.perf_counter()
    try:
        row = sweep_row(run_model(params))
    except AirwayImgError as exc:
        return {"error": str(exc), "elapsed_s": time.perf_counter() - t0}
    return {"row": row, "elapsed_s": time.perf_counter() - t0}


def _t_interval(values, confidence: float):
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, math.nan, 0
    m = float(v.mean())
    if v.size < 2:
        return m, math.nan, math.nan, 1
    from scipy import stats

    half = float(stats.t.ppf(0.5 + confidence / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, m - half, m + half, int(v.size)


def summarise_sweep(runs: pd.DataFrame, *, confidence: float = 0.95) -> pd.DataFrame:
    """Mean and Student-t interval across seeds per mode and stretch.

    Parameters
    ----------
    runs : DataFrame
        ``sweep.csv`` rows (:data:`SWEEP_COLUMNS`).
    confidence : float
        Coverage of the interval (default 0.95: the columns are named ``..._ci95_low``).

    Returns
    -------
    DataFrame
        One row per (mode, stretch), in the order of ``runs``: ``mode, stretch, n_seeds``
        and for each metric of :data:`SUMMARY_METRICS` ``<metric>_mean``,
        ``<metric>_ci95_low``, ``<metric>_ci95_high`` (NaN values, e.g. the fixed-spindle
        fraction of a run without divisions, are left out; NaN interval with < 2 values).

    Examples
    --------
    >>> runs = pd.DataFrame({"mode": ["oriented"] * 3, "stretch": [0.0] * 3,
    ...                      "seed": [0, 1, 2], **{m: [1.0, 2.0, 3.0] for m in SUMMARY_METRICS}})
    >>> s = summarise_sweep(runs)
    >>> float(s["L_over_H_ratio_mean"][0]), round(float(s["L_over_H_ratio_ci95_high"][0]), 3)
    (2.0, 4.484)
    """
    check_range("summarise_sweep", "confidence", confidence, 0.0, 1.0)
    tag = f"ci{round(100 * confidence):d}"
    rows = []
    keys = list(dict.fromkeys(zip(runs["mode"], runs["stretch"], strict=True)))
    for mode, stretch in keys:
        sub = runs[(runs["mode"] == mode) & (runs["stretch"] == stretch)]
        row = {"mode": mode, "stretch": float(stretch), "n_seeds": int(sub["seed"].nunique())}
        for m in SUMMARY_METRICS:
            mean, lo, hi, _ = _t_interval(sub[m], confidence)
            row[f"{m}_mean"], row[f"{m}_{tag}_low"], row[f"{m}_{tag}_high"] = mean, lo, hi
        rows.append(row)
    cols = ["mode", "stretch", "n_seeds"] + [f"{m}_{k}" for m in SUMMARY_METRICS
                                             for k in ("mean", f"{tag}_low", f"{tag}_high")]
    return pd.DataFrame(rows, columns=cols)


def _first_crossing(stretches: np.ndarray, curve: np.ndarray, target: float) -> float:
    """Lowest stretch where the piecewise-linear ``curve`` reaches ``target``; -inf when the
    curve starts above it, +inf when it never reaches it."""
    ok = np.isfinite(curve)
    x, y = stretches[ok], curve[ok]
    if x.size == 0:
        return math.nan
    if y[0] >= target:
        return x[0] if y[0] == target else -math.inf
    for i in range(x.size - 1):
        if y[i] < target <= y[i + 1]:
            return float(x[i] + (target - y[i]) * (x[i + 1] - x[i]) / (y[i + 1] - y[i]))
    return math.inf


def measured_fixed_fraction(angles_summary: dict, *, sigma_deg: float = 15.0,
                            confidence: float = 0.95) -> dict:
    """The fixed-spindle fraction of measured spindles, from their in-plane angles.

    The model's rule read backwards: a fixed spindle lies along the cell's long axis with
    Gaussian noise of ``sigma_deg``, any other spindle at a uniform angle; with the cells'
    long axes along the tube axis (as in the model, whose ellipses lie along x, and in a
    stretched tube) the in-plane angle to the axis (0-90 deg) is a mixture
    ``f |N(0, sigma)| + (1 - f) U(0, 90)``.  Its fraction in [0, 30) deg is
    ``p = f c + (1 - f) / 3`` with ``c = erf(30 / (sigma sqrt 2))`` (0.954 for 15 deg),
    so ``f = (p - 1/3) / (c - 1/3)``, clipped to [0, 1]; the interval maps the Wilson
    score interval of ``p`` (``n`` spindles) the same way.  On the model's own divisions
    (1000 steps, stretch 0, 10, 20, 40) this gives 0.27, 0.51, 0.60, 0.71 for true fixed
    fractions of 0.25, 0.44, 0.59, 0.68.

    Parameters
    ----------
    angles_summary : dict
        ``angles_summary.json`` of ``airwayimg angles`` (``angles.in_plane_angle_deg``
        with ``frac_0_30`` and ``n``).
    sigma_deg : float
        The fixed-spindle noise (:attr:`ModelParams.sigma_deg`).
    confidence : float

    Returns
    -------
    dict
        ``fixed_fraction``, ``fixed_fraction_ci95`` ``[low, high]``, ``in_plane_frac_0_30``,
        ``n_spindles``, ``sigma_deg``, ``method``.

    Raises
    ------
    ParameterError
        The summary lacks the in-plane angle's ``frac_0_30`` or ``n``, or has no spindle.

    Examples
    --------
    >>> s = {"angles": {"in_plane_angle_deg": {"n": 100, "frac_0_30": 1 / 3}}}
    >>> measured_fixed_fraction(s)["fixed_fraction"]
    0.0
    """
    from scipy import stats

    try:
        e = angles_summary["angles"]["in_plane_angle_deg"]
        n = int(e["n"])
        p = float(e["frac_0_30"]) if n > 0 else math.nan
    except (KeyError, TypeError, ValueError):
        raise ParameterError(
            "the angles summary has no in_plane_angle_deg frac_0_30 and n (expected the "
            "angles_summary.json of 'airwayimg angles')"
        ) from None
    if n < 1 or not 0.0 <= p <= 1.0:
        raise ParameterError("the angles summary has no spindle with an in-plane angle")
    c = math.erf(30.0 / (sigma_deg * math.sqrt(2.0))) if sigma_deg > 0 else 1.0
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)

    def to_f(q):
        return float(min(1.0, max(0.0, (q - 1.0 / 3.0) / (c - 1.0 / 3.0))))

    return {
        "fixed_fraction": to_f(p),
        f"fixed_fraction_ci{round(100 * confidence):d}": [to_f(centre - half),
                                                         to_f(centre + half)],
        "in_plane_frac_0_30": p,
        "n_spindles": n,
        "sigma_deg": float(sigma_deg),
        "method": "f = (p - 1/3) / (erf(30 / (sigma sqrt 2)) - 1/3) from the fraction p of "
                  "in-plane angles in [0, 30) deg (fixed spindles along the tube axis with "
                  "N(0, sigma) noise, the others uniform); interval: Wilson score interval of p",
    }


def match_fixed_fraction(runs: pd.DataFrame, target: float, *, mode: str = "oriented",
                         n_boot: int = 2000, seed: int = 0,
                         confidence: float = 0.95) -> dict:
    """The stretch at which the model's fixed-spindle fraction equals ``target``.

    The curve is the mean across seeds of ``fraction_fixed_spindle`` at each stretch of
    ``mode``; the match is the lowest stretch where its piecewise-linear interpolation
    reaches ``target`` (the curve need not be monotone: the first crossing counts).  The
    interval is a percentile bootstrap over seeds: ``n_boot`` times the seeds are drawn
    with replacement (each seed keeps its whole curve, since a seed's runs share its
    random streams), the mean curve and its crossing recomputed, and the
    ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles taken (as the order
    statistics just below and above them).  A resample whose
    curve starts above the target counts as below the smallest stretch, one that never
    reaches it as above the largest; a bound that falls there is reported as None (the
    swept range does not pin it down).

    Parameters
    ----------
    runs : DataFrame
        ``sweep.csv`` rows.
    target : float
        Fixed-spindle fraction in [0, 1].
    mode : {'oriented', 'random'}
    n_boot : int
        Bootstrap resamples (>= 1).
    seed : int
        Seed of the resampling.
    confidence : float
        Coverage of the interval.

    Returns
    -------
    dict
        ``target_fixed_fraction, mode, stretch`` (None when the seed-mean curve does not
        reach the target in the swept range; ``direction`` says which side),
        ``stretch_ci95`` ``[low, high]``, ``n_seeds``, ``curve`` (stretch -> mean),
        ``n_boot``, ``boot_seed``, ``fraction_below_range``, ``fraction_above_range``,
        ``method``.

    Raises
    ------
    ParameterError
        ``target`` outside [0, 1], no runs of ``mode``, fewer than two stretches.

    Examples
    --------
    >>> runs = pd.DataFrame({"mode": "oriented", "seed": [0, 0, 1, 1],
    ...                      "stretch": [0.0, 10.0, 0.0, 10.0],
    ...                      "fraction_fixed_spindle": [0.2, 0.6, 0.3, 0.7]})
    >>> m = match_fixed_fraction(runs, 0.45)
    >>> round(m["stretch"], 6), {k: round(v, 6) for k, v in m["curve"].items()}
    (5.0, {'0.0': 0.25, '10.0': 0.65})
    """
    check_range("match_fixed_fraction", "target", target, 0.0, 1.0)
    check_choice("match_fixed_fraction", "mode", mode, MODES)
    sub = runs[runs["mode"] == mode]
    if sub.empty:
        raise ParameterError(f"match_fixed_fraction: the sweep has no {mode!r} runs")
    table = sub.pivot_table(index="seed", columns="stretch", values="fraction_fixed_spindle",
                            aggfunc="mean", dropna=False).sort_index(axis=1)
    stretches = table.columns.to_numpy(float)
    if stretches.size < 2:
        raise ParameterError("match_fixed_fraction: needs at least two stretch values")
    values = table.to_numpy(float)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN mean
            curve = np.nanmean(values, axis=0)
    point = _first_crossing(stretches, curve, target)
    rng = np.random.default_rng(seed)
    n = values.shape[0]
    boots = np.empty(n_boot)
    for b in range(n_boot):
        pick = values[rng.integers(0, n, n)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            boots[b] = _first_crossing(stretches, np.nanmean(pick, axis=0), target)
    boots = boots[~np.isnan(boots)]
    lo_q, hi_q = (1 - confidence) / 2, (1 + confidence) / 2
    if n < 2 or boots.size == 0:
        ci = [None, None]
    else:
        # order statistics (no interpolation: some resamples are +-inf, out of range)
        qs = (np.quantile(boots, lo_q, method="lower"), np.quantile(boots, hi_q, method="higher"))
        ci = [float(q) if np.isfinite(q) else None for q in qs]
    direction = None
    if not np.isfinite(point):
        direction = ("below the smallest stretch: the model's fraction already exceeds it"
                     if point < 0 else
                     "above the largest stretch: the model never reaches it; extend --stretch")
    return {
        "target_fixed_fraction": float(target),
        "mode": mode,
        "stretch": float(point) if np.isfinite(point) else None,
        "direction": direction,
        f"stretch_ci{round(100 * confidence):d}": ci,
        "n_seeds": int(n),
        "curve": {str(float(s)): float(c) for s, c in zip(stretches, curve, strict=True)},
        "n_boot": int(n_boot),
        "boot_seed": int(seed),
        "fraction_below_range": float(np.mean(boots == -np.inf)) if boots.size else None,
        "fraction_above_range": float(np.mean(boots == np.inf)) if boots.size else None,
        "method": "first crossing of the piecewise-linear seed-mean curve of "
                  "fraction_fixed_spindle against stretch; interval: percentile bootstrap "
                  "over seeds (whole per-seed curves resampled)",
    }


def sweep_figure(summary: pd.DataFrame, runs: pd.DataFrame | None = None, *,
                 match: dict | None = None):
    """Dose-response: fixed-spindle fraction, late fraction of elongated cells and L/H
    ratio against stretch, one line per mode with its 95 % interval (error bars) and each
    seed's value (dots); the match (target and matched stretch with its interval), if any.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    panels = [("fraction_fixed_spindle", "fixed-spindle divisions (fraction)"),
              ("fraction_elongated_late_mean", f"elongated cells, last {LATE_FRACTION:.0%} "
                                               "of steps"),
              ("L_over_H_ratio", "L/H final / initial")]
    tag = next(c for c in summary.columns if c.endswith("_low")).rsplit("_", 2)[-2]
    fig = Figure(figsize=(12, 4), layout="constrained")
    axes = fig.subplots(1, 3)
    colors = {"oriented": "#c44e52", "random": "#4c72b0"}
    modes = list(dict.fromkeys(summary["mode"]))
    span = float(np.ptp(summary["stretch"])) or 1.0
    for ax, (metric, label) in zip(axes, panels, strict=True):
        for k, mode in enumerate(modes):
            # modes side by side (1 % of the stretch range apart) so their bars do not hide
            dodge = (k - (len(modes) - 1) / 2) * 0.01 * span
            s = summary[summary["mode"] == mode].sort_values("stretch")
            mean = s[f"{metric}_mean"].to_numpy(float)
            lo = mean - s[f"{metric}_{tag}_low"].to_numpy(float)
            hi = s[f"{metric}_{tag}_high"].to_numpy(float) - mean
            err = np.nan_to_num(np.vstack([lo, hi]), nan=0.0)
            c = colors.get(mode)
            ax.errorbar(s["stretch"] + dodge, mean, yerr=err, color=c, marker="o", capsize=3,
                        label=f"{mode} (mean, 95 % CI)")
            if runs is not None:
                r = runs[runs["mode"] == mode]
                ax.plot(r["stretch"] + dodge, r[metric], ".", color=c, alpha=0.35, ms=4)
        if metric == "fraction_fixed_spindle" and match is not None:
            ax.axhline(match["target_fixed_fraction"], color="k", lw=0.8, ls="--")
            if match.get("stretch") is not None:
                ax.axvline(match["stretch"], color="k", lw=0.8)
                ci = match.get(f"stretch_{tag}") or [None, None]
                x0 = ci[0] if ci[0] is not None else ax.get_xlim()[0]
                x1 = ci[1] if ci[1] is not None else ax.get_xlim()[1]
                ax.axvspan(x0, x1, color="k", alpha=0.08)
        ax.set_xlabel("stretch (F per ghost column)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return fig


@dataclass
class SweepResult:
    """What :func:`run_sweep` produced: ``runs`` (sweep.csv), ``summary``
    (sweep_summary.csv), ``match`` (or None), ``failed`` (list of ``{mode, stretch, seed,
    error}``), ``files`` (name -> path)."""

    runs: pd.DataFrame
    summary: pd.DataFrame
    match: dict | None
    failed: list
    files: dict

    @property
    def ok(self) -> bool:
        """True when every run finished."""
        return not self.failed


def run_sweep(base: ModelParams, *, stretches, seeds, modes=MODES, out_dir,
              match_fraction: float | None = None, measured: dict | None = None,
              workers: int = 2,
              scheduler: str | None = None, client=None, progress=None,
              meta: dict | None = None) -> SweepResult:
    """Run the model over stretch x seed x mode on Dask and write the sweep files.

    Parameters
    ----------
    base : ModelParams
        Every other parameter (steps, tissue size, division rate...).
    stretches, seeds, modes
        The grid (:func:`sweep_params`).
    out_dir : str or Path
        Folder of ``sweep.csv``, ``sweep_summary.csv``, ``sweep.png``, ``sweep.json``.
    match_fraction : float, optional
        Report the stretch at which the oriented runs' fixed-spindle fraction equals it
        (:func:`match_fixed_fraction`; the first mode swept when 'oriented' is not).
    measured : dict, optional
        :func:`measured_fixed_fraction` of measured spindles: match its ``fixed_fraction``
        and also report the stretches at the ends of its interval.
    workers : int
        Worker processes of the LocalCluster.
    scheduler : str, optional
        Address (or scheduler-file path) of a running Dask scheduler instead.
    client : distributed.Client, optional
        Run on this client (not closed) instead.
    progress : callable, optional
        ``progress(done, total, item)`` after each run.
    meta : dict, optional
        Extra entries for ``sweep.json`` (e.g. the geometry file used).

    Returns
    -------
    SweepResult

    Raises
    ------
    ParameterError
        A bad grid, ``match_fraction`` outside [0, 1], or every run failed.
    MissingDependencyError
        ``distributed`` (the ``dask`` extra) is not installed.
    """
    from .._dask import dask_client, map_as_completed
    from .._optional import import_optional
    from .._publish import folder_lock
    from ..io import OutputBatch, write_csv, write_json, write_png

    import_optional("distributed", extra="dask", needed_for="airwayimg model-sweep")
    if measured is not None:
        if match_fraction is not None:
            raise ParameterError("model-sweep: give a fixed fraction or a measured summary, "
                                 "not both")
        match_fraction = measured["fixed_fraction"]
    if match_fraction is not None:
        check_range("model-sweep", "--match-fixed-fraction", match_fraction, 0.0, 1.0)
    out = Path(out_dir)
    with folder_lock(out, command="model-sweep"):  # a second sweep into it refuses now
        grid = sweep_params(base, stretches=stretches, seeds=seeds, modes=modes)
        n = len(grid)
        rows: list = [None] * n
        failed = []
        with dask_client(workers=min(workers, n), scheduler=scheduler, client=client,
                         command="model-sweep") as c:
            for done, (i, res, exc) in enumerate(map_as_completed(c, run_sweep_point, grid),
                                                 start=1):
                p = grid[i]
                what = f"{p.mode} stretch {p.stretch:g} seed {p.seed}"
                if exc is not None:
                    res = {"error": f"internal error ({type(exc).__name__}: {exc}); please "
                                    "report it"}
                if "error" in res:
                    failed.append({"mode": p.mode, "stretch": p.stretch, "seed": p.seed,
                                   "error": res["error"]})
                    item = f"{what}: FAILED: {res['error']}"
                else:
                    rows[i] = res["row"]
                    item = f"{what}: done ({res['elapsed_s']:.1f} s)"
                if progress is not None:
                    progress(done, n, item)
        runs = pd.DataFrame([r for r in rows if r is not None], columns=list(SWEEP_COLUMNS))
        if runs.empty:
            raise ParameterError(f"model-sweep: every run failed; the first: {failed[0]['error']}")
        summary = summarise_sweep(runs)
        match = None
        if match_fraction is not None:
            mode = "oriented" if "oriented" in set(runs["mode"]) else str(runs["mode"].iloc[0])
            match = match_fixed_fraction(runs, match_fraction, mode=mode)
            if measured is not None:
                match["measured"] = measured
                match["stretch_at_measured_ci95"] = [
                    match_fixed_fraction(runs, f, mode=mode, n_boot=1)["stretch"]
                    for f in measured["fixed_fraction_ci95"]
                ]
        fig = sweep_figure(summary, runs, match=match)
        record = {
            "airwayimg_version": __version__,
            "stretches": [float(s) for s in stretches],
            "seeds": [int(s) for s in seeds],
            "modes": list(modes),
            "parameters": {k: v for k, v in base.to_dict().items()
                           if k not in ("stretch", "seed", "mode")},
            "columns": _COLUMN_DOCS,
            "interval": "95 % Student-t interval of the mean across seeds: mean +- "
                        "t(0.975, n - 1) s / sqrt(n)",
            "match": match,
            "failed_runs": failed,
            **(meta or {}),
        }
        files = {name: out / name for name in ("sweep.csv", "sweep_summary.csv", "sweep.png",
                                               "sweep.json")}
        inputs = [v for v in (meta or {}).values() if isinstance(v, str)]
        with OutputBatch(out, result="model-sweep", inputs=inputs, command="model-sweep") as b:
            write_csv(runs, b.path(files["sweep.csv"]), float_format="%.10g")
            write_csv(summary, b.path(files["sweep_summary.csv"]), float_format="%.10g")
            write_png(fig, b.path(files["sweep.png"]))
            write_json(record, b.path(files["sweep.json"]))
    return SweepResult(runs=runs, summary=summary, match=match, failed=failed, files=files)
