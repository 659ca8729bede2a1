"""``tiny``: the CPU config (32x32 images, width 64, LoRA rank 4; every stage in about a minute).

Learning rates are higher than the paper's 5e-5 because every stage starts from (nearly)
random weights on a tiny model and runs a few dozen steps; batch 8.
"""

from eventvla_jax.model import get_config
from eventvla_jax.train.optim import TrainConfig
from eventvla_jax.train.stages import ExperimentConfig

_common = dict(batch_size=8, weight_decay=0.01, clip_norm=1.0, keep=2, log_every=10, seed=0)

CONFIG = ExperimentConfig(
    name="tiny",
    policy=get_config("tiny"),
    pretrain=TrainConfig(lr=1e-3, num_steps=40, decay_step=30, save_every=20, **_common),
    distill=TrainConfig(lr=1e-3, num_steps=40, decay_step=30, save_every=20, eval_every=20, **_common),
    train=TrainConfig(lr=1e-3, num_steps=40, decay_step=30, save_every=20, **_common),
    distill_pairs=80,
)
