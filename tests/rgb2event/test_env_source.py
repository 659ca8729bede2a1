"""The env video source of the RGB-to-event simulator: episodes of an MJX env rendered at the DVS rate.

One small env (the sim tests' 4 cm cube, 16 px, random actions) and one compiled trajectory program
serve every test: control-rate frames are exactly the env's own observations, in-between frames show
the physics states interpolated (float64 NumPy reference), the pseudo-event dataset builds from it,
trajectories are per id and deterministic, and the arguments are validated."""
from __future__ import annotations

import jax
import numpy as np
import pytest

from eventvla_jax.events import DVSConfig
from eventvla_jax.rgb2event import DataConfig, build_dataset
from eventvla_jax.rgb2event.data import EnvVideoSource, env_source, env_video_source

# one MJX env compile (~30-40 s on 2 CPU cores): outside the default run (python -m pytest -m slow)
pytestmark = pytest.mark.slow

STEPS = 4
DATA = DataConfig(height=16, width=16, history=2, steps=STEPS, n_train=2, n_heldout=1, event_hz=500.0,
                  dvs=DVSConfig(capacity=4096))


@pytest.fixture(scope="module")
def cube_source():
    from eventvla_jax.sim import env as env_lib
    from eventvla_jax.sim import scene
    from eventvla_jax.sim.scene import Placement
    from tests.sim.conftest import CUBE_XY, cube_task

    m, info = scene.build_scene(["cube"], {"cube": Placement(*CUBE_XY)})
    cfg = env_lib.EnvConfig(image_size=16, horizon=40, render_wrist=False, events=False, event_fps=20.0)
    env = env_lib.Env(m, info, [cube_task(info)], cfg)
    src = env_video_source(env, task_ids=[0], steps=STEPS, policy="random", start_steps=(1, 3), hold_steps=2,
                           batch=3, render_chunk=40, seed=1)
    src.prefetch(range(3))  # one vmapped program for the three trajectories
    return src


def _ref_qpos(qtrace, start, ts, dt_ctrl, dt_phys, quat_blocks):
    """Float64 reference: the state shown at video time t is that at start*dt_ctrl + t - dt_phys (>= 0),
    linear between physics states, quaternions normalised-linear on the shorter arc."""
    q = np.asarray(qtrace, np.float64)
    out = []
    for t in ts:
        u = max((start * dt_ctrl + t - dt_phys) / dt_phys, 0.0)
        j = int(np.floor(u + 1e-9))
        w = u - j if u - j > 1e-9 else 0.0
        a, b = q[j], q[min(j + 1, len(q) - 1)]
        x = a + w * (b - a)
        for blk in quat_blocks:
            qa, qb = a[blk], b[blk]
            if qa @ qb < 0:
                qb = -qb
            n = qa + w * (qb - qa)
            x[blk] = n / np.linalg.norm(n)
        out.append(x)
    return np.stack(out)


def test_control_frames_are_the_env_observations(cube_source):
    src = cube_source
    ts = DATA.hi_times_s()
    frames = src(0, ts)
    assert frames.shape == (len(ts), 16, 16, 3) and frames.dtype == np.float32
    assert 0.0 <= frames.min() and frames.max() <= 1.0 and frames.std() > 0.05
    tr = src.trajectory(0, rgb=True)
    start = tr["start"]
    assert 1 <= start <= 3 and tr["rgb"].shape == (src.length + 1, 16, 16, 3)
    # frame k * s is the env's agentview after control step start + k (both render chunks hold some)
    s = DATA.frames_per_step
    np.testing.assert_allclose(frames[::s], tr["rgb"][start:start + STEPS], atol=1e-5)
    assert np.abs(tr["rgb"][start + STEPS - 1] - tr["rgb"][start]).max() > 0.05  # the robot moved
    # the cached trace is the one simulated afresh (deterministic per id)
    np.testing.assert_array_equal(src.trajectory(0)["qpos"], tr["qpos"])


def test_frames_show_interpolated_physics_states(cube_source):
    src = cube_source
    ts = DATA.hi_times_s()
    tr = src.trajectory(1)
    quat = [np.arange(a, a + 4) for a in src._quat[:, 0]]
    assert len(quat) == 1  # the cube's free joint
    ref = _ref_qpos(tr["qpos"], tr["start"], ts, 0.05, 0.005, quat)
    got = src.frame_qpos(1, ts)
    np.testing.assert_allclose(got, ref, atol=2e-6)
    j0, j1, w = src.frame_index(1, ts)
    assert np.all(w[::DATA.frames_per_step] == 0) and np.any((w > 0.1) & (w < 0.9))
    np.testing.assert_array_equal(got[::DATA.frames_per_step],
                                  tr["qpos"][(tr["start"] + np.arange(STEPS)) * 10 - 1])
    moving = np.abs(tr["qpos"][j1] - tr["qpos"][j0]).max(-1) > 1e-4
    mid = moving & (w > 0)
    assert mid.any()
    lo, hi = np.minimum(tr["qpos"][j0], tr["qpos"][j1]), np.maximum(tr["qpos"][j0], tr["qpos"][j1])
    assert np.all((got[mid, :7] >= lo[mid, :7] - 1e-6) & (got[mid, :7] <= hi[mid, :7] + 1e-6))


def test_pseudo_event_dataset_and_trajectory_ids(cube_source):
    src = cube_source
    data = build_dataset(DATA, [0, 1], src)
    assert data.rgb.shape == (2, STEPS, 16, 16, 3) and data.ts.shape == (2, STEPS, 16, 16, 2)
    np.testing.assert_array_equal(np.asarray(data.n_dropped), [0, 0])
    assert float(data.prei[:, 1:].max()) > 0 and float(data.ts[:, 1:].max()) > 0  # the motion made events
    assert not np.any(np.asarray(data.prei[:, 0]))
    np.testing.assert_array_equal(np.asarray(data.rgb[1]), src(1, DATA.hi_times_s())[::DATA.frames_per_step])
    # every id is its own episode (the held-out id 2 shares no trajectory with the training ids)
    q = [src.trajectory(i)["qpos"] for i in range(3)]
    assert not np.allclose(q[0], q[1]) and not np.allclose(q[1], q[2]) and not np.allclose(q[0], q[2])
    plans = [src.episode(i) for i in range(3)]
    assert all(p["task"] == 0 and not p["expert"] and 1 <= p["start"] <= 3 for p in plans)
    assert src.episode(7)["start"] == src.episode(7)["start"]


def test_validation(cube_source):
    src = cube_source
    env = src.env
    good = dict(task_ids=[0], steps=STEPS, policy="random")
    for kw, msg in [({"policy": "greedy"}, "policy must be one of"), ({"policy": "expert"}, "needs the env's expert"),
                    ({"task_ids": [1]}, r"task indices in \[0, 1\)"), ({"task_ids": []}, "task indices"),
                    ({"steps": 1}, "steps must be an int >= 2"), ({"start_steps": (3, 1)}, "start_steps"),
                    ({"start_steps": (0, 38)}, "exceed the env horizon 40"), ({"batch": 0}, "batch")]:
        with pytest.raises(ValueError, match=msg):
            EnvVideoSource(env, **{**good, **kw})
    with pytest.raises(ValueError, match="must be an eventvla_jax.sim.env.Env"):
        EnvVideoSource("env", **good)
    with pytest.raises(ValueError, match=r"ts_s must lie in \[0, \(steps - 1\) \* control_dt = 0.15\]"):
        src(0, np.array([0.0, 0.2]))
    with pytest.raises(ValueError, match="1-D"):
        src(0, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="traj_id"):
        src(-1, np.array([0.0]))
    with pytest.raises(ValueError, match="unknown suite"):
        env_source("kitchen", None, 16, steps=STEPS)
    with pytest.raises(ValueError, match=r"unknown tasks \['fly'\]"):
        env_source("object", ["fly"], 16, steps=STEPS)
    assert jax.tree.leaves(src.episode(0)["key"])
