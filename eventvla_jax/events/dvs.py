"""v2e-style DVS emulator in pure ``jnp`` (App. C: pseudo-events from rendered RGB).

Per pixel: Rec.601 luma, log intensity ``log(Y + log_eps)``, an intensity-dependent first-order
low pass, a change detector with per-pixel mismatched ON/OFF thresholds whose crossings are
found in closed form between frames (event times int32 µs, rounded up), a refractory period,
leak and shot noise, and a per-interval event cap (drops counted, never silent).
:func:`init_sensor` makes the state, :func:`dvs` the event list, :func:`dvs_prei` /
:func:`dvs_prei_history` the fused PREI path (same noise for the same key).

The full model (every stage, its v2e differences, noise and time base) is ``docs/dvs.md``.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from .represent import PREIConfig, prei_from_activity
from .stream import EventStream

__all__ = [
    "DVSConfig",
    "DVSState",
    "init_sensor",
    "dvs",
    "dvs_prei",
    "dvs_prei_history",
    "frames_to_log_luma",
    "NO_EVENT_US",
]

NO_EVENT_US = int(np.iinfo(np.int32).min)
"""``DVSState.t_last_event`` of a pixel that has not fired yet."""

_INT32_MAX = int(np.iinfo(np.int32).max)


# -------------------------------------------------------------------- config
@dataclasses.dataclass(frozen=True)
class DVSConfig:
    """Emulator constants (v2e defaults where v2e has one).  See the module
    docstring for the model.

    threshold_on, threshold_off: nominal log-intensity contrast thresholds.
    threshold_sigma: per-pixel std of the thresholds (fixed pattern).
    threshold_min: lower clip of the drawn thresholds (> 0).
    refractory_us: refractory period R in µs (0 disables it).
    log_eps: offset of ``log(Y + log_eps)``.
    lowpass: enable the intensity-dependent low-pass filter.
    lowpass_cutoff_hz: its cutoff at white (falls to ~7% of it at black).
    lowpass_intensity_offset: ``o`` of ``f_c = cutoff * (Y + o) / (1 + o)``.
    leak_rate_hz: ON leak-event rate per pixel.
    shot_noise_rate_hz: shot-noise rate per pixel in the dark (both polarities).
    shot_noise_bright_factor: shot-noise rate at white relative to the dark.
    noise: master switch of the temporal noise (leak and shot noise).
    capacity: length of the returned :class:`EventStream`.
    max_events_per_pixel_step: K, events per pixel per frame interval.
    luma_weights: RGB -> luma weights (Rec.601 by default).
    """

    threshold_on: float = 0.2
    threshold_off: float = 0.2
    threshold_sigma: float = 0.03
    threshold_min: float = 0.01
    refractory_us: float = 500.0
    log_eps: float = 1e-3
    lowpass: bool = True
    lowpass_cutoff_hz: float = 300.0
    lowpass_intensity_offset: float = 20.0 / 255.0
    leak_rate_hz: float = 0.01
    shot_noise_rate_hz: float = 0.001
    shot_noise_bright_factor: float = 0.25
    noise: bool = True
    capacity: int = 65536
    max_events_per_pixel_step: int = 8
    luma_weights: Tuple[float, float, float] = (0.299, 0.587, 0.114)

    def __post_init__(self):
        def num(name, lo=None, lo_strict=False):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"DVSConfig.{name} must be a number, got {type(v).__name__} {v!r}")
            if not np.isfinite(v):
                raise ValueError(f"DVSConfig.{name} must be finite, got {v}")
            if lo is not None and (v <= lo if lo_strict else v < lo):
                rel = ">" if lo_strict else ">="
                raise ValueError(f"DVSConfig.{name} must be {rel} {lo}, got {v}")

        for name in ("threshold_on", "threshold_off", "threshold_min", "log_eps",
                     "lowpass_cutoff_hz", "lowpass_intensity_offset"):
            num(name, 0.0, lo_strict=True)
        for name in ("threshold_sigma", "refractory_us", "leak_rate_hz", "shot_noise_rate_hz",
                     "shot_noise_bright_factor"):
            num(name, 0.0)
        for name in ("lowpass", "noise"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"DVSConfig.{name} must be a bool, got {type(v).__name__} {v!r}")
        for name in ("capacity", "max_events_per_pixel_step"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"DVSConfig.{name} must be a positive int, got {v!r}")
        w = self.luma_weights
        if not isinstance(w, tuple) or len(w) != 3:
            raise ValueError(f"DVSConfig.luma_weights must be a tuple of 3 floats, got {w!r}")
        wa = np.asarray(w, np.float64)
        if not (np.all(np.isfinite(wa)) and np.all(wa >= 0) and abs(wa.sum() - 1.0) < 1e-6):
            raise ValueError(f"DVSConfig.luma_weights must be >= 0 and sum to 1, got {w!r}")


# --------------------------------------------------------------------- state
@struct.dataclass
class DVSState:
    """Sensor state carried between calls (leading batch axes allowed).

    ref_log: (H, W) float32 memorised log intensity M (level of the last
      event, drifted by the leak).
    lp_log: (H, W) float32 low-passed log intensity at ``t_frame``.
    theta_on, theta_off: (H, W) float32 per-pixel thresholds (> 0).
    t_last_event: (H, W) int32 µs of the pixel's last event, ``NO_EVENT_US``
      if none.
    t_frame: () int32 µs of the last frame seen.
    key: PRNG key of the temporal noise.
    n_capped: () int32 events discarded by the per-pixel cap since
      :func:`init_sensor` (also in :func:`dvs`'s ``n_dropped``; the fused PREI
      paths report their cap losses only here).
    n_overflow: () int32 events :func:`dvs` dropped beyond ``cfg.capacity``
      since :func:`init_sensor` (also in its ``n_dropped``; the fused PREI
      paths have no capacity and leave it at 0).
    """

    ref_log: jax.Array
    lp_log: jax.Array
    theta_on: jax.Array
    theta_off: jax.Array
    t_last_event: jax.Array
    t_frame: jax.Array
    key: jax.Array
    n_capped: jax.Array
    n_overflow: jax.Array


# ------------------------------------------------------------------ helpers
def _luma(frames: jax.Array, cfg: DVSConfig) -> jax.Array:
    """(..., C) -> (...,) float32 luma clipped to [0, 1]."""
    frames = frames.astype(jnp.float32)
    if frames.shape[-1] == 3:
        w = jnp.asarray(cfg.luma_weights, jnp.float32)
        y = frames[..., 0] * w[0] + frames[..., 1] * w[1] + frames[..., 2] * w[2]
    else:
        y = frames[..., 0]
    return jnp.clip(y, 0.0, 1.0)


def frames_to_log_luma(frames, cfg: Optional[DVSConfig] = None) -> jax.Array:
    """``log(luma + cfg.log_eps)`` of ``(..., H, W, 1 or 3)`` frames -> ``(..., H, W)`` float32."""
    cfg = DVSConfig() if cfg is None else cfg
    return jnp.log(_luma(jnp.asarray(frames), cfg) + jnp.float32(cfg.log_eps))


def _is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _check_cfg(cfg, cls, name):
    if cfg is None:
        return cls()
    if not isinstance(cfg, cls):
        raise ValueError(f"{name} must be a {cls.__name__}, got {type(cfg).__name__}")
    return cfg


def _check_frames(frames, name="frames", rank=4):
    shape = getattr(frames, "shape", None)
    dtype = getattr(frames, "dtype", None)
    if shape is None or dtype is None:
        frames = np.asarray(frames)
        shape, dtype = frames.shape, frames.dtype
    what = "(T, H, W, C)" if rank == 4 else "(H, W, C)"
    if len(shape) != rank:
        raise ValueError(f"{name} must have shape {what} with C in {{1, 3}}, got shape {tuple(shape)}")
    if shape[-1] not in (1, 3):
        raise ValueError(f"{name} must have 1 (luma) or 3 (RGB) channels, got {shape[-1]} (shape {tuple(shape)})")
    if shape[-3] < 1 or shape[-2] < 1:
        raise ValueError(f"{name} has an empty image: shape {tuple(shape)}")
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(
            f"{name} must be floating point in [0, 1], got dtype {dtype} "
            "(convert uint8 images with x.astype(np.float32) / 255)"
        )
    if not _is_tracer(frames):
        f = np.asarray(frames)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"{name} contains non-finite values")
        lo, hi = (float(f.min()), float(f.max())) if f.size else (0.0, 0.0)
        if lo < 0.0 or hi > 1.0:
            raise ValueError(f"{name} must lie in [0, 1], got values in [{lo}, {hi}]")
    return frames


def _check_times(ts_us, n, name="ts_us"):
    shape = getattr(ts_us, "shape", None)
    if shape is None:
        ts_us = np.asarray(ts_us)
        shape = ts_us.shape
    if tuple(shape) != (n,):
        raise ValueError(f"{name} must have shape ({n},) (one time per frame), got {tuple(shape)}")
    dtype = ts_us.dtype
    if not (jnp.issubdtype(dtype, jnp.integer) or jnp.issubdtype(dtype, jnp.floating)) or dtype == bool:
        raise ValueError(f"{name} must be integer µs, got dtype {dtype}")
    if _is_tracer(ts_us):
        return jnp.asarray(ts_us).astype(jnp.int32)
    t = np.asarray(ts_us)
    if np.issubdtype(t.dtype, np.floating):
        if not np.all(np.isfinite(t)):
            raise ValueError(f"{name} contains non-finite values")
        if not np.all(t == np.round(t)):
            raise ValueError(f"{name} must hold integral µs (convert seconds to µs first), got {t}")
    t = t.astype(np.float64)
    if n and (t.min() < 0 or t.max() > _INT32_MAX):
        raise ValueError(f"{name} must lie in [0, 2**31 - 1] µs, got [{t.min():.0f}, {t.max():.0f}]")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0)) + 1
        raise ValueError(
            f"{name} must be strictly increasing, got {name}[{i}]={t[i]:.0f} <= {name}[{i - 1}]={t[i - 1]:.0f}"
        )
    return jnp.asarray(t.astype(np.int32))


def _check_key(key):
    dtype = getattr(key, "dtype", None)
    shape = getattr(key, "shape", None)
    if dtype is None:
        raise ValueError(f"key must be a jax.random key, got {type(key).__name__}")
    typed = jnp.issubdtype(dtype, jax.dtypes.prng_key)
    if not ((typed and tuple(shape) == ()) or (dtype == jnp.uint32 and tuple(shape) == (2,))):
        raise ValueError(
            f"key must be a single jax.random key (jax.random.key or PRNGKey), got dtype {dtype} shape {tuple(shape)}"
        )
    return key


def _check_state(state, h, w, ts0):
    if not isinstance(state, DVSState):
        raise ValueError(f"state must be a DVSState, got {type(state).__name__}")
    for name in ("ref_log", "lp_log", "theta_on", "theta_off", "t_last_event"):
        s = tuple(getattr(state, name).shape)
        if s != (h, w):
            raise ValueError(f"state.{name} has shape {s}, expected ({h}, {w}) to match the frames")
    for name in ("t_frame", "n_capped", "n_overflow"):
        s = tuple(getattr(state, name).shape)
        if s != ():
            raise ValueError(f"state.{name} must be a scalar, got shape {s}")
    if not _is_tracer(state.t_frame) and not _is_tracer(ts0):
        if int(ts0) <= int(state.t_frame):
            raise ValueError(
                f"ts_us[0]={int(ts0)} must be later than the state's last frame time {int(state.t_frame)}"
            )


def _check_t_end(t_end, name="t_end_us", rank=0):
    shape = getattr(t_end, "shape", None)
    if shape is None:
        t_end = np.asarray(t_end)
        shape = t_end.shape
    if len(shape) != rank or (rank == 1 and shape[0] < 1):
        want = "a scalar" if rank == 0 else "a non-empty 1-D array"
        raise ValueError(f"{name} must be {want} of µs, got shape {tuple(shape)}")
    if not (jnp.issubdtype(t_end.dtype, jnp.integer) or jnp.issubdtype(t_end.dtype, jnp.floating)) or t_end.dtype == bool:
        raise ValueError(f"{name} must be integer µs, got dtype {t_end.dtype}")
    if not _is_tracer(t_end):
        t = np.asarray(t_end, np.float64)
        if not np.all(np.isfinite(t)) or not np.all(t == np.round(t)):
            raise ValueError(f"{name} must hold finite integral µs, got {t}")
        if np.any(t < -(2**31)) or np.any(t > _INT32_MAX):
            raise ValueError(f"{name} is outside int32 µs: {t}")
        return jnp.asarray(t.astype(np.int32))
    return jnp.asarray(t_end).astype(jnp.int32)


# -------------------------------------------------------------- sensor init
def _init(key, first_frame, t0_us, cfg: DVSConfig) -> DVSState:
    h, w = first_frame.shape[:2]
    k_on, k_off, k_leak, k_rest = jax.random.split(key, 4)
    th_on = cfg.threshold_on + cfg.threshold_sigma * jax.random.normal(k_on, (h, w), jnp.float32)
    th_off = cfg.threshold_off + cfg.threshold_sigma * jax.random.normal(k_off, (h, w), jnp.float32)
    th_on = jnp.maximum(th_on, jnp.float32(cfg.threshold_min))
    th_off = jnp.maximum(th_off, jnp.float32(cfg.threshold_min))
    log0 = frames_to_log_luma(first_frame, cfg)
    ref = log0
    if cfg.noise and cfg.leak_rate_hz > 0:
        ref = log0 - jax.random.uniform(k_leak, (h, w), jnp.float32) * th_on
    return DVSState(
        ref_log=ref,
        lp_log=log0,
        theta_on=th_on,
        theta_off=th_off,
        t_last_event=jnp.full((h, w), NO_EVENT_US, jnp.int32),
        t_frame=jnp.asarray(t0_us).astype(jnp.int32),
        key=k_rest,
        n_capped=jnp.zeros((), jnp.int32),
        n_overflow=jnp.zeros((), jnp.int32),
    )


_init_jit = jax.jit(_init, static_argnums=3)


def init_sensor(key, first_frame, t0_us, cfg: Optional[DVSConfig] = None) -> DVSState:
    """Draw a sensor (thresholds, leak phase) and prime it with the first frame.

    Args:
      key: jax.random key.
      first_frame: (H, W, 1 or 3) float in [0, 1].
      t0_us: int µs of that frame (>= 0).
      cfg: :class:`DVSConfig`.
    Returns:
      :class:`DVSState` with ``M = lp = log(luma + log_eps)`` (``M`` lowered by
      the random leak phase when ``cfg.noise`` and ``cfg.leak_rate_hz > 0``).
    """
    cfg = _check_cfg(cfg, DVSConfig, "cfg")
    key = _check_key(key)
    first_frame = _check_frames(first_frame, "first_frame", rank=3)
    if _is_tracer(t0_us):
        t0 = jnp.asarray(t0_us).astype(jnp.int32)
    else:
        t0 = np.asarray(t0_us)
        if t0.ndim != 0:
            raise ValueError(f"t0_us must be a scalar, got shape {t0.shape}")
        t0 = _check_times(t0.reshape(1), 1, "t0_us")[0]
    return _init_jit(key, jnp.asarray(first_frame), t0, cfg)


# ------------------------------------------------------------ one interval
def _safe(x):
    return jnp.where(x == 0, jnp.float32(1.0), x)


def _interval(state: DVSState, log_new, luma_new, t_b, cfg: DVSConfig, fold=None):
    """Events of one frame interval ``(state.t_frame, t_b]``.

    Returns ``(new_state, (t, p, valid), n_dropped)`` with ``t`` (H, W, K)
    int32 µs, ``p`` (H, W, K) int8, ``valid`` (H, W, K) bool, in time order
    along K, and ``n_dropped`` () int32 (per-pixel cap).

    ``fold = (f, acc0)``: the events are not stacked; each of the K event slots is folded into an
    accumulator as it is found, ``acc = f(acc, t (H, W) int32 µs, valid (H, W) bool)``, and the
    returned ``(t, p, valid)`` is replaced by the final ``acc``: no (H, W, K) slot arrays are
    written and read back (the fused PREI path uses it).  The slot loop stays rolled: unrolled,
    XLA's CPU fusion recomputed the slot chain and ran 14x slower.
    """
    f32 = jnp.float32
    h, w = log_new.shape
    k_max = int(cfg.max_events_per_pixel_step)
    t_a = state.t_frame
    dt = (t_b - t_a).astype(f32)  # µs, > 0
    dt_s = dt * f32(1e-6)
    th_on, th_off = state.theta_on, state.theta_off

    lp_prev = state.lp_log
    if cfg.lowpass:
        gain = (luma_new + f32(cfg.lowpass_intensity_offset)) / f32(1.0 + cfg.lowpass_intensity_offset)
        alpha = -jnp.expm1(-f32(2.0 * math.pi * cfg.lowpass_cutoff_hz) * gain * dt_s)
        lp_new = lp_prev + alpha * (log_new - lp_prev)
    else:
        lp_new = log_new

    noise_key = state.key
    leak = cfg.noise and cfg.leak_rate_hz > 0
    shots = cfg.noise and cfg.shot_noise_rate_hz > 0
    if shots:
        noise_key, k_shot = jax.random.split(state.key)
    rho_dt = f32(cfg.leak_rate_hz) * th_on * dt_s if leak else jnp.zeros_like(th_on)

    d0 = lp_prev - state.ref_log  # D at t_a
    slope = (lp_new - lp_prev) + rho_dt  # D(t_a + u) = d + slope * u / dt
    refr = f32(cfg.refractory_us)
    r_cap = int(math.ceil(cfg.refractory_us)) + 1
    fired_before = state.t_last_event != NO_EVENT_US
    age = jnp.where(fired_before, t_a - state.t_last_event, r_cap)
    u_last0 = -jnp.minimum(age, r_cap).astype(f32)  # last event, µs after t_a (<= 0)

    if shots:
        base = f32(0.5 * cfg.shot_noise_rate_hz) * (1.0 - f32(1.0 - cfg.shot_noise_bright_factor) * luma_new)
        lam_on = base * f32(cfg.threshold_on) / th_on * dt_s
        lam_off = base * f32(cfg.threshold_off) / th_off * dt_s
        u = jax.random.uniform(k_shot, (4, h, w), f32)
        son0 = u[0] < -jnp.expm1(-lam_on)
        soff0 = u[1] < -jnp.expm1(-lam_off)
        ts_on = dt * (1.0 - u[2])  # (0, dt]
        ts_off = dt * (1.0 - u[3])
    else:
        son0 = soff0 = jnp.zeros((h, w), bool)
        ts_on = ts_off = jnp.zeros((h, w), f32)

    inf = f32(jnp.inf)

    def candidates(d, u_last, son, soff):
        r = u_last + refr
        # ON crossing: D >= th_on now, or reached while rising
        on_now = d >= th_on
        on_reach = on_now | ((slope > 0) & (d + slope >= th_on))
        c_on = jnp.where(on_now, 0.0, jnp.minimum((th_on - d) / _safe(slope) * dt, dt))
        tau_on = jnp.maximum(c_on, r)
        exit_on = jnp.where(slope < 0, (d - th_on) / _safe(-slope) * dt, inf)
        v_on = on_reach & (tau_on <= dt) & (tau_on <= exit_on)
        # OFF crossing
        off_now = d <= -th_off
        off_reach = off_now | ((slope < 0) & (d + slope <= -th_off))
        c_off = jnp.where(off_now, 0.0, jnp.minimum((-th_off - d) / _safe(slope) * dt, dt))
        tau_off = jnp.maximum(c_off, r)
        exit_off = jnp.where(slope > 0, (-th_off - d) / _safe(slope) * dt, inf)
        v_off = off_reach & (tau_off <= dt) & (tau_off <= exit_off)
        # shot noise (suppressed, not delayed, by the refractory period)
        v_son = son & (ts_on >= r)
        v_soff = soff & (ts_off >= r)
        taus = jnp.stack([
            jnp.where(v_on, tau_on, inf), jnp.where(v_off, tau_off, inf),
            jnp.where(v_son, ts_on, inf), jnp.where(v_soff, ts_off, inf),
        ])
        kind = jnp.argmin(taus, axis=0)
        tau = jnp.min(taus, axis=0)
        return kind, tau, v_on | v_off | v_son | v_soff, r

    def step(carry, _):
        d, u_last, son, soff = carry
        kind, tau, valid, _ = candidates(d, u_last, son, soff)
        t_evt = jnp.where(valid, jnp.ceil(tau), u_last)
        d = d - jnp.where(valid & (kind == 0), th_on, 0.0) + jnp.where(valid & (kind == 1), th_off, 0.0)
        son = son & ~(valid & (kind == 2))
        soff = soff & ~(valid & (kind == 3))
        pol = jnp.where((kind == 0) | (kind == 2), 1, -1).astype(jnp.int8)
        return (d, t_evt, son, soff), (t_evt, pol, valid)

    if fold is None:
        (d, u_last, son, soff), (t_rel, pol, valid) = jax.lax.scan(
            step, (d0, u_last0, son0, soff0), None, length=k_max
        )
        any_evt = jnp.any(valid, axis=0)
    else:
        f_fold, acc = fold

        def step_fold(carry, _):
            (d, u_last, son, soff), acc, any_evt = carry
            c, (t_evt, _, valid) = step((d, u_last, son, soff), None)
            acc = f_fold(acc, t_a + t_evt.astype(jnp.int32), valid)
            return (c, acc, any_evt | valid), None

        ((d, u_last, son, soff), acc, any_evt), _ = jax.lax.scan(
            step_fold, ((d0, u_last0, son0, soff0), acc, jnp.zeros((h, w), bool)), None, length=k_max
        )
    # cap: would the pixel have fired again in this interval?
    _, _, more, r = candidates(d, u_last, son, soff)
    d_end = d + slope
    n_on = jnp.where(more & (d_end >= th_on), jnp.floor(d_end / th_on), 0.0)
    n_off = jnp.where(more & (d_end <= -th_off), jnp.floor(-d_end / th_off), 0.0)
    n_shot = (more & son & (ts_on >= r)).astype(jnp.int32) + (more & soff & (ts_off >= r)).astype(jnp.int32)
    d = d - n_on * th_on + n_off * th_off
    n_drop = jnp.sum(n_on.astype(jnp.int32) + n_off.astype(jnp.int32) + n_shot, dtype=jnp.int32)

    new_state = DVSState(
        ref_log=state.ref_log + (d0 - d) - rho_dt,
        lp_log=lp_new,
        theta_on=th_on,
        theta_off=th_off,
        t_last_event=jnp.where(any_evt, t_a + u_last.astype(jnp.int32), state.t_last_event),
        t_frame=t_b,
        key=noise_key,
        n_capped=state.n_capped + n_drop,
        n_overflow=state.n_overflow,
    )
    if fold is not None:
        return new_state, acc, n_drop
    t_abs = t_a + t_rel.astype(jnp.int32)  # (K, H, W)
    out = (jnp.moveaxis(t_abs, 0, -1), jnp.moveaxis(pol, 0, -1), jnp.moveaxis(valid, 0, -1))
    return new_state, out, n_drop


def _scan(state, frames, ts, cfg, body, acc0, fold=None):
    """Run ``_interval`` over the frames; ``body(acc, events) -> (acc, out)``, or with
    ``fold`` (a per-slot ``f(acc, t, valid) -> acc``, see :func:`_interval`) the events of each
    interval are folded into ``acc`` slot by slot and ``body`` is not used."""
    log_f = frames_to_log_luma(frames, cfg)
    luma = _luma(frames, cfg)

    def f(carry, x):
        st, acc, nd = carry
        lg, lu, tb = x
        if fold is None:
            st, ev, n = _interval(st, lg, lu, tb, cfg)
            acc, out = body(acc, ev)
        else:
            st, acc, n = _interval(st, lg, lu, tb, cfg, fold=(fold, acc))
            out = None
        return (st, acc, nd + n), out

    (state, acc, nd), outs = jax.lax.scan(f, (state, acc0, jnp.int32(0)), (log_f, luma, ts))
    return state, acc, nd, outs


def _start(frames, ts, key, state, cfg):
    if state is None:
        state = _init(key, frames[0], ts[0], cfg)
        frames, ts = frames[1:], ts[1:]
    return state, frames, ts


# ------------------------------------------------------- materialised path
def _dvs_core(frames, ts, key, state, cfg):
    state, frames, ts = _start(frames, ts, key, state, cfg)
    h, w = frames.shape[1:3]
    state, _, n_cap, (t, p, v) = _scan(state, frames, ts, cfg, lambda a, ev: (a, ev), None)
    t, p, v = t.reshape(-1), p.reshape(-1), v.reshape(-1)  # order: interval, pixel, k
    n = t.shape[0]
    pix = jnp.broadcast_to(jnp.arange(h * w, dtype=jnp.int32)[None, :, None], (ts.shape[0], h * w, cfg.max_events_per_pixel_step)).reshape(-1)
    _, _, order = jax.lax.sort(
        ((~v).astype(jnp.int32), t, jnp.arange(n, dtype=jnp.int32)), num_keys=2, is_stable=True
    )
    cap = int(cfg.capacity)
    if n >= cap:
        order = order[:cap]
    else:
        order = jnp.concatenate([order, jnp.zeros((cap - n,), jnp.int32)])
    n_valid = jnp.sum(v, dtype=jnp.int32)
    n_keep = jnp.minimum(n_valid, cap)
    slot = jnp.arange(cap, dtype=jnp.int32)
    keep = slot < n_keep
    ts_sorted = t[order]
    last_t = jnp.where(n_keep > 0, ts_sorted[jnp.maximum(n_keep - 1, 0)], 0)
    pix_s = pix[order]
    stream = EventStream(
        x=jnp.where(keep, pix_s % w, 0),
        y=jnp.where(keep, pix_s // w, 0),
        t=jnp.where(keep, ts_sorted, last_t),
        p=jnp.where(keep, p[order], jnp.int8(1)),
        valid=keep,
        t0_words=jnp.zeros((2,), jnp.int32),
        height=int(h),
        width=int(w),
    )
    state = state.replace(n_overflow=state.n_overflow + (n_valid - n_keep))
    return stream, n_valid - n_keep + n_cap, state


_dvs_jit = jax.jit(_dvs_core, static_argnums=4)


def _prepare(frames, ts_us, cfg, key, state):
    cfg = _check_cfg(cfg, DVSConfig, "cfg")
    frames = _check_frames(frames)
    t_n, h, w = frames.shape[:3]
    ts = _check_times(ts_us, t_n)
    if state is None:
        if key is None:
            raise ValueError("key is required when state is None (it draws the sensor's thresholds and noise)")
        key = _check_key(key)
        if t_n < 2:
            raise ValueError(f"need at least 2 frames to emulate events without a state, got {t_n}")
    else:
        if key is not None:
            raise ValueError(
                "pass either key (new sensor) or state (continue a sensor; its noise key is state.key), not both"
            )
        _check_state(state, h, w, ts[0])
    return jnp.asarray(frames), ts, cfg, key, state


def dvs(frames, ts_us, cfg: Optional[DVSConfig] = None, key=None, state: Optional[DVSState] = None):
    """Emulate DVS events from a video.

    Args:
      frames: (T, H, W, 3 or 1) float in [0, 1] (RGB or luma).
      ts_us: (T,) int µs, strictly increasing, >= 0.
      cfg: :class:`DVSConfig` (static).
      key: jax.random key of a new sensor; required iff ``state`` is None.
        The first frame then primes the sensor (no events) and the T - 1
        intervals between frames are emulated.
      state: a :class:`DVSState` to continue from; all T frames are new and the
        first interval is ``(state.t_frame, ts_us[0]]``.
    Returns:
      ``(events, n_dropped, new_state)``: an :class:`EventStream` of capacity
      ``cfg.capacity``, time sorted, times in the base of ``ts_us``
      (``t0_us = 0``); () int32 count of events lost to the capacity and the
      per-pixel cap; the state after the last frame (``n_overflow``: the
      capacity's share, ``n_capped``: the cap's).  Called on the host (not
      inside ``jit`` / ``vmap``), events dropped for capacity also raise a
      ``RuntimeWarning`` with their count.
    """
    frames, ts, cfg, key, state = _prepare(frames, ts_us, cfg, key, state)
    before = None if state is None else state.n_overflow
    events, n_dropped, new_state = _dvs_jit(frames, ts, key, state, cfg)
    if not _is_tracer(new_state.n_overflow):
        lost = int(new_state.n_overflow) - (0 if before is None else int(before))
        if lost > 0:
            warnings.warn(
                f"dvs: dropped {lost} of {int(events.num_valid()) + lost} events (the latest in time) beyond "
                f"capacity={cfg.capacity}; counted in n_dropped and state.n_overflow -- raise DVSConfig.capacity "
                "to keep them",
                RuntimeWarning,
                stacklevel=2,
            )
    return events, n_dropped, new_state


# ------------------------------------------------------------- fused PREI
def _activity_slot(t_ends, t, v, pcfg: PREIConfig):
    """One event slot's activity: (T_h, H, W, 3) exp(-age/τ_ins), exp(-age/τ_sal) and 1 for the slot's
    events inside each end time's window, 0 elsewhere; t (H, W) int32 µs, v (H, W) bool."""
    age_i = t_ends[:, None, None] - t[None]  # (T_h, H, W)
    age = age_i.astype(jnp.float32)
    keep = v[None] & (age_i >= 0) & (age < jnp.float32(pcfg.window_us))
    age = jnp.where(keep, age, 0.0)
    a_ins = jnp.where(keep, jnp.exp(-age / pcfg.tau_ins_us), 0.0)
    a_sal = jnp.where(keep, jnp.exp(-age / pcfg.tau_sal_us), 0.0)
    return jnp.stack([a_ins, a_sal, keep.astype(jnp.float32)], axis=-1)


def _prei_core(frames, ts, t_ends, key, state, cfg, pcfg):
    state, frames, ts = _start(frames, ts, key, state, cfg)
    h, w = frames.shape[1:3]
    acc0 = jnp.zeros((t_ends.shape[0], h, w, 3), jnp.float32)
    fold = lambda acc, t, v: acc + _activity_slot(t_ends, t, v, pcfg)
    state, acc, _, _ = _scan(state, frames, ts, cfg, None, acc0, fold=fold)
    maps = jax.vmap(lambda a: prei_from_activity(a[..., 0], a[..., 1], a[..., 2], pcfg))(acc)
    return maps, state


_prei_jit = jax.jit(_prei_core, static_argnums=(5, 6))


def dvs_prei_history(frames, ts_us, t_ends, cfg: Optional[DVSConfig] = None,
                     prei_cfg: Optional[PREIConfig] = None, key=None, state: Optional[DVSState] = None):
    """PREI of the emulated events at several end times, without an event list.

    Same emulation (and noise, for the same key/state) as :func:`dvs`, but the
    per-pixel PREI sums are accumulated from the crossing times interval by
    interval, so nothing is dropped for capacity (the per-pixel cap still
    applies; see ``DVSState.n_capped``).  Equals
    ``vmap(partial(prei, local=True), (None, 0))(dvs(...)[0], t_ends)`` when ``dvs`` drops nothing.

    Only the events of *this call* count: when continuing from a ``state``,
    pass frames covering at least ``prei_cfg.window_us`` before each end time
    (one 50 ms control step at 20 Hz covers the paper's 40 ms window), or the
    window's earlier events are missing.  Cost per frame interval:
    ``O(T_h * H * W * K)``.

    Args:
      frames, ts_us, cfg, key, state: as :func:`dvs`.
      t_ends: (T_h,) int µs end times in the base of ``ts_us``; windows
        ``(t_end - window, t_end]``; events after an end time are ignored.
      prei_cfg: :class:`PREIConfig` (static).
    Returns:
      ``(maps, new_state)``: (T_h, H, W, 3) float32 PREI and the state after
      the last frame.
    """
    frames, ts, cfg, key, state = _prepare(frames, ts_us, cfg, key, state)
    prei_cfg = _check_cfg(prei_cfg, PREIConfig, "prei_cfg")
    t_ends = _check_t_end(t_ends, "t_ends", rank=1)
    return _prei_jit(frames, ts, t_ends, key, state, cfg, prei_cfg)


def dvs_prei(frames, ts_us, t_end_us=None, cfg: Optional[DVSConfig] = None,
             prei_cfg: Optional[PREIConfig] = None, key=None, state: Optional[DVSState] = None):
    """PREI (H, W, 3) float32 of the emulated events at ``t_end_us`` (default:
    the last frame time), and the new state; see :func:`dvs_prei_history`."""
    if t_end_us is None:
        t_end = jnp.asarray(ts_us)[-1:] if _is_tracer(ts_us) else np.asarray(ts_us).reshape(-1)[-1:]
    else:
        t_end = _check_t_end(t_end_us, "t_end_us", rank=0)[None]
    maps, new_state = dvs_prei_history(frames, ts_us, t_end, cfg, prei_cfg, key, state)
    return maps[0], new_state
