"""Evaluation reports: the Table 1 / 2 layout with Wilson intervals (Markdown, JSON), a success-vs-level
plot (PNG, needs the ``viz`` extra: matplotlib) and rollout videos (GIF via Pillow).

Counts are given as ``counts[method][level][suite] = (successes, n)`` (ints).  Every cell shows the
success rate in % with its Wilson 95 % interval, ``94.4 [92.0, 96.1]``.  The ``Avg.`` column pools
the trials of the suites (equal to the paper's mean over suites when every suite has the same
number of trials, as in the paper's 500 per suite); its interval is the Wilson interval of the
pooled counts.
"""
from __future__ import annotations

import json
import math
import os
from typing import Mapping, Optional, Sequence

import numpy as np

from .. import degrade
from .stats import Z95, paired_difference, pool, rate, wilson

__all__ = ["EPISODE_FIELDS", "cross_run_paired", "LEVEL_DISPLAY", "SUITE_DISPLAY", "validate_counts", "table_rows", "markdown_table", "to_json",
           "write_report", "plot_levels", "video_strip", "write_gif", "PHASE_DISPLAY", "pool_phases", "phase_note", "phase_table",
           "paired_outcomes", "paired_comparisons", "paired_table"]

LEVEL_DISPLAY = degrade.LEVEL_DISPLAY  # level name -> its display name (the paper's four and the stress levels)
SUITE_DISPLAY = {"spatial": "Spatial", "object": "Object", "goal": "Goal", "long": "Long"}

Counts = Mapping[str, Mapping[str, Mapping[str, tuple]]]

# eventvla_jax.sim.env.PHASES: success, or how far a failed episode got on its task's probe object
PHASE_DISPLAY = {"success": "success", "not_reached": "never reached the object",
                 "not_lifted": "reached, never lifted it", "not_placed": "lifted, not placed",
                 "no_probe": "failed (task without a probe object)"}


def _names(counts: Counts) -> tuple[list, list, list]:
    methods = list(counts)
    levels, suites = [], []
    for m in methods:
        for lv, per_suite in counts[m].items():
            if lv not in levels:
                levels.append(lv)
            for s in per_suite:
                if s not in suites:
                    suites.append(s)
    return methods, levels, suites


def validate_counts(counts: Counts, levels: Optional[Sequence[str]] = None,
                    suites: Optional[Sequence[str]] = None) -> tuple[list, list, list]:
    """Check the nested counts (complete grid, whole non-negative numbers, successes <= n, n >= 1,
    known level names); returns ``(methods, levels, suites)`` in the given order."""
    if not isinstance(counts, Mapping) or not counts:
        raise ValueError("counts must be a non-empty mapping method -> level -> suite -> (successes, n)")
    methods, lv_found, su_found = _names(counts)
    levels = lv_found if levels is None else list(levels)
    suites = su_found if suites is None else list(suites)
    for lv in levels:
        degrade.get_level(lv)  # ValueError listing the valid names
    for m in methods:
        for lv in levels:
            if lv not in counts[m]:
                raise ValueError(f"counts[{m!r}] has no level {lv!r} (has {list(counts[m])})")
            for s in suites:
                if s not in counts[m][lv]:
                    raise ValueError(f"counts[{m!r}][{lv!r}] has no suite {s!r} (has {list(counts[m][lv])})")
                cell = counts[m][lv][s]
                if not (isinstance(cell, (tuple, list)) and len(cell) == 2):
                    raise ValueError(f"counts[{m!r}][{lv!r}][{s!r}] must be (successes, n), got {cell!r}")
                k, n = cell
                if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (k, n)):
                    raise ValueError(f"counts[{m!r}][{lv!r}][{s!r}] must hold ints, got {cell!r}")
                if n < 1 or k < 0 or k > n:
                    raise ValueError(f"counts[{m!r}][{lv!r}][{s!r}] = {cell!r}: need 0 <= successes <= n and n >= 1")
    return methods, levels, suites


def _cell(k: int, n: int, z: float) -> dict:
    lo, hi = wilson(k, n, z)
    return {"successes": int(k), "n": int(n), "rate": float(rate(k, n)), "ci_lo": float(lo), "ci_hi": float(hi)}


def table_rows(counts: Counts, levels=None, suites=None, z: float = Z95) -> list[dict]:
    """One dict per (level, method): ``{"level", "method", "cells": {suite: cell}, "average": cell}``,
    a cell being ``{"successes", "n", "rate", "ci_lo", "ci_hi"}`` (fractions)."""
    methods, levels, suites = validate_counts(counts, levels, suites)
    rows = []
    for lv in levels:
        for m in methods:
            cells = {s: _cell(*counts[m][lv][s], z) for s in suites}
            avg = _cell(*pool(counts[m][lv][s] for s in suites), z)
            rows.append({"level": lv, "method": m, "cells": cells, "average": avg})
    return rows


def _fmt(cell: dict, digits: int) -> str:
    p = lambda x: f"{100.0 * x:.{digits}f}"  # noqa: E731
    return f"{p(cell['rate'])} [{p(cell['ci_lo'])}, {p(cell['ci_hi'])}]"


def markdown_table(counts: Counts, levels=None, suites=None, *, digits: int = 1, z: float = Z95,
                   title: Optional[str] = None) -> str:
    """The Table 1/2 layout: ``| Level | Method | <suites> | Avg. |``, rates in % with Wilson intervals.

    Per level, the best rate of each column is bold (ties all bold) when there are several methods."""
    rows = table_rows(counts, levels, suites, z)
    methods, levels, suites = validate_counts(counts, levels, suites)
    cols = [SUITE_DISPLAY.get(s, s) for s in suites] + ["Avg."]
    out = [] if title is None else [f"**{title}**", ""]
    out.append("| Level | Method | " + " | ".join(cols) + " |")
    out.append("|---|---|" + "---|" * len(cols))
    for lv in levels:
        lv_rows = [r for r in rows if r["level"] == lv]
        best = {}
        for s in suites + ["__avg__"]:
            vals = [(r["average"] if s == "__avg__" else r["cells"][s])["rate"] for r in lv_rows]
            best[s] = max(vals)
        for r in lv_rows:
            items = []
            for s in suites + ["__avg__"]:
                c = r["average"] if s == "__avg__" else r["cells"][s]
                txt = _fmt(c, digits)
                if len(lv_rows) > 1 and c["rate"] == best[s]:
                    txt = f"**{txt}**"
                items.append(txt)
            out.append(f"| {LEVEL_DISPLAY.get(lv, lv)} | {r['method']} | " + " | ".join(items) + " |")
    conf = 100.0 * (2.0 * _phi(z) - 1.0)
    n_all = sorted({c["n"] for r in rows for c in r["cells"].values()})
    out += ["", f"Success rate (%) [Wilson {conf:.0f} % interval]; trials per cell: "
            + ", ".join(str(n) for n in n_all) + "; Avg. pools the suites' trials."]
    return "\n".join(out) + "\n"


def pool_phases(phases: Mapping) -> dict:
    """``{method: {level: {phase: episodes}}}`` pooled over suites and tasks from
    ``phases[method][level][suite][task] = {phase: episodes}`` (results.json ``meta.phases``); methods
    and levels without any recorded episode are left out; ValueError on an unknown phase name."""
    out = {}
    for m, per_lv in phases.items():
        for lv, per_suite in per_lv.items():
            tot = {}
            for per_task in per_suite.values():
                for ph in per_task.values():
                    for name, n in ph.items():
                        if name not in PHASE_DISPLAY:
                            raise ValueError(f"unknown failure phase {name!r} ({m}, {lv}); known: {list(PHASE_DISPLAY)}")
                        tot[name] = tot.get(name, 0) + int(n)
            if tot:
                out.setdefault(m, {})[lv] = tot
    return out


def phase_note() -> str:
    """One sentence on what the phases mean, with the env's thresholds."""
    from ..sim.env import LIFT_HEIGHT, REACH_MARGIN

    return (f"Pooled over tasks; the phases follow each task's first moved object (`sim.env.PHASES`): reached = the "
            f"TCP came within {100 * REACH_MARGIN:g} cm of its bounding box, lifted = its base rose "
            f"{100 * LIFT_HEIGHT:g} cm above its start.")


def phase_table(phases: Optional[Mapping], levels: Sequence[str]) -> str:
    """Markdown: per level and method, how many episodes ended in each phase (``pool_phases``), as
    ``count (percent of the cell's episodes)``, then :func:`phase_note`; '' when nothing was recorded.
    Columns are the phases that occur."""
    pooled = pool_phases(phases or {})
    if not pooled:
        return ""
    names = [p for p in PHASE_DISPLAY if any(p in c for v in pooled.values() for c in v.values())]
    out = ["| Level | Method | episodes | " + " | ".join(PHASE_DISPLAY[p] for p in names) + " |",
           "|---|---|---|" + "---|" * len(names)]
    for lv in levels:
        for m, v in pooled.items():
            if lv not in v:
                continue
            n = sum(v[lv].values())
            cells = [f"{v[lv].get(p, 0)} ({100.0 * v[lv].get(p, 0) / n:.0f} %)" for p in names]
            out.append(f"| {LEVEL_DISPLAY.get(lv, lv)} | {m} | {n} | " + " | ".join(cells) + " |")
    out += ["", phase_note()]
    return "\n".join(out) + "\n"


def paired_outcomes(episodes: Mapping, method: str, level: str, suites: Sequence[str]) -> Optional[dict]:
    """``{(suite, task, trial): solved}`` of one method at one level from
    ``episodes[method][level][suite][task] = "0110..."`` (results.json ``meta.episodes``); None when a
    suite has no recorded episodes (units evaluated before they were recorded)."""
    per_suite = ((episodes or {}).get(method) or {}).get(level) or {}
    out = {}
    for s in suites:
        if not per_suite.get(s):
            return None
        for task, bits in per_suite[s].items():
            if not isinstance(bits, str) or set(bits) - {"0", "1"}:
                raise ValueError(f"episodes[{method!r}][{level!r}][{s!r}][{task!r}] must be a 0/1 string, got {bits!r}")
            out.update({(s, task, j): c == "1" for j, c in enumerate(bits)})
    return out


def paired_comparisons(episodes: Mapping, comparisons: Sequence[tuple], suites: Sequence[str], *,
                       z: float = Z95) -> list[dict]:
    """Paired differences (:func:`eventvla_jax.eval.stats.paired_difference`) over the episodes two
    cells share.  comparisons: ``(method A, level A, method B, level B)`` tuples; a comparison whose
    cells lack recorded episodes, or share none, is left out.  Each row: the four names, ``n`` (shared
    episodes) and the paired statistics."""
    rows = []
    for ma, la, mb, lb in comparisons:
        a, b = paired_outcomes(episodes, ma, la, suites), paired_outcomes(episodes, mb, lb, suites)
        if a is None or b is None:
            continue
        keys = sorted(set(a) & set(b))
        if not keys:
            continue
        d = paired_difference(np.array([a[k] for k in keys]), np.array([b[k] for k in keys]), z)
        rows.append({"a": ma, "level_a": la, "b": mb, "level_b": lb, **d})
    return rows


# run-config fields that fix an evaluation's episodes (start states, noise draws, horizon): two runs that agree
# on them met the same episodes, so their per-episode outcomes pair across runs
# (collisions: the physics the episodes ran on; absent = "full", the model before "coarse" became the default)
EPISODE_FIELDS = ("seed", "suites", "tasks", "layout_shift", "wait_steps", "max_steps", "collisions")


def cross_run_paired(doc_a: Mapping, method_a: str, doc_b: Mapping, method_b: str, *, name_a: str = "A",
                     name_b: str = "B", z: float = Z95) -> list[dict]:
    """Paired comparisons of one method of run A with one method of run B at every level both evaluated
    (rows as :func:`paired_comparisons`, labelled ``"<name>: <method>"``).  doc_a / doc_b: run reports
    (``report.json``: ``run_config`` and ``episodes``).  ValueError naming the field if the runs differ in
    one of :data:`EPISODE_FIELDS` (their episodes are not the same; ``layout_shift`` absent = 0, ``collisions`` absent = "full", a field
    absent from both is taken as equal), if a report lacks per-episode outcomes or the method, or if they
    share no level."""
    ra, rb = doc_a.get("run_config") or {}, doc_b.get("run_config") or {}
    for f in EPISODE_FIELDS:
        va, vb = ra.get(f), rb.get(f)
        if f == "layout_shift":
            va, vb = float(va or 0.0), float(vb or 0.0)
        if f == "collisions":
            va, vb = va or "full", vb or "full"
        if va != vb:
            raise ValueError(f"runs {name_a} and {name_b} did not evaluate the same episodes: run_config.{f} is "
                             f"{va!r} against {vb!r}")
    eps = {}
    for doc, m, n in ((doc_a, method_a, name_a), (doc_b, method_b, name_b)):
        per = (doc.get("episodes") or {})
        if not per:
            raise ValueError(f"run {n} records no per-episode outcomes (report.json 'episodes'; re-evaluate it)")
        if m not in per:
            raise ValueError(f"run {n} has no episodes of method {m!r}; it has {sorted(per)}")
        eps[f"{n}: {m}"] = per[m]
    la, lb = eps[f"{name_a}: {method_a}"], eps[f"{name_b}: {method_b}"]
    levels = [lv for lv in la if lv in lb]
    if not levels:
        raise ValueError(f"runs {name_a} and {name_b} share no evaluated level ({sorted(la)} / {sorted(lb)})")
    plan = [(f"{name_a}: {method_a}", lv, f"{name_b}: {method_b}", lv) for lv in levels]
    return paired_comparisons(eps, plan, list(ra.get("suites") or []), z=z)


def paired_table(rows: Sequence[dict]) -> str:
    """Markdown of :func:`paired_comparisons` rows: the difference A - B in points with its 95 %
    interval (Bonett-Price, paired), the discordant episodes and the exact McNemar p-value; '' without rows."""
    if not rows:
        return ""
    out = ["| A | B | episodes | A - B (points) [95 %] | solved by A only / B only | McNemar p |",
           "|---|---|---|---|---|---|"]
    def pts(x: float) -> str:  # signed points, one decimal, never "-0.0"
        v = round(100.0 * float(x), 1)
        return f"{(0.0 if v == 0 else v):+.1f}"

    def name(m: str, lv: str) -> str:
        return f"{m} @ {LEVEL_DISPLAY.get(lv, lv)}"

    for r in rows:
        out.append(f"| {name(r['a'], r['level_a'])} | {name(r['b'], r['level_b'])} | {r['n']} | "
                   f"{pts(r['diff'])} [{pts(r['ci_lo'])}, {pts(r['ci_hi'])}] | "
                   f"{r['only_a']} / {r['only_b']} | {r['p_mcnemar']:.3g} |")
    out += ["", "Paired over the same episodes (an episode's start state depends on seed, task and trial only, so "
            "every method and level meets the same ones): Bonett and Price's adjusted Wald interval for paired "
            "proportions (2012) and the exact McNemar test on the discordant episodes."]
    return "\n".join(out) + "\n"


def _phi(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def to_json(counts: Counts, levels=None, suites=None, *, z: float = Z95, meta: Optional[dict] = None) -> dict:
    """JSON-able dict: ``methods``, ``levels``, ``suites``, ``z``, ``rows`` (see :func:`table_rows`), ``meta``."""
    methods, levels, suites = validate_counts(counts, levels, suites)
    return {"methods": methods, "levels": levels, "suites": suites, "z": float(z),
            "rows": table_rows(counts, levels, suites, z), "meta": dict(meta or {})}


def write_report(out_dir: str | os.PathLike, counts: Counts, levels=None, suites=None, *, z: float = Z95,
                 meta: Optional[dict] = None, plot: bool = True) -> dict:
    """Write ``results.md``, ``results.json`` and (if matplotlib is there) ``success_vs_level.png``
    into ``out_dir``; returns ``{"markdown": path, "json": path, "plot": path or None}``."""
    os.makedirs(out_dir, exist_ok=True)
    md = markdown_table(counts, levels, suites, z=z)
    doc = to_json(counts, levels, suites, z=z, meta=meta)
    p_md = os.path.join(out_dir, "results.md")
    p_js = os.path.join(out_dir, "results.json")
    with open(p_md, "w") as f:
        f.write(md)
    with open(p_js, "w") as f:
        json.dump(doc, f, indent=1, sort_keys=True)
    p_png = plot_levels(os.path.join(out_dir, "success_vs_level.png"), counts, levels, suites, z=z) if plot else None
    return {"markdown": p_md, "json": p_js, "plot": p_png}


def plot_levels(path: str | os.PathLike, counts: Counts, levels=None, suites=None, *, z: float = Z95) -> Optional[str]:
    """PNG of the pooled success rate (%) vs level, one line per method, Wilson error bars.

    Returns the path, or None (with a message on stdout) if matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("plot skipped: matplotlib is not installed (pip install 'eventvla-jax[viz]')")
        return None
    rows = table_rows(counts, levels, suites, z)
    methods, levels, _ = validate_counts(counts, levels, suites)
    x = np.arange(len(levels))
    fig, ax = plt.subplots(figsize=(5.0, 3.5), dpi=120)
    for m in methods:
        avg = [next(r["average"] for r in rows if r["level"] == lv and r["method"] == m) for lv in levels]
        y = np.array([100 * c["rate"] for c in avg])
        err = np.array([[100 * (c["rate"] - c["ci_lo"]) for c in avg], [100 * (c["ci_hi"] - c["rate"]) for c in avg]])
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=m)
    ax.set_xticks(x, [LEVEL_DISPLAY.get(lv, lv) for lv in levels])
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return os.fspath(path)


def video_strip(frames: Mapping[str, np.ndarray], *, scale: int = 1) -> np.ndarray:
    """``{'rgb', 'degraded', 'events'}`` each (F, H, W, C) float in [0, 1] -> (F, H*s, 3*W*s, 3) uint8,
    panels side by side (RGB | degraded RGB | events). Event maps with 2 channels get a zero third
    channel, 1 channel is shown as gray; values are clipped to [0, 1]."""
    if not isinstance(scale, int) or scale < 1:
        raise ValueError(f"scale must be an int >= 1, got {scale!r}")
    panels = []
    shape = None
    for name in ("rgb", "degraded", "events"):
        if name not in frames:
            raise ValueError(f"frames must have keys 'rgb', 'degraded', 'events'; missing {name!r}")
        a = np.asarray(frames[name], np.float32)
        if a.ndim != 4 or a.shape[-1] not in (1, 2, 3):
            raise ValueError(f"frames[{name!r}] must be (F, H, W, C) with C in 1..3, got {a.shape}")
        if a.shape[-1] == 1:
            a = np.repeat(a, 3, -1)
        elif a.shape[-1] == 2:
            a = np.concatenate([a, np.zeros_like(a[..., :1])], -1)
        if shape is not None and a.shape != shape:
            raise ValueError(f"frames[{name!r}] has shape {a.shape}, expected {shape} like the others")
        shape = a.shape
        panels.append(a)
    strip = np.concatenate(panels, axis=2)
    strip = np.nan_to_num(np.clip(strip, 0.0, 1.0))
    if scale > 1:
        strip = strip.repeat(scale, 1).repeat(scale, 2)
    return np.round(strip * 255.0).astype(np.uint8)


def write_gif(path: str | os.PathLike, frames: Mapping[str, np.ndarray], *, fps: float = 10.0,
              scale: int = 2) -> str:
    """Write a looping GIF of :func:`video_strip` frames (Pillow); returns the path."""
    from PIL import Image

    if not (fps > 0):
        raise ValueError(f"fps must be > 0, got {fps!r}")
    strip = video_strip(frames, scale=scale)
    if strip.shape[0] == 0:
        raise ValueError("no frames to write")
    images = [Image.fromarray(f) for f in strip]
    images[0].save(os.fspath(path), save_all=True, append_images=images[1:], duration=int(round(1000.0 / fps)),
                   loop=0)
    return os.fspath(path)
