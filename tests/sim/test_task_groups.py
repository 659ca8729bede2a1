"""Task groups (``tasks.task_groups``) and the scene of a subset of a suite's tasks
(``make_suite_env(suite, tasks=...)``): a partition of every suite, smaller MJX problems for long,
and the same start state from the same key as in the shared scene (checked with MuJoCo's C
forward kinematics in float64, no MJX compile)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eventvla_jax.sim import expert as expert_lib
from eventvla_jax.sim import scene
from eventvla_jax.sim import tasks as T
from eventvla_jax.sim.env import EnvConfig
from tests._scripts import load_script


def _free(names):
    return {n for n in names if scene.OBJECTS[n].kind == "free"}


@pytest.mark.parametrize("max_free", [3, 4, 5, 6])
def test_groups_partition_every_suite_within_the_object_cap(max_free):
    for suite in T.SUITE_NAMES:
        groups = T.task_groups(suite, max_free)
        flat = [i for g in groups for i in g]
        assert sorted(flat) == list(range(10)), (suite, groups)
        for g in groups:
            posed = [_free(p.name for p in T.get_suite(suite)[i].poses) for i in g]
            cap = max(max_free, max(len(p) for p in posed))
            assert len(set().union(*posed)) <= cap, (suite, g)
            assert _free(T.scene_objects(suite, g)) == set().union(*posed)
    # spatial, object and goal pose the same objects in every task: one group, nothing to gain
    assert all(len(T.task_groups(s)) == 1 for s in ("spatial", "object", "goal"))
    assert T.task_groups("long") == ((0, 1, 7), (2, 3, 5, 8), (4, 6, 9))
    assert T.scene_groups("long") == [(0, 1, 7), (2, 3, 5, 8), (4, 6, 9)] and T.scene_groups("goal") == [None]
    # a selection keeps its own order and drops the groups it does not touch
    assert T.scene_groups("long", [9, "stove_on_moka_on_it", 4]) == [(2,), (9, 4)]
    assert T.scene_groups("goal", [3]) == [None]
    with pytest.raises(ValueError, match="unknown task"):
        T.scene_groups("long", ["nope"])


def _rows(m):
    d = mjx.make_data(mjx.put_model(m))
    return int(getattr(d, "_impl", d).efc_J.shape[0])


def test_long_groups_are_smaller_physics_problems():
    m_full, _ = T.build_suite_scene("long")
    full = (m_full.nv, _rows(m_full))
    for g in T.task_groups("long"):
        m, info = T.build_suite_scene("long", tasks=g)
        assert m.nv < full[0] and _rows(m) < full[1], (g, m.nv, _rows(m), full)
        assert set(info.objects) == set(T.scene_objects("long", g))
        # fixtures stay where the shared scene has them
        for fx in ("wooden_cabinet", "flat_stove", "microwave"):
            np.testing.assert_allclose(m.body(fx).pos, m_full.body(fx).pos)
    # the coarse collision model composes with a subset
    m_c, _ = T.build_suite_scene("long", coarse=True, tasks=T.task_groups("long")[2])
    assert _rows(m_c) <= _rows(T.build_suite_scene("long", tasks=T.task_groups("long")[2])[0])


def _start(m, info, task, key, draw=None):
    q0 = jnp.asarray(m.qpos0, jnp.float32)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(task.init_fn(info, draw)(key, q0), np.float64)
    mujoco.mj_forward(m, d)
    return d


def test_a_key_starts_a_task_alike_in_its_group_scene_and_the_shared_scene():
    m_full, info_full = T.build_suite_scene("long")
    draw = [n for n in T.SUITE_OBJECTS["long"] if scene.OBJECTS[n].kind == "free"]
    moved = []
    for g in T.task_groups("long"):
        m, info = T.build_suite_scene("long", tasks=g)
        for i in g:
            task = T.get_suite("long")[i]
            for seed in (0, 7):
                key = jax.random.fold_in(jax.random.PRNGKey(seed), i)
                df, dg = _start(m_full, info_full, task, key), _start(m, info, task, key, draw)
                names = [p.name for p in task.poses] + ["wooden_cabinet", "flat_stove", "microwave"]
                for n in names:
                    np.testing.assert_allclose(dg.xpos[m.body(n).id], df.xpos[m_full.body(n).id], atol=1e-6)
                    np.testing.assert_allclose(dg.xquat[m.body(n).id], df.xquat[m_full.body(n).id], atol=1e-6)
                # articulated parts (an open drawer or door) start alike too
                for part, _ in task.joints:
                    a_f, a_g = info_full.parts[part][1], info.parts[part][1]
                    assert dg.qpos[a_g] == pytest.approx(df.qpos[a_f])
                other = _start(m, info, task, key)  # jitter drawn for the group scene's own objects
                moved.append(max(np.abs(other.xpos[m.body(p.name).id] - df.xpos[m_full.body(p.name).id]).max()
                                 for p in task.poses))
    # without the suite's draw order some group's starts would come out differently
    assert max(moved) > 1e-4


def test_subset_env_and_expert_keep_the_given_order():
    g = ["yellow_mug_in_microwave_close", 4]
    env = T.make_suite_env("long", None, tasks=g)
    names = [t.name for t in T.get_suite("long")]
    assert [t.name for t in env.tasks] == ["yellow_mug_in_microwave_close", names[4]]
    ex = expert_lib.make_expert(env, "long", tasks=g)
    assert len(ex.labels) == 2 and ex.labels[0] == expert_lib.make_expert(
        T.make_suite_env("long", None, tasks=[9]), "long", tasks=[9]).labels[0]
    assert env.cfg.horizon == T.suite_horizon("long")


def test_bad_subsets_and_caps_are_refused():
    for bad, msg in [(["nope"], "unknown task 'nope'"), ([10], r"must be an int in \[0, 10\)"),
                     ([True], "must be an int"), ([1, 1], "without repeats"), ([], "non-empty"),
                     ("open_middle_drawer", "sequence of task names")]:
        with pytest.raises(ValueError, match=msg):
            T.make_suite_env("goal", None, tasks=bad)
    with pytest.raises(ValueError, match="max_free"):
        T.task_groups("long", 0)
    with pytest.raises(ValueError, match="unknown suite"):
        T.task_groups("kitchen")
    m, info = T.build_suite_scene("long", tasks=[6])
    with pytest.raises(ValueError, match="draw list lacks"):
        T.get_suite("long")[6].init_fn(info, ["plate"])


@pytest.mark.slow
def test_first_observation_is_the_shared_scenes():
    """The rendered first observation of a task (agentview, wrist, proprio) is the same in its
    group's scene and in the shared scene: the parked objects lie outside both views."""
    from eventvla_jax.sim.env import EnvConfig

    cfg = EnvConfig(image_size=16, render_wrist=True, events=False)
    group = T.task_groups("long")[2]
    full, sub = T.make_suite_env("long", cfg), T.make_suite_env("long", cfg, tasks=group)
    key = jax.random.PRNGKey(5)
    for i in (group[0], group[-1]):
        a = jax.jit(full.reset)(key, i)
        b = jax.jit(sub.reset)(key, group.index(i))
        for name in ("rgb", "wrist", "proprio"):
            np.testing.assert_allclose(np.asarray(b.obs[name]), np.asarray(a.obs[name]), atol=1e-5, err_msg=name)


@pytest.mark.slow
def test_group_scene_episode_stays_within_a_millimetre_of_the_shared_one(capsys):
    """experiments/check_split_scene.py: the expert's episode of a long task drifts < 1 mm (TCP and
    posed objects) from the shared scene's over its first 120 control steps (grasp included)."""
    mod = load_script("check_split_scene")
    out = mod.main(["--suite", "long", "--task", "6", "--seeds", "1", "--steps", "120"])
    assert out["tcp_mm"].max() < 1.0 and out["objects_mm"].max() < 1.0
    assert "| 100 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="one task group"):
        mod.main(["--suite", "goal", "--task", "0", "--steps", "2"])


def test_check_split_scene_set_reaches_the_env_config(monkeypatch):
    """experiments/check_split_scene.py's ``--set``: applied to both runs' env config; a bad field stops with the
    valid fields listed before any scene is built."""
    mod = load_script("check_split_scene")
    assert mod.env_config() == EnvConfig(image_size=16, render_wrist=False, events=False)
    cfg = mod.env_config(["physics_dt=0.0025", "dvs.threshold_on=0.3"])
    assert cfg.n_substeps == 20 and cfg.dvs.threshold_on == 0.3 and cfg.image_size == 16 and not cfg.events
    built = []

    class Stop(Exception):
        pass

    def fake_env(suite, cfg, **kw):
        built.append(cfg)
        raise Stop

    monkeypatch.setattr(mod.tasks_lib, "make_suite_env", fake_env)
    with pytest.raises(Stop):
        mod.main(["--suite", "long", "--task", "6", "--set", "horizon=120"])
    assert built == [EnvConfig(image_size=16, render_wrist=False, events=False, horizon=120)]
    with pytest.raises(SystemExit, match=r"unknown field 'horizn'; valid EnvConfig fields are \['collisions', 'control_dt'"):
        mod.main(["--suite", "long", "--task", "6", "--set", "horizn=120"])
    assert len(built) == 1
