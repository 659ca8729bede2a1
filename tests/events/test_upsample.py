"""events/upsample.py: DVS sub-frames interpolated in log intensity, against a float64 NumPy reference."""
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.events.upsample import log_interp_frames


def _ref(prev, cur, n, eps):
    prev, cur = np.asarray(prev, np.float64), np.asarray(cur, np.float64)
    out = []
    for i in range(n):
        a = (i + 1) / n
        out.append(np.clip(np.exp((1 - a) * np.log(prev + eps) + a * np.log(cur + eps)) - eps, 0, 1))
    return np.stack(out)


@pytest.mark.parametrize("n,shape", [(5, (6, 7, 3)), (1, (4, 4, 3)), (3, (2, 5, 5, 1))])
def test_matches_reference_and_ends_at_the_current_frame(n, shape):
    rng = np.random.default_rng(n)
    prev, cur = rng.random(shape).astype(np.float32), rng.random(shape).astype(np.float32)
    got = np.asarray(log_interp_frames(jnp.asarray(prev), jnp.asarray(cur), n))
    assert got.shape == (n,) + shape and got.dtype == np.float32
    np.testing.assert_allclose(got, _ref(prev, cur, n, 1e-3), atol=2e-6)
    np.testing.assert_array_equal(got[-1], cur)


def test_log_steps_are_even_and_a_still_scene_stays_still():
    prev = np.full((2, 2, 3), 0.1, np.float32)
    cur = np.full((2, 2, 3), 0.8, np.float32)
    got = np.asarray(log_interp_frames(prev, cur, 4, eps=1e-3), np.float64)
    steps = np.diff(np.log(np.concatenate([prev[None], got]) + 1e-3), axis=0)
    np.testing.assert_allclose(steps, steps[0:1].repeat(4, 0), rtol=1e-5)  # equal log-intensity steps
    still = np.asarray(log_interp_frames(cur, cur, 5))
    np.testing.assert_allclose(still, np.broadcast_to(cur, still.shape), atol=1e-6)


def test_bad_arguments():
    x = np.zeros((2, 2, 3), np.float32)
    for n in (0, 2.0, True):
        with pytest.raises(ValueError, match="n must be an int"):
            log_interp_frames(x, x, n)
    with pytest.raises(ValueError, match="eps"):
        log_interp_frames(x, x, 2, eps=0)
    with pytest.raises(ValueError, match="same shape"):
        log_interp_frames(x, np.zeros((3, 2, 3), np.float32), 2)
