"""Time series and division records of a model run, as tidy DataFrames.

One row per recorded step in ``timeseries`` (columns :data:`TIMESERIES_COLUMNS`) and
one row per division in ``divisions`` (:data:`~airwayimg.model.division.DIVISION_COLUMNS`).
``n_cells``, ``mean_q`` and ``fraction_elongated`` count non-ghost cells only;
``L_um`` is ``L_max - L_min`` (mean x of the right minus the left ghost column) and
``H_um`` the periodic height H_max.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .division import divisions_frame
from .generation import Tissue

__all__ = ["TIMESERIES_COLUMNS", "History", "timeseries_row"]

#: Columns of ``timeseries.csv``, in order.
TIMESERIES_COLUMNS = ("step", "L_um", "H_um", "L_over_H", "n_cells", "mean_q",
                      "fraction_elongated")


def timeseries_row(step: int, tissue: Tissue, q, *, q0: float) -> dict:
    """One time-series row of ``tissue`` with per-cell aspect ratios ``q`` (all cells).

    Examples
    --------
    >>> from airwayimg.model.generation import lattice_tissue
    >>> t = lattice_tissue(length_um=60, height_um=40, n_cells=20)
    >>> row = timeseries_row(0, t, np.full(t.n, 1.6), q0=1.53)
    >>> row["n_cells"], round(row["mean_q"], 6), row["fraction_elongated"]
    (20, 1.6, 1.0)
    """
    real = ~tissue.is_ghost
    qr = np.asarray(q, dtype=float)[real]
    length = tissue.length_um
    return {
        "step": int(step),
        "L_um": float(length),
        "H_um": float(tissue.height_um),
        "L_over_H": float(length / tissue.height_um),
        "n_cells": int(real.sum()),
        "mean_q": float(qr.mean()),
        "fraction_elongated": float(np.mean(qr > q0)),
    }


class History:
    """Accumulates the rows of a run; :meth:`timeseries` and :meth:`divisions` give frames."""

    def __init__(self):
        self._rows: list[dict] = []
        self._divisions: list[dict] = []

    def record(self, step: int, tissue: Tissue, q, *, q0: float) -> None:
        """Append the time-series row of ``tissue`` at ``step``."""
        self._rows.append(timeseries_row(step, tissue, q, q0=q0))

    def add_divisions(self, records) -> None:
        """Append division records (dicts with the keys of DIVISION_COLUMNS)."""
        self._divisions.extend(records)

    def timeseries(self) -> pd.DataFrame:
        """The time series (columns :data:`TIMESERIES_COLUMNS`)."""
        df = pd.DataFrame.from_records(self._rows, columns=list(TIMESERIES_COLUMNS))
        return df.astype({"step": "int64", "L_um": "float64", "H_um": "float64",
                          "L_over_H": "float64", "n_cells": "int64", "mean_q": "float64",
                          "fraction_elongated": "float64"})

    def divisions(self) -> pd.DataFrame:
        """Every division (columns :data:`~airwayimg.model.division.DIVISION_COLUMNS`)."""
        return divisions_frame(self._divisions)


