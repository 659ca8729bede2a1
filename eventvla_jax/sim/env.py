"""Pure-function tabletop environment on MJX (Playground / Brax style).

``env.reset(key, task_index) -> State`` and ``env.step(state, action) -> State`` work on ONE
environment and are meant to be ``jax.vmap``-ed and ``jax.jit``-ed (``reset_batch`` /
``step_batch`` do both, validating their inputs on the host).  Control at 20 Hz, physics at
5 ms; actions are LIBERO's 7-D in [-1, 1], proprio is 8-D; the event camera is an
:class:`~eventvla_jax.events.source.EventSource` (the DVS emulator + PREI at 100 Hz by default,
or a learned one); ``EnvConfig.low_light`` degrades the RGB observations.

The full description (timing and frame times, actions, proprio, low light, event sources,
traces) is ``docs/env.md``.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from typing import Callable, Mapping, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from . import predicates
from . import render as render_lib
from . import scene as scene_lib
from .. import degrade
from ..events.dvs import DVSConfig  # the module, not events.dvs (the function)
from ..events.upsample import log_interp_frames
from ..events.represent import PREIConfig
from ..events.source import DVS_PREI, EVENT_CAMERAS, EVENT_FRAME_MODES, LEARNED_SOURCES, EventSource, dvs_source

ACTION_DIM = 7
PROPRIO_DIM = 8
FINGER_CLOSED_TARGET = -0.005


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """A task plugged into the env (``catalogue.Task.spec`` builds these).

    init_fn(key, qpos0) -> qpos: (nq,) float32 initial joint positions from a key and
      the model's qpos0 with open fingers (object poses jittered; the gripper joints may
      be moved too: the actuator targets start at the returned gripper joint positions).
    success_fn(info: SceneInfo, data: mjx.Data) -> () bool: the goal predicate.
    probe: None, or the free object whose progress an episode records (``State.info`` 'reached' /
      'lifted', :data:`REACH_MARGIN`, :data:`LIFT_HEIGHT`; :func:`failure_phase`): the task's first
      moved object (``catalogue.Task.spec``).
    """

    name: str
    instruction: str
    init_fn: Callable
    success_fn: Callable
    probe: Optional[str] = None


MAX_LAYOUT_SHIFT = 0.1  # m: the largest EnvConfig.layout_shift (a task's Task.init_fn shift)
# Collision models of the suite scenes (EnvConfig.collisions): "coarse" (the default; sim.tasks.coarse_collisions:
# free containers meet what no task puts inside them through one hull box, far fewer MJX contact slots) or "full"
# (every drawn geom collides, pairs no task brings together excluded). The scripted experts solve every task of
# every suite on both (BENCHMARKS.md "Scripted experts").
COLLISION_MODELS = ("coarse", "full")

# An episode's progress on its task's probe object (TaskSpec.probe), recorded in State.info:
REACH_MARGIN = 0.02  # m: 'reached' once the TCP is within this margin of the probe's bounding box
LIFT_HEIGHT = 0.02  # m: 'lifted' once the probe's base is this much above its height at reset
# Failure phases of an episode (failure_phase): success, or the furthest step of pick-and-place it got to
PHASES = ("success", "not_reached", "not_lifted", "not_placed", "no_probe")


def failure_phase(success, reached, lifted, has_probe):
    """Host-side phase index into :data:`PHASES` per episode (int array, the inputs' shape): 0 success;
    else 1 the TCP never reached the probe object, 2 reached it but never lifted it, 3 lifted it but
    the task did not succeed (dropped, misplaced, ran out of time); 4 a failed task without a probe."""
    success, reached, lifted, has_probe = (np.asarray(x, bool) for x in (success, reached, lifted, has_probe))
    phase = np.where(lifted, 3, np.where(reached, 2, 1))
    phase = np.where(has_probe, phase, 4)
    return np.where(success, 0, phase).astype(np.int32)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static env settings (times in seconds unless noted)."""

    image_size: int = 128
    control_dt: float = 0.05
    physics_dt: float = 0.005
    event_fps: float = 100.0
    history: int = 8
    render_wrist: bool = True
    events: bool = True
    shadows: bool = False
    horizon: int = 300
    pos_scale: float = 0.01
    rot_scale: float = 0.05
    max_lead: float = 0.03
    max_lead_rot: float = 0.3
    dvs: DVSConfig = DVSConfig()
    prei: PREIConfig = PREIConfig()
    low_light: Optional[str] = None
    low_light_events: bool = False
    layout_shift: float = 0.0  # m: each episode moves the task's layout by one offset in ±layout_shift (fixtures stay; docs/env.md)
    event_camera: str = "agentview"  # the DVS's view, one of EVENT_CAMERAS (docs/env.md "Event camera placement")
    # the DVS's sub-frames: "render" (each one rendered) or "interp" (one render per control step, the others
    # interpolated in log intensity from the previous step's; events.upsample, docs/env.md "Timing")
    event_frames: str = "render"
    # the suite scenes' collision model, one of COLLISION_MODELS (sim.tasks.make_suite_env builds it; the
    # default tabletop of make_env has one model and ignores it)
    collisions: str = "coarse"

    def __post_init__(self):
        if self.collisions not in COLLISION_MODELS:
            raise ValueError(f"EnvConfig.collisions must be one of {list(COLLISION_MODELS)}, got {self.collisions!r}")
        if self.event_frames not in EVENT_FRAME_MODES:
            raise ValueError(f"EnvConfig.event_frames must be one of {list(EVENT_FRAME_MODES)}, got "
                             f"{self.event_frames!r}")
        if self.event_camera not in EVENT_CAMERAS:
            raise ValueError(f"EnvConfig.event_camera must be one of {list(EVENT_CAMERAS)}, got {self.event_camera!r}")
        v = self.layout_shift
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= MAX_LAYOUT_SHIFT):
            raise ValueError(f"EnvConfig.layout_shift must be a number of metres in [0, {MAX_LAYOUT_SHIFT}], got {v!r}")
        if self.low_light is not None and self.low_light not in degrade.ALL_LEVEL_NAMES:
            raise ValueError(f"low_light must be None or one of {list(degrade.ALL_LEVEL_NAMES)}, got {self.low_light!r}")
        if not isinstance(self.low_light_events, bool):
            raise ValueError(f"low_light_events must be a bool, got {self.low_light_events!r}")
        if self.low_light_events and not self.low_light_on:
            raise ValueError("low_light_events=True puts the event camera in the dark of the low_light level, but "
                             f"low_light is {self.low_light!r}; choose one of {list(degrade.LEVEL_NAMES[1:])}")
        if not (isinstance(self.image_size, int) and 16 <= self.image_size <= 256):
            raise ValueError(f"image_size must be an int in [16, 256], got {self.image_size!r}")
        for n in ("control_dt", "physics_dt", "event_fps", "pos_scale", "rot_scale", "max_lead", "max_lead_rot"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"EnvConfig.{n} must be a positive number, got {v!r}")
        n_sub = self.control_dt / self.physics_dt
        if abs(n_sub - round(n_sub)) > 1e-6 or round(n_sub) < 1:
            raise ValueError(f"control_dt {self.control_dt} must be a whole multiple of physics_dt {self.physics_dt}")
        frames = self.control_dt * self.event_fps
        if abs(frames - round(frames)) > 1e-6 or round(frames) < 1 or round(n_sub) % round(frames):
            raise ValueError(
                f"event_fps {self.event_fps} must give a whole number of frames per control step that divides the "
                f"{round(n_sub)} physics sub-steps (got {frames:.3g} frames)"
            )
        if not (isinstance(self.history, int) and self.history >= 1):
            raise ValueError(f"history must be an int >= 1, got {self.history!r}")
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f"horizon must be an int >= 1, got {self.horizon!r}")

    @property
    def n_substeps(self) -> int:
        return int(round(self.control_dt / self.physics_dt))

    @property
    def frames_per_step(self) -> int:
        return int(round(self.control_dt * self.event_fps))

    @property
    def low_light_on(self) -> bool:
        """True when the RGB observations are degraded (a level other than None / 'clean')."""
        return self.low_light is not None and self.low_light != "clean"


def low_light_keys(key, t):
    """(k_rgb, k_wrist): the ``degrade.apply`` keys of the observation at control step ``t``
    (int32 scalar; 0 at reset) of an episode whose ``State.key`` is ``key``:
    ``jax.random.split(jax.random.fold_in(key, t))``."""
    k = jax.random.split(jax.random.fold_in(key, t))
    return k[0], k[1]


def dark_event_model(level: str, dvs: DVSConfig) -> Tuple[float, DVSConfig]:
    """Event camera under low-light ``level``: ``(gain, dvs_cfg)``.

    A simple model of the same scene lit less (the DVS is its own sensor, behind its own lens):

    * the irradiance it sees is scaled by ``gain = r18`` of the level (the relative luminance at
      18 % gray, ``2 ** -dEV``, :func:`degrade.summary`): the frames fed to the emulator are
      ``gain * clean``.  A log sensor is blind to a uniform gain except where it stops being
      logarithmic, which the emulator already models: near its dark offset (``log_eps``) log
      contrast is compressed, and the photoreceptor bandwidth falls with intensity
      (``lowpass``: cutoff ``f_c ~ Y + o``, so dim edges lag and smear);
    * photon shot noise: the background-activity (shot-noise) rate rises as the photocurrent
      falls; here ``shot_noise_rate_hz / gain`` (the rate is inversely proportional to the
      light, on top of the emulator's own darker-is-noisier luma factor).  Leak events come from
      junction leakage, not light: unchanged.

    ``'clean'`` gives ``(1.0, dvs)`` unchanged.  ``dvs`` is the sensor's normal-light config.
    """
    s = degrade.summary(level)  # ValueError on unknown names
    gain = 2.0 ** (-s["ev_reduction"])
    if gain >= 1.0:
        return 1.0, dvs
    return gain, dataclasses.replace(dvs, shot_noise_rate_hz=dvs.shot_noise_rate_hz / gain)


@struct.dataclass
class State:
    """One environment's state (leading batch axes after vmap).

    data: mjx.Data; obs: dict with 'rgb' (H, W, 3) float32 [0, 1] agentview,
    'wrist' (H, W, 3) (if rendered), 'proprio' (8,) float32, 'prei' (history, H, W, C)
    float32 in [0, 1] (if events; the event map history: PREI with C = 3 from the DVS, or the
    learned event source's maps), one ``(history, H, W, C)`` entry per extra event source, and
    with ``cfg.low_light`` on, 'rgb' / 'wrist' degraded and the clean renders in 'rgb_clean' /
    'wrist_clean'; success/done: () bool; t: () int32 control steps since reset;
    task: () int32; key: PRNG key; info: dict with 'nonfinite_action' () bool (sticky),
    'failed' () bool, 'dvs' DVSState (if events from the DVS), 'events' {obs key: carry} (learned
    event sources), 'frame_t_us' () int32 last frame time, 'reached' / 'lifted' () bool (sticky:
    the episode's progress on its task's probe object, False without one) and 'probe_z0' () float32
    (m, the probe's base height at reset).
    """

    data: mjx.Data
    obs: dict
    success: jax.Array
    done: jax.Array
    t: jax.Array
    task: jax.Array
    key: jax.Array
    info: dict


def _rot_zyx(yaw, pitch, roll):
    cz, sz, cy, sy, cx, sx = jnp.cos(yaw), jnp.sin(yaw), jnp.cos(pitch), jnp.sin(pitch), jnp.cos(roll), jnp.sin(roll)
    return jnp.array([
        [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
        [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
        [-sy, cy * sx, cy * cx],
    ])


def _euler_zyx(r):
    pitch = jnp.arcsin(jnp.clip(-r[2, 0], -1.0, 1.0))
    roll = jnp.arctan2(r[2, 1], r[2, 2])
    yaw = jnp.arctan2(r[1, 0], r[0, 0])
    return yaw, pitch, roll


def _axis_angle_mat(v):
    """Rotation matrix of an axis-angle vector v (3,) (Rodrigues, safe at 0)."""
    th2 = jnp.sum(v * v)
    th = jnp.sqrt(th2 + 1e-24)
    k = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    small = th2 < 1e-12
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / (th * th))
    return jnp.eye(3) + a * k + b * (k @ k)


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def _strong(tree):
    """Drop weak types so that the avals of reset's and step's states match exactly."""
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, x.dtype) if hasattr(x, "dtype") else x, tree)


_OBS_KEYS = ("rgb", "wrist", "proprio", "prei", "rgb_clean", "wrist_clean")


def _check_sources(cfg: EnvConfig, main, extras):
    """Validate the event sources of an Env (docs/env.md); returns ``(main or None, {name: source})``."""
    extras = {} if extras is None else extras
    if not isinstance(extras, Mapping):
        raise ValueError(f"extra_event_sources must be None or a mapping obs key -> EventSource, got "
                         f"{type(extras).__name__}")
    extras = dict(extras)
    if main is None and not extras:
        return None, {}
    named = ([("event_source", main)] if main is not None else []) + [(f"extra_event_sources[{k!r}]", v)
                                                                      for k, v in extras.items()]
    for what, src in named:
        if not isinstance(src, EventSource):
            raise ValueError(f"{what} must be an eventvla_jax.rgb2event.EventSource (make_event_source), got "
                             f"{type(src).__name__}")
        if src.kind not in LEARNED_SOURCES:
            raise ValueError(f"{what} has kind {src.kind!r}; the env's own DVS is event_source=None (EnvConfig.dvs / "
                             f"prei), a learned source is one of {list(LEARNED_SOURCES)}")
    for k in extras:
        if not isinstance(k, str) or not k.isidentifier() or k in _OBS_KEYS:
            raise ValueError(f"extra_event_sources keys must be identifiers other than {list(_OBS_KEYS)}, got {k!r}")
    if main is not None and not cfg.events:
        raise ValueError("event_source needs EnvConfig.events=True (it produces obs['prei'])")
    if cfg.event_camera != "agentview":
        raise ValueError(f"learned event sources see the agentview frames; EnvConfig.event_camera="
                         f"{cfg.event_camera!r} (the DVS on the wrist) cannot be combined with them")
    if cfg.low_light_events:
        raise ValueError("learned event sources see the clean frames; low_light_events=True (the dark DVS model) "
                         "cannot be combined with them")
    s = cfg.image_size
    for what, src in named:
        def probe(src=src):
            c0 = src.init(jax.random.PRNGKey(0), jnp.zeros((s, s, 3), jnp.float32), jnp.int32(0))
            m, c1 = src.step(c0, jnp.zeros((1, s, s, 3), jnp.float32), jnp.zeros((1,), jnp.int32))
            return c0, m, c1

        try:
            c0, m, c1 = jax.eval_shape(probe)
        except Exception as e:  # noqa: BLE001  (a network that does not fit the image size, ...)
            raise ValueError(f"{what} ({src.kind}) cannot run on {s}x{s} frames: {type(e).__name__}: {e}") from e
        if tuple(m.shape) != (s, s, src.channels) or m.dtype != jnp.float32:
            raise ValueError(f"{what} ({src.kind}) gives maps {m.dtype}{tuple(m.shape)}, expected "
                             f"float32{(s, s, src.channels)}")
        av = lambda t: [(x.shape, x.dtype) for x in jax.tree.leaves(t)]  # noqa: E731
        if jax.tree.structure(c0) != jax.tree.structure(c1) or av(c0) != av(c1):
            raise ValueError(f"{what} ({src.kind}): step changes the carry's structure or shapes")
    return main, extras


class Env:
    """A batched-able tabletop env over one scene and a tuple of tasks.

    Args:
      model: mujoco.MjModel from :func:`scene.build_scene`; info: its SceneInfo;
      tasks: non-empty sequence of :class:`TaskSpec`; cfg: :class:`EnvConfig`;
      event_source: None (the DVS emulator) or a learned
        :class:`~eventvla_jax.events.source.EventSource` feeding ``obs['prei']`` (docs/env.md);
      extra_event_sources: None or ``{obs key: learned EventSource}`` run alongside.
    """

    def __init__(self, model: mujoco.MjModel, info: scene_lib.SceneInfo, tasks: Sequence[TaskSpec],
                 cfg: EnvConfig = EnvConfig(), event_source=None,
                 extra_event_sources: Optional[Mapping[str, object]] = None):
        if not isinstance(cfg, EnvConfig):
            raise ValueError(f"cfg must be an EnvConfig, got {type(cfg).__name__}")
        tasks = tuple(tasks)
        if not tasks or not all(isinstance(t, TaskSpec) for t in tasks):
            raise ValueError("tasks must be a non-empty sequence of TaskSpec")
        if abs(model.opt.timestep - cfg.physics_dt) > 1e-9:
            raise ValueError(f"model timestep {model.opt.timestep} != cfg.physics_dt {cfg.physics_dt}")
        self.mj_model, self.info, self.tasks, self.cfg = model, info, tasks, cfg
        self.mx = mjx.put_model(model)
        self.rm = render_lib.make_render_model(model)
        # one jitted render per env (camera static): its call sites (reset, the step's sub-frames and control
        # frame) share one traced program per camera -- and, under vmap, one batching of it -- instead of tracing
        # the ray caster again at each (BENCHMARKS.md "Tracing the evaluation rollout")
        self._render_jit = jax.jit(self._render_view, static_argnums=1)
        # the tasks' initial-state samplers start from qpos0 with the fingers open
        self.qpos0 = jnp.asarray(model.qpos0, jnp.float32).at[jnp.asarray(info.finger_qpos_adr)].set(scene_lib.FINGER_OPEN)
        ee_j = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"ee_{k}") for k in ("x", "y", "z", "yaw", "pitch", "roll")]
        self._ee_lo = jnp.asarray(model.jnt_range[ee_j, 0], jnp.float32)
        self._ee_hi = jnp.asarray(model.jnt_range[ee_j, 1], jnp.float32)
        self._ee_q = jnp.asarray(info.ee_qpos_adr)
        self._fing_q = jnp.asarray(info.finger_qpos_adr)
        self._ee_a = jnp.asarray(info.ee_act)
        self._fing_a = jnp.asarray(info.finger_act)
        self._step_us = int(round(cfg.physics_dt * 1e6))
        self._frame_steps = cfg.n_substeps // cfg.frames_per_step
        # event camera: normal light, or in the dark of cfg.low_light (dark_event_model)
        self._event_gain, self._dvs_cfg = 1.0, cfg.dvs
        if cfg.low_light_events:
            self._event_gain, self._dvs_cfg = dark_event_model(cfg.low_light, cfg.dvs)
        self._set_probes()
        self._set_sources(event_source, extra_event_sources)

    def _set_probes(self) -> None:
        """Per task: its probe object's body id and bounding box in the body frame (TaskSpec.probe)."""
        info = self.info
        bad = [(t.name, t.probe) for t in self.tasks if t.probe is not None and t.probe not in info.qpos_adr]
        if bad:
            raise ValueError(f"task probes must be free objects of the scene, got {bad}; free objects: "
                             f"{sorted(info.qpos_adr)}")
        n = len(self.tasks)
        body, centre, half = np.zeros(n, np.int32), np.zeros((n, 3), np.float32), np.ones((n, 3), np.float32)
        for i, t in enumerate(self.tasks):
            if t.probe is None:
                continue
            hx, hy, hz = info.half_extent[t.probe]
            body[i] = info.body_id[t.probe]
            centre[i] = (0.0, 0.0, hz - info.bottom[t.probe])  # the box spans [-bottom, 2 hz - bottom] in z
            half[i] = (hx, hy, hz)
        self.has_probe = np.asarray([t.probe is not None for t in self.tasks])
        self._probe_body, self._probe_centre, self._probe_half = jnp.asarray(body), jnp.asarray(centre), jnp.asarray(half)
        self._has_probe = jnp.asarray(self.has_probe)

    def probe_progress(self, data, task, z0):
        """``(near, raised)`` () bool: the TCP within :data:`REACH_MARGIN` of the probe's box and the
        probe's base more than :data:`LIFT_HEIGHT` above ``z0`` (m); both False without a probe."""
        b = self._probe_body[task]
        near = predicates.point_in_body_box(data, data.site_xpos[self.info.tcp_site], b, self._probe_centre[task],
                                            self._probe_half[task], REACH_MARGIN)
        raised = data.xpos[b][2] - z0 > LIFT_HEIGHT
        return near & self._has_probe[task], raised & self._has_probe[task]

    def _set_sources(self, event_source, extra_event_sources) -> None:
        main, extras = _check_sources(self.cfg, event_source, extra_event_sources)
        self.event_source, self.extra_event_sources = main, extras
        # the event camera (obs['prei']): the learned main source, else the DVS emulator of cfg.dvs /
        # cfg.prei (in the dark of cfg.low_light with low_light_events); then the extra sources
        camera = main
        if camera is None and self.cfg.events:
            camera = dvs_source(self._dvs_cfg, self.cfg.prei, gain=self._event_gain)
        self._sources = ((("prei", camera),) if camera is not None else ()) + tuple(extras.items())
        # every DVS-rate frame is rendered only for the DVS emulator; a learned source or no event
        # camera at all needs only the control-rate frame (the last sub-step's)
        self._all_frames = camera is not None and camera.kind == DVS_PREI
        # the view of the DVS-rate frames: the wrist only when the DVS sits there
        self._event_view = self.cfg.event_camera if self._all_frames else "agentview"
        # interpolated sub-frames: one render of the event view per step, the rest from the previous step's frame
        self._interp = self._all_frames and self.cfg.event_frames == "interp"
        self._reset_b = jax.jit(jax.vmap(self.reset))
        self._step_b = jax.jit(jax.vmap(self.step))

    def with_event_source(self, event_source=None, extra_event_sources: Optional[Mapping[str, object]] = None
                          ) -> "Env":
        """A new Env like this one (same model, tasks and cfg; the MJX and render models are shared)
        whose event camera is ``event_source`` (None: the DVS emulator) plus ``extra_event_sources``."""
        new = copy.copy(self)
        new._set_sources(event_source, extra_event_sources)
        return new

    # ------------------------------------------------------------ pieces
    @property
    def num_tasks(self) -> int:
        return len(self.tasks)

    def _render_obs(self, data, camera):
        return self._render_jit(data, camera)

    def _render_view(self, data, camera):
        s = self.cfg.image_size
        return render_lib.render(self.rm, data, camera, s, s, self.cfg.shadows)

    def proprio(self, data) -> jax.Array:
        """(8,) float32: TCP pos (3, m), yaw/pitch/roll (3, rad), finger openings (2, m)."""
        return jnp.concatenate([
            data.site_xpos[self.info.tcp_site], data.qpos[self._ee_q[3:]], data.qpos[self._fing_q],
        ]).astype(jnp.float32)

    def success(self, data, task) -> jax.Array:
        """() bool: the success predicate of task index ``task`` (int32 scalar) on ``data``."""
        branches = [lambda d, f=t.success_fn: jnp.asarray(f(self.info, d), bool).reshape(()) for t in self.tasks]
        return jax.lax.switch(task, branches, data) if len(branches) > 1 else branches[0](data)

    def initial_qpos(self, key, task) -> jax.Array:
        """(nq,) float32 initial joint positions of task index ``task`` sampled from ``key``."""
        nq = self.mj_model.nq
        inits = [lambda k, f=t.init_fn: jnp.asarray(f(k, self.qpos0), jnp.float32).reshape(nq) for t in self.tasks]
        return jax.lax.switch(task, inits, key) if len(inits) > 1 else inits[0](key)

    def render_qpos(self, qpos, camera: str = "agentview") -> jax.Array:
        """(H, W, 3) float32 in [0, 1]: ``camera``'s clean render of the joint configuration ``qpos``
        (nq,) (kinematics only, as at reset).  After physics step ``j`` the env shows
        ``render_qpos(qpos_{j-1})`` (docs/env.md; a stove's burner colour there follows ``qpos_j``)."""
        data = mjx.make_data(self.mx).replace(qpos=jnp.asarray(qpos, jnp.float32))
        data = mjx.camlight(self.mx, mjx.kinematics(self.mx, data))
        return self._render_obs(data, camera)

    def _obs(self, data, rgb, ev, key, t, wrist=None):
        """The observation dict; ``wrist``: the wrist view if already rendered (the wrist event camera's frame)."""
        obs = {"rgb": rgb, "proprio": self.proprio(data)}
        if self.cfg.render_wrist:
            obs["wrist"] = self._render_obs(data, "wrist") if wrist is None else wrist
        obs.update(ev)
        if self.cfg.low_light_on:
            k_rgb, k_wrist = low_light_keys(key, t)
            obs["rgb_clean"] = rgb
            obs["rgb"] = degrade.apply(rgb, self.cfg.low_light, k_rgb)
            if self.cfg.render_wrist:
                obs["wrist_clean"] = obs["wrist"]
                obs["wrist"] = degrade.apply(obs["wrist"], self.cfg.low_light, k_wrist)
        return obs

    # ------------------------------------------------------------ reset
    def reset(self, key, task_index) -> State:
        """Initial state of one env: task ``task_index`` (int32 scalar) sampled from ``key``."""
        task = jnp.clip(jnp.asarray(task_index, jnp.int32), 0, self.num_tasks - 1)
        k_init, k_dvs, k_next = jax.random.split(key, 3)
        qpos = self.initial_qpos(k_init, task)
        data = mjx.make_data(self.mx)
        ctrl = jnp.zeros((self.mj_model.nu,), jnp.float32)
        ctrl = ctrl.at[self._ee_a].set(qpos[self._ee_q]).at[self._fing_a].set(qpos[self._fing_q])
        data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), ctrl=ctrl)
        # kinematics only (what the renderer, proprio and predicates read): mjx.step runs the full forward
        data = mjx.camlight(self.mx, mjx.kinematics(self.mx, data))
        rgb = self._render_obs(data, "agentview")
        wrist = self._render_obs(data, "wrist") if self._event_view == "wrist" else None
        dvs_frame = rgb if wrist is None else wrist  # the first frame the DVS sees (its view)
        info = {"nonfinite_action": jnp.array(False), "failed": jnp.array(False), "frame_t_us": jnp.int32(0)}
        z0 = data.xpos[self._probe_body[task]][2]
        info["probe_z0"] = z0
        info["reached"], info["lifted"] = self.probe_progress(data, task, z0)
        s = self.cfg.image_size
        ev, carries = {}, {}
        for name, src in self._sources:
            if src.kind == DVS_PREI:  # the emulator: state info['dvs'], key k_dvs
                info["dvs"] = src.init(k_dvs, dvs_frame, jnp.int32(0))
                if self._interp:  # the frame the next step's sub-frames start from
                    info["ev_frame"] = dvs_frame
            else:  # learned: state info['events'][name]; the i-th learned source's key is fold_in(k_dvs, i)
                carries[name] = src.init(jax.random.fold_in(k_dvs, len(carries) + 1), rgb, jnp.int32(0))
            ev[name] = jnp.zeros((self.cfg.history, s, s, src.channels), jnp.float32)
        if carries:
            info["events"] = carries
        success = self.success(data, task)
        state = State(data=data, obs=self._obs(data, rgb, ev, k_next, jnp.int32(0), wrist), success=success,
                      done=success, t=jnp.int32(0), task=task, key=k_next, info=info)
        return _strong(state)

    # ------------------------------------------------------------ action -> targets
    def targets(self, data, action):
        """New actuator targets (nu,) from the previous ones (data.ctrl) and a clipped 7-D action."""
        cfg = self.cfg
        a = jnp.clip(action, -1.0, 1.0)
        prev = data.ctrl[self._ee_a]
        q = data.qpos[self._ee_q]
        pos = prev[:3] + a[:3] * cfg.pos_scale
        pos = jnp.clip(pos, q[:3] - cfg.max_lead, q[:3] + cfg.max_lead)
        r_new = _axis_angle_mat(a[3:6] * cfg.rot_scale) @ _rot_zyx(prev[3], prev[4], prev[5])
        yaw, pitch, roll = _euler_zyx(r_new)
        yaw = prev[3] + _wrap(yaw - prev[3])
        roll = prev[5] + _wrap(roll - prev[5])
        ang = jnp.stack([yaw, pitch, roll])
        ang = jnp.clip(ang, q[3:] - cfg.max_lead_rot, q[3:] + cfg.max_lead_rot)
        ee = jnp.clip(jnp.concatenate([pos, ang]), self._ee_lo, self._ee_hi)
        g = (a[6] + 1.0) * 0.5
        finger = scene_lib.FINGER_OPEN * (1.0 - g) + FINGER_CLOSED_TARGET * g
        return data.ctrl.at[self._ee_a].set(ee).at[self._fing_a].set(finger)

    # ------------------------------------------------------------ step
    def step(self, state: State, action) -> State:
        """One control step of one env; ``action`` (7,) float in [-1, 1] (docs/env.md)."""
        return self._step(state, action, trace=False)[0]

    def step_trace(self, state: State, action) -> Tuple[State, jax.Array]:
        """:meth:`step` plus ``qpos`` (n_substeps, nq) float32: the joint positions after each physics
        sub-step of this control step (``qpos[-1]`` is the new ``data.qpos``; a done state, frozen,
        repeats its qpos)."""
        return self._step(state, action, trace=True)

    def _physics(self, data, trace: bool):
        """The physics of one control step: ``(data, frames (F, H, W, 3), qpos (n_substeps, nq) or None)``;
        F = frames_per_step with the DVS (frame f after ``(f + 1) * n_substeps / F`` sub-steps, the event
        camera's view: ``cfg.event_camera``), else 1 (the last, agentview)."""
        cfg = self.cfg

        def physics(d, _):
            d = mjx.step(self.mx, d)
            return d, (d.qpos if trace else None)

        if not self._all_frames or self._interp:  # one render: the control-rate frame (of the event view if interp)
            data, q = jax.lax.scan(physics, data, None, length=cfg.n_substeps)
            return data, self._render_obs(data, self._event_view)[None], q

        def frame(d, _):
            d, q = jax.lax.scan(physics, d, None, length=self._frame_steps)
            return d, (self._render_obs(d, self._event_view), q)

        data, (frames, q) = jax.lax.scan(frame, data, None, length=cfg.frames_per_step)
        if trace:
            q = q.reshape((cfg.n_substeps,) + q.shape[2:])
        return data, frames, q

    def _step(self, state: State, action, trace: bool):
        action = jnp.asarray(action)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},) per env, got {action.shape}")
        if not jnp.issubdtype(action.dtype, jnp.floating):
            raise ValueError(f"action must be floating point, got {action.dtype}")
        action = action.astype(jnp.float32)
        finite = jnp.all(jnp.isfinite(action))
        action = jnp.where(finite, action, 0.0)
        cfg = self.cfg
        data = state.data.replace(ctrl=self.targets(state.data, action))
        data, frames, qtrace = self._physics(data, trace)
        info = dict(state.info)
        if self._interp:  # the DVS sub-frames from the last step's frame to this one, in log intensity
            frames = log_interp_frames(state.info["ev_frame"], frames[-1], cfg.frames_per_step, self._dvs_cfg.log_eps)
            info["ev_frame"] = frames[-1]
        # time of the state shown by frame f (docs/env.md), µs since reset
        t0 = state.t * (cfg.n_substeps * self._step_us)
        offs = (jnp.arange(1, cfg.frames_per_step + 1, dtype=jnp.int32) * self._frame_steps - 1) * self._step_us
        ts = (t0 + offs)[-frames.shape[0]:]
        ev, carries = {}, {}
        for name, src in self._sources:
            if src.kind == DVS_PREI:  # the emulator sees every DVS-rate frame of the step
                m, info["dvs"] = src.step(state.info["dvs"], frames, ts)
            else:  # a learned source the clean control-rate frame only (docs/env.md)
                m, carries[name] = src.step(state.info["events"][name], frames[-1:], ts[-1:])
            ev[name] = jnp.concatenate([state.obs[name][1:], jnp.asarray(m, jnp.float32)[None]], 0)
        if carries:
            info["events"] = carries
        bad_physics = ~jnp.all(jnp.isfinite(data.qpos))
        info["nonfinite_action"] = state.info["nonfinite_action"] | ~finite
        failed = state.info["failed"] | ~finite | bad_physics
        info["failed"] = failed
        info["frame_t_us"] = ts[-1]
        near, raised = self.probe_progress(data, state.task, state.info["probe_z0"])
        info["reached"], info["lifted"] = state.info["reached"] | near, state.info["lifted"] | raised
        success = self.success(data, state.task) & ~failed
        t = state.t + 1
        done = success | failed | (t >= cfg.horizon)
        if self._event_view == "wrist":  # the DVS frames are wrist views: the last one is the wrist obs
            rgb, wrist = self._render_obs(data, "agentview"), frames[-1]
        else:
            rgb, wrist = frames[-1], None
        new = State(data=data, obs=self._obs(data, rgb, ev, state.key, t, wrist), success=success, done=done,
                    t=t, task=state.task, key=state.key, info=info)
        new = jax.tree.map(lambda a, b: jnp.where(state.done, a, b), state, new)  # done states stay frozen
        if trace:
            qtrace = jnp.where(state.done, jnp.broadcast_to(state.data.qpos, qtrace.shape), qtrace)
        return _strong(new), qtrace

    # ------------------------------------------------------------ host-side batched entry points
    def reset_batch(self, keys, task_indices) -> State:
        """Validated, jitted, vmapped reset: keys (B, 2) uint32 or (B,) typed keys; task_indices (B,) ints."""
        keys = jnp.asarray(keys) if not isinstance(keys, jax.Array) else keys
        tasks = np.asarray(task_indices)
        if tasks.ndim != 1 or not np.issubdtype(tasks.dtype, np.integer):
            raise ValueError(f"task_indices must be a 1-D int array, got shape {tasks.shape} dtype {tasks.dtype}")
        if tasks.size and (tasks.min() < 0 or tasks.max() >= self.num_tasks):
            raise ValueError(f"task indices must be in [0, {self.num_tasks}), got {tasks.min()}..{tasks.max()}")
        if keys.shape[0] != tasks.shape[0]:
            raise ValueError(f"need one key per env: {keys.shape[0]} keys for {tasks.shape[0]} tasks")
        return self._reset_b(keys, jnp.asarray(tasks, jnp.int32))

    def step_batch(self, state: State, actions) -> State:
        """Validated, jitted, vmapped step: actions (B, 7) float for a batch of B states."""
        actions = np.asarray(actions) if not isinstance(actions, jax.Array) else actions
        b = state.t.shape
        if len(b) != 1:
            raise ValueError(f"step_batch expects a batched state with shape (B,), got t.shape {b}")
        if actions.shape != (b[0], ACTION_DIM):
            raise ValueError(f"actions must have shape ({b[0]}, {ACTION_DIM}), got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.floating):
            raise ValueError(f"actions must be floating point, got {actions.dtype}")
        return self._step_b(state, jnp.asarray(actions, jnp.float32))
