"""The main job (``experiments/run_all.py``): demos -> stage 1 -> stage 2 -> stage 3 per method -> evaluation -> latency -> report.

    python experiments/run_all.py --config tiny             # CPU, minutes
    python experiments/run_all.py --config small            # one GPU
    python experiments/run_all.py --config paper            # the paper's protocol (base model)
        [--out runs/<config>] [--stages demos,pretrain_rgb,...] [--force STAGE[,STAGE]] [--dry-run] [--quiet]
        [--event-source runs/<config>/rgb2event[:learned_prei|:learned_ts]]
    python experiments/run_all.py --from results/policies/NAME.manifest.json   # evaluate released policies

Stages, in order (``--stages`` / ``--force`` take these names; ``train`` means every
``train_<method>``), each in its own folder of ``--out`` (default ``runs/<config>``):

* ``demos``           ``demos/``: scripted-expert demos of the run's tasks
  (``eventvla_jax.data.generate.generate_demos``, one call per suite; resumable per task).
* ``pretrain_rgb``    ``pretrain_rgb/``: stage 1, the RGB policy (action loss) on the demos.
* ``distill_events``  ``distill_events/``: stage 2, the event encoder from the stage-1 RGB encoder.
* ``train_<method>``  ``train_<method>/``: stage 3 (LoRA + new modules, Eq. 12) of every method of
  the run config (``configs/runs.py``, :mod:`eventvla_jax.pipeline.runs`).  ``eventvla`` (the experiment's own policy) starts from
  the stage-1 and stage-2 checkpoints directly.  Another variant (other fusion / queries / aux:
  another parameter tree) starts from ``train_<method>/init/``: a step-0 checkpoint of the
  variant holding the stage-1 backbone, queries and action head (where path and shape match)
  and the stage-2 event encoder; its interface and event head (which stages 1 and 2 do not
  train) keep their initialisation (listed in that checkpoint's meta).  So every method is
  fine-tuned from the same pretrained backbone and event encoder with the same recipe.
* ``eval``            ``eval/``: closed-loop sweep (``eventvla_jax.eval.cross.evaluate``) of every evaluation
  entry over suites x tasks x levels x trials; ``results.md`` / ``results.json`` / plot / videos.
  The event camera is the env's DVS emulator, or with ``--event-source`` the learned one (below).
* ``latency``         ``latency/``: one jitted policy call of every evaluated checkpoint at batch 1
  (``eventvla_jax.eval.latency.measure_interleaved``): median / p90 ms and ΔLat against ``RGB only``.
* ``report``          ``results/report.md`` (+ ``report.json``, ``success_vs_level.png``): the
  Table 1/2 layout (success rate with Wilson 95 % interval per level x suite) and the Table 3
  layout (SR at the hardest level evaluated, ΔLat).  ``report.json`` also holds each training
  stage's final losses (``training``) and loss curves (``curves``: ``eventvla_jax.train.curves``,
  at most 100 binned points per stage).

Learned event camera (``--event-source PATH[:KIND]``): the evaluation stage only -- demos and every
training stage keep the DVS emulator, and latency times the policy call alone -- runs every
event method's rollouts with the frozen RGB-to-event simulator of a ``train_rgb2event.py`` run
(PATH: its run dir or its ``checkpoints``) fed the clean control-rate frames: its PREI head, as
the run's policies read PREI (``KIND`` pins the head and must fit: ``learned_ts`` for a PREI
policy is an error).  The checkpoint (missing / unreadable / not a simulator), its image size and its fit to
every evaluated event policy are checked before anything runs.  The simulator (path, kind, step)
is part of the eval stage's settings: on a run evaluated with another camera add ``--force eval``
(the report is redone; demos, training and latency are reused).  results.json and the report
name it.

Resuming: a stage folder holds ``stage.json`` (written when the stage starts: its settings
and the ids of the stage outputs it reads) and ``done.json`` (written last, atomically, with
the wall time, a summary and a fresh id).  A stage with ``done.json`` whose settings and inputs
still match is skipped; one without it resumes (training from its latest checkpoint, demos per
task); one whose inputs were redone since (e.g. after ``--force pretrain_rgb``) is stale and is
run again from scratch when selected.  ``--reuse RUN_DIR`` first hard-links the finished demos and
training stages of another folder whose settings and inputs equal this run's (``StageJob.adopt``).  Settings that differ from the run config, a folder not
made by run_all, or checkpoints of another variant / config are errors -- as are unknown
suite, task, level, method or stage names and missing inputs -- raised before anything runs.
"""
from __future__ import annotations

import argparse
import atexit
import dataclasses
import os
import shutil
import sys
import time
from typing import Callable, Optional, Sequence, TextIO

import configs
from eventvla_jax.pipeline import compile_cache
from eventvla_jax.pipeline import lock as run_lock
from eventvla_jax.pipeline import overrides as _overrides
from eventvla_jax.pipeline.engine import (DONE, START, Stage, StageJob, check_out_dir, has_checkpoint,
                                          read_record)
from eventvla_jax.pipeline.jsonio import write_json_atomic
from eventvla_jax.pipeline.paths import ROOT
from eventvla_jax.pipeline.provenance import code_tag as _tag, source_digest

EVAL_UNITS = "units"  # eval.units.UNIT_DIR (not imported here: the planner stays free of jax)
from eventvla_jax.pipeline.runs import METHODS, RunConfig, eval_label, no_images, split_eval


FIXED_STAGES = ("demos", "pretrain_rgb", "distill_events")
FINAL_STAGES = ("eval", "latency", "report")


# ------------------------------------------------------------------------------------------ backend


@dataclasses.dataclass
class Backend:
    """The heavy functions a job calls (tests substitute cheap ones).

    generate_demos(suite, out_dir, *, demos_per_task, tasks, env_cfg, seed, batch_envs, progress, split) -> dict
    (``split=True``: each task in its task group's scene, as the evaluation runs it);
    pretrain_rgb / distill_events / train_eventvla: ``eventvla_jax.train.stages``;
    evaluate: ``eventvla_jax.eval.cross.evaluate`` (given ``event_source=`` only under ``--event-source``);
    measure_latency([(model, use_events), ...], *, batch, iters, warmup) -> [dict] (``eventvla_jax.eval.latency.measure_interleaved``);
    count_demos(demos_dir) -> {(suite, task): episodes on disk} (:func:`count_demos` by default).
    """

    generate_demos: Callable
    pretrain_rgb: Callable
    distill_events: Callable
    train_eventvla: Callable
    evaluate: Callable
    measure_latency: Callable
    count_demos: Optional[Callable] = None  # demos_dir -> {(suite, task): episodes}; None: read the shards


def count_demos(demos_dir: str) -> dict:
    """``{(suite, task): episodes}`` of the demo shards under ``demos_dir``."""
    from eventvla_jax.data.demos import find_shards, open_shard

    have: dict = {}
    for p in find_shards(demos_dir):
        meta = open_shard(p).meta
        key = (meta["suite"], meta["task"])
        have[key] = have.get(key, 0) + int(meta["num_episodes"])
    return have


def default_backend() -> Backend:
    """The real functions (imported here: the demo generator only when first used)."""
    from eventvla_jax.eval import cross as eval_cross
    from eventvla_jax.eval import latency as latency_lib
    from eventvla_jax.train import stages

    def generate_demos(*args, **kwargs):
        from eventvla_jax.data.generate import generate_demos as gen

        return gen(*args, **kwargs)

    return Backend(generate_demos=generate_demos, pretrain_rgb=stages.pretrain_rgb,
                   distill_events=stages.distill_events, train_eventvla=stages.train_eventvla,
                   evaluate=eval_cross.evaluate, measure_latency=latency_lib.measure_interleaved)


# ------------------------------------------------------------------------------------------ stages


def method_policy(exp, method: str):
    """The PolicyConfig of ``method`` on experiment ``exp`` (ValueError for impossible combinations)."""
    over = dict(METHODS[method].overrides)
    return exp.policy.replace(**over) if over else exp.policy


# The modules stage 1 trains (RGB pathway, action loss): a variant takes these from the stage-1
# checkpoint; the event encoder comes from stage 2; the interface and the event head (untouched by
# stages 1 and 2) keep the variant's own initialisation.
STAGE1_MODULES = ("backbone", "queries", "action_head")


def transplant_init(exp_m, pretrain_dir: str, distill_dir: Optional[str], out_dir: str) -> dict:
    """Write ``out_dir/checkpoints`` step 0: the variant ``exp_m.policy`` initialised with seed
    ``exp_m.model_seed``, then every parameter of :data:`STAGE1_MODULES` whose path and shape are in
    the stage-1 checkpoint, then (if it has events) the stage-2 event encoder; returns its meta
    (``initialised`` lists the parameters left at their initialisation)."""
    from flax import nnx

    from eventvla_jax.model import EventVLAPolicy
    from eventvla_jax.train.checkpoint import Checkpointer, flatten_state, load_params, read_meta

    model = EventVLAPolicy(exp_m.policy, rngs=nnx.Rngs(exp_m.model_seed))
    src1 = os.path.join(pretrain_dir, "checkpoints")
    side1 = read_meta(src1)
    saved = {}
    for e in side1.get("manifest") or []:
        head, _, rest = e["path"].partition("/")
        if head in ("params", "rest") and "key_impl" not in e:
            saved[rest] = tuple(e["shape"])
    _, mine = flatten_state(nnx.state(model, nnx.Param))
    take = {e["path"] for e in mine
            if e["path"].split("/")[0] in STAGE1_MODULES and saved.get(e["path"]) == tuple(e["shape"])}
    fresh = sorted(e["path"] for e in mine if e["path"] not in take)
    if not take:
        raise ValueError(f"stage-1 checkpoint {src1} shares no parameter with the variant {exp_m.policy.fusion!r}")
    load_params(src1, model, lambda path, x: "/".join(str(p) for p in path) in take)
    meta = {"experiment": exp_m.name, "stage": "init_variant", "policy_config": exp_m.policy.to_dict(),
            "pretrain_checkpoint": {"dir": src1, "step": side1["step"], "params": len(take)},
            "initialised": fresh}
    for k in ("tokenizer", "data", "data_anchors"):
        if k in (side1.get("meta") or {}):
            meta[k] = side1["meta"][k]
    if distill_dir is not None and exp_m.policy.has_events:
        src2 = os.path.join(distill_dir, "checkpoints")
        side2 = load_params(src2, model, nnx.All(nnx.Param, nnx.PathContains("event_encoder")))
        meta["distill_checkpoint"] = {"dir": src2, "step": side2["step"]}
        meta["initialised"] = [p for p in fresh if "event_encoder" not in p.split("/")]
    ck = Checkpointer(os.path.join(out_dir, "checkpoints"), keep=1)
    try:
        ck.save({"params": nnx.state(model, nnx.Param)}, step=0, meta=meta, force=True)
    finally:
        ck.close()
    return meta


def _train_line(res) -> str:
    from eventvla_jax.train.validation import VAL_KEYS

    last = res.history[-1] if res.history else {}
    loss = f", last loss {last['loss']:.4g}" if "loss" in last else ""
    ev = res.evals[-1] if res.evals else {}
    val = ", ".join(f"{k[4:]}={ev[k]:.4g}" for k in VAL_KEYS if k in ev)
    return f"steps {res.start_step}->{res.end_step}{loss}" + (f" | held-out {val}" if val else "")


class Job(StageJob):
    """The stages of one run config in ``out_dir``; :meth:`plan` validates, :meth:`execute` runs.

    Every name (suites, tasks, levels, methods), the experiment config and its image size are
    checked when the job is built; nothing is written until :meth:`execute`.
    """

    tag = "run_all"

    def __init__(self, run: RunConfig, out_dir: str, *, backend: Optional[Backend] = None, experiment=None,
                 progress: Optional[TextIO] = sys.stderr, out: TextIO = sys.stdout, event_source=None,
                 sets: Sequence[str] = ()):
        if not isinstance(run, RunConfig):
            raise ValueError(f"run must be a RunConfig, got {type(run).__name__}")
        self.run_cfg = run
        self.sets = tuple(sets)  # the --set overrides the configs were built with (named in the report)
        self.code = _git_commit()  # the code this process runs (loaded now; a later checkout does not change it)
        self.exp = configs.get(run.experiment) if experiment is None else experiment
        self.out_dir = os.path.abspath(os.fspath(out_dir))
        self.backend = backend
        self.progress, self.out = progress, out
        pol = self.exp.policy
        if not pol.has_events:
            raise ValueError(f"experiment {self.exp.name!r} has fusion='none': stage 2 has no event encoder to distill")
        if pol.event_repr != "prei":
            raise ValueError(f"experiment {self.exp.name!r} has event_repr={pol.event_repr!r}; the demos store PREI")
        self._check_registry()
        self.policies = {m: method_policy(self.exp, m) for m in run.methods}  # invalid combos -> ValueError
        seen: dict = {}
        for m in run.methods:  # two methods that train the same thing would be two rows of one policy
            key = (self.policies[m], self._train_cfg(m))
            if key in seen:
                raise ValueError(f"run.methods: {m!r} trains the same policy with the same stage-3 settings as "
                                 f"{seen[key]!r} under experiment {self.exp.name!r} (e.g. its low_light_prob is "
                                 f"already {self.exp.train.low_light_prob}); drop one of them")
            seen[key] = m
        if run.replan is not None and run.replan > pol.chunk_len:
            raise ValueError(f"run.replan={run.replan} exceeds the policy's action chunk (chunk_len={pol.chunk_len})")
        self.event_source = None if event_source is None else self._check_event_source(event_source)
        self.stages = self._build()

    # -- validation -----------------------------------------------------------------------
    def _check_registry(self) -> None:
        from eventvla_jax.eval import rollout
        from eventvla_jax.sim import tasks as tasks_lib

        rollout.check_suites(self.run_cfg.suites)  # unknown suite -> ValueError listing the valid ones
        for suite in self.run_cfg.suites:
            for t in self.run_cfg.task_names(suite) or ():
                tasks_lib.get_task(suite, t)  # unknown task -> ValueError listing the suite's tasks

    def _check_event_source(self, spec) -> dict:
        """The learned event camera of the eval stage (``--event-source``), loaded and checked against every
        evaluated event policy: ``{"path", "kind", "step", "kinds"}`` (ValueError / CheckpointError)."""
        from eventvla_jax.eval import cross as eval_cross

        spec = eval_cross.parse_event_source(spec)
        entries = [(eval_label(e), self.policies[split_eval(e)[0]], not split_eval(e)[1]) for e in self.run_cfg.evals]
        got = eval_cross.load_event_source(spec, entries)
        return {"path": got["run_dir"], "kind": spec.kind, "step": got["step"], "kinds": got["kinds"]}

    # -- the stage list -------------------------------------------------------------------
    def _dir(self, name: str) -> str:
        return os.path.join(self.out_dir, "results" if name == "report" else name)

    def _build(self) -> list[Stage]:
        r, exp = self.run_cfg, self.exp
        d = self._dir
        from eventvla_jax.sim.env import EnvConfig

        env_cfg = EnvConfig(image_size=exp.policy.image_size, history=exp.policy.history_len,
                            render_wrist=exp.policy.use_wrist, events=True, event_fps=r.event_fps,
                            layout_shift=float(r.layout_shift), event_camera=exp.policy.event_camera,
                            event_frames=r.event_frames, collisions=r.collisions)
        self.env_cfg = env_cfg
        env_rec = dataclasses.asdict(env_cfg)
        if not r.layout_shift:  # absent at the default: earlier runs' settings still match
            del env_rec["layout_shift"]
        # likewise (collisions: absent = "full", the model of every run made before "coarse" became the default)
        for k, default in (("event_camera", "agentview"), ("event_frames", "render"), ("collisions", "full")):
            if env_rec[k] == default:
                del env_rec[k]
        held = {"val_episodes": exp.val_episodes} if exp.val_episodes else {}  # absent at 0: earlier runs match
        stages = [
            Stage("demos", d("demos"), (), {"suites": r.suites, "tasks": r.to_dict()["tasks"],
                                            "demos_per_task": r.demos_per_task, "seed": r.demo_seed,
                                            "env_cfg": env_rec}, self._run_demos),
            Stage("pretrain_rgb", d("pretrain_rgb"), ("demos",),
                  {"policy": exp.policy.to_dict(), "train": _stage_train(exp.pretrain), "model_seed": exp.model_seed,
                   **held},
                  self._run_pretrain, exp.policy, exp.pretrain.num_steps),
            Stage("distill_events", d("distill_events"), ("demos", "pretrain_rgb"),
                  {"policy": exp.policy.to_dict(), "train": _stage_train(exp.distill), "model_seed": exp.model_seed,
                   **held},
                  self._run_distill, exp.policy, exp.distill.num_steps),
        ]
        for m in r.methods:
            pol = self.policies[m]
            deps = ("demos", "pretrain_rgb") + (("distill_events",) if pol.has_events else ())
            tcfg = self._train_cfg(m)
            stages.append(Stage(f"train_{m}", d(f"train_{m}"), deps,
                                {"method": m, "policy": pol.to_dict(), "train": _stage_train(tcfg),
                                 "model_seed": exp.model_seed, **held},
                                lambda resume, m=m: self._run_train(m, resume), pol, tcfg.num_steps))
        trained = tuple(f"train_{split_eval(e)[0]}" for e in r.evals)
        trained = tuple(dict.fromkeys(trained))
        eval_settings = {"evals": r.evals, "suites": r.suites, "tasks": r.to_dict()["tasks"], "levels": r.levels,
                         "trials": r.trials, "seed": r.seed, "max_steps": r.max_steps, "wait_steps": r.wait_steps,
                         "videos": r.videos}
        if r.event_fps != 100.0:  # absent at the default: earlier runs' settings still match
            eval_settings["event_fps"] = r.event_fps
        if r.layout_shift:
            eval_settings["layout_shift"] = float(r.layout_shift)
        if r.replan is not None:  # absent at the default: earlier runs' settings still match
            eval_settings["replan"] = r.replan
        if r.event_frames != "render":  # likewise
            eval_settings["event_frames"] = r.event_frames
        if r.collisions != "full":  # absent = "full": the runs made before "coarse" became the default
            eval_settings["collisions"] = r.collisions
        if self.event_source is not None:  # absent without --event-source: earlier runs' settings still match
            eval_settings["event_source"] = {k: self.event_source[k] for k in ("path", "kind", "step")}
        # a forced or redone evaluation keeps its finished units: each is reused only by a unit of identical
        # settings and weights (eval.units), so e.g. another list of evals re-runs only the new methods
        stages.append(Stage("eval", d("eval"), trained, eval_settings, self._run_eval, keep=(EVAL_UNITS,)))
        stages.append(Stage("latency", d("latency"), trained,
                            {"evals": r.evals, "iters": r.latency_iters, "warmup": r.latency_warmup, "batch": 1},
                            self._run_latency))
        stages.append(Stage("report", d("report"), ("eval", "latency"), {"run": r.name}, self._run_report))
        return stages

    def expand_name(self, name: str) -> Optional[list[str]]:
        if name == "train":
            return [s.name for s in self.stages if s.name.startswith("train_")]
        return super().expand_name(name)

    def alias_hint(self) -> str:
        return " (or 'train', 'all')"

    def outputs_missing(self, s: Stage) -> bool:
        """An imported run's demo shards (not carried by an export) are regenerated from their seeds."""
        return s.name == "demos" and not self._demos_complete()

    def before_execute(self) -> None:
        if self.backend is None:
            self.backend = default_backend()

    def _demos_complete(self) -> bool:
        """Every task of the run has its ``demos_per_task`` episodes in ``demos/`` (False after an import)."""
        from eventvla_jax.sim import tasks as tasks_lib

        counter = (self.backend.count_demos if self.backend is not None and self.backend.count_demos is not None
                   else count_demos)
        have = counter(self._demos_dir())

        r = self.run_cfg
        for suite in r.suites:
            names = r.task_names(suite) or [t.name for t in tasks_lib.get_suite(suite)]
            if any(have.get((suite, n), 0) < r.demos_per_task for n in names):
                return False
        return True

    # -- the stage bodies -------------------------------------------------------------------
    def _demos_dir(self) -> str:
        return self.by_name["demos"].dir

    def _run_demos(self, resume: bool) -> dict:
        r = self.run_cfg
        per_suite, tot = {}, {"demos": 0, "steps": 0, "bytes": 0, "seconds": 0.0}
        for suite in r.suites:
            st = self.backend.generate_demos(suite, self._demos_dir(), demos_per_task=r.demos_per_task,
                                             tasks=r.task_names(suite), env_cfg=self.env_cfg, seed=r.demo_seed,
                                             batch_envs=r.demo_batch, progress=self.progress, split=True)
            per_suite[suite] = {k: st.get(k) for k in ("demos", "steps", "bytes", "seconds", "skipped_tasks")}
            for k in tot:
                tot[k] += st.get(k) or 0
        line = (f"{tot['demos']} demos, {tot['steps']} steps, {tot['bytes'] / 1e6:.1f} MB"
                + (f", {tot['demos'] / tot['seconds']:.2f} demos/s" if tot["seconds"] else ""))
        return {"line": line, **tot, "per_suite": per_suite}

    def _run_pretrain(self, resume: bool) -> dict:
        s = self.by_name["pretrain_rgb"]
        res = self.backend.pretrain_rgb(self.exp, s.dir, resume=resume and has_checkpoint(s.dir),
                                        progress=self.progress is not None, data_dir=self._demos_dir())
        return {"line": _train_line(res), "start_step": res.start_step, "end_step": res.end_step}

    def _run_distill(self, resume: bool) -> dict:
        s = self.by_name["distill_events"]
        res = self.backend.distill_events(self.exp, s.dir, self.by_name["pretrain_rgb"].dir,
                                          resume=resume and has_checkpoint(s.dir), progress=self.progress is not None,
                                          data_dir=self._demos_dir())
        ev = res.evals[-1] if res.evals else {}
        extra = {k: v for k, v in ev.items() if k not in ("kind", "step", "time")}
        line = _train_line(res) + ("" if not extra else " | val " + ", ".join(f"{k}={v:.3g}"
                                                                             for k, v in extra.items()))
        return {"line": line, "start_step": res.start_step, "end_step": res.end_step, "val": extra}

    def _train_cfg(self, method: str):
        """The stage-3 TrainConfig of ``method``: the experiment's, with the method's ``train`` overrides."""
        over = dict(METHODS[method].train)
        return self.exp.train.replace(**over) if over else self.exp.train

    def _run_train(self, method: str, resume: bool) -> dict:
        s = self.by_name[f"train_{method}"]
        pol = self.policies[method]
        exp_m = dataclasses.replace(self.exp, policy=pol, train=self._train_cfg(method))
        pre, dist = self.by_name["pretrain_rgb"].dir, self.by_name["distill_events"].dir
        init = None
        if pol != self.exp.policy:
            from eventvla_jax.train.loop import existing_steps

            init_dir = os.path.join(s.dir, "init")
            if 0 not in existing_steps(os.path.join(init_dir, "checkpoints")):
                shutil.rmtree(init_dir, ignore_errors=True)
                init = transplant_init(exp_m, pre, dist if pol.has_events else None, init_dir)
            pre, dist = init_dir, None
        res = self.backend.train_eventvla(exp_m, s.dir, pre, dist if pol.has_events else None,
                                          resume=resume and has_checkpoint(s.dir), progress=self.progress is not None,
                                          data_dir=self._demos_dir(), name=s.name)
        out = {"line": _train_line(res), "start_step": res.start_step, "end_step": res.end_step}
        if init is not None:
            out["initialised"] = init["initialised"]
        return out

    def _eval_methods(self):
        from eventvla_jax.eval import cross as eval_cross

        return [eval_cross.MethodSpec(eval_label(e), self.by_name[f"train_{split_eval(e)[0]}"].dir,
                                      not split_eval(e)[1], self.policies[split_eval(e)[0]],
                                      use_images=not no_images(e))
                for e in self.run_cfg.evals]

    def _run_eval(self, resume: bool) -> dict:
        r = self.run_cfg
        extra = {} if r.event_fps == 100.0 else {"event_fps": r.event_fps}
        if r.layout_shift:
            extra["layout_shift"] = float(r.layout_shift)
        if r.replan is not None:
            extra["replan"] = r.replan
        if r.event_frames != "render":
            extra["event_frames"] = r.event_frames
        if r.collisions != "coarse":  # evaluate's default
            extra["collisions"] = r.collisions
        if self.event_source is not None:
            from eventvla_jax.eval import cross as eval_cross

            extra["event_source"] = eval_cross.EventSourceSpec(self.event_source["path"], self.event_source["kind"])
        paths = self.backend.evaluate(self._eval_methods(), out_dir=self.by_name["eval"].dir, suites=list(r.suites),
                                      levels=list(r.levels), trials=r.trials, seed=r.seed, batch=r.eval_batch,
                                      tasks=r.tasks, wait_steps=r.wait_steps, max_steps=r.max_steps, videos=r.videos,
                                      progress=self.progress, extra_meta={"run_config": r.to_dict()}, **extra)
        counts = {m: {lv: {s: list(c) for s, c in per.items()} for lv, per in v.items()}
                  for m, v in paths["counts"].items()}
        hard = r.levels[-1]
        best = max(counts, key=lambda m: sum(c[0] for c in counts[m][hard].values()))
        k = sum(c[0] for c in counts[best][hard].values())
        n = sum(c[1] for c in counts[best][hard].values())
        out = {"line": f"best at {hard}: {best} {k}/{n}", "counts": counts, "per_task": paths.get("per_task"),
               "phases": paths.get("phases"), "episodes": paths.get("episodes"),
               "files": {k2: paths.get(k2) for k2 in ("markdown", "json", "plot")}, "videos": paths.get("videos", []),
               # where the rollouts ran (the report's card; latency may run elsewhere): the units' own record, so
               # an evaluation that reused units made on another machine names that machine's card
               **((paths.get("meta") or {}).get("units_device") or _device_fields())}
        timing = (paths.get("meta") or {}).get("timing")
        if timing:  # compile and run apart (the stage's wall time holds both)
            out["timing"] = timing
            phases = ""
            if "trace_s" in timing:  # recorded since the compiles were split into their phases
                phases = (f" (trace {timing['trace_s']:.1f} + lower {timing['lower_s']:.1f} + XLA "
                          f"{timing['xla_s']:.1f} s summed, {timing['cache_hits']} from the cache)")
            out["line"] += (f"; {timing['compiles']} rollout compile(s) {timing['compile_s']:.1f} s{phases}, "
                            f"{timing['episodes']} episodes in {timing['run_s']:.1f} s")
        if self.event_source is not None:
            out["event_source"] = dict(self.event_source)
            out["line"] += f" (learned event camera {self.event_source['path']})"
        return out

    def _run_latency(self, resume: bool) -> dict:
        from eventvla_jax.eval import latency as latency_lib
        from eventvla_jax.eval.rollout import load_policy

        r = self.run_cfg
        specs = self._eval_methods()
        models = [load_policy(os.path.join(spec.path, "checkpoints"), expect=spec.expect)[0] for spec in specs]
        # every entry timed in the same rounds (interleaved), so shared-core load hits all alike
        results = self.backend.measure_latency([(m, spec.use_events) for m, spec in zip(models, specs)], batch=1,
                                               iters=r.latency_iters, warmup=r.latency_warmup)
        rows = [{"name": e, "label": spec.name, "fusion": m.cfg.fusion, "queries": m.cfg.queries, **res}
                for e, spec, m, res in zip(r.evals, specs, models, results)]
        base = "rgb_only" if "rgb_only" in r.evals else None
        latency_lib.add_deltas(rows, base)
        d = self.by_name["latency"].dir
        import jax

        doc = {**_device_fields(), "jax": jax.__version__, "baseline": base, "rows": rows}
        write_json_atomic(os.path.join(d, "latency.json"), doc)
        with open(os.path.join(d, "latency.md"), "w") as f:
            f.write(latency_lib.markdown(rows))
        main = next((x for x in rows if x["name"] == "eventvla"), rows[0])
        dl = "" if main["dlat_ms"] is None else f" (ΔLat {main['dlat_ms']:+.3f} ms, {main['dlat_pct']:+.1f} %)"
        return {"line": f"{main['label']}: {main['median_ms']:.3f} ms{dl} on {doc['device']}", "rows": rows,
                "device": doc["device"], "platform": doc["platform"]}

    def _training_rows(self) -> dict:
        """``{stage: its training rows}`` (``metrics.jsonl``, kind "train") of every training stage that has any."""
        from eventvla_jax.train.loop import read_metrics

        out = {}
        for s in self.stages:
            if s.final_step is None or not os.path.exists(os.path.join(s.dir, "metrics.jsonl")):
                continue
            rows = read_metrics(s.dir)
            if rows:
                out[s.name] = rows
        return out

    def _training_summary(self, rows_by_stage: Optional[dict] = None, eval_rows: Optional[dict] = None) -> dict:
        """Per training stage: steps and the mean loss terms of its last 5 % of steps (``metrics.jsonl``;
        ``rows_by_stage``: what ``_training_rows`` returns, ``eval_rows``: ``{stage: _eval_rows(stage)}``; each
        read here if None)."""
        from eventvla_jax.train.curves import final_losses
        from eventvla_jax.train.validation import held_out_summary

        out = {}
        for name, rows in (self._training_rows() if rows_by_stage is None else rows_by_stage).items():
            out[name] = {"steps": len(rows), **final_losses(rows)}
            val = held_out_summary(self._eval_rows(name) if eval_rows is None else eval_rows.get(name, []))
            if val:  # the held-out episodes' open-loop errors (ExperimentConfig.val_episodes)
                out[name]["held_out"] = val
        return out

    def _eval_rows(self, stage: str) -> list:
        """The ``metrics.jsonl`` rows of kind "eval" of a training stage ([] if it has none)."""
        from eventvla_jax.train.loop import read_metrics

        s = self.by_name[stage]
        return read_metrics(s.dir, "eval") if os.path.exists(os.path.join(s.dir, "metrics.jsonl")) else []

    def _stage_code(self) -> dict:
        """``{stage: {"commit", "dirty"} or None}``: the code each finished stage ran with (its done.json; None
        for a record written before stages recorded it, or outside a git checkout)."""
        out = {}
        for s in self.stages:
            if s.name == "report":
                continue
            p = os.path.join(s.dir, DONE)
            if os.path.exists(p):
                out[s.name] = read_record(p).get("code")
        return out

    def _run_report(self, resume: bool) -> dict:
        from eventvla_jax.eval import latency as latency_lib
        from eventvla_jax.eval import report as report_lib
        from eventvla_jax.eval.stats import Z95, pool, wilson
        from eventvla_jax.train.curves import binned_curves
        from eventvla_jax.train.validation import held_out_curve

        r = self.run_cfg
        ev = read_record(os.path.join(self.by_name["eval"].dir, DONE))["summary"]
        lat = read_record(os.path.join(self.by_name["latency"].dir, DONE))["summary"]
        counts = {m: {lv: {s: tuple(c) for s, c in per.items()} for lv, per in v.items()}
                  for m, v in ev["counts"].items()}
        hard = r.levels[-1]
        table12 = report_lib.markdown_table(counts, list(r.levels), list(r.suites))
        paired = report_lib.paired_comparisons(ev.get("episodes") or {}, paired_plan([eval_label(e) for e in r.evals],
                                                                                    list(r.levels)), list(r.suites))
        rows3 = []
        for e, row in zip(r.evals, lat["rows"]):
            name, no_ev = split_eval(e)
            k, n = pool(counts[row["label"]][hard][s] for s in r.suites)
            lo, hi = wilson(k, n, Z95)
            group = METHODS[name].row + (" (events off)" if no_ev else " (images off)" if no_images(e) else "")
            rows3.append({"entry": e, "label": row["label"], "row": group,
                          "successes": int(k), "n": int(n), "rate": k / n, "ci_lo": float(lo), "ci_hi": float(hi),
                          "latency_ms": row["median_ms"], "p90_ms": row["p90_ms"], "p25_ms": row.get("p25_ms"),
                          "p75_ms": row.get("p75_ms"), "kernels": row.get("kernels"), "dlat_ms": row["dlat_ms"],
                          "dlat_pct": row["dlat_pct"]})
        plat = " (CPU)" if lat.get("platform") == "cpu" else ""
        cmd = f"experiments/run_all.py --config {r.name}" + "".join(f" --set {x}" for x in self.sets)
        lines = [f"# Run `{r.name}` (experiment `{self.exp.name}`) — `{cmd}`", "",
                 f"Suites {', '.join(r.suites)}; "
                 + ("every task" if r.tasks is None else
                    "tasks " + "; ".join(f"{s}: {', '.join(v)}" for s, v in r.tasks.items()))
                 + f"; {r.demos_per_task} demos per task; {r.trials} rollouts per task and level"
                 + (f", at most {r.max_steps} control steps" if r.max_steps else "") + f"; seed {r.seed}; "
                 f"event camera: {self.exp.policy.event_camera}; stage 3 on "
                 + ("clean RGB (the paper's recipe)" if not self.exp.train.low_light_prob else
                    f"low-light RGB for every method (train.low_light_prob={self.exp.train.low_light_prob:g}, "
                    "a deviation from the paper)")
                 + "".join(f"; stage 3 with train.{k}={getattr(self.exp.train, k):g} (a deviation from the paper"
                           + ("; not for the blind controls" if k == "event_path_dropout" else
                              "; event policies only" if k == "image_dropout" else "") + ")"
                           for k in ("event_dropout", "event_path_dropout", "image_dropout")
                           if getattr(self.exp.train, k))
                 + ("; the event-path dropout spares the low-light samples (train.event_path_dropout_clean_only)"
                    if self.exp.train.event_path_dropout_clean_only else "")
                 + ("; a method's own augmentation is in its name." if not self.exp.train.low_light_prob else "."),
                 "",
                 *_code_lines(self._stage_code(), self.code),
                 *_camera_lines(ev.get("event_source")),
                 "## Success rate by level and suite (Table 1 / 2 layout)", "", table12,
                 *_section_lines("How the episodes ended (failure phases)",
                                 report_lib.phase_table(ev.get("phases"), list(r.levels))),
                 *_section_lines("Paired comparisons (same episodes)", report_lib.paired_table(paired)),
                 f"## Interface ablation (Table 3 layout): SR at {report_lib.LEVEL_DISPLAY.get(hard, hard)}, "
                 f"policy-call latency at batch 1 on {lat.get('device', '?')}", "",
                 f"| Row | Method | SR (%) [Wilson 95 %] | latency{plat} (ms) [p25, p75] | ΔLat (ms) | ΔLat (%) "
                 "| kernels |",
                 "|---|---|---|---|---|---|---|"]
        for x in rows3:
            dms = "—" if x["dlat_ms"] is None else f"{x['dlat_ms']:+.3f}"
            dpc = "—" if x["dlat_pct"] is None else f"{x['dlat_pct']:+.1f} %"
            spread = (f" [{x['p25_ms']:.3f}, {x['p75_ms']:.3f}]" if x.get("p25_ms") is not None else "")
            lines.append(f"| {x['row']} | {x['label']} | {100 * x['rate']:.1f} [{100 * x['ci_lo']:.1f}, "
                         f"{100 * x['ci_hi']:.1f}] | {x['latency_ms']:.3f}{spread} | {dms} | {dpc} | "
                         f"{x.get('kernels', '—')} |")
        lines += ["", "ΔLat is against the RGB-only row (fusion none) when it was evaluated. Latency: median of "
                  f"{r.latency_iters} interleaved rounds (every variant timed once per round, rotating order); "
                  "kernels: the compiled call's dispatched kernels (its work).", ""]
        lines += [f"Note: {n}" for n in latency_lib.work_order_notes(lat["rows"])]
        if lines[-1] != "":
            lines.append("")
        d = self.by_name["report"].dir
        md = "\n".join(lines)
        with open(os.path.join(d, "report.md"), "w") as f:
            f.write(md)
        train_rows = self._training_rows()  # read once: the final losses and the curves
        eval_rows = {k: self._eval_rows(k) for k in train_rows}  # likewise: the held-out validation
        write_json_atomic(os.path.join(d, "report.json"), {
            "run_config": r.to_dict(), "overrides": list(self.sets), "command": cmd,
            "experiment": {"name": self.exp.name, "policy": self.exp.policy.to_dict(),
                           **{k: getattr(self.exp, k).to_dict() for k in ("pretrain", "distill", "train")},
                           "distill_pairs": self.exp.distill_pairs, "model_seed": self.exp.model_seed,
                           "val_episodes": self.exp.val_episodes},
            "git": self.code, "stage_code": self._stage_code(),
            # the card is where the evaluation ran (older eval records lack it: the latency's machine)
            "device": ev.get("device") or lat.get("device"), "platform": ev.get("platform") or lat.get("platform"),
            "latency_device": lat.get("device"),
            "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
            "training": self._training_summary(train_rows, eval_rows),
            "curves": {k: {**binned_curves(v), **held_out_curve(eval_rows[k])} for k, v in train_rows.items()},
            "table3": rows3, "counts": ev["counts"], "per_task": ev.get("per_task"), "phases": ev.get("phases"),
            "paired": paired, "episodes": ev.get("episodes"), "latency": lat["rows"]})
        plot = (ev.get("files") or {}).get("plot")
        if plot and os.path.exists(plot):
            shutil.copy(plot, os.path.join(d, "success_vs_level.png"))
        return {"line": f"wrote {os.path.join(d, 'report.md')}", "report": os.path.join(d, "report.md"),
                "markdown": md}


def _stage_train(cfg) -> dict:
    """A stage's TrainConfig as its identity holds it: ``device_batches`` (where batches are gathered, the
    same values either way) left out, so a stage trained with host batches counts as done for device ones."""
    d = cfg.to_dict()
    d.pop("device_batches", None)
    return d


def _device_fields() -> dict:
    """``{"device": kind, "platform": name}`` of the first JAX device (``"NVIDIA H200"``, ``"gpu"``)."""
    from eventvla_jax.eval.units import this_device  # imported here: the planner stays free of jax

    return this_device()


def _section_lines(title: str, table: str) -> list[str]:
    """A report section: its heading and table, none when the table is empty (an evaluation that did not
    record what it needs)."""
    return [f"## {title}", "", table] if table else []


def paired_plan(labels: list, levels: list) -> list[tuple]:
    """The paired comparisons a report shows: each method at the first level against itself at the last
    (what the dark costs it), then the first method against every other at the first and at the last
    level.  ``(method A, level A, method B, level B)`` tuples."""
    first, hard = levels[0], levels[-1]
    out = [(m, first, m, hard) for m in labels] if first != hard else []
    for lv in dict.fromkeys((first, hard)):
        out += [(labels[0], lv, m, lv) for m in labels[1:]]
    return out


def _code_lines(stage_code: dict, report_code: Optional[dict]) -> list[str]:
    """The report's line on the code its numbers come from: one commit, or which stage ran at which."""
    if report_code is None and not any(stage_code.values()):
        return ["Code: not run from a git checkout (no commit recorded).", ""]
    by: dict = {}
    for name, c in stage_code.items():
        by.setdefault(_tag(c), []).append(name)
    if len(by) == 1 and next(iter(by)) == _tag(report_code):
        return [f"Code: commit {_tag(report_code)} for every stage.", ""]
    parts = "; ".join(f"{', '.join(names)} at {tag}" for tag, names in by.items())
    return [f"Code: **the stages ran at different commits** -- {parts}; this report at {_tag(report_code)} "
            "('?': a stage record from before stages recorded their commit).", ""]


def _git_commit() -> Optional[dict]:
    """``{"commit", "dirty", "source"}`` of the checkout this script runs from (None outside a git checkout):
    ``source`` is the source digest of the files on disk (:mod:`.provenance`), which names the code where
    ``dirty`` says HEAD does not."""
    import subprocess

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": dirty, "source": source_digest(ROOT)} if commit else None


def _camera_lines(src: Optional[dict]) -> list[str]:
    """The report's note on the evaluation's event camera (nothing for the DVS emulator, the default)."""
    if not src:
        return []
    heads = ", ".join(f"{m}: {k}" for m, k in sorted((src.get("kinds") or {}).items()))
    return [f"Event camera during evaluation: the frozen RGB-to-event simulator `{src['path']}` (step "
            f"{src['step']}; {heads}); demos and training used the DVS emulator.", ""]


# ------------------------------------------------------------------------------------------ CLI


class PlanError(ValueError):
    """Bad input found while validating / planning: nothing has run (the CLI prints it and exits 2)."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny", help=f"run preset, one of {list(configs.names('run'))}")
    ap.add_argument("--out", default=None, help="output folder (default: runs/<config>)")
    ap.add_argument("--stages", default=None, help="comma-separated stages to run (default: all)")
    ap.add_argument("--force", action="append", default=[], help="redo these stages (comma-separated, repeatable)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", dest="sets",
                    help="override a field of the run config (run.), the policy (policy.), a training stage "
                         "(pretrain. / distill. / train. / stages. for all three) or the experiment (exp.); VALUE "
                         "is JSON or a string; repeatable. Default --out then is runs/<config>-<hash of the sets>")
    ap.add_argument("--from", dest="release", default=None, metavar="RELEASE_MANIFEST",
                    help="evaluate trained policies released by `python -m eventvla_jax.pipeline.transfer release`: "
                         "the run config and --set overrides come from the release (your --set go on top), its "
                         f"stages are imported into a new --out, and --stages defaults to {','.join(RELEASE_STAGES)}")
    ap.add_argument("--reuse", default=None, metavar="RUN_DIR",
                    help="before planning, hard-link into --out the finished demos and training stages of another "
                         "run folder whose settings and inputs equal this run's (variants of one experiment share "
                         "their demos and common stages; nothing is copied, a stage that differs runs here)")
    ap.add_argument("--import", dest="import_from", default=None, metavar="MANIFEST",
                    help="first unpack an --export (its *.manifest.json) into --out, which must hold no stage yet; "
                         "the demo shards are then regenerated from their seeds")
    ap.add_argument("--export", default=None, metavar="DIR",
                    help="at the end, pack the run folder (all but the demo shards) into DIR as at most 6 parts "
                         "of 15 MiB and a manifest (eventvla_jax.pipeline.transfer)")
    ap.add_argument("--dry-run", action="store_true", help="print the plan and exit")
    ap.add_argument("--quiet", action="store_true", help="no progress lines (stage lines and the table only)")
    ap.add_argument("--event-source", default=None, metavar="PATH[:KIND]",
                    help="evaluation stage only: every event method's rollouts use the frozen RGB-to-event "
                         "simulator of this train_rgb2event.py run (run dir or its checkpoints) as the event camera "
                         "instead of the DVS emulator; KIND (learned_prei | learned_ts) pins the head, default: the "
                         "one of each policy's event_repr. Checked before anything runs; part of the eval "
                         "settings (on an evaluated run add --force eval). Demos, training and latency unchanged")
    compile_cache.add_argument(ap)
    return ap


RELEASE_STAGES = ("eval", "latency", "report")
REUSABLE_STAGES = ("demos", "pretrain_rgb", "distill_events", "train")  # what --reuse may take (not eval / report)


def main(argv=None, *, run_config: Optional[RunConfig] = None, experiment=None,
         backend: Optional[Backend] = None, out: TextIO = sys.stdout) -> dict:
    """CLI entry point; ``run_config`` / ``experiment`` / ``backend`` replace the named ones (tests).

    Returns ``{"plan": [(stage, action)], "summaries": {stage: summary}, "out_dir": str}``."""
    a = build_parser().parse_args(argv)
    try:
        release = None
        if a.release:  # trained policies from elsewhere: their config and overrides, then the user's --set
            from eventvla_jax.pipeline import transfer

            release = transfer.read_release(a.release)
            if a.import_from:
                raise ValueError("--from and --import both bring a run folder; give one")
            a.config = release["run_all"]["config"]
            rel_sets = transfer.release_sets(release)
            a.sets = rel_sets + list(a.sets)
            if a.stages is None:
                a.stages = ",".join(RELEASE_STAGES)
        run = configs.get(a.config, "run") if run_config is None else run_config
        if a.sets:
            run, experiment = _overrides.apply_overrides(
                run, configs.get(run.experiment) if experiment is None else experiment, a.sets)
        folder = run.name + (f"-{_overrides.overrides_tag(a.sets)}" if a.sets else "")
        if release is not None:
            folder = release["name"] + (f"-{_overrides.overrides_tag(a.sets[len(rel_sets):])}"
                                        if len(a.sets) > len(rel_sets) else "")
        out_dir = a.out or os.path.join(ROOT, "runs", folder)
        check_out_dir(out_dir)
        if release is not None and not os.path.exists(os.path.join(out_dir, "demos", START)):
            if a.dry_run:  # plan against a scratch copy: a dry run writes nothing into --out
                import tempfile

                scratch = tempfile.mkdtemp(prefix="run_all_dry_")
                atexit.register(shutil.rmtree, scratch, True)
                out_dir = os.path.join(scratch, os.path.basename(os.path.abspath(out_dir)))
            man = transfer.import_run(a.release, out_dir)  # a folder that has them already: its records are checked
            print(f"[run_all] imported the trained policies {', '.join(man['released_stages'])} from {a.release}"
                  + (f" ({man['note']})" if man.get("note") else "") + (" into a scratch folder (dry run)"
                                                                         if a.dry_run else ""), file=out, flush=True)
        if a.import_from and not a.dry_run:
            from eventvla_jax.pipeline import transfer

            man = transfer.import_run(a.import_from, out_dir)
            print(f"[run_all] imported {len(man['files'])} files ({man['total_bytes'] / 2 ** 20:.1f} MiB packed) "
                  f"from {a.import_from}: {man['stages']}", file=out, flush=True)
        job = Job(run, out_dir, backend=backend, experiment=experiment, progress=None if a.quiet else sys.stderr,
                  out=out, event_source=a.event_source, sets=a.sets)
        stages = None if a.stages is None else a.stages.split(",")
        force = [x for f in a.force for x in f.split(",")]
        if a.reuse and not a.dry_run:
            os.makedirs(out_dir, exist_ok=True)
            taken = job.adopt(a.reuse, REUSABLE_STAGES)
            job.say(f"[run_all] reused from {a.reuse}: "
                    + (', '.join(taken) if taken else
                       'nothing (no stage matches, or this folder holds its own already)'))
        elif a.reuse:
            job.say(f"[run_all] dry run: --reuse {a.reuse} not applied (the plan is without it)")
        plan = job.plan(stages, force)
        compile_cache.resolve(a.compile_cache)  # a bad --compile-cache fails here, before anything runs
    except ValueError as e:
        raise PlanError(str(e)) from e
    job.say(f"[run_all] run {run.name!r} (experiment {job.exp.name!r}) in {job.out_dir}")
    if job.event_source is not None:
        job.say(f"[run_all] eval event camera: simulator {job.event_source['path']} (step {job.event_source['step']})")
    job.say("[run_all] plan: " + ", ".join(f"{s.name}={act}" for s, act in plan))
    result = {"plan": [(s.name, act) for s, act in plan], "summaries": {}, "out_dir": job.out_dir}
    if a.dry_run:
        return result
    cache = compile_cache.enable(a.compile_cache)
    job.say(f"[run_all] compilation cache: {cache or 'off'}")
    try:
        result["summaries"] = job.execute(plan)
    except run_lock.LockError as e:  # raised before anything runs
        raise PlanError(str(e)) from e
    if a.export:
        from eventvla_jax.pipeline import transfer

        man = transfer.export_run(job.out_dir, a.export, name=os.path.basename(job.out_dir))
        job.say(f"[run_all] exported {len(man['files'])} files into {len(man['parts'])} part(s), "
                f"{man['total_bytes'] / 2 ** 20:.1f} MiB, to {a.export}")
    rep = result["summaries"].get("report")
    if rep and rep.get("markdown"):
        job.say("")
        job.say(rep["markdown"])
        job.say(f"[run_all] report: {rep['report']}")
    return result


def cli(argv=None, prog: str = "run_all.py") -> None:
    """:func:`main` as a command: bad input (a :class:`PlanError`) is printed and exits with status 2."""
    try:
        main(argv)
    except PlanError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    cli()
