"""Numbers out of table columns read from CSV files (text cells count as missing)."""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["finite_numbers", "numbers"]


def numbers(values) -> np.ndarray:
    """``values`` as a float array; cells that are not numbers become NaN.

    Examples
    --------
    >>> numbers(["1.5", "x", None, 2]).tolist()
    [1.5, nan, nan, 2.0]
    """
    return pd.to_numeric(pd.Series(values, dtype=object), errors="coerce").to_numpy(float)


def finite_numbers(values) -> np.ndarray:
    """The finite numbers of ``values`` (text, missing and infinite cells dropped).

    Examples
    --------
    >>> finite_numbers([1.0, float("nan"), "a", 3]).tolist()
    [1.0, 3.0]
    """
    a = numbers(values)
    return a[np.isfinite(a)]
