"""Success-rate statistics: Wilson score intervals, pooling of per-cell counts, and paired comparisons.

All functions are host-side NumPy (float64) and vectorised over any leading shape.
A "cell" is ``(successes, n)``; rates are fractions in [0, 1] (multiply by 100 for %).
*Paired* outcomes are two 0/1 vectors over the same episodes (an evaluation keys every episode by
seed, task and trial only, so two methods, or one method at two levels, meet the same start states):
:func:`paired_difference` gives their difference in success rate with Bonett and Price's paired
interval and the exact McNemar test, which use the pairing that two independent Wilson intervals ignore.
"""
from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % standard-normal quantile

__all__ = ["Z95", "wilson", "rate", "pool", "mean_rate", "paired_difference", "mcnemar_exact"]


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


def _outcomes(x, name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D vector of 0/1 episode outcomes, got shape {a.shape}")
    if a.dtype != bool:
        if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)) or \
                (a.size and not np.all((a == 0) | (a == 1))):
            raise ValueError(f"{name} must hold 0/1 (or bool) episode outcomes, got {a!r}")
    return a.astype(bool)


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs: ``only_a`` episodes that A solved and
    B did not, ``only_b`` the reverse.  Under H0 each discordant pair goes either way with p = 1/2, so
    ``p = min(1, 2 P[X <= min(only_a, only_b)])`` for ``X ~ Binomial(only_a + only_b, 1/2)``; 1 without
    discordant pairs."""
    for name, v in (("only_a", only_a), ("only_b", only_b)):
        if isinstance(v, bool) or int(v) != v or v < 0:
            raise ValueError(f"{name} must be a non-negative whole number, got {v!r}")
    m, k = int(only_a) + int(only_b), min(int(only_a), int(only_b))
    if m == 0:
        return 1.0
    # log-space binomial pmf: exact enough for any sweep size (m up to ~1e5)
    from math import lgamma, log, exp

    logs = [lgamma(m + 1) - lgamma(i + 1) - lgamma(m - i + 1) - m * log(2.0) for i in range(k + 1)]
    top = max(logs)
    cdf = exp(top) * sum(exp(v - top) for v in logs)
    return float(min(1.0, 2.0 * cdf))


def paired_difference(a, b, z: float = Z95) -> dict:
    """Difference in success rate of two paired outcome vectors, A minus B.

    a, b: ``(N,)`` 0/1 or bool outcomes of the same N episodes (same order).  Returns
    ``{"n", "rate_a", "rate_b", "diff", "ci_lo", "ci_hi", "both", "only_a", "only_b", "neither", "p_mcnemar"}``
    (rates and bounds as fractions; ``diff`` = rate_a - rate_b in [-1, 1]).  The interval is Bonett and
    Price's adjusted Wald interval for paired proportions (2012): with ``pa = (only_a + 1) / (N + 2)`` and
    ``pb = (only_b + 1) / (N + 2)``, ``pa - pb +- z sqrt((pa + pb - (pa - pb)^2) / (N + 2))``, clipped to
    [-1, 1]; unlike Newcombe's hybrid interval it does not collapse to a point when no episode is
    discordant.  ``p_mcnemar``: :func:`mcnemar_exact` of the discordant counts."""
    if not (np.isfinite(z) and z > 0):
        raise ValueError(f"z must be a positive finite number, got {z!r}")
    x, y = _outcomes(a, "a"), _outcomes(b, "b")
    if x.shape != y.shape:
        raise ValueError(f"a and b must score the same episodes, got {x.shape[0]} and {y.shape[0]} outcomes")
    n = int(x.size)
    if n == 0:
        raise ValueError("paired_difference needs at least one episode")
    both, only_a = int(np.sum(x & y)), int(np.sum(x & ~y))
    only_b, neither = int(np.sum(~x & y)), int(np.sum(~x & ~y))
    pa, pb = (only_a + 1.0) / (n + 2.0), (only_b + 1.0) / (n + 2.0)
    half = z * np.sqrt(max(pa + pb - (pa - pb) ** 2, 0.0) / (n + 2.0))
    return {"n": n, "rate_a": (both + only_a) / n, "rate_b": (both + only_b) / n, "diff": (only_a - only_b) / n,
            "ci_lo": float(max(-1.0, pa - pb - half)), "ci_hi": float(min(1.0, pa - pb + half)),
            "both": both, "only_a": only_a, "only_b": only_b, "neither": neither,
            "p_mcnemar": mcnemar_exact(only_a, only_b)}
