"""Loss curves small enough for a report: ``binned_curves`` reduces a stage's per-step training rows
(``metrics.jsonl``, one row per optimiser step) to at most ``max_points`` points; ``final_losses`` is the
report's final value of each loss term."""
from __future__ import annotations

import math
import numbers
from typing import Iterable, Mapping, Optional, Sequence

LOSS_KEYS = ("loss", "l_act", "l_evt", "l_deriv")  # the loss terms a report plots (train.losses.METRIC_KEYS)


def _finite(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def binned_curves(rows: Iterable[Mapping], max_points: int = 100,
                  keys: Sequence[str] = LOSS_KEYS) -> dict[str, list[Optional[float]]]:
    """``{"step": [P floats], key: [P floats or None], ...}``, P <= ``max_points``: the training rows (``kind``
    "train", or no ``kind``; other kinds such as "eval" are ignored) in ``max_points`` equal-width bins over
    their step range [min, max] (the last bin closed), each point the mean step and the mean of each key over
    the rows of its bin; empty bins give no point.  With at most ``max_points`` rows every row is its own
    point (in step order).  Non-finite or non-numeric values (and rows without the key) are left out of a
    mean; a point with none finite is None.  A key that no training row has is omitted.  Units are the
    rows': steps are optimiser steps, values the logged losses."""
    if isinstance(max_points, bool) or not isinstance(max_points, numbers.Integral) or max_points < 1:
        raise ValueError(f"max_points must be an int >= 1, got {max_points!r}")
    m = int(max_points)
    train = [r for r in rows if r.get("kind", "train") == "train"]
    for i, r in enumerate(train):
        if not _finite(r.get("step")):
            raise ValueError(f"training row {i} has no finite 'step': {dict(r)!r}")
    train.sort(key=lambda r: r["step"])  # stable: rows of one step keep their order
    present = [k for k in keys if any(k in r for r in train)]
    if len(train) <= m:
        bins = [[r] for r in train]
    else:
        lo, hi = train[0]["step"], train[-1]["step"]
        span = hi - lo
        bins = [[] for _ in range(m)]
        for r in train:  # bin b holds lo + b * span / m <= step < lo + (b + 1) * span / m
            b = 0 if span == 0 else min(int((r["step"] - lo) * m // span), m - 1)
            bins[b].append(r)
    out: dict[str, list] = {"step": [], **{k: [] for k in present}}
    for rs in bins:
        if not rs:
            continue
        out["step"].append(float(sum(r["step"] for r in rs) / len(rs)))
        for k in present:
            vals = [r[k] for r in rs if _finite(r.get(k))]
            out[k].append(float(sum(vals) / len(vals)) if vals else None)
    return out


def final_losses(rows: Sequence[Mapping], keys: Sequence[str] = LOSS_KEYS) -> dict[str, float]:
    """``{key: mean over the last 5 % of rows (at least one)}`` for each of ``keys`` that the tail's first row
    has: a stage's final loss terms as run_all's report records them (``training``)."""
    tail = list(rows)[-max(1, len(rows) // 20):]
    return {k: float(sum(r[k] for r in tail) / len(tail)) for k in keys if k in tail[0]}
