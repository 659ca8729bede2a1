"""Shared, compiled-once fixtures for the sim tests.

MJX compiles slowly on the CPU (tens of seconds per jitted function), so one
small env (a 4 cm cube on the table, 32x32 images, events on, 4 envs) is built
per session and its jitted reset/step are reused by every env test.
The floating gripper needs no ``--xla_cpu_use_fusion_emitters=false`` (that
flag is for jointed arms; see the report of the sim core).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eventvla_jax.sim import env as env_lib
from eventvla_jax.sim import scene
from eventvla_jax.sim.scene import Placement

N_ENVS = 4
CUBE_XY = (-0.05, 0.0)
LIFT_SUCCESS_Z = 0.12  # success when the cube's bottom is this high (m)


def cube_task(info):
    adr = info.qpos_adr["cube"]

    def init(key, qpos0):
        xy = jnp.asarray(CUBE_XY, jnp.float32) + jax.random.uniform(key, (2,), minval=-0.02, maxval=0.02)
        return qpos0.at[adr:adr + 2].set(xy)

    def success(info_, data):
        return data.qpos[adr + 2] > LIFT_SUCCESS_Z

    return env_lib.TaskSpec("lift_cube", "pick up the green cube", init, success)


@pytest.fixture(scope="session")
def cube_env():
    m, info = scene.build_scene(["cube"], {"cube": Placement(*CUBE_XY)})
    cfg = env_lib.EnvConfig(image_size=32, horizon=150)
    return env_lib.Env(m, info, [cube_task(info)], cfg)


@pytest.fixture(scope="session")
def reset_state(cube_env):
    keys = jax.random.split(jax.random.PRNGKey(0), N_ENVS)
    state = cube_env.reset_batch(keys, np.zeros(N_ENVS, np.int64))
    jax.block_until_ready(state)
    return state
