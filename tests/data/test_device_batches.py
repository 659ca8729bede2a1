"""DeviceBatches: batches gathered on the device equal the host loader's bit for bit (and a float64 loop
reference within the uint8 encoding's step), with and without events, wrist view, float16 shards, pools; bad
input is refused before anything is gathered."""
import numpy as np
import pytest

from eventvla_jax.data import DemoDataset, ShardWriter
from eventvla_jax.data.device_batches import DeviceBatches
from tests.data.test_demos import S, STEP, episode, reference_window


def _root(tmp_path, name, *, wrist=False, event_dtype="uint8_255", lengths=((5, 3), (4,), (2, 6))):
    root = tmp_path / name
    rng = np.random.default_rng(len(name))
    eps = {}
    for k, (task, lens) in enumerate(zip(("pick_bowl", "open_drawer", "push_plate"), lengths)):
        w = ShardWriter(root, "goal", task, f"instruction {k} of {task.replace('_', ' ')}", image_size=S,
                        **({} if event_dtype == "uint8_255" else {"event_dtype": event_dtype}))
        for j, n in enumerate(lens):
            ep = episode(rng, n)
            if wrist:
                ep["wrist"] = rng.integers(0, 256, (n, S, S, 3), dtype=np.uint8)
            w.add_episode(ep, seed=j)
            eps[(task, j)] = ep
        w.close()
    return root, eps


def _assert_same(dev, host):
    for f in ("rgb", "proprio", "tokens", "token_mask", "events", "wrist", "actions", "future_prei"):
        a, b = getattr(dev, f), getattr(host, f)
        assert (a is None) == (b is None), f
        if a is not None:
            a = np.asarray(a)
            assert a.dtype == b.dtype and a.shape == b.shape, (f, a.dtype, b.dtype, a.shape, b.shape)
            np.testing.assert_array_equal(a, b, err_msg=f)


@pytest.mark.parametrize("wrist,enc", [(False, "uint8_255"), (True, "uint8_255"), (True, "float16")])
def test_device_batches_equal_the_host_loader(tmp_path, wrist, enc):
    root, _ = _root(tmp_path, f"d{int(wrist)}{enc}", wrist=wrist, event_dtype=enc)
    ds = DemoDataset(root, history=3, chunk=4, use_wrist=wrist)
    dev = DeviceBatches(ds)
    idx = np.random.default_rng(1).integers(0, len(ds), 40)  # repeats, every shard, episode edges
    idx[:3] = [0, len(ds) - 1, 5]
    _assert_same(dev.get(idx), ds.get(idx))
    _assert_same(dev.get(idx, with_events=False), ds.get(idx, with_events=False))
    rgb_only = DeviceBatches(ds, with_events=False)
    _assert_same(rgb_only.get(idx, with_events=False), ds.get(idx, with_events=False))
    assert rgb_only.nbytes < dev.nbytes


def test_device_batches_against_the_float64_window_reference(tmp_path):
    root, eps = _root(tmp_path, "ref")
    ds = DemoDataset(root, history=3, chunk=4)
    b = DeviceBatches(ds).get(np.arange(len(ds)))
    i = 0
    for task in sorted({t for t, _ in eps}):  # shards in path order, episodes in writing order
        for j in range(len([k for k in eps if k[0] == task])):
            ep = eps[(task, j)]
            for t in range(len(ep["action"])):
                rgb, hist, acts, fut = reference_window(ep, t, 3, 4)
                np.testing.assert_allclose(np.asarray(b.rgb[i]), rgb, atol=1e-7)
                np.testing.assert_allclose(np.asarray(b.events[i]), hist, atol=STEP + 1e-6, rtol=0)
                np.testing.assert_array_equal(np.asarray(b.actions[i]), acts)
                np.testing.assert_allclose(np.asarray(b.future_prei[i]), fut, atol=STEP + 1e-6, rtol=0)
                i += 1
    assert i == len(ds)


def test_batch_fn_draws_the_host_loaders_anchors_from_the_pool(tmp_path):
    root, _ = _root(tmp_path, "pool", lengths=((5, 3), (4, 2), (2, 6)))
    ds = DemoDataset(root, history=2, chunk=2)
    pool, _val = ds.split_episodes(1)
    host, dev = ds.batch_fn(3, 16, pool), DeviceBatches(ds).batch_fn(3, 16, pool)
    for step in (0, 7):
        _assert_same(dev(step, None), host(step, None))


def test_bad_input_is_refused(tmp_path):
    root, _ = _root(tmp_path, "bad")
    ds = DemoDataset(root, history=2, chunk=2)
    dev = DeviceBatches(ds, with_events=False)
    with pytest.raises(ValueError, match=r"anchor indices must lie in \[0, "):
        dev.get([len(ds)], with_events=False)
    with pytest.raises(ValueError, match="anchor indices must lie"):
        dev.get([], with_events=False)
    with pytest.raises(ValueError, match="holds no event maps"):
        dev.get([0])
    with pytest.raises(TypeError, match="needs a DemoDataset"):
        DeviceBatches(str(root))
    mixed = tmp_path / "mixed"
    rng = np.random.default_rng(9)
    for task, enc in (("a", {}), ("b", {"event_dtype": "float16"})):
        w = ShardWriter(mixed, "goal", task, "pick up the bowl", image_size=S, **enc)
        w.add_episode(episode(rng, 3), seed=0)
        w.close()
    with pytest.raises(ValueError, match="different event encodings"):
        DeviceBatches(DemoDataset(mixed, history=2, chunk=2))
    DeviceBatches(DemoDataset(mixed, history=2, chunk=2), with_events=False)  # no event maps: fine
