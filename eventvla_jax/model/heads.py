"""Action head f_act and auxiliary event head f_evt (Eq. 9 of Sec. 3.3, App. A.3-A.4).

Action head (MLP, shared over the K chunk steps).  Read-out from ``Z_act = [Z_fused; Q_c; Q_a]``:
for chunk step k the input is ``[Z_fused at action placeholder k ; masked mean of Z_fused ;
mean of the routed query states (Q_c, Q_a)]`` (3d) -> LN -> Linear -> GELU -> Linear -> GELU ->
Linear(7) -> tanh, giving ``(B, K, 7)`` in [-1, 1].

Event head (deconvolutional decoder) from ``Z_evt = [Z_fused; Q_c; Q_e]`` and the predicted chunk:
the agentview patch tokens of Z_fused form a ``(g, g, d)`` grid (g = image/patch), projected to
``event_head_dim`` channels; per chunk step k a conditioning vector
``Linear([mean Z_fused ; mean(Q_c, Q_e) ; a_k]) + e_k`` (e_k a learned step embedding) is added
to every grid cell; then ``log2(patch)`` x2-upsampling + GELU stages (channels halved, min 16)
and a 3x3 conv to 3 channels + sigmoid give ``(B, K, H, W, 3)`` in (0, 1).  An upsampling
stage is (``event_head_upsample``) either a ConvTranspose(4x4, stride 2) (``deconv``) or a
sub-pixel convolution (``subpixel``, Shi et al. 2016): a 3x3 conv to 4x the output channels
at the input resolution followed by depth-to-space, the efficient form of a learned stride-2
deconvolution (no multiplications by the zeros a transposed convolution inserts).  With
``event_head_final_scale = s > 1`` the last ``log2 s`` stages are replaced by the output conv
predicting ``s*s*3`` channels per cell at ``1/s`` of the resolution, spread out by
depth-to-space (an ``s x s`` sub-pixel output): the full-resolution, few-channel stages that
dominate the head's time on the GPU are skipped.
The output bias starts at -2 (sparse PREI maps are mostly 0).  By default the predicted
actions enter the event head through ``stop_gradient`` (``event_head_stop_action_grad``), so the
auxiliary loss shapes the shared representation but not the action read-out directly.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from .config import PolicyConfig
from .interface import Routed
from .layers import masked_mean

Array = jax.Array


def _summary(routed: Routed) -> tuple[Array, Array]:
    """(masked mean of the context tokens (B, d), mean of the query tokens (B, d))."""
    return masked_mean(routed.context, routed.context_mask), jnp.mean(routed.queries, axis=1)


class ActionHead(nnx.Module):
    """``Z_act`` (:class:`Routed`) -> action chunk ``(B, K, action_dim)`` in [-1, 1]."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        d, hdim = cfg.width, cfg.action_hidden
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.chunk_len = cfg.chunk_len
        self.norm = nnx.LayerNorm(3 * d, epsilon=1e-6, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.fc1 = nnx.Linear(3 * d, hdim, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.fc2 = nnx.Linear(hdim, hdim, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.out = nnx.Linear(hdim, cfg.action_dim, dtype=dt, param_dtype=pdt, rngs=rngs)

    def __call__(self, z_act: Routed) -> Array:
        k = self.chunk_len
        t = z_act.num_context
        slots = z_act.context[:, t - k:]  # the K action placeholders are the last K context tokens
        ctx, q = _summary(z_act)
        shape = slots.shape
        feats = jnp.concatenate([slots, jnp.broadcast_to(ctx[:, None], shape), jnp.broadcast_to(q[:, None], shape)],
                                axis=-1)
        x = jax.nn.gelu(self.fc1(self.norm(feats)))
        x = jax.nn.gelu(self.fc2(x))
        return jnp.tanh(self.out(x).astype(jnp.float32))


def depth_to_space(x: Array, r: int = 2) -> Array:
    """``(N, h, w, r*r*c) -> (N, r*h, r*w, c)``: channel block ``(i, j)`` fills pixel ``(r*y + i, r*x + j)``."""
    n, h, w, c = x.shape
    c_out = c // (r * r)
    x = x.reshape(n, h, w, r, r, c_out).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(n, h * r, w * r, c_out)


class SubpixelUp(nnx.Module):
    """x2 upsampling ``(N, h, w, c_in) -> (N, 2h, 2w, c_out)``: 3x3 conv to ``4 c_out`` + depth-to-space."""

    def __init__(self, c_in: int, c_out: int, *, dtype, param_dtype, rngs: nnx.Rngs):
        self.conv = nnx.Conv(c_in, 4 * c_out, kernel_size=(3, 3), padding="SAME", dtype=dtype,
                             param_dtype=param_dtype, rngs=rngs)

    def __call__(self, x: Array) -> Array:
        return depth_to_space(self.conv(x), 2)


class EventHead(nnx.Module):
    """``Z_evt`` (:class:`Routed`) + actions ``(B, K, 7)`` -> future PREI ``(B, K, H, W, 3)`` in (0, 1)."""

    def __init__(self, cfg: PolicyConfig, *, rngs: nnx.Rngs):
        d, c0 = cfg.width, cfg.event_head_dim
        dt, pdt = cfg.compute_dtype, cfg.weight_dtype
        self.dtype = dt
        self.grid = cfg.grid_size
        self.num_patches = cfg.num_patches
        self.chunk_len = cfg.chunk_len
        self.stop_action_grad = cfg.event_head_stop_action_grad
        self.in_proj = nnx.Linear(d, c0, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.cond = nnx.Linear(2 * d + cfg.action_dim, c0, dtype=dt, param_dtype=pdt, rngs=rngs)
        self.step_embed = nnx.Param(0.02 * jax.random.normal(rngs.params(), (cfg.chunk_len, c0), pdt))
        self.in_norm = nnx.LayerNorm(c0, epsilon=1e-6, dtype=dt, param_dtype=pdt, rngs=rngs)
        ups = []
        c = c0
        self.final_scale = cfg.event_head_final_scale
        n_stages = int(round(math.log2(cfg.patch_size))) - int(round(math.log2(self.final_scale)))
        for _ in range(n_stages):
            c_next = max(c // 2, 16)
            if cfg.event_head_upsample == "subpixel":
                ups.append(SubpixelUp(c, c_next, dtype=dt, param_dtype=pdt, rngs=rngs))
            else:
                ups.append(nnx.ConvTranspose(c, c_next, kernel_size=(4, 4), strides=(2, 2), padding="SAME", dtype=dt,
                                             param_dtype=pdt, rngs=rngs))
            c = c_next
        self.ups = nnx.List(ups)
        # the output conv predicts final_scale^2 x 3 channels per cell, spread out by depth-to-space
        self.out = nnx.Conv(c, 3 * self.final_scale ** 2, kernel_size=(3, 3), padding="SAME", dtype=dt,
                            param_dtype=pdt, bias_init=nnx.initializers.constant(-2.0), rngs=rngs)

    def __call__(self, z_evt: Routed, actions: Array) -> Array:
        b = z_evt.tokens.shape[0]
        k, g = self.chunk_len, self.grid
        if self.stop_action_grad:
            actions = jax.lax.stop_gradient(actions)
        grid = self.in_proj(z_evt.context[:, : self.num_patches]).reshape(b, g, g, -1)  # (B, g, g, c0)
        ctx, q = _summary(z_evt)
        cond_in = jnp.concatenate([jnp.broadcast_to(ctx[:, None], (b, k, ctx.shape[-1])),
                                   jnp.broadcast_to(q[:, None], (b, k, q.shape[-1])),
                                   actions.astype(self.dtype)], axis=-1)
        cond = self.cond(cond_in) + self.step_embed[...].astype(self.dtype)[None]  # (B, K, c0)
        x = grid[:, None] + cond[:, :, None, None, :]  # (B, K, g, g, c0)
        x = self.in_norm(x.reshape((b * k, g, g, -1)))
        for up in self.ups:
            x = jax.nn.gelu(up(x))
        x = self.out(x)
        if self.final_scale > 1:
            x = depth_to_space(x, self.final_scale)
        x = jax.nn.sigmoid(x.astype(jnp.float32))
        return x.reshape((b, k) + x.shape[1:])
