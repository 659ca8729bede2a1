"""experiments/eval_cross.py (the command line of eventvla_jax.eval.cross): bad inputs fail before anything
runs; (slow) an end-to-end run on the tiny env."""
import json
import os
import shutil

import pytest
from flax import nnx

from eventvla_jax.eval import cross
from eventvla_jax.sim.env import PHASES
from eventvla_jax.train.checkpoint import Checkpointer, CheckpointError
from tests._scripts import load_script

from .conftest import LEVELS, PCFG, WAIT


def _script():
    return load_script("eval_cross")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory, policy, tokenizer):
    d = tmp_path_factory.mktemp("run") / "checkpoints"
    ck = Checkpointer(d)
    ck.save({"params": nnx.state(policy, nnx.Param)}, step=7,
            meta={"policy_config": PCFG.to_dict(), "tokenizer": tokenizer.to_json()}, force=True)
    ck.close()
    return str(d.parent)


class Factory:
    def __init__(self, env):
        self.env, self.calls = env, []

    def __call__(self, suite, ecfg):
        self.calls.append((suite, ecfg))
        if suite != "tiny":
            raise ValueError(f"unknown suite {suite!r}; valid: ['tiny']")
        assert ecfg.image_size == self.env.cfg.image_size and ecfg.history == self.env.cfg.history
        return self.env


def _args(tmp_path, ckpt, *extra):
    return ["--run", "r", "--out", str(tmp_path), "--suites", "tiny", "--levels", *LEVELS, "--trials", "1",
            "--batch", "2", "--wait-steps", str(WAIT), "--quiet", "--method", f"Ours={ckpt}", *extra]


def test_bad_inputs_fail_before_running(tmp_path, ckpt, env_ev):
    m = _script()
    f = Factory(env_ev)
    with pytest.raises(ValueError, match="unknown low-light level 'll_night'"):
        m.main(_args(tmp_path, ckpt) + ["--levels", "clean", "ll_night"], env_factory=f)
    with pytest.raises(ValueError, match="unknown suite 'kitchen'"):
        m.main(["--run", "r", "--suites", "spatial", "kitchen", "--method", f"A={ckpt}"])  # the real registry
    with pytest.raises(CheckpointError, match="missing"):
        m.main(_args(tmp_path, ckpt, "--method", f"B={tmp_path / 'nope'}"), env_factory=f)
    with pytest.raises(ValueError, match="NAME=DIR"):
        m.main(_args(tmp_path, ckpt, "--method", "just-a-dir"), env_factory=f)
    with pytest.raises(ValueError, match="unique"):
        m.main(_args(tmp_path, ckpt, "--method", f"Ours={ckpt}:no_events"), env_factory=f)
    assert f.calls == []  # nothing built so far
    with pytest.raises(ValueError, match="unknown suite 'spatial'"):
        m.main(_args(tmp_path, ckpt) + ["--suites", "spatial"], env_factory=f)
    with pytest.raises(ValueError, match=r"unknown task names \['lift'\]"):
        m.main(_args(tmp_path, ckpt, "--tasks", "timed", "lift"), env_factory=f)
    with pytest.raises(ValueError, match="replan 9 must be <="):
        m.main(_args(tmp_path, ckpt, "--replan", "9"), env_factory=f)
    with pytest.raises(ValueError, match="--trials must be >= 1"):
        m.main(_args(tmp_path, ckpt) + ["--trials", "0"], env_factory=f)
    with pytest.raises(ValueError, match="takes no env_factory"):
        m.main(_args(tmp_path, ckpt) + ["--split"], env_factory=f)
    with pytest.raises(ValueError, match="unknown task 'lift' in suite 'long'"):  # the real registry, split
        m.main(["--run", "r", "--out", str(tmp_path), "--suites", "long", "--tasks", "lift", "--split",
                "--method", f"A={ckpt}"])
    assert not os.path.exists(tmp_path / "r")  # nothing was written


def test_images_off_needs_an_event_policy_and_fails_before_running(tmp_path, ckpt, env_ev):
    """MethodSpec(use_images=False) ("w/o image") is refused for a policy that would act on nothing but proprio
    (its events off) and for a non-bool, before any env is built or anything written."""
    f = Factory(env_ev)
    kw = dict(out_dir=tmp_path / "r", suites=["tiny"], levels=LEVELS, trials=1, batch=2, wait_steps=WAIT,
              env_factory=f, progress=None)
    with pytest.raises(ValueError, match="use_images=False needs a policy that sees images and acts on its events"):
        cross.evaluate([cross.MethodSpec("A", ckpt, use_events=False, use_images=False)], **kw)
    with pytest.raises(ValueError, match="use_images must be a bool, got 'no'"):
        cross.evaluate([cross.MethodSpec("A", ckpt, use_images="no")], **kw)
    assert f.calls == [] and not os.path.exists(tmp_path / "r")


def test_bad_event_frames_fail_before_running(tmp_path, ckpt):
    with pytest.raises(ValueError, match="event_frames must be 'render' or 'interp'"):
        cross.evaluate([cross.MethodSpec("A", str(ckpt), True)], out_dir=tmp_path / "r", suites=["object"],
                       levels=["clean"], trials=1, event_frames="warp")
    m = _script()  # the CLI's env flags reach evaluate and are checked before any checkpoint is read
    base = ["--run", "r", "--out", str(tmp_path), "--suites", "object", "--method", f"A={tmp_path / 'nope'}"]
    with pytest.raises(ValueError, match=r"EnvConfig.layout_shift must be a number of metres in \[0, 0.1\]"):
        m.main(base + ["--layout-shift", "0.5"])
    with pytest.raises(ValueError, match="event_fps 33.0 must give a whole number of frames"):
        m.main(base + ["--event-fps", "33"])
    with pytest.raises(SystemExit):
        m.main(base + ["--event-frames", "warp"])
    with pytest.raises(SystemExit):
        m.main(base + ["--collisions", "fine"])
    with pytest.raises(ValueError, match=r"collisions must be one of \['coarse', 'full'\], got 'fine'"):
        cross.evaluate([cross.MethodSpec("A", str(ckpt), True)], out_dir=tmp_path / "r", suites=["object"],
                       levels=["clean"], trials=1, collisions="fine")
    with pytest.raises(ValueError, match="compile_threads must be an int >= 1, got 0"):
        cross.evaluate([cross.MethodSpec("A", str(ckpt), True)], out_dir=tmp_path / "r", suites=["object"],
                       levels=["clean"], trials=1, compile_threads=0)
    assert not os.path.exists(tmp_path / "r")


@pytest.mark.slow
def test_split_defaults_on_for_the_registry():
    """--split is the CLI's default (None: on unless a test env_factory is given); --no-split turns it off."""
    p = _script().build_parser()
    base = ["--run", "r", "--method", "A=x"]
    assert p.parse_args(base).split is None
    assert p.parse_args(base + ["--split"]).split is True and p.parse_args(base + ["--no-split"]).split is False


@pytest.mark.slow  # ~200 s on 2 cores: the default run stays under its 15-minute budget
def test_end_to_end_on_the_tiny_env(tmp_path, ckpt, env_ev, env_plain):
    m = _script()

    def factory(suite, ecfg):
        return env_ev if ecfg.events else env_plain

    paths = m.main(_args(tmp_path, ckpt, "--method", f"Ours w/o event={ckpt}:no_events", "--videos"),
                   env_factory=factory)
    doc = json.load(open(paths["json"]))
    assert doc["methods"] == ["Ours", "Ours w/o event"] and doc["levels"] == LEVELS and doc["suites"] == ["tiny"]
    for r in doc["rows"]:
        assert r["cells"]["tiny"]["n"] == 2 and r["cells"]["tiny"]["successes"] == 1  # "timed" succeeds
    assert doc["meta"]["methods"]["Ours"]["step"] == 7 and doc["meta"]["methods"]["Ours w/o event"]["use_events"] is False
    assert len(paths["videos"]) == 4 and all(os.path.exists(p) for p in paths["videos"])
    assert doc["meta"]["split"] is False  # a test env_factory: no task-group scenes (the registry's default is on)
    # per-task counts beside the pooled ones: "timed" always succeeds, "never" never does
    per = doc["meta"]["per_task"]["Ours"][LEVELS[0]]["tiny"]
    assert sorted(per.values()) == [[0, 1], [1, 1]] and per == paths["per_task"]["Ours"][LEVELS[0]]["tiny"]
    # how the episodes ended: the hand-made tasks have no probe object
    assert doc["meta"]["phases"]["Ours"][LEVELS[0]]["tiny"] == {"timed": {"success": 1}, "never": {"no_probe": 1}}
    # compile and run timed apart: one rollout per env (events / no events), 2 levels x 2 tasks x 1 trial each
    timing = doc["meta"]["timing"]
    assert timing["compiles"] == 2 and timing["episodes"] == 8 and timing["compile_s"] > 0 and timing["run_s"] > 0
    again = m.main(_args(tmp_path / "b", ckpt, "--method", f"Ours w/o event={ckpt}:no_events"), env_factory=factory)
    assert json.load(open(again["json"]))["rows"] == doc["rows"]  # reproducible (videos off: same episodes)


# ------------------------------------------------------------------ --event-source (a learned event camera)


def save_simulator(run_dir, size: int, history: int = 2, step: int = 3):
    """A simulator checkpoint as ``train_rgb2event.py`` writes it (fresh U-Net weights, ``size`` px frames)."""
    from eventvla_jax.events import DVSConfig
    from eventvla_jax.rgb2event import DataConfig, RGB2EventConfig, UNetConfig, new_simulator
    from eventvla_jax.train.optim import TrainConfig

    cfg = RGB2EventConfig(name=f"sim{size}", data=DataConfig(height=size, width=size, history=history, steps=4,
                                                             n_train=2, n_heldout=1, dvs=DVSConfig(capacity=1024)),
                          model=UNetConfig(history=history, features=4, levels=2, groups=2),
                          train=TrainConfig(decay_step=0, batch_size=2, num_steps=step))
    ck = Checkpointer(os.path.join(run_dir, "checkpoints"))
    ck.save({"params": nnx.state(new_simulator(cfg), nnx.Param)}, step=step,
            meta={"stage": "rgb2event", "rgb2event_config": cfg.to_dict()}, force=True)
    ck.close()
    return cfg


@pytest.fixture(scope="module")
def sim16(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim") / "rgb2event"
    save_simulator(str(d), 16)
    return str(d)


def test_event_source_is_checked_before_running(tmp_path, ckpt, sim16, env_ev):
    m = _script()
    f = Factory(env_ev)
    with pytest.raises(CheckpointError, match="missing"):
        m.main(_args(tmp_path, ckpt, "--event-source", str(tmp_path / "nope")), env_factory=f)
    with pytest.raises(CheckpointError, match="not an RGB-to-event simulator run"):
        m.main(_args(tmp_path, ckpt, "--event-source", ckpt), env_factory=f)  # a policy checkpoint
    corrupt = tmp_path / "corrupt" / "checkpoints" / "5"
    corrupt.mkdir(parents=True)
    (corrupt / "meta").write_text("{not json")
    with pytest.raises(CheckpointError, match="metadata is unreadable"):
        m.main(_args(tmp_path, ckpt, "--event-source", str(tmp_path / "corrupt")), env_factory=f)
    broken = tmp_path / "broken"
    shutil.copytree(sim16, broken)
    shutil.rmtree(broken / "checkpoints" / "3" / "state")  # the weights are gone, the meta is intact
    with pytest.raises(CheckpointError):
        m.main(_args(tmp_path, ckpt, "--event-source", str(broken)), env_factory=f)
    with pytest.raises(ValueError, match=r"learned_ts does not fit method 'Ours': its policy has event_repr='prei' "
                                         r"\(3-channel maps\), which needs the simulator head 'learned_prei'"):
        m.main(_args(tmp_path, ckpt, "--event-source", f"{sim16}:learned_ts"), env_factory=f)
    no_ev = _args(tmp_path, ckpt)[:-1] + [f"Ours={ckpt}:no_events", "--event-source", sim16]
    with pytest.raises(ValueError, match="no evaluated method uses events"):
        m.main(no_ev, env_factory=f)
    sim32 = tmp_path / "sim32"
    save_simulator(str(sim32), 32)
    with pytest.raises(ValueError, match="trained on 32x32 frames; method 'Ours' has a 16 px policy"):
        m.main(_args(tmp_path, ckpt, "--event-source", str(sim32 / "checkpoints")), env_factory=f)
    assert f.calls == [] and not os.path.exists(tmp_path / "r")  # no env built, nothing written
    # the head follows each policy's event_repr; count maps have no head
    got = cross.load_event_source(sim16, [("P", PCFG, True), ("T", PCFG.replace(event_repr="time_surface"), True),
                                          ("R", PCFG, False)])
    assert got["kinds"] == {"P": "learned_prei", "T": "learned_ts"} and got["step"] == 3
    assert {k: s.channels for k, s in got["sources"].items()} == {"learned_prei": 3, "learned_ts": 2}
    with pytest.raises(ValueError, match="event_repr='count'; the RGB-to-event simulator predicts only"):
        cross.load_event_source(sim16 + ":prei", [("C", PCFG.replace(event_repr="count"), True)])
    assert cross.parse_event_source("a/b:ts") == cross.EventSourceSpec("a/b", "learned_ts")
    assert cross.parse_event_source("a:b/c") == cross.EventSourceSpec("a:b/c", None)


@pytest.mark.slow
def test_learned_event_source_end_to_end(tmp_path, ckpt, sim16, env_ev, env_plain):
    """One sweep with the learned event camera: the env runs without its DVS, results.json names the source."""
    m = _script()
    built = []

    def factory(suite, ecfg):
        built.append(ecfg.events)
        return env_ev if ecfg.events else env_plain

    paths = m.main(_args(tmp_path, ckpt, "--event-source", sim16, "--levels", "clean"), env_factory=factory)
    assert built == [False]  # the simulator replaces the env's DVS
    doc = json.load(open(paths["json"]))
    src = doc["meta"]["event_source"]
    assert src["path"] == sim16 and src["step"] == 3 and src["kinds"] == {"Ours": "learned_prei"}
    assert src["simulator_config"]["data"]["height"] == 16 and doc["meta"]["methods"]["Ours"]["event_source"] == \
        "learned_prei"
    cell = doc["rows"][0]["cells"]["tiny"]
    assert cell["n"] == 2 and cell["successes"] == 1  # "timed" succeeds whatever the policy does


# ------------------------------------------------------------------ resuming an interrupted evaluation


def test_an_interrupted_evaluation_resumes_at_its_finished_units(tmp_path, ckpt, env_ev, env_plain, monkeypatch):
    """A unit (method x suite) finished before a crash is not run again by the next evaluation into the
    same folder with the same settings; other settings, other weights or --fresh run it again."""
    import numpy as np

    from eventvla_jax.eval import sweep

    m = _script()
    calls = []

    def fake_run_suite(ro, params, levels, *, trials, seed, batch_envs, tasks, key_ids, name, progress):
        calls.append(name)
        if name.startswith("Ours w/o event") and crash["on"]:
            raise KeyboardInterrupt("machine taken back")
        t = list(tasks)
        succ = np.array([[(i + j + len(name)) % 2 * trials for j in range(len(t))] for i in range(len(levels))])
        n = np.full_like(succ, trials)
        ph = np.zeros(succ.shape + (len(PHASES),), np.int64)
        ph[..., 0], ph[..., 1] = succ, n - succ  # success / not reached
        oc = np.arange(trials)[None, None, :] < succ[..., None]  # the first `succ` trials of a cell solved
        return sweep.SuiteCounts(levels=list(levels), tasks=t, successes=succ, trials=n, nonfinite=0 * n,
                                 mean_steps=n.astype(float), phases=ph, outcomes=oc)

    monkeypatch.setattr(sweep, "run_suite", fake_run_suite)
    compiled = []  # nothing is rolled out: nothing to compile, but which rollouts would be is recorded
    took = sweep.CompileTime(trace_s=1.0, lower_s=0.5, xla_s=2.0, cache_hit=True)
    monkeypatch.setattr(sweep, "precompile", lambda ro, *a, **k: compiled.append(ro.cfg.use_events) or took)
    factory = lambda suite, ecfg: env_ev if ecfg.events else env_plain  # noqa: E731
    args = _args(tmp_path, ckpt, "--method", f"Ours w/o event={ckpt}:no_events")
    crash = {"on": True}
    with pytest.raises(KeyboardInterrupt):
        m.main(args, env_factory=factory)
    assert calls == ["Ours / tiny", "Ours w/o event / tiny"]
    assert sorted(compiled) == [False, True]  # both rollouts compiled up front, once each, before any ran
    assert len(os.listdir(tmp_path / "r" / "units")) == 1  # Ours finished; w/o event did not
    crash["on"] = False
    calls.clear()
    compiled.clear()
    first = m.main(args, env_factory=factory)
    assert calls == ["Ours w/o event / tiny"] and first["meta"]["units_reused"] == 1
    assert compiled == [False]  # only the rollout with episodes left to run
    assert first["meta"]["timing"]["compiles"] == 1
    t = first["meta"]["timing"]  # the compile's phases summed, and whether the cache served it
    assert (t["trace_s"], t["lower_s"], t["xla_s"], t["cache_hits"]) == (1.0, 0.5, 2.0, 1)
    calls.clear()
    again = m.main(args, env_factory=factory)  # everything finished: nothing runs, same table
    assert calls == [] and again["counts"] == first["counts"] and again["per_task"] == first["per_task"]
    from eventvla_jax.eval.units import this_device
    assert first["meta"]["units_device"] == again["meta"]["units_device"] == this_device()  # the records' card
    assert again["phases"] == first["phases"] and first["phases"]["Ours"][LEVELS[0]]["tiny"]  # kept in the units
    assert again["episodes"] == first["episodes"]  # the per-episode outcomes too (the paired record)
    for lv in LEVELS:  # one string per task, its solved trials matching the counts
        per = first["episodes"]["Ours"][lv]["tiny"]
        assert {t: [b.count("1"), len(b)] for t, b in per.items()} == first["per_task"]["Ours"][lv]["tiny"]
    assert again["meta"]["timing"] == {"compile_s": 0.0, "compiles": 0, "trace_s": 0.0, "lower_s": 0.0, "xla_s": 0.0,
                                       "cache_hits": 0, "run_s": 0.0, "episodes": 0}  # nothing ran
    fresh = m.main(args + ["--fresh"], env_factory=factory)
    assert calls == ["Ours / tiny", "Ours w/o event / tiny"] and fresh["counts"] == first["counts"]
    calls.clear()
    m.main(args + ["--trials", "2"], env_factory=factory)  # other settings: other units
    assert calls == ["Ours / tiny", "Ours w/o event / tiny"]
    # other weights behind the same path and step: the parameter digest differs, the units run again
    other = tmp_path / "other" / "checkpoints"
    shutil.copytree(os.path.join(ckpt, "checkpoints"), other)
    calls.clear()
    m.main(_args(tmp_path / "o", str(other.parent)), env_factory=factory)
    m.main(_args(tmp_path / "o", str(other.parent)), env_factory=factory)
    assert calls == ["Ours / tiny"]  # same weights (a copy): reused the second time
    # a damaged record is refused, naming the file
    unit = next((tmp_path / "o" / "r" / "units").iterdir())
    doc = json.loads(unit.read_text())
    doc["settings"]["trials"] = 99
    unit.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=f"{unit.name} is not the record of this evaluation unit"):
        m.main(_args(tmp_path / "o", str(other.parent)), env_factory=factory)


def test_params_digest_sees_every_byte():
    import jax.numpy as jnp

    from eventvla_jax.eval.units import params_digest, unit_key

    a = {"w": jnp.zeros((2, 3)), "b": jnp.ones(3)}
    assert params_digest(a) == params_digest({"w": jnp.zeros((2, 3)), "b": jnp.ones(3)})
    assert params_digest(a) != params_digest({"w": jnp.zeros((2, 3)).at[1, 2].set(1e-30), "b": jnp.ones(3)})
    assert params_digest(a) != params_digest({"w": jnp.zeros((3, 2)), "b": jnp.ones(3)})  # shape
    assert params_digest(a) != params_digest({"w": jnp.zeros((2, 3), jnp.float16), "b": jnp.ones(3)})  # dtype
    assert unit_key({"a": (1, 2), "b": None}) == unit_key({"b": None, "a": [1, 2]})
    assert unit_key({"a": 1}) != unit_key({"a": 2})


def test_unit_records_keep_the_card_they_ran_on(tmp_path):
    """A unit's record names the card that rolled it out; an evaluation that reuses records made elsewhere
    reports that card (or every card, joined), and records from before units kept it count as unknown."""
    from eventvla_jax.eval import units

    here = units.this_device()
    store = units.UnitStore(str(tmp_path))
    a, b, c = {"method": "A"}, {"method": "B"}, {"method": "C"}
    store.put(a, {"totals": {}}, device={"device": "NVIDIA H200", "platform": "gpu"})
    store.put(b, {"totals": {}})  # default: this process's first device
    path_c = store.put(c, {"totals": {}})
    doc = json.loads(open(path_c).read())
    doc.pop("device")  # as written before units kept their device
    open(path_c, "w").write(json.dumps(doc))
    again = units.UnitStore(str(tmp_path))
    assert again.get(a) == {"totals": {}} and again.get(b) == {"totals": {}} and again.get(c) == {"totals": {}}
    assert again.reused_devices == [{"device": "NVIDIA H200", "platform": "gpu"}, here, None]
    assert units.describe_devices(False, again.reused_devices[:1]) == {"device": "NVIDIA H200", "platform": "gpu"}
    mixed = units.describe_devices(True, again.reused_devices)
    assert mixed["device"] == f"{here['device']} + NVIDIA H200 + unknown" and mixed["platform"] == "mixed"
    assert units.describe_devices(True, []) == here and units.describe_devices(False, []) == here
    assert units.describe_devices(False, [here, here]) == here


def test_parse_method_reads_the_events_and_images_suffixes():
    assert cross.parse_method("Ours=runs/a") == cross.MethodSpec("Ours", "runs/a", True)
    assert cross.parse_method(" Ours w/o event =runs/a:no_events") == cross.MethodSpec("Ours w/o event", "runs/a", False)
    spec = cross.parse_method("Ours w/o image=runs/a:no_images")
    assert (spec.path, spec.use_events, spec.use_images) == ("runs/a", True, False)
    for bad in ("runs/a", "=runs/a", "Ours=", "Ours=:no_images"):
        with pytest.raises(ValueError, match="NAME=DIR"):
            cross.parse_method(bad)
