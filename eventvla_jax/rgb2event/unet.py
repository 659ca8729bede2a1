"""U-Net-style predictors f_prei and f_ts of the RGB-to-event simulator (App. C, Eq. 16).

``f(I_{t-H+1..t}) -> E_t``: a causal history of ``history`` RGB frames (oldest first, the
last one is the current frame) goes in, one event map comes out, through a sigmoid, in
[0, 1].  The input features are the frames and (``use_diffs``) the ``history - 1``
differences of consecutive frames, stacked on the channel axis.  Encoder: ``levels``
stages of two (3x3 conv -> GroupNorm -> SiLU) blocks with ``features * 2**i`` channels,
2x2 average pooling between stages; decoder: nearest-neighbour 2x upsampling, skip
concatenation and the same conv blocks; a 1x1 conv head.  GroupNorm normalises each
sample on its own (no batch statistics), so one sample's output never depends on another
sample of the batch, and there is no train / eval mode.

:class:`RGB2EventSim` holds the two independent networks of the paper, ``prei`` (3
channels: instantaneous, salient, persistent) and ``ts`` (2 channels: OFF, ON).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..events.source import LEARNED_PREI, LEARNED_TS, SOURCE_CHANNELS

__all__ = ["UNetConfig", "UNet", "RGB2EventSim", "PREI_CHANNELS", "TS_CHANNELS"]

PREI_CHANNELS = SOURCE_CHANNELS[LEARNED_PREI]
TS_CHANNELS = SOURCE_CHANNELS[LEARNED_TS]


@dataclasses.dataclass(frozen=True)
class UNetConfig:
    """U-Net hyper-parameters (hashable).

    history: input RGB frames H_in (paper: a short causal history; default 4).
    features: channels of the first stage (doubled at each further stage).
    levels: number of resolution stages (image sides must be divisible by 2**(levels-1)).
    groups: GroupNorm groups (clipped to the channel count).
    use_diffs: also feed the consecutive-frame differences.
    out_bias: initial bias of the output logits (targets are sparse: sigmoid(-2) = 0.12).
    """

    history: int = 4
    features: int = 32
    levels: int = 4
    groups: int = 8
    use_diffs: bool = True
    out_bias: float = -2.0

    def __post_init__(self):
        for name, lo in (("history", 1), ("features", 1), ("levels", 1), ("groups", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"UNetConfig.{name} must be an int >= {lo}, got {v!r}")
        if not isinstance(self.use_diffs, bool):
            raise ValueError(f"UNetConfig.use_diffs must be a bool, got {self.use_diffs!r}")
        if not isinstance(self.out_bias, (int, float)) or isinstance(self.out_bias, bool):
            raise ValueError(f"UNetConfig.out_bias must be a number, got {self.out_bias!r}")

    @property
    def in_channels(self) -> int:
        return 3 * self.history + (3 * (self.history - 1) if self.use_diffs else 0)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "UNetConfig":
        return cls(**d)


def he_normal_host(key, shape, dtype=jnp.float32):
    """He-normal kernel (std ``sqrt(2 / fan_in)``, ``fan_in`` = product of all but the last
    axis) drawn with NumPy from the key's data: deterministic in ``key`` and free of per-shape
    XLA compilations (which dominate a small U-Net's construction time on CPU).  Under a
    trace (``key`` a tracer) it falls back to ``jax.nn.initializers.he_normal``."""
    if isinstance(key, jax.core.Tracer):
        return jax.nn.initializers.he_normal()(key, shape, dtype)
    data = np.asarray(jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key)
    rng = np.random.default_rng(data.astype(np.uint64).reshape(-1).tolist())
    fan_in = int(np.prod(shape[:-1]))
    return jnp.asarray(rng.standard_normal(shape) * np.sqrt(2.0 / max(fan_in, 1)), dtype)


def _groups(c: int, g: int) -> int:
    g = min(g, c)
    while c % g:
        g -= 1
    return g


class _Block(nnx.Module):
    """Two (3x3 conv -> GroupNorm -> SiLU) layers: (B, H, W, c_in) -> (B, H, W, c_out)."""

    def __init__(self, c_in: int, c_out: int, groups: int, rngs: nnx.Rngs):
        self.conv1 = nnx.Conv(c_in, c_out, (3, 3), padding="SAME", kernel_init=he_normal_host, rngs=rngs)
        self.norm1 = nnx.GroupNorm(c_out, num_groups=_groups(c_out, groups), rngs=rngs)
        self.conv2 = nnx.Conv(c_out, c_out, (3, 3), padding="SAME", kernel_init=he_normal_host, rngs=rngs)
        self.norm2 = nnx.GroupNorm(c_out, num_groups=_groups(c_out, groups), rngs=rngs)

    def __call__(self, x):
        x = nnx.silu(self.norm1(self.conv1(x)))
        return nnx.silu(self.norm2(self.conv2(x)))


def _pool(x):
    b, h, w, c = x.shape
    return x.reshape(b, h // 2, 2, w // 2, 2, c).mean(axis=(2, 4))


def _up(x):
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


class UNet(nnx.Module):
    """``(B, history, H, W, 3)`` float32 frames in [0, 1] -> ``(B, H, W, out_channels)`` in [0, 1]."""

    def __init__(self, cfg: UNetConfig, out_channels: int, *, rngs: nnx.Rngs):
        if not isinstance(cfg, UNetConfig):
            raise ValueError(f"cfg must be a UNetConfig, got {type(cfg).__name__}")
        if isinstance(out_channels, bool) or not isinstance(out_channels, int) or out_channels < 1:
            raise ValueError(f"out_channels must be a positive int, got {out_channels!r}")
        self.cfg = cfg
        self.out_channels = out_channels
        chans = [cfg.features * 2 ** i for i in range(cfg.levels)]
        enc, c_prev = [], cfg.in_channels
        for c in chans:
            enc.append(_Block(c_prev, c, cfg.groups, rngs))
            c_prev = c
        self.enc = nnx.List(enc)
        dec = []
        for i in range(cfg.levels - 2, -1, -1):
            dec.append(_Block(c_prev + chans[i], chans[i], cfg.groups, rngs))
            c_prev = chans[i]
        self.dec = nnx.List(dec)
        self.head = nnx.Conv(c_prev, out_channels, (1, 1), padding="SAME", kernel_init=he_normal_host,
                             bias_init=nnx.initializers.constant(float(cfg.out_bias)), rngs=rngs)

    def features_of(self, frames):
        """Input features (B, H, W, in_channels) of a (B, history, H, W, 3) history."""
        b, t, h, w, c = frames.shape
        x = jnp.moveaxis(frames, 1, 3).reshape(b, h, w, t * c)
        if self.cfg.use_diffs and t > 1:
            d = frames[:, 1:] - frames[:, :-1]
            x = jnp.concatenate([x, jnp.moveaxis(d, 1, 3).reshape(b, h, w, (t - 1) * c)], axis=-1)
        return x

    def __call__(self, frames):
        cfg = self.cfg
        shape = tuple(frames.shape)
        if len(shape) != 5 or shape[1] != cfg.history or shape[-1] != 3:
            raise ValueError(f"frames must have shape (B, {cfg.history}, H, W, 3), got {shape}")
        div = 2 ** (cfg.levels - 1)
        if shape[2] % div or shape[3] % div:
            raise ValueError(f"image sides must be divisible by 2**(levels-1) = {div}, got {shape[2]}x{shape[3]}")
        x = self.features_of(frames.astype(jnp.float32))
        skips = []
        for i, blk in enumerate(self.enc):
            x = blk(x)
            if i < cfg.levels - 1:
                skips.append(x)
                x = _pool(x)
        for blk in self.dec:
            x = blk(jnp.concatenate([_up(x), skips.pop()], axis=-1))
        return jax.nn.sigmoid(self.head(x))


class RGB2EventSim(nnx.Module):
    """The two predictors of Eq. 16: ``sim(frames) -> {"prei": (B, H, W, 3), "ts": (B, H, W, 2)}``.

    ``sim.prei`` is f_prei and ``sim.ts`` is f_ts (independent parameters).
    """

    def __init__(self, cfg: UNetConfig, *, rngs: nnx.Rngs):
        self.cfg = cfg
        self.prei = UNet(cfg, PREI_CHANNELS, rngs=rngs)
        self.ts = UNet(cfg, TS_CHANNELS, rngs=rngs)

    def __call__(self, frames):
        return {"prei": self.prei(frames), "ts": self.ts(frames)}

