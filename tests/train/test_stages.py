"""Named configs and the three training stages on the real tiny policy."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from flax import nnx

import configs
from eventvla_jax.model import get_config, trainable_filter
from eventvla_jax.train.checkpoint import CheckpointError, load_params
from eventvla_jax.train.loop import read_metrics
from eventvla_jax.train.stages import ExperimentConfig, distill_events, pretrain_rgb, train_eventvla

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_config_registry():
    assert set(configs.names()) == {"tiny", "small", "paper"}
    for name in ("tiny", "small", "paper"):
        exp = configs.get(name)
        assert isinstance(exp, ExperimentConfig) and exp.name == name
        assert exp.train.lr == (1e-3 if name == "tiny" else 5e-5)
    assert configs.get("small").policy.lora_rank == 32 and configs.get("paper").policy.lora_rank == 32
    assert configs.get("small").train.decay_step == 50_000 and configs.get("small").train.batch_size == 64
    assert configs.get("small").distill.batch_size == 32
    assert configs.get("paper").policy == get_config("base")  # the paper's protocol on the base model size
    with pytest.raises(ValueError, match=r"unknown experiment config 'huge'; valid experiment configs are \[.*'tiny'"):
        configs.get("huge")
    with pytest.raises(ValueError, match=r"unknown config kind 'runs'; valid kinds are \['experiment', 'run', "):
        configs.get("tiny", "runs")
    for kind in configs.KINDS:  # one naming scheme: every kind has tiny and small
        assert {"tiny", "small"} <= set(configs.names(kind)), kind
        assert all(configs.get(n, kind).name == n for n in configs.names(kind))
    assert configs.names("run") == configs.names("rgb2event") == ("paper", "small", "tiny")
    with pytest.raises(ValueError, match="unknown stage"):
        configs.get("tiny").stage("stage4")


@pytest.mark.slow
def test_three_stages_in_sequence_on_tiny(tmp_path):
    exp = configs.get("tiny")
    d1, d2, d3 = (tmp_path / s for s in ("pretrain_rgb", "distill_events", "train_eventvla"))
    r1 = pretrain_rgb(exp, d1, steps=2, progress=False)
    assert r1.end_step == 2 and all(np.isfinite(h["loss"]) for h in r1.history)
    r2 = distill_events(exp, d2, d1, steps=2, progress=False)
    assert r2.end_step == 2 and {"mse_patch", "r1_rgb2event", "patch_acc5", "cka"} <= set(r2.evals[-1])
    # stage 2 trained the event encoder only; the teacher (RGB encoder) is stage 1's
    m1, m2 = r1.model, r2.model
    assert np.array_equal(np.asarray(m1.backbone.vision.embed.proj.kernel[...]),
                          np.asarray(m2.backbone.vision.embed.proj.kernel[...]))
    assert not np.array_equal(np.asarray(m1.event_encoder.w_e.kernel[...]), np.asarray(m2.event_encoder.w_e.kernel[...]))
    r3 = train_eventvla(exp, d3, d1, d2, steps=2, progress=False)
    assert r3.end_step == 2 and {"l_act", "l_evt", "l_deriv"} <= set(r3.history[-1])
    # stage 3 starts from stage 1's backbone and stage 2's encoder; the base weights stay frozen
    m3 = r3.model
    assert np.array_equal(np.asarray(m1.backbone.lm.blocks[0].attn.q.kernel[...]),
                          np.asarray(m3.backbone.lm.blocks[0].attn.q.kernel[...]))
    assert not np.array_equal(np.asarray(m3.backbone.lm.blocks[0].attn.q.lora_b[...]),
                              np.zeros_like(np.asarray(m3.backbone.lm.blocks[0].attn.q.lora_b[...])))
    # resume stage 3 through the CLI for one more step
    proc = subprocess.run([sys.executable, "experiments/train_eventvla.py", "--config", "tiny", "--run-dir", str(d3),
                           "--pretrain-dir", str(d1), "--distill-dir", str(d2), "--resume", "--steps", "3",
                           "--quiet"], cwd=ROOT, env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "steps 2->3" in proc.stdout
    assert [r["step"] for r in read_metrics(d3)] == [0, 1, 2]
    # a policy-config mismatch between stages is refused
    other = exp.policy.replace(gate_bias_init=1.0)
    model = type(r1.model)(other, rngs=nnx.Rngs(0))
    side = load_params(d1 / "checkpoints", model)
    assert side["meta"]["policy_config"] != other.to_dict()
    bad = ExperimentConfig(name="tiny", policy=other, pretrain=exp.pretrain, distill=exp.distill, train=exp.train,
                           distill_pairs=exp.distill_pairs)
    with pytest.raises(CheckpointError, match="policy config differs .*gate_bias_init"):
        distill_events(bad, tmp_path / "bad", d1, steps=1, progress=False)
    assert jax.tree.leaves(nnx.state(r3.model, trainable_filter("train_eventvla")))


def _tiny_dataset(root, size):
    from eventvla_jax.data import ShardWriter

    rng = np.random.default_rng(0)
    for task, instr in (("pick_bowl", "pick up the black bowl"), ("open_drawer", "open the top drawer")):
        w = ShardWriter(root, "goal", task, instr, image_size=size)
        for seed, n in enumerate((6, 4)):
            w.add_episode({"agentview": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
                           "prei": (rng.random((n, size, size, 3)) < 0.1).astype(np.float16),
                           "proprio": rng.standard_normal((n, 8)).astype(np.float32),
                           "action": rng.uniform(-1, 1, (n, 7)).astype(np.float32)}, seed)
        w.close()


def test_stages_on_a_demo_dataset(tmp_path):
    exp = configs.get("tiny")
    data = tmp_path / "demos"
    _tiny_dataset(data, exp.policy.image_size)
    r1 = pretrain_rgb(exp, tmp_path / "s1", steps=2, progress=False, data_dir=data)
    assert r1.end_step == 2 and all(np.isfinite(h["loss"]) for h in r1.history)
    side = load_params(tmp_path / "s1" / "checkpoints", r1.model)
    assert side["meta"]["data"] == str(data) and "drawer" in side["meta"]["tokenizer"]
    assert side["meta"]["data_event_field"] == "prei" and side["meta"]["data_event_source"] == "dvs_prei"
    assert side["meta"]["data_event_provenance"] and side["meta"]["data_event_provenance"][0]["source"] == "dvs_prei"
    r2 = distill_events(exp, tmp_path / "s2", tmp_path / "s1", steps=1, progress=False, data_dir=data)
    assert r2.end_step == 1 and "cka" in r2.evals[-1]
    from eventvla_jax.train.stages import open_dataset

    with pytest.raises(ValueError, match="px images"):
        open_dataset(exp.policy.replace(image_size=64), data)


def _event_dataset(root, size, sources, n_steps=(5, 3), seed=1):
    """A one-task demo dataset whose shards declare ``sources`` ({field: kind}); returns the stored maps."""
    from eventvla_jax.data import ShardWriter
    from eventvla_jax.data.demos import SOURCE_CHANNELS

    rng = np.random.default_rng(seed)
    w = ShardWriter(root, "goal", "pick_bowl", "pick up the black bowl", image_size=size, event_sources=sources)
    maps = {k: [] for k in sources}
    for ep, n in enumerate(n_steps):
        e = {"agentview": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
             "proprio": rng.standard_normal((n, 8)).astype(np.float32),
             "action": rng.uniform(-1, 1, (n, 7)).astype(np.float32)}
        for k, kind in sources.items():
            e[k] = rng.integers(0, 256, (n, size, size, SOURCE_CHANNELS[kind])).astype(np.float32) / 255.0
            maps[k].append(e[k])
        w.add_episode(e, ep)
    w.close()
    return {k: np.concatenate(v, 0) for k, v in maps.items()}, np.cumsum((0,) + tuple(n_steps))[:-1]


def test_open_dataset_reads_the_time_surface_field(tmp_path):
    from eventvla_jax.train.stages import dataset_event_field, open_dataset

    exp = configs.get("tiny")
    ts_pol = exp.policy.replace(event_repr="time_surface")
    size, hist = ts_pol.image_size, ts_pol.history_len
    both = tmp_path / "both"
    maps, starts = _event_dataset(both, size, {"prei": "learned_prei", "time_surface": "learned_ts"})
    ds = open_dataset(ts_pol, both)
    assert (ds.event_field, ds.event_source, ds.event_channels) == ("time_surface", "learned_ts", 2)
    anchors = np.array([0, 2, 4, 5, 7])  # episode 0 rows 0..4, episode 1 rows 5..7
    b = ds.get(anchors)
    assert b.events.shape == (5, hist, size, size, 2) and b.future_prei is not None
    ref = np.zeros((5, hist, size, size, 2))  # float64 reference of the history window (zeros before the start)
    for i, r in enumerate(anchors):
        first = starts[np.searchsorted(starts, r, side="right") - 1]
        for j in range(hist):
            src = r - hist + 1 + j
            if src >= first:
                ref[i, j] = maps["time_surface"][src]
    np.testing.assert_allclose(b.events, ref, atol=2e-3)
    assert ref[4, -1].any() and not ref[0, :-1].any()
    # the PREI policy reads the 'prei' field of the same shards
    assert open_dataset(exp.policy, both).event_channels == 3 and dataset_event_field(exp.policy, both) == "prei"
    # shards whose event camera itself was the simulator's time-surface head: 'prei' holds the surfaces
    ts_only = tmp_path / "ts_only"
    _event_dataset(ts_only, size, {"prei": "learned_ts"})
    assert dataset_event_field(ts_pol, ts_only) == "prei" and open_dataset(ts_pol, ts_only).event_channels == 2
    with pytest.raises(ValueError, match=r"event_repr='prei' reads the 'prei' field, but 1 of 1 shards hold "
                                         r"'learned_ts' maps"):
        open_dataset(exp.policy, ts_only)


def test_open_dataset_errors(tmp_path):
    from eventvla_jax.train.stages import open_dataset

    exp = configs.get("tiny")
    data = tmp_path / "demos"
    _tiny_dataset(data, exp.policy.image_size)  # DVS PREI only
    with pytest.raises(ValueError, match=r"reads the demos' 'time_surface' field \(learned_ts time surfaces\), "
                                         r"which 2 of 2 shards lack .*extra_event_sources=\{'time_surface'"):
        open_dataset(exp.policy.replace(event_repr="time_surface"), data)
    with pytest.raises(ValueError, match="event_repr='count' cannot train on demo datasets"):
        open_dataset(exp.policy.replace(event_repr="count"), data)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no demo shards found"):
        open_dataset(exp.policy, tmp_path / "empty")
    # the stage entry points refuse before building anything
    with pytest.raises(ValueError, match="'time_surface' field"):
        pretrain_rgb(ExperimentConfig(name="ts", policy=exp.policy.replace(event_repr="time_surface"),
                                      pretrain=exp.pretrain, distill=exp.distill, train=exp.train),
                     tmp_path / "s1", steps=1, progress=False, data_dir=data)
    assert not (tmp_path / "s1").exists()


@pytest.mark.slow
def test_stage3_of_a_time_surface_policy_on_demos(tmp_path):
    """The real stage-3 path of experiments/table8.py's TS method: a TS policy trains on the time_surface field."""
    from eventvla_jax.model import EventVLAPolicy
    from eventvla_jax.train.checkpoint import Checkpointer

    base = configs.get("tiny")
    pol = base.policy.replace(event_repr="time_surface")
    exp = ExperimentConfig(name="ts", policy=pol, pretrain=base.pretrain, distill=base.distill,
                           train=base.train.replace(batch_size=2), distill_pairs=base.distill_pairs)
    data = tmp_path / "demos"
    _event_dataset(data, pol.image_size, {"prei": "learned_prei", "time_surface": "learned_ts"})
    s1 = tmp_path / "s1"  # a stage-1 checkpoint of this policy (its initialisation: the test is about the data path)
    ck = Checkpointer(s1 / "checkpoints")
    ck.save({"params": nnx.state(EventVLAPolicy(pol, rngs=nnx.Rngs(0)), nnx.Param)}, step=1,
            meta={"policy_config": pol.to_dict()}, force=True)
    ck.close()
    r3 = train_eventvla(exp, tmp_path / "s3", s1, None, steps=1, progress=False, data_dir=data)
    assert r3.end_step == 1 and np.isfinite(r3.history[-1]["loss"]) and "l_evt" in r3.history[-1]
    assert r3.model.event_encoder is not None


def test_open_dataset_checks_the_event_camera(tmp_path):
    """Demos whose PREI came from the wrist event camera train only a policy with event_camera='wrist', and
    the agentview demos only an agentview policy (the provenance records the camera; absent = agentview)."""
    from eventvla_jax.data import ShardWriter
    from eventvla_jax.train.stages import open_dataset

    pol = configs.get("tiny").policy.replace(use_wrist=True)
    size, rng = pol.image_size, np.random.default_rng(0)
    for cam in ("agentview", "wrist"):
        prov = {"source": "dvs_prei", **({"event_camera": "wrist"} if cam == "wrist" else {})}
        w = ShardWriter(tmp_path / cam, "goal", "pick_bowl", "pick up the black bowl", image_size=size,
                        with_wrist=True, event_provenance={"prei": prov})
        n = 12
        w.add_episode({"agentview": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
                       "wrist": rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
                       "prei": (rng.random((n, size, size, 3)) < 0.1).astype(np.float16),
                       "proprio": rng.standard_normal((n, 8)).astype(np.float32),
                       "action": rng.uniform(-1, 1, (n, 7)).astype(np.float32)}, 0)
        w.close()
    for cam in ("agentview", "wrist"):
        assert len(open_dataset(pol.replace(event_camera=cam), tmp_path / cam)) > 0
    with pytest.raises(ValueError, match=r"event camera at \['wrist'\] but the policy has event_camera='agentview'"):
        open_dataset(pol, tmp_path / "wrist")
    with pytest.raises(ValueError, match=r"event camera at \['agentview'\] but the policy has event_camera='wrist'"):
        open_dataset(pol.replace(event_camera="wrist"), tmp_path / "agentview")


def _held_out_exp():
    import dataclasses

    exp = configs.get("tiny")
    return dataclasses.replace(exp, val_episodes=1, pretrain=exp.pretrain.replace(batch_size=4),
                               distill=exp.distill.replace(batch_size=4), train=exp.train.replace(batch_size=4))


def test_held_out_episodes_stay_out_of_training_and_give_the_validation_error(tmp_path):
    """exp.val_episodes=1: the last episode of each task (4 steps, of 6 + 4) is held out; stage 1 logs the
    open-loop action error on it, equal to a direct evaluation of the final model."""
    import dataclasses

    from eventvla_jax.train.losses import action_loss
    from eventvla_jax.train.stages import open_dataset

    exp = _held_out_exp()
    data = tmp_path / "demos"
    _tiny_dataset(data, exp.policy.image_size)
    ds = open_dataset(exp.policy, data)
    tr, va = ds.split_episodes(1)
    assert (tr.size, va.size) == (12, 8)
    r1 = pretrain_rgb(exp, tmp_path / "s1", steps=2, progress=False, data_dir=data)
    ev = r1.evals[-1]
    assert set(ev) >= {"val_l_act", "val_l_act_ll_severe"} and "val_l_act_no_events" not in ev
    b = ds.get(va)
    ref = action_loss(r1.model(b.replace(events=None, future_prei=None), use_events=False).actions, b.actions)
    np.testing.assert_allclose(ev["val_l_act"], float(ref), rtol=1e-5)
    assert ev["val_l_act_ll_severe"] != ev["val_l_act"]  # the dark RGB changes the prediction
    side = load_params(tmp_path / "s1" / "checkpoints", r1.model)
    assert side["meta"]["held_out"] == {"episodes_per_task": 1, "train_anchors": 12, "val_anchors": 8,
                                        "val_anchors_used": 8}
    assert [r["step"] for r in read_metrics(tmp_path / "s1", "eval")] == [1]
    with pytest.raises(ValueError, match="val_episodes"):
        dataclasses.replace(exp, val_episodes=-1)
    with pytest.raises(ValueError, match="no training episode"):
        pretrain_rgb(dataclasses.replace(exp, val_episodes=2), tmp_path / "s9", steps=1, progress=False,
                     data_dir=data)
    assert not os.path.exists(tmp_path / "s9" / "checkpoints")


@pytest.mark.slow
def test_held_out_episodes_in_stages_2_and_3(tmp_path):
    exp = _held_out_exp()
    data = tmp_path / "demos"
    _tiny_dataset(data, exp.policy.image_size)
    pretrain_rgb(exp, tmp_path / "s1", steps=1, progress=False, data_dir=data)
    r2 = distill_events(exp, tmp_path / "s2", tmp_path / "s1", steps=1, progress=False, data_dir=data)
    side2 = load_params(tmp_path / "s2" / "checkpoints", r2.model)
    assert side2["meta"]["split"]["pairs"] == 12  # the pairs come from the training episodes only
    r3 = train_eventvla(exp, tmp_path / "s3", tmp_path / "s1", tmp_path / "s2", steps=1, progress=False,
                        data_dir=data)
    assert {"val_l_act", "val_l_act_ll_severe", "val_l_act_no_events"} <= set(r3.evals[-1])


def test_stage1_loss_is_the_same_without_the_event_fields(tmp_path):
    """Stage 1 reads its demo batches without the event history and future-PREI target (a sixth of the bytes):
    its loss, augmentation included, is the same as on the full batch."""
    from eventvla_jax.model import EventVLAPolicy
    from eventvla_jax.train.stages import policy_loss, open_dataset

    exp = configs.get("tiny")
    tcfg = exp.pretrain.replace(shift_px=2, low_light_prob=0.5)
    data = tmp_path / "demos"
    _tiny_dataset(data, exp.policy.image_size)
    ds = open_dataset(exp.policy, data)
    model = EventVLAPolicy(exp.policy, rngs=nnx.Rngs(0))
    loss_fn = policy_loss(exp.policy, use_events=False, tcfg=tcfg)
    idx, key = np.arange(6), jax.random.PRNGKey(3)
    a, _ = loss_fn(model, ds.get(idx), 0, key)
    b, _ = loss_fn(model, ds.get(idx, with_events=False), 0, key)
    assert float(a) == float(b)


def test_rgb_only_stage3_loss_is_the_same_without_the_event_fields(tmp_path):
    """Stage 3 of RGB only (fusion none, no event head) reads its batches without the event history and the
    future-PREI target: its loss, augmentation and event dropout included, is the same as on the full batch."""
    from eventvla_jax.model import EventVLAPolicy
    from eventvla_jax.train.stages import policy_loss, _reads_events, open_dataset

    exp = configs.get("tiny")
    pol = exp.policy.replace(fusion="none", aux="none")
    assert not _reads_events(pol) and _reads_events(exp.policy)
    assert _reads_events(exp.policy.replace(blind=True))  # the events-only control: its events are its view
    tcfg = exp.train.replace(shift_px=2, low_light_prob=0.5, event_dropout=0.5, event_path_dropout=0.3)
    data = tmp_path / "demos"
    _tiny_dataset(data, pol.image_size)
    ds = open_dataset(pol, data)
    model = EventVLAPolicy(pol, rngs=nnx.Rngs(0))
    loss_fn = policy_loss(pol, use_events=True, tcfg=tcfg)
    idx, key = np.arange(6), jax.random.PRNGKey(4)
    a, _ = loss_fn(model, ds.get(idx), 0, key)
    b, _ = loss_fn(model, ds.get(idx, with_events=False), 0, key)
    assert float(a) == float(b)


def test_pick_anchors_is_even_and_whole_batches():
    from eventvla_jax.train.validation import pick_anchors

    idx = np.arange(100, 200)
    got = pick_anchors(idx, 50, 16)
    assert got.size == 48 and np.all(np.diff(got) >= 2) and got[0] == 100
    np.testing.assert_array_equal(pick_anchors(idx, 1000, 16), idx[:96 * 100 // 96][np.floor(
        np.arange(96) * (100 / 96)).astype(int)])
    np.testing.assert_array_equal(pick_anchors(np.arange(5), 512, 16), np.arange(5))  # fewer than a batch: all
    with pytest.raises(ValueError, match="held-out"):
        pick_anchors(np.zeros(0, np.int64), 8, 4)


@pytest.mark.slow
def test_device_batches_train_stage1_exactly_as_host_batches(tmp_path):
    """pretrain.device_batches=true gathers the same batches on the device: the same losses step for step;
    the pipeline's stage identity leaves the switch out; a non-bool is refused."""
    import dataclasses

    from eventvla_jax.pipeline.main_job import _stage_train

    exp = configs.get("tiny")
    exp = dataclasses.replace(exp, pretrain=exp.pretrain.replace(batch_size=4))
    data = tmp_path / "demos"
    _tiny_dataset(data, exp.policy.image_size)
    host = pretrain_rgb(exp, tmp_path / "host", steps=3, progress=False, data_dir=data)
    dev_exp = dataclasses.replace(exp, pretrain=exp.pretrain.replace(device_batches=True))
    dev = pretrain_rgb(dev_exp, tmp_path / "dev", steps=3, progress=False, data_dir=data)
    assert [r["loss"] for r in dev.history] == [r["loss"] for r in host.history]
    assert _stage_train(dev_exp.pretrain) == _stage_train(exp.pretrain) == exp.pretrain.to_dict()
    assert "device_batches" in dev_exp.pretrain.to_dict() and "device_batches" not in exp.pretrain.to_dict()
    with pytest.raises(ValueError, match="device_batches must be true or false"):
        exp.pretrain.replace(device_batches=1)
