"""Event-camera sub-frames by interpolation (v2e-style frame upsampling, as a cheap alternative to rendering).

The DVS emulator wants the scene at its own frame rate (100 Hz: 5 frames per 20 Hz control step).  Rendering
each of them is the env's largest cost; :func:`log_interp_frames` makes them from the two rendered frames
around them instead, linearly in log intensity per channel (a DVS responds to log-intensity change, so a
brightness ramp between two frames becomes evenly spaced events rather than a burst at the control instant).
What it cannot make: motion within the step (an edge jumps between the two frames' positions instead of
sweeping across the pixels between them), which is why it is an option (``EnvConfig.event_frames="interp"``)
with its fidelity measured (``experiments/check_event_interp.py``) rather than the default.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["log_interp_frames"]


def log_interp_frames(prev: jax.Array, cur: jax.Array, n: int, eps: float = 1e-3) -> jax.Array:
    """``n`` frames from ``prev`` to ``cur`` (both ``(..., H, W, C)`` float in [0, 1]): frame ``i`` (0-based)
    is ``exp((1 - a) log(prev + eps) + a log(cur + eps)) - eps`` with ``a = (i + 1) / n``, clipped to [0, 1];
    the last frame is ``cur`` (to rounding).  Returns ``(n, ..., H, W, C)`` float32.  ``n`` and ``eps`` are
    static Python numbers (``n >= 1``, ``eps > 0``)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an int >= 1 (frames per step), got {n!r}")
    if not (isinstance(eps, (int, float)) and eps > 0):
        raise ValueError(f"eps must be a number > 0, got {eps!r}")
    prev, cur = jnp.asarray(prev, jnp.float32), jnp.asarray(cur, jnp.float32)
    if prev.shape != cur.shape:
        raise ValueError(f"prev and cur must have the same shape, got {prev.shape} and {cur.shape}")
    e = jnp.float32(eps)
    lp, lc = jnp.log(prev + e), jnp.log(cur + e)
    a = (jnp.arange(1, n + 1, dtype=jnp.float32) / jnp.float32(n)).reshape((n,) + (1,) * prev.ndim)
    frames = jnp.exp((1.0 - a) * lp[None] + a * lc[None]) - e
    return jnp.clip(frames, 0.0, 1.0).at[-1].set(cur)
