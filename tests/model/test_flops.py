"""The analytic FLOP count against XLA's count of the lowered forward pass (CPU)."""

from __future__ import annotations

import jax
import pytest
from flax import nnx

from eventvla_jax.model import EventVLAPolicy, get_config, synthetic_batch
from eventvla_jax.model.flops import forward_flops, train_flops

CASES = {
    "routed": dict(),
    "none": dict(fusion="none"),
    "unified-deconv": dict(fusion="unified", event_head_upsample="deconv", event_head_final_scale=1),
    "adapter-wrist": dict(fusion="adapter", use_wrist=True, queries="no_event"),
}


def _xla_flops(cfg, batch_size):
    model = nnx.eval_shape(lambda: EventVLAPolicy(cfg, rngs=nnx.Rngs(0)))
    graphdef, state = nnx.split(model)
    batch = jax.eval_shape(lambda: synthetic_batch(cfg, jax.random.key(0), batch_size))
    fwd = jax.jit(lambda st, b: nnx.merge(graphdef, st)(b, use_events=cfg.has_events))
    return fwd.lower(state, batch).cost_analysis()["flops"]


@pytest.mark.parametrize("name", list(CASES))
def test_forward_flops_match_xla(name):
    # the "small" widths make matmuls dominate XLA's count (it also counts elementwise ops)
    cfg = get_config("small", **CASES[name])
    ours = forward_flops(cfg, 2)
    xla = _xla_flops(cfg, 2)
    assert 0.97 < xla / ours["total"] < 1.03, (xla, ours)
    assert ours["total"] == sum(v for k, v in ours.items() if k != "total")
    assert (ours["event_encoder"] > 0) == cfg.has_events and (ours["event_head"] > 0) == cfg.has_event_head


def test_flops_scale_with_batch_and_errors():
    cfg = get_config("tiny")
    assert forward_flops(cfg, 6)["total"] == 3 * forward_flops(cfg, 2)["total"]
    assert train_flops(cfg, 2) == 3 * forward_flops(cfg, 2)["total"]
    with pytest.raises(ValueError, match="batch_size"):
        forward_flops(cfg, 0)
