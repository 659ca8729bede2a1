"""Opt-in coarse collision model of the suite scenes (``build_suite_scene(suite, coarse=True)``):
MJX compatibility, fewer contact slots, the same drawn geoms / masses / joints, the default path
unchanged, the task-geometry justification of its exclusions, and resting physics (C MuJoCo)."""
import dataclasses
import collections
import hashlib

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver as cd

from eventvla_jax.sim import scene
from eventvla_jax.sim import tasks as T

# sha256 of the default (coarse=False) MJCF of each suite, pinned when the coarse option was added:
# the default path must stay byte-identical.  Update on purpose only (a deliberate scene/task change).
DEFAULT_SHA = {"spatial": "a78dee0084fe7e11", "object": "1bf12ce9e3c7dfff", "goal": "79b537ec503b7aca",
               "long": "918a2fd9013f7955"}


@pytest.fixture(scope="module")
def models():
    """suite -> (default (m, info), coarse (m, info))."""
    return {s: (T.build_suite_scene(s), T.build_suite_scene(s, coarse=True)) for s in T.SUITE_NAMES}


def _bname(m, b):
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or "world"


def _body_pairs(m) -> collections.Counter:
    return collections.Counter(frozenset((_bname(m, m.geom_bodyid[a]), _bname(m, m.geom_bodyid[b])))
                               for a, b, _ in cd.geom_pairs(m))


def _owner(body: str) -> str:
    """Collision owner of a body: a free container's hull belongs to the container."""
    if body.endswith("/hull") and body[:-5] in scene.OBJECTS and scene.OBJECTS[body[:-5]].kind == "free":
        return body[:-5]
    return body


def _contact_slots(m) -> tuple:
    d = mjx.make_data(m)
    impl = getattr(d, "_impl", d)
    return int(impl.contact.dist.shape[0]), int(impl.efc_J.shape[0])


def test_default_path_is_byte_identical(models):
    for s in T.SUITE_NAMES:
        xml = T.suite_scene_xml(s)
        assert hashlib.sha256(xml.encode()).hexdigest()[:16] == DEFAULT_SHA[s], s
        assert xml == scene.scene_xml(list(T.SUITE_OBJECTS[s]), T.suite_layout(s), exclude=T.suite_exclusions(s))
        assert T.suite_scene_xml(s, coarse=False) == xml
        m0 = models[s][0][0]
        assert not any(_bname(m0, b).endswith("/hull") and _owner(_bname(m0, b)) != _bname(m0, b)
                       for b in range(m0.nbody)), s


def test_coarse_models_collide_in_mjx_with_fewer_slots(models):
    for s, ((m0, _), (m1, _)) in models.items():
        assert scene.collision_pairs_without_function(m1) == [], s
        n0, n1 = len(list(cd.geom_pairs(m0))), len(list(cd.geom_pairs(m1)))
        (c0, r0), (c1, r1) = _contact_slots(m0), _contact_slots(m1)
        assert n1 < n0 and c1 < c0 and r1 < r0, (s, n0, n1, c0, c1, r0, r1)
    # the spatial suite (the measured bottleneck) loses most of its contact slots
    (c0, _), (c1, _) = _contact_slots(models["spatial"][0][0]), _contact_slots(models["spatial"][1][0])
    assert c1 < 0.4 * c0, (c0, c1)


def _drawn(m):
    out = []
    for g in range(m.ngeom):
        if m.geom_group[g] == scene.HIDDEN_GROUP or m.geom_rgba[g, 3] <= 0:
            continue
        out.append((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g), _bname(m, m.geom_bodyid[g]), int(m.geom_type[g]),
                    tuple(np.round(m.geom_size[g], 9)), tuple(np.round(m.geom_rgba[g], 6)),
                    tuple(np.round(m.geom_pos[g], 9)), tuple(np.round(m.geom_quat[g], 9)), int(m.geom_matid[g])))
    return out


def test_coarse_model_draws_and_moves_the_same(models):
    """Same drawn geoms, joints, masses and inertias; the extra geoms are hidden, massless hulls."""
    for s, ((m0, i0), (m1, i1)) in models.items():
        assert _drawn(m0) == _drawn(m1), s
        assert (m0.nq, m0.nv, m0.nu, m0.njnt) == (m1.nq, m1.nv, m1.nu, m1.njnt), s
        np.testing.assert_array_equal(m0.qpos0, m1.qpos0)
        for n in i0.objects:
            b0, b1 = i0.body_id[n], i1.body_id[n]
            np.testing.assert_allclose(m1.body_subtreemass[b1], m0.body_subtreemass[b0], rtol=1e-12, err_msg=n)
            np.testing.assert_allclose(m1.body_inertia[b1], m0.body_inertia[b0], rtol=1e-9, err_msg=n)
            np.testing.assert_allclose(m1.body_ipos[b1], m0.body_ipos[b0], atol=1e-12, err_msg=n)
        assert i0.qpos_adr == i1.qpos_adr and i0.parts.keys() == i1.parts.keys()
        gname = lambda m, g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
        old = {gname(m0, g) for g in range(m0.ngeom)}
        new = [g for g in range(m1.ngeom) if gname(m1, g) not in old]
        assert len(new) == m1.ngeom - m0.ngeom > 0, s
        for g in new:
            assert m1.geom_group[g] == scene.HIDDEN_GROUP and m1.body_mass[m1.geom_bodyid[g]] == 0.0
            assert (m1.geom_contype[g], m1.geom_conaffinity[g]) == (scene.O, scene.S | scene.O | scene.A)
    mjx.put_model(models["long"][1][0])  # the largest coarse scene passes MJX's own checks


def test_container_hulls_follow_the_tasks(models):
    """Object-level pairs of the coarse model are a subset of the default's and keep every container's
    pairs with the table, the floor and the other free objects; each body meets either a container's
    walls or its hull; the walls only for the gripper and the objects a task puts inside."""
    gripper = set(scene.GRIPPER_BODIES)
    # a fixture's hull stands in for its walls (rule 2): map it to '<fixture>/inner'
    as_walls = lambda b: b[:-5] + "/inner" if b.endswith("/hull") and _owner(b) == b else _owner(b)  # noqa: E731
    for s, ((m0, _), (m1, _)) in models.items():
        p0, p1 = _body_pairs(m0), _body_pairs(m1)
        obj1 = {frozenset(as_walls(b) for b in p) for p in p1}
        assert obj1 <= {frozenset(as_walls(b) for b in p) for p in p0}, s
        free = {n for n in T.SUITE_OBJECTS[s] if scene.OBJECTS[n].kind == "free"}
        for p in p0:
            if len(p) == 2 and p <= free | {"world"} and any(scene.OBJECTS[b].shell for b in p if b in free):
                assert p in obj1, (s, set(p))
        entries = {(c, o) for t in T.SUITES[s] for o, c in T.task_entries(t)}
        for c in (n for n in T.SUITE_OBJECTS[s] if scene.OBJECTS[n].shell):
            for y in {b for p in p1 for b in p if c in {_owner(x) for x in p}} - {c, f"{c}/hull"}:
                walls, hull = frozenset((c, y)) in p1, frozenset((f"{c}/hull", y)) in p1
                assert walls != hull, (s, c, y)
                if y in gripper:
                    assert walls, (s, c, y)
                else:
                    assert walls == ((c, _owner(y)) in entries), (s, c, y)
    p_goal = _body_pairs(models["goal"][1][0])
    assert frozenset(("cream_cheese/hull", "black_bowl")) not in p_goal  # not a container
    assert frozenset(("cream_cheese", "black_bowl")) in p_goal and frozenset(("cream_cheese", "black_bowl/hull")) not in p_goal
    p_long = _body_pairs(models["long"][1][0])
    assert frozenset(("mug_yellow_white/hull", "tray")) in p_long and frozenset(("mug_white/hull", "tray/hull")) in p_long
    assert frozenset(("mug_yellow_white/hull", "microwave/inner")) in p_long
    p_sp = _body_pairs(models["spatial"][1][0])
    assert p_sp[frozenset(("black_bowl/hull", "ramekin/hull"))] == 1 and frozenset(("black_bowl", "ramekin")) not in p_sp
    # parts no task uses are out of the gripper's reach (spatial never opens the middle drawer)
    assert frozenset(("hand", "wooden_cabinet/drawer_middle")) not in p_sp
    assert frozenset(("hand", "wooden_cabinet/drawer_top")) in p_sp


def _part_boxes(m, d, fixture, part):
    """World AABBs (lo(3), hi(3)) of the colliding geoms of a part and its inner body."""
    out = []
    for g in range(m.ngeom):
        b = _bname(m, m.geom_bodyid[g])
        if b in (f"{fixture}/{part}", f"{fixture}/{part}/inner") and m.geom_contype[g] == scene.A:
            c = d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ m.geom_aabb[g, :3]
            h = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_aabb[g, 3:]
            out.append((c - h, c + h))
    return out


def test_objects_that_skip_a_part_start_clear_of_it(models):
    """Rule 2's justification: an object that meets neither a part nor its inside in the coarse model
    starts (jitter and any yaw included) at least 2 cm away from that part's swept volume (closed
    to its open limit) in every task that opens it, or entirely below it."""
    checked = 0
    for s, (_, (m1, info)) in models.items():
        pairs = {frozenset(_owner(b) for b in p) for p in _body_pairs(m1)}
        d = mujoco.MjData(m1)
        for t in T.SUITES[s]:
            opened = {k: v for k, v in t.joints}
            for st in t.plan:
                if st[0] in ("open", "close"):
                    lo, hi = info.parts[st[1]][3]
                    opened.setdefault(st[1], lo if abs(lo) > abs(hi) else hi)
            for pname, q in opened.items():
                fixture, part = pname.split("/")
                boxes = []
                for a in np.linspace(0.0, 1.0, 9):
                    d.qpos[:] = m1.qpos0
                    d.qpos[info.parts[pname][1]] = a * q
                    mujoco.mj_kinematics(m1, d)
                    boxes += _part_boxes(m1, d, fixture, part)
                for p in t.poses:
                    if any(frozenset((p.name, b)) in pairs for b in (pname, f"{pname}/inner")):
                        continue
                    hx, hy, hz = info.half_extent[p.name]
                    r = float(np.hypot(hx, hy)) + p.jitter
                    olo = np.array([p.x - r, p.y - r, p.z])
                    ohi = np.array([p.x + r, p.y + r, p.z + 2 * hz])
                    for lo, hi in boxes:
                        gap_xy = max(np.max(lo[:2] - ohi[:2]), np.max(olo[:2] - hi[:2]))
                        assert gap_xy >= 0.02 or ohi[2] < lo[2], (s, t.name, p.name, pname, gap_xy)
                    checked += 1
    assert checked >= 5, checked


def _settle(m, info, task, key, lift, seconds=1.0):
    """(initial, settled) positions (n, 3) of ``task``'s posed objects over ``seconds`` of C MuJoCo
    from its initial state with ``lift[name]`` m added to those objects' heights."""
    d = mujoco.MjData(m)
    q = np.asarray(task.init_fn(info)(key, jax.numpy.asarray(m.qpos0, jax.numpy.float32)), np.float64)
    for name, dz in lift.items():
        q[info.qpos_adr[name] + 2] += dz
    d.qpos[:] = q
    d.ctrl[info.ee_act] = q[info.ee_qpos_adr]
    d.ctrl[info.finger_act] = q[info.finger_qpos_adr]
    pos = lambda: np.array([d.qpos[info.qpos_adr[p.name]:info.qpos_adr[p.name] + 3] for p in task.poses])  # noqa: E731
    x_init = pos()
    for _ in range(int(round(seconds / m.opt.timestep))):
        mujoco.mj_step(m, d)
    return x_init, pos()


@pytest.mark.parametrize("suite, task, onto, lift", [
    # a bowl dropped 4 cm onto a ramekin (bowl and ramekin hulls)
    ("spatial", "bowl_on_ramekin_to_plate", {}, {"black_bowl": 0.04}),
    # cream cheese dropped into the bowl (the bowl's walls), the bowl on the table (its hull)
    ("goal", "cream_cheese_in_bowl", {"cream_cheese": ("black_bowl", 0.01)}, {"cream_cheese": 0.05}),
    # a mug into the tray (the tray's walls), the other onto the plate (mug hull), the tray dropped on the table
    ("long", "white_mug_plate_yellow_mug_tray", {"mug_yellow_white": ("tray", 0.01), "mug_white": ("plate", 0.01)},
     {"mug_yellow_white": 0.05, "mug_white": 0.03, "tray": 0.02}),
])
def test_objects_come_to_rest_at_the_same_place(models, suite, task, onto, lift):
    """Coarse vs detailed model, same initial state: every posed object rests within 2 mm."""
    (m0, i0), (m1, i1) = models[suite]
    t = T.get_task(suite, task)
    at = {p.name: p for p in t.poses}
    poses = tuple(T.Pose(p.name, at[onto[p.name][0]].x, at[onto[p.name][0]].y, z=onto[p.name][1], jitter=0.0,
                         yaw_jitter=0.0) if p.name in onto else p for p in t.poses)
    t = T.Task(t.suite, t.name, t.instruction, poses, t.goals, t.movers, t.plan, t.joints)
    key = jax.random.PRNGKey(3)
    a0, x0 = _settle(m0, i0, t, key, lift)
    a1, x1 = _settle(m1, i1, t, key, lift)
    np.testing.assert_array_equal(a0, a1)
    np.testing.assert_allclose(x1, x0, atol=2e-3)
    names = [p.name for p in t.poses]
    for name, dz in lift.items():  # the lifted objects really fell
        k = names.index(name)
        assert x0[k, 2] < a0[k, 2] - 0.5 * dz, (name, a0[k], x0[k])
    for name, (target, _) in onto.items():  # and landed on / in their target
        k, j = names.index(name), names.index(target)
        assert np.hypot(*(x0[k, :2] - x0[j, :2])) < 0.03 and x0[k, 2] > x0[j, 2], (name, x0[k], target, x0[j])


def test_make_suite_env_takes_the_option():
    from eventvla_jax.sim.env import EnvConfig

    def hull(env):
        return mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_BODY, "black_bowl/hull") >= 0

    cfg = EnvConfig(image_size=16, render_wrist=False, events=False)
    assert cfg.collisions == "coarse"  # the default model
    env = T.make_suite_env("spatial", cfg)
    assert hull(env) and env.cfg.collisions == "coarse"
    full = T.make_suite_env("spatial", dataclasses.replace(cfg, collisions="full"))
    assert not hull(full) and full.cfg.collisions == "full"
    # the keyword overrides the config, and the env's config records the model it got
    over = T.make_suite_env("spatial", cfg, coarse=False)
    assert not hull(over) and over.cfg.collisions == "full"
    assert over.mj_model.ngeom == full.mj_model.ngeom and env.mj_model.ngeom > full.mj_model.ngeom
    with pytest.raises(ValueError, match="coarse must be None or a bool"):
        T.make_suite_env("spatial", cfg, coarse=1)
    with pytest.raises(ValueError, match=r"EnvConfig.collisions must be one of \['coarse', 'full'\], got 'fine'"):
        EnvConfig(collisions="fine")


def test_coarse_arguments_are_validated():
    names = ["black_bowl", "plate", "cube"]
    with pytest.raises(ValueError, match="free container"):
        scene.build_scene(names, hulls=("plate",))
    with pytest.raises(ValueError, match="not an object of the scene"):
        scene.build_scene(names, hulls=("ramekin",))
    with pytest.raises(ValueError, match="detail entries"):
        scene.build_scene(names, hulls=("black_bowl",), detail=(("plate", "cube"),))
    with pytest.raises(ValueError, match="sequence of object names"):
        scene.build_scene(names, hulls="black_bowl")
    with pytest.raises(ValueError, match="coarse must be a bool"):
        T.build_suite_scene("spatial", coarse="yes")
    with pytest.raises(ValueError, match="unknown suite"):
        T.build_suite_scene("nope", coarse=True)
    with pytest.raises(ValueError, match="free container"):
        scene.container_hull("wooden_cabinet")
    # hulls: the open box's bounding box (independent numbers of the library), the mug's handle copied
    for name, half in (("black_bowl", (0.06, 0.06, 0.025)), ("ramekin", (0.04, 0.04, 0.02)), ("tray", (0.12, 0.09, 0.012))):
        (h,) = scene.container_hull(name)
        np.testing.assert_allclose(h.size, half, atol=1e-12)
        np.testing.assert_allclose(h.pos, (0.0, 0.0, half[2]), atol=1e-12)
        assert h.hidden and h.mass == 0.0 and h.role == "object_hull"
    box, handle = scene.container_hull("mug_red")
    np.testing.assert_allclose(box.size, (0.035, 0.035, 0.04), atol=1e-12)
    np.testing.assert_allclose(handle.size, (0.006, 0.006, 0.025), atol=1e-12)
    np.testing.assert_allclose(handle.pos, (0.0, -0.047, 0.04), atol=1e-12)
    # a hand-built coarse scene: the bowl's hull stands in for its walls against the cube and the table
    m, _ = scene.build_scene(names, hulls=("black_bowl",), detail=(("black_bowl", "cube"),))
    p = _body_pairs(m)
    assert frozenset(("black_bowl", "cube")) in p and frozenset(("black_bowl/hull", "cube")) not in p
    assert frozenset(("black_bowl/hull", "plate")) in p and frozenset(("black_bowl", "plate")) not in p
    assert frozenset(("black_bowl/hull", "world")) in p and frozenset(("black_bowl", "world")) not in p
    assert frozenset(("black_bowl", "hand")) in p and frozenset(("black_bowl/hull", "hand")) not in p
