"""Wilson score interval vs an independent float64 reference (scipy quantile, quadratic solve) and
known published values; rate / pool / mean_rate; bad inputs."""
import math

import numpy as np
import pytest
from scipy import stats as sps

from eventvla_jax.eval import stats


def wilson_reference(k, n, conf=0.95):
    """Solve |p_hat - p| = z sqrt(p (1 - p) / n) for p (the score-test inversion), float64."""
    z = sps.norm.ppf(0.5 + conf / 2.0)
    if n == 0:
        return 0.0, 1.0
    ph = k / n
    # (1 + z^2/n) p^2 - (2 ph + z^2/n) p + ph^2 = 0
    a = 1.0 + z * z / n
    b = -(2.0 * ph + z * z / n)
    c = ph * ph
    disc = math.sqrt(max(b * b - 4 * a * c, 0.0))
    return (-b - disc) / (2 * a), (-b + disc) / (2 * a)


def test_wilson_matches_reference_on_random_counts():
    rng = np.random.default_rng(0)
    n = rng.integers(1, 600, size=200)
    k = (rng.random(200) * (n + 1)).astype(np.int64).clip(0, n)
    k[:5], k[5:10] = 0, n[5:10]  # the edges
    lo, hi = stats.wilson(k, n)
    ref = np.array([wilson_reference(int(a), int(b)) for a, b in zip(k, n)])
    np.testing.assert_allclose(lo, ref[:, 0], atol=1e-12)
    np.testing.assert_allclose(hi, ref[:, 1], atol=1e-12)
    assert lo.shape == hi.shape == (200,) and lo.dtype == np.float64
    assert np.all(lo[:5] == 0.0) and np.all(hi[5:10] == 1.0)
    lo2, hi2 = stats.wilson(k.reshape(20, 10), n.reshape(20, 10))  # vectorised over any shape
    np.testing.assert_array_equal(lo2.reshape(-1), lo)
    # other confidence: z for 90 %
    lo9, hi9 = stats.wilson(k, n, z=float(sps.norm.ppf(0.95)))
    ref9 = np.array([wilson_reference(int(a), int(b), 0.90) for a, b in zip(k, n)])
    np.testing.assert_allclose(np.stack([lo9, hi9], 1), ref9, atol=1e-12)
    assert np.all(hi9 - lo9 <= hi - lo + 1e-15)


def test_wilson_known_values_and_empty():
    # Wilson (1927) / Newcombe (1998) example: 81 of 263 -> (0.2553, 0.3662); 0 of 10 -> (0, 0.2775)
    lo, hi = stats.wilson(81, 263)
    assert abs(float(lo) - 0.2553) < 5e-5 and abs(float(hi) - 0.3662) < 5e-5
    lo, hi = stats.wilson(0, 10)
    assert float(lo) == 0.0 and abs(float(hi) - 0.2775) < 5e-5
    lo, hi = stats.wilson(10, 10)
    assert abs(float(lo) - 0.7225) < 5e-5 and float(hi) == 1.0
    lo, hi = stats.wilson(np.array([0, 3]), np.array([0, 0 + 5]))
    assert (lo[0], hi[0]) == (0.0, 1.0) and 0 < lo[1] < 0.6 < hi[1] < 1
    assert abs(stats.Z95 - sps.norm.ppf(0.975)) < 1e-12


def test_rate_pool_mean():
    np.testing.assert_allclose(stats.rate([1, 2, 0], [2, 8, 0]), [0.5, 0.25, np.nan])
    assert stats.pool([(1, 2), (3, 4), (np.int64(0), 6)]) == (4, 12)
    assert stats.mean_rate({"a": (1, 2), "b": (3, 4), "c": (0, 0)}) == pytest.approx(0.625)
    assert math.isnan(stats.mean_rate([(0, 0)]))


@pytest.mark.parametrize("k,n", [(3, 2), (-1, 4), (1.5, 4), (1, np.nan), (True, 3), ("1", 3)])
def test_bad_counts_raise(k, n):
    with pytest.raises(ValueError):
        stats.wilson(k, n)


def test_bad_z_raises():
    with pytest.raises(ValueError, match="z must be"):
        stats.wilson(1, 2, z=0.0)


# --------------------------------------------------------------------------- paired comparisons


def _table(both, only_a, only_b, neither):
    a = np.array([1] * both + [1] * only_a + [0] * only_b + [0] * neither)
    b = np.array([1] * both + [0] * only_a + [1] * only_b + [0] * neither)
    return a, b


def bonett_price_reference(a, b, conf=0.95):
    """Bonett and Price (2012), written out from the 2x2 table in plain float64 Python, z from scipy."""
    z = sps.norm.ppf(0.5 + conf / 2.0)
    n = len(a)
    n12 = sum(1 for x, y in zip(a, b) if x and not y)
    n21 = sum(1 for x, y in zip(a, b) if y and not x)
    p12, p21 = (n12 + 1) / (n + 2), (n21 + 1) / (n + 2)
    se = math.sqrt((p12 + p21 - (p12 - p21) ** 2) / (n + 2))
    return max(p12 - p21 - z * se, -1.0), min(p12 - p21 + z * se, 1.0)


def test_paired_difference_matches_reference_on_random_outcomes():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 120))
        pa, pb, rho = rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1)
        a = rng.uniform(size=n) < pa
        b = np.where(rng.uniform(size=n) < rho, a, rng.uniform(size=n) < pb)  # correlated with a
        d = stats.paired_difference(a, b)
        lo, hi = bonett_price_reference(a, b)
        assert d["n"] == n and d["both"] + d["only_a"] + d["only_b"] + d["neither"] == n
        assert math.isclose(d["diff"], a.mean() - b.mean(), abs_tol=1e-12)
        assert math.isclose(d["rate_a"], a.mean(), abs_tol=1e-12) and math.isclose(d["rate_b"], b.mean(), abs_tol=1e-12)
        assert math.isclose(d["ci_lo"], lo, abs_tol=1e-9) and math.isclose(d["ci_hi"], hi, abs_tol=1e-9)
        assert -1.0 <= d["ci_lo"] < d["ci_hi"] <= 1.0
        m = d["only_a"] + d["only_b"]
        ref_p = 1.0 if m == 0 else sps.binomtest(d["only_a"], m, 0.5).pvalue
        assert math.isclose(d["p_mcnemar"], ref_p, rel_tol=1e-9, abs_tol=1e-12)
        # A - B is the mirror of B - A
        r = stats.paired_difference(b, a)
        assert math.isclose(r["ci_lo"], -d["ci_hi"], abs_tol=1e-12) and math.isclose(r["ci_hi"], -d["ci_lo"], abs_tol=1e-12)


def test_paired_interval_covers_the_true_difference():
    """Monte Carlo coverage at a benchmark cell's size (50 paired episodes): the 95 % interval holds the
    true difference in at least ~95 % of sweeps, for correlated and for independent outcomes (it is
    conservative when few episodes are discordant), and is not wide to get there."""
    rng = np.random.default_rng(0)
    for pa, pb, rho in ((0.9, 0.5, 0.6), (0.7, 0.7, 0.0), (0.95, 0.2, 0.1), (0.5, 0.4, 0.9)):
        hit, width, sims = 0, 0.0, 2000
        for _ in range(sims):
            a = rng.uniform(size=50) < pa
            b = np.where(rng.uniform(size=50) < rho, a, rng.uniform(size=50) < pb)
            # the true rate of b: rho * pa + (1 - rho) * pb (b copies a with probability rho)
            true = pa - (rho * pa + (1 - rho) * pb)
            d = stats.paired_difference(a, b)
            hit += d["ci_lo"] <= true <= d["ci_hi"]
            width += (d["ci_hi"] - d["ci_lo"]) / sims
        assert hit / sims >= 0.925 and width < 0.45, (pa, pb, rho, hit / sims, width)


def test_paired_difference_known_values():
    # 36 both, 12 A only, 2 B only, 0 neither (Newcombe's 1998 example (a)): +20 points; Bonett-Price, worked by
    # hand: (13/52 - 3/52) +- 1.96 sqrt((16/52 - (10/52)^2) / 52) = 0.1923 +- 0.1414
    d = stats.paired_difference(*_table(36, 12, 2, 0))
    assert math.isclose(d["diff"], 0.2, abs_tol=1e-12)
    assert round(d["ci_lo"], 4) == 0.0509 and round(d["ci_hi"], 4) == 0.3337
    assert math.isclose(d["p_mcnemar"], 2 * sum(math.comb(14, i) for i in range(3)) / 2 ** 14, rel_tol=1e-12)
    # identical outcomes: no discordant pair, difference 0, p = 1, an interval around 0 (not a point)
    same = stats.paired_difference(*_table(10, 0, 0, 10))
    assert same["diff"] == 0.0 and same["p_mcnemar"] == 1.0 and same["ci_lo"] < -0.1 and same["ci_hi"] > 0.1
    # every episode solved by A and none by B: +100 points, an upper end of exactly 1
    full = stats.paired_difference(*_table(0, 50, 0, 0))
    assert full["diff"] == 1.0 and full["ci_hi"] == 1.0 and 0.85 < full["ci_lo"] < 1.0 and full["p_mcnemar"] < 1e-14
    assert stats.mcnemar_exact(0, 0) == 1.0 and stats.mcnemar_exact(3, 3) == 1.0


@pytest.mark.parametrize("a,b,match", [
    ([1, 0], [1], "same episodes"), ([[1, 0]], [[1, 0]], "1-D"), ([], [], "at least one"),
    ([1, 2], [1, 0], "0/1"), (["1", "0"], [1, 0], "0/1"), ([0.5, 1], [1, 0], "0/1")])
def test_paired_difference_bad_input(a, b, match):
    with pytest.raises(ValueError, match=match):
        stats.paired_difference(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("k", [-1, 1.5, True])
def test_mcnemar_bad_counts(k):
    with pytest.raises(ValueError, match="non-negative whole"):
        stats.mcnemar_exact(k, 2)
