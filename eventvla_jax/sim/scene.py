"""MJCF builder for LIBERO-like tabletop scenes made of MJX-friendly primitives.

Every collision geom is a box, capsule, sphere or plane: these are the types
whose every pairing has an MJX collision function (``mjx.put_model`` raises
for cylinder-box, and ellipsoid-box / cylinder-mesh have no function).  Round
looks (cans, plates, burners) come from *visual-only* cylinders
(``contype = conaffinity = 0``) that never enter collision detection; the
renderer draws them, ``mjx.ray`` skips them.

Frames and units: metres, radians.  The table top is the plane ``z = 0``
(``TABLE_TOP_Z``), the table spans ``|x| <= 0.5, |y| <= 0.6``.  The robot works
from the ``-x`` side; the ``agentview`` camera looks from ``+x`` back at it
(LIBERO's front view).  Fixtures face ``-x`` (towards the robot) at yaw 0.

Collision bit masks (``contype`` / ``conaffinity``) keep the pair list small:

====================  =======  ==================  ========================
role                  contype  conaffinity         touches
====================  =======  ==================  ========================
static scenery (S)    1        0                   free objects
free objects (O)      2        S|O|G|A = 15        everything except handles
gripper (G)           4        A|H = 24            objects, parts, handles
parts (A: drawers,    8        0                   objects, gripper
door)
handles, knobs (H)    16       0                   gripper only
visual only           0        0                   nothing
container hulls       2        S|O|A = 11          all but gripper, handles
(coarse scenes only)
====================  =======  ==================  ========================

The gripper does not touch static scenery (table, cabinet carcass): the env
keeps it inside a workspace box above the table instead.

Body-level exclusions (``build_scene(exclude=...)``, MuJoCo ``<contact><exclude>``,
which MJX drops from its static pair list) cut pairs that can never meet; a
suite computes them from its tasks (``tasks.suite_exclusions``).  Fixtures with
many walls (cabinet, microwave) keep them in a child body ``'<name>/inner'`` and
carry a collision-only ``'<name>/hull'`` box: an object excluded from the inner
body meets the hull instead, one box for every wall.  Drawers keep their floor
and walls in ``'<cabinet>/<drawer>/inner'`` (the front panel stays in the part).
The cabinet's bottom plate and back are drawn only (the closed drawers close the
box), and so are bottle caps and the moka pot's lid knob (the neck's capsule end
and the pot's top close those shapes).

Coarse scenes (opt-in, ``build_scene(hulls=..., detail=...)``; a suite's from
``tasks.coarse_collisions``): each named free container also gets a collision-only
child body ``'<name>/hull'`` (:func:`container_hull`: one box with the same outside
as its open box); every body but the gripper's meets either its walls (objects
that may be put inside: ``detail``) or its hull, never both.  Nothing is welded,
no joint, mass or drawn geom changes.

The robot is a floating Panda-hand-like parallel-jaw gripper: a body with
three slide joints (world x, y, z) and three hinges (yaw about z, then pitch
about the rotated y, then roll about the rotated x), a child ``hand`` body
flipped to point down, and two finger slides.  All eight joints are driven by
position actuators; gravity compensation is on for the whole gripper.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Optional, Sequence

import mujoco
import numpy as np

TABLE_TOP_Z = 0.0
TABLE_HALF = (0.5, 0.6, 0.025)
FLOOR_Z = -0.8

# collision roles -> (contype, conaffinity)
S, O, G, A, H = 1, 2, 4, 8, 16
_ROLE_BITS = {
    "static": (S, 0),
    "object": (O, S | O | G | A),
    "gripper": (G, A | H),
    "part": (A, 0),
    "handle": (H, 0),
    "visual": (0, 0),
    "object_hull": (O, S | O | A),  # a free container's coarse hull: everything an object touches but the gripper
}
HIDDEN_GROUP = 3  # geoms in this group are collision-only: never rendered

# gripper geometry (metres)
FINGER_OPEN = 0.04  # each finger's slide at full opening (8 cm between pads)
FINGER_PAD_HALF = (0.010, 0.006, 0.022)  # pad half sizes (x, y = thickness, z)
PALM_HALF = (0.025, 0.06, 0.02)
FINGER_Z = 0.07  # pad centre below the hand origin (hand-local +z)
TCP_OFFSET = 0.08  # tool-centre point below the hand origin, between the pads
HOME_POS = (-0.15, 0.0, 0.35)  # hand origin at reset (world)
# finger-pad contacts (the pads' priority makes their friction and impedance win): impedance 0.99
# instead of the default 0.9-0.95, else a container held by one wall creeps down and tilts out of the
# pads within seconds (MJX, measured: 6 cm in 5 s at 0.95, 4 mm at 0.99)
PAD_SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)

# physics options measured to hold grasps in MJX (see module docstring of env)
PHYSICS_DT = 0.005

# patterns the renderer draws on geoms whose material carries this prefix
PATTERN_MATERIALS = {"pattern_checker": 1, "pattern_stripes": 2}


@dataclasses.dataclass(frozen=True)
class GeomSpec:
    """One geom of an object, in the object's (or part's) body frame.

    type: 'box' | 'capsule' | 'sphere' | 'cylinder' (cylinder: visual only)
    size: MuJoCo size (box half sizes; capsule/cylinder radius, half length; sphere radius)
    role: collision role, see the module table; None = the body's default
    hidden: collision-only (group 3, not rendered)
    """

    type: str
    size: tuple
    pos: tuple = (0.0, 0.0, 0.0)
    euler: tuple = (0.0, 0.0, 0.0)
    rgba: tuple = (0.5, 0.5, 0.5, 1.0)
    role: Optional[str] = None
    hidden: bool = False
    material: Optional[str] = None
    mass: Optional[float] = None


@dataclasses.dataclass(frozen=True)
class PartSpec:
    """An articulated child body of a fixture (drawer, knob, door) with one joint.

    joint: 'slide' | 'hinge'; axis in the fixture frame; range (lo, hi) metres or radians.
    inner: indices into ``geoms`` that go into a jointless child body ``'<object>/<part>/inner'``
      at the part origin (it moves with the part).  A drawer's floor and walls live there so that a
      suite can exclude them, body by body, from objects that never meet that drawer open
      (``build_scene(exclude=...)``) while every object still collides with the front panel.
    """

    name: str
    joint: str
    axis: tuple
    pos: tuple
    range: tuple
    geoms: tuple
    damping: float = 2.0
    armature: float = 0.01
    inner: tuple = ()


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """A library object.

    kind: 'free' (free joint) or 'fixed' (welded to the world).
    bottom: height of the body origin above its resting surface (m).
    half_extent: approximate half sizes of the body's AABB in its own frame (m).
    regions: named boxes in the body frame, ``name -> (centre(3), half(3))``,
      e.g. a container's inside or a cabinet's top, for task predicates.
      Regions of parts are written ``'<part>/<name>'`` and live in the part frame.
    inner / hull (fixtures): ``inner`` are indices into ``geoms`` that go into a child body
      ``'<name>/inner'`` (the detailed walls), ``hull`` extra collision-only boxes in a child body
      ``'<name>/hull'`` that enclose the fixture and its closed parts.  A free object collides with
      the hull only when the scene excludes it from the inner body (``build_scene(exclude=...)``):
      objects that never enter the fixture then meet one box instead of every wall.
    shell (free containers: bowl, ramekin, basket, tray, mugs): indices into ``geoms`` of the open
      box that a coarse scene (``build_scene(hulls=...)``) also encloses in one collision-only box,
      see :func:`container_hull`.
    """

    name: str
    kind: str
    geoms: tuple
    bottom: float
    half_extent: tuple
    parts: tuple = ()
    regions: tuple = ()  # ((name, centre, half), ...)
    part_regions: tuple = ()  # ((part, name, centre, half), ...)
    inner: tuple = ()
    hull: tuple = ()
    shell: tuple = ()  # free containers: indices into ``geoms`` of the open box (bottom + walls)


def _box(half, pos=(0, 0, 0), rgba=(0.5, 0.5, 0.5, 1), **kw) -> GeomSpec:
    return GeomSpec("box", tuple(half), tuple(pos), rgba=tuple(rgba), **kw)


def _open_box(hx, hy, hz, wall, rgba, base=None, role=None) -> tuple:
    """Bottom + four walls of an open container, bottom resting at z = 0 of the body."""
    base = wall if base is None else base
    g = [_box((hx, hy, base / 2), (0, 0, base / 2), rgba, role=role)]
    zc = hz
    g += [
        _box((wall / 2, hy, hz), (hx - wall / 2, 0, zc), rgba, role=role),
        _box((wall / 2, hy, hz), (-hx + wall / 2, 0, zc), rgba, role=role),
        _box((hx - wall, wall / 2, hz), (0, hy - wall / 2, zc), rgba, role=role),
        _box((hx - wall, wall / 2, hz), (0, -hy + wall / 2, zc), rgba, role=role),
    ]
    return tuple(g)


def _container(name, hx, hy, hz, wall, rgba, round_look=False, mass=None) -> ObjectSpec:
    geoms = list(_open_box(hx, hy, hz, wall, rgba))
    if mass is not None:
        geoms = [dataclasses.replace(g, mass=mass / len(geoms)) for g in geoms]
    inside = ((0.0, 0.0, hz + wall / 2), (hx - wall, hy - wall, hz - wall / 2))
    return ObjectSpec(name, "free", tuple(geoms), 0.0, (hx, hy, hz), regions=(("inside",) + inside,),
                      shell=tuple(range(len(geoms))))


def _can(name, r, hz, rgba, band_rgba, mass) -> ObjectSpec:
    """A can / carton-sized cylinder look: hidden collision box + visual cylinder + band."""
    s = r * 0.92
    g = (
        _box((s, s, hz), (0, 0, hz), rgba, hidden=True, mass=mass),
        GeomSpec("cylinder", (r, hz), (0, 0, hz), rgba=rgba, role="visual", mass=0.0),
        GeomSpec("cylinder", (r * 1.01, hz * 0.35), (0, 0, hz), rgba=band_rgba, role="visual", mass=0.0),
    )
    return ObjectSpec(name, "free", g, 0.0, (r, r, hz))


def _carton(name, hx, hy, hz, rgba, top_rgba, mass) -> ObjectSpec:
    g = (
        _box((hx, hy, hz), (0, 0, hz), rgba, mass=mass),
        _box((hx * 0.7, hy * 0.9, 0.008), (0, 0, 2 * hz + 0.008), top_rgba, role="visual", mass=0.0),
    )
    return ObjectSpec(name, "free", g, 0.0, (hx, hy, hz + 0.008))


def _bottle(name, hx, hz, neck_r, neck_h, rgba, cap_rgba, mass) -> ObjectSpec:
    g = (
        _box((hx, hx, hz), (0, 0, hz), rgba, mass=mass * 0.85),
        GeomSpec("capsule", (neck_r, neck_h), (0, 0, 2 * hz + neck_h), rgba=rgba, mass=mass * 0.1),
        # the cap is drawn only: the neck capsule's round end closes the top for collisions
        GeomSpec("sphere", (neck_r * 1.1,), (0, 0, 2 * hz + 2 * neck_h + neck_r * 0.5), rgba=cap_rgba, role="visual",
                 mass=mass * 0.05),
    )
    return ObjectSpec(name, "free", g, 0.0, (hx, hx, hz + neck_h + neck_r))


def _mug(name, rgba, inner_rgba) -> ObjectSpec:
    hx = hy = 0.035
    hz = 0.04
    w = 0.007
    geoms = list(_open_box(hx, hy, hz, w, rgba))
    geoms = [dataclasses.replace(g, mass=0.05) for g in geoms]
    geoms[0] = dataclasses.replace(geoms[0], rgba=inner_rgba)
    geoms.append(_box((0.006, 0.006, 0.025), (0, -hy - 0.012, hz), rgba, mass=0.02))
    inside = ((0.0, 0.0, hz + w / 2), (hx - w, hy - w, hz - w / 2))
    return ObjectSpec(name, "free", tuple(geoms), 0.0, (hx, hy + 0.018, hz), regions=(("inside",) + inside,),
                      shell=(0, 1, 2, 3, 4))


WOOD = (0.55, 0.36, 0.2, 1.0)
DARK_WOOD = (0.4, 0.25, 0.13, 1.0)
BAR_OUT = 0.08  # m: drawer bar centre in front of the drawer's front panel
METAL = (0.7, 0.72, 0.75, 1.0)
BLACK = (0.08, 0.08, 0.09, 1.0)


def _cabinet() -> ObjectSpec:
    """Wooden cabinet, front at -x, three sliding drawers (top, middle, bottom).

    Collision-wise the carcass is its top and two sides: the bottom plate and the back are drawn
    only (the closed drawers' front panels and back walls close the box; nothing reaches under or
    behind it).  Each drawer is a front panel with a bar handle (part body) and a floor with three
    walls (the part's ``inner`` child body).
    """
    hx, hy, hz, t = 0.13, 0.16, 0.18, 0.012
    c = WOOD
    g = [
        _box((hx, hy, t / 2), (0, 0, 2 * hz - t / 2), c),  # top
        _box((hx, hy, t / 2), (0, 0, t / 2), c, role="visual", mass=0.0),  # bottom (drawn only)
        _box((hx, t / 2, hz), (0, hy - t / 2, hz), c),  # sides
        _box((hx, t / 2, hz), (0, -hy + t / 2, hz), c),
        _box((t / 2, hy, hz), (hx - t / 2, 0, hz), c, role="visual", mass=0.0),  # back (drawn only)
    ]
    dh = (2 * hz - 2 * t) / 3  # drawer slot height
    parts, pregions = [], []
    for i, label in enumerate(("top", "middle", "bottom")):
        zc = 2 * hz - t - dh * (i + 0.5)
        if i < 2:  # divider below this slot
            g.append(_box((hx - t, hy - t, t / 4), (0, 0, zc - dh / 2), c, role="visual", mass=0.0))
        dx, dy, dz, w = hx - t, hy - t - 0.004, dh / 2 - 0.006, 0.008
        dg = [
            _box((dx, dy, w / 2), (0, 0, -dz + w / 2), DARK_WOOD, role="part"),  # floor (inner)
            _box((w / 2, dy, dz), (-dx + w / 2, 0, 0), c, role="part"),  # front panel
            _box((w / 2, dy, dz), (dx - w / 2, 0, 0), DARK_WOOD, role="part"),  # back (inner)
            _box((dx, w / 2, dz), (0, dy - w / 2, 0), DARK_WOOD, role="part"),  # sides (inner)
            _box((dx, w / 2, dz), (0, -dy + w / 2, 0), DARK_WOOD, role="part"),
            # a 16 cm bar BAR_OUT in front of the panel on two standoffs 14 cm apart: the gripper, yaw 0,
            # fingers closed, fits behind the bar (the palm, 5 x 12 cm, between the standoffs) and hooks it
            _box((0.006, 0.08, 0.006), (-dx - BAR_OUT, 0, 0.0), METAL, role="handle"),
            _box((BAR_OUT / 2, 0.004, 0.004), (-dx - BAR_OUT / 2, 0.07, 0.0), METAL, role="visual", mass=0.0),
            _box((BAR_OUT / 2, 0.004, 0.004), (-dx - BAR_OUT / 2, -0.07, 0.0), METAL, role="visual", mass=0.0),
        ]
        parts.append(PartSpec(f"drawer_{label}", "slide", (1, 0, 0), (0.0, 0.0, zc), (-0.18, 0.0), tuple(dg), damping=5.0,
                              inner=(0, 2, 3, 4)))
        pregions.append((f"drawer_{label}", "inside", (0.0, 0.0, -dz + w + (dz - w) / 2 + 0.004), (dx - w, dy - w, (dz - w) / 2 + 0.004)))
    regions = (("top", (0.0, 0.0, 2 * hz + 0.01), (hx, hy, 0.01)),)
    hull = (_box((hx, hy, hz), (0, 0, hz), c, role="static", hidden=True, mass=0.0),)  # front at the carcass front
    return ObjectSpec("wooden_cabinet", "fixed", tuple(g), 0.0, (hx, hy, hz), tuple(parts), regions, tuple(pregions),
                      inner=(0, 2, 3), hull=hull)


def _stove() -> ObjectSpec:
    """Flat stove: a low box, a burner (visual disc that lights up with the knob) and a knob lever."""
    hx, hy, hz = 0.12, 0.16, 0.02
    g = (
        _box((hx, hy, hz), (0, 0, hz), (0.15, 0.15, 0.17, 1)),
        GeomSpec("cylinder", (0.07, 0.003), (0.0, 0.03, 2 * hz + 0.003), rgba=(0.25, 0.25, 0.27, 1.0), role="visual", mass=0.0),
    )
    knob = PartSpec(
        "knob", "hinge", (0, 0, 1), (-hx + 0.04, -hy + 0.04, 2 * hz), (0.0, 1.6),
        (
            GeomSpec("cylinder", (0.018, 0.008), (0, 0, 0.008), rgba=METAL, role="visual", mass=0.02),
            _box((0.022, 0.005, 0.01), (-0.008, 0, 0.022), (0.8, 0.1, 0.1, 1), role="handle", mass=0.01),
        ),
        damping=0.05, armature=0.001,
    )
    regions = (("burner", (0.0, 0.03, 2 * hz + 0.02), (0.07, 0.07, 0.02)),)
    return ObjectSpec("flat_stove", "fixed", g, 0.0, (hx, hy, hz), (knob,), regions)


# the burner geom of the stove changes colour with the knob angle (see render.py)
BURNER_OFF_ON = ((0.25, 0.25, 0.27), (0.95, 0.3, 0.05))


def _microwave() -> ObjectSpec:
    """Microwave, opening at -x, door hinged on its +y edge, handle on the -y side."""
    hx, hy, hz, t = 0.11, 0.15, 0.1, 0.01
    c = (0.85, 0.85, 0.87, 1.0)
    g = (
        _box((hx, hy, t / 2), (0, 0, t / 2), c),
        _box((hx, hy, t / 2), (0, 0, 2 * hz - t / 2), c),
        _box((hx, t / 2, hz), (0, hy - t / 2, hz), c),
        _box((hx, t / 2, hz), (0, -hy + t / 2, hz), c),
        _box((t / 2, hy, hz), (hx - t / 2, 0, hz), c),
    )
    door = PartSpec(
        "door", "hinge", (0, 0, 1), (-hx - 0.006, hy, hz), (-1.9, 0.0),
        (
            _box((0.006, hy, hz), (0, -hy, 0), (0.15, 0.15, 0.18, 1), role="part", mass=0.3),
            # vertical bar 2.3 cm in front of the door (room for a finger pad behind it)
            _box((0.006, 0.008, hz * 0.6), (-0.035, -2 * hy + 0.025, 0), METAL, role="handle", mass=0.02),
            _box((0.015, 0.004, 0.004), (-0.018, -2 * hy + 0.025, hz * 0.5), METAL, role="visual", mass=0.0),
            _box((0.015, 0.004, 0.004), (-0.018, -2 * hy + 0.025, -hz * 0.5), METAL, role="visual", mass=0.0),
        ),
        damping=0.5,
    )
    regions = (("inside", (0.0, 0.0, hz), (hx - t, hy - t, hz - t)),)
    hull = (_box((hx + 0.006, hy, hz), (-0.006, 0, hz), c, role="static", hidden=True, mass=0.0),)  # + the closed door
    return ObjectSpec("microwave", "fixed", g, 0.0, (hx, hy, hz), (door,), regions, inner=(0, 1, 2, 3, 4), hull=hull)


def _wine_rack() -> ObjectSpec:
    """A base plate with a slot framed by four posts: a bottle stands in the slot."""
    c = DARK_WOOD
    g = [_box((0.08, 0.08, 0.01), (0, 0, 0.01), c)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            g.append(GeomSpec("capsule", (0.008, 0.05), (sx * 0.05, sy * 0.05, 0.07), rgba=c))
    g.append(_box((0.065, 0.065, 0.006), (0, 0, 0.12), c, role="visual", mass=0.0))
    regions = (("slot", (0.0, 0.0, 0.06), (0.04, 0.04, 0.05)),)
    return ObjectSpec("wine_rack", "fixed", tuple(g), 0.0, (0.08, 0.08, 0.12), regions=regions)


def _moka_pot() -> ObjectSpec:
    c = (0.6, 0.6, 0.62, 1.0)
    g = (
        _box((0.035, 0.035, 0.035), (0, 0, 0.035), c, mass=0.15),
        _box((0.03, 0.03, 0.03), (0, 0, 0.1), c, mass=0.1),
        GeomSpec("capsule", (0.007, 0.025), (0, -0.045, 0.08), rgba=BLACK, mass=0.02),
        GeomSpec("sphere", (0.012,), (0, 0, 0.135), rgba=BLACK, role="visual", mass=0.01),  # lid knob: drawn only
    )
    return ObjectSpec("moka_pot", "free", g, 0.0, (0.035, 0.052, 0.075))


def _library() -> dict:
    lib = {
        "black_bowl": _container("black_bowl", 0.06, 0.06, 0.025, 0.008, (0.1, 0.1, 0.1, 1), mass=0.15),
        "ramekin": _container("ramekin", 0.04, 0.04, 0.02, 0.007, (0.95, 0.93, 0.88, 1), mass=0.1),
        "basket": _container("basket", 0.12, 0.09, 0.05, 0.01, (0.72, 0.55, 0.3, 1), mass=0.4),
        "tray": _container("tray", 0.12, 0.09, 0.012, 0.008, (0.3, 0.45, 0.65, 1), mass=0.3),
        "plate": ObjectSpec(
            "plate", "free",
            (
                _box((0.075, 0.075, 0.005), (0, 0, 0.005), (0.95, 0.95, 0.95, 1), hidden=True, mass=0.2),
                GeomSpec("cylinder", (0.085, 0.005), (0, 0, 0.005), rgba=(0.95, 0.95, 0.95, 1), role="visual", mass=0.0),
                GeomSpec("cylinder", (0.05, 0.0052), (0, 0, 0.005), rgba=(0.85, 0.88, 0.9, 1), role="visual", mass=0.0),
            ),
            0.0, (0.085, 0.085, 0.005),
            regions=(("top", (0.0, 0.0, 0.02), (0.075, 0.075, 0.015)),),
        ),
        "alphabet_soup": _can("alphabet_soup", 0.033, 0.05, (0.85, 0.15, 0.12, 1), (0.95, 0.92, 0.85, 1), 0.12),
        "tomato_sauce": _can("tomato_sauce", 0.033, 0.045, (0.9, 0.35, 0.1, 1), (0.2, 0.55, 0.2, 1), 0.12),
        "cream_cheese": _carton("cream_cheese", 0.036, 0.026, 0.016, (0.75, 0.8, 0.9, 1), (0.3, 0.4, 0.8, 1), 0.08),
        "butter": _carton("butter", 0.045, 0.025, 0.018, (0.95, 0.85, 0.35, 1), (0.9, 0.9, 0.9, 1), 0.08),
        "chocolate_pudding": _carton("chocolate_pudding", 0.045, 0.03, 0.02, (0.4, 0.22, 0.1, 1), (0.9, 0.8, 0.6, 1), 0.08),
        "cookie_box": _carton("cookie_box", 0.08, 0.045, 0.022, (0.9, 0.75, 0.45, 1), (0.6, 0.2, 0.15, 1), 0.15),
        "milk": _carton("milk", 0.033, 0.033, 0.08, (0.97, 0.97, 0.97, 1), (0.2, 0.4, 0.9, 1), 0.2),
        "orange_juice": _carton("orange_juice", 0.033, 0.033, 0.08, (1.0, 0.6, 0.1, 1), (0.2, 0.7, 0.2, 1), 0.2),
        "ketchup": _bottle("ketchup", 0.025, 0.06, 0.01, 0.015, (0.8, 0.05, 0.05, 1), (0.95, 0.95, 0.95, 1), 0.15),
        "salad_dressing": _bottle("salad_dressing", 0.025, 0.065, 0.01, 0.015, (0.5, 0.7, 0.3, 1), (0.95, 0.95, 0.9, 1), 0.15),
        "bbq_sauce": _bottle("bbq_sauce", 0.025, 0.06, 0.01, 0.015, (0.35, 0.15, 0.08, 1), (0.1, 0.1, 0.1, 1), 0.15),
        "wine_bottle": _bottle("wine_bottle", 0.028, 0.07, 0.012, 0.04, (0.1, 0.3, 0.12, 1), (0.5, 0.1, 0.15, 1), 0.3),
        "mug_red": _mug("mug_red", (0.8, 0.15, 0.15, 1), (0.9, 0.9, 0.9, 1)),
        "mug_white": _mug("mug_white", (0.95, 0.95, 0.95, 1), (0.85, 0.85, 0.85, 1)),
        "mug_yellow_white": _mug("mug_yellow_white", (0.95, 0.85, 0.2, 1), (0.97, 0.97, 0.97, 1)),
        "moka_pot": _moka_pot(),
        "wooden_cabinet": _cabinet(),
        "flat_stove": _stove(),
        "microwave": _microwave(),
        "wine_rack": _wine_rack(),
        "cube": ObjectSpec("cube", "free", (_box((0.02, 0.02, 0.02), (0, 0, 0.02), (0.2, 0.7, 0.3, 1), mass=0.1),), 0.0, (0.02, 0.02, 0.02)),
    }
    return lib


OBJECTS: Mapping[str, ObjectSpec] = _library()


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where an object starts: (x, y) on the table (z from its resting height + dz), yaw (rad)."""

    x: float
    y: float
    yaw: float = 0.0
    dz: float = 0.0


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """Ids and addresses of a built scene (host-side constants; all ints are numpy ints).

    objects: names in build order.  For each object name:
      body_id[name], geom_ids[name] (tuple), and for free objects
      qpos_adr[name] (start of 7 qpos: pos 3, quat wxyz 4) and dof_adr[name] (6 dofs).
    parts: '<object>/<part>' -> (body_id, joint qpos adr, dof adr, (lo, hi)).
    regions: '<object>/<region>' or '<object>/<part>/<region>' -> (body_id, centre(3), half(3)),
      boxes in that body's frame.
    half_extent[name]: object AABB half sizes in its body frame; bottom[name]: origin height above its base.
    ee_qpos_adr: (6,) qpos adrs of x, y, z, yaw, pitch, roll; finger_qpos_adr: (2,).
    ee_act: (6,) actuator ids; finger_act: (2,).
    hand_body, ee_base_body: body ids; tcp_site: site id between the finger pads.
    table_geom: the patterned table top geom id.
    burner_geom / knob_qpos_adr: the stove burner geom and the knob angle that lights it (-1 if absent).
    ee_low / ee_high: (6,) joint ranges of the end-effector joints (m, rad).
    """

    objects: tuple
    body_id: Mapping[str, int]
    geom_ids: Mapping[str, tuple]
    qpos_adr: Mapping[str, int]
    dof_adr: Mapping[str, int]
    parts: Mapping[str, tuple]
    regions: Mapping[str, tuple]
    half_extent: Mapping[str, tuple]
    bottom: Mapping[str, float]
    ee_qpos_adr: np.ndarray
    finger_qpos_adr: np.ndarray
    ee_act: np.ndarray
    finger_act: np.ndarray
    hand_body: int
    ee_base_body: int
    tcp_site: int
    table_geom: int
    burner_geom: int
    knob_qpos_adr: int
    ee_low: np.ndarray
    ee_high: np.ndarray


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _geom_xml(g: GeomSpec, default_role: str, name: str) -> str:
    role = g.role or default_role
    ct, ca = _ROLE_BITS[role]
    if g.type == "cylinder" and (ct or ca):
        raise ValueError(f"geom {name}: cylinders must be visual-only (MJX lacks cylinder-box collisions)")
    if g.type not in ("box", "capsule", "sphere", "cylinder"):
        raise ValueError(f"geom {name}: type {g.type!r} not in box/capsule/sphere/cylinder")
    group = HIDDEN_GROUP if g.hidden else (1 if role == "visual" else 0)
    attrs = [
        f'name="{name}"', f'type="{g.type}"', f'size="{_fmt(g.size)}"', f'pos="{_fmt(g.pos)}"',
        f'euler="{_fmt(g.euler)}"', f'rgba="{_fmt(g.rgba)}"', f'contype="{ct}"', f'conaffinity="{ca}"',
        f'group="{group}"',
    ]
    if g.material:
        attrs.append(f'material="{g.material}"')
    if g.mass is not None:
        attrs.append(f'mass="{g.mass:.6g}"')
    elif role == "visual":
        attrs.append('mass="0"')
    return "<geom " + " ".join(attrs) + "/>"


def _quat_yaw(yaw: float) -> tuple:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _lookat_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> str:
    pos, target, up = (np.asarray(v, float) for v in (pos, target, up))
    z = pos - target
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return _fmt(np.concatenate([x, y]))


AGENTVIEW_POS = (0.7, 0.0, 0.62)
AGENTVIEW_TARGET = (-0.1, 0.0, 0.0)
AGENTVIEW_FOVY = 45.0
WRIST_FOVY = 75.0

EE_LOW = (-0.45, -0.5, 0.09, -math.pi, -1.2, -1.2)
EE_HIGH = (0.45, 0.5, 0.7, math.pi, 1.2, 1.2)  # hand origin; z: room to put a bottle onto the cabinet


def _gripper_xml() -> str:
    hx, hy, hz = HOME_POS
    names = ("x", "y", "z", "yaw", "pitch", "roll")
    axes = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0))
    joints = []
    for i, (n, ax) in enumerate(zip(names, axes)):
        typ = "slide" if i < 3 else "hinge"
        lo, hi = EE_LOW[i] - (hx, hy, hz)[i] if i < 3 else EE_LOW[i], EE_HIGH[i] - (hx, hy, hz)[i] if i < 3 else EE_HIGH[i]
        damp, arm = (120.0, 0.0) if i < 3 else (1.5, 0.01)
        joints.append(
            f'<joint name="ee_{n}" type="{typ}" axis="{_fmt(ax)}" range="{lo:.6g} {hi:.6g}" limited="true" '
            f'damping="{damp}" armature="{arm}"/>'
        )
    ph = PALM_HALF
    px, py, pz = FINGER_PAD_HALF
    finger = lambda side: (  # noqa: E731
        f'<body name="finger_{side}" pos="0 {0 if side == "left" else 0} 0" gravcomp="1">'
        f'<joint name="finger_{side}" type="slide" axis="0 {1 if side == "left" else -1} 0" range="0 {FINGER_OPEN}" '
        f'limited="true" damping="10" armature="0.05"/>'
        f'<geom name="finger_{side}_pad" type="box" size="{px} {py} {pz}" pos="0 {(1 if side == "left" else -1) * (py + 0.0005)} {FINGER_Z}" '
        f'rgba="0.9 0.9 0.92 1" contype="{G}" conaffinity="{A | H}" mass="0.05" friction="1.5 0.005 0.0001" '
        f'solimp="{_fmt(PAD_SOLIMP)}" priority="1"/>'
        f'<geom name="finger_{side}_link" type="box" size="{px} {py} 0.02" pos="0 {(1 if side == "left" else -1) * (py + 0.0005)} {FINGER_Z - pz - 0.02}" '
        f'rgba="0.85 0.85 0.87 1" contype="0" conaffinity="0" group="1" mass="0"/>'
        f"</body>"
    )
    return (
        f'<body name="ee_base" pos="{_fmt(HOME_POS)}" gravcomp="1">'
        '<inertial pos="0 0 0" mass="0.2" diaginertia="0.001 0.001 0.001"/>'
        + "".join(joints)
        + '<body name="hand" euler="3.14159265358979 0 0" gravcomp="1">'
        f'<geom name="palm" type="box" size="{_fmt(ph)}" pos="0 0 0" rgba="0.92 0.92 0.94 1" contype="{G}" conaffinity="{A | H}" mass="0.6"/>'
        '<geom name="hand_cam_housing" type="box" size="0.012 0.02 0.012" pos="0.04 0 0.012" rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0" group="1" mass="0"/>'
        f'<site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.005"/>'
        f'<camera name="wrist" pos="0.045 0 0.03" xyaxes="0 1 0 0.966 0 0.259" fovy="{WRIST_FOVY}"/>'
        + finger("left") + finger("right")
        + "</body></body>"
    )


def _actuators_xml() -> str:
    names = ("x", "y", "z", "yaw", "pitch", "roll")
    out = []
    for i, n in enumerate(names):
        kp, fr = (2500.0, 150.0) if i < 3 else (40.0, 15.0)
        out.append(f'<position name="act_{n}" joint="ee_{n}" kp="{kp}" forcerange="{-fr} {fr}" ctrlrange="-10 10"/>')
    for side in ("left", "right"):
        out.append(
            f'<position name="act_finger_{side}" joint="finger_{side}" kp="800" forcerange="-25 25" ctrlrange="-0.01 {FINGER_OPEN}"/>'
        )
    return "<actuator>" + "".join(out) + "</actuator>"


def _auto_place(names: Sequence[str], layout: Mapping[str, Placement]) -> dict:
    out = dict(layout)
    free = [n for n in names if n not in layout]
    for i, n in enumerate(free):
        out[n] = Placement(0.3 - 0.12 * (i // 5), -0.4 + 0.2 * (i % 5))
    return out


GRIPPER_BODIES = ("hand", "finger_left", "finger_right")  # the gripper's bodies with colliding geoms


def container_hull(name: str) -> tuple:
    """Collision-only geoms of a free container's coarse hull (metres, body frame): one box, the
    bounding box of its open box ``shell`` (the same outside: bottom and wall faces, open top closed
    at the rim), plus copies of its other colliding geoms (a mug's handle).  All hidden, massless,
    role ``'object_hull'`` (no gripper contact: grasps keep the real walls)."""
    spec = OBJECTS.get(name)
    if spec is None or spec.kind != "free" or not spec.shell:
        valid = sorted(n for n, o in OBJECTS.items() if o.kind == "free" and o.shell)
        raise ValueError(f"{name!r} is not a free container with a shell; valid: {valid}")
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i in spec.shell:
        g = spec.geoms[i]
        if g.type != "box" or any(g.euler):
            raise ValueError(f"{name}: shell geom {i} must be an axis-aligned box, got {g.type} euler {g.euler}")
        lo = np.minimum(lo, np.subtract(g.pos, g.size))
        hi = np.maximum(hi, np.add(g.pos, g.size))
    rgba = spec.geoms[spec.shell[0]].rgba
    out = [_box(tuple((hi - lo) / 2), tuple((hi + lo) / 2), rgba, role="object_hull", hidden=True, mass=0.0)]
    for i, g in enumerate(spec.geoms):
        if i not in spec.shell and g.role != "visual" and g.type != "cylinder":
            out.append(dataclasses.replace(g, role="object_hull", hidden=True, mass=0.0))
    return tuple(out)


def body_names(object_names: Sequence[str], hulls: Sequence[str] = ()) -> list:
    """Names of the bodies :func:`scene_xml` makes for these objects: each object, its
    ``'<object>/inner'`` and ``'<object>/hull'`` bodies (fixtures that have them; free containers
    named in ``hulls``), its parts ``'<object>/<part>'`` and their inner bodies ``'<object>/<part>/inner'``."""
    out = []
    for n in object_names:
        spec = OBJECTS[n]
        out.append(n)
        out += [f"{n}/inner"] * bool(spec.inner) + [f"{n}/hull"] * bool(spec.hull or n in hulls)
        for p in spec.parts:
            out.append(f"{n}/{p.name}")
            if p.inner:
                out.append(f"{n}/{p.name}/inner")
    return out


def _check_hulls(names: Sequence[str], hulls, detail) -> tuple:
    """Validated (hulls tuple, detail set of (container, object) tuples)."""
    if isinstance(hulls, str) or not all(isinstance(h, str) for h in hulls):
        raise ValueError(f"hulls must be a sequence of object names, got {hulls!r}")
    hulls = tuple(hulls)
    for h in hulls:
        if h not in names:
            raise ValueError(f"hulls names {h!r}, not an object of the scene {list(names)}")
        container_hull(h)  # raises for objects without a shell
    if len(set(hulls)) != len(hulls):
        raise ValueError(f"hulls must be unique, got {hulls}")
    free = {n for n in names if OBJECTS[n].kind == "free"}
    out = set()
    for pair in detail:
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and pair[0] in hulls and pair[1] in free
                and pair[0] != pair[1]):
            raise ValueError(f"detail entries must be (container in hulls, other free object) pairs, got {pair!r}; "
                             f"hulls {hulls}, free objects {sorted(free)}")
        out.add(tuple(pair))
    if out and not hulls:
        raise ValueError("detail needs hulls")
    return hulls, out


def _hull_pairs(names: Sequence[str], given: set, hulls: tuple, detail: set) -> list:
    """Extra exclusions of a coarse scene: every non-gripper body ``y`` meets exactly one of a
    hulled container ``c``'s two bodies: ``c`` (its walls) when ``(c, owner of y)`` is in ``detail``,
    else ``'c/hull'``; neither when ``(c, y)`` is already excluded (``given``).  The gripper keeps
    the walls through the collision bits (the hull's role ignores it)."""
    base = {f"{c}/hull": c for c in hulls}
    bodies = ["world"] + body_names(names, hulls)
    out = []
    for c in hulls:
        ch = f"{c}/hull"
        for y in bodies:
            if y in (c, ch):
                continue
            yb = base.get(y, y)
            if frozenset((c, yb)) in given:
                out += [(ch, y)] + [(c, y)] * (y != yb)
            elif (c, yb) in detail:
                out.append((ch, y))
            else:
                out.append((c, y))
    return out


def _exclude_xml(names: Sequence[str], exclude, hulls=(), detail=()) -> str:
    """``<contact>`` block: the requested exclusions, plus (free object, hull) for every free object
    that is not excluded from that fixture's inner body, plus the hulled containers' exclusions
    (:func:`_hull_pairs`)."""
    hulls, detail = _check_hulls(names, hulls, detail)
    valid = set(body_names(names, hulls)) | set(GRIPPER_BODIES) | {"world"}
    pairs = []
    for pair in exclude:
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and all(isinstance(b, str) for b in pair)):
            raise ValueError(f"exclude entries must be (body, body) name pairs, got {pair!r}")
        bad = [b for b in pair if b not in valid]
        if bad:
            raise ValueError(f"exclude names unknown bodies {bad}; valid: {sorted(valid)}")
        if pair[0] == pair[1]:
            raise ValueError(f"exclude pair {tuple(pair)!r}: a body never collides with itself")
        pairs.append(tuple(pair))
    given = {frozenset(p) for p in pairs}
    for f in names:
        if not OBJECTS[f].hull:
            continue
        for o in names:
            if OBJECTS[o].kind == "free" and frozenset((o, f"{f}/inner")) not in given:
                pairs.append((o, f"{f}/hull"))
    if hulls:
        given = {frozenset(p) for p in pairs}
        pairs += [p for p in dict.fromkeys(_hull_pairs(names, given, hulls, detail)) if frozenset(p) not in given]
    rows = "".join(f'<exclude body1="{a}" body2="{b}"/>' for a, b in pairs)
    return f"<contact>{rows}</contact>" if rows else ""


def scene_xml(object_names: Sequence[str], layout: Optional[Mapping[str, Placement]] = None,
              *, max_geom_pairs: int = -1, max_contact_points: int = -1, exclude=(), hulls=(), detail=()) -> str:
    """MJCF text of a scene with the given library objects (see :func:`build_scene`)."""
    names = list(object_names)
    unknown = [n for n in names if n not in OBJECTS]
    if unknown:
        raise ValueError(f"unknown objects {unknown}; valid: {sorted(OBJECTS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"object names must be unique, got {names}")
    contact = _exclude_xml(names, exclude, hulls, detail)
    layout = dict(layout or {})
    extra = [k for k in layout if k not in names]
    if extra:
        raise ValueError(f"layout names objects not in the scene: {extra}")
    layout = _auto_place(names, layout)
    tx, ty, tz = TABLE_HALF
    bodies = []
    for n in names:
        spec, pl = OBJECTS[n], layout[n]
        if not isinstance(pl, Placement):
            raise ValueError(f"layout[{n!r}] must be a Placement, got {type(pl).__name__}")
        z = TABLE_TOP_Z + spec.bottom + pl.dz + (0.002 if spec.kind == "free" else 0.0)
        role = "object" if spec.kind == "free" else "static"
        inner = []
        if spec.kind == "free":
            inner.append(f'<freejoint name="{n}_free"/>')
        inner += [_geom_xml(g, role, f"{n}_g{i}") for i, g in enumerate(spec.geoms) if i not in spec.inner]
        if spec.inner:
            inner.append(f'<body name="{n}/inner">'
                         + "".join(_geom_xml(spec.geoms[i], role, f"{n}_g{i}") for i in spec.inner) + "</body>")
        if spec.hull:
            inner.append(f'<body name="{n}/hull">'
                         + "".join(_geom_xml(g, "static", f"{n}_hull{i}") for i, g in enumerate(spec.hull)) + "</body>")
        if n in hulls:
            inner.append(f'<body name="{n}/hull">'
                         + "".join(_geom_xml(g, "object_hull", f"{n}_hull{i}") for i, g in enumerate(container_hull(n)))
                         + "</body>")
        for p in spec.parts:
            own = "".join(_geom_xml(g, "part", f"{n}_{p.name}_g{i}") for i, g in enumerate(p.geoms) if i not in p.inner)
            sub = "".join(_geom_xml(g, "part", f"{n}_{p.name}_g{i}") for i, g in enumerate(p.geoms) if i in p.inner)
            if sub:
                sub = f'<body name="{n}/{p.name}/inner">{sub}</body>'
            inner.append(
                f'<body name="{n}/{p.name}" pos="{_fmt(p.pos)}">'
                f'<joint name="{n}/{p.name}" type="{p.joint}" axis="{_fmt(p.axis)}" range="{p.range[0]:.6g} {p.range[1]:.6g}" '
                f'limited="true" damping="{p.damping}" armature="{p.armature}"/>'
                + own + sub + "</body>"
            )
        bodies.append(f'<body name="{n}" pos="{pl.x:.6g} {pl.y:.6g} {z:.6g}" quat="{_fmt(_quat_yaw(pl.yaw))}">' + "".join(inner) + "</body>")
    legs = "".join(
        f'<geom type="box" size="0.025 0.025 {(TABLE_TOP_Z - FLOOR_Z) / 2 - tz:.6g}" pos="{sx * (tx - 0.05)} {sy * (ty - 0.05)} {(FLOOR_Z + TABLE_TOP_Z - 2 * tz) / 2:.6g}" '
        f'rgba="0.35 0.25 0.18 1" contype="0" conaffinity="0" group="1"/>'
        for sx in (-1, 1) for sy in (-1, 1)
    )
    numerics = ""
    if max_geom_pairs > 0:
        numerics += f'<numeric name="max_geom_pairs" data="{int(max_geom_pairs)}"/>'
    if max_contact_points > 0:
        numerics += f'<numeric name="max_contact_points" data="{int(max_contact_points)}"/>'
    return (
        '<mujoco model="eventvla_tabletop"><compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{PHYSICS_DT}" integrator="implicitfast" solver="Newton" iterations="4" ls_iterations="8" '
        'cone="pyramidal" gravity="0 0 -9.81"><flag eulerdamp="disable"/></option>'
        '<default><geom condim="3" friction="1 0.005 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001"/></default>'
        + numerics
        + '<asset><material name="pattern_checker_table" rgba="0.78 0.62 0.45 1"/>'
        '<material name="pattern_stripes_floor" rgba="0.45 0.45 0.48 1"/></asset>'
        "<worldbody>"
        '<light name="sun" directional="true" pos="0 0 2" dir="0.3 0.2 -1"/>'
        f'<camera name="agentview" pos="{_fmt(AGENTVIEW_POS)}" xyaxes="{_lookat_xyaxes(AGENTVIEW_POS, AGENTVIEW_TARGET)}" fovy="{AGENTVIEW_FOVY}"/>'
        f'<geom name="floor" type="plane" size="3 3 0.1" pos="0 0 {FLOOR_Z}" material="pattern_stripes_floor" '
        f'rgba="0.45 0.45 0.48 1" contype="{S}" conaffinity="0"/>'
        f'<geom name="table" type="box" size="{tx} {ty} {tz}" pos="0 0 {TABLE_TOP_Z - tz}" material="pattern_checker_table" '
        f'rgba="0.78 0.62 0.45 1" contype="{S}" conaffinity="0"/>'
        + legs
        + _gripper_xml()
        + "".join(bodies)
        + "</worldbody>"
        + contact
        + _actuators_xml()
        + "</mujoco>"
    )


def build_scene(object_names: Sequence[str], layout: Optional[Mapping[str, Placement]] = None,
                *, max_geom_pairs: int = -1, max_contact_points: int = -1, exclude=(), hulls=(), detail=()):
    """Compile a scene: the table, the gripper and the named library objects.

    object_names: keys of :data:`OBJECTS`; layout: name -> :class:`Placement`
    (objects without one are put on a grid at the far side of the table).
    max_geom_pairs / max_contact_points: MJX's optional broad-phase caps (-1 = off).
    exclude: (body, body) name pairs (see :func:`body_names`) that never collide: MuJoCo
    ``<contact><exclude>``, which MJX drops from its static pair list; besides :func:`body_names`,
    ``'world'`` (table and floor) and the gripper's :data:`GRIPPER_BODIES` may be named.
    hulls (opt-in coarse collisions, default none): free containers (objects with a ``shell``) that
    get a collision-only child body ``'<name>/hull'`` (:func:`container_hull`, hidden, massless).
    Every body but the gripper's then meets either the container's walls or its hull, never both:
    the walls for the free objects ``x`` with ``(name, x)`` in ``detail`` (they may enter it), the
    hull for everything else (table, floor, fixtures, other objects); the gripper keeps the walls.
    Returns (mujoco.MjModel, SceneInfo).
    """
    xml = scene_xml(object_names, layout, max_geom_pairs=max_geom_pairs, max_contact_points=max_contact_points,
                    exclude=exclude, hulls=hulls, detail=detail)
    m = mujoco.MjModel.from_xml_string(xml)
    return m, scene_info(m, list(object_names))


def _id(m, obj, name) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    if i < 0:
        raise ValueError(f"{name!r} not found in the model")
    return int(i)


def scene_info(m: mujoco.MjModel, object_names: Sequence[str]) -> SceneInfo:
    """Collect ids/addresses of a model built by :func:`scene_xml` (see :class:`SceneInfo`)."""
    B, J, GE = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_GEOM
    body_id, geom_ids, qpos_adr, dof_adr, parts, regions, half, bottom = {}, {}, {}, {}, {}, {}, {}, {}
    burner, knob = -1, -1
    for n in object_names:
        spec = OBJECTS[n]
        b = _id(m, B, n)
        body_id[n] = b
        geom_ids[n] = tuple(_id(m, GE, f"{n}_g{i}") for i in range(len(spec.geoms)))
        if spec.kind == "free":
            j = _id(m, J, f"{n}_free")
            qpos_adr[n], dof_adr[n] = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
        for p in spec.parts:
            j = _id(m, J, f"{n}/{p.name}")
            parts[f"{n}/{p.name}"] = (_id(m, B, f"{n}/{p.name}"), int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]), tuple(p.range))
        for rn, c, h in spec.regions:
            regions[f"{n}/{rn}"] = (b, tuple(c), tuple(h))
        for pn, rn, c, h in spec.part_regions:
            regions[f"{n}/{pn}/{rn}"] = (_id(m, B, f"{n}/{pn}"), tuple(c), tuple(h))
        half[n], bottom[n] = tuple(spec.half_extent), float(spec.bottom)
        if n == "flat_stove":
            burner = _id(m, GE, "flat_stove_g1")
            knob = parts["flat_stove/knob"][1]
    ee = [_id(m, J, f"ee_{k}") for k in ("x", "y", "z", "yaw", "pitch", "roll")]
    fj = [_id(m, J, f"finger_{s}") for s in ("left", "right")]
    A_ = mujoco.mjtObj.mjOBJ_ACTUATOR
    return SceneInfo(
        objects=tuple(object_names), body_id=body_id, geom_ids=geom_ids, qpos_adr=qpos_adr, dof_adr=dof_adr,
        parts=parts, regions=regions, half_extent=half, bottom=bottom,
        ee_qpos_adr=np.array([m.jnt_qposadr[j] for j in ee], np.int32),
        finger_qpos_adr=np.array([m.jnt_qposadr[j] for j in fj], np.int32),
        ee_act=np.array([_id(m, A_, f"act_{k}") for k in ("x", "y", "z", "yaw", "pitch", "roll")], np.int32),
        finger_act=np.array([_id(m, A_, f"act_finger_{s}") for s in ("left", "right")], np.int32),
        hand_body=_id(m, B, "hand"), ee_base_body=_id(m, B, "ee_base"),
        tcp_site=_id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp"), table_geom=_id(m, GE, "table"),
        burner_geom=burner, knob_qpos_adr=knob,
        ee_low=np.array(EE_LOW, np.float32), ee_high=np.array(EE_HIGH, np.float32),
    )


def collision_pairs_without_function(m: mujoco.MjModel) -> list:
    """Geom-id pairs that MJX would collide but has no collision function for (should be empty)."""
    from mujoco.mjx._src import collision_driver as cd  # private, but the table we must satisfy

    bad = []
    for g1, g2, _ in cd.geom_pairs(m):
        t1, t2 = sorted((int(m.geom_type[g1]), int(m.geom_type[g2])))
        if not cd.has_collision_fn(mujoco.mjtGeom(t1), mujoco.mjtGeom(t2)):
            bad.append((int(g1), int(g2)))
    return bad
