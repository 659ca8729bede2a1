"""Tests for eventvla_jax.degrade (LIBERO-Cross low-light levels, paper Table 5)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from eventvla_jax import degrade
from eventvla_jax.degrade import LEVELS, LowLight

# Paper Table 5: (EV, gain dB, SNR dB, blur px)
TABLE5 = {
    "ll_mild": (2.32, -6.9, 15.5, 1.0),
    "ll_dark": (3.24, -9.7, -0.2, 2.0),
    "ll_severe": (4.78, -14.4, -11.9, 3.0),
}
ALL = ("clean", "ll_mild", "ll_dark", "ll_severe")

_blur = jax.jit(degrade.motion_blur)
_kernel = jax.jit(degrade.blur_kernel)


def _trunc(x, nd):
    s = 10**nd
    return math.trunc(round(x * s, 6)) / s


def _ref_params(name):
    lv = LEVELS[name]
    return {f: float(getattr(lv, f)) for f in
            ("exposure", "gamma", "black_floor", "sigma_read", "sigma_shot", "blur_px")}


def _ref_i18_sigma(name):
    p = _ref_params(name)
    i18 = p["exposure"] * 0.18 ** p["gamma"]
    return i18, p["sigma_read"] + p["sigma_shot"] * np.sqrt(i18)


# ---------------------------------------------------------------- float64 NumPy reference blur


def ref_kernel(length, angle, n=400_000):
    """Kernel by dense sampling of the segment: fraction of points falling in each pixel cell."""
    k = np.zeros((7, 7))
    if length <= 0:
        k[3, 3] = 1.0
        return k
    t = ((np.arange(n) + 0.5) / n - 0.5) * length
    x, y = t * np.cos(angle), t * np.sin(angle)
    ix, iy = np.floor(x + 0.5).astype(int) + 3, np.floor(y + 0.5).astype(int) + 3
    np.add.at(k, (iy, ix), 1.0)
    return k / n


def ref_blur(img, kernel):
    p = np.pad(img.astype(np.float64), ((3, 3), (3, 3), (0, 0)), mode="edge")
    h, w = img.shape[:2]
    out = np.zeros((h, w, img.shape[2]))
    for dy in range(-3, 4):
        for dx in range(-3, 4):
            # out[y, x] = sum_k k(d) img[y - d]; symmetric kernel, so the sign does not matter
            out += kernel[dy + 3, dx + 3] * p[3 - dy : 3 - dy + h, 3 - dx : 3 - dx + w]
    return out


# ---------------------------------------------------------------- summary


@pytest.mark.parametrize("name", list(TABLE5))
def test_summary_reproduces_table5(name):
    ev, gain, snr, blur = TABLE5[name]
    s = degrade.summary(name)
    assert set(s) == {"ev_reduction", "gain_db", "snr_db", "blur_px", "blur_patch"}
    assert round(s["ev_reduction"], 2) == ev
    assert round(s["snr_db"], 1) == snr
    assert s["blur_px"] == blur and s["blur_patch"] == pytest.approx(blur / 16)
    # gain: truncated to 0.1 dB equals the paper; within 0.1 dB of it either way
    assert _trunc(s["gain_db"], 1) == gain and abs(s["gain_db"] - gain) < 0.1
    # EV and SNR also agree under truncation (so one convention explains all columns)
    assert _trunc(s["ev_reduction"], 2) == ev and _trunc(s["snr_db"], 1) == snr
    # independent recomputation from the parameters (paper formulas)
    p = _ref_params(name)
    r18 = p["exposure"] * 0.18 ** (p["gamma"] - 1)
    i18, sig = _ref_i18_sigma(name)
    assert s["ev_reduction"] == pytest.approx(-np.log2(r18), rel=1e-12)
    assert s["gain_db"] == pytest.approx(10 * np.log10(r18), rel=1e-12)
    assert s["snr_db"] == pytest.approx(20 * np.log10(i18 / sig), rel=1e-12)
    assert p["gamma"] > 1 and p["black_floor"] < i18


def test_summary_clean_and_table():
    s = degrade.summary("clean")
    assert s["ev_reduction"] == 0.0 and s["gain_db"] == 0.0
    assert math.isinf(s["snr_db"]) and s["blur_px"] == 0.0 and s["blur_patch"] == 0.0
    tab = degrade.summary_table()
    lines = tab.strip().splitlines()
    assert len(lines) == 2 + 4 and lines[0].startswith("| Level |")
    assert "| LL-Mild | 2.32 EV / -6.9 dB | 15.5 dB | 1 px | 0.06 |" in tab
    assert "| LL-Dark | 3.24 EV / -9.7 dB | -0.2 dB | 2 px | 0.12 |" in tab
    assert "| LL-Severe | 4.78 EV / -14.4 dB | -11.9 dB | 3 px | 0.19 |" in tab
    assert "| Clean | 0.00 EV / 0.0 dB | inf dB | 0 px | 0.00 |" in tab
    assert degrade.summary_table(["ll_dark"]).count("\n") == 3


def test_extra_levels_are_severe_with_one_factor_changed():
    # this project's stress levels: known to get_level / stack_levels / summary, not among the paper's four
    assert set(degrade.EXTRA_LEVEL_NAMES) == {"ll_severe_blur", "ll_extreme"}
    assert not set(degrade.EXTRA_LEVEL_NAMES) & set(degrade.LEVEL_NAMES) and degrade.LEVEL_NAMES == ALL
    assert degrade.ALL_LEVEL_NAMES == ALL + ("ll_severe_blur", "ll_extreme")
    sev = _ref_params("ll_severe")
    blur = {f: float(getattr(degrade.get_level("ll_severe_blur"), f)) for f in sev}
    ext = {f: float(getattr(degrade.get_level("ll_extreme"), f)) for f in sev}
    assert blur == {**sev, "blur_px": 7.0}
    assert ext == pytest.approx({**sev, "exposure": sev["exposure"] / 4.0}, rel=1e-12)
    s_sev, s_ext = degrade.summary("ll_severe"), degrade.summary("ll_extreme")
    assert s_ext["ev_reduction"] == pytest.approx(s_sev["ev_reduction"] + 2.0, abs=1e-9)  # two stops darker
    i18 = ext["exposure"] * 0.18 ** ext["gamma"]
    sig = ext["sigma_read"] + ext["sigma_shot"] * math.sqrt(i18)
    assert s_ext["snr_db"] == pytest.approx(20 * math.log10(i18 / sig), abs=1e-9)
    assert round(s_ext["snr_db"], 1) == -22.1
    tab = degrade.summary_table(["ll_severe_blur", "ll_extreme"])
    assert "| LL-Severe + blur 7 px | 4.78 EV / -14.4 dB | -11.9 dB | 7 px | 0.44 |" in tab
    assert "| LL-Extreme | 6.78 EV / -20.4 dB | -22.1 dB | 3 px | 0.19 |" in tab
    assert degrade.stack_levels(["clean", "ll_extreme"]).exposure.shape == (2,)


def test_extreme_level_floors_mid_gray():
    # at LL-Extreme 18 % gray attenuates below the 1/255 black floor: the output is the floor plus clipped noise
    img = np.full((128, 128, 3), 0.18, np.float32)
    x = np.asarray(degrade.apply(img, "ll_extreme", jax.random.key(5))).astype(np.float64)
    p = {f: float(getattr(degrade.get_level("ll_extreme"), f)) for f in _ref_params("ll_severe")}
    assert p["exposure"] * 0.18 ** p["gamma"] < p["black_floor"]
    mu = p["black_floor"]
    s = p["sigma_read"] + p["sigma_shot"] * math.sqrt(mu)
    a = mu / s
    m1 = mu * stats.norm.cdf(a) + s * stats.norm.pdf(a)
    assert abs(x.mean() - m1) < 0.02 * m1
    assert abs((x == 0).mean() - stats.norm.cdf(-a)) < 0.01


# ---------------------------------------------------------------- noise / luminance statistics


@pytest.fixture(scope="module")
def gray_sweep():
    img = np.full((128, 128, 3), 0.18, np.float32)
    return np.asarray(degrade.apply_levels(img, jax.random.key(3))), img


def test_mild_mean_and_noise_match_model(gray_sweep):
    out, _ = gray_sweep
    mild = out[ALL.index("ll_mild")]
    i18, sig = _ref_i18_sigma("ll_mild")
    assert abs(mild.mean() - i18) < 0.02 * i18
    assert abs(mild.std() - sig) < 0.02 * sig


@pytest.mark.parametrize("name", ["ll_dark", "ll_severe"])
def test_dark_levels_match_clipped_gaussian(gray_sweep, name):
    # the noise is as large as the signal here: compare to the moments of max(N(mu, s^2), 0)
    out, _ = gray_sweep
    x = out[ALL.index(name)].astype(np.float64)
    mu, s = _ref_i18_sigma(name)
    a = mu / s
    m1 = mu * stats.norm.cdf(a) + s * stats.norm.pdf(a)
    m2 = (mu**2 + s**2) * stats.norm.cdf(a) + mu * s * stats.norm.pdf(a)
    assert abs(x.mean() - m1) < 0.02 * m1
    assert abs(x.std() - np.sqrt(m2 - m1**2)) < 0.02 * np.sqrt(m2 - m1**2)
    assert abs((x == 0).mean() - stats.norm.cdf(-a)) < 0.01  # mass clipped at 0


def test_black_floor_and_noiseless_luminance():
    quiet = LEVELS["ll_severe"].replace(sigma_read=0.0, sigma_shot=0.0)
    black = np.zeros((16, 16, 3), np.float32)
    out = np.asarray(degrade.apply(black, quiet, jax.random.key(0)))
    np.testing.assert_array_equal(out, np.float32(1 / 255))
    gray = np.full((16, 16, 3), 0.18, np.float32)
    out = np.asarray(degrade.apply(gray, quiet, jax.random.key(0)))
    np.testing.assert_allclose(out, _ref_i18_sigma("ll_severe")[0], rtol=1e-5)
    # floor above the attenuated value wins
    high_floor = quiet.replace(black_floor=0.05)
    out = np.asarray(degrade.apply(gray, high_floor, jax.random.key(0)))
    np.testing.assert_allclose(out, 0.05, rtol=1e-6)


def test_clean_is_identity():
    img = np.random.default_rng(0).uniform(size=(16, 16, 3)).astype(np.float32)
    out = degrade.apply(img, "clean", jax.random.key(5))
    assert out.dtype == jnp.float32 and out.shape == img.shape
    np.testing.assert_array_equal(np.asarray(out), img)


# ---------------------------------------------------------------- vmap sweep / determinism


def test_vmap_sweep_equals_separate_levels():
    img = np.random.default_rng(1).uniform(size=(2, 16, 16, 3)).astype(np.float32)
    key = jax.random.key(11)
    stacked = degrade.stack_levels(ALL)
    assert stacked.blur_px.shape == (4,) and stacked.exposure.dtype == jnp.float32
    swept = jax.vmap(degrade.apply, in_axes=(None, 0, None))(img, stacked, key)
    assert swept.shape == (4, 2, 16, 16, 3)
    for i, n in enumerate(ALL):
        np.testing.assert_allclose(swept[i], degrade.apply(img, n, key), atol=1e-6)
    np.testing.assert_allclose(degrade.apply_levels(img, key), swept, atol=1e-6)
    two = degrade.apply_levels(img, key, names=("ll_dark", LEVELS["clean"]))
    np.testing.assert_allclose(two[1], img, atol=0)


def test_determinism_and_key_dependence():
    img = np.random.default_rng(2).uniform(size=(2, 16, 16, 3)).astype(np.float32)
    a = degrade.apply(img, "ll_dark", jax.random.key(7))
    b = degrade.apply(img, "ll_dark", jax.random.key(7))
    c = degrade.apply(img, "ll_dark", jax.random.key(8))
    np.testing.assert_array_equal(a, b)
    assert np.abs(np.asarray(a) - np.asarray(c)).mean() > 1e-3
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0


def test_unbatched_batched_and_jit():
    rng = np.random.default_rng(3)
    single = rng.uniform(size=(16, 16, 3)).astype(np.float32)
    out = degrade.apply(single, "ll_mild", jax.random.key(0))
    assert out.shape == (16, 16, 3)
    multi = rng.uniform(size=(2, 1, 16, 16, 3)).astype(np.float32)
    out = degrade.apply(multi, degrade.get_level("ll_severe"), jax.random.key(0))
    assert out.shape == multi.shape
    jitted = jax.jit(lambda x, k: degrade.apply(x, "ll_mild", k))
    np.testing.assert_allclose(
        jitted(single, jax.random.key(4)), degrade.apply(single, "ll_mild", jax.random.key(4)),
        atol=1e-6,
    )


# ---------------------------------------------------------------- motion blur


@pytest.mark.parametrize(
    "length,angle",
    [(2.0, 0.0), (3.0, 0.0), (3.0, np.pi / 2), (2.5, 0.3), (3.0, 0.7853981),
     (2.0, 2.1), (6.5, 1.2), (1.7, 2.9)],
)
def test_blur_kernel_matches_numpy_reference(length, angle):
    k = np.asarray(_kernel(length, angle), np.float64)
    np.testing.assert_allclose(k, ref_kernel(length, angle), atol=2e-4)
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(k, k[::-1, ::-1], atol=1e-6)  # point-symmetric


def test_axis_kernels_and_identity_below_one_px():
    k2 = np.asarray(_kernel(2.0, 0.0))
    np.testing.assert_allclose(k2[3, 2:5], [0.25, 0.5, 0.25], atol=1e-6)
    k3 = np.asarray(_kernel(3.0, np.pi / 2))
    np.testing.assert_allclose(k3[2:5, 3], [1 / 3] * 3, atol=1e-6)
    assert abs(k3.sum() - k3[2:5, 3].sum()) < 1e-6
    eye = np.zeros((7, 7))
    eye[3, 3] = 1
    for length in (0.0, 0.4, 1.0):
        for angle in (0.0, 0.5, 1.3, 2.8):
            np.testing.assert_array_equal(np.asarray(_kernel(length, angle)), eye)


@pytest.mark.parametrize("length", [2.0, 3.0])
def test_impulse_spreads_over_length_and_preserves_mass(length):
    img = np.zeros((15, 15, 3), np.float32)
    img[7, 7] = 1.0
    for angle in (0.0, 0.4, 1.1, 2.5):
        out = np.asarray(_blur(img, length, angle))[..., 0]
        assert out.sum() == pytest.approx(1.0, abs=1e-5)
        yy, xx = np.nonzero(out > 1e-6)
        d = np.stack([xx - 7, yy - 7], 1).astype(float)
        proj = d @ np.array([np.cos(angle), np.sin(angle)])
        assert length / 2 - 0.71 <= np.abs(proj).max() <= length / 2 + 0.71
        assert len(xx) >= math.ceil(length)
        # centroid stays on the pixel
        assert abs((out * (np.arange(15)[None] - 7)).sum()) < 1e-5
    # through apply with a blur-only level: mass preserved before luminance
    blur_only = LowLight(blur_px=length)
    out = np.asarray(degrade.apply(img, blur_only, jax.random.key(9)))
    assert out.sum() == pytest.approx(3.0, abs=1e-4) and out.max() < 0.76


def test_motion_blur_matches_numpy_on_random_image():
    img = np.random.default_rng(4).uniform(size=(20, 24, 3)).astype(np.float32)
    for length, angle in ((2.6, 0.9), (3.0, 2.2)):
        got = np.asarray(_blur(img, length, angle), np.float64)
        np.testing.assert_allclose(got, ref_blur(img, ref_kernel(length, angle)), atol=2e-4)
        assert got.mean() == pytest.approx(img.mean(), abs=2e-3)


# ---------------------------------------------------------------- failure paths


@pytest.mark.parametrize(
    "images,match",
    [
        (np.zeros((16, 3), np.float32), r"\(\.\.\., H, W, 3\)"),
        (np.zeros((8, 8, 4), np.float32), r"got shape \(8, 8, 4\)"),
        (np.zeros((8, 8, 3), np.uint8), "floating point"),
        (np.full((8, 8, 3), 1.5, np.float32), r"\[0, 1\].*max 1.5"),
        (np.full((8, 8, 3), -0.1, np.float32), r"\[0, 1\].*min -0.1"),
        (np.full((8, 8, 3), np.nan, np.float32), "NaN"),
        ([[[0.1, 0.2, 0.3]]], "array of shape"),
    ],
)
def test_bad_images_raise(images, match):
    with pytest.raises(ValueError, match=match):
        degrade.apply(images, "ll_mild", jax.random.key(0))


def test_bad_levels_raise():
    img = np.zeros((8, 8, 3), np.float32)
    key = jax.random.key(0)
    with pytest.raises(ValueError, match=r"valid names: clean, ll_mild, ll_dark, ll_severe \(beyond the paper's "
                                         r"levels: ll_severe_blur, ll_extreme\)"):
        degrade.get_level("ll_pitch_black")
    with pytest.raises(ValueError, match="valid names"):
        degrade.apply(img, "dark", key)
    with pytest.raises(ValueError, match="valid names"):
        degrade.summary("nope")
    with pytest.raises(ValueError, match="valid names"):
        degrade.stack_levels(["clean", "bogus"])
    with pytest.raises(ValueError, match="non-empty sequence"):
        degrade.stack_levels([])
    with pytest.raises(ValueError, match="LowLight or one of"):
        degrade.apply(img, 3, key)
    with pytest.raises(ValueError, match="apply_levels"):
        degrade.apply(img, degrade.stack_levels(ALL), key)
    with pytest.raises(ValueError, match="exposure must be > 0"):
        degrade.apply(img, LowLight(exposure=0.0), key)
    with pytest.raises(ValueError, match=r"blur_px must be in \[0, 7\]"):
        degrade.apply(img, LowLight(blur_px=8.0), key)
    with pytest.raises(ValueError, match=r"sigma_read must be >= 0"):
        degrade.summary(LowLight(sigma_read=-0.1))


def test_traced_inputs_skip_value_checks_but_not_shape_checks():
    key = jax.random.key(0)
    bad_values = np.full((8, 8, 3), 2.0, np.float32)  # out of range, but traced: no host check
    out = jax.jit(lambda x: degrade.apply(x, "clean", key))(bad_values)
    assert float(out.max()) == 1.0  # clipped
    with pytest.raises(ValueError, match="got shape"):
        jax.jit(lambda x: degrade.apply(x, "clean", key))(np.zeros((8, 8, 2), np.float32))


@pytest.mark.parametrize("name", ["clean", "ll_severe"])
def test_non_finite_pixels_under_jit_are_zeros_not_spread(name):
    key = jax.random.key(3)
    rng = np.random.default_rng(0)
    img = rng.random((12, 12, 3)).astype(np.float32)
    bad = img.copy()
    bad[5, 6, 1], bad[2, 2, 0] = np.nan, np.inf
    zeroed = np.where(np.isfinite(bad), bad, 0.0).astype(np.float32)
    f = jax.jit(lambda x: degrade.apply(x, name, key))
    out = np.asarray(f(bad))
    assert np.isfinite(out).all()  # nothing spreads through the 7 x 7 blur
    np.testing.assert_array_equal(out, np.asarray(f(zeroed)))  # a non-finite pixel counts as 0 (black)
    np.testing.assert_array_equal(np.asarray(f(img)), np.asarray(degrade.apply(img, name, key)))  # finite: unchanged
