"""Ahead-of-time compilation of sweep rollouts (``eval.sweep.precompile`` / ``precompile_many``):
two rollouts compiled concurrently in threads give the expected sweep counts, the installed
executable refuses other shapes, and bad arguments raise before anything compiles.

Envs and tasks: tests/eval/conftest.py (task "timed" succeeds at step 3, "never" never does).
The policy is a parameter-light stub, so the two compiles take ~10-20 s each on 2 CPU cores."""
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.eval import rollout as R
from eventvla_jax.eval import sweep
from eventvla_jax.model import PolicyOutput

from .conftest import HORIZON, LEVELS, PCFG, SUCCESS_T, WAIT


class ConstPolicy(nnx.Module):
    """A chunk of 'stay still, gripper open' actions scaled by one parameter."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.w = nnx.Param(jnp.zeros((), jnp.float32))

    def __call__(self, batch, use_events=True):
        b, k = batch.rgb.shape[0], self.cfg.chunk_len
        a = jnp.zeros((b, k, 7), jnp.float32) + self.w[...] * batch.proprio[:, None, :7]
        return PolicyOutput(actions=a.at[..., 6].set(-1.0))


@pytest.mark.slow  # two concurrent rollout compiles, ~60 s on 2 CPU cores
def test_precompile_many_in_threads_then_sweep(env_plain, tokenizer):
    pol = ConstPolicy(PCFG)
    params = nnx.state(pol)
    ros = [R.make_rollout(env_plain, pol, R.RolloutConfig(wait_steps=WAIT, replan=r, use_events=False),
                          tokenizer=tokenizer) for r in (2, 4)]
    jobs = [(ros[0], params, LEVELS, 3), (ros[1], params, LEVELS[:1], 2)]
    each, wall = sweep.precompile_many(jobs, threads=2)
    assert len(each) == 2 and all(c.trace_s > 0 and c.lower_s > 0 and c.xla_s > 0 for c in each) and wall > 0
    assert all(c.cache_hit is None for c in each)  # the test suite runs without the persistent cache
    for ro, (_, _, levels, batch) in zip(ros, jobs):
        out = sweep.run_suite(ro, params, levels, trials=2, seed=1, batch_envs=batch, progress=None)
        np.testing.assert_array_equal(out.successes, [[2, 0]] * len(levels))
        np.testing.assert_allclose(out.mean_steps, [[SUCCESS_T, HORIZON]] * len(levels))
    # the installed executable is for exactly those shapes: another batch size is refused
    with pytest.raises(Exception):
        ros[1](params, R.episode_keys(0, 1, 3), np.array([0, 1, 0]), LEVELS[:1])


def test_precompile_validation(env_plain, tokenizer):
    pol = ConstPolicy(PCFG)
    ro = R.make_rollout(env_plain, pol, R.RolloutConfig(wait_steps=WAIT, use_events=False), tokenizer=tokenizer)
    params = nnx.state(pol)
    with pytest.raises(ValueError, match="threads must be"):
        sweep.precompile_many([(ro, params, LEVELS, 2)], threads=0)
    with pytest.raises(ValueError, match="batch_envs must be"):
        sweep.precompile(ro, params, LEVELS, 0)
    with pytest.raises(ValueError, match="unknown low-light level"):
        sweep.precompile(ro, params, ["clean", "dusk"], 2)
    other = nnx.state(ConstPolicy(PCFG.replace(chunk_len=PCFG.chunk_len)))
    other["w"] = nnx.Param(jnp.zeros((2,), jnp.float32))
    with pytest.raises(ValueError, match="policy params mismatch"):
        sweep.precompile(ro, other, LEVELS, 2)


def test_sweep_episodes_key_a_subset_env_by_suite_index(env_plain, tokenizer):
    t, k = sweep.sweep_episodes(3, [0, 1], 2, key_ids=[9, 4], num_tasks=2)
    np.testing.assert_array_equal(t, [0, 0, 1, 1])
    _, k_suite = sweep.trial_keys(3, [9, 4], 2)
    np.testing.assert_array_equal(k, k_suite)
    t0, k0 = sweep.sweep_episodes(3, [0, 1], 2)
    np.testing.assert_array_equal(t0, t)
    assert not np.array_equal(k0, k)
    with pytest.raises(ValueError, match="distinct suite indices"):
        sweep.sweep_episodes(3, [0, 1], 2, key_ids=[4, 4], num_tasks=2)
    pol = ConstPolicy(PCFG)
    ro = R.make_rollout(env_plain, pol, R.RolloutConfig(wait_steps=WAIT, use_events=False), tokenizer=tokenizer)
    with pytest.raises(ValueError, match="key_ids must give 2"):  # before anything compiles or runs
        sweep.run_suite(ro, nnx.state(pol), LEVELS, trials=1, seed=0, batch_envs=2, key_ids=[3], progress=None)
