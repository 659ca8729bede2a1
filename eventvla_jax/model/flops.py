"""Analytic FLOP count of the policy (matmuls, attention products and convolutions).

``forward_flops(cfg, batch_size, text_len)`` counts ``2 * m * n * k`` for every dense layer
(LoRA adapters included), the two attention products of every attention layer, and every
convolution of the event head, for one forward pass with events on (``use_events=True``) and
the event head run (as in training).  LayerNorms, softmax, activations and the losses are not
counted (they are not matmul work).  A transposed convolution is counted by its useful
multiply-adds (each input pixel times the 4x4 kernel), not by the zeros XLA's dilated form
multiplies.

``train_flops`` = 3 x the forward count: the usual model-FLOPs convention for MFU (backward =
2 x forward: gradients with respect to activations and weights), also for frozen layers, whose
weight gradients a step does not compute, so an MFU from it is the conventional *model* FLOP
utilisation, not the hardware's.

Used by ``experiments/bench_model.py``; tested against XLA's count of the lowered forward on the
CPU (which also counts elementwise work, so it is a little larger).
"""

from __future__ import annotations

import math

from .config import PolicyConfig


def _lin(m: int, i: int, o: int, rank: int = 0) -> int:
    f = 2 * m * i * o
    if rank > 0:
        f += 2 * m * i * rank + 2 * m * rank * o
    return f


def _attn(b: int, tq: int, tk: int, d_q: int, d_kv: int, d: int, rank: int = 0) -> int:
    """q, k, v, o projections + the two (B, h, Tq, Tk) products."""
    return (_lin(b * tq, d_q, d, rank) + 2 * _lin(b * tk, d_kv, d, rank) + _lin(b * tq, d, d, rank)
            + 2 * (2 * b * tq * tk * d))


def _block(b: int, t: int, d: int, mlp_ratio: float, rank: int) -> int:
    f = int(round(d * mlp_ratio))
    return _attn(b, t, t, d, d, d, rank) + _lin(b * t, d, f, rank) + _lin(b * t, f, d, rank)


def _conv(n: int, h: int, w: int, c_in: int, c_out: int, k: int) -> int:
    return 2 * n * h * w * c_in * c_out * k * k


def forward_flops(cfg: PolicyConfig, batch_size: int, text_len: int | None = None) -> dict[str, int]:
    """FLOPs of one forward pass by module: ``{"vision", "lm", "event_encoder", "interface",
    "action_head", "event_head", "total"}`` for ``batch_size`` samples and ``text_len`` language
    tokens (default ``cfg.max_text_len``)."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    b, d, r = batch_size, cfg.width, cfg.lora_rank
    L = cfg.max_text_len if text_len is None else text_len
    p, k, s = cfg.num_patches, cfg.chunk_len, cfg.image_size
    cams = 2 if cfg.use_wrist else 1
    out = {}
    out["vision"] = (_lin(b * cams * p, cfg.patch_size ** 2 * 3, d)
                     + cfg.vision_layers * _block(b * cams, p, d, cfg.mlp_ratio, r))
    t_ctx = cfg.context_len(L)
    n_q = cfg.num_common_queries + cfg.num_action_queries + cfg.num_event_queries
    t_seq = t_ctx + n_q + (1 + p if cfg.fusion == "unified" else 0)
    out["lm"] = _lin(b, cfg.proprio_dim, d) + cfg.num_layers * _block(b, t_seq, d, cfg.mlp_ratio, r)
    ev = 0
    if cfg.has_events:
        e = cfg.event_width
        ev = (_lin(b * p, cfg.patch_size ** 2 * cfg.history_len * cfg.event_channels, e)
              + cfg.event_layers * _block(b, p, e, cfg.mlp_ratio, 0) + _lin(b * p, e, d))
    out["event_encoder"] = ev
    itf = 0
    if cfg.fusion == "routed":
        groups = sum(n > 0 for n in (cfg.num_common_queries, cfg.num_action_queries, cfg.num_event_queries))
        itf = _attn(b, t_ctx, 1 + p, d, d, d) + _lin(b * t_ctx, (2 + groups) * d, d)
    elif cfg.fusion == "adapter":
        itf = _lin(b * p, d, cfg.adapter_dim) + _lin(b * p, cfg.adapter_dim, d)
    out["interface"] = itf
    h = cfg.action_hidden
    out["action_head"] = _lin(b * k, 3 * d, h) + _lin(b * k, h, h) + _lin(b * k, h, cfg.action_dim)
    eh = 0
    if cfg.has_event_head:
        c = cfg.event_head_dim
        g = cfg.grid_size
        n = b * k
        eh = _lin(b * p, d, c) + _lin(b * k, 2 * d + cfg.action_dim, c)
        stages = int(round(math.log2(cfg.patch_size))) - int(round(math.log2(cfg.event_head_final_scale)))
        for _ in range(stages):
            c_next = max(c // 2, 16)
            if cfg.event_head_upsample == "subpixel":
                eh += _conv(n, g, g, c, 4 * c_next, 3)
            else:  # useful multiply-adds of a 4x4 / stride-2 transposed conv: 4 taps per output pixel
                eh += 2 * n * (2 * g) ** 2 * c * c_next * 4
            g, c = 2 * g, c_next
        fs = cfg.event_head_final_scale
        eh += _conv(n, g, g, c, 3 * fs * fs, 3)
        assert g * fs == s
    out["event_head"] = eh
    out["total"] = sum(out.values())
    return out


def train_flops(cfg: PolicyConfig, batch_size: int, text_len: int | None = None) -> int:
    """Model FLOPs of one training step: 3 x :func:`forward_flops` ``["total"]`` (see module doc)."""
    return 3 * forward_flops(cfg, batch_size, text_len)["total"]


def matmul_ceiling(n: int = 8192, repeats: int = 10) -> float:
    """Measured bf16 matmul rate (FLOP/s) of the default device: median of ``repeats`` jitted ``n x n`` products
    after one warm-up (n = 1024 on the CPU); the roofline the benchmarks set model FLOPs against."""
    import statistics
    import time

    import jax
    import jax.numpy as jnp

    if jax.devices()[0].platform == "cpu":
        n = 1024
    a = jnp.ones((n, n), jnp.bfloat16)
    f = jax.jit(lambda x, y: x @ y)
    f(a, a).block_until_ready()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f(a, a).block_until_ready()
        ts.append(time.perf_counter() - t0)
    return 2 * n ** 3 / statistics.median(ts)

