"""``base`` (~100 M parameters, 128x128 images, LoRA rank 32): 1-8 GPUs (data parallel).

Same recipe as ``small`` (see configs/small.py) with a longer stage-1 pretraining.
"""

from eventvla_jax.model import get_config
from eventvla_jax.train.optim import TrainConfig
from eventvla_jax.train.stages import ExperimentConfig

_PAIRS = 8192
_EPOCHS = 50

CONFIG = ExperimentConfig(
    name="base",
    policy=get_config("base"),
    pretrain=TrainConfig(lr=3e-4, warmup_steps=2000, decay_step=80_000, num_steps=100_000, batch_size=64,
                         save_every=5_000, keep=3, log_every=100),
    distill=TrainConfig(lr=5e-5, decay_step=0, batch_size=32, num_steps=_EPOCHS * int(0.8 * _PAIRS) // 32,
                        save_every=1_000, keep=3, log_every=100, eval_every=1_000),
    train=TrainConfig(lr=5e-5, decay_step=50_000, num_steps=140_000, batch_size=64, save_every=5_000, keep=3,
                      log_every=100),
    distill_pairs=_PAIRS,
)
