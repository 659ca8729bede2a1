"""Scripted experts for the task suites: privileged, pure ``jnp``, vmap-able inside the env's jit.

Each task's ``plan`` (:mod:`.tasks`) is expanded on the host into a table of
*segments* (waypoints); all tasks of a suite are padded to one length so that
the expert of a whole suite is one array program indexed by the task id
(``table[task, phase]``).  A segment says where the tool-centre point (TCP)
should go, with which yaw and gripper command, and when it is reached:

* target = anchor point + world offset (+ the grasp offset when carrying), the
  anchor being a body (a point in its frame, so it follows a moving drawer or
  object), the world, or the commanded TCP at the start of the phase; an
  optional floor on the TCP height (``zabs``) and ``keep_z`` (not lower than
  at the phase start) keep carried objects clear of what they left and pass;
* yaw: absolute, the anchor body's yaw (+ offset, modulo pi: the jaw is
  symmetric), the anchor's yaw + the yaw of the grasp (the held object ends up
  aligned with the target), or unchanged;
* the phase ends when the measured TCP is within ``tol`` of the target after
  at least ``min_steps`` control steps, or after ``max_steps``; a segment
  marked ``record`` stores the grasp (TCP minus the held object's origin, and
  the gripper-minus-object yaw) when it ends.

Actions (see :mod:`.env`): Δposition = (target - commanded TCP) / pos_scale
clipped to ``±speed``; Δyaw likewise; the gripper value is the segment's.
The first ``tasks.WAIT_STEPS`` control steps are no-ops (gripper open).
Primitive expansions: pick (above, descend, reach, close, lift), place (rise,
carry over the target, lower, down, release, retreat), insert (place entering
from -x), open a drawer by hooking its bar (yaw 0, fingers closed, the pads in
the gap behind the bar, then pull), close a drawer by pushing its bar, swing
the microwave door shut along an arc, turn the stove knob by pushing its lever,
push an object along the table.  Segments carry host-side names
(:func:`segment_labels`, e.g. ``'1:place/lower'``) for failure reports.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from . import scene as scene_lib
from . import tasks as tasks_lib
from .env import Env

# anchor codes
WORLD, START = -1, -2
# yaw modes
YAW_ABS, YAW_BODY, YAW_GRASP, YAW_KEEP = 0, 1, 2, 3
OPEN, CLOSED = -1.0, 1.0
WALL_GRIP_TARGET = -0.002  # m: finger target holding a container wall (pads meet a 7-8 mm wall at +3.5 mm)
WALL_GRIP = 2.0 * (scene_lib.FINGER_OPEN - WALL_GRIP_TARGET) / (scene_lib.FINGER_OPEN + 0.005) - 1.0
NO_Z = -10.0
PALM_CLEAR = scene_lib.TCP_OFFSET - scene_lib.PALM_HALF[2] - 0.005  # m: TCP to palm bottom, less 5 mm
RELEASE = 0.025  # m: a placed object's base is released this far above the region's bottom
DRAWER_FRONT = 0.035  # m: objects go this far in front of a drawer's centre
CARRY_MIN = 0.2  # m: lowest base height of a carried object (clears the 18 cm cartons)
TCP_MAX = scene_lib.EE_HIGH[2] - scene_lib.TCP_OFFSET  # m: highest TCP the z joint reaches
CARCASS_T = 0.012  # m: the cabinet carcass front stands this far in front of the drawers' front panels
PAD_BELOW_TCP = scene_lib.FINGER_PAD_HALF[2] - (scene_lib.TCP_OFFSET - scene_lib.FINGER_Z)  # m: pads' reach below the TCP


@dataclasses.dataclass
class Seg:
    """One segment (waypoint) of an expanded plan, host side (see the module doc); metres, radians,
    control steps; ``speed`` is the max |action| per axis, ``grip`` a gripper action in [-1, 1]."""

    body: int = START
    local: tuple = (0.0, 0.0, 0.0)
    woff: tuple = (0.0, 0.0, 0.0)
    zabs: float = NO_Z
    grasp: float = 0.0
    yaw_mode: int = YAW_KEEP
    yaw: float = 0.0
    grip: float = OPEN
    tol: float = 0.01
    min_steps: int = 0
    max_steps: int = 60
    speed: float = 1.0
    record: int = -1  # body id of the object grasped at the end of this segment (-1: none)
    grip0: float = OPEN  # with ramp > 0: the gripper command goes from grip0 to grip over ramp steps
    ramp: int = 0
    keep_z: int = 0  # 1: never lower than the commanded TCP height at the phase start
    label: str = ""  # host-side name, see segment_labels


FIELDS_F = ("local", "woff", "zabs", "grasp", "yaw", "grip", "tol", "speed", "grip0")
FIELDS_I = ("body", "yaw_mode", "min_steps", "max_steps", "record", "ramp", "keep_z")


@struct.dataclass
class ExpertState:
    """Per-env expert state: phase () int32, k () int32 steps in phase, start (3,) commanded TCP at the
    phase start (m), grasp (3,) TCP - held object origin (m) in the
    gripper's yaw frame, grasp_yaw () gripper - object yaw (rad)."""

    phase: jax.Array
    k: jax.Array
    start: jax.Array
    grasp: jax.Array
    grasp_yaw: jax.Array


_WALL_GRASPED = {n for n, s in scene_lib.OBJECTS.items() if any(r[0] == "inside" for r in s.regions)}


def _grip(name: str) -> float:
    """Gripper command holding ``name``: thin container walls get a finger target 2 mm past closed
    (a full squeeze, 5 mm past, makes the pads tunnel through a 7-8 mm wall)."""
    return WALL_GRIP if name in _WALL_GRASPED else CLOSED


def _grasp_spec(name: str):
    """(local grasp point (3,), yaw offset) of a free library object, in its body frame."""
    spec = scene_lib.OBJECTS[name]
    if name == "moka_pot":
        return (0.0, 0.0, 0.1), math.pi / 2  # upper body, fingers along x (the handle is on -y)
    if "inside" in dict((r[0], r) for r in spec.regions):  # container: straddle the +y wall
        wall = spec.geoms[3]
        hz = spec.half_extent[2]
        z = min(2 * hz - 0.028, 0.05) if 2 * hz > 0.04 else 2 * hz - 0.008
        return (0.0, float(wall.pos[1]), float(max(z, 0.018))), 0.0
    top = tasks_lib.support_height(name)
    body_top = spec.geoms[0].pos[2] + spec.geoms[0].size[2]
    z = float(np.clip(0.5 * min(top, body_top), 0.018, 0.07))
    # the palm (6-10 cm above the TCP) must stay above the object's top: tall bottles are held higher
    z = max(z, top - PALM_CLEAR)
    return (0.0, 0.0, z), 0.0


class _Builder:
    """Host-side expansion of plans into segments, with the suite model's fixed geometry."""

    def __init__(self, model: mujoco.MjModel, info: scene_lib.SceneInfo):
        self.m, self.info = model, info
        d = mujoco.MjData(model)
        mujoco.mj_kinematics(model, d)
        self.xpos = d.xpos.copy()

    def body_z(self, body: int, name: str) -> float:
        root = self.m.body_rootid[body]
        if self.m.body_jntnum[root] and self.m.jnt_type[self.m.body_jntadr[root]] == mujoco.mjtJoint.mjJNT_FREE:
            return 0.0  # free objects are targets while standing on the table
        return float(self.xpos[body][2])

    def region(self, target):
        if isinstance(target, tuple) and target[0] == "near":
            _, anchor, (dx, dy) = target
            b = self.info.body_id[anchor]
            return b, (0.0, 0.0, 0.0), (dx, dy, 0.0), 0.0, 0.05  # body, local, world offset, bottom z, top z
        b, c, h = self.info.regions[target]
        z0 = self.body_z(b, target)
        cx, top = c[0], z0 + c[2] + h[2]
        if target.startswith("wooden_cabinet/drawer") and target.endswith("/inside"):
            # a drawer is reached in its front part (its back stays under the cabinet top), and the carried
            # object clears the drawer's walls
            obj, pname, _ = target.split("/")
            part = next(p for p in scene_lib.OBJECTS[obj].parts if p.name == pname)
            cx = c[0] - DRAWER_FRONT
            top = z0 + part.geoms[1].pos[2] + part.geoms[1].size[2]
        return b, (cx, c[1], c[2] - h[2]), (0.0, 0.0, 0.0), z0 + c[2] - h[2], top

    def pick(self, obj):
        gp, yo = _grasp_spec(obj)
        b = self.info.body_id[obj]
        carry = gp[2] + CARRY_MIN
        g = _grip(obj)
        return [
            Seg(b, gp, (0, 0, 0.10), yaw_mode=YAW_BODY, yaw=yo, tol=0.02, max_steps=80, keep_z=1, label="above"),
            Seg(b, gp, (0, 0, 0.03), yaw_mode=YAW_BODY, yaw=yo, tol=0.01, max_steps=60, label="descend"),
            Seg(b, gp, yaw_mode=YAW_BODY, yaw=yo, tol=0.006, min_steps=3, max_steps=40, speed=0.5, label="reach"),
            Seg(START, grip=g, grip0=OPEN, ramp=5, min_steps=8, max_steps=8, tol=1.0, record=b, label="close"),
            Seg(START, (0, 0, 0), (0, 0, 0.12), zabs=carry, grip=g, tol=0.03, max_steps=40, label="lift"),
        ]

    def _carry_z(self, obj, top_z):
        gp, _ = _grasp_spec(obj)
        return min(max(CARRY_MIN, top_z + 0.03) + gp[2], TCP_MAX - 0.01)

    def place(self, obj, target, offset=None):
        b, local, woff, bottom, top = self.region(target)
        if offset is not None:  # (dx, dy) m in the target body's frame, e.g. two items side by side in a basket
            if isinstance(target, tuple):
                raise ValueError(f"place: an offset needs a region target, got {target!r}")
            local = (local[0] + float(offset[0]), local[1] + float(offset[1]), local[2])
        carry = self._carry_z(obj, top)
        yaw_mode = YAW_ABS if isinstance(target, tuple) else YAW_GRASP
        down = (woff[0], woff[1], woff[2] + RELEASE)
        pre = (woff[0], woff[1], woff[2] + RELEASE + 0.05)
        g = _grip(obj)
        return [
            Seg(START, zabs=carry, grip=g, tol=0.03, max_steps=40, label="rise"),
            Seg(b, local, woff, zabs=carry, grasp=1.0, yaw_mode=yaw_mode, grip=g, tol=0.015, max_steps=120, keep_z=1,
                label="carry"),
            Seg(b, local, pre, grasp=1.0, yaw_mode=yaw_mode, grip=g, tol=0.015, max_steps=60, label="lower"),
            Seg(b, local, down, grasp=1.0, yaw_mode=yaw_mode, grip=g, tol=0.008, max_steps=40, speed=0.5, label="down"),
            Seg(START, grip=OPEN, min_steps=5, max_steps=5, tol=1.0, label="release"),
            Seg(START, woff=(0, 0, 0.10), grip=OPEN, tol=0.03, max_steps=30, label="retreat"),
        ]

    def insert(self, obj, target):
        b, local, woff, bottom, top = self.region(target)
        mw = self.info.body_id[target.split("/")[0]]
        hx = self.info.half_extent[target.split("/")[0]][0]
        carry = self._carry_z(obj, 0.2)
        entry_local = (-hx - 0.12, local[1], local[2])
        down = (0.0, 0.0, 0.02)
        g = _grip(obj)
        return [
            Seg(START, zabs=carry, grip=g, tol=0.02, max_steps=40, label="rise"),
            Seg(mw, entry_local, zabs=carry, grasp=1.0, yaw_mode=YAW_GRASP, grip=g, tol=0.015, max_steps=120, keep_z=1,
                label="carry"),
            Seg(mw, entry_local, down, grasp=1.0, yaw_mode=YAW_GRASP, grip=g, tol=0.01, max_steps=60, speed=0.8,
                label="lower"),
            Seg(b, local, down, grasp=1.0, yaw_mode=YAW_GRASP, grip=g, tol=0.01, max_steps=80, speed=0.7, label="enter"),
            Seg(START, grip=OPEN, min_steps=6, max_steps=6, tol=1.0, label="release"),
            # out the way it came (the pads slide off the wall's end), then up clear of the door
            Seg(mw, entry_local, tol=0.02, max_steps=40, keep_z=1, label="back"),
            Seg(START, woff=(0, 0, 0.16), grip=OPEN, tol=0.02, max_steps=30, label="retreat"),
        ]

    def _bar(self, part):
        obj, pname = part.split("/")
        p = next(p for p in scene_lib.OBJECTS[obj].parts if p.name == pname)
        return p, p.geoms[5].pos  # the drawer's bar (handle) in the part frame

    def _bar_tops(self, part) -> float:
        """World z (m) of the top of the highest drawer bar of ``part``'s cabinet at or above ``part``'s
        own bar: the pads must clear it before moving sideways."""
        obj, _ = part.split("/")
        p, bar = self._bar(part)
        own = self.xpos[self.info.parts[part][0]][2] + bar[2]
        tops = []
        for q in scene_lib.OBJECTS[obj].parts:
            if q.name.startswith("drawer"):
                z = self.xpos[self.info.parts[f"{obj}/{q.name}"][0]][2] + q.geoms[5].pos[2]
                if z >= own - 1e-6:
                    tops.append(z + q.geoms[5].size[2])
        return max(tops)

    def open(self, part):
        """Hook the bar: yaw 0, fingers closed, the pads come down into the gap between the bar and the
        front (the palm fits between the bar's standoffs), then pull towards -x.  From above, clear of
        every bar at or above this one (the palm cannot pass a bar the pads straddle)."""
        if not part.startswith("wooden_cabinet/drawer"):
            raise ValueError(f"open: only cabinet drawers are scripted, got {part!r}")
        b = self.info.parts[part][0]
        p, bar = self._bar(part)
        back = bar[0] + p.geoms[5].size[0]  # the bar's back face (part frame)
        front = bar[0] + scene_lib.BAR_OUT - CARCASS_T  # the carcass front (the panel is behind it)
        hook = ((back + front) / 2, bar[1], bar[2] - 0.006)  # palm centred in the gap; pads cover the bar
        over = self._bar_tops(part) + PAD_BELOW_TCP + 0.015
        gap = hook[0] - scene_lib.FINGER_PAD_HALF[0] - back  # pads travel this far before they meet the bar
        pull = p.range[0] + 0.008 - gap
        return [
            Seg(b, hook, (0, 0, 0.10), zabs=over, yaw_mode=YAW_ABS, yaw=0.0, grip=CLOSED, tol=0.012, max_steps=90,
                keep_z=1, label="above"),
            Seg(b, hook, yaw_mode=YAW_ABS, yaw=0.0, grip=CLOSED, tol=0.006, min_steps=3, max_steps=60, speed=0.6,
                label="descend"),
            Seg(START, woff=(pull, 0, 0), grip=CLOSED, tol=0.01, max_steps=60, speed=0.8, label="pull"),
            Seg(START, woff=(0.01, 0, 0), grip=CLOSED, tol=0.005, max_steps=5, label="ease"),
            Seg(START, woff=(0, 0, 0.06), grip=CLOSED, tol=0.02, max_steps=20, label="retreat"),
        ]

    def close(self, part):
        if part == "microwave/door":
            return self.close_door(part)
        if not part.startswith("wooden_cabinet/drawer"):
            raise ValueError(f"close: unknown part {part!r}")
        b = self.info.parts[part][0]
        cab = self.info.body_id["wooden_cabinet"]
        p, bar = self._bar(part)
        contact = scene_lib.FINGER_PAD_HALF[0] + 0.006  # pad half thickness (x) + bar half thickness
        closed_bar = (p.pos[0] + bar[0] - contact + 0.003, p.pos[1] + bar[1], p.pos[2] + bar[2])  # 3 mm past shut
        return [
            Seg(b, bar, (-0.07, 0, 0.10), yaw_mode=YAW_ABS, yaw=0.0, grip=CLOSED, tol=0.015, max_steps=80, label="front"),
            Seg(b, bar, (-0.07, 0, 0.0), yaw_mode=YAW_ABS, yaw=0.0, grip=CLOSED, tol=0.008, max_steps=40, speed=0.6,
                label="lower"),
            Seg(cab, closed_bar, yaw_mode=YAW_ABS, yaw=0.0, grip=CLOSED, tol=0.006, max_steps=80, speed=0.5, label="push"),
            Seg(START, woff=(-0.06, 0, 0), grip=CLOSED, tol=0.015, max_steps=20, label="back"),
            Seg(START, woff=(0, 0, 0.12), grip=CLOSED, tol=0.02, max_steps=30, label="retreat"),
        ]

    def close_door(self, part):
        """Push the open door shut with the closed pads along an arc around the hinge, just outside the
        door's outer face, high enough that the palm passes over the door's top edge."""
        b, qadr, _, (lo, hi) = self.info.parts[part]
        obj = part.split("/")[0]
        door = next(p for p in scene_lib.OBJECTS[obj].parts if p.name == part.split("/")[1])
        slab = door.geoms[0]
        hinge = self.xpos[b]
        top = hinge[2] + slab.pos[2] + slab.size[2]
        z = top - PALM_CLEAR  # palm bottom 5 mm over the door, pads on its upper part
        pad_y = scene_lib.FINGER_PAD_HALF[1] + 0.0005  # closed pads: half extent across the jaw
        back = pad_y + slab.size[0] + 0.003  # TCP off the door's mid-plane: 3 mm between pad and door
        r = 0.2
        segs = []
        # from just inside the fully open limit (behind the door whatever its start), to just past closed
        angles = np.linspace(lo + 0.05, 0.02, 10)
        for i, th in enumerate(angles):
            u = np.array([math.sin(th), -math.cos(th), 0.0])
            n = np.array([math.cos(th), math.sin(th), 0.0])  # the door's free end moves along +n as it closes
            pt = hinge + r * u - back * n
            pt[2] = z
            if i == 0:
                segs.append(Seg(WORLD, tuple(pt + [0, 0, 0.12]), yaw_mode=YAW_ABS, grip=CLOSED, tol=0.015, max_steps=80,
                                label="above"))
                segs.append(Seg(WORLD, tuple(pt), yaw_mode=YAW_ABS, grip=CLOSED, tol=0.01, max_steps=40, speed=0.8,
                                label="lower"))
            else:
                segs.append(Seg(WORLD, tuple(pt), yaw_mode=YAW_ABS, grip=CLOSED, tol=0.012, max_steps=25, speed=0.8,
                                label=f"arc{i}"))
        segs.append(Seg(START, woff=(-0.05, 0, 0.0), grip=CLOSED, tol=0.015, max_steps=20, label="back"))
        segs.append(Seg(START, woff=(0, 0, 0.12), grip=CLOSED, tol=0.02, max_steps=30, label="retreat"))
        return segs

    def turn_on(self, knob):
        b = self.info.parts[knob][0]
        obj, pname = knob.split("/")
        p = next(p for p in scene_lib.OBJECTS[obj].parts if p.name == pname)
        lever_z = p.geoms[1].pos[2]
        start = (-0.02, 0.045, lever_z)
        end = (-0.02, -0.07, lever_z)
        base = self.xpos[b]
        s, e = tuple(base + start), tuple(base + end)
        return [
            Seg(WORLD, s, (0, 0, 0.1), yaw_mode=YAW_ABS, grip=CLOSED, tol=0.015, max_steps=80, label="above"),
            Seg(WORLD, s, yaw_mode=YAW_ABS, grip=CLOSED, tol=0.006, max_steps=40, speed=0.5, label="lower"),
            Seg(WORLD, e, yaw_mode=YAW_ABS, grip=CLOSED, tol=0.008, max_steps=50, speed=0.4, label="push"),
            # up 18 cm (TCP ~0.25 m): the next segment may turn the jaw by ~90 degrees right here, and the
            # opening fingers must sweep above a neighbour's top (the long suite's microwave, 0.20 m high,
            # beside the stove: at 12 cm the jaw caught on it whenever it turned clockwise)
            Seg(START, woff=(0, 0, 0.18), grip=CLOSED, tol=0.02, max_steps=40, label="retreat"),
        ]

    def push(self, obj, delta):
        b = self.info.body_id[obj]
        d = np.array([delta[0], delta[1], 0.0])
        u = d / np.linalg.norm(d)
        half = float(scene_lib.OBJECTS[obj].geoms[0].size[0])
        behind = -u * (half + scene_lib.FINGER_PAD_HALF[1] * 2 + 0.03)
        z = 0.014
        return [
            Seg(b, (0, 0, 0), tuple(behind + [0, 0, 0.1]), yaw_mode=YAW_ABS, grip=CLOSED, tol=0.015, max_steps=80,
                label="above"),
            Seg(b, (0, 0, 0), tuple(behind), zabs=z, yaw_mode=YAW_ABS, grip=CLOSED, tol=0.008, max_steps=40, speed=0.6,
                label="lower"),
            Seg(START, woff=tuple(d + u * 0.03), grip=CLOSED, tol=0.008, max_steps=80, speed=0.4, label="push"),
            Seg(START, woff=tuple(-u * 0.04), grip=CLOSED, tol=0.015, max_steps=20, label="back"),
            Seg(START, woff=(0, 0, 0.12), grip=CLOSED, tol=0.02, max_steps=30, label="retreat"),
        ]

    def expand(self, plan) -> list:
        segs = []
        for i, step in enumerate(plan):
            kind, args = step[0], step[1:]
            fn = {"pick": self.pick, "place": self.place, "insert": self.insert, "open": self.open,
                  "close": self.close, "turn_on": self.turn_on, "push": self.push}.get(kind)
            if fn is None:
                raise ValueError(f"unknown plan step {kind!r}")
            if kind == "insert":
                args = (args[0], args[1])
            segs += [dataclasses.replace(s, label=f"{i}:{kind}/{s.label}") for s in fn(*args)]
        return segs


def _rows(model, info, plans):
    b = _Builder(model, info)
    rows = [b.expand(p) for p in plans]
    n = max(len(r) for r in rows) + 1
    hold = Seg(START, grip=OPEN, tol=0.0, max_steps=10 ** 6, label="hold")
    lengths = [len(r) + 1 for r in rows]
    return [r + [hold] * (n - len(r)) for r in rows], lengths


def segment_labels(model: mujoco.MjModel, info: scene_lib.SceneInfo, plans: Sequence[tuple]) -> list:
    """Host-side names of the segments, ``labels[task][phase]`` (e.g. ``'1:place/lower'``: plan step 1,
    a place, its lowering segment; ``'hold'`` is the final / padding segment)."""
    rows, _ = _rows(model, info, plans)
    return [[s.label for s in r] for r in rows]


def build_table(model: mujoco.MjModel, info: scene_lib.SceneInfo, plans: Sequence[tuple]) -> dict:
    """Segment table of a suite: dict of arrays with leading shape (num_tasks, max_segments + 1).

    The last segment of every task (and the padding) holds the TCP still with the gripper open.
    """
    rows, lengths = _rows(model, info, plans)
    out = {}
    for f in FIELDS_F:
        out[f] = jnp.asarray(np.array([[getattr(s, f) for s in r] for r in rows], np.float32))
    for f in FIELDS_I:
        out[f] = jnp.asarray(np.array([[getattr(s, f) for s in r] for r in rows], np.int32))
    out["length"] = jnp.asarray(np.array(lengths, np.int32))
    return out


def _yaw_of(xmat):
    r = jnp.reshape(xmat, (3, 3))
    return jnp.arctan2(r[1, 0], r[0, 0])


def _rot_z(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


class Expert:
    """The scripted expert of an env built by :func:`tasks.make_suite_env` (or any Env whose tasks are
    ``plans``' tasks, in order).  ``init(env_state) -> ExpertState`` and
    ``action(expert_state, env_state) -> (action (7,) float32 in [-1, 1], ExpertState)``; both work on one
    env (vmap them) and trace inside the env's jit."""

    def __init__(self, env: Env, plans: Sequence[tuple]):
        if len(plans) != env.num_tasks:
            raise ValueError(f"need one plan per task: {len(plans)} plans for {env.num_tasks} tasks")
        self.env = env
        self.table = build_table(env.mj_model, env.info, plans)
        self.labels = segment_labels(env.mj_model, env.info, plans)
        self._home = jnp.asarray(scene_lib.HOME_POS, jnp.float32) - jnp.array([0.0, 0.0, scene_lib.TCP_OFFSET])
        self._ee_a = jnp.asarray(env.info.ee_act)

    def cmd_tcp(self, data):
        """(3,) the commanded TCP (actuator targets; pitch and roll stay 0)."""
        return self._home + data.ctrl[self._ee_a[:3]]

    def init(self, env_state) -> ExpertState:
        tcp = self.cmd_tcp(env_state.data)
        z = jnp.zeros((3,), jnp.float32)
        return ExpertState(phase=jnp.int32(0), k=jnp.int32(0), start=tcp, grasp=z, grasp_yaw=jnp.float32(0.0))

    def _target(self, seg, es, data):
        body = seg["body"]
        bi = jnp.maximum(body, 0)
        rot = jnp.reshape(data.xmat[bi], (3, 3))
        p_body = data.xpos[bi] + rot @ seg["local"]
        p = jnp.where(body >= 0, p_body, jnp.where(body == WORLD, seg["local"], es.start))
        p = p + seg["woff"] + seg["grasp"] * _rot_z(data.ctrl[self._ee_a[3]]) @ es.grasp
        z = jnp.maximum(p[2], seg["zabs"])  # zabs is a floor (NO_Z: none)
        z = jnp.where(seg["keep_z"] > 0, jnp.maximum(z, es.start[2]), z)
        p = p.at[2].set(z)
        return p, _yaw_of(data.xmat[bi])

    def action(self, es: ExpertState, env_state):
        env, cfg = self.env, self.env.cfg
        data = env_state.data
        task = env_state.task
        seg = {k: v[task, es.phase] for k, v in self.table.items() if k != "length"}
        target, body_yaw = self._target(seg, es, data)
        cmd = self.cmd_tcp(data)
        tcp = data.site_xpos[env.info.tcp_site]
        cmd_yaw = data.ctrl[self._ee_a[3]]
        mode = seg["yaw_mode"]
        want = jnp.where(mode == YAW_ABS, seg["yaw"],
                         jnp.where(mode == YAW_BODY, body_yaw + seg["yaw"], body_yaw + es.grasp_yaw))
        # the jaw is symmetric: body-relative yaws are taken modulo pi, nearest to the current yaw
        sym = cmd_yaw + jnp.mod(want - cmd_yaw + jnp.pi / 2, jnp.pi) - jnp.pi / 2
        want = jnp.where(mode == YAW_ABS, want, sym)
        dyaw = jnp.where(mode == YAW_KEEP, 0.0, _wrap(want - cmd_yaw))
        dpos = jnp.clip((target - cmd) / cfg.pos_scale, -seg["speed"], seg["speed"])
        frac = jnp.where(seg["ramp"] > 0, jnp.clip((es.k + 1) / jnp.maximum(seg["ramp"], 1), 0.0, 1.0), 1.0)
        grip = seg["grip0"] + (seg["grip"] - seg["grip0"]) * frac
        a = jnp.concatenate([dpos, jnp.zeros((2,)), jnp.clip(dyaw / cfg.rot_scale, -1.0, 1.0)[None],
                             grip[None]]).astype(jnp.float32)
        waiting = env_state.t < tasks_lib.WAIT_STEPS
        noop = jnp.zeros((7,), jnp.float32).at[6].set(OPEN)
        a = jnp.where(waiting, noop, a)
        k = es.k + jnp.where(waiting, 0, 1)
        reached = (jnp.linalg.norm(tcp - target) < seg["tol"]) & (k >= seg["min_steps"])
        advance = ~waiting & (reached | (k >= seg["max_steps"]))
        rec = advance & (seg["record"] >= 0)
        rb = jnp.maximum(seg["record"], 0)
        grasp = jnp.where(rec, _rot_z(-cmd_yaw) @ (tcp - data.xpos[rb]), es.grasp)
        grasp_yaw = jnp.where(rec, _wrap(cmd_yaw - _yaw_of(data.xmat[rb])), es.grasp_yaw)
        last = self.table["length"][task] - 1
        phase = jnp.where(advance, jnp.minimum(es.phase + 1, last), es.phase)
        new = ExpertState(phase=phase.astype(jnp.int32), k=jnp.where(advance, 0, k).astype(jnp.int32),
                          start=jnp.where(advance, cmd + a[:3] * cfg.pos_scale, es.start),
                          grasp=grasp, grasp_yaw=grasp_yaw)
        return a, new


def make_expert(env: Env, suite: str, tasks=None) -> Expert:
    """The expert of ``suite``'s tasks on ``env`` (from :func:`tasks.make_suite_env`; ``tasks``:
    the same subset of task names / indices the env was made with, None: all)."""
    suite_tasks = tasks_lib.get_suite(suite)
    return Expert(env, [suite_tasks[i].plan for i in tasks_lib.task_indices_of(suite, tasks)])


def make_rollout(env: Env, expert: Expert, steps: int):
    """Jitted ``(keys (B, 2), tasks (B,) int32) -> (success (B,) bool, final env State, final ExpertState)``:
    B episodes of ``steps`` control steps of the expert (vmapped env and expert, ``lax.scan`` over time);
    success is true if the task was solved at any step (a solved episode is frozen by the env)."""

    def one(key, task):
        st = env.reset(key, task)
        es = expert.init(st)

        def body(carry, _):
            st, es, ok = carry
            a, es = expert.action(es, st)
            st = env.step(st, a)
            return (st, es, ok | st.success), None

        (st, es, ok), _ = jax.lax.scan(body, (st, es, st.success), None, length=steps)
        return ok, st, es

    return jax.jit(jax.vmap(one))


def evaluate(suite: str, seeds: int = 2, cfg=None, task_ids=None, verbose: bool = True) -> dict:
    """Per-task expert success rate over ``seeds`` episodes each (one vmapped batch).

    cfg: EnvConfig (default: 16 px, no wrist view, events off - the expert is privileged).
    Returns {task name: success rate}.
    """
    from .env import EnvConfig

    cfg = EnvConfig(image_size=16, render_wrist=False, events=False) if cfg is None else cfg
    env = tasks_lib.make_suite_env(suite, cfg)
    ex = make_expert(env, suite)
    ids = list(range(env.num_tasks)) if task_ids is None else list(task_ids)
    tasks = np.repeat(np.asarray(ids, np.int32), seeds)
    keys = jax.random.split(jax.random.PRNGKey(0), len(tasks))
    roll = make_rollout(env, ex, tasks_lib.suite_horizon(suite))
    t0 = time.time()
    ok, st, es = roll(keys, jnp.asarray(tasks))
    ok = np.asarray(ok)
    dt = time.time() - t0
    out = {}
    names = [t.name for t in tasks_lib.get_suite(suite)]
    for i in ids:
        out[names[i]] = float(ok[tasks == i].mean())
    if verbose:
        print(f"suite {suite}: {len(tasks)} episodes in {dt:.1f} s (compile included)")
        for i in ids:
            ph = np.asarray(es.phase)[tasks == i]
            print(f"  {i:2d} {names[i]:45s} {out[names[i]] * 100:5.1f} %   final segments "
                  f"{[ex.labels[i][p] for p in ph.tolist()]}")
    return out
