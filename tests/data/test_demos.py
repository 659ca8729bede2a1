"""Demo shards: atomic writing, memory-mapped reading, windows against a loop reference."""
import json

import numpy as np
import pytest

from eventvla_jax.data import DemoDataset, DemoFormatError, ShardWriter, find_shards, open_shard
from eventvla_jax.model import get_config

S = 8


def episode(rng, n):
    return {
        "agentview": rng.integers(0, 256, (n, S, S, 3), dtype=np.uint8),
        "prei": rng.random((n, S, S, 3)).astype(np.float16),
        "proprio": rng.standard_normal((n, 8)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, 7)).astype(np.float32),
    }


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
    """Loop reference of one anchor's window."""
    n = len(ep["action"])
    hist = np.stack([ep["prei"][k].astype(np.float32) if k >= 0 else np.zeros((S, S, 3), np.float32)
                     for k in range(t - history + 1, t + 1)])
    acts = np.stack([ep["action"][min(t + k, n - 1)] for k in range(chunk)])
    fut = np.stack([ep["prei"][min(t + 1 + k, n - 1)].astype(np.float32) for k in range(chunk)])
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
                np.testing.assert_array_equal(b.events[k], hist)
                np.testing.assert_array_equal(b.actions[k], acts)
                np.testing.assert_array_equal(b.future_prei[k], fut)
                np.testing.assert_array_equal(b.proprio[k], eps[(task, j)]["proprio"][t])
                k += 1
    words = ds.tokenizer.decode(b.tokens[0][b.token_mask[0]])
    assert "drawer" in words
    # the batch is valid policy input for a config of the same sizes
    cfg = get_config("tiny", image_size=S, patch_size=4, history_len=4, chunk_len=3, max_text_len=8)
    b.validate(cfg, training=True)


def test_sampling_is_a_function_of_seed_and_step(dataset_root):
    ds = DemoDataset(dataset_root[0])
    a, b, c = ds.sample_indices(0, 5, 6), ds.sample_indices(0, 5, 6), ds.sample_indices(0, 6, 6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(ds.batch_fn(0, 6)(5).actions, ds.get(a).actions)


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
