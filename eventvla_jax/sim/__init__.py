"""MJX tabletop world: scene builder (``scene``), pure-JAX renderer (``render``) and the
pure reset/step env core (``env``); the image function is ``sim.render.render``.  Tasks and experts plug into :class:`env.TaskSpec`."""
from .env import ACTION_DIM, PROPRIO_DIM, Env, EnvConfig, State, TaskSpec
from .render import RenderModel, cast_depth, make_render_model  # sim.render stays the module
from .scene import OBJECTS, Placement, SceneInfo, build_scene, scene_xml

__all__ = [
    "ACTION_DIM", "PROPRIO_DIM", "Env", "EnvConfig", "State", "TaskSpec",
    "RenderModel", "cast_depth", "make_render_model",
    "OBJECTS", "Placement", "SceneInfo", "build_scene", "scene_xml",
]
