"""Event-to-VLA interfaces (Sec. 3.3, App. A.3, Table 3 "Interface" rows) and routing.

* ``fusion="routed"`` -- :class:`GatedCrossAttention` (Eq. 6-7), after the backbone::

      Z_attn = W_o CrossAttn(W_q Z_lm, W_k (Y^e + T_pos), W_v (Y^e + T_pos))
      Gamma  = sigmoid(W_g [Z_lm ; Z_attn ; mean(Q_c) ; mean(Q_a) ; mean(Q_e)] + b_g)   (B, T, d)
      Z_fused = Norm(h_lm + Gamma * Z_attn)

  The pooled query states are broadcast to every token.  ``Norm`` is the backbone's final
  LayerNorm and ``h_lm`` the backbone's residual stream before it (``Z_lm = Norm(h_lm)``), so
  ``Z_fused == Z_lm`` exactly whenever ``Gamma * Z_attn == 0``.  ``W_o`` is zero-initialised,
  hence at init the event model reproduces the RGB model exactly (training starts from the
  pretrained policy), and the gate bias ``b_g`` starts at ``cfg.gate_bias_init`` (0 -> Gamma = 0.5).
* ``fusion="unified"`` -- :class:`EventTokenInput`: ``Y^e + T_pos`` are inserted into the backbone
  input sequence right after the RGB tokens (they take part in self-attention).
* ``fusion="adapter"`` -- :class:`EventAdapter`: ``Z_v <- Z_v + MLP(LN(P^e))`` on the agentview
  patch tokens before the backbone (bottleneck ``adapter_dim``, zero-initialised output).
* Routing (Eq. 8) is parameter-free: :func:`route` concatenates the fused tokens with the
  chosen query states along the token axis.
"""

from __future__ import annotations

from typing import Optional, Sequence

import flax.struct
import jax
import jax.numpy as jnp
from flax import nnx

from .config import PolicyConfig
from .layers import Attention

Array = jax.Array


@flax.struct.dataclass
class Routed:
    """Routed token set ``Z_act`` or ``Z_evt``.

    tokens: ``(B, T + n_q, d)`` = ``[Z_fused (B, T, d); queries (B, n_q, d)]``;
    mask: ``(B, T + n_q)`` bool (language padding False); ``num_context`` = T (static).
    """

    tokens: Array
    mask: Array
    num_context: int = flax.struct.field(pytree_node=False)

    @property
    def context(self) -> Array:
        return self.tokens[:, : self.num_context]

    @property
    def context_mask(self) -> Array:
        return self.mask[:, : self.num_context]

    @property
    def queries(self) -> Array:
        return self.tokens[:, self.num_context:]


def route(z_fused: Array, z_mask: Array, queries: Sequence[Optional[Array]]) -> Routed:
    """Parameter-free routing: ``concat(Z_fused, *queries)`` along the token axis (None skipped)."""
    qs = [q for q in queries if q is not None]
    b = z_fused.shape[0]
    tokens = jnp.concatenate([z_fused] + qs, axis=1)
    mask = jnp.concatenate([z_mask] + [jnp.ones((b, q.shape[1]), bool) for q in qs], axis=1)
    return Routed(tokens=tokens, mask=mask, num_context=z_fused.shape[1])


class GatedCrossAttention(nnx.Module):
    """Eq. 6-7.  Returns the residual update ``Gamma * Z_attn (B, T, d)`` and ``Gamma (B, T, d)``."""

    def __init__(self, cfg: PolicyConfig, num_query_groups: int, *, rngs: nnx.Rngs):
        d = cfg.width
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.dtype = dt
        self.t_pos = nnx.Param(0.02 * jax.random.normal(rngs.params(), (1 + cfg.num_patches, d), pdt))
        self.cross = Attention(d, cfg.fusion_heads, zero_init_out=True, dropout_rate=cfg.dropout,
                               impl=cfg.attention_impl, dtype=dt,
                               param_dtype=pdt, rngs=rngs)
        self.gate = nnx.Linear((2 + num_query_groups) * d, d, dtype=dt, param_dtype=pdt,
                               bias_init=nnx.initializers.constant(cfg.gate_bias_init), rngs=rngs)

    def __call__(self, z_lm: Array, event_tokens: Array, query_groups: Sequence[Array],
                 dropout_key=None) -> tuple[Array, Array]:
        """``z_lm (B, T, d)``, ``event_tokens`` Y^e ``(B, 1 + P, d)``, ``query_groups``: list of
        contextualised query states ``(B, n_i, d)`` -> ``(Gamma * Z_attn, Gamma)``, both ``(B, T, d)``."""
        kv = event_tokens.astype(self.dtype) + self.t_pos[...].astype(self.dtype)
        z_attn = self.cross(z_lm, kv, dropout_key=dropout_key)
        t = z_lm.shape[1]
        pooled = [jnp.broadcast_to(jnp.mean(q, axis=1, keepdims=True), (q.shape[0], t, q.shape[2]))
                  for q in query_groups]
        gate = jax.nn.sigmoid(self.gate(jnp.concatenate([z_lm, z_attn] + pooled, axis=-1)))
        return gate * z_attn, gate


class EventTokenInput(nnx.Module):
    """``fusion="unified"``: Y^e ``(B, 1 + P, d)`` -> backbone input tokens ``Y^e + T_pos``."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        self.dtype = cfg.compute_dtype
        self.t_pos = nnx.Param(0.02 * jax.random.normal(rngs.params(), (1 + cfg.num_patches, cfg.width),
                                                        cfg.weight_dtype))

    def __call__(self, event_tokens: Array) -> Array:
        return event_tokens.astype(self.dtype) + self.t_pos[...].astype(self.dtype)


class EventAdapter(nnx.Module):
    """``fusion="adapter"``: event patch tokens P^e ``(B, P, d)`` -> additive update of the RGB
    patch tokens ``(B, P, d)``: ``Linear_up(GELU(Linear_down(LN(P^e))))``, ``Linear_up`` zero-init."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.norm = nnx.LayerNorm(cfg.width, epsilon=1e-6, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.down = nnx.Linear(cfg.width, cfg.adapter_dim, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.up = nnx.Linear(cfg.adapter_dim, cfg.width, dtype=dt, param_dtype=pdt,
                             kernel_init=nnx.initializers.zeros_init(), rngs=rngs)

    def __call__(self, event_patches: Array) -> Array:
        return self.up(jax.nn.gelu(self.down(self.norm(event_patches))))
