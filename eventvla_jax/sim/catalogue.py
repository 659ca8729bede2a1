"""The task catalogue: LIBERO-style suites, 4 suites x 10 declarative tasks.

``SUITES[name]`` is a tuple of 10 :class:`Task` s.  A task is declarative: ``poses`` (where its
free objects start, jittered from a key), ``joints`` (initial articulation values, e.g. an open
drawer), the goal (an ``And`` of :mod:`.predicates`), the objects that must be at rest for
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

Each suite's objects (:data:`SUITE_OBJECTS`) and fixture places (:data:`FIX`) are listed here;
the scenes and envs built from them are :mod:`.suite_scene`.  Free objects a task does not use
start parked on the floor behind the camera (``PARK_X``, :func:`park_position`).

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
import numpy as np

from . import predicates as P
from . import scene as scene_lib
from .env import MAX_LAYOUT_SHIFT as MAX_SHIFT, TaskSpec
from .scene import Placement

SUITE_NAMES = ("spatial", "object", "goal", "long")
SUITE_HORIZON = {"spatial": 220, "object": 280, "goal": 300, "long": 520}
WAIT_STEPS = 10
DROP = 0.003  # m: free objects start this far above their support
PARK_X = 0.9  # m: parked objects stand on the floor at x >= PARK_X (outside the table and the views)
HALF_PI = math.pi / 2
SHIFTABLE_SUITES = ("spatial", "object", "goal", "long")  # suites whose tasks take a layout shift (Task.shiftable)


@dataclasses.dataclass(frozen=True)
class Pose:
    """Initial pose of a free object: base at (x, y) on its support, ``z`` = support height (m above
    the table top), yaw (rad); uniform jitter ``±jitter`` m in x and y and ``±yaw_jitter`` rad.
    ``fixed``: it stands on (or in) a fixture -- the stove, the cabinet, a drawer -- so a layout shift, which
    moves the objects on the table, leaves it where its fixture is; or its task's scripted plan needs it at its
    nominal place (the goal suite's push: a fixed displacement to the front of the stove)."""

    name: str
    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0
    jitter: float = 0.01
    yaw_jitter: float = 0.1
    fixed: bool = False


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
    # a common layout shift keeps the task valid: every posed object stands on the table, on another posed object,
    # or (Pose.fixed, left in place by the shift) on a fixture
    shiftable: bool = False

    def success(self, info, data) -> jax.Array:
        """() bool: every goal holds and the moved objects are at rest."""
        return P.And(*self.goals, P.AtRest(*self.movers))(info, data)

    def init_fn(self, info: scene_lib.SceneInfo, draw: Optional[Sequence[str]] = None, shift: float = 0.0):
        """``(key, qpos0 (nq,)) -> qpos (nq,)`` float32: this task's objects jittered, the rest parked.

        draw: the free objects the key's jitter is drawn for, in order (default: the scene's own);
        a scene of a subset of a suite's objects passes the suite's list, so one key gives the same
        start in both.  shift (m, default 0): every posed object not on a fixture (``Pose.fixed``) also moves by
        one common offset drawn uniformly in ``±shift`` in x and y (from ``fold_in(key, 1)``; the jitter's draw
        is unchanged), so the layout's place on the table varies and a policy has to see it; only for
        ``shiftable`` tasks."""
        if not (isinstance(shift, (int, float)) and math.isfinite(shift) and 0.0 <= shift <= MAX_SHIFT):
            raise ValueError(f"task {self.name!r}: shift must be in [0, {MAX_SHIFT}] m, got {shift!r}")
        if shift > 0 and not self.shiftable:
            raise ValueError(f"task {self.name!r}: a layout shift is defined only for the tasks of the "
                             f"{list(SHIFTABLE_SUITES)} suites; this one places objects on fixtures it does not mark")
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
        moves = jnp.asarray([n in placed and not placed[n].fixed for n in free])  # what a layout shift moves
        draw = free if draw is None else list(draw)
        missing = [n for n in free if n not in draw]
        if missing:
            raise ValueError(f"task {self.name!r}: draw list lacks the scene's free objects {missing}")
        pick = np.array([draw.index(n) for n in free], np.int32)  # identity for the scene's own list

        def init(key, qpos0):
            u = jax.random.uniform(key, (len(draw), 3), minval=-1.0, maxval=1.0)[pick]
            xy = base_j[:, :2] + u[:, :2] * jit_j[:, :2]
            if shift > 0:  # one offset for the posed objects off the fixtures (parked ones stay put)
                d = jax.random.uniform(jax.random.fold_in(key, 1), (2,), minval=-shift, maxval=shift)
                xy = xy + jnp.where(moves[:, None], d[None, :], 0.0)
            yaw = base_j[:, 3] + u[:, 2] * jit_j[:, 2]
            quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)
            q7 = jnp.concatenate([xy, base_j[:, 2:3], quat], -1)
            idx = adrs[:, None] + np.arange(7)[None]
            q = qpos0.at[idx].set(q7)
            for adr, v in joints:
                q = q.at[adr].set(v)
            return q

        return init

    def spec(self, info: scene_lib.SceneInfo, draw: Optional[Sequence[str]] = None, shift: float = 0.0) -> TaskSpec:
        probe = next((m for m in self.movers if m in info.qpos_adr), None)  # the first moved free object
        return TaskSpec(self.name, self.instruction, self.init_fn(info, draw, shift), self.success, probe)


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
    fx = dict(st, fixed=True)  # ... and those on a fixture stay with it under a layout shift
    layouts = [
        ("between_plate_ramekin", "between the plate and the ramekin",
         [Pose(PL, -0.05, -0.2), Pose(B, -0.05, 0.0), Pose(R, -0.05, 0.16), Pose(C, -0.22, 0.22, yaw=HALF_PI)], ()),
        ("next_to_cookie_box", "next to the cookie box",
         [Pose(C, 0.05, 0.24), Pose(B, 0.05, 0.07), Pose(PL, -0.15, -0.2), Pose(R, -0.22, 0.12)], ()),
        ("on_stove", "on the stove",
         [Pose(B, bx, by, z=stove_top, **fx), Pose(PL, -0.05, 0.0), Pose(R, -0.2, -0.2), Pose(C, -0.15, 0.22)], ()),
        ("in_top_drawer", "in the top drawer of the wooden cabinet",
         [Pose(B, cx + drawer_q - 0.03, cy, z=dz, **fx), Pose(PL, -0.05, -0.12), Pose(R, -0.22, 0.1),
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
         [Pose(B, cx - 0.02, cy, z=cab_top, **fx), Pose(PL, -0.08, -0.1), Pose(R, -0.22, 0.15), Pose(C, 0.0, -0.34)], ()),
        ("next_to_plate", "next to the plate",
         [Pose(PL, -0.05, -0.12), Pose(B, -0.05, 0.1), Pose(R, 0.1, 0.22), Pose(C, -0.25, -0.1, yaw=HALF_PI)], ()),
    ]
    out = []
    for name, where, poses, joints in layouts:
        instr = (f"pick up the black bowl {where} and place it on the plate" if where != "from table center"
                 else "pick up the black bowl from table center and place it on the plate")
        out.append(Task(s, f"bowl_{name}_to_plate", instr, tuple(poses), (P.On(B, "plate/top"),), REST(B),
                        (("pick", B), ("place", B, "plate/top")), tuple(joints), shiftable=True))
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
                        (("pick", item), ("place", item, "basket/inside")), shiftable=True))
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
    # a layout shift moves the four objects on the table together; the push task's plan is a fixed displacement from
    # the plate's nominal start to the front of the stove, so its layout stays where it is (every pose fixed)
    still = tuple(dataclasses.replace(p, fixed=True) for p in poses)
    # the top drawer opens towards the bowl: with the bowl shifted towards the cabinet (y >~ 0.17) the open drawer
    # blocked the expert's grasp (12 of 50 shifted episodes), so in that task the bowl stands 5 cm further off
    away = tuple(dataclasses.replace(p, y=p.y - 0.05) if p.name == B else p for p in poses)
    own = {"push_plate_front_of_stove": still, "open_top_drawer_bowl_inside": away}
    return tuple(Task(s, n, ins, own.get(n, poses), g, REST(*m) if m else (), plan, shiftable=True)
                 for n, ins, g, m, plan in specs)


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

    # bowl_in_bottom_drawer_close: the bowl stands at y 0.10, not 0.15: shifted towards the cabinet (y >~ 0.19) the
    # expert's grasp missed it beside the open bottom drawer (4 of 50 shifted episodes; the goal suite's top-drawer
    # task had the same fault)
    specs = [
        both_in_basket(AS, TS, (Pose(BK, -0.02, 0.3, jitter=0.01, yaw_jitter=0.0), Pose(AS, -0.15, -0.05),
                                Pose(TS, 0.0, -0.12), Pose(CC, -0.2, 0.12))),
        both_in_basket(CC, BU, (Pose(BK, -0.05, -0.28, jitter=0.01, yaw_jitter=0.0), Pose(CC, -0.15, 0.1),
                                Pose(BU, 0.0, 0.2), Pose(AS, -0.22, 0.3))),
        ("stove_on_moka_on_it", "turn on the stove and put the moka pot on it",
         (Pose(MK, -0.05, 0.15), Pose(B, -0.2, -0.15)), (P.TurnedOn(), P.On(MK, "flat_stove/burner")), (MK,),
         (("turn_on", "flat_stove/knob"), ("pick", MK), ("place", MK, "flat_stove/burner")), ()),
        ("bowl_in_bottom_drawer_close", "put the black bowl in the bottom drawer of the cabinet and close it",
         (Pose(B, -0.1, 0.10), Pose(PL, -0.15, -0.15)), (P.In(B, f"{bottom}/inside"), P.Closed(bottom)), (B,),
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
    # every posed object stands on the table: a layout shift moves each task's layout as one, the fixtures stay
    return tuple(Task(s, n, ins, tuple(poses), g, tuple(m), plan, j, shiftable=True)
                 for n, ins, poses, g, m, plan, j in specs)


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


def suite_horizon(suite: str) -> int:
    """Control steps of one episode of ``suite``, the WAIT_STEPS no-op steps included."""
    get_suite(suite)
    return SUITE_HORIZON[suite] + WAIT_STEPS
