"""Training configuration and the optax optimiser of every training stage.

The recipe of App. "Implementation Details" of the paper: AdamW, learning rate 5e-5, weight
decay 0.01 (AdamW's default), learning rate multiplied by 0.1 after 50k steps, batch 64.
Gradients are clipped to a global norm before the AdamW update.  An optional linear learning
rate warm-up (``warmup_steps``, 0 = off, the paper uses none) is provided for short runs.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import optax

from ..config_base import OMIT_DEFAULT, JsonConfig

# Fields that may differ between a checkpoint and the run that resumes from it: they change
# how long / how often the run logs and saves, never the numbers it computes.
RESUMABLE_FIELDS = ("num_steps", "save_every", "keep", "log_every", "eval_every")


@dataclasses.dataclass(frozen=True)
class TrainConfig(JsonConfig):
    """Hyper-parameters of one training run (hashable, JSON round-trippable).

    lr: peak learning rate; weight_decay: decoupled AdamW decay (on every trainable param);
    decay_step / decay_factor: ``lr *= decay_factor`` from optimiser step ``decay_step`` on
    (0 disables the decay); warmup_steps: linear warm-up from 0 to ``lr`` (0 = off);
    clip_norm: global-norm gradient clipping (0 = off); b1, b2, eps: Adam moments;
    batch_size: global batch (split over the ``data`` mesh axis, must be divisible by the
    number of devices); num_steps: total optimiser steps of the run; seed: root of the
    data / step randomness; save_every: checkpoint interval in steps (and at the end);
    keep: checkpoints kept on disk; log_every: progress-line interval (metrics.jsonl gets
    every step); eval_every: interval of the optional evaluation hook (0 = only at the end).
    shift_px / low_light_prob / event_dropout: training-batch augmentation of the policy stages
    (random shifts of up to ``shift_px`` pixels, LIBERO-Cross low-light RGB with this probability
    per sample, zeroed event history with this probability per sample; :mod:`.augment`; 0 = off,
    the paper's recipe).
    event_path_dropout: with this probability per sample the event *pathway* is off in the forward
    pass (the sample sees the "Ours w/o event" model: no routed residual / event tokens / adapter
    term, ``EventVLAPolicy.features(event_keep=)``), so the heads also learn the features they get
    with events disabled at inference; 0 = off (the paper's recipe).  Unlike ``event_dropout`` the
    event encoder and interface are bypassed, not fed zeros.  A blind policy (``PolicyConfig.blind``,
    the events-only control) ignores it: its events are all it sees.
    event_path_dropout_clean_only: the event-pathway dropout spares the samples whose RGB the low-light
    augmentation darkened (``low_light_prob``), so every dark sample trains the fused policy with its events on,
    as the events-only control always is, and the blind-trained samples are only ones whose RGB can stand alone;
    False (default): any sample may lose its event pathway.  Needs ``event_path_dropout`` > 0.
    image_dropout: with this probability per sample the agentview (and wrist) RGB is replaced by zeros -- the
    constant the blind control's vision encoder sees -- and the sample keeps its event pathway (it is exempt from
    ``event_path_dropout``), so the fused policy also learns to act from its events alone, the solution the
    events-only control finds, for the inputs where its RGB says nothing (modality dropout; after the low-light
    augmentation).  Only for policies with an event pathway (not RGB only, whose dropped samples would be
    blind, nor the blind controls); 0 = off (the paper's recipe).
    device_batches: the policy stages gather their demo batches on the device from a device-resident copy of
    the demos (:class:`eventvla_jax.data.device_batches.DeviceBatches`: the same anchors and values as the
    host loader, without building ~50 MB of float32 per step on the host at 64 px); False (default): on the
    host.  An execution choice, not a recipe: the pipeline leaves it out of a stage's identity.
    """

    lr: float = 5e-5
    weight_decay: float = 0.01
    decay_step: int = 50_000
    decay_factor: float = 0.1
    warmup_steps: int = 0
    clip_norm: float = 1.0
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    batch_size: int = 64
    num_steps: int = 140_000
    seed: int = 0
    save_every: int = 5_000
    keep: int = 3
    log_every: int = 50
    eval_every: int = 0
    shift_px: int = 0
    low_light_prob: float = 0.0
    event_dropout: float = 0.0
    event_path_dropout: float = dataclasses.field(default=0.0, metadata=OMIT_DEFAULT)
    event_path_dropout_clean_only: bool = dataclasses.field(default=False, metadata=OMIT_DEFAULT)
    image_dropout: float = dataclasses.field(default=0.0, metadata=OMIT_DEFAULT)
    device_batches: bool = dataclasses.field(default=False, metadata=OMIT_DEFAULT)

    def __post_init__(self):
        def num(name, lo, *, strict, integer):
            v = getattr(self, name)
            ok_type = (isinstance(v, int) if integer else isinstance(v, (int, float))) and not isinstance(v, bool)
            if not ok_type or (v <= lo if strict else v < lo):
                kind = "int" if integer else "number"
                rel = ">" if strict else ">="
                raise ValueError(f"TrainConfig.{name} must be a {kind} {rel} {lo}, got {v!r}")

        num("lr", 0, strict=True, integer=False)
        num("weight_decay", 0, strict=False, integer=False)
        num("decay_factor", 0, strict=True, integer=False)
        num("clip_norm", 0, strict=False, integer=False)
        num("eps", 0, strict=True, integer=False)
        for name in ("decay_step", "warmup_steps", "seed", "eval_every", "shift_px"):
            num(name, 0, strict=False, integer=True)
        for name in ("batch_size", "num_steps", "save_every", "keep", "log_every"):
            num(name, 0, strict=True, integer=True)
        for name in ("b1", "b2"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v < 1.0:
                raise ValueError(f"TrainConfig.{name} must be in [0, 1), got {v!r}")
        for name in ("low_light_prob", "event_dropout", "event_path_dropout", "image_dropout"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1.0:
                raise ValueError(f"TrainConfig.{name} must be a probability in [0, 1], got {v!r}")
        if not isinstance(self.event_path_dropout_clean_only, bool):
            raise ValueError("TrainConfig.event_path_dropout_clean_only must be true or false, got "
                             f"{self.event_path_dropout_clean_only!r}")
        if self.event_path_dropout_clean_only and not self.event_path_dropout:
            raise ValueError("TrainConfig.event_path_dropout_clean_only needs event_path_dropout > 0 (it says which "
                             "samples the event-pathway dropout may hit)")
        if not isinstance(self.device_batches, bool):
            raise ValueError(f"TrainConfig.device_batches must be true or false, got {self.device_batches!r}")
        if self.decay_step and self.warmup_steps > self.decay_step:
            raise ValueError(f"TrainConfig.warmup_steps={self.warmup_steps} must be <= decay_step={self.decay_step}")


def lr_schedule(cfg: TrainConfig) -> optax.Schedule:
    """Step (int32 optimiser count) -> learning rate (float32).

    ``lr * min(1, (s + 1) / warmup_steps)`` during warm-up, then ``lr`` until
    ``decay_step`` and ``lr * decay_factor`` from ``decay_step`` on.
    """
    lr, warm, dstep, dfac = float(cfg.lr), int(cfg.warmup_steps), int(cfg.decay_step), float(cfg.decay_factor)

    def schedule(count):
        count = jnp.asarray(count, jnp.int32)
        value = jnp.full((), lr, jnp.float32)
        if warm > 0:
            value = value * jnp.minimum(1.0, (count + 1).astype(jnp.float32) / warm)
        if dstep > 0:
            value = jnp.where(count >= dstep, value * dfac, value)
        return value

    return schedule


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """``clip_by_global_norm(clip_norm)`` (if > 0) followed by AdamW on :func:`lr_schedule`."""
    adamw = optax.adamw(lr_schedule(cfg), b1=cfg.b1, b2=cfg.b2, eps=cfg.eps, weight_decay=cfg.weight_decay)
    if cfg.clip_norm > 0:
        return optax.chain(optax.clip_by_global_norm(cfg.clip_norm), adamw)
    return adamw
