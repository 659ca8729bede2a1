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
"""
from __future__ import annotations

import argparse
import os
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
