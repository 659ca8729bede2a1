"""``--set SECTION.FIELD=VALUE`` overrides of the named presets (``configs``), one syntax for every script.

``VALUE`` is read as JSON (``3``, ``1e-4``, ``true``, ``null``, ``["clean","ll_severe"]``,
``{"object":["pick_ketchup_place_basket"]}``) and, if that fails, taken as a string (``policy.fusion=none``);
a JSON list given for a tuple field becomes a tuple.  Every key is checked before anything runs: an unknown
section or field is a ``ValueError`` listing the valid ones; the configs re-validate their values as usual.

* The main job (:func:`apply_overrides`): sections ``run`` (:class:`~eventvla_jax.pipeline.runs.RunConfig`),
  ``policy`` (the experiment's :class:`~eventvla_jax.model.PolicyConfig`), ``pretrain`` / ``distill`` /
  ``train`` (the three stages' :class:`~eventvla_jax.train.optim.TrainConfig`), ``stages`` (the same field of
  all three stages) and ``exp`` (the experiment's own fields: ``distill_pairs``, ``model_seed``).
* A script on one experiment (:func:`apply_experiment_overrides`): the same sections but ``run``.
* Any other preset (:func:`apply_sets`): a dotted path through its dataclass fields, ``FIELD=VALUE`` for its
  own fields and ``SECTION.FIELD=VALUE`` (any depth) for a nested config, e.g. ``train.lr=1e-3`` or
  ``data.dvs.capacity=65536`` of an RGB-to-event config.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from typing import Sequence

STAGE_SECTIONS = ("pretrain", "distill", "train")
SECTIONS = ("run", "policy") + STAGE_SECTIONS + ("stages", "exp")
SET_HELP = ("override a field of the preset: SECTION.FIELD=VALUE, VALUE read as JSON or else a string; "
            "repeatable; an unknown field is an error listing the valid ones")


def add_set_argument(ap: argparse.ArgumentParser, help: str = SET_HELP) -> argparse.ArgumentParser:
    """Add the repeatable ``--set`` option (into ``args.sets``) to ``ap``."""
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", dest="sets", help=help)
    return ap


def _value(raw: str):
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def parse_sets(items: Sequence[str], sections: Sequence[str] = SECTIONS) -> list[tuple[str, str, object]]:
    """``["train.lr=3e-4", ...]`` -> ``[("train", "lr", 0.0003), ...]`` (ValueError on a malformed item)."""
    out = []
    for item in items:
        if not isinstance(item, str) or "=" not in item or "." not in item.split("=", 1)[0]:
            raise ValueError(f"--set {item!r}: expected SECTION.FIELD=VALUE with SECTION one of {list(sections)}")
        key, raw = item.split("=", 1)
        section, field = key.strip().split(".", 1)
        if section not in sections:
            raise ValueError(f"--set {item!r}: unknown section {section!r}; valid sections are {list(sections)}")
        out.append((section, field.strip(), _value(raw)))
    return out


def _fields(obj) -> list[str]:
    return sorted(f.name for f in dataclasses.fields(obj))


def _replace(obj, section: str, changes: dict):
    valid = _fields(obj)
    bad = sorted(set(changes) - set(valid))
    if bad:
        raise ValueError(f"--set {section}.{bad[0]}: unknown field; valid {section} fields are {valid}")
    return dataclasses.replace(obj, **changes)


def _stage_changes(exp, by: dict) -> dict:
    """The experiment's changes from the ``policy`` / stage / ``exp`` sections."""
    for s in STAGE_SECTIONS:
        by[s] = {**by.get("stages", {}), **by.get(s, {})}
    exp_changes = dict(by.get("exp", {}))
    for bad in set(exp_changes) & {"policy", "name"} | (set(exp_changes) & set(STAGE_SECTIONS)):
        raise ValueError(f"--set exp.{bad}: use the {bad} section instead" if bad != "name"
                         else "--set exp.name: the experiment name cannot be changed")
    if by.get("policy"):
        policy = dict(by["policy"])
        if policy.get("fusion") == "none" and "aux" not in policy:  # get_config's rule: RGB only has no event head
            policy["aux"] = "none"
        exp_changes["policy"] = _section_replace(exp.policy, "policy", policy)
    for s in STAGE_SECTIONS:
        if by[s]:
            exp_changes[s] = _section_replace(getattr(exp, s), s, by[s])
    return exp_changes


def _section_replace(cfg, section: str, changes: dict):
    """``cfg.replace(**changes)`` with the ``--set`` section named in the error of a bad field or value."""
    try:
        return cfg.replace(**changes)
    except ValueError as e:
        raise ValueError(f"--set {section}.{{{','.join(sorted(changes))}}}: {e}") from None


def apply_overrides(run, exp, items: Sequence[str]):
    """``(run, exp)`` with the ``--set`` items applied (module doc); ``items`` empty: unchanged."""
    sets = parse_sets(items)
    if not sets:
        return run, exp
    by: dict[str, dict] = {s: {} for s in SECTIONS}
    for section, field, value in sets:
        by[section][field] = value
    run_changes = dict(by["run"])
    for name in ("suites", "methods", "levels", "evals"):
        if isinstance(run_changes.get(name), list):
            run_changes[name] = tuple(run_changes[name])
    exp = _replace(exp, "exp", _stage_changes(exp, by))
    run = _replace(run, "run", run_changes)
    return run, exp


def apply_experiment_overrides(exp, items: Sequence[str]):
    """``exp`` with the ``--set`` items applied (sections ``policy``, ``pretrain`` / ``distill`` / ``train``,
    ``stages``, ``exp``; module doc)."""
    sections = tuple(s for s in SECTIONS if s != "run")
    sets = parse_sets(items, sections)
    if not sets:
        return exp
    by: dict[str, dict] = {s: {} for s in sections}
    for section, field, value in sets:
        by[section][field] = value
    return _replace(exp, "exp", _stage_changes(exp, by))


def apply_sets(cfg, items: Sequence[str]):
    """``cfg`` (a frozen dataclass) with every ``PATH=VALUE`` of ``items`` applied; ``PATH`` is a field of
    ``cfg`` or a dotted path into its nested dataclass fields (module doc)."""
    for item in items:
        if not isinstance(item, str) or "=" not in item or not item.split("=", 1)[0].strip():
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE or SECTION.FIELD=VALUE")
        key, raw = item.split("=", 1)
        cfg = _set_path(cfg, key.strip().split("."), _value(raw), key.strip())
    return cfg


def _set_path(obj, path: list, value, key: str, where: str = ""):
    if not dataclasses.is_dataclass(obj):
        raise ValueError(f"--set {key}: {where.rstrip('.')} is not a config section")
    name = path[0]
    valid = _fields(obj)
    if name not in valid:
        what = f"{where.rstrip('.')} fields" if where else f"{type(obj).__name__} fields"
        raise ValueError(f"--set {key}: unknown field {name!r}; valid {what} are {valid}")
    if len(path) > 1:
        value = _set_path(getattr(obj, name), path[1:], value, key, f"{where}{name}.")
    elif isinstance(value, list) and isinstance(getattr(obj, name), tuple):
        value = tuple(value)
    return dataclasses.replace(obj, **{name: value})


def overrides_tag(items: Sequence[str]) -> str:
    """A short stable tag of the override items (order-insensitive), for a default output folder."""
    norm = sorted(f"{s}.{f}={json.dumps(v, sort_keys=True)}" for s, f, v in parse_sets(items))
    return hashlib.sha1("\n".join(norm).encode()).hexdigest()[:8]
