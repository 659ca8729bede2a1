"""A small synthetic moving scene, rendered in ``jnp`` (no MJX needed).

A striped wooden-looking "table", a textured disc moving on a circle and a
bar sliding back and forth.  Used by the quickstart and as a stand-in video
source for the event layer (and the RGB-to-event simulator) before the MJX
benchmark exists.  Pure function of time: frames at any rate are consistent,
so the DVS emulator can be fed at 1 kHz while the RGB camera runs at 20 Hz.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Geometry and motion of the synthetic scene (lengths in image fractions).

    disc_radius: disc radius as a fraction of the image height.
    disc_orbit: radius of the disc's circular path (fraction of height).
    disc_period_s: time of one orbit in seconds.
    bar_period_s: time of one back-and-forth sweep of the bar in seconds.
    """

    disc_radius: float = 0.16
    disc_orbit: float = 0.22
    disc_period_s: float = 1.6
    bar_period_s: float = 1.0


def render_frame(t_s, height: int, width: int, cfg: SceneConfig = SceneConfig()) -> jax.Array:
    """One RGB frame at time ``t_s`` (seconds, scalar).

    Returns (height, width, 3) float32 in [0, 1].  ``jax.vmap`` over ``t_s``
    gives a video.
    """
    yy, xx = jnp.meshgrid(jnp.arange(height, dtype=jnp.float32), jnp.arange(width, dtype=jnp.float32), indexing="ij")
    u, v = xx / height, yy / height  # isotropic coordinates
    # table: warm stripes with fine grain (texture that low light destroys)
    stripes = 0.5 + 0.5 * jnp.sin(2 * jnp.pi * (u * 6.0 + 0.15 * jnp.sin(v * 9.0)))
    grain = 0.5 + 0.5 * jnp.sin(2 * jnp.pi * (u * 31.0 + v * 17.0))
    wood = 0.45 + 0.25 * stripes + 0.08 * grain
    table = jnp.stack([wood * 0.95, wood * 0.72, wood * 0.48], -1)
    # disc on a circle, with a checker texture that rotates with it
    w_rel = width / height
    ang = 2 * jnp.pi * t_s / cfg.disc_period_s
    cx = 0.5 * w_rel + cfg.disc_orbit * jnp.cos(ang)
    cy = 0.5 + cfg.disc_orbit * jnp.sin(ang)
    du, dv = u - cx, v - cy
    r = jnp.sqrt(du**2 + dv**2)
    disc = jax.nn.sigmoid((cfg.disc_radius - r) * height * 1.5)  # anti-aliased edge
    cu = jnp.cos(ang) * du + jnp.sin(ang) * dv
    cv = -jnp.sin(ang) * du + jnp.cos(ang) * dv
    checker = (jnp.floor(cu * 14.0) + jnp.floor(cv * 14.0)) % 2
    disc_rgb = jnp.stack([0.15 + 0.7 * checker, 0.25 + 0.35 * checker, 0.85 - 0.5 * checker], -1)
    # bar sliding horizontally (triangle wave)
    phase = (t_s / cfg.bar_period_s) % 1.0
    bx = (0.15 + 0.7 * (1.0 - jnp.abs(2.0 * phase - 1.0))) * w_rel
    bar = jax.nn.sigmoid((0.05 - jnp.abs(u - bx)) * height * 1.5) * jax.nn.sigmoid((0.3 - jnp.abs(v - 0.78)) * height * 1.5)
    bar_rgb = jnp.broadcast_to(jnp.array([0.92, 0.92, 0.88]), table.shape)
    img = table * (1 - disc[..., None]) + disc_rgb * disc[..., None]
    img = img * (1 - bar[..., None]) + bar_rgb * bar[..., None]
    return jnp.clip(img, 0.0, 1.0).astype(jnp.float32)


def render_video(ts_s, height: int, width: int, cfg: SceneConfig = SceneConfig()) -> jax.Array:
    """Frames at times ``ts_s`` (T,) seconds -> (T, height, width, 3) float32 in [0, 1]."""
    ts = np.asarray(ts_s, np.float64) if not isinstance(ts_s, jax.core.Tracer) else ts_s
    if not isinstance(ts, jax.core.Tracer):
        if ts.ndim != 1 or not np.all(np.isfinite(ts)):
            raise ValueError(f"ts_s must be a 1-D array of finite seconds, got shape {ts.shape}")
        if height < 4 or width < 4:
            raise ValueError(f"image must be at least 4x4, got {height}x{width}")
    return jax.vmap(lambda t: render_frame(t, height, width, cfg))(jnp.asarray(ts, jnp.float32))
