"""LIBERO-style task suites (4 suites x 10 tasks on shared MJX scenes): one import for both halves.

* :mod:`.catalogue` -- what the tasks are: :class:`Task` / :class:`Pose`, ``SUITES``, the suites'
  objects and fixture places, horizons, task selection by name or index;
* :mod:`.suite_scene` -- how a suite becomes a scene and an env: collision exclusions, the coarse
  collision model, task groups and :func:`make_suite_env`.

Every public name of both modules is re-exported here (``from eventvla_jax.sim import tasks``).
"""
from .catalogue import (DROP, FIX, GROCERIES, HALF_PI, PARK_X, REST, RIGHT_OF_PLATE, SUITE_HORIZON, SUITE_NAMES,
                        SUITE_OBJECTS, SUITES, WAIT_STEPS, Pose, Task, drawer_floor, get_suite, get_task, park_position,
                        suite_horizon, support_height, task_indices_of)
from .suite_scene import (CoarseCollisions, build_suite_scene, coarse_collisions, exclusions, make_suite_env,
                          scene_groups, scene_objects, suite_exclusions, suite_layout, suite_scene_xml, task_entries,
                          task_groups, task_movers)

__all__ = [
    "DROP", "FIX", "GROCERIES", "HALF_PI", "PARK_X", "REST", "RIGHT_OF_PLATE", "SUITE_HORIZON", "SUITE_NAMES",
    "SUITE_OBJECTS", "SUITES", "WAIT_STEPS", "Pose", "Task", "drawer_floor", "get_suite", "get_task", "park_position",
    "suite_horizon", "support_height", "task_indices_of",
    "CoarseCollisions", "build_suite_scene", "coarse_collisions", "exclusions", "make_suite_env", "scene_groups",
    "scene_objects", "suite_exclusions", "suite_layout", "suite_scene_xml", "task_entries", "task_groups",
    "task_movers",
]
