"""Statistics of spindle angles: summaries and tests against random orientation.

Null distributions for an isotropic (uniformly random 3-D) spindle direction:
cos(angle_to_axis) ~ U(0, 1), sin(tilt) ~ U(0, 1) and in_plane_angle ~ U(0, 90)
(the projection of an isotropic direction on a plane has a uniform polar angle).
:func:`angle_summary` tests each with a one-sample Kolmogorov-Smirnov test.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .._tables import finite_numbers
from ..errors import ParameterError
from .geometry import ANGLE_NAMES

__all__ = ["NULL_MODELS", "angle_summary", "summary_frame"]

# Null model of each angle for an isotropic spindle: the transform that is U(0, 1).
#: Per angle, its null model: the transform that is U(0, 1), cdf and density.
NULL_MODELS = {
    "angle_to_axis_deg": {
        "transform": "cos(angle_to_axis)",
        "null": "cos(angle_to_axis) ~ U(0, 1) (isotropic 3-D direction)",
        "cdf": lambda a: 1.0 - np.cos(np.radians(a)),
        "pdf_per_deg": lambda a: np.sin(np.radians(a)) * np.pi / 180.0,
        "to_uniform": lambda a: np.cos(np.radians(a)),
        "mean_deg": math.degrees(1.0),
    },
    "in_plane_angle_deg": {
        "transform": "in_plane_angle / 90",
        "null": "in_plane_angle ~ U(0, 90) (isotropic direction projected on the epithelial plane)",
        "cdf": lambda a: np.asarray(a, float) / 90.0,
        "pdf_per_deg": lambda a: np.full_like(np.asarray(a, float), 1.0 / 90.0),
        "to_uniform": lambda a: np.asarray(a, float) / 90.0,
        "mean_deg": 45.0,
    },
    "tilt_deg": {
        "transform": "sin(tilt)",
        "null": "sin(tilt) ~ U(0, 1) (isotropic 3-D direction)",
        "cdf": lambda a: np.sin(np.radians(a)),
        "pdf_per_deg": lambda a: np.cos(np.radians(a)) * np.pi / 180.0,
        "to_uniform": lambda a: np.sin(np.radians(a)),
        "mean_deg": 90.0 - math.degrees(1.0),
    },
}
_BINS = ((0.0, 30.0), (30.0, 60.0), (60.0, 90.0))


def angle_summary(angles) -> dict:
    """Summary statistics of the three angles and a test against random orientation.

    For each angle: count (non-NaN values), mean, median and standard deviation
    (degrees), the fractions in [0, 30), [30, 60) and [60, 90] degrees beside the
    fractions and mean expected for an isotropic spindle direction, and a
    two-sided one-sample Kolmogorov-Smirnov test (``scipy.stats.kstest``) of the
    transform that is U(0, 1) under that null: cos(angle_to_axis), sin(tilt) and
    in_plane_angle / 90. (The angle to an axis of a random 3-D direction is NOT
    uniform on [0, 90]: its cosine is.) The three tests are marginal tests on the
    same spindles, so they are not independent of each other.

    Parameters
    ----------
    angles : DataFrame
        As :func:`spindle_angles` returns (at least the columns of :data:`ANGLE_NAMES`).

    Returns
    -------
    dict
        ``{"n_spindles": int, "test": str, "angles": {name: {...}}}`` with, per
        angle, keys ``n, mean_deg, median_deg, std_deg, frac_0_30, frac_30_60,
        frac_60_90, null, null_mean_deg, null_frac_0_30, null_frac_30_60,
        null_frac_60_90, test, statistic, p_value`` (NaN when n = 0). JSON-ready
        (plain Python floats).

    Examples
    --------
    >>> import pandas as pd
    >>> s = angle_summary(pd.DataFrame({"angle_to_axis_deg": [10.0, 20.0],
    ...     "in_plane_angle_deg": [10.0, 20.0], "tilt_deg": [1.0, 2.0]}))
    >>> s["angles"]["angle_to_axis_deg"]["frac_0_30"]
    1.0
    """
    from scipy import stats

    missing = [c for c in ANGLE_NAMES if c not in getattr(angles, "columns", [])]
    if missing:
        raise ParameterError(f"angle_summary: angles lacks column(s) {', '.join(missing)}")
    result = {
        "n_spindles": len(angles),
        "test": "one-sample Kolmogorov-Smirnov, two-sided (scipy.stats.kstest) of the "
        "transformed angle against U(0, 1)",
        "bins_deg": [list(b) for b in _BINS],
        "angles": {},
    }
    for name in ANGLE_NAMES:
        a = finite_numbers(angles[name])
        null = NULL_MODELS[name]
        entry = {"n": int(a.size)}
        nan = float("nan")
        if a.size:
            entry.update(
                mean_deg=float(a.mean()),
                median_deg=float(np.median(a)),
                std_deg=float(a.std(ddof=1)) if a.size > 1 else nan,
            )
        else:
            entry.update(mean_deg=nan, median_deg=nan, std_deg=nan)
        for lo, hi in _BINS:
            key = f"{int(lo)}_{int(hi)}"
            inb = (a >= lo) & ((a < hi) if hi < 90 else (a <= hi))
            entry[f"frac_{key}"] = float(inb.mean()) if a.size else nan
        entry["null"] = null["null"]
        entry["null_mean_deg"] = float(null["mean_deg"])
        for lo, hi in _BINS:
            key = f"{int(lo)}_{int(hi)}"
            entry[f"null_frac_{key}"] = float(null["cdf"](hi) - null["cdf"](lo))
        entry["test"] = f"one-sample Kolmogorov-Smirnov of {null['transform']} vs U(0, 1)"
        if a.size:
            u = np.clip(null["to_uniform"](a), 0.0, 1.0)
            res = stats.kstest(u, "uniform")
            entry["statistic"] = float(res.statistic)
            entry["p_value"] = float(res.pvalue)
        else:
            entry["statistic"] = nan
            entry["p_value"] = nan
        result["angles"][name] = entry
    return result


def summary_frame(summary: dict) -> pd.DataFrame:
    """The per-angle part of :func:`angle_summary` as a tidy DataFrame (one row per angle)."""
    rows = []
    for name, e in summary["angles"].items():
        rows.append({"angle": name, **{k: v for k, v in e.items() if k not in ("null", "test")}})
    cols = [
        "angle",
        "n",
        "mean_deg",
        "median_deg",
        "std_deg",
        "frac_0_30",
        "frac_30_60",
        "frac_60_90",
        "null_mean_deg",
        "null_frac_0_30",
        "null_frac_30_60",
        "null_frac_60_90",
        "statistic",
        "p_value",
    ]
    return pd.DataFrame(rows, columns=cols)
