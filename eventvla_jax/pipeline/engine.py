"""The resumable-stage engine shared by the package's jobs (the main job, the Table 8 job).

A job is a list of :class:`Stage` s, each in its own folder.  A stage folder holds ``stage.json``
(written when the stage starts: its settings and the ids of the stage outputs it reads) and
``done.json`` (written last, atomically, with the wall time, a summary and a fresh id).

* A stage with ``done.json`` whose settings and inputs still match is skipped (``done``).
* One with only ``stage.json`` resumes (``partial``): its body is called with ``resume=True``.
* One whose inputs were redone since (their ids changed) is ``stale`` and runs again from scratch.
* A folder made with other settings, one not made by the job, a training stage whose checkpoints
  hold another policy or miss the final step: ``ValueError`` before anything runs.
* A job may report a finished stage's outputs as ``missing`` (:meth:`StageJob.outputs_missing`,
  e.g. demo shards not carried by an export): the stage is *restored* (run with ``resume=True``)
  and keeps its record and id, so nothing downstream is redone.

:meth:`StageJob.plan` checks everything and returns ``[(stage, action)]``; :meth:`StageJob.execute`
runs it with the output folder locked (:mod:`eventvla_jax.pipeline.lock`).
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
import uuid
from typing import Any, Callable, Optional, Sequence, TextIO

from eventvla_jax.pipeline import lock as run_lock
from eventvla_jax.pipeline.jsonio import normal, read_json, write_json_atomic

START, DONE = "stage.json", "done.json"
ACTIONS = ("run", "resume", "redo", "force", "restore", "skip")


@dataclasses.dataclass
class Stage:
    """One step of a job: ``run(resume: bool) -> summary dict`` (with a one-line ``"line"``).

    deps: names of the stages whose outputs it reads; settings: what makes its outputs (JSON-able);
    policy / final_step: training stages only -- the ``PolicyConfig`` its checkpoints must hold and
    the last step, whose checkpoint a finished stage must have.  keep: entries of the stage folder that a
    forced or redone run keeps (outputs that validate themselves against their own settings, such as the
    evaluation's finished units: ``eval.units``).
    """

    name: str
    dir: str
    deps: tuple
    settings: dict
    run: Callable[[bool], dict]
    policy: Any = None
    final_step: Optional[int] = None
    keep: tuple = ()


def read_record(path: str) -> Optional[dict]:
    """A stage record (``stage.json`` / ``done.json``), None if absent; ValueError if unreadable."""
    try:
        doc = read_json(path)
    except ValueError as e:
        raise ValueError(f"{e}; delete the stage folder or use --force") from e
    if doc is None:
        return None
    if not isinstance(doc, dict):
        raise ValueError(f"{path} is not a stage record")
    return doc


def diff_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts."""
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k, "<absent>"), b.get(k, "<absent>")
        if isinstance(x, dict) and isinstance(y, dict):
            out += diff_keys(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append(f"{prefix}{k}")
    return out


def check_out_dir(path: str) -> None:
    """ValueError unless ``path`` is a folder or can be made one (it, or its nearest existing
    parent, is a file)."""
    p = os.path.abspath(path)
    while not os.path.exists(p) and os.path.dirname(p) != p:
        p = os.path.dirname(p)
    if not os.path.isdir(p):
        what = "--out" if p == os.path.abspath(path) else f"--out {os.path.abspath(path)}: its parent"
        raise ValueError(f"{what} {p} is a file, not a folder; choose another --out")


def fmt_s(s: float) -> str:
    """Seconds as ``12.3 s`` or, from two minutes on, ``4.5 min``."""
    return f"{s:.1f} s" if s < 120 else f"{s / 60:.1f} min"


def has_checkpoint(stage_dir: str) -> bool:
    """Whether ``stage_dir/checkpoints`` holds a step."""
    from eventvla_jax.train.loop import existing_steps

    return bool(existing_steps(os.path.join(stage_dir, "checkpoints")))


def _link_or_copy(src: str, dst: str) -> None:
    """A hard link of ``src`` at ``dst`` (no copy of the bytes), a copy where the file system refuses."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


class StageJob:
    """The engine: a subclass sets ``self.stages`` (in order), ``self.out_dir`` (absolute) and
    ``self.out`` (where stage lines go) and may override :meth:`outputs_missing`, :meth:`expand_name`
    and :meth:`before_execute`.  ``tag`` prefixes every line and names the job in error messages."""

    tag = "job"
    width = 24  # stage-name column of the stage lines
    stages: list
    out_dir: str
    out: TextIO = sys.stdout
    code: Optional[dict] = None  # the code running the stages (e.g. {"commit", "dirty"}): into each done.json

    # -- names ------------------------------------------------------------------------------
    @property
    def by_name(self) -> dict:
        return {s.name: s for s in self.stages}

    def stage_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    def expand_name(self, name: str) -> Optional[list[str]]:
        """Stage names an alias stands for (``all``: every stage), None if ``name`` is no alias."""
        return list(self.stage_names()) if name == "all" else None

    def expand(self, names: Sequence[str], what: str) -> list[str]:
        """The stage names of ``names`` (aliases expanded); ValueError listing the valid ones."""
        out = []
        for n in names:
            n = n.strip()
            if not n:
                continue
            alias = self.expand_name(n)
            if alias is not None:
                out += alias
            elif n in self.by_name:
                out.append(n)
            else:
                raise ValueError(f"unknown {what} stage {n!r}; valid stages are {list(self.stage_names())}"
                                 + self.alias_hint())
        return out

    def alias_hint(self) -> str:
        return " (or 'all')"

    # -- the state of a stage on disk ----------------------------------------------------------
    def record(self, name: str) -> Optional[dict]:
        """The ``done.json`` of stage ``name`` (None while unfinished)."""
        return read_record(os.path.join(self.by_name[name].dir, DONE))

    def stage_id(self, name: str) -> Optional[str]:
        done = self.record(name)
        return None if done is None else done.get("id")

    def inputs(self, s: Stage) -> dict:
        return {d: self.stage_id(d) for d in s.deps}

    def outputs_missing(self, s: Stage) -> bool:
        """Whether a finished stage's outputs are gone but can be restored (default: never)."""
        return False

    def checkpoint_mismatch(self, s: Stage) -> Optional[str]:
        """A message if ``s.dir/checkpoints`` holds a policy of another config than ``s.policy``."""
        if s.policy is None or not has_checkpoint(s.dir):
            return None
        from eventvla_jax.train.checkpoint import read_meta

        ck = os.path.join(s.dir, "checkpoints")
        saved = (read_meta(ck).get("meta") or {}).get("policy_config")
        want = s.policy.to_dict()
        if saved != want:
            diff = sorted(k for k in set(saved or {}) | set(want) if (saved or {}).get(k) != want.get(k))
            return f" holds checkpoints of another policy variant / config (fields {diff} differ)"
        return None

    def state(self, s: Stage) -> str:
        """'new', 'partial', 'done', 'missing' (done, outputs to restore) or 'stale' (inputs redone
        since); ValueError for a folder that does not match the stage."""
        want = normal(s.settings)
        if os.path.exists(s.dir) and not os.path.isdir(s.dir):
            raise ValueError(f"stage {s.name}: {s.dir} is a file, not a folder; remove it or choose another --out")
        done = read_record(os.path.join(s.dir, DONE))
        start = read_record(os.path.join(s.dir, START))
        rec = done or start
        if rec is None:
            if os.path.isdir(s.dir) and [n for n in os.listdir(s.dir) if n != run_lock.LOCK_NAME]:
                extra = self.checkpoint_mismatch(s) or ""
                raise ValueError(f"stage {s.name}: {s.dir} exists but was not made by {self.tag} (no {START})"
                                 f"{extra}; use --force {s.name} to replace it or choose another --out")
            return "new"
        if rec.get("stage") != s.name or normal(rec.get("settings")) != want:
            diff = diff_keys(normal(rec.get("settings") or {}), want)
            raise ValueError(f"stage {s.name}: {s.dir} was made with other settings (differing: {diff[:8]}); "
                             f"use --force {s.name} to redo it or choose another --out")
        bad = self.checkpoint_mismatch(s)
        if bad:
            raise ValueError(f"stage {s.name}: {s.dir}{bad}; use --force {s.name} to redo it")
        if rec.get("inputs") != self.inputs(s):
            return "stale"
        if done is None:
            return "partial"
        if self.outputs_missing(s):
            return "missing"
        if s.final_step is not None:
            from eventvla_jax.train.loop import existing_steps

            steps = existing_steps(os.path.join(s.dir, "checkpoints"))
            if s.final_step not in steps:
                raise ValueError(f"stage {s.name}: {s.dir} is marked done but its final checkpoint (step "
                                 f"{s.final_step}) is missing (found {steps}); use --force {s.name}")
        return "done"

    # -- sharing finished stages between run folders --------------------------------------------
    def adopt(self, src_dir: str, names: Sequence[str]) -> list[str]:
        """Hard-link the finished stages ``names`` of another folder ``src_dir`` of this job into this one
        (variants of one experiment share their demos and common stages): a stage is taken where this
        folder has none of it yet and the source's record has this stage's settings and inputs (so running
        it here would make the same outputs) and validates here as ``done``, or as ``missing`` (finished, its
        outputs to be restored by the plan: an imported seed's demo shards, regenerated from their seeds under
        the stage's own record, so the stages taken after it still match); any other stage is left to run
        here.  Stages are tried in job order, so a taken stage makes its dependants' inputs match.  Returns
        the names taken.  ValueError if ``src_dir`` is no folder or is this one."""
        src_dir = os.path.abspath(src_dir)
        if not os.path.isdir(src_dir):
            raise ValueError(f"--reuse {src_dir}: no such run folder")
        if os.path.realpath(src_dir) == os.path.realpath(self.out_dir):
            raise ValueError(f"--reuse {src_dir} is this run's own folder")
        want = set(self.expand(names, "--reuse"))
        taken = []
        for s in self.stages:
            if s.name not in want:
                continue
            src = os.path.join(src_dir, os.path.relpath(s.dir, self.out_dir))
            rec = read_record(os.path.join(src, DONE)) if os.path.isdir(src) else None
            if os.path.exists(s.dir) or rec is None or rec.get("stage") != s.name:
                continue
            if normal(rec.get("settings")) != normal(s.settings) or rec.get("inputs") != self.inputs(s):
                continue
            if run_lock.LOCK_NAME in os.listdir(src):  # being redone by a live job
                continue
            shutil.copytree(src, s.dir, copy_function=_link_or_copy,
                            ignore=shutil.ignore_patterns(run_lock.LOCK_NAME))
            try:  # 'missing': a record whose outputs the plan restores (e.g. demo shards an export left out,
                ok = self.state(s) in ("done", "missing")  # regenerated from their seeds), keeping its id
            except ValueError:
                ok = False
            if not ok:
                shutil.rmtree(s.dir)
                continue
            taken.append(s.name)
        return taken

    # -- planning -----------------------------------------------------------------------------
    def plan(self, stages: Optional[Sequence[str]] = None, force: Sequence[str] = ()) -> list[tuple[Stage, str]]:
        """``[(stage, action)]`` with action 'run', 'resume', 'redo' (stale: from scratch), 'force',
        'restore' or 'skip'; raises ValueError (naming the stage) before anything runs if a selected
        stage's input is not finished and not part of this run, or a folder does not match the job."""
        check_out_dir(self.out_dir)
        selected = set(self.expand(stages, "--stages") if stages is not None else self.stage_names())
        forced = set(self.expand(force, "--force"))
        selected |= forced
        errors: dict[str, ValueError] = {}
        states: dict[str, str] = {}
        out, running, ok = [], set(), set()
        for s in self.stages:
            if s.name in forced:
                st = "forced"
            elif s.name in selected:
                st = self.state(s)  # a folder that does not match the job raises here
            else:
                try:
                    st = self.state(s)
                except ValueError as e:  # only an error if a selected stage needs it
                    st, errors[s.name] = "invalid", e
            states[s.name] = st
            dep_rerun = any(d in running for d in s.deps)
            if s.name in selected:
                missing = [d for d in s.deps if d not in ok]
                for d in missing:
                    if d in errors:
                        raise errors[d]
                if missing:
                    raise ValueError(f"stage {s.name} needs {', '.join(f'{d} ({states[d]})' for d in missing)}, "
                                     f"which is not finished and not selected; add it to --stages")
                if st == "forced":
                    action = "force"
                elif st == "missing" and not dep_rerun:
                    action = "restore"  # regenerate the outputs, keep the stage's record and id
                elif st == "done" and not dep_rerun:
                    action = "skip"
                elif st in ("stale", "done") or (st == "partial" and dep_rerun):
                    action = "redo"
                elif st == "partial":
                    action = "resume"
                else:
                    action = "run"
                if action not in ("skip", "restore"):  # a restore keeps the stage's id: nothing downstream is redone
                    running.add(s.name)
                ok.add(s.name)
            else:
                action = "skip"
                if st in ("done", "missing") and not dep_rerun:
                    ok.add(s.name)
            out.append((s, action))
        return out

    # -- running ------------------------------------------------------------------------------
    def say(self, msg: str) -> None:
        print(msg, file=self.out, flush=True)

    def before_execute(self) -> None:
        """Called once before the first stage runs (a job loads its heavy functions here)."""

    def execute(self, plan: list[tuple[Stage, str]]) -> dict:
        """Run the planned stages in order; returns ``{stage: summary}`` of every finished stage.

        ``out_dir`` is locked for the whole run and each stage folder while its stage runs
        (:mod:`eventvla_jax.pipeline.lock`): :class:`~eventvla_jax.pipeline.lock.LockError`, before
        anything runs, if another live process holds ``out_dir`` or a folder of a planned stage."""
        with run_lock.hold(self.out_dir, out=self.out):
            for s, action in plan:
                if action != "skip":
                    run_lock.check_free(s.dir)
            return self._execute(plan)

    def run(self, stages: Optional[Sequence[str]] = None, force: Sequence[str] = ()) -> dict:
        """:meth:`plan` then :meth:`execute`."""
        return self.execute(self.plan(stages, force))

    def _execute(self, plan: list[tuple[Stage, str]]) -> dict:
        self.before_execute()
        t_all = time.perf_counter()
        summaries = {}
        for s, action in plan:
            if action == "skip":
                done = read_record(os.path.join(s.dir, DONE))
                if done is not None:
                    summaries[s.name] = done.get("summary", {})
                    self.say(f"[{self.tag}] {s.name:<{self.width}} skipped (finished earlier in "
                             f"{fmt_s(done.get('wall_s', 0.0))})  {done.get('summary', {}).get('line', '')}")
                continue
            with run_lock.hold(s.dir, out=self.out):
                summaries[s.name] = self._run_stage(s, action)
        self.say(f"[{self.tag}] total {fmt_s(time.perf_counter() - t_all)}")
        return summaries

    def _run_stage(self, s: Stage, action: str) -> dict:
        """Run one stage (its folder locked by the caller: the lock file stays); returns its summary."""
        if action == "restore":
            rec = read_record(os.path.join(s.dir, DONE))
            self.say(f"[{self.tag}] {s.name:<{self.width}} restore (regenerating its outputs from their seeds) ...")
            t0 = time.perf_counter()
            summary = s.run(True)
            rec["restored"] = {"wall_s": time.perf_counter() - t0, "finished": time.time(),
                               "summary": normal(summary)}
            write_json_atomic(os.path.join(s.dir, DONE), rec)
            self.say(f"[{self.tag}] {s.name:<{self.width}} restored in {fmt_s(rec['restored']['wall_s'])}")
            return rec.get("summary", {})
        if action in ("force", "redo", "run"):
            for name in os.listdir(s.dir):
                if name != run_lock.LOCK_NAME and name not in s.keep:
                    p = os.path.join(s.dir, name)
                    if os.path.isdir(p) and not os.path.islink(p):
                        shutil.rmtree(p)
                    else:
                        os.remove(p)
        inputs = self.inputs(s)
        write_json_atomic(os.path.join(s.dir, START), {"stage": s.name, "settings": normal(s.settings),
                                                        "inputs": inputs, "started": time.time()})
        self.say(f"[{self.tag}] {s.name:<{self.width}} {action} ...")
        t0 = time.perf_counter()
        summary = s.run(action == "resume")
        wall = time.perf_counter() - t0
        write_json_atomic(os.path.join(s.dir, DONE), {
            "stage": s.name, "settings": normal(s.settings), "inputs": inputs, "id": uuid.uuid4().hex,
            "wall_s": wall, "finished": time.time(), "summary": normal(summary),
            **({"code": self.code} if self.code is not None else {})})
        self.say(f"[{self.tag}] {s.name:<{self.width}} done in {fmt_s(wall)}  {summary.get('line', '')}")
        return normal(summary)
