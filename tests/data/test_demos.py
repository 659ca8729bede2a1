"""Demo shards: atomic writing, memory-mapped reading, windows against a loop reference; the uint8
event encoding against a float64 reference, float16 / legacy shards, mixed encodings, provenance."""
import json
import shutil

import numpy as np
import pytest

from eventvla_jax.data import DemoDataset, DemoFormatError, ShardWriter, find_shards, open_shard
from eventvla_jax.data.demos import decode_events, encode_events
from eventvla_jax.model import get_config

S = 8
STEP = 1.0 / 510  # the documented worst-case error of the uint8_255 encoding (half a step of 1/255)


def episode(rng, n, channels=3):
    """Random episode; the event maps hold exact zeros (most pixels, as real maps) and exact ones."""
    prei = rng.random((n, S, S, channels)).astype(np.float32)
    prei[rng.random(prei.shape) < 0.5] = 0.0
    prei[rng.random(prei.shape) < 0.05] = 1.0
    return {
        "agentview": rng.integers(0, 256, (n, S, S, 3), dtype=np.uint8),
        "prei": prei,
        "proprio": rng.standard_normal((n, 8)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, 7)).astype(np.float32),
    }


def ref_quantise(x):
    """Float64 reference of the uint8_255 round trip: nearest multiple of 1/255 of clip(x, 0, 1)."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.floor(x * 255.0 + 0.5) / 255.0


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    rng = np.random.default_rng(0)
    eps = {}
    for task, instr, lengths in [("pick_bowl", "pick up the black bowl", (5, 3)), ("open_drawer", "open the top drawer", (4,))]:
        w = ShardWriter(root, "goal", task, instr, image_size=S)
        for j, n in enumerate(lengths):
            ep = episode(rng, n)
            w.add_episode(ep, seed=10 + j)
            eps[(task, j)] = ep
        w.close()
    return root, eps


def reference_window(ep, t, history, chunk):
    """Loop reference of one anchor's window (event maps through the float64 quantisation reference)."""
    n = len(ep["action"])
    prei = ref_quantise(ep["prei"])
    hist = np.stack([prei[k] if k >= 0 else np.zeros((S, S, 3)) for k in range(t - history + 1, t + 1)])
    acts = np.stack([ep["action"][min(t + k, n - 1)] for k in range(chunk)])
    fut = np.stack([prei[min(t + 1 + k, n - 1)] for k in range(chunk)])
    return ep["agentview"][t] / 255.0, hist, acts, fut


def test_roundtrip_and_windows(dataset_root):
    root, eps = dataset_root
    ds = DemoDataset(root, history=4, chunk=3, max_text_len=8)
    assert len(ds) == 12 and ds.num_episodes == 3
    b = ds.get(np.arange(len(ds)))
    k = 0
    for sh in ds.shards:  # shards are sorted: open_drawer, pick_bowl
        task = sh.meta["task"]
        for j, (start, length, seed) in enumerate(sh.episodes):
            assert seed == 10 + j
            for t in range(length):
                rgb, hist, acts, fut = reference_window(eps[(task, j)], t, 4, 3)
                np.testing.assert_allclose(b.rgb[k], rgb, rtol=1e-6)
                # float32 x * 255 may round to the other side of a half step than float64: one step at most
                np.testing.assert_allclose(b.events[k], hist, atol=1.0 / 255 + 1e-6, rtol=0)
                assert np.mean(np.abs(b.events[k] - hist) < 1e-6) > 0.999
                np.testing.assert_array_equal(b.actions[k], acts)
                np.testing.assert_allclose(b.future_prei[k], fut, atol=1.0 / 255 + 1e-6, rtol=0)
                np.testing.assert_array_equal(b.proprio[k], eps[(task, j)]["proprio"][t])
                k += 1
    words = ds.tokenizer.decode(b.tokens[0][b.token_mask[0]])
    assert "drawer" in words
    assert b.events.dtype == np.float32 and ds.event_encodings == ("uint8_255",)
    assert ds.provenance == {"prei": [{"source": "dvs_prei"}]}
    # the batch is valid policy input for a config of the same sizes
    cfg = get_config("tiny", image_size=S, patch_size=4, history_len=4, chunk_len=3, max_text_len=8)
    b.validate(cfg, training=True)


def test_sampling_is_a_function_of_seed_and_step(dataset_root):
    ds = DemoDataset(dataset_root[0])
    a, b, c = ds.sample_indices(0, 5, 6), ds.sample_indices(0, 5, 6), ds.sample_indices(0, 6, 6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(ds.batch_fn(0, 6)(5).actions, ds.get(a).actions)


def test_split_episodes_holds_out_the_last_episodes_of_each_task(dataset_root):
    """pick_bowl has episodes of 5 and 3 steps, open_drawer one of 4: one held out per task is impossible
    (open_drawer would keep none); with a second shard of open_drawer it is the last episode of each task."""
    root, _ = dataset_root
    ds = DemoDataset(root)
    tr, va = ds.split_episodes(0)
    np.testing.assert_array_equal(tr, np.arange(len(ds)))
    assert va.size == 0
    with pytest.raises(ValueError, match="open_drawer.*no training"):
        ds.split_episodes(1)
    with pytest.raises(ValueError, match="per_task"):
        ds.split_episodes(-1)
    with pytest.raises(ValueError, match="per_task"):
        ds.split_episodes(True)


def test_split_episodes_and_pooled_sampling(tmp_path):
    rng = np.random.default_rng(3)
    lengths = {"a": (3, 4, 5), "b": (2, 6)}
    for task, ls in lengths.items():
        for part in range(2):  # two shards per task: the held-out episodes are the last shard's last ones
            w = ShardWriter(tmp_path, "object", task, f"do {task}", image_size=S, index=part)
            for j, n in enumerate(ls):
                w.add_episode(episode(rng, n), seed=100 * part + j)
            w.close()
    ds = DemoDataset(tmp_path)
    tr, va = ds.split_episodes(2)
    # reference: walk the shards in order; per task the last two episodes are validation
    eps = [(sh.meta["task"], start, length) for sh in ds.shards for start, length, _ in sh.episodes]
    flags, per_task_seen = [], {}
    total = {t: 2 * len(ls) for t, ls in lengths.items()}
    for task, _start, length in eps:
        per_task_seen[task] = per_task_seen.get(task, 0) + 1
        flags += [per_task_seen[task] > total[task] - 2] * length
    flags = np.asarray(flags)
    np.testing.assert_array_equal(va, np.nonzero(flags)[0])
    np.testing.assert_array_equal(tr, np.nonzero(~flags)[0])
    assert va.size == 4 + 5 + 2 + 6
    # pooled sampling draws from the pool only and is a pure function of (seed, step)
    draws = np.concatenate([ds.sample_indices(0, s, 32, tr) for s in range(20)])
    assert set(draws) <= set(tr) and len(set(draws)) > len(tr) // 2
    np.testing.assert_array_equal(ds.sample_indices(0, 3, 8, tr), ds.sample_indices(0, 3, 8, tr))
    np.testing.assert_array_equal(ds.batch_fn(0, 8, tr)(3).actions, ds.get(ds.sample_indices(0, 3, 8, tr)).actions)
    with pytest.raises(ValueError, match="pool"):
        ds.sample_indices(0, 0, 4, np.zeros(0, np.int64))


def test_batches_without_events_hold_the_same_rest(dataset_root):
    ds = DemoDataset(dataset_root[0], history=3, chunk=2)
    idx = np.array([0, 5, 3, 11])
    full, lean = ds.get(idx), ds.get(idx, with_events=False)
    assert lean.events is None and lean.future_prei is None and full.events is not None
    for f in ("rgb", "proprio", "actions", "tokens", "token_mask"):
        np.testing.assert_array_equal(getattr(lean, f), getattr(full, f))
    assert ds.batch_fn(0, 4, with_events=False)(2).events is None


def test_writer_validates_and_never_overwrites(tmp_path):
    rng = np.random.default_rng(1)
    w = ShardWriter(tmp_path, "object", "t", "x", image_size=S)
    bad = episode(rng, 3)
    bad["action"] = bad["action"] * 3
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        w.add_episode(bad, 0)
    bad = episode(rng, 3)
    bad["agentview"] = bad["agentview"][:, :4]
    with pytest.raises(ValueError, match="shape"):
        w.add_episode(bad, 0)
    bad = episode(rng, 3)
    del bad["prei"]
    with pytest.raises(ValueError, match="missing fields"):
        w.add_episode(bad, 0)
    with pytest.raises(ValueError, match="no episodes"):
        w.close()
    w.add_episode(episode(rng, 3), 0)
    w.close()
    w2 = ShardWriter(tmp_path, "object", "t", "x", image_size=S)
    w2.add_episode(episode(rng, 2), 1)
    with pytest.raises(FileExistsError):
        w2.close()
    assert open_shard(w.path).num_steps == 3


def test_corrupt_shards_raise_naming_the_file(tmp_path):
    rng = np.random.default_rng(2)
    w = ShardWriter(tmp_path, "spatial", "t", "x", image_size=S)
    w.add_episode(episode(rng, 3), 0)
    p = w.close()
    (p / "proprio.npy").write_bytes(b"garbage")
    with pytest.raises(DemoFormatError, match="proprio.npy"):
        open_shard(p)
    np.save(p / "proprio.npy", np.zeros((2, 8), np.float32))
    with pytest.raises(DemoFormatError, match=r"field 'proprio'"):
        open_shard(p)
    np.save(p / "proprio.npy", np.zeros((3, 8), np.float32))
    (p / "action.npy").unlink()
    with pytest.raises(DemoFormatError, match="missing field 'action'"):
        open_shard(p)
    meta = json.loads((p / "meta.json").read_text())
    meta["schema"] = "other"
    (p / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DemoFormatError, match="schema"):
        open_shard(p)
    # an unfinished (temporary) shard is not listed
    (tmp_path / "spatial" / "t" / "shard_00001.tmp-1").mkdir()
    (tmp_path / "spatial" / "t" / "shard_00001.tmp-1" / "meta.json").write_text("{}")
    assert find_shards(tmp_path) == [p]
    with pytest.raises(ValueError, match="no demo shards"):
        DemoDataset(tmp_path, suites=["long"])
    with pytest.raises(FileNotFoundError):
        DemoDataset(tmp_path / "nope")


def test_actions_and_proprio_are_range_checked_naming_shard_and_row(tmp_path):
    rng = np.random.default_rng(4)
    w = ShardWriter(tmp_path, "goal", "t", "x", image_size=S)
    w.add_episode(episode(rng, 3), 0)
    bad = episode(rng, 4)
    bad["action"][2, 5] = np.nan
    with pytest.raises(ValueError, match=r"shard_00000 episode 1: field 'action' row 2 .*finite"):
        w.add_episode(bad, 1)
    bad = episode(rng, 4)
    bad["proprio"][1, 0] = np.inf
    with pytest.raises(ValueError, match=r"episode 1: field 'proprio' row 1 .*finite"):
        w.add_episode(bad, 1)
    w.add_episode(episode(rng, 4), 1)
    p = w.close()
    good = np.load(p / "action.npy")
    act = good.copy()
    act[4, 0] = 1e6  # episode 1, step 1
    np.save(p / "action.npy", act)
    for fn in (open_shard, DemoDataset):
        with pytest.raises(DemoFormatError, match=r"action.npy: row 4 \(episode 1, step 1\) .*\[-1, 1\]"):
            fn(p if fn is open_shard else tmp_path)
    np.save(p / "action.npy", good)
    prop = np.load(p / "proprio.npy")
    prop[2, 3] = np.nan
    np.save(p / "proprio.npy", prop)
    with pytest.raises(DemoFormatError, match=r"proprio.npy: row 2 \(episode 0, step 2\) .*finite"):
        DemoDataset(tmp_path)


# ----------------------------------------------------------------------------- event encodings


def test_uint8_encoding_against_float64_reference():
    rng = np.random.default_rng(3)
    k = np.arange(256) / 255.0
    x = np.concatenate([rng.random(20000), k, k + 0.5 / 255 - 1e-6, k + 0.5 / 255 + 1e-6, [0.0, 1.0]])
    x = np.clip(x, 0, 1).astype(np.float32)
    for src in (x, x.astype(np.float64), x.astype(np.float16)):
        q = encode_events(src, "uint8_255")
        assert q.dtype == np.uint8
        dec = decode_events(q, "uint8_255")
        x64 = np.asarray(src, np.float64)
        assert dec.dtype == np.float32
        assert np.abs(dec - x64).max() <= STEP + 1e-6
        assert np.all(dec[x64 == 0] == 0) and np.all(dec[x64 == 1] == 1)
        ref = ref_quantise(x64)
        # equal to the reference except where x * 255 lies within float32 rounding of a half step
        near_half = np.abs(x64 * 255 - np.floor(x64 * 255) - 0.5) < 1e-4
        assert np.all(np.abs(dec - ref)[~near_half] < 1e-7) and np.abs(dec - ref).max() <= 1 / 255 + 1e-7
    np.testing.assert_array_equal(encode_events(q, "uint8_255"), q)  # already-encoded input is kept
    np.testing.assert_allclose(encode_events(q, "float16").astype(np.float64), q / 255.0, atol=2 ** -11)
    x16 = x.astype(np.float16)
    np.testing.assert_array_equal(decode_events(x16, "float16"), x16.astype(np.float32))
    with pytest.raises(ValueError, match="floats in \\[0, 1\\] or uint8"):
        encode_events(np.zeros(3, np.int16), "uint8_255")
    with pytest.raises(ValueError, match="unknown event encoding 'uint4'"):
        encode_events(x, "uint4")
    with pytest.raises(ValueError, match="must be uint8, got float16"):
        decode_events(x.astype(np.float16), "uint8_255")


def _write(root, task, eps, **kw):
    w = ShardWriter(root, "goal", task, "pick up the black bowl", image_size=S, **kw)
    for j, ep in enumerate(eps):
        w.add_episode(ep, seed=j)
    return w.close()


def _data_bytes(path):
    return sum(f.stat().st_size for f in path.iterdir() if f.suffix == ".npy")


def test_float16_option_writes_the_old_format_and_sizes(tmp_path):
    rng = np.random.default_rng(4)
    eps = [episode(rng, 6), episode(rng, 3)]
    p16 = _write(tmp_path / "f16", "t", eps, event_dtype="float16")
    p8 = _write(tmp_path / "u8", "t", eps)
    m16, m8 = (json.loads((p / "meta.json").read_text()) for p in (p16, p8))
    assert (m16["schema"], m16["event_encoding"]) == ("eventvla-demos/1", "float16")
    assert (m8["schema"], m8["event_encoding"]) == ("eventvla-demos/2", "uint8_255")
    assert open_shard(p16).arrays["prei"].dtype == np.float16 and open_shard(p8).arrays["prei"].dtype == np.uint8
    b16 = DemoDataset(tmp_path / "f16", history=2, chunk=2).get(np.arange(9))
    # float16 shards load exactly as before: the maps as float16, widened to float32
    want = np.concatenate([e["prei"] for e in eps]).astype(np.float16).astype(np.float32)
    np.testing.assert_array_equal(b16.events[:, -1], want)
    # a shard from before the encoding / provenance keys existed loads identically
    legacy = tmp_path / "legacy"
    shutil.copytree(tmp_path / "f16", legacy)
    mp = legacy / "goal" / "t" / "shard_00000" / "meta.json"
    old = {k: v for k, v in m16.items() if k not in ("event_encoding", "event_provenance")}
    mp.write_text(json.dumps(old))
    ds_old = DemoDataset(legacy, history=2, chunk=2)
    np.testing.assert_array_equal(ds_old.get(np.arange(9)).events, b16.events)
    assert ds_old.event_encodings == ("float16",) and ds_old.provenance == {"prei": [{"source": "dvs_prei"}]}
    # bytes: the event field halves; per step 3 S^2 (rgb) + 60 (proprio, action) + 3 S^2 x {1, 2}
    per_step = {"u8": 3 * S * S + 60 + 3 * S * S, "f16": 3 * S * S + 60 + 6 * S * S}
    n_files, header = 5, 128  # agentview, prei, proprio, action, episodes (.npy header <= 128 B each here)
    for name, p in (("u8", p8), ("f16", p16)):
        extra = _data_bytes(p) - 9 * per_step[name] - 9 * 3 * 8
        assert 0 < extra <= n_files * header, (name, extra)
    assert _data_bytes(p16) - _data_bytes(p8) == 9 * 3 * S * S


def test_mixed_encodings_in_one_dataset(tmp_path):
    rng = np.random.default_rng(5)
    a, b = episode(rng, 4), episode(rng, 5)
    _write(tmp_path, "a_uint8", [a])
    _write(tmp_path, "b_float16", [b], event_dtype="float16")
    ds = DemoDataset(tmp_path, history=3, chunk=2)
    assert ds.event_encodings == ("float16", "uint8_255")
    ev = ds.get(np.arange(9)).events[:, -1]  # shards sorted: a_uint8 (rows 0..3), b_float16 (4..8)
    np.testing.assert_allclose(ev[:4], a["prei"], atol=STEP + 1e-6, rtol=0)
    np.testing.assert_array_equal(ev[4:], b["prei"].astype(np.float16).astype(np.float32))


def test_bad_or_unknown_encoding_attribute_raises(tmp_path):
    rng = np.random.default_rng(6)
    p = _write(tmp_path, "t", [episode(rng, 3)])
    meta = json.loads((p / "meta.json").read_text())
    for enc, msg in [("uint4", "unknown event_encoding 'uint4'"), (8, "unknown event_encoding 8"),
                     (None, "unknown event_encoding None")]:
        (p / "meta.json").write_text(json.dumps(dict(meta, event_encoding=enc)))
        with pytest.raises(DemoFormatError, match=msg + r".*valid encodings are \['uint8_255', 'float16'\]"):
            open_shard(p)
        with pytest.raises(ValueError, match="event_encoding"):
            DemoDataset(tmp_path)
    # the attribute contradicts the stored dtype / the schema
    (p / "meta.json").write_text(json.dumps(dict(meta, event_encoding="float16")))
    with pytest.raises(DemoFormatError, match=r"prei.npy: field 'prei' has uint8.*expected float16"):
        open_shard(p)
    (p / "meta.json").write_text(json.dumps(dict(meta, schema="eventvla-demos/1")))
    with pytest.raises(DemoFormatError, match="schema 'eventvla-demos/1' stores float16"):
        open_shard(p)
    with pytest.raises(ValueError, match=r"event_dtype must be one of \['uint8', 'float16'\], got 'int8'"):
        ShardWriter(tmp_path, "goal", "u", "x", image_size=S, event_dtype="int8")
    w = ShardWriter(tmp_path, "goal", "u", "x", image_size=S)
    with pytest.raises(ValueError, match="float maps in \\[0, 1\\] or uint8"):
        w.add_episode(dict(episode(rng, 2), prei=np.zeros((2, S, S, 3), np.int32)), 0)
    with pytest.raises(ValueError, match=r"prei must lie in \[0, 1\]"):
        w.add_episode(dict(episode(rng, 2), prei=np.full((2, S, S, 3), 1.5, np.float32)), 0)
    q = rng.integers(0, 256, (2, S, S, 3), dtype=np.uint8)  # already encoded maps are stored as they are
    w.add_episode(dict(episode(rng, 2), prei=q), 0)
    np.testing.assert_array_equal(open_shard(w.close()).arrays["prei"], q)


def test_provenance_is_recorded_and_exposed(tmp_path):
    rng = np.random.default_rng(7)
    sources = {"prei": "learned_prei", "time_surface": "learned_ts"}
    prov = {"prei": {"source": "learned_prei", "checkpoint": "/runs/sim_a", "channels": 3, "history": 2},
            "time_surface": {"source": "learned_ts", "checkpoint": "/runs/sim_a", "channels": 2, "history": 2,
                             "extra": (1, 2)}}
    ep = dict(episode(rng, 4), time_surface=rng.random((4, S, S, 2)).astype(np.float32))
    p = _write(tmp_path, "t", [ep], event_sources=sources, event_provenance=prov)
    want = json.loads(json.dumps(prov))  # JSON-normalised (tuples -> lists)
    assert json.loads((p / "meta.json").read_text())["event_provenance"] == want
    assert open_shard(p).provenance == want
    _write(tmp_path, "u", [ep], event_sources=sources,
           event_provenance=dict(prov, prei=dict(prov["prei"], checkpoint="/runs/sim_b")))
    ds = DemoDataset(tmp_path, history=2, chunk=2)
    assert ds.provenance["time_surface"] == [want["time_surface"]]
    assert [d["checkpoint"] for d in ds.provenance["prei"]] == ["/runs/sim_a", "/runs/sim_b"]
    for bad, msg in [({"prei": prov["prei"]}, "with the event fields"),
                     (dict(prov, prei=dict(prov["prei"], source="dvs_prei")), "source='learned_prei'"),
                     (dict(prov, prei=dict(prov["prei"], checkpoint=object())), "JSON-serialisable"),
                     (dict(prov, prei="/runs/sim_a"), "must be a dict")]:
        with pytest.raises(ValueError, match=msg):
            ShardWriter(tmp_path, "goal", "v", "x", image_size=S, event_sources=sources, event_provenance=bad)
    meta = json.loads((p / "meta.json").read_text())
    (p / "meta.json").write_text(json.dumps(dict(meta, event_provenance={"prei": want["prei"]})))
    with pytest.raises(DemoFormatError, match="event_provenance"):
        open_shard(p)
