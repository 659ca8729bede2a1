"""The three training stages of Event-VLA as functions (the ``experiments/`` scripts are thin CLIs).

1. :func:`pretrain_rgb` -- the "pretrained VLA": the whole policy except the LoRA adapters
   trained from scratch on the RGB pathway with the action loss only (``use_events=False``,
   auxiliary terms off), i.e. ``trainable_filter("pretrain_rgb")``.
2. :func:`distill_events` -- loads stage 1; the event encoder (+ W_e) is distilled from the
   frozen stage-1 RGB patch encoder on paired RGB / PREI samples, 8:2 train / validation split,
   validation metrics of App. A.2 (``trainable_filter("distill_events")``).
3. :func:`train_eventvla` -- loads stage 1 (all parameters) and, if given, the stage-2 event
   encoder; trains the LoRA adapters (rank ``policy.lora_rank``; 32 for ``small`` / ``base``)
   and every new module (queries, event encoder, interface, heads) with the full Eq. 12
   objective (``trainable_filter("train_eventvla")``); the backbone base weights stay frozen.

Data: with ``data=<dataset folder>`` (written by the demo generator, read by
:class:`~eventvla_jax.data.DemoDataset`) every stage trains on demo windows; the batch of step
``s`` derives from ``(seed, s)``, the word tokenizer is built from the dataset's instructions
and saved in every checkpoint's meta, and the distillation pairs are the dataset's anchors
(RGB at t and its event-map history), split 8:2 by anchor index.  The event maps are the stored
field of the policy's ``event_repr`` (:func:`open_dataset`): ``prei`` reads the shards' ``prei``
field, ``time_surface`` their ``time_surface`` field (demos generated with a ``learned_ts``
source, e.g. by ``experiments/table8.py``); ``count`` has no stored field.  Without ``data`` every stage
trains on :func:`~eventvla_jax.model.synthetic_batch` batches (random images, events, tokens
and targets; pair ``i`` is ``synthetic_batch(cfg, fold_in(pair_key, i), 1)``): those runs
exercise the machinery end to end, their losses say nothing about the task.

All three stages use one :class:`~eventvla_jax.model.PolicyConfig` (the same parameter tree),
saved in every checkpoint's meta and checked when a later stage loads an earlier one.
"""

from __future__ import annotations

import dataclasses
import os
from typing import TYPE_CHECKING, Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..events.source import sources_of_repr
from ..model import EventVLAPolicy, PolicyConfig, synthetic_batch, trainable_filter
from .checkpoint import CheckpointError, load_params
from .distill import make_distill_eval_fn, make_distill_loss_fn, train_val_split
from .augment import augment_batch, drop_images, low_light_mask
from .loop import TrainResult, train
from .losses import compute_loss
from .optim import TrainConfig

if TYPE_CHECKING:
    from ..data import DemoDataset

STAGE_NAMES = ("pretrain_rgb", "distill_events", "train_eventvla")


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """A named experiment: the policy and one :class:`TrainConfig` per stage.

    distill_pairs: number of paired RGB / PREI samples of stage 2 (split 8:2 into train /
    validation); model_seed: seed of the policy initialisation; val_episodes: demo episodes per task held
    out of every stage's training (the last ones of each task, ``DemoDataset.split_episodes``); stages 1 and
    3 log their open-loop action error on them (:mod:`.validation`) every ``eval_every`` steps and at the
    end, stage 2 draws its pairs from the other episodes only.  0 (default): every episode trains.
    """

    name: str
    policy: PolicyConfig
    pretrain: TrainConfig
    distill: TrainConfig
    train: TrainConfig
    distill_pairs: int = 512
    model_seed: int = 0
    val_episodes: int = 0

    def __post_init__(self):
        if not isinstance(self.policy, PolicyConfig):
            raise ValueError(f"ExperimentConfig.policy must be a PolicyConfig, got {type(self.policy).__name__}")
        for f in ("pretrain", "distill", "train"):
            if not isinstance(getattr(self, f), TrainConfig):
                raise ValueError(f"ExperimentConfig.{f} must be a TrainConfig, got {type(getattr(self, f)).__name__}")
        if self.distill_pairs < 2:
            raise ValueError(f"ExperimentConfig.distill_pairs must be >= 2, got {self.distill_pairs}")
        v = self.val_episodes
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"ExperimentConfig.val_episodes must be an int >= 0 (episodes per task), got {v!r}")

    def stage(self, name: str) -> TrainConfig:
        if name not in STAGE_NAMES:
            raise ValueError(f"unknown stage {name!r}; expected one of {list(STAGE_NAMES)}")
        return {"pretrain_rgb": self.pretrain, "distill_events": self.distill, "train_eventvla": self.train}[name]


def _meta(exp: ExperimentConfig, stage: str, data=None, **extra) -> dict:
    meta = {"experiment": exp.name, "stage": stage, "policy_config": exp.policy.to_dict(),
            "data": "synthetic" if data is None else os.path.abspath(os.fspath(data.root)), **extra}
    if data is not None:
        meta["tokenizer"] = data.tokenizer.to_json()
        meta["data_anchors"] = len(data)
        field = getattr(data, "event_field", None)
        if field is not None:  # which stored event map trained it, and what produced that map
            meta["data_event_field"] = field
            meta["data_event_source"] = getattr(data, "event_source", None)
            meta["data_event_provenance"] = (getattr(data, "provenance", None) or {}).get(field)
    return meta


# event_repr -> the stored event-map source kinds it accepts (``events.source.SOURCE_REPR``)
REPR_SOURCES = {rep: sources_of_repr(rep) for rep in ("prei", "time_surface")}

_TS_HOWTO = ("generate the demos with the RGB-to-event simulator's time-surface head alongside, e.g. "
             "data.generate.generate_demos(..., extra_event_sources={'time_surface': "
             "rgb2event.make_event_source('learned_ts', model=rgb2event.load_simulator(SIM_RUN)[0])}) "
             "(the 'demos' stage of experiments/table8.py does this)")


def dataset_event_field(cfg: PolicyConfig, data_dir) -> str:
    """The stored event field of the demos in ``data_dir`` that a policy with ``cfg.event_repr`` reads.

    ``prei``: the ``'prei'`` field (DVS or learned PREI).  ``time_surface``: the ``'time_surface'``
    field (a ``learned_ts`` source run alongside the event camera), or the ``'prei'`` field if every
    shard's event camera itself was ``learned_ts``.  ``count``: no demo field holds counts.  Raises
    ValueError naming the field and how to generate it when the shards lack it."""
    from ..data import find_shards, open_shard
    from ..data.demos import shard_event_sources

    rep = cfg.event_repr
    if rep not in REPR_SOURCES:
        raise ValueError(f"event_repr={rep!r} cannot train on demo datasets: the shards store PREI ('prei') and "
                         f"time-surface ('time_surface') maps only; train it on synthetic batches (no data_dir) or "
                         f"use event_repr in {list(REPR_SOURCES)}")
    paths = find_shards(data_dir)
    if not paths:
        raise ValueError(f"{data_dir}: no demo shards found")
    kinds = {str(p): shard_event_sources(open_shard(p).meta) for p in paths}
    ok = REPR_SOURCES[rep]
    if rep == "prei":
        bad = {p: k for p, k in kinds.items() if k["prei"] not in ok}
        if bad:
            p, k = next(iter(bad.items()))
            raise ValueError(f"dataset {data_dir}: event_repr='prei' reads the 'prei' field, but {len(bad)} of "
                             f"{len(kinds)} shards hold {k['prei']!r} maps there (e.g. {p}: {k}); it needs PREI "
                             f"maps from one of {list(ok)}")
        return "prei"
    if all(k.get("time_surface") in ok for k in kinds.values()):
        return "time_surface"
    if all(k["prei"] in ok for k in kinds.values()):
        return "prei"
    lack = {p: k for p, k in kinds.items() if k.get("time_surface") not in ok}
    p, k = next(iter(lack.items()))
    raise ValueError(f"dataset {data_dir}: event_repr='time_surface' reads the demos' 'time_surface' field "
                     f"(learned_ts time surfaces), which {len(lack)} of {len(kinds)} shards lack (e.g. {p}: event "
                     f"fields {k}); {_TS_HOWTO}")


def open_dataset(cfg: PolicyConfig, data_dir) -> "DemoDataset":
    """The demo dataset in ``data_dir`` shaped for ``cfg``, its ``events`` read from the stored field of
    ``cfg.event_repr`` (:func:`dataset_event_field`); mismatches raise ValueError."""
    from ..data import DemoDataset

    field = dataset_event_field(cfg, data_dir)
    ds = DemoDataset(data_dir, history=cfg.history_len, chunk=cfg.chunk_len, max_text_len=cfg.max_text_len,
                     use_wrist=cfg.use_wrist, event_field=field)
    if ds.image_size != cfg.image_size:
        raise ValueError(f"dataset {data_dir} has {ds.image_size}px images but the policy expects {cfg.image_size}px")
    if ds.tokenizer.vocab_size > cfg.vocab_size:
        raise ValueError(f"dataset {data_dir} needs a vocabulary of {ds.tokenizer.vocab_size} words; the policy "
                         f"config has vocab_size={cfg.vocab_size}")
    if ds.event_channels != cfg.event_channels:
        raise ValueError(f"dataset {data_dir}: field {field!r} ({ds.event_source}) has {ds.event_channels}-channel "
                         f"maps; event_repr={cfg.event_repr!r} needs {cfg.event_channels}")
    cams = sorted({p.get("event_camera", "agentview") for p in ds.provenance.get(field, []) if isinstance(p, dict)})
    if cams and cams != [cfg.event_camera]:
        raise ValueError(f"dataset {data_dir}: the {field!r} maps come from the event camera at {cams} but the policy "
                         f"has event_camera={cfg.event_camera!r}; make demos with the same EnvConfig.event_camera")
    return ds


def _check_policy(side: dict, exp: ExperimentConfig, directory: str) -> None:
    saved = (side.get("meta") or {}).get("policy_config")
    if saved != exp.policy.to_dict():
        diff = sorted(k for k in set(saved or {}) | set(exp.policy.to_dict())
                      if (saved or {}).get(k) != exp.policy.to_dict().get(k))
        raise CheckpointError(f"checkpoint {directory}: policy config differs from the running one in {diff}")


def _latest_ckpt_dir(run_dir: str) -> str:
    return os.path.join(os.path.abspath(os.fspath(run_dir)), "checkpoints")


def _with_steps(cfg: TrainConfig, steps: Optional[int]) -> TrainConfig:
    return cfg if steps is None else cfg.replace(num_steps=int(steps))


def _new_model(exp: ExperimentConfig) -> EventVLAPolicy:
    return EventVLAPolicy(exp.policy, rngs=nnx.Rngs(exp.model_seed))


def _reads_events(cfg: PolicyConfig) -> bool:
    """Whether a stage-3 policy reads the demos' event history or future-PREI target: not RGB only nor the blind
    control (fusion ``none``, no event head), whose batches then skip those fields (the same loss)."""
    return cfg.has_events or cfg.has_event_head


def _batch_fn(cfg: PolicyConfig, batch_size: int, data=None, seed: int = 0, pool=None, with_events: bool = True,
              device: bool = False):
    """The stage's ``batches(step, key)``: from the demos (on the host, or gathered on the device with
    ``device``: :class:`~eventvla_jax.data.device_batches.DeviceBatches`, same anchors and values), else synthetic."""
    if data is not None:
        if device:
            from ..data.device_batches import DeviceBatches

            return DeviceBatches(data, with_events=with_events).batch_fn(seed, batch_size, pool, with_events)
        return data.batch_fn(seed, batch_size, pool, with_events)
    make = jax.jit(lambda key: synthetic_batch(cfg, key, batch_size))
    return lambda step, key: make(key)


def policy_loss(cfg: PolicyConfig, *, use_events: bool, tcfg: Optional[TrainConfig] = None):
    """The stage's loss ``(model, batch, step, key)``: the batch augmented with ``tcfg``'s settings
    (:func:`.augment.augment_batch`, keyed by the step key), then Eq. 12 (Eq. 9 alone without events)."""
    loss_cfg = cfg if use_events else cfg.replace(aux="none")
    drop = cfg.dropout > 0
    aug = {} if tcfg is None else dict(shift_px=tcfg.shift_px, low_light_prob=tcfg.low_light_prob,
                                       event_dropout=tcfg.event_dropout if use_events else 0.0,
                                       events_view=cfg.event_camera)

    # Not for a blind policy (the events-only control): there the events are its only view of the scene, and
    # dropping their pathway would train it on blind samples instead of teaching an RGB path to stand alone.
    routed = tcfg is not None and use_events and cfg.has_events and not cfg.blind
    path_drop = float(tcfg.event_path_dropout) if routed else 0.0
    # ... sparing the samples the low-light augmentation darkened (TrainConfig.event_path_dropout_clean_only)
    spare_dark = bool(path_drop and tcfg.event_path_dropout_clean_only and tcfg.low_light_prob)
    # Image dropout (TrainConfig.image_dropout) likewise only where an event pathway can stand in for the image.
    img_drop = float(tcfg.image_dropout) if routed else 0.0

    def loss_fn(model, batch, step, key):
        k_aug = jax.random.fold_in(key, 0xA06)
        if aug:
            batch = augment_batch(batch, k_aug, **aug)
        keep = None
        if path_drop:  # per-sample event-pathway dropout (TrainConfig.event_path_dropout), from the step key
            keep = jax.random.uniform(jax.random.fold_in(key, 0xE0F), (batch.rgb.shape[0],)) >= path_drop
            if spare_dark:  # the darkened samples keep their events (the same draw as augment_batch's)
                keep = keep | low_light_mask(k_aug, batch.rgb.shape[0], tcfg.low_light_prob)
        if img_drop:  # per-sample image dropout: the RGB zeroed, the event pathway kept on for that sample
            batch, dropped = drop_images(batch, jax.random.fold_in(key, 0x1D0), img_drop)
            keep = None if keep is None else keep | dropped
        return compute_loss(model, batch, step, loss_cfg, key=key if drop else None, use_events=use_events,
                            event_keep=keep)

    return loss_fn


def _held_out(exp: ExperimentConfig, data, cfg: TrainConfig, use_events: bool):
    """``(pool, eval_fn, meta)`` of the stage: the training anchors (None = all), the held-out validation
    (:mod:`.validation`; None without held-out episodes or data) and the split for the checkpoint meta."""
    if data is None or not exp.val_episodes:
        return None, None, {}
    from .validation import make_action_eval_fn

    pool, val = data.split_episodes(exp.val_episodes)
    fn = make_action_eval_fn(data, val, use_events=use_events, batch_size=cfg.batch_size, seed=cfg.seed)
    return pool, fn, {"held_out": {"episodes_per_task": exp.val_episodes, "train_anchors": int(pool.size),
                                   "val_anchors": int(val.size), "val_anchors_used": fn.anchors}}


def pretrain_rgb(exp: ExperimentConfig, run_dir: str | os.PathLike, *, resume: bool = False,
                 steps: Optional[int] = None, progress: bool = True, data_dir=None) -> TrainResult:
    """Stage 1 (RGB-only action pretraining) into ``run_dir`` (on ``data_dir`` demos if given)."""
    cfg = _with_steps(exp.pretrain, steps)
    data = None if data_dir is None else open_dataset(exp.policy, data_dir)
    pool, eval_fn, split = _held_out(exp, data, cfg, use_events=False)
    model = _new_model(exp)
    return train(model, policy_loss(exp.policy, use_events=False, tcfg=cfg),
                 _batch_fn(exp.policy, cfg.batch_size, data, cfg.seed, pool, with_events=False,
                           device=cfg.device_batches), cfg,
                 trainable_filter("pretrain_rgb"), run_dir, resume=resume,
                 meta=_meta(exp, "pretrain_rgb", data, **split), eval_fn=eval_fn,
                 with_key=True, progress=progress, name="pretrain_rgb")


def _pair_batches(cfg: PolicyConfig, pair_key: jax.Array):
    """``indices (B,) int32 -> Batch`` of those synthetic pairs (jitted)."""

    @jax.jit
    def pairs(indices):
        one = jax.vmap(lambda i: synthetic_batch(cfg, jax.random.fold_in(pair_key, i), 1))(indices)
        return jax.tree.map(lambda x: x[:, 0], one)

    return pairs


def distill_events(exp: ExperimentConfig, run_dir: str | os.PathLike, pretrain_dir: str | os.PathLike, *,
                   resume: bool = False, steps: Optional[int] = None, progress: bool = True,
                   data_dir=None) -> TrainResult:
    """Stage 2: event-encoder distillation from the stage-1 RGB encoder in ``pretrain_dir``."""
    if not exp.policy.has_events:
        raise ValueError(f"experiment {exp.name!r} has fusion='none': there is no event encoder to distill")
    cfg = _with_steps(exp.distill, steps)
    model = _new_model(exp)
    src = _latest_ckpt_dir(pretrain_dir)
    side = load_params(src, model)
    _check_policy(side, exp, src)
    data = None if data_dir is None else open_dataset(exp.policy, data_dir)
    pool = None
    if data is not None and exp.val_episodes:  # the held-out episodes stay out of every stage's training
        pool, _ = data.split_episodes(exp.val_episodes)
    n_pairs = exp.distill_pairs if data is None else (len(data) if pool is None else int(pool.size))
    train_idx, val_idx = train_val_split(n_pairs, cfg.seed)
    if pool is not None:  # positions in the pool -> anchor indices
        train_idx, val_idx = pool[train_idx], pool[val_idx]
    if data is None:
        pairs = _pair_batches(exp.policy, jax.random.fold_in(jax.random.key(cfg.seed), 7))
    else:
        def pairs(indices):
            return data.get(np.asarray(indices))
    train_idx_dev = jnp.asarray(train_idx, jnp.int32)

    def batches(step, key):
        return pairs(jax.random.choice(key, train_idx_dev, (cfg.batch_size,)))

    bs = cfg.batch_size
    val_batches = [pairs(jnp.asarray(val_idx[i:i + bs], jnp.int32)) for i in range(0, len(val_idx), bs)]
    eval_fn = make_distill_eval_fn(val_batches)
    meta = _meta(exp, "distill_events", data, pretrain_checkpoint={"dir": src, "step": side["step"]},
                 split={"pairs": n_pairs, "train": len(train_idx), "val": len(val_idx)},
                 **({"held_out": {"episodes_per_task": exp.val_episodes}} if pool is not None else {}))
    return train(model, make_distill_loss_fn(), batches, cfg, trainable_filter("distill_events"), run_dir,
                 resume=resume, meta=meta, eval_fn=eval_fn, progress=progress, name="distill_events")


def train_eventvla(exp: ExperimentConfig, run_dir: str | os.PathLike, pretrain_dir: str | os.PathLike,
                   distill_dir: Optional[str | os.PathLike] = None, *, resume: bool = False,
                   steps: Optional[int] = None, progress: bool = True, data_dir=None,
                   name: str = "train_eventvla") -> TrainResult:
    """Stage 3: Event-VLA training from stage 1 (and the stage-2 event encoder if ``distill_dir``);
    ``name`` labels the progress lines (the method's stage, e.g. ``train_rgb_only``)."""
    cfg = _with_steps(exp.train, steps)
    data = None if data_dir is None else open_dataset(exp.policy, data_dir)
    model = _new_model(exp)
    src1 = _latest_ckpt_dir(pretrain_dir)
    side1 = load_params(src1, model)
    _check_policy(side1, exp, src1)
    loaded: dict[str, Any] = {"pretrain_checkpoint": {"dir": src1, "step": side1["step"]}}
    if distill_dir is not None:
        if not exp.policy.has_events:
            raise ValueError(f"experiment {exp.name!r} has fusion='none': a distilled event encoder cannot be used")
        src2 = _latest_ckpt_dir(distill_dir)
        side2 = load_params(src2, model, nnx.All(nnx.Param, nnx.PathContains("event_encoder")))
        _check_policy(side2, exp, src2)
        loaded["distill_checkpoint"] = {"dir": src2, "step": side2["step"]}
    pool, eval_fn, split = _held_out(exp, data, cfg, use_events=exp.policy.has_events)
    return train(model, policy_loss(exp.policy, use_events=True, tcfg=cfg),
                 _batch_fn(exp.policy, cfg.batch_size, data, cfg.seed, pool, with_events=_reads_events(exp.policy),
                           device=cfg.device_batches), cfg,
                 trainable_filter("train_eventvla"), run_dir, resume=resume,
                 meta=_meta(exp, "train_eventvla", data, **loaded, **split), eval_fn=eval_fn,
                 with_key=True, progress=progress, name=name)
