"""Dense event representations: PREI (App. A.1) and the usual baselines.

Every function takes an :class:`EventStream`, an end time ``t_end_us`` and an
optional config, and returns a ``(H, W, C)`` float32 map.  The time base is
explicit: ``t_end_us`` is **absolute** µs (the file's / sensor's clock, as
``stream.t0_us + stream.t``) by default, converted exactly on the host; with
``local=True`` it is int32 µs in the stream's local base (µs since
``t0_us``), the form ``jit`` / ``vmap`` need (an absolute time inside them is
an error, never taken as local).  With ``local=True`` all are pure ``jnp``,
jit-able, and ``jax.vmap``-able over a batch of streams and/or of end times::

    f = functools.partial(prei, local=True)
    jax.vmap(f, in_axes=(0, None))(streams, t_end)      # batch of streams
    jax.vmap(f, in_axes=(None, 0))(stream, t_ends)      # PREI history

Windows are half-open, ``(t_end - window_us, t_end]``: an event exactly at
``t_end`` counts, one exactly ``window_us`` before it does not, so
consecutive windows never count an event twice.  Events after ``t_end`` are
ignored (they are the future).  Padding (``valid=False``) never counts.
Tonic's frames are ``[a, a + W)`` instead: with integer µs, its frame from
``a`` is our window ending at ``a + W - 1`` (docs/event_files.md lists every
difference from Tonic and the matched settings the tests use).

Channel order of the polarity-split maps follows Tonic's polarity index:
channel 0 = OFF (p = -1), channel 1 = ON (p = +1).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .stream import EventStream

__all__ = [
    "PREIConfig",
    "TimeSurfaceConfig",
    "CountConfig",
    "VoxelGridConfig",
    "prei",
    "prei_from_activity",
    "time_surface",
    "event_count",
    "voxel_grid",
    "gaussian_kernel1d",
    "smooth_reflect",
    "nonzero_percentile",
]


# ------------------------------------------------------------------- configs
@dataclasses.dataclass(frozen=True)
class PREIConfig:
    """PREI constants (App. A.1).  Times in microseconds.

    window_us: event window H (paper: 40 ms).
    tau_ins_us, tau_sal_us: decay constants of the instantaneous and salient
      activity maps (paper: 3 ms and 10 ms).
    kappa_ins: scale of the instantaneous channel.  **Not given in the paper**;
      default 1.0, i.e. ``ins = tanh(A_ins)``.
    eta, eps: local-background scale and stabiliser of the salient channel
      (paper: 0.5 and 1e-5).
    sigma, ksize: the normalised Gaussian smoothing kernel G (paper: 5x5;
      sigma not given, default 1.0 px), applied "same"-size with reflect-101
      borders (NumPy ``np.pad(mode="reflect")``).
    percentile: kappa_per = max(1, this percentile of the non-zero per-pixel
      counts in the window, linear interpolation) (paper: 98).
    """

    window_us: float = 40_000.0
    tau_ins_us: float = 3_000.0
    tau_sal_us: float = 10_000.0
    kappa_ins: float = 1.0
    eta: float = 0.5
    eps: float = 1e-5
    sigma: float = 1.0
    ksize: int = 5
    percentile: float = 98.0

    def __post_init__(self):
        for name in ("window_us", "tau_ins_us", "tau_sal_us", "kappa_ins", "eta", "eps", "sigma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"PREIConfig.{name} must be a positive finite number, got {v}")
        if int(self.ksize) != self.ksize or self.ksize < 1 or self.ksize % 2 == 0:
            raise ValueError(f"PREIConfig.ksize must be a positive odd integer, got {self.ksize}")
        if not 0.0 < self.percentile <= 100.0:
            raise ValueError(f"PREIConfig.percentile must be in (0, 100], got {self.percentile}")


@dataclasses.dataclass(frozen=True)
class TimeSurfaceConfig:
    """Exponential time surface (HOTS / Tonic ``ToTimesurface`` global surface).

    tau_us: decay constant.  window_us: only events in ``(t_end - window_us,
    t_end]`` count; ``None`` (default, as Tonic) uses every event up to t_end.
    """

    tau_us: float = 30_000.0
    window_us: Optional[float] = None

    def __post_init__(self):
        if not (np.isfinite(self.tau_us) and self.tau_us > 0):
            raise ValueError(f"TimeSurfaceConfig.tau_us must be positive, got {self.tau_us}")
        if self.window_us is not None and not (np.isfinite(self.window_us) and self.window_us > 0):
            raise ValueError(f"TimeSurfaceConfig.window_us must be positive or None, got {self.window_us}")


@dataclasses.dataclass(frozen=True)
class CountConfig:
    """Per-polarity event histogram over ``(t_end - window_us, t_end]``."""

    window_us: float = 40_000.0

    def __post_init__(self):
        if not (np.isfinite(self.window_us) and self.window_us > 0):
            raise ValueError(f"CountConfig.window_us must be positive, got {self.window_us}")


@dataclasses.dataclass(frozen=True)
class VoxelGridConfig:
    """Voxel grid (Zhu et al. 2019): ``bins`` temporal bins over the window.

    Each event adds its polarity to the two nearest bins with weights
    ``max(0, 1 - |b - t*|)``, ``t* = (bins - 1) * (t - t_start) / window_us``,
    ``t_start = t_end - window_us``.  Unlike Zhu et al., who normalise by the
    first and last timestamp of the event set, time is normalised by the
    window so that the grid does not depend on which events happen to be in it.
    Tonic's ``ToVoxelGrid(n_time_bins=N)`` maps the first..last event to
    ``[0, N]`` and drops what falls on ``N``: its grid is our first N bins of
    ``bins = N + 1`` over the recording's span (docs/event_files.md).
    """

    bins: int = 5
    window_us: float = 40_000.0

    def __post_init__(self):
        if int(self.bins) != self.bins or self.bins < 2:
            raise ValueError(f"VoxelGridConfig.bins must be an integer >= 2, got {self.bins}")
        if not (np.isfinite(self.window_us) and self.window_us > 0):
            raise ValueError(f"VoxelGridConfig.window_us must be positive, got {self.window_us}")


# ------------------------------------------------------------------- helpers
def _check_inputs(stream, t_end_us, cfg, cfg_type, local: bool):
    """``(t_end, cfg)``: the end time as int32 µs in the stream's local base, and the config.

    ``local=False``: ``t_end_us`` is absolute µs, converted exactly on the host (``stream.local_time``;
    needs a concrete unbatched stream and time, so not inside ``jit`` / ``vmap``).  ``local=True``:
    ``t_end_us`` is already local (int32; may be traced)."""
    if not isinstance(stream, EventStream):
        raise ValueError(f"expected an EventStream, got {type(stream).__name__}")
    if cfg is None:
        cfg = cfg_type()
    elif not isinstance(cfg, cfg_type):
        raise ValueError(f"expected a {cfg_type.__name__}, got {type(cfg).__name__}")
    traced = isinstance(t_end_us, jax.core.Tracer) or isinstance(stream.t0_words, jax.core.Tracer)
    if not local and (traced or np.ndim(stream.t0_words) != 1):
        raise ValueError(
            "t_end_us is absolute µs by default and is converted on the host with the stream's origin; inside "
            "jit / vmap (or for a batched stream) pass the stream's local time with local=True "
            "(stream.local_time(t_abs) converts on the host)"
        )
    if not isinstance(t_end_us, jax.core.Tracer):
        t = np.asarray(t_end_us)
        if not np.issubdtype(t.dtype, np.number) or np.issubdtype(t.dtype, np.complexfloating):
            raise ValueError(f"t_end_us must be numeric µs, got dtype {t.dtype}")
        if t.ndim != 0:
            raise ValueError(
                f"t_end_us must be a scalar (use jax.vmap for a batch of end times), got shape {t.shape}"
            )
        if not np.isfinite(t) or t != np.round(t):
            raise ValueError(f"t_end_us must be a finite integral number of µs, got {t}")
        if not local:
            t0 = stream.t0_us
            rel = int(t) - t0
            if not -(2**31) <= rel <= 2**31 - 1:
                raise ValueError(
                    f"t_end_us={int(t)} µs (absolute) is outside int32 µs of this stream's time base "
                    f"(t0_us={t0}): pass an absolute time within ~35.8 min of t0_us, or a local time with "
                    "local=True"
                )
            return jnp.int32(rel), cfg
        if not -(2**31) <= t <= 2**31 - 1:
            raise ValueError(f"t_end_us={t} is outside int32 µs: with local=True pass time relative to "
                             "stream.t0_us")
    return jnp.asarray(t_end_us).astype(jnp.int32), cfg


def _age_us(stream: EventStream, t_end) -> jax.Array:
    """(N,) float32 age ``t_end - t_i`` in µs (negative for future events)."""
    return (t_end - stream.t).astype(jnp.float32)


def _in_window(stream: EventStream, t_end, window_us) -> jax.Array:
    """(N,) bool: valid and ``t_end - window < t_i <= t_end``."""
    dt = t_end - stream.t  # int32, exact
    keep = stream.valid & (dt >= 0)
    if window_us is not None:
        keep = keep & (dt.astype(jnp.float32) < jnp.float32(window_us))
    return keep


def _pixel(stream: EventStream) -> jax.Array:
    return stream.y * stream.width + stream.x


def _scatter_add(stream: EventStream, weights, channel=None, channels=1) -> jax.Array:
    """Sum ``weights`` (N,) per pixel (and channel) -> (H, W, channels) float32."""
    h, w = stream.height, stream.width
    idx = _pixel(stream)
    if channel is not None:
        idx = idx * channels + channel
    out = jnp.zeros((h * w * channels,), jnp.float32).at[idx].add(weights.astype(jnp.float32))
    return out.reshape(h, w, channels)


def gaussian_kernel1d(sigma: float, ksize: int) -> np.ndarray:
    """Normalised 1-D Gaussian taps, (ksize,) float64; the 2-D kernel is the outer product."""
    r = np.arange(ksize, dtype=np.float64) - (ksize - 1) / 2.0
    g = np.exp(-0.5 * (r / sigma) ** 2)
    return g / g.sum()


def smooth_reflect(img: jax.Array, sigma: float, ksize: int) -> jax.Array:
    """Separable Gaussian blur of (H, W) with reflect-101 borders, "same" size.

    For maps smaller than ``ksize // 2 + 1`` pixels along an axis the reflect
    padding is undefined; such maps are padded by edge replication instead.
    """
    g = gaussian_kernel1d(sigma, ksize).astype(np.float32)
    r = ksize // 2
    h, w = img.shape[-2:]
    if r == 0:
        return img
    mode_h = "reflect" if h > r else "edge"
    mode_w = "reflect" if w > r else "edge"
    x = jnp.pad(img, ((r, r), (0, 0)), mode=mode_h)
    x = sum(g[k] * x[k : k + h, :] for k in range(ksize))
    x = jnp.pad(x, ((0, 0), (r, r)), mode=mode_w)
    return sum(g[k] * x[:, k : k + w] for k in range(ksize))


def nonzero_percentile(values: jax.Array, q: float) -> jax.Array:
    """q-th percentile (NumPy "linear" method) of the non-zero entries of a
    non-negative array; 0 when every entry is zero.  Shape () float32.

    Only the top ``ceil((1 - q/100) (n - 1)) + 2`` values can hold the answer,
    so a ``lax.top_k`` replaces a full sort (30x faster on the CPU at 640x480).
    """
    v = values.reshape(-1).astype(jnp.float32)
    n = v.shape[0]
    k = min(n, int(math.ceil((1.0 - q / 100.0) * (n - 1))) + 2)
    top = jax.lax.top_k(v, k)[0]  # descending
    nnz = jnp.sum(v > 0)
    last = jnp.maximum(nnz - 1, 0)
    pos = (q / 100.0) * last.astype(jnp.float32)
    lo = jnp.floor(pos).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, last)
    frac = pos - lo.astype(jnp.float32)
    # ascending rank r among the non-zeros is descending rank nnz - 1 - r
    v_lo = top[jnp.clip(last - lo, 0, k - 1)]
    v_hi = top[jnp.clip(last - hi, 0, k - 1)]
    return jnp.where(nnz > 0, v_lo + frac * (v_hi - v_lo), 0.0)


# ---------------------------------------------------------------------- PREI
def prei_from_activity(a_ins, a_sal, counts, cfg: PREIConfig) -> jax.Array:
    """PREI channels from the per-pixel sums of App. A.1.

    Args:
      a_ins: (H, W) Σ exp(-age / tau_ins) over the window's events.
      a_sal: (H, W) Σ exp(-age / tau_sal).
      counts: (H, W) number of events in the window.
    Returns:
      (H, W, 3) float32 in [0, 1]: [instantaneous, salient, persistent].
    """
    ins = jnp.tanh(a_ins / cfg.kappa_ins)
    background = smooth_reflect(a_sal, cfg.sigma, cfg.ksize)
    sal = jnp.tanh(a_sal / (cfg.eta * background + cfg.eps))
    kappa_per = jnp.maximum(1.0, nonzero_percentile(counts, cfg.percentile))
    per = jnp.tanh(counts / kappa_per)
    return jnp.stack([ins, sal, per], axis=-1).astype(jnp.float32)


def _prei(stream, t_end, cfg):
    keep = _in_window(stream, t_end, cfg.window_us)
    age = _age_us(stream, t_end)
    age = jnp.where(keep, age, 0.0)
    w_ins = jnp.where(keep, jnp.exp(-age / cfg.tau_ins_us), 0.0)
    w_sal = jnp.where(keep, jnp.exp(-age / cfg.tau_sal_us), 0.0)
    w = jnp.stack([w_ins, w_sal, keep.astype(jnp.float32)], axis=-1)  # (N, 3)
    h, wd = stream.height, stream.width
    sums = jnp.zeros((h * wd, 3), jnp.float32).at[_pixel(stream)].add(w).reshape(h, wd, 3)
    return prei_from_activity(sums[..., 0], sums[..., 1], sums[..., 2], cfg)


def prei(stream: EventStream, t_end_us, cfg: Optional[PREIConfig] = None, *,
        local: bool = False) -> jax.Array:
    """PREI map of the events in ``(t_end_us - cfg.window_us, t_end_us]``.

    ``E = [tanh(A_ins / kappa_ins), tanh(A_sal / (eta * G*A_sal + eps)),
    tanh(C / kappa_per)]`` with ``A_tau(u) = Σ exp(-(t_end - t_i) / tau)``
    (polarity-agnostic) and ``C(u)`` the window's event count (App. A.1).

    Args:
      stream: an :class:`EventStream` (unbatched; ``vmap`` for batches).
      t_end_us: scalar int µs, absolute (default) or, with ``local=True``,
        in the stream's local time base (module doc).
      cfg: :class:`PREIConfig` (default: the paper's constants).
      local: ``t_end_us`` is local time (required inside ``jit`` / ``vmap``).
    Returns:
      (H, W, 3) float32 in [0, 1].
    """
    t_end, cfg = _check_inputs(stream, t_end_us, cfg, PREIConfig, local)
    return _prei(stream, t_end, cfg)


# ----------------------------------------------------------------- baselines
def time_surface(stream: EventStream, t_end_us, cfg: Optional[TimeSurfaceConfig] = None, *,
        local: bool = False) -> jax.Array:
    """Per-polarity exponential time surface ``exp(-(t_end - t_last(u, p)) / tau)``.

    ``t_last`` is the latest event at pixel u with polarity p up to ``t_end``
    (within ``cfg.window_us`` if set); pixels without such an event are 0.
    Returns (H, W, 2) float32 in [0, 1], channel 0 = OFF, 1 = ON.
    """
    t_end, cfg = _check_inputs(stream, t_end_us, cfg, TimeSurfaceConfig, local)
    keep = _in_window(stream, t_end, cfg.window_us)
    h, w = stream.height, stream.width
    chan = (stream.p > 0).astype(jnp.int32)
    idx = _pixel(stream) * 2 + chan
    # latest event = smallest age; ages of dropped events are +inf
    age = jnp.where(keep, _age_us(stream, t_end), jnp.inf)
    min_age = jnp.full((h * w * 2,), jnp.inf, jnp.float32).at[idx].min(age)
    surf = jnp.where(jnp.isfinite(min_age), jnp.exp(-min_age / cfg.tau_us), 0.0)
    return surf.reshape(h, w, 2)


def event_count(stream: EventStream, t_end_us, cfg: Optional[CountConfig] = None, *,
        local: bool = False) -> jax.Array:
    """Per-polarity event histogram of the window: (H, W, 2) float32 counts
    (channel 0 = OFF, 1 = ON)."""
    t_end, cfg = _check_inputs(stream, t_end_us, cfg, CountConfig, local)
    keep = _in_window(stream, t_end, cfg.window_us)
    chan = (stream.p > 0).astype(jnp.int32)
    return _scatter_add(stream, keep.astype(jnp.float32), chan, 2)


def voxel_grid(stream: EventStream, t_end_us, cfg: Optional[VoxelGridConfig] = None, *,
        local: bool = False) -> jax.Array:
    """Voxel grid with bilinear interpolation in time: (H, W, bins) float32,
    signed (polarity-weighted).  See :class:`VoxelGridConfig` for the binning."""
    t_end, cfg = _check_inputs(stream, t_end_us, cfg, VoxelGridConfig, local)
    keep = _in_window(stream, t_end, cfg.window_us)
    bins = int(cfg.bins)
    # t* = (bins-1) * (t - t_start) / window, t_start = t_end - window
    tstar = (bins - 1) * (1.0 - _age_us(stream, t_end) / jnp.float32(cfg.window_us))
    pol = jnp.where(keep, stream.p.astype(jnp.float32), 0.0)
    b0 = jnp.floor(tstar)
    frac = tstar - b0
    b0 = b0.astype(jnp.int32)
    out = jnp.zeros((stream.height * stream.width * bins,), jnp.float32)
    pix = _pixel(stream) * bins
    for off, wgt in ((0, 1.0 - frac), (1, frac)):
        b = b0 + off
        ok = (b >= 0) & (b < bins)
        out = out.at[pix + jnp.clip(b, 0, bins - 1)].add(jnp.where(ok, pol * wgt, 0.0))
    return out.reshape(stream.height, stream.width, bins)
