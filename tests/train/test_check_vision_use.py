"""experiments/check_vision_use.py: the open-loop action error of a trained policy with one input swapped."""
import numpy as np
import pytest

import configs
from eventvla_jax.train.stages import pretrain_rgb
from tests._scripts import load_script
from tests.train.test_stages import _tiny_dataset


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("vision")
    exp = configs.get("tiny")
    _tiny_dataset(root / "demos", exp.policy.image_size)
    pretrain_rgb(exp, root / "s1", steps=2, progress=False, data_dir=root / "demos")
    return root


def test_rows_and_swaps(trained, tmp_path):
    m = load_script("check_vision_use")
    res = m.main(["--run", str(trained / "s1"), "--demos", str(trained / "demos"), "--batches", "2",
                  "--batch-size", "4", "--json", str(tmp_path / "v.json")])
    names = [r["input"] for r in res["rows"]]
    assert names == ["as recorded", "image from another", "image grey", "image zero", "image LL-Severe",
                     "proprio from another"]
    assert all(np.isfinite(r["l1"]) and r["l1"] > 0 for r in res["rows"]) and res["use_events"] is False
    again = m.main(["--run", str(trained / "s1" / "checkpoints"), "--demos", str(trained / "demos"), "--batches",
                    "2", "--batch-size", "4"])
    assert again["rows"] == res["rows"]  # a pure function of checkpoint, demos and seed
    held = m.main(["--run", str(trained / "s1"), "--demos", str(trained / "demos"), "--batches", "2",
                   "--batch-size", "4", "--held-out", "1"])
    assert held["held_out"] == 1 and held["rows"][0]["l1"] != res["rows"][0]["l1"]  # other anchors
    with pytest.raises(SystemExit, match="--held-out: .*no training episode"):
        m.main(["--run", str(trained / "s1"), "--demos", str(trained / "demos"), "--held-out", "2"])


def test_variants_swap_one_input_only(trained):
    from eventvla_jax.data import DemoDataset

    m = load_script("check_vision_use")
    cfg = configs.get("tiny").policy
    ds = DemoDataset(trained / "demos", history=cfg.history_len, chunk=cfg.chunk_len, max_text_len=cfg.max_text_len)
    b = ds.get(np.arange(4))
    v = m.variants(b, cfg, use_events=True, key_seed=0)
    assert set(v) == {"as recorded", "image from another", "image grey", "image zero", "image LL-Severe",
                      "proprio from another", "events from another", "image LL-Severe, events from another"}
    assert not np.asarray(v["image zero"].rgb).any() and np.array_equal(v["image zero"].proprio, b.proprio)
    sw = v["image from another"]
    assert np.array_equal(np.asarray(sw.rgb)[1], np.asarray(b.rgb)[0]) and np.array_equal(sw.proprio, b.proprio)
    assert np.array_equal(np.asarray(v["proprio from another"].proprio)[0], np.asarray(b.proprio)[-1])
    assert np.array_equal(v["proprio from another"].rgb, b.rgb)
    dark = np.asarray(v["image LL-Severe"].rgb)
    assert dark.shape == np.asarray(b.rgb).shape and dark.mean() < np.asarray(b.rgb).mean()
    both = v["image LL-Severe, events from another"]
    assert np.array_equal(both.rgb, dark) and np.array_equal(np.asarray(both.events)[1], np.asarray(b.events)[0])
    wb = b.replace(wrist=np.asarray(b.rgb))  # a wrist view darkens with the agentview, under its own noise
    wdark = m.variants(wb, cfg, use_events=False, key_seed=0)["image LL-Severe"]
    assert np.asarray(wdark.wrist).mean() < np.asarray(b.rgb).mean()
    assert not np.array_equal(np.asarray(wdark.wrist), np.asarray(wdark.rgb))
    assert "image grey" not in m.variants(b, cfg.replace(blind=True, fusion="none", aux="none"), False, 0)


def test_bad_input_exits_before_loading(tmp_path, trained):
    m = load_script("check_vision_use")
    with pytest.raises(SystemExit, match="--run .*nope: no such folder"):
        m.main(["--run", str(tmp_path / "nope"), "--demos", str(trained / "demos")])
    with pytest.raises(SystemExit, match="--held-out must be >= 0"):
        m.main(["--run", str(trained / "s1"), "--demos", str(trained / "demos"), "--held-out", "-1"])
    with pytest.raises(SystemExit, match="--batch-size >= 2"):
        m.main(["--run", str(trained / "s1"), "--demos", str(trained / "demos"), "--batch-size", "1"])
    with pytest.raises(SystemExit, match="--run: .*checkpoint"):
        m.main(["--run", str(tmp_path), "--demos", str(trained / "demos")])
