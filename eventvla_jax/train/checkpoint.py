"""Orbax checkpoints of a :class:`~eventvla_jax.train.step.TrainState` with a JSON side car.

Layout (one orbax ``CheckpointManager`` directory, one sub-directory per saved step)::

    <dir>/<step>/state/   the state's arrays (StandardSave of a flat dict "00000", "00001", ...)
    <dir>/<step>/meta/    JSON: format, step, manifest, train_config, meta (user JSON)

The state is flattened to a list of leaves in ``jax.tree_util`` order; the manifest records
for every leaf its path (``nnx`` ``.value`` accessors dropped), shape, dtype, PRNG
implementation (typed keys are saved as their ``uint32`` key data) and an integrity
checksum (a position-keyed hash of the leaf's bits, summed mod 2**32, computed on the
host).  Restoring needs a *template* state (the freshly initialised run): the manifest is
checked against it (same leaves, shapes and dtypes), the saved training config against the
running one (except :data:`~eventvla_jax.train.optim.RESUMABLE_FIELDS`), the saved ``meta``
against the running ``meta``, and every restored leaf against its checksum.  Anything wrong
raises :class:`CheckpointError` naming the directory, the step and the problem; restoring
uses a read-only manager and never writes to the directory.
"""

from __future__ import annotations

import errno
import json
import logging
import os
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from .optim import RESUMABLE_FIELDS, TrainConfig

FORMAT = "eventvla_jax.train.checkpoint/1"


class _QuietReadOnly(logging.Filter):
    """Drops orbax's "Given directory is read only" warning: every read of a checkpoint here opens its manager
    read-only on purpose (restoring never writes), so the warning says nothing to a user."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith("Given directory is read only")


logging.getLogger("absl").addFilter(_QuietReadOnly())


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, corrupt or does not match the running configuration."""


class DiskFullError(OSError):
    """The disk filled up while a checkpoint was written (``errno`` ENOSPC).

    Attributes: ``directory``, ``step`` (the step being saved, None if unknown) and
    ``last_good`` (the newest finalised step on disk, None if none)."""

    def __init__(self, directory: str, step: Optional[int], last_good: Optional[int]):
        self.directory, self.step, self.last_good = directory, step, last_good
        what = "a checkpoint" if step is None else f"step {step}"
        good = (f"the last good checkpoint is step {last_good} in {directory}" if last_good is not None
                else "no checkpoint was finished yet")
        super().__init__(errno.ENOSPC, f"checkpoint {directory}: the disk is full (no space left on device) while "
                                       f"saving {what}; {good}. Free some space, then continue the run with "
                                       "resume=True (stage scripts: --resume; run_all resumes the stage when run "
                                       "again)")


def _disk_full(e: Optional[BaseException]) -> bool:
    """Whether ``e`` or an exception it was raised from means "no space left on device" (OSError ENOSPC,
    or the RESOURCE_EXHAUSTED that orbax / TensorStore report for it; not an out-of-memory one)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno == errno.ENOSPC:
            return True
        msg = str(e)
        if "no space left on device" in msg.lower() or ("RESOURCE_EXHAUSTED" in msg and "memory" not in msg.lower()):
            return True
        e = e.__cause__ or e.__context__
    return False


# ------------------------------------------------------------------------------------------
# flattening with a manifest
# ------------------------------------------------------------------------------------------

def _path_str(path) -> str:
    parts = []
    for k in path:
        if isinstance(k, jax.tree_util.GetAttrKey):
            if k.name == "value":  # nnx.Variable's value accessor: not part of the logical path
                continue
            parts.append(k.name)
        elif isinstance(k, jax.tree_util.DictKey):
            parts.append(str(k.key))
        elif isinstance(k, jax.tree_util.SequenceKey):
            parts.append(str(k.idx))
        elif isinstance(k, jax.tree_util.FlattenedIndexKey):
            parts.append(str(k.key))
        else:
            parts.append(str(k))
    return "/".join(parts)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_words(x) -> np.ndarray:
    """Bits of ``x`` as a flat uint32 vector (bool / 8- / 16-bit widened, 64-bit split)."""
    a = np.ascontiguousarray(np.asarray(x))
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    size = a.dtype.itemsize
    if size == 1:
        return a.view(np.uint8).reshape(-1).astype(np.uint32)
    if size == 2:
        return a.view(np.uint16).reshape(-1).astype(np.uint32)
    if size % 4 == 0:
        return a.view(np.uint32).reshape(-1)
    raise ValueError(f"cannot checksum dtype {a.dtype}")


def _fmix32(x: np.ndarray) -> np.ndarray:
    """MurmurHash3's 32-bit finaliser (a bijection of uint32), wrapping uint32 arithmetic."""
    x = x ^ (x >> np.uint32(16))
    x = x * np.uint32(0x85EBCA6B)
    x = x ^ (x >> np.uint32(13))
    x = x * np.uint32(0xC2B2AE35)
    return x ^ (x >> np.uint32(16))


def _checksum(x) -> int:
    """``sum_i fmix32(w_i ^ fmix32(i + c)) mod 2**32`` over the leaf's uint32 words ``w`` (host
    NumPy; no compilation).  A change of any single word always changes the sum, other
    corruptions with probability ``1 - 2**-32``."""
    w = _to_words(x)
    idx = np.arange(w.shape[0], dtype=np.uint32)
    with np.errstate(over="ignore"):
        h = _fmix32(w ^ _fmix32(idx + np.uint32(0x9E3779B9)))
    return int(np.sum(h, dtype=np.uint64) % np.uint64(2**32))


def _checksums(leaves: list) -> list[int]:
    return [_checksum(x) for x in leaves]


def flatten_state(state: Any) -> tuple[dict[str, jax.Array], list[dict[str, Any]]]:
    """``state`` -> (flat dict ``{"00000": array, ...}``, manifest list of leaf descriptions)."""
    leaves = jax.tree_util.tree_flatten_with_path(state)[0]
    flat, manifest = {}, []
    for i, (path, x) in enumerate(leaves):
        entry = {"path": _path_str(path), "shape": list(np.shape(x)), "dtype": str(x.dtype)}
        if _is_key(x):
            entry["key_impl"] = str(jax.random.key_impl(x))
            x = jax.random.key_data(x)
        flat[f"{i:05d}"] = x
        manifest.append(entry)
    sums = _checksums(list(flat.values()))
    for entry, c in zip(manifest, sums):
        entry["checksum"] = int(c)
    return flat, manifest


def _template_manifest(template: Any) -> tuple[list, Any, list[dict[str, Any]], list]:
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    manifest, abstract = [], []
    for path, x in leaves:
        entry = {"path": _path_str(path), "shape": list(np.shape(x)), "dtype": str(x.dtype)}
        sharding = getattr(x, "sharding", None)
        if _is_key(x):
            entry["key_impl"] = str(jax.random.key_impl(x))
            data = jax.random.key_data(x)
            abstract.append(jax.ShapeDtypeStruct(data.shape, data.dtype, sharding=data.sharding))
        else:
            abstract.append(jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=sharding))
        manifest.append(entry)
    return leaves, treedef, manifest, abstract


def _json_normal(obj: Any) -> Any:
    return json.loads(json.dumps(obj, sort_keys=True))


def _dict_diff(saved: dict, running: dict, skip=(), defaults: Optional[dict] = None) -> list[str]:
    """Keys whose values differ; a key missing from ``saved`` (a checkpoint older than the field) counts as
    its value in ``defaults`` when that is given."""
    out = []
    defaults = defaults or {}
    for k in sorted(set(saved) | set(running)):
        if k in skip:
            continue
        a, b = saved.get(k, defaults.get(k, "<absent>")), running.get(k, "<absent>")
        if a != b:
            out.append(f"{k}: checkpoint={a!r}, running={b!r}")
    return out


# ------------------------------------------------------------------------------------------
# the checkpointer
# ------------------------------------------------------------------------------------------

class Checkpointer:
    """Keep-``keep`` orbax checkpoints of a train state in ``directory``, one every ``save_every`` steps.

    ``read_only=True`` opens an existing directory for restoring without touching it.
    Saves are asynchronous: call :meth:`wait` (or :meth:`close`) before the process exits.
    """

    def __init__(self, directory: str | os.PathLike, *, keep: int = 3, save_every: int = 1, read_only: bool = False):
        self.directory = os.path.abspath(os.fspath(directory))
        if read_only and not os.path.isdir(self.directory):
            raise CheckpointError(f"checkpoint directory {self.directory} is missing")
        if keep <= 0 or save_every <= 0:
            raise ValueError(f"keep and save_every must be positive, got keep={keep}, save_every={save_every}")
        self.save_every = int(save_every)
        if read_only:
            options = ocp.CheckpointManagerOptions(create=False, read_only=True, save_interval_steps=0)
        else:
            options = ocp.CheckpointManagerOptions(max_to_keep=keep, save_interval_steps=1, create=True)
        try:
            self._mngr = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "meta"))
        except Exception as e:  # noqa: BLE001 -- surface any orbax failure with the directory
            raise CheckpointError(f"cannot open checkpoint directory {self.directory}: {e}") from e

    # -- queries ---------------------------------------------------------------------------
    def all_steps(self) -> list[int]:
        return sorted(int(s) for s in self._mngr.all_steps())

    def latest_step(self) -> Optional[int]:
        steps = self.all_steps()
        return steps[-1] if steps else None

    # -- saving ------------------------------------------------------------------------------
    def save(self, state: Any, *, step: int, train_config: Optional[TrainConfig] = None,
             meta: Optional[dict] = None, force: bool = False) -> bool:
        """Save ``state`` as ``step`` if due (every ``save_every`` steps, or ``force``); async.

        ``meta`` is any JSON-able dict (policy config, tokenizer, ...), stored verbatim.
        Returns whether a save was started.
        """
        if not force and step % self.save_every:
            return False
        if int(step) in self.all_steps():
            return False  # already on disk (e.g. the final save of a run that ended on an interval)
        flat, manifest = flatten_state(state)
        side = {
            "format": FORMAT,
            "step": int(step),
            "manifest": manifest,
            "train_config": None if train_config is None else train_config.to_dict(),
            "meta": _json_normal(meta or {}),
        }
        args = ocp.args.Composite(state=ocp.args.StandardSave(flat), meta=ocp.args.JsonSave(side))
        # The interval is decided here (orbax would also save the first step it sees).
        return bool(self._guard(lambda: self._mngr.save(int(step), args=args, force=True), int(step)))

    def wait(self) -> None:
        """Block until every pending asynchronous save is on disk."""
        self._guard(self._mngr.wait_until_finished)

    def close(self) -> None:
        self._guard(self._mngr.wait_until_finished)
        self._mngr.close()

    def _guard(self, fn, step: Optional[int] = None):
        """``fn()``, with a full disk raised as :class:`DiskFullError` (the last good step read from disk)."""
        try:
            return fn()
        except Exception as e:  # noqa: BLE001 -- orbax wraps the OS error in its own types
            if not _disk_full(e):
                raise
            try:  # earlier saves still in flight may finish: they are good checkpoints
                self._mngr.wait_until_finished()
            except Exception:  # noqa: BLE001 -- the full disk again; what is on disk is what counts
                pass
            try:
                reader = Checkpointer(self.directory, read_only=True)
                last = reader.latest_step()
                reader.close()
            except CheckpointError:
                last = None
            raise DiskFullError(self.directory, step, last) from e

    # -- restoring ---------------------------------------------------------------------------
    def read_meta(self, step: Optional[int] = None) -> dict:
        """The JSON side car of ``step`` (default: latest)."""
        step = self._resolve(step)
        try:
            side = self._mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"checkpoint {self.directory} step {step}: metadata is unreadable ({e})") from e
        if not isinstance(side, dict) or side.get("format") != FORMAT:
            raise CheckpointError(f"checkpoint {self.directory} step {step}: metadata is not a {FORMAT} record")
        return side

    def restore(self, template: Any, step: Optional[int] = None, *, train_config: Optional[TrainConfig] = None,
                meta: Optional[dict] = None) -> tuple[Any, dict]:
        """Restore ``step`` (default: latest) into the structure (and shardings) of ``template``.

        If ``train_config`` is given, the saved one must equal it except for
        ``RESUMABLE_FIELDS``; if ``meta`` is given, the saved meta must equal it.
        Returns ``(state, side_car_dict)``.  Raises :class:`CheckpointError`.
        """
        step = self._resolve(step)
        where = f"checkpoint {self.directory} step {step}"
        side = self.read_meta(step)
        if train_config is not None:
            saved = side.get("train_config") or {}
            diff = _dict_diff(saved, train_config.to_dict(), skip=RESUMABLE_FIELDS,
                              defaults=type(train_config)().to_dict())
            if diff:
                raise CheckpointError(f"{where}: training config mismatch with the running config: "
                                      + "; ".join(diff))
        if meta is not None:
            diff = _dict_diff(side.get("meta") or {}, _json_normal(meta))
            if diff:
                raise CheckpointError(f"{where}: meta/config mismatch with the running run: " + "; ".join(diff))
        leaves, treedef, tmpl_manifest, abstract = _template_manifest(template)
        saved_manifest = side.get("manifest") or []
        if params_only(side) and len(saved_manifest) < len(tmpl_manifest):
            raise CheckpointError(f"{where}: holds the model parameters only (a finished stage of an export, or a "
                                  "release), no optimiser state: it cannot be resumed; evaluate it, start a later "
                                  "stage from it, or train this stage again in a new folder")
        if len(saved_manifest) != len(tmpl_manifest):
            raise CheckpointError(f"{where}: state structure mismatch: checkpoint has {len(saved_manifest)} arrays, "
                                  f"the running model/optimiser has {len(tmpl_manifest)}")
        for s_entry, t_entry in zip(saved_manifest, tmpl_manifest):
            for field in ("path", "shape", "dtype", "key_impl"):
                if s_entry.get(field) != t_entry.get(field):
                    raise CheckpointError(
                        f"{where}: state structure mismatch at {t_entry['path']}: {field} in checkpoint "
                        f"{s_entry.get(field)!r} (at {s_entry.get('path')}), running {t_entry.get(field)!r}")
        target = {f"{i:05d}": a for i, a in enumerate(abstract)}
        try:
            restored = self._mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))
            flat = restored["state"]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"{where}: state arrays are unreadable ({type(e).__name__}: {e})") from e
        keys = [f"{i:05d}" for i in range(len(abstract))]
        if sorted(flat) != keys:
            raise CheckpointError(f"{where}: state arrays are incomplete (got {len(flat)} of {len(keys)})")
        arrays = [flat[k] for k in keys]
        sums = _checksums(arrays)
        for entry, got in zip(saved_manifest, sums):
            if "checksum" in entry and int(got) != int(entry["checksum"]):
                raise CheckpointError(f"{where}: array {entry['path']} is corrupt (checksum {int(got)} != saved "
                                      f"{int(entry['checksum'])})")
        out = []
        for entry, x in zip(tmpl_manifest, arrays):
            out.append(jax.random.wrap_key_data(x, impl=entry["key_impl"]) if "key_impl" in entry else x)
        return jax.tree_util.tree_unflatten(treedef, out), side

    def _resolve(self, step: Optional[int]) -> int:
        steps = self.all_steps()
        if step is None:
            if not steps:
                raise CheckpointError(f"no checkpoint found in {self.directory} (missing or empty directory)")
            return steps[-1]
        if int(step) not in steps:
            raise CheckpointError(f"checkpoint step {step} is missing in {self.directory}; available steps: {steps}")
        return int(step)


def params_only(side: dict) -> bool:
    """Whether a checkpoint's side car (:meth:`Checkpointer.read_meta`) lists model parameters only
    (``params/...`` and ``rest/...`` leaves: no optimiser state, no PRNG key), as a release or an export's
    finished stage holds them."""
    manifest = side.get("manifest") or []
    return bool(manifest) and {str(e.get("path", "")).split("/", 1)[0] for e in manifest} <= {"params", "rest"}


def read_meta(directory: str | os.PathLike, step: Optional[int] = None) -> dict:
    """The JSON side car of ``step`` (default: latest) of the checkpoints in ``directory``,
    read without writing anything; a missing directory raises :class:`CheckpointError`."""
    path = os.fspath(directory)
    if not os.path.isdir(path):
        raise CheckpointError(f"checkpoint directory {os.path.abspath(path)} is missing")
    reader = Checkpointer(path, read_only=True)
    try:
        return reader.read_meta(step)
    finally:
        reader.close()


def read_leaves(directory: str | os.PathLike, step: Optional[int] = None) -> tuple[dict, str, dict]:
    """``(side car, where, {path: array})`` of ``step`` (default: latest): every saved leaf but the PRNG keys,
    checked against its checksum (:class:`CheckpointError` naming the directory, step and leaf)."""
    ck = Checkpointer(directory, read_only=True)
    try:
        step = ck._resolve(step)
        where = f"checkpoint {ck.directory} step {step}"
        side = ck.read_meta(step)
        manifest = side.get("manifest") or []
        dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        abstract = {}
        for i, e in enumerate(manifest):
            shape, dtype = tuple(e["shape"]), e["dtype"]
            if "key_impl" in e:  # typed keys are stored as their uint32 key data
                data = jax.eval_shape(lambda: jax.random.key_data(
                    jax.random.wrap_key_data(jnp.zeros((2,), jnp.uint32), impl=e["key_impl"])))
                shape, dtype = shape + tuple(data.shape), data.dtype
            abstract[f"{i:05d}"] = jax.ShapeDtypeStruct(shape, jnp.dtype(dtype), sharding=dev)
        try:
            flat = ck._mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))["state"]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"{where}: state arrays are unreadable ({type(e).__name__}: {e})") from e
        keys = sorted(abstract)
        sums = _checksums([flat[k] for k in keys])
        leaves = {}
        for k, e, got in zip(keys, manifest, sums):
            if "checksum" in e and int(got) != int(e["checksum"]):
                raise CheckpointError(f"{where}: array {e['path']} is corrupt (checksum mismatch)")
            if "key_impl" not in e:
                leaves[e["path"]] = flat[k]
    finally:
        ck.close()
    return side, where, leaves


def load_params(directory: str | os.PathLike, model: Any, filter: Any = None, step: Optional[int] = None) -> dict:
    """Load the model variables selected by ``filter`` (default ``nnx.Param``) from a saved
    train state into ``model`` in place, matching by module path; returns the side car.

    For starting a stage from a previous stage's checkpoint: the previous stage may have
    split trainable / frozen parameters differently (``params/...`` and ``rest/...`` are
    both searched) and its optimiser state is ignored.  Every selected variable of ``model``
    must be in the checkpoint with the same shape and dtype, else :class:`CheckpointError`.
    """
    from flax import nnx

    filter = nnx.Param if filter is None else filter
    side, where, leaves = read_leaves(directory, step)
    by_path = {}
    for path, x in leaves.items():
        head, _, rest_path = path.partition("/")
        if head in ("params", "rest"):
            by_path[rest_path] = x
    target = nnx.state(model, filter)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    if not leaves:
        raise ValueError("load_params: the filter selects no variables of the model")
    new = []
    for path, x in leaves:
        name = _path_str(path)
        if name not in by_path:
            raise CheckpointError(f"{where}: model variable {name} is not in the checkpoint")
        y = by_path[name]
        if tuple(y.shape) != tuple(np.shape(x)) or y.dtype != x.dtype:
            raise CheckpointError(f"{where}: model variable {name} has shape {tuple(np.shape(x))} {x.dtype}, "
                                  f"the checkpoint has {tuple(y.shape)} {y.dtype}")
        new.append(y)
    nnx.update(model, jax.tree_util.tree_unflatten(treedef, new))
    return side
