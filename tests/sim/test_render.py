"""Ray caster: intersections and normals vs a float64 sphere-tracing reference, depth vs
``mjx.ray``, shading/texture/shadow/burner behaviour, vmap, input validation."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eventvla_jax.sim import render, scene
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


def random_rays(rng, n, s):
    o = rng.uniform(-0.4, 0.4, (n, 3))
    aim = rng.uniform(-1.3, 1.3, (n, 3)) * s  # half of the rays aim near the geom
    d = np.where(rng.random((n, 1)) < 0.5, aim - o, rng.normal(size=(n, 3)))
    return o, d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.mark.parametrize("typ,size", [
    (render.SPHERE, (0.07, 0.0, 0.0)),
    (render.BOX, (0.05, 0.02, 0.08)),
    (render.CAPSULE, (0.03, 0.06, 0.0)),
    (render.CYLINDER, (0.05, 0.02, 0.0)),
])
def test_intersections_and_normals_match_sphere_tracing(typ, size):
    rng = np.random.default_rng(typ)
    s = np.array(size, np.float64)
    o, d = random_rays(rng, 600, s)
    outside = sdf(typ, o, s) > 0.01
    o, d = o[outside], d[outside]
    t_ref, closest, conv = trace(typ, o, d, s)
    t = np.asarray(render._HIT[typ](jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32), jnp.asarray(s, jnp.float32)), np.float64)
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


def test_ellipsoid_and_plane():
    rng = np.random.default_rng(7)
    s = np.array([0.05, 0.03, 0.08])
    o, d = random_rays(rng, 300, s)
    keep = np.sum((o / s) ** 2, -1) > 1.2
    o, d = o[keep], d[keep]
    t_ref = ellipsoid_ref(o, d, s)
    t = np.asarray(render._hit_ellipsoid(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32), jnp.asarray(s, jnp.float32)), np.float64)
    hit_ref = np.isfinite(t_ref)
    assert 0.2 < hit_ref.mean() < 0.9
    np.testing.assert_array_equal(t < render._FAR * 0.5, hit_ref)
    np.testing.assert_allclose(t[hit_ref], t_ref[hit_ref], atol=2e-5)
    # finite one-sided plane z = 0, |x| <= 0.3, |y| <= 0.2
    sp = np.array([0.3, 0.2, 0.1])
    o, d = random_rays(rng, 400, sp)
    t = np.asarray(render._hit_plane(jnp.asarray(o, jnp.float32), jnp.asarray(d, jnp.float32), jnp.asarray(sp, jnp.float32)), np.float64)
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
    _, _, _, rm = rich
    ns = lambda dd: SimpleNamespace(**dd)  # noqa: E731
    return {
        "rgb": jax.jit(lambda dd: render.render(rm, ns(dd), "agentview", SIZE, SIZE, False)),
        "rgb_shadow": jax.jit(lambda dd: render.render(rm, ns(dd), "agentview", SIZE, SIZE, True)),
        "depth": jax.jit(lambda dd: render.cast_depth(rm, ns(dd), "agentview", SIZE, SIZE)),
    }


def test_depth_matches_mjx_ray(rich, fns):
    m, _, d, rm = rich
    depth, gid = (np.asarray(x) for x in fns["depth"](_jdata(d)))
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
    flat = np.asarray(jax.jit(lambda x: render.render(rm.replace(pattern=jnp.zeros_like(rm.pattern)), SimpleNamespace(**x), "agentview", SIZE, SIZE))(dd)).mean(-1)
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
    f = jax.jit(lambda dd: (render.render(cube_env.rm, dd, "agentview", s, s), render.render(cube_env.rm, dd, "wrist", s, s)))
    rgb, wrist = f(data0)
    np.testing.assert_allclose(np.asarray(reset_state.obs["rgb"][1]), np.asarray(rgb), atol=1e-6)
    np.testing.assert_allclose(np.asarray(reset_state.obs["wrist"][1]), np.asarray(wrist), atol=1e-6)
    _, gid = jax.jit(lambda dd: render.cast_depth(cube_env.rm, dd, "wrist", s, s))(data0)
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
