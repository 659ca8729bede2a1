"""``tiny``: the CPU config of the main job (32x32 images, width 64, LoRA rank 4).

Learning rates are higher than the paper's 5e-5 because every stage starts from (nearly) random
weights on a tiny model; batch 32.  Random shifts of up to 2 px in every stage, and in stage 3
LIBERO-Cross low-light RGB on half the samples (``low_light_prob``, a documented deviation from
the paper's clean-RGB training: ``eventvla_jax/train/augment.py``), for every method alike.
"""

from eventvla_jax.model import get_config
from eventvla_jax.train.optim import TrainConfig
from eventvla_jax.train.stages import ExperimentConfig

_common = dict(batch_size=32, weight_decay=0.01, clip_norm=1.0, keep=2, log_every=100, seed=0, shift_px=2)

CONFIG = ExperimentConfig(
    name="tiny",
    policy=get_config("tiny"),
    pretrain=TrainConfig(lr=1e-3, num_steps=1500, decay_step=1200, save_every=250, **_common),
    distill=TrainConfig(lr=1e-3, num_steps=300, decay_step=250, save_every=100, eval_every=0, **_common),
    train=TrainConfig(lr=1e-3, num_steps=1000, decay_step=800, save_every=250, low_light_prob=0.5, **_common),
    distill_pairs=80,
)
