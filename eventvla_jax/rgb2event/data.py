"""Training data of the RGB-to-event simulator: causal RGB windows and pseudo-event targets.

A *video source* renders one trajectory at the DVS rate::

    source(traj_id: int, ts_s: (T_hi,) float64 seconds) -> (T_hi, H, W, 3) float32 in [0, 1]

(:func:`synthetic_source` renders :mod:`eventvla_jax.synthetic` scenes, one scene
configuration and phase per trajectory id; :func:`env_source` renders expert or random-action
episodes of the MJX benchmark, see :class:`EnvVideoSource`).  For each trajectory, with
``s = event_hz / control_hz`` DVS frames per control step and ``steps`` control steps:

* the DVS emulator (:func:`eventvla_jax.events.dvs`) runs on all ``(steps - 1) * s + 1``
  frames (``ts_us = round(1e6 * i / event_hz)``), its sensor primed on frame 0 and
  continued control step by control step (``lax.scan``);
* the RGB camera is the frame at every control instant ``t_k = k / control_hz`` (frame
  ``k * s``), ``(steps, H, W, 3)``;
* the targets at ``t_k`` are ``prei(events, t_k)`` ((H, W, 3), the events of the control
  step ``(t_{k-1}, t_k]``, which covers the 40 ms PREI window) and the time surface
  ((H, W, 2), OFF / ON) of every event up to ``t_k``: ``TS_k = max(time_surface(step_k
  events, t_k), TS_{k-1} * exp(-(t_k - t_{k-1}) / tau))``, exactly the global surface of
  all events so far (the latest event of a pixel dominates; ``window_us`` must be None or
  fit in one control step).  At ``k = 0`` there are no events yet: both targets are 0.
  Events lost to the stream capacity are counted (``n_dropped``; raise the capacity if
  it is not 0).

The model input at ``t_k`` is the window of control frames ``k - history + 1 .. k``
(:func:`window_indices`; before the start the first frame repeats), so **no frame after
t_k ever enters**; samples start at ``k = t_min = first_step`` (default 1: step 0 has no
events).  The early windows are padded with frame 0 exactly like the env's learned event
source at the start of an episode (its buffer starts as the reset frame repeated, its
emulator starts at reset), so the first steps of an episode are in the training
distribution; set ``first_step = history - 1`` to train on full windows only.
Trajectories are split by id into training and held-out sets (:func:`split_ids`); a
trajectory's frames never appear in the other set.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ..events import DVSConfig, PREIConfig, TimeSurfaceConfig, dvs, init_sensor, prei, time_surface
from ..synthetic import SceneConfig, render_video

__all__ = [
    "DataConfig",
    "RGB2EventData",
    "VideoSource",
    "synthetic_source",
    "EnvVideoSource",
    "env_source",
    "env_video_source",
    "window_indices",
    "causal_windows",
    "emulate_targets",
    "build_dataset",
    "split_ids",
    "sample_batch",
    "all_samples",
]

VideoSource = Callable[[int, np.ndarray], Any]


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Data generation constants (hashable).

    height, width: image size in pixels.
    history: RGB frames per input window (H_in).
    control_hz: RGB camera / policy rate (LIBERO: 20 Hz).
    event_hz: DVS emulator frame rate (>= 500 Hz, a whole multiple of control_hz).
    steps: control steps per trajectory (>= history + 1).
    n_train, n_heldout: trajectories of each split (ids 0..n_train-1 train, the next
      n_heldout held out).
    seed: root of the sensor draws (and of the synthetic scenes).
    first_step: first control step used as a sample (>= 1; see the module doc).
    dvs: emulator config (``capacity`` is the per-control-step event stream length).
    prei, ts: target representation configs.
    """

    height: int = 64
    width: int = 64
    history: int = 4
    control_hz: float = 20.0
    event_hz: float = 500.0
    steps: int = 40
    n_train: int = 48
    n_heldout: int = 8
    seed: int = 0
    first_step: int = 1
    dvs: DVSConfig = DVSConfig(capacity=262_144)
    prei: PREIConfig = PREIConfig()
    ts: TimeSurfaceConfig = TimeSurfaceConfig()

    def __post_init__(self):
        for name, lo in (("height", 11), ("width", 11), ("history", 1), ("n_train", 1), ("n_heldout", 1),
                         ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"DataConfig.{name} must be an int >= {lo}, got {v!r}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < self.history + 1:
            raise ValueError(f"DataConfig.steps must be an int >= history + 1 = {self.history + 1}, got {self.steps!r}")
        fs = self.first_step
        if isinstance(fs, bool) or not isinstance(fs, int) or not 1 <= fs < self.steps:
            raise ValueError(f"DataConfig.first_step must be an int in [1, steps - 1 = {self.steps - 1}], got {fs!r}")
        for name in ("control_hz", "event_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"DataConfig.{name} must be a positive number, got {v!r}")
        if self.event_hz < 500.0:
            raise ValueError(f"DataConfig.event_hz must be >= 500 Hz (pseudo-events at a high frame rate), "
                             f"got {self.event_hz}")
        ratio = self.event_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"DataConfig.event_hz ({self.event_hz}) must be a whole multiple of control_hz "
                             f"({self.control_hz}), got ratio {ratio:.6g}")
        if abs(1e6 / self.event_hz - round(1e6 / self.event_hz)) > 1e-9:
            raise ValueError(f"DataConfig.event_hz must give a whole number of µs per frame, got {self.event_hz}")
        for name, cls in (("dvs", DVSConfig), ("prei", PREIConfig), ("ts", TimeSurfaceConfig)):
            if not isinstance(getattr(self, name), cls):
                got = type(getattr(self, name)).__name__
                raise ValueError(f"DataConfig.{name} must be a {cls.__name__}, got {got}")
        step_us = 1e6 / self.control_hz
        if self.prei.window_us > step_us:
            raise ValueError(f"DataConfig.prei.window_us ({self.prei.window_us}) must fit in one control step "
                             f"({step_us:.0f} µs)")
        if self.ts.window_us is not None and self.ts.window_us > step_us:
            raise ValueError(f"DataConfig.ts.window_us must be None or fit in one control step ({step_us:.0f} µs), "
                             f"got {self.ts.window_us}")

    @property
    def frames_per_step(self) -> int:
        """DVS frames per control step, s."""
        return int(round(self.event_hz / self.control_hz))

    @property
    def t_min(self) -> int:
        """First control step used as a sample (``first_step``)."""
        return self.first_step

    def hi_times_s(self) -> np.ndarray:
        """(T_hi,) float64 seconds of the DVS-rate frames of one trajectory."""
        n = (self.steps - 1) * self.frames_per_step + 1
        return np.arange(n, dtype=np.float64) / float(self.event_hz)

    def hi_times_us(self) -> np.ndarray:
        """(T_hi,) int32 µs of the DVS-rate frames."""
        n = (self.steps - 1) * self.frames_per_step + 1
        return (np.arange(n, dtype=np.int64) * int(round(1e6 / self.event_hz))).astype(np.int32)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DataConfig":
        d = dict(d)
        dv = dict(d.pop("dvs"))
        dv["luma_weights"] = tuple(dv["luma_weights"])
        return cls(dvs=DVSConfig(**dv), prei=PREIConfig(**d.pop("prei")), ts=TimeSurfaceConfig(**d.pop("ts")), **d)


@struct.dataclass
class RGB2EventData:
    """A set of trajectories (device arrays).

    rgb: (N, T, H, W, 3) float32 control-rate frames; prei: (N, T, H, W, 3) float32 PREI
    targets; ts: (N, T, H, W, 2) float32 time-surface targets; n_dropped: (N,) int32 events
    lost to the stream capacity per trajectory; traj_ids: (N,) int32 trajectory ids.
    """

    rgb: jax.Array
    prei: jax.Array
    ts: jax.Array
    n_dropped: jax.Array
    traj_ids: jax.Array


# ------------------------------------------------------------------- source
def _scene_of(seed: int, traj_id: int) -> tuple[SceneConfig, float]:
    rng = np.random.default_rng([int(seed), int(traj_id), 0x5CE1E])
    cfg = SceneConfig(
        disc_radius=float(rng.uniform(0.10, 0.22)),
        disc_orbit=float(rng.uniform(0.12, 0.30)),
        disc_period_s=float(rng.uniform(0.8, 2.4) * rng.choice([-1.0, 1.0])),
        bar_period_s=float(rng.uniform(0.6, 1.8)),
    )
    return cfg, float(rng.uniform(0.0, 4.0))


def synthetic_source(height: int, width: int, seed: int = 0) -> VideoSource:
    """The default video source: trajectory ``i`` is the :mod:`eventvla_jax.synthetic` scene
    with a :class:`SceneConfig` (disc size / orbit / speed and direction, bar speed) and a
    start phase (0-4 s) drawn from ``(seed, i)``."""

    def source(traj_id, ts_s):
        scene, phase = _scene_of(seed, traj_id)
        return render_video(np.asarray(ts_s, np.float64) + phase, height, width, scene)

    return source


# -------------------------------------------------------------- env source
POLICIES = ("expert", "random", "mixed")
_ENV_ROOT_TAG = 0x0E5C  # folded into the seed: the source's episodes differ from demo / evaluation episodes


def _quat_index(mj_model) -> np.ndarray:
    """(Q, 4) int32 qpos indices of the unit quaternions of ``mj_model`` (free and ball joints)."""
    out = []
    for j in range(mj_model.njnt):
        adr, typ = int(mj_model.jnt_qposadr[j]), int(mj_model.jnt_type[j])
        if typ == 0:  # mjJNT_FREE: position (3) then quaternion (4)
            out.append(np.arange(adr + 3, adr + 7))
        elif typ == 1:  # mjJNT_BALL
            out.append(np.arange(adr, adr + 4))
    return np.asarray(out, np.int32).reshape(-1, 4)


def _interp_qpos(qtrace, j0, j1, w, quat_idx):
    """Joint positions between physics states: ``qtrace`` (J, nq), ``j0 / j1`` (T,) int32 bracketing
    states, ``w`` (T,) float32 in [0, 1] -> (T, nq): linear, quaternions normalised-linear (the
    shorter arc); ``w == 0`` gives ``qtrace[j0]`` exactly."""
    q0, q1 = qtrace[j0], qtrace[j1]
    wq = w[:, None]
    q = q0 + wq * (q1 - q0)
    if quat_idx.shape[0]:
        a, b = q0[:, quat_idx], q1[:, quat_idx]  # (T, Q, 4)
        b = jnp.where(jnp.sum(a * b, -1, keepdims=True) < 0, -b, b)
        n = a + wq[..., None] * (b - a)
        n = n / jnp.linalg.norm(n, axis=-1, keepdims=True)
        q = q.at[:, quat_idx.reshape(-1)].set(n.reshape(n.shape[0], -1))
    return jnp.where(wq == 0, q0, q)


_interp_jit = jax.jit(_interp_qpos)


class EnvVideoSource:
    """A :data:`VideoSource` of MJX benchmark episodes, rendered at any (DVS) rate.

    Trajectory ``i``: task ``task_ids[i % len(task_ids)]`` of ``env``, reset key, start step and action
    noise from ``fold_in(fold_in(PRNGKey(seed), 0x0E5C), i)`` (so the source's episodes are neither
    the demo generator's nor the evaluation sweep's).  The episode runs ``start + steps - 1`` control
    steps with the scripted expert (``policy='expert'``), random actions (``'random'``: a 7-D action
    drawn uniformly every ``hold_steps`` steps, Δpos in [-1, 1], Δyaw in [-0.5, 0.5], no pitch / roll,
    gripper -1 or +1) or the expert on even ids and random actions on odd ones (``'mixed'``);
    ``start`` is uniform in ``start_steps = (lo, hi)`` (skips the expert's no-op wait steps and spreads
    the windows over the task's phases).  :meth:`Env.step_trace` records the joint positions after
    every physics step (``qpos_j`` at ``j * physics_dt`` since reset).

    The window of the video starts at control step ``start``: the frame at video time ``t`` (s) is
    :meth:`Env.render_qpos` (clean agentview) of the joint positions at episode time
    ``start * control_dt + t - physics_dt`` (clamped at 0), interpolated between the two physics
    states around it (:func:`_interp_qpos`).  The shift by one physics step matches the env's
    frame timing (it shows the state one physics step before ``data.qpos``), so the control-rate
    frames ``t = k * control_dt`` are exactly the env's agentview observations after control step
    ``start + k`` -- the frames a learned event source sees in the env.  ``t`` must lie in
    ``[0, (steps - 1) * control_dt]``.

    Attributes: env, task_ids, policy, steps, seed, start_steps, hold_steps, batch.
    Trajectories are simulated ``batch`` at a time (one compiled program; :meth:`prefetch` runs
    many ids at once) and their qpos traces are cached.
    """

    def __init__(self, env, *, task_ids: Sequence[int], steps: int, policy: str = "expert", expert=None,
                 seed: int = 0, start_steps: tuple = (10, 70), hold_steps: int = 5, batch: int = 8,
                 render_chunk: int = 64):
        from ..sim.env import Env

        if not isinstance(env, Env):
            raise ValueError(f"env must be an eventvla_jax.sim.env.Env, got {type(env).__name__}")
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {list(POLICIES)}, got {policy!r}")
        if policy != "random" and expert is None:
            raise ValueError(f"policy={policy!r} needs the env's expert (sim.expert.make_expert)")
        ids = [int(t) for t in task_ids]
        if not ids or min(ids) < 0 or max(ids) >= env.num_tasks:
            raise ValueError(f"task_ids must be a non-empty sequence of task indices in [0, {env.num_tasks}), got {ids}")
        for name, v, lo in (("steps", steps, 2), ("seed", seed, 0), ("hold_steps", hold_steps, 1),
                            ("batch", batch, 1), ("render_chunk", render_chunk, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
        if (not isinstance(start_steps, (tuple, list)) or len(start_steps) != 2
                or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in start_steps)
                or not 0 <= start_steps[0] <= start_steps[1]):
            raise ValueError(f"start_steps must be a pair of ints 0 <= lo <= hi, got {start_steps!r}")
        self.env, self.task_ids, self.policy, self.expert = env, tuple(ids), policy, expert
        self.steps, self.seed, self.hold_steps = int(steps), int(seed), int(hold_steps)
        self.start_steps = (int(start_steps[0]), int(start_steps[1]))
        self.batch, self.render_chunk = int(batch), int(render_chunk)
        self.length = self.start_steps[1] + self.steps - 1  # control steps simulated per episode
        if self.length > env.cfg.horizon:
            raise ValueError(f"start_steps[1] + steps - 1 = {self.length} control steps exceed the env horizon "
                             f"{env.cfg.horizon}")
        cfg = env.cfg
        self.control_dt, self.physics_dt, self.n_sub = float(cfg.control_dt), float(cfg.physics_dt), cfg.n_substeps
        self.duration_s = (self.steps - 1) * self.control_dt
        self._quat = _quat_index(env.mj_model)
        self._cache: dict[int, dict] = {}
        self._sim = jax.jit(jax.vmap(self._simulate_one))
        self._render = jax.jit(self._render_core)

    # -- simulation ----------------------------------------------------------------
    def episode(self, traj_id: int) -> dict:
        """Host-side plan of trajectory ``traj_id``: ``{'task', 'start', 'expert'}`` (ints / bool) and its key."""
        root = jax.random.fold_in(jax.random.PRNGKey(self.seed), _ENV_ROOT_TAG)
        k = jax.random.fold_in(root, int(traj_id))
        lo, hi = self.start_steps
        start = int(jax.random.randint(jax.random.fold_in(k, 1), (), lo, hi + 1))
        use_expert = self.policy == "expert" or (self.policy == "mixed" and int(traj_id) % 2 == 0)
        return {"task": self.task_ids[int(traj_id) % len(self.task_ids)], "start": start, "expert": use_expert,
                "key": k}

    def _random_action(self, key, t):
        k = jax.random.fold_in(key, t // self.hold_steps)
        u = jax.random.uniform(k, (5,), minval=-1.0, maxval=1.0)
        return jnp.concatenate([u[:3], jnp.zeros((2,)), 0.5 * u[3:4], jnp.sign(u[4:5] + 1e-6)]).astype(jnp.float32)

    def _simulate_one(self, key, task, use_expert):
        env = self.env
        k_reset, k_act = jax.random.fold_in(key, 2), jax.random.fold_in(key, 3)
        st0 = env.reset(k_reset, task)
        es0 = self.expert.init(st0) if self.expert is not None else jnp.int32(0)

        def body(carry, t):
            st, es = carry
            a = self._random_action(k_act, t)
            if self.expert is not None:
                a_ex, es = self.expert.action(es, st)
                a = jnp.where(use_expert, a_ex, a)
            st, q = env.step_trace(st, a)
            return (st, es), (q, st.obs.get("rgb_clean", st.obs["rgb"]), a)

        _, (q, rgb, acts) = jax.lax.scan(body, (st0, es0), jnp.arange(self.length, dtype=jnp.int32))
        qpos = jnp.concatenate([st0.data.qpos[None], q.reshape((-1,) + q.shape[2:])], 0)
        rgb = jnp.concatenate([st0.obs.get("rgb_clean", st0.obs["rgb"])[None], rgb], 0)
        return qpos, rgb, acts

    def _run(self, traj_ids: Sequence[int]) -> list[dict]:
        plans = [self.episode(i) for i in traj_ids]
        out = []
        for b0 in range(0, len(plans), self.batch):
            chunk = plans[b0:b0 + self.batch]
            pad = chunk + [chunk[0]] * (self.batch - len(chunk))
            keys = jnp.stack([p["key"] for p in pad])
            q, rgb, acts = jax.device_get(self._sim(keys, jnp.asarray([p["task"] for p in pad], jnp.int32),
                                                    jnp.asarray([p["expert"] for p in pad])))
            for j, p in enumerate(chunk):
                out.append({"task": p["task"], "start": p["start"], "expert": p["expert"], "qpos": q[j],
                            "rgb": rgb[j], "actions": acts[j]})
        return out

    def prefetch(self, traj_ids: Sequence[int]) -> None:
        """Simulate (``batch`` at a time) and cache the trajectories ``traj_ids`` not cached yet."""
        todo = [int(i) for i in dict.fromkeys(int(i) for i in traj_ids) if int(i) not in self._cache]
        for i, tr in zip(todo, self._run(todo)):
            tr.pop("rgb")
            self._cache[i] = tr

    def trajectory(self, traj_id: int, rgb: bool = False) -> dict:
        """Trajectory ``traj_id``: ``{'task', 'start', 'expert', 'qpos' (length * n_substeps + 1, nq)
        float32 (qpos_j, from reset), 'actions' (length, 7) float32}`` and with ``rgb=True`` (simulated
        afresh) ``'rgb'`` (length + 1, H, W, 3) float32: the env's clean agentview observation at
        reset and after every control step."""
        i = _traj_id(traj_id)
        if rgb:
            return self._run([i])[0]
        self.prefetch([i])
        return self._cache[i]

    # -- frames ----------------------------------------------------------------------
    def frame_index(self, traj_id: int, ts_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(j0, j1, w)``: the physics states (int32 indices into the qpos trace) around the state shown
        at video times ``ts_s`` (T,) s and the float32 weight of ``j1`` (class doc)."""
        ts = np.asarray(ts_s, np.float64)
        if ts.ndim != 1 or ts.size == 0 or not np.all(np.isfinite(ts)):
            raise ValueError(f"ts_s must be a non-empty 1-D array of finite seconds, got shape {ts.shape}")
        if ts.min() < 0 or ts.max() > self.duration_s + 1e-9:
            raise ValueError(f"ts_s must lie in [0, (steps - 1) * control_dt = {self.duration_s:g}] s, got "
                             f"{ts.min():g}..{ts.max():g}")
        start = self.episode(_traj_id(traj_id))["start"]
        u = np.maximum(start * self.control_dt / self.physics_dt + ts / self.physics_dt - 1.0, 0.0)
        u = np.round(u * 1e6) / 1e6  # control instants land on whole physics steps despite float error
        last = self.length * self.n_sub
        j0 = np.minimum(np.floor(u), last).astype(np.int32)
        w = (u - j0).astype(np.float32)
        return j0, np.minimum(j0 + 1, last).astype(np.int32), w

    def frame_qpos(self, traj_id: int, ts_s) -> np.ndarray:
        """(T, nq) float32: the joint positions shown at video times ``ts_s`` (class doc)."""
        j0, j1, w = self.frame_index(traj_id, ts_s)
        q = jnp.asarray(self.trajectory(traj_id)["qpos"])
        return np.asarray(_interp_jit(q, jnp.asarray(j0), jnp.asarray(j1), jnp.asarray(w), jnp.asarray(self._quat)))

    def _render_core(self, qtrace, j0, j1, w):
        q = _interp_qpos(qtrace, j0, j1, w, jnp.asarray(self._quat))
        return jax.vmap(self.env.render_qpos)(q)

    def __call__(self, traj_id, ts_s) -> np.ndarray:
        """(T, H, W, 3) float32 in [0, 1]: trajectory ``traj_id``'s frames at video times ``ts_s`` (s)."""
        i = _traj_id(traj_id)
        j0, j1, w = self.frame_index(i, ts_s)
        q = jnp.asarray(self.trajectory(i)["qpos"])
        n, c = len(j0), self.render_chunk
        out = []
        for a in range(0, n, c):
            sl = slice(a, min(a + c, n))
            m = sl.stop - sl.start
            pad = lambda x: np.concatenate([x[sl], np.repeat(x[sl][-1:], c - m, 0)])  # noqa: E731
            out.append(np.asarray(self._render(q, pad(j0), pad(j1), pad(w)))[:m])
        return np.concatenate(out, 0)


def _traj_id(traj_id) -> int:
    if isinstance(traj_id, bool) or not isinstance(traj_id, (int, np.integer)) or traj_id < 0:
        raise ValueError(f"traj_id must be an int >= 0, got {traj_id!r}")
    return int(traj_id)


def env_video_source(env, **kwargs) -> EnvVideoSource:
    """:class:`EnvVideoSource` over any :class:`~eventvla_jax.sim.env.Env` (keyword arguments as there)."""
    return EnvVideoSource(env, **kwargs)


def env_source(suite: str, tasks: Optional[Sequence[str]], image_size: int, *, steps: int, control_hz: float = 20.0,
               policy: str = "expert", seed: int = 0, start_steps: Optional[tuple] = None, hold_steps: int = 5,
               batch: int = 8, render_chunk: int = 64) -> EnvVideoSource:
    """An :class:`EnvVideoSource` of the benchmark suite ``suite`` (``sim.tasks.make_suite_env``).

    tasks: task names of the suite (None: all 10), cycled over the trajectory ids; image_size:
    square frames in px; steps / control_hz: those of the :class:`DataConfig` it feeds (``steps``
    control steps per trajectory window at ``control_hz``); policy: 'expert' | 'random' | 'mixed';
    start_steps: range of the window's first control step (default ``(WAIT_STEPS, WAIT_STEPS + 60)``:
    after the expert's no-op wait).  The env renders the clean agentview only (no wrist, no events:
    the emulator of :func:`build_dataset` makes the targets)."""
    from ..sim import expert as expert_lib
    from ..sim import tasks as tasks_lib
    from ..sim.env import EnvConfig

    suite_tasks = [t.name for t in tasks_lib.get_suite(suite)]  # ValueError listing the suites
    if tasks is None:
        ids = list(range(len(suite_tasks)))
    else:
        if isinstance(tasks, str) or not tasks:
            raise ValueError(f"tasks must be None or a non-empty sequence of task names, got {tasks!r}")
        bad = [t for t in tasks if t not in suite_tasks]
        if bad:
            raise ValueError(f"unknown tasks {bad} for suite {suite!r}; valid: {suite_tasks}")
        ids = [suite_tasks.index(t) for t in tasks]
    if not (isinstance(control_hz, (int, float)) and not isinstance(control_hz, bool) and control_hz > 0):
        raise ValueError(f"control_hz must be a positive number, got {control_hz!r}")
    cfg = EnvConfig(image_size=image_size, control_dt=1.0 / float(control_hz), event_fps=float(control_hz),
                    events=False, render_wrist=False)
    env = tasks_lib.make_suite_env(suite, cfg)
    expert = expert_lib.make_expert(env, suite) if policy != "random" else None
    if start_steps is None:
        start_steps = (tasks_lib.WAIT_STEPS, tasks_lib.WAIT_STEPS + 60)
    return EnvVideoSource(env, task_ids=ids, steps=steps, policy=policy, expert=expert, seed=seed,
                          start_steps=start_steps, hold_steps=hold_steps, batch=batch, render_chunk=render_chunk)


# ------------------------------------------------------------------ windows
def window_indices(t, history: int) -> jax.Array:
    """Frame indices of the causal window ending at control step ``t``: (history,) int32
    ``clip(t - history + 1 + arange(history), 0)`` -- oldest first, all ``<= t``."""
    t = jnp.asarray(t, jnp.int32)
    return jnp.maximum(t - history + 1 + jnp.arange(history, dtype=jnp.int32), 0)


def causal_windows(frames, history: int) -> jax.Array:
    """(T, H, W, 3) control-rate frames -> (T, history, H, W, 3): window ``k`` holds frames
    ``k - history + 1 .. k`` (frame 0 repeated before the start)."""
    frames = jnp.asarray(frames)
    if frames.ndim != 4:
        raise ValueError(f"frames must have shape (T, H, W, 3), got {tuple(frames.shape)}")
    idx = jax.vmap(lambda t: window_indices(t, history))(jnp.arange(frames.shape[0]))
    return frames[idx]


# ------------------------------------------------------------------ targets
def _targets_core(frames_hi, ts_us, key, s, dvs_cfg, prei_cfg, ts_cfg):
    h, w = frames_hi.shape[1:3]
    n_steps = (frames_hi.shape[0] - 1) // s
    chunks = frames_hi[1:].reshape((n_steps, s) + frames_hi.shape[1:])
    t_chunks = ts_us[1:].reshape(n_steps, s)
    state = init_sensor(key, frames_hi[0], ts_us[0], dvs_cfg)
    carry_ts = ts_cfg.window_us is None

    def step(carry, x):
        st, surf, t_prev = carry
        fr, tt = x
        events, n_drop, st = dvs(fr, tt, dvs_cfg, state=st)
        t_end = tt[-1]
        p = prei(events, t_end, prei_cfg, local=True)  # traced: the stream's base (t0_us = 0)
        sf = time_surface(events, t_end, ts_cfg, local=True)
        if carry_ts:
            decay = jnp.exp(-(t_end - t_prev).astype(jnp.float32) / jnp.float32(ts_cfg.tau_us))
            sf = jnp.maximum(sf, surf * decay)
        return (st, sf, t_end), (p, sf, n_drop)

    surf0 = jnp.zeros((h, w, 2), jnp.float32)
    _, (p, sf, nd) = jax.lax.scan(step, (state, surf0, ts_us[0]), (chunks, t_chunks))
    p = jnp.concatenate([jnp.zeros((1, h, w, 3), jnp.float32), p], 0)
    sf = jnp.concatenate([surf0[None], sf], 0)
    return frames_hi[::s], p, sf, jnp.sum(nd)


_targets_jit = jax.jit(_targets_core, static_argnums=(3, 4, 5, 6))


def emulate_targets(frames_hi, ts_us, key, cfg: DataConfig):
    """Control-rate frames and pseudo-event targets of one trajectory (module doc).

    Args:
      frames_hi: (T_hi, H, W, 3) float32 in [0, 1] at ``cfg.event_hz``, ``T_hi = (steps - 1) * s + 1``.
      ts_us: (T_hi,) int32 µs (``cfg.hi_times_us()``).
      key: jax.random key of the sensor (thresholds, noise).
    Returns:
      ``(rgb (steps, H, W, 3), prei (steps, H, W, 3), ts (steps, H, W, 2), n_dropped () int32)``.
    """
    s = cfg.frames_per_step
    shape = tuple(getattr(frames_hi, "shape", ()))
    n_hi = (cfg.steps - 1) * s + 1
    if shape != (n_hi, cfg.height, cfg.width, 3):
        raise ValueError(f"frames_hi must have shape ({n_hi}, {cfg.height}, {cfg.width}, 3) "
                         f"((steps - 1) * event_hz / control_hz + 1 frames), got {shape}")
    ts_us = np.asarray(ts_us)
    if ts_us.shape != (n_hi,) or np.any(np.diff(ts_us.astype(np.int64)) <= 0):
        raise ValueError(f"ts_us must be ({n_hi},) strictly increasing µs, got shape {ts_us.shape}")
    f = np.asarray(frames_hi)
    if not np.all(np.isfinite(f)) or f.min() < 0.0 or f.max() > 1.0:
        raise ValueError("frames_hi must be finite and lie in [0, 1]")
    return _targets_jit(jnp.asarray(frames_hi, jnp.float32), jnp.asarray(ts_us, jnp.int32), key, s, cfg.dvs,
                        cfg.prei, cfg.ts)


def build_dataset(cfg: DataConfig, traj_ids: Sequence[int], source: Optional[VideoSource] = None) -> RGB2EventData:
    """Render and emulate the trajectories ``traj_ids`` (sensor key ``fold_in(key(seed), id)``).

    ``source`` defaults to :func:`synthetic_source` at ``cfg``'s size and seed."""
    if not isinstance(cfg, DataConfig):
        raise ValueError(f"cfg must be a DataConfig, got {type(cfg).__name__}")
    ids = [int(i) for i in traj_ids]
    if not ids:
        raise ValueError("traj_ids is empty")
    source = synthetic_source(cfg.height, cfg.width, cfg.seed) if source is None else source
    root = jax.random.key(cfg.seed)
    ts_s, ts_us = cfg.hi_times_s(), cfg.hi_times_us()
    out = []
    for i in ids:
        frames = source(i, ts_s)
        out.append(emulate_targets(frames, ts_us, jax.random.fold_in(root, i), cfg))
    rgb, p, sf, nd = (jnp.stack(x) for x in zip(*out))
    return RGB2EventData(rgb=rgb, prei=p, ts=sf, n_dropped=nd, traj_ids=jnp.asarray(ids, jnp.int32))


def split_ids(cfg: DataConfig) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(training ids, held-out ids): ``0..n_train-1`` and ``n_train..n_train+n_heldout-1``."""
    return tuple(range(cfg.n_train)), tuple(range(cfg.n_train, cfg.n_train + cfg.n_heldout))


# ------------------------------------------------------------------ batches
def _gather(data: RGB2EventData, traj, t, history):
    idx = window_indices(t, history)
    return {"frames": data.rgb[traj, idx], "prei": data.prei[traj, t], "ts": data.ts[traj, t]}


def sample_batch(data: RGB2EventData, key, batch_size: int, history: int, t_min: int) -> dict:
    """A random batch (uniform over trajectories and control steps ``t_min..T-1``):
    ``{"frames": (B, history, H, W, 3), "prei": (B, H, W, 3), "ts": (B, H, W, 2)}``."""
    return _sample_jit(data, key, batch_size, history, t_min)


def _sample_core(data, key, batch_size, history, t_min):
    n, t_len = data.rgb.shape[:2]
    k1, k2 = jax.random.split(key)
    traj = jax.random.randint(k1, (batch_size,), 0, n)
    t = jax.random.randint(k2, (batch_size,), t_min, t_len)
    return jax.vmap(lambda i, tt: _gather(data, i, tt, history))(traj, t)


_sample_jit = jax.jit(_sample_core, static_argnums=(2, 3, 4))


def all_samples(data: RGB2EventData, history: int, t_min: int) -> dict:
    """Every sample ``(trajectory, t >= t_min)`` in order, as one batch dict (see :func:`sample_batch`),
    plus ``"traj"`` (M,) and ``"t"`` (M,) int32."""
    n, t_len = data.rgb.shape[:2]
    traj = jnp.repeat(jnp.arange(n, dtype=jnp.int32), t_len - t_min)
    t = jnp.tile(jnp.arange(t_min, t_len, dtype=jnp.int32), n)
    out = jax.vmap(lambda i, tt: _gather(data, i, tt, history))(traj, t)
    out["traj"], out["t"] = traj, t
    return out
