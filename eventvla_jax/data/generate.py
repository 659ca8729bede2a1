"""Expert demonstrations generated on device, written as :mod:`.demos` shards.

:func:`generate_demos` runs a suite's scripted expert in the suite env, one ``jit`` of ``vmap``
over ``batch_envs`` episodes of ``lax.scan`` over the suite horizon, and records per control
step the clean RGB (uint8), the newest event map(s), proprio (8,) and the action (7,) taken.
An episode is kept if its task succeeded; its sample rows (``anchor``) are the steps up to the
success minus no-op steps (:func:`keep_mask`).  Seeds are a hash of (seed, suite, task, attempt)
(:func:`episode_seed`); one shard per task and batch, written atomically, so a run resumes.

The full description (what is recorded, the no-op rule, seeds and batches, resuming, split
scenes, provenance) is ``docs/demo_generation.md``.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import re
import shutil
import sys
import time
from pathlib import Path
from typing import Optional, Sequence, TextIO

import jax
import jax.numpy as jnp
import numpy as np

from ..events.source import DEFAULT_EVENT_SOURCES, DVS_PREI
from .demos import (EVENT_ENCODINGS, EVENT_FIELDS, READABLE_SCHEMAS, DemoFormatError, ShardWriter, check_event_dtype,
                    check_event_provenance, open_shard, shard_event_provenance, shard_event_sources)
from ..sim import expert as expert_lib
from ..sim import tasks as tasks_lib
from ..pipeline.lock import pid_alive
from ..sim.env import EnvConfig, _check_sources

__all__ = ["generate_demos", "episode_seed", "keep_mask", "rollout_batch", "DemoGenerationError",
           "NOOP_ACTION_EPS", "NOOP_GRIPPER_EPS", "NOOP_MOTION_EPS"]

NOOP_ACTION_EPS = 1e-4  # L2 norm of the motion part a[:6] (normalised action units)
NOOP_GRIPPER_EPS = 1e-4  # change of the gripper command a[6]
NOOP_MOTION_EPS = 1e-4  # largest proprio change over the step (m, rad)
GRIPPER_OPEN = -1.0  # gripper command of the wait steps (and before the first step)

_SHARD_RE = re.compile(r"^shard_(\d{5})$")
_TMP_RE = re.compile(r"^shard_\d{5}\.tmp-(\d+)$")


class DemoGenerationError(RuntimeError):
    """A task could not collect its demos within its attempt budget (names the task(s))."""


# ----------------------------------------------------------------------------- pure pieces


def episode_seed(seed: int, suite: str, task: str, attempt: int) -> int:
    """Deterministic episode seed in [0, 2**31) of attempt ``attempt`` of ``suite``/``task``."""
    msg = f"eventvla-demos/{suite}/{task}/{int(seed)}/{int(attempt)}".encode()
    return int.from_bytes(hashlib.blake2b(msg, digest_size=8).digest(), "little") & 0x7FFFFFFF


def keep_mask(action, proprio, proprio_next, success, wait_steps: int = tasks_lib.WAIT_STEPS):
    """Rows of one recorded episode that go into a demo (docs/demo_generation.md).

    action (T, 7), proprio (T, 8), proprio_next (T, 8) (proprio after step t), success (T,) bool
    (after step t) -> ``(keep (T,) bool, ok () bool)``; ``ok``: the task succeeded and at least
    one row is kept.  Pure ``jnp`` (vmap it for batches).
    """
    action = jnp.asarray(action, jnp.float32)
    n = action.shape[0]
    t = jnp.arange(n)
    prev_grip = jnp.concatenate([jnp.full((1,), GRIPPER_OPEN, jnp.float32), action[:-1, 6]])
    still = jnp.linalg.norm(action[:, :6], axis=-1) < NOOP_ACTION_EPS
    same_grip = jnp.abs(action[:, 6] - prev_grip) < NOOP_GRIPPER_EPS
    unmoved = jnp.max(jnp.abs(jnp.asarray(proprio_next) - jnp.asarray(proprio)), axis=-1) < NOOP_MOTION_EPS
    noop = still & same_grip & unmoved
    success = jnp.asarray(success, bool)
    solved = jnp.any(success)
    first = jnp.argmax(success)
    keep = solved & (t >= wait_steps) & (t <= first) & ~noop
    return keep, jnp.any(keep)


def _to_u8(x):
    return jnp.round(jnp.clip(x, 0.0, 1.0) * 255.0).astype(jnp.uint8)


_RANGE_TOL = 1e-6  # event maps outside [-tol, 1 + tol] (or NaN) are refused, not clipped silently


def _out_of_range(x):
    """(B,) int32: values of the (B, ...) float maps outside [0, 1] beyond ``_RANGE_TOL``, or NaN."""
    ok = (x >= -_RANGE_TOL) & (x <= 1.0 + _RANGE_TOL)
    return jnp.sum(~ok, axis=tuple(range(1, x.ndim)), dtype=jnp.int32)


def _encode_events(x, event_dtype: str):
    """(..., H, W, C) float32 maps in [0, 1] -> uint8 ``round(255 x)`` ('uint8') or float16 ('float16')."""
    return _to_u8(x) if event_dtype == "uint8" else x.astype(jnp.float16)


class _Collector:
    """The suite env + expert and the jitted batch program ``(seeds (B,), tasks (B,)) -> records``.

    One ``jit``: ``vmap``-ed reset, then ``lax.scan`` over the horizon whose body runs the
    ``vmap``-ed expert and env step; once every episode of the batch is done (done states are
    frozen by ``Env.step``) a ``lax.cond`` on that scalar skips the physics, so the records are
    the same as without skipping."""

    def __init__(self, suite: str, cfg: EnvConfig, event_source=None, extra_event_sources: tuple = (),
                 event_dtype: str = "uint8", tasks: Optional[tuple] = None):
        self.event_dtype = event_dtype
        self.env = tasks_lib.make_suite_env(suite, cfg, tasks=tasks)  # tasks: a task group's scene (None: shared)
        if event_source is not None or extra_event_sources:
            self.env = self.env.with_event_source(event_source, dict(extra_event_sources))
        self.extra = tuple(k for k, _ in extra_event_sources)
        self.expert = expert_lib.make_expert(self.env, suite, tasks=tasks)
        self.steps = tasks_lib.suite_horizon(suite)
        self.with_wrist = bool(cfg.render_wrist)
        self.fn = jax.jit(self._batch)

    def _batch(self, seeds, task_ids):
        env, ex = self.env, self.expert
        st = jax.vmap(env.reset)(jax.vmap(jax.random.PRNGKey)(seeds), task_ids)
        es = jax.vmap(ex.init)(st)
        act, step = jax.vmap(ex.action), jax.vmap(env.step)

        def body(carry, _):
            st, es = carry
            a, es = act(es, st)
            nxt = jax.lax.cond(jnp.all(st.done), lambda s, _a: s, step, st, a)
            obs = st.obs
            rec = {"agentview": _to_u8(obs.get("rgb_clean", obs["rgb"])),
                   "prei": _encode_events(obs["prei"][:, -1], self.event_dtype),
                   "proprio": obs["proprio"], "action": jnp.clip(a, -1.0, 1.0),
                   "proprio_next": nxt.obs["proprio"], "success": nxt.success}
            if self.with_wrist:
                rec["wrist"] = _to_u8(obs.get("wrist_clean", obs["wrist"]))
            bad = _out_of_range(obs["prei"][:, -1])
            for k in self.extra:
                rec[k] = _encode_events(obs[k][:, -1], self.event_dtype)
                bad = bad + _out_of_range(obs[k][:, -1])
            rec["events_out_of_range"] = bad
            return (nxt, es), rec

        _, rec = jax.lax.scan(body, (st, es), None, length=self.steps)  # leaves (T, B, ...)
        rec["keep"], rec["ok"] = jax.vmap(keep_mask, in_axes=1)(rec["action"], rec["proprio"],
                                                               rec.pop("proprio_next"), rec["success"])
        return rec

    def __call__(self, seeds, task_ids) -> dict:
        """Host arrays, batch first (see :func:`rollout_batch`); one device-to-host transfer."""
        seeds = jnp.asarray(np.asarray(seeds, np.int64).astype(np.int32))
        out = jax.device_get(self.fn(seeds, jnp.asarray(np.asarray(task_ids, np.int32))))
        bad = np.asarray(out.pop("events_out_of_range"))  # (T, B)
        if bad.any():
            t, b = (int(i[0]) for i in np.nonzero(bad))
            raise ValueError(f"event maps outside [0, 1] (or NaN): {int(bad.sum())} values, first at control step {t} "
                             f"of batch episode {b} (seed {int(np.asarray(seeds)[b])}); an event source must output "
                             "maps in [0, 1] — they are stored as round(255 x), not clipped silently")
        return {k: (v if k in ("keep", "ok") else np.swapaxes(v, 0, 1)) for k, v in out.items()}


@functools.lru_cache(maxsize=4)
def _collector(suite: str, cfg: EnvConfig, event_source=None, extra_event_sources: tuple = (),
               event_dtype: str = "uint8", tasks: Optional[tuple] = None) -> _Collector:
    return _Collector(suite, cfg, event_source, extra_event_sources, event_dtype, tasks)


def _get_collector(suite: str, cfg: EnvConfig, event_source, extras: tuple, event_dtype: str,
                   tasks: Optional[tuple] = None) -> _Collector:
    """The cached collector; the default-DVS uint8 one of the shared scene is keyed ``(suite, cfg)``
    alone (one cache entry); tasks: the suite indices of a task group's scene (None: the shared one)."""
    kw = {} if tasks is None else {"tasks": tuple(tasks)}
    if event_source is None and not extras:
        return (_collector(suite, cfg, **kw) if event_dtype == "uint8"
                else _collector(suite, cfg, event_dtype=event_dtype, **kw))
    return _collector(suite, cfg, event_source, extras, event_dtype=event_dtype, **kw)


def _check_sources_arg(cfg: EnvConfig, event_source, extra_event_sources) -> tuple:
    """Validate the event sources (the env's rules, plus: extra names are shard event fields); returns the
    extras as a sorted tuple of (field, source) (hashable)."""
    if extra_event_sources is not None and not isinstance(extra_event_sources, dict):
        raise ValueError(f"extra_event_sources must be None or a dict field -> EventSource, got "
                         f"{type(extra_event_sources).__name__}")
    extras = dict(extra_event_sources or {})
    bad = [k for k in extras if k not in EVENT_FIELDS or k == "prei"]
    if bad:
        raise ValueError(f"extra_event_sources keys must be shard event fields other than 'prei' "
                         f"({[f for f in EVENT_FIELDS if f != 'prei']}), got {bad}")
    _check_sources(cfg, event_source, extras)  # kinds, cfg and image-size compatibility (ValueError)
    return tuple(sorted(extras.items()))


def _event_sources_meta(event_source, extras: tuple) -> dict:
    return {"prei": DVS_PREI if event_source is None else event_source.kind, **{k: v.kind for k, v in extras}}


def _event_provenance_meta(cfg: EnvConfig, event_source, extras: tuple, given) -> dict:
    """``{event field: provenance dict}`` of this run (docs/demo_generation.md); ``given``: None or ``{field: str}``
    naming the checkpoint of learned sources."""
    if given is not None and not isinstance(given, dict):
        raise ValueError(f"event_provenance must be None or a dict event field -> checkpoint path (str), got "
                         f"{type(given).__name__}")
    given = dict(given or {})
    learned = {"prei": event_source, **dict(extras)}
    learned = {k: v for k, v in learned.items() if v is not None}
    bad = [k for k in given if k not in learned]
    if bad:
        raise ValueError(f"event_provenance names fields {bad} that no learned event source of this run produces "
                         f"(learned fields: {sorted(learned)})")
    bad = {k: v for k, v in given.items() if not isinstance(v, (str, os.PathLike))}
    if bad:
        raise ValueError(f"event_provenance values must be checkpoint paths (str), got {bad}")
    prov = {}
    if event_source is None:
        prov["prei"] = {"source": DVS_PREI, "dvs": dataclasses.asdict(cfg.dvs), "prei": dataclasses.asdict(cfg.prei),
                        "event_fps": cfg.event_fps, "low_light": cfg.low_light,
                        "low_light_events": cfg.low_light_events}
        if cfg.event_camera != "agentview":  # absent at the default: earlier shards' provenance still matches
            prov["prei"]["event_camera"] = cfg.event_camera
        if cfg.event_frames != "render":  # likewise
            prov["prei"]["event_frames"] = cfg.event_frames
    for k, src in learned.items():
        prov[k] = {"source": src.kind, "checkpoint": os.fspath(given[k]) if k in given else None,
                   "channels": int(src.channels), "history": int(src.history)}
    return check_event_provenance(prov, _event_sources_meta(event_source, extras))


def rollout_batch(suite: str, env_cfg: EnvConfig, seeds: Sequence[int], task_ids: Sequence[int], *,
                  event_source=None, extra_event_sources=None, event_dtype: str = "uint8") -> dict:
    """Run one batch of expert episodes (the program :func:`generate_demos` runs) -> host arrays.

    seeds (B,) episode seeds in [0, 2**31); task_ids (B,) task indices of ``suite``.  Returns
    ``agentview`` (B, T, H, W, 3) uint8, ``wrist`` likewise (if rendered), ``prei`` (B, T, H, W, C)
    uint8 ``round(255 x)`` (``event_dtype='uint8'``) or float16 (``'float16'``) (C = 3, or the learned
    ``event_source``'s channels), one (B, T, H, W, C) array of that dtype per extra event source,
    ``proprio`` (B, T, 8), ``action`` (B, T, 7) float32, ``success`` (B, T) bool (after each step),
    ``keep`` (B, T) bool and ``ok`` (B,) bool (:func:`keep_mask`); T the suite horizon.  The compiled program is cached per ``(suite, env_cfg, event sources, event_dtype)`` (one
    compile per batch size).
    """
    names = _task_names(suite)
    s, ti = np.asarray(seeds), np.asarray(task_ids)
    if s.ndim != 1 or ti.shape != s.shape or s.size == 0:
        raise ValueError(f"seeds and task_ids must be equal-length non-empty 1-D arrays, got {s.shape}, {ti.shape}")
    if not (np.issubdtype(s.dtype, np.integer) and np.issubdtype(ti.dtype, np.integer)):
        raise ValueError(f"seeds and task_ids must be integers, got {s.dtype}, {ti.dtype}")
    if s.min() < 0 or s.max() >= 2 ** 31:
        raise ValueError(f"seeds must lie in [0, 2**31), got {s.min()}..{s.max()}")
    if ti.min() < 0 or ti.max() >= len(names):
        raise ValueError(f"task_ids must lie in [0, {len(names)}), got {ti.min()}..{ti.max()}")
    cfg = _check_cfg(env_cfg)
    check_event_dtype(event_dtype)
    extras = _check_sources_arg(cfg, event_source, extra_event_sources)
    return _get_collector(suite, cfg, event_source, extras, event_dtype)(s, ti)


# ----------------------------------------------------------------------------- validation


def _task_names(suite: str) -> list:
    return [t.name for t in tasks_lib.get_suite(suite)]  # ValueError listing the suites


def _check_cfg(env_cfg) -> EnvConfig:
    cfg = EnvConfig() if env_cfg is None else env_cfg
    if not isinstance(cfg, EnvConfig):
        raise ValueError(f"env_cfg must be an EnvConfig or None, got {type(cfg).__name__}")
    if not cfg.events:
        raise ValueError("env_cfg.events must be True: demo shards store the PREI of every step "
                         "(the event pathway trains on it)")
    return cfg


def _check_int(name, v, lo):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    return int(v)


# ----------------------------------------------------------------------------- resumption


@dataclasses.dataclass
class _Task:
    name: str
    index: int  # position in the suite (the env's task index)
    instruction: str
    on_disk: int = 0  # episodes in complete shards
    next_attempt: int = 0
    next_shard: int = 0
    budget: int = 0  # attempt indices 0 .. budget-1
    need: int = 0
    tried: int = 0  # attempts run by this call
    kept: int = 0  # episodes written by this call


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # our own leftover from an interrupted earlier call
    return pid_alive(pid)


def _check_schema(d: Path) -> None:
    """A readable meta.json of another format version or event encoding is not "incomplete": never delete it."""
    try:
        meta = json.loads((d / "meta.json").read_text())
        schema, enc = meta.get("schema"), meta.get("event_encoding", "float16")
    except (OSError, ValueError, AttributeError):
        return
    if schema not in READABLE_SCHEMAS:
        raise ValueError(f"{d}: shard of format {schema!r}, this code reads {list(READABLE_SCHEMAS)}; use another "
                         "out_dir or convert / delete the old shards")
    if not isinstance(enc, str) or enc not in EVENT_ENCODINGS:
        raise ValueError(f"{d}: shard of event_encoding {enc!r}, this code reads {list(EVENT_ENCODINGS)}; use "
                         "another out_dir or convert / delete the old shards")


def _scan_task(root: Path, suite: str, task: _Task, cfg: EnvConfig, seed: int, attempts: dict, log,
               event_sources: Optional[dict] = None, provenance: Optional[dict] = None,
               scene: Optional[list] = None) -> None:
    """Fill ``task.on_disk / next_attempt / next_shard`` from the complete shards on disk (docs/demo_generation.md)."""
    folder = root / suite / task.name
    if not folder.is_dir():
        return
    used = []
    for d in sorted(folder.iterdir()):
        m_tmp = _TMP_RE.match(d.name)
        if m_tmp:
            if d.is_dir() and not _pid_alive(int(m_tmp.group(1))):
                log(f"removing the unfinished shard {d}")
                shutil.rmtree(d)
            continue
        m = _SHARD_RE.match(d.name)
        if not m or not d.is_dir():
            continue
        try:
            sh = open_shard(d)
            meta = sh.meta
            seeds = [int(x) for x in sh.episodes[:, 2]]
        except (DemoFormatError, KeyError, TypeError, ValueError) as e:
            _check_schema(d)
            log(f"removing the incomplete shard {d} ({e}); it is redone")
            shutil.rmtree(d)
            continue
        want = {"suite": suite, "task": task.name, "instruction": task.instruction, "image_size": cfg.image_size}
        for k, v in want.items():
            if meta.get(k) != v:
                raise ValueError(f"{d}: existing shard has {k}={meta.get(k)!r} but this run makes {v!r}; use another "
                                 "out_dir or delete the old shards")
        if float(meta.get("layout_shift", 0.0)) != float(cfg.layout_shift):
            raise ValueError(f"{d}: existing shard has layout_shift={meta.get('layout_shift', 0.0)} m but this run makes "
                             f"{cfg.layout_shift} m; use another out_dir or delete the old shards")
        if meta.get("collisions", "full") != cfg.collisions:
            raise ValueError(f"{d}: existing shard was made on the {meta.get('collisions', 'full')!r} collision model "
                             f"but this run makes {cfg.collisions!r} (EnvConfig.collisions); use another out_dir or "
                             "delete the old shards")
        if ("wrist" in meta.get("fields", [])) != cfg.render_wrist:
            raise ValueError(f"{d}: existing shard {'has' if not cfg.render_wrist else 'lacks'} wrist images but this "
                             f"run has render_wrist={cfg.render_wrist}; use another out_dir or delete the old shards")
        want_ev = dict(DEFAULT_EVENT_SOURCES) if event_sources is None else event_sources
        if shard_event_sources(meta) != want_ev:
            raise ValueError(f"{d}: existing shard has event sources {shard_event_sources(meta)} but this run makes "
                             f"{want_ev}; use another out_dir or delete the old shards")
        if provenance is not None and "event_provenance" in meta and shard_event_provenance(meta) != provenance:
            old = shard_event_provenance(meta)
            diff = {k: (old.get(k), provenance.get(k)) for k in sorted(set(old) | set(provenance))
                    if old.get(k) != provenance.get(k)}
            raise ValueError(f"{d}: existing shard has another event provenance (field: (on disk, this run)) {diff}; "
                             "use another out_dir or delete the old shards")
        if meta.get("scene_tasks") != scene:  # shards from before the key existed: the shared scene (None)
            raise ValueError(f"{d}: existing shard was made in the scene of suite tasks {meta.get('scene_tasks')} "
                             f"but this run makes {scene} (None: the suite's shared scene; split=True uses the "
                             "task groups); use another out_dir, the same split setting, or delete the old shards")
        if not math.isclose(float(meta.get("control_hz", -1)), 1.0 / cfg.control_dt, rel_tol=1e-6):
            raise ValueError(f"{d}: existing shard has control_hz={meta.get('control_hz')!r}, this run "
                             f"{1.0 / cfg.control_dt:g}; use another out_dir or delete the old shards")
        unknown = [s for s in seeds if s not in attempts]
        if unknown:
            raise ValueError(f"{d}: episode seeds {unknown[:3]} are not those of seed={seed} for task {task.name!r} "
                             f"(made with another seed?); use another out_dir or the same seed")
        used += [attempts[s] for s in seeds]
        task.on_disk += len(seeds)
        task.next_shard = max(task.next_shard, int(m.group(1)) + 1)
    if used:
        task.next_attempt = max(used) + 1


# ----------------------------------------------------------------------------- progress


class _Progress:
    """A one-line bar: demos done, batches, rate and ETA.  The first batch compiles the collector (minutes
    on a CPU): the bar says so while it runs, and rate and ETA count from the end of the first batch."""

    def __init__(self, stream: Optional[TextIO], total: int, width: int = 30):
        self.stream, self.total, self.width, self.t0 = stream, max(total, 0), width, time.time()
        self.first: Optional[tuple] = None  # (time, demos) when the first batch finished

    def log(self, msg: str) -> None:
        if self.stream is not None:
            self.stream.write(msg + "\n")
            self.stream.flush()

    def update(self, done: int, batches: int) -> None:
        if self.stream is None:
            return
        now = time.time()
        el = now - self.t0
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(round(frac * self.width))
        head = f"\r[{bar:<{self.width}}] {done}/{self.total} demos  {batches} batches  "
        if batches == 0:
            self.stream.write(head + "compiling the collector with the first batch ...   ")
            self.stream.flush()
            return
        if self.first is None:
            self.first = (now, done)
            tail = f"first batch {_hms(el)} (compile included)"
        else:
            t1, d1 = self.first
            rate = (done - d1) / (now - t1) if now > t1 else 0.0
            eta = "?" if rate <= 0 else _hms((self.total - done) / rate)
            tail = f"{rate:.2f} demos/s  elapsed {_hms(el)}  ETA {eta}"
        self.stream.write(head + tail + "   ")
        self.stream.flush()

    def end(self) -> None:
        if self.stream is not None:
            self.stream.write("\n")
            self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# ----------------------------------------------------------------------------- scheduling


def _plan_batch(pending: Sequence[_Task], slots: int) -> list:
    """(task, attempt) pairs for one batch: needs first, then spare slots round-robin (docs/demo_generation.md)."""
    plan, free = [], slots
    nxt = {t.name: t.next_attempt for t in pending}
    for t in pending:
        n = min(t.need, t.budget - nxt[t.name], free)
        plan += [(t, nxt[t.name] + i) for i in range(n)]
        nxt[t.name] += n
        free -= n
    extra = {t.name: 0 for t in pending}
    while free > 0:
        progressed = False
        for t in pending:
            if free > 0 and extra[t.name] < t.need and nxt[t.name] < t.budget:
                plan.append((t, nxt[t.name]))
                nxt[t.name] += 1
                extra[t.name] += 1
                free -= 1
                progressed = True
        if not progressed:
            break
    plan.sort(key=lambda p: (p[0].index, p[1]))
    return plan


def _dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).iterdir() if f.is_file())


# ----------------------------------------------------------------------------- entry point


def generate_demos(suite: str, out_dir, *, demos_per_task: int, tasks: Optional[Sequence[str]] = None,
                   env_cfg: Optional[EnvConfig] = None, seed: int = 0, batch_envs: int = 64,
                   max_attempts: int = 4, progress: Optional[TextIO] = sys.stderr, event_source=None,
                   extra_event_sources: Optional[dict] = None, event_dtype: str = "uint8",
                   event_provenance: Optional[dict] = None, split: bool = False) -> dict:
    """Generate ``demos_per_task`` successful expert demos per task of ``suite`` into ``out_dir``.

    suite: 'spatial' | 'object' | 'goal' | 'long'; out_dir: dataset root (shards go to
    ``out_dir/suite/task/shard_{index:05d}``, :func:`.demos.shard_dir`); tasks: task names of the suite (None = all 10);
    env_cfg: env settings (default ``EnvConfig()``: 128 px, wrist view, events; ``events`` must be
    on; the horizon is the suite's); seed: base seed of the episode seeds; batch_envs: episodes
    per device program; max_attempts: attempts per demo allowed per task; progress: stream of
    the progress bar (None = silent); event_source: None (the env's DVS) or a learned
    :class:`~eventvla_jax.events.source.EventSource` giving the stored ``prei`` maps;
    extra_event_sources: None or ``{'time_surface': learned EventSource}`` (more stored event maps);
    event_dtype: 'uint8' (default, encoding ``uint8_255``) or 'float16' (the older format) for the
    stored event maps; event_provenance: None or ``{event field: checkpoint path}`` of the learned
    sources (recorded in the shards); split: run each task in the scene of its group of
    ``sim.tasks.task_groups`` (without the other groups' parked objects; only long has several
    groups; the same episode seeds give the same starts), recorded as the shards' ``scene_tasks``.
    See docs/demo_generation.md for what is recorded, the no-op rule, seeds, batching, resumption
    and provenance.

    Returns ``{'demos', 'steps', 'bytes', 'bytes_per_step', 'seconds', 'demos_per_s', 'skipped_tasks',
    'per_task'}``: demos / steps / bytes (and bytes per step) written by this call, its wall time
    (compile included), the tasks already complete on disk, and per task ``{'kept': demos written,
    'tried': attempts run}`` by this call.  Raises ValueError on bad arguments or incompatible existing shards (before
    anything runs) and :class:`DemoGenerationError` naming the tasks that ran out of attempts
    (after the other tasks are done; what was kept stays on disk).
    """
    t_start = time.time()
    names = _task_names(suite)
    demos_per_task = _check_int("demos_per_task", demos_per_task, 1)
    batch_envs = _check_int("batch_envs", batch_envs, 1)
    max_attempts = _check_int("max_attempts", max_attempts, 1)
    seed = _check_int("seed", seed, 0)
    cfg = _check_cfg(env_cfg)
    if tasks is None:
        chosen = list(names)
    else:
        if isinstance(tasks, str) or not all(isinstance(t, str) for t in tasks):
            raise ValueError(f"tasks must be a sequence of task names (or None), got {tasks!r}")
        chosen = list(tasks)
        unknown = [t for t in chosen if t not in names]
        if unknown:
            raise ValueError(f"unknown tasks {unknown} for suite {suite!r}; valid: {names}")
        if len(set(chosen)) != len(chosen) or not chosen:
            raise ValueError(f"tasks must be non-empty and without repeats, got {chosen}")
    extras = _check_sources_arg(cfg, event_source, extra_event_sources)
    ev_meta = _event_sources_meta(event_source, extras)
    check_event_dtype(event_dtype)
    ev_prov = _event_provenance_meta(cfg, event_source, extras, event_provenance)
    if not isinstance(split, bool):
        raise ValueError(f"split must be a bool, got {split!r}")
    if progress is not None and not callable(getattr(progress, "write", None)):
        raise ValueError(f"progress must be a text stream (with .write) or None, got {type(progress).__name__}")
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_dir {root} exists and is not a folder")

    specs = {t.name: t for t in tasks_lib.get_suite(suite)}
    chosen_idx = [names.index(n) for n in chosen]
    # split: each chosen task runs in the scene of its WHOLE task group (not just the chosen tasks of
    # it), so a task's shards always come from the same scene whatever else a call generates
    groups = [None] if not split or len(tasks_lib.task_groups(suite)) == 1 else [
        g for g in tasks_lib.task_groups(suite) if any(i in g for i in chosen_idx)]
    scene_of = {i: (None if g is None else list(g)) for g in groups for i in chosen_idx if g is None or i in g}
    budget = max_attempts * demos_per_task
    states = []
    prog = _Progress(progress, 0)
    for name in chosen:
        t = _Task(name, names.index(name), specs[name].instruction, budget=budget)
        attempts = {episode_seed(seed, suite, name, a): a for a in range(budget + 4096)}  # stored runs may have had a larger budget
        _scan_task(root, suite, t, cfg, seed, attempts, prog.log, ev_meta, ev_prov, scene_of[t.index])
        t.need = max(demos_per_task - t.on_disk, 0)
        states.append(t)
    skipped = [t.name for t in states if t.need == 0]
    if skipped:
        prog.log(f"{suite}: {len(skipped)} task(s) already complete in {root}: {', '.join(skipped)}")
    total = sum(t.need for t in states)
    prog.total = total
    n_demos = n_steps = n_rows = n_bytes = batches = 0
    fields = (["agentview", "prei", "proprio", "action"] + (["wrist"] if cfg.render_wrist else [])
              + [k for k, _ in extras])

    for group in groups:  # one scene (and one compiled program) per task group
        mine = [t for t in states if group is None or t.index in group]
        local = {t.index: (t.index if group is None else group.index(t.index)) for t in mine}  # env task index
        collector = None
        while True:
            pending = [t for t in mine if t.need > 0 and t.next_attempt < t.budget]
            if not pending:
                break
            if collector is None:
                if batches == 0:
                    prog.update(0, 0)
                collector = _get_collector(suite, cfg, event_source, extras, event_dtype, group)
            plan = _plan_batch(pending, batch_envs)
            seeds = [episode_seed(seed, suite, t.name, a) for t, a in plan]
            ids = [local[t.index] for t, _ in plan]
            pad = batch_envs - len(plan)
            rec = collector(np.asarray(seeds + [seeds[0]] * pad, np.int64), np.asarray(ids + [ids[0]] * pad, np.int32))
            batches += 1
            writers = {}
            for j, (t, a) in enumerate(plan):
                t.tried += 1
                t.next_attempt = max(t.next_attempt, a + 1)
                if not rec["ok"][j] or t.need == 0:
                    continue
                kept = np.nonzero(rec["keep"][j])[0]
                rows = np.arange(kept[-1] + 1)  # every step from the reset: histories and chunks as in the env
                if t.name not in writers:
                    writers[t.name] = ShardWriter(root, suite, t.name, t.instruction, cfg.image_size, index=t.next_shard,
                                                  with_wrist=cfg.render_wrist, control_hz=1.0 / cfg.control_dt,
                                                  event_sources=ev_meta, event_dtype=event_dtype,
                                                  event_provenance=ev_prov, scene_tasks=scene_of[t.index],
                                                  layout_shift=cfg.layout_shift, collisions=cfg.collisions)
                ep = {k: rec[k][j, rows] for k in fields}
                ep["anchor"] = np.asarray(rec["keep"][j, rows], bool)
                writers[t.name].add_episode(ep, seed=seeds[j])
                t.need -= 1
                n_steps += len(kept)
                n_rows += len(rows)
            del rec
            for t in mine:
                w = writers.get(t.name)
                if w is None:
                    continue
                path = w.close()
                n_bytes += _dir_bytes(path)
                t.next_shard += 1
                t.kept += len(w)
                n_demos += len(w)
            prog.update(n_demos, batches)
    if total:
        prog.end()
    failed = [t for t in states if t.need > 0]
    if failed:
        lines = [f"{t.name!r}: {demos_per_task - t.need} of {demos_per_task} demos after {t.next_attempt} attempts"
                 for t in failed]
        raise DemoGenerationError(
            f"suite {suite!r}: the expert could not collect enough demos within max_attempts={max_attempts} x "
            f"demos_per_task={demos_per_task} attempts for task(s) " + "; ".join(lines)
            + f". The kept demos are on disk in {root}; raise max_attempts (a rerun resumes) or fix the expert.")
    seconds = time.time() - t_start
    return {"demos": n_demos, "steps": n_steps, "rows": n_rows, "bytes": n_bytes,
            "bytes_per_step": n_bytes / n_rows if n_rows else 0.0, "seconds": seconds,
            "demos_per_s": n_demos / seconds if seconds > 0 else 0.0, "skipped_tasks": skipped,
            "per_task": {t.name: {"kept": t.kept, "tried": t.tried} for t in states}}
