"""``--set SECTION.FIELD=VALUE`` overrides of a run config and its experiment config.

Sections: ``run`` (:class:`configs._runs.RunConfig`), ``policy`` (the experiment's
:class:`~eventvla_jax.model.PolicyConfig`), ``pretrain`` / ``distill`` / ``train`` (the three stages'
:class:`~eventvla_jax.train.optim.TrainConfig`), ``stages`` (the same field of all three stages) and
``exp`` (the experiment's own fields: ``distill_pairs``, ``model_seed``).  ``VALUE`` is read as JSON
(``3``, ``1e-4``, ``true``, ``["clean","ll_severe"]``, ``{"object":["pick_ketchup_place_basket"]}``)
and, if that fails, taken as a string (``policy.fusion=none``).  ``policy.image_size`` also sets
``run.image_size`` unless that is given too (the env renders what the policy reads).

Every key is checked before anything runs; an unknown section or field is a ``ValueError``
listing the valid ones.  The configs re-validate their values as usual.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Sequence

STAGE_SECTIONS = ("pretrain", "distill", "train")
SECTIONS = ("run", "policy") + STAGE_SECTIONS + ("stages", "exp")


def parse_sets(items: Sequence[str]) -> list[tuple[str, str, object]]:
    """``["train.lr=3e-4", ...]`` -> ``[("train", "lr", 0.0003), ...]`` (ValueError on a malformed item)."""
    out = []
    for item in items:
        if not isinstance(item, str) or "=" not in item or "." not in item.split("=", 1)[0]:
            raise ValueError(f"--set {item!r}: expected SECTION.FIELD=VALUE with SECTION one of {list(SECTIONS)}")
        key, raw = item.split("=", 1)
        section, field = key.strip().split(".", 1)
        if section not in SECTIONS:
            raise ValueError(f"--set {item!r}: unknown section {section!r}; valid sections are {list(SECTIONS)}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.append((section, field.strip(), value))
    return out


def _fields(obj) -> list[str]:
    return sorted(f.name for f in dataclasses.fields(obj))


def _replace(obj, section: str, changes: dict):
    valid = _fields(obj)
    bad = sorted(set(changes) - set(valid))
    if bad:
        raise ValueError(f"--set {section}.{bad[0]}: unknown field; valid {section} fields are {valid}")
    return dataclasses.replace(obj, **changes)


def apply_overrides(run, exp, items: Sequence[str]):
    """``(run, exp)`` with the ``--set`` items applied (module doc); ``items`` empty: unchanged."""
    sets = parse_sets(items)
    if not sets:
        return run, exp
    by: dict[str, dict] = {s: {} for s in SECTIONS}
    for section, field, value in sets:
        by[section][field] = value
    for s in STAGE_SECTIONS:
        by[s] = {**by["stages"], **by[s]}
    run_changes = dict(by["run"])
    if "image_size" in by["policy"] and "image_size" not in run_changes:
        run_changes["image_size"] = by["policy"]["image_size"]
    for name in ("suites", "methods", "levels", "evals"):
        if isinstance(run_changes.get(name), list):
            run_changes[name] = tuple(run_changes[name])
    exp_changes = dict(by["exp"])
    for bad in set(exp_changes) & {"policy", "name"} | (set(exp_changes) & set(STAGE_SECTIONS)):
        raise ValueError(f"--set exp.{bad}: use the {bad} section instead" if bad != "name"
                         else "--set exp.name: the experiment name cannot be changed")
    if by["policy"]:
        exp_changes["policy"] = exp.policy.replace(**by["policy"])
    for s, attr in zip(STAGE_SECTIONS, ("pretrain", "distill", "train")):
        if by[s]:
            exp_changes[attr] = getattr(exp, attr).replace(**by[s])
    exp = _replace(exp, "exp", exp_changes)
    run = _replace(run, "run", run_changes)
    return run, exp


def overrides_tag(items: Sequence[str]) -> str:
    """A short stable tag of the override items (order-insensitive), for a default output folder."""
    norm = sorted(f"{s}.{f}={json.dumps(v, sort_keys=True)}" for s, f, v in parse_sets(items))
    return hashlib.sha1("\n".join(norm).encode()).hexdigest()[:8]
