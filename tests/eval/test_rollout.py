"""Closed-loop rollout: a real tiny policy on an MJX env with events (shapes, wait steps, replan,
success counting, determinism, one compile for many checkpoints, the policy sees exactly the
degraded observation), a stub policy with a hand-made learned event source and the
use_events=False path, and the host-side validation.

Envs: the bare gripper scene (no objects, 16 px, horizon 8). Task "timed" succeeds once the
simulation time reaches 3 control steps, task "never" never succeeds.  Compiles: a real-policy rollout
with env events on (~40 s on 2 CPU cores) and one with a learned event source (~25 s), shared
through module fixtures (envs and policy: tests/eval/conftest.py); the use_events=False path is traced only (jax.eval_shape).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax import degrade
from eventvla_jax.eval import rollout as R
from eventvla_jax.model import Batch, EventVLAPolicy, PolicyOutput, get_config
from eventvla_jax.rgb2event.train import EventSource
from eventvla_jax.sim import env as env_lib
from eventvla_jax.train.checkpoint import Checkpointer, CheckpointError

from .conftest import HORIZON, LEVELS, NOOP, PCFG, SUCCESS_T, WAIT


# --------------------------------------------------------------------------- real policy, env events


@pytest.fixture(scope="module")
def real(env_ev, policy, tokenizer):
    cfg = R.RolloutConfig(wait_steps=WAIT, replan=3, video_every=1, record_actions=True)
    ro = R.make_rollout(env_ev, policy, cfg, tokenizer=tokenizer)
    params = nnx.state(policy)
    keys = R.episode_keys(0, len(LEVELS), 3)
    tasks = np.array([1, 0, 1])
    res = jax.device_get(ro(params, keys, tasks, LEVELS))
    return ro, params, keys, tasks, res


def test_real_policy_shapes_success_and_wait(real):
    ro, _, _, _, res = real
    L, E = len(LEVELS), 3
    assert res.success.shape == res.steps.shape == res.nonfinite.shape == (L, E)
    assert res.success.dtype == np.bool_ and res.steps.dtype == np.int32
    # "timed" (env 1) succeeds at step 3 and stops there; "never" runs to the horizon
    np.testing.assert_array_equal(res.success, [[False, True, False]] * L)
    np.testing.assert_array_equal(res.steps, [[HORIZON, SUCCESS_T, HORIZON]] * L)
    assert not res.nonfinite.any() and not res.failed.any()
    assert int(res.plans) == -(-(HORIZON - WAIT) // 3)  # steps 2 and 5
    assert res.actions.shape == (L, E, HORIZON, 7)
    np.testing.assert_array_equal(res.actions[:, :, :WAIT], np.broadcast_to(NOOP, (L, E, WAIT, 7)))
    assert np.all(np.abs(res.actions) <= 1) and np.any(res.actions[:, :, WAIT:, :6] != 0)
    fr = res.frames
    assert fr["rgb"].shape == fr["degraded"].shape == fr["events"].shape == (L, HORIZON, 16, 16, 3)
    assert fr["proprio"].shape == (L, HORIZON, 8)
    np.testing.assert_array_equal(fr["degraded"][0], fr["rgb"][0])  # clean is the identity
    assert fr["degraded"][1].mean() < 0.5 * fr["rgb"][1].mean()  # ll_dark is darker
    # paired keys: the same initial state at every level (until the policies' actions differ)
    np.testing.assert_array_equal(fr["rgb"][0, :WAIT + 1], fr["rgb"][1, :WAIT + 1])
    assert not fr["events"][:, 0].any() and fr["events"][:, WAIT + 1:].any()  # the moving gripper makes events


def test_real_policy_sees_the_degraded_observation(real, policy, tokenizer):
    """Replaying the policy on the host on the recorded observation of env 0 gives the executed chunk."""
    ro, _, _, tasks, res = real
    ids, mask = tokenizer.encode(ro.env.tasks[tasks[0]].instruction, PCFG.max_text_len)
    fr = res.frames
    at = [(lv, k0) for lv in range(len(LEVELS)) for k0 in (WAIT, WAIT + 3)]  # the two replan steps per level
    pick = lambda name: jnp.asarray(np.stack([fr[name][lv, k0] for lv, k0 in at]))  # noqa: E731
    n = len(at)
    batch = Batch(rgb=pick("degraded"), proprio=pick("proprio"), tokens=jnp.asarray(np.repeat(ids[None], n, 0)),
                  token_mask=jnp.asarray(np.repeat(mask[None], n, 0)), events=pick("events")[:, None])
    chunks = np.asarray(jax.jit(lambda bt: policy(bt, use_events=True).actions)(batch))
    for (lv, k0), chunk in zip(at, chunks):
        m = min(3, HORIZON - k0)
        np.testing.assert_allclose(res.actions[lv, 0, k0:k0 + m], chunk[:m], atol=2e-5)


def test_determinism_and_one_compile_for_many_checkpoints(real):
    ro, params, keys, tasks, res = real
    again = jax.device_get(ro(params, keys, tasks, LEVELS))
    for a, b in zip(jax.tree.leaves(res), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    other = jax.tree.map(lambda x: x * 1.5 if jnp.issubdtype(x.dtype, jnp.floating) else x, params)
    res2 = jax.device_get(ro(other, keys, tasks, LEVELS))
    assert not np.allclose(res2.actions[:, :, WAIT:], res.actions[:, :, WAIT:])
    keys2 = R.episode_keys(1, len(LEVELS), 3)
    res3 = jax.device_get(ro(params, keys2, tasks, LEVELS))
    assert not np.array_equal(res3.frames["degraded"][1], res.frames["degraded"][1])
    assert ro.fn._cache_size() == 1


# --------------------------------------------------------------------------- stub policy, learned events


CALLS = []  # (use_events, events shape or None, rgb shape) of every traced stub call


class StubPolicy(nnx.Module):
    """Chunk of K actions: a[0] = position in the chunk / K, a[1] = mean of the events (-0.5 without),
    a[2] = w * mean of the (degraded) RGB, a[6] = -1."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.w = nnx.Param(jnp.full((), 0.5, jnp.float32))

    def __call__(self, batch, use_events=True):
        CALLS.append((use_events, None if batch.events is None else tuple(batch.events.shape), tuple(batch.rgb.shape)))
        b, k = batch.rgb.shape[0], self.cfg.chunk_len
        pos = jnp.broadcast_to(jnp.arange(k, dtype=jnp.float32) / k, (b, k))
        ev = batch.events.mean(axis=(1, 2, 3, 4)) if batch.events is not None else jnp.full((b,), -0.5)
        rgb = batch.rgb.mean(axis=(1, 2, 3)) * self.w[...]
        a = jnp.zeros((b, k, 7), jnp.float32).at[..., 0].set(pos).at[..., 1].set(ev[:, None])
        return PolicyOutput(actions=a.at[..., 2].set(rgb[:, None]).at[..., 6].set(-1.0))


def frame_diff_source():
    """A hand-made 'learned' source: |frame - previous frame| (3 channels)."""

    def init(key, first, t0_us=0):
        return jnp.asarray(first, jnp.float32)

    def step(carry, frames, ts_us):
        return jnp.clip(jnp.abs(frames[-1] - carry), 0.0, 1.0), frames[-1]

    return EventSource(kind="learned_prei", channels=3, history=1, init=init, step=step, predict=None)


@pytest.fixture(scope="module")
def stub():
    return StubPolicy(PCFG)


def test_stub_replan_chunks_and_learned_events(env_plain, stub, tokenizer):
    cfg = R.RolloutConfig(wait_steps=WAIT, replan=2, video_every=1, record_actions=True)
    ro = R.make_rollout(env_plain, stub, cfg, tokenizer=tokenizer, event_source=frame_diff_source())
    res = jax.device_get(ro(nnx.state(stub), R.episode_keys(3, 2, 2), np.array([1, 0]), LEVELS))
    a, fr = res.actions, res.frames
    np.testing.assert_array_equal(res.success, [[False, True]] * 2)
    np.testing.assert_array_equal(res.steps, [[HORIZON, SUCCESS_T]] * 2)
    assert int(res.plans) == (HORIZON - WAIT) // 2
    ks = np.arange(WAIT, HORIZON)
    np.testing.assert_allclose(a[:, :, WAIT:, 0], np.broadcast_to(((ks - WAIT) % 2) / 4, (2, 2, len(ks))))
    np.testing.assert_array_equal(a[:, :, :WAIT], np.broadcast_to(NOOP, (2, 2, WAIT, 7)))
    for lv in range(2):
        for k0 in range(WAIT, HORIZON, 2):
            # the chunk is held between replans
            np.testing.assert_array_equal(a[lv, :, k0, 1:], a[lv, :, k0 + 1, 1:])
            # the policy saw the degraded frame and the learned map of the frame difference
            assert a[lv, 0, k0, 2] == pytest.approx(0.5 * fr["degraded"][lv, k0].mean(), abs=1e-6)
            ref = np.clip(np.abs(fr["rgb"][lv, k0] - fr["rgb"][lv, k0 - 1]), 0, 1)
            np.testing.assert_allclose(fr["events"][lv, k0], ref, atol=1e-6)
            assert a[lv, 0, k0, 1] == pytest.approx(ref.mean(), abs=1e-6)
    assert a[0, 0, WAIT + 2, 1] > 0  # the gripper moved: events
    np.testing.assert_array_equal(fr["degraded"][0], fr["rgb"][0])


def test_stub_without_images_sees_zeros_and_its_events(env_plain, stub, tokenizer):
    """use_images=False ("w/o image"): the policy's RGB is zeros at every call (its a[2] = w * mean RGB is 0 and
    the recorded 'degraded' frame is the zeros it saw) while its events still reach it."""
    cfg = R.RolloutConfig(wait_steps=WAIT, replan=2, video_every=1, record_actions=True, use_images=False)
    ro = R.make_rollout(env_plain, stub, cfg, tokenizer=tokenizer, event_source=frame_diff_source())
    res = jax.device_get(ro(nnx.state(stub), R.episode_keys(3, 2, 2), np.array([1, 0]), LEVELS))
    a, fr = res.actions, res.frames
    np.testing.assert_array_equal(a[:, :, WAIT:, 2], 0.0)
    np.testing.assert_array_equal(fr["degraded"], 0.0)
    assert fr["rgb"].max() > 0.1  # the env still rendered the scene
    for lv in range(2):
        for k0 in range(WAIT, HORIZON, 2):
            assert a[lv, 0, k0, 1] == pytest.approx(fr["events"][lv, k0].mean(), abs=1e-6)
    assert a[0, 0, WAIT + 2, 1] > 0


def test_stub_without_events_traces_no_event_input(env_plain, stub, tokenizer):
    """use_events=False: the policy is called with use_events=False and no events (traced, not compiled)."""
    CALLS.clear()
    cfg = R.RolloutConfig(wait_steps=WAIT, use_events=False, record_actions=True, skip_done=False)
    ro = R.make_rollout(env_plain, stub, cfg, tokenizer=tokenizer)
    assert ro.replan == PCFG.chunk_len
    keys = R.episode_keys(0, 1, 2)
    out = jax.eval_shape(ro.fn, nnx.state(stub), keys, jnp.array([0, 1], jnp.int32), R.as_levels(["ll_severe"]))
    assert out.frames is None and out.actions.shape == (1, 2, HORIZON, 7) and out.success.shape == (1, 2)
    assert CALLS == [(False, None, (2, 16, 16, 3))]
    CALLS.clear()
    cfg = R.RolloutConfig(wait_steps=WAIT)
    ro = R.make_rollout(env_plain, stub, cfg, tokenizer=tokenizer, event_source=frame_diff_source())
    out = jax.eval_shape(ro.fn, nnx.state(stub), keys, jnp.array([0, 1], jnp.int32), R.as_levels(["ll_severe"]))
    assert out.actions is None
    assert CALLS == [(True, (2, 1, 16, 16, 3), (2, 16, 16, 3))]


# --------------------------------------------------------------------------- validation (nothing compiles)


def test_policy_env_mismatch_raises(env_ev, env_plain, tokenizer, model_info):
    def build(env, pcfg, cfg=R.RolloutConfig(wait_steps=WAIT), **kw):
        return R.make_rollout(env, StubPolicy(pcfg), cfg, tokenizer=tokenizer, **kw)

    with pytest.raises(ValueError, match="image_size 32 != env image_size 16"):
        build(env_ev, get_config("tiny", history_len=1))
    with pytest.raises(ValueError, match="history_len 8 != env PREI history 1"):
        build(env_ev, get_config("tiny", image_size=16))
    with pytest.raises(ValueError, match="time_surface"):
        build(env_ev, PCFG.replace(event_repr="time_surface"))
    with pytest.raises(ValueError, match="EnvConfig.events=False"):
        build(env_plain, PCFG)
    with pytest.raises(ValueError, match="2-channel|gives 3-channel"):
        build(env_plain, PCFG.replace(event_repr="count"), event_source=frame_diff_source())
    with pytest.raises(ValueError, match="wrist"):
        build(env_ev, PCFG.replace(use_wrist=True))
    from tests.eval.conftest import _env

    for env_cam, pol_cam in (("agentview", "wrist"), ("wrist", "agentview")):  # the events' camera must agree
        env_w = _env(model_info, events=True, render_wrist=True, event_camera=env_cam)
        with pytest.raises(ValueError, match=f"event camera at '{pol_cam}' but the env's sits at '{env_cam}'"):
            build(env_w, PCFG.replace(use_wrist=True, event_camera=pol_cam))
    with pytest.raises(ValueError, match="replan 5 must be <="):
        build(env_ev, PCFG, R.RolloutConfig(replan=5))
    with pytest.raises(ValueError, match="exceeds the env horizon"):
        build(env_ev, PCFG, R.RolloutConfig(max_steps=HORIZON + 1))
    with pytest.raises(ValueError, match="must exceed wait_steps"):
        build(env_ev, PCFG, R.RolloutConfig(wait_steps=HORIZON))
    with pytest.raises(ValueError, match="vocab_size"):
        build(env_ev, PCFG.replace(vocab_size=4))
    with pytest.raises(ValueError, match="tokenizer must be"):
        R.make_rollout(env_ev, StubPolicy(PCFG), R.RolloutConfig(wait_steps=WAIT), tokenizer="words")
    with pytest.raises(ValueError, match="nnx.Module"):
        R.make_rollout(env_ev, object(), tokenizer=tokenizer)
    for bad in ({"replan": 0}, {"wait_steps": -1}, {"video_every": 1.5}, {"use_events": 1}, {"use_images": "no"}):
        with pytest.raises(ValueError):
            R.RolloutConfig(**bad)
    # events=False + use_events=False is fine without a source; building compiles nothing
    R.make_rollout(env_plain, StubPolicy(PCFG), R.RolloutConfig(wait_steps=WAIT, use_events=False), tokenizer=tokenizer)


def test_call_validation(real, stub):
    ro, params, keys, tasks, _ = real
    with pytest.raises(ValueError, match="unknown low-light level 'll_dusk'"):
        ro(params, keys, tasks, ["clean", "ll_dusk"])
    with pytest.raises(ValueError, match="single str"):
        ro(params, keys, tasks, "clean")
    with pytest.raises(ValueError, match=r"keys must be .* \(L, E\) = \(2, 3\)"):
        ro(params, keys[:, :2], tasks, LEVELS)
    with pytest.raises(ValueError, match=r"keys must be"):
        ro(params, keys[:1], tasks, LEVELS)
    with pytest.raises(ValueError, match="task indices must be in"):
        ro(params, keys, np.array([0, 2, 1]), LEVELS)
    with pytest.raises(ValueError, match="1-D int"):
        ro(params, keys, np.array([0.0, 1.0, 1.0]), LEVELS)
    with pytest.raises(ValueError, match="another variant or config"):
        ro(nnx.state(stub), keys, tasks, LEVELS)
    other = nnx.eval_shape(lambda: EventVLAPolicy(PCFG.replace(action_hidden=64), rngs=nnx.Rngs(0)))
    with pytest.raises(ValueError, match="params mismatch at"):
        ro(nnx.state(other), keys, tasks, LEVELS)
    assert ro.fn._cache_size() == 1  # nothing above reached the compiled function


def test_names_suites_and_checkpoints(env_ev, tmp_path):
    np.testing.assert_array_equal(R.task_indices(env_ev), [0, 1])
    np.testing.assert_array_equal(R.task_indices(env_ev, ["never", "timed"]), [1, 0])
    with pytest.raises(ValueError, match=r"unknown task names \['lift'\]"):
        R.task_indices(env_ev, ["timed", "lift"])
    assert R.check_suites(["spatial", "long"]) == ("spatial", "long")
    with pytest.raises(ValueError, match="unknown suite 'kitchen'"):
        R.check_suites(["spatial", "kitchen"])
    assert R.suite_horizon("spatial") == 230 and R.suite_horizon("long") == 530
    with pytest.raises(CheckpointError, match="missing"):
        R.load_policy(tmp_path / "nope")


def test_load_policy_checks_the_config(tmp_path, policy):
    saved = jax.tree.map(lambda x: x * 2.0, nnx.state(policy, nnx.Param))  # not the fresh init
    ck = Checkpointer(tmp_path / "ck")
    ck.save({"params": saved}, step=3, meta={"policy_config": PCFG.to_dict()}, force=True)
    ck.close()
    loaded, side = R.load_policy(tmp_path / "ck", expect=PCFG)
    assert loaded.cfg == PCFG and side["step"] == 3
    for x, y in zip(jax.tree.leaves(nnx.state(loaded, nnx.Param)), jax.tree.leaves(saved)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(ValueError, match=r"another config \(fields \['aux', 'fusion'\]"):
        R.load_policy(tmp_path / "ck", expect=PCFG.replace(fusion="none", aux="none"))
    empty = Checkpointer(tmp_path / "empty")
    empty.close()
    with pytest.raises(CheckpointError, match="no checkpoint found"):
        R.load_policy(tmp_path / "empty")


def test_levels_and_keys():
    lv = R.as_levels(LEVELS)
    np.testing.assert_allclose(lv.exposure, [1.0, degrade.LEVELS["ll_dark"].exposure])
    np.testing.assert_array_equal(R.as_levels(lv).blur_px, lv.blur_px)
    with pytest.raises(ValueError, match="shape \\(L,\\)"):
        R.as_levels(degrade.LEVELS["ll_dark"])  # a single, unstacked level
    k = R.episode_keys(0, 2, 3, paired=False)
    assert k.shape == (2, 3, 2) and not np.array_equal(k[0], k[1])
    ext = R.as_levels(["ll_severe", "ll_extreme", "ll_severe_blur"])  # the stress levels beyond the paper's
    np.testing.assert_allclose(ext.blur_px, [3.0, 3.0, 7.0])
    np.testing.assert_allclose(ext.exposure[1] * 4.0, ext.exposure[0], rtol=1e-6)


# --------------------------------------------------------------------------- sweeps (reuse the compiled rollout)


def test_sweep_counts_padding_and_reproducibility(real):
    import io

    from eventvla_jax.eval import sweep

    ro, params, _, _, _ = real
    buf = io.StringIO()
    out = sweep.run_suite(ro, params, LEVELS, trials=2, seed=5, batch_envs=3, name="tiny", progress=buf)
    # 2 tasks x 2 trials = 4 episodes in batches of 3 (the second padded); "timed" always succeeds
    np.testing.assert_array_equal(out.trials, [[2, 2]] * 2)
    np.testing.assert_array_equal(out.successes, [[2, 0]] * 2)
    np.testing.assert_allclose(out.mean_steps, [[SUCCESS_T, HORIZON]] * 2)
    # failure phases: these tasks have no probe object, so every failure is 'no_probe'
    ph = {p: out.phases[..., i] for i, p in enumerate(env_lib.PHASES)}
    np.testing.assert_array_equal(ph["success"], out.successes)
    np.testing.assert_array_equal(ph["no_probe"], out.trials - out.successes)
    assert out.phase_counts(["timed", "never"])["clean"] == {"timed": {"success": 2}, "never": {"no_probe": 2}}
    assert out.totals() == {"clean": (2, 4), "ll_dark": (2, 4)}
    # the paired record: (level, task, trial) outcomes, summing to the counts (the padded episode is not in it)
    assert out.outcomes.shape == (2, 2, 2) and out.outcomes.dtype == bool
    np.testing.assert_array_equal(out.outcomes.sum(-1), out.successes)
    assert out.outcome_strings(["timed", "never"]) == {lv: {"timed": "11", "never": "00"} for lv in LEVELS}
    assert "tiny: 4/4 episodes" in buf.getvalue() and "ETA" in buf.getvalue()
    assert out.frames["rgb"].shape[:2] == (2, HORIZON)
    # an episode's outcome depends only on (seed, task, trial): a direct call on those keys agrees
    t_idx, keys = sweep.trial_keys(5, [0, 1], 2)
    np.testing.assert_array_equal(t_idx, [0, 0, 1, 1])
    sel = [0, 3, 1]
    res = jax.device_get(ro(params, np.broadcast_to(keys[sel][None], (2, 3, 2)), t_idx[sel], LEVELS))
    np.testing.assert_array_equal(res.success, [[True, False, True]] * 2)
    assert ro.fn._cache_size() == 1
    with pytest.raises(ValueError, match="unknown low-light level"):
        sweep.run_suite(ro, params, ["clean", "dusk"], trials=1, seed=0, batch_envs=3)
    with pytest.raises(ValueError, match="tasks must be indices"):
        sweep.run_suite(ro, params, LEVELS, trials=1, seed=0, batch_envs=3, tasks=[2])
    with pytest.raises(ValueError, match="trials must be"):
        sweep.run_suite(ro, params, LEVELS, trials=0, seed=0, batch_envs=3)
    with pytest.raises(ValueError, match="tasks must be distinct"):
        sweep.run_suite(ro, params, LEVELS, trials=1, seed=0, batch_envs=3, tasks=[1, 1])
