"""Demo generation: one real vmapped expert batch (object suite, 16 px, events with history 2, wrist view,
2 demos of one task) checked against a float64 NumPy reference of the keep rule, loading, resumption,
redo of half-written shards; the scheduler / budget / resume bookkeeping with a fake device program;
argument validation and the make_demos CLI."""
import importlib.util
import io
import json
import os
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from eventvla_jax.data import DemoDataset, find_shards, open_shard, shard_dir
from eventvla_jax.data import generate as G
from eventvla_jax.sim import tasks as T
from eventvla_jax.sim.env import EnvConfig

SUITE = "object"
TASK = "pick_ketchup_place_basket"  # the expert's quickest object task (~120 steps)
CFG = EnvConfig(image_size=16, history=2, render_wrist=True, events=True)
B = 2
NAMES = [t.name for t in T.get_suite(SUITE)]


class Spy:
    """Records the real device program's outputs; identical later inputs are served from the record."""

    def __init__(self):
        self.calls = []
        self.orig = G._Collector.__call__

    def __call__(self, collector, seeds, ids):
        for s, i, out in self.calls:
            if np.array_equal(s, seeds) and np.array_equal(i, ids):
                self.calls.append((np.array(seeds), np.array(ids), out))
                return out
        out = self.orig(collector, seeds, ids)
        self.calls.append((np.array(seeds), np.array(ids), out))
        return out


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    spy = Spy()
    buf = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(G._Collector, "__call__", lambda self, s, i: spy(self, s, i))
        stats = G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B, progress=buf)
    return root, stats, buf.getvalue(), spy


def ref_keep(action, proprio, success, wait=T.WAIT_STEPS):
    """Float64 loop reference of the documented keep rule (proprio_next[t] = proprio[t + 1])."""
    n = len(action)
    keep = np.zeros(n, bool)
    if not success.any():
        return keep, 0
    first = int(np.argmax(success))
    assert first < n - 1  # proprio after the last step is not recorded
    prev_g, noops = -1.0, 0
    for t in range(n):
        a = action[t].astype(np.float64)
        moved = np.abs(proprio[t + 1].astype(np.float64) - proprio[t]).max() if t + 1 < n else np.inf
        noop = np.sqrt((a[:6] ** 2).sum()) < 1e-4 and abs(a[6] - prev_g) < 1e-4 and moved < 1e-4
        prev_g = a[6]
        if wait <= t <= first:
            keep[t] = not noop
            noops += noop
    return keep, noops


def test_generated_episodes_are_the_successful_rollouts_minus_noops(generated):
    root, stats, log, spy = generated
    assert stats["demos"] == 2 and stats["skipped_tasks"] == [] and stats["per_task"][TASK]["kept"] == 2
    seeds_run, ids_run, rec = spy.calls[0]
    assert list(ids_run) == [NAMES.index(TASK)] * B
    assert list(seeds_run) == [G.episode_seed(0, SUITE, TASK, a) for a in range(B)]
    assert stats["per_task"][TASK]["tried"] == sum(len(c[0]) for c in spy.calls)
    paths = find_shards(root)
    assert paths == [shard_dir(root, SUITE, TASK, 0)]
    sh = open_shard(paths[0])
    assert sh.meta["instruction"] == T.get_task(SUITE, TASK).instruction and sh.meta["image_size"] == 16
    assert set(sh.meta["fields"]) == {"agentview", "wrist", "prei", "proprio", "action"}
    assert sh.meta["control_hz"] == pytest.approx(20.0)
    total_noops = 0
    for e, (start, length, seed) in enumerate(sh.episodes):
        j = int(np.nonzero(seeds_run == seed)[0][0])
        assert rec["ok"][j]
        keep, noops = ref_keep(rec["action"][j], rec["proprio"][j], rec["success"][j])
        total_noops += noops
        np.testing.assert_array_equal(rec["keep"][j], keep)
        rows = np.nonzero(keep)[0]
        assert length == len(rows) and rows[0] >= T.WAIT_STEPS and rows[-1] <= np.argmax(rec["success"][j])
        for k in ("agentview", "wrist", "prei", "proprio", "action"):
            np.testing.assert_array_equal(np.asarray(sh.arrays[k][start:start + length]), rec[k][j][rows])
    assert total_noops > 0  # the rule did drop steps (zero action, same gripper, robot at rest)
    assert stats["steps"] == sh.num_steps and stats["bytes"] == sum(f.stat().st_size for f in paths[0].iterdir())
    # the recorded images are real renders in uint8, the PREI saw events, the actions are in range
    assert sh.arrays["agentview"].dtype == np.uint8 and np.asarray(sh.arrays["agentview"]).std() > 10
    assert np.asarray(sh.arrays["prei"]).max() > 0 and np.abs(np.asarray(sh.arrays["action"])).max() <= 1
    assert "2/2 demos" in log and "ETA" in log


def test_dataset_loads(generated):
    root = generated[0]
    ds = DemoDataset(root, history=2, chunk=4, use_wrist=True)
    assert ds.num_episodes == 2 and len(ds) == generated[1]["steps"]
    b = ds.get(np.arange(len(ds)))
    assert b.rgb.shape == (len(ds), 16, 16, 3) and b.wrist.shape == b.rgb.shape
    assert b.events.shape == (len(ds), 2, 16, 16, 3) and b.actions.shape == (len(ds), 4, 7)
    assert ds.tokenizer.decode(b.tokens[0][b.token_mask[0]]).count("ketchup") == 1


def _snapshot(root):
    return {str(p): (p.stat().st_mtime_ns, p.stat().st_ino) for p in Path(root).rglob("*")}


def test_resume_skips_complete_tasks_without_rewriting(generated):
    root, _, _, spy = generated
    before, n_calls = _snapshot(root), len(spy.calls)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(G._Collector, "__call__", lambda self, s, i: spy(self, s, i))
        stats = G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B, progress=None)
    assert stats["skipped_tasks"] == [TASK] and stats["demos"] == 0 and stats["bytes"] == 0
    assert stats["per_task"] == {TASK: {"kept": 0, "tried": 0}}
    assert len(spy.calls) == n_calls and _snapshot(root) == before


@pytest.mark.parametrize("damage", ["truncated_file", "no_meta", "stale_tmp_only"])
def test_half_written_shard_is_redone(generated, tmp_path, damage):
    root, _, _, spy = generated
    copy = tmp_path / "demos"
    shutil.copytree(root, copy)
    sd = shard_dir(copy, SUITE, TASK, 0)
    original = {k: np.array(v) for k, v in open_shard(sd).arrays.items()}
    if damage == "truncated_file":
        f = sd / "agentview.npy"
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    elif damage == "no_meta":
        (sd / "meta.json").unlink()
    else:  # an interrupted writer's temporary folder (pid 2**22 + 1 is never alive) and no shard
        os.replace(sd, sd.with_name(sd.name + f".tmp-{2 ** 22 + 1}"))
    buf = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(G._Collector, "__call__", lambda self, s, i: spy(self, s, i))
        stats = G.generate_demos(SUITE, copy, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B, progress=buf)
    assert stats["skipped_tasks"] == [] and stats["demos"] == 2
    assert "removing" in buf.getvalue()
    assert [p.name for p in (copy / SUITE / TASK).iterdir()] == ["shard_00000"]  # temporaries cleaned up
    redone = open_shard(sd)
    for k, v in original.items():
        np.testing.assert_array_equal(np.asarray(redone.arrays[k]), v)


def test_existing_shards_of_another_config_or_seed_raise(generated, tmp_path):
    root = generated[0]
    n = len(generated[3].calls)
    with pytest.raises(ValueError, match="image_size=16"):
        G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK], env_cfg=EnvConfig(image_size=32, history=2),
                         batch_envs=B, progress=None)
    with pytest.raises(ValueError, match="lacks wrist|has wrist"):
        G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK],
                         env_cfg=EnvConfig(image_size=16, history=2, render_wrist=False), batch_envs=B, progress=None)
    with pytest.raises(ValueError, match="another seed"):
        G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK], env_cfg=CFG, seed=1, batch_envs=B, progress=None)
    assert len(generated[3].calls) == n  # nothing ran
    # a shard of another format version is not "half written": it raises and stays
    copy = tmp_path / "demos"
    shutil.copytree(root, copy)
    meta = shard_dir(copy, SUITE, TASK, 0) / "meta.json"
    m = json.loads(meta.read_text())
    m["schema"] = "eventvla-demos/0"
    meta.write_text(json.dumps(m))
    with pytest.raises(ValueError, match="format 'eventvla-demos/0'"):
        G.generate_demos(SUITE, copy, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B, progress=None)
    assert meta.exists()


# ----------------------------------------------------------------------------- fake device program


class FakeCollector:
    """Stands in for the device program: T steps, ``keep`` rows 3..3+L, success unless the task fails."""

    steps = 16

    def __init__(self, failing=(), rate=1.0):
        self.failing, self.rate, self.batches = set(failing), rate, []

    def __call__(self, seeds, ids):
        seeds, ids = np.asarray(seeds), np.asarray(ids)
        self.batches.append((seeds.copy(), ids.copy()))
        b, n, s = len(seeds), self.steps, CFG.image_size
        rng = np.random.default_rng(seeds % 1000)
        ok = np.array([NAMES[i] not in self.failing and (sd % 1000) / 1000 < self.rate for sd, i in zip(seeds, ids)])
        keep = np.zeros((b, n), bool)
        for j, sd in enumerate(seeds):
            keep[j, 3:3 + 2 + sd % 5] = ok[j]
        return {"agentview": rng.integers(0, 256, (b, n, s, s, 3), dtype=np.uint8),
                "wrist": rng.integers(0, 256, (b, n, s, s, 3), dtype=np.uint8),
                "prei": rng.random((b, n, s, s, 3)).astype(np.float16),
                "proprio": rng.standard_normal((b, n, 8)).astype(np.float32),
                "action": rng.uniform(-1, 1, (b, n, 7)).astype(np.float32),
                "success": keep.copy(), "keep": keep, "ok": ok}


def _fake_run(mp, fake, root, **kw):
    mp.setattr(G, "_collector", lambda suite, cfg: fake)
    args = dict(demos_per_task=3, env_cfg=CFG, batch_envs=4, progress=None)
    args.update(kw)
    return G.generate_demos(SUITE, root, **args)


def test_batches_mix_tasks_and_partial_tasks_continue(tmp_path, monkeypatch):
    two = NAMES[:2]
    fake = FakeCollector()
    stats = _fake_run(monkeypatch, fake, tmp_path, tasks=two, demos_per_task=3)
    # batch 1: 3 attempts of task 0 and 1 of task 1; batch 2: the 2 task-1 attempts it still needs + 2 extras
    assert [list(i) for _, i in fake.batches] == [[0, 0, 0, 1], [1, 1, 1, 1]]
    assert stats["per_task"] == {two[0]: {"kept": 3, "tried": 3}, two[1]: {"kept": 3, "tried": 5}}
    assert [p.name for p in sorted((tmp_path / SUITE / two[1]).iterdir())] == ["shard_00000", "shard_00001"]
    ds = DemoDataset(tmp_path, history=2, chunk=2)
    assert ds.num_episodes == 6
    # asking for more continues after the highest stored attempt, into a new shard
    fake2 = FakeCollector()
    stats = _fake_run(monkeypatch, fake2, tmp_path, tasks=two, demos_per_task=4)
    want = [G.episode_seed(0, SUITE, two[0], 3), G.episode_seed(0, SUITE, two[0], 4),
            G.episode_seed(0, SUITE, two[1], 3), G.episode_seed(0, SUITE, two[1], 4)]
    assert list(fake2.batches[0][0]) == want
    assert stats["per_task"] == {two[0]: {"kept": 1, "tried": 2}, two[1]: {"kept": 1, "tried": 2}}
    sh = open_shard(shard_dir(tmp_path, SUITE, two[1], 2))
    assert list(sh.episodes[:, 2]) == [want[2]] and sh.meta["num_episodes"] == 1
    assert DemoDataset(tmp_path).num_episodes == 8


def test_a_task_out_of_attempts_raises_naming_it_after_the_others(tmp_path, monkeypatch):
    two = NAMES[2:4]
    fake = FakeCollector(failing={two[1]})
    with pytest.raises(G.DemoGenerationError, match=rf"'{two[1]}': 0 of 2 demos after 6 attempts") as e:
        _fake_run(monkeypatch, fake, tmp_path, tasks=two, demos_per_task=2, max_attempts=3)
    assert two[0] not in str(e.value).split("task(s)")[1]
    assert len(open_shard(shard_dir(tmp_path, SUITE, two[0], 0)).episodes) == 2  # the good task is on disk
    assert not (tmp_path / SUITE / two[1]).exists()
    tried = sum(int((i == NAMES.index(two[1])).sum()) for _, i in fake.batches)
    assert tried == 6


def test_plan_batch():
    a = G._Task("a", 0, "", need=3, budget=5, next_attempt=1)
    b = G._Task("b", 1, "", need=1, budget=100)
    plan = [(t.name, k) for t, k in G._plan_batch([a, b], 8)]
    # needs first (a: 1..3, b: 0), then extras round-robin, at most the need again and within the budget
    assert plan == [("a", 1), ("a", 2), ("a", 3), ("a", 4), ("b", 0), ("b", 1)]
    assert [(t.name, k) for t, k in G._plan_batch([a, b], 2)] == [("a", 1), ("a", 2)]


def test_keep_mask_matches_the_reference_on_random_episodes():
    keep_mask = jax.jit(G.keep_mask)
    rng = np.random.default_rng(0)
    n = 40
    for trial in range(6):
        action = rng.uniform(-1, 1, (n, 7)).astype(np.float32)
        idle = rng.random(n) < 0.5
        action[idle, :6] = rng.uniform(-1, 1, (idle.sum(), 6)) * 1e-6
        action[:, 6] = np.where(rng.random(n) < 0.7, -1.0, 1.0).astype(np.float32)
        proprio = np.cumsum(rng.standard_normal((n + 1, 8)) * (rng.random((n + 1, 1)) < 0.4) * 1e-3, 0).astype(np.float32)
        success = np.zeros(n, bool)
        if trial % 3:
            success[rng.integers(15, n - 1):] = True
        keep, ok = keep_mask(action, proprio[:-1], proprio[1:], success)
        ref, _ = ref_keep(action, proprio, success)
        np.testing.assert_array_equal(np.asarray(keep), ref)
        assert bool(ok) == bool(ref.any())


def test_episode_seed():
    s = {G.episode_seed(0, SUITE, t, a) for t in NAMES for a in range(200)}
    assert len(s) == 2000 and all(0 <= x < 2 ** 31 for x in s)
    assert G.episode_seed(0, SUITE, NAMES[0], 5) == G.episode_seed(0, SUITE, NAMES[0], 5)
    assert G.episode_seed(1, SUITE, NAMES[0], 5) != G.episode_seed(0, SUITE, NAMES[0], 5)


def test_bad_arguments(tmp_path):
    def gen(**kw):
        args = dict(suite=SUITE, out_dir=tmp_path / "x", demos_per_task=2, env_cfg=CFG, progress=None)
        args.update(kw)
        return G.generate_demos(args.pop("suite"), args.pop("out_dir"), **args)

    with pytest.raises(ValueError, match="unknown suite"):
        gen(suite="kitchen")
    with pytest.raises(ValueError, match=r"unknown tasks \['fly'\].*valid"):
        gen(tasks=[TASK, "fly"])
    with pytest.raises(ValueError, match="sequence of task names"):
        gen(tasks=TASK)
    with pytest.raises(ValueError, match="repeats"):
        gen(tasks=[TASK, TASK])
    for kw, msg in [({"demos_per_task": 0}, "demos_per_task"), ({"batch_envs": 0}, "batch_envs"),
                    ({"max_attempts": 0}, "max_attempts"), ({"seed": -1}, "seed"), ({"demos_per_task": 2.0}, "int")]:
        with pytest.raises(ValueError, match=msg):
            gen(**kw)
    with pytest.raises(ValueError, match="events must be True"):
        gen(env_cfg=EnvConfig(image_size=16, events=False))
    with pytest.raises(ValueError, match="EnvConfig"):
        gen(env_cfg={"image_size": 16})
    with pytest.raises(ValueError, match="text stream"):
        gen(progress=123)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        gen(out_dir=tmp_path / "file")
    with pytest.raises(ValueError, match="seeds must lie"):
        G.rollout_batch(SUITE, CFG, [-1], [0])
    with pytest.raises(ValueError, match="task_ids must lie"):
        G.rollout_batch(SUITE, CFG, [1], [10])
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- CLI


def _cli():
    path = Path(__file__).resolve().parents[2] / "experiments" / "make_demos.py"
    spec = importlib.util.spec_from_file_location("make_demos", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cli(tmp_path, monkeypatch, capsys):
    cli = _cli()
    for bad in (["--suite", "kitchen"], ["--demos-per-task", "0"], ["--image-size", "8"], ["--batch", "0"],
                ["--suite", "object", "--tasks", "fly"], ["--suite", "all", "--tasks", "fly"], ["--seed", "-2"]):
        with pytest.raises(SystemExit):
            cli.main(bad + ["--out", str(tmp_path)])
    calls = []

    def fake(suite, out_dir, **kw):
        calls.append((suite, kw))
        d = shard_dir(out_dir, suite, kw["tasks"][0] if kw["tasks"] else "t", 0)
        d.mkdir(parents=True)
        (d / "agentview.npy").write_bytes(b"0" * 2_000_000)
        return {"demos": 4, "steps": 100, "bytes": 2_000_000, "seconds": 2.0, "demos_per_s": 2.0,
                "skipped_tasks": [], "per_task": {}}

    monkeypatch.setattr(cli, "generate_demos", fake)
    task_long = T.get_suite("long")[0].name
    assert cli.main(["--suite", "all", "--tasks", f"{TASK},{task_long}", "--image-size", "32", "--no-wrist",
                     "--demos-per-task", "3", "--batch", "8", "--out", str(tmp_path / "d")]) == 0
    assert [c[0] for c in calls] == ["object", "long"]  # only the suites holding the named tasks
    kw = calls[0][1]
    assert kw["tasks"] == [TASK] and kw["demos_per_task"] == 3 and kw["batch_envs"] == 8 and kw["seed"] == 0
    assert kw["env_cfg"].image_size == 32 and not kw["env_cfg"].render_wrist and kw["env_cfg"].events
    out = capsys.readouterr().out
    assert "demos/s" in out and "4.0 MB" in out


# ----------------------------------------------------------------------------- learned event sources (issue #5)


def _tiny_sources(size_levels=2):
    from flax import nnx

    from eventvla_jax.rgb2event import RGB2EventSim, UNetConfig, make_event_source

    sim = RGB2EventSim(UNetConfig(history=2, features=4, levels=size_levels, groups=2), rngs=nnx.Rngs(0))
    return make_event_source("learned_prei", model=sim), make_event_source("learned_ts", model=sim)


class FakeTwoMaps(FakeCollector):
    """The fake device program of an env with a learned PREI source and an extra time-surface source."""

    def __init__(self):
        super().__init__()
        self.outputs = []

    def __call__(self, seeds, ids):
        rec = super().__call__(seeds, ids)
        b, n, s = len(seeds), self.steps, CFG.image_size
        rec["time_surface"] = np.random.default_rng(np.asarray(seeds) % 997).random((b, n, s, s, 2)).astype(np.float16)
        self.outputs.append((np.asarray(seeds).copy(), rec))
        return rec


def _ref_events(field, start, n, t, history):
    """Loop reference of an anchor's event history: rows start+t-history+1 .. start+t, zeros before the episode."""
    c = field.shape[-1]
    return np.stack([field[start + k].astype(np.float32) if k >= 0 else np.zeros(field.shape[1:3] + (c,), np.float32)
                     for k in range(t - history + 1, t + 1)])


def test_learned_event_sources_are_stored_and_loaded(tmp_path, monkeypatch):
    sp, st = _tiny_sources()
    fake, seen = FakeTwoMaps(), []

    def collector(suite, cfg, event_source=None, extra_event_sources=()):
        seen.append((event_source, extra_event_sources))
        return fake

    monkeypatch.setattr(G, "_collector", collector)
    task = NAMES[0]
    stats = G.generate_demos(SUITE, tmp_path, demos_per_task=2, tasks=[task], env_cfg=CFG, batch_envs=4,
                             progress=None, event_source=sp, extra_event_sources={"time_surface": st})
    assert stats["demos"] == 2 and seen == [(sp, (("time_surface", st),))]
    sh = open_shard(shard_dir(tmp_path, SUITE, task, 0))
    assert sh.meta["event_sources"] == {"prei": "learned_prei", "time_surface": "learned_ts"}
    assert sh.meta["event_channels"] == {"prei": 3, "time_surface": 2} and "time_surface" in sh.meta["fields"]
    assert sh.arrays["time_surface"].shape == (sh.num_steps, 16, 16, 2)
    seeds, rec = fake.outputs[0]
    for start, length, seed in sh.episodes:
        j = int(np.nonzero(seeds == seed)[0][0])
        rows = np.nonzero(rec["keep"][j])[0]
        np.testing.assert_array_equal(np.asarray(sh.arrays["time_surface"][start:start + length]),
                                      rec["time_surface"][j][rows])
    # the loader reads either field as the event history; the future PREI targets always come from 'prei'
    ds_ts = DemoDataset(tmp_path, history=3, chunk=2, event_field="time_surface", use_wrist=True)
    ds_p = DemoDataset(tmp_path, history=3, chunk=2)
    assert (ds_ts.event_source, ds_ts.event_channels, ds_p.event_source, ds_p.event_channels) == (
        "learned_ts", 2, "learned_prei", 3)
    idx = np.arange(len(ds_ts))
    bt, bp = ds_ts.get(idx), ds_p.get(idx)
    assert bt.events.shape == (len(idx), 3, 16, 16, 2) and bp.events.shape == (len(idx), 3, 16, 16, 3)
    np.testing.assert_array_equal(bt.future_prei, bp.future_prei)
    np.testing.assert_array_equal(bt.rgb, bp.rgb)
    k = 0
    for start, length, _ in sh.episodes:
        for t in range(length):
            np.testing.assert_array_equal(bt.events[k], _ref_events(sh.arrays["time_surface"], start, length, t, 3))
            np.testing.assert_array_equal(bp.events[k], _ref_events(sh.arrays["prei"], start, length, t, 3))
            k += 1
    # a later run with other event sources must not add to these shards
    with pytest.raises(ValueError, match="event sources"):
        G.generate_demos(SUITE, tmp_path, demos_per_task=3, tasks=[task], env_cfg=CFG, batch_envs=4, progress=None)
    with pytest.raises(ValueError, match="event sources"):
        G.generate_demos(SUITE, tmp_path, demos_per_task=3, tasks=[task], env_cfg=CFG, batch_envs=4, progress=None,
                         event_source=sp)
    with pytest.raises(ValueError, match="event_field must be one of"):
        DemoDataset(tmp_path, event_field="depth")


def test_time_surface_only_shards_have_no_future_prei(tmp_path):
    from eventvla_jax.data import ShardWriter

    rng = np.random.default_rng(0)
    w = ShardWriter(tmp_path, SUITE, "t", "pick it", image_size=16, event_sources={"prei": "learned_ts"})
    ep = {"agentview": rng.integers(0, 256, (5, 16, 16, 3), dtype=np.uint8),
          "prei": rng.random((5, 16, 16, 2)).astype(np.float16),
          "proprio": rng.standard_normal((5, 8)).astype(np.float32),
          "action": rng.uniform(-1, 1, (5, 7)).astype(np.float32)}
    bad = dict(ep, prei=rng.random((5, 16, 16, 3)).astype(np.float16))
    with pytest.raises(ValueError, match=r"'prei' has shape \(5, 16, 16, 3\), expected \(5, 16, 16, 2\)"):
        w.add_episode(bad, 0)
    with pytest.raises(ValueError, match="do not declare"):
        w.add_episode(dict(ep, time_surface=ep["prei"]), 0)
    w.add_episode(ep, 0)
    w.close()
    ds = DemoDataset(tmp_path, history=2, chunk=3)
    b = ds.get(np.arange(5))
    assert ds.event_channels == 2 and not ds.has_future_prei and b.future_prei is None
    np.testing.assert_array_equal(b.events[0, 1], ep["prei"][0].astype(np.float32))
    for bad_src, msg in [({"ts": "learned_ts"}, "'prei' entry"), ({"prei": "learned_ts", "depth": "x"}, "unknown event"),
                         ({"prei": "learned_ts", "time_surface": "v2e"}, "unknown event source kinds")]:
        with pytest.raises(ValueError, match=msg):
            ShardWriter(tmp_path, SUITE, "u", "x", image_size=16, event_sources=bad_src)


def test_learned_event_source_arguments(tmp_path):
    from eventvla_jax.rgb2event import make_event_source

    sp, st = _tiny_sources()

    def gen(**kw):
        return G.generate_demos(SUITE, tmp_path / "x", demos_per_task=1, tasks=[TASK], env_cfg=CFG, progress=None,
                                **kw)

    with pytest.raises(ValueError, match="event_source=None"):
        gen(event_source=make_event_source("dvs_prei"))
    with pytest.raises(ValueError, match="other than 'prei'"):
        gen(event_source=sp, extra_event_sources={"prei": st})
    with pytest.raises(ValueError, match="other than 'prei'"):
        gen(extra_event_sources={"depth": st})
    with pytest.raises(ValueError, match="dict field"):
        gen(extra_event_sources=[st])
    with pytest.raises(ValueError, match="cannot run on 18x18"):
        G.generate_demos(SUITE, tmp_path / "x", demos_per_task=1, tasks=[TASK], progress=None,
                         env_cfg=EnvConfig(image_size=18, history=2), event_source=_tiny_sources(3)[0])
    with pytest.raises(ValueError, match="EventSource"):
        G.rollout_batch(SUITE, CFG, [1], [0], event_source="learned_prei")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_real_generation_with_learned_sources(generated, tmp_path):
    """The object suite's expert with the learned simulator as event camera: the stored maps are the
    source's, next to the same episodes as with the DVS (physics and expert do not see the events)."""
    sp, st = _tiny_sources()
    root = tmp_path / "learned"
    stats = G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B, progress=None,
                             event_source=sp, extra_event_sources={"time_surface": st})
    assert stats["demos"] == 2
    sh = open_shard(shard_dir(root, SUITE, TASK, 0))
    dvs = open_shard(shard_dir(generated[0], SUITE, TASK, 0))
    assert sh.meta["event_sources"] == {"prei": "learned_prei", "time_surface": "learned_ts"}
    assert list(sh.episodes[:, 2]) == list(dvs.episodes[:, 2])
    n = min(20, int(sh.episodes[0, 1]))
    np.testing.assert_allclose(np.asarray(sh.arrays["action"][:n]), np.asarray(dvs.arrays["action"][:n]), atol=1e-4)
    p, ts = np.asarray(sh.arrays["prei"], np.float32), np.asarray(sh.arrays["time_surface"], np.float32)
    assert p.shape[-1] == 3 and ts.shape[-1] == 2 and 0 <= p.min() and p.max() <= 1 and p.std() > 1e-3
    assert not np.allclose(p, np.asarray(dvs.arrays["prei"], np.float32))
    ds = DemoDataset(root, history=2, chunk=4, event_field="time_surface")
    assert ds.get(np.arange(4)).events.shape == (4, 2, 16, 16, 2)
