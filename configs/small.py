"""``small`` (~25 M parameters, 128x128 images, LoRA rank 32): one GPU.

Stage 1 pretrains the backbone from scratch (no OpenVLA weights here), hence its higher
learning rate; stage 2 follows App. A.2 (batch 32, lr 5e-5, weight decay 0.01, 50 epochs of
the 80 % training split); stage 3 follows App. "Implementation Details" (AdamW 5e-5,
x0.1 after 50k steps, weight decay 0.01, batch 64, 140k steps).
"""

from eventvla_jax.model import get_config
from eventvla_jax.train.optim import TrainConfig
from eventvla_jax.train.stages import ExperimentConfig

_PAIRS = 4096
_EPOCHS = 50

CONFIG = ExperimentConfig(
    name="small",
    policy=get_config("small"),
    pretrain=TrainConfig(lr=3e-4, warmup_steps=1000, decay_step=40_000, num_steps=50_000, batch_size=64,
                         save_every=5_000, keep=3, log_every=100),
    distill=TrainConfig(lr=5e-5, decay_step=0, batch_size=32, num_steps=_EPOCHS * int(0.8 * _PAIRS) // 32,
                        save_every=1_000, keep=3, log_every=100, eval_every=1_000),
    train=TrainConfig(lr=5e-5, decay_step=50_000, num_steps=140_000, batch_size=64, save_every=5_000, keep=3,
                      log_every=100),
    distill_pairs=_PAIRS,
)
