"""Finished evaluation units on disk, so that an evaluation cut short (a lost GPU machine, a kill)
resumes where it stopped instead of starting again.

A *unit* is one method on one suite (or one task-group scene of a suite): all its levels, tasks and
trials.  When a unit's sweep ends, ``<out_dir>/units/<key>.json`` records its counts together with
everything the counts depend on (``settings``: checkpoint path and step, a SHA-256 digest of the
parameter arrays, the policy config, events on/off, tokenizer, levels, tasks, trials, seed, episode
length, event camera ...); ``key`` is a digest of the settings.  A later evaluation with the same
settings takes the recorded counts, and the card the unit ran on (``device``: a report assembled from
records made elsewhere names the card that rolled its episodes out, not the one that read them); any difference in the settings (another checkpoint, other
weights at the same path, more trials, ...) gives another key, so the unit is run again.  Episodes
depend only on (seed, task, trial), so a reused unit's counts are the ones a fresh run computes.
"""
from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Optional

import jax
import numpy as np

from ..pipeline.jsonio import normal, read_json, write_json_atomic

UNIT_DIR = "units"


def params_digest(params: Any) -> str:
    """SHA-256 (hex) of a pytree of arrays: every leaf's path, dtype, shape and bytes."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        a = np.ascontiguousarray(np.asarray(jax.device_get(leaf)))
        h.update(f"{jax.tree_util.keystr(path)}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def unit_key(settings: dict) -> str:
    """The file name stem of a unit: 24 hex digits of SHA-256 over its JSON-normal settings."""
    return hashlib.sha256(json.dumps(normal(settings), sort_keys=True).encode()).hexdigest()[:24]


class UnitStore:
    """``get(settings)`` -> the recorded result of a finished unit or None; ``put(settings, result)``
    records one (atomically).  ``enabled=False``: nothing is read (every unit runs) but results are
    still recorded."""

    def __init__(self, out_dir: str, enabled: bool = True):
        self.dir = os.path.join(os.fspath(out_dir), UNIT_DIR)
        self.enabled = bool(enabled)
        self.reused = 0
        self.reused_devices: list = []  # the ``device`` of each reused record (None: recorded before units kept it)

    def _path(self, settings: dict) -> str:
        return os.path.join(self.dir, unit_key(settings) + ".json")

    def _read(self, settings: dict) -> Optional[dict]:
        doc = self._doc(settings)
        return None if doc is None else doc["result"]

    def _doc(self, settings: dict) -> Optional[dict]:
        if not self.enabled:
            return None
        path = self._path(settings)
        doc = read_json(path)
        if doc is None:
            return None
        if not isinstance(doc, dict) or doc.get("settings") != normal(settings) or "result" not in doc:
            raise ValueError(f"{path} is not the record of this evaluation unit (settings differ or it is damaged); "
                             "delete it to run the unit again")
        return doc

    def has(self, settings: dict) -> bool:
        """Whether a finished record of this unit would be reused (not counted in ``reused``)."""
        return self._read(settings) is not None

    def get(self, settings: dict) -> Optional[dict]:
        """The unit's recorded result (counted in ``reused``), or None where it has to run."""
        doc = self._doc(settings)
        if doc is None:
            return None
        self.reused += 1
        self.reused_devices.append(doc.get("device"))
        return doc["result"]

    def put(self, settings: dict, result: dict, device: Optional[dict] = None) -> str:
        """Record a finished unit; ``device``: ``{"device": kind, "platform": name}`` where it ran (default: the
        first JAX device of this process).  The device is not part of the key: a unit's counts do not depend on
        the card within the rollouts' float tolerance, but the report says which card made them."""
        os.makedirs(self.dir, exist_ok=True)
        path = self._path(settings)
        doc = {"settings": normal(settings), "result": normal(result), "device": dict(device or this_device())}
        write_json_atomic(path, doc)
        return path


def this_device() -> dict:
    """``{"device": kind, "platform": name}`` of this process's first JAX device (``"NVIDIA H200"``, ``"gpu"``)."""
    dev = jax.devices()[0]
    return {"device": dev.device_kind, "platform": dev.platform}


def describe_devices(ran_here: bool, reused: list) -> dict:
    """``{"device", "platform"}`` of an evaluation whose units ran here (``ran_here``) and/or were reused from
    records made on ``reused`` devices: the one card they all ran on, else every card joined by " + " (platform
    ``"mixed"``); a record from before units kept their device counts as ``"unknown"``."""
    seen: list = []
    if ran_here:
        seen.append(this_device())
    for d in reused:
        seen.append(dict(d) if d else {"device": "unknown", "platform": "unknown"})
    if not seen:
        return this_device()
    kinds = list(dict.fromkeys(d["device"] for d in seen))
    plats = list(dict.fromkeys(d["platform"] for d in seen))
    return {"device": " + ".join(kinds), "platform": plats[0] if len(plats) == 1 else "mixed"}
