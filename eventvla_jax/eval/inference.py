"""Fast policy inference from Python, the rollout-style in-scan timer and an HLO kernel counter.

* :func:`make_policy_fn` -- a real-robot loop calls the policy from Python once per replanning
  step.  ``jax.jit(f)(params, batch)`` with ``params`` an ``nnx.State`` pays, every call, the
  Python-side flattening of the state (hundreds of leaves, each node of the nested mapping
  visited by Python callbacks).  :class:`PolicyFn` flattens the parameters once
  (``jax.tree.flatten`` -> a list of arrays + treedef) and jits a function of that plain list,
  unflattening inside the traced function, so each call only walks a list and a
  ``register_dataclass`` :class:`~eventvla_jax.model.Batch` in C++.  The traced computation
  is :func:`~eventvla_jax.eval.rollout.policy_actions`, so the outputs are those of the rollout's
  policy call.
* :func:`make_chained_fn` -- the closed-loop rollout inlines the policy call in the episode's
  ``lax.scan``, so a replanning step pays device time only.  The chained function runs the call
  ``n`` times in one ``lax.scan``; iteration ``i + 1`` sees the batch of iteration ``i`` moved by
  :func:`perturb` (by ``gain * mean(actions)``, ``gain`` a runtime argument: zero when timing, so
  every call sees the same batch, but not foldable by XLA, so the calls stay serial and no part
  of the call is hoisted out of the loop).
* :func:`kernel_counts` -- top-level instructions of the ENTRY computation of a compiled HLO
  module (``jitted.lower(...).compile().as_text()``), i.e. roughly one launch each.
"""
from __future__ import annotations

import re
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..model import Batch, EventVLAPolicy, PolicyConfig
from .rollout import policy_actions

__all__ = ["PolicyFn", "make_policy_fn", "check_batch", "perturb", "make_chained_fn", "kernel_counts",
           "hlo_computations", "while_bodies", "ChainedFn"]


# ----------------------------------------------------------------------------- host-side checks


def _shape_dtype(name, x):
    shape, dtype = getattr(x, "shape", None), getattr(x, "dtype", None)
    if shape is None or dtype is None:
        raise ValueError(f"Batch.{name}: expected an array, got {type(x).__name__}")
    return tuple(shape), np.dtype(dtype)


def check_batch(cfg: PolicyConfig, batch: Batch, use_events: bool) -> int:
    """Shapes and dtypes of an inference ``batch`` against ``cfg``; returns the batch size B >= 1.

    Reads no values (no device sync, unlike ``Batch.validate``): rgb ``(B, S, S, 3)`` float32,
    wrist likewise iff ``cfg.use_wrist``, proprio ``(B, proprio_dim)`` float32, tokens ``(B, L)``
    int32 with ``1 <= L <= max_text_len``, token_mask ``(B, L)`` bool, events
    ``(B, history_len, S, S, C_e)`` float32 iff the event pathway is on (``use_events`` and
    ``cfg.has_events``), else None; no training targets.  Raises ValueError.
    """
    if not isinstance(batch, Batch):
        raise ValueError(f"batch must be an eventvla_jax.model.Batch, got {type(batch).__name__}")
    s = cfg.image_size
    rgb_shape, rgb_dtype = _shape_dtype("rgb", batch.rgb)
    if len(rgb_shape) != 4 or rgb_shape[0] < 1:
        raise ValueError(f"Batch.rgb: expected shape (B >= 1, {s}, {s}, 3), got {rgb_shape}")
    b = rgb_shape[0]

    def check(name, x, want, dtype):
        shape, dt = _shape_dtype(name, x)
        if shape != want:
            raise ValueError(f"Batch.{name}: expected shape {want}, got {shape}")
        if dt != np.dtype(dtype):
            raise ValueError(f"Batch.{name}: expected {np.dtype(dtype).name}, got {dt.name}")

    check("rgb", batch.rgb, (b, s, s, 3), np.float32)
    if cfg.use_wrist:
        if batch.wrist is None:
            raise ValueError("Batch.wrist: cfg.use_wrist=True but wrist is None")
        check("wrist", batch.wrist, (b, s, s, 3), np.float32)
    elif batch.wrist is not None:
        raise ValueError("Batch.wrist: given, but cfg.use_wrist=False")
    check("proprio", batch.proprio, (b, cfg.proprio_dim), np.float32)
    tok_shape, _ = _shape_dtype("tokens", batch.tokens)
    if len(tok_shape) != 2 or not 1 <= tok_shape[1] <= cfg.max_text_len:
        raise ValueError(f"Batch.tokens: expected shape (B={b}, L) with 1 <= L <= max_text_len={cfg.max_text_len}, "
                         f"got {tok_shape}")
    check("tokens", batch.tokens, (b, tok_shape[1]), np.int32)
    check("token_mask", batch.token_mask, (b, tok_shape[1]), np.bool_)
    if use_events and cfg.has_events:
        if batch.events is None:
            raise ValueError(f"Batch.events: required by fusion={cfg.fusion!r} with use_events=True, got None")
        check("events", batch.events, (b, cfg.history_len, s, s, cfg.event_channels), np.float32)
    elif batch.events is not None:
        raise ValueError(f"Batch.events: given, but the event pathway is off (fusion={cfg.fusion!r}, "
                         f"use_events={use_events}); pass events=None")
    for name in ("actions", "future_prei"):
        if getattr(batch, name) is not None:
            raise ValueError(f"Batch.{name}: training targets are not inputs of the policy call; pass None")
    return b


def _split(model, use_events):
    if not isinstance(model, EventVLAPolicy):
        raise ValueError(f"model must be an EventVLAPolicy, got {type(model).__name__}")
    if not isinstance(use_events, bool):
        raise ValueError(f"use_events must be a bool, got {use_events!r}")
    graphdef, state = nnx.split(model)
    leaves, treedef = jax.tree.flatten(state)
    return graphdef, leaves, treedef


# ----------------------------------------------------------------------------- fast host dispatch


class PolicyFn:
    """``fn(batch) -> (B, K, 7) float32`` actions of a policy, with the parameters pre-flattened.

    Built by :func:`make_policy_fn`.  ``fn.jitted(leaves, batch)`` is the jitted function of the
    flat parameter list ``fn.leaves`` (treedef ``fn.treedef``); ``fn(batch)`` checks ``batch`` with
    :func:`check_batch` (ValueError) and calls it.  ``fn.lower(batch)`` lowers it (for HLO text).
    """

    def __init__(self, model: EventVLAPolicy, use_events: bool):
        graphdef, self.leaves, self.treedef = _split(model, use_events)
        self.cfg, self.use_events = model.cfg, use_events
        treedef = self.treedef

        def act(leaves, batch):
            return policy_actions(graphdef, jax.tree.unflatten(treedef, leaves), batch, use_events)

        self.jitted = jax.jit(act)

    def __call__(self, batch: Batch) -> jax.Array:
        check_batch(self.cfg, batch, self.use_events)
        return self.jitted(self.leaves, batch)

    def lower(self, batch: Batch):
        check_batch(self.cfg, batch, self.use_events)
        return self.jitted.lower(self.leaves, batch)


def make_policy_fn(model: EventVLAPolicy, use_events: bool) -> PolicyFn:
    """Fast-dispatch policy call for a Python control loop: ``fn(batch) -> (B, K, 7) float32``.

    ``model``: an :class:`EventVLAPolicy` (its current parameters are captured, flattened once);
    ``use_events``: Python bool, the event pathway switch of
    :func:`~eventvla_jax.eval.rollout.policy_actions` (whose outputs ``fn`` reproduces).  ``batch``:
    a :class:`~eventvla_jax.model.Batch` of float32 observations laid out as in the rollout
    (see :func:`check_batch`; mismatches raise ValueError before anything is traced).  The result is
    asynchronous (``jax.block_until_ready`` it, or read it, to wait).  For deployment pass
    ``eventvla_jax.model.merge_lora(model)``: the LoRA adapters folded into the kernels, fewer kernels.
    """
    return PolicyFn(model, use_events)


# ----------------------------------------------------------------------------- in-scan (rollout-style) timing


def perturb(batch: Batch, actions: jax.Array, gain: jax.Array) -> Batch:
    """The input of the next chained call: every field moved by ``d[b] = gain * mean(actions[b])``.

    rgb, wrist, proprio, events: ``x + d[b]``; tokens and token_mask: rolled together by one
    position along L where ``d[b] != 0``.  actions ``(B, K, 7)`` float32; gain: float32 scalar.
    With ``gain == 0`` and finite actions the batch is unchanged (``x + 0.0 == x``, no roll), but a
    traced ``gain`` makes every input depend on the previous call, so XLA can neither fold the
    chain nor hoist any part of the call out of the loop."""
    d = gain * jnp.mean(actions.astype(jnp.float32), axis=(1, 2))  # (B,)
    moved = d != 0.0

    def add(x):
        return None if x is None else x + d.reshape((-1,) + (1,) * (x.ndim - 1)).astype(x.dtype)

    def roll(x):
        return jnp.where(moved[:, None], jnp.roll(x, 1, axis=1), x)

    return batch.replace(rgb=add(batch.rgb), wrist=add(batch.wrist), proprio=add(batch.proprio),
                         events=add(batch.events), tokens=roll(batch.tokens), token_mask=roll(batch.token_mask))


class ChainedFn:
    """``fn(batch, gain=0.0) -> (actions (B, K, 7) of the last call, final batch, calls int32)``.

    Built by :func:`make_chained_fn`: ``n`` policy calls in one jitted ``lax.scan``, call ``i + 1``
    on ``perturb(batch_i, actions_i, gain)``; ``calls`` counts the executed iterations.  The
    parameters pass an ``optimization_barrier`` with the carried batch in every iteration, so
    their per-call work (casts, LoRA merges) stays in the loop body as in a stand-alone call.
    ``fn.jitted(leaves, batch, gain)`` / ``fn.lower(batch)`` as for :class:`PolicyFn`.
    """

    def __init__(self, model: EventVLAPolicy, use_events: bool, n: int):
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ValueError(f"n must be an int >= 1, got {n!r}")
        graphdef, self.leaves, self.treedef = _split(model, use_events)
        self.cfg, self.use_events, self.n = model.cfg, use_events, n
        treedef = self.treedef

        def chained(leaves, batch, gain):
            out0 = jnp.zeros((batch.rgb.shape[0], model.cfg.chunk_len, model.cfg.action_dim), jnp.float32)

            def body(carry, _):
                b, _, calls = carry
                # Tie the (loop-invariant) parameters to the carried batch: otherwise XLA hoists the
                # parameter-only work of the call (e.g. bf16 casts of the weights) out of the loop.
                lv, b = jax.lax.optimization_barrier((leaves, b))
                acts = policy_actions(graphdef, jax.tree.unflatten(treedef, lv), b, use_events)
                return (perturb(b, acts, gain), acts, calls + 1), None

            (b, acts, calls), _ = jax.lax.scan(body, (batch, out0, jnp.int32(0)), None, length=n)
            return acts, b, calls

        self.jitted = jax.jit(chained)

    def __call__(self, batch: Batch, gain=0.0):
        check_batch(self.cfg, batch, self.use_events)
        return self.jitted(self.leaves, batch, jnp.asarray(gain, jnp.float32))

    def lower(self, batch: Batch, gain=0.0):
        check_batch(self.cfg, batch, self.use_events)
        return self.jitted.lower(self.leaves, batch, jnp.asarray(gain, jnp.float32))


def make_chained_fn(model: EventVLAPolicy, use_events: bool, n: int) -> ChainedFn:
    """``n`` serially dependent policy calls in one ``lax.scan`` (see :class:`ChainedFn`): the
    wall time of one call of it over ``n`` is the per-call device latency as inside a rollout."""
    return ChainedFn(model, use_events, n)


# ----------------------------------------------------------------------------- HLO kernel count

_NOT_KERNELS = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "partition-id",
                "replica-id", "opt-barrier", "add-dependency"}
_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_CALLEE = re.compile(r"\b(calls|to_apply|body|condition)=%?([\w.\-]+)")


def _opcode(line: str) -> Optional[str]:
    """Opcode of one HLO instruction line (``[ROOT] name = shape opcode(operands), attrs``)."""
    if " = " not in line:
        return None
    rhs = line.split(" = ", 1)[1].lstrip()
    if rhs.startswith("("):  # tuple shape: skip to its matching parenthesis
        depth = 0
        for i, c in enumerate(rhs):
            depth += c == "("
            depth -= c == ")"
            if depth == 0:
                rhs = rhs[i + 1:].lstrip()
                break
    else:
        rhs = rhs.split(" ", 1)[1] if " " in rhs else ""
    m = re.match(r"([\w\-]+)\(", rhs)
    return m.group(1) if m else None


def hlo_computations(hlo_text: str) -> tuple[dict, Optional[str]]:
    """``({name: [instruction lines]}, entry name)`` of an HLO module's text."""
    comps, entry, cur = {}, None, None
    for raw in hlo_text.splitlines():
        line = raw.strip()
        if cur is None:
            m = _HEADER.match(line)
            if m and not line.startswith("HloModule"):
                cur = m.group(2)
                comps[cur] = []
                if m.group(1):
                    entry = cur
        elif line == "}":
            cur = None
        elif line:
            comps[cur].append(line)
    return comps, entry


def kernel_counts(hlo_text: str, computation: Optional[str] = None) -> dict:
    """Kernels of a compiled HLO module: ``{"fusion", "custom_call", "other", "total"}`` ints.

    Counts the top-level instructions of ``computation`` (default: ENTRY) except bookkeeping ones
    (parameter, constant, tuple, get-tuple-element, bitcast, ...); a ``call`` (e.g. an XLA:GPU
    command buffer) is counted through its callee.  A ``while`` / ``conditional`` counts as one
    "other" (its body runs as further launches).  Raises ValueError if the computation is absent."""
    comps, entry = hlo_computations(hlo_text)
    name = entry if computation is None else computation
    if name not in comps:
        raise ValueError(f"computation {name!r} not found in the HLO text (found {sorted(comps)[:8]} ...)")
    out = {"fusion": 0, "custom_call": 0, "other": 0}

    def visit(cname, depth):
        for line in comps[cname]:
            op = _opcode(line)
            if op is None or op in _NOT_KERNELS:
                continue
            if op == "call" and depth < 8:
                callee = dict(_CALLEE.findall(line)).get("to_apply")
                if callee in comps:
                    visit(callee, depth + 1)
                    continue
            key = {"fusion": "fusion", "custom-call": "custom_call"}.get(op, "other")
            out[key] += 1

    visit(name, 0)
    out["total"] = out["fusion"] + out["custom_call"] + out["other"]
    return out


def while_bodies(hlo_text: str) -> list[str]:
    """Names of the body computations of the top-level ``while`` instructions of ENTRY (in order;
    looking through ``call``, e.g. an XLA:GPU command buffer, as :func:`kernel_counts` does)."""
    comps, entry = hlo_computations(hlo_text)
    out = []

    def visit(cname, depth):
        for line in comps.get(cname, []):
            op = _opcode(line)
            callees = dict(_CALLEE.findall(line))
            if op == "while":
                out.append(callees["body"])
            elif op == "call" and depth < 8 and callees.get("to_apply") in comps:
                visit(callees["to_apply"], depth + 1)

    visit(entry, 0)
    return out
