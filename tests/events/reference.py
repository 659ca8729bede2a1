"""Slow float64 NumPy references for the event representations (tests only).

Written independently of ``eventvla_jax.events.represent``: explicit Python
loops over events and pixels, float64 throughout.
"""
from __future__ import annotations

import numpy as np


def window_mask(t, t_end, window):
    t = np.asarray(t, np.float64)
    age = t_end - t
    m = age >= 0
    if window is not None:
        m &= age < window
    return m


def gaussian2d(sigma, ksize):
    r = np.arange(ksize) - (ksize - 1) / 2
    yy, xx = np.meshgrid(r, r, indexing="ij")
    g = np.exp(-(xx**2 + yy**2) / (2 * sigma**2))
    return g / g.sum()


def conv_same_reflect(img, kernel):
    r = kernel.shape[0] // 2
    pad = np.pad(img, r, mode="reflect")
    out = np.zeros_like(img, dtype=np.float64)
    h, w = img.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = np.sum(pad[i : i + 2 * r + 1, j : j + 2 * r + 1] * kernel)
    return out


def prei_ref(x, y, t, h, w, t_end, window=40000.0, tau_ins=3000.0, tau_sal=10000.0,
             kappa_ins=1.0, eta=0.5, eps=1e-5, sigma=1.0, ksize=5, percentile=98.0):
    a_ins = np.zeros((h, w))
    a_sal = np.zeros((h, w))
    c = np.zeros((h, w))
    for xi, yi, ti in zip(x, y, t):
        age = t_end - float(ti)
        if age < 0 or age >= window:
            continue
        a_ins[yi, xi] += np.exp(-age / tau_ins)
        a_sal[yi, xi] += np.exp(-age / tau_sal)
        c[yi, xi] += 1
    ins = np.tanh(a_ins / kappa_ins)
    b = conv_same_reflect(a_sal, gaussian2d(sigma, ksize))
    sal = np.tanh(a_sal / (eta * b + eps))
    nz = c[c > 0]
    kappa = max(1.0, float(np.percentile(nz, percentile))) if nz.size else 1.0
    per = np.tanh(c / kappa)
    return np.stack([ins, sal, per], -1)


def time_surface_ref(x, y, t, p, h, w, t_end, tau=30000.0, window=None):
    last = np.full((h, w, 2), -np.inf)
    for xi, yi, ti, pi in zip(x, y, t, p):
        age = t_end - float(ti)
        if age < 0 or (window is not None and age >= window):
            continue
        ch = 1 if pi > 0 else 0
        last[yi, xi, ch] = max(last[yi, xi, ch], float(ti))
    out = np.where(np.isfinite(last), np.exp(-(t_end - last) / tau), 0.0)
    return out


def count_ref(x, y, t, p, h, w, t_end, window=40000.0):
    out = np.zeros((h, w, 2))
    for xi, yi, ti, pi in zip(x, y, t, p):
        age = t_end - float(ti)
        if 0 <= age < window:
            out[yi, xi, 1 if pi > 0 else 0] += 1
    return out


def voxel_ref(x, y, t, p, h, w, t_end, bins=5, window=40000.0):
    out = np.zeros((h, w, bins))
    t_start = t_end - window
    for xi, yi, ti, pi in zip(x, y, t, p):
        age = t_end - float(ti)
        if not 0 <= age < window:
            continue
        ts = (bins - 1) * (float(ti) - t_start) / window
        for b in range(bins):
            out[yi, xi, b] += pi * max(0.0, 1.0 - abs(b - ts))
    return out
