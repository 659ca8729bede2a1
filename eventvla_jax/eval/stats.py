"""Success-rate statistics: Wilson score intervals and pooling of per-cell counts.

All functions are host-side NumPy (float64) and vectorised over any leading shape.
A "cell" is ``(successes, n)``; rates are fractions in [0, 1] (multiply by 100 for %).
"""
from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % standard-normal quantile

__all__ = ["Z95", "wilson", "rate", "pool", "mean_rate"]


def _counts(successes, n) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(successes)
    m = np.asarray(n)
    for name, a in (("successes", s), ("n", m)):
        if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
            raise ValueError(f"{name} must be integer counts, got dtype {a.dtype}")
        if a.size and not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite, got {a}")
        if a.size and (np.any(a < 0) or np.any(a != np.round(a))):
            raise ValueError(f"{name} must be non-negative whole numbers, got {a}")
    s, m = np.broadcast_arrays(s.astype(np.float64), m.astype(np.float64))
    if s.size and np.any(s > m):
        raise ValueError(f"successes must be <= n, got successes={s} n={m}")
    return s, m


def wilson(successes, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval ``(lo, hi)`` of a binomial proportion, float64 fractions in [0, 1].

    successes, n: counts (any broadcastable shapes, integer valued). ``n == 0`` gives the
    uninformative interval ``(0, 1)``. ``z`` is the normal quantile (default 95 %, two-sided).
    ``centre = (p + z^2 / 2n) / (1 + z^2 / n)``, ``half = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2)``.
    """
    if not (np.isfinite(z) and z > 0):
        raise ValueError(f"z must be a positive finite number, got {z!r}")
    s, m = _counts(successes, n)
    empty = m == 0
    mm = np.where(empty, 1.0, m)
    p = s / mm
    z2 = z * z
    denom = 1.0 + z2 / mm
    centre = (p + z2 / (2.0 * mm)) / denom
    half = z / denom * np.sqrt(np.maximum(p * (1.0 - p) / mm + z2 / (4.0 * mm * mm), 0.0))
    lo = np.where(empty, 0.0, np.clip(centre - half, 0.0, 1.0))
    hi = np.where(empty, 1.0, np.clip(centre + half, 0.0, 1.0))
    # exact ends: 0 successes -> lo = 0, n successes -> hi = 1 (clip removes rounding noise)
    lo = np.where(s == 0, 0.0, lo)
    hi = np.where((s == m) & ~empty, 1.0, hi)
    return lo, hi


def rate(successes, n) -> np.ndarray:
    """Success fraction ``successes / n`` float64 (NaN where ``n == 0``)."""
    s, m = _counts(successes, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m == 0, np.nan, s / np.where(m == 0, 1.0, m))


def pool(cells: Iterable[tuple[int, int]]) -> tuple[int, int]:
    """Sum of ``(successes, n)`` cells -> one ``(successes, n)`` (pooled trials, as the paper's SR over
    all trials of a suite)."""
    s_tot, n_tot = 0, 0
    for s, n in cells:
        s_arr, n_arr = _counts(s, n)
        s_tot += int(s_arr.sum())
        n_tot += int(n_arr.sum())
    return s_tot, n_tot


def mean_rate(cells: Mapping[str, tuple[int, int]] | Iterable[tuple[int, int]]) -> float:
    """Unweighted mean of the cells' success fractions (the paper's "Avg." column: mean over suites).

    Cells with ``n == 0`` are skipped; NaN if none has trials."""
    vals = cells.values() if isinstance(cells, Mapping) else cells
    rs = [float(rate(s, n)) for s, n in vals if int(n) > 0]
    return float(np.mean(rs)) if rs else float("nan")
