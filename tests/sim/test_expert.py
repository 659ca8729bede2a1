"""Scripted experts: the segment tables of all suites (host side), and closed-loop expert rollouts
(vmapped expert + env in one jit, real contact physics) on a small scene with five tasks built from
the suites' primitives: a carton into the basket, the black bowl onto the plate (wall grasp), the
stove knob turned on, the cabinet's middle drawer hooked open (past the top drawer's bar), the
open bottom drawer pushed shut."""
import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.sim import env as env_lib
from eventvla_jax.sim import expert as E
from eventvla_jax.sim import predicates as P
from eventvla_jax.sim import scene
from eventvla_jax.sim import tasks as T
from eventvla_jax.sim.scene import Placement
from tests._scripts import load_script

STEPS = 190
OBJS = ("flat_stove", "wooden_cabinet", "basket", "butter", "black_bowl", "plate")
MID, BOTTOM, TOP = "wooden_cabinet/drawer_middle", "wooden_cabinet/drawer_bottom", "wooden_cabinet/drawer_top"


def _mini_tasks():
    bk, bu, bo, pl = (T.Pose("basket", 0.0, 0.25, jitter=0.01, yaw_jitter=0.0), T.Pose("butter", -0.1, -0.05),
                      T.Pose("black_bowl", -0.05, 0.05), T.Pose("plate", -0.12, -0.2))
    return (
        T.Task("test", "butter_in_basket", "put the butter in the basket", (bk, bu, pl),
               (P.In("butter", "basket/inside"),), ("butter",), (("pick", "butter"), ("place", "butter", "basket/inside"))),
        T.Task("test", "bowl_on_plate", "put the bowl on the plate", (bo, pl),
               (P.On("black_bowl", "plate/top"),), ("black_bowl",), (("pick", "black_bowl"), ("place", "black_bowl", "plate/top"))),
        T.Task("test", "turn_on_stove", "turn on the stove", (bk,), (P.TurnedOn(),), (), (("turn_on", "flat_stove/knob"),)),
        T.Task("test", "open_middle_drawer", "open the middle drawer", (pl,), (P.Open(MID),), (), (("open", MID),)),
        T.Task("test", "close_bottom_drawer", "close the bottom drawer", (), (P.Closed(BOTTOM),), (),
               (("close", BOTTOM),), ((BOTTOM, -0.18),)),
    )


@pytest.fixture(scope="module")
def mini():
    layout = {"flat_stove": Placement(0.3, -0.3), "wooden_cabinet": Placement(0.3, 0.36)}
    for i, n in enumerate(OBJS[2:]):
        layout[n] = Placement(T.PARK_X, -0.6 + 0.3 * i, dz=scene.FLOOR_Z)
    tasks = _mini_tasks()
    m, info = scene.build_scene(list(OBJS), layout, exclude=T.exclusions(OBJS, tasks))
    cfg = env_lib.EnvConfig(image_size=16, render_wrist=False, events=False, horizon=STEPS)
    env = env_lib.Env(m, info, [t.spec(info) for t in tasks], cfg)
    ex = E.Expert(env, [t.plan for t in tasks])

    def one(key, task):
        st = env.reset(key, task)
        es = ex.init(st)

        def body(carry, _):
            st, es, zmax = carry
            a, es = ex.action(es, st)
            st = env.step(st, a)
            z = st.data.xpos[info.body_id["butter"], 2]
            return (st, es, jnp.maximum(zmax, z)), (a, st.success)

        (st, es, zmax), (acts, succ) = jax.lax.scan(body, (st, es, jnp.float32(-1.0)), None, length=STEPS)
        return st, es, zmax, acts, succ

    roll = jax.jit(jax.vmap(one))
    tids = np.array([0, 1, 2, 0, 3, 4], np.int32)
    keys = jax.random.split(jax.random.PRNGKey(3), len(tids))
    out = jax.block_until_ready(roll(keys, jnp.asarray(tids)))
    return env, ex, tids, out


def test_expert_solves_pick_place_knob_and_drawers(mini):
    env, ex, tids, (st, es, zmax, acts, succ) = mini
    succ = np.asarray(succ)
    first = [int(np.argmax(s)) if s.any() else -1 for s in succ]
    assert np.all(succ.any(1)), first
    assert np.all(np.asarray(st.success)) and np.all(np.asarray(st.done))  # success ends (freezes) the episode
    # the episodes' progress on their probe objects: the pick-and-place tasks reached and lifted theirs
    probe = np.isin(tids, [0, 1])
    assert list(env.has_probe) == [True, True, False, False, False]
    np.testing.assert_array_equal(np.asarray(st.info["reached"]), probe)
    np.testing.assert_array_equal(np.asarray(st.info["lifted"]), probe)
    np.testing.assert_array_equal(env_lib.failure_phase(st.success, st.info["reached"], st.info["lifted"],
                                                        env.has_probe[tids]), 0)
    # the hook opened the middle drawer only (the palm passed the top drawer's bar), the push shut the bottom one
    q = {k: np.asarray(st.data.qpos[:, env.info.parts[k][1]]) for k in (TOP, MID, BOTTOM)}
    i_open, i_close = int(np.nonzero(tids == 3)[0][0]), int(np.nonzero(tids == 4)[0][0])
    assert q[MID][i_open] <= -0.09 and abs(q[TOP][i_open]) < 0.005 and abs(q[BOTTOM][i_open]) < 0.005, q
    assert abs(q[BOTTOM][i_close]) <= 0.02 and abs(q[MID][i_close]) < 0.005, q
    # the carton was lifted clear of the basket's walls by a friction grasp (nothing is welded)
    zmax = np.asarray(zmax)
    assert np.all(zmax[tids == 0] > 0.1), zmax
    acts = np.asarray(acts)
    assert np.all(np.abs(acts) <= 1.0 + 1e-6) and np.all(np.isfinite(acts))
    # no-op wait steps first: zero motion, gripper open
    np.testing.assert_array_equal(acts[:, :T.WAIT_STEPS, :6], 0.0)
    np.testing.assert_array_equal(acts[:, :T.WAIT_STEPS, 6], -1.0)
    assert np.all(np.abs(acts[:, T.WAIT_STEPS:T.WAIT_STEPS + 5, :3]).max(-1) > 0.5)  # then it moves


def test_expert_state_is_a_fixed_aval_pytree(mini):
    env, ex, tids, (st, es, *_rest) = mini
    single = jax.tree.map(lambda x: x[0], st)
    es0 = ex.init(single)
    a, es1 = jax.eval_shape(ex.action, es0, single)
    assert a.shape == (7,) and a.dtype == jnp.float32
    assert jax.tree.map(lambda x: (x.shape, x.dtype), es1) == jax.tree.map(lambda x: (x.shape, x.dtype), es0)
    phases = np.asarray(es.phase)
    lengths = np.asarray(ex.table["length"])[tids]
    assert np.all(phases <= lengths - 1)


def test_segment_tables_of_all_suites():
    for s in T.SUITE_NAMES:
        m, info = T.build_suite_scene(s)
        plans = [t.plan for t in T.SUITES[s]]
        tab = E.build_table(m, info, plans)
        n_t, n_s = tab["body"].shape
        assert n_t == 10 and tab["local"].shape == (10, n_s, 3)
        L = np.asarray(tab["length"])
        assert np.all(L >= 5) and np.all(L <= n_s)
        body = np.asarray(tab["body"])
        assert np.all((body >= -2) & (body < m.nbody))
        grip = np.asarray(tab["grip"])
        assert np.all(np.abs(grip) <= 1.0)
        for i, t in enumerate(T.SUITES[s]):
            picks = [st[1] for st in t.plan if st[0] == "pick"]
            rec = set(np.asarray(tab["record"])[i][np.asarray(tab["record"])[i] >= 0].tolist())
            assert rec == {info.body_id[p] for p in picks}, t.name
            assert grip[i, L[i] - 1] == E.OPEN  # every plan ends holding still with an open gripper


def _geom_tops_near(m, d, point, radius, skip_root):
    """Top z (m) of every colliding geom whose world footprint comes within ``radius`` m (xy) of
    ``point``, except those of bodies under ``skip_root``'s root body."""
    import mujoco

    tops = []
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        if m.body_rootid[b] == skip_root or b == 0 or (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0):
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:  # world AABB of the (possibly rotated) box
            half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
        else:
            half = np.full(3, m.geom_rbound[g])
        gap = np.maximum(np.abs(point[:2] - d.geom_xpos[g][:2]) - half[:2], 0.0)
        if np.linalg.norm(gap) < radius:
            tops.append(float(d.geom_xpos[g][2] + half[2]))
    return tops


def test_turn_on_retreat_clears_the_neighbours():
    """After turning the knob the jaw may turn ~90 degrees in place (the next pick's yaw) with its
    fingers opening: the retreat must lift the TCP above every neighbour within the fingers' sweep.
    Regression: at 12 cm the jaw caught on the long suite's microwave (0.20 m high) whenever it
    turned clockwise, and stove_on_moka_on_it failed 16 of 50 seeds on the GPU."""
    import mujoco

    n = 0
    for s in T.SUITE_NAMES:
        m, info = T.build_suite_scene(s)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        builder = E._Builder(m, info)
        for t in T.SUITES[s]:
            for step in t.plan:
                if step[0] != "turn_on":
                    continue
                segs = builder.turn_on(step[1])
                push, retreat = segs[-2], segs[-1]
                assert retreat.body == E.START and push.body == E.WORLD
                tcp = np.asarray(push.local) + np.asarray(retreat.woff)
                stove = m.body_rootid[info.parts[step[1]][0]]
                tops = _geom_tops_near(m, d, tcp, radius=0.10, skip_root=stove)
                assert max(tops, default=0.0) < tcp[2] - 0.03, (s, t.name, tcp, max(tops))
                n += 1
    assert n >= 2  # goal's turn_on_stove and long's stove_on_moka_on_it


def test_expert_validation(mini):
    env = mini[0]
    with pytest.raises(ValueError, match="one plan per task"):
        E.Expert(env, [(("pick", "butter"),)])
    with pytest.raises(ValueError, match="unknown plan step"):
        E.build_table(env.mj_model, env.info, [(("juggle", "butter"),)])
    with pytest.raises(ValueError, match="only cabinet drawers"):
        E.build_table(env.mj_model, env.info, [(("open", "flat_stove/knob"),)])


def _eval_script():
    return load_script("eval_experts")


def test_eval_experts_helpers():
    """experiments/eval_experts.py without the sim: task selection, per-(task, seed) keys independent of
    the selection, the per-task summary (rate, Wilson interval, success steps, failure histogram), CLI checks."""
    ev = _eval_script()
    names = [t.name for t in T.SUITES["goal"]]
    assert ev.select_tasks("goal", "") == list(range(10))
    assert ev.select_tasks("goal", f"7,{names[2]},bowl_table_center_to_plate") == [2, 7]
    with pytest.raises(ValueError, match="out of range"):
        ev.select_tasks("goal", "10")
    k_all, t_all = ev.episode_keys(0, [0, 1, 2], 4)
    k_sub, t_sub = ev.episode_keys(0, [2], 4)
    assert k_all.shape == (12, 2) and t_all.tolist() == [0] * 4 + [1] * 4 + [2] * 4
    np.testing.assert_array_equal(k_all[t_all == 2], k_sub)  # a subset replays the same episodes
    assert len({tuple(k) for k in k_all.tolist()}) == 12
    from eventvla_jax.eval.sweep import trial_keys  # the policy sweep keys its trials alike
    np.testing.assert_array_equal(trial_keys(0, [0, 1, 2], 4)[1], k_all)
    labels = [["0:pick/above", "0:pick/lift", "hold"]] * 2
    res = {"ok": np.array([True, True, False, False, True, True]), "tasks": np.array([0, 0, 0, 0, 1, 1]),
           "phase": np.array([2, 2, 1, 1, 2, 2]), "steps": np.array([50, 70, 90, 90, 30, 40]), "horizon": 90,
           "labels": labels, "names": ["a", "b"]}
    rows = ev.summarize(res, [0, 1])
    lo, hi = _wilson_ref(2, 4)
    assert rows[0]["successes"] == 2 and rows[0]["n"] == 4 and rows[0]["rate"] == 0.5
    assert rows[0]["wilson_lo"] == pytest.approx(lo) and rows[0]["wilson_hi"] == pytest.approx(hi)
    assert rows[0]["failure_phases"] == {"0:pick/lift": 2} and rows[0]["steps_max"] == 70
    assert rows[1]["rate"] == 1.0 and rows[1]["failure_phases"] == {} and rows[1]["steps_median"] == 35
    line = ev.row_line(rows[0])
    assert " a " in line and "2/4" in line and " 50.0%" in line and "0:pick/lift x2" in line
    # a chunked run prints each task's row once all of its episodes are done
    t = np.array([0, 0, 1, 1, 2, 2])
    assert ev.finished_tasks(t, 1) == [] and ev.finished_tasks(t, 3) == [0] and ev.finished_tasks(t, 4) == [0, 1]
    assert ev.finished_tasks(t, 6, {0}) == [1, 2] and ev.finished_tasks(t, 0) == []
    for argv, match in [(["--suite", "libero_90"], "--suite"), (["--seeds", "0"], "--seeds"),
                        (["--min-rate", "1.5"], "--min-rate"), (["--suite", "goal", "--tasks", "unicorn"], "unknown task")]:
        with pytest.raises(ValueError, match=match):
            ev.main(argv)


def test_eval_experts_set_reaches_the_env_config(monkeypatch):
    """``--set FIELD=VALUE`` of eval_experts: applied to the experts' env config after the flags, passed on to every
    suite's run; a bad field or value stops with the valid fields listed before anything compiles."""
    ev = _eval_script()
    cfg = ev.env_config(32, 0.02, ["dvs.threshold_on=0.3", "horizon=200"])
    assert (cfg.image_size, cfg.layout_shift, cfg.dvs.threshold_on, cfg.horizon) == (32, 0.02, 0.3, 200)
    assert not cfg.render_wrist and not cfg.events
    assert ev.env_config() == env_lib.EnvConfig(image_size=16, render_wrist=False, events=False)
    calls = []

    class Stop(Exception):
        pass

    def fake_run_suite(*a, **kw):
        calls.append(kw)
        raise Stop  # main stops here: the call is what is checked

    monkeypatch.setattr(ev, "run_suite", fake_run_suite)
    with pytest.raises(Stop):
        ev.main(["--suite", "object", "--seeds", "1", "--set", "layout_shift=0.05", "--set", "dvs.noise=false"])
    assert calls[0]["env_sets"] == ["layout_shift=0.05", "dvs.noise=false"]
    calls.clear()
    valid = sorted(f.name for f in dataclasses.fields(env_lib.EnvConfig))
    for item, match in [("layout_shfit=0.05", re.escape(f"unknown field 'layout_shfit'; valid EnvConfig fields are {valid}")),
                        ("dvs.bogus=1", r"valid dvs fields are \["), ("image_size=8", "image_size must be an int"),
                        ("events", "expected FIELD=VALUE")]:
        with pytest.raises(ValueError, match=match):
            ev.main(["--suite", "object", "--seeds", "1", "--set", item])
    assert calls == []


def _wilson_ref(s, n):
    """Wilson 95 % interval, float64, written out (independent of eval.stats)."""
    z = 1.959963984540054
    p = s / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return c - h, c + h
