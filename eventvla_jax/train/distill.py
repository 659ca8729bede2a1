"""Stage 2: distilling the event encoder from the frozen RGB encoder (App. A.2).

Loss (paired RGB observation / PREI history, teacher ``z^v``, student ``z^e``, ``(B, P, d)``)::

    L = lambda_g (1 - cos(zbar^v, zbar^e)) + lambda_p mean_p (1 - cos(z^v_p, z^e_p)),

``zbar`` the mean over the P patches, averaged over the batch; ``lambda_g = 0.7``,
``lambda_p = 0.3``.  The teacher is the pretrained (stage 1) RGB patch encoder
(``backbone.vision.encode_patches``), the student the event encoder after its projection
W_e (``event_encoder.encode_patches``); the teacher features are ``stop_gradient``-ed.

Validation metrics (App. A.2, "Distillation evaluation metrics"), pure ``jnp`` over
``(N, P, d)`` features, fractions in [0, 1] (the paper's tables print percentages):

* :func:`patch_mse` -- ``1/(N P) sum_{n,p} ||z^v_{n,p} - z^e_{n,p}||_2^2`` (squared norm summed over d);
* :func:`retrieval_recall` -- R@k, RGB->Event (RGB queries, event keys) and Event->RGB, over the
  cosine similarities of the globally pooled features;
* :func:`patch_acc_at_k` -- within each sample, is event patch p among the k event patches
  most cosine-similar to RGB patch p;
* :func:`linear_cka` -- ``||X^T Y||_F^2 / sqrt(||X^T X||_F^2 ||Y^T Y||_F^2)`` with X, Y the
  column-centred ``(N P, d)`` RGB / event patch-feature matrices.

Top-k membership counts the keys *strictly* more similar than the correct one
(``i in TopK(s, k)  <=>  #{j : s_j > s_i} < k``), so exact ties count as hits.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Iterable

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

Array = jax.Array

LAMBDA_G = 0.7
LAMBDA_P = 0.3


def _check_pair(name: str, zv, ze) -> None:
    if jnp.ndim(zv) != 3 or jnp.shape(zv) != jnp.shape(ze):
        raise ValueError(f"{name}: expected teacher and student features of equal shape (N, P, d), got "
                         f"{jnp.shape(zv)} and {jnp.shape(ze)}")


def cosine(a: Array, b: Array, eps: float = 1e-8) -> Array:
    """Cosine similarity along the last axis (``(..., d), (..., d) -> (...)``), norms floored at ``eps``."""
    a = a.astype(jnp.float32)
    b = b.astype(jnp.float32)
    na = jnp.maximum(jnp.linalg.norm(a, axis=-1), eps)
    nb = jnp.maximum(jnp.linalg.norm(b, axis=-1), eps)
    return jnp.sum(a * b, axis=-1) / (na * nb)


def _unit(x: Array, eps: float = 1e-8) -> Array:
    x = x.astype(jnp.float32)
    return x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), eps)


def distill_loss(z_teacher: Array, z_student: Array, lambda_g: float = LAMBDA_G, lambda_p: float = LAMBDA_P,
                 eps: float = 1e-8) -> tuple[Array, dict[str, Array]]:
    """L_distill of ``(B, P, d)`` teacher / student patch features -> ``(loss, metrics)``.

    metrics: ``loss``, ``l_global`` (mean ``1 - cos`` of the pooled features), ``l_patch``
    (mean ``1 - cos`` over patches), float32 scalars.  The teacher gets no gradient.
    """
    _check_pair("distill_loss", z_teacher, z_student)
    zv = jax.lax.stop_gradient(z_teacher).astype(jnp.float32)
    ze = z_student.astype(jnp.float32)
    l_global = jnp.mean(1.0 - cosine(jnp.mean(zv, axis=1), jnp.mean(ze, axis=1), eps))
    l_patch = jnp.mean(1.0 - cosine(zv, ze, eps))
    loss = jnp.float32(lambda_g) * l_global + jnp.float32(lambda_p) * l_patch
    return loss, {"loss": loss, "l_global": l_global, "l_patch": l_patch}


# ------------------------------------------------------------------------------------------
# evaluation metrics
# ------------------------------------------------------------------------------------------

def patch_mse(zv: Array, ze: Array) -> Array:
    """``1/(N P) sum_{n,p} ||zv_{n,p} - ze_{n,p}||^2`` for ``(N, P, d)`` features (float32 scalar)."""
    _check_pair("patch_mse", zv, ze)
    d = zv.astype(jnp.float32) - ze.astype(jnp.float32)
    return jnp.mean(jnp.sum(d * d, axis=-1))


def _topk_hit(sim: Array, k: int) -> Array:
    """``sim (..., Q, K)`` with the correct key of query i at column i -> ``(..., Q)`` bool hits."""
    correct = jnp.diagonal(sim, axis1=-2, axis2=-1)[..., None]
    return jnp.sum(sim > correct, axis=-1) < k


def retrieval_recall(zv: Array, ze: Array, k: int = 1) -> tuple[Array, Array]:
    """R@k of cross-modal retrieval on globally pooled ``(N, P, d)`` features -> ``(rgb->event, event->rgb)``.

    ``S_ij = cos(zbar^v_i, zbar^e_j)``; RGB->Event ranks row i of S, Event->RGB column i.
    """
    _check_pair("retrieval_recall", zv, ze)
    if k < 1:
        raise ValueError(f"retrieval_recall: k must be >= 1, got {k}")
    gv = _unit(jnp.mean(zv.astype(jnp.float32), axis=1))
    ge = _unit(jnp.mean(ze.astype(jnp.float32), axis=1))
    s = gv @ ge.T
    v2e = jnp.mean(_topk_hit(s, k).astype(jnp.float32))
    e2v = jnp.mean(_topk_hit(s.T, k).astype(jnp.float32))
    return v2e, e2v


def patch_acc_at_k(zv: Array, ze: Array, k: int = 5) -> Array:
    """Patch Acc@k: fraction of (n, p) whose event patch p is among the k event patches of
    sample n most cosine-similar to RGB patch p (``(N, P, d)`` features, float32 scalar)."""
    _check_pair("patch_acc_at_k", zv, ze)
    if k < 1:
        raise ValueError(f"patch_acc_at_k: k must be >= 1, got {k}")
    c = jnp.einsum("npd,nqd->npq", _unit(zv), _unit(ze))
    return jnp.mean(_topk_hit(c, k).astype(jnp.float32))


def linear_cka(zv: Array, ze: Array) -> Array:
    """Linear CKA between the column-centred ``(N P, d)`` RGB and event patch matrices (float32 scalar)."""
    _check_pair("linear_cka", zv, ze)
    d = zv.shape[-1]
    x = zv.reshape(-1, d).astype(jnp.float32)
    y = ze.reshape(-1, ze.shape[-1]).astype(jnp.float32)
    x = x - jnp.mean(x, axis=0, keepdims=True)
    y = y - jnp.mean(y, axis=0, keepdims=True)
    xy = jnp.sum((x.T @ y) ** 2)
    xx = jnp.sum((x.T @ x) ** 2)
    yy = jnp.sum((y.T @ y) ** 2)
    return xy / jnp.sqrt(xx * yy)


def distill_metrics(zv: Array, ze: Array, retrieval_k: int = 1, patch_k: int = 5) -> dict[str, Array]:
    """All four App. A.2 metrics: ``mse_patch``, ``r1_rgb2event``, ``r1_event2rgb``
    (``r{k}_...`` for other ``retrieval_k``), ``patch_acc{patch_k}``, ``cka``."""
    v2e, e2v = retrieval_recall(zv, ze, retrieval_k)
    return {
        "mse_patch": patch_mse(zv, ze),
        f"r{retrieval_k}_rgb2event": v2e,
        f"r{retrieval_k}_event2rgb": e2v,
        f"patch_acc{patch_k}": patch_acc_at_k(zv, ze, patch_k),
        "cka": linear_cka(zv, ze),
    }


# ------------------------------------------------------------------------------------------
# data split and the policy-side glue
# ------------------------------------------------------------------------------------------

def train_val_split(n: int, seed: int, val_fraction: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic ``(train_idx, val_idx)`` (sorted int arrays) of ``n`` pairs, 8:2 by default.

    The split is a ``jax.random.permutation`` of ``range(n)`` under ``key(seed)``;
    ``round(n * val_fraction)`` (at least 1) pairs go to validation.
    """
    if not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"train_val_split needs n >= 2 pairs, got {n!r}")
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in (0, 1), got {val_fraction}")
    n_val = min(max(1, int(round(n * val_fraction))), n - 1)
    perm = np.asarray(jax.random.permutation(jax.random.key(seed), int(n)))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def teacher_features(model, batch) -> Array:
    """Frozen RGB teacher ``Phi_T``: the policy's RGB patch encoder on the event camera's view -> ``(B, P, width)``:
    ``batch.rgb`` (agentview), or ``batch.wrist`` when the events come from the wrist (``cfg.event_camera``)."""
    cfg = getattr(model, "cfg", None)
    view = batch.rgb
    if getattr(cfg, "event_camera", "agentview") == "wrist":
        if batch.wrist is None:
            raise ValueError("event_camera='wrist': distillation needs the wrist view in the batch (use_wrist=True)")
        view = batch.wrist
    return jax.lax.stop_gradient(model.backbone.vision.encode_patches(view))


def student_features(model, batch) -> Array:
    """Event encoder + W_e on ``batch.events (B, T_h, H, W, C_e)`` -> ``(B, P, width)``."""
    if getattr(model, "event_encoder", None) is None:
        raise ValueError("distillation needs a model with an event encoder (fusion != 'none')")
    return model.event_encoder.encode_patches(batch.events, True)


def make_distill_loss_fn(teacher_fn: Callable = teacher_features, student_fn: Callable = student_features,
                         lambda_g: float = LAMBDA_G, lambda_p: float = LAMBDA_P) -> Callable:
    """``loss_fn(model, batch, step) -> (loss, metrics)`` of stage 2 for :func:`eventvla_jax.train.loop.train`."""

    def loss_fn(model, batch, step):
        del step
        return distill_loss(teacher_fn(model, batch), student_fn(model, batch), lambda_g, lambda_p)

    return loss_fn


def make_distill_eval_fn(batches: Iterable[Any] | Callable[[], Iterable[Any]], teacher_fn: Callable = teacher_features,
                         student_fn: Callable = student_features, retrieval_k: int = 1,
                         patch_k: int = 5) -> Callable[[Any, int], dict[str, float]]:
    """``eval_fn(model, step) -> dict`` of :func:`distill_metrics` (plus the loss terms) over the
    validation ``batches`` (a list, or a zero-argument callable returning an iterable), with
    features of all batches concatenated before the metrics are computed."""

    @functools.partial(jax.jit, static_argnums=0)
    def features(graphdef, state, batch):
        model = nnx.merge(graphdef, state)
        return teacher_fn(model, batch), student_fn(model, batch)

    def eval_fn(model, step) -> dict[str, float]:
        del step
        graphdef, state = nnx.split(model)
        pairs = [features(graphdef, state, b) for b in (batches() if callable(batches) else batches)]
        if not pairs:
            raise ValueError("make_distill_eval_fn: the validation batches are empty")
        zv = jnp.concatenate([p[0] for p in pairs])
        ze = jnp.concatenate([p[1] for p in pairs])
        out = dict(distill_metrics(zv, ze, retrieval_k, patch_k))
        loss, terms = distill_loss(zv, ze)
        out.update(loss=loss, l_global=terms["l_global"], l_patch=terms["l_patch"])
        return {k: float(v) for k, v in out.items()}

    return eval_fn
