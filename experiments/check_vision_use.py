"""Does a trained policy use its inputs?  Open-loop action error on demo batches with one input swapped.

For a trained stage folder (``train_*`` or ``pretrain_rgb``) and a demo folder, the L1 action error
(Eq. 9: mean over the chunk of the sum over the 7 action dims) of the policy on the same batches:

* ``as recorded``          -- the inputs of the batch (the training target's own observation);
* ``image from another``   -- each sample's agentview image (and wrist view) replaced by another sample's
  of the same batch (a cyclic shift: every sample gets a real image of another moment or episode);
* ``image grey``           -- a constant 0.5 image;
* ``image zero``           -- all zeros (what ``train.image_dropout`` and the ``:no_images`` evaluation feed);
* ``image LL-Severe``      -- the images (agentview and wrist view) through the LL-Severe low-light
  degradation (``eventvla_jax.degrade``); with events also ``image LL-Severe, events from another``;
* ``proprio from another`` / ``events from another`` -- the same swap for the robot state / event history.

If the error with another sample's image is no higher than as recorded, the policy does not read the image
(it acts from the proprio and the instruction): on tasks that need vision it then cannot succeed, and the
blind control (no image at all) will match it.  A pure function of the checkpoint, the demos and ``--seed``.

    python experiments/check_vision_use.py --run runs/tiny/train_rgb_only --demos runs/tiny/demos
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from eventvla_jax.pipeline.jsonio import write_json_atomic


def _swap(x, shift: int = 1):
    return None if x is None else np.roll(np.asarray(x), shift, axis=0)


def variants(batch, cfg, use_events: bool, key_seed: int) -> dict:
    """The batch with one input swapped, by name (module doc); numpy in, numpy out."""
    from eventvla_jax import degrade

    out = {"as recorded": batch}
    if not cfg.blind:
        out["image from another"] = batch.replace(rgb=_swap(batch.rgb), wrist=_swap(batch.wrist))
        grey = np.full_like(np.asarray(batch.rgb), 0.5)
        out["image grey"] = batch.replace(rgb=grey, wrist=None if batch.wrist is None else np.full_like(
            np.asarray(batch.wrist), 0.5))
        out["image zero"] = batch.replace(rgb=np.zeros_like(np.asarray(batch.rgb)),
                                          wrist=None if batch.wrist is None else np.zeros_like(np.asarray(batch.wrist)))
        import jax

        k_rgb, k_wrist = jax.random.split(jax.random.PRNGKey(key_seed))
        dark = {"rgb": np.asarray(degrade.apply(np.asarray(batch.rgb), "ll_severe", k_rgb), np.float32)}
        if batch.wrist is not None:  # the wrist camera is RGB too: it darkens with the level like the agentview
            dark["wrist"] = np.asarray(degrade.apply(np.asarray(batch.wrist), "ll_severe", k_wrist), np.float32)
        out["image LL-Severe"] = batch.replace(**dark)
        if use_events and batch.events is not None:  # in the dark, do the events still steer the action?
            out["image LL-Severe, events from another"] = batch.replace(**dark, events=_swap(batch.events))
    out["proprio from another"] = batch.replace(proprio=_swap(batch.proprio))
    if use_events and batch.events is not None:
        out["events from another"] = batch.replace(events=_swap(batch.events))
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a trained stage folder (holds checkpoints/) or its checkpoints/")
    ap.add_argument("--demos", required=True, help="a demo folder (run_all's demos/ or make_demos.py's output)")
    ap.add_argument("--no-events", action="store_true",
                    help="run an event policy without its events (a stage-1 checkpoint always runs without)")
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=12345, help="which anchors are drawn (not the training seed)")
    ap.add_argument("--held-out", type=int, default=0, metavar="K",
                    help="draw the anchors from the last K demo episodes of each task only: the episodes a run "
                         "with --set exp.val_episodes=K never trained on (0: every episode)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.batches < 1 or a.batch_size < 2:
        raise SystemExit("--batches must be >= 1 and --batch-size >= 2 (a swap needs another sample)")
    if a.held_out < 0:
        raise SystemExit(f"--held-out must be >= 0 episodes per task, got {a.held_out}")
    for p, what in ((a.run, "--run"), (a.demos, "--demos")):
        if not os.path.isdir(p):
            raise SystemExit(f"{what} {p}: no such folder")
    import jax
    import jax.numpy as jnp
    from flax import nnx

    from eventvla_jax.data import DemoDataset
    from eventvla_jax.eval.rollout import load_policy
    from eventvla_jax.model import WordTokenizer
    from eventvla_jax.train.losses import action_loss
    from eventvla_jax.train.stages import dataset_event_field

    ckpt = a.run if os.path.basename(os.path.normpath(a.run)) == "checkpoints" else os.path.join(a.run, "checkpoints")
    try:
        model, side = load_policy(ckpt)
    except ValueError as e:
        raise SystemExit(f"--run: {e}")
    cfg = model.cfg
    stage = (side.get("meta") or {}).get("stage")
    use_events = cfg.has_events and not a.no_events and stage != "pretrain_rgb"  # stage 1 trains the RGB path only
    tok_json = (side.get("meta") or {}).get("tokenizer")
    tok = WordTokenizer.from_json(tok_json) if tok_json else None
    try:
        ds = DemoDataset(a.demos, history=cfg.history_len, chunk=cfg.chunk_len, max_text_len=cfg.max_text_len,
                         use_wrist=cfg.use_wrist, event_field=dataset_event_field(cfg, a.demos), tokenizer=tok)
    except ValueError as e:
        raise SystemExit(f"--demos: {e}")
    if ds.image_size != cfg.image_size:
        raise SystemExit(f"--demos has {ds.image_size}px images; the policy expects {cfg.image_size}px")
    pool = None
    if a.held_out:
        try:
            _, pool = ds.split_episodes(a.held_out)
        except ValueError as e:
            raise SystemExit(f"--held-out: {e}")
    graphdef, state = nnx.split(model)

    @jax.jit
    def err(state, batch):
        m = nnx.merge(graphdef, state)
        out = m(batch, use_events=use_events, deterministic=True)
        return action_loss(out.actions, batch.actions)

    sums: dict = {}
    for b in range(a.batches):
        idx = ds.sample_indices(a.seed, b, a.batch_size, pool)
        batch = ds.get(idx)
        for name, vb in variants(batch, cfg, use_events, a.seed + b).items():
            vb = vb.replace(**{f: (None if getattr(vb, f) is None else jnp.asarray(getattr(vb, f)))
                               for f in ("rgb", "proprio", "tokens", "token_mask", "events", "wrist", "actions",
                                         "future_prei")})
            if not use_events:
                vb = vb.replace(events=None, future_prei=None)
            sums.setdefault(name, []).append(float(err(state, vb)))
    rows = [{"input": k, "l1": float(np.mean(v)), "spread": float(np.std(v))} for k, v in sums.items()]
    base = rows[0]["l1"]
    print(f"\n## Open-loop action error -- {ckpt} (step {side['step']}), demos {a.demos}, "
          f"{a.batches} x {a.batch_size} anchors"
          + (f" of the last {a.held_out} episodes of each task" if a.held_out else "")
          + f", events {'on' if use_events else 'off'}\n")
    print("| input | L1 action error | vs as recorded | spread over batches |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['input']} | {r['l1']:.4f} | {r['l1'] / base:.2f}x | {r['spread']:.4f} |")
    res = {"checkpoint": os.path.abspath(ckpt), "step": int(side["step"]), "demos": os.path.abspath(a.demos),
           "use_events": use_events, "held_out": a.held_out, "batches": a.batches, "batch_size": a.batch_size, "seed": a.seed, "rows": rows}
    if a.json:
        write_json_atomic(a.json, res)
    sys.stdout.flush()
    return res


if __name__ == "__main__":
    main()
