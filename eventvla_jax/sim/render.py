"""Pure-JAX ray caster for the tabletop scenes (one primary ray per pixel).

Geoms are intersected analytically in their local frames (plane, sphere,
capsule, ellipsoid, cylinder, box) using world poses from ``mjx.Data``
(``geom_xpos``, ``geom_xmat``, ``cam_xpos``, ``cam_xmat``).  Shading is
Lambertian with one directional light plus ambient, optional hard shadows
(a second ray per pixel towards the light), per-geom RGB from the model, a
procedural checker / stripe pattern on geoms whose material name starts with
``pattern_checker`` / ``pattern_stripes`` (the table, the floor), and the
stove burner that glows as its knob turns.

Everything static (which geoms to draw, grouped by type; sizes; colours;
patterns) is computed once on the host by :func:`make_render_model`; the hot
path only transforms rays and takes minima.  ``render`` works on one
environment; ``jax.vmap`` it over a batch of ``mjx.Data``.

Camera convention (MuJoCo's): the camera looks along its local ``-z``, ``+y``
is image-up, ``fovy`` is the vertical field of view.  Row 0 of the image is
the top.
"""
from __future__ import annotations

import math
from typing import Optional

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from . import scene as scene_lib

PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 0, 2, 3, 4, 5, 6
_SUPPORTED = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)
_EPS = 1e-4
_FAR = 1e6


@struct.dataclass
class RenderModel:
    """Static per-model data for :func:`render` (arrays over the G drawn geoms, in draw order).

    geom: (G,) int32 model geom ids; size: (G, 3) float32 MuJoCo sizes (m);
    rgb: (G, 3) float32 base colour; rgb_on: (G, 3) colour when switched on;
    switch_adr: (G,) int32 qpos address that switches the colour (-1 none);
    switch_lo / switch_hi: (G,) float32 qpos values mapping to off / fully on;
    pattern: (G,) int32 0 none, 1 checker, 2 stripes; pattern_scale: (G,) float32 m per tile;
    light_dir: (3,) float32 unit direction the light travels; ambient, diffuse: float32 scalars;
    sky_top / sky_bottom: (3,) background colours.
    groups: static ((geom_type, start, stop), ...) slices of the draw order, one per type;
    cam_ids / cam_fovy: static camera name -> id / vertical fov in degrees.
    """

    geom: jax.Array
    size: jax.Array
    rgb: jax.Array
    rgb_on: jax.Array
    switch_adr: jax.Array
    switch_lo: jax.Array
    switch_hi: jax.Array
    pattern: jax.Array
    pattern_scale: jax.Array
    light_dir: jax.Array
    ambient: jax.Array
    diffuse: jax.Array
    sky_top: jax.Array
    sky_bottom: jax.Array
    groups: tuple = struct.field(pytree_node=False)
    cam_ids: tuple = struct.field(pytree_node=False)
    cam_fovy: tuple = struct.field(pytree_node=False)


def make_render_model(m: mujoco.MjModel, *, light_dir=(0.35, 0.25, -1.0), ambient: float = 0.35,
                      diffuse: float = 0.75, exclude_geoms=()) -> RenderModel:
    """Host-side precompute from a compiled MjModel.

    Draws every geom not in ``scene.HIDDEN_GROUP`` with alpha > 0 and a supported
    type, minus ``exclude_geoms`` (ids).  Raises ValueError for unsupported drawn types.
    """
    drawn = []
    for g in range(m.ngeom):
        if m.geom_group[g] == scene_lib.HIDDEN_GROUP or m.geom_rgba[g, 3] <= 0 or g in exclude_geoms:
            continue
        t = int(m.geom_type[g])
        if t not in _SUPPORTED:
            raise ValueError(f"geom {g} has type {mujoco.mjtGeom(t).name}; the renderer draws {_SUPPORTED}")
        drawn.append(g)
    if not drawn:
        raise ValueError("no drawable geoms in the model")
    drawn.sort(key=lambda g: (int(m.geom_type[g]), g))
    groups, start = [], 0
    for t in _SUPPORTED:
        n = sum(1 for g in drawn if int(m.geom_type[g]) == t)
        if n:
            groups.append((t, start, start + n))
            start += n
    ids = np.array(drawn, np.int32)
    rgb = m.geom_rgba[ids, :3].astype(np.float32).copy()
    pattern = np.zeros(len(ids), np.int32)
    scale = np.full(len(ids), 0.1, np.float32)
    for k, g in enumerate(ids):
        mat = int(m.geom_matid[g])
        if mat >= 0:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MATERIAL, mat) or ""
            for prefix, code in scene_lib.PATTERN_MATERIALS.items():
                if name.startswith(prefix):
                    pattern[k] = code
                    scale[k] = 0.1 if code == 1 else 0.25
    rgb_on = rgb.copy()
    adr = np.full(len(ids), -1, np.int32)
    lo = np.zeros(len(ids), np.float32)
    hi = np.ones(len(ids), np.float32)
    burner = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "flat_stove_g1")
    knob = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "flat_stove/knob")
    if burner >= 0 and knob >= 0 and burner in drawn:
        k = drawn.index(burner)
        rgb[k], rgb_on[k] = scene_lib.BURNER_OFF_ON
        adr[k], lo[k], hi[k] = m.jnt_qposadr[knob], 0.3, 0.9
    ld = np.asarray(light_dir, np.float64)
    ld = ld / np.linalg.norm(ld)
    cams = tuple((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, c), c) for c in range(m.ncam))
    fovy = tuple((mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, c), float(m.cam_fovy[c])) for c in range(m.ncam))
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return RenderModel(
        geom=jnp.asarray(ids), size=f32(m.geom_size[ids]), rgb=f32(rgb), rgb_on=f32(rgb_on),
        switch_adr=jnp.asarray(adr), switch_lo=f32(lo), switch_hi=f32(hi),
        pattern=jnp.asarray(pattern), pattern_scale=f32(scale), light_dir=f32(ld),
        ambient=f32(ambient), diffuse=f32(diffuse),
        sky_top=f32((0.62, 0.7, 0.8)), sky_bottom=f32((0.85, 0.85, 0.82)),
        groups=tuple(groups), cam_ids=cams, cam_fovy=fovy,
    )


# ---------------------------------------------------------------- intersections
# All take local ray origins o (..., 3), directions d (..., 3) and sizes s (..., 3)
# (broadcastable) and return the nearest t > _EPS, or _FAR for a miss.


def _nearest_root(a, b, c):
    """Smallest root > _EPS of a t^2 + 2 b t + c = 0 (else _FAR)."""
    disc = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    a_safe = jnp.where(jnp.abs(a) < 1e-12, 1e-12, a)
    t0 = (-b - sq) / a_safe
    t1 = (-b + sq) / a_safe
    t = jnp.where(t0 > _EPS, t0, jnp.where(t1 > _EPS, t1, _FAR))
    return jnp.where((disc >= 0.0) & (jnp.abs(a) >= 1e-12), t, _FAR)


def _roots(a, b, c):
    disc = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    a_safe = jnp.where(jnp.abs(a) < 1e-12, 1e-12, a)
    ok = (disc >= 0.0) & (jnp.abs(a) >= 1e-12)
    t0 = jnp.where(ok, (-b - sq) / a_safe, _FAR)
    t1 = jnp.where(ok, (-b + sq) / a_safe, _FAR)
    return t0, t1


def _valid(t, ok):
    return jnp.where(ok & (t > _EPS), t, _FAR)


def _hit_plane(o, d, s):
    dz = d[..., 2]
    dz_safe = jnp.where(jnp.abs(dz) < 1e-12, -1e-12, dz)
    t = -o[..., 2] / dz_safe
    p = o + t[..., None] * d
    inside = ((s[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= s[..., 0])) & ((s[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= s[..., 1]))
    return _valid(t, (dz < -1e-12) & inside)  # front face only (as MuJoCo)


def _hit_sphere(o, d, s):
    r = s[..., 0]
    return _nearest_root(jnp.sum(d * d, -1), jnp.sum(d * o, -1), jnp.sum(o * o, -1) - r * r)


def _hit_ellipsoid(o, d, s):
    inv = 1.0 / jnp.square(s)
    return _nearest_root(jnp.sum(inv * d * d, -1), jnp.sum(inv * d * o, -1), jnp.sum(inv * o * o, -1) - 1.0)


def _side(o, d, r, h):
    """Round side of a z-axis cylinder of radius r, half length h."""
    t0, t1 = _roots(d[..., 0] ** 2 + d[..., 1] ** 2, d[..., 0] * o[..., 0] + d[..., 1] * o[..., 1],
                    o[..., 0] ** 2 + o[..., 1] ** 2 - r * r)
    z0, z1 = o[..., 2] + t0 * d[..., 2], o[..., 2] + t1 * d[..., 2]
    return jnp.minimum(_valid(t0, jnp.abs(z0) <= h), _valid(t1, jnp.abs(z1) <= h))


def _hit_capsule(o, d, s):
    r, h = s[..., 0], s[..., 1]
    t = _side(o, d, r, h)
    a = jnp.sum(d * d, -1)
    for sign in (1.0, -1.0):
        oc = o - jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), sign * h], -1)
        t0, t1 = _roots(a, jnp.sum(d * oc, -1), jnp.sum(oc * oc, -1) - r * r)
        for tc in (t0, t1):
            z = o[..., 2] + tc * d[..., 2]
            t = jnp.minimum(t, _valid(tc, sign * z >= h))
    return t


def _hit_cylinder(o, d, s):
    r, h = s[..., 0], s[..., 1]
    t = _side(o, d, r, h)
    dz = d[..., 2]
    dz_safe = jnp.where(jnp.abs(dz) < 1e-12, 1e-12, dz)
    for sign in (1.0, -1.0):
        tc = (sign * h - o[..., 2]) / dz_safe
        px, py = o[..., 0] + tc * d[..., 0], o[..., 1] + tc * d[..., 1]
        t = jnp.minimum(t, _valid(tc, (jnp.abs(dz) >= 1e-12) & (px * px + py * py <= r * r)))
    return t


def _hit_box(o, d, s):
    d_safe = jnp.where(jnp.abs(d) < 1e-12, jnp.where(d < 0, -1e-12, 1e-12), d)
    ta = (-s - o) / d_safe
    tb = (s - o) / d_safe
    tmin = jnp.max(jnp.minimum(ta, tb), -1)
    tmax = jnp.min(jnp.maximum(ta, tb), -1)
    t = jnp.where(tmin > _EPS, tmin, tmax)
    return _valid(t, tmax >= jnp.maximum(tmin, _EPS))


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule, ELLIPSOID: _hit_ellipsoid,
        CYLINDER: _hit_cylinder, BOX: _hit_box}


def _local_normal(typ, p, s):
    """Outward normal at local surface point p (..., 3) of a geom of type typ (...,), size s (..., 3)."""
    up = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], jnp.float32), p.shape)
    n_sph = p
    zc = jnp.clip(p[..., 2], -s[..., 1], s[..., 1])
    n_cap = p - jnp.stack([jnp.zeros_like(zc), jnp.zeros_like(zc), zc], -1)
    n_ell = p / jnp.square(jnp.maximum(s, 1e-9))
    radial = jnp.concatenate([p[..., :2], jnp.zeros_like(p[..., 2:])], -1)
    on_cap = jnp.abs(p[..., 2]) / jnp.maximum(s[..., 1], 1e-9) >= jnp.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2) / jnp.maximum(s[..., 0], 1e-9)
    n_cyl = jnp.where(on_cap[..., None], up * jnp.sign(p[..., 2:3]), radial)
    q = jnp.abs(p) / jnp.maximum(s, 1e-9)
    axis = jnp.argmax(q, -1)
    n_box = jax.nn.one_hot(axis, 3, dtype=p.dtype) * jnp.sign(p)
    t = typ[..., None]
    n = jnp.where(t == PLANE, up,
        jnp.where(t == SPHERE, n_sph,
        jnp.where(t == CAPSULE, n_cap,
        jnp.where(t == ELLIPSOID, n_ell,
        jnp.where(t == CYLINDER, n_cyl, n_box)))))
    return n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-9)


def _types(rm: RenderModel) -> jax.Array:
    return jnp.concatenate([jnp.full((b - a,), t, jnp.int32) for t, a, b in rm.groups])


def _cast(rm: RenderModel, gpos, gmat, o_w, d_w):
    """Nearest hit over drawn geoms.

    gpos (G, 3), gmat (G, 3, 3): world poses; o_w: ray origins, (3,) shared or (P, 3);
    d_w: directions, (P, 3) or (3,) shared.  Returns t (P,) (``_FAR`` = miss), k (P,) index into draw order.
    """
    o_l = jnp.einsum("gji,g...j->g...i", gmat, (o_w[None] if o_w.ndim == 1 else o_w[None, :, :]) - (gpos if o_w.ndim == 1 else gpos[:, None, :]))
    d_l = jnp.einsum("gji,...j->g...i", gmat, d_w)
    if o_l.ndim == 2:
        o_l = o_l[:, None, :]
    if d_l.ndim == 2:
        d_l = d_l[:, None, :]
    ts = []
    for t, a, b in rm.groups:
        ts.append(_HIT[t](o_l[a:b], d_l[a:b], rm.size[a:b, None, :]))
    t_all = jnp.concatenate([jnp.broadcast_to(x, (x.shape[0], max(o_l.shape[1], d_l.shape[1]))) for x in ts], 0)
    k = jnp.argmin(t_all, 0)
    return jnp.min(t_all, 0), k


def camera_rays(rm: RenderModel, data, camera: str, height: int, width: int):
    """World ray origin (3,) and unit directions (H*W, 3) of a named model camera."""
    names = dict(rm.cam_ids)
    if camera not in names:
        raise ValueError(f"unknown camera {camera!r}; model cameras: {sorted(names)}")
    if not (isinstance(height, int) and isinstance(width, int) and 8 <= height <= 512 and 8 <= width <= 512):
        raise ValueError(f"image size must be ints in [8, 512], got {height}x{width}")
    cid = names[camera]
    tan = math.tan(math.radians(dict(rm.cam_fovy)[camera]) / 2)
    v = (1.0 - (np.arange(height) + 0.5) * 2.0 / height) * tan
    u = ((np.arange(width) + 0.5) * 2.0 / width - 1.0) * tan * width / height
    uu, vv = np.meshgrid(u, v)
    dc = np.stack([uu, vv, -np.ones_like(uu)], -1).reshape(-1, 3)
    dc = (dc / np.linalg.norm(dc, axis=-1, keepdims=True)).astype(np.float32)
    mat = data.cam_xmat[cid]
    return data.cam_xpos[cid], jnp.asarray(dc) @ mat.T


def cast_depth(rm: RenderModel, data, camera: str, height: int, width: int):
    """Ray distance (H, W) float32 in m (-1 = miss) and hit model geom id (H, W) int32 (-1 = miss)."""
    o, d = camera_rays(rm, data, camera, height, width)
    t, k = _cast(rm, data.geom_xpos[rm.geom], data.geom_xmat[rm.geom], o, d)
    miss = t >= _FAR * 0.5
    return (jnp.where(miss, -1.0, t).reshape(height, width),
            jnp.where(miss, -1, rm.geom[k]).reshape(height, width))


def render(rm: RenderModel, data, camera: str = "agentview", height: int = 128, width: int = 128,
           shadows: bool = False) -> jax.Array:
    """Shaded RGB image (H, W, 3) float32 in [0, 1] of one environment's ``mjx.Data``.

    camera: a model camera name ('agentview', 'wrist'); height/width in pixels (static);
    shadows: cast one extra ray per pixel towards the light.
    """
    o, d = camera_rays(rm, data, camera, height, width)
    gpos, gmat = data.geom_xpos[rm.geom], data.geom_xmat[rm.geom]
    t, k = _cast(rm, gpos, gmat, o, d)
    hit = t < _FAR * 0.5
    t = jnp.where(hit, t, 0.0)
    p = o + t[:, None] * d
    types = _types(rm)
    gm, gp = gmat[k], gpos[k]
    p_l = jnp.einsum("pji,pj->pi", gm, p - gp)
    n_l = _local_normal(types[k], p_l, rm.size[k])
    n = jnp.einsum("pij,pj->pi", gm, n_l)
    n = jnp.where(jnp.sum(n * d, -1, keepdims=True) > 0, -n, n)
    # colour: base, switched (burner) and patterned
    w = jnp.clip((data.qpos[jnp.maximum(rm.switch_adr, 0)] - rm.switch_lo) / (rm.switch_hi - rm.switch_lo), 0.0, 1.0)
    w = jnp.where(rm.switch_adr >= 0, w, 0.0)
    col_g = rm.rgb + w[:, None] * (rm.rgb_on - rm.rgb)
    col = col_g[k]
    sc = rm.pattern_scale[k]
    cx = jnp.floor(p_l[:, 0] / sc)
    cy = jnp.floor(p_l[:, 1] / sc)
    checker = jnp.where(jnp.mod(cx + cy, 2.0) == 0, 1.0, 0.82)
    stripes = 0.9 + 0.1 * jnp.sin(p_l[:, 0] * (2 * math.pi / sc)) * jnp.sin(p_l[:, 1] * (math.pi / sc) + 0.5)
    pat = rm.pattern[k]
    col = col * jnp.where(pat == 1, checker, jnp.where(pat == 2, stripes, 1.0))[:, None]
    to_light = -rm.light_dir
    lam = jnp.maximum(jnp.sum(n * to_light, -1), 0.0)
    if shadows:
        ts, _ = _cast(rm, gpos, gmat, p + 2e-3 * n, to_light)
        lam = jnp.where(ts < _FAR * 0.5, 0.0, lam)
    emit = w[k] * 0.6  # a lit burner glows regardless of the light
    shade = rm.ambient + rm.diffuse * lam
    rgb = col * (shade + emit)[:, None]
    up = jnp.clip(d[:, 2] * 0.5 + 0.5, 0.0, 1.0)[:, None]
    sky = rm.sky_bottom + up * (rm.sky_top - rm.sky_bottom)
    rgb = jnp.where(hit[:, None], rgb, sky)
    return jnp.clip(rgb, 0.0, 1.0).reshape(height, width, 3).astype(jnp.float32)


def save_png(path: str, image) -> None:
    """Write an (H, W, 3) float image in [0, 1] as PNG (host-side helper for inspection)."""
    from PIL import Image

    arr = np.asarray(image, np.float32)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"expected (H, W, 3), got {arr.shape}")
    Image.fromarray((np.clip(arr, 0, 1) * 255 + 0.5).astype(np.uint8)).save(path)


def render_host(m: mujoco.MjModel, d: mujoco.MjData, camera: str = "agentview", height: int = 128,
                width: int = 128, shadows: bool = True, rm: Optional[RenderModel] = None) -> np.ndarray:
    """Render a CPU ``MjData`` (after ``mj_forward``) through the same caster; returns numpy (H, W, 3)."""
    rm = make_render_model(m) if rm is None else rm

    class _D:
        geom_xpos = jnp.asarray(d.geom_xpos, jnp.float32)
        geom_xmat = jnp.asarray(d.geom_xmat.reshape(-1, 3, 3), jnp.float32)
        cam_xpos = jnp.asarray(d.cam_xpos, jnp.float32)
        cam_xmat = jnp.asarray(d.cam_xmat.reshape(-1, 3, 3), jnp.float32)
        qpos = jnp.asarray(d.qpos, jnp.float32)

    return np.asarray(render(rm, _D, camera, height, width, shadows))
