"""The training runner: data, jitted steps, metrics log, progress line, NaN guard, checkpoints, resume.

``train(model, loss_fn, batches, cfg, trainable_filter, run_dir, resume=..., meta=...)``

* Data is deterministic: the batch of step ``s`` is ``batches(s, fold_in(data_key, s))`` with
  ``data_key`` derived from ``cfg.seed`` (or the ``s``-th item of an iterator, the first
  ``start`` items being skipped on resume), so a resumed run sees the same batches.
* ``run_dir/metrics.jsonl`` gets one JSON line per step (``{"kind": "train", "step": s,
  "time": unix_s, <metric>: value, ...}``) and one per evaluation (``"kind": "eval"``).
  On resume, lines of steps ``>= start`` (written by the interrupted run after its last
  checkpoint) are dropped, so the log holds each step once; so is a last line cut by a kill,
  while any other unparsable line is an error naming it.  A fresh run into a folder whose
  log has no checkpoint (an earlier attempt) keeps that log as ``metrics.jsonl.1`` (``.2``, ...).
* Prefetch: ``prefetch`` worker threads prepare the batches of the next steps (and put them on
  the devices) while the current step runs; they are handed out in step order, so the data
  are the same as without prefetch (``prefetch=0``: each batch is made in the loop).  An
  iterator source gets one worker (its items stay in order).
* NaN guard: every step's metrics are fetched to the host (one small ``device_get`` of a
  dict of scalars), so the host waits for each step to finish before it dispatches the next
  one; the prefetched batches keep the batch preparation off that critical path.  A non-finite
  loss term, metric or gradient norm raises :class:`NonFiniteError`; the jitted step has
  already refused the update (the state is the last good one) and no checkpoint is written
  for it, so the last good checkpoint on disk stays the latest.
* Checkpoints: ``run_dir/checkpoints`` (orbax, see :mod:`.checkpoint`) every
  ``cfg.save_every`` steps and at the end, ``cfg.keep`` kept; pending saves are waited for
  before returning or raising.  The checkpoint is labelled with the number of completed
  steps (a checkpoint ``k`` resumes at batch ``k``).
* Progress: "compiling the train step with the first batch ... N s" for the first step, then
  a line on stderr every ``cfg.log_every`` steps (step, loss, steps/s, ETA);
  TensorBoard is not used (no extra dependency).
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import json
import math
import os
import sys
import time
from typing import Any, Callable, Iterable, Iterator, Optional, Union

import jax
import numpy as np
from flax import nnx
from jax.sharding import Mesh

from .checkpoint import Checkpointer, CheckpointError
from .optim import TrainConfig, lr_schedule, make_optimizer
from .step import LossFn, TrainState, init_train_state, make_mesh, make_train_step, merge_model, shard_batch

BatchFn = Callable[[int, jax.Array], Any]


class NonFiniteError(FloatingPointError):
    """A training step produced a NaN / Inf loss term, metric or gradient norm.

    Attributes: ``step`` (0-based index of the offending step), ``terms`` (names of the
    non-finite entries, ``"grad norm"`` for the gradient), ``metrics`` (the step's values).
    """

    def __init__(self, step: int, terms: list[str], metrics: dict, detail: str = ""):
        self.step, self.terms, self.metrics = step, terms, metrics
        super().__init__(f"non-finite value at step {step}: {', '.join(terms)} "
                         f"({_fmt_metrics(metrics)}); the update was not applied{detail}")


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns.

    model: the input model, updated in place to the final parameters; state / graphdef: the
    final :class:`TrainState` and its graphdef; history: the train records of the steps run
    in this call (dicts of floats, with ``step``); evals: the evaluation records;
    start_step / end_step: the step the call started at (0, or the resumed step) and ended at.
    """

    model: nnx.Module
    state: TrainState
    graphdef: Any
    history: list[dict]
    evals: list[dict]
    start_step: int
    end_step: int


def _fmt_metrics(m: dict) -> str:
    return ", ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in m.items())


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # "nan", "inf", "-inf": keeps the file strict JSON
    return v


def _host_metrics(m: dict) -> dict:
    out = {}
    for k, v in m.items():
        a = np.asarray(v)
        out[k] = bool(a) if a.dtype == np.bool_ else float(a)
    return out


def _nonfinite_terms(m: dict) -> list[str]:
    bad = [k for k, v in m.items() if isinstance(v, float) and not math.isfinite(v) and k not in ("loss", "grad_norm")]
    if not bad and isinstance(m.get("loss"), float) and not math.isfinite(m["loss"]):
        bad = ["loss"]
    if not bad and isinstance(m.get("grad_norm"), float) and not math.isfinite(m["grad_norm"]):
        bad = ["grad norm"]
    return bad or ["finite flag"]


def _fmt_time(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}h{m:02d}m{sec:02d}s" if h else (f"{m}m{sec:02d}s" if m else f"{sec}s")


class _Progress:
    """A single-line progress report on stderr: step, loss, rate and ETA (first step = compile, excluded)."""

    def __init__(self, name: str, start: int, total: int, every: int, enabled: bool):
        self.name, self.start, self.total, self.every, self.enabled = name, start, total, every, enabled
        self.t_first: Optional[float] = None
        self.t_begin: Optional[float] = None
        self.n_after_first = 0

    def begin(self) -> None:
        """Say that the first step compiles (it can take minutes on a CPU); ``update`` adds its time."""
        self.t_begin = time.perf_counter()
        if self.enabled and self.start < self.total:
            print(f"[{self.name}] compiling the train step with the first batch ...", end="", file=sys.stderr,
                  flush=True)

    def update(self, step: int, m: dict) -> None:
        now = time.perf_counter()
        if self.t_first is None:
            self.t_first = now
            if self.enabled and self.t_begin is not None:
                print(f" {now - self.t_begin:.1f} s (compile and first step)", file=sys.stderr, flush=True)
        else:
            self.n_after_first += 1
        done = step + 1
        if not self.enabled or (done % self.every and done != self.total):
            return
        rate = self.n_after_first / (now - self.t_first) if self.n_after_first and now > self.t_first else float("nan")
        eta = (self.total - done) / rate if rate and math.isfinite(rate) and rate > 0 else float("nan")
        pct = 100.0 * done / self.total
        print(f"[{self.name}] step {done}/{self.total} ({pct:5.1f}%) loss {m.get('loss', float('nan')):.5g} "
              f"| {rate:.2f} it/s | ETA {_fmt_time(eta)}", file=sys.stderr, flush=True)


def _batch_source(batches: Union[BatchFn, Iterable], seed: int, start: int) -> Callable[[int], Any]:
    if callable(batches) and not hasattr(batches, "__next__"):
        data_key = jax.random.fold_in(jax.random.key(seed), 0)
        return lambda s: batches(s, jax.random.fold_in(data_key, s))
    it: Iterator = iter(batches)
    for _ in range(start):
        next(it)
    return lambda s: next(it)


class _Prefetcher:
    """``make(s)`` for ``s`` in ``[start, stop)``, computed ahead by ``workers`` threads (at most
    ``workers + 1`` in flight) and returned strictly in step order by ``get(s)``.

    ``workers=0`` computes each item on the calling thread.  An exception of ``make`` is raised by the
    ``get`` of its step.  ``close()`` cancels what has not started and does not wait for the rest."""

    def __init__(self, make: Callable[[int], Any], start: int, stop: int, workers: int):
        self._make, self._stop, self._next = make, stop, start
        self._depth = workers + 1
        self._pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="batch") if workers else None
        self._pending: collections.deque = collections.deque()
        self._fill()

    def _fill(self) -> None:
        while self._pool is not None and len(self._pending) < self._depth and self._next < self._stop:
            self._pending.append((self._next, self._pool.submit(self._make, self._next)))
            self._next += 1

    def get(self, s: int) -> Any:
        if self._pool is None:
            return self._make(s)
        if not self._pending or self._pending[0][0] != s:
            raise RuntimeError(f"batch of step {s} requested out of order (next prepared: "
                               f"{self._pending[0][0] if self._pending else None})")
        _, fut = self._pending.popleft()
        self._fill()
        return fut.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pending.clear()


def _rewrite_metrics(path: str, start: int) -> None:
    """Keep only the records of steps < ``start`` (atomic replace).

    A last line without its newline that does not parse (cut by a kill) is dropped; any other
    line that is not a JSON record raises ValueError naming the file and the line number."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        lines = f.readlines()
    kept = []
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
            step = int(rec.get("step", -1))
        except (json.JSONDecodeError, AttributeError, TypeError, ValueError) as e:
            if i == len(lines) - 1 and not raw.endswith("\n"):
                continue  # the last line, cut by the kill
            raise ValueError(f"{path} line {i + 1} is not a JSON record ({type(e).__name__}: {e}): "
                             f"{line[:80]!r}; fix or remove that line, then resume again") from e
        if step < start:
            kept.append(line)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.writelines(x + "\n" for x in kept)
    os.replace(tmp, path)


def _keep_old_log(path: str, name: str) -> None:
    """Move the log of an earlier attempt that never checkpointed to ``path.N`` (the first free
    ``N = 1, 2, ...``: numbered oldest first), saying so on stderr; an empty log is removed."""
    if not os.path.exists(path):
        return
    if os.path.getsize(path) == 0:
        os.remove(path)
        return
    n = 1
    while os.path.exists(f"{path}.{n}"):
        n += 1
    os.replace(path, f"{path}.{n}")
    print(f"[{name}] {path} of an earlier attempt without a checkpoint was kept as {path}.{n}; the new run "
          "starts a fresh log", file=sys.stderr, flush=True)


def existing_steps(ckpt_dir: str | os.PathLike) -> list[int]:
    """Finalised checkpoint steps in ``ckpt_dir`` ([] if the directory does not exist)."""
    if not os.path.isdir(ckpt_dir):
        return []
    reader = Checkpointer(ckpt_dir, read_only=True)
    try:
        return reader.all_steps()
    finally:
        reader.close()


def read_metrics(run_dir: str | os.PathLike, kind: str = "train") -> list[dict]:
    """The records of ``run_dir/metrics.jsonl`` of the given kind (``train`` / ``eval``), in order."""
    path = os.path.join(os.fspath(run_dir), "metrics.jsonl")
    out = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                rec = json.loads(line)
                if rec.get("kind") == kind:
                    out.append(rec)
    return out


def train(model: nnx.Module, loss_fn: LossFn, batches: Union[BatchFn, Iterable], cfg: TrainConfig,
          trainable_filter, run_dir: str | os.PathLike, *, resume: bool = False, meta: Optional[dict] = None,
          mesh: Optional[Mesh] = None, with_key: bool = False,
          eval_fn: Optional[Callable[[nnx.Module, int], dict]] = None,
          callback: Optional[Callable[[int, dict], None]] = None, progress: bool = True,
          name: str = "train", prefetch: int = 3) -> TrainResult:
    """Train ``model`` for ``cfg.num_steps`` optimiser steps (continuing from the latest
    checkpoint of ``run_dir`` if ``resume``).

    loss_fn: ``(model, batch, step) -> (loss, metrics)`` (``+ key`` with ``with_key``);
    batches: ``fn(step, key) -> batch`` (deterministic in its arguments) or an iterable;
    trainable_filter: nnx filter of the trained parameters (the rest stays bit-identical);
    meta: JSON-able dict saved with every checkpoint (e.g. policy config, tokenizer) and,
    on resume, required to equal the saved one; eval_fn: ``(model, step) -> dict of floats``
    run every ``cfg.eval_every`` steps (if > 0) and at the end; callback: ``(step, metrics)``
    after each step (host floats); prefetch: worker threads preparing the next batches (0: none;
    the batches are the same either way).

    Raises :class:`CheckpointError` (resume without a usable checkpoint, config mismatch, or
    a fresh run into a ``run_dir`` that already holds checkpoints -- nothing is overwritten),
    :class:`NonFiniteError`, :class:`~.checkpoint.DiskFullError` (naming the last good step) and
    ValueError for a corrupt line of the log on resume.
    """
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"cfg must be a TrainConfig, got {type(cfg).__name__}")
    if not isinstance(model, nnx.Module):
        raise ValueError(f"model must be an nnx.Module, got {type(model).__name__}")
    if isinstance(prefetch, bool) or not isinstance(prefetch, int) or prefetch < 0:
        raise ValueError(f"prefetch must be an int >= 0 (worker threads), got {prefetch!r}")
    mesh = make_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    if cfg.batch_size % n_dev:
        raise ValueError(f"batch_size={cfg.batch_size} is not divisible by the {n_dev} devices of the mesh")
    run_dir = os.path.abspath(os.fspath(run_dir))
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    metrics_path = os.path.join(run_dir, "metrics.jsonl")
    meta = dict(meta or {})

    tx = make_optimizer(cfg)
    graphdef, state = init_train_state(model, tx, trainable_filter, jax.random.fold_in(jax.random.key(cfg.seed), 1),
                                       mesh)
    has_ckpt = bool(existing_steps(ckpt_dir))
    if resume:
        if not has_ckpt:
            raise CheckpointError(f"resume requested but no checkpoint found in {ckpt_dir}")
        reader = Checkpointer(ckpt_dir, read_only=True)
        try:
            state, _ = reader.restore(state, train_config=cfg, meta=meta)
        finally:
            reader.close()
    elif has_ckpt:
        raise CheckpointError(f"{ckpt_dir} already holds checkpoints; pass resume=True to continue that run or use "
                              "a new run_dir (nothing was overwritten)")
    start = int(jax.device_get(state.step))
    if start > cfg.num_steps:
        raise CheckpointError(f"checkpoint in {ckpt_dir} is at step {start}, beyond num_steps={cfg.num_steps}")

    os.makedirs(run_dir, exist_ok=True)
    if resume:
        _rewrite_metrics(metrics_path, start)
    else:
        _keep_old_log(metrics_path, name)  # a previous attempt that never checkpointed
    with open(os.path.join(run_dir, "train_config.json"), "w") as f:
        json.dump({"train_config": cfg.to_dict(), "meta": meta}, f, indent=1, sort_keys=True, default=str)

    step_fn = make_train_step(graphdef, loss_fn, tx, trainable_filter, mesh, lr_fn=lr_schedule(cfg),
                              with_key=with_key)
    get_batch = _batch_source(batches, cfg.seed, start)
    workers = prefetch if callable(batches) and not hasattr(batches, "__next__") else min(prefetch, 1)
    feed = _Prefetcher(lambda s: shard_batch(get_batch(s), mesh), start, cfg.num_steps, workers)
    ckpt = Checkpointer(ckpt_dir, keep=cfg.keep, save_every=cfg.save_every)
    bar = _Progress(name, start, cfg.num_steps, cfg.log_every, progress)
    history, evals = [], []

    def run_eval(step_done: int) -> None:
        if eval_fn is None:
            return
        res = {k: float(v) for k, v in eval_fn(merge_model(graphdef, state), step_done).items()}
        rec = {"kind": "eval", "step": step_done - 1, "time": time.time(), **res}
        evals.append(rec)
        log.write(json.dumps({k: _json_value(v) for k, v in rec.items()}) + "\n")
        log.flush()
        if progress:
            print(f"[{name}] eval @ {step_done}: {_fmt_metrics(res)}", file=sys.stderr, flush=True)

    try:
        with open(metrics_path, "a") as log:
            bar.begin()
            for s in range(start, cfg.num_steps):
                batch = feed.get(s)
                state, m = step_fn(state, batch)
                m = _host_metrics(jax.device_get(m))
                rec = {"kind": "train", "step": s, "time": time.time(), **m}
                log.write(json.dumps({k: _json_value(v) for k, v in rec.items()}) + "\n")
                log.flush()
                if not m["finite"]:
                    latest = ckpt.latest_step()
                    where = f"; last good checkpoint: step {latest} in {ckpt_dir}" if latest is not None else \
                        "; no checkpoint was saved yet"
                    raise NonFiniteError(s, _nonfinite_terms(m), {k: v for k, v in m.items() if k != "finite"},
                                         where)
                history.append({k: v for k, v in rec.items() if k != "kind"})
                done = s + 1
                ckpt.save(state, step=done, train_config=cfg, meta=meta)
                bar.update(s, m)
                if eval_fn is not None and cfg.eval_every and done % cfg.eval_every == 0 and done != cfg.num_steps:
                    run_eval(done)
                if callback is not None:
                    callback(s, m)
            end = int(jax.device_get(state.step))
            if ckpt.latest_step() != end:
                ckpt.save(state, step=end, train_config=cfg, meta=meta, force=True)
            run_eval(end)
    finally:
        feed.close()
        ckpt.close()
        # The state is always the last good one (a non-finite step is not applied).
        nnx.update(model, state.params, state.rest)
    return TrainResult(model=model, state=state, graphdef=graphdef, history=history, evals=evals, start_step=start,
                       end_step=int(jax.device_get(state.step)))
