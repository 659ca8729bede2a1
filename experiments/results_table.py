"""RESULTS.md from the committed run reports: ``python experiments/results_table.py [--out RESULTS.md] [--no-plots]``.

Reads every ``results/learning/*.json`` (a run's ``results/report.json`` as ``run_all`` writes it,
copied under a name of its own) and writes, per run, its command, card, date and commit, the
training losses (final values; with the report's ``curves``, a loss-curve plot ``<run>_loss.png``
written beside the JSON unless ``--no-plots``, needs matplotlib), the Table 1/2 layout (success
rate with its Wilson 95 % interval per level and suite) and the Table 3 rows; and, first, two
summary tables: what was tried (each run's recipe knobs -- demos, image size, cameras, layout shift, steps,
stage-3 RGB, event-path dropout, how much of each chunk runs, the collision model -- with its final stage-3 action losses) and
each method's Clean and hardest-level rates.  Every number
comes from those files; the page says which commit made each.

    python experiments/results_table.py --add-curves RUN_DIR results/learning/NAME.json [--force]

adds ``curves`` (``eventvla_jax.train.curves.binned_curves`` of each training stage's ``metrics.jsonl``) and
``curves_from`` (RUN_DIR) to a committed report made before reports had them, from the run folder it came
from: the stages are the report's ``training`` keys, each read from ``RUN_DIR/<stage>``, and each must have
as many training rows as the report's ``steps`` and its final loss (else nothing is written).  Existing curves are kept unless
``--force``.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
from typing import Optional

from eventvla_jax.eval import report as report_lib
from eventvla_jax.eval.stats import Z95, pool, wilson
from eventvla_jax.pipeline.jsonio import write_json_atomic
from eventvla_jax.pipeline.provenance import code_tag
from eventvla_jax.pipeline.runs import METHODS

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

HEAD = """# Results

Success rates of policies trained and evaluated by this repository's main job
(`experiments/run_all.py`), one section per committed run (`results/learning/*.json`, each the run's
`report.json` with its run config, overrides, experiment config and git commit inside). Rates are in %
with Wilson 95 % score intervals over the pooled rollouts (tasks x trials). Loss curves, where a report has
them, are each stage's training rows averaged in at most 100 equal step bins. This page is generated:
`python experiments/results_table.py`.
"""


def _check_report(p: str, doc: dict) -> None:
    for k in ("run_config", "counts", "table3"):
        if k not in doc:
            raise ValueError(f"{p}: not a run_all report.json (no {k!r})")


def load(paths) -> list[tuple[str, dict]]:
    out = []
    for p in sorted(paths):
        with open(p) as f:
            doc = json.load(f)
        _check_report(p, doc)
        out.append((os.path.splitext(os.path.basename(p))[0], doc))
    return out


def loss_plot_path(json_path: str) -> str:
    """The loss-curve PNG of the report ``json_path``: ``<run>_loss.png`` beside it."""
    return os.path.splitext(json_path)[0] + "_loss.png"


LOSS_LINES = (("loss", "-", "loss"), ("l_act", "--", "L_act"))  # key, line style, legend
# the held-out episodes' open-loop errors (eventvla_jax.train.validation), at the "val_step" points
VAL_LINES = (("val_l_act", "s-", "held-out L_act"), ("val_l_act_ll_severe", "v:", "held-out, LL-Severe RGB"),
             ("val_l_act_no_events", "^:", "held-out, events off"))
STAGE_ORDER = ("pretrain_rgb", "distill_events")  # panels in the job's order; the train_* stages follow


def plot_loss_curves(path: str, name: str, curves: dict) -> Optional[str]:
    """PNG of a report's ``curves`` (``{stage: {"step": [...], "loss": [...], ...}}``): one panel per stage,
    loss (solid) and L_act (dashed) against the optimiser step, log-scale y.  Returns the path, or None (with
    a message on stdout) if matplotlib is not installed.  Same curves, same matplotlib: same bytes."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("loss plot skipped: matplotlib is not installed (pip install 'eventvla-jax[viz]')")
        return None
    stages = sorted(curves, key=lambda st: STAGE_ORDER.index(st) if st in STAGE_ORDER else len(STAGE_ORDER))
    ncols = min(3, len(stages))
    nrows = math.ceil(len(stages) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 2.7 * nrows + 0.4), dpi=100, squeeze=False)
    for ax, st in zip(axes.flat, stages):
        c = curves[st]
        for key, style, label in LOSS_LINES:
            if key in c:
                y = [math.nan if v is None else v for v in c[key]]
                ax.plot(c["step"], y, style, marker="o" if len(y) == 1 else None, label=label)
        for key, style, label in VAL_LINES:
            if key in c and c.get("val_step"):
                ax.plot(c["val_step"], [math.nan if v is None else v for v in c[key]], style, ms=3, label=label)
        ax.set_yscale("log", nonpositive="mask")
        ax.set_title(st, fontsize=9)
        ax.set_xlabel("optimiser step", fontsize=8)
        ax.set_ylabel("loss", fontsize=8)
        ax.tick_params(which="both", labelsize=7)
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(stages):]:
        ax.set_visible(False)
    fig.suptitle(f"{name}: training loss per stage (binned means)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
    return os.fspath(path)


def _pooled(counts: dict, method: str, level: str, suites) -> Optional[tuple[int, int]]:
    """(successes, trials) of ``method`` at ``level`` pooled over ``suites``, None where the run lacks them."""
    per = counts.get(method, {}).get(level)
    if not per or not any(s in per for s in suites):
        return None
    return pool(tuple(per[s]) for s in suites if s in per)


def _rate(counts: dict, method: str, level: str, suites) -> str:
    kn = _pooled(counts, method, level, suites)
    if kn is None:
        return "—"
    k, n = kn
    lo, hi = wilson(k, n, Z95)
    return f"{100 * k / n:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def stage3_rgb(doc: dict) -> str:
    """What RGB the run's stage 3 trained every method on (the experiment's ``train.low_light_prob``; a method's
    own augmentation, e.g. ``rgb_only_ll``, is in its label): 'clean' or 'low-light p=...'."""
    p = float(((doc.get("experiment") or {}).get("train") or {}).get("low_light_prob") or 0.0)
    return "clean" if p == 0 else f"low-light p={p:g}"


def event_camera(doc: dict) -> str:
    """Where the run's event camera sat (``policy.event_camera``; absent from older records: the agentview), with
    ", interpolated sub-frames" where its evaluation's DVS interpolated them (``run.event_frames="interp"``)."""
    where = ((doc.get("experiment") or {}).get("policy") or {}).get("event_camera", "agentview")
    interp = (doc.get("run_config") or {}).get("event_frames") == "interp"
    return where + (", interpolated sub-frames" if interp else "")


def section(name: str, doc: dict, loss_plot: Optional[str] = None, success_plot: Optional[str] = None) -> list[str]:
    """The run's part of the page; ``loss_plot`` / ``success_plot``: the links of its loss-curve and
    success-vs-level PNGs (none if None)."""
    r = doc["run_config"]
    git = doc.get("git") or {}
    commit = code_tag(git) if git.get("commit") else "?"
    lines = [f"## {name}", "", f"`{doc.get('command', 'experiments/run_all.py --config ' + r['name'])}`", "",
             f"Card: {doc.get('device', '?')} ({doc.get('platform', '?')})"
             + (f", latency timed on {doc['latency_device']}"
                if doc.get("latency_device") and doc["latency_device"] != doc.get("device") else "")
             + f"; finished {doc.get('finished', '?')}; "
             f"commit {commit}. Suites {', '.join(r['suites'])}"
             + ("" if r.get("tasks") is None else " (tasks: " + "; ".join(f"{s}: {', '.join(v)}"
                                                                       for s, v in r["tasks"].items()) + ")")
             + f"; {r['demos_per_task']} demos per task; {r['trials']} trials per task and level"
             + (f"; episodes capped at {r['max_steps']} control steps" if r.get("max_steps") else
                "; episodes run to the suite horizon") + f"; event camera: {event_camera(doc)}.", ""]
    if stage3_rgb(doc) != "clean":
        lines += [f"**Stage 3 of every method saw low-light RGB** ({stage3_rgb(doc)}: the experiment's "
                  "`train.low_light_prob`, a deviation from the paper's clean-RGB training): its *Ours* / *RGB only* "
                  "rows are the low-light-augmented ones, not the paper's recipe.", ""]
    stage_code = doc.get("stage_code") or {}
    tags = {n: (c["commit"][:10] + ("*" if c.get("dirty") else "")) if c else "?" for n, c in stage_code.items()}
    if len(set(tags.values())) > 1 or (tags and set(tags.values()) != {commit[:10] + ("*" if git.get("dirty") else "")}):
        by: dict = {}
        for n, t in tags.items():
            by.setdefault(t, []).append(n)
        lines += ["**Numbers from more than one commit:** " + "; ".join(f"{', '.join(v)} at {t}" for t, v in by.items())
                  + " (* uncommitted changes; ? not recorded).", ""]
    if doc.get("note"):
        lines += [doc["note"], ""]
    if success_plot:
        lines += [f"![success vs level]({success_plot})", ""]
    tr = doc.get("training") or {}
    if tr:
        held = any(v.get("held_out") for v in tr.values())
        head = "| stage | steps | final loss | final L_act |" + (
            " held-out L_act (clean / LL-Severe RGB / events off) |" if held else "")
        lines += [head, "|---|---|---|---|" + ("---|" if held else "")]
        for st, v in tr.items():
            row = f"| {st} | {v['steps']} | {v.get('loss', float('nan')):.4f} | {v.get('l_act', float('nan')):.4f} |"
            if held:
                h = v.get("held_out") or {}
                row += " " + " / ".join(f"{h[k]:.4f}" if k in h else "—" for k in
                                        ("val_l_act", "val_l_act_ll_severe", "val_l_act_no_events")) + " |"
            lines.append(row)
        if held:
            lines += ["", "Held-out: the open-loop L1 action error at the end of the stage on demo episodes no "
                      "stage trained on (`exp.val_episodes` per task; `eventvla_jax/train/validation.py`)."]
        lines.append("")
    if loss_plot:
        lines += [f"![loss curves]({loss_plot})", ""]
    counts = {m: {lv: {s: tuple(c) for s, c in per.items()} for lv, per in v.items()} for m, v in doc["counts"].items()}
    lines.append(report_lib.markdown_table(counts, list(r["levels"]), list(r["suites"])))
    per = doc.get("per_task")
    if per:
        tasks = sorted({(s, t) for m in per.values() for lv in m.values() for s, d in lv.items() for t in d})
        lines += ["Per task (successes / trials):", "",
                  "| Level | Method | " + " | ".join(f"{s}/{t}" for s, t in tasks) + " |",
                  "|---|---|" + "---|" * len(tasks)]
        for lv in r["levels"]:
            for m, v in per.items():
                cells = [("{}/{}".format(*v[lv][s][t]) if t in v.get(lv, {}).get(s, {}) else "—") for s, t in tasks]
                lines.append(f"| {report_lib.LEVEL_DISPLAY.get(lv, lv)} | {m} | " + " | ".join(cells) + " |")
        lines.append("")
    phases = report_lib.phase_table(doc.get("phases"), list(r["levels"]))
    if phases:
        lines += ["How the episodes ended:", "", phases]
    paired = report_lib.paired_table(doc.get("paired") or [])
    if paired:  # reports evaluated before the per-episode outcomes were recorded have none
        lines += ["Paired comparisons (same episodes):", "", paired]
    return lines


CORE = ("Ours", "Ours w/o event", "RGB only")  # always columns of the summary; other methods when a run has them


def summary_methods(runs) -> list[str]:
    """The summary's method columns: the three of Tables 1/2, then every other evaluated method of any run
    (controls, augmented variants, Table 3 rows) in the order the runs list them."""
    extra = []
    for _, doc in runs:
        for m in doc["counts"]:
            if m not in CORE and m not in extra:
                extra.append(m)
    return list(CORE) + extra


RECIPE_COLUMNS = ("demos / task", "px", "wrist RGB", "event camera", "layout shift (cm)", "stage-1 steps",
                  "stage-3 steps", "stage-3 RGB", "event-path dropout", "chunk steps run", "collisions")


def recipe(doc: dict) -> tuple[str, ...]:
    """The run's recipe knobs (:data:`RECIPE_COLUMNS`), read from its run and experiment configs; '—' where an
    older record lacks the field.  Chunk steps run: ``run.replan`` (None = the whole chunk, K); collisions:
    ``run.collisions`` (absent: "full", the model of every run made before "coarse" became the default)."""
    r = doc["run_config"]
    exp = doc.get("experiment") or {}
    pol, pre, tr = exp.get("policy") or {}, exp.get("pretrain") or {}, exp.get("train") or {}

    def get(d, k, fmt=str):
        return fmt(d[k]) if k in d and d[k] is not None else "—"

    shift = float(r.get("layout_shift") or 0.0)
    replan, k = r.get("replan"), pol.get("chunk_len")
    chunk = (str(replan) if replan else "all") + (f" of {k}" if k else "")
    return (str(r["demos_per_task"]), get(pol, "image_size"), get(pol, "use_wrist", lambda v: "yes" if v else "no"),
            event_camera(doc), f"±{100 * shift:g}" if shift else "0", get(pre, "num_steps", lambda v: f"{v:,}"),
            get(tr, "num_steps", lambda v: f"{v:,}"), stage3_rgb(doc),
            path_dropout(doc), chunk, str(r.get("collisions") or "full"))


def has_event_pathway(method: str) -> bool:
    """Whether stage 3 of ``method`` trains a routed event pathway that ``train.event_path_dropout`` applies to
    (not RGB only, which has none, nor the blind controls; unknown names count as routed)."""
    m = METHODS.get(method)
    return m is None or (m.overrides.get("fusion", "routed") != "none" and not m.overrides.get("blind", False))


def path_dropout(doc: dict) -> str:
    """The event-path dropout column: ``train.event_path_dropout`` where the run trained a method it applies
    to (:func:`has_event_pathway`), 'n/a' where it trained none, '—' where an older record lacks the config."""
    exp = doc.get("experiment") or {}
    if not exp:
        return "—"
    trained = [s[len("train_"):] for s in (doc.get("training") or {}) if s.startswith("train_")]
    if trained and not any(has_event_pathway(m) for m in trained):
        return "n/a"
    tr = exp.get("train") or {}
    img = float(tr.get("image_dropout") or 0.0)  # TrainConfig.image_dropout, event policies only
    spare = ", clean RGB only" if tr.get("event_path_dropout_clean_only") else ""  # the dark samples keep events
    return f"{float(tr.get('event_path_dropout') or 0.0):g}{spare}" + (f", image {img:g}" if img else "")


def stage3_losses(doc: dict) -> str:
    """Each stage-3 method's final action loss (``training['train_<method>']['l_act']``), by its table label:
    'Ours 0.066<br>RGB only 0.081'; '—' where the run trained none."""
    out = []
    for stage, v in (doc.get("training") or {}).items():
        method = stage[len("train_"):] if stage.startswith("train_") else None
        if method and "l_act" in v:
            label = METHODS[method].label if method in METHODS else method
            out.append(f"{label} {v['l_act']:.3f}")
    return "<br>".join(out) or "—"


def summary(runs) -> list[str]:
    """Two tables: the recipe of each run (what was tried, with the final stage-3 action losses and the card),
    then each method's Clean and hardest-level rates; the full overrides are in each run's command below."""
    methods = summary_methods(runs)
    lines = ["## What was tried", "",
             "| run | " + " | ".join(RECIPE_COLUMNS) + " | stage-3 final L_act | card |",
             "|---|" + "---|" * (len(RECIPE_COLUMNS) + 2)]
    for name, doc in runs:
        lines.append(f"| {name} | " + " | ".join(recipe(doc)) + f" | {stage3_losses(doc)} | {doc.get('device', '?')} |")
    lines += ["", "Stage-3 RGB: what stage 3 trained every method on (clean: the paper's recipe; low-light: the "
              "experiment's augmentation, so its Ours / RGB only are augmented rows); a method's own augmentation is "
              "in its name.  Card: where the evaluation ran (a run's section says where its stages were trained).", "",
              "## Summary of the runs", "",
              "| run | hardest level | " + " | ".join(f"{m} {lv}" for m in methods for lv in ("Clean", "hardest"))
              + " |",
              "|---|---|" + "---|" * (2 * len(methods))]
    for name, doc in runs:
        r = doc["run_config"]
        hard = hardest_level(r["levels"])
        cells = [_rate(doc["counts"], m, lv, r["suites"]) if lv is not None else "—"
                 for m in methods for lv in ("clean" if "clean" in r["levels"] else None, hard)]
        lines.append(f"| {name} | {report_lib.LEVEL_DISPLAY.get(hard, hard) if hard else '—'} | "
                     + " | ".join(cells) + " |")
    return lines + ["", "Hardest: the run's last level other than Clean (— where a run evaluated Clean only, or lacks "
                    "the method or Clean).", ""]


def hardest_level(levels) -> Optional[str]:
    """The last of a run's ``levels`` other than 'clean' (its darkest, in the order evaluated), None if it has none."""
    dark = [lv for lv in levels if lv != "clean"]
    return dark[-1] if dark else None


# issue 17's targets, judged for the paper's recipe (Ours) and for its low-light-augmented deviation
TARGET_POLICIES = (("Ours", "Ours w/o event"), ("Ours + low-light aug.", "Ours + low-light aug. w/o event"))


def _pct(counts: dict, method: str, level: str, suites) -> Optional[float]:
    """The pooled success rate (%) of ``method`` at ``level`` over ``suites``, None where the run lacks it."""
    kn = _pooled(counts, method, level, suites)
    return None if kn is None else 100.0 * kn[0] / kn[1]


def target_cells(doc: dict, ours: str, ours_off: str) -> Optional[list[str]]:
    """The five target cells of one run for the fused policy ``ours`` (``ours_off``: its events-off row), each
    ``'yes 97.6'`` / ``'no 70.8'`` (the figure the target is judged on) or '—' where the run lacks a row it needs;
    None where the run has neither Clean and LL-Severe nor ``ours``."""
    r = doc["run_config"]
    c, s = doc["counts"], r["suites"]
    if ours not in c or not {"clean", "ll_severe"} <= set(r["levels"]) or stage3_rgb(doc) != "clean":
        return None  # (a run whose stage 3 darkened every method's RGB has no paper-recipe Ours / RGB only rows)
    oc, od = _pct(c, ours, "clean", s), _pct(c, ours, "ll_severe", s)
    off, rc, rd = _pct(c, ours_off, "clean", s), _pct(c, "RGB only", "clean", s), _pct(c, "RGB only", "ll_severe", s)
    ra = _pct(c, "RGB only + low-light aug.", "ll_severe", s)

    def cell(ok: bool, figure: float, signed: bool = True) -> str:
        return f"{'yes' if ok else 'no'} {figure:+.1f}" if signed else f"{'yes' if ok else 'no'} {figure:.1f}"

    return [
        "—" if oc is None else cell(oc >= 80, oc, signed=False),
        "—" if oc is None or off is None else cell(abs(oc - off) <= 5, off - oc),
        "—" if rc is None or rd is None else cell(rc - rd >= 25, rd - rc),
        "—" if od is None or rd is None else cell(od - rd >= 25, od - rd),
        "—" if od is None or oc is None else cell(oc - od <= 10, od - oc),
        "—" if od is None or ra is None else f"{od - ra:+.1f}",  # no target: is the dark-light gain the events'?
    ]


def targets(runs) -> list[str]:
    """Issue 17's targets per run with Clean and LL-Severe rows whose stage 3 trained on clean RGB (the paper's
    recipe; a method's own augmentation in its name): for the paper-faithful Ours and for Ours + low-light aug. (a
    documented deviation), each met ('yes') or missed ('no') with the figure it is judged on."""
    rows = []
    for name, doc in runs:
        for ours, off in TARGET_POLICIES:
            cells = target_cells(doc, ours, off)
            if cells is not None:
                rows.append(f"| {name} | {ours} | " + " | ".join(cells) + " |")
    if not rows:
        return []
    return ["## Targets (issue 17)", "",
            "| run | policy | Clean >= 80 % | w/o event within 5 points at Clean | RGB only loses >= 25 points in the "
            "dark | >= 25 points over RGB only in the dark | within 10 points of its Clean rate in the dark | over RGB only + "
            "low-light aug. in the dark |",
            "|---|---|---|---|---|---|---|---|", *rows, "",
            "Each cell: whether the target is met and the figure it is judged on (the policy's Clean rate; its events-off "
            "row minus it at Clean; RGB only's LL-Severe minus Clean rate; the policy minus RGB only at LL-Severe; its "
            "LL-Severe minus Clean rate), in points of the pooled rates; the last column, no target, is the policy minus "
            "RGB only + low-light aug. at LL-Severe: how much of the dark-light gain the augmentation alone does not "
            "get.  The dark is LL-Severe; RGB only is the paper's "
            "recipe (stage 3 on clean RGB).  —: the run lacks a row the target needs (a suite's other rows may be in "
            "another run of the same campaign).", ""]


def build(paths, *, out_dir: str = ROOT, plots: bool = True) -> str:
    """The page's text.  For a report with ``curves``, its loss-curve PNG is (re)written beside it if ``plots``;
    it and the success-vs-level PNG beside the report (``<name>.png``) are linked, relative to ``out_dir`` (the
    page's folder), where they exist."""
    paths = sorted(paths)
    runs = load(paths)
    out = [HEAD]
    if not runs:
        out.append("No run has been committed yet.\n")
        return "\n".join(out)
    out += summary(runs)
    out += targets(runs)

    def rel(path):
        return os.path.relpath(path, out_dir).replace(os.sep, "/") if os.path.exists(path) else None

    for p, (name, doc) in zip(paths, runs):
        link = None
        if doc.get("curves"):
            png = loss_plot_path(p)
            if plots:
                plot_loss_curves(png, name, doc["curves"])
            link = rel(png)
        # the success-vs-level plot is committed beside the report as <name>.png (the run's eval stage draws it)
        out += section(name, doc, loss_plot=link, success_plot=rel(os.path.splitext(p)[0] + ".png"))
    return "\n".join(out)


def add_curves(run_dir: str, json_path: str, *, force: bool = False) -> dict:
    """Add ``curves`` and ``curves_from`` (``run_dir`` as given) to the committed report ``json_path`` from the
    run folder it was copied from, and write it back atomically in its own layout (indent 1; keys sorted only
    if they were).  ValueError, with nothing written, if it has curves and not ``force``, has no training
    stages, or a stage's ``run_dir/<stage>/metrics.jsonl`` is missing, has another number of training rows
    than the report's ``steps`` or another final loss (mean of the last 5 %) than its ``loss``.  Returns the
    new document."""
    from eventvla_jax.train.curves import binned_curves, final_losses
    from eventvla_jax.train.loop import read_metrics

    with open(json_path) as f:
        text = f.read()
    doc = json.loads(text)
    _check_report(json_path, doc)
    if doc.get("curves") and not force:
        raise ValueError(f"{json_path} already has curves (curves_from: {doc.get('curves_from', '?')}); "
                         "--force replaces them")
    training = doc.get("training") or {}
    if not training:
        raise ValueError(f"{json_path} has no training stages ('training' is empty): no curves to add")
    curves, errors = {}, []
    for stage, summ in training.items():
        path = os.path.join(run_dir, stage, "metrics.jsonl")
        if not os.path.exists(path):
            errors.append(f"{stage}: no {path}")
            continue
        rows = read_metrics(os.path.join(run_dir, stage))
        if len(rows) != summ.get("steps"):
            errors.append(f"{stage}: {path} has {len(rows)} training rows, the report says {summ.get('steps')} steps")
            continue
        final = final_losses(rows).get("loss")  # as run_all's report computed it
        if "loss" in summ and final is not None and not abs(final - summ["loss"]) <= 1e-6 * max(1.0, abs(final)):
            errors.append(f"{stage}: {path} ends at loss {final:.6g}, the report says {summ['loss']:.6g}")
            continue
        curves[stage] = binned_curves(rows)
    if errors:
        raise ValueError(f"{run_dir} does not match {json_path}; nothing written:\n  " + "\n  ".join(errors))
    sort_keys = text == json.dumps(doc, indent=1, sort_keys=True)  # as run_all wrote it, else a hand-edited order
    doc["curves"] = curves
    doc["curves_from"] = run_dir
    write_json_atomic(json_path, doc, sort_keys=sort_keys)
    return doc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reports", default=os.path.join(ROOT, "results", "learning"), help="folder of report JSONs")
    ap.add_argument("--out", default=os.path.join(ROOT, "RESULTS.md"))
    ap.add_argument("--no-plots", action="store_true",
                    help="do not (re)write the loss-curve PNGs (existing ones are still linked)")
    ap.add_argument("--add-curves", nargs=2, metavar=("RUN_DIR", "JSON"),
                    help="add loss curves from the run folder RUN_DIR to the committed report JSON, then stop")
    ap.add_argument("--force", action="store_true", help="with --add-curves: replace curves the JSON has")
    a = ap.parse_args(argv)
    if a.add_curves:
        run_dir, path = a.add_curves
        try:
            doc = add_curves(run_dir, path, force=a.force)
        except (OSError, ValueError) as e:
            print(f"results_table: {e}", file=sys.stderr)
            return 1
        print(f"wrote {path}: curves of {', '.join(doc['curves'])} from {run_dir}")
        return 0
    if a.force:
        ap.error("--force goes with --add-curves")
    text = build(glob.glob(os.path.join(a.reports, "*.json")), out_dir=os.path.dirname(os.path.abspath(a.out)),
                 plots=not a.no_plots)
    with open(a.out, "w") as f:
        f.write(text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
