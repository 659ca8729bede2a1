"""Generate the expert demonstration datasets (LIBERO-style: 50 successful demos per task).

    python experiments/make_demos.py --suite all --demos-per-task 50 --out data/demos
    python experiments/make_demos.py --suite object --tasks pick_ketchup_place_basket --demos-per-task 2 \\
        --image-size 16 --batch 2 --out /tmp/demos
    python experiments/make_demos.py --suite object --set layout_shift=0.05 --set dvs.threshold_on=0.3 --out data/x

Runs :func:`eventvla_jax.data.generate.generate_demos` per suite (the scripted expert vmapped over
``--batch`` episodes in one jit; only successful episodes, truncated at success, no-op steps
dropped) and writes per-task shards under ``--out/<suite>/<task>/``.  A rerun resumes: complete
tasks are skipped.  ``--event-dtype`` picks the stored event maps: ``uint8`` (default, ``round(255 x)``,
error <= 1/510) or ``float16`` (the older, larger format).  Each task runs in its
``tasks.task_groups`` group's scene (``--split``, the default; only long has several groups:
scenes without the other groups' parked objects, the same starts; ``--no-split``: the shared scene).  Prints demos/s and, at the end, the
dataset size (bytes per control step measured on disk and expected from the layout, total) and the
estimated size of a full suite (all its tasks x ``--demos-per-task`` demos, at the measured mean
steps per demo) for both event dtypes.  ``--set FIELD=VALUE`` (repeatable; ``SECTION.FIELD=VALUE`` for a
nested config such as ``dvs``) overrides a field of the env config (``sim.env.EnvConfig``) the flags
build.  All arguments are checked before anything runs.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from eventvla_jax.data import find_shards, open_shard
from eventvla_jax.data.generate import generate_demos
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.sim import tasks as tasks_lib
from eventvla_jax.sim.env import EnvConfig


def _folder_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else 0


EVENT_ITEMSIZE = {"uint8": 1, "float16": 2}
ENV_SET_HELP = ("override a field of the env config (EnvConfig) after the flags: FIELD=VALUE or SECTION.FIELD=VALUE "
                "(e.g. layout_shift=0.05, dvs.threshold_on=0.3), VALUE read as JSON or else a string; repeatable")


def _fmt_bytes(n: float) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


def layout_bytes_per_step(image_size: int, wrist: bool, event_channels: int, event_dtype: str) -> int:
    """Array bytes of one control step: RGB views (uint8), event maps (``event_channels`` in all, 1 or 2 B),
    proprio (8 float32), action (7 float32) and the anchor flag (1 B); .npy headers, episode table and meta.json
    excluded."""
    px = image_size * image_size
    return (2 if wrist else 1) * 3 * px + event_channels * px * EVENT_ITEMSIZE[event_dtype] + 4 * (8 + 7) + 1


def size_report(out: Path, suites, demos_per_task: int) -> list:
    """Lines on the dataset under ``out`` (per suite of ``suites`` with complete shards): steps, bytes on disk,
    bytes per step (measured; expected from the layout for the stored encodings) and the estimate of a full
    suite (all its tasks x ``demos_per_task`` demos at the measured mean steps per demo) for both event dtypes."""
    lines, total_b, total_n, total_full = [], 0, 0, {d: 0.0 for d in EVENT_ITEMSIZE}
    for suite in suites:
        paths = find_shards(out, [suite]) if out.is_dir() else []
        if not paths:
            continue
        steps = demos = nbytes = 0
        layout = {}
        for p in paths:
            sh = open_shard(p)
            steps, demos = steps + sh.num_steps, demos + len(sh.episodes)
            nbytes += sum(f.stat().st_size for f in p.iterdir() if f.is_file())
            channels = sum(sh.meta.get("event_channels", {"prei": 3}).values())
            key = (sh.meta["image_size"], "wrist" in sh.arrays, channels)
            layout.setdefault(key, set()).add("uint8" if sh.event_encoding == "uint8_255" else "float16")
        total_b, total_n = total_b + nbytes, total_n + steps
        size, wrist, ch = max(layout)  # one layout per task (the generator refuses mixing); the largest if several
        per = {d: layout_bytes_per_step(size, wrist, ch, d) for d in EVENT_ITEMSIZE}
        stored = sorted(layout[(size, wrist, ch)])
        n_tasks = len(tasks_lib.get_suite(suite))
        spd = steps / demos
        full = {d: per[d] * spd * n_tasks * demos_per_task for d in per}
        total_full = {d: total_full[d] + full[d] for d in per}
        lines.append(f"  {suite}: {demos} demos, {steps} steps, {_fmt_bytes(nbytes)} on disk = {nbytes / steps:,.0f} "
                     f"B/step (layout: {', '.join(f'{per[d]:,} B/step with {d} events' for d in stored)}; "
                     f"{size} px, {'with' if wrist else 'no'} wrist, {ch} event channels)")
        lines.append(f"  {suite}: full suite estimate ({n_tasks} tasks x {demos_per_task} demos x {spd:.0f} steps/demo "
                     f"measured): {_fmt_bytes(full['uint8'])} with uint8 events, "
                     f"{_fmt_bytes(full['float16'])} with float16")
    if sum(line.endswith("with float16") for line in lines) > 1:
        lines.append(f"  these suites in full: {_fmt_bytes(total_full['uint8'])} with uint8 events, "
                     f"{_fmt_bytes(total_full['float16'])} with float16")
    if total_n:
        lines.insert(0, f"dataset size under {out}: {_fmt_bytes(total_b)}, {total_n} steps, "
                        f"{total_b / total_n:,.0f} bytes per control step")
    else:
        lines.append(f"dataset size under {out}: no complete shards")
    return lines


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
    ap.add_argument("--event-dtype", default="uint8", choices=list(EVENT_ITEMSIZE),
                    help="stored event maps: uint8 round(255 x) (default, error <= 1/510) or float16 (old format)")
    ap.add_argument("--split", action=argparse.BooleanOptionalAction, default=True,
                    help="run each task in the scene of its tasks.task_groups group (long: 3 scenes without the "
                         "other groups' parked objects, 5x cheaper physics; default); --no-split: the shared scene")
    add_set_argument(ap, help=ENV_SET_HELP)
    args = ap.parse_args(argv)
    for name in ("demos_per_task", "batch", "max_attempts"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    try:
        cfg = apply_sets(EnvConfig(image_size=args.image_size, render_wrist=not args.no_wrist, events=True), args.sets)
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
    demos = steps = rows = written = 0
    seconds = 0.0
    for suite, tasks in jobs:
        print(f"suite {suite}: {args.demos_per_task} demos per task"
              + (f" of {', '.join(tasks)}" if tasks else "") + f" -> {out / suite}", flush=True)
        st = generate_demos(suite, out, demos_per_task=args.demos_per_task, tasks=tasks, env_cfg=cfg,
                            seed=args.seed, batch_envs=args.batch, max_attempts=args.max_attempts,
                            event_dtype=args.event_dtype, split=args.split)
        demos, steps, written, seconds = demos + st["demos"], steps + st["steps"], written + st["bytes"], seconds + st["seconds"]
        rows += st["rows"]
        if st["skipped_tasks"]:
            print(f"  skipped (complete): {', '.join(st['skipped_tasks'])}")
        for name, pt in st["per_task"].items():
            if pt["tried"]:
                print(f"  {name}: kept {pt['kept']} of {pt['tried']} attempts")
        print(f"  {st['demos']} demos, {st['steps']} training steps ({st['rows']} stored) in {st['seconds']:.1f} s ({st['demos_per_s']:.2f} demos/s)")
    rate = demos / seconds if seconds > 0 else 0.0
    print(f"done: {demos} demos, {steps} steps, {rate:.2f} demos/s (compile included); "
          f"{written / 1e6:.1f} MB written" + (f" ({written / rows:,.0f} B per stored step)" if rows else "")
          + f", dataset {_folder_bytes(out) / 1e6:.1f} MB under {out}")
    for line in size_report(out, [s for s, _ in jobs], args.demos_per_task):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
