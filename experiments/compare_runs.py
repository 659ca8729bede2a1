"""Paired comparison of two runs' policies over the same episodes.

An evaluation episode's start state and noise draws depend on the run's seed, task and trial only
(``eventvla_jax.eval.sweep.trial_keys``), so two runs with the same seed, suites, tasks, layout shift, wait
steps and episode cap met the same episodes, and a policy of one can be compared with a policy of the other
episode by episode (Bonett-Price interval of the paired difference, exact McNemar test), as a run's own
report compares its methods.  Runs that differ in one of those fields are refused, naming it.

    python experiments/compare_runs.py results/learning/A.json Ours results/learning/B.json "RGB only"

Each report must hold per-episode outcomes (``episodes``; reports evaluated before they were recorded have
none: re-evaluate the run).  Prints the paired table at every level both evaluated; ``--json`` writes the rows.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from eventvla_jax.eval import report as report_lib
from eventvla_jax.pipeline.jsonio import write_json_atomic


def _load(path: str, what: str) -> dict:
    if not os.path.isfile(path):
        raise SystemExit(f"{what} {path}: no such file")
    try:
        with open(path) as f:
            doc = json.load(f)
    except json.JSONDecodeError as e:
        raise SystemExit(f"{what} {path}: not JSON ({e})")
    if not isinstance(doc, dict) or "run_config" not in doc:
        raise SystemExit(f"{what} {path}: not a run report (no 'run_config')")
    return doc


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report_a", help="report.json of run A (e.g. results/learning/NAME.json)")
    ap.add_argument("method_a", help="the method label in run A (as in its tables, e.g. 'Ours')")
    ap.add_argument("report_b")
    ap.add_argument("method_b")
    ap.add_argument("--json", default=None, help="write the rows here")
    a = ap.parse_args(argv)
    docs = [_load(a.report_a, "report_a"), _load(a.report_b, "report_b")]
    names = [os.path.splitext(os.path.basename(p))[0] for p in (a.report_a, a.report_b)]
    if names[0] == names[1]:
        names = ["A " + names[0], "B " + names[1]]
    try:
        rows = report_lib.cross_run_paired(docs[0], a.method_a, docs[1], a.method_b, name_a=names[0], name_b=names[1])
    except ValueError as e:
        raise SystemExit(str(e))
    commits = [((d.get("git") or {}).get("commit") or "?")[:10] for d in docs]
    print(f"## {names[0]}: {a.method_a} against {names[1]}: {a.method_b} (commits {commits[0]} / {commits[1]})\n")
    print(report_lib.paired_table(rows))
    if a.json:
        write_json_atomic(a.json, {"a": {"report": os.path.abspath(a.report_a), "method": a.method_a},
                                   "b": {"report": os.path.abspath(a.report_b), "method": a.method_b}, "rows": rows})
    sys.stdout.flush()
    return rows


if __name__ == "__main__":
    main()
