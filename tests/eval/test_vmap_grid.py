"""rollout._vmap_grid: one flat vmap over the (L, E) grid equals the nested vmap and a float64 NumPy loop, for
pytrees with leaves of any trailing shape (zero-size ones too); experiments/bench_trace.py refuses bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.eval import rollout as R
from tests._scripts import load_script


def _f(x, s):
    """x (3, 4), s {'a': (), 'e': (0, 2)} -> a pytree of per-env outputs of mixed shapes."""
    y = jnp.tanh(x @ x.T) * s["a"]
    return {"y": y, "sum": jnp.sum(x) + s["a"], "empty": s["e"] * 2.0}


def test_flat_grid_vmap_matches_nested_vmap_and_numpy():
    rng = np.random.default_rng(0)
    L, E = 3, 5
    x = rng.normal(size=(L, E, 3, 4)).astype(np.float32)
    s = {"a": rng.normal(size=(L, E)).astype(np.float32), "e": np.zeros((L, E, 0, 2), np.float32)}
    got = jax.jit(R._vmap_grid(_f))(x, s)
    ref = jax.jit(jax.vmap(jax.vmap(_f)))(x, s)
    assert jax.tree.structure(got) == jax.tree.structure(ref)
    for g, r in zip(jax.tree.leaves(got), jax.tree.leaves(ref)):
        assert g.shape == r.shape
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-6, atol=1e-6)
    x64, a64 = x.astype(np.float64), s["a"].astype(np.float64)
    for i in range(L):
        for j in range(E):
            np.testing.assert_allclose(np.asarray(got["y"][i, j]), np.tanh(x64[i, j] @ x64[i, j].T) * a64[i, j],
                                       rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(float(got["sum"][i, j]), x64[i, j].sum() + a64[i, j], rtol=1e-5, atol=1e-5)
    assert got["empty"].shape == (L, E, 0, 2)


def test_bench_trace_refuses_bad_arguments():
    bench = load_script("bench_trace")
    for argv, msg in ((["--envs", "0"], "--envs must be >= 1"), (["--steps", "0"], "--steps must be >= 1"),
                      (["--suite", "kitchen"], "kitchen"), (["--levels", "clean", "dusk"], "dusk")):
        with pytest.raises(SystemExit, match=msg):
            bench.parse_args(argv)


def test_bench_trace_profile_attributes_time_to_the_part_that_ran():
    """profile_parts credits a part with the calls and cumulative time of its function only: a degradation run
    shows up as 'degradation', every other part as zero calls."""
    import jax

    from eventvla_jax import degrade

    bench = load_script("bench_trace")
    got = bench.profile_parts(lambda: degrade.apply(np.zeros((1, 4, 4, 3), np.float32), "ll_severe",
                                                    jax.random.PRNGKey(0)))
    assert set(got["parts"]) == {p for p, _, _ in bench.PARTS} and got["total_s"] > 0
    calls, secs = got["parts"]["degradation"]
    assert calls == 1 and 0 < secs <= got["total_s"]
    assert all(c == 0 and s == 0 for p, (c, s) in got["parts"].items() if p != "degradation")
