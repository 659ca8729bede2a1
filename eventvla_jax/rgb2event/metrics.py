"""Representation-level metrics of the RGB-to-event simulator (App. C, Eq. 18-22, Table 7).

Every metric takes a prediction and a target of shape ``(..., H, W, C)`` (float, maps in
[0, 1], so the peak value is ``L = 1``) and returns one value per image, shape ``(...)``
float32; average over the leading axes for a table entry (:func:`evaluate`).

* ``mae``   ``mean |p - t|`` over (H, W, C).
* ``rmse``  ``sqrt(mean (p - t)^2)``.
* ``psnr``  ``10 log10(L^2 / max(MSE, 1e-10))`` dB (the floor caps a perfect prediction at 100 dB).
* ``ssim``  single-scale SSIM (Wang et al. 2004): Gaussian window 11, sigma 1.5, "valid"
  filtering, ``K1 = 0.01``, ``K2 = 0.03``, mean of the SSIM map, per channel, then averaged
  over channels.
* ``ms_ssim`` multi-scale SSIM (Wang, Simoncelli & Bovik 2003): M = 5 scales with the
  weights (0.0448, 0.2856, 0.3001, 0.2363, 0.1333); ``prod_{j<M} mean(cs_j)^{w_j} *
  mean(l_M cs_M)^{w_M}`` per channel (the convention of the authors' MATLAB code), means
  clipped at 0 before the fractional powers, then averaged over channels.  Between scales
  the images are 2x2 average-pooled (an odd trailing row / column is dropped).  **Small
  images**: the coarsest scale must still hold an 11x11 window, so an image whose smaller
  side is ``s`` uses ``M = min(5, floor(log2(s / 11)) + 1)`` scales (e.g. 3 at 64x64, 2 at
  32x32, 5 from 176 px) with the first M weights renormalised to sum to 1; see
  :func:`ms_ssim_scales`.  Images smaller than 11 px are rejected.
* ``edge_l1`` ``mean(|Sx p - Sx t| + |Sy p - Sy t|)`` with the (unnormalised) 3x3 Sobel
  operator ``Sx = [1 0 -1; 2 0 -2; 1 0 -1]`` (columns = x), ``Sy = Sx^T``, applied per
  channel on the interior pixels ("valid", no border convention), averaged over the
  interior pixels and channels.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "MS_SSIM_WEIGHTS",
    "WINDOW",
    "SIGMA",
    "METRIC_NAMES",
    "mae",
    "rmse",
    "psnr",
    "ssim",
    "ms_ssim",
    "ms_ssim_scales",
    "ms_ssim_terms",
    "sobel",
    "edge_l1",
    "evaluate",
]

MS_SSIM_WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)
"""Per-scale exponents of MS-SSIM (Wang et al. 2003), finest scale first."""
WINDOW = 11
SIGMA = 1.5
K1, K2 = 0.01, 0.03
PSNR_MSE_FLOOR = 1e-10
METRIC_NAMES = ("MAE", "RMSE", "PSNR", "MS-SSIM", "Edge-L1")


def _check_pair(pred, target, name="pred/target", min_side=1):
    for n, x in (("pred", pred), ("target", target)):
        shape = getattr(x, "shape", None)
        if shape is None or len(shape) < 3:
            raise ValueError(f"{n} must have shape (..., H, W, C), got {None if shape is None else tuple(shape)}")
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise ValueError(f"{n} must be floating point, got dtype {x.dtype}")
    if tuple(pred.shape) != tuple(target.shape):
        raise ValueError(f"pred and target must have the same shape, got {tuple(pred.shape)} and {tuple(target.shape)}")
    h, w = pred.shape[-3:-1]
    if min(h, w) < min_side:
        raise ValueError(f"{name}: images must be at least {min_side}x{min_side} pixels, got {h}x{w}")
    return jnp.asarray(pred, jnp.float32), jnp.asarray(target, jnp.float32)


# ------------------------------------------------------------ pixel metrics
def mae(pred, target) -> jax.Array:
    """Mean absolute error per image: (..., H, W, C) -> (...) float32."""
    p, t = _check_pair(pred, target)
    return jnp.mean(jnp.abs(p - t), axis=(-3, -2, -1))


def _mse(p, t):
    return jnp.mean(jnp.square(p - t), axis=(-3, -2, -1))


def rmse(pred, target) -> jax.Array:
    """Root mean squared error per image: (..., H, W, C) -> (...) float32."""
    p, t = _check_pair(pred, target)
    return jnp.sqrt(_mse(p, t))


def psnr(pred, target, peak: float = 1.0) -> jax.Array:
    """PSNR in dB per image, ``10 log10(peak^2 / max(MSE, 1e-10))``: (..., H, W, C) -> (...)."""
    if not (isinstance(peak, (int, float)) and math.isfinite(peak) and peak > 0):
        raise ValueError(f"peak must be a positive number, got {peak!r}")
    p, t = _check_pair(pred, target)
    return 10.0 * jnp.log10(jnp.float32(peak) ** 2 / jnp.maximum(_mse(p, t), PSNR_MSE_FLOOR))


# ------------------------------------------------------------------- SSIM
def _gauss_taps(window: int, sigma: float) -> np.ndarray:
    r = np.arange(window, dtype=np.float64) - (window - 1) / 2.0
    g = np.exp(-0.5 * (r / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def _filter_valid(x, taps):
    """Separable "valid" correlation of (N, H, W) with ``taps`` along H and W (float32,
    ``Precision.HIGHEST`` so that GPUs do not drop to TF32)."""
    k = jnp.asarray(taps, jnp.float32)
    hi = jax.lax.Precision.HIGHEST
    y = jax.lax.conv_general_dilated(x[:, None], k.reshape(1, 1, -1, 1), (1, 1), "VALID", precision=hi)
    y = jax.lax.conv_general_dilated(y, k.reshape(1, 1, 1, -1), (1, 1), "VALID", precision=hi)
    return y[:, 0]


def _ssim_terms(x, y, peak, taps):
    """(N, H, W) pairs -> per-image means of the SSIM map and of the cs map, (N,) each."""
    c1 = (K1 * peak) ** 2
    c2 = (K2 * peak) ** 2
    mx, my = _filter_valid(x, taps), _filter_valid(y, taps)
    # (co)variances of the image minus its global mean: shift-invariant, and far less float32
    # cancellation in E[x^2] - E[x]^2 (exactly 0 for a constant image)
    xc = x - jnp.mean(x, axis=(-2, -1), keepdims=True)
    yc = y - jnp.mean(y, axis=(-2, -1), keepdims=True)
    mxc, myc = _filter_valid(xc, taps), _filter_valid(yc, taps)
    sxx = _filter_valid(xc * xc, taps) - mxc * mxc
    syy = _filter_valid(yc * yc, taps) - myc * myc
    sxy = _filter_valid(xc * yc, taps) - mxc * myc
    cs = (2.0 * sxy + c2) / (sxx + syy + c2)
    lum = (2.0 * mx * my + c1) / (mx * mx + my * my + c1)
    return jnp.mean(lum * cs, axis=(-2, -1)), jnp.mean(cs, axis=(-2, -1))


def _to_planes(p, t):
    """(..., H, W, C) -> (N, H, W) planes (one per image and channel) and the lead shape."""
    lead = p.shape[:-3]
    h, w, c = p.shape[-3:]
    perm = lambda a: jnp.moveaxis(a.reshape((-1, h, w, c)), -1, 1).reshape(-1, h, w)
    return perm(p), perm(t), lead, c


def ssim(pred, target, peak: float = 1.0) -> jax.Array:
    """Single-scale SSIM per image (mean over the map and the channels): (..., H, W, C) -> (...).

    Images must be at least 11x11 (the Gaussian window)."""
    p, t = _check_pair(pred, target, "ssim", min_side=WINDOW)
    return _ssim_jit(p, t, float(peak))


def _ssim_core(p, t, peak):
    x, y, lead, c = _to_planes(p, t)
    s, _ = _ssim_terms(x, y, peak, _gauss_taps(WINDOW, SIGMA))
    return jnp.mean(s.reshape(lead + (c,)), axis=-1)


_ssim_jit = jax.jit(_ssim_core, static_argnums=2)


def ms_ssim_scales(height: int, width: int, max_scales: int = 5) -> int:
    """Number of MS-SSIM scales used for ``height x width`` images (see the module doc)."""
    s = min(int(height), int(width))
    if s < WINDOW:
        raise ValueError(f"MS-SSIM needs images of at least {WINDOW}x{WINDOW} pixels, got {height}x{width}")
    if not (isinstance(max_scales, int) and 1 <= max_scales <= len(MS_SSIM_WEIGHTS)):
        raise ValueError(f"max_scales must be an int in [1, {len(MS_SSIM_WEIGHTS)}], got {max_scales!r}")
    m = 1
    while m < max_scales and (s >> m) >= WINDOW:
        m += 1
    return m


def _pool2(x):
    n, h, w = x.shape
    h2, w2 = h // 2, w // 2
    return x[:, :2 * h2, :2 * w2].reshape(n, h2, 2, w2, 2).mean(axis=(2, 4))


def ms_ssim(pred, target, peak: float = 1.0, max_scales: int = 5) -> jax.Array:
    """MS-SSIM per image: (..., H, W, C) -> (...) float32 (module doc: scales, weights, small images)."""
    p, t = _check_pair(pred, target, "ms_ssim", min_side=WINDOW)
    m = ms_ssim_scales(p.shape[-3], p.shape[-2], max_scales)
    return _ms_ssim_jit(p, t, float(peak), m)


def _ms_ssim_core(p, t, peak, m):
    wts = np.asarray(MS_SSIM_WEIGHTS[:m], np.float64)
    wts = wts / wts.sum()
    x, y, lead, c = _to_planes(p, t)
    taps = _gauss_taps(WINDOW, SIGMA)
    val = jnp.ones(x.shape[:1], jnp.float32)
    for j in range(m):
        s, cs = _ssim_terms(x, y, peak, taps)
        term = s if j == m - 1 else cs
        val = val * jnp.maximum(term, 0.0) ** jnp.float32(wts[j])
        if j < m - 1:
            x, y = _pool2(x), _pool2(y)
    return jnp.mean(val.reshape(lead + (c,)), axis=-1)


_ms_ssim_jit = jax.jit(_ms_ssim_core, static_argnums=(2, 3))


def ms_ssim_terms(pred, target, peak: float = 1.0, scales: int = 5) -> jax.Array:
    """Per-scale terms of MS-SSIM before the exponents, for inspection: (..., C, scales) with
    ``mean(cs_j)`` for ``j < scales`` and ``mean(l cs)`` at the last scale (no clipping)."""
    p, t = _check_pair(pred, target, "ms_ssim_terms", min_side=WINDOW << (scales - 1))
    return _terms_jit(p, t, float(peak), int(scales))


def _terms_core(p, t, peak, m):
    x, y, lead, c = _to_planes(p, t)
    taps = _gauss_taps(WINDOW, SIGMA)
    out = []
    for j in range(m):
        s, cs = _ssim_terms(x, y, peak, taps)
        out.append(s if j == m - 1 else cs)
        x, y = _pool2(x), _pool2(y)
    return jnp.stack(out, -1).reshape(lead + (c, m))


_terms_jit = jax.jit(_terms_core, static_argnums=(2, 3))


# ---------------------------------------------------------------- Edge-L1
def sobel(img) -> tuple[jax.Array, jax.Array]:
    """Sobel derivatives of (..., H, W, C) on the interior: ``(gx, gy)``, each (..., H-2, W-2, C).

    ``gx = [1 0 -1; 2 0 -2; 1 0 -1]`` correlated along x (unnormalised, so a unit step gives
    |gx| = 4), ``gy`` the same along y."""
    x = jnp.asarray(img, jnp.float32)
    if x.ndim < 3 or min(x.shape[-3:-1]) < 3:
        raise ValueError(f"sobel needs (..., H, W, C) with H, W >= 3, got {tuple(x.shape)}")
    h, w = x.shape[-3:-1]
    row = lambda i: x[..., i:i + h - 2, :, :]
    sm_y = row(0) + 2.0 * row(1) + row(2)  # smooth along y
    gx = sm_y[..., :, 0:w - 2, :] - sm_y[..., :, 2:w, :]
    col = lambda j: x[..., :, j:j + w - 2, :]
    sm_x = col(0) + 2.0 * col(1) + col(2)  # smooth along x
    gy = sm_x[..., 0:h - 2, :, :] - sm_x[..., 2:h, :, :]
    return gx, gy


def edge_l1(pred, target) -> jax.Array:
    """Edge-L1 per image: ``mean(|Sx p - Sx t| + |Sy p - Sy t|)`` over the interior pixels and
    channels, (..., H, W, C) -> (...) float32 (H, W >= 3)."""
    p, t = _check_pair(pred, target, "edge_l1", min_side=3)
    gxp, gyp = sobel(p)
    gxt, gyt = sobel(t)
    return jnp.mean(jnp.abs(gxp - gxt) + jnp.abs(gyp - gyt), axis=(-3, -2, -1))


# --------------------------------------------------------------- summary
@jax.jit
def _all_metrics(p, t):
    return {"MAE": mae(p, t), "RMSE": rmse(p, t), "PSNR": psnr(p, t), "MS-SSIM": ms_ssim(p, t),
            "Edge-L1": edge_l1(p, t)}


def evaluate(pred, target) -> dict[str, jax.Array]:
    """All five metrics per image: dict name -> (...) float32 (names: :data:`METRIC_NAMES`)."""
    p, t = _check_pair(pred, target, "evaluate", min_side=WINDOW)
    out = _all_metrics(p, t)
    return {k: out[k] for k in METRIC_NAMES}
