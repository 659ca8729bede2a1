"""Trace single evaluation episodes of a trained policy: where the TCP went, when the gripper closed and opened.

    python experiments/trace_episode.py --policy runs/spatial32d/spatial32d/train_rgb_only_ll \\
        --suite spatial --task bowl_on_stove_to_plate --trials 0 1 2 3 --levels clean ll_severe \\
        --layout-shift 0.05 [--seed 0] [--every 10] [--json trace.json]

Each episode is the evaluation's own: the start state and noise of ``(seed, task, trial)``
(``eval.sweep.trial_keys``, in the task's scene group as ``eval_cross`` / ``run_all`` split it), so a trace
replays an episode of a report run with the same ``--seed``, ``--layout-shift`` and collision model.  Episodes
run one at a time (one compiled rollout of one env, every level vmapped).  Printed per episode and level: the
outcome (success, control steps, failure phase), the grasp (first step whose gripper command closes) and the
release (first later step whose command opens) with the TCP position (m, world frame) there, then the TCP,
finger openings (m) and gripper command every ``--every`` control steps.  A release over the wrong place, a
grasp that never comes or an arm that stops short shows here where a success rate cannot say why.  A trace runs
a batch of one env, the evaluation batches of many: the rounding differs, so a marginal episode can end the other
way (rollouts are not bit-identical across batch sizes).
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Optional

import numpy as np

from eventvla_jax import degrade
from eventvla_jax.pipeline.jsonio import write_json_atomic


def gripper_events(grip: np.ndarray, steps: int, start: int = 0) -> tuple[Optional[int], Optional[int]]:
    """``(grasp, release)`` control steps of one episode from its gripper commands ``grip`` (T,) (> 0 closes,
    < 0 opens; LIBERO's convention): grasp is the first step in ``[start, steps)`` that closes, release the
    first step after it that opens; None where there is none."""
    grip = np.asarray(grip, np.float64)[:steps]
    closes = np.flatnonzero(grip[start:] > 0)
    if not len(closes):
        return None, None
    grasp = start + int(closes[0])
    opens = np.flatnonzero(grip[grasp + 1:] < 0)
    return grasp, (grasp + 1 + int(opens[0]) if len(opens) else None)


def trace_rows(proprio: np.ndarray, actions: np.ndarray, steps: int, every: int) -> list[dict]:
    """Rows ``{"t", "tcp" (3,), "fingers" (2,), "grip"}`` every ``every`` control steps of an episode that ran
    ``steps`` steps: ``proprio`` (T, 8) (TCP 3, yaw/pitch/roll 3, fingers 2; the observation before step t),
    ``actions`` (T, 7) (the executed action of step t)."""
    return [{"t": int(t), "tcp": [round(float(v), 4) for v in proprio[t, :3]],
             "fingers": [round(float(v), 4) for v in proprio[t, 6:8]], "grip": round(float(actions[t, 6]), 3)}
            for t in range(0, int(steps), every)]


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="a trained stage folder (or its checkpoints/ folder)")
    ap.add_argument("--suite", required=True)
    ap.add_argument("--task", required=True, help="one task name of the suite")
    ap.add_argument("--trials", type=int, nargs="+", default=[0], help="trial indices (the evaluation's)")
    ap.add_argument("--levels", nargs="+", default=["clean", "ll_severe"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--layout-shift", type=float, default=0.0, metavar="M")
    ap.add_argument("--collisions", default="coarse")
    ap.add_argument("--wait-steps", type=int, default=10)
    ap.add_argument("--every", type=int, default=10, help="trace one row every N control steps")
    ap.add_argument("--json", default="", help="also write the traces here")
    a = ap.parse_args(argv)
    # every check that needs no compile, before anything loads
    from eventvla_jax.sim import catalogue

    try:
        names = [t.name for t in catalogue.get_suite(a.suite)]
    except (KeyError, ValueError) as e:
        ap.error(f"--suite {a.suite!r}: {e}")
    if a.task not in names:
        ap.error(f"--task {a.task!r} is not a task of the {a.suite} suite (tasks: {', '.join(names)})")
    for lv in a.levels:
        try:
            degrade.get_level(lv)
        except (KeyError, ValueError):
            ap.error(f"--levels: unknown level {lv!r} (levels: {', '.join(degrade.ALL_LEVEL_NAMES)})")
    if any(t < 0 for t in a.trials) or len(set(a.trials)) != len(a.trials):
        ap.error(f"--trials must be distinct indices >= 0, got {a.trials}")
    if a.every < 1 or a.wait_steps < 0:
        ap.error(f"--every must be >= 1 and --wait-steps >= 0, got {a.every} and {a.wait_steps}")
    if not os.path.isdir(a.policy):
        ap.error(f"--policy {a.policy}: no such folder")
    return a


def main(argv=None) -> int:
    a = parse_args(argv)
    import jax
    from flax import nnx

    from eventvla_jax.eval import rollout as R
    from eventvla_jax.eval import sweep
    from eventvla_jax.model.language import WordTokenizer
    from eventvla_jax.eval.cross import checkpoint_dir, policy_env_config
    from eventvla_jax.sim import catalogue, suite_scene
    from eventvla_jax.sim.env import PHASES, failure_phase

    model, side = R.load_policy(checkpoint_dir(a.policy))  # missing / unreadable -> CheckpointError naming it
    ecfg = policy_env_config(model.cfg, events=model.cfg.has_events, layout_shift=a.layout_shift,
                             collisions=a.collisions)
    group = suite_scene.scene_groups(a.suite, [a.task])[0]  # None: the suite's shared scene
    env = R.suite_env(a.suite, ecfg, tasks=group)
    env_names = [t.name for t in env.tasks]
    ti = env_names.index(a.task)
    tok_json = (side.get("meta") or {}).get("tokenizer")  # else eval_cross's default: the suite's instructions
    tok = (WordTokenizer.from_json(tok_json) if tok_json
           else WordTokenizer.from_instructions(sorted({t.instruction for t in catalogue.get_suite(a.suite)})))
    ro = R.make_rollout(env, model, R.RolloutConfig(wait_steps=a.wait_steps, record_actions=True, video_every=1),
                        tokenizer=tok)
    _, keys = sweep.sweep_episodes(a.seed, [ti], max(a.trials) + 1, key_ids=None if group is None else list(group),
                                   num_tasks=len(env_names))
    levels = R.as_levels(a.levels)
    params = nnx.state(model)
    has_probe = bool(np.asarray(env.has_probe)[ti])
    traces = []
    for trial in a.trials:
        k = np.broadcast_to(keys[trial][None, None], (len(a.levels), 1, 2))
        res = jax.device_get(ro(params, k, np.array([ti], np.int32), levels))
        for li, lv in enumerate(a.levels):
            steps = int(res.steps[li, 0])
            phase = PHASES[int(failure_phase(res.success[li, 0], res.reached[li, 0], res.lifted[li, 0], has_probe))]
            prop, act = np.asarray(res.frames["proprio"][li]), np.asarray(res.actions[li, 0])
            grasp, release = gripper_events(act[:, 6], steps, a.wait_steps)
            at = lambda t: None if t is None else [round(float(v), 4) for v in prop[t, :3]]
            tr = {"trial": trial, "level": lv, "success": bool(res.success[li, 0]), "steps": steps, "phase": phase,
                  "grasp": grasp, "grasp_tcp": at(grasp), "release": release, "release_tcp": at(release),
                  "rows": trace_rows(prop, act, steps, a.every)}
            traces.append(tr)
            print(f"trial {trial} {degrade.LEVEL_DISPLAY.get(lv, lv)}: {phase}, {steps} steps; grasp at "
                  f"{grasp} {tr['grasp_tcp']}, release at {release} {tr['release_tcp']}")
            for r in tr["rows"]:
                x, y, z = r["tcp"]
                print(f"  t={r['t']:4d}  tcp ({x:+.3f}, {y:+.3f}, {z:.3f})  fingers {r['fingers'][0]:.4f} "
                      f"{r['fingers'][1]:.4f}  grip {r['grip']:+.2f}")
    if a.json:
        write_json_atomic(a.json, {"policy": os.path.abspath(a.policy), "suite": a.suite, "task": a.task,
                                   "seed": a.seed, "layout_shift": a.layout_shift, "collisions": a.collisions,
                                   "traces": traces})
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
