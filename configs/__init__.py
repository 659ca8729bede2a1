"""The one registry of named presets: ``configs.get(name, kind="experiment")``, ``configs.names(kind)``.

Every kind uses the same names for the same scale: ``tiny`` (CPU, minutes), ``small`` (one GPU), ``paper``
(the paper's protocol; Table 8 has no ``paper`` preset).  One module per kind holds a ``PRESETS`` dict:

* ``experiment`` (``configs/experiments.py``): :class:`~eventvla_jax.train.stages.ExperimentConfig`, a policy
  (model sizes: :data:`eventvla_jax.model.config.SIZES`) and the three training stages' settings;
* ``run`` (``configs/runs.py``): :class:`~eventvla_jax.pipeline.runs.RunConfig`, what the main job
  (``experiments/run_all.py``) does with an experiment;
* ``rgb2event`` (``configs/rgb2event.py``): :class:`~eventvla_jax.rgb2event.RGB2EventConfig`, the RGB-to-event
  simulator;
* ``table8`` (``configs/table8.py``): :class:`~eventvla_jax.pipeline.table8.Table8Config`, the Table 8 job.

Any field of a preset can be overridden on the command line of the script that uses it with
``--set SECTION.FIELD=VALUE`` (:mod:`eventvla_jax.pipeline.overrides`).
"""
from __future__ import annotations

import importlib

KINDS = {"experiment": "experiments", "run": "runs", "rgb2event": "rgb2event", "table8": "table8"}


def _presets(kind: str) -> dict:
    if kind not in KINDS:
        raise ValueError(f"unknown config kind {kind!r}; valid kinds are {list(KINDS)}")
    return importlib.import_module(f"{__name__}.{KINDS[kind]}").PRESETS


def names(kind: str = "experiment") -> tuple[str, ...]:
    """Names of the presets of ``kind`` (sorted)."""
    return tuple(sorted(_presets(kind)))


def get(name: str, kind: str = "experiment"):
    """The preset ``name`` of ``kind``; an unknown name or kind raises ``ValueError`` listing the valid ones."""
    presets = _presets(kind)
    if not isinstance(name, str) or name not in presets:
        raise ValueError(f"unknown {kind} config {name!r}; valid {kind} configs are {sorted(presets)}")
    return presets[name]
