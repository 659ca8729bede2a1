"""Shared, built-once fixtures of the eval tests: a bare-gripper MJX scene (no objects), two
hand-made tasks, 16 px envs with and without events, a tiny policy and its tokenizer."""
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.model import EventVLAPolicy, WordTokenizer, get_config
from eventvla_jax.sim import env as env_lib
from eventvla_jax.sim import scene

HORIZON, WAIT, SUCCESS_T = 8, 2, 3
LEVELS = ["clean", "ll_dark"]
NOOP = np.array([0, 0, 0, 0, 0, 0, -1], np.float32)


def _tasks():
    dt = env_lib.EnvConfig().control_dt
    timed = env_lib.TaskSpec("timed", "pick up the cube", lambda k, q: q,
                             lambda info, d: d.time > (SUCCESS_T - 0.5) * dt)
    never = env_lib.TaskSpec("never", "open the drawer", lambda k, q: q, lambda info, d: d.time < 0)
    return [timed, never]


@pytest.fixture(scope="session")
def model_info():
    return scene.build_scene([], {})


def _env(model_info, **kw):
    m, info = model_info
    cfg = env_lib.EnvConfig(**{"image_size": 16, "horizon": HORIZON, "history": 1, "render_wrist": False, **kw})
    return env_lib.Env(m, info, _tasks(), cfg)


@pytest.fixture(scope="session")
def env_ev(model_info):
    return _env(model_info, events=True)


@pytest.fixture(scope="session")
def env_plain(model_info):
    return _env(model_info, events=False)


@pytest.fixture(scope="session")
def tokenizer():
    return WordTokenizer.from_instructions([t.instruction for t in _tasks()])


PCFG = get_config("tiny", image_size=16, history_len=1, chunk_len=4)


@pytest.fixture(scope="session")
def policy():
    return EventVLAPolicy(PCFG, rngs=nnx.Rngs(0))


