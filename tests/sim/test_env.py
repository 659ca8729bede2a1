"""Env core: reset/step shapes and avals, a real-contact grasp, action mapping vs a float64
reference, non-finite actions, frozen done states, event history, validation."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from scipy.spatial.transform import Rotation

from eventvla_jax.sim import env as env_lib
from eventvla_jax.sim import scene

from .conftest import LIFT_SUCCESS_Z, N_ENVS


def _avals(tree):
    return jax.tree.map(lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False)), tree)


def test_reset_observation(cube_env, reset_state):
    st, cfg = reset_state, cube_env.cfg
    s = cfg.image_size
    assert st.obs["rgb"].shape == (N_ENVS, s, s, 3) and st.obs["rgb"].dtype == jnp.float32
    assert st.obs["wrist"].shape == (N_ENVS, s, s, 3)
    assert st.obs["prei"].shape == (N_ENVS, cfg.history, s, s, 3) and not np.any(np.asarray(st.obs["prei"]))
    assert st.obs["proprio"].shape == (N_ENVS, env_lib.PROPRIO_DIM) and st.obs["proprio"].dtype == jnp.float32
    info = cube_env.info
    np.testing.assert_allclose(st.obs["proprio"][:, :3], st.data.site_xpos[:, info.tcp_site], atol=1e-6)
    home_tcp = np.broadcast_to(np.array(scene.HOME_POS) - [0, 0, scene.TCP_OFFSET], (N_ENVS, 3))
    np.testing.assert_allclose(st.obs["proprio"][:, :3], home_tcp, atol=1e-5)
    np.testing.assert_allclose(st.obs["proprio"][:, 3:6], np.zeros((N_ENVS, 3)), atol=1e-6)
    np.testing.assert_allclose(st.obs["proprio"][:, 6:], np.full((N_ENVS, 2), scene.FINGER_OPEN), atol=1e-6)
    np.testing.assert_allclose(st.data.ctrl[:, info.finger_act], np.full((N_ENVS, 2), scene.FINGER_OPEN), rtol=1e-6)
    adr = info.qpos_adr["cube"]
    xy = np.asarray(st.data.qpos[:, adr:adr + 2])
    assert len({tuple(r) for r in xy.round(6)}) == N_ENVS  # per-env jitter from the keys
    assert not np.any(st.done) and not np.any(st.success) and np.all(st.t == 0)
    assert np.all(st.info["dvs"].t_frame == 0)


def scripted_lift(st, cube_adr, t):
    """Above the cube, descend, close, lift; privileged (reads the cube pose). Returns (B, 7)."""
    tcp = np.asarray(st.obs["proprio"][:, :3])
    cube = np.asarray(st.data.qpos[:, cube_adr:cube_adr + 3]) + [0, 0, 0.02]  # centre
    a = np.zeros((tcp.shape[0], 7), np.float32)
    if t < 25:
        a[:, :3] = (cube + [0, 0, 0.06] - tcp) / 0.01
        a[:, 6] = -1
    elif t < 40:
        a[:, :3] = (cube - tcp) / 0.01
        a[:, 6] = -1
    elif t < 48:
        a[:, 6] = 1
    else:
        a[:, 2] = 1.0
        a[:, 6] = 1
    return np.clip(a, -1, 1)


@pytest.mark.slow  # ~30-40 s on 2 cores; overlapping coverage stays in the default run
def test_scripted_grasp_lifts_the_cube_by_contact(cube_env, reset_state):
    info = cube_env.info
    adr = info.qpos_adr["cube"]
    st = reset_state
    z0 = np.asarray(st.data.qpos[:, adr + 2])
    prei_energy = []
    for t in range(58):
        st = cube_env.step_batch(st, scripted_lift(st, adr, t))
        prei_energy.append(float(np.abs(np.asarray(st.obs["prei"][:, -1])).sum()))
    hold = np.zeros((N_ENVS, 7), np.float32)
    hold[:, 6] = 1
    for _ in range(5):
        st = cube_env.step_batch(st, hold)
    cube = np.asarray(st.data.qpos[:, adr:adr + 3]) + [0, 0, 0.02]
    tcp = np.asarray(st.obs["proprio"][:, :3])
    fingers = np.asarray(st.obs["proprio"][:, 6:])
    assert np.all(cube[:, 2] - 0.02 - z0 > 0.05), cube[:, 2]
    assert np.all(np.linalg.norm(cube[:, :2] - tcp[:, :2], axis=-1) < 0.015)
    assert np.all(np.abs(cube[:, 2] - tcp[:, 2]) < 0.03)
    assert np.all((fingers.sum(-1) > 0.03) & (fingers.sum(-1) < 0.042)), fingers  # squeezing the 4 cm cube
    assert not np.any(st.success) and not np.any(st.done)
    assert min(prei_energy[:20]) > 0  # the moving gripper makes events every step
    # lift further: success (cube bottom above LIFT_SUCCESS_Z) ends the episode and freezes it
    up = hold.copy()
    up[:, 2] = 1
    for _ in range(8):
        st = cube_env.step_batch(st, up)
    assert np.all(st.success) and np.all(st.done)
    assert np.all(np.asarray(st.data.qpos[:, adr + 2]) > LIFT_SUCCESS_Z)
    frozen = cube_env.step_batch(st, -up)
    np.testing.assert_array_equal(np.asarray(frozen.data.qpos), np.asarray(st.data.qpos))
    np.testing.assert_array_equal(np.asarray(frozen.t), np.asarray(st.t))


def test_step_keeps_avals_and_compiles_once(cube_env, reset_state):
    a = np.zeros((N_ENVS, 7), np.float32)
    s1 = cube_env.step_batch(reset_state, a)
    s2 = cube_env.step_batch(s1, a)
    assert _avals(s1) == _avals(reset_state) == _avals(s2)
    assert cube_env._step_b._cache_size() == 1
    # PREI history: one map per control step, shifted by one each step
    np.testing.assert_array_equal(np.asarray(s2.obs["prei"][:, :-1]), np.asarray(s1.obs["prei"][:, 1:]))
    np.testing.assert_array_equal(np.asarray(s2.info["dvs"].t_frame), np.asarray(s2.info["frame_t_us"]))
    # frame times: the shown state is one physics step behind; 2 control steps = 100 ms
    assert np.all(np.asarray(s2.info["frame_t_us"]) == 2 * 50_000 - 5_000)
    assert np.all(s2.t == 2)


def test_nonfinite_action_is_zeroed_flagged_and_fails(cube_env, reset_state):
    a = np.zeros((N_ENVS, 7), np.float32)
    a[0, 2] = np.nan
    a[1, 4] = np.inf
    s1 = cube_env.step_batch(reset_state, a)
    assert np.all(np.isfinite(np.asarray(s1.data.qpos))) and np.all(np.isfinite(np.asarray(s1.data.ctrl)))
    np.testing.assert_array_equal(np.asarray(s1.info["nonfinite_action"]), [True, True, False, False])
    np.testing.assert_array_equal(np.asarray(s1.info["failed"]), [True, True, False, False])
    np.testing.assert_array_equal(np.asarray(s1.done), [True, True, False, False])
    assert not np.any(s1.success)
    # the zeroed action of env 0 moved it exactly like the zero action of env 2 (same start pose)
    ee = cube_env.info.ee_act
    np.testing.assert_allclose(np.asarray(s1.data.ctrl[0, ee]), np.asarray(s1.data.ctrl[2, ee]), atol=1e-6)
    s2 = cube_env.step_batch(s1, np.zeros((N_ENVS, 7), np.float32))
    np.testing.assert_array_equal(np.asarray(s2.t), [1, 1, 2, 2])
    np.testing.assert_array_equal(np.asarray(s2.data.qpos[:2]), np.asarray(s1.data.qpos[:2]))


def test_action_to_targets_matches_reference(cube_env, reset_state):
    """Δpos accumulation, world-frame axis-angle composition (scipy, float64), gripper map, clipping."""
    cfg, info = cube_env.cfg, cube_env.info
    rng = np.random.default_rng(0)
    d0 = jax.tree.map(lambda x: x[0], reset_state.data)
    f = jax.jit(cube_env.targets)
    lo, hi = np.asarray(cube_env._ee_lo), np.asarray(cube_env._ee_hi)
    for trial in range(20):
        prev = np.concatenate([rng.uniform(-0.1, 0.1, 3), rng.uniform([-3.0, -1.0, -1.0], [3.0, 1.0, 1.0])]).astype(np.float32)
        lead = trial % 2 == 1  # odd trials: the current pose lags the targets
        q = prev + (rng.uniform(-0.05, 0.05, 6).astype(np.float32) if lead else 0)
        a = rng.uniform(-1.3, 1.3, 7).astype(np.float32)
        qpos = d0.qpos.at[info.ee_qpos_adr].set(q)
        ctrl = d0.ctrl.at[info.ee_act].set(prev)
        out = np.asarray(f(d0.replace(qpos=qpos, ctrl=ctrl), jnp.asarray(a)), np.float64)
        ac = np.clip(a.astype(np.float64), -1, 1)
        pos = np.clip(prev[:3] + ac[:3] * cfg.pos_scale, q[:3] - cfg.max_lead, q[:3] + cfg.max_lead)
        r = Rotation.from_rotvec(ac[3:6] * cfg.rot_scale) * Rotation.from_euler("ZYX", prev[3:].astype(np.float64))
        yaw, pitch, roll = r.as_euler("ZYX")
        yaw = prev[3] + (yaw - prev[3] + np.pi) % (2 * np.pi) - np.pi
        roll = prev[5] + (roll - prev[5] + np.pi) % (2 * np.pi) - np.pi
        ang = np.clip([yaw, pitch, roll], q[3:] - cfg.max_lead_rot, q[3:] + cfg.max_lead_rot)
        ref = np.clip(np.concatenate([pos, ang]), lo, hi)
        np.testing.assert_allclose(out[info.ee_act], ref, atol=2e-5)
        g = (ac[6] + 1) / 2
        np.testing.assert_allclose(out[info.finger_act], scene.FINGER_OPEN * (1 - g) + env_lib.FINGER_CLOSED_TARGET * g, atol=1e-6)


def test_multi_task_dispatch(cube_env):
    """Task index selects the init sampler and the success predicate (lax.switch)."""
    info = cube_env.info
    adr = info.qpos_adr["cube"]
    tasks = [
        env_lib.TaskSpec("a", "put it left", lambda k, q: q.at[adr + 1].set(-0.2), lambda i, d: d.qpos[adr + 1] < -0.1),
        env_lib.TaskSpec("b", "put it right", lambda k, q: q.at[adr + 1].set(0.2), lambda i, d: d.qpos[adr + 1] > 0.1),
    ]
    env2 = env_lib.Env(cube_env.mj_model, info, tasks, cube_env.cfg)
    key = jax.random.PRNGKey(1)
    init = jax.jit(jax.vmap(env2.initial_qpos, in_axes=(None, 0)))
    q = np.asarray(init(key, jnp.array([0, 1, 0], jnp.int32)))
    np.testing.assert_allclose(q[:, adr + 1], [-0.2, 0.2, -0.2])
    succ = jax.jit(jax.vmap(lambda qp, t: env2.success(SimpleData(qp), t)))
    np.testing.assert_array_equal(np.asarray(succ(jnp.asarray(q), jnp.array([0, 1, 1], jnp.int32))), [True, True, False])


@struct.dataclass
class SimpleData:
    qpos: jax.Array


def test_validation(cube_env, reset_state):
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 7\)"):
        cube_env.step_batch(reset_state, np.zeros((N_ENVS, 6), np.float32))
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 7\)"):
        cube_env.step_batch(reset_state, np.zeros((N_ENVS + 1, 7), np.float32))
    with pytest.raises(ValueError, match="floating"):
        cube_env.step_batch(reset_state, np.zeros((N_ENVS, 7), np.int32))
    single = jax.tree.map(lambda x: x[0], reset_state)
    with pytest.raises(ValueError, match="batched state"):
        cube_env.step_batch(single, np.zeros((7,), np.float32))
    with pytest.raises(ValueError, match=r"shape \(7,\) per env"):
        jax.eval_shape(cube_env.step, single, jnp.zeros((6,)))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    with pytest.raises(ValueError, match="task indices"):
        cube_env.reset_batch(keys, np.array([0, 1]))
    with pytest.raises(ValueError, match="one key per env"):
        cube_env.reset_batch(keys, np.array([0, 0, 0]))
    with pytest.raises(ValueError, match="1-D int"):
        cube_env.reset_batch(keys, np.array([0.0, 0.0]))
    m, info = cube_env.mj_model, cube_env.info
    with pytest.raises(ValueError, match="non-empty"):
        env_lib.Env(m, info, [], cube_env.cfg)
    with pytest.raises(ValueError, match="physics_dt"):
        env_lib.Env(m, info, cube_env.tasks, dataclasses.replace(cube_env.cfg, physics_dt=0.01))
    for bad in ({"image_size": 8}, {"image_size": 64.0}, {"event_fps": 70.0}, {"event_fps": 300.0},
                {"control_dt": 0.0475}, {"history": 0}, {"pos_scale": -1.0}, {"horizon": 0}):
        with pytest.raises(ValueError):
            env_lib.EnvConfig(**bad)
    cfg = env_lib.EnvConfig(event_fps=200.0)
    assert cfg.frames_per_step == 10 and cfg.n_substeps == 10


@pytest.mark.parametrize("kw,keys", [
    ({"events": False, "render_wrist": False}, {"rgb", "proprio"}),
    ({"event_fps": 200.0, "history": 3, "image_size": 16}, {"rgb", "proprio", "wrist", "prei"}),
])
def test_config_variants_trace(cube_env, kw, keys):
    """Other configs trace to the documented shapes (jax.eval_shape: no compile)."""
    cfg = dataclasses.replace(cube_env.cfg, **kw)
    env = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, cfg)
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0), jnp.int32(0))
    st2 = jax.eval_shape(env.step, st, jnp.zeros((7,), jnp.float32))
    s = cfg.image_size
    assert set(st.obs) == set(st2.obs) == keys
    assert st2.obs["rgb"].shape == (s, s, 3)
    if cfg.events:
        assert st2.obs["prei"].shape == (cfg.history, s, s, 3)
    assert _avals(st) == _avals(st2)


# ----------------------------------------------------------------------------- low-light option (issue #3)
LL_LEVEL = "ll_severe"


@pytest.fixture(scope="module")
def low_light_run(cube_env):
    """A 16 px cube env with RGB and event camera in LL-Severe: reset + 2 zero-action steps (one jit each)."""
    cfg = dataclasses.replace(cube_env.cfg, image_size=16, history=2, low_light=LL_LEVEL, low_light_events=True)
    env = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, cfg)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    st0 = reset(jax.random.PRNGKey(7), jnp.int32(0))
    a = jnp.zeros((7,), jnp.float32).at[2].set(1.0)  # rise: the scene changes, so do the events
    st1 = step(st0, a)
    st2 = step(st1, a)
    return env, [st0, st1, st2], reset


def _luma64(img):
    return np.asarray(img, np.float64) @ np.array([0.299, 0.587, 0.114])


@pytest.mark.slow  # its own env compile (~25-35 s on 2 CPU cores)
def test_low_light_obs_is_degrade_apply_of_the_clean_obs(low_light_run):
    from eventvla_jax import degrade

    env, states, reset = low_light_run
    assert set(states[0].obs) == {"rgb", "rgb_clean", "wrist", "wrist_clean", "prei", "proprio"}
    leaves = [[(x.shape, x.dtype) for x in jax.tree.leaves(st)] for st in states]
    assert leaves[0] == leaves[1] == leaves[2]  # reset and step states have the same avals (scan carries)
    for t, st in enumerate(states):
        assert int(st.t) == t
        k_rgb, k_wrist = env_lib.low_light_keys(st.key, jnp.int32(t))
        for name, k in (("rgb", k_rgb), ("wrist", k_wrist)):
            clean = np.asarray(st.obs[f"{name}_clean"])
            assert clean.std() > 0.05  # a real render, not a dark frame
            ref = np.asarray(degrade.apply(clean, LL_LEVEL, k))
            np.testing.assert_allclose(np.asarray(st.obs[name]), ref, atol=2e-6)
            assert np.asarray(st.obs[name]).mean() < 0.5 * clean.mean()  # LL-Severe is dark
    # per step fresh keys: the noise differs between steps even where the clean frame is the same
    assert not np.allclose(np.asarray(states[1].obs["rgb"]), np.asarray(states[2].obs["rgb"]))
    # deterministic: the same reset key gives the same degraded frames
    again = reset(jax.random.PRNGKey(7), jnp.int32(0))
    np.testing.assert_array_equal(np.asarray(again.obs["rgb"]), np.asarray(states[0].obs["rgb"]))


@pytest.mark.slow  # its own env compile (~25-35 s on 2 CPU cores)
def test_dark_event_camera_sees_the_dimmed_scene(low_light_run, cube_env):
    from eventvla_jax import degrade

    env, states, _ = low_light_run
    lv = degrade.LEVELS[LL_LEVEL]
    gain = float(lv.exposure) * 0.18 ** (float(lv.gamma) - 1.0)  # r18, paper App. B
    g, dcfg = env_lib.dark_event_model(LL_LEVEL, cube_env.cfg.dvs)
    assert abs(g - gain) < 1e-12 and 0.03 < g < 0.04
    assert dcfg.shot_noise_rate_hz == pytest.approx(cube_env.cfg.dvs.shot_noise_rate_hz / gain, rel=1e-12)
    assert dcfg.leak_rate_hz == cube_env.cfg.dvs.leak_rate_hz and env._dvs_cfg == dcfg
    assert env_lib.dark_event_model("clean", cube_env.cfg.dvs) == (1.0, cube_env.cfg.dvs)
    # the sensor was primed with the dimmed clean frame: lp = log(luma(gain * rgb) + eps), float64 reference
    st0 = states[0]
    ref = np.log(gain * _luma64(st0.obs["rgb_clean"]) + cube_env.cfg.dvs.log_eps)
    np.testing.assert_allclose(np.asarray(st0.info["dvs"].lp_log), ref, atol=2e-5)
    assert np.asarray(states[2].obs["prei"]).shape == (2, 16, 16, 3)


def test_low_light_config_validation(cube_env):
    with pytest.raises(ValueError, match="low_light must be None or one of"):
        env_lib.EnvConfig(low_light="pitch_black")
    assert env_lib.EnvConfig(low_light="ll_extreme", low_light_events=True).low_light_on  # a stress level is a level
    with pytest.raises(ValueError, match="low_light_events=True"):
        env_lib.EnvConfig(low_light_events=True)
    with pytest.raises(ValueError, match="low_light_events=True"):
        env_lib.EnvConfig(low_light="clean", low_light_events=True)
    with pytest.raises(ValueError, match="must be a bool"):
        env_lib.EnvConfig(low_light="ll_dark", low_light_events=1)
    with pytest.raises(ValueError, match="unknown low-light level"):
        env_lib.dark_event_model("pitch_black", cube_env.cfg.dvs)
    assert not env_lib.EnvConfig().low_light_on and not env_lib.EnvConfig(low_light="clean").low_light_on
    # 'clean' (like None) changes nothing: same observation keys and avals as the default env
    base = jax.eval_shape(cube_env.reset, jax.random.PRNGKey(0), jnp.int32(0))
    for lv in ("clean", "ll_mild"):
        env = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, dataclasses.replace(cube_env.cfg, low_light=lv))
        st = jax.eval_shape(env.reset, jax.random.PRNGKey(0), jnp.int32(0))
        if lv == "clean":
            assert set(st.obs) == set(base.obs)
            assert [(x.shape, x.dtype) for x in jax.tree.leaves(st)] == [(x.shape, x.dtype) for x in jax.tree.leaves(base)]
        else:
            assert set(st.obs) == set(base.obs) | {"rgb_clean", "wrist_clean"}


# ----------------------------------------------------------------------------- learned event source (issue #5)
N_LEARNED_STEPS = 5


@pytest.fixture(scope="module")
def learned_run(cube_env):
    """A 16 px cube env whose event camera is a (randomly initialised) learned simulator: PREI as
    obs['prei'] and a time surface as an extra source; reset + N steps in one jit (step_trace)."""
    from flax import nnx

    from eventvla_jax.rgb2event import RGB2EventSim, UNetConfig, make_event_source

    sim = RGB2EventSim(UNetConfig(history=3, features=4, levels=2, groups=2), rngs=nnx.Rngs(3))
    src_p, src_t = make_event_source("learned_prei", model=sim), make_event_source("learned_ts", model=sim)
    cfg = dataclasses.replace(cube_env.cfg, image_size=16, history=2, render_wrist=False)
    base = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, cfg)
    env = base.with_event_source(src_p, {"time_surface": src_t})
    rng = np.random.default_rng(4)
    acts = rng.uniform(-1, 1, (N_LEARNED_STEPS, 7)).astype(np.float32)
    acts[:, 2] = 1.0  # rise: the gripper moves across the view

    def run(key, actions):
        st0 = env.reset(key, jnp.int32(0))

        def body(st, a):
            st, q = env.step_trace(st, a)
            return st, (st.obs, q, st.data.qpos, st.info["frame_t_us"])

        return st0, jax.lax.scan(body, st0, actions)[1]

    st0, out = jax.jit(run)(jax.random.PRNGKey(5), jnp.asarray(acts))
    return base, env, src_p, src_t, st0, out


def _causal_maps(frames, predict, hist_src):
    """Float64 bookkeeping reference: map k (k >= 1) = predict(frames k-h+1..k, frame 0 repeated before
    the start); map 0 = zeros (no step yet)."""
    maps = []
    for k in range(len(frames)):
        idx = [max(i, 0) for i in range(k - hist_src + 1, k + 1)]
        maps.append(np.asarray(predict(jnp.asarray(np.stack([frames[i] for i in idx])))) if k else None)
    maps[0] = np.zeros_like(maps[1])
    return maps


@pytest.mark.slow  # its own env compile (~25-35 s on 2 CPU cores)
def test_learned_event_source_maps_are_the_predictor_on_causal_windows(learned_run):
    base, env, src_p, src_t, st0, (obs, qtrace, qpos, t_us) = learned_run
    h = env.cfg.history
    assert set(obs) == {"rgb", "proprio", "prei", "time_surface"} and "dvs" not in st0.info
    assert obs["prei"].shape == (N_LEARNED_STEPS, h, 16, 16, 3)
    assert obs["time_surface"].shape == (N_LEARNED_STEPS, h, 16, 16, 2)
    assert not np.any(np.asarray(st0.obs["prei"])) and not np.any(np.asarray(st0.obs["time_surface"]))
    frames = [np.asarray(st0.obs["rgb"])] + [np.asarray(obs["rgb"][k]) for k in range(N_LEARNED_STEPS)]
    assert np.abs(frames[-1] - frames[0]).max() > 0.1  # the scene changed
    for name, src in (("prei", src_p), ("time_surface", src_t)):
        maps = _causal_maps(frames, jax.jit(src.predict), src.history)
        for k in range(1, N_LEARNED_STEPS + 1):
            want = np.stack([maps[max(k - h + 1 + i, 0)] for i in range(h)])  # maps[0]: the zero history
            np.testing.assert_allclose(np.asarray(obs[name][k - 1]), want, atol=2e-5, err_msg=f"{name} step {k}")
        assert np.asarray(obs[name]).std() > 1e-3  # the maps depend on the frames
    # the carry is the causal frame buffer: the last src.history control frames
    np.testing.assert_array_equal(np.asarray(st0.info["events"]["prei"]),
                                  np.broadcast_to(frames[0], (src_p.history,) + frames[0].shape))
    # step_trace: one qpos per physics sub-step, the last is the new state; frame times as with the DVS
    assert qtrace.shape == (N_LEARNED_STEPS, env.cfg.n_substeps, env.mj_model.nq)
    np.testing.assert_array_equal(np.asarray(qtrace[:, -1]), np.asarray(qpos))
    assert not np.allclose(np.asarray(qtrace[0, 0]), np.asarray(qtrace[0, -1]))
    np.testing.assert_array_equal(np.asarray(t_us), (np.arange(1, N_LEARNED_STEPS + 1) * 50_000 - 5_000))
    # the new env shares the compiled models; the original keeps the DVS
    assert env.mx is base.mx and env.rm is base.rm and base.event_source is None
    st_b = jax.eval_shape(base.reset, jax.random.PRNGKey(0), jnp.int32(0))
    assert set(st_b.obs) == {"rgb", "proprio", "prei"} and "dvs" in st_b.info and "events" not in st_b.info
    assert st_b.obs["prei"].shape == (h, 16, 16, 3)


@pytest.mark.slow  # its own env compile (~25-35 s on 2 CPU cores)
def test_learned_event_source_validation(learned_run, cube_env):
    from flax import nnx

    from eventvla_jax.rgb2event import RGB2EventSim, UNetConfig, make_event_source

    base, env, src_p, src_t, _, _ = learned_run
    with pytest.raises(ValueError, match="event_source=None"):
        base.with_event_source(make_event_source("dvs_prei"))
    with pytest.raises(ValueError, match="must be an eventvla_jax.rgb2event.EventSource"):
        base.with_event_source(lambda x: x)
    with pytest.raises(ValueError, match="identifiers other than"):
        base.with_event_source(src_p, {"rgb": src_t})
    with pytest.raises(ValueError, match="mapping"):
        base.with_event_source(src_p, [src_t])
    no_ev = env_lib.Env(base.mj_model, base.info, base.tasks, dataclasses.replace(base.cfg, events=False))
    with pytest.raises(ValueError, match="events=True"):
        no_ev.with_event_source(src_p)
    assert set(jax.eval_shape(no_ev.with_event_source(None, {"ts": src_t}).reset, jax.random.PRNGKey(0),
                              jnp.int32(0)).obs) == {"rgb", "proprio", "ts"}
    dark = dataclasses.replace(base.cfg, low_light="ll_dark", low_light_events=True)
    with pytest.raises(ValueError, match="low_light_events"):
        env_lib.Env(base.mj_model, base.info, base.tasks, dark, event_source=src_p)
    deep = RGB2EventSim(UNetConfig(history=2, features=4, levels=3, groups=2), rngs=nnx.Rngs(0))
    odd = dataclasses.replace(base.cfg, image_size=18)  # not divisible by 2**(levels-1) = 4
    with pytest.raises(ValueError, match="cannot run on 18x18"):
        env_lib.Env(base.mj_model, base.info, base.tasks, odd, event_source=make_event_source("learned_prei",
                                                                                               model=deep))


# ----------------------------------------------------------------------------- the event camera on the wrist
def test_event_camera_config_validation(learned_run):
    base, _, src_p, _, _, _ = learned_run
    with pytest.raises(ValueError, match="event_camera must be one of"):
        env_lib.EnvConfig(event_camera="ceiling")
    on_wrist = dataclasses.replace(base.cfg, event_camera="wrist")
    with pytest.raises(ValueError, match="learned event sources see the agentview"):
        env_lib.Env(base.mj_model, base.info, base.tasks, on_wrist, event_source=src_p)
    # the same obs keys and shapes with the DVS on the wrist (jax.eval_shape: no compile)
    env = env_lib.Env(base.mj_model, base.info, base.tasks, dataclasses.replace(on_wrist, render_wrist=True))
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0), jnp.int32(0))
    st2 = jax.eval_shape(env.step, st, jnp.zeros((7,), jnp.float32))
    assert set(st2.obs) == {"rgb", "wrist", "proprio", "prei"} and _avals(st) == _avals(st2)


@pytest.fixture(scope="module")
def wrist_event_runs(cube_env):
    """The same 16 px episode (reset + 3 rising steps) with the DVS beside the agentview, on the wrist, and beside
    the agentview with interpolated sub-frames (EnvConfig.event_frames='interp')."""
    out = {}
    for name, cam, frames in (("agentview", "agentview", "render"), ("wrist", "wrist", "render"),
                              ("interp", "agentview", "interp")):
        cfg = dataclasses.replace(cube_env.cfg, image_size=16, history=2, event_camera=cam, event_frames=frames)
        env = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, cfg)

        def run(key, env=env):
            st0 = env.reset(key, jnp.int32(0))
            a = jnp.zeros((7,), jnp.float32).at[0].set(1.0).at[2].set(1.0)  # move: the wrist view changes

            def body(st, _):
                st = env.step(st, a)
                return st, st.obs

            return st0, jax.lax.scan(body, st0, None, length=3)[1]

        out[name] = (env, *jax.jit(run)(jax.random.PRNGKey(11)))
    return out


@pytest.mark.slow  # two env compiles (~25-35 s each on 2 CPU cores)
def test_wrist_event_camera_sees_the_wrist_view(wrist_event_runs):
    env_a, st0_a, obs_a = wrist_event_runs["agentview"]
    env_w, st0_w, obs_w = wrist_event_runs["wrist"]
    # the RGB observations and the physics are those of the agentview-camera env, frame for frame
    for k in ("rgb", "wrist", "proprio"):
        np.testing.assert_array_equal(np.asarray(st0_w.obs[k]), np.asarray(st0_a.obs[k]))
        np.testing.assert_array_equal(np.asarray(obs_w[k]), np.asarray(obs_a[k]))
    # the sensor was primed with the wrist frame: lp = log(luma(wrist) + eps), float64 reference
    eps = env_w.cfg.dvs.log_eps
    np.testing.assert_allclose(np.asarray(st0_w.info["dvs"].lp_log), np.log(_luma64(st0_w.obs["wrist"]) + eps),
                               atol=2e-5)
    np.testing.assert_allclose(np.asarray(st0_a.info["dvs"].lp_log), np.log(_luma64(st0_a.obs["rgb"]) + eps),
                               atol=2e-5)
    # the wrist camera moves with the gripper: its events cover more of the image than the static camera's
    pw, pa = np.asarray(obs_w["prei"]), np.asarray(obs_a["prei"])
    assert pw.shape == pa.shape == (3, 2, 16, 16, 3) and not np.array_equal(pw, pa)
    assert (pw[-1, -1].max(-1) > 0.05).mean() > (pa[-1, -1].max(-1) > 0.05).mean()


@pytest.mark.slow  # shares the compiles of wrist_event_runs
def test_interpolated_sub_frames_keep_the_physics_and_the_scale_of_the_events(wrist_event_runs):
    env_a, st0_a, obs_a = wrist_event_runs["agentview"]
    env_i, st0_i, obs_i = wrist_event_runs["interp"]
    for k in ("rgb", "wrist", "proprio"):  # one render per step, of the same state: identical observations
        np.testing.assert_array_equal(np.asarray(obs_i[k]), np.asarray(obs_a[k]))
    np.testing.assert_array_equal(np.asarray(st0_i.info["ev_frame"]), np.asarray(st0_i.obs["rgb"]))
    assert "ev_frame" not in st0_a.info
    pi, pa = np.asarray(obs_i["prei"]), np.asarray(obs_a["prei"])
    assert pi.shape == pa.shape and not np.array_equal(pi, pa)  # other sub-frames, other events
    act_i, act_a = (pi[:, -1].max(-1) > 0.05).mean(), (pa[:, -1].max(-1) > 0.05).mean()
    # the same moving gripper (a few pixels at 16 px): events in both, of a comparable extent (the fidelity at
    # scale is experiments/check_event_interp.py's to measure)
    assert act_a > 0 and act_i > 0 and 0.1 < act_i / act_a < 10.0


def test_event_frames_config_validation(cube_env):
    with pytest.raises(ValueError, match="event_frames must be one of"):
        env_lib.EnvConfig(event_frames="warp")
    cfg = dataclasses.replace(cube_env.cfg, image_size=16, history=2, event_frames="interp")
    env = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, cfg)
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0), jnp.int32(0))
    st2 = jax.eval_shape(env.step, st, jnp.zeros((7,), jnp.float32))
    assert st.info["ev_frame"].shape == (16, 16, 3) and _avals(st) == _avals(st2)
    off = env_lib.Env(cube_env.mj_model, cube_env.info, cube_env.tasks, dataclasses.replace(cfg, events=False))
    assert "ev_frame" not in jax.eval_shape(off.reset, jax.random.PRNGKey(0), jnp.int32(0)).info  # no DVS: no-op
