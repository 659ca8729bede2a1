"""Experiment presets: a policy config and the three training stages' settings (``configs.get("tiny")`` ->
:class:`~eventvla_jax.train.stages.ExperimentConfig`).  The model sizes they use are the policy presets of
:data:`eventvla_jax.model.config.SIZES`.

* ``tiny``  -- CPU (32x32 images, width 64, LoRA rank 4).  Learning rates are higher than the paper's 5e-5
  because every stage starts from (nearly) random weights on a tiny model; batch 32.  Random shifts of up
  to 2 px in every stage, and in stage 3 LIBERO-Cross low-light RGB on half the samples (``low_light_prob``,
  a documented deviation from the paper's clean-RGB training: ``eventvla_jax/train/augment.py``), for every
  method alike.
* ``small`` -- one GPU (~25 M parameters, 128x128 images, LoRA rank 32).  Stage 1 pretrains the backbone from
  scratch (no OpenVLA weights here), hence its higher learning rate; stage 2 follows App. A.2 (batch 32,
  lr 5e-5, weight decay 0.01, 50 epochs of the 80 % training split); stage 3 follows App. "Implementation
  Details" (AdamW 5e-5, x0.1 after 50k steps, weight decay 0.01, batch 64, 140k steps).
* ``paper`` -- the paper's protocol on the ``base`` model (~100 M parameters, 128x128, LoRA rank 32; 1-8 GPUs,
  data parallel): the ``small`` recipe with a longer stage-1 pretraining and twice the distillation pairs.
"""
from eventvla_jax.model import get_config
from eventvla_jax.train.optim import TrainConfig
from eventvla_jax.train.stages import ExperimentConfig

_tiny = dict(batch_size=32, weight_decay=0.01, clip_norm=1.0, keep=2, log_every=100, seed=0, shift_px=2)
_EPOCHS = 50  # stage 2: epochs of the 80 % training split of the distillation pairs


def _distill(pairs: int) -> TrainConfig:
    return TrainConfig(lr=5e-5, decay_step=0, batch_size=32, num_steps=_EPOCHS * int(0.8 * pairs) // 32,
                       save_every=1_000, keep=3, log_every=100, eval_every=1_000)


_STAGE3 = TrainConfig(lr=5e-5, decay_step=50_000, num_steps=140_000, batch_size=64, save_every=5_000, keep=3,
                      log_every=100)

PRESETS = {
    "tiny": ExperimentConfig(
        name="tiny",
        policy=get_config("tiny"),
        pretrain=TrainConfig(lr=1e-3, num_steps=1500, decay_step=1200, save_every=250, **_tiny),
        distill=TrainConfig(lr=1e-3, num_steps=300, decay_step=250, save_every=100, eval_every=0, **_tiny),
        train=TrainConfig(lr=1e-3, num_steps=1000, decay_step=800, save_every=250, low_light_prob=0.5, **_tiny),
        distill_pairs=80,
    ),
    "small": ExperimentConfig(
        name="small",
        policy=get_config("small"),
        pretrain=TrainConfig(lr=3e-4, warmup_steps=1000, decay_step=40_000, num_steps=50_000, batch_size=64,
                             save_every=5_000, keep=3, log_every=100),
        distill=_distill(4096),
        train=_STAGE3,
        distill_pairs=4096,
    ),
    "paper": ExperimentConfig(
        name="paper",
        policy=get_config("base"),
        pretrain=TrainConfig(lr=3e-4, warmup_steps=2000, decay_step=80_000, num_steps=100_000, batch_size=64,
                             save_every=5_000, keep=3, log_every=100),
        distill=_distill(8192),
        train=_STAGE3,
        distill_pairs=8192,
    ),
}
