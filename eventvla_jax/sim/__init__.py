"""MJX tabletop world: scene builder (``scene``), pure-JAX renderer (``render``), the
pure reset/step env core (``env``), LIBERO-style task suites (the catalogue ``catalogue`` with
its goal ``predicates``, their scenes and envs ``suite_scene``; ``tasks`` re-exports both) and
their scripted experts (``expert``); the image function is ``sim.render.render``.  Tasks and
experts plug into :class:`env.TaskSpec`."""
from .env import ACTION_DIM, PROPRIO_DIM, Env, EnvConfig, State, TaskSpec
from .render import RenderModel, cast_depth, make_render_model  # sim.render stays the module
from .scene import OBJECTS, Placement, SceneInfo, build_scene, scene_xml
from .catalogue import SUITE_HORIZON, SUITES, Task, get_suite, get_task
from .suite_scene import make_suite_env

__all__ = [
    "ACTION_DIM", "PROPRIO_DIM", "Env", "EnvConfig", "State", "TaskSpec",
    "RenderModel", "cast_depth", "make_render_model",
    "OBJECTS", "Placement", "SceneInfo", "build_scene", "scene_xml",
    "SUITE_HORIZON", "SUITES", "Task", "get_suite", "get_task", "make_suite_env",
]
