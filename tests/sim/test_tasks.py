"""Task suites and predicates: the registry, every suite's scene and initial states, and the jnp
predicates against an independent float64 NumPy reading of hand-placed MuJoCo states."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eventvla_jax import sim
from eventvla_jax.sim import env as env_lib
from eventvla_jax.sim import predicates as P
from eventvla_jax.sim import scene
from eventvla_jax.sim import tasks as T


@pytest.fixture(scope="module")
def scenes():
    return {s: T.build_suite_scene(s) for s in T.SUITE_NAMES}


def _qpos0(m, info):
    q = np.asarray(m.qpos0, np.float32).copy()
    q[info.finger_qpos_adr] = scene.FINGER_OPEN
    return q


def _assert_start_settles(m, info, qpos, names, what):
    """MuJoCo (float64) from ``qpos``, fingers open: 60 physics steps move none of ``names`` by 1 cm or more
    (nothing starts inside a fixture or another object)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.ctrl[info.finger_act] = scene.FINGER_OPEN
    mujoco.mj_forward(m, d)
    x0 = {n: d.xpos[info.body_id[n]].copy() for n in names}
    for _ in range(60):
        mujoco.mj_step(m, d)
    for n in names:
        assert np.linalg.norm(d.xpos[info.body_id[n]] - x0[n]) < 0.01, (what, n)


def test_registry():
    assert tuple(sim.SUITES) == T.SUITE_NAMES == ("spatial", "object", "goal", "long")
    names = set()
    for s, tasks in sim.SUITES.items():
        assert isinstance(tasks, tuple) and len(tasks) == 10
        for t in tasks:
            assert isinstance(t, T.Task) and t.suite == s and t.instruction and t.goals and t.plan
            assert sim.get_task(s, t.name) is t
            names.add((s, t.name))
        assert len({t.name for t in tasks}) == 10 and len({t.instruction for t in tasks}) == 10
    assert len(names) == 40
    assert T.SUITE_HORIZON == {"spatial": 220, "object": 280, "goal": 300, "long": 520}
    assert T.suite_horizon("long") == 530 and T.WAIT_STEPS == 10
    assert all(t.instruction.startswith("pick up the black bowl") for t in sim.SUITES["spatial"])
    assert {t.plan[0][1] for t in sim.SUITES["object"]} == set(T.GROCERIES)
    # LIBERO-Goal: one scene, ten goals -- but for the top-drawer task, whose bowl stands 5 cm further from the
    # cabinet (the open drawer blocked grasps of a bowl shifted towards it), and the push task, whose layout a shift
    # leaves in place (Pose.fixed)
    where = {t.name: tuple((p.name, p.x, p.y, p.z, p.yaw) for p in t.poses) for t in sim.SUITES["goal"]}
    shared = where["open_middle_drawer"]
    assert [n for n, w in where.items() if w != shared] == ["open_top_drawer_bowl_inside"]
    moved = dict((p[0], p) for p in where["open_top_drawer_bowl_inside"])
    assert all(moved[n] == p or (n == "black_bowl" and abs(moved[n][2] - (p[2] - 0.05)) < 1e-9)
               for n, *_ in shared for p in [dict((q[0], q) for q in shared)[n]])
    assert all(len(t.plan) >= 2 for t in sim.SUITES["long"])  # two-stage tasks
    with pytest.raises(ValueError, match="valid: \\['spatial', 'object', 'goal', 'long'\\]"):
        sim.get_suite("libero_90")
    with pytest.raises(ValueError, match="pick_milk_place_basket"):
        sim.get_task("object", "pick_unicorn")
    with pytest.raises(ValueError, match="unknown suite"):
        T.make_suite_env("nope")
    with pytest.raises(ValueError, match="EnvConfig"):
        T.make_suite_env("object", {"image_size": 16})


def test_suite_scenes_collide_in_mjx(scenes):
    for s, (m, info) in scenes.items():
        assert scene.collision_pairs_without_function(m) == [], s
        assert set(info.objects) == set(T.SUITE_OBJECTS[s])
        for t in T.SUITES[s]:
            for step in t.plan:
                assert step[0] in ("pick", "place", "insert", "open", "close", "turn_on", "push"), step
    mjx.put_model(scenes["long"][0])  # the largest suite scene passes MJX's own checks


def _body_pairs(m):
    from mujoco.mjx._src import collision_driver as cd

    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or "world"  # noqa: E731
    return {frozenset((name(a), name(b))) for a, b, _ in cd.geom_pairs(m)}


def test_suite_exclusions_drop_only_pairs_that_never_meet(scenes):
    """Objects posed together in some task collide; objects never together do not; a fixture's walls
    and drawers' insides collide only with objects of tasks that use them (the rest meet the hull);
    every free object keeps the table and the floor; the long suite loses most of its pairs."""
    from mujoco.mjx._src import collision_driver as cd

    for s, (m, info) in scenes.items():
        pairs = _body_pairs(m)
        free = [n for n in T.SUITE_OBJECTS[s] if scene.OBJECTS[n].kind == "free"]
        together = {frozenset((a, b)) for t in T.SUITES[s] for a in (p.name for p in t.poses)
                    for b in (p.name for p in t.poses) if a != b}
        for i, a in enumerate(free):
            assert frozenset((a, "world")) in pairs, (s, a)
            for b in free[i + 1:]:
                assert (frozenset((a, b)) in pairs) == (frozenset((a, b)) in together), (s, a, b)
    m, info = scenes["long"]
    pairs = _body_pairs(m)
    top, cab, mw = "wooden_cabinet/drawer_top", "wooden_cabinet", "microwave"
    assert frozenset(("butter", f"{top}/inner")) in pairs and frozenset(("butter", f"{cab}/inner")) in pairs
    assert frozenset(("butter", top)) in pairs and frozenset(("butter", f"{cab}/hull")) not in pairs
    assert frozenset(("alphabet_soup", f"{top}/inner")) not in pairs and frozenset(("alphabet_soup", top)) not in pairs
    assert frozenset(("alphabet_soup", f"{cab}/hull")) in pairs and frozenset(("alphabet_soup", f"{cab}/inner")) not in pairs
    assert frozenset(("mug_yellow_white", f"{mw}/inner")) in pairs and frozenset(("mug_yellow_white", "microwave/door")) in pairs
    assert frozenset(("black_bowl", f"{mw}/hull")) in pairs and frozenset(("black_bowl", "microwave/door")) not in pairs
    full, _ = scene.build_scene(list(T.SUITE_OBJECTS["long"]), T.suite_layout("long"))
    n_full, n_cut = len(list(cd.geom_pairs(full))), len(list(cd.geom_pairs(m)))
    assert n_cut < 0.5 * n_full, (n_cut, n_full)


def test_initial_states_are_jittered_settled_and_not_solved(scenes):
    """Every task: poses within the jitter box of its spec (NumPy reading), unused objects parked
    off the table, nothing moves more than 1 cm in 0.3 s of physics (no overlaps), success false."""
    for s, (m, info) in scenes.items():
        q0 = _qpos0(m, info)
        for i, t in enumerate(T.SUITES[s]):
            init = jax.jit(t.init_fn(info))
            qs = [np.asarray(init(jax.random.PRNGKey(100 * i + j), jnp.asarray(q0)), np.float64) for j in range(2)]
            placed = {p.name: p for p in t.poses}
            for n, adr in info.qpos_adr.items():
                a, b = qs[0][adr:adr + 7], qs[1][adr:adr + 7]
                np.testing.assert_allclose(np.linalg.norm(a[3:]), 1.0, atol=1e-5)
                if n in placed:
                    p = placed[n]
                    yaw = 2 * math.atan2(a[6], a[3])
                    assert abs(a[0] - p.x) <= p.jitter + 1e-6 and abs(a[1] - p.y) <= p.jitter + 1e-6, (t.name, n)
                    assert abs(math.remainder(yaw - p.yaw, 2 * math.pi)) <= p.yaw_jitter + 1e-5, (t.name, n)
                    assert abs(a[2] - (p.z + T.DROP)) < 1e-6, (t.name, n)
                    if p.jitter > 0:
                        assert np.linalg.norm(a[:2] - b[:2]) > 0, (t.name, n)  # keys differ -> poses differ
                else:
                    assert a[0] >= T.PARK_X - 1e-5 and a[2] < scene.FLOOR_Z + 0.01, (t.name, n)
            for part, v in t.joints:
                assert qs[0][info.parts[part][1]] == pytest.approx(v)
            d = mujoco.MjData(m)
            d.qpos[:] = qs[0]
            d.ctrl[info.finger_act] = scene.FINGER_OPEN
            mujoco.mj_forward(m, d)
            x0 = {n: d.xpos[info.body_id[n]].copy() for n in info.qpos_adr}
            assert not bool(t.success(info, d)), t.name
            for _ in range(60):
                mujoco.mj_step(m, d)
            for n in placed:
                assert np.linalg.norm(d.xpos[info.body_id[n]] - x0[n]) < 0.01, (t.name, n)
            assert not bool(t.success(info, d)), t.name


def test_layout_shift_moves_every_posed_object_by_one_offset(scenes):
    """shift > 0: the posed objects move together by one offset in ±shift (NumPy check against the
    unshifted start of the same key: the jitter's draw is unchanged), parked objects stay, the start
    settles (no overlaps: the layout moves rigidly); shift = 0 gives the unshifted start bit for bit."""
    m, info = scenes["object"]
    q0 = jnp.asarray(_qpos0(m, info))
    t = T.SUITES["object"][2]
    placed = {p.name for p in t.poses}
    base = jax.jit(t.init_fn(info))
    moved = jax.jit(t.init_fn(info, shift=0.06))
    offsets = []
    for j in range(4):
        key = jax.random.PRNGKey(7 + j)
        a = np.asarray(base(key, q0), np.float64)
        b = np.asarray(moved(key, q0), np.float64)
        np.testing.assert_array_equal(a, np.asarray(jax.jit(t.init_fn(info, shift=0.0))(key, q0)))
        d = {n: b[adr:adr + 2] - a[adr:adr + 2] for n, adr in info.qpos_adr.items()}
        ref = d[t.poses[0].name]
        assert np.all(np.abs(ref) <= 0.06 + 1e-6)
        for n, adr in info.qpos_adr.items():
            if n in placed:
                np.testing.assert_allclose(d[n], ref, atol=1e-6)
            else:
                np.testing.assert_array_equal(d[n], 0.0)
            np.testing.assert_array_equal(b[adr + 2:adr + 7], a[adr + 2:adr + 7])  # height and yaw unchanged
        offsets.append(ref)
    assert np.min(np.abs(np.diff(np.asarray(offsets), axis=0))) > 0  # keys differ -> offsets differ
    _assert_start_settles(m, info, np.asarray(moved(jax.random.PRNGKey(3), q0), np.float64), placed, t.name)


# the tasks whose layout a shift leaves (partly) in place: a bowl on a fixture, or the goal suite's pushed plate
FIXED_UNDER_SHIFT = {
    "spatial": {"bowl_on_stove_to_plate", "bowl_in_top_drawer_to_plate", "bowl_on_wooden_cabinet_to_plate"},
    "goal": {"push_plate_front_of_stove"},
    "long": set(),
}


@pytest.mark.parametrize("suite", ["spatial", "goal", "long"])
def test_layout_shift_moves_the_table_objects_and_leaves_the_fixtures_ones(scenes, suite):
    """A suite's layout shift: the objects on the table (and on each other) move by one offset, an object on a
    fixture (the stove, the top drawer, the cabinet: Pose.fixed) stays with it, as does the goal suite's pushed
    plate (its plan is a fixed displacement), parked objects stay; every task's shifted start settles (MuJoCo,
    float64: nothing placed into a fixture or another object)."""
    m, info = scenes[suite]
    q0 = jnp.asarray(_qpos0(m, info))
    fixed_tasks = {t.name for t in T.SUITES[suite] if any(p.fixed for p in t.poses)}
    assert fixed_tasks == FIXED_UNDER_SHIFT[suite]
    for t in T.SUITES[suite]:
        assert t.shiftable
        base = jax.jit(t.init_fn(info))
        moved = jax.jit(t.init_fn(info, shift=0.05))
        placed = {p.name: p for p in t.poses}
        free = [p.name for p in t.poses if not p.fixed]
        for j in range(3):
            key = jax.random.PRNGKey(11 + j)
            a = np.asarray(base(key, q0), np.float64)
            b = np.asarray(moved(key, q0), np.float64)
            d = {n: b[adr:adr + 2] - a[adr:adr + 2] for n, adr in info.qpos_adr.items()}
            ref = d[free[0]] if free else np.zeros(2)  # one offset for every object the shift moves
            if free:
                assert np.all(np.abs(ref) <= 0.05 + 1e-6) and np.any(np.abs(ref) > 1e-4)
            for n, adr in info.qpos_adr.items():
                want = ref if n in placed and not placed[n].fixed else 0.0
                np.testing.assert_allclose(d[n], want, atol=1e-6, err_msg=f"{t.name}: {n}")
                np.testing.assert_array_equal(b[adr + 2:adr + 7], a[adr + 2:adr + 7])
            _assert_start_settles(m, info, b, placed, (t.name, j))  # b holds the task's joints (an open drawer)


def test_layout_shift_is_validated(scenes):
    m, info = scenes["object"]
    t = T.SUITES["object"][0]
    for bad in (-0.01, 0.2, float("nan")):
        with pytest.raises(ValueError, match="shift"):
            t.init_fn(info, shift=bad)
    unshiftable = dataclasses.replace(t, shiftable=False)  # a task that does not mark its layout shiftable
    with pytest.raises(ValueError, match="fixtures"):
        unshiftable.init_fn(info, shift=0.03)
    with pytest.raises(ValueError, match="layout_shift"):
        sim.EnvConfig(layout_shift=0.5)
    with pytest.raises(ValueError, match="layout_shift"):
        sim.EnvConfig(layout_shift=True)


# ----------------------------------------------------------------------------- predicates
def _np_in(d, info, obj, region, margin=0.0):
    """float64 NumPy: the object's base + 1 cm inside the region box of its body frame."""
    if region in info.regions:
        b, c, h = info.regions[region]
    else:
        b = info.body_id[region]
        hx, hy, hz = info.half_extent[region]
        c, h = (0, 0, 2 * hz + 0.01), (hx, hy, 0.01)
    p = np.asarray(d.xpos[info.body_id[obj]], np.float64) + [0, 0, 0.01]
    r = np.asarray(d.xmat[b], np.float64).reshape(3, 3)
    loc = r.T @ (p - d.xpos[b]) - np.asarray(c)
    return bool(np.all(np.abs(loc) <= np.asarray(h) + margin))


@pytest.fixture(scope="module")
def goal_world(scenes):
    m, info = scenes["goal"]
    mx = mjx.put_model(m)
    kin = jax.jit(jax.vmap(lambda q, v: mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=q, qvel=v))))
    return m, info, kin


def _random_states(m, info, rng, n):
    """n hand-placed states of the goal scene: objects near the regions they may be tested against."""
    q = np.tile(m.qpos0, (n, 1))
    v = np.zeros((n, m.nv))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    anchors = {
        "plate/top": d.xpos[info.body_id["plate"]], "flat_stove/burner": d.xpos[info.body_id["flat_stove"]],
        "wooden_cabinet/top": d.xpos[info.body_id["wooden_cabinet"]] + [0, 0, 0.36],
        "drawer": d.xpos[info.parts["wooden_cabinet/drawer_top"][0]] + [0, 0, -0.04],
    }
    keys = list(anchors)
    for i in range(n):
        for n_ in ("black_bowl", "cream_cheese", "wine_bottle"):
            base = anchors[keys[rng.integers(len(keys))]]
            pos = base + rng.uniform([-0.12, -0.12, -0.03], [0.12, 0.12, 0.04])
            yaw = rng.uniform(-math.pi, math.pi)
            adr = info.qpos_adr[n_]
            q[i, adr:adr + 7] = np.concatenate([pos, [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]])
            v[i, info.dof_adr[n_]:info.dof_adr[n_] + 6] = rng.normal(0, 0.04, 6)
        for part, (_, qa, _, (lo, hi)) in info.parts.items():
            q[i, qa] = rng.uniform(lo, hi)
        # the bowl sometimes exactly on the plate, so that both outcomes occur
        if i % 4 == 0:
            a, b = info.qpos_adr["black_bowl"], info.qpos_adr["plate"]
            q[i, a:a + 3] = q[i, b:b + 3] + [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.01]
    return q, v


def test_predicates_match_numpy_on_hand_placed_states(goal_world):
    m, info, kin = goal_world
    rng = np.random.default_rng(0)
    n = 48
    q, v = _random_states(m, info, rng, n)
    data = kin(jnp.asarray(q, jnp.float32), jnp.asarray(v, jnp.float32))
    checks = [
        ("black_bowl", "plate/top"), ("black_bowl", "flat_stove/burner"), ("wine_bottle", "wooden_cabinet/top"),
        ("cream_cheese", "wooden_cabinet/drawer_top/inside"), ("cream_cheese", "black_bowl/inside"),
        ("wine_bottle", "wine_rack/slot"), ("black_bowl", "plate"), ("cream_cheese", "black_bowl"),
    ]
    preds = [P.In(a, r) for a, r in checks] + [P.On(a, r) for a, r in checks]
    preds += [P.Open("wooden_cabinet/drawer_middle"), P.Closed("wooden_cabinet/drawer_top"),
              P.TurnedOn(), P.Lifted("wine_bottle", 0.1), P.AtRest("black_bowl", "cream_cheese"),
              P.Near("plate", "flat_stove", (-0.21, 0.03, 0.01), (0.05, 0.07, 0.02))]
    preds.append(P.And(preds[0], P.Not(preds[1])))
    preds.append(P.Or(preds[2], preds[3], preds[-2]))
    f = jax.jit(jax.vmap(lambda d: jnp.stack([p(info, d) for p in preds])))
    got = np.asarray(f(data))
    d = mujoco.MjData(m)
    ref = np.zeros_like(got)
    for i in range(n):
        d.qpos[:], d.qvel[:] = q[i], v[i]
        mujoco.mj_kinematics(m, d)
        row = [_np_in(d, info, a, r) for a, r in checks] * 2
        qa = lambda p: d.qpos[info.parts[p][1]]  # noqa: E731
        row += [abs(qa("wooden_cabinet/drawer_middle")) >= 0.09, abs(qa("wooden_cabinet/drawer_top")) <= 0.02,
                qa("flat_stove/knob") >= 0.5, d.xpos[info.body_id["wine_bottle"]][2] > 0.1]
        rest = True
        for o in ("black_bowl", "cream_cheese"):
            w = d.qvel[info.dof_adr[o]:info.dof_adr[o] + 6]
            rest &= np.linalg.norm(w[:3]) < 0.05 and np.linalg.norm(w[3:]) < 0.5
        row.append(rest)
        c = d.xpos[info.body_id["flat_stove"]] + [-0.21, 0.03, 0.01]
        row.append(bool(np.all(np.abs(d.xpos[info.body_id["plate"]] + [0, 0, 0.01] - c) <= [0.05, 0.07, 0.02])))
        row.append(row[0] and not row[1])
        row.append(row[2] or row[3] or row[-2])
        ref[i] = row
    np.testing.assert_array_equal(got, ref)
    # the samples exercise both outcomes of the region tests and the joint tests
    assert got[:, 0].any() and not got[:, 0].all()
    for j in range(len(checks) * 2, len(checks) * 2 + 5):
        assert got[:, j].any() and not got[:, j].all(), preds[j].__name__
    np.testing.assert_array_equal(got[:, :len(checks)], got[:, len(checks):2 * len(checks)])  # On == In


def test_predicate_names_are_validated(goal_world):
    m, info, _ = goal_world
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for bad, match in [(P.In("unicorn", "plate/top"), "unknown free object"),
                       (P.On("black_bowl", "plate/bottom"), "unknown region or object"),
                       (P.Open("wooden_cabinet/drawer_fourth"), "unknown part"),
                       (P.AtRest("wooden_cabinet"), "unknown free object"),
                       (P.Near("black_bowl", "sofa", (0, 0, 0), (1, 1, 1)), "unknown object")]:
        with pytest.raises(ValueError, match=match):
            bad(info, d)
    assert bool(P.And()(info, d)) and not bool(P.Or()(info, d))


def _solved_state(m, info, task, moves, joints=()):
    """MuJoCo state of ``task``'s first initial state with objects moved by hand and settled."""
    init = task.init_fn(info)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(init(jax.random.PRNGKey(0), jnp.asarray(_qpos0(m, info))))
    for n, pos in moves.items():
        adr = info.qpos_adr[n]
        d.qpos[adr:adr + 3] = pos
        d.qpos[adr + 3:adr + 7] = (1, 0, 0, 0)
    for part, val in joints:
        d.qpos[info.parts[part][1]] = val
    d.ctrl[info.ee_act[:3]] = (0, 0, 0.15)  # gripper out of the way
    d.qpos[info.ee_qpos_adr[:3]] = (0, 0, 0.15)
    d.ctrl[info.finger_act] = scene.FINGER_OPEN
    mujoco.mj_forward(m, d)
    return d


def test_success_predicates_on_hand_solved_states(scenes):
    """A few goals reached by hand (objects put in place, physics settles them): success becomes true,
    and a wrong placement of the same objects is not a success."""
    mujoco_settle = 120
    cases = []
    m, info = scenes["object"]
    t = T.get_task("object", "pick_butter_place_basket")
    d0 = _solved_state(m, info, t, {})
    bx = d0.xpos[info.body_id["basket"]]
    cases.append((m, info, t, {"butter": bx + [0.0, 0.0, 0.03]}, (), True))
    cases.append((m, info, t, {"butter": bx + [0.0, 0.2, 0.03]}, (), False))
    m, info = scenes["spatial"]
    t = T.get_task("spatial", "bowl_table_center_to_plate")
    pl = _solved_state(m, info, t, {}).xpos[info.body_id["plate"]]
    cases.append((m, info, t, {"black_bowl": pl + [0.01, 0.0, 0.02]}, (), True))
    cases.append((m, info, t, {"black_bowl": pl + [0.0, 0.2, 0.02]}, (), False))
    m, info = scenes["goal"]
    t = T.get_task("goal", "open_middle_drawer")
    cases.append((m, info, t, {}, (("wooden_cabinet/drawer_middle", -0.15),), True))
    cases.append((m, info, t, {}, (("wooden_cabinet/drawer_middle", -0.05),), False))
    t = T.get_task("goal", "turn_on_stove")
    cases.append((m, info, t, {}, (("flat_stove/knob", 1.0),), True))
    m, info = scenes["long"]
    t = T.get_task("long", "bowl_in_bottom_drawer_close")
    dr = _solved_state(m, info, t, {}).xpos[info.parts["wooden_cabinet/drawer_bottom"][0]]
    inside = dr + [-0.03, 0.0, -0.04]
    cases.append((m, info, t, {"black_bowl": inside}, (("wooden_cabinet/drawer_bottom", -0.18),), False))  # open
    for m, info, t, moves, joints, want in cases:
        d = _solved_state(m, info, t, moves, joints)
        for _ in range(mujoco_settle):
            mujoco.mj_step(m, d)
        assert bool(t.success(info, d)) == want, (t.name, moves, joints)


def test_task_probes_are_the_first_moved_free_object(scenes):
    m, info = scenes["long"]
    specs = {t.name: t.spec(info) for t in T.get_suite("long")}
    assert specs["alphabet_soup_tomato_sauce_in_basket"].probe == "alphabet_soup"
    assert specs["bowl_in_bottom_drawer_close"].probe == "black_bowl"
    m, info = scenes["goal"]
    specs = {t.name: t.spec(info) for t in T.get_suite("goal")}
    assert specs["open_middle_drawer"].probe is None and specs["turn_on_stove"].probe is None
    assert specs["wine_on_rack"].probe == "wine_bottle"
    # a probe must be a free object of the scene
    bad = env_lib.TaskSpec("x", "x", specs["wine_on_rack"].init_fn, specs["wine_on_rack"].success_fn, "wooden_cabinet")
    with pytest.raises(ValueError, match="probes must be free objects"):
        env_lib.Env(m, info, [bad], env_lib.EnvConfig(image_size=16, events=False, render_wrist=False))


def test_probe_progress_matches_numpy(goal_world):
    """Env.probe_progress (TCP near the probe's box, probe raised above z0) against a float64 NumPy reading
    of MuJoCo kinematics, with the TCP put near, inside and away from the bowl / the bottle."""
    m, info, kin = goal_world
    tasks = {t.name: t for t in T.get_suite("goal")}
    names = ["bowl_on_plate", "wine_on_rack", "open_middle_drawer"]
    env = env_lib.Env(m, info, [tasks[n].spec(info) for n in names],
                      env_lib.EnvConfig(image_size=16, events=False, render_wrist=False))
    rng = np.random.default_rng(1)
    n = 60
    q, v = _random_states(m, info, rng, n)
    d = mujoco.MjData(m)
    task = rng.integers(0, len(names), n)
    z0 = rng.uniform(0.0, 0.2, n)
    for i in range(n):
        q[i, info.ee_qpos_adr[:3]] = rng.uniform([-0.2, -0.2, 0.05], [0.2, 0.2, 0.3])
        q[i, info.ee_qpos_adr[3]] = rng.uniform(-1.0, 1.0)
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        obj = ("black_bowl", "wine_bottle", "black_bowl")[task[i]]
        if i % 3:  # the object next to the TCP: inside, within and beyond the margin
            adr = info.qpos_adr[obj]
            q[i, adr:adr + 3] = d.site_xpos[info.tcp_site] - rng.uniform([-0.1, -0.1, -0.02], [0.1, 0.1, 0.12])
    data = kin(jnp.asarray(q, jnp.float32), jnp.asarray(v, jnp.float32))
    f = jax.jit(jax.vmap(env.probe_progress))
    near, raised = (np.asarray(x) for x in f(data, jnp.asarray(task, jnp.int32), jnp.asarray(z0, jnp.float32)))
    ref_near, ref_raised = np.zeros(n, bool), np.zeros(n, bool)
    for i in range(n):
        if names[task[i]] == "open_middle_drawer":
            continue  # no probe: both False
        obj = "black_bowl" if task[i] == 0 else "wine_bottle"
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        b = info.body_id[obj]
        hx, hy, hz = info.half_extent[obj]
        centre = np.array([0.0, 0.0, hz - info.bottom[obj]])
        rot = np.asarray(d.xmat[b], np.float64).reshape(3, 3)
        local = rot.T @ (np.asarray(d.site_xpos[info.tcp_site], np.float64) - d.xpos[b]) - centre
        ref_near[i] = np.all(np.abs(local) <= np.array([hx, hy, hz]) + env_lib.REACH_MARGIN)
        ref_raised[i] = d.xpos[b][2] - z0[i] > env_lib.LIFT_HEIGHT
    np.testing.assert_array_equal(near, ref_near)
    np.testing.assert_array_equal(raised, ref_raised)
    assert ref_near.any() and not ref_near[task < 2].all() and ref_raised.any() and not ref_raised[task < 2].all()


def test_failure_phase():
    s = [True, False, False, False, False, False]
    r = [True, False, True, True, False, True]
    lf = [True, False, False, True, True, True]
    hp = [True, True, True, True, True, False]
    got = env_lib.failure_phase(s, r, lf, hp)
    assert [env_lib.PHASES[k] for k in got] == ["success", "not_reached", "not_lifted", "not_placed", "not_placed",
                                                  "no_probe"]
    assert env_lib.failure_phase(np.ones((2, 3), bool), *(np.zeros((2, 3), bool),) * 3).shape == (2, 3)
