"""Event-VLA policy (Sec. 3, Fig. 2) in Flax NNX, its batch / output pytrees and trainable filters.

Module tree of :class:`EventVLAPolicy` (top-level attribute = parameter group):

==================  ======================================================  =========
attribute           contents                                                group
==================  ======================================================  =========
``backbone``        RGB ViT (``vision``), proprio token, text embedding,     backbone
                    action placeholders Z_a0, LM blocks, final LayerNorm
                    (LoRA adapters inside are ``nnx.LoRAParam``)
``queries``         Q_0^c, Q_0^a, Q_0^e                                      new
``event_encoder``   Phi_e + W_e (absent for ``fusion="none"``)               new
``interface``       gated cross-attn + T_pos (routed), T_pos (unified),      new
                    adapter (adapter); absent for ``fusion="none"``
``action_head``     f_act                                                    new
``event_head``      f_evt (absent for ``aux="none"``)                        new
==================  ======================================================  =========

Training stages (:func:`trainable_filter`):

* ``"pretrain_rgb"``   -- every ``nnx.Param`` except LoRA adapters (backbone + queries + heads;
  event modules get no gradient when ``use_events=False``).  LoRA ``B`` stays 0, so the same
  parameter tree is reused, unchanged, by the later stages.
* ``"distill_events"`` -- the event encoder only (``event_encoder/**``, including W_e).
* ``"train_eventvla"`` -- LoRA adapters + all new modules (queries, event encoder, interface,
  heads); the backbone base weights are frozen.
"""

from __future__ import annotations

from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from .backbone import Backbone, Queries
from .config import PolicyConfig
from .event_encoder import EventEncoder
from .heads import ActionHead, EventHead
from .interface import EventAdapter, EventTokenInput, GatedCrossAttention, Routed, route
from .layers import split_key

Array = jax.Array

STAGES = ("pretrain_rgb", "distill_events", "train_eventvla")
NEW_MODULES = ("queries", "event_encoder", "interface", "action_head", "event_head")
BACKBONE_MODULES = ("backbone",)


@flax.struct.dataclass
class Batch:
    """One batch of policy inputs (and training targets).

    rgb: ``(B, H, W, 3)`` float32 in [0, 1] (agentview, possibly degraded);
    wrist: ``(B, H, W, 3)`` float32 in [0, 1] or None (required iff ``cfg.use_wrist``);
    proprio: ``(B, proprio_dim)`` float32;
    tokens: ``(B, L)`` int32 in [0, vocab_size), ``L <= max_text_len``, pad = 0;
    token_mask: ``(B, L)`` bool (True = real token);
    events: ``(B, T_h, H, W, C_e)`` float32 event-representation history, oldest first
    (prei / time_surface in [0, 1], count >= 0), or None (allowed when events are not used);
    actions: ``(B, K, action_dim)`` float32 in [-1, 1] or None (training target);
    future_prei: ``(B, K, H, W, 3)`` float32 in [0, 1] or None (PREI at t+1..t+K, training target).
    """

    rgb: Array
    proprio: Array
    tokens: Array
    token_mask: Array
    events: Optional[Array] = None
    wrist: Optional[Array] = None
    actions: Optional[Array] = None
    future_prei: Optional[Array] = None

    def validate(self, cfg: PolicyConfig, *, use_events: Optional[bool] = None, training: bool = False) -> "Batch":
        """Host-side checks of shapes, dtypes and ranges against ``cfg``; raises ValueError.

        ``use_events`` (default: ``cfg.fusion != "none"``) requires ``events``; ``training=True``
        requires ``actions`` (and ``future_prei`` when ``cfg.aux != "none"``).  Returns self.
        Not for use under ``jit`` (it reads the values).
        """
        use_events = cfg.has_events if use_events is None else bool(use_events)
        s = cfg.image_size

        def arr(name, x):
            try:
                return np.asarray(x)
            except Exception as e:  # tracers and the like
                raise ValueError(f"Batch.{name}: cannot be read on the host ({type(x).__name__}); "
                                 "call validate() outside jit") from e

        rgb = arr("rgb", self.rgb)
        if rgb.ndim != 4:
            raise ValueError(f"Batch.rgb: expected (B, {s}, {s}, 3), got shape {rgb.shape}")
        b = rgb.shape[0]

        def check(name, x, shape, dtype_kind, lo=None, hi=None):
            a = arr(name, x)
            want = tuple(b if d == "B" else d for d in shape)
            if len(a.shape) != len(want) or any(w is not None and w != g for w, g in zip(want, a.shape)):
                raise ValueError(f"Batch.{name}: expected shape {_fmt(shape, b)}, got {a.shape}")
            if dtype_kind == "f32" and a.dtype != np.float32:
                raise ValueError(f"Batch.{name}: expected float32, got {a.dtype}")
            if dtype_kind == "i32" and a.dtype != np.int32:
                raise ValueError(f"Batch.{name}: expected int32, got {a.dtype}")
            if dtype_kind == "bool" and a.dtype != np.bool_:
                raise ValueError(f"Batch.{name}: expected bool, got {a.dtype}")
            if dtype_kind == "f32":
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"Batch.{name}: contains non-finite values")
            if lo is not None and a.size and a.min() < lo:
                raise ValueError(f"Batch.{name}: values must be >= {lo}, got min {a.min()}")
            if hi is not None and a.size and a.max() > hi:
                raise ValueError(f"Batch.{name}: values must be <= {hi}, got max {a.max()}")
            return a

        check("rgb", rgb, ("B", s, s, 3), "f32", 0.0, 1.0)
        if cfg.use_wrist:
            if self.wrist is None:
                raise ValueError("Batch.wrist: cfg.use_wrist=True but wrist is None")
            check("wrist", self.wrist, ("B", s, s, 3), "f32", 0.0, 1.0)
        elif self.wrist is not None:
            raise ValueError("Batch.wrist: given, but cfg.use_wrist=False")
        check("proprio", self.proprio, ("B", cfg.proprio_dim), "f32")
        tok = check("tokens", self.tokens, ("B", None), "i32", 0, cfg.vocab_size - 1)
        if tok.shape[1] > cfg.max_text_len or tok.shape[1] == 0:
            raise ValueError(f"Batch.tokens: length must be in [1, max_text_len={cfg.max_text_len}], got {tok.shape[1]}")
        check("token_mask", self.token_mask, ("B", tok.shape[1]), "bool")
        if self.events is not None:
            hi = None if cfg.event_repr == "count" else 1.0
            check("events", self.events, ("B", cfg.history_len, s, s, cfg.event_channels), "f32", 0.0, hi)
        elif use_events and cfg.has_events:
            raise ValueError(f"Batch.events: required by fusion={cfg.fusion!r} with use_events=True, got None")
        if self.actions is not None:
            check("actions", self.actions, ("B", cfg.chunk_len, cfg.action_dim), "f32", -1.0, 1.0)
        elif training:
            raise ValueError("Batch.actions: required for training, got None")
        if self.future_prei is not None:
            check("future_prei", self.future_prei, ("B", cfg.chunk_len, s, s, 3), "f32", 0.0, 1.0)
        elif training and cfg.has_event_head:
            raise ValueError(f"Batch.future_prei: required for training with aux={cfg.aux!r}, got None")
        return self


def _fmt(shape, b):
    return "(" + ", ".join(f"B={b}" if d == "B" else ("L" if d is None else str(d)) for d in shape) + ")"


@flax.struct.dataclass
class PolicyOutput:
    """actions ``(B, K, 7)`` float32 in [-1, 1]; future_prei ``(B, K, H, W, 3)`` float32 in (0, 1)
    or None (``aux="none"``); gate Gamma ``(B, T, d)`` or None (only ``fusion="routed"`` with events)."""

    actions: Array
    future_prei: Optional[Array] = None
    gate: Optional[Array] = None


@flax.struct.dataclass
class PolicyFeatures:
    """Intermediate states of one forward pass (for tests, probing and distillation).

    z_lm ``(B, T, d)`` contextualised [Z_v; z_s; Z_l; Z_a0] states (T = cfg.context_len(L));
    z_mask ``(B, T)`` bool; z_fused ``(B, T, d)``; q_common / q_action / q_event ``(B, n, d)`` or None;
    event_tokens Y^e ``(B, 1 + P, d)`` or None; gate ``(B, T, d)`` or None;
    z_act / z_evt the routed token sets (:class:`Routed`).
    """

    z_lm: Array
    z_mask: Array
    z_fused: Array
    q_common: Optional[Array]
    q_action: Array
    q_event: Optional[Array]
    event_tokens: Optional[Array]
    gate: Optional[Array]
    z_act: Routed
    z_evt: Routed


class EventVLAPolicy(nnx.Module):
    """Event-VLA policy: ``model(batch, use_events=True, deterministic=True, key=None) -> PolicyOutput``.

    ``use_events`` (Python bool, static) switches the event pathway; with ``use_events=False``
    ("Ours w/o event") the event encoder and interface are skipped and the output depends only on
    the RGB pathway (Z_fused := Z_lm).  It has no effect when ``cfg.fusion == "none"``.
    ``deterministic=False`` with ``cfg.dropout > 0`` needs a PRNG ``key``.
    """

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        if not isinstance(cfg, PolicyConfig):
            raise ValueError(f"cfg must be a PolicyConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.backbone = Backbone(cfg, rngs=rngs)
        self.queries = Queries(cfg, rngs=rngs)
        self.event_encoder = EventEncoder(cfg, rngs=rngs) if cfg.has_events else None
        if cfg.fusion == "routed":
            groups = sum(n > 0 for n in (cfg.num_common_queries, cfg.num_action_queries, cfg.num_event_queries))
            self.interface = GatedCrossAttention(cfg, groups, rngs=rngs)
        elif cfg.fusion == "unified":
            self.interface = EventTokenInput(cfg, rngs=rngs)
        elif cfg.fusion == "adapter":
            self.interface = EventAdapter(cfg, rngs=rngs)
        else:
            self.interface = None
        self.action_head = ActionHead(cfg, rngs=rngs)
        self.event_head = EventHead(cfg, rngs=rngs) if cfg.has_event_head else None

    def features(self, batch: Batch, use_events: bool = True, deterministic: bool = True,
                 key: Optional[Array] = None, event_keep: Optional[Array] = None) -> PolicyFeatures:
        """Forward pass up to the routed token sets (see :class:`PolicyFeatures`).

        event_keep: optional ``(B,)`` bool, per sample whether the event pathway is on (training-time
        pathway dropout, ``TrainConfig.event_path_dropout``): a sample with False gets exactly the
        ``use_events=False`` features (routed: no residual; unified: its event tokens masked out of the
        attention; adapter: no adapter term).  Ignored when the event pathway is off.
        """
        cfg = self.cfg
        if not isinstance(use_events, bool):
            raise ValueError(f"use_events must be a Python bool (it is static), got {type(use_events).__name__}")
        events_on = use_events and cfg.has_events
        if events_on and batch.events is None:
            raise ValueError(f"fusion={cfg.fusion!r} with use_events=True needs Batch.events, got None")
        if cfg.use_wrist and batch.wrist is None:
            raise ValueError("cfg.use_wrist=True needs Batch.wrist, got None")
        if deterministic or cfg.dropout == 0.0:
            key = None
        elif key is None:
            raise ValueError("deterministic=False with cfg.dropout > 0 needs a PRNG key")
        k_vis, k_evt, k_lm, k_x = split_key(key, 4)
        b = batch.rgb.shape[0]
        if event_keep is not None:
            event_keep = jnp.asarray(event_keep)
            if event_keep.shape != (b,) or event_keep.dtype != jnp.bool_:
                raise ValueError(f"event_keep must be a (B,) = ({b},) bool array, got {event_keep.shape} "
                                 f"{event_keep.dtype}")

        rgb, wrist = batch.rgb, (batch.wrist if cfg.use_wrist else None)
        if cfg.blind:  # the no-image control: the vision encoder sees a constant
            rgb = jnp.zeros_like(rgb)
            wrist = None if wrist is None else jnp.zeros_like(wrist)
        z_v = self.backbone.visual_tokens(rgb, wrist, k_vis)
        y_e = self.event_encoder(batch.events, k_evt) if events_on else None
        if events_on and cfg.fusion == "adapter":
            p = cfg.num_patches
            add = self.interface(y_e[:, 1:]).astype(z_v.dtype)
            if event_keep is not None:
                add = add * event_keep[:, None, None].astype(add.dtype)
            z_v = jnp.concatenate([z_v[:, :p] + add, z_v[:, p:]], axis=1)
        ctx, ctx_mask = self.backbone.context_tokens(z_v, batch.proprio, batch.tokens, batch.token_mask)
        t = ctx.shape[1]
        q_c, q_a, q_e = self.queries(b)
        qs = [q for q in (q_c, q_a, q_e) if q is not None]
        extra = []
        if events_on and cfg.fusion == "unified":
            extra = [self.interface(y_e)]
        seq = jnp.concatenate([ctx] + extra + qs, axis=1)
        extra_masks = [jnp.ones(x.shape[:2], bool) for x in extra]
        if event_keep is not None:
            extra_masks = [m & event_keep[:, None] for m in extra_masks]
        seq_mask = jnp.concatenate([ctx_mask] + extra_masks + [jnp.ones(x.shape[:2], bool) for x in qs], axis=1)
        h = self.backbone(seq, seq_mask, k_lm)
        hs = self.backbone.final_norm(h)
        z_lm = hs[:, :t]
        offset = t + sum(x.shape[1] for x in extra)
        outs = []
        for q in (q_c, q_a, q_e):
            if q is None:
                outs.append(None)
            else:
                outs.append(hs[:, offset: offset + q.shape[1]])
                offset += q.shape[1]
        q_c, q_a, q_e = outs

        gate = None
        if events_on and cfg.fusion == "routed":
            delta, gate = self.interface(z_lm, y_e, [q for q in (q_c, q_a, q_e) if q is not None], k_x)
            if event_keep is not None:
                delta = delta * event_keep[:, None, None].astype(delta.dtype)
            z_fused = self.backbone.final_norm(h[:, :t] + delta.astype(h.dtype))
        else:
            z_fused = z_lm
        z_act = route(z_fused, ctx_mask, [q_c, q_a])
        z_evt = route(z_fused, ctx_mask, [q_c, q_e])
        return PolicyFeatures(z_lm=z_lm, z_mask=ctx_mask, z_fused=z_fused, q_common=q_c, q_action=q_a, q_event=q_e,
                              event_tokens=y_e, gate=gate, z_act=z_act, z_evt=z_evt)

    def __call__(self, batch: Batch, use_events: bool = True, deterministic: bool = True,
                 key: Optional[Array] = None, event_keep: Optional[Array] = None) -> PolicyOutput:
        f = self.features(batch, use_events=use_events, deterministic=deterministic, key=key, event_keep=event_keep)
        actions = self.action_head(f.z_act)
        future = self.event_head(f.z_evt, actions) if self.event_head is not None else None
        gate = None if f.gate is None else f.gate.astype(jnp.float32)
        return PolicyOutput(actions=actions, future_prei=future, gate=gate)


# ----------------------------------------------------------------------------------------------
# trainable filters and parameter counts
# ----------------------------------------------------------------------------------------------

def _in_any(*names):
    return nnx.Any(*[nnx.PathContains(n) for n in names])


def trainable_filter(stage: str):
    """nnx filter of the parameters trained in ``stage`` (see the module docstring).

    Use as ``nnx.DiffState(0, trainable_filter(stage))`` / ``nnx.state(model, trainable_filter(stage))``.
    """
    if stage == "pretrain_rgb":
        return nnx.All(nnx.Param, nnx.Not(nnx.LoRAParam))
    if stage == "distill_events":
        return nnx.All(nnx.Param, nnx.PathContains("event_encoder"))
    if stage == "train_eventvla":
        return nnx.Any(nnx.LoRAParam, nnx.All(nnx.Param, _in_any(*NEW_MODULES)))
    raise ValueError(f"unknown training stage {stage!r}; expected one of {list(STAGES)}")


def frozen_filter(stage: str):
    """Complement of :func:`trainable_filter` among ``nnx.Param`` (frozen params of ``stage``)."""
    return nnx.All(nnx.Param, nnx.Not(trainable_filter(stage)))


def backbone_filter(include_lora: bool = False):
    """The backbone's base weights (and, if ``include_lora``, its LoRA adapters)."""
    base = nnx.All(nnx.Param, nnx.PathContains("backbone"))
    return base if include_lora else nnx.All(base, nnx.Not(nnx.LoRAParam))


def count_params(tree) -> int:
    """Number of scalars in a State / pytree of arrays or ShapeDtypeStructs."""
    return int(sum(np.prod(x.shape, dtype=np.int64) for x in jax.tree_util.tree_leaves(tree)))


def abstract_policy(cfg: PolicyConfig) -> EventVLAPolicy:
    """The policy with ShapeDtypeStruct leaves (``nnx.eval_shape``; nothing is allocated)."""
    return nnx.eval_shape(lambda: EventVLAPolicy(cfg, rngs=nnx.Rngs(0)))


def param_count(cfg_or_model, filter=nnx.Param) -> int:
    """Parameter count of a :class:`PolicyConfig` (via ``nnx.eval_shape``) or a built model,
    restricted to an nnx ``filter`` (default: all ``nnx.Param``, LoRA included)."""
    model = abstract_policy(cfg_or_model) if isinstance(cfg_or_model, PolicyConfig) else cfg_or_model
    return count_params(nnx.state(model, filter))


# ----------------------------------------------------------------------------------------------
# synthetic data
# ----------------------------------------------------------------------------------------------

def synthetic_batch(cfg: PolicyConfig, key: Array, batch_size: int, *, with_targets: bool = True,
                    event_density: float = 0.1) -> Batch:
    """A random but well-formed :class:`Batch` for ``cfg`` (valid under ``Batch.validate``).

    Images uniform in [0, 1]; proprio uniform in [-1, 1]; events sparse (a fraction
    ``event_density`` of pixels non-zero, values in [0.05, 1), or counts in {1..5} for ``count``);
    tokens random ids in [2, vocab) with a random length >= 1 (rest padding); actions uniform in
    [-1, 1]; future PREI sparse like the events.  All fields are carved from one uniform draw
    (one random-number kernel to compile).  Jit with ``static_argnums=(0, 2)``.
    """
    if batch_size <= 0:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    s, b, L, K = cfg.image_size, batch_size, cfg.max_text_len, cfg.chunk_len
    shapes = dict(rgb=(b, s, s, 3), wrist=(b, s, s, 3) if cfg.use_wrist else None, proprio=(b, cfg.proprio_dim),
                  ev_on=(b, cfg.history_len, s, s, 1), ev_val=(b, cfg.history_len, s, s, cfg.event_channels),
                  lengths=(b, 1), tokens=(b, L), actions=(b, K, cfg.action_dim) if with_targets else None,
                  fut_on=(b, K, s, s, 1) if with_targets else None, fut_val=(b, K, s, s, 3) if with_targets else None)
    sizes = {k: int(np.prod(v)) for k, v in shapes.items() if v is not None}
    u = jax.random.uniform(key, (sum(sizes.values()),), jnp.float32)
    parts, off = {}, 0
    for k, n in sizes.items():
        parts[k] = u[off: off + n].reshape(shapes[k])
        off += n

    def sparse(on, val, lo=0.05):
        return jnp.where(on < event_density, lo + (1.0 - lo) * val, 0.0)

    if cfg.event_repr == "count":
        events = jnp.where(parts["ev_on"] < event_density, jnp.floor(1.0 + 5.0 * parts["ev_val"]), 0.0)
        events = jnp.minimum(events, 5.0)
    else:
        events = sparse(parts["ev_on"], parts["ev_val"])
    lengths = 1 + jnp.floor(parts["lengths"] * L).astype(jnp.int32)
    token_mask = jnp.arange(L)[None, :] < lengths
    ids = 2 + jnp.floor(parts["tokens"] * (cfg.vocab_size - 2)).astype(jnp.int32)
    tokens = jnp.where(token_mask, jnp.minimum(ids, cfg.vocab_size - 1), 0).astype(jnp.int32)
    return Batch(
        rgb=parts["rgb"],
        wrist=parts.get("wrist"),
        proprio=2.0 * parts["proprio"] - 1.0,
        tokens=tokens,
        token_mask=token_mask,
        events=events.astype(jnp.float32),
        actions=2.0 * parts["actions"] - 1.0 if with_targets else None,
        future_prei=sparse(parts["fut_on"], parts["fut_val"]).astype(jnp.float32) if with_targets else None,
    )
