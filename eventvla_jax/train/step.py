"""One jitted, data-parallel training step over a Flax NNX model (openpi-style).

The carried state is ``(graphdef, TrainState)``: ``nnx.split(model, trainable, ...)`` gives a
static ``graphdef`` (closed over by the jitted step) and two pytrees of arrays -- the
trainable parameters and everything else (frozen parameters, buffers, RNG state).  Inside
the step the model is rebuilt with ``nnx.merge``, the loss is differentiated with respect to
the trainable parameters only (``jax.value_and_grad`` on the trainable ``nnx.State``), the
optax update is applied to them, and the model's non-trainable state is split off again
(so modules that update buffers keep working).  Frozen parameters pass through untouched
and are bit-identical after a step.

Data parallelism: ``Mesh(devices, ("data",))``; the batch is sharded on its leading axis
(``NamedSharding(mesh, P("data"))``) and the train state is replicated
(``NamedSharding(mesh, P())``), so XLA inserts the gradient all-reduce.  The same code runs
on one device (a 1-device mesh) and on N.

Non-finite steps: the step computes a ``finite`` flag (loss, every metric and the gradient
norm finite) and, when it is False, returns the *input* state unchanged (``lax.cond``), so a
NaN never reaches the parameters even though the input buffers are donated.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

Array = jax.Array
LossFn = Callable[..., tuple[Array, dict[str, Array]]]

DATA_AXIS = "data"


@flax.struct.dataclass
class TrainState:
    """Everything a training step carries (a pytree of arrays; the graphdef lives outside).

    step: ``()`` int32, optimiser steps done so far (also the index of the next batch);
    params: ``nnx.State`` of the trainable parameters (float32 master weights);
    rest: ``nnx.State`` of the rest of the model (frozen parameters, buffers, RNG counters);
    opt_state: optax state of ``params``;
    rng: typed PRNG key ``()``; the step key is ``fold_in(rng, step)``.
    """

    step: Array
    params: Any
    rest: Any
    opt_state: Any
    rng: Array


# ------------------------------------------------------------------------------------------
# mesh and shardings
# ------------------------------------------------------------------------------------------

def make_mesh(devices=None) -> Mesh:
    """1-D data-parallel mesh ``("data",)`` over ``devices`` (default: all visible devices)."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("make_mesh needs at least one device, got none")
    return Mesh(np.asarray(devs, dtype=object), (DATA_AXIS,))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """Every device holds a full copy (params, optimiser state, metrics)."""
    return NamedSharding(mesh, P())


def data_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over the ``data`` mesh axis."""
    return NamedSharding(mesh, P(DATA_AXIS))


def shard_batch(batch: Any, mesh: Mesh) -> Any:
    """Place a host/device batch pytree on ``mesh``, split along the leading axis.

    Every leaf must have a leading batch axis divisible by the number of devices
    (``None`` leaves are kept as they are).
    """
    n = mesh.devices.size
    leaves, _ = jax.tree_util.tree_flatten_with_path(batch)
    if not leaves:
        raise ValueError("shard_batch got a batch with no array leaves")
    sizes = set()
    for path, x in leaves:
        shape = np.shape(x)
        name = jax.tree_util.keystr(path) or "<batch>"
        if len(shape) == 0:
            raise ValueError(f"batch leaf {name} is a scalar; every leaf needs a leading batch axis")
        if shape[0] % n:
            raise ValueError(f"batch leaf {name} has leading size {shape[0]}, which is not divisible by the "
                             f"{n} devices of the data mesh; use a batch size that is a multiple of {n}")
        sizes.add(shape[0])
    if len(sizes) != 1:
        raise ValueError(f"batch leaves disagree on the batch size: {sorted(sizes)}")
    return jax.device_put(batch, data_sharding(mesh))


# ------------------------------------------------------------------------------------------
# state
# ------------------------------------------------------------------------------------------

def split_model(model: nnx.Module, trainable_filter) -> tuple[nnx.GraphDef, nnx.State, nnx.State]:
    """``nnx.split(model, trainable_filter, ...)`` -> ``(graphdef, trainable, rest)``."""
    return nnx.split(model, trainable_filter, ...)


def merge_model(graphdef: nnx.GraphDef, state: TrainState) -> nnx.Module:
    """A model rebuilt from ``state`` (shares its arrays; do not keep it across a donated step)."""
    return nnx.merge(graphdef, state.params, state.rest)


def _check_trainable(params) -> None:
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    if not leaves:
        raise ValueError("trainable_filter selects no parameters of the model; check the filter / stage")
    for path, x in leaves:
        dt = jnp.result_type(x)
        if dt != jnp.float32:
            raise ValueError(f"trainable parameter {jax.tree_util.keystr(path)} has dtype {dt}; master weights must "
                             "be float32 (use param_dtype='float32', and dtype='bfloat16' for bf16 compute)")


def init_train_state(model: nnx.Module, tx: optax.GradientTransformation, trainable_filter, rng: Array,
                     mesh: Optional[Mesh] = None) -> tuple[nnx.GraphDef, TrainState]:
    """Split ``model`` and build the initial, replicated :class:`TrainState` (step 0).

    The arrays are copied, so donating the state in the train step never invalidates
    ``model``.  ``rng`` is a typed key (``jax.random.key``) or raw ``uint32 (2,)`` key data.
    """
    mesh = make_mesh() if mesh is None else mesh
    graphdef, params, rest = split_model(model, trainable_filter)
    _check_trainable(params)
    rng = jnp.asarray(rng)
    if not jax.dtypes.issubdtype(rng.dtype, jax.dtypes.prng_key):
        rng = jax.random.wrap_key_data(rng.astype(jnp.uint32))
    params = jax.tree.map(jnp.copy, params)
    rest = jax.tree.map(jnp.copy, rest)
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params, rest=rest, opt_state=tx.init(params), rng=rng)
    return graphdef, jax.device_put(state, replicated_sharding(mesh))


# ------------------------------------------------------------------------------------------
# the step
# ------------------------------------------------------------------------------------------

def global_norm(tree) -> Array:
    """``sqrt(sum of squares)`` over every leaf of ``tree`` (float32 scalar)."""
    sq = [jnp.sum(jnp.square(x.astype(jnp.float32))) for x in jax.tree.leaves(tree)]
    return jnp.sqrt(sum(sq)) if sq else jnp.float32(0.0)


def _all_finite(tree) -> Array:
    flags = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(flags)) if flags else jnp.array(True)


def make_train_step(graphdef: nnx.GraphDef, loss_fn: LossFn, tx: optax.GradientTransformation, trainable_filter,
                    mesh: Optional[Mesh] = None, *, lr_fn: Optional[Callable[[Array], Array]] = None,
                    with_key: bool = False, donate: bool = True) -> Callable[[TrainState, Any], tuple[TrainState, dict]]:
    """The jitted ``step(state, batch) -> (new_state, metrics)``.

    ``loss_fn(model, batch, step)`` (or ``loss_fn(model, batch, step, key)`` with
    ``with_key=True``; ``key = fold_in(state.rng, step)``) returns ``(loss, metrics)``, a
    scalar and a dict of scalars.  ``metrics`` of the step: the loss_fn's metrics plus
    ``loss``, ``grad_norm`` (global norm before clipping), ``lr`` (if ``lr_fn``) and
    ``finite`` (bool; when False the returned state is the input state).  The state is
    donated (``donate=True``): do not use the input state after the call.
    """
    mesh = make_mesh() if mesh is None else mesh
    repl = replicated_sharding(mesh)

    def step_fn(state: TrainState, batch):
        key = jax.random.fold_in(state.rng, state.step)
        # nnx.merge reuses the State's Variable objects and the forward pass may update them in
        # place; keep an untouched copy of the input state for the non-finite branch.
        old_state = jax.tree.map(lambda x: x, state)
        model = nnx.merge(graphdef, state.params, state.rest)

        def objective(model):
            args = (model, batch, state.step, key) if with_key else (model, batch, state.step)
            loss, metrics = loss_fn(*args)
            loss = jnp.asarray(loss)
            if loss.shape != ():
                raise ValueError(f"loss_fn must return a scalar loss, got shape {loss.shape}")
            if not isinstance(metrics, dict):
                raise ValueError(f"loss_fn must return (loss, dict of scalars), got {type(metrics).__name__}")
            for k, v in metrics.items():
                if jnp.shape(v) != ():
                    raise ValueError(f"metric {k!r} must be a scalar, got shape {jnp.shape(v)}")
            return loss.astype(jnp.float32), metrics

        grad_fn = nnx.value_and_grad(objective, argnums=nnx.DiffState(0, trainable_filter), has_aux=True)
        (loss, metrics), grads = grad_fn(model)
        # The forward pass may have updated buffers / RNG counters in place: split them off again.
        _, _, new_rest = nnx.split(model, trainable_filter, ...)
        grad_norm = global_norm(grads)
        updates, new_opt = tx.update(grads, state.opt_state, state.params)
        new_params = optax.apply_updates(state.params, updates)
        out = {k: jnp.asarray(v, jnp.float32) if jnp.issubdtype(jnp.asarray(v).dtype, jnp.number) else v
               for k, v in metrics.items()}
        out["loss"] = loss
        out["grad_norm"] = grad_norm
        if lr_fn is not None:
            out["lr"] = jnp.asarray(lr_fn(state.step), jnp.float32)
        finite = _all_finite(out)
        out["finite"] = finite
        new_state = TrainState(step=state.step + 1, params=new_params, rest=new_rest, opt_state=new_opt,
                               rng=state.rng)
        new_state = jax.lax.cond(finite, lambda: new_state, lambda: old_state)
        return new_state, out

    return jax.jit(step_fn, in_shardings=(repl, data_sharding(mesh)), out_shardings=(repl, repl),
                   donate_argnums=(0,) if donate else ())
