"""Ray caster: intersections and normals vs a float64 sphere-tracing reference (exact and fast
division), depth vs ``mjx.ray``, shading/texture/shadow/burner behaviour, vmap, input validation;
the tiled method: its culling vs a float64 corner-based reference and the hits it must keep, and
its images vs the dense method on every suite scene (agentview and wrist, shadows on and off)."""
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eventvla_jax.sim import render, scene, tasks
from eventvla_jax.sim.scene import Placement as P


# ------------------------------------------------------------ float64 reference (signed distances)
def sdf(typ, p, s):
    """Exact signed distance (float64) of a point p (N, 3) to a geom in its local frame."""
    if typ == render.SPHERE:
        return np.linalg.norm(p, axis=-1) - s[0]
    if typ == render.BOX:
        q = np.abs(p) - s
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    if typ == render.CAPSULE:
        c = np.stack([np.zeros(len(p)), np.zeros(len(p)), np.clip(p[:, 2], -s[1], s[1])], -1)
        return np.linalg.norm(p - c, axis=-1) - s[0]
    if typ == render.CYLINDER:
        d = np.stack([np.linalg.norm(p[:, :2], axis=-1) - s[0], np.abs(p[:, 2]) - s[1]], -1)
        return np.minimum(d.max(-1), 0) + np.linalg.norm(np.maximum(d, 0), axis=-1)
    raise ValueError(typ)


def trace(typ, o, d, s, far=5.0, iters=3000, tol=1e-9):
    """Sphere tracing: first hit distance (inf = miss) and the closest approach of missing rays."""
    t = np.zeros(len(o))
    done = np.zeros(len(o), bool)
    closest = np.full(len(o), np.inf)
    for _ in range(iters):
        dist = sdf(typ, o + t[:, None] * d, s)
        closest = np.where(done, closest, np.minimum(closest, dist))
        done |= dist < tol
        t = np.where(done, t, t + dist)
        if np.all(done | (t > far)):
            break
    converged = done | (t > far)
    return np.where(done, t, np.inf), closest, converged


def ellipsoid_ref(o, d, s):
    """Ellipsoid by scaling to the unit sphere and numpy's polynomial roots (float64)."""
    out = np.full(len(o), np.inf)
    for i in range(len(o)):
        a, b = o[i] / s, d[i] / s
        r = np.roots([b @ b, 2 * a @ b, a @ a - 1])
        r = r[np.isreal(r)].real
        r = r[r > 1e-4]
        if r.size:
            out[i] = r.min()
    return out


def _hit(typ, fast):
    return jax.jit(lambda o, d, s: render._HIT[typ](o, d, s, fast=fast))


def random_rays(rng, n, s):
    o = rng.uniform(-0.4, 0.4, (n, 3))
    aim = rng.uniform(-1.3, 1.3, (n, 3)) * s  # half of the rays aim near the geom
    d = np.where(rng.random((n, 1)) < 0.5, aim - o, rng.normal(size=(n, 3)))
    return o, d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize("typ,size", [
    (render.SPHERE, (0.07, 0.0, 0.0)),
    (render.BOX, (0.05, 0.02, 0.08)),
    (render.CAPSULE, (0.03, 0.06, 0.0)),
    (render.CYLINDER, (0.05, 0.02, 0.0)),
])
def test_intersections_and_normals_match_sphere_tracing(typ, size, fast):
    rng = np.random.default_rng(typ)
    s = np.array(size, np.float64)
    o, d = random_rays(rng, 600, s)
    outside = sdf(typ, o, s) > 0.01
    o, d = o[outside], d[outside]
    t_ref, closest, conv = trace(typ, o, d, s)
    t = np.asarray(_hit(typ, fast)(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32), jnp.asarray(s, jnp.float32)),
                   np.float64)
    hit_ref = np.isfinite(t_ref)
    clear = conv & (hit_ref | (closest > 1e-4))  # drop grazing rays
    assert clear.mean() > 0.9 and hit_ref[clear].mean() > 0.2
    hit = t < render._FAR * 0.5
    np.testing.assert_array_equal(hit[clear], hit_ref[clear])
    both = clear & hit_ref
    np.testing.assert_allclose(t[both], t_ref[both], atol=2e-5)
    # normals: the gradient of the signed distance at the reference hit points
    p = o[both] + t_ref[both, None] * d[both]
    h = 1e-6
    grad = np.stack([(sdf(typ, p + h * e, s) - sdf(typ, p - h * e, s)) / (2 * h) for e in np.eye(3)], -1)
    grad /= np.linalg.norm(grad, axis=-1, keepdims=True)
    n = np.asarray(render._local_normal(jnp.full(len(p), typ), jnp.asarray(p, jnp.float32), jnp.broadcast_to(jnp.asarray(s, jnp.float32), p.shape)))
    cos = np.sum(n * grad, -1)
    assert np.mean(cos > 0.999) > 0.99, np.sort(cos)[:5]


@pytest.mark.parametrize("fast", [False, True])
def test_ellipsoid_and_plane(fast):
    rng = np.random.default_rng(7)
    s = np.array([0.05, 0.03, 0.08])
    o, d = random_rays(rng, 300, s)
    keep = np.sum((o / s) ** 2, -1) > 1.2
    o, d = o[keep], d[keep]
    t_ref = ellipsoid_ref(o, d, s)
    t = np.asarray(_hit(render.ELLIPSOID, fast)(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32),
                                                jnp.asarray(s, jnp.float32)), np.float64)
    hit_ref = np.isfinite(t_ref)
    assert 0.2 < hit_ref.mean() < 0.9
    np.testing.assert_array_equal(t < render._FAR * 0.5, hit_ref)
    np.testing.assert_allclose(t[hit_ref], t_ref[hit_ref], atol=2e-5)
    # finite one-sided plane z = 0, |x| <= 0.3, |y| <= 0.2
    sp = np.array([0.3, 0.2, 0.1])
    o, d = random_rays(rng, 400, sp)
    t = np.asarray(_hit(render.PLANE, fast)(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32),
                                            jnp.asarray(sp, jnp.float32)), np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        tr = -o[:, 2] / d[:, 2]
    pr = o + tr[:, None] * d
    ok = (d[:, 2] < 0) & (tr > 1e-4) & (np.abs(pr[:, 0]) <= 0.3) & (np.abs(pr[:, 1]) <= 0.2)
    np.testing.assert_array_equal(t < render._FAR * 0.5, ok)
    np.testing.assert_allclose(t[ok], tr[ok], atol=2e-5)


# ------------------------------------------------------------ scenes
LAYOUT = {
    "flat_stove": P(0.1, -0.2), "wooden_cabinet": P(0.1, 0.35), "black_bowl": P(-0.05, 0.05),
    "plate": P(-0.1, -0.1), "cube": P(0.0, 0.15), "wine_bottle": P(-0.12, 0.22), "alphabet_soup": P(0.12, 0.05),
}


def _jdata(d):
    return {
        "geom_xpos": jnp.asarray(d.geom_xpos, jnp.float32), "geom_xmat": jnp.asarray(d.geom_xmat.reshape(-1, 3, 3), jnp.float32),
        "cam_xpos": jnp.asarray(d.cam_xpos, jnp.float32), "cam_xmat": jnp.asarray(d.cam_xmat.reshape(-1, 3, 3), jnp.float32),
        "qpos": jnp.asarray(d.qpos, jnp.float32),
    }


@pytest.fixture(scope="module")
def rich():
    m, info = scene.build_scene(list(LAYOUT), LAYOUT)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, info, d, render.make_render_model(m)


SIZE = 24


@pytest.fixture(scope="module")
def fns(rich):
    """The rich scene's views, compiled once (the render model is an argument: a copy with other
    colours or patterns reuses the compiled function)."""
    _, _, _, rm = rich

    @jax.jit
    def views(rm_, dd):
        x = SimpleNamespace(**dd)
        return {"rgb": render.render(rm_, x, "agentview", SIZE, SIZE, False),
                "rgb_shadow": render.render(rm_, x, "agentview", SIZE, SIZE, True),
                "depth": render.cast_depth(rm_, x, "agentview", SIZE, SIZE),
                "depth_dense": render.cast_depth(rm_, x, "agentview", SIZE, SIZE, method="dense")}

    def view(name, rm_=rm):
        return lambda dd: views(rm_, dd)[name]

    return {name: view(name) for name in ("rgb", "rgb_shadow", "depth", "depth_dense")} | {"views": views}


@pytest.mark.parametrize("method", ["tiled", "dense"])
def test_depth_matches_mjx_ray(rich, fns, method):
    m, _, d, rm = rich
    depth, gid = (np.asarray(x) for x in fns["depth" if method == "tiled" else "depth_dense"](_jdata(d)))
    mx, dx = mjx.put_model(m), mjx.put_data(m, d)
    o, dirs = render.camera_rays(rm, SimpleNamespace(**_jdata(d)), "agentview", SIZE, SIZE)
    groups = tuple(int(g != scene.HIDDEN_GROUP) for g in range(6))
    ray = jax.jit(jax.vmap(lambda v, dd: mjx.ray(mx, dd, o, v, geomgroup=groups), in_axes=(0, None)))
    dist, rid = (np.asarray(x).reshape(SIZE, SIZE) for x in ray(dirs, dx))
    cyl = (gid >= 0) & (m.geom_type[np.maximum(gid, 0)] == mujoco.mjtGeom.mjGEOM_CYLINDER)  # mjx.ray skips cylinders
    ok = ~cyl
    assert ok.mean() > 0.7 and (gid[ok] >= 0).mean() > 0.6
    np.testing.assert_array_equal(gid[ok], rid[ok])
    np.testing.assert_allclose(depth[ok], dist[ok], atol=1e-4)
    assert len(set(gid[ok].tolist())) >= 5  # table, floor, cabinet, stove, objects ...


def test_render_image_properties(rich, fns):
    m, info, d, rm = rich
    dd = _jdata(d)
    img = np.asarray(fns["rgb"](dd))
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.float32
    assert np.all(np.isfinite(img)) and img.min() >= 0 and img.max() <= 1
    _, gid = (np.asarray(x) for x in fns["depth"](dd))
    # top rows see the sky (background gradient), the table carries its checker texture
    table = gid == info.table_geom
    assert table.sum() > 20
    lum = img.mean(-1)
    flat = np.asarray(fns["views"](rm.replace(pattern=jnp.zeros_like(rm.pattern)), dd)["rgb"]).mean(-1)
    assert lum[table].std() > 2 * flat[table].std() + 0.01
    # the table top faces up: its unpatterned shade equals ambient + diffuse * (n . to_light) * colour
    up_cos = float(-rm.light_dir[2])
    expect = np.asarray(rm.rgb[list(np.asarray(rm.geom)).index(info.table_geom)]).mean() * (float(rm.ambient) + float(rm.diffuse) * up_cos)
    np.testing.assert_allclose(flat[table], expect, atol=1e-4)
    # shadows only darken, and darken something
    sh = np.asarray(fns["rgb_shadow"](dd))
    assert np.all(sh <= img + 1e-6) and np.sum(sh.mean(-1) < lum - 0.05) > 3


def test_burner_lights_up_with_the_knob(rich, fns):
    m, info, d, rm = rich
    dd = _jdata(d)
    _, gid = (np.asarray(x) for x in fns["depth"](dd))
    burner = gid == info.burner_geom
    assert burner.sum() >= 2
    off = np.asarray(fns["rgb"](dd))
    dd_on = dict(dd, qpos=dd["qpos"].at[info.knob_qpos_adr].set(1.5))
    on = np.asarray(fns["rgb"](dd_on))
    assert np.all(on[burner][:, 0] > off[burner][:, 0] + 0.3)
    np.testing.assert_array_equal(on[~burner], off[~burner])


def test_render_vmaps_and_wrist_camera(reset_state, cube_env):
    """The env's vmapped observations equal a per-env render; the wrist camera sees the fingers."""
    s = cube_env.cfg.image_size
    data0 = jax.tree.map(lambda x: x[1], reset_state.data)
    f = jax.jit(lambda dd: (render.render(cube_env.rm, dd, "agentview", s, s), render.render(cube_env.rm, dd, "wrist", s, s),
                            render.cast_depth(cube_env.rm, dd, "wrist", s, s)))
    rgb, wrist, (_, gid) = f(data0)
    np.testing.assert_allclose(np.asarray(reset_state.obs["rgb"][1]), np.asarray(rgb), atol=1e-6)
    np.testing.assert_allclose(np.asarray(reset_state.obs["wrist"][1]), np.asarray(wrist), atol=1e-6)
    m = cube_env.mj_model
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for g in np.unique(np.asarray(gid)) if g >= 0}
    assert {"finger_left_pad", "finger_right_pad", "table"} <= names, names


def test_render_validation(rich):
    m, _, d, rm = rich
    dd = SimpleNamespace(**_jdata(d))
    with pytest.raises(ValueError, match="unknown camera"):
        render.render(rm, dd, "frontview", 16, 16)
    with pytest.raises(ValueError, match="image size"):
        render.render(rm, dd, "agentview", 4, 16)
    with pytest.raises(ValueError, match="image size"):
        render.render(rm, dd, "agentview", 16.0, 16)
    bad = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="hfield" hfield="h"/></worldbody>'
                                         '<asset><hfield name="h" nrow="2" ncol="2" size="1 1 1 1"/></asset></mujoco>')
    with pytest.raises(ValueError, match="type"):
        render.make_render_model(bad)
    with pytest.raises(ValueError, match="method"):
        render.render(rm, dd, "agentview", 16, 16, method="bvh")
    with pytest.raises(ValueError, match="tiling"):
        render.cast_depth(rm, dd, "agentview", 16, 16, tiling=(8, 4))
    for bad in ({"tile": 0}, {"tile": 65}, {"k_first": -1}, {"k_more": 0}, {"k_more": 2.0}, {"heavy_frac": 0.0},
                {"heavy_frac": 1.5}):
        with pytest.raises(ValueError, match="Tiling"):
            render.Tiling(**bad)
    with pytest.raises(ValueError, match="unsupported"):
        render.local_extent([mujoco.mjtGeom.mjGEOM_MESH], [(0.1, 0.1, 0.1)])


# ------------------------------------------------------------ tiled method
def frustum_cull_ref(rm, d, camera, height, width, tile, margin):
    """float64 reference of the tile culling: tile t keeps geom g iff, for each half-space bounding the
    cone of the tile's pixel-centre rays (and the camera's front half-space), some corner of g's
    local box lies inside (signed distance >= -margin * |normal|).  Returns (tiles, G) bool."""
    cid = dict(rm.cam_ids)[camera]
    tan = math.tan(math.radians(dict(rm.cam_fovy)[camera]) / 2)
    u = ((np.arange(width) + 0.5) * 2.0 / width - 1.0) * tan * width / height
    v = (1.0 - (np.arange(height) + 0.5) * 2.0 / height) * tan
    g = np.asarray(rm.geom)
    e = render.local_extent(np.asarray(render._types(rm)), np.asarray(rm.size))
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, 8).T  # (8, 3)
    R = d.cam_xmat[cid].reshape(3, 3)
    corners_w = d.geom_xpos[g][:, None] + np.einsum("gij,gcj->gci", d.geom_xmat[g].reshape(-1, 3, 3),
                                                    signs * e[:, None])
    x = (corners_w - d.cam_xpos[cid]) @ R  # (G, 8, 3) camera frame
    out = []
    for y0 in range(0, height, tile):
        for x0 in range(0, width, tile):
            us, vs = u[x0:x0 + tile], v[y0:y0 + tile]
            depth = -x[..., 2]
            halfs = [x[..., 0] - us.min() * depth, us.max() * depth - x[..., 0],
                     x[..., 1] - vs.min() * depth, vs.max() * depth - x[..., 1], depth]
            norms = [math.hypot(1, us.min()), math.hypot(1, us.max()), math.hypot(1, vs.min()), math.hypot(1, vs.max()),
                     1.0]
            out.append(np.all([h.max(1) >= -margin * nn for h, nn in zip(halfs, norms)], 0))
    return np.stack(out)


def suite_states(suite, n, seed):
    """n host MjData of a suite scene (after mj_forward): every free object at a random place and
    yaw on the table (overlaps allowed: nothing is simulated), random gripper poses and fingers,
    random drawer / door / knob positions."""
    m, info = tasks.build_suite_scene(suite)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = m.qpos0.copy()
        for name, adr in info.qpos_adr.items():
            yaw = rng.uniform(-math.pi, math.pi)
            q[adr:adr + 7] = (*rng.uniform([-0.3, -0.45], [0.35, 0.45]), info.bottom[name] + rng.uniform(0, 0.1),
                              math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        q[info.ee_qpos_adr] = rng.uniform(info.ee_low, info.ee_high)
        q[info.finger_qpos_adr] = rng.uniform(0, scene.FINGER_OPEN, 2)
        for _, adr, _, (lo, hi) in info.parts.values():
            q[adr] = rng.uniform(lo, hi)
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        out.append(d)
    return m, info, out


def _stack(ds):
    return jax.tree.map(lambda *x: jnp.stack(x), *[_jdata(d) for d in ds])


TSIZE = 20  # not a multiple of the 8-pixel tile: the edge tiles repeat the last row / column


def test_culling_is_conservative_and_matches_reference():
    m, _, ds = suite_states("goal", 2, seed=3)
    rm = render.make_render_model(m)
    tiling = render.Tiling()
    dense = jax.jit(jax.vmap(lambda dd: render.cast_depth(rm, SimpleNamespace(**dd), "agentview", TSIZE, TSIZE,
                                                          method="dense")))
    depth, gid = (np.asarray(x) for x in dense(_stack(ds)))
    geoms = np.asarray(rm.geom)
    pos = {int(g): k for k, g in enumerate(geoms)}
    e = render.local_extent(np.asarray(render._types(rm)), np.asarray(rm.size))
    lay = render._view_layout(rm, "agentview", TSIZE, TSIZE, tiling)
    cull = jax.jit(lambda dd: render._cull_camera(rm, dd["geom_xpos"][rm.geom], dd["geom_xmat"][rm.geom],
                                                  dd["cam_xpos"][0], dd["cam_xmat"][0], lay))
    for d, dep, ids in zip(ds, depth, gid):
        cand, t_lb = (np.asarray(x) for x in cull(_jdata(d)))
        assert cand.shape == (9, rm.geom.shape[0])
        inner = frustum_cull_ref(rm, d, "agentview", TSIZE, TSIZE, 8, -1e-5)
        outer = frustum_cull_ref(rm, d, "agentview", TSIZE, TSIZE, 8, 1e-3)
        assert np.all(cand >= inner) and np.all(cand <= outer)
        assert 0.02 < cand.mean() < 0.5  # it culls, and keeps something
        # every geom the dense caster hits through a pixel is a candidate of that pixel's tile
        yy, xx = np.nonzero(ids >= 0)
        tile_of = (yy // 8) * 3 + xx // 8
        k = np.array([pos[int(g)] for g in ids[yy, xx]])
        assert np.all(cand[tile_of, k])
        # the distance bound: the float64 distance from the camera to each geom's (grown) box, and
        # no hit is nearer than the bound of its geom
        o_l = np.einsum("gji,gj->gi", d.geom_xmat[geoms].reshape(-1, 3, 3), d.cam_xpos[0] - d.geom_xpos[geoms])
        ref = np.linalg.norm(np.maximum(np.abs(o_l) - e - render._SLACK, 0), axis=-1)
        np.testing.assert_allclose(t_lb, ref, atol=1e-5)
        assert np.all(dep[yy, xx] >= t_lb[k]) and np.mean(t_lb > 0.2) > 0.9


def test_light_culling_is_conservative():
    """Shadow-ray culling keeps every geom that a ray from an active origin towards the light hits."""
    m, _, ds = suite_states("long", 1, seed=5)
    rm = render.make_render_model(m)
    d = ds[0]
    rng = np.random.default_rng(0)
    T, Q = 12, 16
    # clustered origins above the table, one tile inactive, one tile with a single active pixel
    centre = rng.uniform([-0.3, -0.4, 0.0], [0.3, 0.4, 0.15], (T, 1, 3))
    q = centre + rng.normal(0.0, 0.03, (T, Q, 3))
    active = rng.random((T, Q)) < 0.8
    active[0] = False
    active[1] = False
    active[1, 3] = True
    gpos, gmat = _jdata(d)["geom_xpos"][rm.geom], _jdata(d)["geom_xmat"][rm.geom]
    cand = np.asarray(jax.jit(render._cull_light)(rm, gpos, gmat, jnp.asarray(q, jnp.float32), jnp.asarray(active))[0])
    assert not cand[0].any()
    # per-geom hits of the float32 intersections (all geoms, not just the nearest)
    @jax.jit
    def all_hits(q):
        out = []
        for typ, a, b in rm.groups:
            o_l = jnp.einsum("gji,gnj->gni", gmat[a:b], q.reshape(1, -1, 3) - gpos[a:b, None])
            d_l = jnp.einsum("gji,j->gi", gmat[a:b], -rm.light_dir)[:, None]
            out.append(render._HIT[typ](o_l, d_l, rm.size[a:b, None]) < render._FAR * 0.5)
        return jnp.concatenate(out).T.reshape(T, Q, -1)

    hits = np.asarray(all_hits(jnp.asarray(q, jnp.float32)))
    blocked = np.any(hits & active[..., None], axis=1)  # (T, G)
    assert blocked.sum() >= 5
    assert np.all(cand[blocked])
    assert cand.mean() < 0.5


def _pair(rm, camera, shadows, size=TSIZE, tiling=render.Tiling()):
    """jit of the tiled and the dense (image, hit distance, draw index) of one view (no vmap: it
    would only add compile time; the env test covers vmap)."""
    def f(dd):
        x = SimpleNamespace(**dd)
        return (render._render(rm, x, camera, size, size, shadows, "tiled", tiling),
                render._render(rm, x, camera, size, size, shadows, "dense", tiling))
    return jax.jit(f)


def assert_same_view(out, min_hit=0.1):
    """Tiled == dense up to float32 rounding.  The methods round differently (the tiled one divides
    by reciprocals and transforms rays without a dot), which matters only where the float32 result
    is ill-conditioned: rays grazing a silhouette (a hit / miss flip or another surface; at a
    quadric's rim the depth moves by ~1e-5 m and the shading by ~1e-4), shadow rays grazing an edge,
    and coplanar faces of two geoms (z-fighting: the same depth, the other geom).  Everywhere else
    the depth, the geom and the colour agree; a culling error would lose whole objects."""
    (img_t, dep_t, id_t), (img_d, dep_d, id_d) = jax.tree.map(np.asarray, out)
    hit, hit_t = dep_d < render._FAR * 0.5, dep_t < render._FAR * 0.5
    assert hit.mean() > min_hit
    allowed = max(2, int(0.002 * hit.size))
    ddep = np.abs(dep_t - dep_d)
    flip = (hit_t != hit) | ((id_t != id_d) & (ddep > 2e-5))  # another surface
    assert flip.sum() <= allowed, flip.sum()
    tie = (id_t != id_d) & ~flip  # z-fighting
    assert tie.mean() < 0.01
    same = ~flip & ~tie
    assert ddep[same & hit].max(initial=0.0) < 1e-3 and (ddep[same & hit] > 2e-5).sum() <= allowed
    dimg = np.abs(img_t - img_d).max(-1)[same]
    assert (dimg > 2e-3).sum() <= allowed and (dimg > 2e-5).mean() < 0.01, np.sort(dimg)[-5:]


# one suite and view setting per test: agentview with shadows on / off and the wrist with the other
VIEWS = {"spatial": ("agentview", True), "object": ("wrist", False), "goal": ("wrist", True), "long": ("agentview", False)}


@pytest.mark.parametrize("suite", tasks.SUITE_NAMES)
def test_tiled_equals_dense_on_suite_scenes(suite):
    m, _, ds = suite_states(suite, 3, seed=11)
    rm = render.make_render_model(m)
    camera, shadows = VIEWS[suite]
    f = _pair(rm, camera, shadows)
    out = jax.tree.map(lambda *x: np.stack(x), *[jax.tree.map(np.asarray, f(_jdata(d))) for d in ds])
    assert_same_view(out)
    # the check fails when the tiled result loses a geom (as a culling error would)
    (img, dep, k), dense = out
    lost = k == np.bincount(k[dep < render._FAR * 0.5]).argmax()
    with pytest.raises(AssertionError):
        assert_same_view(((img, np.where(lost, render._FAR, dep), k), dense))


def test_tiled_heavy_passes_tiles_and_stats(rich):
    """Tiny candidate budgets force many while-loop passes; odd tile sizes and image shapes; the
    stats count the work; the result never changes."""
    m, info, d, rm = rich
    tight = render.Tiling(tile=5, k_first=0, k_more=1, heavy_frac=0.05)

    @jax.jit
    def f(dd):
        x = SimpleNamespace(**dd)
        return ((render._render(rm, x, "agentview", 22, 22, True, "tiled", tight),
                 render._render(rm, x, "agentview", 22, 22, True, "dense", tight)),
                render.tile_stats(rm, x, "agentview", 22, 22, tight))

    pair, stats = jax.tree.map(np.asarray, f(_jdata(d)))
    assert_same_view(pair)
    assert stats["candidates"].shape == (5, 5)
    inner = frustum_cull_ref(rm, d, "agentview", 22, 22, 5, -1e-5).sum(1).reshape(5, 5)
    outer = frustum_cull_ref(rm, d, "agentview", 22, 22, 5, 1e-3).sum(1).reshape(5, 5)
    assert np.all(inner <= stats["candidates"]) and np.all(stats["candidates"] <= outer)
    assert stats["candidates"].max() >= 5
    # single geoms densely, then passes of M = 2 of the 25 tiles x 1 candidate for each other group;
    # a pass advances at least one tile by one candidate
    n_single = sum(b - a == 1 for _, a, b in rm.groups)
    raw = (float(stats["tests"]) - n_single) * 25 / (2 * (len(rm.groups) - n_single))
    passes = round(raw)
    assert abs(raw - passes) < 1e-3 and 3 <= passes <= stats["candidates"].sum()
