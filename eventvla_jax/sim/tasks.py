"""LIBERO-style task suites: 4 suites x 10 tasks on shared MJX scenes.

``SUITES[name]`` is a tuple of 10 :class:`Task` s.  All tasks of a suite share
ONE scene (the union of their objects, see :data:`SUITE_OBJECTS`): fixtures
(cabinet, stove, microwave, wine rack) sit at one place for the whole suite,
free objects a task does not use are parked on the floor behind the camera
(``PARK_X``), so :func:`make_suite_env` gives one :class:`~.env.Env` (one
``jit``) with the task index in the state.  Collision pairs that no task can
bring together (objects never on the table at once, a drawer's inside and the
objects of tasks that never use it) are excluded (:func:`suite_exclusions`).
``make_suite_env(suite, cfg, coarse=True)`` (opt-in, default off) builds a
coarser collision model with far fewer MJX contact slots (:func:`coarse_collisions`).

A task is declarative: ``poses`` (where its free objects start, jittered from
a key), ``joints`` (initial articulation values, e.g. an open drawer), the goal
(an ``And`` of :mod:`.predicates`), the objects that must be at rest for
success, and an expert ``plan`` (steps interpreted by :mod:`.expert`):

* ``("pick", obj)`` - grasp ``obj`` and lift it;
* ``("place", obj, target[, (dx, dy)])`` - carry the held ``obj`` over
  ``target`` and release; target is a region name (``"plate/top"``, then an
  optional offset in the region body's frame, m: two items side by side in the
  basket) or ``("near", anchor, (dx, dy))`` (a point beside a free object);
* ``("insert", obj, region)`` - like place but entering the region
  horizontally from -x (the microwave);
* ``("open", part)`` / ``("close", part)`` - pull / push a drawer by its bar,
  or swing the microwave door shut;
* ``("turn_on", "flat_stove/knob")`` - push the knob's lever;
* ``("push", obj, (dx, dy))`` - push ``obj`` along the table by that offset.

Directions in instructions are the robot's (it stands at -x looking +x):
"right" is -y, "front" is towards the robot (-x).
Horizons (:data:`SUITE_HORIZON`) are OpenVLA/OFT's control steps; the env's
horizon adds :data:`WAIT_STEPS` no-op steps at the start (LIBERO lets objects
settle for 10 steps).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Optional, Sequence, Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from . import predicates as P
from . import scene as scene_lib
from .env import Env, EnvConfig, TaskSpec
from .scene import Placement

SUITE_NAMES = ("spatial", "object", "goal", "long")
SUITE_HORIZON = {"spatial": 220, "object": 280, "goal": 300, "long": 520}
WAIT_STEPS = 10
DROP = 0.003  # m: free objects start this far above their support
PARK_X = 0.9  # m: parked objects stand on the floor at x >= PARK_X (outside the table and the views)
HALF_PI = math.pi / 2


@dataclasses.dataclass(frozen=True)
class Pose:
    """Initial pose of a free object: base at (x, y) on its support, ``z`` = support height (m above
    the table top), yaw (rad); uniform jitter ``±jitter`` m in x and y and ``±yaw_jitter`` rad."""

    name: str
    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0
    jitter: float = 0.01
    yaw_jitter: float = 0.1


@dataclasses.dataclass(frozen=True)
class Task:
    """One task (see the module doc).  ``goals``: predicates ANDed for success (with AtRest(movers))."""

    suite: str
    name: str
    instruction: str
    poses: tuple
    goals: tuple
    movers: tuple
    plan: tuple
    joints: tuple = ()  # ((part, value), ...)

    def success(self, info, data) -> jax.Array:
        """() bool: every goal holds and the moved objects are at rest."""
        return P.And(*self.goals, P.AtRest(*self.movers))(info, data)

    def init_fn(self, info: scene_lib.SceneInfo, draw: Optional[Sequence[str]] = None):
        """``(key, qpos0 (nq,)) -> qpos (nq,)`` float32: this task's objects jittered, the rest parked.

        draw: the free objects the key's jitter is drawn for, in order (default: the scene's own);
        a scene of a subset of a suite's objects passes the suite's list, so one key gives the same
        start in both."""
        placed = {p.name: p for p in self.poses}
        unknown = [n for n in placed if n not in info.qpos_adr]
        if unknown:
            raise ValueError(f"task {self.name!r}: poses for objects not free in the scene: {unknown}")
        free = [n for n in info.objects if n in info.qpos_adr]
        base = np.zeros((len(free), 4), np.float32)  # x, y, z, yaw
        jit = np.zeros((len(free), 3), np.float32)
        for i, n in enumerate(free):
            if n in placed:
                p = placed[n]
                base[i] = (p.x, p.y, scene_lib.TABLE_TOP_Z + p.z + info.bottom[n] + DROP, p.yaw)
                jit[i] = (p.jitter, p.jitter, p.yaw_jitter)
            else:
                base[i] = park_position(info, n) + (0.0,)
        adrs = np.array([info.qpos_adr[n] for n in free], np.int32)
        joints = [(info.parts[k][1], float(v)) for k, v in self.joints]
        for k, _ in self.joints:
            if k not in info.parts:
                raise ValueError(f"task {self.name!r}: unknown part {k!r}; valid: {sorted(info.parts)}")
        base_j, jit_j = jnp.asarray(base), jnp.asarray(jit)
        draw = free if draw is None else list(draw)
        missing = [n for n in free if n not in draw]
        if missing:
            raise ValueError(f"task {self.name!r}: draw list lacks the scene's free objects {missing}")
        pick = np.array([draw.index(n) for n in free], np.int32)  # identity for the scene's own list

        def init(key, qpos0):
            u = jax.random.uniform(key, (len(draw), 3), minval=-1.0, maxval=1.0)[pick]
            xy = base_j[:, :2] + u[:, :2] * jit_j[:, :2]
            yaw = base_j[:, 3] + u[:, 2] * jit_j[:, 2]
            quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)
            q7 = jnp.concatenate([xy, base_j[:, 2:3], quat], -1)
            idx = adrs[:, None] + np.arange(7)[None]
            q = qpos0.at[idx].set(q7)
            for adr, v in joints:
                q = q.at[adr].set(v)
            return q

        return init

    def spec(self, info: scene_lib.SceneInfo, draw: Optional[Sequence[str]] = None) -> TaskSpec:
        return TaskSpec(self.name, self.instruction, self.init_fn(info, draw), self.success)


def park_position(info, name: str) -> tuple:
    """(x, y, z) of a parked (unused) free object: on the floor behind the agentview camera."""
    free = [n for n in info.objects if n in info.qpos_adr]
    i = free.index(name)
    return (PARK_X + 0.3 * (i // 6), -0.75 + 0.3 * (i % 6), scene_lib.FLOOR_Z + info.bottom[name] + DROP)


def support_height(name: str) -> float:
    """Height (m) of the top of ``name``'s colliding geoms above its base (what stacks rest on)."""
    spec = scene_lib.OBJECTS[name]
    top = 0.0
    for g in spec.geoms:
        if g.role == "visual" or g.type == "cylinder":
            continue
        if g.type == "box":
            top = max(top, g.pos[2] + g.size[2])
        elif g.type == "capsule":
            top = max(top, g.pos[2] + g.size[1] + g.size[0])
        elif g.type == "sphere":
            top = max(top, g.pos[2] + g.size[0])
    return top - spec.bottom


def drawer_floor(drawer: str) -> float:
    """Height (m above the cabinet base) of the inner floor of ``wooden_cabinet``'s ``drawer``."""
    part = next(p for p in scene_lib.OBJECTS["wooden_cabinet"].parts if p.name == drawer)
    g0 = part.geoms[0]
    return part.pos[2] + g0.pos[2] + g0.size[2]


def _region_local(obj: str, part: Optional[str], region: str):
    spec = scene_lib.OBJECTS[obj]
    if part is None:
        return next((c, h) for n, c, h in spec.regions if n == region)
    return next((c, h) for pn, n, c, h in spec.part_regions if pn == part and n == region)


# ----------------------------------------------------------------------------- suite layouts
FIX = {
    "spatial": {"wooden_cabinet": Placement(0.32, 0.36), "flat_stove": Placement(0.3, -0.32)},
    "object": {},
    "goal": {"wooden_cabinet": Placement(0.3, 0.36), "flat_stove": Placement(0.3, -0.3),
             "wine_rack": Placement(-0.12, 0.42)},
    "long": {"wooden_cabinet": Placement(0.3, 0.38), "flat_stove": Placement(0.3, -0.05),
             "microwave": Placement(0.3, -0.42)},
}
GROCERIES = ("alphabet_soup", "cream_cheese", "tomato_sauce", "ketchup", "orange_juice", "milk", "butter",
             "bbq_sauce", "salad_dressing", "chocolate_pudding")
SUITE_OBJECTS = {
    "spatial": ("wooden_cabinet", "flat_stove", "black_bowl", "plate", "ramekin", "cookie_box"),
    "object": ("basket",) + GROCERIES,
    "goal": ("wooden_cabinet", "flat_stove", "wine_rack", "plate", "black_bowl", "cream_cheese", "wine_bottle"),
    "long": ("wooden_cabinet", "flat_stove", "microwave", "basket", "alphabet_soup", "tomato_sauce", "cream_cheese",
             "butter", "chocolate_pudding", "moka_pot", "black_bowl", "plate", "tray", "mug_white",
             "mug_yellow_white"),
}


def _fixed_xy(suite: str, name: str, local=(0.0, 0.0)) -> tuple:
    p = FIX[suite][name]
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    return (p.x + c * local[0] - s * local[1], p.y + s * local[0] + c * local[1])


REST = lambda *n: tuple(n)  # noqa: E731


def _spatial() -> tuple:
    s = "spatial"
    stove_top = support_height("flat_stove")
    cab_top = support_height("wooden_cabinet")
    burner = _region_local("flat_stove", None, "burner")[0]
    bx, by = _fixed_xy(s, "flat_stove", burner[:2])
    cx, cy = _fixed_xy(s, "wooden_cabinet")
    drawer_q = -0.175
    dz = drawer_floor("drawer_top")
    rk, ck = support_height("ramekin"), support_height("cookie_box")
    B, PL, R, C = "black_bowl", "plate", "ramekin", "cookie_box"
    st = dict(jitter=0.005, yaw_jitter=0.05)  # objects on supports jitter less
    layouts = [
        ("between_plate_ramekin", "between the plate and the ramekin",
         [Pose(PL, -0.05, -0.2), Pose(B, -0.05, 0.0), Pose(R, -0.05, 0.16), Pose(C, -0.22, 0.22, yaw=HALF_PI)], ()),
        ("next_to_cookie_box", "next to the cookie box",
         [Pose(C, 0.05, 0.24), Pose(B, 0.05, 0.07), Pose(PL, -0.15, -0.2), Pose(R, -0.22, 0.12)], ()),
        ("on_stove", "on the stove",
         [Pose(B, bx, by, z=stove_top, **st), Pose(PL, -0.05, 0.0), Pose(R, -0.2, -0.2), Pose(C, -0.15, 0.22)], ()),
        ("in_top_drawer", "in the top drawer of the wooden cabinet",
         [Pose(B, cx + drawer_q - 0.03, cy, z=dz, **st), Pose(PL, -0.05, -0.12), Pose(R, -0.22, 0.1),
          Pose(C, 0.0, -0.34)], (("wooden_cabinet/drawer_top", drawer_q),)),
        ("on_ramekin", "on the ramekin",
         [Pose(R, 0.0, 0.15), Pose(B, 0.0, 0.15, z=rk, **st), Pose(PL, -0.1, -0.15), Pose(C, -0.25, 0.0, yaw=HALF_PI)], ()),
        ("next_to_ramekin", "next to the ramekin",
         [Pose(R, 0.05, -0.08), Pose(B, 0.05, 0.08), Pose(PL, -0.2, -0.15), Pose(C, -0.22, 0.24)], ()),
        ("table_center", "from table center",
         [Pose(B, 0.0, 0.0), Pose(PL, -0.15, -0.22), Pose(R, 0.1, -0.16), Pose(C, -0.18, 0.22)], ()),
        ("on_cookie_box", "on the cookie box",
         [Pose(C, 0.0, 0.16), Pose(B, 0.0, 0.16, z=ck, **st), Pose(PL, -0.12, -0.18), Pose(R, -0.25, 0.06)], ()),
        ("on_wooden_cabinet", "on the wooden cabinet",
         [Pose(B, cx - 0.02, cy, z=cab_top, **st), Pose(PL, -0.08, -0.1), Pose(R, -0.22, 0.15), Pose(C, 0.0, -0.34)], ()),
        ("next_to_plate", "next to the plate",
         [Pose(PL, -0.05, -0.12), Pose(B, -0.05, 0.1), Pose(R, 0.1, 0.22), Pose(C, -0.25, -0.1, yaw=HALF_PI)], ()),
    ]
    out = []
    for name, where, poses, joints in layouts:
        instr = (f"pick up the black bowl {where} and place it on the plate" if where != "from table center"
                 else "pick up the black bowl from table center and place it on the plate")
        out.append(Task(s, f"bowl_{name}_to_plate", instr, tuple(poses), (P.On(B, "plate/top"),), REST(B),
                        (("pick", B), ("place", B, "plate/top")), tuple(joints)))
    return tuple(out)


def _object() -> tuple:
    s = "object"
    slots = [(x, y) for y in (-0.05, 0.08, 0.21, 0.34) for x in (-0.2, -0.05, 0.1)]
    out = []
    for i, item in enumerate(GROCERIES):
        poses = [Pose("basket", 0.0, -0.32, jitter=0.015, yaw_jitter=0.0)]
        for j, other in enumerate(GROCERIES):
            x, y = slots[(j + 3 * i) % len(slots)]
            poses.append(Pose(other, x, y))
        words = item.replace("_", " ")
        out.append(Task(s, f"pick_{item}_place_basket", f"pick up the {words} and place it in the basket",
                        tuple(poses), (P.In(item, "basket/inside"),), REST(item),
                        (("pick", item), ("place", item, "basket/inside"))))
    return tuple(out)


def _goal() -> tuple:
    s = "goal"
    B, W, CC, PL = "black_bowl", "wine_bottle", "cream_cheese", "plate"
    poses = (Pose(PL, 0.09, -0.02, yaw_jitter=0.05), Pose(B, -0.1, 0.14), Pose(CC, -0.18, -0.22), Pose(W, -0.05, -0.1))
    sx, sy = _fixed_xy(s, "flat_stove")
    front = (sx - 0.21 - sx, 0.03)  # plate centre 21 cm in front of the stove centre, level with the burner
    push = (sx - 0.21 - 0.09, sy + 0.03 + 0.02)  # from the plate's start to there
    drawer = "wooden_cabinet/drawer_top"
    specs = [
        ("open_middle_drawer", "open the middle drawer of the cabinet",
         (P.Open("wooden_cabinet/drawer_middle"),), (), (("open", "wooden_cabinet/drawer_middle"),)),
        ("bowl_on_stove", "put the bowl on the stove", (P.On(B, "flat_stove/burner"),), (B,),
         (("pick", B), ("place", B, "flat_stove/burner"))),
        ("wine_on_cabinet", "put the wine bottle on top of the cabinet", (P.On(W, "wooden_cabinet/top"),), (W,),
         (("pick", W), ("place", W, "wooden_cabinet/top"))),
        ("open_top_drawer_bowl_inside", "open the top drawer and put the bowl inside",
         (P.Open(drawer), P.In(B, f"{drawer}/inside")), (B,),
         (("open", drawer), ("pick", B), ("place", B, f"{drawer}/inside"))),
        ("bowl_on_cabinet", "put the bowl on top of the cabinet", (P.On(B, "wooden_cabinet/top"),), (B,),
         (("pick", B), ("place", B, "wooden_cabinet/top"))),
        ("push_plate_front_of_stove", "push the plate to the front of the stove",
         (P.Near(PL, "flat_stove", (front[0], front[1], 0.01), (0.05, 0.07, 0.02)),), (PL,),
         (("push", PL, push),)),
        ("cream_cheese_in_bowl", "put the cream cheese in the bowl", (P.In(CC, f"{B}/inside", margin=0.01),), (CC,),
         (("pick", CC), ("place", CC, f"{B}/inside"))),
        ("turn_on_stove", "turn on the stove", (P.TurnedOn(),), (), (("turn_on", "flat_stove/knob"),)),
        ("bowl_on_plate", "put the bowl on the plate", (P.On(B, "plate/top"),), (B,),
         (("pick", B), ("place", B, "plate/top"))),
        ("wine_on_rack", "put the wine bottle on the rack", (P.In(W, "wine_rack/slot"),), (W,),
         (("pick", W), ("place", W, "wine_rack/slot"))),
    ]
    return tuple(Task(s, n, ins, poses, g, REST(*m) if m else (), plan) for n, ins, g, m, plan in specs)


RIGHT_OF_PLATE = (0.0, -0.15)


def _long() -> tuple:
    s = "long"
    AS, TS, CC, BU, CP = "alphabet_soup", "tomato_sauce", "cream_cheese", "butter", "chocolate_pudding"
    MK, B, PL, TR, MW, MY, BK = "moka_pot", "black_bowl", "plate", "tray", "mug_white", "mug_yellow_white", "basket"
    top, bottom, door = "wooden_cabinet/drawer_top", "wooden_cabinet/drawer_bottom", "microwave/door"

    def both_in_basket(a, b, poses):
        wa, wb = a.replace("_", " "), b.replace("_", " ")
        wb = "cream cheese box" if b == CC else wb
        return (f"{a}_{b}_in_basket", f"put both the {wa} and the {wb} in the basket", poses,
                (P.In(a, "basket/inside"), P.In(b, "basket/inside")), (a, b),
                (("pick", a), ("place", a, "basket/inside", (0.055, 0.0)), ("pick", b),
                 ("place", b, "basket/inside", (-0.055, 0.0))), ())

    specs = [
        both_in_basket(AS, TS, (Pose(BK, -0.02, 0.3, jitter=0.01, yaw_jitter=0.0), Pose(AS, -0.15, -0.05),
                                Pose(TS, 0.0, -0.12), Pose(CC, -0.2, 0.12))),
        both_in_basket(CC, BU, (Pose(BK, -0.05, -0.28, jitter=0.01, yaw_jitter=0.0), Pose(CC, -0.15, 0.1),
                                Pose(BU, 0.0, 0.2), Pose(AS, -0.22, 0.3))),
        ("stove_on_moka_on_it", "turn on the stove and put the moka pot on it",
         (Pose(MK, -0.05, 0.15), Pose(B, -0.2, -0.15)), (P.TurnedOn(), P.On(MK, "flat_stove/burner")), (MK,),
         (("turn_on", "flat_stove/knob"), ("pick", MK), ("place", MK, "flat_stove/burner")), ()),
        ("bowl_in_bottom_drawer_close", "put the black bowl in the bottom drawer of the cabinet and close it",
         (Pose(B, -0.1, 0.15), Pose(PL, -0.15, -0.15)), (P.In(B, f"{bottom}/inside"), P.Closed(bottom)), (B,),
         (("pick", B), ("place", B, f"{bottom}/inside"), ("close", bottom)), ((bottom, -0.18),)),
        ("white_mug_plate_yellow_mug_tray",
         "put the white mug on the plate and put the yellow and white mug on the tray",
         (Pose(PL, -0.15, -0.12), Pose(TR, 0.0, 0.28, yaw_jitter=0.0), Pose(MW, -0.05, 0.05), Pose(MY, -0.2, 0.15)),
         (P.On(MW, "plate/top"), P.In(MY, "tray/inside")), (MW, MY),
         (("pick", MW), ("place", MW, "plate/top"), ("pick", MY), ("place", MY, "tray/inside")), ()),
        ("open_top_drawer_butter_inside", "open the top drawer of the cabinet and put the butter inside it",
         (Pose(BU, -0.1, 0.12), Pose(CP, -0.15, -0.15)), (P.Open(top), P.In(BU, f"{top}/inside")), (BU,),
         (("open", top), ("pick", BU), ("place", BU, f"{top}/inside")), ()),
        ("white_mug_plate_pudding_right",
         "put the white mug on the plate and put the chocolate pudding to the right of the plate",
         (Pose(PL, -0.05, 0.12, yaw_jitter=0.0), Pose(MW, -0.17, 0.32), Pose(CP, 0.02, 0.33)),
         (P.On(MW, "plate/top"), P.Near(CP, PL, RIGHT_OF_PLATE + (0.01,), (0.06, 0.05, 0.02))), (MW, CP),
         (("pick", MW), ("place", MW, "plate/top"), ("pick", CP), ("place", CP, ("near", PL, RIGHT_OF_PLATE))), ()),
        both_in_basket(AS, CC, (Pose(BK, -0.02, 0.3, jitter=0.01, yaw_jitter=0.0), Pose(AS, 0.0, -0.15),
                                Pose(CC, -0.17, 0.0), Pose(TS, -0.2, -0.2))),
        ("moka_on_stove_bowl_on_plate", "put the moka pot on the stove and put the black bowl on the plate",
         (Pose(MK, -0.05, 0.25), Pose(B, -0.15, -0.02), Pose(PL, -0.05, -0.22, yaw_jitter=0.0)),
         (P.On(MK, "flat_stove/burner"), P.On(B, "plate/top")), (MK, B),
         (("pick", MK), ("place", MK, "flat_stove/burner"), ("pick", B), ("place", B, "plate/top")), ()),
        ("yellow_mug_in_microwave_close", "put the yellow and white mug in the microwave and close it",
         (Pose(MY, -0.08, -0.1), Pose(MW, -0.2, 0.15)), (P.In(MY, "microwave/inside"), P.Closed(door, 0.1)), (MY,),
         (("pick", MY), ("insert", MY, "microwave/inside"), ("close", door)), ((door, -1.7),)),
    ]
    return tuple(Task(s, n, ins, tuple(poses), g, tuple(m), plan, j) for n, ins, poses, g, m, plan, j in specs)


SUITES: Mapping[str, tuple] = {"spatial": _spatial(), "object": _object(), "goal": _goal(), "long": _long()}


def get_suite(name: str) -> tuple:
    """The 10 :class:`Task` s of suite ``name`` (ValueError listing the valid names)."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; valid: {list(SUITES)}")
    return SUITES[name]


def get_task(suite: str, name: str) -> Task:
    """Task ``name`` of ``suite`` (ValueError listing the suite's task names)."""
    for t in get_suite(suite):
        if t.name == name:
            return t
    raise ValueError(f"unknown task {name!r} in suite {suite!r}; valid: {[t.name for t in get_suite(suite)]}")


def suite_layout(suite: str) -> dict:
    """Placements for :func:`scene.build_scene`: fixtures at their suite place, free objects parked."""
    get_suite(suite)
    layout = dict(FIX[suite])
    free = [n for n in SUITE_OBJECTS[suite] if scene_lib.OBJECTS[n].kind == "free"]
    for i, n in enumerate(free):
        layout[n] = Placement(PARK_X + 0.3 * (i // 6), -0.75 + 0.3 * (i % 6), dz=scene_lib.FLOOR_Z)
    return layout


def _referenced(task: Task) -> set:
    """Names a task's plan and initial joints refer to, with every '/'-prefix (a region
    ``'wooden_cabinet/drawer_top/inside'`` gives ``'wooden_cabinet'`` and ``'wooden_cabinet/drawer_top'``)."""
    refs = [k for k, _ in task.joints]
    for step in task.plan:
        for arg in step[1:]:
            if isinstance(arg, str):
                refs.append(arg)
            elif isinstance(arg, tuple) and arg and arg[0] == "near":
                refs.append(arg[1])
    out = set()
    for r in refs:
        bits = r.split("/")
        out.update("/".join(bits[:i]) for i in range(1, len(bits) + 1))
    return out


def exclusions(objects, tasks) -> tuple:
    """Body pairs of a scene of ``objects`` shared by ``tasks`` that can never meet, for
    ``build_scene(exclude=...)``.

    An object is *on the table* in a task when the task poses it (the others stand parked on the
    floor, 30 cm apart); a fixture or part is *used* by a task whose plan or initial joints name it.

    * two free objects that no task puts on the table together;
    * a free object and a fixture with a hull (cabinet, microwave) that no task with that object
      on the table uses: the object meets the fixture's hull box instead of its walls (scene.py),
      and none of its parts (closed, they lie inside the hull);
    * a free object and a part's inner body (a drawer's floor and walls) when no task with that
      object on the table uses that part: a closed drawer's inside is out of reach (its front
      panel, in the part body, still collides).
    Sorted tuple of (body, body) name pairs.
    """
    present = [{p.name for p in t.poses} for t in tasks]
    return _exclusions(objects, present, [_referenced(t) for t in tasks], present)


def _exclusions(objects, present, used, near) -> tuple:
    """:func:`exclusions` with ``near[i]``: the objects of task ``i`` that may meet the fixtures
    and parts that task uses (``present[i]``: its objects on the table, ``used[i]``: its names)."""
    free = [n for n in objects if scene_lib.OBJECTS[n].kind == "free"]

    def meets(obj, name):
        return any(obj in s and name in u for s, u in zip(near, used))

    out = []
    for i, a in enumerate(free):
        for b in free[i + 1:]:
            if not any(a in s and b in s for s in present):
                out.append((a, b))
    for fx in objects:
        spec = scene_lib.OBJECTS[fx]
        for a in free:
            coarse = bool(spec.hull) and not meets(a, fx)
            if coarse:
                out.append((a, f"{fx}/inner"))
            for part in spec.parts:
                pname = f"{fx}/{part.name}"
                if coarse:
                    out.append((a, pname))
                if part.inner and (coarse or not meets(a, pname)):
                    out.append((a, f"{pname}/inner"))
    return tuple(sorted(out))


def suite_exclusions(suite: str) -> tuple:
    """:func:`exclusions` of ``suite``'s shared scene and its 10 tasks."""
    return exclusions(SUITE_OBJECTS[suite], get_suite(suite))


_MOVE_STEPS = ("pick", "place", "insert", "push")


def task_movers(task: Task) -> set:
    """Free objects ``task`` moves on purpose: those its plan picks, places, inserts or pushes, and
    those it poses on a support above the table (``Pose.z > 0``: they start on or in something)."""
    return {st[1] for st in task.plan if st[0] in _MOVE_STEPS} | {p.name for p in task.poses if p.z != 0.0}


def task_entries(task: Task) -> set:
    """(object, target) pairs: ``task``'s plan puts ``object`` into/onto a region of ``target``
    (every '/'-prefix of the region name: ``'wooden_cabinet'``, ``'wooden_cabinet/drawer_top'``)."""
    out = set()
    for st in task.plan:
        if st[0] in ("place", "insert") and isinstance(st[2], str):
            bits = st[2].split("/")
            out.update((st[1], "/".join(bits[:i])) for i in range(1, len(bits)))
    return out


@dataclasses.dataclass(frozen=True)
class CoarseCollisions:
    """Arguments of :func:`scene.build_scene` for a coarse collision model (see :func:`coarse_collisions`).

    exclude: sorted (body, body) pairs; hulls: free containers given a hull body;
    detail: sorted (container, object) pairs that keep the container's walls.
    """

    exclude: tuple
    hulls: tuple
    detail: tuple


def coarse_collisions(objects, tasks) -> CoarseCollisions:
    """A coarser (opt-in) collision model of a scene of ``objects`` shared by ``tasks``: fewer MJX
    contact slots and constraint rows, the same free joints, masses and drawn geoms.

    On top of :func:`exclusions` (whose pairs stay excluded):

    1. every free container (bowl, ramekin, basket, tray, mugs: objects with a ``shell``) gets a
       collision-only hull box (:func:`scene.container_hull`: its open box closed at the rim, same
       outside) that replaces its walls for the table, the floor, every fixture and part, and every
       free object that no task's plan puts into it (``task_entries``: place / insert into
       ``'<container>/...'``).  Only an object put into a container can touch the inside of its
       walls; the outside is the same box.  The gripper keeps the walls (grasps hold one wall);
    2. a free object meets a fixture's walls (``'<fixture>/inner'``), its parts and their insides
       only when some task that *moves* it (``task_movers``: picked, placed, inserted, pushed, or
       posed on a support) uses that fixture / part, instead of any task with it on the table; it
       meets the fixture's hull otherwise (an object at rest away from the fixture, whose closed
       parts lie inside the hull; tests/sim/test_coarse.py checks that such objects start clear
       of every part their tasks open);
    3. the gripper and a part that no task uses (plan or initial joints): its body and its inside
       (a drawer's front panel, bar, floor and walls; the stove knob): the gripper cannot open it, so
       it stays closed inside its fixture's hull, as every object of rules 1-2 assumes.

    Approximation: a policy that drops an object over a container its tasks never fill sees it
    rest on the rim instead of falling in (no success predicate of the suites asks for that).
    """
    objects = list(objects)
    present = [{p.name for p in t.poses} for t in tasks]
    used = [_referenced(t) for t in tasks]
    moved = [task_movers(t) & s for t, s in zip(tasks, present)]
    entries = set().union(*(task_entries(t) for t in tasks)) if tasks else set()
    exclude = set(exclusions(objects, tasks)) | set(_exclusions(objects, present, used, moved))
    all_used = set().union(*used) if used else set()
    for fx in objects:
        for part in scene_lib.OBJECTS[fx].parts:
            pname = f"{fx}/{part.name}"
            if pname not in all_used:
                bodies = (pname,) + ((f"{pname}/inner",) if part.inner else ())
                exclude.update((g, b) for g in scene_lib.GRIPPER_BODIES for b in bodies)
    hulls = tuple(n for n in objects if scene_lib.OBJECTS[n].kind == "free" and scene_lib.OBJECTS[n].shell)
    detail = tuple(sorted((c, o) for o, c in entries if c in hulls and o in objects and o != c))
    return CoarseCollisions(tuple(sorted(exclude)), hulls, detail)


def task_indices_of(suite: str, tasks: Optional[Sequence[Union[int, str]]]) -> list:
    """Suite-level indices of ``tasks`` (indices or names; None: all 10), in the given order;
    ValueError for an unknown name, an index out of range, a repeat or an empty list."""
    names = [t.name for t in get_suite(suite)]
    if tasks is None:
        return list(range(len(names)))
    if isinstance(tasks, (str, int)):
        raise ValueError(f"tasks must be a sequence of task names or indices, got {tasks!r}")
    out = []
    for t in tasks:
        if isinstance(t, str):
            if t not in names:
                raise ValueError(f"unknown task {t!r} in suite {suite!r}; valid: {names}")
            out.append(names.index(t))
        elif isinstance(t, (int, np.integer)) and not isinstance(t, bool) and 0 <= int(t) < len(names):
            out.append(int(t))
        else:
            raise ValueError(f"task index {t!r} of suite {suite!r} must be an int in [0, {len(names)})")
    if not out or len(set(out)) != len(out):
        raise ValueError(f"tasks of suite {suite!r} must be a non-empty list without repeats, got {list(tasks)}")
    return out


def scene_objects(suite: str, tasks: Optional[Sequence[Union[int, str]]] = None) -> tuple:
    """Objects of the scene of ``tasks`` of ``suite`` (None: the shared scene, :data:`SUITE_OBJECTS`):
    every fixture of the suite and the free objects some of the tasks poses, in the suite's order."""
    if tasks is None:
        get_suite(suite)
        return tuple(SUITE_OBJECTS[suite])
    sel = [get_suite(suite)[i] for i in task_indices_of(suite, tasks)]
    posed = {p.name for t in sel for p in t.poses}
    return tuple(n for n in SUITE_OBJECTS[suite] if scene_lib.OBJECTS[n].kind != "free" or n in posed)


def task_groups(suite: str, max_free: int = 5) -> tuple:
    """A partition of ``suite``'s task indices into groups that together pose at most ``max_free``
    free objects (a task that poses more joins only a group it adds nothing to): each group's scene
    (``make_suite_env(suite, tasks=group)``) drops the parked objects of the other groups, whose
    dofs and contact rows the MJX solver pays for at every physics step.  Greedy, deterministic:
    each task (in index order) joins the group its objects enlarge least, else starts one."""
    if not isinstance(max_free, int) or max_free < 1:
        raise ValueError(f"max_free must be an int >= 1, got {max_free!r}")
    groups, objs = [], []
    for i, t in enumerate(get_suite(suite)):
        mine = {p.name for p in t.poses if scene_lib.OBJECTS[p.name].kind == "free"}
        cap = max(max_free, len(mine))
        fits = [(len(mine - o), len(o | mine), g) for g, o in enumerate(objs) if len(o | mine) <= cap]
        if fits:
            _, _, g = min(fits)
            groups[g].append(i)
            objs[g] |= mine
        else:
            groups.append([i])
            objs.append(set(mine))
    return tuple(tuple(g) for g in groups)


def scene_groups(suite: str, tasks: Optional[Sequence[Union[int, str]]] = None, max_free: int = 5) -> list:
    """The envs of a split run of ``tasks`` (names or indices; None: all): ``[None]`` (the shared
    scene, ``make_suite_env(suite)``) when :func:`task_groups` gives one group, else each group's
    selected tasks as a tuple of suite indices (in the order of ``tasks``; empty groups dropped)."""
    idx = task_indices_of(suite, tasks)
    groups = task_groups(suite, max_free)
    if len(groups) == 1:
        return [None]
    out = [tuple(i for i in idx if i in g) for g in groups]
    return [g for g in out if g]


def suite_scene_xml(suite: str, *, coarse: bool = False, tasks: Optional[Sequence[Union[int, str]]] = None) -> str:
    """MJCF text of the suite's shared scene, or of the scene of ``tasks`` only (see
    :func:`build_suite_scene`)."""
    if not isinstance(coarse, bool):
        raise ValueError(f"coarse must be a bool, got {coarse!r}")
    objects = list(scene_objects(suite, tasks))
    sel = [get_suite(suite)[i] for i in task_indices_of(suite, tasks)]
    layout = {k: v for k, v in suite_layout(suite).items() if k in objects}
    if not coarse:
        excl = suite_exclusions(suite) if tasks is None else exclusions(objects, sel)
        return scene_lib.scene_xml(objects, layout, exclude=excl)
    cc = coarse_collisions(objects, sel)
    return scene_lib.scene_xml(objects, layout, exclude=cc.exclude, hulls=cc.hulls, detail=cc.detail)


def build_suite_scene(suite: str, *, coarse: bool = False, tasks: Optional[Sequence[Union[int, str]]] = None):
    """(mujoco.MjModel, SceneInfo) of the suite's shared scene (pairs that never meet excluded,
    see :func:`suite_exclusions`).  coarse=True (opt-in): the coarser collision model of
    :func:`coarse_collisions` (fewer MJX contact slots / constraint rows; same bodies with joints,
    masses and drawn geoms; extra hidden hull bodies and geoms).  tasks: the scene of those tasks
    only (:func:`scene_objects`; exclusions from those tasks)."""
    xml = suite_scene_xml(suite, coarse=coarse, tasks=tasks)
    m = mujoco.MjModel.from_xml_string(xml)
    return m, scene_lib.scene_info(m, list(scene_objects(suite, tasks)))


def suite_horizon(suite: str) -> int:
    """Control steps of one episode of ``suite``, the WAIT_STEPS no-op steps included."""
    get_suite(suite)
    return SUITE_HORIZON[suite] + WAIT_STEPS


def make_suite_env(suite: str, cfg: Optional[EnvConfig] = None, *, coarse: bool = False,
                   tasks: Optional[Sequence[Union[int, str]]] = None) -> Env:
    """One :class:`Env` over all 10 tasks of ``suite`` (task index = position in ``SUITES[suite]``).

    cfg: env settings (default ``EnvConfig()``); its horizon is replaced by :func:`suite_horizon`.
    coarse: opt-in coarser collision model (:func:`coarse_collisions`); default off.
    tasks: opt-in, a subset of the suite's tasks (names or indices; e.g. a group of
    :func:`task_groups`): the env holds only those (task index = position in ``tasks``) in a scene
    without the other tasks' parked objects (fewer dofs and contact rows: cheaper physics).  A key
    starts a task in the same state as in the shared scene (the parked objects lie outside the
    views, so the first observations agree too); later states differ only through the solver
    (its line search is shared by all dofs of an env): sub-millimetre over a long-suite episode
    (``experiments/check_split_scene.py``).
    """
    idx = task_indices_of(suite, tasks)
    cfg = EnvConfig() if cfg is None else cfg
    if not isinstance(cfg, EnvConfig):
        raise ValueError(f"cfg must be an EnvConfig, got {type(cfg).__name__}")
    cfg = dataclasses.replace(cfg, horizon=suite_horizon(suite))
    m, info = build_suite_scene(suite, coarse=coarse, tasks=tasks)
    # the jitter is drawn over the suite's free objects (the shared scene's own list), so a key
    # starts a task alike in the shared scene and in any subset scene
    draw = [n for n in SUITE_OBJECTS[suite] if scene_lib.OBJECTS[n].kind == "free"]
    return Env(m, info, [get_suite(suite)[i].spec(info, draw) for i in idx], cfg)
