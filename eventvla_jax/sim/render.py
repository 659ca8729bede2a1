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
patterns; local bounding boxes) is computed once on the host by
:func:`make_render_model`; the hot path only transforms rays and takes minima.
``render`` works on one environment; ``jax.vmap`` it over a batch of ``mjx.Data``.

Two exact casting methods give the same nearest hit (up to float rounding):

* ``method="dense"``: every pixel's ray against every drawn geom (grouped by type).
* ``method="tiled"`` (default): the image is cut into ``Tiling.tile``-pixel square tiles.
  Each geom's oriented local bounding box is tested against each tile's frustum (the cone
  of its pixel-centre rays; for shadow rays: the tile's hit points seen along the light), a
  conservative test, so a geom that fails it cannot be hit by any ray of the tile.  Each type
  group of n >= 2 geoms is then cast per tile against its candidates only, nearest first (by a
  lower bound on the hit distance): a first pass over every tile takes min(k_first, n // 8)
  candidates; further passes (one ``lax.while_loop`` for all groups) give the min(k_more, n)
  next candidates to the ``ceil(heavy_frac * tiles)`` tiles of each group with the most left,
  until every tile has tried all its candidates or all its hits are nearer than the next
  candidate's bound (shadow rays: until every pixel is shadowed).  A type group of one geom
  (the floor plane, a sphere) is cast densely.  Intersections divide through reciprocals
  (``fast=True``).  Ties in hit distance go to the lower draw index in both methods.  Work per
  pixel drops from G ray-geom tests to about 6-11 on the suite scenes (``tile_stats``,
  ``experiments/bench_render.py``).

Camera convention (MuJoCo's): the camera looks along its local ``-z``, ``+y``
is image-up, ``fovy`` is the vertical field of view.  Row 0 of the image is
the top.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple, Optional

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
_SLACK = 1e-4  # m: bounding boxes grow by this in the culling tests (float32 rounding margin)
_PLANE_INF = 1e4  # m: half extent used for an infinite plane (size <= 0)
METHODS = ("tiled", "dense")


@dataclasses.dataclass(frozen=True)
class Tiling:
    """Settings of ``method="tiled"`` (see the module doc); they change speed, never the image.

    tile: tile side in pixels; k_first: candidates per tile in the first pass (a group of n geoms
    gets min(k_first, n // 8)); k_more: candidates per heavy tile in each further pass;
    heavy_frac: fraction of the tiles (at least one) that a further pass works on, per group.
    """

    tile: int = 8
    k_first: int = 4
    k_more: int = 4
    heavy_frac: float = 0.125

    def __post_init__(self):
        for name, low in (("tile", 1), ("k_first", 0), ("k_more", 1)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"Tiling.{name} must be an int >= {low}, got {v!r}")
        if self.tile > 64:
            raise ValueError(f"Tiling.tile must be <= 64 pixels, got {self.tile}")
        if not (isinstance(self.heavy_frac, (int, float)) and 0.0 < self.heavy_frac <= 1.0):
            raise ValueError(f"Tiling.heavy_frac must be in (0, 1], got {self.heavy_frac!r}")


@struct.dataclass
class RenderModel:
    """Static per-model data for :func:`render` (arrays over the G drawn geoms, in draw order).

    geom: (G,) int32 model geom ids; size: (G, 3) float32 MuJoCo sizes (m);
    rgb: (G, 3) float32 base colour; rgb_on: (G, 3) colour when switched on;
    switch_adr: (G,) int32 qpos address that switches the colour (-1 none);
    switch_lo / switch_hi: (G,) float32 qpos values mapping to off / fully on;
    pattern: (G,) int32 0 none, 1 checker, 2 stripes; pattern_scale: (G,) float32 m per tile;
    extent: (G, 3) float32 half sizes (m) of each geom's bounding box in its local frame;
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
    extent: jax.Array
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
        pattern=jnp.asarray(pattern), pattern_scale=f32(scale),
        extent=f32(local_extent(m.geom_type[ids], m.geom_size[ids])), light_dir=f32(ld),
        ambient=f32(ambient), diffuse=f32(diffuse),
        sky_top=f32((0.62, 0.7, 0.8)), sky_bottom=f32((0.85, 0.85, 0.82)),
        groups=tuple(groups), cam_ids=cams, cam_fovy=fovy,
    )


def local_extent(types, sizes) -> np.ndarray:
    """(G, 3) float64 half sizes (m) of the local-frame bounding box of geoms of MuJoCo types
    ``types`` (G,) and sizes ``sizes`` (G, 3) (a plane is flat; size <= 0 is infinite)."""
    types = np.asarray(types)
    s = np.asarray(sizes, np.float64).reshape(len(types), 3)
    e = s.copy()
    for i, t in enumerate(types):
        if t == SPHERE:
            e[i] = s[i, 0]
        elif t == CAPSULE:
            e[i] = (s[i, 0], s[i, 0], s[i, 0] + s[i, 1])
        elif t == CYLINDER:
            e[i] = (s[i, 0], s[i, 0], s[i, 1])
        elif t == PLANE:
            e[i] = (s[i, 0] if s[i, 0] > 0 else _PLANE_INF, s[i, 1] if s[i, 1] > 0 else _PLANE_INF, 0.0)
        elif t not in (ELLIPSOID, BOX):
            raise ValueError(f"unsupported geom type {int(t)}; the renderer draws {_SUPPORTED}")
    return e


# ---------------------------------------------------------------- intersections
# All take local ray origins o (..., 3), directions d (..., 3) and sizes s (..., 3)
# (broadcastable) and return the nearest t > _EPS, or _FAR for a miss.  fast=True divides by
# multiplying with one reciprocal per denominator (the tiled method; the same hits up to rounding).


def _quot(x, y, fast, inv=None):
    """x / y, or x * inv (inv = 1 / y, shared by several quotients) when fast."""
    return x * inv if fast else x / y


def _nearest_root(a, b, c, fast=False):
    """Smallest root > _EPS of a t^2 + 2 b t + c = 0 (else _FAR)."""
    disc = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    a_safe = jnp.where(jnp.abs(a) < 1e-12, 1e-12, a)
    ia = 1.0 / a_safe if fast else None
    t0 = _quot(-b - sq, a_safe, fast, ia)
    t1 = _quot(-b + sq, a_safe, fast, ia)
    t = jnp.where(t0 > _EPS, t0, jnp.where(t1 > _EPS, t1, _FAR))
    return jnp.where((disc >= 0.0) & (jnp.abs(a) >= 1e-12), t, _FAR)


def _roots(a, b, c, fast=False):
    disc = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    a_safe = jnp.where(jnp.abs(a) < 1e-12, 1e-12, a)
    ia = 1.0 / a_safe if fast else None
    ok = (disc >= 0.0) & (jnp.abs(a) >= 1e-12)
    t0 = jnp.where(ok, _quot(-b - sq, a_safe, fast, ia), _FAR)
    t1 = jnp.where(ok, _quot(-b + sq, a_safe, fast, ia), _FAR)
    return t0, t1


def _valid(t, ok):
    return jnp.where(ok & (t > _EPS), t, _FAR)


def _hit_plane(o, d, s, fast=False):
    dz = d[..., 2]
    dz_safe = jnp.where(jnp.abs(dz) < 1e-12, -1e-12, dz)
    t = -o[..., 2] / dz_safe
    p = o + t[..., None] * d
    inside = ((s[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= s[..., 0])) & ((s[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= s[..., 1]))
    return _valid(t, (dz < -1e-12) & inside)  # front face only (as MuJoCo)


def _hit_sphere(o, d, s, fast=False):
    r = s[..., 0]
    return _nearest_root(jnp.sum(d * d, -1), jnp.sum(d * o, -1), jnp.sum(o * o, -1) - r * r, fast)


def _hit_ellipsoid(o, d, s, fast=False):
    inv = 1.0 / jnp.square(s)
    return _nearest_root(jnp.sum(inv * d * d, -1), jnp.sum(inv * d * o, -1), jnp.sum(inv * o * o, -1) - 1.0, fast)


def _side(o, d, r, h, fast=False):
    """Round side of a z-axis cylinder of radius r, half length h."""
    t0, t1 = _roots(d[..., 0] ** 2 + d[..., 1] ** 2, d[..., 0] * o[..., 0] + d[..., 1] * o[..., 1],
                    o[..., 0] ** 2 + o[..., 1] ** 2 - r * r, fast)
    z0, z1 = o[..., 2] + t0 * d[..., 2], o[..., 2] + t1 * d[..., 2]
    return jnp.minimum(_valid(t0, jnp.abs(z0) <= h), _valid(t1, jnp.abs(z1) <= h))


def _hit_capsule(o, d, s, fast=False):
    r, h = s[..., 0], s[..., 1]
    t = _side(o, d, r, h, fast)
    a = jnp.sum(d * d, -1)
    for sign in (1.0, -1.0):
        oc = o - jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), sign * h], -1)
        t0, t1 = _roots(a, jnp.sum(d * oc, -1), jnp.sum(oc * oc, -1) - r * r, fast)
        for tc in (t0, t1):
            z = o[..., 2] + tc * d[..., 2]
            t = jnp.minimum(t, _valid(tc, sign * z >= h))
    return t


def _hit_cylinder(o, d, s, fast=False):
    r, h = s[..., 0], s[..., 1]
    t = _side(o, d, r, h, fast)
    dz = d[..., 2]
    dz_safe = jnp.where(jnp.abs(dz) < 1e-12, 1e-12, dz)
    idz = 1.0 / dz_safe if fast else None
    for sign in (1.0, -1.0):
        tc = _quot(sign * h - o[..., 2], dz_safe, fast, idz)
        px, py = o[..., 0] + tc * d[..., 0], o[..., 1] + tc * d[..., 1]
        t = jnp.minimum(t, _valid(tc, (jnp.abs(dz) >= 1e-12) & (px * px + py * py <= r * r)))
    return t


def _hit_box(o, d, s, fast=False):
    d_safe = jnp.where(jnp.abs(d) < 1e-12, jnp.where(d < 0, -1e-12, 1e-12), d)
    inv = 1.0 / d_safe if fast else None
    ta = _quot(-s - o, d_safe, fast, inv)
    tb = _quot(s - o, d_safe, fast, inv)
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


# ---------------------------------------------------------------- cameras, validation
def _check_view(rm: RenderModel, camera: str, height, width) -> None:
    names = dict(rm.cam_ids)
    if camera not in names:
        raise ValueError(f"unknown camera {camera!r}; model cameras: {sorted(names)}")
    if not (isinstance(height, int) and isinstance(width, int) and 8 <= height <= 512 and 8 <= width <= 512):
        raise ValueError(f"image size must be ints in [8, 512], got {height}x{width}")


def _check_method(method: str, tiling) -> "Tiling":
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    tiling = Tiling() if tiling is None else tiling
    if not isinstance(tiling, Tiling):
        raise ValueError(f"tiling must be a Tiling or None, got {type(tiling).__name__}")
    return tiling


def _pixel_dirs(tan: float, height: int, width: int) -> np.ndarray:
    """(H*W, 3) float32 unit ray directions in the camera frame, row-major from the top-left pixel."""
    v = (1.0 - (np.arange(height) + 0.5) * 2.0 / height) * tan
    u = ((np.arange(width) + 0.5) * 2.0 / width - 1.0) * tan * width / height
    uu, vv = np.meshgrid(u, v)
    dc = np.stack([uu, vv, -np.ones_like(uu)], -1).reshape(-1, 3)
    return (dc / np.linalg.norm(dc, axis=-1, keepdims=True)).astype(np.float32)


def camera_rays(rm: RenderModel, data, camera: str, height: int, width: int):
    """World ray origin (3,) and unit directions (H*W, 3) of a named model camera."""
    _check_view(rm, camera, height, width)
    cid = dict(rm.cam_ids)[camera]
    dc = _pixel_dirs(math.tan(math.radians(dict(rm.cam_fovy)[camera]) / 2), height, width)
    mat = data.cam_xmat[cid]
    return data.cam_xpos[cid], jnp.asarray(dc) @ mat.T


class _Layout(NamedTuple):
    """Static tile layout of an H x W image in T = nty * ntx tiles of Q = S * S pixels (host numpy).

    pix: (T, Q) image pixel of each tile slot (tiles over the image edge repeat its last row/column);
    inv: (H*W,) flat tile-slot index of each image pixel; dirs: (T, Q, 3) float32 camera-frame rays;
    col_n: (ntx, 2, 3) / row_n: (nty, 2, 3) camera-frame normals of the planes bounding each tile
    column / row's cone of pixel-centre rays (a ray r of the tile has n . r >= 0).
    """

    nty: int
    ntx: int
    pix: np.ndarray
    inv: np.ndarray
    dirs: np.ndarray
    col_n: np.ndarray
    row_n: np.ndarray


@functools.lru_cache(maxsize=64)
def _layout(tan: float, height: int, width: int, tile: int) -> _Layout:
    S = tile
    nty, ntx = -(-height // S), -(-width // S)
    ys = np.minimum(np.arange(nty)[:, None] * S + np.arange(S)[None], height - 1)  # (nty, S)
    xs = np.minimum(np.arange(ntx)[:, None] * S + np.arange(S)[None], width - 1)  # (ntx, S)
    pix = (ys[:, None, :, None] * width + xs[None, :, None, :]).reshape(nty * ntx, S * S)
    iy, ix = np.divmod(np.arange(height * width), width)
    inv = ((iy // S) * ntx + ix // S) * (S * S) + (iy % S) * S + ix % S
    dirs = _pixel_dirs(tan, height, width)[pix]
    v = (1.0 - (np.arange(height) + 0.5) * 2.0 / height) * tan  # image-plane y of the pixel centres (z = -1)
    u = ((np.arange(width) + 0.5) * 2.0 / width - 1.0) * tan * width / height
    ulo, uhi = u[xs[:, 0]], u[xs[:, -1]]
    vhi, vlo = v[ys[:, 0]], v[ys[:, -1]]
    one, zero = np.ones(ntx), np.zeros(ntx)
    col_n = np.stack([np.stack([one, zero, ulo], -1), np.stack([-one, zero, -uhi], -1)], 1)
    one, zero = np.ones(nty), np.zeros(nty)
    row_n = np.stack([np.stack([zero, one, vlo], -1), np.stack([zero, -one, -vhi], -1)], 1)
    return _Layout(nty, ntx, pix, inv, dirs, col_n.astype(np.float32), row_n.astype(np.float32))


def _view_layout(rm: RenderModel, camera: str, height: int, width: int, tiling: Tiling) -> _Layout:
    return _layout(math.tan(math.radians(dict(rm.cam_fovy)[camera]) / 2), height, width, tiling.tile)


# ---------------------------------------------------------------- culling
def _axes_reach(n, gmat, e):
    """Half extent of the geoms' boxes along directions n (..., 3): sum_i e_i |n . axis_i| -> (..., G)."""
    proj = jnp.abs(jnp.einsum("...k,gki->...gi", n, gmat))
    return jnp.sum(proj * e, -1)


def _cull_camera(rm: RenderModel, gpos, gmat, cam_pos, cam_mat, lay: _Layout):
    """Which geoms may be hit by each tile's camera rays, and a lower bound on their hit distance.

    gpos (G, 3), gmat (G, 3, 3) world poses; cam_pos (3,), cam_mat (3, 3).
    Returns cand (T, G) bool (conservative: False = no ray of the tile can hit the geom) and
    t_lb (G,) float32 m (no ray from the camera hits the geom nearer).
    """
    e = rm.extent + _SLACK
    rel = gpos - cam_pos  # (G, 3)

    def inside(n_c):  # (A, 2, 3) camera-frame plane normals -> (A, G)
        n_w = jnp.asarray(n_c) @ cam_mat.T
        return jnp.all(jnp.einsum("apk,gk->apg", n_w, rel) + _axes_reach(n_w, gmat, e) >= 0.0, axis=1)

    fwd = -cam_mat[:, 2]
    front = rel @ fwd + _axes_reach(fwd, gmat, e) >= 0.0  # (G,) not wholly behind the camera
    cand = inside(lay.row_n)[:, None, :] & inside(lay.col_n)[None, :, :] & front
    o_l = jnp.einsum("gji,gj->gi", gmat, -rel)  # the camera in each geom's frame
    t_lb = jnp.linalg.norm(jnp.maximum(jnp.abs(o_l) - e, 0.0), axis=-1)
    return cand.reshape(lay.nty * lay.ntx, -1), t_lb


def _light_basis(to_light):
    """(3, 3) orthonormal rows (u, v, w = to_light)."""
    w = to_light / jnp.linalg.norm(to_light)
    h = jnp.where(jnp.abs(w[0]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    u = jnp.cross(w, h)
    u = u / jnp.linalg.norm(u)
    return jnp.stack([u, jnp.cross(w, u), w])


def _cull_light(rm: RenderModel, gpos, gmat, q, active):
    """Which geoms may block each tile's shadow rays (origins q (T, Q, 3), active (T, Q) bool).

    A shadow ray from q travels along w = -light_dir: it can only meet a geom whose box, seen along
    w, overlaps the (u, v) range of the tile's active origins and reaches above their lowest w.
    Returns cand (T, G) bool and an ordering key (G,) (largest footprint first).
    """
    e = rm.extent + _SLACK
    basis = _light_basis(-rm.light_dir)
    c = gpos @ basis.T  # (G, 3)
    ext = _axes_reach(basis, gmat, e).T  # (G, 3)
    qb = q @ basis.T  # (T, Q, 3)
    act = active[..., None]
    lo = jnp.min(jnp.where(act, qb, jnp.inf), axis=1)  # (T, 3)
    hi = jnp.max(jnp.where(act, qb, -jnp.inf), axis=1)
    cand = ((c[:, 0] + ext[:, 0] >= lo[:, None, 0]) & (c[:, 0] - ext[:, 0] <= hi[:, None, 0])
            & (c[:, 1] + ext[:, 1] >= lo[:, None, 1]) & (c[:, 1] - ext[:, 1] <= hi[:, None, 1])
            & (c[:, 2] + ext[:, 2] >= lo[:, None, 2]))
    return cand, -(ext[:, 0] * ext[:, 1])


# ---------------------------------------------------------------- tiled casting
def _to_local(m, x):
    """World vectors x (..., 3) in the frames m (..., 3, 3) (columns = local axes; broadcast with x)."""
    return x[..., 0:1] * m[..., 0, :] + x[..., 1:2] * m[..., 1, :] + x[..., 2:3] * m[..., 2, :]


_NO_GEOM = np.iinfo(np.int32).max


def _lex_min(x, y):
    """Reduction of (t, k) pairs: the nearer hit, equal distances to the lower draw index."""
    (t1, k1), (t2, k2) = x, y
    first = (t1 < t2) | ((t1 == t2) & (k1 < k2))
    return jnp.where(first, t1, t2), jnp.where(first, k1, k2)


def _group_plan(n: int, tiling: Tiling):
    """None: cast a type group of n geoms densely (a single geom); else (first-pass candidates per
    tile, candidates per heavy tile in each further pass)."""
    if n <= 1:
        return None
    return min(tiling.k_first, n // 8), min(tiling.k_more, n)


def _merge(bt, bk, t, k):
    """Keep the nearer hit; equal distances go to the lower draw index (as argmin over draw order)."""
    better = (t < bt) | ((t == bt) & (k < bk))
    return jnp.where(better, t, bt), jnp.where(better, k, bk)


def _dense_group(typ, gp, gm, s, o, d):
    """Nearest hit over one type group for flat rays: o (3,) | (N, 3), d (N, 3) | (3,).
    Returns t (N,), local index (N,) int32 (first minimum)."""
    rel = o[None] - gp if o.ndim == 1 else o[None] - gp[:, None]
    o_l = jnp.einsum("gji,g...j->g...i", gm, rel)
    d_l = jnp.einsum("gji,...j->g...i", gm, d)
    o_l = o_l[:, None] if o_l.ndim == 2 else o_l
    d_l = d_l[:, None] if d_l.ndim == 2 else d_l
    t = _HIT[typ](o_l, d_l, s[:, None, :], fast=True)
    t = jnp.broadcast_to(t, (t.shape[0], max(o_l.shape[1], d_l.shape[1])))
    return jnp.min(t, 0), jnp.argmin(t, 0).astype(jnp.int32)


class _Group(NamedTuple):
    """One tiled type group: draw slice [a, b), candidate counts per pass, candidates in key order."""

    typ: int
    a: int
    b: int
    k1: int
    k2: int
    perm: jax.Array  # (n,) int32 local geom index of each key-order position
    key_s: jax.Array  # (n,) keys in that order
    csum: jax.Array  # (T, n) int32 candidates at key-order positions <= j
    total: jax.Array  # (T,) int32 candidates per tile


def _slots(grp: _Group, rows, r0, K):
    """Candidates of key ranks r0 .. r0+K-1 of tiles ``rows`` (R,) (r0 (R,) int32).

    Returns local geom index (R, K) int32, valid (R, K) bool and the key of rank r0+K (R,) (inf if none)."""
    cs, tot = grp.csum[rows], grp.total[rows]
    want = r0[:, None] + jnp.arange(K + 1, dtype=jnp.int32)  # (R, K+1)
    pos = jnp.minimum(jnp.sum(cs[:, None, :] <= want[:, :, None], -1), grp.b - grp.a - 1).astype(jnp.int32)
    valid = want < tot[:, None]
    nxt = jnp.where(valid[:, K], grp.key_s[pos[:, K]], jnp.inf)
    return grp.perm[pos[:, :K]], valid[:, :K], nxt


def _run_slots(grp: _Group, gpos, gmat, size, o_r, d_r, gi, valid, t_r, k_r):
    """Rays of R tiles (o_r (3,) | (R, Q, 3), d_r (R, Q, 3) | (3,)) against their slot geoms gi (R, K)
    (local indices into the group); merges into the hits t_r, k_r (R, Q).  One (R, K, Q) intersection
    reduced over K (XLA fuses it into a single pass over the pixels)."""
    gp, gm, sz = gpos[grp.a:grp.b], gmat[grp.a:grp.b], size[grp.a:grp.b]
    m = gm[gi][:, :, None]  # (R, K, 1, 3, 3)
    rel = (o_r[None, None, None] if o_r.ndim == 1 else o_r[:, None]) - gp[gi][:, :, None, :]
    dj = d_r[None, None, None] if d_r.ndim == 1 else d_r[:, None]
    t = _HIT[grp.typ](_to_local(m, rel), _to_local(m, dj), sz[gi][:, :, None, :], fast=True)
    shape = (gi.shape[0], gi.shape[1], t_r.shape[1])
    t = jnp.broadcast_to(jnp.where(valid[:, :, None], t, _FAR), shape)
    k = jnp.broadcast_to(jnp.where(valid, gi + grp.a, _NO_GEOM)[:, :, None], shape)
    t, k = jax.lax.reduce((t, k), (jnp.float32(_FAR), jnp.int32(_NO_GEOM)), _lex_min, (1,))
    return _merge(t_r, k_r, t, k)


def _cast_tiled(rm: RenderModel, gpos, gmat, o, d, cand, key, tiling: Tiling, active=None):
    """Nearest hit per tile slot, culled by ``cand``.

    o: (3,) shared origin or (T, Q, 3); d: (T, Q, 3) or (3,) shared direction; cand (T, G) bool;
    key (G,): candidates are tried in increasing key order.  ``active`` None: primary rays, a tile
    stops when its hits are all nearer than the next candidate's key (key = a lower bound on the
    hit distance); ``active`` (T, Q) bool: any-hit rays (shadows), a tile stops when every active
    pixel has a hit.  The further passes of all tiled groups share one ``lax.while_loop``.
    Returns t (T, Q) float32 (``_FAR`` = miss), k (T, Q) int32 draw index and the ray-geom tests
    evaluated per pixel () float32.
    """
    T, Q = (d if d.ndim == 3 else o).shape[:2]
    act = jnp.ones((T, Q), bool) if active is None else active
    bt = jnp.full((T, Q), _FAR, jnp.float32)
    bk = jnp.zeros((T, Q), jnp.int32)
    tests = 0.0
    o_flat = o if o.ndim == 1 else o.reshape(-1, 3)
    d_flat = d if d.ndim == 1 else d.reshape(-1, 3)
    groups = []
    for typ, a, b in rm.groups:
        plan = _group_plan(b - a, tiling)
        if plan is None:  # a single geom: densely (first, so that it tightens the stops)
            t, k = _dense_group(typ, gpos[a:b], gmat[a:b], rm.size[a:b], o_flat, d_flat)
            bt, bk = _merge(bt, bk, t.reshape(T, Q), (k + a).reshape(T, Q))
            tests += b - a
            continue
        perm = jnp.argsort(key[a:b]).astype(jnp.int32)
        csum = jnp.cumsum(cand[:, a:b][:, perm].astype(jnp.int32), axis=1)
        groups.append(_Group(typ, a, b, plan[0], plan[1], perm, key[a:b][perm], csum, csum[:, -1]))

    def stop(t_r, act_r, r, tot, nxt):
        if active is not None:
            return (r >= tot) | ~jnp.any(act_r & (t_r >= _FAR * 0.5), axis=1)
        return (r >= tot) | (jnp.max(jnp.where(act_r, t_r, -jnp.inf), axis=1) < nxt)

    all_tiles = jnp.arange(T)
    rs, nxts = [], []
    for grp in groups:  # first pass: every tile, the k1 nearest candidates
        r = jnp.full((T,), grp.k1, jnp.int32)
        gi, valid, nxt = _slots(grp, all_tiles, r - grp.k1, grp.k1)
        if grp.k1:
            bt, bk = _run_slots(grp, gpos, gmat, rm.size, o, d, gi, valid, bt, bk)
        tests += grp.k1
        rs.append(r)
        nxts.append(nxt)
    dones = [stop(bt, act, r, grp.total, nxt) for grp, r, nxt in zip(groups, rs, nxts)]
    if not groups:
        return bt, bk, jnp.float32(tests)
    M = max(1, min(T, math.ceil(tiling.heavy_frac * T)))

    def body(c):
        t_c, k_c, rs_c, dones_c, it = c
        rs_c, dones_c = list(rs_c), list(dones_c)
        for i, grp in enumerate(groups):  # each group: the M tiles with the most candidates left
            r_c, done_c = rs_c[i], dones_c[i]
            _, ids = jax.lax.top_k(jnp.where(done_c, -1.0, (grp.total - r_c).astype(jnp.float32)), M)
            sel_done = done_c[ids]
            gi, valid, nxt = _slots(grp, ids, r_c[ids], grp.k2)
            t_s, k_s = _run_slots(grp, gpos, gmat, rm.size, o if o.ndim == 1 else o[ids], d if d.ndim == 1 else d[ids],
                                  gi, valid & ~sel_done[:, None], t_c[ids], k_c[ids])
            r_s = jnp.where(sel_done, r_c[ids], r_c[ids] + grp.k2)
            d_s = sel_done | stop(t_s, act[ids], r_s, grp.total[ids], nxt)
            t_c, k_c = t_c.at[ids].set(t_s), k_c.at[ids].set(k_s)
            rs_c[i], dones_c[i] = r_c.at[ids].set(r_s), done_c.at[ids].set(d_s)
        return t_c, k_c, tuple(rs_c), tuple(dones_c), it + 1

    def more(c):
        return jnp.any(jnp.stack([~x for x in c[3]]))

    bt, bk, _, _, it = jax.lax.while_loop(more, body, (bt, bk, tuple(rs), tuple(dones), jnp.int32(0)))
    per_pass = sum(M * grp.k2 for grp in groups) / T
    return bt, bk, tests + it.astype(jnp.float32) * per_pass


# ---------------------------------------------------------------- shading
def _shade(rm: RenderModel, data, o, d, t, k, gpos, gmat, shadow_fn):
    """Shaded colours (N, 3) of flat rays from o (3,) along d (N, 3) with nearest hits t (N,), k (N,).

    shadow_fn: None, or (shadow-ray origins (N, 3), primary hit (N,) bool) -> blocked (N,) bool.
    """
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
    if shadow_fn is not None:
        lam = jnp.where(shadow_fn(p + 2e-3 * n, hit), 0.0, lam)
    emit = w[k] * 0.6  # a lit burner glows regardless of the light
    shade = rm.ambient + rm.diffuse * lam
    rgb = col * (shade + emit)[:, None]
    up = jnp.clip(d[:, 2] * 0.5 + 0.5, 0.0, 1.0)[:, None]
    sky = rm.sky_bottom + up * (rm.sky_top - rm.sky_bottom)
    rgb = jnp.where(hit[:, None], rgb, sky)
    return jnp.clip(rgb, 0.0, 1.0)


def _tiled_primary(rm: RenderModel, data, camera: str, height: int, width: int, tiling: Tiling):
    """Tile layout, origin (3,), directions (T, Q, 3), poses and the culled nearest hits (T, Q)."""
    lay = _view_layout(rm, camera, height, width, tiling)
    cid = dict(rm.cam_ids)[camera]
    o, mat = data.cam_xpos[cid], data.cam_xmat[cid]
    d = jnp.asarray(lay.dirs) @ mat.T
    gpos, gmat = data.geom_xpos[rm.geom], data.geom_xmat[rm.geom]
    cand, t_lb = _cull_camera(rm, gpos, gmat, o, mat, lay)
    t, k, tests = _cast_tiled(rm, gpos, gmat, o, d, cand, t_lb, tiling)
    return lay, o, d, gpos, gmat, cand, t, k, tests


def _tiled_shadow(rm: RenderModel, gpos, gmat, tiling: Tiling, shape):
    """shadow_fn for :func:`_shade` on tile-ordered flat rays of tile shape (T, Q)."""
    def blocked(q, hit):
        q, hit = q.reshape(shape + (3,)), hit.reshape(shape)
        cand, key = _cull_light(rm, gpos, gmat, q, hit)
        t, _, _ = _cast_tiled(rm, gpos, gmat, q, -rm.light_dir, cand, key, tiling, active=hit)
        return (t < _FAR * 0.5).reshape(-1)
    return blocked


# ---------------------------------------------------------------- public entry points
def cast_depth(rm: RenderModel, data, camera: str, height: int, width: int, method: str = "tiled",
               tiling: Optional[Tiling] = None):
    """Ray distance (H, W) float32 in m (-1 = miss) and hit model geom id (H, W) int32 (-1 = miss).

    method: 'tiled' (default) or 'dense' (see the module doc); tiling: settings of 'tiled'."""
    _check_view(rm, camera, height, width)
    tiling = _check_method(method, tiling)
    if method == "dense":
        o, d = camera_rays(rm, data, camera, height, width)
        t, k = _cast(rm, data.geom_xpos[rm.geom], data.geom_xmat[rm.geom], o, d)
    else:
        lay, _, _, _, _, _, t, k, _ = _tiled_primary(rm, data, camera, height, width, tiling)
        t, k = t.reshape(-1)[lay.inv], k.reshape(-1)[lay.inv]
    miss = t >= _FAR * 0.5
    return (jnp.where(miss, -1.0, t).reshape(height, width),
            jnp.where(miss, -1, rm.geom[k]).reshape(height, width))


def render(rm: RenderModel, data, camera: str = "agentview", height: int = 128, width: int = 128,
           shadows: bool = False, method: str = "tiled", tiling: Optional[Tiling] = None) -> jax.Array:
    """Shaded RGB image (H, W, 3) float32 in [0, 1] of one environment's ``mjx.Data``.

    camera: a model camera name ('agentview', 'wrist'); height/width in pixels (static);
    shadows: cast one extra ray per pixel towards the light; method: 'tiled' (default, culled per
    image tile) or 'dense' (every ray against every geom), the same image up to float rounding;
    tiling: settings of 'tiled' (default ``Tiling()``).
    """
    _check_view(rm, camera, height, width)
    tiling = _check_method(method, tiling)
    return _render(rm, data, camera, height, width, shadows, method, tiling)[0]


def _render(rm: RenderModel, data, camera: str, height: int, width: int, shadows: bool, method: str,
            tiling: Tiling):
    """:func:`render` (validated arguments) and its primary hits: rgb (H, W, 3) float32, hit distance
    t (H, W) float32 m (``_FAR`` = miss) and draw index k (H, W) int32."""
    if method == "dense":
        o, d = camera_rays(rm, data, camera, height, width)
        gpos, gmat = data.geom_xpos[rm.geom], data.geom_xmat[rm.geom]
        t, k = _cast(rm, gpos, gmat, o, d)
        shadow_fn = None
        if shadows:
            shadow_fn = lambda q, hit: _cast(rm, gpos, gmat, q, -rm.light_dir)[0] < _FAR * 0.5  # noqa: E731
        rgb = _shade(rm, data, o, d, t, k, gpos, gmat, shadow_fn)
    else:
        lay, o, d, gpos, gmat, _, t, k, _ = _tiled_primary(rm, data, camera, height, width, tiling)
        shadow_fn = _tiled_shadow(rm, gpos, gmat, tiling, t.shape) if shadows else None
        rgb = _shade(rm, data, o, d.reshape(-1, 3), t.reshape(-1), k.reshape(-1), gpos, gmat, shadow_fn)[lay.inv]
        t, k = t.reshape(-1)[lay.inv], k.reshape(-1)[lay.inv]
    return (rgb.reshape(height, width, 3).astype(jnp.float32), t.reshape(height, width),
            k.astype(jnp.int32).reshape(height, width))


def tile_stats(rm: RenderModel, data, camera: str = "agentview", height: int = 128, width: int = 128,
               tiling: Optional[Tiling] = None) -> dict:
    """Work of the tiled primary cast of one view (for benchmarks and tests).

    Returns 'candidates' (nty, ntx) int32: geoms (all groups) that pass each tile's culling test,
    and 'tests' () float32: ray-geom tests evaluated per pixel, as run for this one environment
    (under ``vmap`` every env runs the passes of the slowest).  The dense path runs G tests per
    pixel (``rm.geom.shape[0]``).
    """
    _check_view(rm, camera, height, width)
    tiling = _check_method("tiled", tiling)
    lay, _, _, _, _, cand, _, _, tests = _tiled_primary(rm, data, camera, height, width, tiling)
    return {"candidates": jnp.sum(cand, axis=1).astype(jnp.int32).reshape(lay.nty, lay.ntx), "tests": tests}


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
