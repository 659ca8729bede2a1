"""BDDL-style goal predicates on the MJX state, pure ``jnp``.

A predicate is a function ``(info: SceneInfo, data: mjx.Data) -> () bool``.
The constructors below (``On``, ``In``, ``Open`` …) take names and thresholds
(host-side Python values) and return such a function; names are resolved on
the host against ``info`` when the predicate is called (under ``jit`` that is
at trace time), so a wrong name raises ``ValueError`` listing the valid ones.
Predicates read only kinematic quantities (``xpos``, ``xmat``, ``qpos``,
``qvel``), so a state after ``mjx.kinematics`` suffices except for ``AtRest``
(velocities).  Works unbatched; ``jax.vmap`` for batches.

Conventions (metres, radians, world frame, table top at z = 0):

* The *reference point* of a free object is its body origin (the middle of its
  base, all library objects have ``bottom == 0``) raised by ``REF_LIFT`` along
  world z: resting on a surface it sits 1 cm above that surface.
* ``In(a, region)`` / ``On(a, region)``: the reference point of ``a`` lies in
  the region box (``SceneInfo.regions``: a box in its body's frame, which may
  be a moving part such as a drawer).  Regions are boxes just above a support
  surface (``plate/top``, ``flat_stove/burner``, ``wooden_cabinet/top``) or a
  container's inner volume (``basket/inside``, ``…/drawer_top/inside``).
  ``On(a, b)`` with an object name ``b`` uses ``b/top`` when defined, else a
  slab ``ON_SLAB`` m thick over the top face of ``b``'s box ``half_extent``.
* Articulations: every part's closed / off position is joint value 0 (drawers
  slide out to negative values, the microwave door swings to negative angles,
  the stove knob turns to positive angles).  ``Open(part)`` is true past
  ``frac`` of the range's extent away from 0; ``Closed(part)`` within ``tol``.
"""
from __future__ import annotations

from typing import Callable

import jax.numpy as jnp

Predicate = Callable  # (SceneInfo, mjx.Data) -> () bool

REF_LIFT = 0.01  # m above the body origin: the point tested by In / On
ON_SLAB = 0.02  # m: thickness of the default "top" slab of an object without a top region
TURNED_ON_ANGLE = 0.5  # rad: knob angle from which the burner counts as on (it glows from 0.3)
REST_LIN = 0.05  # m/s
REST_ANG = 0.5  # rad/s


def _valid(kind: str, name: str, valid) -> None:
    if name not in valid:
        raise ValueError(f"unknown {kind} {name!r}; valid: {sorted(valid)}")


def _free(info, name: str) -> None:
    _valid("free object", name, info.qpos_adr)


def ref_point(info, data, name: str):
    """(3,) world reference point of free object ``name`` (body origin + REF_LIFT in z)."""
    _free(info, name)
    return data.xpos[info.body_id[name]] + jnp.array([0.0, 0.0, REF_LIFT])


def region_box(info, name: str):
    """Host-side (body_id, centre (3,), half (3,)) of a region or an object's default top slab."""
    if name in info.regions:
        b, c, h = info.regions[name]
        return int(b), tuple(c), tuple(h)
    if name in info.body_id:
        top = f"{name}/top"
        if top in info.regions:
            return region_box(info, top)
        hx, hy, hz = info.half_extent[name]
        bottom = info.bottom[name]
        return int(info.body_id[name]), (0.0, 0.0, 2 * hz - bottom + ON_SLAB / 2), (hx, hy, ON_SLAB / 2)
    raise ValueError(f"unknown region or object {name!r}; valid regions: {sorted(info.regions)}; "
                     f"objects: {sorted(info.body_id)}")


def point_in_body_box(data, point, body: int, centre, half, margin: float = 0.0):
    """() bool: world ``point`` (3,) inside the box (centre, half) of body ``body``'s frame."""
    rot = jnp.reshape(jnp.asarray(data.xmat[body]), (3, 3))  # mjx: (3, 3); mujoco.MjData: (9,)
    local = rot.T @ (point - jnp.asarray(data.xpos[body])) - jnp.asarray(centre, jnp.float32)
    return jnp.all(jnp.abs(local) <= jnp.asarray(half, jnp.float32) + margin)


def In(a: str, region: str, margin: float = 0.0) -> Predicate:
    """Reference point of free object ``a`` inside ``region`` (grown by ``margin`` m)."""

    def pred(info, data):
        b, c, h = region_box(info, region)
        return point_in_body_box(data, ref_point(info, data, a), b, c, h, margin)

    pred.__name__ = f"In({a}, {region})"
    return pred


def On(a: str, b: str, margin: float = 0.0) -> Predicate:
    """``a`` rests on ``b``: a region name (``plate/top``) or an object name (its top region/slab)."""
    p = In(a, b, margin)
    p.__name__ = f"On({a}, {b})"
    return p


def InWorldBox(a: str, centre, half) -> Predicate:
    """Reference point of ``a`` inside the axis-aligned world box (centre (3,), half (3,)) m."""

    def pred(info, data):
        p = ref_point(info, data, a)
        return jnp.all(jnp.abs(p - jnp.asarray(centre, jnp.float32)) <= jnp.asarray(half, jnp.float32))

    pred.__name__ = f"InWorldBox({a})"
    return pred


def Near(a: str, anchor: str, offset, half) -> Predicate:
    """Reference point of ``a`` in the box ``half`` (3,) around ``anchor``'s origin + world ``offset`` (3,).

    E.g. "to the right of the plate" (robot's right, -y): ``Near(a, 'plate', (0, -0.14, 0.01), …)``.
    """

    def pred(info, data):
        _valid("object", anchor, info.body_id)
        c = data.xpos[info.body_id[anchor]] + jnp.asarray(offset, jnp.float32)
        return jnp.all(jnp.abs(ref_point(info, data, a) - c) <= jnp.asarray(half, jnp.float32))

    pred.__name__ = f"Near({a}, {anchor})"
    return pred


def _joint(info, data, part: str):
    _valid("part", part, info.parts)
    _, qadr, _, rng = info.parts[part]
    return data.qpos[qadr], rng


def Open(part: str, frac: float = 0.5) -> Predicate:
    """Part's joint beyond ``frac`` of its range's extent from the closed value 0."""

    def pred(info, data):
        q, (lo, hi) = _joint(info, data, part)
        return jnp.abs(q) >= frac * max(abs(lo), abs(hi))

    pred.__name__ = f"Open({part})"
    return pred


def Closed(part: str, tol: float = 0.02) -> Predicate:
    """Part's joint within ``tol`` (m or rad) of the closed value 0."""

    def pred(info, data):
        q, _ = _joint(info, data, part)
        return jnp.abs(q) <= tol

    pred.__name__ = f"Closed({part})"
    return pred


def TurnedOn(knob: str = "flat_stove/knob", angle: float = TURNED_ON_ANGLE) -> Predicate:
    """Knob turned past ``angle`` rad (the burner glows)."""

    def pred(info, data):
        q, _ = _joint(info, data, knob)
        return q >= angle

    pred.__name__ = f"TurnedOn({knob})"
    return pred


def Lifted(a: str, height: float = 0.05) -> Predicate:
    """Object ``a``'s base more than ``height`` m above the table top."""

    def pred(info, data):
        _free(info, a)
        return data.xpos[info.body_id[a]][2] > height

    pred.__name__ = f"Lifted({a})"
    return pred


def AtRest(*names: str, lin: float = REST_LIN, ang: float = REST_ANG) -> Predicate:
    """All named free objects move slower than ``lin`` m/s and ``ang`` rad/s."""

    def pred(info, data):
        ok = jnp.array(True)
        for n in names:
            _free(info, n)
            v = data.qvel[info.dof_adr[n]:info.dof_adr[n] + 6]
            ok = ok & (jnp.linalg.norm(v[:3]) < lin) & (jnp.linalg.norm(v[3:]) < ang)
        return ok

    pred.__name__ = f"AtRest({', '.join(names)})"
    return pred


def And(*preds: Predicate) -> Predicate:
    """Conjunction (true for no arguments)."""

    def pred(info, data):
        ok = jnp.array(True)
        for p in preds:
            ok = ok & jnp.asarray(p(info, data), bool).reshape(())
        return ok

    pred.__name__ = "And(" + ", ".join(getattr(p, "__name__", "?") for p in preds) + ")"
    return pred


def Or(*preds: Predicate) -> Predicate:
    """Disjunction (false for no arguments)."""

    def pred(info, data):
        ok = jnp.array(False)
        for p in preds:
            ok = ok | jnp.asarray(p(info, data), bool).reshape(())
        return ok

    pred.__name__ = "Or(" + ", ".join(getattr(p, "__name__", "?") for p in preds) + ")"
    return pred


def Not(p: Predicate) -> Predicate:
    def pred(info, data):
        return ~jnp.asarray(p(info, data), bool).reshape(())

    pred.__name__ = f"Not({getattr(p, '__name__', '?')})"
    return pred
