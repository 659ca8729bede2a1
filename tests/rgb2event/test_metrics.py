"""Metrics of the simulator (MAE, RMSE, PSNR, SSIM, MS-SSIM, Edge-L1) against slow float64
NumPy references written here independently (explicit loops over windows / pixels)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from eventvla_jax.rgb2event import metrics as M

WEIGHTS = [0.0448, 0.2856, 0.3001, 0.2363, 0.1333]


# ------------------------------------------------------------- references
def ref_gauss2d(size=11, sigma=1.5):
    r = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2 * sigma**2))
    return g / g.sum()


def ref_ssim_maps(x, y, peak=1.0):
    """(H, W) float64 -> (mean SSIM map, mean cs map), window by window."""
    g = ref_gauss2d()
    k = g.shape[0]
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2
    h, w = x.shape
    s_sum = cs_sum = 0.0
    n = 0
    for i in range(h - k + 1):
        for j in range(w - k + 1):
            px, py = x[i:i + k, j:j + k], y[i:i + k, j:j + k]
            mx, my = np.sum(g * px), np.sum(g * py)
            vx = np.sum(g * (px - mx) ** 2)
            vy = np.sum(g * (py - my) ** 2)
            cxy = np.sum(g * (px - mx) * (py - my))
            cs = (2 * cxy + c2) / (vx + vy + c2)
            lum = (2 * mx * my + c1) / (mx**2 + my**2 + c1)
            s_sum += lum * cs
            cs_sum += cs
            n += 1
    return s_sum / n, cs_sum / n


def ref_down(x):
    h, w = x.shape[0] // 2, x.shape[1] // 2
    out = np.zeros((h, w))
    for i in range(h):
        for j in range(w):
            out[i, j] = x[2 * i:2 * i + 2, 2 * j:2 * j + 2].mean()
    return out


def ref_ms_ssim_plane(x, y, scales):
    wts = np.array(WEIGHTS[:scales])
    wts = wts / wts.sum()
    val = 1.0
    for j in range(scales):
        s, cs = ref_ssim_maps(x, y)
        val *= max(s if j == scales - 1 else cs, 0.0) ** wts[j]
        x, y = ref_down(x), ref_down(y)
    return val


def ref_image_metric(fn, p, t):
    """Mean over channels of a per-plane reference."""
    return np.mean([fn(p[..., c].astype(np.float64), t[..., c].astype(np.float64)) for c in range(p.shape[-1])])


def ref_edge_l1(p, t):
    h, w, c = p.shape
    kx = np.array([[1, 0, -1], [2, 0, -2], [1, 0, -1]], np.float64)
    ky = kx.T
    tot, n = 0.0, 0
    for ch in range(c):
        for i in range(1, h - 1):
            for j in range(1, w - 1):
                a, b = p[i - 1:i + 2, j - 1:j + 2, ch], t[i - 1:i + 2, j - 1:j + 2, ch]
                tot += abs(np.sum(kx * a) - np.sum(kx * b)) + abs(np.sum(ky * a) - np.sum(ky * b))
                n += 1
    return tot / n


def _pair(shape, seed):
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, shape)
    # a correlated prediction: smooth-ish target + noise, clipped
    p = np.clip(0.7 * t + 0.3 * rng.uniform(0, 1, shape), 0, 1)
    return p.astype(np.float32), t.astype(np.float32)


# ------------------------------------------------------------------ tests
def test_pixel_metrics_vs_numpy():
    p, t = _pair((3, 16, 20, 2), 0)
    d = p.astype(np.float64) - t.astype(np.float64)
    mae = np.abs(d).mean(axis=(1, 2, 3))
    mse = (d**2).mean(axis=(1, 2, 3))
    np.testing.assert_allclose(M.mae(p, t), mae, rtol=1e-5)
    np.testing.assert_allclose(M.rmse(p, t), np.sqrt(mse), rtol=1e-5)
    np.testing.assert_allclose(M.psnr(p, t), 10 * np.log10(1.0 / mse), rtol=1e-5)
    # perfect prediction: capped, finite
    assert float(M.psnr(t, t)[0]) == pytest.approx(100.0)


def test_ssim_identical_constant_and_reference():
    p, t = _pair((24, 26, 2), 1)
    assert float(M.ssim(t, t)) == pytest.approx(1.0, abs=1e-6)
    # known value: constant images a, b have zero variance, so SSIM = (2ab + C1) / (a^2 + b^2 + C1)
    a, b = 0.2, 0.6
    c1 = 1e-4
    known = (2 * a * b + c1) / (a * a + b * b + c1)
    got = M.ssim(np.full((16, 16, 1), a, np.float32), np.full((16, 16, 1), b, np.float32))
    assert float(got) == pytest.approx(known, rel=1e-5)
    ref = ref_image_metric(lambda x, y: ref_ssim_maps(x, y)[0], p, t)
    assert float(M.ssim(p, t)) == pytest.approx(ref, rel=1e-4, abs=1e-5)
    assert 0.0 < ref < 0.99


@pytest.mark.parametrize("size,scales", [(32, 2), (48, 3)])
def test_ms_ssim_vs_numpy(size, scales):
    assert M.ms_ssim_scales(size, size) == scales
    p, t = _pair((size, size + 2, 2), size)
    ref = ref_image_metric(lambda x, y: ref_ms_ssim_plane(x, y, scales), p, t)
    assert float(M.ms_ssim(p, t)) == pytest.approx(ref, rel=1e-4, abs=1e-5)
    assert float(M.ms_ssim(t, t)) == pytest.approx(1.0, abs=1e-6)


def test_ms_ssim_five_scales_standard_weights():
    """At 176 px all 5 scales and the standard weights are used (checked on a pair whose
    per-scale terms are computed with the reference)."""
    assert M.ms_ssim_scales(176, 180) == 5 and M.ms_ssim_scales(175, 300) == 4
    assert M.MS_SSIM_WEIGHTS == tuple(WEIGHTS)
    rng = np.random.default_rng(3)
    # smooth images keep the 5-scale reference cheap enough: compare through scale terms
    base = rng.uniform(0, 1, (11, 11))
    t = np.kron(base, np.ones((16, 16)))  # 176x176, piecewise constant
    p = np.clip(t + 0.05 * rng.standard_normal(t.shape), 0, 1)
    terms = [float(v) for v in np.asarray(M.ms_ssim_terms(p[..., None].astype(np.float32),
                                                           t[..., None].astype(np.float32)))[0]]
    expect = math.prod(max(v, 0.0) ** w for v, w in zip(terms, WEIGHTS))
    got = float(M.ms_ssim(p[..., None].astype(np.float32), t[..., None].astype(np.float32)))
    assert got == pytest.approx(expect, rel=1e-5)
    # the coarsest 11x11 term against the slow reference
    xs, ys = p.astype(np.float64), t.astype(np.float64)
    for _ in range(4):
        xs, ys = ref_down(xs), ref_down(ys)
    assert terms[4] == pytest.approx(ref_ssim_maps(xs, ys)[0], rel=1e-4)


def test_edge_l1_vs_numpy_and_sobel_step():
    p, t = _pair((2, 12, 14, 3), 4)
    ref = np.array([ref_edge_l1(p[i].astype(np.float64), t[i].astype(np.float64)) for i in range(2)])
    np.testing.assert_allclose(M.edge_l1(p, t), ref, rtol=1e-5)
    step = np.zeros((5, 6, 1), np.float32)
    step[:, 3:] = 1.0
    gx, gy = M.sobel(step)
    assert gx.shape == (3, 4, 1)
    np.testing.assert_allclose(np.abs(np.asarray(gx))[:, 1:3, 0], 4.0)
    np.testing.assert_allclose(np.asarray(gy), 0.0)


def test_evaluate_keys_and_failure_paths():
    p, t = _pair((2, 32, 32, 3), 5)
    out = M.evaluate(p, t)
    assert tuple(out) == M.METRIC_NAMES and all(v.shape == (2,) for v in out.values())
    with pytest.raises(ValueError, match="same shape"):
        M.mae(p, t[..., :2])
    with pytest.raises(ValueError, match="floating"):
        M.rmse((p * 255).astype(np.uint8), t)
    with pytest.raises(ValueError, match="at least 11x11"):
        M.ms_ssim(p[:, :10, :10], t[:, :10, :10])
    with pytest.raises(ValueError, match=r"\(\.\.\., H, W, C\)"):
        M.psnr(p[0, 0], t[0, 0])
    with pytest.raises(ValueError, match="peak"):
        M.psnr(p, t, peak=0.0)
    with pytest.raises(ValueError, match="max_scales"):
        M.ms_ssim_scales(64, 64, max_scales=6)
