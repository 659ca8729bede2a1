"""Scene assembly of the task suites: one MJX scene and one :class:`~.env.Env` per suite or task group.

All tasks of a suite share ONE scene (the union of their objects, :data:`.catalogue.SUITE_OBJECTS`):
fixtures (cabinet, stove, microwave, wine rack) sit at one place for the whole suite, free objects a
task does not use are parked on the floor behind the camera (``PARK_X``), so :func:`make_suite_env`
gives one :class:`~.env.Env` (one ``jit``) with the task index in the state.  Collision pairs that no
task can bring together (objects never on the table at once, a drawer's inside and the objects of
tasks that never use it) are excluded (:func:`suite_exclusions`): the ``"full"`` collision model.
``make_suite_env`` builds by default (``EnvConfig.collisions="coarse"``) a coarser one with far fewer MJX
contact slots (:func:`coarse_collisions`; ``build_suite_scene(suite, coarse=True)``); ``make_suite_env(suite,
cfg, tasks=group)`` the scene of a task
group only (:func:`task_groups`, :func:`scene_groups`).
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Sequence, Union

import mujoco

from . import scene as scene_lib
from .catalogue import FIX, PARK_X, SHIFTABLE_SUITES, SUITE_OBJECTS, Task, get_suite, suite_horizon, task_indices_of
from .env import Env, EnvConfig
from .scene import Placement


def suite_layout(suite: str) -> dict:
    """Placements for :func:`scene.build_scene`: fixtures at their suite place, free objects parked."""
    get_suite(suite)
    layout = dict(FIX[suite])
    free = [n for n in SUITE_OBJECTS[suite] if scene_lib.OBJECTS[n].kind == "free"]
    for i, n in enumerate(free):
        layout[n] = Placement(PARK_X + 0.3 * (i // 6), -0.75 + 0.3 * (i % 6), dz=scene_lib.FLOOR_Z)
    return layout


def _referenced(task: Task) -> set:
    """Names a task's plan and initial joints refer to, with every '/'-prefix (a region
    ``'wooden_cabinet/drawer_top/inside'`` gives ``'wooden_cabinet'`` and ``'wooden_cabinet/drawer_top'``)."""
    refs = [k for k, _ in task.joints]
    for step in task.plan:
        for arg in step[1:]:
            if isinstance(arg, str):
                refs.append(arg)
            elif isinstance(arg, tuple) and arg and arg[0] == "near":
                refs.append(arg[1])
    out = set()
    for r in refs:
        bits = r.split("/")
        out.update("/".join(bits[:i]) for i in range(1, len(bits) + 1))
    return out


def exclusions(objects, tasks) -> tuple:
    """Body pairs of a scene of ``objects`` shared by ``tasks`` that can never meet, for
    ``build_scene(exclude=...)``.

    An object is *on the table* in a task when the task poses it (the others stand parked on the
    floor, 30 cm apart); a fixture or part is *used* by a task whose plan or initial joints name it.

    * two free objects that no task puts on the table together;
    * a free object and a fixture with a hull (cabinet, microwave) that no task with that object
      on the table uses: the object meets the fixture's hull box instead of its walls (scene.py),
      and none of its parts (closed, they lie inside the hull);
    * a free object and a part's inner body (a drawer's floor and walls) when no task with that
      object on the table uses that part: a closed drawer's inside is out of reach (its front
      panel, in the part body, still collides).
    Sorted tuple of (body, body) name pairs.
    """
    present = [{p.name for p in t.poses} for t in tasks]
    return _exclusions(objects, present, [_referenced(t) for t in tasks], present)


def _exclusions(objects, present, used, near) -> tuple:
    """:func:`exclusions` with ``near[i]``: the objects of task ``i`` that may meet the fixtures
    and parts that task uses (``present[i]``: its objects on the table, ``used[i]``: its names)."""
    free = [n for n in objects if scene_lib.OBJECTS[n].kind == "free"]

    def meets(obj, name):
        return any(obj in s and name in u for s, u in zip(near, used))

    out = []
    for i, a in enumerate(free):
        for b in free[i + 1:]:
            if not any(a in s and b in s for s in present):
                out.append((a, b))
    for fx in objects:
        spec = scene_lib.OBJECTS[fx]
        for a in free:
            coarse = bool(spec.hull) and not meets(a, fx)
            if coarse:
                out.append((a, f"{fx}/inner"))
            for part in spec.parts:
                pname = f"{fx}/{part.name}"
                if coarse:
                    out.append((a, pname))
                if part.inner and (coarse or not meets(a, pname)):
                    out.append((a, f"{pname}/inner"))
    return tuple(sorted(out))


def suite_exclusions(suite: str) -> tuple:
    """:func:`exclusions` of ``suite``'s shared scene and its 10 tasks."""
    return exclusions(SUITE_OBJECTS[suite], get_suite(suite))


_MOVE_STEPS = ("pick", "place", "insert", "push")


def task_movers(task: Task) -> set:
    """Free objects ``task`` moves on purpose: those its plan picks, places, inserts or pushes, and
    those it poses on a support above the table (``Pose.z > 0``: they start on or in something)."""
    return {st[1] for st in task.plan if st[0] in _MOVE_STEPS} | {p.name for p in task.poses if p.z != 0.0}


def task_entries(task: Task) -> set:
    """(object, target) pairs: ``task``'s plan puts ``object`` into/onto a region of ``target``
    (every '/'-prefix of the region name: ``'wooden_cabinet'``, ``'wooden_cabinet/drawer_top'``)."""
    out = set()
    for st in task.plan:
        if st[0] in ("place", "insert") and isinstance(st[2], str):
            bits = st[2].split("/")
            out.update((st[1], "/".join(bits[:i])) for i in range(1, len(bits)))
    return out


@dataclasses.dataclass(frozen=True)
class CoarseCollisions:
    """Arguments of :func:`scene.build_scene` for a coarse collision model (see :func:`coarse_collisions`).

    exclude: sorted (body, body) pairs; hulls: free containers given a hull body;
    detail: sorted (container, object) pairs that keep the container's walls.
    """

    exclude: tuple
    hulls: tuple
    detail: tuple


def coarse_collisions(objects, tasks) -> CoarseCollisions:
    """The coarse collision model (``EnvConfig.collisions``'s default) of a scene of ``objects`` shared by ``tasks``: fewer MJX
    contact slots and constraint rows, the same free joints, masses and drawn geoms.

    On top of :func:`exclusions` (whose pairs stay excluded):

    1. every free container (bowl, ramekin, basket, tray, mugs: objects with a ``shell``) gets a
       collision-only hull box (:func:`scene.container_hull`: its open box closed at the rim, same
       outside) that replaces its walls for the table, the floor, every fixture and part, and every
       free object that no task's plan puts into it (``task_entries``: place / insert into
       ``'<container>/...'``).  Only an object put into a container can touch the inside of its
       walls; the outside is the same box.  The gripper keeps the walls (grasps hold one wall);
    2. a free object meets a fixture's walls (``'<fixture>/inner'``), its parts and their insides
       only when some task that *moves* it (``task_movers``: picked, placed, inserted, pushed, or
       posed on a support) uses that fixture / part, instead of any task with it on the table; it
       meets the fixture's hull otherwise (an object at rest away from the fixture, whose closed
       parts lie inside the hull; tests/sim/test_coarse.py checks that such objects start clear
       of every part their tasks open);
    3. the gripper and a part that no task uses (plan or initial joints): its body and its inside
       (a drawer's front panel, bar, floor and walls; the stove knob): the gripper cannot open it, so
       it stays closed inside its fixture's hull, as every object of rules 1-2 assumes.

    Approximation: a policy that drops an object over a container its tasks never fill sees it
    rest on the rim instead of falling in (no success predicate of the suites asks for that).
    """
    objects = list(objects)
    present = [{p.name for p in t.poses} for t in tasks]
    used = [_referenced(t) for t in tasks]
    moved = [task_movers(t) & s for t, s in zip(tasks, present)]
    entries = set().union(*(task_entries(t) for t in tasks)) if tasks else set()
    exclude = set(exclusions(objects, tasks)) | set(_exclusions(objects, present, used, moved))
    all_used = set().union(*used) if used else set()
    for fx in objects:
        for part in scene_lib.OBJECTS[fx].parts:
            pname = f"{fx}/{part.name}"
            if pname not in all_used:
                bodies = (pname,) + ((f"{pname}/inner",) if part.inner else ())
                exclude.update((g, b) for g in scene_lib.GRIPPER_BODIES for b in bodies)
    hulls = tuple(n for n in objects if scene_lib.OBJECTS[n].kind == "free" and scene_lib.OBJECTS[n].shell)
    detail = tuple(sorted((c, o) for o, c in entries if c in hulls and o in objects and o != c))
    return CoarseCollisions(tuple(sorted(exclude)), hulls, detail)


def scene_objects(suite: str, tasks: Optional[Sequence[Union[int, str]]] = None) -> tuple:
    """Objects of the scene of ``tasks`` of ``suite`` (None: the shared scene, :data:`SUITE_OBJECTS`):
    every fixture of the suite and the free objects some of the tasks poses, in the suite's order."""
    if tasks is None:
        get_suite(suite)
        return tuple(SUITE_OBJECTS[suite])
    sel = [get_suite(suite)[i] for i in task_indices_of(suite, tasks)]
    posed = {p.name for t in sel for p in t.poses}
    return tuple(n for n in SUITE_OBJECTS[suite] if scene_lib.OBJECTS[n].kind != "free" or n in posed)


def task_groups(suite: str, max_free: int = 5) -> tuple:
    """A partition of ``suite``'s task indices into groups that together pose at most ``max_free``
    free objects (a task that poses more joins only a group it adds nothing to): each group's scene
    (``make_suite_env(suite, tasks=group)``) drops the parked objects of the other groups, whose
    dofs and contact rows the MJX solver pays for at every physics step.  Greedy, deterministic:
    each task (in index order) joins the group its objects enlarge least, else starts one."""
    if not isinstance(max_free, int) or max_free < 1:
        raise ValueError(f"max_free must be an int >= 1, got {max_free!r}")
    groups, objs = [], []
    for i, t in enumerate(get_suite(suite)):
        mine = {p.name for p in t.poses if scene_lib.OBJECTS[p.name].kind == "free"}
        cap = max(max_free, len(mine))
        fits = [(len(mine - o), len(o | mine), g) for g, o in enumerate(objs) if len(o | mine) <= cap]
        if fits:
            _, _, g = min(fits)
            groups[g].append(i)
            objs[g] |= mine
        else:
            groups.append([i])
            objs.append(set(mine))
    return tuple(tuple(g) for g in groups)


def scene_groups(suite: str, tasks: Optional[Sequence[Union[int, str]]] = None, max_free: int = 5) -> list:
    """The envs of a split run of ``tasks`` (names or indices; None: all): ``[None]`` (the shared
    scene, ``make_suite_env(suite)``) when :func:`task_groups` gives one group, else each group's
    selected tasks as a tuple of suite indices (in the order of ``tasks``; empty groups dropped)."""
    idx = task_indices_of(suite, tasks)
    groups = task_groups(suite, max_free)
    if len(groups) == 1:
        return [None]
    out = [tuple(i for i in idx if i in g) for g in groups]
    return [g for g in out if g]


def suite_scene_xml(suite: str, *, coarse: bool = False, tasks: Optional[Sequence[Union[int, str]]] = None) -> str:
    """MJCF text of the suite's shared scene, or of the scene of ``tasks`` only (see
    :func:`build_suite_scene`)."""
    if not isinstance(coarse, bool):
        raise ValueError(f"coarse must be a bool, got {coarse!r}")
    objects = list(scene_objects(suite, tasks))
    sel = [get_suite(suite)[i] for i in task_indices_of(suite, tasks)]
    layout = {k: v for k, v in suite_layout(suite).items() if k in objects}
    if not coarse:
        excl = suite_exclusions(suite) if tasks is None else exclusions(objects, sel)
        return scene_lib.scene_xml(objects, layout, exclude=excl)
    cc = coarse_collisions(objects, sel)
    return scene_lib.scene_xml(objects, layout, exclude=cc.exclude, hulls=cc.hulls, detail=cc.detail)


def build_suite_scene(suite: str, *, coarse: bool = False, tasks: Optional[Sequence[Union[int, str]]] = None):
    """(mujoco.MjModel, SceneInfo) of the suite's shared scene (pairs that never meet excluded,
    see :func:`suite_exclusions`): the full collision model.  coarse=True: the coarser model of
    :func:`coarse_collisions` (fewer MJX contact slots / constraint rows; same bodies with joints,
    masses and drawn geoms; extra hidden hull bodies and geoms).  tasks: the scene of those tasks
    only (:func:`scene_objects`; exclusions from those tasks)."""
    xml = suite_scene_xml(suite, coarse=coarse, tasks=tasks)
    m = mujoco.MjModel.from_xml_string(xml)
    return m, scene_lib.scene_info(m, list(scene_objects(suite, tasks)))


def make_suite_env(suite: str, cfg: Optional[EnvConfig] = None, *, coarse: Optional[bool] = None,
                   tasks: Optional[Sequence[Union[int, str]]] = None) -> Env:
    """One :class:`Env` over all 10 tasks of ``suite`` (task index = position in ``SUITES[suite]``).

    cfg: env settings (default ``EnvConfig()``); its horizon is replaced by :func:`suite_horizon`;
    ``cfg.layout_shift`` > 0 moves each episode's layout by a common random offset (the fixtures stay; docs/env.md);
    ``cfg.collisions`` picks the collision model: ``"coarse"`` (the default, :func:`coarse_collisions`) or
    ``"full"``.  coarse: None (``cfg.collisions``) or a bool that overrides it (the env's cfg records the
    model it got).
    tasks: opt-in, a subset of the suite's tasks (names or indices; e.g. a group of
    :func:`task_groups`): the env holds only those (task index = position in ``tasks``) in a scene
    without the other tasks' parked objects (fewer dofs and contact rows: cheaper physics).  A key
    starts a task in the same state as in the shared scene (the parked objects lie outside the
    views, so the first observations agree too); later states differ only through the solver
    (its line search is shared by all dofs of an env): sub-millimetre over a long-suite episode
    (``experiments/check_split_scene.py``).
    """
    idx = task_indices_of(suite, tasks)
    cfg = EnvConfig() if cfg is None else cfg
    if not isinstance(cfg, EnvConfig):
        raise ValueError(f"cfg must be an EnvConfig, got {type(cfg).__name__}")
    if coarse is not None:
        if not isinstance(coarse, bool):
            raise ValueError(f"coarse must be None or a bool, got {coarse!r}")
        cfg = dataclasses.replace(cfg, collisions="coarse" if coarse else "full")
    if cfg.layout_shift > 0 and suite not in SHIFTABLE_SUITES:
        raise ValueError(f"EnvConfig.layout_shift={cfg.layout_shift} is defined for the {list(SHIFTABLE_SUITES)} "
                         f"suites only (their tasks mark what stands on a fixture); suite {suite!r} places objects "
                         "on fixtures it does not: use layout_shift=0")
    cfg = dataclasses.replace(cfg, horizon=suite_horizon(suite))
    m, info = build_suite_scene(suite, coarse=cfg.collisions == "coarse", tasks=tasks)
    # the jitter is drawn over the suite's free objects (the shared scene's own list), so a key
    # starts a task alike in the shared scene and in any subset scene
    draw = [n for n in SUITE_OBJECTS[suite] if scene_lib.OBJECTS[n].kind == "free"]
    return Env(m, info, [get_suite(suite)[i].spec(info, draw, cfg.layout_shift) for i in idx], cfg)
