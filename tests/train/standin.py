"""A tiny stand-in NNX model, loss and data for the training-machinery tests.

Two-layer MLP regression ``x (B, 4) -> y (B, 2)`` with a rank-2 LoRA adapter
(``nnx.LoRAParam``) on the second layer and a call counter buffer (``nnx.BatchStat``), so
the tests see trainable params, frozen params and non-parameter state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

DIN, HIDDEN, DOUT, RANK = 4, 8, 2, 2

# l1 frozen; l2 and the LoRA adapter trained.
TRAINABLE = nnx.Any(nnx.LoRAParam, nnx.All(nnx.Param, nnx.PathContains("l2")))


class StandIn(nnx.Module):
    def __init__(self, rngs: nnx.Rngs):
        self.l1 = nnx.Linear(DIN, HIDDEN, rngs=rngs)
        self.l2 = nnx.Linear(HIDDEN, DOUT, rngs=rngs)
        self.lora_a = nnx.LoRAParam(jax.random.normal(rngs.params(), (HIDDEN, RANK)) / HIDDEN**0.5)
        self.lora_b = nnx.LoRAParam(0.1 * jax.random.normal(rngs.params(), (RANK, DOUT)))
        self.calls = nnx.BatchStat(jnp.zeros((), jnp.int32))

    def __call__(self, x):
        h = jnp.tanh(self.l1(x))
        self.calls[...] = self.calls[...] + 1
        return self.l2(h) + h @ self.lora_a[...] @ self.lora_b[...]


def loss_fn(model, batch, step):
    """MSE + a tiny step-dependent term (so the step argument is exercised)."""
    pred = model(batch["x"])
    mse = jnp.mean((pred - batch["y"]) ** 2)
    reg = 1e-3 * jnp.minimum(step.astype(jnp.float32) / 10.0, 1.0) * jnp.mean(model.lora_b[...] ** 2)
    return mse + reg, {"mse": mse, "reg": reg}


W_TRUE = jnp.array([[1.0, -2.0], [0.5, 0.3], [-1.0, 1.0], [2.0, 0.0]])


def make_batch(key, batch_size: int = 8):
    kx, kn = jax.random.split(key)
    x = jax.random.normal(kx, (batch_size, DIN))
    y = jnp.sin(x @ W_TRUE) + 0.01 * jax.random.normal(kn, (batch_size, DOUT))
    return {"x": x, "y": y}


def snapshot(d):
    """{relative path: sha256} of every file under ``d`` (to check nothing was written)."""
    import hashlib
    import os

    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, d)] = hashlib.sha256(fh.read()).hexdigest()
    return out
