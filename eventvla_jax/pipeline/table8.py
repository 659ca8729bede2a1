"""The Table 8 job (``experiments/table8.py``; App. C, "Downstream validation"): Event-VLA on simulator-produced PREI vs
time surface.

    python experiments/table8.py --config tiny [--out runs/table8_tiny] [--results results]
        [--stages simulator,demos,...] [--force STAGE[,STAGE]] [--quiet]

Stages, in order, each in its own folder of ``--out`` (resumable: a finished stage is skipped, an
interrupted one continues, one whose inputs were redone since runs again):

* ``simulator``    the RGB-to-event simulator (f_prei and f_ts together, Eq. 17) trained on
  rendered benchmark episodes (:func:`eventvla_jax.rgb2event.data.env_source`, the scripted expert,
  frames at the DVS rate, pseudo-events from the emulator) -- training trajectory ids only; the
  held-out ids give the Table 7 metrics (``heldout_metrics.json``).
* ``demos``        expert demos whose event maps come from the frozen simulator: the env's event camera
  is ``learned_prei`` (shard field ``prei``, also the auxiliary future-PREI targets of both
  methods) and ``learned_ts`` runs alongside on the same clean frames (field ``time_surface``);
  one rollout per episode, so both representations see exactly the same episodes.
* ``pretrain_rgb`` ONE shared stage 1 (the RGB policy, action loss), ``train.stages.pretrain_rgb``.
* ``train_prei``   stage 3 (``train.stages.train_eventvla``) of the experiment's policy (``event_repr='prei'``)
  from stage 1, on the ``prei`` field.
* ``train_ts``     stage 3 of the same policy with ``event_repr='time_surface'`` (another event-encoder
  input width: a step-0 checkpoint holding the stage-1 backbone, queries and action head is written
  first, ``eventvla_jax.pipeline.main_job.transplant_init``), on the ``time_surface`` field.  Stage 2 (distillation) is not
  run for either method, so the two differ only in the event representation.
* ``eval``         closed-loop sweeps (``eval.rollout.make_rollout(..., event_source=...)`` +
  ``eval.sweep.run_suite``) of both policies with the same frozen simulator as their event camera
  (fed the clean control-rate frames; the RGB is degraded per level), per method a JSON of counts.
* ``report``       ``<results>/table8_<config>.md`` / ``.json``: rows PREI / TS (simulator), columns per
  level, success rate with its Wilson 95 % interval (``eval.report.table_rows``), plus the
  simulator's held-out metrics.

Leakage control as in the paper: the simulator is trained before and independently of the policies,
on its own episodes (keys from its own seed), frozen afterwards, sees only past and current clean
RGB frames, never language, state, actions, task ids or outcomes; the same simulator serves both
methods at training and evaluation time.

Both stage-3 runs go through ``train.stages.open_dataset``, which reads the stored field of the
policy's ``event_repr`` (``prei`` or ``time_surface``) and refuses a dataset that lacks it.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import shutil
import sys
import time
from typing import Any, Mapping, Optional, Sequence

import configs
from eventvla_jax import degrade
from eventvla_jax.pipeline.engine import DONE, Stage, StageJob, fmt_s, has_checkpoint, read_record
from eventvla_jax.pipeline.jsonio import normal as _normal
from eventvla_jax.pipeline.jsonio import write_json_atomic as _write_json
from eventvla_jax.pipeline.overrides import add_set_argument, apply_sets
from eventvla_jax.pipeline.paths import ROOT

METHODS = {  # method -> (table label, event_repr, demo field, simulator source kind)
    "prei": ("PREI (simulator)", "prei", "prei", "learned_prei"),
    "ts": ("Time surface (simulator)", "time_surface", "time_surface", "learned_ts"),
}
STAGES = ("simulator", "demos", "pretrain_rgb", "train_prei", "train_ts", "eval", "report")


@dataclasses.dataclass(frozen=True)
class Table8Config:
    """One Table 8 run.

    experiment: policy experiment config name (``configs.get``; its image size is used throughout);
    simulator: the RGB-to-event config (``configs.get(simulator, "rgb2event")``) with ``sim_data`` /
    ``sim_train`` field overrides (its image size is replaced by the experiment's); suites / tasks:
    the benchmark tasks (``tasks``: None or ``{suite: names}``); video_*: the simulator's env episodes
    (policy 'expert' | 'random' | 'mixed', window start range, seed); demos_per_task / demo_batch /
    demo_seed: demo generation; levels / trials / eval_batch / max_steps / wait_steps / seed: the
    evaluation sweep (``trials`` per task and level; ``max_steps`` incl. the wait steps, None = the
    suite horizon).
    """

    name: str
    experiment: str
    simulator: str
    sim_data: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    sim_train: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    suites: tuple = ("object",)
    tasks: Optional[Mapping[str, tuple]] = None
    video_policy: str = "expert"
    video_start: tuple = (10, 70)
    video_seed: int = 0
    demos_per_task: int = 50
    demo_batch: int = 64
    demo_seed: int = 0
    levels: tuple = tuple(degrade.LEVEL_NAMES)
    trials: int = 50
    eval_batch: int = 50
    max_steps: Optional[int] = None
    wait_steps: int = 10
    seed: int = 0

    def __post_init__(self):
        for lv in self.levels:
            degrade.get_level(lv)  # ValueError listing the valid names
        if not self.suites or isinstance(self.suites, str):
            raise ValueError(f"Table8Config.suites must be a non-empty tuple of suite names, got {self.suites!r}")
        for f in ("demos_per_task", "demo_batch", "trials", "eval_batch"):
            v = getattr(self, f)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"Table8Config.{f} must be an int >= 1, got {v!r}")
        if self.max_steps is not None and self.max_steps <= self.wait_steps:
            raise ValueError(f"Table8Config.max_steps={self.max_steps} must exceed wait_steps={self.wait_steps}")

    def task_names(self, suite: str) -> Optional[tuple]:
        return None if self.tasks is None else self.tasks.get(suite)

    def to_dict(self) -> dict:
        return _normal(dataclasses.asdict(self))


def simulator_config(cfg: Table8Config, image_size: int):
    """The RGB2EventConfig of the run: the named one with the overrides and the policy's image size."""
    base = configs.get(cfg.simulator, "rgb2event")
    data = dataclasses.replace(base.data, height=image_size, width=image_size, **dict(cfg.sim_data))
    train = base.train.replace(**dict(cfg.sim_train)) if cfg.sim_train else base.train
    return dataclasses.replace(base, name=f"table8_{cfg.name}", data=data, train=train)


# ----------------------------------------------------------------------------------------- the job


class Table8(StageJob):
    """The stages of one :class:`Table8Config` in ``out_dir`` (see the module doc); :meth:`run` plans and runs."""

    tag = "table8"
    width = 13

    def __init__(self, cfg: Table8Config, out_dir: str, results_dir: str, *, progress=sys.stderr, out=sys.stdout):
        from eventvla_jax.eval import rollout
        from eventvla_jax.sim import tasks as tasks_lib

        self.cfg, self.out_dir, self.results_dir = cfg, os.path.abspath(out_dir), os.path.abspath(results_dir)
        self.progress, self.out = progress, out
        self.exp = configs.get(cfg.experiment)
        pol = self.exp.policy
        if not pol.has_events or pol.event_repr != "prei":
            raise ValueError(f"experiment {self.exp.name!r} must be an event policy with event_repr='prei' (the "
                             f"time-surface variant is derived from it), got fusion={pol.fusion!r}, "
                             f"event_repr={pol.event_repr!r}")
        self.policies = {"prei": pol, "ts": pol.replace(event_repr="time_surface")}
        self.sim_cfg = simulator_config(cfg, pol.image_size)
        if self.sim_cfg.data.control_hz != 20.0:
            raise ValueError("the simulator's control_hz must be the env's 20 Hz")
        rollout.check_suites(cfg.suites)
        for s in cfg.suites:
            for t in cfg.task_names(s) or ():
                tasks_lib.get_task(s, t)
        bad = sorted(set(cfg.tasks or {}) - set(cfg.suites))
        if bad:
            raise ValueError(f"tasks given for suites {bad} that are not in suites {list(cfg.suites)}")
        from eventvla_jax.sim.env import EnvConfig

        self.demo_env = EnvConfig(image_size=pol.image_size, history=pol.history_len, render_wrist=pol.use_wrist,
                                  events=True)
        sd = self.sim_cfg.to_dict()
        def stage(name, deps, settings, body):  # a stage body takes (its folder, resume)
            return Stage(name, self.dir(name), deps, settings, lambda resume: body(self.dir(name), resume))

        self.stages = [
            stage("simulator", (), {"simulator": sd, "suites": cfg.suites, "tasks": cfg.to_dict()["tasks"],
                                    "video": [cfg.video_policy, cfg.video_start, cfg.video_seed]}, self._simulator),
            stage("demos", ("simulator",), {"suites": cfg.suites, "tasks": cfg.to_dict()["tasks"],
                                            "demos_per_task": cfg.demos_per_task, "seed": cfg.demo_seed,
                                            "env": dataclasses.asdict(self.demo_env)}, self._demos),
            stage("pretrain_rgb", ("demos",), {"policy": pol.to_dict(), "train": self.exp.pretrain.to_dict(),
                                               "model_seed": self.exp.model_seed}, self._pretrain),
        ]
        for m in METHODS:
            self.stages.append(stage(f"train_{m}", ("demos", "pretrain_rgb"),
                                     {"policy": self.policies[m].to_dict(), "train": self.exp.train.to_dict(),
                                      "model_seed": self.exp.model_seed},
                                     lambda d, resume, m=m: self._train(m, d, resume)))
        self.stages += [
            stage("eval", ("simulator",) + tuple(f"train_{m}" for m in METHODS),
                  {"levels": cfg.levels, "trials": cfg.trials, "seed": cfg.seed, "max_steps": cfg.max_steps,
                   "wait_steps": cfg.wait_steps, "suites": cfg.suites, "tasks": cfg.to_dict()["tasks"]}, self._eval),
            stage("report", ("simulator", "eval"), {"config": cfg.to_dict()}, self._report),
        ]

    def dir(self, name: str) -> str:
        return os.path.join(self.out_dir, name)

    # -- stage bodies -----------------------------------------------------------------------
    def _video_source(self):
        from eventvla_jax.rgb2event.data import env_source

        c, dc = self.cfg, self.sim_cfg.data
        srcs = [env_source(s, c.task_names(s), dc.height, steps=dc.steps, control_hz=dc.control_hz,
                           policy=c.video_policy, seed=c.video_seed + k, start_steps=tuple(c.video_start),
                           batch=min(8, dc.n_train + dc.n_heldout))
                for k, s in enumerate(c.suites)]
        from eventvla_jax.rgb2event.sources import MultiSuiteSource  # several suites' video sources

        return srcs[0] if len(srcs) == 1 else MultiSuiteSource(srcs)

    def _simulator(self, d: str, resume: bool) -> dict:
        from eventvla_jax.rgb2event import build_dataset, evaluate_simulator, split_ids, train_rgb2event

        cfg = self.sim_cfg
        src = self._video_source()
        train_ids, held_ids = split_ids(cfg.data)
        t0 = time.perf_counter()
        src.prefetch(list(train_ids) + list(held_ids))  # one vmapped program for every episode
        t_sim = time.perf_counter() - t0
        res = train_rgb2event(cfg, d, source=src, resume=resume and has_checkpoint(d),
                              progress=self.progress is not None)
        held = build_dataset(cfg.data, held_ids, src)
        metrics = evaluate_simulator(res.model, held, cfg.data.history, cfg.data.t_min)
        _write_json(os.path.join(d, "heldout_metrics.json"), metrics)
        last = res.history[-1] if res.history else {}
        line = (f"steps {res.start_step}->{res.end_step}, loss {last.get('loss', float('nan')):.4g}; held-out MAE "
                f"prei {metrics['prei']['MAE']:.4f} (zero {metrics['zero_prei']['MAE']:.4f}), ts "
                f"{metrics['ts']['MAE']:.4f} (zero {metrics['zero_ts']['MAE']:.4f})")
        return {"line": line, "heldout": metrics, "episodes_s": t_sim, "train_ids": list(train_ids),
                "heldout_ids": list(held_ids)}

    def _sources(self):
        from eventvla_jax.rgb2event import load_simulator, make_event_source

        model, _, _ = load_simulator(self.dir("simulator"), self.sim_cfg)
        return {m: make_event_source(kind, model=model) for m, (_, _, _, kind) in METHODS.items()}

    def _demos(self, d: str, resume: bool) -> dict:
        from eventvla_jax.data.generate import generate_demos

        src = self._sources()
        c, tot = self.cfg, {"demos": 0, "steps": 0}
        for suite in c.suites:
            st = generate_demos(suite, d, demos_per_task=c.demos_per_task, tasks=c.task_names(suite),
                                env_cfg=self.demo_env, seed=c.demo_seed, batch_envs=c.demo_batch,
                                progress=self.progress, event_source=src["prei"],
                                extra_event_sources={"time_surface": src["ts"]})
            tot["demos"] += st["demos"]
            tot["steps"] += st["steps"]
        tot["line"] = f"{tot['demos']} demos, {tot['steps']} steps (prei: learned_prei, time_surface: learned_ts)"
        return tot

    def _pretrain(self, d: str, resume: bool) -> dict:
        from eventvla_jax.train import stages

        res = stages.pretrain_rgb(self.exp, d, resume=resume and has_checkpoint(d), progress=self.progress is not None,
                                  data_dir=self.dir("demos"))
        return {"line": f"steps {res.start_step}->{res.end_step}, last loss {res.history[-1]['loss']:.4g}"
                if res.history else "resumed at the end"}

    def _train(self, method: str, d: str, resume: bool) -> dict:
        from eventvla_jax.train import stages
        from eventvla_jax.train.loop import existing_steps

        pol = self.policies[method]
        exp_m = dataclasses.replace(self.exp, policy=pol)
        pre = self.dir("pretrain_rgb")
        extra = {}
        if pol != self.exp.policy:
            from eventvla_jax.pipeline.main_job import transplant_init

            init_dir = os.path.join(d, "init")
            if 0 not in existing_steps(os.path.join(init_dir, "checkpoints")):
                shutil.rmtree(init_dir, ignore_errors=True)
                extra["initialised"] = transplant_init(exp_m, pre, None, init_dir)["initialised"]
            pre = init_dir
        res = stages.train_eventvla(exp_m, d, pre, None, resume=resume and has_checkpoint(d),
                                    progress=self.progress is not None, data_dir=self.dir("demos"))
        line = (f"steps {res.start_step}->{res.end_step}, last loss {res.history[-1]['loss']:.4g}" if res.history
                else "resumed at the end")
        return {"line": line, **extra}

    def _eval(self, d: str, resume: bool) -> dict:
        from flax import nnx

        from eventvla_jax.eval import rollout, sweep
        from eventvla_jax.model import WordTokenizer
        from eventvla_jax.sim.env import EnvConfig

        c = self.cfg
        src = self._sources()
        counts, line = {}, []
        for m, (label, _, _, kind) in METHODS.items():
            path = os.path.join(d, f"{m}.json")
            done = read_record(path) if resume else None
            if done is not None:
                counts[m] = {lv: {s: tuple(v) for s, v in per.items()} for lv, per in done["counts"].items()}
                continue
            model, side = rollout.load_policy(os.path.join(self.dir(f"train_{m}"), "checkpoints"),
                                              expect=self.policies[m])
            tok = WordTokenizer.from_json(side["meta"]["tokenizer"])
            pc = model.cfg
            # the policy's event camera is the rollout's learned source; the env renders one frame per step
            ecfg = EnvConfig(image_size=pc.image_size, history=pc.history_len, render_wrist=pc.use_wrist,
                             events=False, event_fps=20.0)
            per = {lv: {} for lv in c.levels}
            for suite in c.suites:
                env = rollout.suite_env(suite, ecfg)
                ro = rollout.make_rollout(env, model, rollout.RolloutConfig(max_steps=c.max_steps,
                                                                            wait_steps=c.wait_steps),
                                          tokenizer=tok, event_source=src[m])
                res = sweep.run_suite(ro, nnx.state(model), list(c.levels), trials=c.trials, seed=c.seed,
                                      batch_envs=c.eval_batch, tasks=rollout.task_indices(env, c.task_names(suite)),
                                      name=f"{label} / {suite}", progress=self.progress)
                for lv, cell in res.totals().items():
                    per[lv][suite] = cell
            counts[m] = per
            _write_json(path, {"method": m, "label": label, "source": kind, "counts": per,
                               "checkpoint_step": int(side["step"])})
        for m, (label, _, _, _) in METHODS.items():
            line.append(f"{m}: " + ", ".join(f"{lv} {sum(v[0] for v in counts[m][lv].values())}/"
                                             f"{sum(v[1] for v in counts[m][lv].values())}" for lv in c.levels))
        return {"line": "; ".join(line), "counts": counts}

    def _report(self, d: str, resume: bool) -> dict:
        paths = write_report(self, read_record(os.path.join(self.dir("eval"), DONE))["summary"]["counts"],
                             read_record(os.path.join(self.dir("simulator"), "heldout_metrics.json")))
        return {"line": f"wrote {paths['markdown']}", **paths}


# ----------------------------------------------------------------------------------------- report


def table8(counts: Mapping, levels: Sequence[str], suites: Sequence[str]) -> list[dict]:
    """``[{"method", "label", "cells": {level: cell}}]``: per method and level the success rate pooled over
    the suites with its Wilson 95 % interval (``eval.report.table_rows`` cells)."""
    from eventvla_jax.eval import report

    by_label = {METHODS[m][0]: {lv: {s: tuple(v) for s, v in per.items()} for lv, per in counts[m].items()}
                for m in METHODS if m in counts}
    rows = report.table_rows(by_label, list(levels), list(suites))
    out = []
    for m in METHODS:
        label = METHODS[m][0]
        if label not in by_label:
            continue
        out.append({"method": m, "label": label, "event_repr": METHODS[m][1], "source": METHODS[m][3],
                    "cells": {r["level"]: r["average"] for r in rows if r["method"] == label},
                    "per_suite": {r["level"]: r["cells"] for r in rows if r["method"] == label}})
    return out


def markdown(rows: list[dict], levels: Sequence[str], cfg: Table8Config, sim_metrics: Optional[dict]) -> str:
    from eventvla_jax.eval import report

    pct = lambda x: f"{100 * x:.1f}"  # noqa: E731
    head = [report.LEVEL_DISPLAY.get(lv, lv) for lv in levels]
    out = [f"**Table 8 analogue ({cfg.name}): Event-VLA with simulator-produced event representations**", "",
           "| Event representation | " + " | ".join(head) + " |", "|---|" + "---|" * len(levels)]
    for r in rows:
        cells = [f"{pct(r['cells'][lv]['rate'])} [{pct(r['cells'][lv]['ci_lo'])}, {pct(r['cells'][lv]['ci_hi'])}]"
                 for lv in levels]
        out.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    n = sorted({r["cells"][lv]["n"] for r in rows for lv in levels})
    tasks = {s: list(cfg.task_names(s) or ["all"]) for s in cfg.suites}
    out += ["", f"Success rate (%) [Wilson 95 % interval], pooled over suites {list(cfg.suites)} (tasks {tasks}); "
            f"trials per cell: {', '.join(map(str, n))}; max {cfg.max_steps or 'suite horizon'} control steps. Both "
            "policies see the same frozen RGB-to-event simulator (PREI or time-surface head) at training and "
            "evaluation time."]
    if sim_metrics:
        out += ["", "Simulator on held-out episodes (Table 7 analogue; zero = all-zero prediction):", "",
                "| Map | MAE | RMSE | PSNR | MS-SSIM | Edge-L1 | MAE (zero) |", "|---|---|---|---|---|---|---|"]
        for rep, name in (("prei", "PREI"), ("ts", "Time surface")):
            mm, z = sim_metrics[rep], sim_metrics[f"zero_{rep}"]
            out.append(f"| {name} | {mm['MAE']:.4f} | {mm['RMSE']:.4f} | {mm['PSNR']:.2f} | {mm['MS-SSIM']:.4f} | "
                       f"{mm['Edge-L1']:.4f} | {z['MAE']:.4f} |")
    return "\n".join(out) + "\n"


def write_report(job: Table8, counts: Mapping, sim_metrics: Optional[dict]) -> dict:
    cfg = job.cfg
    rows = table8(counts, cfg.levels, cfg.suites)
    md = markdown(rows, cfg.levels, cfg, sim_metrics)
    walls = {s.name: (read_record(os.path.join(job.dir(s.name), DONE)) or {}).get("wall_s") for s in job.stages}
    doc = {"config": cfg.to_dict(), "experiment": job.exp.name, "simulator_config": job.sim_cfg.to_dict(),
           "levels": list(cfg.levels), "suites": list(cfg.suites), "rows": rows, "simulator_heldout": sim_metrics,
           "stage_wall_s": walls, "run_dir": job.out_dir}
    os.makedirs(job.results_dir, exist_ok=True)
    p_md = os.path.join(job.results_dir, f"table8_{cfg.name}.md")
    p_js = os.path.join(job.results_dir, f"table8_{cfg.name}.json")
    with open(p_md, "w") as f:
        f.write(md)
    _write_json(p_js, doc)
    return {"markdown": p_md, "json": p_js, "table": md}


# ----------------------------------------------------------------------------------------- CLI


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tiny", help=f"Table 8 preset, one of {list(configs.names('table8'))}")
    ap.add_argument("--out", default=None, help="run folder (default runs/table8_<config>)")
    ap.add_argument("--results", default=os.path.join(ROOT, "results"), help="where table8_<config>.md/.json go")
    ap.add_argument("--stages", default=None, help=f"comma-separated subset of {list(STAGES)} (default: all)")
    ap.add_argument("--force", default="", help="comma-separated stages to redo from scratch")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    add_set_argument(ap, help="override a field of the Table 8 preset (Table8Config), e.g. trials=4 or "
                              "'sim_train={\"num_steps\": 100}'; VALUE is JSON or a string; repeatable; the run "
                              "is then named <config>-<hash of the sets>")
    a = ap.parse_args(argv)
    try:
        cfg = apply_sets(configs.get(a.config, "table8"), a.sets)
    except ValueError as e:
        ap.error(str(e))
    if a.sets:  # an overridden preset is another config: its own name, so its own default folder and report files
        tag = hashlib.sha1("\n".join(sorted(a.sets)).encode()).hexdigest()[:8]
        cfg = dataclasses.replace(cfg, name=f"{cfg.name}-{tag}")
    out = a.out or os.path.join(ROOT, "runs", f"table8_{cfg.name}")
    job = Table8(cfg, out, a.results, progress=None if a.quiet else sys.stderr)
    stages = [s for s in a.stages.split(",") if s] if a.stages else None
    t0 = time.perf_counter()
    summary = job.run(stages, [s for s in a.force.split(",") if s])
    if "report" in summary:
        print(summary["report"]["table"])
    print(f"[table8] wall time {fmt_s(time.perf_counter() - t0)}")
    return summary


if __name__ == "__main__":
    main()
