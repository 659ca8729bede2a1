"""Event sources (tests of eventvla_jax.events.source): the kind tables and the DVS source."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.events.dvs import DVSConfig, dvs_prei, init_sensor
from eventvla_jax.events.represent import PREIConfig
from eventvla_jax.events.source import (DEFAULT_EVENT_SOURCES, DVS_PREI, EVENT_SOURCES, LEARNED_OF_REPR,
                                        LEARNED_SOURCES, SOURCE_CHANNELS, SOURCE_REPR, dvs_source, sources_of_repr)


def test_kind_tables_agree():
    assert EVENT_SOURCES == ("dvs_prei", "learned_prei", "learned_ts") == tuple(SOURCE_REPR)
    assert SOURCE_CHANNELS == {"dvs_prei": 3, "learned_prei": 3, "learned_ts": 2}
    assert set(LEARNED_SOURCES) == set(EVENT_SOURCES) - {DVS_PREI}
    assert sources_of_repr("prei") == ("dvs_prei", "learned_prei")
    assert sources_of_repr("time_surface") == ("learned_ts",) and sources_of_repr("count") == ()
    assert LEARNED_OF_REPR == {"prei": "learned_prei", "time_surface": "learned_ts"}
    assert DEFAULT_EVENT_SOURCES == {"prei": DVS_PREI}


def test_dvs_source_is_the_emulator_on_the_dimmed_frames():
    """init / step are init_sensor / dvs_prei of gain * frames, bit for bit (the env's camera in the
    dark; gain 1 is tests/rgb2event/test_model.py::test_event_source_dvs_matches_dvs_prei)."""
    gain = 0.25
    cfg = DVSConfig(capacity=4096)
    frames = jax.random.uniform(jax.random.PRNGKey(1), (4, 8, 8, 3), minval=0.05, maxval=0.95)
    ts = jnp.asarray([1000, 2000, 3000], jnp.int32)
    key = jax.random.PRNGKey(2)
    src = dvs_source(cfg, PREIConfig(), gain=gain)
    assert (src.kind, src.channels, src.history, src.predict) == (DVS_PREI, 3, 1, None)
    seen = frames * jnp.float32(gain)
    m, carry = src.step(src.init(key, frames[0], 0), frames[1:], ts)

    def emulate(f, t):  # the same jitted emulator calls (compiled once)
        return dvs_prei(f[1:], t, cfg=cfg, prei_cfg=PREIConfig(), state=init_sensor(key, f[0], 0, cfg))

    ref, ref_state = emulate(seen, ts)
    # the dark sensor sees another scene (its low pass and shot noise follow the light)
    assert not np.array_equal(np.asarray(m), np.asarray(emulate(frames, ts)[0]))
    assert m.shape == (8, 8, 3) and m.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(m), np.asarray(ref))
    for a, b in zip(jax.tree.leaves(carry), jax.tree.leaves(ref_state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_dvs_source_arguments():
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match="gain must be a finite number > 0"):
            dvs_source(gain=bad)
    with pytest.raises(ValueError, match="DVSConfig / PREIConfig"):
        dvs_source(PREIConfig())
    assert dvs_source().kind == DVS_PREI
