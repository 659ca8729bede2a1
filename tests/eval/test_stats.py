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
