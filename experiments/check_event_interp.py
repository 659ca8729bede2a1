"""Fidelity of interpolated event-camera sub-frames (``EnvConfig.event_frames="interp"``) against rendered ones.

    python experiments/check_event_interp.py --suite object --tasks 0,3 --seeds 4 --image-size 32     # CPU
    python experiments/check_event_interp.py --suite object --seeds 10 --set layout_shift=0.05 --camera wrist

The same expert episodes (the demo collector, :func:`eventvla_jax.data.generate.rollout_batch`) run twice:
with every DVS sub-frame rendered (the default) and with one render per control step and the others
interpolated in log intensity (``events.upsample``).  The physics and the RGB observations are the same in
both (checked: the agentview frames must be bit-identical); only the event camera's input differs.  Over the
steps of each episode up to its success, the table gives per task and overall: the mean absolute PREI error
(per channel: instantaneous, salient, persistent; PREI in [0, 1]), the relative L1 error
(sum |interp - render| / sum render), the fraction of active pixels (max channel > ``--active``) of each mode
and the IoU of the two active sets.  PREI maps are stored as float16 (no uint8 rounding).  ``--set
FIELD=VALUE`` overrides a field of the env config; ``--json`` writes the numbers.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from eventvla_jax.pipeline.jsonio import write_json_atomic
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets

CHANNELS = ("instantaneous", "salient", "persistent")


def compare(render: dict, interp: dict, active: float = 0.05) -> dict:
    """Per-episode and pooled fidelity numbers of two ``rollout_batch`` outputs of the same episodes
    (module doc); ValueError if their RGB observations differ (the physics must be the same)."""
    if not np.array_equal(render["agentview"], interp["agentview"]):
        raise ValueError("the agentview frames differ between the two modes: the physics is not the same")
    pr = np.asarray(render["prei"], np.float64)
    pi = np.asarray(interp["prei"], np.float64)
    succ = np.asarray(render["success"])
    b, t = succ.shape
    # steps up to and including the first success (the rest of a done episode repeats its last state)
    first = np.where(succ.any(1), succ.argmax(1), t - 1)
    mask = np.arange(t)[None] <= first[:, None]  # (B, T)
    out = []
    for e in range(b):
        m = mask[e]
        r, i = pr[e, m], pi[e, m]
        ar, ai = r.max(-1) > active, i.max(-1) > active
        union = (ar | ai).sum()
        out.append({"steps": int(m.sum()), "mae": float(np.abs(i - r).mean()),
                    "mae_channel": [float(np.abs(i[..., c] - r[..., c]).mean()) for c in range(r.shape[-1])],
                    "rel_l1": float(np.abs(i - r).sum() / max(r.sum(), 1e-12)),
                    "active_render": float(ar.mean()), "active_interp": float(ai.mean()),
                    "iou": float((ar & ai).sum() / union) if union else 1.0,
                    "success": bool(succ[e].any()), "success_interp": bool(np.asarray(interp["success"])[e].any())})
    return {"episodes": out}


def pool(rows: list) -> dict:
    w = np.array([r["steps"] for r in rows], np.float64)
    avg = lambda k: float(np.average([r[k] for r in rows], weights=w))  # noqa: E731  step-weighted means
    return {"episodes": len(rows), "steps": int(w.sum()), "mae": avg("mae"),
            "mae_channel": [float(np.average([r["mae_channel"][c] for r in rows], weights=w))
                            for c in range(len(rows[0]["mae_channel"]))],
            "rel_l1": avg("rel_l1"), "active_render": avg("active_render"), "active_interp": avg("active_interp"),
            "iou": avg("iou")}


def parse_args(argv=None) -> argparse.Namespace:
    """Parse and check every argument (SystemExit naming the bad one) before anything compiles; adds ``base``
    (the EnvConfig) and ``ids`` (the suite's task indices)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="object")
    ap.add_argument("--tasks", default="", help="comma-separated task indices or names ('' = all)")
    ap.add_argument("--seeds", type=int, default=4, help="episodes per task")
    ap.add_argument("--seed", type=int, default=0, help="first episode seed")
    ap.add_argument("--image-size", type=int, default=32)
    ap.add_argument("--camera", default="agentview", help="EnvConfig.event_camera (agentview | wrist)")
    ap.add_argument("--active", type=float, default=0.05, help="a pixel is active when its max PREI channel > this")
    ap.add_argument("--json", default=None)
    add_set_argument(ap, "an EnvConfig field")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        raise SystemExit("--seeds must be >= 1")
    if not 0.0 <= a.active < 1.0:
        raise SystemExit("--active must be in [0, 1)")
    from eventvla_jax.sim import tasks as tasks_lib
    from eventvla_jax.sim.env import EnvConfig

    try:
        names = [t.name for t in tasks_lib.get_suite(a.suite)]
        base = apply_sets(EnvConfig(image_size=a.image_size, render_wrist=True, events=True,
                                    event_camera=a.camera), a.sets)
    except ValueError as e:
        raise SystemExit(str(e))
    items = [int(x) if x.strip().isdigit() else x.strip() for x in a.tasks.split(",") if x.strip()] or None
    try:
        ids = tasks_lib.task_indices_of(a.suite, items)
    except ValueError as e:
        raise SystemExit(f"--tasks: {a.tasks!r} are not tasks of suite {a.suite!r}: {e}")
    a.base, a.ids, a.names = base, ids, names
    return a


def main(argv=None) -> dict:
    a = parse_args(argv)
    base, ids, names = a.base, a.ids, a.names
    from eventvla_jax.data.generate import rollout_batch

    task_ids = np.repeat(np.asarray(ids, np.int64), a.seeds)
    seeds = np.tile(np.arange(a.seed, a.seed + a.seeds, dtype=np.int64), len(ids))
    runs = {}
    for mode in ("render", "interp"):
        print(f"[check_event_interp] {mode}: {len(seeds)} expert episodes ...", file=sys.stderr, flush=True)
        runs[mode] = rollout_batch(a.suite, dataclasses.replace(base, event_frames=mode), seeds, task_ids,
                                   event_dtype="float16")
    res = compare(runs["render"], runs["interp"], a.active)
    rows = res["episodes"]
    per_task = {names[t]: pool([r for r, ti in zip(rows, task_ids) if ti == t]) for t in ids}
    total = pool(rows)
    print(f"\n## Interpolated vs rendered DVS sub-frames -- suite {a.suite}, {a.image_size} px, event camera "
          f"{a.camera}, {len(rows)} expert episodes ({total['steps']} steps)\n")
    print("| task | steps | PREI MAE | MAE inst / sal / pers | rel. L1 | active render | active interp | IoU |")
    print("|---|---|---|---|---|---|---|---|")
    for name, p in list(per_task.items()) + [("all", total)]:
        print(f"| {name} | {p['steps']} | {p['mae']:.4f} | " + " / ".join(f"{x:.4f}" for x in p["mae_channel"])
              + f" | {p['rel_l1']:.3f} | {p['active_render']:.4f} | {p['active_interp']:.4f} | {p['iou']:.3f} |")
    out = {"suite": a.suite, "image_size": a.image_size, "camera": a.camera, "active": a.active,
           "env_cfg": dataclasses.asdict(base), "per_task": per_task, "all": total, "episodes": rows}
    if a.json:
        write_json_atomic(a.json, out)
    sys.stdout.flush()
    return out


if __name__ == "__main__":
    main()
