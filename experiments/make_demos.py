"""Generate the expert demonstration datasets (LIBERO-style: 50 successful demos per task).

    python experiments/make_demos.py --suite all --demos-per-task 50 --out data/demos
    python experiments/make_demos.py --suite object --tasks pick_ketchup_place_basket --demos-per-task 2 \\
        --image-size 16 --batch 2 --out /tmp/demos

Runs :func:`eventvla_jax.data.generate.generate_demos` per suite (the scripted expert vmapped over
``--batch`` episodes in one jit; only successful episodes, truncated at success, no-op steps
dropped) and writes per-task shards under ``--out/<suite>/<task>/``.  A rerun resumes: complete
tasks are skipped.  Prints demos/s and the dataset size at the end.  All arguments are checked
before anything runs.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from eventvla_jax.data.generate import generate_demos  # noqa: E402
from eventvla_jax.sim import tasks as tasks_lib  # noqa: E402
from eventvla_jax.sim.env import EnvConfig  # noqa: E402


def _folder_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else 0


def parse(argv=None):
    """Parsed and checked arguments -> (args, [(suite, task names or None)], EnvConfig)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="all", choices=list(tasks_lib.SUITE_NAMES) + ["all"])
    ap.add_argument("--demos-per-task", type=int, default=50)
    ap.add_argument("--out", default="data/demos", help="dataset root")
    ap.add_argument("--tasks", default="", help="comma-separated task names (default: all tasks of the suite(s))")
    ap.add_argument("--image-size", type=int, default=128, help="agentview / wrist / PREI size in px (16..256)")
    ap.add_argument("--batch", type=int, default=64, help="episodes per device program")
    ap.add_argument("--no-wrist", action="store_true", help="do not render / store the wrist view")
    ap.add_argument("--seed", type=int, default=0, help="base seed of the episode seeds (>= 0)")
    ap.add_argument("--max-attempts", type=int, default=4, help="attempts per demo allowed per task")
    args = ap.parse_args(argv)
    for name in ("demos_per_task", "batch", "max_attempts"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    try:
        cfg = EnvConfig(image_size=args.image_size, render_wrist=not args.no_wrist, events=True)
    except ValueError as e:
        ap.error(str(e))
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        ap.error(f"--out {out} exists and is not a folder")
    suites = list(tasks_lib.SUITE_NAMES) if args.suite == "all" else [args.suite]
    names = {s: [t.name for t in tasks_lib.get_suite(s)] for s in suites}
    wanted = [t for t in args.tasks.split(",") if t] if args.tasks else []
    if len(set(wanted)) != len(wanted):
        ap.error(f"--tasks has repeats: {wanted}")
    unknown = [t for t in wanted if not any(t in n for n in names.values())]
    if unknown:
        valid = "; ".join(f"{s}: {', '.join(n)}" for s, n in names.items())
        ap.error(f"unknown tasks {unknown} for --suite {args.suite}; valid: {valid}")
    jobs = []
    for s in suites:
        if wanted:
            mine = [t for t in wanted if t in names[s]]
            if mine:
                jobs.append((s, mine))
        else:
            jobs.append((s, None))
    return args, jobs, cfg


def main(argv=None) -> int:
    args, jobs, cfg = parse(argv)
    out = Path(args.out)
    demos = steps = written = 0
    seconds = 0.0
    for suite, tasks in jobs:
        print(f"suite {suite}: {args.demos_per_task} demos per task"
              + (f" of {', '.join(tasks)}" if tasks else "") + f" -> {out / suite}", flush=True)
        st = generate_demos(suite, out, demos_per_task=args.demos_per_task, tasks=tasks, env_cfg=cfg,
                            seed=args.seed, batch_envs=args.batch, max_attempts=args.max_attempts)
        demos, steps, written, seconds = demos + st["demos"], steps + st["steps"], written + st["bytes"], seconds + st["seconds"]
        if st["skipped_tasks"]:
            print(f"  skipped (complete): {', '.join(st['skipped_tasks'])}")
        for name, pt in st["per_task"].items():
            if pt["tried"]:
                print(f"  {name}: kept {pt['kept']} of {pt['tried']} attempts")
        print(f"  {st['demos']} demos, {st['steps']} steps in {st['seconds']:.1f} s ({st['demos_per_s']:.2f} demos/s)")
    rate = demos / seconds if seconds > 0 else 0.0
    print(f"done: {demos} demos, {steps} steps, {rate:.2f} demos/s (compile included); "
          f"{written / 1e6:.1f} MB written, dataset {_folder_bytes(out) / 1e6:.1f} MB under {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
