"""LIBERO-Cross low-light degradation levels (paper App. B, Table 5).

Model
-----
Images are ``(..., H, W, 3)`` float32 linear intensities in [0, 1]. A level
degrades them in four steps (all pure ``jnp``, jit- and vmap-able):

1. **Linear motion blur** with a point-spread function that is a uniform line
   segment of length ``L = blur_px`` pixels, centred on the pixel, at an angle
   ``theta`` drawn uniformly in [0, pi) from the key (ONE angle per call,
   shared by every image of the batch; vmap over keys for per-image angles).
   Tap ``(dx, dy)`` of the kernel weighs the fraction of the segment's length
   that lies inside that pixel's unit square ``[dx-1/2, dx+1/2] x
   [dy-1/2, dy+1/2]`` (exact line-in-cell rasterisation; ``dx`` along W,
   ``dy`` along H, ``theta`` measured from +W towards +H). The kernel has a
   fixed support of ``KERNEL_TAPS x KERNEL_TAPS`` = 7 x 7 taps, so
   ``L`` is clipped to [0, ``MAX_BLUR_PX`` = 7]; a traced float ``L`` works.
   Consequences: ``L <= 1`` is exactly the identity (the segment never leaves
   the centre pixel, so the paper's "1 px" LL-Mild blur leaves images
   unchanged); along an axis ``L = 2`` gives taps ``[1/4, 1/2, 1/4]`` and
   ``L = 3`` gives ``[1/3, 1/3, 1/3]``. The kernel sums to 1 (mean-preserving)
   and is point-symmetric. Borders use edge replication.
2. **Luminance attenuation**: ``I' = max(e * I**gamma, black_floor)``. The
   black floor is the darkest value the sensor outputs (a black level): every
   attenuated intensity below it is raised to it, before noise.
3. **Signal-dependent Gaussian noise**: ``I'' = I' + sigma(I') * n`` with
   ``n ~ N(0, 1)`` i.i.d. per pixel and channel, and
   ``sigma(I) = sigma_read + sigma_shot * sqrt(I)``.
4. **Clip** to [0, 1].

Non-finite input pixels (possible only under ``jit``, where the host check is
skipped) are replaced by 0 before step 1, so the output is always finite.

Severity summary (paper's formulas, ignoring the black floor and clipping):
``r18 = e * 0.18**(gamma - 1)``, ``dEV = -log2(r18)``, ``g = 10 log10(r18)``
dB, ``I18 = e * 0.18**gamma``, ``SNR18 = 20 log10(I18 / sigma(I18))`` dB,
``B_patch = L / 16`` (ViT patch size 16). Clean gives 0 EV, 0 dB, SNR = inf.

Parameters were chosen to reproduce Table 5:

=========  =======================  =========  ======
Level      Exposure / gain @18%     SNR @18%   Blur
=========  =======================  =========  ======
LL-Mild    2.32 EV / -6.9 dB        15.5 dB    1 px
LL-Dark    3.24 EV / -9.7 dB        -0.2 dB    2 px
LL-Severe  4.78 EV / -14.4 dB       -11.9 dB   3 px
=========  =======================  =========  ======

Note on the gain column: by the paper's own formulas ``g = -10 log10(2) dEV``
= -3.0103 dEV, so 2.32 EV is -6.98..-7.00 dB and 3.24 EV is -9.74..-9.77 dB;
the printed -6.9 / -9.7 are consistent with the EV column only if the gain is
truncated toward zero to 0.1 dB (not rounded). ``summary`` returns the
unrounded values; ``summary_table`` rounds EV, SNR and blur/patch and
truncates the gain, which reproduces every printed digit of Table 5.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "LowLight",
    "LEVELS",
    "LEVEL_NAMES",
    "EXTRA_LEVELS",
    "EXTRA_LEVEL_NAMES",
    "ALL_LEVEL_NAMES",
    "LEVEL_DISPLAY",
    "KERNEL_TAPS",
    "MAX_BLUR_PX",
    "PATCH_SIZE",
    "get_level",
    "stack_levels",
    "summary",
    "summary_table",
    "blur_kernel",
    "motion_blur",
    "apply",
    "apply_levels",
]

KERNEL_TAPS = 7  # fixed blur support: 7 x 7 taps, offsets -3..3 px
MAX_BLUR_PX = float(KERNEL_TAPS)  # longest segment that fits the support (along an axis)
PATCH_SIZE = 16  # ViT patch size used for blur_patch = L / 16
GRAY18 = 0.18

_HALF = KERNEL_TAPS // 2
_BIG = 1.0e6  # stands in for +-inf in the slab intersection (avoids inf - inf)
_EPS_DIR = 1.0e-6  # |cos| or |sin| below this: segment treated as parallel to that axis


@flax.struct.dataclass
class LowLight:
    """One low-light level; every field is a float scalar (or, stacked, shape (L,)).

    exposure:    e, linear multiplier (1 = unchanged).
    gamma:       exponent applied to [0, 1] intensities before e (1 = unchanged).
    black_floor: darkest output intensity after attenuation, in [0, 1].
    sigma_read:  signal-independent noise std, intensity units.
    sigma_shot:  noise std per sqrt(intensity), so sigma(I) = read + shot*sqrt(I).
    blur_px:     motion-blur segment length L in pixels, in [0, 7]; L <= 1 = no blur.
    """

    exposure: jax.Array | float = 1.0
    gamma: jax.Array | float = 1.0
    black_floor: jax.Array | float = 0.0
    sigma_read: jax.Array | float = 0.0
    sigma_shot: jax.Array | float = 0.0
    blur_px: jax.Array | float = 0.0


# Derivation (gammas 1.2 / 1.4 / 1.6 chosen; noise rises as light falls):
#   target dEV -> r18 = 2**-dEV -> e = r18 / 0.18**(gamma-1) -> I18 = 0.18 * r18;
#   target SNR -> sigma18 = I18 / 10**(SNR/20); choose sigma_shot (0.02 / 0.06 /
#   0.12) and solve sigma_read = sigma18 - sigma_shot*sqrt(I18). Targets are
#   inside the printed bins (Mild dEV = log2 5 = 2.3219, SNR 15.52; Dark 3.2425,
#   -0.22; Severe 4.784, -11.92), then rounded to the values below, which give
#     Mild:   e=0.2818,  dEV 2.32204, g -6.9900 dB, I18 0.035997, SNR  15.512 dB
#     Dark:   e=0.2098,  dEV 3.24249, g -9.7609 dB, I18 0.019019, SNR  -0.219 dB
#     Severe: e=0.10156, dEV 4.78395, g -14.4011 dB, I18 0.006534, SNR -11.919 dB
#   (Severe's dEV bin [4.7835, 4.785) is narrow: it must round to 4.78 while
#   its gain still truncates to -14.4, hence five digits of e.)
#   black_floor = 1/255 (one 8-bit code) stays below every I18, so the floor does
#   not touch the 18 % gray summary.
_BLACK_FLOOR = 1.0 / 255.0

LEVELS: dict[str, LowLight] = {
    "clean": LowLight(),
    "ll_mild": LowLight(
        exposure=0.2818, gamma=1.2, black_floor=_BLACK_FLOOR,
        sigma_read=0.00224, sigma_shot=0.02, blur_px=1.0,
    ),
    "ll_dark": LowLight(
        exposure=0.2098, gamma=1.4, black_floor=_BLACK_FLOOR,
        sigma_read=0.01123, sigma_shot=0.06, blur_px=2.0,
    ),
    "ll_severe": LowLight(
        exposure=0.10156, gamma=1.6, black_floor=_BLACK_FLOOR,
        sigma_read=0.01607, sigma_shot=0.12, blur_px=3.0,
    ),
}
LEVEL_NAMES: tuple[str, ...] = tuple(LEVELS)

# Beyond LIBERO-Cross (this project's stress levels, not in the paper's Table 5; docs/env.md): where the paper's
# hardest level still leaves an RGB policy trained with low-light augmentation something to see, these ask whether
# the event pathway earns its place when the RGB carries less.  The same sensor model (gamma, noise, black floor)
# as LL-Severe, so only the named factor changes:
#   ll_severe_blur  LL-Severe with the longest motion blur the kernel holds (7 px instead of 3): "LL-Severe plus
#                   motion blur", a slower shutter in the same light.
#   ll_extreme      two stops below LL-Severe (exposure / 4: 6.78 EV, SNR at 18 % gray -22.1 dB; 18 % gray now lies
#                   under the 1/255 black floor, so every mid-tone reads as the floor plus noise), blur 3 px.
# The event camera still sees the clean scene at these levels (as at the paper's, Sec. 4.1), unless the env's
# dark event model is on (EnvConfig.low_light_events).
EXTRA_LEVELS: dict[str, LowLight] = {
    "ll_severe_blur": LEVELS["ll_severe"].replace(blur_px=MAX_BLUR_PX),
    "ll_extreme": LEVELS["ll_severe"].replace(exposure=LEVELS["ll_severe"].exposure / 4.0),
}
EXTRA_LEVEL_NAMES: tuple[str, ...] = tuple(EXTRA_LEVELS)
_ALL_LEVELS: dict[str, LowLight] = {**LEVELS, **EXTRA_LEVELS}
ALL_LEVEL_NAMES: tuple[str, ...] = tuple(_ALL_LEVELS)  # every name get_level knows: the paper's, then the stress levels
LEVEL_DISPLAY: dict[str, str] = {"clean": "Clean", "ll_mild": "LL-Mild", "ll_dark": "LL-Dark", "ll_severe": "LL-Severe",
                                 "ll_severe_blur": "LL-Severe + blur 7 px", "ll_extreme": "LL-Extreme"}
_FIELDS = ("exposure", "gamma", "black_floor", "sigma_read", "sigma_shot", "blur_px")


# ----------------------------------------------------------------------------- host helpers


def _is_tracer(x) -> bool:
    tracer_cls = getattr(jax.core, "Tracer", None)
    if tracer_cls is not None:
        return isinstance(x, tracer_cls)
    try:  # fallback if jax.core.Tracer ever disappears
        np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return True
    return False


def get_level(name: str) -> LowLight:
    """The named level (one of ``LEVEL_NAMES``, the paper's, or ``EXTRA_LEVEL_NAMES``, this project's stress
    levels); ValueError listing the valid names if unknown."""
    if not isinstance(name, str) or name not in _ALL_LEVELS:
        raise ValueError(
            f"unknown low-light level {name!r}; valid names: {', '.join(LEVEL_NAMES)} "
            f"(beyond the paper's levels: {', '.join(EXTRA_LEVEL_NAMES)})"
        )
    return _ALL_LEVELS[name]


def _as_level(level: str | LowLight) -> LowLight:
    if isinstance(level, str):
        return get_level(level)
    if isinstance(level, LowLight):
        return level
    raise ValueError(
        f"level must be a LowLight or one of {', '.join(LEVEL_NAMES)}; got {type(level).__name__}"
    )


def _check_level(level: LowLight, *, stacked_ok: bool = False) -> None:
    """Host-side range checks on concrete fields (skipped for traced fields)."""
    for f in _FIELDS:
        v = getattr(level, f)
        if _is_tracer(v):
            continue
        a = np.asarray(v, dtype=np.float64)
        if a.ndim != 0 and not stacked_ok:
            raise ValueError(
                f"LowLight.{f} must be a scalar for a single level, got shape {a.shape}; "
                "for stacked levels use apply_levels or jax.vmap(apply, in_axes=(None, 0, None))"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"LowLight.{f} must be finite, got {a}")
        lo, hi, what = {
            "exposure": (0.0, np.inf, "> 0"),
            "gamma": (0.0, np.inf, "> 0"),
            "black_floor": (0.0, 1.0, "in [0, 1]"),
            "sigma_read": (0.0, np.inf, ">= 0"),
            "sigma_shot": (0.0, np.inf, ">= 0"),
            "blur_px": (0.0, MAX_BLUR_PX, f"in [0, {MAX_BLUR_PX:g}] (kernel support {KERNEL_TAPS} taps)"),
        }[f]
        strict = f in ("exposure", "gamma")
        bad = (a <= lo) if strict else (a < lo)
        if np.any(bad) or np.any(a > hi):
            raise ValueError(f"LowLight.{f} must be {what}, got {a}")


def _check_images(images) -> None:
    """Shape / dtype always; value range only for concrete arrays."""
    shape = getattr(images, "shape", None)
    dtype = getattr(images, "dtype", None)
    if shape is None or dtype is None:
        raise ValueError(
            f"images must be an array of shape (..., H, W, 3), got {type(images).__name__}"
        )
    if len(shape) < 3 or shape[-1] != 3:
        raise ValueError(f"images must have shape (..., H, W, 3), got shape {tuple(shape)}")
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"images must be floating point in [0, 1], got dtype {dtype}")
    if _is_tracer(images):
        return
    a = np.asarray(images)
    if a.size and not (np.all(a >= 0.0) and np.all(a <= 1.0)):  # NaN fails both
        raise ValueError(
            "images must have values in [0, 1] (no NaN); got min "
            f"{np.nanmin(a) if not np.all(np.isnan(a)) else np.nan}, max "
            f"{np.nanmax(a) if not np.all(np.isnan(a)) else np.nan}, "
            f"{int(np.isnan(a).sum())} NaN"
        )


def _to_f32(level: LowLight) -> LowLight:
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), level)


def stack_levels(names: Sequence[str | LowLight] = LEVEL_NAMES) -> LowLight:
    """Stack levels (names or LowLight) into one LowLight with float32 fields of shape (L,)."""
    if isinstance(names, (str, LowLight)) or len(names) == 0:
        raise ValueError(
            f"stack_levels expects a non-empty sequence of level names / LowLight; got {names!r}"
        )
    levels = [_as_level(n) for n in names]
    for lv in levels:
        _check_level(lv)
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]), *levels)


# ----------------------------------------------------------------------------- summary


def summary(level: str | LowLight) -> dict[str, float]:
    """Table-5 severity numbers (unrounded Python floats) of one level.

    Keys: ev_reduction (EV), gain_db (dB), snr_db (dB; inf without noise),
    blur_px (px), blur_patch (fraction of a 16-px patch). Black floor and
    clipping are ignored, as in the paper.
    """
    lv = _as_level(level)
    _check_level(lv)
    e, g, sr, ss, blur = (float(getattr(lv, f)) for f in
                          ("exposure", "gamma", "sigma_read", "sigma_shot", "blur_px"))
    r18 = e * GRAY18 ** (g - 1.0)
    i18 = e * GRAY18**g
    sig = sr + ss * math.sqrt(i18)
    snr = math.inf if sig == 0.0 else 20.0 * math.log10(i18 / sig)
    return {
        "ev_reduction": -math.log2(r18) + 0.0,  # + 0.0 turns -0.0 into 0.0
        "gain_db": 10.0 * math.log10(r18) + 0.0,
        "snr_db": snr,
        "blur_px": blur,
        "blur_patch": blur / PATCH_SIZE,
    }


def _trunc(x: float, nd: int) -> float:
    """Truncate toward zero to nd decimals (tolerant of binary representation error)."""
    s = 10.0**nd
    return math.trunc(x * s + math.copysign(1e-9, x)) / s + 0.0


def summary_table(names: Sequence[str] | None = None) -> str:
    """Markdown table in the layout of Table 5 (default: all LEVELS).

    EV is rounded to 0.01, SNR to 0.1 dB and blur/patch to 0.01; the gain is
    truncated toward zero to 0.1 dB (see the module docstring for why).
    """
    names = LEVEL_NAMES if names is None else tuple(names)
    rows = [
        "| Level | Exposure reduction / gain @18% gray | SNR @18% gray | Motion blur | Blur / patch |",
        "|---|---|---|---|---|",
    ]
    for n in names:
        s = summary(n)
        snr = "inf dB" if math.isinf(s["snr_db"]) else f"{s['snr_db']:.1f} dB"
        rows.append(
            f"| {LEVEL_DISPLAY.get(n, n)} | {s['ev_reduction']:.2f} EV / {_trunc(s['gain_db'], 1):.1f} dB "
            f"| {snr} | {s['blur_px']:g} px | {s['blur_patch']:.2f} |"
        )
    return "\n".join(rows) + "\n"


# ----------------------------------------------------------------------------- jnp core


def blur_kernel(length_px, angle_rad) -> jax.Array:
    """Motion-blur kernel ``(7, 7)`` float32, indexed ``[dy + 3, dx + 3]``, sums to 1.

    length_px: segment length L in px (traced float ok), clipped to [0, 7];
    angle_rad: direction from +x (columns) towards +y (rows). Weight of tap
    (dx, dy) = length of the segment {t (cos, sin): |t| <= L/2} inside the unit
    square centred on (dx, dy), divided by L. L = 0 gives the identity kernel.
    """
    length = jnp.clip(jnp.asarray(length_px, jnp.float32), 0.0, MAX_BLUR_PX)
    angle = jnp.asarray(angle_rad, jnp.float32)
    h = 0.5 * length
    off = jnp.arange(-_HALF, _HALF + 1, dtype=jnp.float32)

    def slab(d, comp):
        # parameter interval of t where t * comp lies in [d - 1/2, d + 1/2], per offset d
        par = jnp.abs(comp) < _EPS_DIR
        c = jnp.where(par, 1.0, comp)
        t1, t2 = (d - 0.5) / c, (d + 0.5) / c
        inside = jnp.abs(d) < 0.5  # parallel: coordinate stays ~0, only the d = 0 cell
        lo = jnp.where(par, jnp.where(inside, -_BIG, _BIG), jnp.minimum(t1, t2))
        hi = jnp.where(par, jnp.where(inside, _BIG, -_BIG), jnp.maximum(t1, t2))
        return lo, hi

    lo_x, hi_x = slab(off, jnp.cos(angle))  # (7,) over dx
    lo_y, hi_y = slab(off, jnp.sin(angle))  # (7,) over dy
    lo = jnp.maximum(jnp.maximum(lo_y[:, None], lo_x[None, :]), -h)
    hi = jnp.minimum(jnp.minimum(hi_y[:, None], hi_x[None, :]), h)
    seg = jnp.maximum(hi - lo, 0.0)  # (7, 7) length inside each cell
    total = jnp.sum(seg)
    delta = jnp.zeros((KERNEL_TAPS, KERNEL_TAPS), jnp.float32).at[_HALF, _HALF].set(1.0)
    return jnp.where(total > 1e-6, seg / jnp.where(total > 1e-6, total, 1.0), delta)


def motion_blur(images: jax.Array, length_px, angle_rad) -> jax.Array:
    """Blur ``(..., H, W, C)`` float images with ``blur_kernel``; edge-replicated borders.

    The kernel is point-symmetric, so correlation equals convolution. Plain
    float32 multiply-adds over the 49 taps (no TF32), hence exact for L <= 1.
    """
    k = blur_kernel(length_px, angle_rad)
    nd = images.ndim
    pad = [(0, 0)] * (nd - 3) + [(_HALF, _HALF), (_HALF, _HALF), (0, 0)]
    p = jnp.pad(images, pad, mode="edge")
    hgt, wid = images.shape[-3], images.shape[-2]
    out = jnp.zeros_like(images)
    for i in range(KERNEL_TAPS):  # static 7 x 7 unroll over kernel taps (not over data)
        for j in range(KERNEL_TAPS):
            out = out + k[i, j] * p[..., i : i + hgt, j : j + wid, :]
    return out


def _apply_core(images: jax.Array, level: LowLight, key: jax.Array) -> jax.Array:
    k_angle, k_noise = jax.random.split(key)
    angle = jax.random.uniform(k_angle, (), jnp.float32, 0.0, jnp.pi)
    images = jnp.where(jnp.isfinite(images), images, 0.0)  # NaN / inf -> 0: the blur would spread them
    x = motion_blur(images, level.blur_px, angle)
    x = jnp.maximum(x, 0.0)
    powed = jnp.where(level.gamma == 1.0, x, jnp.power(x, level.gamma))  # exact for gamma 1
    lum = jnp.maximum(level.exposure * powed, level.black_floor)
    sigma = level.sigma_read + level.sigma_shot * jnp.sqrt(lum)
    noisy = lum + sigma * jax.random.normal(k_noise, images.shape, jnp.float32)
    return jnp.clip(noisy, 0.0, 1.0)


_apply_jit = jax.jit(_apply_core)
_apply_levels_jit = jax.jit(jax.vmap(_apply_core, in_axes=(None, 0, None)))


def apply(images, level: str | LowLight, key: jax.Array) -> jax.Array:
    """Degrade ``images`` ``(..., H, W, 3)`` float in [0, 1] -> same shape float32 in [0, 1].

    level: a level name (:func:`get_level`) or a (single, unstacked) LowLight; key: a
    ``jax.random`` key (one blur angle for the whole call, i.i.d. noise per
    element). Deterministic given the key. Works under jit / vmap: validation
    of values is skipped for traced inputs (shape / dtype are still checked);
    there the output is still defined: a non-finite input pixel (NaN, inf) is
    taken as 0 (black) before the blur, so it cannot spread to its 7 x 7
    neighbours, and the result is finite and in [0, 1] (finite inputs are
    unaffected).
    Sweep stacked levels with ``jax.vmap(apply, in_axes=(None, 0, None))`` or
    ``apply_levels``.
    """
    lv = _as_level(level)
    _check_images(images)
    _check_level(lv)
    return _apply_jit(jnp.asarray(images, jnp.float32), _to_f32(lv), key)


def apply_levels(
    images, key: jax.Array, names: Sequence[str | LowLight] = LEVEL_NAMES
) -> jax.Array:
    """All ``names`` at once: ``(..., H, W, 3)`` -> ``(len(names), ..., H, W, 3)`` float32.

    Every level uses the same key (same blur angle and the same unit-normal
    noise draws, scaled per level: common random numbers across levels).
    """
    _check_images(images)
    stacked = stack_levels(names)
    return _apply_levels_jit(jnp.asarray(images, jnp.float32), stacked, key)
