"""LIBERO-Cross evaluation: every task of every suite, N trials per task, under each level, for each method.

The library behind ``experiments/eval_cross.py`` (its command line) and ``experiments/run_all.py``'s
eval stage.  A method is ``NAME=DIR`` (:func:`parse_method`; a run dir holding ``checkpoints/`` or the
checkpoints dir itself; latest step), ``:no_events`` runs it with the event pathway off.  Everything is
validated (names, checkpoints, policy / env compatibility) before any rollout runs.  Writes
``<out>/<run>/results.md`` (``out_dir`` of :func:`evaluate`), ``results.json`` (Wilson 95 % intervals,
seeds, checkpoints), ``success_vs_level.png`` and, with ``--videos``, ``videos/<method>_<suite>_<level>.gif``
(RGB | degraded RGB | PREI of the first episode).  Episodes depend only on (seed, task, trial):
the same checkpoints and seed reproduce the results exactly.

Event camera: by default the env's DVS emulator + PREI.  ``--event-source PATH`` replaces it, for
every method that uses events, by the frozen RGB-to-event simulator of a run of
``experiments/train_rgb2event.py`` (PATH: its run dir or its ``checkpoints``; latest step), fed
the clean control-rate frames: its PREI head (``learned_prei``) for ``event_repr='prei'``
policies, its time-surface head (``learned_ts``) for ``event_repr='time_surface'``; a ``:KIND``
suffix pins the head and must fit every such policy.  A missing or unreadable checkpoint, a
head that does not fit a policy's ``event_repr`` (e.g. ``learned_ts`` for a PREI policy), another
image size, or no method using events is an error before anything runs.  results.json records
the simulator (``meta.event_source``: path, step, config, head per method).

Tokenizer: the checkpoint's ``meta.tokenizer`` if saved, else a word vocabulary built from the
instructions of all evaluated suites (recorded in results.json).

Library use (``experiments/run_all.py``): :func:`evaluate` takes the same settings as keyword
arguments (tasks optionally per suite, an expected policy config per method) and returns the
counts, the metadata and the written paths.
"""
from __future__ import annotations

import os
import re
import sys
import time
from typing import Callable, Mapping, NamedTuple, Optional, Sequence, TextIO, Union

from .. import degrade
from ..events.source import EVENT_FRAME_MODES, LEARNED_OF_REPR
from ..model import PolicyConfig, WordTokenizer
from ..sim.env import COLLISION_MODELS, EnvConfig
from . import report, rollout, sweep

DEFAULT_SUITES = ("spatial", "object", "goal", "long")


class MethodSpec(NamedTuple):
    """One evaluated method: table ``name``, checkpoint ``path`` (run dir or its ``checkpoints``),
    ``use_events`` (False = event pathway off), ``expect`` (None, or the PolicyConfig the
    checkpoint must hold: another variant / config raises ValueError before anything runs), ``use_images``
    (False = the policy's RGB zeroed at inference: ``RolloutConfig.use_images``)."""

    name: str
    path: str
    use_events: bool = True
    expect: Optional[PolicyConfig] = None
    use_images: bool = True


def parse_method(spec: str) -> MethodSpec:
    """``NAME=DIR[:no_events|:no_images]`` -> its :class:`MethodSpec` (``:no_events``: the event pathway off;
    ``:no_images``: the RGB zeroed, the events kept, as ``run_all``'s ``METHOD:no_images`` entry)."""
    usage = f"--method must be NAME=DIR[:no_events|:no_images], got {spec!r}"
    if "=" not in spec:
        raise ValueError(usage)
    name, path = spec.split("=", 1)
    use_events = use_images = True
    if path.endswith(":no_events"):
        path, use_events = path[: -len(":no_events")], False
    elif path.endswith(":no_images"):
        path, use_images = path[: -len(":no_images")], False
    if not name.strip() or not path:
        raise ValueError(usage)
    return MethodSpec(name.strip(), path, use_events, use_images=use_images)


# policy event_repr -> the simulator head that produces it (events.source.LEARNED_OF_REPR)
SOURCE_KIND_OF_REPR = LEARNED_OF_REPR
_KIND_SUFFIXES = {**{k: k for k in LEARNED_OF_REPR.values()}, **LEARNED_OF_REPR, "ts": LEARNED_OF_REPR["time_surface"]}


class EventSourceSpec(NamedTuple):
    """A learned event camera: ``path`` of a simulator run (``train_rgb2event.py``'s run dir or its
    ``checkpoints``), ``kind`` None (per policy, :data:`SOURCE_KIND_OF_REPR`) or 'learned_prei' /
    'learned_ts' (every event policy must take that head)."""

    path: str
    kind: Optional[str] = None


def parse_event_source(spec: Union[str, EventSourceSpec]) -> EventSourceSpec:
    """``PATH[:KIND]`` (KIND: learned_prei | learned_ts, or prei | ts | time_surface) -> EventSourceSpec."""
    if isinstance(spec, EventSourceSpec):
        path, kind = spec.path, spec.kind
    elif isinstance(spec, (str, os.PathLike)):
        path, kind = os.fspath(spec), None
        head, sep, tail = path.rpartition(":")
        if sep and tail in _KIND_SUFFIXES:
            path, kind = head, tail
    else:
        raise ValueError(f"--event-source must be PATH[:KIND], got {type(spec).__name__}")
    if kind is not None and kind not in _KIND_SUFFIXES:
        raise ValueError(f"--event-source kind must be one of {sorted(set(_KIND_SUFFIXES.values()))}, got {kind!r}")
    if not path:
        raise ValueError(f"--event-source must be PATH[:KIND] with a simulator run dir, got {spec!r}")
    return EventSourceSpec(path, None if kind is None else _KIND_SUFFIXES[kind])


def _sim_run_dir(path: str) -> str:
    """The simulator run dir of ``path`` (a run dir, or its ``checkpoints`` folder)."""
    path = os.path.abspath(path)
    if os.path.basename(path) == "checkpoints" and not os.path.isdir(os.path.join(path, "checkpoints")):
        return os.path.dirname(path)
    return path


def load_event_source(spec: Union[str, EventSourceSpec], policies: Sequence[tuple]) -> dict:
    """Load and check a learned event camera for ``policies`` = ``[(method name, PolicyConfig, use_events)]``.

    Raises (before anything runs) :class:`~eventvla_jax.train.checkpoint.CheckpointError` for a missing
    or unreadable simulator checkpoint, ValueError if no method uses events, if a method's
    ``event_repr`` has no simulator head or does not fit ``spec.kind``, or if the simulator's image
    size / control rate differ from the policy's / env's.  Returns ``{"run_dir", "step", "config"
    (RGB2EventConfig), "kinds": {method: kind}, "sources": {kind: EventSource}}`` (``kinds`` lists the
    methods that use events)."""
    from ..rgb2event import load_simulator, make_event_source

    spec = parse_event_source(spec)
    users = [(n, pc) for n, pc, use_ev in policies if use_ev and pc.has_events]
    if not users:
        raise ValueError(f"--event-source {spec.path} is given but no evaluated method uses events (all are RGB "
                         "only or run with :no_events)")
    kinds = {}
    for name, pc in users:
        need = SOURCE_KIND_OF_REPR.get(pc.event_repr)
        if need is None:
            raise ValueError(f"--event-source: method {name!r} has event_repr={pc.event_repr!r}; the RGB-to-event "
                             f"simulator predicts only {sorted(SOURCE_KIND_OF_REPR)} maps "
                             f"({sorted(SOURCE_KIND_OF_REPR.values())})")
        if spec.kind is not None and spec.kind != need:
            raise ValueError(f"--event-source {spec.path}:{spec.kind} does not fit method {name!r}: its policy has "
                             f"event_repr={pc.event_repr!r} ({pc.event_channels}-channel maps), which needs the "
                             f"simulator head {need!r}; pass :{need} or no kind")
        kinds[name] = need
    run_dir = _sim_run_dir(spec.path)
    model, scfg, side = load_simulator(run_dir)  # missing / not a simulator / unreadable -> CheckpointError
    env_hz = 1.0 / EnvConfig().control_dt
    if abs(scfg.data.control_hz - env_hz) > 1e-6:
        raise ValueError(f"--event-source {run_dir}: the simulator was trained at {scfg.data.control_hz:g} Hz "
                         f"control frames; the env runs at {env_hz:g} Hz")
    for name, pc in users:
        if (scfg.data.height, scfg.data.width) != (pc.image_size, pc.image_size):
            raise ValueError(f"--event-source {run_dir}: the simulator was trained on {scfg.data.height}x"
                             f"{scfg.data.width} frames; method {name!r} has a {pc.image_size} px policy")
    sources = {k: make_event_source(k, model=model) for k in sorted(set(kinds.values()))}
    return {"run_dir": run_dir, "step": int(side["step"]), "config": scfg, "kinds": kinds, "sources": sources}


def checkpoint_dir(path: str) -> str:
    """A trained stage folder's ``checkpoints/`` (or ``path`` itself when it is one)."""
    sub = os.path.join(path, "checkpoints")
    return sub if os.path.isdir(sub) else path


def policy_env_config(pc, *, events: bool, event_fps: float = EnvConfig.event_fps, layout_shift: float = 0.0,
                      event_frames: str = "render", collisions: str = "coarse") -> EnvConfig:
    """The env a policy of config ``pc`` is evaluated in: its image size, history, wrist view and event camera;
    ``events``: whether the env runs its DVS (the policy reads the env's events)."""
    return EnvConfig(image_size=pc.image_size, history=pc.history_len, render_wrist=pc.use_wrist,
                     events=bool(events), event_fps=event_fps, layout_shift=float(layout_shift),
                     event_camera=pc.event_camera, event_frames=event_frames, collisions=collisions)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_") or "x"


def evaluate(methods: Sequence[MethodSpec], *, out_dir: Union[str, os.PathLike], suites: Sequence[str],
             levels: Sequence[str], trials: int, seed: int = 0, batch: int = 50,
             tasks: Union[None, Sequence[str], Mapping[str, Sequence[str]]] = None, replan: Optional[int] = None,
             wait_steps: int = 10, max_steps: Optional[int] = None, videos: bool = False, video_every: int = 2,
             env_factory: Optional[Callable] = None, progress: Optional[TextIO] = sys.stderr,
             extra_meta: Optional[dict] = None, event_source: Union[None, str, EventSourceSpec] = None,
             split: Optional[bool] = None, event_fps: float = EnvConfig.event_fps, resume: bool = True,
             layout_shift: float = 0.0, event_frames: str = "render", collisions: str = "coarse",
             compile_threads: Optional[int] = None) -> dict:
    """Evaluate ``methods`` on every (suite, task, level), ``trials`` episodes each; write the report.

    tasks: None (every task of each suite), task names applied to every suite, or a mapping
    ``suite -> task names`` (suites not in it: every task).  ``env_factory(suite, EnvConfig) -> Env``
    replaces the suite registry (tests use a tiny env).  event_source: None (the env's DVS) or a
    learned event camera ``PATH[:KIND]`` / :class:`EventSourceSpec` (module doc, :func:`load_event_source`).
    split: each suite runs as one env per group of ``sim.tasks.task_groups`` (episodes keyed by the
    suite's task indices, so they start as in the shared scene; not with ``env_factory``); None (the
    default): on unless ``env_factory`` is given; False: every suite in its shared scene.
    layout_shift: ``EnvConfig.layout_shift`` of every episode (m; object and spatial suites; 0 = the fixed layouts).
    event_frames: ``EnvConfig.event_frames`` of the env's DVS ("render": every sub-frame rendered; "interp":
    interpolated from one render per control step).
    collisions: ``EnvConfig.collisions`` of the suite scenes ("coarse", the default, or "full").
    compile_threads: the distinct rollouts that have episodes to run are compiled before any runs, this many
    at a time (:func:`.sweep.precompile_many`: XLA compiles outside the GIL, so on a many-core host the
    methods' rollouts compile side by side); None (default): ``min(4, os.cpu_count())``; 1: one after another.
    resume: take the counts of units (one method on one suite or task group) that an earlier, interrupted
    evaluation into ``out_dir`` finished with the same settings (``eventvla_jax.eval.units``; not with
    ``videos``, whose frames are not recorded); every finished unit is recorded either way.
    Every name, checkpoint and policy / env combination is checked before any rollout runs.  Returns ``{"counts":
    {method: {level: {suite: (successes, n)}}}, "per_task", "phases", "episodes": {method: {level: {suite:
    {task: "0110..."}}}} (each task's episodes by trial, "1" = solved: the paired record), "meta": dict,
    "markdown", "json", "plot": paths, "videos": [paths]}``.
    """
    suites, levels = list(suites), list(levels)
    # ---------------------------------------------------------------- validation, nothing runs yet
    for lv in levels:
        degrade.get_level(lv)
    split = (env_factory is None) if split is None else bool(split)
    if split and env_factory is not None:
        raise ValueError("split builds the suites' task-group scenes itself; it takes no env_factory")
    if env_factory is None:
        rollout.check_suites(suites)
        env_factory = rollout.suite_env
    for name, v, lo in (("--trials", trials, 1), ("--batch", batch, 1), ("--wait-steps", wait_steps, 0),
                        ("--video-every", video_every, 1)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be >= {lo}, got {v}")
    if event_frames not in EVENT_FRAME_MODES:
        raise ValueError(f"event_frames must be 'render' or 'interp', got {event_frames!r}")
    if collisions not in COLLISION_MODELS:
        raise ValueError(f"collisions must be one of {list(COLLISION_MODELS)}, got {collisions!r}")
    if compile_threads is None:
        compile_threads = max(1, min(4, os.cpu_count() or 1))
    if not isinstance(compile_threads, int) or isinstance(compile_threads, bool) or compile_threads < 1:
        raise ValueError(f"compile_threads must be an int >= 1, got {compile_threads!r}")
    EnvConfig(event_fps=event_fps, layout_shift=layout_shift, event_frames=event_frames)  # bad values: ValueError here
    if not methods:
        raise ValueError("no method to evaluate")
    for m in methods:
        if not isinstance(m, MethodSpec):
            raise ValueError(f"methods must be MethodSpec entries, got {type(m).__name__}")
    names = [m.name for m in methods]
    if len(set(names)) != len(names):
        raise ValueError(f"method names must be unique, got {names}")
    if isinstance(tasks, Mapping):
        bad = sorted(set(tasks) - set(suites))
        if bad:
            raise ValueError(f"tasks are given for suites {bad} that are not evaluated (suites: {suites})")
        suite_tasks = {s: (list(tasks[s]) if s in tasks else None) for s in suites}
    else:
        suite_tasks = {s: (None if tasks is None else list(tasks)) for s in suites}
    for m in methods:
        if not isinstance(m.use_images, bool):
            raise ValueError(f"method {m.name!r}: use_images must be a bool, got {m.use_images!r}")
    images_of = {m.name: m.use_images for m in methods}  # False: RGB zeroed at inference
    policies = {}
    for m in methods:
        # missing / unreadable -> CheckpointError; another config than m.expect -> ValueError
        model, side = rollout.load_policy(checkpoint_dir(m.path), expect=m.expect)
        policies[m.name] = (model, side, m.use_events, checkpoint_dir(m.path))
        if not m.use_images and (model.cfg.blind or not (m.use_events and model.cfg.has_events)):
            raise ValueError(f"method {m.name!r}: use_images=False needs a policy that sees images and acts on its "
                             f"events (blind={model.cfg.blind}, events {'on' if m.use_events else 'off'}, "
                             f"fusion={model.cfg.fusion!r})")
    learned = None
    if event_source is not None:  # the simulator checkpoint and its fit to every event policy
        learned = load_event_source(event_source, [(n, p[0].cfg, p[2]) for n, p in policies.items()])
    kind_of = {} if learned is None else learned["kinds"]

    def env_cfg(model, use_events, kind=None):
        pc = model.cfg  # a learned event camera runs in the rollout: the env needs no DVS then
        return policy_env_config(pc, events=use_events and pc.has_events and kind is None, event_fps=event_fps,
                                 layout_shift=layout_shift, event_frames=event_frames, collisions=collisions)

    groups = {}  # suite -> [(task group (suite indices) or None: the shared scene), ...]
    for suite in suites:
        if split:
            from ..sim import tasks as tasks_lib

            groups[suite] = tasks_lib.scene_groups(suite, suite_tasks[suite])  # unknown task names -> ValueError
        else:
            groups[suite] = [None]
    envs = {}
    for suite in suites:
        for name, (model, _, use_events, _) in policies.items():
            ecfg = env_cfg(model, use_events, kind_of.get(name))
            for g in groups[suite]:
                if (suite, g, ecfg) not in envs:
                    envs[(suite, g, ecfg)] = (env_factory(suite, ecfg) if g is None
                                              else rollout.suite_env(suite, ecfg, tasks=g))
    # one default vocabulary over every evaluated suite (sorted: independent of the order)
    default_tok = WordTokenizer.from_instructions(sorted({t.instruction for e in envs.values() for t in e.tasks}))
    used_default = False
    compiled, rollouts = {}, {}
    cfg_rollout = dict(replan=replan, wait_steps=wait_steps, max_steps=max_steps,
                       video_every=video_every if videos else 0)
    for suite in suites:
        for name, (model, side, use_events, _) in policies.items():
            kind = kind_of.get(name)
            ecfg = env_cfg(model, use_events, kind)
            rollouts[(suite, name)] = []
            for g in groups[suite]:
                env = envs[(suite, g, ecfg)]
                # unknown task names -> ValueError; a group env holds just its selected tasks
                task_idx = rollout.task_indices(env, suite_tasks[suite] if g is None else None)
                tok_json = (side.get("meta") or {}).get("tokenizer")
                tok = WordTokenizer.from_json(tok_json) if tok_json else default_tok
                used_default |= not tok_json
                key = (suite, g, ecfg, model.cfg, use_events, images_of[name], tok.to_json(), kind)
                if key not in compiled:  # methods of one config share one compiled rollout
                    rc = rollout.RolloutConfig(use_events=use_events, use_images=images_of[name], **cfg_rollout)
                    src = None if kind is None else learned["sources"][kind]
                    compiled[key] = rollout.make_rollout(env, model, rc, tokenizer=tok, event_source=src)  # compat
                rollouts[(suite, name)].append((compiled[key], task_idx, g, tok.to_json()))
    # ---------------------------------------------------------------- run
    import jax
    from flax import nnx

    from . import units

    out_dir = os.fspath(out_dir)
    store = units.UnitStore(out_dir, enabled=resume and not videos)
    digests = {n: units.params_digest(nnx.state(p[0])) for n, p in policies.items()}
    counts = {name: {lv: {} for lv in levels} for name in names}
    per_task = {name: {lv: {} for lv in levels} for name in names}  # method -> level -> suite -> task -> [k, n]
    phases = {name: {lv: {} for lv in levels} for name in names}  # method -> level -> suite -> task -> {phase: n}
    episodes = {name: {lv: {} for lv in levels} for name in names}  # method -> level -> suite -> task -> "0110..."
    video_paths = []
    # seconds compiling the rollouts (0 for those read from the persistent compilation cache but the lookup) and
    # running the episodes of the units run here (not those reused from an earlier run)
    # trace_s / lower_s / xla_s: the compiles' phases summed over rollouts (they overlap when compile_threads > 1);
    # cache_hits: rollouts whose executable came from the persistent compilation cache
    timing = {"compile_s": 0.0, "compiles": 0, "trace_s": 0.0, "lower_s": 0.0, "xla_s": 0.0, "cache_hits": 0,
              "run_s": 0.0, "episodes": 0}

    def unit_of(suite, name, ro, task_idx, g, tok_json) -> dict:
        """The evaluation unit (one method on one suite or task group): its settings, the key of its record."""
        model, side, use_events, ckpt = policies[name]
        env_names = [t.name for t in ro.env.tasks]
        kind = kind_of.get(name)
        return {"suite": suite, "method": name, "group": None if g is None else list(g),
                "tasks": [env_names[int(t)] for t in task_idx], "checkpoint": os.path.abspath(ckpt),
                "step": int(side["step"]), "params_sha256": digests[name], "use_events": bool(use_events),
                **({} if images_of[name] else {"use_images": False}),
                "policy_config": model.cfg.to_dict(), "tokenizer": tok_json, "levels": levels,
                "trials": trials, "seed": seed, "batch": batch, "replan": replan, "wait_steps": wait_steps,
                "max_steps": max_steps, "event_fps": event_fps,
                **({"layout_shift": float(layout_shift)} if layout_shift else {}),
                **({"event_frames": event_frames} if event_frames != "render" else {}),
                **({"collisions": collisions} if collisions != "full" else {}),
                "event_source": None if kind is None else [kind, learned["run_dir"], learned["step"]]}

    # every distinct rollout with episodes left to run, compiled up front, compile_threads at a time
    jobs, seen = [], set()
    for suite in suites:
        for name in names:
            for ro, task_idx, g, tok_json in rollouts[(suite, name)]:
                if (id(ro) not in seen and not isinstance(ro.fn, jax.stages.Compiled)
                        and not store.has(unit_of(suite, name, ro, task_idx, g, tok_json))):
                    seen.add(id(ro))
                    jobs.append((ro, nnx.state(policies[name][0]), levels, batch))
    if jobs:
        if progress is not None:
            progress.write(f"compiling {len(jobs)} rollout(s) ({len(levels)} levels x {batch} envs), "
                           f"{min(compile_threads, len(jobs))} at a time ...")
            progress.flush()
        each, wall = sweep.precompile_many(jobs, threads=compile_threads)
        timing["compile_s"] += wall
        timing["compiles"] += len(jobs)
        timing["trace_s"] += sum(c.trace_s for c in each)
        timing["lower_s"] += sum(c.lower_s for c in each)
        timing["xla_s"] += sum(c.xla_s for c in each)
        timing["cache_hits"] += sum(bool(c.cache_hit) for c in each)
        if progress is not None:
            progress.write(f" {wall:.1f} s; each: {'; '.join(c.describe() for c in each)}\n")
    for suite in suites:
        for name in names:
            model, side, use_events, ckpt = policies[name]
            frames = None
            for ro, task_idx, g, tok_json in rollouts[(suite, name)]:
                env_names = [t.name for t in ro.env.tasks]
                label = f"{name} / {suite}" + ("" if g is None else f" tasks {','.join(map(str, g))}")
                unit = unit_of(suite, name, ro, task_idx, g, tok_json)
                rec = store.get(unit)
                if rec is None:
                    params = nnx.state(model)
                    # its rollout was compiled up front (every unit without a record is in the pre-pass)
                    t_run = time.perf_counter()
                    res = sweep.run_suite(ro, params, levels, trials=trials, seed=seed, batch_envs=batch,
                                          tasks=task_idx, key_ids=g, name=label, progress=progress)
                    timing["run_s"] += time.perf_counter() - t_run
                    timing["episodes"] += int(res.trials.sum())
                    rec = {"totals": {lv: list(c) for lv, c in res.totals().items()},
                           "per_task": {lv: {env_names[t]: [int(res.successes[i, j]), int(res.trials[i, j])]
                                             for j, t in enumerate(res.tasks)} for i, lv in enumerate(res.levels)}}
                    if res.phases is not None:
                        rec["phases"] = res.phase_counts(env_names)
                    if res.outcomes is not None:
                        rec["episodes"] = res.outcome_strings(env_names)
                    store.put(unit, rec)
                    frames = res.frames if frames is None else frames  # the videos show the first group
                elif progress is not None:
                    progress.write(f"{label}: finished by an earlier run (counts from {units.UNIT_DIR}/)\n")
                for lv in levels:
                    s_, n_ = rec["totals"][lv]
                    s0, n0 = counts[name][lv].get(suite, (0, 0))
                    counts[name][lv][suite] = (s0 + int(s_), n0 + int(n_))
                    per_task[name][lv].setdefault(suite, {}).update(
                        {t: [int(k), int(n)] for t, (k, n) in rec["per_task"][lv].items()})
                    if "phases" in rec:  # units evaluated before phases were recorded have none
                        phases[name][lv].setdefault(suite, {}).update(rec["phases"][lv])
                    if "episodes" in rec:  # nor the per-episode outcomes (no paired comparison for those)
                        episodes[name][lv].setdefault(suite, {}).update(rec["episodes"][lv])
            if videos and frames is not None:
                os.makedirs(os.path.join(out_dir, "videos"), exist_ok=True)
                for i, lv in enumerate(levels):
                    fr = {k: frames[k][i] for k in ("rgb", "degraded", "events")}
                    p = os.path.join(out_dir, "videos", f"{_slug(name)}_{suite}_{lv}.gif")
                    video_paths.append(report.write_gif(p, fr, fps=20.0 / video_every))
    meta = {
        "seed": seed, "trials_per_task": trials, "batch": batch, "suites": suites, "levels": levels,
        "tasks": tasks if not isinstance(tasks, Mapping) else {s: list(v) for s, v in tasks.items()},
        "replan": replan, "wait_steps": wait_steps, "max_steps": max_steps, "split": bool(split), "event_fps": event_fps,
        "layout_shift": float(layout_shift), "event_frames": event_frames, "collisions": collisions,
        "units_reused": store.reused,
        # where the episodes were rolled out: this process's card for the units run here, the recorded one for
        # those reused (a report assembled elsewhere still names the card that made its counts)
        "units_device": units.describe_devices(timing["episodes"] > 0 or store.reused == 0, store.reused_devices),
        "timing": timing,
        "methods": {n: {"checkpoint": d, "step": int(side["step"]), "use_events": ue,
                        **({} if images_of[n] else {"use_images": False}),
                        "policy_config": m.cfg.to_dict(), "tokenizer_from_checkpoint": bool(
                            (side.get("meta") or {}).get("tokenizer"))}
                    for n, (m, side, ue, d) in policies.items()},
        "per_task": per_task,
        "phases": phases,
        "episodes": episodes,
        **dict(extra_meta or {}),
    }
    if used_default:
        meta["default_tokenizer"] = default_tok.to_json()
    if learned is not None:
        meta["event_source"] = {"path": learned["run_dir"], "step": learned["step"],
                                "simulator": learned["config"].name, "simulator_config": learned["config"].to_dict(),
                                "kinds": dict(learned["kinds"])}
        for n in names:
            meta["methods"][n]["event_source"] = learned["kinds"].get(n)
    paths = report.write_report(out_dir, counts, levels, suites, meta=meta)
    paths["videos"] = video_paths
    paths["counts"] = counts
    paths["per_task"] = per_task
    paths["phases"] = phases
    paths["episodes"] = episodes
    paths["meta"] = meta
    return paths

