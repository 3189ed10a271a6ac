"""Spread over seeds: the mean, standard deviation and Student's t 95 % interval of a figure or a series."""

from __future__ import annotations

import math

import numpy as np

LEVEL = 0.95


def _t(n: int) -> float:
    """The two-sided 95 % quantile of Student's t with ``n - 1`` degrees of freedom."""
    from scipy import stats as st

    return float(st.t.ppf(0.5 + LEVEL / 2, n - 1))


def interval(values) -> dict:
    """``{n, mean, std, ci95}`` of ``values`` (``None`` and non-finite values left out): the sample standard
    deviation and the 95 % t interval of the mean (``None`` below two values)."""
    a = np.asarray([float(v) for v in values if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    n = int(a.size)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None}
    mean = float(a.mean())
    if n < 2:
        return {"n": n, "mean": mean, "std": None, "ci95": None}
    std = float(a.std(ddof=1))
    half = _t(n) * std / math.sqrt(n)
    return {"n": n, "mean": mean, "std": std, "ci95": [mean - half, mean + half]}


def bands(series) -> dict:
    """Mean and 95 % interval of the mean over seeds, and the range of the seeds, step by step:
    ``{mean, lo, hi, min, max}``, each (K+1,), from ``series`` (S, K+1)."""
    s = np.asarray(series, dtype=float)
    mean = s.mean(axis=0)
    out = {"mean": mean, "lo": mean, "hi": mean, "min": s.min(axis=0), "max": s.max(axis=0)}
    if s.shape[0] >= 2:
        half = _t(s.shape[0]) * s.std(axis=0, ddof=1) / math.sqrt(s.shape[0])
        out["lo"], out["hi"] = mean - half, mean + half
    return out
