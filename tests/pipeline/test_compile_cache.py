"""The persistent compilation cache of the main job and the evaluation (eventvla_jax.pipeline.compile_cache)."""
import os
import subprocess
import sys

import pytest

from eventvla_jax.pipeline import compile_cache


def test_resolve_default_env_off_and_bad_paths(tmp_path, monkeypatch):
    monkeypatch.delenv(compile_cache.ENV_DIR, raising=False)
    monkeypatch.delenv(compile_cache.ENV_ENABLE, raising=False)
    assert compile_cache.resolve(None) == os.path.abspath(compile_cache.DEFAULT_DIR)
    assert compile_cache.DEFAULT_DIR.endswith(os.path.join(".cache", "jax"))
    monkeypatch.setenv(compile_cache.ENV_DIR, str(tmp_path / "env"))
    assert compile_cache.resolve(None) == str(tmp_path / "env")  # JAX's own variable wins over the default
    assert compile_cache.resolve(str(tmp_path / "mine")) == str(tmp_path / "mine")  # the flag wins over both
    for off in ("off", "OFF", " off "):
        assert compile_cache.resolve(off) is None
    monkeypatch.setenv(compile_cache.ENV_ENABLE, "false")
    assert compile_cache.resolve(None) is None  # the test suite's setting (tests/conftest.py)
    assert compile_cache.resolve(str(tmp_path / "mine")) == str(tmp_path / "mine")  # an explicit folder still works
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        compile_cache.resolve(str(f))
    with pytest.raises(ValueError, match="empty folder name"):
        compile_cache.resolve("  ")
    with pytest.raises(ValueError, match="a folder or 'off'"):
        compile_cache.resolve(3)


_PROG = """
import sys, time
import jax, jax.numpy as jnp
from eventvla_jax.pipeline import compile_cache
hits = []
jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
print(compile_cache.enable(sys.argv[1]))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) @ x.T, axis=0))
print(float(f(jnp.ones((8, 8))).sum()))
print(len(hits))
"""


def test_a_second_process_reads_what_the_first_compiled(tmp_path):
    """The folder fills on the first run; the second run finds the executable there and gives the same result."""
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in (compile_cache.ENV_DIR, compile_cache.ENV_ENABLE)}
    env["JAX_PLATFORMS"] = "cpu"
    run = lambda: subprocess.run([sys.executable, "-c", _PROG, str(cache)], env=env, capture_output=True,  # noqa: E731
                                 text=True, check=True).stdout.split()
    first = run()
    files = sorted(os.listdir(cache))
    assert first[0] == str(cache) and any("cache" in n for n in files) and first[2] == "0", (first, files)
    second = run()
    assert second[:2] == first[:2] and int(second[2]) >= 1  # read from the folder, same result
    assert sorted(os.listdir(cache)) == files


def test_off_wins_over_the_environment(tmp_path):
    """--compile-cache off: nothing is written, not even into the folder JAX_COMPILATION_CACHE_DIR names."""
    env = {k: v for k, v in os.environ.items() if k != compile_cache.ENV_ENABLE}
    env.update(JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(tmp_path / "env"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    out = subprocess.run([sys.executable, "-c", _PROG, "off"], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == "None" and out[2] == "0"
    assert not os.path.exists(tmp_path / "env") or os.listdir(tmp_path / "env") == []


_TIMED = """
import sys
import jax, jax.numpy as jnp
from eventvla_jax.pipeline import compile_cache
compile_cache.enable(sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) @ x.T, axis=0))
exe, took = compile_cache.timed_compile(f, jax.ShapeDtypeStruct((8, 8), jnp.float32))
assert float(exe(jnp.ones((8, 8))).sum()) == float(f(jnp.ones((8, 8))).sum())
print(took.cache_hit, min(took.trace_s, took.lower_s, took.xla_s) >= 0, abs(took.total - took.trace_s - took.lower_s - took.xla_s) < 1e-9)
print(took.describe())
"""


@pytest.mark.parametrize("cached", [True, False])
def test_timed_compile_splits_the_phases_and_tells_a_cache_hit(tmp_path, cached):
    """First process: a miss (XLA built it); second: a hit; with the cache off: None.  Phases add up."""
    env = {k: v for k, v in os.environ.items() if k not in (compile_cache.ENV_DIR, compile_cache.ENV_ENABLE)}
    env["JAX_PLATFORMS"] = "cpu"
    arg = str(tmp_path / "cache") if cached else "off"
    run = lambda: subprocess.run([sys.executable, "-c", _TIMED, arg], env=env, capture_output=True,  # noqa: E731
                                 text=True, check=True).stdout.splitlines()
    first = run()
    if not cached:
        assert first[0] == "None True True" and first[1].endswith("no cache)"), first
        return
    assert first[0] == "False True True" and first[1].endswith("cache miss)"), first
    second = run()
    assert second[0] == "True True True" and second[1].endswith("cache hit)"), second
