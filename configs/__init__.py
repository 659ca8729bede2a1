"""Named experiment configs: ``configs.get("tiny")`` -> :class:`~eventvla_jax.train.stages.ExperimentConfig`.

Every module ``configs/<name>.py`` defining ``CONFIG`` (an ``ExperimentConfig``) is a named
config: ``tiny`` (CPU, minutes), ``small`` and ``base`` (GPU).  The experiment scripts put the
repository root on ``sys.path`` and call :func:`get`.
"""

from __future__ import annotations

import importlib
import pkgutil


def names() -> tuple[str, ...]:
    """Names of the available configs (sorted)."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")))


def get(name: str):
    """The named config; unknown names raise ``ValueError`` listing the valid ones."""
    valid = names()
    if not isinstance(name, str) or name not in valid:
        raise ValueError(f"unknown config {name!r}; valid configs are {list(valid)}")
    return importlib.import_module(f"{__name__}.{name}").CONFIG
