"""eventvla_jax.pipeline.main_job (experiments/run_all.py: stage orchestration, resume / skip / force, bad input), the run
presets (configs/runs.py, eventvla_jax.pipeline.runs) and
experiments/bench_latency.py.

The orchestration tests replace the heavy functions (demo generation, the three training
stages, the evaluation sweep, the latency timer) by cheap fakes that write real checkpoints of a
16 px tiny policy, so checkpoint checks and the variant transplant run for real; one slow test
runs the real job end to end on a micro config.
"""
from __future__ import annotations

import dataclasses
import glob
import io
import json
import os
import shutil
import sys
from types import SimpleNamespace

import jax
import numpy as np
import pytest
from flax import nnx

import configs
from eventvla_jax.pipeline import main_job as run_all
from eventvla_jax.pipeline.runs import RunConfig, eval_label
from eventvla_jax.model import EventVLAPolicy, abstract_policy, get_config
from eventvla_jax.train.checkpoint import Checkpointer, load_params, read_meta
from eventvla_jax.train.loop import existing_steps
from eventvla_jax.train.optim import TrainConfig
from eventvla_jax.train.stages import ExperimentConfig

TASK = "pick_alphabet_soup_place_basket"
PCFG = get_config("tiny", image_size=16, patch_size=8, history_len=2, chunk_len=4)
_TC = TrainConfig(lr=1e-3, decay_step=0, batch_size=2, num_steps=2, save_every=1, keep=2, log_every=1)
EXP = ExperimentConfig(name="micro", policy=PCFG, pretrain=_TC, distill=_TC, train=_TC, distill_pairs=4)
RUN = RunConfig(name="micro", experiment="tiny", suites=("object",), tasks={"object": (TASK,)}, demos_per_task=1,
                demo_batch=1, methods=("eventvla", "rgb_only", "unified"), trials=1,
                levels=("clean", "ll_severe"), eval_batch=1, max_steps=12, wait_steps=2, latency_iters=2,
                latency_warmup=0)

_PARAMS: dict = {}


def params_of(cfg, seed: int = 0):
    """Random parameters (an ``nnx.State`` of numpy arrays) of ``cfg``, without initialising a model."""
    if (cfg, seed) not in _PARAMS:
        rng = np.random.default_rng(seed)
        abstract = nnx.state(abstract_policy(cfg), nnx.Param)
        _PARAMS[(cfg, seed)] = jax.tree.map(lambda x: rng.standard_normal(x.shape).astype(x.dtype), abstract)
    return _PARAMS[(cfg, seed)]


def leaves_under(state, prefix: str) -> dict:
    """``{path: array}`` of the leaves of ``state`` whose path starts with ``prefix``."""
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_leaves_with_path(state)
            if jax.tree_util.keystr(p).startswith(prefix)}


def save_ckpt(run_dir, cfg, step, seed=0, **meta):
    ck = Checkpointer(os.path.join(run_dir, "checkpoints"), keep=3)
    ck.save({"params": params_of(cfg, seed)}, step=step, meta={"policy_config": cfg.to_dict(), **meta}, force=True)
    ck.close()


class Fakes:
    """Cheap stand-ins for the heavy functions; they record their calls and can fail once."""

    def __init__(self):
        self.calls = []
        self.fail_at = None  # stage name: save a checkpoint at step 1, then raise

    def _train(self, stage, exp, run_dir, resume, seed):
        self.calls.append((stage, bool(resume)))
        steps = existing_steps(os.path.join(run_dir, "checkpoints"))
        assert bool(steps) == bool(resume), f"{stage}: resume={resume} but checkpoints {steps}"
        if self.fail_at == stage:
            self.fail_at = None
            save_ckpt(run_dir, exp.policy, 1, seed)
            raise KeyboardInterrupt(f"killed during {stage}")
        save_ckpt(run_dir, exp.policy, exp.train.num_steps, seed)
        with open(os.path.join(run_dir, "metrics.jsonl"), "w") as f:  # what the loop logs: a row per step, evals
            for s in range(exp.train.num_steps):
                terms = {"loss": 0.5 / (s + 1)} if stage == "distill_events" else {"loss": 0.5 / (s + 1), "l_act": 0.25}
                f.write(json.dumps({"kind": "train", "step": s, "time": 0.0, **terms}) + "\n")
            f.write(json.dumps({"kind": "eval", "step": exp.train.num_steps - 1, "loss": 9.0}) + "\n")
        return SimpleNamespace(history=[{"loss": 0.5}], evals=[], start_step=steps[-1] if steps else 0,
                               end_step=exp.train.num_steps)

    def generate_demos(self, suite, out_dir, *, demos_per_task, tasks, env_cfg, seed, batch_envs, progress, split):
        assert split is True  # demos in the task-group scenes, as the evaluation runs them
        self.calls.append(("demos", suite, tuple(tasks), env_cfg.image_size, env_cfg.events))
        os.makedirs(os.path.join(out_dir, suite), exist_ok=True)
        for t in tasks:  # what count_demos finds: one marker file per task
            with open(os.path.join(out_dir, suite, f"{t}.fake"), "w") as f:
                f.write(str(demos_per_task))
        return {"demos": demos_per_task * len(tasks), "steps": 10, "bytes": 1000, "seconds": 1.0,
                "skipped_tasks": []}

    def pretrain_rgb(self, exp, run_dir, *, resume, progress, data_dir):
        assert data_dir.endswith("demos")
        return self._train("pretrain_rgb", exp, run_dir, resume, seed=1)

    def distill_events(self, exp, run_dir, pretrain_dir, *, resume, progress, data_dir):
        assert existing_steps(os.path.join(pretrain_dir, "checkpoints"))
        return self._train("distill_events", exp, run_dir, resume, seed=2)

    def train_eventvla(self, exp, run_dir, pretrain_dir, distill_dir, *, resume, progress, data_dir, name):
        # the progress lines are labelled with the method's stage, not "train_eventvla" for every method
        assert name.startswith("train_") and (exp.policy.fusion != "none" or name == "train_rgb_only"), name
        # what the real stage checks first: the start checkpoint holds this very config
        side = read_meta(os.path.join(pretrain_dir, "checkpoints"))
        assert side["meta"]["policy_config"] == exp.policy.to_dict()
        self.calls.append(("train_args", exp.policy.fusion, os.path.basename(pretrain_dir),
                           None if distill_dir is None else os.path.basename(distill_dir)))
        return self._train(f"train_{exp.policy.fusion}", exp, run_dir, resume, seed=3)

    def evaluate(self, methods, *, out_dir, suites, levels, trials, seed, batch, tasks, wait_steps, max_steps,
                 videos, progress, extra_meta):
        self.calls.append(("eval", tuple(m.name for m in methods)))
        counts = {}
        for i, m in enumerate(methods):
            assert read_meta(os.path.join(m.path, "checkpoints"))["meta"]["policy_config"] == m.expect.to_dict()
            counts[m.name] = {lv: {s: (min(i, trials), trials) for s in suites} for lv in levels}
        # the paired record, matching the counts: the first min(i, trials) trials of the one task solved
        episodes = {m: {lv: {s: {TASK: "1" * c[0] + "0" * (c[1] - c[0])} for s, c in per.items()}
                        for lv, per in v.items()} for m, v in counts.items()}
        os.makedirs(out_dir, exist_ok=True)
        return {"counts": counts, "episodes": episodes, "markdown": None, "json": None, "plot": None, "videos": []}

    def measure_latency(self, entries, *, batch, iters, warmup):
        out = []
        for model, use_events in entries:
            self.calls.append(("latency", model.cfg.fusion, use_events))
            ms = {"none": 1.0, "routed": 1.5, "unified": 3.0, "adapter": 1.2}[model.cfg.fusion]
            out.append({"median_ms": ms - (0.25 if not use_events else 0.0), "p90_ms": ms + 0.1, "min_ms": ms,
                        "p25_ms": ms - 0.3, "p75_ms": ms + 0.05, "kernels": int(100 * ms),
                        "compile_s": 0.0, "iters": iters, "batch": batch, "use_events": use_events})
        return out

    @staticmethod
    def count_demos(demos_dir):
        out = {}
        if os.path.isdir(demos_dir):
            for suite in os.listdir(demos_dir):
                if os.path.isdir(os.path.join(demos_dir, suite)):
                    for fn in os.listdir(os.path.join(demos_dir, suite)):
                        if fn.endswith(".fake"):
                            with open(os.path.join(demos_dir, suite, fn)) as f:
                                out[(suite, fn[:-5])] = int(f.read())
        return out

    def backend(self):
        return run_all.Backend(generate_demos=self.generate_demos, pretrain_rgb=self.pretrain_rgb,
                               distill_events=self.distill_events, train_eventvla=self.train_eventvla,
                               evaluate=self.evaluate, measure_latency=self.measure_latency,
                               count_demos=self.count_demos)

    def stages_run(self):
        return [c[0] for c in self.calls if c[0] not in ("train_args", "latency")]


def _main(out, fakes, *extra, run=RUN):
    buf = io.StringIO()
    res = run_all.main(["--out", str(out), "--quiet", *extra], run_config=run, experiment=EXP,
                       backend=fakes.backend(), out=buf)
    res["text"] = buf.getvalue()
    return res


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A complete run of the micro config with fakes (the template the tests copy)."""
    out = tmp_path_factory.mktemp("run") / "micro"
    f = Fakes()
    res = _main(out, f)
    return out, f, res


def _copy(finished, tmp_path):
    dst = tmp_path / "micro"
    shutil.copytree(finished[0], dst)
    return dst


# ------------------------------------------------------------------------------------------ run configs


def test_named_run_configs_and_validation():
    assert set(configs.names("run")) == {"tiny", "small", "paper"}
    tiny, small, paper = (configs.get(n, "run") for n in ("tiny", "small", "paper"))
    assert tiny.experiment == "tiny" and tiny.suites == ("object",) and len(tiny.tasks["object"]) == 2
    assert configs.get(tiny.experiment).policy.image_size == 32 and tiny.max_steps is None and tiny.evals[1] == "eventvla:no_events"
    assert paper.experiment == "paper" and paper.tasks is None and paper.trials == 50 and paper.demos_per_task == 50
    assert paper.levels == ("clean", "ll_mild", "ll_dark", "ll_severe") and len(paper.suites) == 4
    assert {"eventvla", "rgb_only", "unified", "adapter"} <= set(small.methods) <= set(paper.methods)
    assert small.evals == ("eventvla", "eventvla:no_events") + small.methods[1:]  # default: + Ours w/o event
    with pytest.raises(ValueError, match=r"unknown run config 'huge'; valid run configs are \['paper', 'small', "):
        configs.get("huge", "run")
    base = dict(name="x", experiment="tiny")
    bad = [
        (dict(methods=("eventvla", "fancy")), r"unknown methods \['fancy'\]; valid methods are \['eventvla'"),
        (dict(levels=("clean", "ll_night")), "unknown low-light level 'll_night'"),
        (dict(evals=("adapter",)), "evaluation entry 'adapter' must be a trained method"),
        (dict(evals=("rgb_only:no_events",)), "has no event pathway"),
        (dict(tasks={"goal": ("open_middle_drawer",)}, suites=("object",)), "names suite 'goal'"),
        (dict(max_steps=5, wait_steps=10), "must exceed wait_steps"),
        (dict(suites=("object", "object")), "duplicates"),
        (dict(trials=0), "trials must be an int >= 1"),
        (dict(suites="object"), "non-empty tuple"),
        (dict(layout_shift=0.5), "layout_shift must be a number of metres"),
    ]
    for kw, msg in bad:
        with pytest.raises(ValueError, match=msg):
            RunConfig(**{**base, **kw})
    assert RunConfig(**{**base, "levels": ("ll_severe", "ll_severe_blur", "ll_extreme")}).levels[2] == "ll_extreme"
    assert eval_label("eventvla:no_events") == "Ours w/o event"
    assert eval_label("eventvla_ll:no_images") == "Ours + low-light aug. w/o image"
    assert RunConfig(**{**base, "methods": ("eventvla_ll",), "evals": ("eventvla_ll", "eventvla_ll:no_images")}).evals[1] \
        == "eventvla_ll:no_images"
    for m, msg in (("rgb_only", "no event pathway to act without its images"), ("events_only", "sees no image")):
        with pytest.raises(ValueError, match=msg):
            RunConfig(**{**base, "methods": (m,), "evals": (m + ":no_images",)})
    ctl = RunConfig(**{**base, "methods": ("rgb_only", "blind", "events_only"), "layout_shift": 0.05,
                       "suites": ("object",)})
    assert ctl.evals == ("rgb_only", "blind", "events_only") and ctl.layout_shift == 0.05
    with pytest.raises(ValueError, match="has no event pathway"):
        RunConfig(**{**base, "methods": ("blind",), "evals": ("blind:no_events",)})


def test_an_images_off_entry_reaches_the_evaluation_as_its_own_row(tmp_path):
    """``eventvla:no_images`` evaluates train_eventvla's checkpoint with use_images=False under its own label;
    the plain entry keeps its images."""
    run = dataclasses.replace(RUN, evals=("eventvla", "eventvla:no_images", "rgb_only"))
    job = run_all.Job(run, str(tmp_path / "a"), experiment=EXP, progress=None, out=io.StringIO())
    specs = {m.name: m for m in job._eval_methods()}
    assert list(specs) == ["Ours", "Ours w/o image", "RGB only"]
    assert specs["Ours w/o image"].path == specs["Ours"].path and specs["Ours w/o image"].use_events
    assert [m.use_images for m in specs.values()] == [True, False, True]


def test_layout_shift_and_controls_reach_the_stage_settings(tmp_path):
    """The default run's demo / eval settings carry no layout_shift (earlier run folders still match); a
    shifted run records it in both; the controls' policies are blind; a method's training overrides reach its stage."""
    out = io.StringIO()
    job = run_all.Job(RUN, str(tmp_path / "a"), experiment=EXP, progress=None, out=out)
    assert "layout_shift" not in job.by_name["demos"].settings["env_cfg"]
    assert "layout_shift" not in job.by_name["eval"].settings
    run = RunConfig(**{**RUN.to_dict(), "methods": ("eventvla", "blind", "events_only", "rgb_only_ll"), "evals": None,
                       "layout_shift": 0.04})
    job = run_all.Job(run, str(tmp_path / "b"), experiment=EXP, progress=None, out=out)
    assert job.by_name["demos"].settings["env_cfg"]["layout_shift"] == 0.04
    assert job.by_name["eval"].settings["layout_shift"] == 0.04 and job.env_cfg.layout_shift == 0.04
    assert job.policies["blind"].blind and job.policies["blind"].fusion == "none"
    assert job.policies["events_only"].blind and job.policies["events_only"].has_events
    assert not job.policies["eventvla"].blind
    # a method's own stage-3 training settings (the low-light-augmented baseline)
    assert job.by_name["train_rgb_only_ll"].settings["train"]["low_light_prob"] == 0.5
    assert job.by_name["train_eventvla"].settings["train"]["low_light_prob"] == EXP.train.low_light_prob == 0.0
    assert job._train_cfg("rgb_only_ll").replace(low_light_prob=0.0) == EXP.train
    assert out.getvalue() == ""
    # a method that would train exactly what another does (its low-light augmentation already in the experiment)
    aug = dataclasses.replace(EXP, train=EXP.train.replace(low_light_prob=0.5))
    dup = RunConfig(**{**RUN.to_dict(), "methods": ("eventvla", "rgb_only", "eventvla_ll"), "evals": None})
    with pytest.raises(ValueError, match="'eventvla_ll' trains the same policy .* as 'eventvla'"):
        run_all.Job(dup, str(tmp_path / "dup"), experiment=aug, progress=None, out=out)
    # the event camera on the wrist reaches the demos' env (absent at the default agentview: ids unchanged)
    assert "event_camera" not in job.by_name["demos"].settings["env_cfg"]
    wrist = dataclasses.replace(EXP, policy=EXP.policy.replace(use_wrist=True, event_camera="wrist"))
    jw = run_all.Job(run, str(tmp_path / "w"), experiment=wrist, progress=None, out=out)
    assert jw.by_name["demos"].settings["env_cfg"]["event_camera"] == "wrist" and jw.env_cfg.render_wrist
    assert jw.policies["rgb_only_ll"].event_camera == "wrist"
    # held-out episodes (exp.val_episodes) reach every training stage's settings, not the demos'; absent at 0
    assert all("val_episodes" not in st.settings for st in job.stages)
    held = dataclasses.replace(EXP, val_episodes=3)
    jh = run_all.Job(run, str(tmp_path / "h"), experiment=held, progress=None, out=out)
    trained = [st.name for st in jh.stages if st.name in ("pretrain_rgb", "distill_events") or
               st.name.startswith("train_")]
    assert len(trained) == 6 and all(jh.by_name[n].settings["val_episodes"] == 3 for n in trained)
    assert jh.by_name["demos"].settings == job.by_name["demos"].settings


def test_a_forced_evaluation_keeps_its_finished_units(tmp_path):
    from eventvla_jax.eval.units import UNIT_DIR

    job = run_all.Job(RUN, str(tmp_path / "a"), experiment=EXP, progress=None, out=io.StringIO())
    assert run_all.EVAL_UNITS == UNIT_DIR and job.by_name["eval"].keep == (UNIT_DIR,)
    assert all(s.keep == () for s in job.stages if s.name != "eval")


def test_replan_reaches_the_eval_stage_and_is_checked(tmp_path):
    """run.replan (how much of each chunk is executed) is part of the eval settings only when set (earlier
    runs still match) and reaches the evaluation; a value above the chunk length fails before anything runs."""
    out = io.StringIO()
    job = run_all.Job(RUN, str(tmp_path / "a"), experiment=EXP, progress=None, out=out)
    assert "replan" not in job.by_name["eval"].settings
    run = RunConfig(**{**RUN.to_dict(), "replan": 2})
    seen = {}

    def evaluate(methods, **kw):
        seen.update(kw)
        return {"counts": {m.name: {lv: {s: (0, 1) for s in kw["suites"]} for lv in kw["levels"]} for m in methods}}

    job = run_all.Job(run, str(tmp_path / "b"), experiment=EXP, progress=None, out=out,
                      backend=run_all.Backend(*(None,) * 4, evaluate=evaluate, measure_latency=None))
    assert job.by_name["eval"].settings["replan"] == 2
    os.makedirs(job.by_name["eval"].dir, exist_ok=True)
    job._run_eval(False)
    assert seen["replan"] == 2
    with pytest.raises(ValueError, match=rf"run.replan=9 exceeds the policy's action chunk \(chunk_len={PCFG.chunk_len}\)"):
        run_all.Job(RunConfig(**{**RUN.to_dict(), "replan": 9}), str(tmp_path / "c"), experiment=EXP, progress=None,
                    out=out)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="RunConfig.replan must be None"):
            RunConfig(**{**RUN.to_dict(), "replan": bad})


def test_event_frames_reach_the_demos_and_the_evaluation(tmp_path):
    """run.event_frames='interp' (interpolated DVS sub-frames) reaches the demos' env and the evaluation, and is
    part of their settings only when set (earlier runs still match)."""
    out = io.StringIO()
    job = run_all.Job(RUN, str(tmp_path / "a"), experiment=EXP, progress=None, out=out)
    assert "event_frames" not in job.by_name["eval"].settings
    assert "event_frames" not in job.by_name["demos"].settings["env_cfg"]
    seen = {}

    def evaluate(methods, **kw):
        seen.update(kw)
        return {"counts": {m.name: {lv: {s: (0, 1) for s in kw["suites"]} for lv in kw["levels"]} for m in methods}}

    run = RunConfig(**{**RUN.to_dict(), "event_frames": "interp"})
    job = run_all.Job(run, str(tmp_path / "b"), experiment=EXP, progress=None, out=out,
                      backend=run_all.Backend(*(None,) * 4, evaluate=evaluate, measure_latency=None))
    assert job.by_name["eval"].settings["event_frames"] == "interp" and job.env_cfg.event_frames == "interp"
    assert job.by_name["demos"].settings["env_cfg"]["event_frames"] == "interp"
    os.makedirs(job.by_name["eval"].dir, exist_ok=True)
    job._run_eval(False)
    assert seen["event_frames"] == "interp"
    with pytest.raises(ValueError, match="RunConfig.event_frames must be 'render' or 'interp'"):
        RunConfig(**{**RUN.to_dict(), "event_frames": "warp"})


def test_collisions_reach_the_demos_and_the_evaluation(tmp_path):
    """run.collisions (the suite scenes' collision model, default "coarse") reaches the demos' env and the
    evaluation; it is part of their settings unless "full" (absent = "full": the runs made before coarse became
    the default still match when asked for the full model)."""
    out = io.StringIO()
    assert RunConfig(name="r", experiment="tiny").collisions == "coarse"
    seen = {}

    def evaluate(methods, **kw):
        seen.clear()
        seen.update(kw)
        return {"counts": {m.name: {lv: {s: (0, 1) for s in kw["suites"]} for lv in kw["levels"]} for m in methods}}

    backend = run_all.Backend(*(None,) * 4, evaluate=evaluate, measure_latency=None)
    for i, (model, recorded) in enumerate((("coarse", "coarse"), ("full", None))):
        run = RunConfig(**{**RUN.to_dict(), "collisions": model})
        job = run_all.Job(run, str(tmp_path / str(i)), experiment=EXP, progress=None, out=out, backend=backend)
        assert job.env_cfg.collisions == model
        assert job.by_name["demos"].settings["env_cfg"].get("collisions") == recorded
        assert job.by_name["eval"].settings.get("collisions") == recorded
        os.makedirs(job.by_name["eval"].dir, exist_ok=True)
        job._run_eval(False)
        assert seen.get("collisions", "coarse") == model  # evaluate's default is coarse
    with pytest.raises(ValueError, match=r"RunConfig.collisions must be one of \['coarse', 'full'\], got 'fine'"):
        RunConfig(**{**RUN.to_dict(), "collisions": "fine"})


def test_named_run_configs_plan_everything(tmp_path):
    for name in configs.names("run"):
        res = run_all.main(["--config", name, "--out", str(tmp_path / name), "--dry-run"], out=io.StringIO())
        run = configs.get(name, "run")
        want = ["demos", "pretrain_rgb", "distill_events"] + [f"train_{m}" for m in run.methods] + \
               ["eval", "latency", "report"]
        assert res["plan"] == [(s, "run") for s in want]
        assert not os.path.exists(tmp_path / name)  # a dry run writes nothing


def test_bad_names_fail_before_anything_runs(tmp_path):
    f = Fakes()
    cases = [
        (RunConfig(**{**RUN.to_dict(), "suites": ("object", "kitchen"), "tasks": None}), "unknown suite 'kitchen'"),
        (RunConfig(**{**RUN.to_dict(), "tasks": {"object": ("lift_the_moon",)}}), "unknown task 'lift_the_moon'"),
    ]
    for run, msg in cases:
        with pytest.raises(ValueError, match=msg):
            _main(tmp_path / "o", f, run=run)
    with pytest.raises(ValueError, match="unknown --stages stage 'pretrain'"):
        _main(tmp_path / "o", f, "--stages", "demos,pretrain")
    with pytest.raises(ValueError, match=r"stage eval needs train_eventvla \(new\)"):
        _main(tmp_path / "o", f, "--stages", "eval")
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="--compile-cache .*afile: exists and is not a folder"):
        _main(tmp_path / "o", f, "--compile-cache", str(tmp_path / "afile"))
    with pytest.raises(ValueError, match="fusion='none'"):
        run_all.main(["--out", str(tmp_path / "o")], run_config=RUN, backend=f.backend(), out=io.StringIO(),
                     experiment=ExperimentConfig(name="rgb", policy=PCFG.replace(fusion="none", aux="none"),
                                                 pretrain=_TC, distill=_TC, train=_TC))
    assert f.calls == [] and not os.path.exists(tmp_path / "o")


# ------------------------------------------------------------------------------------------ orchestration


def test_full_run_order_outputs_and_transplant(finished):
    out, f, res = finished
    assert f.stages_run() == ["demos", "pretrain_rgb", "distill_events", "train_routed", "train_none",
                              "train_unified", "eval"]
    assert [c for c in f.calls if c[0] == "train_args"] == [
        ("train_args", "routed", "pretrain_rgb", "distill_events"),  # Ours: stage 1 + stage 2 directly
        ("train_args", "none", "init", None), ("train_args", "unified", "init", None)]  # variants: transplant
    assert f.calls[0] == ("demos", "object", (TASK,), 16, True)
    for name, _ in res["plan"]:
        done = json.load(open(out / ("results" if name == "report" else name) / "done.json"))
        assert done["stage"] == name and done["wall_s"] >= 0 and len(done["id"]) == 32
    # one line per stage with its wall time, then the report with both tables
    for name in ("demos", "pretrain_rgb", "eval", "report"):
        assert any(line.startswith(f"[run_all] {name} ") and " done in " in line for line in res["text"].splitlines())
    rep = (out / "results" / "report.md").read_text()
    assert rep in res["text"] and "| Level | Method | Object | Avg. |" in rep and "ΔLat (ms)" in rep
    # each stage records the code it ran with; the report names it (one commit here)
    doc = json.load(open(out / "results" / "report.json"))
    assert doc["git"] and set(doc["stage_code"]) == {n for n, _ in res["plan"] if n != "report"}
    assert all(c == doc["git"] for c in doc["stage_code"].values())
    assert f"Code: commit {doc['git']['commit'][:10]}" in rep
    # the card is where the evaluation ran, recorded by the eval stage (the latency's machine beside it)
    ev_done = json.load(open(out / "eval" / "done.json"))["summary"]
    assert doc["device"] == ev_done["device"] and doc["platform"] == ev_done["platform"] == "cpu"
    assert doc["latency_device"] == json.load(open(out / "latency" / "done.json"))["summary"]["device"]
    # every training stage's final losses and its loss curve (the fakes log 2 steps and an eval row)
    trained = {"pretrain_rgb", "distill_events", "train_eventvla", "train_rgb_only", "train_unified"}
    assert set(doc["training"]) == set(doc["curves"]) == trained
    assert doc["training"]["pretrain_rgb"] == {"steps": 2, "loss": 0.25, "l_act": 0.25}
    assert doc["curves"]["pretrain_rgb"] == {"step": [0.0, 1.0], "loss": [0.5, 0.25], "l_act": [0.25, 0.25]}
    assert doc["curves"]["distill_events"] == {"step": [0.0, 1.0], "loss": [0.5, 0.25]}
    t3 = json.load(open(out / "results" / "report.json"))["table3"]
    assert [r["label"] for r in t3] == ["Ours", "Ours w/o event", "RGB only", "Unified enc."]
    by = {r["label"]: r for r in t3}
    assert by["RGB only"]["dlat_ms"] == 0.0 and by["Ours"]["dlat_ms"] == pytest.approx(0.5)
    assert by["Unified enc."]["dlat_pct"] == pytest.approx(200.0)
    assert [(r["successes"], r["n"]) for r in t3] == [(0, 1), (1, 1), (1, 1), (1, 1)]  # the fake's counts
    # paired comparisons over the same episodes: each method light vs dark, then Ours against each other row
    paired = doc["paired"]
    levels = doc["run_config"]["levels"]
    assert [(p["a"], p["level_a"], p["b"], p["level_b"]) for p in paired][:4] == [
        (m, levels[0], m, levels[-1]) for m in ("Ours", "Ours w/o event", "RGB only", "Unified enc.")]
    vs = [p for p in paired if p["a"] == "Ours" and p["b"] == "RGB only" and p["level_a"] == levels[-1]]
    assert len(vs) == 1 and (vs[0]["only_a"], vs[0]["only_b"], vs[0]["diff"]) == (0, 1, -1.0)
    assert "## Paired comparisons (same episodes)" in rep and "| Ours @ LL-Severe | RGB only @ LL-Severe | 1 | -100.0 [" in rep
    # the transplanted start of the unified variant: stage-1 weights (seed 1) + stage-2 event encoder (seed 2)
    uni = PCFG.replace(fusion="unified")
    init = EventVLAPolicy(uni, rngs=nnx.Rngs(9))
    side = load_params(str(out / "train_unified" / "init" / "checkpoints"), init)
    assert side["step"] == 0 and side["meta"]["policy_config"] == uni.to_dict()
    got = nnx.state(init, nnx.Param)
    for prefix, seed in (("['backbone']", 1), ("['action_head']", 1), ("['event_encoder']", 2)):
        want = leaves_under(params_of(PCFG, seed), prefix)
        have = leaves_under(got, prefix)
        assert want and have.keys() == want.keys()
        for k in want:
            np.testing.assert_array_equal(have[k], want[k], err_msg=k)
    fresh = side["meta"]["initialised"]
    assert {p.split("/")[0] for p in fresh} == {"interface", "event_head"}  # untouched by stages 1 and 2


def test_results_table_backfills_a_report_copy_from_its_run(finished, tmp_path):
    """A committed copy of report.json from before reports had curves gets them from the run folder
    (``results_table.py --add-curves``): the same curves as the report stage writes."""
    from tests._scripts import load_script

    out = finished[0]
    doc = json.load(open(out / "results" / "report.json"))
    p = tmp_path / "old.json"
    run_all.write_json_atomic(str(p), {k: v for k, v in doc.items() if k != "curves"})
    load_script("results_table").add_curves(str(out), str(p))
    new = json.load(open(p))
    assert new["curves"] == doc["curves"] and new["curves_from"] == str(out)


def test_rerun_skips_force_redoes_downstream(finished, tmp_path):
    out = _copy(finished, tmp_path)
    f = Fakes()
    res = _main(out, f)
    assert f.calls == [] and all(a == "skip" for _, a in res["plan"])
    assert "skipped (finished earlier" in res["text"] and "| Level | Method |" in res["text"]
    f = Fakes()
    res = _main(out, f, "--force", "pretrain_rgb")
    acts = dict(res["plan"])
    assert acts["demos"] == "skip" and acts["pretrain_rgb"] == "force"
    assert all(acts[s] == "redo" for s in ("distill_events", "train_eventvla", "train_rgb_only", "eval", "report"))
    assert f.stages_run() == ["pretrain_rgb", "distill_events", "train_routed", "train_none", "train_unified", "eval"]
    assert all(c[1] is False for c in f.calls if c[0] in ("pretrain_rgb", "distill_events", "train_routed"))
    # only the report: the eval and latency outputs are reused
    f = Fakes()
    res = _main(out, f, "--force", "report")
    assert f.calls == [] and dict(res["plan"])["report"] == "force"


def test_export_import_carries_on_without_redoing_anything(finished, tmp_path):
    """A finished run exported without its demo shards and imported into a new folder: the demos are
    regenerated (restore, same stage id), every other stage is skipped, the report is the same."""
    from eventvla_jax.pipeline import transfer

    out = _copy(finished, tmp_path)
    f = Fakes()
    _main(out, f, "--export", str(tmp_path / "exp"))
    man = transfer.read_manifest(tmp_path / "exp" / "micro.manifest.json")
    assert not any(p.startswith("demos/") and not p.endswith(".json") for p in man["files"])
    assert man["stages"]["train_eventvla"] == "done" and len(man["parts"]) == 1
    demos_id = json.load(open(out / "demos" / "done.json"))["id"]
    dst = tmp_path / "elsewhere"
    f = Fakes()
    res = _main(dst, f, "--import", str(tmp_path / "exp" / "micro.manifest.json"))
    acts = dict(res["plan"])
    assert acts["demos"] == "restore" and all(a == "skip" for k, a in acts.items() if k != "demos"), acts
    assert f.stages_run() == ["demos"]
    assert json.load(open(dst / "demos" / "done.json"))["id"] == demos_id
    assert (dst / "results" / "report.json").read_text() == (out / "results" / "report.json").read_text()
    # importing again over the imported run is refused: nothing finished is overwritten
    with pytest.raises(run_all.PlanError, match="already holds stage folders"):
        _main(dst, Fakes(), "--import", str(tmp_path / "exp" / "micro.manifest.json"))


def test_release_is_params_only_and_evaluates_without_the_training_inputs(finished, tmp_path):
    """A release holds every stage record and each train_* stage's final checkpoint with the parameters only (equal
    to the trained ones), nothing of the demos, stages 1-2 or the evaluation; ``run_all --from`` imports it into a
    new folder and runs just eval, latency and report, with the same counts as the original run."""
    from eventvla_jax.pipeline import transfer
    from eventvla_jax.train.checkpoint import read_leaves

    out = _copy(finished, tmp_path)
    man = transfer.release_run(out, tmp_path / "rel", "micro_rel", config="micro", sets=["run.trials=1"],
                               note="test")
    assert man["released_stages"] == ["train_eventvla", "train_rgb_only", "train_unified"]
    # the collision model of its demos travels with it, so --from evaluates under the physics it was trained on
    assert man["run_all"]["collisions"] == "coarse"
    assert transfer.release_sets(man) == ["run.collisions=coarse", "run.trials=1"]
    old = {**man, "run_all": {"config": "micro", "sets": ["run.trials=1"]}}  # a release from before the field
    assert transfer.release_sets(old) == ["run.collisions=full", "run.trials=1"]
    own = {**man, "run_all": {"config": "micro", "sets": ["run.collisions=full"], "collisions": "coarse"}}
    assert transfer.release_sets(own) == ["run.collisions=full"]
    tops = {f.split("/")[0] for f in man["files"]}
    assert not tops & {"eval", "latency", "results"}
    assert not any(f.startswith(("pretrain_rgb/checkpoints", "distill_events/checkpoints", "demos/"))
                   and not f.endswith(".json") for f in man["files"])
    assert {"demos/done.json", "pretrain_rgb/done.json", "train_rgb_only/stage.json"} <= set(man["files"])
    dst = tmp_path / "from"
    transfer.import_run(tmp_path / "rel" / "micro_rel.manifest.json", dst)
    for t in man["released_stages"]:
        side0, _, orig = read_leaves(out / t / "checkpoints")
        side1, _, rel = read_leaves(dst / t / "checkpoints")
        assert side1["step"] == side0["step"] and side1["meta"]["policy_config"] == side0["meta"]["policy_config"]
        want = {k: v for k, v in orig.items() if k.split("/")[0] in ("params", "rest")}
        assert want and rel.keys() == want.keys()
        for k in want:
            np.testing.assert_array_equal(np.asarray(rel[k]), np.asarray(want[k]), err_msg=k)
    shutil.rmtree(dst)
    f = Fakes()
    res = _main(dst, f, "--from", str(tmp_path / "rel" / "micro_rel.manifest.json"))
    acts = dict(res["plan"])
    assert [k for k, a in acts.items() if a != "skip"] == ["eval", "latency", "report"], acts
    assert f.stages_run() == ["eval"]
    rep0 = json.load(open(out / "results" / "report.json"))
    rep1 = json.load(open(dst / "results" / "report.json"))
    assert rep1["counts"] == rep0["counts"]
    # an ordinary export is not a release; a run with an unfinished train stage cannot be released
    _main(out, Fakes(), "--export", str(tmp_path / "exp"))
    with pytest.raises(transfer.TransferError, match="not a release"):
        transfer.read_release(tmp_path / "exp" / "micro.manifest.json")
    with pytest.raises(run_all.PlanError, match="not a release"):
        _main(tmp_path / "x", Fakes(), "--from", str(tmp_path / "exp" / "micro.manifest.json"))
    os.remove(out / "train_unified" / "done.json")
    with pytest.raises(transfer.TransferError, match="unfinished"):
        transfer.release_run(out, tmp_path / "rel2", "r", config="micro")


def test_import_refuses_truncated_missing_or_foreign_exports(finished, tmp_path):
    from eventvla_jax.pipeline import transfer

    out = _copy(finished, tmp_path)
    man = transfer.export_run(out, tmp_path / "exp", name="micro", part_bytes=2 ** 21, max_parts=10)
    assert len(man["parts"]) > 1
    part = tmp_path / "exp" / man["parts"][-1]["file"]
    data = part.read_bytes()
    part.write_bytes(data[:-10])
    with pytest.raises(run_all.PlanError, match=r"part01|part0\d.*truncated"):
        _main(tmp_path / "a", Fakes(), "--import", str(tmp_path / "exp" / "micro.manifest.json"))
    part.unlink()
    with pytest.raises(run_all.PlanError, match="is missing"):
        _main(tmp_path / "b", Fakes(), "--import", str(tmp_path / "exp" / "micro.manifest.json"))
    (tmp_path / "junk.manifest.json").write_text('{"format": "other"}')
    with pytest.raises(run_all.PlanError, match="not an export of this version"):
        _main(tmp_path / "c", Fakes(), "--import", str(tmp_path / "junk.manifest.json"))
    # an export of another run config: the plan names the differing settings
    part.write_bytes(data)
    other = dataclasses.replace(RUN, trials=2)
    with pytest.raises(run_all.PlanError, match="other settings"):
        _main(tmp_path / "d", Fakes(), "--import", str(tmp_path / "exp" / "micro.manifest.json"), run=other)
    with pytest.raises(transfer.TransferError, match="more than 1 parts"):
        transfer.export_run(out, tmp_path / "exp2", part_bytes=2 ** 20, max_parts=1)


def test_set_overrides_reach_the_configs_and_pick_their_own_folder(tmp_path):
    from eventvla_jax.pipeline import overrides as _overrides

    run, exp = _overrides.apply_overrides(RUN, EXP, ["run.trials=3", "train.lr=3e-4", "stages.batch_size=4",
                                                     "pretrain.batch_size=2", "policy.use_wrist=true",
                                                     "train.low_light_prob=0.5", 'run.levels=["clean"]'])
    assert run.trials == 3 and run.levels == ("clean",) and exp.train.lr == 3e-4
    assert exp.pretrain.batch_size == 2 and exp.distill.batch_size == 4 and exp.train.batch_size == 4
    assert exp.policy.use_wrist and exp.train.low_light_prob == 0.5 and EXP.train.low_light_prob == 0.0
    run2, exp2 = _overrides.apply_overrides(RUN, EXP, ["policy.image_size=32"])  # the env renders what the policy reads
    assert run_all.Job(run2, str(tmp_path / "i"), experiment=exp2, progress=None).env_cfg.image_size == 32
    assert _overrides.overrides_tag(["run.trials=1", "train.lr=2"]) == _overrides.overrides_tag(["train.lr=2", "run.trials=1"])
    for bad, msg in [("trials=3", "SECTION.FIELD=VALUE"), ("nope.x=1", "unknown section"),
                     ("run.nope=1", "valid run fields"), ("train.nope=1", "unknown TrainConfig fields"),
                     ("policy.fusion=bogus", "fusion"), ("train.low_light_prob=2", "low_light_prob")]:
        with pytest.raises(run_all.PlanError, match=msg):
            _main(tmp_path / "x", Fakes(), "--set", bad)
    res = run_all.main(["--dry-run", "--quiet", "--set", "run.trials=2"], run_config=RUN, experiment=EXP,
                       backend=Fakes().backend(), out=io.StringIO())
    assert os.path.basename(res["out_dir"]).startswith("micro-") and res["out_dir"] != "micro"


def test_interrupted_stage_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "micro"
    f = Fakes()
    f.fail_at = "train_routed"
    with pytest.raises(KeyboardInterrupt):
        _main(out, f)
    assert existing_steps(str(out / "train_eventvla" / "checkpoints")) == [1]
    assert not (out / "train_eventvla" / "done.json").exists() and (out / "train_eventvla" / "stage.json").exists()
    f = Fakes()
    res = _main(out, f)
    acts = dict(res["plan"])
    assert [acts[s] for s in ("demos", "pretrain_rgb", "distill_events")] == ["skip"] * 3
    assert acts["train_eventvla"] == "resume" and acts["train_rgb_only"] == "run"
    assert ("train_routed", True) in f.calls and ("train_none", False) in f.calls
    # an interrupted variant resumes too, reusing its transplanted start
    shutil.rmtree(out / "train_unified")
    f = Fakes()
    f.fail_at = "train_unified"
    with pytest.raises(KeyboardInterrupt):
        _main(out, f, "--stages", "train_unified")
    init_before = existing_steps(str(out / "train_unified" / "init" / "checkpoints"))
    f = Fakes()
    res = _main(out, f, "--stages", "train")
    assert dict(res["plan"])["train_unified"] == "resume" and ("train_unified", True) in f.calls
    assert init_before == [0] == existing_steps(str(out / "train_unified" / "init" / "checkpoints"))


def test_mismatched_or_missing_checkpoints_fail_before_anything_runs(finished, tmp_path):
    out = _copy(finished, tmp_path)
    f = Fakes()
    # train_rgb_only now holds a checkpoint of the routed variant
    shutil.rmtree(out / "train_rgb_only" / "checkpoints")
    save_ckpt(str(out / "train_rgb_only"), PCFG, 2)
    with pytest.raises(ValueError, match=r"train_rgb_only: .* another policy variant / config \(fields \['aux', "
                                         r"'fusion'\] differ\)"):
        _main(out, f)
    shutil.rmtree(out / "train_rgb_only" / "checkpoints")
    save_ckpt(str(out / "train_rgb_only"), PCFG.replace(fusion="none", aux="none"), 2)  # the right one again
    # the final checkpoint of a finished stage is gone
    shutil.rmtree(out / "distill_events" / "checkpoints")
    with pytest.raises(ValueError, match=r"distill_events: .* final checkpoint \(step 2\) is missing"):
        _main(out, f)
    # a folder not made by run_all
    out2 = tmp_path / "foreign"
    save_ckpt(str(out2 / "pretrain_rgb"), PCFG.replace(width=32), 3)
    with pytest.raises(ValueError, match=r"pretrain_rgb: .* not made by run_all .* another policy variant"):
        _main(out2, f)
    # other settings than the run config (more trials)
    out3 = _copy(finished, tmp_path / "b")
    with pytest.raises(ValueError, match=r"stage eval: .* other settings \(differing: \['trials'\]\); use --force"):
        _main(out3, f, run=RunConfig(**{**RUN.to_dict(), "trials": 3}))
    assert f.calls == []
    res = _main(out3, f, "--force", "eval,latency", run=RunConfig(**{**RUN.to_dict(), "trials": 3}))
    assert f.stages_run() == ["eval"] and dict(res["plan"])["report"] == "redo"


def test_atomic_json(tmp_path):
    p = str(tmp_path / "x.json")
    run_all.write_json_atomic(p, {"a": (1, 2)})
    assert json.load(open(p)) == {"a": [1, 2]} and os.listdir(tmp_path) == ["x.json"]


def test_evaluate_library_entry_checks_before_running(tmp_path):
    from eventvla_jax.eval import cross
    from eventvla_jax.train.checkpoint import CheckpointError

    save_ckpt(str(tmp_path / "ours"), PCFG, 2)
    built = []

    def factory(suite, ecfg):
        built.append(suite)
        raise AssertionError("no env may be built for bad input")

    kw = dict(out_dir=str(tmp_path / "out"), suites=["tiny"], levels=["clean"], trials=1, env_factory=factory)
    spec = cross.MethodSpec("Ours", str(tmp_path / "ours"), True, PCFG.replace(fusion="unified"))
    with pytest.raises(ValueError, match=r"another config \(fields \['fusion'\] differ\)"):
        cross.evaluate([spec], **kw)
    with pytest.raises(ValueError, match=r"tasks are given for suites \['kitchen'\] that are not evaluated"):
        cross.evaluate([spec._replace(expect=PCFG)], tasks={"kitchen": ["a"]}, **kw)
    with pytest.raises(CheckpointError, match="missing"):
        cross.evaluate([spec._replace(path=str(tmp_path / "nope"), expect=None)], **kw)
    with pytest.raises(ValueError, match="unknown low-light level 'dusk'"):
        cross.evaluate([spec], **{**kw, "levels": ["dusk"]})
    assert built == [] and not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------------ --event-source


class SourceFakes(Fakes):
    """Fakes whose evaluation also takes the learned event camera (run_all passes it only under --event-source)."""

    def evaluate(self, methods, *, event_source=None, **kw):
        self.calls.append(("eval_source", event_source))
        return super().evaluate(methods, **kw)


@pytest.fixture(scope="module")
def sim16(tmp_path_factory):
    from tests.eval.test_eval_cross import save_simulator

    d = tmp_path_factory.mktemp("sim") / "rgb2event"
    save_simulator(str(d), 16)
    return str(d)


def test_event_source_is_checked_before_anything_runs(tmp_path, sim16):
    from tests.eval.test_eval_cross import save_simulator

    f = SourceFakes()
    with pytest.raises(run_all.PlanError, match="checkpoint directory .*nope.* is missing"):
        _main(tmp_path / "o", f, "--event-source", str(tmp_path / "nope"))
    with pytest.raises(run_all.PlanError, match="learned_ts does not fit method 'Ours'"):
        _main(tmp_path / "o", f, "--event-source", sim16 + ":learned_ts")
    save_simulator(str(tmp_path / "sim32"), 32)
    with pytest.raises(run_all.PlanError, match="trained on 32x32 frames; method 'Ours' has a 16 px policy"):
        _main(tmp_path / "o", f, "--event-source", str(tmp_path / "sim32"), "--dry-run")
    assert f.calls == [] and not os.path.exists(tmp_path / "o")
    helptext = run_all.build_parser().format_help()
    assert "--event-source" in helptext and "evaluation stage only" in helptext
    assert "--event-source PATH[:KIND]" in run_all.__doc__


def test_event_source_affects_only_the_eval_stage(finished, tmp_path, sim16):
    from eventvla_jax.eval import cross

    out = _copy(finished, tmp_path)
    settings = json.load(open(out / "eval" / "stage.json"))["settings"]
    assert "event_source" not in settings  # without the switch: the settings (and the call) of before
    f = SourceFakes()
    with pytest.raises(ValueError, match=r"stage eval: .* other settings \(differing: \['event_source'\]\); use"):
        _main(out, f, "--event-source", sim16)
    res = _main(out, f, "--event-source", sim16, "--force", "eval")
    acts = dict(res["plan"])
    assert acts["eval"] == "force" and acts["report"] == "redo"
    assert all(a == "skip" for s, a in acts.items() if s not in ("eval", "report"))
    assert f.calls[0] == ("eval_source", cross.EventSourceSpec(sim16, None)) and f.stages_run() == [
        "eval_source", "eval"]
    done = json.load(open(out / "eval" / "done.json"))
    assert done["settings"]["event_source"] == {"path": sim16, "kind": None, "step": 3}
    assert done["summary"]["event_source"]["kinds"] == {"Ours": "learned_prei", "Unified enc.": "learned_prei"}
    rep = (out / "results" / "report.md").read_text()
    assert f"Event camera during evaluation: the frozen RGB-to-event simulator `{sim16}` (step 3;" in rep
    assert "[run_all] eval event camera: simulator" in res["text"]
    # again with the switch: nothing to do; without it: the DVS evaluation is another setting
    f = SourceFakes()
    res = _main(out, f, "--event-source", os.path.join(sim16, "checkpoints"))
    assert f.calls == [] and all(a == "skip" for _, a in res["plan"])
    with pytest.raises(ValueError, match=r"differing: \['event_source'\]"):
        _main(out, f)


# ------------------------------------------------------------------------------------------ latency


def test_bench_latency_smoke_and_errors(tmp_path):
    from tests._scripts import load_script

    bench_latency = load_script("bench_latency")
    p = tmp_path / "lat.json"
    doc = bench_latency.main(["--config", "tiny", "--iters", "2", "--warmup", "0", "--variants", "none", "routed",
                              "routed_no_events", "--modes", "host", "--json", str(p)])
    rows = {r["name"]: r for r in doc["rows"]}
    assert list(rows) == ["none", "routed", "routed_no_events"] and json.load(open(p))["rows"] == doc["rows"]
    assert rows["none"]["dlat_ms"] == 0.0 and rows["routed_no_events"]["use_events"] is False
    for r in rows.values():
        assert 0 < r["median_ms"] <= r["p90_ms"] + 1e-9 and r["fusion"] in ("none", "routed")
        assert r["dlat_pct"] == pytest.approx(100 * (r["median_ms"] / rows["none"]["median_ms"] - 1))
    with pytest.raises(ValueError, match="unknown variant 'fast'"):
        bench_latency.main(["--config", "tiny", "--variants", "none", "fast"])
    with pytest.raises(ValueError, match="unknown experiment config 'huge'"):
        bench_latency.main(["--config", "huge"])
    with pytest.raises(ValueError, match="--iters must be an int >= 1"):
        bench_latency.main(["--config", "tiny", "--iters", "0", "--variants", "none"])
    with pytest.raises(ValueError, match="unknown PolicyConfig fields"):
        bench_latency.main(["--config", "tiny", "--variants", "none", "--set", "policy.nope=1"])
    with pytest.raises(ValueError, match="unknown section 'run'"):
        bench_latency.main(["--config", "tiny", "--variants", "none", "--set", "run.trials=1"])


def test_policy_call_is_the_policy_forward():
    from eventvla_jax.eval import latency

    cfg = PCFG
    model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
    graphdef, params = nnx.split(model)
    b = latency.rollout_batch(cfg, 2, True, seed=3)
    assert b.events.shape == (2, 2, 16, 16, 3) and b.rgb.shape == (2, 16, 16, 3) and b.tokens.shape == (2, 16)
    got = np.asarray(latency.policy_call(graphdef, True)(params, b))
    want = np.asarray(nnx.jit(lambda m, x: m(x, use_events=True).actions)(model, b), np.float32)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert got.shape == (2, cfg.chunk_len, 7) and np.all(np.isfinite(got))
    assert latency.rollout_batch(cfg, 2, False, seed=3).events is None  # the event pathway off: no events
    with pytest.raises(ValueError, match="batch must be an int >= 1"):
        latency.rollout_batch(cfg, 0, True)
    rows = latency.add_deltas([{"name": "none", "median_ms": 2.0}, {"name": "x", "median_ms": 3.0}], "none")
    assert rows[1]["dlat_ms"] == 1.0 and rows[1]["dlat_pct"] == 50.0
    assert latency.add_deltas([{"name": "x", "median_ms": 3.0}], "none")[0]["dlat_ms"] is None


# ------------------------------------------------------------------------------------------ real, slow


@pytest.mark.slow
def test_real_micro_run_end_to_end(tmp_path):
    """The real job (expert demos in MJX, three stages, sweep, latency, report) on 1 task, 1 demo, 16 px."""
    run = RunConfig(**{**RUN.to_dict(), "methods": ("eventvla", "rgb_only"), "evals": None})
    buf = io.StringIO()
    res = run_all.main(["--out", str(tmp_path / "m"), "--quiet"], run_config=run, experiment=EXP, out=buf)
    assert [a for _, a in res["plan"]] == ["run"] * 8
    doc = json.load(open(tmp_path / "m" / "results" / "report.json"))
    assert [r["label"] for r in doc["table3"]] == ["Ours", "Ours w/o event", "RGB only"]
    assert all(r["n"] == 1 and r["latency_ms"] > 0 for r in doc["table3"])
    res = run_all.main(["--out", str(tmp_path / "m"), "--quiet"], run_config=run, experiment=EXP, out=io.StringIO())
    assert all(a == "skip" for _, a in res["plan"])


def test_export_packs_finished_stages_params_only_and_keeps_unfinished_ones_whole(finished, tmp_path):
    """A finished stage's checkpoint travels with the model parameters only (equal to the saved ones; the run
    folder itself is untouched), an unfinished stage's with its optimiser state (to resume it), variants sharing a
    stage pack it once, and resuming a params-only checkpoint is refused with a clear error."""
    from eventvla_jax.pipeline import transfer
    from eventvla_jax.train.checkpoint import CheckpointError, read_leaves

    out = _copy(finished, tmp_path)

    def with_opt(stage, step):  # a checkpoint as the train loop writes it: parameters and optimiser moments
        ck = out / stage / "checkpoints"
        shutil.rmtree(ck)
        p = params_of(PCFG, 0)
        c = Checkpointer(str(ck), keep=1)
        c.save({"params": p, "opt_state": {"mu": p, "nu": p}}, step=step, meta={"policy_config": PCFG.to_dict()},
               force=True)
        c.close()
        return ck

    done_ck = with_opt("pretrain_rgb", 5)
    open_ck = with_opt("train_unified", 3)
    os.remove(out / "train_unified" / "done.json")  # unfinished: it must stay resumable
    before = sorted(p.name for p in (done_ck / "5").rglob("*"))
    man = transfer.export_run(out, tmp_path / "exp", name="micro")
    assert "pretrain_rgb/checkpoints" in man["params_only"] and "train_unified/checkpoints" not in man["params_only"]
    assert sorted(p.name for p in (done_ck / "5").rglob("*")) == before  # the source is not changed
    full = transfer.export_run(out, tmp_path / "full", name="micro", params_only_done=False)
    assert full["params_only"] == [] and full["total_bytes"] > man["total_bytes"]
    dst = tmp_path / "dst"
    transfer.import_run(tmp_path / "exp" / "micro.manifest.json", dst)
    _, _, orig = read_leaves(done_ck)
    side, _, got = read_leaves(dst / "pretrain_rgb" / "checkpoints")
    assert side["step"] == 5 and side["meta"]["policy_config"] == PCFG.to_dict()
    want = {k: v for k, v in orig.items() if k.startswith("params/")}
    assert want and got.keys() == want.keys()
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]), err_msg=k)
    _, _, still = read_leaves(dst / "train_unified" / "checkpoints")
    assert any(k.startswith("opt_state/") for k in still)
    assert still.keys() == read_leaves(open_ck)[2].keys()  # the unfinished stage travels whole
    p = params_of(PCFG, 0)
    reader = Checkpointer(str(dst / "pretrain_rgb" / "checkpoints"), read_only=True)
    try:
        with pytest.raises(CheckpointError, match="holds the model parameters only.*cannot be resumed"):
            reader.restore({"params": p, "opt_state": {"mu": p, "nu": p}})
    finally:
        reader.close()
    # a stage shared by two variants (hard links, run_all --reuse) is re-saved once and packed once
    camp = tmp_path / "camp"
    camp.mkdir()
    shutil.copytree(out, camp / "a")
    shutil.copytree(camp / "a", camp / "b", copy_function=os.link)
    m2 = transfer.export_run(camp, tmp_path / "exp2", name="camp")
    assert {"a/pretrain_rgb/checkpoints", "b/pretrain_rgb/checkpoints"} <= set(m2["params_only"])
    assert m2["total_bytes"] < 1.2 * man["total_bytes"]
    transfer.import_run(tmp_path / "exp2" / "camp.manifest.json", tmp_path / "dst2")
    fa = sorted(f for f in (tmp_path / "dst2" / "a" / "pretrain_rgb" / "checkpoints").rglob("*") if f.is_file())
    fb = tmp_path / "dst2" / "b" / fa[0].relative_to(tmp_path / "dst2" / "a")
    assert os.stat(fa[0]).st_ino == os.stat(fb).st_ino


def test_export_keeps_only_the_newest_checkpoint_of_each_stage(finished, tmp_path):
    from eventvla_jax.pipeline import transfer

    out = _copy(finished, tmp_path)
    ck = out / "train_eventvla" / "checkpoints"
    last = max(int(p.name) for p in ck.iterdir() if p.name.isdigit())
    shutil.copytree(ck / str(last), ck / "0")  # an older step beside the newest
    files = [str(f) for f in transfer.run_files(out)]
    assert any(f.startswith(f"train_eventvla/checkpoints/{last}/") for f in files)
    assert not any(f.startswith("train_eventvla/checkpoints/0/") for f in files)
    assert not any(f.startswith("demos/") and not f.endswith(".json") for f in files)


# ------------------------------------------------------------------------------------------ locks, --out


def _write_lock(folder, pid):
    import socket

    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, ".run.lock"), "w") as f:
        json.dump({"pid": pid, "host": socket.gethostname(), "started": 0.0, "argv": ["other"]}, f)


def _dead_pid() -> int:
    import subprocess

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_folder_held_by_a_live_process_is_refused_a_stale_lock_taken_over(finished, tmp_path):
    out = _copy(finished, tmp_path)
    f = Fakes()
    _write_lock(out, os.getppid())  # a live process other than this one
    from eventvla_jax.pipeline import transfer

    assert not any(p.name == ".run.lock" for p in transfer.run_files(out))  # never exported
    with pytest.raises(run_all.PlanError, match=r"in use by process \d+ on host .*lock file .*\.run\.lock"):
        _main(out, f, "--force", "eval")
    os.remove(out / ".run.lock")
    _write_lock(out / "eval", os.getppid())  # a stage script running on one stage folder
    with pytest.raises(run_all.PlanError, match=r"eval is in use by process"):
        _main(out, f, "--force", "eval")
    assert f.calls == [] and (out / "eval" / "done.json").exists()  # nothing was deleted
    _write_lock(out / "eval", _dead_pid())
    _write_lock(out, _dead_pid())
    res = _main(out, f, "--force", "eval")
    assert res["text"].count("taking over the stale lock") == 2 and f.stages_run() == ["eval"]
    assert not (out / ".run.lock").exists() and not (out / "eval" / ".run.lock").exists()
    from tests._scripts import load_script

    for name in ("pretrain_rgb", "distill_events", "train_eventvla"):
        script = load_script(name)
        d = tmp_path / name
        _write_lock(d, os.getppid())
        with pytest.raises(SystemExit, match="in use by process"):
            script.main(["--run-dir", str(d), "--quiet"])


def test_out_naming_a_file_is_refused_by_the_plan(tmp_path):
    p = tmp_path / "afile"
    p.write_text("x")
    for extra in ((), ("--dry-run",)):
        with pytest.raises(run_all.PlanError, match=r"--out .*afile is a file, not a folder"):
            _main(p, Fakes(), *extra)


def test_readme_main_command_plans_to_evaluate_the_shipped_release(tmp_path):
    """The README's main job, as a dry run: the committed release is intact (every part's size and hash) and its
    records match this code's stage settings, so only eval, latency and report run."""
    import re
    import shlex

    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read()
    block = re.search(r"<!-- MAIN-COMMAND -->\s*```\s*(.+?)\s*```", readme, re.S).group(1)
    args = shlex.split(block.split("python experiments/run_all.py", 1)[1])
    buf = io.StringIO()
    cwd = os.getcwd()
    os.chdir(os.path.join(os.path.dirname(__file__), ".."))
    try:
        res = run_all.main(args + ["--out", str(tmp_path / "main"), "--dry-run", "--quiet"], out=buf)
    finally:
        os.chdir(cwd)
    acts = dict(res["plan"])
    assert [k for k, a in acts.items() if a != "skip"] == ["eval", "latency", "report"], acts
    assert {"train_eventvla_ll", "train_rgb_only", "train_rgb_only_ll"} <= set(acts)
    assert not os.path.exists(tmp_path / "main")  # a dry run writes nothing into --out
    # the shipped release records the collision model its demos were made on (coarse): --from evaluates it there
    from eventvla_jax.pipeline import transfer

    rel = transfer.read_release(os.path.join(os.path.dirname(__file__), "..", args[args.index("--from") + 1]))
    assert transfer.release_sets(rel)[0] == "run.collisions=coarse"


def test_report_says_when_stages_ran_at_different_commits():
    a, b = {"commit": "a" * 40, "dirty": False}, {"commit": "b" * 40, "dirty": True}
    assert run_all._code_lines({"demos": a, "eval": a}, a) == [f"Code: commit {'a' * 10} for every stage.", ""]
    line = run_all._code_lines({"demos": a, "pretrain_rgb": a, "eval": b, "old": None}, b)[0]
    assert "**the stages ran at different commits**" in line
    assert f"demos, pretrain_rgb at {'a' * 10}; eval at {'b' * 10} (uncommitted changes); old at ?" in line
    assert line.endswith(f"this report at {'b' * 10} (uncommitted changes) ('?': a stage record from before stages "
                         "recorded their commit).")
    assert run_all._code_lines({"demos": None}, None)[0].startswith("Code: not run from a git checkout")


def test_reuse_takes_the_matching_stages_of_another_variant(finished, tmp_path):
    """--reuse hard-links the finished stages of another folder whose settings and inputs equal this run's:
    a variant with other stage-3 settings takes demos and stages 1-2 and trains its own stage 3; one with
    another stage 1 takes only the demos; the source is never written to."""
    src = _copy(finished, tmp_path)
    before = {p: os.stat(p).st_mtime_ns for p in glob.glob(str(src / "**"), recursive=True)}
    f = Fakes()
    res = _main(tmp_path / "b", f, "--reuse", str(src), "--set", "train.lr=3e-4")
    assert "reused from" in res["text"] and "demos, pretrain_rgb, distill_events" in res["text"]
    acts = dict(res["plan"])
    assert [acts[s] for s in ("demos", "pretrain_rgb", "distill_events")] == ["skip"] * 3
    assert f.stages_run() == ["train_routed", "train_none", "train_unified", "eval"]
    a, b = src / "pretrain_rgb" / "done.json", tmp_path / "b" / "pretrain_rgb" / "done.json"
    assert os.stat(a).st_ino == os.stat(b).st_ino  # a link, not a copy
    f = Fakes()
    res = _main(tmp_path / "c", f, "--reuse", str(src), "--set", "pretrain.lr=3e-4")
    assert f.stages_run() == ["pretrain_rgb", "distill_events", "train_routed", "train_none", "train_unified", "eval"]
    assert dict(res["plan"])["demos"] == "skip" and "reused from" in res["text"]
    # the same settings: every training stage is taken, only the evaluation runs
    f = Fakes()
    res = _main(tmp_path / "d", f, "--reuse", str(src))
    assert f.stages_run() == ["eval"]
    # a folder that already holds a stage keeps it; the source is untouched throughout
    f = Fakes()
    res = _main(tmp_path / "b", f, "--reuse", str(src), "--set", "train.lr=3e-4")
    assert "nothing (no stage matches, or this folder holds its own already)" in res["text"] and f.stages_run() == []
    assert {p: os.stat(p).st_mtime_ns for p in glob.glob(str(src / "**"), recursive=True)} == before
    for bad, msg in [(tmp_path / "nowhere", "no such run folder"), (tmp_path / "b", "this run's own folder")]:
        with pytest.raises(run_all.PlanError, match=msg):
            _main(tmp_path / "b", Fakes(), "--reuse", str(bad), "--set", "train.lr=3e-4")


def test_reuse_of_an_imported_seed_restores_its_demos_and_takes_its_stages(finished, tmp_path):
    """A seed (an export: demo shards left out) reused by a folder of another name: the demos' record is taken
    and its shards are restored from their seeds (same stage id), so stages 1-2 and the matching stage 3 are
    taken too and only the demos and the evaluation run; nothing is written into the seed."""
    from eventvla_jax.pipeline import transfer

    transfer.export_run(_copy(finished, tmp_path), tmp_path / "exp", name="seed")
    transfer.import_run(tmp_path / "exp" / "seed.manifest.json", tmp_path / "seed")
    before = {p: os.stat(p).st_mtime_ns for p in glob.glob(str(tmp_path / "seed" / "**"), recursive=True)}
    f = Fakes()
    res = _main(tmp_path / "b", f, "--reuse", str(tmp_path / "seed"))
    acts = dict(res["plan"])
    assert acts["demos"] == "restore" and acts["pretrain_rgb"] == acts["distill_events"] == "skip", acts
    assert f.stages_run() == ["demos", "eval"]
    ida = json.loads((tmp_path / "seed" / "demos" / "done.json").read_text())["id"]
    assert json.loads((tmp_path / "b" / "demos" / "done.json").read_text())["id"] == ida
    assert {p: os.stat(p).st_mtime_ns for p in glob.glob(str(tmp_path / "seed" / "**"), recursive=True)} == before


def test_variants_sharing_stages_export_and_import_with_their_links(finished, tmp_path):
    """A campaign folder whose second variant took the first's stages (--reuse: hard links) packs them once
    (tar hard-link entries) and imports with the links, and run_all then skips what was finished."""
    from eventvla_jax.pipeline import transfer

    camp = tmp_path / "camp"
    camp.mkdir()
    shutil.copytree(finished[0], camp / "a")
    _main(camp / "b", Fakes(), "--reuse", str(camp / "a"), "--set", "train.lr=3e-4")
    man = transfer.export_run(camp, tmp_path / "exp", name="camp")
    dst = tmp_path / "dst"
    transfer.import_run(tmp_path / "exp" / "camp.manifest.json", dst)
    for rel in ("pretrain_rgb/done.json", "distill_events/metrics.jsonl"):
        a, b = dst / "a" / rel, dst / "b" / rel
        assert a.read_bytes() == (camp / "a" / rel).read_bytes() and os.stat(a).st_ino == os.stat(b).st_ino
    assert "b/train_eventvla/done.json" in man["files"]
    f = Fakes()
    res = _main(dst / "b", f, "--set", "train.lr=3e-4")
    assert f.stages_run() == ["demos"] and dict(res["plan"])["demos"] == "restore"  # shards are not exported
    # a link to a file that is not in the export is refused
    import io as _io
    import tarfile

    buf = _io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        info = tarfile.TarInfo("x/done.json")
        info.type, info.linkname = tarfile.LNKTYPE, "elsewhere/done.json"
        tar.addfile(info)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "bad.part00.tgz").write_bytes(buf.getvalue())
    import hashlib

    m2 = {**man, "parts": [{"file": "bad.part00.tgz", "bytes": len(buf.getvalue()),
                            "sha256": hashlib.sha256(buf.getvalue()).hexdigest()}], "files": ["x/done.json"]}
    (bad / "bad.manifest.json").write_text(json.dumps(m2))
    with pytest.raises(transfer.TransferError, match="unexpected entry 'x/done.json'"):
        transfer.import_run(bad / "bad.manifest.json", tmp_path / "dst2")
