"""JAX's persistent compilation cache, on by default for the main job and the LIBERO-Cross evaluation.

A compiled rollout or train step is written to the cache folder and read back by a later process with the
same program, shapes, flags, JAX version and device (the cache key covers them all), so a resumed run, a
second evaluation of the same policy config or the next call of a device campaign skips the compiles
(seconds instead of the 30-60 s per rollout on a 2-core CPU).  The cached executables change no result.

Default folder: ``ROOT/.cache/jax`` (git-ignored).  ``JAX_COMPILATION_CACHE_DIR`` in the environment wins
over the default and ``JAX_ENABLE_COMPILATION_CACHE=false`` turns the default off (the test suite does:
``tests/conftest.py``); ``--compile-cache off`` turns it off; ``--compile-cache DIR`` picks another folder.  Only
programs that took at least ``MIN_COMPILE_S`` to compile are cached (the many small helper jits are not
worth a file each).  Delete the folder to reclaim its space; JAX rebuilds what it needs.

:func:`timed_compile` compiles a jitted function ahead of time and says where the seconds went
(:class:`CompileTime`: tracing, lowering, XLA or the cache's load) and whether the cache served it: tracing
and lowering are paid on every start, cached or not (the evaluation reports them per rollout).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import threading
import time
from typing import Optional

from .paths import ROOT

DEFAULT_DIR = os.path.join(ROOT, ".cache", "jax")
MIN_COMPILE_S = 1.0
ENV_DIR = "JAX_COMPILATION_CACHE_DIR"
ENV_ENABLE = "JAX_ENABLE_COMPILATION_CACHE"


def add_argument(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--compile-cache DIR|off`` (into ``args.compile_cache``) to ``ap``."""
    ap.add_argument("--compile-cache", default=None, metavar="DIR|off",
                    help=f"JAX persistent compilation cache folder (default: ${ENV_DIR} if set, else "
                         f"{os.path.relpath(DEFAULT_DIR, ROOT)} in the checkout); 'off': compile everything anew")
    return ap


def resolve(choice: Optional[str]) -> Optional[str]:
    """The cache folder that ``--compile-cache choice`` means (None: off).  Raises ``ValueError`` on an empty
    string or on a path that exists and is not a folder."""
    if choice is not None and not isinstance(choice, str):
        raise ValueError(f"--compile-cache must be a folder or 'off', got {choice!r}")
    if choice is not None and choice.strip().lower() == "off":
        return None
    if choice is None and os.environ.get(ENV_ENABLE, "").strip().lower() in ("0", "false", "no", "off"):
        return None
    path = choice if choice is not None else (os.environ.get(ENV_DIR) or DEFAULT_DIR)
    if not path.strip():
        raise ValueError("--compile-cache: empty folder name (give a folder or 'off')")
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"--compile-cache {path}: exists and is not a folder")
    return os.path.abspath(path)


def enable(choice: Optional[str] = None) -> Optional[str]:
    """Turn the cache on in this process for ``--compile-cache choice`` (see :func:`resolve`); returns the
    folder, or None when off.  Call before the first compile."""
    path = resolve(choice)
    import jax

    if path is None:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_enable_compilation_cache", True)
    if jax.config.jax_compilation_cache_dir != path:
        jax.config.update("jax_compilation_cache_dir", path)
        try:  # JAX opens its cache once per process: a later call with another folder must reopen it
            from jax._src import compilation_cache as _cc

            _cc.reset_cache()
        except (ImportError, AttributeError):  # private API moved: the folder set first stays in use
            pass
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    return path


@dataclasses.dataclass(frozen=True)
class CompileTime:
    """Where :func:`timed_compile`'s seconds went: ``trace_s`` (Python tracing of the function to a jaxpr),
    ``lower_s`` (jaxpr -> StableHLO), ``xla_s`` (XLA, or the persistent cache's lookup and load) and
    ``cache_hit``: True if the executable came from JAX's persistent compilation cache, False if XLA built it
    (and the cache was consulted), None if the cache was not used.  Tracing and lowering are paid on every
    start, cache or not."""
    trace_s: float
    lower_s: float
    xla_s: float
    cache_hit: Optional[bool]

    @property
    def total(self) -> float:
        return self.trace_s + self.lower_s + self.xla_s

    def describe(self) -> str:
        """e.g. ``"61.2 s (trace 20.1, lower 3.0, XLA 38.1, cache miss)"``."""
        cache = {True: "cache hit", False: "cache miss", None: "no cache"}[self.cache_hit]
        return (f"{self.total:.1f} s (trace {self.trace_s:.1f}, lower {self.lower_s:.1f}, "
                f"XLA {self.xla_s:.1f}, {cache})")


# persistent-cache events of the compile running in this thread (jax.monitoring calls its listeners in the
# thread that compiles, so the concurrent compiles of precompile_many are told apart)
_CACHE_EVENTS = {"/jax/compilation_cache/compile_requests_use_cache": "asked",
                 "/jax/compilation_cache/cache_hits": "hits",
                 "/jax/compilation_cache/cache_misses": "misses"}
_local = threading.local()
_listening = threading.Lock()
_listener_on = False


def _on_event(event: str, *args, **kwargs) -> None:
    name = _CACHE_EVENTS.get(event)
    counts = getattr(_local, "counts", None)
    if name is not None and counts is not None:
        counts[name] += 1


def _listen() -> None:
    import jax

    global _listener_on
    with _listening:
        if not _listener_on:
            jax.monitoring.register_event_listener(_on_event)
            _listener_on = True


def timed_compile(fn, *args):
    """Ahead-of-time compile the jitted ``fn`` for ``args`` (arrays or ``jax.ShapeDtypeStruct``):
    returns ``(jax.stages.Compiled, CompileTime)``, the seconds split into tracing, lowering and XLA (or
    the persistent cache's load) and whether the cache served the executable."""
    _listen()
    t0 = time.perf_counter()
    traced = fn.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    # counted from here only: tracing may run (and cache-check) small eager computations of its own
    _local.counts = {"asked": 0, "hits": 0, "misses": 0}
    try:
        compiled = lowered.compile()
        t3 = time.perf_counter()
        c = _local.counts
    finally:
        _local.counts = None
    hit = None if not c["asked"] else (c["hits"] > 0 and not c["misses"])
    return compiled, CompileTime(t1 - t0, t2 - t1, t3 - t2, hit)
