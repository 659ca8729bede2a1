"""What the main job does with an experiment: :class:`RunConfig` and the fine-tuned methods (:data:`METHODS`).

The named run presets (``tiny``, ``small``, ``paper``) are in ``configs/runs.py``:
``configs.get("tiny", "run")``.  A :class:`RunConfig` names an experiment config
(``configs.get(name)``: policy + the three stages' training settings) and says what the
end-to-end job does with it: which suites / tasks get demos and evaluation, how many demos per
task, which methods (policy variants) are fine-tuned, which of them are evaluated with the event
pathway on and off, how many rollouts per task under which low-light levels, and the batch sizes.
The env's image size is the policy's (``PolicyConfig.image_size``).

Methods (:data:`METHODS`): each is the experiment's policy config with a few fields replaced
(one Table 3 / Table 10 row).  ``eventvla`` is the experiment's own policy (query routing);
every method is fine-tuned by stage 3 (``train_eventvla``) from the same stage-1 checkpoint and
(if it has an event encoder) the same stage-2 event encoder.  An evaluation entry is a method
name, optionally with ``:no_events`` (the trained model with its event pathway off at inference,
"Ours w/o event") or ``:no_images`` (its RGB zeroed at inference, as ``TrainConfig.image_dropout`` zeroes it in
training: "Ours w/o image", the fused policy on its events alone; a deviation from the paper).  The controls ``blind`` (proprio + language) and ``events_only`` (+ events) get no image
from stage 3 on (``PolicyConfig.blind``; stage 1 still saw images): if ``blind`` comes close to ``rgb_only``,
the tasks do not need vision.  ``rgb_only_ll`` / ``eventvla_ll``: the same policies with stage 3 trained on
low-light-augmented RGB (``TrainConfig.low_light_prob`` = 0.5; a documented deviation from the paper, reported as
its own row).
"""
from __future__ import annotations

import dataclasses
from typing import Mapping, Optional

from eventvla_jax import degrade
from eventvla_jax.events.source import EVENT_FRAME_MODES
from eventvla_jax.sim.catalogue import SHIFTABLE_SUITES
from eventvla_jax.sim.env import COLLISION_MODELS


@dataclasses.dataclass(frozen=True)
class Method:
    """A fine-tuned policy variant: ``label`` in the tables, ``overrides`` of the experiment's
    PolicyConfig (field -> value; empty = the experiment's own policy), ``row`` its Table 3 group,
    ``train``: overrides of the experiment's stage-3 TrainConfig (e.g. low-light augmentation)."""

    label: str
    overrides: Mapping[str, object]
    row: str
    train: Mapping[str, object] = dataclasses.field(default_factory=dict)


METHODS: Mapping[str, Method] = {
    "eventvla": Method("Ours", {}, "Interface: query routing (ours)"),
    "rgb_only": Method("RGB only", {"fusion": "none", "aux": "none"}, "Repr.: no event"),
    # a deviation from the paper, as its own row: stage 3 sees degraded RGB (one of the low-light levels, p = 0.5)
    "rgb_only_ll": Method("RGB only + low-light aug.", {"fusion": "none", "aux": "none"}, "Repr.: no event, aug.",
                          {"low_light_prob": 0.5}),
    "eventvla_ll": Method("Ours + low-light aug.", {}, "Interface: query routing, aug.", {"low_light_prob": 0.5}),
    "unified": Method("Unified enc.", {"fusion": "unified"}, "Interface: unified encoding"),
    "adapter": Method("RGB/event adapter", {"fusion": "adapter"}, "Interface: RGB/event adapter"),
    "no_common": Method("w/o common queries", {"queries": "no_common"}, "Query: w/o common"),
    "no_event_queries": Method("w/o event queries", {"queries": "no_event"}, "Query: w/o event"),
    "reg_none": Method("Reg. none", {"aux": "none"}, "Reg.: none"),
    "reg_no_mask": Method("Reg. w/o mask", {"aux": "no_mask"}, "Reg.: w/o mask"),
    # controls (does the benchmark need vision / events?): no image in stage 3 or at evaluation
    "blind": Method("Blind (no image)", {"fusion": "none", "aux": "none", "blind": True}, "Control: no image, no events"),
    "events_only": Method("Events only", {"blind": True}, "Control: events, no image"),
}
NO_EVENTS = ":no_events"
# the trained model with its RGB (agentview and wrist view) zeroed at inference, as TrainConfig.image_dropout
# zeroes it in training: the fused policy run on its events alone (a deviation from the paper, its own row)
NO_IMAGES = ":no_images"


def eval_label(entry: str) -> str:
    """Display name of an evaluation entry (``eventvla:no_events`` -> ``Ours w/o event``,
    ``eventvla:no_images`` -> ``Ours w/o image``)."""
    name, no_ev = split_eval(entry)
    return METHODS[name].label + (" w/o event" if no_ev else " w/o image" if no_images(entry) else "")


def split_eval(entry: str) -> tuple[str, bool]:
    """``"m"`` -> ``("m", False)``; ``"m:no_events"`` -> ``("m", True)``; ``"m:no_images"`` -> ``("m", False)``
    (its images: :func:`no_images`)."""
    if entry.endswith(NO_EVENTS):
        return entry[: -len(NO_EVENTS)], True
    if entry.endswith(NO_IMAGES):
        return entry[: -len(NO_IMAGES)], False
    return entry, False


def no_images(entry: str) -> bool:
    """Whether the evaluation entry runs its model with the RGB zeroed (``m:no_images``)."""
    return entry.endswith(NO_IMAGES)


def _positive(owner: str, name: str, v, lo: int = 1, allow_none: bool = False) -> None:
    if allow_none and v is None:
        return
    if not isinstance(v, int) or isinstance(v, bool) or v < lo:
        raise ValueError(f"{owner}.{name} must be an int >= {lo}{' or None' if allow_none else ''}, got {v!r}")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What ``run_all`` does (see the module docstring).

    experiment: name of an experiment config (``configs.get(name)``); suites: suite names;
    tasks: None (every task of every suite) or ``{suite: (task names,)}`` (suites missing from
    the mapping get every task); demos_per_task, demo_seed, demo_batch: demo generation;
    methods: names of
    :data:`METHODS` to fine-tune (``eventvla`` first is customary); evals: evaluation entries
    (``method`` or ``method:no_events``; default: every method, with ``eventvla:no_events``
    right after ``eventvla`` when it is trained); trials: rollouts per task and level; levels: low-light level names
    (``degrade.LEVEL_NAMES``); seed: evaluation seed (episodes depend only on seed, task, trial);
    eval_batch: envs per compiled rollout batch (per level); max_steps: control steps per
    episode including the wait steps (None = the suite horizon); wait_steps: no-op steps first;
    videos: write a GIF per method x suite x level; latency_iters / latency_warmup: timed /
    warm-up calls of the policy for the ΔLat column (batch 1); event_fps: frames per second the
    event camera's DVS emulator sees (demos and evaluation; a whole number of frames per 20 Hz control
    step: 100 renders 5 sub-frames per step, 20 only the observation frame, like a simulator run on
    LIBERO's 20 fps videos); layout_shift: metres by which each episode (demos and evaluation) moves the task's
    layout by one random offset (``EnvConfig.layout_shift``; every suite, fixtures stay; 0 = LIBERO-like fixed layouts);
    replan: control steps of each predicted action chunk the evaluation executes before it calls the policy
    again (``RolloutConfig.replan``; None = the whole chunk, K; 1..K: more often, closer to closed loop);
    event_frames: the DVS sub-frames of demos and evaluation, ``"render"`` (each rendered) or ``"interp"``
    (interpolated in log intensity from one render per control step; ``EnvConfig.event_frames``, docs/env.md);
    collisions: the suite scenes' collision model of demos and evaluation, ``"coarse"`` (the default,
    ``sim.tasks.coarse_collisions``) or ``"full"`` (``EnvConfig.collisions``; runs made before coarse became
    the default were ``"full"``: pass it to resume or pair with them).
    """

    name: str
    experiment: str
    suites: tuple = ("spatial", "object", "goal", "long")
    tasks: Optional[Mapping[str, tuple]] = None
    demos_per_task: int = 50
    demo_seed: int = 0
    demo_batch: int = 64
    methods: tuple = ("eventvla", "rgb_only")
    evals: Optional[tuple] = None
    trials: int = 50
    levels: tuple = tuple(degrade.LEVEL_NAMES)
    seed: int = 0
    eval_batch: int = 50
    max_steps: Optional[int] = None
    wait_steps: int = 10
    videos: bool = False
    latency_iters: int = 200
    latency_warmup: int = 10
    event_fps: float = 100.0
    layout_shift: float = 0.0
    replan: Optional[int] = None
    event_frames: str = "render"
    collisions: str = "coarse"

    def __post_init__(self):
        own = "RunConfig"
        if not isinstance(self.name, str) or not self.name or "/" in self.name:
            raise ValueError(f"{own}.name must be a non-empty str without '/', got {self.name!r}")
        if not isinstance(self.experiment, str) or not self.experiment:
            raise ValueError(f"{own}.experiment must be an experiment config name, got {self.experiment!r}")
        for f in ("suites", "methods", "levels"):
            v = getattr(self, f)
            if isinstance(v, str) or not isinstance(v, (tuple, list)) or not v:
                raise ValueError(f"{own}.{f} must be a non-empty tuple of names, got {v!r}")
            if len(set(v)) != len(v):
                raise ValueError(f"{own}.{f} has duplicates: {list(v)}")
            object.__setattr__(self, f, tuple(v))
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise ValueError(f"unknown methods {bad}; valid methods are {list(METHODS)}")
        for lv in self.levels:
            degrade.get_level(lv)  # ValueError listing the valid names
        evals = self.evals
        if evals is None:
            evals = tuple(e for m in self.methods for e in ((m, m + NO_EVENTS) if m == "eventvla" else (m,)))
        if isinstance(evals, str) or not isinstance(evals, (tuple, list)) or not evals:
            raise ValueError(f"{own}.evals must be a non-empty tuple of evaluation entries, got {evals!r}")
        for e in evals:
            m, no_ev = split_eval(e) if isinstance(e, str) else (None, False)
            if m not in self.methods:
                raise ValueError(f"evaluation entry {e!r} must be a trained method (one of {list(self.methods)}), "
                                 f"optionally with {NO_EVENTS!r} or {NO_IMAGES!r}")
            if no_ev and METHODS[m].overrides.get("fusion") == "none":
                raise ValueError(f"evaluation entry {e!r}: method {m!r} has no event pathway to switch off")
            if no_images(e) and (METHODS[m].overrides.get("fusion") == "none" or METHODS[m].overrides.get("blind")):
                raise ValueError(f"evaluation entry {e!r}: method {m!r} "
                                 + ("sees no image to zero" if METHODS[m].overrides.get("blind") else
                                    "has no event pathway to act without its images"))
        if len(set(evals)) != len(evals):
            raise ValueError(f"{own}.evals has duplicates: {list(evals)}")
        object.__setattr__(self, "evals", tuple(evals))
        if self.tasks is not None:
            if not isinstance(self.tasks, Mapping):
                raise ValueError(f"{own}.tasks must be None or a mapping suite -> task names, got {self.tasks!r}")
            norm = {}
            for s, names in self.tasks.items():
                if s not in self.suites:
                    raise ValueError(f"{own}.tasks names suite {s!r}, which is not in suites {list(self.suites)}")
                if isinstance(names, str) or not isinstance(names, (tuple, list)) or not names:
                    raise ValueError(f"{own}.tasks[{s!r}] must be a non-empty tuple of task names, got {names!r}")
                if len(set(names)) != len(names):
                    raise ValueError(f"{own}.tasks[{s!r}] has duplicates: {list(names)}")
                norm[s] = tuple(names)
            object.__setattr__(self, "tasks", norm)
        for f in ("demos_per_task", "demo_batch", "trials", "eval_batch", "latency_iters"):
            _positive(own, f, getattr(self, f))
        for f in ("demo_seed", "seed", "wait_steps", "latency_warmup"):
            _positive(own, f, getattr(self, f), lo=0)
        _positive(own, "max_steps", self.max_steps, allow_none=True)
        if self.max_steps is not None and self.max_steps <= self.wait_steps:
            raise ValueError(f"{own}.max_steps={self.max_steps} must exceed wait_steps={self.wait_steps}")
        if isinstance(self.event_fps, bool) or not isinstance(self.event_fps, (int, float)) or self.event_fps <= 0:
            raise ValueError(f"{own}.event_fps must be a positive number, got {self.event_fps!r}")
        if self.replan is not None and (not isinstance(self.replan, int) or isinstance(self.replan, bool)
                                        or self.replan < 1):
            raise ValueError(f"{own}.replan must be None (the whole chunk) or an int >= 1, got {self.replan!r}")
        if self.event_frames not in EVENT_FRAME_MODES:
            raise ValueError(f"{own}.event_frames must be 'render' or 'interp', got {self.event_frames!r}")
        if self.collisions not in COLLISION_MODELS:
            raise ValueError(f"{own}.collisions must be one of {list(COLLISION_MODELS)}, got {self.collisions!r}")
        v = self.layout_shift
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 0.1:
            raise ValueError(f"{own}.layout_shift must be a number of metres in [0, 0.1], got {v!r}")
        if v > 0 and any(s not in SHIFTABLE_SUITES for s in self.suites):
            raise ValueError(f"{own}.layout_shift={v} is defined for the {list(SHIFTABLE_SUITES)} suites only; "
                             f"suites are {list(self.suites)}")
        if not isinstance(self.videos, bool):
            raise ValueError(f"{own}.videos must be a bool, got {self.videos!r}")

    def task_names(self, suite: str) -> Optional[tuple]:
        """Task names of ``suite`` in this run (None = every task of the suite)."""
        return None if self.tasks is None else self.tasks.get(suite)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["tasks"] = None if self.tasks is None else {s: list(v) for s, v in self.tasks.items()}
        return d
