"""Closed-loop rollouts of a policy in an MJX :class:`~eventvla_jax.sim.env.Env`, on device.

``make_rollout(env, policy, cfg, tokenizer=...)`` returns a :class:`Rollout`; calling it as
``rollout(params, keys (L, E), task_idx (E,), levels (L,))`` runs ``E`` episodes under each of
``L`` low-light levels and returns a :class:`RolloutResult`.  One ``jit`` holds the whole
episode: a ``lax.scan`` over control steps whose body steps the ``(L, E)`` grid of envs
(``vmap`` over envs inside ``vmap`` over levels) and calls the policy on the flattened
``L * E`` batch.  Nothing returns to the host inside an episode.  The policy parameters are an
argument (an ``nnx.State``), so one compiled rollout serves every checkpoint of one config.

Per control step ``k = 0 .. T-1`` (``T = cfg.max_steps``, default the env's horizon, which for a
suite env from :func:`eventvla_jax.sim.tasks.make_suite_env` is the suite horizon plus the
wait steps):

* ``k < wait_steps``: the no-op action (zeros, gripper open = -1), as OpenVLA/OFT's LIBERO
  evaluation lets objects settle.
* otherwise, with ``i = k - wait_steps``: if ``i % replan == 0`` the policy is run on the
  current observation -- agentview RGB degraded by the env's level with the key
  ``fold_in(degrade_key, k)`` (``degrade.apply``), proprio, the task's instruction tokens,
  and the event history (the env's DVS-based PREI history, or a learned
  :class:`~eventvla_jax.events.source.EventSource` fed with the clean control-rate frames:
  the event sensor is a separate camera, not affected by the RGB degradation) -- giving a
  ``K``-step chunk; the action executed is ``chunk[i % replan]``.
* the env steps; a done env (success, failure or horizon) is frozen by ``Env.step`` (the env
  checks success at every step, the wait steps included, unlike OpenVLA's loop, which only
  starts checking after them; objects settling do not complete a task in practice).  When
  every env of the grid is done, the remaining steps skip physics and policy (``lax.cond`` on a
  scalar; results are unchanged since done states are frozen).

The replan decision depends only on ``k`` (a scalar shared by the grid), so the policy call is
a real conditional, not a masked select.  Episode key ``keys[l, e]`` splits into the reset key
and the degradation key; giving the same key to every level (:func:`episode_keys` with
``paired=True``) evaluates every level on the same initial states.

The suite lookup (:func:`suite_env`, :func:`task_indices`) imports :mod:`eventvla_jax.sim.tasks`
lazily.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from .. import degrade
from ..model import Batch, EventVLAPolicy, PolicyConfig, WordTokenizer
from ..events.source import DVS_PREI, SOURCE_CHANNELS
from ..sim.env import ACTION_DIM, PROPRIO_DIM, Env

__all__ = ["RolloutConfig", "RolloutResult", "Rollout", "make_rollout", "policy_actions", "episode_keys", "as_levels",
           "suite_env", "suite_horizon", "check_suites", "task_indices", "load_policy"]


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static rollout settings.

    replan: policy call every ``replan`` control steps (None = the policy's chunk length K;
      must be in [1, K]); wait_steps: no-op steps at the start (LIBERO: 10); max_steps: control
      steps of the scan including the wait steps (None = ``env.cfg.horizon``; at most that);
    use_events: False runs "Ours w/o event" (the event pathway switched off, no events fed);
    use_images: False feeds the policy zeros for its RGB (agentview and wrist view), the constant that
      ``TrainConfig.image_dropout`` and a blind policy's vision encoder see ("Ours w/o image");
    video_every: 0 = no frames, else keep the observation of env 0 of every level every
      ``video_every`` steps (clean RGB, degraded RGB, newest event map);
    record_actions: also return every executed action ``(L, E, T, 7)``;
    skip_done: skip physics / policy once every env is done (identical results, less work).
    """

    replan: Optional[int] = None
    wait_steps: int = 10
    max_steps: Optional[int] = None
    use_events: bool = True
    use_images: bool = True
    video_every: int = 0
    record_actions: bool = False
    skip_done: bool = True

    def __post_init__(self):
        def whole(name, lo, allow_none=False):
            v = getattr(self, name)
            if allow_none and v is None:
                return
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ValueError(f"RolloutConfig.{name} must be an int >= {lo}{' or None' if allow_none else ''}, "
                                 f"got {v!r}")

        whole("replan", 1, allow_none=True)
        whole("wait_steps", 0)
        whole("max_steps", 1, allow_none=True)
        whole("video_every", 0)
        for name in ("use_events", "use_images", "record_actions", "skip_done"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"RolloutConfig.{name} must be a bool, got {getattr(self, name)!r}")


@struct.dataclass
class RolloutResult:
    """Outcome of an ``(L, E)`` grid of episodes (levels x envs).

    success (L, E) bool: the task's predicate held when the episode ended;
    steps (L, E) int32: control steps executed (wait steps included; < T means it ended early);
    nonfinite (L, E) bool: the policy emitted a non-finite action (the env zeroed it and
      failed the episode); failed (L, E) bool: the env's failure flag (non-finite action or
      physics); plans () int32: policy calls made (each on the whole grid);
    frames: None or dict 'rgb' / 'degraded' (L, F, H, W, 3), 'events' (L, F, H, W, C) float32 in
      [0, 1] (the newest event map; zeros without events) and 'proprio' (L, F, 8) of env 0: the
      observation before steps 0, video_every, ... (F = ceil(T / video_every)); at a replan step
      'degraded' is exactly the image the policy saw (zeros with ``use_images=False``);
    actions: None or (L, E, T, 7) float32 executed actions;
    reached / lifted (L, E) bool: the episode's progress on its task's probe object
      (``State.info``; :func:`eventvla_jax.sim.env.failure_phase` turns them into failure phases).
    """

    success: jax.Array
    steps: jax.Array
    nonfinite: jax.Array
    failed: jax.Array
    plans: jax.Array
    frames: Optional[dict] = None
    actions: Optional[jax.Array] = None
    reached: Optional[jax.Array] = None
    lifted: Optional[jax.Array] = None


# ----------------------------------------------------------------------------- host helpers


def episode_keys(seed: int, num_levels: int, num_envs: int, *, paired: bool = True) -> jax.Array:
    """``(L, E, 2)`` uint32 episode keys from an int ``seed``.

    paired=True: every level gets the same E keys (same initial states and the same noise
    draws across levels: common random numbers); False: independent keys per level."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        raise ValueError(f"seed must be an int, got {seed!r}")
    if num_levels < 1 or num_envs < 1:
        raise ValueError(f"num_levels and num_envs must be >= 1, got {num_levels}, {num_envs}")
    base = jax.random.PRNGKey(int(seed))
    if paired:
        k = jax.random.split(base, num_envs)
        return jnp.broadcast_to(k[None], (num_levels,) + k.shape)
    return jax.random.split(base, num_levels * num_envs).reshape(num_levels, num_envs, -1)


def as_levels(levels: Union[degrade.LowLight, Sequence[Union[str, degrade.LowLight]]]) -> degrade.LowLight:
    """Level names / LowLights -> stacked :class:`~eventvla_jax.degrade.LowLight` with (L,) float32 fields.

    Unknown names raise ValueError (from :func:`degrade.get_level`)."""
    if isinstance(levels, degrade.LowLight):
        shapes = {np.shape(getattr(levels, f.name)) for f in dataclasses.fields(levels)}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError(f"stacked LowLight fields must all have shape (L,), got shapes {sorted(shapes)}")
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), levels)
    if isinstance(levels, str):
        raise ValueError(f"levels must be a sequence of level names, got the single str {levels!r}")
    return degrade.stack_levels(list(levels))


def _instruction_tokens(env: Env, tokenizer, pcfg: PolicyConfig) -> tuple[np.ndarray, np.ndarray]:
    """(num_tasks, max_text_len) int32 ids and bool mask of the env's task instructions."""
    if isinstance(tokenizer, WordTokenizer):
        if tokenizer.vocab_size > pcfg.vocab_size:
            raise ValueError(f"tokenizer has {tokenizer.vocab_size} ids but the policy's vocab_size is "
                             f"{pcfg.vocab_size}")
        ids, mask = tokenizer.encode([t.instruction for t in env.tasks], pcfg.max_text_len)
    elif isinstance(tokenizer, (tuple, list)) and len(tokenizer) == 2:
        ids, mask = np.asarray(tokenizer[0]), np.asarray(tokenizer[1])
        n = env.num_tasks
        if ids.ndim != 2 or ids.shape[0] != n or not (1 <= ids.shape[1] <= pcfg.max_text_len):
            raise ValueError(f"instruction ids must have shape ({n}, L) with 1 <= L <= {pcfg.max_text_len}, "
                             f"got {ids.shape}")
        if not np.issubdtype(ids.dtype, np.integer) or ids.min() < 0 or ids.max() >= pcfg.vocab_size:
            raise ValueError(f"instruction ids must be ints in [0, {pcfg.vocab_size}), got dtype {ids.dtype}")
        if mask.shape != ids.shape or mask.dtype != np.bool_:
            raise ValueError(f"instruction mask must be bool with shape {ids.shape}, got {mask.dtype} {mask.shape}")
    else:
        raise ValueError("tokenizer must be a WordTokenizer or a pair (ids (num_tasks, L) int, mask (num_tasks, L) "
                         f"bool), got {type(tokenizer).__name__}")
    empty = [env.tasks[i].name for i in range(env.num_tasks) if not mask[i].any()]
    if empty:
        raise ValueError(f"instructions of tasks {empty} encode to no tokens")
    return np.asarray(ids, np.int32), np.asarray(mask, bool)


def _check_compat(env: Env, pcfg: PolicyConfig, cfg: RolloutConfig, event_source) -> tuple[int, int]:
    """ValueError if the policy config does not fit the env; returns (replan, max_steps)."""
    ecfg = env.cfg
    if pcfg.image_size != ecfg.image_size:
        raise ValueError(f"policy image_size {pcfg.image_size} != env image_size {ecfg.image_size}")
    if pcfg.proprio_dim != PROPRIO_DIM or pcfg.action_dim != ACTION_DIM:
        raise ValueError(f"policy proprio_dim/action_dim must be {PROPRIO_DIM}/{ACTION_DIM} for this env, got "
                         f"{pcfg.proprio_dim}/{pcfg.action_dim}")
    if getattr(ecfg, "low_light_on", False):
        raise ValueError(f"the env degrades its own RGB (EnvConfig.low_light={ecfg.low_light!r}); the rollout "
                         "applies each level itself, so pass an env with low_light=None")
    if pcfg.use_wrist and not ecfg.render_wrist:
        raise ValueError("policy uses the wrist camera (use_wrist=True) but the env does not render it "
                         "(EnvConfig.render_wrist=False)")
    if cfg.use_events and pcfg.has_events:
        if event_source is None:
            if not ecfg.events:
                raise ValueError("the policy's event pathway needs events but the env has EnvConfig.events=False "
                                 "(enable events, pass an event_source, or use use_events=False)")
            if pcfg.event_repr != "prei" or pcfg.event_channels != SOURCE_CHANNELS[DVS_PREI]:
                raise ValueError(f"the env produces PREI maps (3 channels); the policy expects "
                                 f"event_repr={pcfg.event_repr!r} ({pcfg.event_channels} channels)")
            if pcfg.history_len != ecfg.history:
                raise ValueError(f"policy history_len {pcfg.history_len} != env PREI history {ecfg.history}")
            if pcfg.event_camera != ecfg.event_camera:
                raise ValueError(f"the policy's events come from the event camera at {pcfg.event_camera!r} but the "
                                 f"env's sits at {ecfg.event_camera!r} (EnvConfig.event_camera)")
        else:
            ch = getattr(event_source, "channels", None)
            if not (callable(getattr(event_source, "init", None)) and callable(getattr(event_source, "step", None))):
                raise ValueError(f"event_source must be an EventSource (init/step), got {type(event_source).__name__}")
            if getattr(event_source, "kind", "") == DVS_PREI:
                raise ValueError("event_source 'dvs_prei' duplicates the env's own DVS; pass event_source=None "
                                 "and EnvConfig(events=True) instead")
            if ch != pcfg.event_channels:
                raise ValueError(f"event_source gives {ch}-channel maps; the policy expects "
                                 f"event_repr={pcfg.event_repr!r} ({pcfg.event_channels} channels)")
    k = pcfg.chunk_len
    replan = k if cfg.replan is None else cfg.replan
    if replan > k:
        raise ValueError(f"replan {replan} must be <= the policy's chunk length {k}")
    steps = ecfg.horizon if cfg.max_steps is None else cfg.max_steps
    if steps > ecfg.horizon:
        raise ValueError(f"max_steps {steps} exceeds the env horizon {ecfg.horizon} (the env ends episodes there)")
    if steps <= cfg.wait_steps:
        raise ValueError(f"max_steps {steps} must exceed wait_steps {cfg.wait_steps} (the policy would never act)")
    return replan, steps


def _key_grid(keys, shape: tuple[int, int]) -> jax.Array:
    keys = keys if isinstance(keys, jax.Array) else jnp.asarray(keys)
    typed = jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key)
    want = shape if typed else shape + (2,)
    if tuple(keys.shape) != want or (not typed and keys.dtype != jnp.uint32):
        raise ValueError(f"keys must be (L, E) typed keys or (L, E, 2) uint32 with (L, E) = {shape}, "
                         f"got {keys.dtype} {tuple(keys.shape)}")
    return keys


# ----------------------------------------------------------------------------- the rollout


class Rollout:
    """A compiled closed-loop rollout (see the module doc); build with :func:`make_rollout`.

    ``__call__(params, keys, task_idx, levels) -> RolloutResult`` validates on the host and runs
    the jitted function ``self.fn(params, keys, task_idx, levels)`` (also usable directly).
    Attributes: env, policy_cfg, cfg, replan, steps (T), tokens / token_mask (num_tasks, L).
    """

    def __init__(self, env: Env, policy, cfg: RolloutConfig, tokenizer, event_source=None):
        if not isinstance(env, Env):
            raise ValueError(f"env must be an eventvla_jax.sim.env.Env, got {type(env).__name__}")
        if not isinstance(cfg, RolloutConfig):
            raise ValueError(f"cfg must be a RolloutConfig, got {type(cfg).__name__}")
        if not isinstance(policy, nnx.Module) or not isinstance(getattr(policy, "cfg", None), PolicyConfig):
            raise ValueError("policy must be an nnx.Module with a PolicyConfig .cfg (e.g. EventVLAPolicy or "
                             f"abstract_policy(cfg)), got {type(policy).__name__}")
        self.env, self.cfg, self.policy_cfg = env, cfg, policy.cfg
        self.event_source = event_source
        self.replan, self.steps = _check_compat(env, policy.cfg, cfg, event_source)
        self.tokens, self.token_mask = _instruction_tokens(env, tokenizer, policy.cfg)
        self.graphdef, abstract = nnx.split(policy)
        self._param_spec = jax.tree.map(lambda x: (tuple(np.shape(x)), jnp.dtype(x.dtype)), abstract)
        self._param_struct = jax.tree.structure(abstract)
        self.fn = jax.jit(self._run)

    # -- validation ---------------------------------------------------------------------------
    def check_params(self, params) -> None:
        """ValueError unless ``params`` has the structure, shapes and dtypes of the policy's state."""
        if jax.tree.structure(params) != self._param_struct:
            raise ValueError("policy params do not match the policy this rollout was built for (different "
                             "module tree: a checkpoint of another variant or config?)")
        got = jax.tree.map(lambda x: (tuple(np.shape(x)), jnp.dtype(x.dtype)), params)
        bad = [(jax.tree_util.keystr(p), a, b) for (p, a), b in
               zip(jax.tree_util.tree_leaves_with_path(self._param_spec, is_leaf=lambda x: isinstance(x, tuple)),
                   jax.tree.leaves(got, is_leaf=lambda x: isinstance(x, tuple))) if a != b]
        if bad:
            p, a, b = bad[0]
            raise ValueError(f"policy params mismatch at {p}: expected {a}, got {b} ({len(bad)} leaves differ)")

    def __call__(self, params, keys, task_idx, levels) -> RolloutResult:
        self.check_params(params)
        lv = as_levels(levels)
        n_lv = int(np.shape(lv.exposure)[0])
        tasks = np.asarray(task_idx)
        if tasks.ndim != 1 or tasks.size == 0 or not np.issubdtype(tasks.dtype, np.integer):
            raise ValueError(f"task_idx must be a non-empty 1-D int array (E,), got {tasks.dtype} {tasks.shape}")
        if tasks.min() < 0 or tasks.max() >= self.env.num_tasks:
            raise ValueError(f"task indices must be in [0, {self.env.num_tasks}), got {tasks.min()}..{tasks.max()}")
        keys = _key_grid(keys, (n_lv, tasks.shape[0]))
        return self.fn(params, keys, jnp.asarray(tasks, jnp.int32), lv)

    # -- the jitted episode -------------------------------------------------------------------
    def _run(self, params, keys, task_idx, levels: degrade.LowLight) -> RolloutResult:
        env, cfg, pcfg = self.env, self.cfg, self.policy_cfg
        n_lv, n_env = keys.shape[:2]
        wait, replan, steps, every = cfg.wait_steps, self.replan, self.steps, cfg.video_every
        use_ev = cfg.use_events and pcfg.has_events
        src = self.event_source if use_ev else None

        def split2(k):
            a, b = jax.random.split(k)
            return a, b

        k_reset, k_deg = _vmap_grid(split2)(keys)
        tasks_grid = jnp.broadcast_to(task_idx[None], (n_lv, n_env))
        state = _vmap_grid(env.reset)(k_reset, tasks_grid)
        tok = jnp.asarray(self.tokens)[task_idx]  # (E, Lt)
        tmask = jnp.asarray(self.token_mask)[task_idx]
        b = n_lv * n_env

        lv_grid = jax.tree.map(lambda a: jnp.broadcast_to(a[:, None], (n_lv, n_env) + a.shape[1:]), levels)
        deg_one = _vmap_grid(lambda img, key, lv: degrade.apply(img, lv, key))

        def deg_grid(img, key):  # (L, E, H, W, 3), keys (L, E): each env's image at its level
            return deg_one(img, key, lv_grid)

        def step_keys(k):
            return _vmap_grid(lambda kk: jax.random.fold_in(kk, k))(k_deg)

        if src is not None:
            s = env.cfg.image_size
            src_carry = _vmap_grid(lambda kk, img: src.init(jax.random.fold_in(kk, 0x5EED), img, 0))(
                k_reset, state.obs["rgb"])
            ev_hist = jnp.zeros((n_lv, n_env, pcfg.history_len, s, s, pcfg.event_channels), jnp.float32)
        else:
            src_carry, ev_hist = None, None

        def events_of(st, hist):
            if not use_ev:
                return None
            return st.obs["prei"] if src is None else hist

        def plan(st, hist, k):
            if cfg.use_images:
                kk = step_keys(k)
                rgb = deg_grid(st.obs["rgb"], kk)
                wrist = None
                if pcfg.use_wrist:
                    kw = _vmap_grid(lambda x: jax.random.fold_in(x, 1))(kk)
                    wrist = deg_grid(st.obs["wrist"], kw).reshape((b,) + rgb.shape[2:])
            else:  # "w/o image": zeros for the policy's RGB, no degradation computed
                rgb = jnp.zeros(st.obs["rgb"].shape, jnp.float32)
                wrist = jnp.zeros((b,) + rgb.shape[2:], jnp.float32) if pcfg.use_wrist else None
            ev = events_of(st, hist)
            batch = Batch(
                rgb=rgb.reshape((b,) + rgb.shape[2:]),
                proprio=st.obs["proprio"].reshape(b, -1).astype(jnp.float32),
                tokens=jnp.broadcast_to(tok[None], (n_lv,) + tok.shape).reshape(b, -1),
                token_mask=jnp.broadcast_to(tmask[None], (n_lv,) + tmask.shape).reshape(b, -1),
                events=None if ev is None else ev.reshape((b,) + ev.shape[2:]).astype(jnp.float32),
                wrist=wrist,
            )
            acts = policy_actions(self.graphdef, params, batch, cfg.use_events)
            return acts.reshape(n_lv, n_env, pcfg.chunk_len, pcfg.action_dim)

        def env_step(st, sc, hist, action):
            new = _vmap_grid(env.step)(st, action)
            if src is not None:

                def one(c, frame, t, done, h):
                    m, c2 = src.step(c, frame[None], jnp.reshape(t, (1,)))
                    h2 = jnp.concatenate([h[1:], m[None].astype(jnp.float32)], 0)
                    keep = lambda a, bb: jnp.where(done, a, bb)  # noqa: E731  done envs stay frozen
                    return jax.tree.map(keep, c, c2), keep(h, h2)

                sc, hist = _vmap_grid(one)(sc, new.obs["rgb"], new.info["frame_t_us"], st.done, hist)
            return new, sc, hist

        noop = jnp.zeros((ACTION_DIM,), jnp.float32).at[6].set(-1.0)
        chunk0 = jnp.zeros((n_lv, n_env, pcfg.chunk_len, pcfg.action_dim), jnp.float32)
        n_frames = -(-steps // every) if every else 0
        if every:
            s = env.cfg.image_size
            c_ev = pcfg.event_channels if src is not None else 3
            frames0 = {"rgb": jnp.zeros((n_lv, n_frames, s, s, 3), jnp.float32),
                       "degraded": jnp.zeros((n_lv, n_frames, s, s, 3), jnp.float32),
                       "events": jnp.zeros((n_lv, n_frames, s, s, c_ev), jnp.float32),
                       "proprio": jnp.zeros((n_lv, n_frames, PROPRIO_DIM), jnp.float32)}
        else:
            frames0 = None

        def capture(frames, st, hist, k):
            if cfg.use_images:
                kk = step_keys(k)[:, 0]
                deg = jax.vmap(lambda img, key, lv: degrade.apply(img, lv, key))(st.obs["rgb"][:, 0], kk, levels)
            else:  # the image the policy saw: zeros
                deg = jnp.zeros(st.obs["rgb"][:, 0].shape, jnp.float32)
            if src is not None:
                ev = hist[:, 0, -1]
            elif env.cfg.events:
                ev = st.obs["prei"][:, 0, -1]
            else:
                ev = jnp.zeros_like(frames["events"][:, 0])
            new = {"rgb": st.obs["rgb"][:, 0], "degraded": deg, "events": ev, "proprio": st.obs["proprio"][:, 0]}
            return {n: jax.lax.dynamic_update_index_in_dim(frames[n], new[n].astype(jnp.float32), k // every, 1)
                    for n in frames}

        def body(carry, k):
            st, sc, hist, chunk, plans, frames = carry
            all_done = jnp.all(st.done)
            if every:
                frames = jax.lax.cond(k % every == 0, lambda f: capture(f, st, hist, k), lambda f: f, frames)
            i = k - wait
            acting = k >= wait
            need = acting & (jnp.mod(i, replan) == 0)
            if cfg.skip_done:
                need = need & ~all_done
            chunk = jax.lax.cond(need, lambda c: plan(st, hist, k), lambda c: c, chunk)
            plans = plans + need.astype(jnp.int32)
            j = jnp.mod(jnp.maximum(i, 0), replan)
            a_pol = jax.lax.dynamic_index_in_dim(chunk, j, axis=2, keepdims=False)
            action = jnp.where(acting, a_pol, jnp.broadcast_to(noop, a_pol.shape))
            if cfg.skip_done:
                st, sc, hist = jax.lax.cond(all_done, lambda s_, c_, h_: (s_, c_, h_),
                                            lambda s_, c_, h_: env_step(s_, c_, h_, action), st, sc, hist)
            else:
                st, sc, hist = env_step(st, sc, hist, action)
            return (st, sc, hist, chunk, plans, frames), (action if cfg.record_actions else None)

        carry0 = (state, src_carry, ev_hist, chunk0, jnp.int32(0), frames0)
        (st, _, _, _, plans, frames), acts = jax.lax.scan(body, carry0, jnp.arange(steps, dtype=jnp.int32))
        actions = None if acts is None else jnp.moveaxis(acts, 0, 2)  # (T, L, E, 7) -> (L, E, T, 7)
        return RolloutResult(success=st.success, steps=st.t, nonfinite=st.info["nonfinite_action"],
                             failed=st.info["failed"], plans=plans, frames=frames, actions=actions,
                             reached=st.info["reached"], lifted=st.info["lifted"])


def _vmap_grid(f):
    """``jax.vmap(jax.vmap(f))`` over the two leading axes (L, E) of every argument, as one vmap over the
    flattened L * E batch: the same function (values equal up to float rounding, as XLA may fuse the two
    programs differently), but the env's physics, renders and event camera go through one batching pass
    instead of two, which takes about a third off tracing the rollout (``experiments/bench_trace.py``)."""
    def grid(*args):
        lead = jax.tree.leaves(args)[0].shape[:2]
        flat = jax.tree.map(lambda a: a.reshape((lead[0] * lead[1],) + a.shape[2:]), args)  # (L*E, ...), sizes may be 0
        out = jax.vmap(f)(*flat)
        return jax.tree.map(lambda a: a.reshape(lead + a.shape[1:]), out)
    return grid


def policy_actions(graphdef, params, batch: Batch, use_events: bool) -> jax.Array:
    """The policy call of a rollout's replanning step: ``(B, K, 7)`` float32 actions of the model
    ``nnx.merge(graphdef, params)`` on ``batch`` (traceable; :func:`eventvla_jax.eval.latency.policy_call` jits
    exactly this)."""
    model = nnx.merge(graphdef, params)
    return jnp.asarray(model(batch, use_events=use_events).actions, jnp.float32)


def make_rollout(env: Env, policy, cfg: RolloutConfig = RolloutConfig(), *, tokenizer,
                 event_source=None) -> Rollout:
    """Build (and validate, before anything compiles) a closed-loop rollout.

    env: an :class:`Env`; policy: an ``nnx.Module`` with a :class:`PolicyConfig` ``.cfg`` and the
    call ``policy(batch, use_events=bool) -> PolicyOutput`` (an :class:`EventVLAPolicy`, possibly
    abstract: only its graph is kept; the parameters are passed at call time);
    tokenizer: a :class:`WordTokenizer` (the env's task instructions are encoded with it) or a
    pair ``(ids, mask)`` of shape (num_tasks, L); event_source: None (the env's DVS PREI) or a
    learned :class:`~eventvla_jax.events.source.EventSource`.
    """
    return Rollout(env, policy, cfg, tokenizer, event_source)


# ----------------------------------------------------------------------------- suites and checkpoints


def _tasks_module():
    from ..sim import tasks  # lazy: the suite registry is heavy (builds every task at import)
    return tasks


def check_suites(names: Sequence[str]) -> tuple[str, ...]:
    """Validate suite names against the registry (ValueError listing the valid ones)."""
    if isinstance(names, str):
        names = (names,)
    tasks = _tasks_module()
    for n in names:
        tasks.get_suite(n)
    return tuple(names)


def suite_env(suite: str, env_cfg=None, *, coarse: Optional[bool] = None, tasks=None) -> Env:
    """The :class:`Env` of every task of ``suite`` (horizon = suite horizon + wait steps);
    ``coarse``: None (``env_cfg.collisions``, default the coarse model ``sim.tasks.coarse_collisions``) or a
    bool that overrides it; ``tasks``: only
    those tasks, in a scene without the others' parked objects (``sim.tasks.task_groups``)."""
    return _tasks_module().make_suite_env(suite, env_cfg, coarse=coarse, tasks=tasks)


def suite_horizon(suite: str) -> int:
    """Control steps of one episode of ``suite`` (wait steps included)."""
    return int(_tasks_module().suite_horizon(suite))


def task_indices(env: Env, names: Optional[Sequence[str]] = None) -> np.ndarray:
    """(n,) int32 indices of the named tasks of ``env`` (None: all); ValueError for unknown names."""
    all_names = [t.name for t in env.tasks]
    if names is None:
        return np.arange(len(all_names), dtype=np.int32)
    if isinstance(names, str):
        names = (names,)
    bad = [n for n in names if n not in all_names]
    if bad:
        raise ValueError(f"unknown task names {bad}; valid: {all_names}")
    return np.asarray([all_names.index(n) for n in names], np.int32)


def load_policy(ckpt_dir: Union[str, os.PathLike], expect: Optional[PolicyConfig] = None,
                step: Optional[int] = None) -> tuple[EventVLAPolicy, dict]:
    """The policy saved in a training checkpoint directory (``<run>/checkpoints``) and its side car.

    The policy config comes from the checkpoint's meta (``policy_config``); if ``expect`` is given
    it must be equal (else ValueError naming the differing fields).  A missing directory or
    checkpoint raises :class:`~eventvla_jax.train.checkpoint.CheckpointError` (a ValueError).
    """
    from ..train.checkpoint import CheckpointError, load_params, read_meta

    path = os.fspath(ckpt_dir)
    side = read_meta(path, step)
    saved = (side.get("meta") or {}).get("policy_config")
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {os.path.abspath(path)}: no policy_config in its meta")
    pcfg = PolicyConfig.from_dict(saved)
    if expect is not None and pcfg != expect:
        diff = sorted(k for k, v in expect.to_dict().items() if saved.get(k) != v)
        raise ValueError(f"checkpoint {os.path.abspath(path)} holds a policy of another config (fields {diff} differ)")
    model = EventVLAPolicy(pcfg, rngs=nnx.Rngs(0))
    side = load_params(path, model, step=step)
    return model, side
