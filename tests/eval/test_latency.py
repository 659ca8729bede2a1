"""eventvla_jax.eval.inference (fast-dispatch policy call, chained in-scan timer, HLO kernel counter),
the three-column latency measurement of eventvla_jax.eval.latency and experiments/bench_latency.py's
run(), on a tiny CPU policy."""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from eventvla_jax.eval import inference as inf
from eventvla_jax.eval import latency
from eventvla_jax.eval.rollout import policy_actions
from eventvla_jax.model import Batch, EventVLAPolicy, get_config, synthetic_batch
from tests._scripts import load_script

CFG = {f: get_config("tiny", fusion=f, aux="none", image_size=16, history_len=1, chunk_len=4, num_layers=1)
       for f in ("none", "routed")}  # aux off: the event head is not part of the policy call
N_CHAIN, GAIN = 3, 0.5


@pytest.fixture(scope="module")
def models():
    return {f: EventVLAPolicy(c, rngs=nnx.Rngs(1)) for f, c in CFG.items()}


@pytest.fixture(scope="module")
def batches():
    out = {}
    for f, c in CFG.items():
        b = synthetic_batch(c, jax.random.key(7), 2, with_targets=False)
        out[f] = b if c.has_events else b.replace(events=None)
    return out


@pytest.fixture(scope="module")
def fast(models):
    return {f: inf.make_policy_fn(m, True) for f, m in models.items()}


@pytest.fixture(scope="module")
def reference(models):
    """jit(policy_actions) with the parameters as an nnx.State: the rollout's call."""
    out = {}
    for f, m in models.items():
        g, s = nnx.split(m)
        fn = jax.jit(lambda p, b, g=g: policy_actions(g, p, b, True))
        out[f] = lambda b, fn=fn, s=s: np.asarray(fn(s, b))
    return out


@pytest.fixture(scope="module")
def chained(models):
    return inf.make_chained_fn(models["routed"], True, N_CHAIN)


# ----------------------------------------------------------------------------- fast dispatch


@pytest.mark.parametrize("fusion", ["routed", "none"])
def test_fast_dispatch_equals_policy_actions(fusion, fast, reference, batches, models):
    b = batches[fusion]
    got = np.asarray(fast[fusion](b))
    want = reference[fusion](b)
    assert got.dtype == np.float32 and got.shape == (2, CFG[fusion].chunk_len, 7) and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert np.abs(got[0] - got[1]).max() > 1e-4  # the two observations give different actions
    assert len(fast[fusion].leaves) == len(jax.tree.leaves(nnx.split(models[fusion])[1]))  # flattened once


def test_fast_dispatch_bad_inputs(fast, batches, models):
    fn, b = fast["routed"], batches["routed"]
    bad = {
        "rgb: expected shape": b.replace(rgb=jnp.zeros((2, 8, 8, 3), jnp.float32)),
        "rgb: expected float32": b.replace(rgb=np.asarray(b.rgb, np.float64)),
        r"rgb: expected shape \(B >= 1": b.replace(rgb=jnp.zeros((0, 16, 16, 3), jnp.float32)),
        "proprio: expected shape": b.replace(proprio=jnp.zeros((3, CFG["routed"].proprio_dim), jnp.float32)),
        "tokens: expected int32": b.replace(tokens=np.asarray(b.tokens, np.int64)),
        "tokens: expected shape": b.replace(tokens=jnp.zeros((2, 99), jnp.int32)),
        "token_mask: expected bool": b.replace(token_mask=jnp.asarray(b.token_mask, jnp.int32)),
        "events: required": b.replace(events=None),
        "events: expected shape": b.replace(events=jnp.zeros((2, 3, 16, 16, 3), jnp.float32)),
        "actions: training targets": b.replace(actions=jnp.zeros((2, 4, 7), jnp.float32)),
        "rgb: expected an array": b.replace(rgb=[[0.0]]),
    }
    for msg, x in bad.items():
        with pytest.raises(ValueError, match=msg):
            fn(x)
    with pytest.raises(ValueError, match="must be an eventvla_jax.model.Batch"):
        fn({"rgb": b.rgb})
    with pytest.raises(ValueError, match="event pathway is off"):
        fast["none"](batches["none"].replace(events=b.events))
    with pytest.raises(ValueError, match="use_events must be a bool"):
        inf.make_policy_fn(models["routed"], 1)
    with pytest.raises(ValueError, match="model must be an EventVLAPolicy"):
        inf.make_policy_fn(object(), True)
    with pytest.raises(ValueError, match="n must be an int >= 1"):
        inf.make_chained_fn(models["routed"], True, 0)


# ----------------------------------------------------------------------------- chained (in-scan) calls


def _perturb_ref(b: dict, actions: np.ndarray, gain: float) -> dict:
    """float64 NumPy version of inference.perturb."""
    d = gain * actions.astype(np.float64).mean(axis=(1, 2))
    out = dict(b)
    for k in ("rgb", "proprio", "events"):
        x = b[k]
        out[k] = (x.astype(np.float64) + d.reshape((-1,) + (1,) * (x.ndim - 1))).astype(np.float32)
    moved = (d != 0)[:, None]
    out["tokens"] = np.where(moved, np.roll(b["tokens"], 1, axis=1), b["tokens"])
    out["token_mask"] = np.where(moved, np.roll(b["token_mask"], 1, axis=1), b["token_mask"])
    return out


def test_perturb_matches_numpy_reference(batches):
    b = batches["routed"]
    acts = np.array(jax.random.uniform(jax.random.key(3), (2, 4, 7), minval=-1.0, maxval=1.0))
    acts[1] = 0.0  # a row with d == 0: no roll, no shift
    got = inf.perturb(b, jnp.asarray(acts), jnp.float32(GAIN))
    want = _perturb_ref({k: np.asarray(getattr(b, k)) for k in ("rgb", "proprio", "events", "tokens", "token_mask")},
                        acts, GAIN)
    for k, w in want.items():
        np.testing.assert_allclose(np.asarray(getattr(got, k)), w, rtol=1e-6, atol=1e-7, err_msg=k)
    assert not np.array_equal(np.asarray(got.tokens[0]), np.asarray(b.tokens[0]))
    np.testing.assert_array_equal(np.asarray(got.rgb[1]), np.asarray(b.rgb[1]))
    same = inf.perturb(b, jnp.asarray(acts), jnp.float32(0.0))  # gain 0: exactly the input
    for k in ("rgb", "proprio", "events", "tokens", "token_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(same, k)), np.asarray(getattr(b, k)))


def test_chained_runs_n_serial_calls(chained, reference, batches):
    b = batches["routed"]
    acts, last, calls = chained(b, GAIN)
    assert int(calls) == N_CHAIN
    # N_CHAIN sequential applications on the host: call, then perturb (float64 NumPy)
    cur = {k: np.asarray(getattr(b, k)) for k in ("rgb", "proprio", "events", "tokens", "token_mask")}
    steps = []
    for _ in range(N_CHAIN):
        a = reference["routed"](Batch(**{k: jnp.asarray(v) for k, v in cur.items()}))
        steps.append(a)
        cur = _perturb_ref(cur, a, GAIN)
    np.testing.assert_allclose(np.asarray(acts), steps[-1], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(last.proprio), cur["proprio"], rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(last.tokens), cur["tokens"])
    for i in range(1, N_CHAIN):  # every step really saw a different input
        assert np.abs(steps[i] - steps[i - 1]).max() > 1e-3
    # gain 0 (the timed setting): every call on the unchanged batch
    acts0, last0, calls0 = chained(b, 0.0)
    assert int(calls0) == N_CHAIN
    np.testing.assert_allclose(np.asarray(acts0), steps[0], rtol=1e-5, atol=1e-6)
    for k in ("rgb", "proprio", "events", "tokens", "token_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(last0, k)), np.asarray(getattr(b, k)))


def test_chained_hlo_keeps_every_call_in_the_loop(chained, fast, batches):
    b = batches["routed"]
    text = chained.lower(b).compile().as_text()
    bodies = inf.while_bodies(text)
    assert len(bodies) == 1
    comps, entry = inf.hlo_computations(text)
    body = inf.kernel_counts(text, bodies[0])
    call = inf.kernel_counts(fast["routed"].lower(b).compile().as_text())
    # nothing of the call hoisted out of the loop: the array-valued kernels of ENTRY are only the
    # zero-init of the carry (scalar ones, e.g. gain / (K * 7), may be hoisted), and the body has
    # at least every kernel of the stand-alone call
    kernels = [ln for ln in comps[entry] if re.search(r" (fusion|custom-call)\(", ln)]
    arrays = [ln for ln in kernels if not re.match(r"(ROOT )?%?[\w.\-]+ = \w+\[\]", ln)]
    assert len(arrays) <= 1, arrays
    assert body["total"] >= call["total"], (body, call)
    assert text.count(" dot(") >= 2  # the computation is there (not folded)


# ----------------------------------------------------------------------------- kernel counter

HLO = """HloModule jit_f, entry_computation_layout={(f32[4]{0})->f32[4]{0}}

%fused_computation (param_0: f32[4]) -> f32[4] {
  %param_0 = f32[4]{0} parameter(0)
  ROOT %neg = f32[4]{0} negate(%param_0)
}

%command_buffer (p: f32[4]) -> f32[4] {
  %p = f32[4]{0} parameter(0)
  %f1 = f32[4]{0} fusion(%p), kind=kLoop, calls=%fused_computation
  ROOT %f2 = f32[4]{0} fusion(%f1), kind=kLoop, calls=%fused_computation
}

%body (t: (s32[], f32[4])) -> (s32[], f32[4]) {
  %t = (s32[], f32[4]{0}) parameter(0)
  ROOT %x = (s32[], f32[4]{0}) custom-call(%t), custom_call_target="foo"
}

ENTRY %main.3 (Arg_0.1: f32[4]) -> f32[4] {
  %Arg_0.1 = f32[4]{0} parameter(0), metadata={op_name="x"}
  %c = s32[] constant(0)
  %fusion.1 = f32[4]{0} fusion(%Arg_0.1), kind=kLoop, calls=%fused_computation
  %cc = f32[4]{0} custom-call(%fusion.1), custom_call_target="__cublas$gemm"
  %call.1 = f32[4]{0} call(%cc), to_apply=%command_buffer
  %tup = (s32[], f32[4]{0}) tuple(%c, %call.1)
  %w = (s32[], f32[4]{0}) while(%tup), condition=%body, body=%body
  %gte = f32[4]{0} get-tuple-element(%w), index=1
  %b = f32[2,2]{1,0} bitcast(%gte)
  ROOT %copy.2 = f32[2,2]{1,0} copy(%b)
}
"""


def test_kernel_counts_parser():
    assert inf.kernel_counts(HLO) == {"fusion": 3, "custom_call": 1, "other": 2, "total": 6}
    assert inf.kernel_counts(HLO, "body") == {"fusion": 0, "custom_call": 1, "other": 0, "total": 1}
    assert inf.while_bodies(HLO) == ["body"]
    with pytest.raises(ValueError, match="not found"):
        inf.kernel_counts(HLO, "nope")
    # a while inside a command buffer (call) of ENTRY
    cb = """HloModule m

%b2 (t: s32[]) -> s32[] {
  %t = s32[] parameter(0)
  ROOT %f = s32[] fusion(%t), kind=kLoop, calls=%b2
}

%cb (p: s32[]) -> s32[] {
  %p = s32[] parameter(0)
  ROOT %w = s32[] while(%p), condition=%b2, body=%b2
}

ENTRY %main (a: s32[]) -> s32[] {
  %a = s32[] parameter(0)
  ROOT %c = s32[] call(%a), to_apply=%cb
}
"""
    assert inf.while_bodies(cb) == ["b2"]
    assert inf.kernel_counts(cb) == {"fusion": 0, "custom_call": 0, "other": 1, "total": 1}


def test_kernel_counts_of_variants(fast, batches):
    k = {f: inf.kernel_counts(fast[f].lower(batches[f]).compile().as_text()) for f in fast}
    for v in k.values():
        assert isinstance(v["total"], int) and v["total"] > 0 and v["fusion"] > 0
    assert k["routed"]["total"] >= k["none"]["total"]


# ----------------------------------------------------------------------------- eval.latency, bench_latency


def test_measure_all_modes_and_table(models):
    r = latency.measure(models["none"], True, batch=1, iters=2, warmup=0, scan_repeats=1)
    for key in ("median_ms", "p90_ms", "min_ms", "compile_s", "fast_median_ms", "scan_ms", "kernels"):
        assert r[key] > 0, key
    assert r["iters"] == 2 and r["batch"] == 1 and r["use_events"] is True and r["scan_body_kernels"] >= r["kernels"]
    assert r["kernels"] == r["kernels_fusion"] + r["kernels_custom_call"] + r["kernels_other"]
    assert r["leaves"] == len(jax.tree.leaves(nnx.state(models["none"])))
    rows = latency.add_deltas([{"name": "none", "label": "RGB", **r},
                               {"name": "x", "label": "X", **{**r, "scan_ms": 2 * r["scan_ms"]}}], "none")
    assert rows[0]["scan_dlat_ms"] == 0.0 and rows[1]["scan_dlat_pct"] == pytest.approx(100.0)
    assert rows[1]["fast_dlat_ms"] == 0.0 and rows[1]["dlat_pct"] == 0.0
    md = latency.markdown(rows)
    assert md.count("\n") == 4 and "in-scan (ms/call)" in md and "fast (ms)" in md and "+100.0 %" in md
    # rows with only the host columns (run_all's fakes) still render, without the other columns
    legacy = latency.add_deltas([{"name": "none", "label": "RGB", "median_ms": 1.0, "p90_ms": 1.2}], "none")
    assert "fast" not in latency.markdown(legacy) and "1.000" in latency.markdown(legacy)


def test_measure_and_run_bad_inputs(models):
    m = models["none"]
    bench_latency = load_script("bench_latency")
    for kw, msg in (({"iters": 0}, "iters must be an int >= 1"), ({"batch": 0}, "batch must be an int >= 1"),
                    ({"scan_repeats": 0}, "scan_repeats must be an int >= 1"),
                    ({"modes": ["host", "gpu"]}, "modes must be"), ({"modes": []}, "modes must be"),
                    ({"modes": ["host", "host"]}, "modes must be")):
        with pytest.raises(ValueError, match=msg):
            latency.measure(m, True, **kw)
    with pytest.raises(ValueError, match="unknown variant 'bogus'"):
        bench_latency.run("tiny", ["none", "bogus"], iters=1)
    with pytest.raises(ValueError, match="--scan-repeats must be an int >= 1"):
        bench_latency.run("tiny", ["none"], scan_repeats=0)
    with pytest.raises(ValueError, match="modes must be"):
        bench_latency.run("tiny", ["none"], modes=["warp"])
    for bad in (["fused"], [], ["merged", "merged"]):
        with pytest.raises(ValueError, match="lora must be distinct names"):
            bench_latency.run("tiny", ["none"], lora=bad)


def test_measure_interleaved_times_every_entry_in_the_same_rounds(models):
    rows = latency.measure_interleaved([(models["routed"], True), (models["routed"], False),
                                        (models["none"], True)], batch=1, iters=6, warmup=1)
    assert len(rows) == 3 and [r["use_events"] for r in rows] == [True, False, True]
    for r in rows:
        assert r["iters"] == 6 and r["rounds_order"] == "rotating" and r["compile_s"] > 0
        assert r["min_ms"] <= r["p25_ms"] <= r["median_ms"] <= r["p75_ms"] <= r["p90_ms"]
    # the kernel counts order the work: the event pathway dispatches more than the RGB pathway alone
    assert rows[0]["kernels"] > rows[1]["kernels"] and rows[0]["kernels"] > rows[2]["kernels"]
    with pytest.raises(ValueError, match="at least one"):
        latency.measure_interleaved([], iters=1)
    with pytest.raises(ValueError, match="iters must be an int >= 1"):
        latency.measure_interleaved([(models["none"], True)], iters=0)


def test_work_order_notes_flag_a_variant_that_does_more_work_yet_times_faster():
    base = {"label": "RGB only", "median_ms": 7.8, "p25_ms": 7.0, "p75_ms": 8.5, "kernels": 100}
    ours = {"label": "Ours", "median_ms": 1.9, "p25_ms": 1.8, "p75_ms": 2.0, "kernels": 160}
    notes = latency.work_order_notes([ours, base])
    assert len(notes) == 1 and "Ours dispatches more kernels than RGB only" in notes[0]
    assert "beyond the interquartile spread" in notes[0]
    assert latency.work_order_notes([{**ours, "median_ms": 9.0}, base]) == []
