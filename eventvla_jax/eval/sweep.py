"""Evaluation sweeps: N trials of every task of one env under several levels, in fixed-size batches.

Episode keys depend only on ``(seed, task index, trial)`` -- ``fold_in(fold_in(PRNGKey(seed), task), trial)``
-- and are shared by every level (paired design), so results do not depend on the batch size
or order and reproduce exactly from the same checkpoint and seed.  Every batch has the same
size ``E = batch_envs`` (the last one padded by repeating its first episode; padded episodes are
not counted), so one compiled :class:`~eventvla_jax.eval.rollout.Rollout` serves the whole sweep.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Optional, Sequence, TextIO

import jax
import numpy as np

from ..pipeline.compile_cache import CompileTime, timed_compile
from ..sim.env import PHASES, failure_phase
from .rollout import Rollout, as_levels

__all__ = ["SuiteCounts", "CompileTime", "trial_keys", "sweep_episodes", "run_suite", "precompile",
           "precompile_many"]


@dataclasses.dataclass
class SuiteCounts:
    """Per-level, per-task outcome of a sweep.

    levels: level names; tasks: task indices evaluated; successes / trials / nonfinite:
    (L, T) int64 counts; mean_steps: (L, T) float64 mean control steps per episode;
    phases: (L, T, len(PHASES)) int64 episodes per phase (:data:`eventvla_jax.sim.env.PHASES`:
    success or how far a failed episode got);
    frames: the ``RolloutResult.frames`` of the first batch (None without video), host arrays;
    outcomes: (L, T, trials) bool, episode ``j`` of task ``tasks[t]`` solved at level ``l`` (the paired
    record: episode keys depend on seed, task and trial only, so every level and every method of a
    sweep meets the same start states; :func:`eventvla_jax.eval.stats.paired_difference`).
    """

    levels: list
    tasks: list
    successes: np.ndarray
    trials: np.ndarray
    nonfinite: np.ndarray
    mean_steps: np.ndarray
    phases: Optional[np.ndarray] = None
    frames: Optional[dict] = None
    outcomes: Optional[np.ndarray] = None

    def totals(self) -> dict:
        """``{level: (successes, n)}`` pooled over the tasks."""
        return {lv: (int(self.successes[i].sum()), int(self.trials[i].sum())) for i, lv in enumerate(self.levels)}

    def phase_counts(self, env_names: Sequence[str]) -> dict:
        """``{level: {task name: {phase: episodes}}}`` (phases with at least one episode); ``env_names``:
        the env's task names, indexed by ``tasks``."""
        return {lv: {env_names[t]: {PHASES[k]: int(self.phases[i, j, k]) for k in range(len(PHASES))
                                    if self.phases[i, j, k]}
                     for j, t in enumerate(self.tasks)} for i, lv in enumerate(self.levels)}

    def outcome_strings(self, env_names: Sequence[str]) -> dict:
        """``{level: {task name: "0110..."}}``: each task's episodes by trial index, "1" = solved (the
        compact JSON form of ``outcomes``)."""
        return {lv: {env_names[t]: "".join("1" if v else "0" for v in self.outcomes[i, j])
                     for j, t in enumerate(self.tasks)} for i, lv in enumerate(self.levels)}


def trial_keys(seed: int, tasks: Sequence[int], trials: int) -> tuple[np.ndarray, np.ndarray]:
    """Episodes of a sweep: ``(task index (N,) int32, key (N, 2) uint32)`` for every task x trial."""
    base = jax.random.PRNGKey(int(seed))
    t_idx = np.repeat(np.asarray(tasks, np.int32), trials)
    j_idx = np.tile(np.arange(trials, dtype=np.int32), len(tasks))
    keys = jax.vmap(lambda t, j: jax.random.fold_in(jax.random.fold_in(base, t), j))(t_idx, j_idx)
    return t_idx, np.asarray(keys)


def sweep_episodes(seed: int, tasks: Sequence[int], trials: int, key_ids: Optional[Sequence[int]] = None, *,
                   num_tasks: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
    """``(env task index (N,) int32, key (N, 2) uint32)`` of every task x trial of ``tasks`` (env
    indices).  key_ids: the suite-level index of each env task (an env of a subset of a suite):
    keys are those of :func:`trial_keys` for the suite indices, so a task's episodes start alike
    in its subset scene and in the shared one.  ValueError unless key_ids gives ``num_tasks``
    distinct indices."""
    if key_ids is None:
        return trial_keys(seed, tasks, trials)
    key_ids = [int(k) for k in key_ids]
    if (num_tasks is not None and len(key_ids) != num_tasks) or len(set(key_ids)) != len(key_ids):
        raise ValueError(f"key_ids must give {num_tasks} distinct suite indices (one per env task), got {key_ids}")
    _, keys = trial_keys(seed, [key_ids[t] for t in tasks], trials)
    return np.repeat(np.asarray(tasks, np.int32), trials), keys


def _progress(out: Optional[TextIO], name: str, done: int, total: int, t0: float) -> None:
    if out is None:
        return
    el = time.time() - t0
    if done:
        rate = done / el if el > 0 else float("inf")
        tail = f"{rate:.2f} episodes/s, ETA {el / done * (total - done):6.1f} s"
    else:
        tail = "rate and ETA after the first batch"
    out.write(f"\r{name}: {done}/{total} episodes, {el:6.1f} s elapsed, {tail}")
    if done == total:
        out.write("\n")
    out.flush()


def run_suite(ro: Rollout, params, levels: Sequence[str], *, trials: int, seed: int, batch_envs: int,
              tasks: Optional[Sequence[int]] = None, key_ids: Optional[Sequence[int]] = None, name: str = "eval",
              progress: Optional[TextIO] = sys.stderr) -> SuiteCounts:
    """Run ``trials`` episodes of each task (default: all of ``ro.env``) under every level.

    key_ids: the suite-level index of each of ``ro.env``'s tasks, for an env of a subset of a
    suite's tasks (``make_suite_env(suite, tasks=...)``): episodes are keyed by it, so they start
    as in the shared scene's sweep (default: the env's own indices).
    Validates names and sizes before anything runs; says on ``progress`` when the first batch compiles the
    rollout (and how long compile and first batch took), then prints a progress line with rate and ETA
    (None: silent)."""
    levels = list(levels)
    lv = as_levels(levels)  # unknown names -> ValueError
    ro.check_params(params)
    if not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials must be an int >= 1, got {trials!r}")
    if not isinstance(batch_envs, int) or batch_envs < 1:
        raise ValueError(f"batch_envs must be an int >= 1, got {batch_envs!r}")
    tasks = list(range(ro.env.num_tasks)) if tasks is None else [int(t) for t in tasks]
    if not tasks or min(tasks) < 0 or max(tasks) >= ro.env.num_tasks:
        raise ValueError(f"tasks must be indices in [0, {ro.env.num_tasks}), got {tasks}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks must be distinct, got {tasks}")
    t_idx, keys = sweep_episodes(seed, tasks, trials, key_ids, num_tasks=ro.env.num_tasks)
    n, n_lv = len(t_idx), len(levels)
    col_of = np.full(ro.env.num_tasks, -1, np.int64)
    col_of[np.asarray(tasks)] = np.arange(len(tasks))  # env task index -> column of the counts
    bad = np.zeros((n_lv, len(tasks)), np.int64)
    steps = np.zeros((n_lv, len(tasks)), np.float64)
    phases = np.zeros((n_lv, len(tasks), len(PHASES)), np.int64)
    outcomes = np.zeros((n_lv, len(tasks), trials), bool)
    trial_of = np.tile(np.arange(trials), len(tasks))  # sweep_episodes order: task-major, trial-minor
    frames = None
    compiling = progress is not None and not isinstance(ro.fn, jax.stages.Compiled) and ro.fn._cache_size() == 0
    if compiling:  # the first batch compiles the episode: say so, it can take minutes on a CPU
        progress.write(f"{name}: compiling the rollout ({n_lv} levels x {batch_envs} envs x {ro.steps} steps) "
                       "with the first batch ...")
        progress.flush()
    t0 = time.time()
    if not compiling:
        _progress(progress, name, 0, n, t0)
    for start in range(0, n, batch_envs):
        sel = np.arange(start, min(start + batch_envs, n))
        real = len(sel)
        sel = np.concatenate([sel, np.full(batch_envs - real, sel[0])])
        kk = np.broadcast_to(keys[sel][None], (n_lv,) + keys[sel].shape)
        res = jax.device_get(ro(params, kk, t_idx[sel], lv))
        ph = failure_phase(res.success, res.reached, res.lifted, ro.env.has_probe[t_idx[sel]][None])  # (L, E)
        # accumulate the real (unpadded) episodes per (level, task column), vectorised over the batch
        lv_i = np.repeat(np.arange(n_lv), real)  # (L * real,) level of each (level, episode)
        col_i = np.tile(col_of[t_idx[sel[:real]]], n_lv)
        np.add.at(phases, (lv_i, col_i, np.asarray(ph)[:, :real].reshape(-1)), 1)
        np.add.at(bad, (lv_i, col_i), np.asarray(res.nonfinite)[:, :real].reshape(-1).astype(np.int64))
        np.add.at(steps, (lv_i, col_i), np.asarray(res.steps)[:, :real].reshape(-1).astype(np.float64))
        outcomes[lv_i, col_i, np.tile(trial_of[sel[:real]], n_lv)] = np.asarray(res.success)[:, :real].reshape(-1)
        if frames is None and res.frames is not None:
            frames = res.frames
        if compiling and start == 0:
            progress.write(f" {time.time() - t0:.1f} s (compile and first batch)\n")
        _progress(progress, name, start + real, n, t0)
    # every task ran `trials` episodes; the successes are the recorded outcomes
    cnt = np.full((n_lv, len(tasks)), trials, np.int64)
    return SuiteCounts(levels=levels, tasks=tasks, successes=outcomes.sum(-1).astype(np.int64), trials=cnt,
                       nonfinite=bad, mean_steps=steps / cnt, phases=phases, frames=frames, outcomes=outcomes)


def precompile(ro: Rollout, params, levels: Sequence[str], batch_envs: int) -> CompileTime:
    """Compile ``ro``'s jitted episode ahead of time for ``len(levels)`` levels x ``batch_envs``
    envs (the shapes :func:`run_suite` calls it with) and install the executable as ``ro.fn``.

    Returns the seconds spent tracing, lowering and compiling (:class:`CompileTime`).  A later call with
    other shapes raises (an AOT executable does not retrace), so use the same ``levels`` / ``batch_envs``."""
    ro.check_params(params)
    lv = as_levels(list(levels))
    if not isinstance(batch_envs, int) or batch_envs < 1:
        raise ValueError(f"batch_envs must be an int >= 1, got {batch_envs!r}")
    keys = jax.ShapeDtypeStruct((len(levels), batch_envs, 2), np.uint32)
    tasks = jax.ShapeDtypeStruct((batch_envs,), np.int32)
    ro.fn, took = timed_compile(ro.fn, params, keys, tasks, lv)
    return took


def precompile_many(jobs: Sequence[tuple], *, threads: int = 4) -> tuple[list, float]:
    """:func:`precompile` several rollouts, ``threads`` at a time (XLA compiles outside the GIL,
    so suites of a sweep compile concurrently on a many-core host; tracing holds it).

    jobs: ``(ro, params, levels, batch_envs)`` tuples.  Returns ``(CompileTime per job, wall seconds)``;
    the per-job times overlap when ``threads > 1``.  The first failure is re-raised."""
    if not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an int >= 1, got {threads!r}")
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, min(threads, len(jobs)))) as pool:
        each = list(pool.map(lambda j: precompile(*j), jobs))
    return each, time.perf_counter() - t0
