"""Scene builder: MJX compatibility of every geom pair, collision masks, ids, resting physics."""
import math

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eventvla_jax.sim import scene
from eventvla_jax.sim.scene import Placement as P

# a non-overlapping layout of the whole object library
FIXTURES = {
    "wooden_cabinet": P(0.35, 0.42), "flat_stove": P(0.36, 0.05), "microwave": P(0.36, -0.42),
    "wine_rack": P(-0.38, 0.48),
}
BIG = {"basket": P(0.08, -0.47), "tray": P(0.08, 0.47), "plate": P(-0.3, -0.45), "cookie_box": P(-0.15, -0.46, yaw=math.pi / 2)}
SLOTS = [(x, y) for x in (-0.3, -0.15, 0.0, 0.12) for y in (-0.28, -0.14, 0.0, 0.14, 0.28)]


def full_layout():
    layout = dict(FIXTURES)
    layout.update(BIG)
    rest = [n for n in scene.OBJECTS if n not in layout]
    assert len(rest) <= len(SLOTS), (len(rest), len(SLOTS))
    for n, (x, y) in zip(rest, SLOTS):
        layout[n] = P(x, y)
    return layout


@pytest.fixture(scope="module")
def full_scene():
    layout = full_layout()
    return scene.build_scene(list(layout), layout)


def _role(m, g):
    return int(m.geom_contype[g]), int(m.geom_conaffinity[g])


def test_every_colliding_pair_has_an_mjx_function(full_scene):
    m, _ = full_scene
    assert scene.collision_pairs_without_function(m) == []
    mjx.put_model(m)  # must not raise (it raises NotImplementedError for e.g. cylinder-box)
    collide = (m.geom_contype | m.geom_conaffinity) > 0
    types = {mujoco.mjtGeom(int(t)).name for t in m.geom_type[collide]}
    assert types <= {"mjGEOM_BOX", "mjGEOM_CAPSULE", "mjGEOM_SPHERE", "mjGEOM_PLANE"}, types


def test_pair_checker_flags_an_unsupported_pair():
    xml = """<mujoco><worldbody><geom type="plane" size="1 1 0.1"/>
      <body pos="0 0 0.1"><freejoint/><geom type="cylinder" size="0.02 0.02"/></body>
      <body pos="0.2 0 0.1"><freejoint/><geom type="ellipsoid" size="0.02 0.03 0.02"/></body>
      <body pos="0.4 0 0.1"><freejoint/><geom type="box" size="0.02 0.02 0.02"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    bad = scene.collision_pairs_without_function(m)
    names = {tuple(sorted(mujoco.mjtGeom(int(m.geom_type[g])).name for g in p)) for p in bad}
    assert ("mjGEOM_BOX", "mjGEOM_ELLIPSOID") in names and ("mjGEOM_BOX", "mjGEOM_CYLINDER") in names


def test_collision_masks(full_scene):
    from mujoco.mjx._src import collision_driver as cd

    m, info = full_scene
    pairs = {tuple(sorted(p[:2])) for p in cd.geom_pairs(m)}
    gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    pad, palm, table = gid("finger_left_pad"), gid("palm"), gid("table")
    handle = gid("wooden_cabinet_drawer_top_g5")
    drawer_bottom = gid("wooden_cabinet_drawer_top_g0")
    knob_lever = gid("flat_stove_knob_g1")
    cube = info.geom_ids["cube"][0]
    carcass = info.geom_ids["wooden_cabinet"][0]
    key = lambda a, b: tuple(sorted((a, b)))  # noqa: E731
    assert key(cube, table) in pairs and key(cube, pad) in pairs and key(cube, drawer_bottom) in pairs
    assert key(pad, handle) in pairs and key(pad, knob_lever) in pairs and key(palm, handle) in pairs
    assert key(pad, table) not in pairs and key(palm, carcass) not in pairs  # gripper ignores scenery
    assert key(cube, handle) not in pairs  # handles touch the gripper only
    assert key(drawer_bottom, carcass) not in pairs  # drawers slide on joint limits
    # every object collides with the table; visual geoms with nothing
    for n, ids in info.geom_ids.items():
        if scene.OBJECTS[n].kind == "free":
            assert any(key(g, table) in pairs for g in ids), n
    visual = [g for g in range(m.ngeom) if _role(m, g) == (0, 0)]
    assert visual and not any(g in p for p in pairs for g in visual)


def test_scene_info_addresses(full_scene):
    m, info = full_scene
    layout = full_layout()
    for n, adr in info.qpos_adr.items():
        assert m.jnt_type[m.body_jntadr[info.body_id[n]]] == mujoco.mjtJoint.mjJNT_FREE
        np.testing.assert_allclose(m.qpos0[adr:adr + 2], (layout[n].x, layout[n].y), atol=1e-9)
        yaw = 2 * math.atan2(m.qpos0[adr + 6], m.qpos0[adr + 3])
        assert abs(math.remainder(yaw - layout[n].yaw, 2 * math.pi)) < 1e-6
    assert set(info.parts) == {
        "wooden_cabinet/drawer_top", "wooden_cabinet/drawer_middle", "wooden_cabinet/drawer_bottom",
        "flat_stove/knob", "microwave/door",
    }
    for name, (body, qadr, dadr, (lo, hi)) in info.parts.items():
        j = m.body_jntadr[body]
        assert m.jnt_qposadr[j] == qadr and m.jnt_dofadr[j] == dadr
        np.testing.assert_allclose(m.jnt_range[j], (lo, hi))
    assert info.knob_qpos_adr == info.parts["flat_stove/knob"][1]
    assert "wooden_cabinet/drawer_top/inside" in info.regions and "black_bowl/inside" in info.regions
    assert len(info.ee_qpos_adr) == 6 and len(info.finger_qpos_adr) == 2 and len(info.ee_act) == 6
    # physics options measured to hold grasps in MJX
    assert m.opt.timestep == 0.005 and m.opt.iterations == 4 and m.opt.ls_iterations == 8
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def test_objects_rest_and_gripper_holds_pose(full_scene):
    """One second of (C) MuJoCo: nothing drifts, articulations stay closed, the gripper hovers."""
    m, info = full_scene
    d = mujoco.MjData(m)
    d.ctrl[info.finger_act] = scene.FINGER_OPEN
    mujoco.mj_forward(m, d)
    q0 = d.qpos.copy()
    tcp0 = d.site_xpos[info.tcp_site].copy()
    for _ in range(200):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    for n, adr in info.qpos_adr.items():
        assert np.linalg.norm(d.qpos[adr:adr + 3] - q0[adr:adr + 3]) < 0.01, n
    for name, (_, qadr, _, _) in info.parts.items():
        assert abs(d.qpos[qadr]) < 0.01, name
    np.testing.assert_allclose(d.site_xpos[info.tcp_site], tcp0, atol=2e-3)


def test_builder_rejects_bad_input():
    with pytest.raises(ValueError, match="unknown objects"):
        scene.build_scene(["cube", "unicorn"])
    with pytest.raises(ValueError, match="unique"):
        scene.build_scene(["cube", "cube"])
    with pytest.raises(ValueError, match="not in the scene"):
        scene.build_scene(["cube"], {"plate": P(0, 0)})
    with pytest.raises(ValueError, match="Placement"):
        scene.build_scene(["cube"], {"cube": (0.0, 0.0)})
    with pytest.raises(ValueError, match="visual-only"):
        scene._geom_xml(scene.GeomSpec("cylinder", (0.02, 0.02)), "object", "bad")
    with pytest.raises(ValueError, match="type"):
        scene._geom_xml(scene.GeomSpec("ellipsoid", (0.02, 0.02, 0.02)), "object", "bad")


def test_articulations_move_by_gripper_contact():
    """(C) MuJoCo, position targets only: pull a drawer by its bar, push the stove knob's lever,
    pull the microwave door by its bar.  Nothing is welded: contacts do the work."""
    layout = {"wooden_cabinet": P(0.1, 0.3), "flat_stove": P(0.1, -0.1), "microwave": P(0.25, -0.35)}
    m, info = scene.build_scene(list(layout), layout)
    d = mujoco.MjData(m)
    home = np.array(scene.HOME_POS)

    def go(hand, yaw, grip, n):
        d.ctrl[info.ee_act[:3]] = hand - home
        d.ctrl[info.ee_act[3]] = yaw
        d.ctrl[info.finger_act] = grip
        for _ in range(n):
            mujoco.mj_step(m, d)

    mujoco.mj_forward(m, d)
    lift = np.array([0, 0, scene.TCP_OFFSET])
    # drawer: fingers close along x around the bar, then pull towards -x
    bar = d.geom_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wooden_cabinet_drawer_top_g5")].copy() + lift
    go(bar + [0, 0, 0.1], math.pi / 2, 0.02, 300)
    go(bar, math.pi / 2, 0.02, 200)
    go(bar, math.pi / 2, -0.005, 100)
    for k in range(30):
        go(bar + [-0.005 * (k + 1), 0, 0], math.pi / 2, -0.005, 10)
    q_drawer = d.qpos[info.parts["wooden_cabinet/drawer_top"][1]]
    assert q_drawer < -0.1, q_drawer
    go(bar + [-0.15, 0, 0.2], 0.0, 0.04, 200)  # straight up, clear of the pulled-out bar
    # knob: push the lever sideways
    knob = d.xpos[info.parts["flat_stove/knob"][0]].copy()
    lever = d.geom_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "flat_stove_knob_g1")].copy()
    start = np.array([knob[0] - 0.02, knob[1] + 0.04, lever[2]]) + lift
    go(start + [0, 0, 0.1], 0.0, -0.005, 200)
    go(start, 0.0, -0.005, 200)
    for k in range(20):
        go(start + [0, -0.005 * (k + 1), 0], 0.0, -0.005, 10)
    q_knob = d.qpos[info.parts["flat_stove/knob"][1]]
    assert q_knob > 0.5, q_knob
    go(start + [0, -0.1, 0.12], 0.0, 0.04, 200)
    # microwave door: grip the vertical bar, pull towards -x
    door_bar = d.geom_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "microwave_door_g1")].copy()
    grip_at = door_bar + lift + [0, 0, 0.03]
    go(grip_at + [0, 0, 0.1], 0.0, 0.03, 300)
    go(grip_at, 0.0, 0.03, 200)
    go(grip_at, 0.0, -0.005, 100)
    for k in range(30):
        go(grip_at + [-0.006 * (k + 1), 0.002 * (k + 1), 0], 0.0, -0.005, 10)
    q_door = d.qpos[info.parts["microwave/door"][1]]
    assert q_door < -0.4, q_door
    assert np.all(np.isfinite(d.qpos))


def _pairs(m):
    from mujoco.mjx._src import collision_driver as cd

    return {tuple(sorted(p[:2])) for p in cd.geom_pairs(m)}


def test_exclusions_hull_and_inner_bodies():
    """Body exclusions reach MJX's pair list; a fixture's hull replaces its walls only for objects
    excluded from its inner body; a drawer's inner body (floor, walls) excludes apart from its panel."""
    layout = {"wooden_cabinet": P(0.3, 0.3), "microwave": P(0.3, -0.3), "cube": P(0.0, 0.0), "butter": P(0.0, 0.2)}
    names = list(layout)
    gid = lambda m, n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    key = lambda a, b: tuple(sorted((a, b)))  # noqa: E731
    m0, _ = scene.build_scene(names, layout)
    ex = (("cube", "wooden_cabinet/inner"), ("cube", "wooden_cabinet/drawer_top/inner"), ("cube", "butter"))
    m1, info1 = scene.build_scene(names, layout, exclude=ex)
    for m in (m0, m1):
        assert scene.collision_pairs_without_function(m) == []
    p0, p1 = _pairs(m0), _pairs(m1)
    cube0, cube1 = gid(m0, "cube_g0"), gid(m1, "cube_g0")
    top, hull, floor, panel = "wooden_cabinet_g0", "wooden_cabinet_hull0", "wooden_cabinet_drawer_top_g0", "wooden_cabinet_drawer_top_g1"
    # default: walls, not the hull
    assert key(cube0, gid(m0, top)) in p0 and key(cube0, gid(m0, hull)) not in p0
    assert key(cube0, gid(m0, floor)) in p0 and key(cube0, gid(m0, panel)) in p0
    assert key(cube0, gid(m0, "microwave_hull0")) not in p0 and key(cube0, gid(m0, "microwave_g0")) in p0
    # excluded from the inner body: the hull instead; the drawer floor goes, its panel stays
    assert key(cube1, gid(m1, top)) not in p1 and key(cube1, gid(m1, hull)) in p1
    assert key(cube1, gid(m1, floor)) not in p1 and key(cube1, gid(m1, panel)) in p1
    assert key(cube1, gid(m1, "butter_g0")) not in p1
    # the butter keeps the detailed cabinet; hulls are collision-only and never drawn
    b1 = gid(m1, "butter_g0")
    assert key(b1, gid(m1, top)) in p1 and key(b1, gid(m1, hull)) not in p1 and key(b1, gid(m1, floor)) in p1
    assert m1.geom_group[gid(m1, hull)] == scene.HIDDEN_GROUP
    assert len(p1) < len(p0)
    # the part and its inner body move together: the drawer region is in the part frame
    d = mujoco.MjData(m1)
    d.qpos[info1.parts["wooden_cabinet/drawer_top"][1]] = -0.1
    mujoco.mj_kinematics(m1, d)
    b_part = info1.parts["wooden_cabinet/drawer_top"][0]
    b_inner = mujoco.mj_name2id(m1, mujoco.mjtObj.mjOBJ_BODY, "wooden_cabinet/drawer_top/inner")
    np.testing.assert_allclose(d.xpos[b_inner], d.xpos[b_part])
    np.testing.assert_allclose(d.xpos[b_part][0], 0.3 - 0.1)
    # (C) MuJoCo honours the same exclusions: the cube dropped onto the cabinet rests on the hull
    d = mujoco.MjData(m1)
    d.qpos[info1.qpos_adr["cube"]:info1.qpos_adr["cube"] + 3] = (0.3, 0.3, 0.359)  # 1 mm into the top
    mujoco.mj_forward(m1, d)
    touched = {mujoco.mj_id2name(m1, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for c in d.contact[:d.ncon] for g in (c.geom1, c.geom2)}
    assert hull in touched and top not in touched, touched


def test_exclude_validation():
    names = ["wooden_cabinet", "cube"]
    with pytest.raises(ValueError, match="unknown bodies"):
        scene.build_scene(names, exclude=(("cube", "wooden_cabinet/drawer_fourth"),))
    with pytest.raises(ValueError, match="name pairs"):
        scene.build_scene(names, exclude=(("cube",),))
    with pytest.raises(ValueError, match="never collides with itself"):
        scene.build_scene(names, exclude=(("cube", "cube"),))
    assert "wooden_cabinet/drawer_top/inner" in scene.body_names(names)
    assert scene.body_names(["cube"]) == ["cube"]
