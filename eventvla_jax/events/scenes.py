"""Synthetic inputs of the DVS emulator's benchmark and tests (``experiments/bench_events.py``,
``tests/events/test_dvs.py``): a bright bar sweeping over a striped background
(:func:`moving_scene_frames`) and the event-list capacity that holds every event of a video
(:func:`list_capacity`)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .dvs import DVSConfig, dvs


def moving_scene_frames(n, h, w, dt_us=1000):
    """A bright bar sweeping over a striped background, (n, h, w, 1) float32."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    bg = 0.3 + 0.1 * np.sin(xx / 3.0) * np.cos(yy / 5.0)
    frames = []
    for k in range(n):
        cx = (0.2 + 0.6 * k / max(n - 1, 1)) * w
        bar = np.exp(-(((xx - cx) / (0.04 * w)) ** 2))
        frames.append(np.clip(bg + 0.6 * bar, 0, 1))
    return np.stack(frames)[..., None].astype(np.float32), (np.arange(n) * dt_us).astype(np.int32)


def list_capacity(frames, ts, keys) -> int:
    """The event-list capacity that holds every event of ``frames`` for each of ``keys`` (one vmapped
    emulation at the default capacity: kept events + those it dropped for capacity, the fullest video)."""
    t = jnp.asarray(ts)
    ev, _, st = jax.jit(jax.vmap(lambda k: dvs(jnp.asarray(frames), t, DVSConfig(), key=k)))(keys)
    return max(1, int(jnp.max(ev.num_valid() + st.n_overflow)))
