"""Test-suite settings: no persistent compilation cache (``eventvla_jax.pipeline.compile_cache``), so that
every test compiles what it runs and no test writes into the checkout's ``.cache/jax``; tests of the cache
pass their own folder."""
import os

os.environ.setdefault("JAX_ENABLE_COMPILATION_CACHE", "false")
