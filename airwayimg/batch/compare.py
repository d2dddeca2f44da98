"""``--group``: per-angle tests between the groups of a batch (rank tests, Holm's correction)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import ParameterError
from ..io import natural_sort_key
from .layout import SUMMARISED_ANGLES

__all__ = ["GROUP_TESTS", "group_tests", "group_tests_frame"]

#: The tests of ``--group`` (see :func:`group_tests`).
GROUP_TESTS = {
    "two groups": "Mann-Whitney U, two-sided (scipy.stats.mannwhitneyu), and the two-sample "
                  "Kolmogorov-Smirnov test, two-sided (scipy.stats.ks_2samp)",
    "three or more groups": "Kruskal-Wallis H (scipy.stats.kruskal), and Mann-Whitney U between "
                            "each pair with Holm's correction",
}


def _holm(pvalues) -> list:
    """Holm step-down adjusted p-values (same order as given)."""
    p = np.asarray(pvalues, float)
    order = np.argsort(p)
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


def _test_groups(samples: dict) -> list:
    """The tests of :data:`GROUP_TESTS` on ``{group: 1-D array}`` (groups with data only)."""
    from scipy import stats

    names = [g for g, v in samples.items() if len(v) > 0]
    out = []
    if len(names) < 2:
        return out
    if len(names) == 2:
        a, b = (samples[g] for g in names)
        mw = stats.mannwhitneyu(a, b, alternative="two-sided")
        ks = stats.ks_2samp(a, b, alternative="two-sided")
        out.append({"test": "Mann-Whitney U, two-sided", "groups": names,
                    "statistic": float(mw.statistic), "p_value": float(mw.pvalue)})
        out.append({"test": "two-sample Kolmogorov-Smirnov, two-sided", "groups": names,
                    "statistic": float(ks.statistic), "p_value": float(ks.pvalue)})
        return out
    if np.ptp(np.concatenate([samples[g] for g in names])) == 0:
        kw_stat, kw_p = float("nan"), float("nan")  # every value equal: nothing to rank
    else:
        kw = stats.kruskal(*(samples[g] for g in names))
        kw_stat, kw_p = float(kw.statistic), float(kw.pvalue)
    out.append({"test": "Kruskal-Wallis H", "groups": names, "statistic": kw_stat,
                "p_value": kw_p})
    pairs = [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]
    raw = [stats.mannwhitneyu(samples[a], samples[b], alternative="two-sided") for a, b in pairs]
    adj = _holm([r.pvalue for r in raw])
    for (a, b), r, pa in zip(pairs, raw, adj, strict=True):
        out.append({"test": "Mann-Whitney U, two-sided, Holm-adjusted over the pairs",
                    "groups": [a, b], "statistic": float(r.statistic),
                    "p_value": float(pa), "p_value_unadjusted": float(r.pvalue)})
    return out


def group_tests(angles: pd.DataFrame, summary: pd.DataFrame, column: str) -> dict:
    """Compare the spindle angles between the groups of ``column`` (e.g. genotype).

    Two units of observation, because spindles of one lung are not independent of each
    other: ``spindle`` pools every spindle of a group (many values; its p-values overstate
    the evidence when lungs differ among themselves), ``stack`` uses one value per stack,
    its mean angle (the lung is the replicate; few values, so little power).  Rank tests,
    because the angles are bounded (0-90 deg) and far from normal: for two groups the
    Mann-Whitney U test (a shift of one group's angles against the other's) and the
    two-sample Kolmogorov-Smirnov test (any difference of the distributions, e.g. a
    bimodal group with the same median); for three or more the Kruskal-Wallis H test
    (the Mann-Whitney U test generalised) and Mann-Whitney U between each pair, Holm
    adjusted.  The three angles are tested separately (no correction across them).

    Parameters
    ----------
    angles : DataFrame
        ``batch_angles.csv``: one row per spindle with ``id``, ``column`` and the angles.
    summary : DataFrame
        ``batch_summary.csv``: one row per stack with ``id``, ``column`` and
        ``<angle>_mean_deg``.
    column : str

    Returns
    -------
    dict
        ``group_column``, ``groups`` (``n_stacks``, ``n_spindles`` per group),
        ``tests`` (list of ``angle``, ``unit``, ``test``, ``groups``, ``statistic``,
        ``p_value``; ``n`` per group), ``n_stacks_without_group`` and ``note``.

    Raises
    ------
    ParameterError
        ``column`` is missing from the tables.

    Examples
    --------
    >>> import pandas as pd
    >>> a = pd.DataFrame({"id": list("aabb"), "g": ["x", "x", "y", "y"],
    ...                   "angle_to_axis_deg": [5.0, 10.0, 60.0, 80.0],
    ...                   "in_plane_angle_deg": [1.0, 2.0, 3.0, 4.0], "tilt_deg": [1.0] * 4})
    >>> s = pd.DataFrame({"id": ["a", "b"], "g": ["x", "y"], "angle_to_axis_mean_deg": [7.5, 70],
    ...                   "in_plane_angle_mean_deg": [1.5, 3.5], "tilt_mean_deg": [1.0, 1.0]})
    >>> t = group_tests(a, s, "g")
    >>> t["tests"][0]["test"], t["tests"][0]["unit"], t["tests"][0]["p_value"]
    ('Mann-Whitney U, two-sided', 'spindle', 0.333...)
    """
    for name, frame in (("batch_angles", angles), ("batch_summary", summary)):
        if len(frame) and column not in frame.columns:
            raise ParameterError(f"batch: --group {column!r} is not a column of {name}")

    def key(v):
        return str(v)

    summ = summary[summary[column].notna()] if len(summary) else summary
    ang = angles[angles[column].notna()] if len(angles) else angles
    groups = sorted({key(v) for v in summ[column]} if len(summ) else set(), key=natural_sort_key)
    info = {}
    for g in groups:
        ids = set(summ.loc[summ[column].map(key) == g, "id"])
        n_sp = int(ang["id"].isin(ids).sum()) if len(ang) else 0
        info[g] = {"n_stacks": len(ids), "n_spindles": n_sp}
    tests = []
    for name in SUMMARISED_ANGLES:
        base = name[: -len("_deg")]
        for unit in ("spindle", "stack"):
            if unit == "spindle":
                src, col = ang, name
            else:
                src, col = summ, f"{base}_mean_deg"
            samples = {}
            for g in groups:
                if not len(src) or col not in src.columns:
                    samples[g] = np.array([])
                    continue
                v = pd.to_numeric(src.loc[src[column].map(key) == g, col], errors="coerce")
                samples[g] = v[np.isfinite(v)].to_numpy(float)
            for t in _test_groups(samples):
                tests.append({"angle": name, "unit": unit, **t,
                              "n": [int(len(samples[g])) for g in t["groups"]]})
    n_without = int(summary[column].isna().sum()) if len(summary) else 0
    return {
        "group_column": column,
        "groups": info,
        "tests_used": GROUP_TESTS,
        "tests": tests,
        "n_stacks_without_group": n_without,
        "note": "unit 'spindle' pools the spindles of a group (not independent within a "
                "lung: p-values are optimistic when lungs differ); unit 'stack' uses each "
                "stack's mean angle. No correction across the three angles.",
    }


def group_tests_frame(tests: dict) -> pd.DataFrame:
    """The ``tests`` of :func:`group_tests` as a table (one row per test), for printing."""
    rows = [{"angle": t["angle"], "unit": t["unit"], "test": t["test"],
             "groups": " vs ".join(t["groups"]), "n": "/".join(map(str, t["n"])),
             "statistic": t["statistic"], "p_value": t["p_value"]}
            for t in tests.get("tests", [])]
    return pd.DataFrame(rows, columns=["angle", "unit", "test", "groups", "n", "statistic",
                                       "p_value"])

