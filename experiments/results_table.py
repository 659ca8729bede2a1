"""RESULTS.md from the committed run reports: ``python experiments/results_table.py [--out RESULTS.md]``.

Reads every ``results/learning/*.json`` (a run's ``results/report.json`` as ``run_all`` writes it,
copied under a name of its own) and writes, per run, its command, card, date and commit, the
training losses, the Table 1/2 layout (success rate with its Wilson 95 % interval per level and
suite) and the Table 3 rows; then one summary table of every run (the recipe search): the settings
that differ from the run config's defaults, the final stage-3 action losses and each method's Clean
and hardest-level rates.  Every number comes from those files; the page says which commit made each.
"""
from __future__ import annotations

import argparse
import glob
import json
import os

from eventvla_jax.eval import report as report_lib
from eventvla_jax.eval.stats import Z95, pool, wilson

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

HEAD = """# Results

Success rates of policies trained and evaluated by this repository's main job
(`experiments/run_all.py`), one section per committed run (`results/learning/*.json`, each the run's
`report.json` with its run config, overrides, experiment config and git commit inside). Rates are in %
with Wilson 95 % score intervals over the pooled rollouts (tasks x trials). This page is generated:
`python experiments/results_table.py`.
"""


def load(paths) -> list[tuple[str, dict]]:
    out = []
    for p in sorted(paths):
        with open(p) as f:
            doc = json.load(f)
        for k in ("run_config", "counts", "table3"):
            if k not in doc:
                raise ValueError(f"{p}: not a run_all report.json (no {k!r})")
        out.append((os.path.splitext(os.path.basename(p))[0], doc))
    return out


def _rate(counts: dict, method: str, level: str, suites) -> str:
    per = counts.get(method, {}).get(level)
    if not per:
        return "—"
    k, n = pool(tuple(per[s]) for s in suites if s in per)
    lo, hi = wilson(k, n, Z95)
    return f"{100 * k / n:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def stage3_rgb(doc: dict) -> str:
    """What RGB the run's stage 3 trained every method on (the experiment's ``train.low_light_prob``; a method's
    own augmentation, e.g. ``rgb_only_ll``, is in its label): 'clean' or 'low-light p=...'."""
    p = float(((doc.get("experiment") or {}).get("train") or {}).get("low_light_prob") or 0.0)
    return "clean" if p == 0 else f"low-light p={p:g}"


def event_camera(doc: dict) -> str:
    """Where the run's event camera sat (``policy.event_camera``; absent from older records: the agentview)."""
    return ((doc.get("experiment") or {}).get("policy") or {}).get("event_camera", "agentview")


def section(name: str, doc: dict) -> list[str]:
    r = doc["run_config"]
    git = doc.get("git") or {}
    commit = (git.get("commit") or "?")[:10] + (" (uncommitted changes)" if git.get("dirty") else "")
    lines = [f"## {name}", "", f"`{doc.get('command', 'experiments/run_all.py --config ' + r['name'])}`", "",
             f"Card: {doc.get('device', '?')} ({doc.get('platform', '?')}); finished {doc.get('finished', '?')}; "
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
    plot = os.path.join("results", "learning", f"{name}.png")
    if os.path.exists(os.path.join(ROOT, plot)):
        lines += [f"![success vs level]({plot})", ""]
    tr = doc.get("training") or {}
    if tr:
        lines += ["| stage | steps | final loss | final L_act |", "|---|---|---|---|"]
        for st, v in tr.items():
            lines.append(f"| {st} | {v['steps']} | {v.get('loss', float('nan')):.4f} | {v.get('l_act', float('nan')):.4f} |")
        lines.append("")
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


def summary(runs) -> list[str]:
    methods = summary_methods(runs)
    lines = ["## Summary of the runs", "",
             "| run | overrides | stage-3 RGB | event camera | stage-3 L_act (Ours / RGB only) | " + " | ".join(
                 f"{m} {lv}" for m in methods for lv in ("Clean", "hardest")) + " |",
             "|---|---|---|---|---|" + "---|" * (2 * len(methods))]
    for name, doc in runs:
        r = doc["run_config"]
        tr = doc.get("training") or {}
        la = " / ".join(f"{tr[k]['l_act']:.3f}" if k in tr and "l_act" in tr[k] else "—"
                        for k in ("train_eventvla", "train_rgb_only"))
        over = "<br>".join(f"`{x}`" for x in doc.get("overrides") or []) or "—"
        cells = [_rate(doc["counts"], m, lv, r["suites"]) if i == 0 or len(r["levels"]) > 1 else "—"
                 for m in methods for i, lv in enumerate((r["levels"][0], r["levels"][-1]))]
        lines.append(f"| {name} | {over} | {stage3_rgb(doc)} | {event_camera(doc)} | {la} | " + " | ".join(cells) + " |")
    return lines + ["", "Hardest: the run's last level (— where a run evaluated one level only or lacks the method). "
                    "Stage-3 RGB: what stage 3 trained every method on (clean: the paper's recipe; low-light: the "
                    "experiment's augmentation, so its Ours / RGB only are augmented rows); a method's own "
                    "augmentation is in its name.", ""]


def build(paths) -> str:
    runs = load(paths)
    out = [HEAD]
    if not runs:
        out.append("No run has been committed yet.\n")
        return "\n".join(out)
    out += summary(runs)
    for name, doc in runs:
        out += section(name, doc)
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reports", default=os.path.join(ROOT, "results", "learning"), help="folder of report JSONs")
    ap.add_argument("--out", default=os.path.join(ROOT, "RESULTS.md"))
    a = ap.parse_args(argv)
    text = build(glob.glob(os.path.join(a.reports, "*.json")))
    with open(a.out, "w") as f:
        f.write(text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
