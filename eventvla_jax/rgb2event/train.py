"""Training, loading and use of the RGB-to-event simulator (App. C, Eq. 16-17).

* :func:`sim_loss` -- Eq. 17, ``L_sim = l1 * mean|E^ - E| + grad * (mean|dx E^ - dx E| +
  mean|dy E^ - dy E|)`` with first-order forward differences along x and y (``lambda_1 =
  1.0``, ``lambda_grad = 0.2``).  The PREI and time-surface networks are trained together
  on ``L_sim(prei) + L_sim(ts)``; their parameters are disjoint, so this is the sum of two
  independent objectives (only the global-norm gradient clip couples their step sizes).
* :func:`train_rgb2event` -- trains on the *training* trajectories only, through the
  generic :func:`eventvla_jax.train.loop.train` runner (jitted step, metrics.jsonl, NaN
  guard, orbax checkpoints, resume).  The model sees only ``batch["frames"]`` -- past and
  current RGB frames; no language, robot state, action, task id or success label exists
  in the data.  The simulator config and the split are saved in the checkpoint meta.
* :func:`load_simulator` -- the frozen simulator from a run directory.
* :func:`make_event_source` -- the event-side observation for an environment: the DVS
  emulator + PREI, or the frozen learned simulator (PREI or time surface); the protocol and
  kind names are :mod:`eventvla_jax.events.source` (``EventSource`` / ``EVENT_SOURCES`` are
  re-exported here).
"""
from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..events import DVSConfig, PREIConfig
from ..events.source import DVS_PREI, EVENT_SOURCES, LEARNED_PREI, EventSource, dvs_source
from ..train.checkpoint import CheckpointError, load_params, read_meta
from ..train.loop import TrainResult, train
from ..train.optim import TrainConfig
from .data import DataConfig, RGB2EventData, VideoSource, all_samples, build_dataset, sample_batch, split_ids
from .unet import RGB2EventSim, UNetConfig

__all__ = [
    "RGB2EventConfig",
    "sim_loss",
    "make_loss_fn",
    "new_simulator",
    "train_rgb2event",
    "load_simulator",
    "predict",
    "EventSource",
    "EVENT_SOURCES",
    "make_event_source",
    "evaluate_simulator",
]


@dataclasses.dataclass(frozen=True)
class RGB2EventConfig:
    """A named simulator experiment: data, model, optimiser and the Eq. 17 weights."""

    name: str
    data: DataConfig
    model: UNetConfig
    train: TrainConfig
    lambda_l1: float = 1.0
    lambda_grad: float = 0.2
    model_seed: int = 0

    def __post_init__(self):
        for f, cls in (("data", DataConfig), ("model", UNetConfig), ("train", TrainConfig)):
            if not isinstance(getattr(self, f), cls):
                raise ValueError(f"RGB2EventConfig.{f} must be a {cls.__name__}, got {type(getattr(self, f)).__name__}")
        if self.data.history != self.model.history:
            raise ValueError(f"RGB2EventConfig: data.history ({self.data.history}) must equal model.history "
                             f"({self.model.history})")
        div = 2 ** (self.model.levels - 1)
        if self.data.height % div or self.data.width % div:
            raise ValueError(f"RGB2EventConfig: image {self.data.height}x{self.data.width} must be divisible by "
                             f"2**(levels-1) = {div}")
        for f in ("lambda_l1", "lambda_grad"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v < 0:
                raise ValueError(f"RGB2EventConfig.{f} must be a finite number >= 0, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, d: dict) -> "RGB2EventConfig":
        d = dict(d)
        return cls(data=DataConfig.from_dict(d.pop("data")), model=UNetConfig.from_dict(d.pop("model")),
                   train=TrainConfig.from_dict(d.pop("train")), **d)


# --------------------------------------------------------------------- loss
def _grad_l1(pred, target):
    dxp, dxt = pred[..., :, 1:, :] - pred[..., :, :-1, :], target[..., :, 1:, :] - target[..., :, :-1, :]
    dyp, dyt = pred[..., 1:, :, :] - pred[..., :-1, :, :], target[..., 1:, :, :] - target[..., :-1, :, :]
    return jnp.mean(jnp.abs(dxp - dxt)) + jnp.mean(jnp.abs(dyp - dyt))


def sim_loss(pred, target, lambda_l1: float = 1.0, lambda_grad: float = 0.2) -> tuple[jax.Array, dict]:
    """Eq. 17 on (B, H, W, C) maps: ``(loss, {"l1": .., "grad": ..})`` (scalars, float32)."""
    if tuple(pred.shape) != tuple(target.shape) or pred.ndim != 4:
        raise ValueError(f"pred and target must both be (B, H, W, C), got {tuple(pred.shape)} and "
                         f"{tuple(target.shape)}")
    l1 = jnp.mean(jnp.abs(pred - target))
    g = _grad_l1(pred, target)
    return lambda_l1 * l1 + lambda_grad * g, {"l1": l1, "grad": g}


def make_loss_fn(cfg: RGB2EventConfig):
    """``loss_fn(model, batch, step) -> (loss, metrics)`` for :func:`~eventvla_jax.train.step.make_train_step`.

    Only ``batch["frames"]`` goes into the model; ``batch["prei"]`` / ``batch["ts"]`` are the targets."""

    def loss_fn(model, batch, step):
        out = model(batch["frames"])
        lp, mp = sim_loss(out["prei"], batch["prei"], cfg.lambda_l1, cfg.lambda_grad)
        lt, mt = sim_loss(out["ts"], batch["ts"], cfg.lambda_l1, cfg.lambda_grad)
        return lp + lt, {"loss_prei": lp, "loss_ts": lt, "l1_prei": mp["l1"], "l1_ts": mt["l1"]}

    return loss_fn


# -------------------------------------------------------------------- train
def new_simulator(cfg: RGB2EventConfig) -> RGB2EventSim:
    """A freshly initialised simulator (seed ``cfg.model_seed``)."""
    return RGB2EventSim(cfg.model, rngs=nnx.Rngs(cfg.model_seed))


def _meta(cfg: RGB2EventConfig, n_dropped: int) -> dict:
    train_ids, held_ids = split_ids(cfg.data)
    return {"stage": "rgb2event", "experiment": cfg.name, "rgb2event_config": cfg.to_dict(),
            "split": {"train": list(train_ids), "heldout": list(held_ids)}, "n_dropped_events": int(n_dropped)}


def train_rgb2event(cfg: RGB2EventConfig, run_dir: str | os.PathLike, *, source: Optional[VideoSource] = None,
                    data: Optional[RGB2EventData] = None, resume: bool = False, steps: Optional[int] = None,
                    progress: bool = True) -> TrainResult:
    """Train both predictors on the training trajectories of ``cfg.data`` into ``run_dir``.

    ``source``: the video source (default :func:`~eventvla_jax.rgb2event.data.synthetic_source`);
    ``data``: an already built training set (its ``traj_ids`` must be the training ids);
    ``steps``: override ``cfg.train.num_steps``.  Returns the loop's :class:`TrainResult`.
    """
    if not isinstance(cfg, RGB2EventConfig):
        raise ValueError(f"cfg must be a RGB2EventConfig, got {type(cfg).__name__}")
    tcfg = cfg.train if steps is None else cfg.train.replace(num_steps=int(steps))
    train_ids, held_ids = split_ids(cfg.data)
    if data is None:
        data = build_dataset(cfg.data, train_ids, source)
    got = [int(i) for i in np.asarray(data.traj_ids)]
    if set(got) & set(held_ids) or not set(got) <= set(train_ids):
        raise ValueError(f"training data must hold training trajectories {list(train_ids)} only, got ids {got}")
    n_dropped = int(np.sum(np.asarray(data.n_dropped)))
    hist, t_min = cfg.data.history, cfg.data.t_min

    def batches(step, key):
        return sample_batch(data, key, tcfg.batch_size, hist, t_min)

    model = new_simulator(cfg)
    return train(model, make_loss_fn(cfg), batches, tcfg, nnx.Param, run_dir, resume=resume,
                 meta=_meta(cfg, n_dropped), progress=progress, name="rgb2event")


def load_simulator(run_dir: str | os.PathLike, cfg: Optional[RGB2EventConfig] = None,
                   step: Optional[int] = None) -> tuple[RGB2EventSim, RGB2EventConfig, dict]:
    """The trained simulator of ``run_dir`` (latest checkpoint unless ``step``).

    The config is read from the checkpoint meta; if ``cfg`` is given it must match.
    Returns ``(model, cfg, side_car)``.  Raises :class:`CheckpointError`."""
    ckpt_dir = os.path.join(os.path.abspath(os.fspath(run_dir)), "checkpoints")
    side = read_meta(ckpt_dir, step)
    saved = (side.get("meta") or {}).get("rgb2event_config")
    if saved is None:
        raise CheckpointError(f"checkpoint {ckpt_dir}: not an RGB-to-event simulator run (no rgb2event_config)")
    if cfg is not None and saved != cfg.to_dict():
        want = cfg.to_dict()
        diff = sorted(k for k in set(saved) | set(want) if saved.get(k) != want.get(k))
        raise CheckpointError(f"checkpoint {ckpt_dir}: simulator config differs from the given one in {diff}")
    cfg = RGB2EventConfig.from_dict(saved)
    model = new_simulator(cfg)
    side = load_params(ckpt_dir, model, step=step)
    return model, cfg, side


def predict(model: RGB2EventSim, frames) -> dict:
    """Batched inference: (B, history, H, W, 3) -> {"prei": (B, H, W, 3), "ts": (B, H, W, 2)} (jitted)."""
    graphdef, state = nnx.split(model)
    return _predict_jit(graphdef, state, jnp.asarray(frames, jnp.float32))


_predict_jit = jax.jit(lambda g, s, f: nnx.merge(g, s)(f), static_argnums=0)


# -------------------------------------------------------------- event source
def make_event_source(kind: str, *, model: Optional[RGB2EventSim] = None, dvs_cfg: Optional[DVSConfig] = None,
                      prei_cfg: Optional[PREIConfig] = None) -> EventSource:
    """The event source ``kind`` (:class:`~eventvla_jax.events.source.EventSource`).

    ``dvs_prei``: the DVS emulator + fused PREI (``dvs_cfg``, ``prei_cfg``;
    :func:`~eventvla_jax.events.source.dvs_source`, the env's default event camera).
    ``learned_prei`` / ``learned_ts``: the frozen ``model`` (a trained :class:`RGB2EventSim`,
    e.g. from :func:`load_simulator`); its parameters are copied and closed over as constants,
    so later changes to ``model`` do not leak in."""
    if kind not in EVENT_SOURCES:
        raise ValueError(f"unknown event source {kind!r}; expected one of {list(EVENT_SOURCES)}")
    if kind == DVS_PREI:
        if model is not None:
            raise ValueError("kind='dvs_prei' takes no model (pass dvs_cfg / prei_cfg)")
        return dvs_source(dvs_cfg, prei_cfg)

    if not isinstance(model, RGB2EventSim):
        raise ValueError(f"kind={kind!r} needs model=<trained RGB2EventSim>, got {type(model).__name__}")
    if dvs_cfg is not None or prei_cfg is not None:
        raise ValueError(f"kind={kind!r} takes no dvs_cfg / prei_cfg (the learned simulator replaces the emulator)")
    net = model.prei if kind == LEARNED_PREI else model.ts
    graphdef, state = nnx.split(net)
    state = jax.tree.map(jnp.array, state)  # frozen copy
    hist = model.cfg.history

    def predict_one(frames_hist):
        if tuple(frames_hist.shape[:1]) != (hist,) or frames_hist.ndim != 4:
            raise ValueError(f"frames_hist must have shape ({hist}, H, W, 3), got {tuple(frames_hist.shape)}")
        return nnx.merge(graphdef, state)(frames_hist[None].astype(jnp.float32))[0]

    def init(key, first_frame, t0_us=0):
        del key, t0_us
        return jnp.broadcast_to(jnp.asarray(first_frame, jnp.float32)[None], (hist,) + tuple(first_frame.shape))

    def step(carry, frames, ts_us):
        del ts_us
        buf = jnp.concatenate([carry[1:], jnp.asarray(frames[-1:], jnp.float32)], 0)
        return predict_one(buf), buf

    return EventSource(kind=kind, channels=net.out_channels, history=hist, init=init, step=step,
                       predict=predict_one)


# --------------------------------------------------------------- evaluation
def evaluate_simulator(model: RGB2EventSim, data: RGB2EventData, history: int, t_min: int,
                       batch_size: int = 64) -> dict[str, dict[str, float]]:
    """Table 7 analogue: mean per-sample MAE, RMSE, PSNR, MS-SSIM, Edge-L1 of the predicted
    PREI and time surface against the emulator targets over every sample ``(trajectory,
    t >= t_min)`` of ``data``.  Returns ``{"prei": {metric: value}, "ts": {...}, "zero_prei": ..., "zero_ts":
    ..., "n": {"samples": M}}``; ``zero_*`` score an all-zero prediction (a floor any useful
    simulator must beat: event maps are mostly zero)."""
    from .metrics import METRIC_NAMES, evaluate

    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
    samples = all_samples(data, history, t_min)
    m = int(samples["t"].shape[0])
    names = ("prei", "ts", "zero_prei", "zero_ts")
    sums = {rep: {k: 0.0 for k in METRIC_NAMES} for rep in names}
    for i in range(0, m, batch_size):
        out = predict(model, samples["frames"][i:i + batch_size])
        for rep in ("prei", "ts"):
            tgt = samples[rep][i:i + batch_size]
            for name, pred in ((rep, out[rep]), ("zero_" + rep, jnp.zeros_like(tgt))):
                vals = evaluate(pred, tgt)
                for k in METRIC_NAMES:
                    sums[name][k] += float(jnp.sum(vals[k]))
    res = {rep: {k: v / m for k, v in d.items()} for rep, d in sums.items()}
    res["n"] = {"samples": float(m)}
    return res
