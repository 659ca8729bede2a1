"""The synthetic moving scene used by the quickstart."""
import numpy as np
import pytest

from eventvla_jax.synthetic import render_video


def test_video_shape_range_and_motion():
    v = np.asarray(render_video(np.array([0.0, 0.05, 0.1]), 24, 32))
    assert v.shape == (3, 24, 32, 3) and v.dtype == np.float32
    assert v.min() >= 0 and v.max() <= 1
    assert np.abs(v[1] - v[0]).max() > 0.1  # things move
    np.testing.assert_array_equal(v[0], np.asarray(render_video(np.array([0.0]), 24, 32))[0])


def test_bad_times_raise():
    with pytest.raises(ValueError, match="finite seconds"):
        render_video(np.array([0.0, np.nan]), 24, 32)
    with pytest.raises(ValueError, match="at least 4x4"):
        render_video(np.array([0.0]), 2, 32)
