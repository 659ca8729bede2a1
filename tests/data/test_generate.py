"""Demo generation: one real vmapped expert batch (object suite, 16 px, events with history 2, wrist view,
2 demos of one task) checked against a float64 NumPy reference of the keep rule, loading, resumption,
redo of half-written shards, the uint8 event encoding and provenance (the float16 option replays the
same rollouts); the scheduler / budget / resume bookkeeping with a fake device program; argument
validation and the make_demos CLI."""
import dataclasses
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
from tests._scripts import load_script

SUITE = "object"
TASK = "pick_ketchup_place_basket"  # the expert's quickest object task (~120 steps)
CFG = EnvConfig(image_size=16, history=2, render_wrist=True, events=True)
B = 2
NAMES = [t.name for t in T.get_suite(SUITE)]
STEP = 1.0 / 510  # the documented worst-case error of the uint8_255 event encoding
DVS_PROV = json.loads(json.dumps({"source": "dvs_prei", "dvs": dataclasses.asdict(CFG.dvs),
                                  "prei": dataclasses.asdict(CFG.prei), "event_fps": CFG.event_fps,
                                  "low_light": None, "low_light_events": False}))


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
    assert set(sh.meta["fields"]) == {"agentview", "wrist", "prei", "proprio", "action", "anchor"}
    assert sh.meta["control_hz"] == pytest.approx(20.0)
    total_noops = 0
    for e, (start, length, seed) in enumerate(sh.episodes):
        j = int(np.nonzero(seeds_run == seed)[0][0])
        assert rec["ok"][j]
        keep, noops = ref_keep(rec["action"][j], rec["proprio"][j], rec["success"][j])
        total_noops += noops
        np.testing.assert_array_equal(rec["keep"][j], keep)
        rows = np.nonzero(keep)[0]
        assert rows[0] >= T.WAIT_STEPS and rows[-1] <= np.argmax(rec["success"][j])
        # every step from the reset to the last sample is stored; the samples are flagged
        assert length == rows[-1] + 1
        np.testing.assert_array_equal(np.asarray(sh.arrays["anchor"][start:start + length]), keep[:length])
        for k in ("agentview", "wrist", "prei", "proprio", "action"):
            np.testing.assert_array_equal(np.asarray(sh.arrays[k][start:start + length]), rec[k][j][:length])
    assert total_noops > 0  # the rule did drop steps (zero action, same gripper, robot at rest)
    assert stats["steps"] == sh.meta["num_anchors"] == int(np.asarray(sh.arrays["anchor"]).sum())
    assert stats["rows"] == sh.num_steps and stats["bytes"] == sum(f.stat().st_size for f in paths[0].iterdir())
    # the recorded images are real renders in uint8, the PREI saw events, the actions are in range
    assert sh.arrays["agentview"].dtype == np.uint8 and np.asarray(sh.arrays["agentview"]).std() > 10
    assert np.asarray(sh.arrays["prei"]).max() > 0 and np.abs(np.asarray(sh.arrays["action"])).max() <= 1
    assert "2/2 demos" in log and "compiling the collector with the first batch" in log
    # events are encoded on device as uint8 round(255 x); the shard says so and where they came from
    assert rec["prei"].dtype == np.uint8 and sh.arrays["prei"].dtype == np.uint8
    assert (sh.meta["schema"], sh.meta["event_encoding"], sh.event_encoding) == ("eventvla-demos/2", "uint8_255",
                                                                                "uint8_255")
    assert sh.meta["event_provenance"] == {"prei": DVS_PROV} and sh.provenance == {"prei": DVS_PROV}
    assert stats["bytes_per_step"] == pytest.approx(stats["bytes"] / stats["rows"])


def test_dataset_loads(generated):
    root = generated[0]
    ds = DemoDataset(root, history=2, chunk=4, use_wrist=True)
    assert ds.num_episodes == 2 and len(ds) == generated[1]["steps"]
    b = ds.get(np.arange(len(ds)))
    assert b.rgb.shape == (len(ds), 16, 16, 3) and b.wrist.shape == b.rgb.shape
    assert b.events.shape == (len(ds), 2, 16, 16, 3) and b.actions.shape == (len(ds), 4, 7)
    assert ds.tokenizer.decode(b.tokens[0][b.token_mask[0]]).count("ketchup") == 1
    sh = open_shard(find_shards(root)[0])
    raw = np.asarray(sh.arrays["prei"], np.float64)[np.asarray(sh.arrays["anchor"])]
    np.testing.assert_array_equal(b.events[:, -1], (raw / 255).astype(np.float32))  # decoded q / 255
    assert b.events.dtype == np.float32 and b.events.min() == 0 and b.events.max() <= 1
    assert ds.event_encodings == ("uint8_255",) and ds.provenance == {"prei": [DVS_PROV]}


def test_training_windows_are_what_the_env_shows_the_policy(generated):
    """For every training sample the loader's event history, action chunk, future PREI, RGB and proprio
    equal the env's consecutive control steps of that episode (the rollout feeds ``obs['prei']``, the
    last ``history`` maps, and executes the chunk over the next K steps): no zeros where the env had
    wait-step events, no gaps where no-op steps were left out of the samples."""
    root, _, _, spy = generated
    h, k = 2, 4
    ds = DemoDataset(root, history=h, chunk=k, use_wrist=True)
    b = ds.get(np.arange(len(ds)))
    _, _, rec = spy.calls[0]
    seeds = list(spy.calls[0][0])
    i = 0
    sh = open_shard(find_shards(root)[0])
    for start, length, seed in sh.episodes:
        j = seeds.index(seed)
        anchors = np.nonzero(rec["keep"][j])[0]
        prei = rec["prei"][j].astype(np.float64) / 255  # (T, H, W, 3): the env's newest map at each step
        for t in anchors:
            hist = np.stack([prei[u] if u >= 0 else np.zeros_like(prei[0]) for u in range(t - h + 1, t + 1)])
            np.testing.assert_allclose(b.events[i], hist, atol=1e-6)
            last = length - 1
            chunk = rec["action"][j][np.minimum(np.arange(t, t + k), last)]
            np.testing.assert_array_equal(b.actions[i], chunk)
            fut = prei[np.minimum(np.arange(t + 1, t + 1 + k), last)]
            np.testing.assert_allclose(b.future_prei[i], fut, atol=1e-6)
            np.testing.assert_array_equal(b.rgb[i], (rec["agentview"][j][t] / np.float32(255)))
            np.testing.assert_array_equal(b.proprio[i], rec["proprio"][j][t])
            i += 1
    assert i == len(ds)


def test_shards_without_anchor_flags_train_on_every_row(generated, tmp_path):
    """Shards written before the flag existed: every stored row is a sample (the old behaviour)."""
    src = find_shards(generated[0])[0]
    dst = tmp_path / SUITE / TASK / "shard_00000"
    shutil.copytree(src, dst)
    meta = json.loads((dst / "meta.json").read_text())
    meta["fields"] = [f for f in meta["fields"] if f != "anchor"]
    meta.pop("num_anchors")
    (dst / "meta.json").write_text(json.dumps(meta))
    (dst / "anchor.npy").unlink()
    ds = DemoDataset(tmp_path, history=2, chunk=4)
    assert len(ds) == open_shard(dst).num_steps


class Replay:
    """A device program that replays the spy's recorded rollouts with the event maps as float16 (what the
    ``event_dtype='float16'`` program records: here the decoded uint8 maps, so both encodings hold the same maps)."""

    def __init__(self, spy):
        self.spy, self.dtypes = spy, []

    def __call__(self, seeds, ids):
        for s, i, out in self.spy.calls:
            if np.array_equal(s, seeds) and np.array_equal(i, ids):
                return dict(out, prei=(out["prei"] / np.float32(255)).astype(np.float16))
        raise AssertionError(f"no recorded rollout for seeds {seeds}")


def _npy_bytes(path):
    return sum(f.stat().st_size for f in Path(path).iterdir() if f.suffix == ".npy")


def test_float16_option_on_the_same_rollouts_and_bytes_per_step(generated, tmp_path, monkeypatch):
    root, stats8, _, spy = generated
    replay, dtypes = Replay(spy), []

    def collector(suite, cfg, event_source=None, extra_event_sources=(), event_dtype="uint8"):
        dtypes.append(event_dtype)
        return replay

    monkeypatch.setattr(G, "_collector", collector)
    stats16 = G.generate_demos(SUITE, tmp_path, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B,
                               progress=None, event_dtype="float16")
    assert dtypes == ["float16"] and stats16["steps"] == stats8["steps"]
    p8, p16 = shard_dir(root, SUITE, TASK, 0), shard_dir(tmp_path, SUITE, TASK, 0)
    sh8, sh16 = open_shard(p8), open_shard(p16)
    assert (sh16.meta["schema"], sh16.event_encoding, sh16.arrays["prei"].dtype) == ("eventvla-demos/1", "float16",
                                                                                      np.float16)
    assert sh16.provenance == sh8.provenance == {"prei": DVS_PROV}
    # same maps: float16(q / 255) vs q / 255 within float16 rounding
    np.testing.assert_allclose(sh16.events("prei"), sh8.events("prei"), rtol=2 ** -11, atol=0)
    # bytes: the .npy files differ by exactly the event bytes saved (1 B per value); per step the ratio is the
    # layout's (uint8 maps 3 S^2 vs float16 6 S^2, next to 2 x 3 S^2 of RGB and 60 B of proprio + action)
    n, px = stats8["rows"], 16 * 16
    assert _npy_bytes(p16) - _npy_bytes(p8) == n * 3 * px
    expect = (6 * px + 3 * px + 61) / (6 * px + 6 * px + 61)
    assert stats8["bytes_per_step"] / stats16["bytes_per_step"] == pytest.approx(expect, rel=0.02)
    assert stats8["bytes_per_step"] < 0.78 * stats16["bytes_per_step"]
    # one dataset folder may hold both encodings: each shard is decoded by its own attribute
    mixed = tmp_path / "mixed"
    shutil.copytree(root / SUITE, mixed / SUITE)
    shutil.copytree(p16, mixed / SUITE / "other_task" / "shard_00000")
    ds = DemoDataset(mixed, history=2, chunk=2)
    assert ds.event_encodings == ("float16", "uint8_255") and ds.provenance == {"prei": [DVS_PROV]}
    b = ds.get(np.arange(len(ds)))  # sorted: other_task (float16) then TASK (uint8)
    m = stats8["steps"]
    np.testing.assert_allclose(b.events[:m], b.events[m:], rtol=2 ** -11, atol=0)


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
    # the collision model is recorded (absent = "full", the shards made before coarse became the default)
    assert json.loads((shard_dir(root, SUITE, TASK, 0) / "meta.json").read_text())["collisions"] == CFG.collisions
    with pytest.raises(ValueError, match="made on the 'coarse' collision model but this run makes 'full'"):
        G.generate_demos(SUITE, root, demos_per_task=2, tasks=[TASK], env_cfg=dataclasses.replace(CFG, collisions="full"),
                         batch_envs=B, progress=None)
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
    # nor is a shard of an unknown event encoding (e.g. from newer code)
    meta.write_text(json.dumps(dict(m, schema="eventvla-demos/2", event_encoding="uint4")))
    with pytest.raises(ValueError, match="event_encoding 'uint4'"):
        G.generate_demos(SUITE, copy, demos_per_task=2, tasks=[TASK], env_cfg=CFG, batch_envs=B, progress=None)
    assert meta.exists()
    # another DVS setting is another event provenance: no adding to these shards
    other = dataclasses.replace(CFG, dvs=dataclasses.replace(CFG.dvs, threshold_on=0.3))
    with pytest.raises(ValueError, match="another event provenance.*threshold_on"):
        G.generate_demos(SUITE, root, demos_per_task=3, tasks=[TASK], env_cfg=other, batch_envs=B, progress=None)
    assert len(generated[3].calls) == n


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
    mp.setattr(G, "_collector", lambda suite, cfg, *a, **kw: fake)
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
    # asking for more continues after the highest stored attempt, into a new shard (here of the other event
    # encoding: a task folder may mix them)
    fake2 = FakeCollector()
    stats = _fake_run(monkeypatch, fake2, tmp_path, tasks=two, demos_per_task=4, event_dtype="float16")
    want = [G.episode_seed(0, SUITE, two[0], 3), G.episode_seed(0, SUITE, two[0], 4),
            G.episode_seed(0, SUITE, two[1], 3), G.episode_seed(0, SUITE, two[1], 4)]
    assert list(fake2.batches[0][0]) == want
    assert stats["per_task"] == {two[0]: {"kept": 1, "tried": 2}, two[1]: {"kept": 1, "tried": 2}}
    sh = open_shard(shard_dir(tmp_path, SUITE, two[1], 2))
    assert list(sh.episodes[:, 2]) == [want[2]] and sh.meta["num_episodes"] == 1
    assert sh.event_encoding == "float16" and open_shard(shard_dir(tmp_path, SUITE, two[1], 0)).event_encoding == (
        "uint8_255")
    ds = DemoDataset(tmp_path)
    assert ds.num_episodes == 8 and ds.event_encodings == ("float16", "uint8_255")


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


def test_split_runs_each_task_in_its_whole_groups_scene(tmp_path, monkeypatch):
    """split=True: one collector per task group of the chosen tasks (the whole group's scene, whatever
    else is chosen), env task indices = positions in the group, the same episode seeds as the shared
    scene, the scene recorded per shard; resuming with another scene setting raises before running."""
    long = [t.name for t in T.get_suite("long")]
    assert T.task_groups("long") == ((0, 1, 7), (2, 3, 5, 8), (4, 6, 9))
    seen = []

    def collector(suite, cfg, *a, tasks=None, **kw):
        seen.append((suite, tasks, FakeCollector()))
        return seen[-1][2]

    monkeypatch.setattr(G, "_collector", collector)
    run = dict(env_cfg=CFG, batch_envs=4, progress=None)
    stats = G.generate_demos("long", tmp_path, tasks=[long[7], long[2], long[0]], demos_per_task=2, split=True, **run)
    assert [(s_, g) for s_, g, _ in seen] == [("long", (0, 1, 7)), ("long", (2, 3, 5, 8))]
    (seeds_a, ids_a), = seen[0][2].batches
    assert ids_a.tolist() == [0, 0, 2, 2]  # tasks 0 and 7 are the group's 1st and 3rd
    assert seeds_a.tolist() == [G.episode_seed(0, "long", long[i], a) for i in (0, 7) for a in (0, 1)]
    (seeds_b, ids_b), = seen[1][2].batches
    assert ids_b.tolist()[:2] == [0, 0] and seeds_b.tolist()[:2] == [G.episode_seed(0, "long", long[2], a) for a in (0, 1)]
    assert {k: v["kept"] for k, v in stats["per_task"].items()} == {long[7]: 2, long[2]: 2, long[0]: 2}
    assert open_shard(shard_dir(tmp_path, "long", long[7], 0)).meta["scene_tasks"] == [0, 1, 7]
    assert open_shard(shard_dir(tmp_path, "long", long[2], 0)).meta["scene_tasks"] == [2, 3, 5, 8]
    # the shared scene cannot resume these shards (nor the reverse): refused before any program is built
    seen.clear()
    with pytest.raises(ValueError, match=r"scene of suite tasks \[0, 1, 7\] but this run makes None"):
        G.generate_demos("long", tmp_path, tasks=[long[7]], demos_per_task=3, **run)
    assert seen == []
    # the same setting resumes, in the same scene although the call chooses one task of the group
    stats = G.generate_demos("long", tmp_path, tasks=[long[7]], demos_per_task=3, split=True, **run)
    assert [g for _, g, _ in seen] == [(0, 1, 7)] and stats["per_task"][long[7]]["kept"] == 1
    assert open_shard(shard_dir(tmp_path, "long", long[7], 1)).meta["scene_tasks"] == [0, 1, 7]
    # a one-group suite keeps its shared scene with split (and records None)
    seen.clear()
    G.generate_demos(SUITE, tmp_path, tasks=[TASK], demos_per_task=1, split=True, **run)
    assert [g for _, g, _ in seen] == [None]
    assert open_shard(shard_dir(tmp_path, SUITE, TASK, 0)).meta["scene_tasks"] is None
    with pytest.raises(ValueError, match="split must be a bool"):
        G.generate_demos(SUITE, tmp_path, tasks=[TASK], demos_per_task=1, split="yes", **run)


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
    with pytest.raises(ValueError, match=r"event_dtype must be one of \['uint8', 'float16'\], got 'int8'"):
        gen(event_dtype="int8")
    with pytest.raises(ValueError, match="event_dtype must be one of"):
        G.rollout_batch(SUITE, CFG, [1], [0], event_dtype="bfloat16")
    with pytest.raises(ValueError, match="seeds must lie"):
        G.rollout_batch(SUITE, CFG, [-1], [0])
    with pytest.raises(ValueError, match="task_ids must lie"):
        G.rollout_batch(SUITE, CFG, [1], [10])
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- CLI


def _cli():
    return load_script("make_demos")


def test_cli_set_overrides_the_env_config(tmp_path, capsys):
    """``--set`` reaches the EnvConfig the flags build (nested sections included); a bad field stops with the
    valid ones listed, before anything runs."""
    cli = _cli()
    _, _, cfg = cli.parse(["--suite", "object", "--image-size", "32", "--no-wrist", "--out", str(tmp_path),
                           "--set", "layout_shift=0.05", "--set", "dvs.threshold_on=0.3", "--set", "prei.window_us=2e4"])
    assert cfg == dataclasses.replace(EnvConfig(image_size=32, render_wrist=False, events=True), layout_shift=0.05,
                                      dvs=dataclasses.replace(EnvConfig().dvs, threshold_on=0.3),
                                      prei=dataclasses.replace(EnvConfig().prei, window_us=2e4))
    assert cli.parse(["--out", str(tmp_path)])[2] == EnvConfig(image_size=128, render_wrist=True, events=True)
    valid = sorted(f.name for f in dataclasses.fields(EnvConfig))
    for item, msg in [("layout_shfit=0.05", f"unknown field 'layout_shfit'; valid EnvConfig fields are {valid}"),
                      ("dvs.threshold=0.3", "unknown field 'threshold'; valid dvs fields are ["),
                      ("layout_shift=9", "layout_shift must be a number of metres"), ("events", "expected FIELD=VALUE")]:
        with pytest.raises(SystemExit):
            cli.main(["--suite", "object", "--out", str(tmp_path / "x"), "--set", item])
        assert msg in capsys.readouterr().err, item
    assert not (tmp_path / "x").exists()


def test_cli(tmp_path, monkeypatch, capsys):
    from eventvla_jax.data import ShardWriter

    cli = _cli()
    for bad in (["--suite", "kitchen"], ["--demos-per-task", "0"], ["--image-size", "8"], ["--batch", "0"],
                ["--suite", "object", "--tasks", "fly"], ["--suite", "all", "--tasks", "fly"], ["--seed", "-2"],
                ["--event-dtype", "int8"]):
        with pytest.raises(SystemExit):
            cli.main(bad + ["--out", str(tmp_path)])
    calls = []

    def fake(suite, out_dir, **kw):
        """Writes one real shard: 2 episodes of 5 + 7 steps at 32 px, no wrist, in the asked event dtype."""
        calls.append((suite, kw))
        rng = np.random.default_rng(0)
        w = ShardWriter(out_dir, suite, kw["tasks"][0], "x", image_size=32, event_dtype=kw["event_dtype"])
        for n in (5, 7):
            w.add_episode({"agentview": rng.integers(0, 256, (n, 32, 32, 3), dtype=np.uint8),
                           "prei": rng.random((n, 32, 32, 3)).astype(np.float32),
                           "proprio": np.zeros((n, 8), np.float32), "action": np.zeros((n, 7), np.float32)}, n)
        w.close()
        (Path(out_dir) / suite / "padding.bin").write_bytes(b"0" * 2_000_000)  # not a shard file: total only
        return {"demos": 4, "steps": 100, "rows": 110, "bytes": 2_000_000, "seconds": 2.0, "demos_per_s": 2.0,
                "bytes_per_step": 20_000.0, "skipped_tasks": [], "per_task": {}}

    monkeypatch.setattr(cli, "generate_demos", fake)
    task_long = T.get_suite("long")[0].name
    assert cli.main(["--suite", "all", "--tasks", f"{TASK},{task_long}", "--image-size", "32", "--no-wrist",
                     "--demos-per-task", "3", "--batch", "8", "--out", str(tmp_path / "d")]) == 0
    assert [c[0] for c in calls] == ["object", "long"]  # only the suites holding the named tasks
    kw = calls[0][1]
    assert kw["tasks"] == [TASK] and kw["demos_per_task"] == 3 and kw["batch_envs"] == 8 and kw["seed"] == 0
    assert kw["env_cfg"].image_size == 32 and not kw["env_cfg"].render_wrist and kw["env_cfg"].events
    assert kw["event_dtype"] == "uint8" and kw["split"] is True  # task-group scenes by default
    out = capsys.readouterr().out
    assert "demos/s" in out and "4.0 MB written (18,182 B per stored step)" in out
    # the size report: measured bytes per step of the shards, the layout's, and the full-suite estimate
    px = 32 * 32
    per8, per16 = 3 * px + 3 * px + 61, 3 * px + 6 * px + 61
    assert (cli.layout_bytes_per_step(32, False, 3, "uint8"), cli.layout_bytes_per_step(32, False, 3, "float16")) == (
        per8, per16)
    shard_b = sum(f.stat().st_size for p in find_shards(tmp_path / "d") for f in p.iterdir())
    assert f"{shard_b / 2 / 12:,.0f} B/step (layout: {per8:,} B/step with uint8 events" in out
    n_obj, n_long = len(T.get_suite("object")), len(T.get_suite("long"))
    mb8, mb16 = per8 * 6 * n_obj * 3 / 1e6, per16 * 6 * n_obj * 3 / 1e6
    assert (f"object: full suite estimate ({n_obj} tasks x 3 demos x 6 steps/demo measured): {mb8:.1f} MB with uint8 "
            f"events, {mb16:.1f} MB with float16") in out
    assert f"these suites in full: {per8 * 6 * (n_obj + n_long) * 3 / 1e6:.1f} MB with uint8" in out
    assert f"dataset size under {tmp_path / 'd'}: " in out and "24 steps" in out
    # --event-dtype float16 reaches the generator and the report says what is stored
    calls.clear()
    assert cli.main(["--suite", "object", "--tasks", TASK, "--image-size", "32", "--no-wrist", "--demos-per-task", "3",
                     "--event-dtype", "float16", "--out", str(tmp_path / "e")]) == 0
    assert calls[0][1]["event_dtype"] == "float16"
    calls.clear()
    assert cli.main(["--suite", "object", "--tasks", TASK, "--image-size", "32", "--no-wrist", "--demos-per-task", "3",
                     "--no-split", "--out", str(tmp_path / "f")]) == 0
    assert calls[0][1]["split"] is False
    assert f"(layout: {per16:,} B/step with float16 events" in capsys.readouterr().out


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

    def collector(suite, cfg, event_source=None, extra_event_sources=(), event_dtype="uint8"):
        seen.append((event_source, extra_event_sources, event_dtype))
        return fake

    monkeypatch.setattr(G, "_collector", collector)
    task = NAMES[0]
    stats = G.generate_demos(SUITE, tmp_path, demos_per_task=2, tasks=[task], env_cfg=CFG, batch_envs=4,
                             progress=None, event_source=sp, extra_event_sources={"time_surface": st},
                             event_provenance={"prei": "/runs/sim_a", "time_surface": Path("/runs/sim_a")})
    assert stats["demos"] == 2 and seen == [(sp, (("time_surface", st),), "uint8")]
    sh = open_shard(shard_dir(tmp_path, SUITE, task, 0))
    assert sh.meta["event_sources"] == {"prei": "learned_prei", "time_surface": "learned_ts"}
    prov = {"prei": {"source": "learned_prei", "checkpoint": "/runs/sim_a", "channels": 3, "history": 2},
            "time_surface": {"source": "learned_ts", "checkpoint": "/runs/sim_a", "channels": 2, "history": 2}}
    assert sh.meta["event_provenance"] == prov and sh.meta["event_encoding"] == "uint8_255"
    assert sh.meta["event_channels"] == {"prei": 3, "time_surface": 2} and "time_surface" in sh.meta["fields"]
    assert sh.arrays["time_surface"].shape == (sh.num_steps, 16, 16, 2)
    seeds, rec = fake.outputs[0]
    for start, length, seed in sh.episodes:
        j = int(np.nonzero(seeds == seed)[0][0])
        # every step from the reset to the last sample is stored (the samples flagged)
        np.testing.assert_allclose(sh.events("time_surface", slice(start, start + length)),
                                   rec["time_surface"][j][:length].astype(np.float64), atol=STEP + 1e-6, rtol=0)
    # the loader reads either field as the event history; the future PREI targets always come from 'prei'
    ds_ts = DemoDataset(tmp_path, history=3, chunk=2, event_field="time_surface", use_wrist=True)
    ds_p = DemoDataset(tmp_path, history=3, chunk=2)
    assert (ds_ts.event_source, ds_ts.event_channels, ds_p.event_source, ds_p.event_channels) == (
        "learned_ts", 2, "learned_prei", 3)
    assert ds_p.provenance == {k: [v] for k, v in prov.items()}
    idx = np.arange(len(ds_ts))
    bt, bp = ds_ts.get(idx), ds_p.get(idx)
    assert bt.events.shape == (len(idx), 3, 16, 16, 2) and bp.events.shape == (len(idx), 3, 16, 16, 3)
    np.testing.assert_array_equal(bt.future_prei, bp.future_prei)
    np.testing.assert_array_equal(bt.rgb, bp.rgb)
    k = 0
    anchor = np.asarray(sh.arrays["anchor"])
    for start, length, _ in sh.episodes:
        for t in np.nonzero(anchor[start:start + length])[0]:
            np.testing.assert_array_equal(bt.events[k], _ref_events(sh.events("time_surface"), start, length, t, 3))
            np.testing.assert_array_equal(bp.events[k], _ref_events(sh.events("prei"), start, length, t, 3))
            k += 1
    assert k == len(idx)
    # a later run with other event sources must not add to these shards
    with pytest.raises(ValueError, match="event sources"):
        G.generate_demos(SUITE, tmp_path, demos_per_task=3, tasks=[task], env_cfg=CFG, batch_envs=4, progress=None)
    with pytest.raises(ValueError, match="event sources"):
        G.generate_demos(SUITE, tmp_path, demos_per_task=3, tasks=[task], env_cfg=CFG, batch_envs=4, progress=None,
                         event_source=sp)
    # the same kinds from another simulator checkpoint (or one not named) are another provenance
    for other in ({"prei": "/runs/sim_b", "time_surface": "/runs/sim_a"}, None):
        with pytest.raises(ValueError, match="another event provenance.*sim_b|another event provenance.*None"):
            G.generate_demos(SUITE, tmp_path, demos_per_task=3, tasks=[task], env_cfg=CFG, batch_envs=4,
                             progress=None, event_source=sp, extra_event_sources={"time_surface": st},
                             event_provenance=other)
    assert len(seen) == 1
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
    np.testing.assert_allclose(b.events[0, 1], ep["prei"][0].astype(np.float64), atol=STEP + 1e-6, rtol=0)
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
    with pytest.raises(ValueError, match=r"names fields \['prei'\] that no learned event source"):
        gen(event_provenance={"prei": "/runs/sim_a"})
    with pytest.raises(ValueError, match=r"names fields \['time_surface'\]"):
        gen(event_source=sp, event_provenance={"time_surface": "/runs/sim_a"})
    with pytest.raises(ValueError, match="checkpoint paths"):
        gen(event_source=sp, event_provenance={"prei": 3})
    with pytest.raises(ValueError, match="must be None or a dict"):
        gen(event_source=sp, event_provenance=["/runs/sim_a"])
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
    p, ts = sh.events("prei"), sh.events("time_surface")
    assert p.shape[-1] == 3 and ts.shape[-1] == 2 and 0 <= p.min() and p.max() <= 1 and p.std() > 1e-3
    assert not np.allclose(p, dvs.events("prei"))
    ds = DemoDataset(root, history=2, chunk=4, event_field="time_surface")
    assert ds.get(np.arange(4)).events.shape == (4, 2, 16, 16, 2)


def test_out_of_range_event_maps_are_counted_not_clipped():
    """Values beyond [0, 1] (1e-6 tolerance) and NaNs are counted per episode (float64 NumPy reference)."""
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.2, 1.2, (3, 4, 4, 3)).astype(np.float32)
    x[0] = np.clip(x[0], 0.0, 1.0)
    x[0, 0, 0, 0] = 1.0 + 5e-7  # inside the tolerance
    x[2, 1, 1, 1] = np.nan
    x64 = x.astype(np.float64)
    ref = np.sum(~((x64 >= -1e-6) & (x64 <= 1.0 + 1e-6)), axis=(1, 2, 3))
    got = np.asarray(G._out_of_range(jax.numpy.asarray(x)))
    assert got.dtype == np.int32 and got.tolist() == ref.tolist() and got[0] == 0 and got[1] > 0


@pytest.mark.slow
def test_split_demo_is_the_shared_scenes_demo_to_rounding(tmp_path):
    """A long task's demo made in its task group's scene (split=True) keeps the same steps as the
    one made in the shared scene from the same seed: first row identical, images within one
    uint8 level, proprio within 2 mm / 2 mrad (CPU: 16 px, 1 demo, ~2.5 min)."""
    task = T.get_suite("long")[0].name
    cfg = EnvConfig(image_size=16, render_wrist=False, events=True)
    shards = {}
    for split in (True, False):
        root = tmp_path / str(split)
        G.generate_demos("long", root, tasks=[task], demos_per_task=1, env_cfg=cfg, batch_envs=1, progress=None,
                         split=split)
        shards[split] = open_shard(shard_dir(root, "long", task, 0))
    a, b = shards[True], shards[False]
    assert a.meta["scene_tasks"] == [0, 1, 7] and b.meta["scene_tasks"] is None
    assert a.meta["seeds"] == b.meta["seeds"] and abs(a.num_steps - b.num_steps) <= 2
    n = min(a.num_steps, b.num_steps)
    for k in ("agentview", "proprio", "action"):
        np.testing.assert_array_equal(a.arrays[k][0], b.arrays[k][0])
    img = np.abs(a.arrays["agentview"][:n].astype(int) - b.arrays["agentview"][:n].astype(int))
    assert img.max() <= 1
    assert np.abs(a.arrays["proprio"][:n] - b.arrays["proprio"][:n]).max() < 2e-3


def test_progress_bar_announces_the_compile_and_times_the_rest_without_it(monkeypatch):
    clock = iter([0.0, 1.0, 61.0, 71.0, 81.0])
    monkeypatch.setattr(G.time, "time", lambda: next(clock))
    buf = io.StringIO()
    bar = G._Progress(buf, 0)
    bar.total = 40
    bar.update(0, 0)  # t = 1 s: the first batch is compiling
    bar.update(10, 1)  # t = 61 s: compile and first batch took a minute
    bar.update(20, 2)  # t = 71 s: 10 demos in 10 s
    bar.update(30, 3)  # t = 81 s
    lines = [ln.strip() for ln in buf.getvalue().split("\r") if ln.strip()]
    assert lines[0].endswith("0/40 demos  0 batches  compiling the collector with the first batch ...")
    assert lines[1].endswith("10/40 demos  1 batches  first batch 0:01:01 (compile included)")
    assert lines[2].endswith("20/40 demos  2 batches  1.00 demos/s  elapsed 0:01:11  ETA 0:00:20")
    assert lines[3].endswith("30/40 demos  3 batches  1.00 demos/s  elapsed 0:01:21  ETA 0:00:10")


@pytest.mark.slow  # ~2 min on 2 CPU cores: the rollout of the object scene compiles
def test_a_rollout_replaying_a_demo_feeds_the_policy_its_training_inputs(generated, monkeypatch):
    """Train/eval consistency: a policy that replays a stored demo's actions through the closed-loop rollout
    (replan 1, the suite's wait steps, level Clean, the demo's reset) receives at every anchor step the
    agentview and wrist RGB, proprio and PREI history of the training batch of that anchor (DemoDataset.get):
    same ordering of the history (oldest first, zeros before the reset), same cameras, same steps."""
    import jax.numpy as jnp
    from flax import nnx

    from eventvla_jax.eval import rollout as R
    from eventvla_jax.model import PolicyOutput, WordTokenizer, get_config

    root = generated[0]
    k = 4
    pcfg = get_config("tiny", image_size=16, history_len=CFG.history, chunk_len=k, use_wrist=True)
    ds = DemoDataset(root, history=pcfg.history_len, chunk=k, use_wrist=True)
    sh = ds.shards[0]
    start, length, seed = (int(x) for x in sh.episodes[0])
    actions = np.asarray(sh.arrays["action"][start:start + length], np.float32)
    seen, cursor = [], {"t": T.WAIT_STEPS}

    def host(rgb, wrist, proprio, events):
        seen.append((cursor["t"], np.array(rgb[0]), np.array(wrist[0]), np.array(proprio[0]), np.array(events[0])))
        t = cursor["t"]
        cursor["t"] += 1
        rows = np.minimum(np.arange(t, t + k), length - 1)
        return np.broadcast_to(actions[rows], (rgb.shape[0], k, 7)).astype(np.float32)

    class Replay(nnx.Module):
        def __init__(self, cfg):
            self.cfg = cfg
            self.w = nnx.Param(jnp.zeros((), jnp.float32))

        def __call__(self, batch, use_events=True):
            out = jax.ShapeDtypeStruct((batch.rgb.shape[0], k, 7), jnp.float32)
            a = jax.pure_callback(host, out, batch.rgb, batch.wrist, batch.proprio, batch.events)
            return PolicyOutput(actions=a + self.w[...])

    env = G._collector(SUITE, CFG).env  # the demos' own env
    reset = env.reset
    monkeypatch.setattr(env, "reset", lambda key, task: reset(jax.random.PRNGKey(seed), task))
    policy = Replay(pcfg)
    tok = WordTokenizer.from_instructions([t.instruction for t in T.get_suite(SUITE)])
    ro = R.make_rollout(env, policy, R.RolloutConfig(replan=1, wait_steps=T.WAIT_STEPS, max_steps=length + 2),
                        tokenizer=tok)
    res = ro(nnx.state(policy), jax.random.split(jax.random.PRNGKey(1), 1)[None], np.asarray([NAMES.index(TASK)]),
             ["clean"])
    assert bool(np.asarray(res.success)[0, 0])  # the replayed demo solves its task in the rollout too
    anchors = {int(r): i for i, r in enumerate(ds._row) if ds._sid[i] == 0 and start <= r < start + length}
    checked = 0
    for t, rgb, wrist, proprio, events in seen:
        i = anchors.get(start + t)
        if i is None:  # a no-op step: context only, not a training sample
            continue
        b = ds.get([i])
        np.testing.assert_allclose(rgb, b.rgb[0], atol=1 / 510 + 1e-6, rtol=0)  # uint8 storage
        np.testing.assert_allclose(wrist, b.wrist[0], atol=1 / 510 + 1e-6, rtol=0)
        np.testing.assert_allclose(proprio, b.proprio[0], atol=1e-5, rtol=0)
        np.testing.assert_allclose(events, b.events[0], atol=1 / 510 + 1e-6, rtol=0)
        checked += 1
    assert checked == int(np.asarray(sh.arrays["anchor"][start:start + length]).sum()) > 50
