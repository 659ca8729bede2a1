"""RGB-to-event simulator presets (App. C): ``configs.get("tiny", "rgb2event")`` ->
:class:`~eventvla_jax.rgb2event.RGB2EventConfig`.

* ``tiny``  -- CPU, 32x32, a small U-Net, a few dozen steps (tests and smoke runs).
* ``small`` -- one GPU, 128x128 (the policy's image size), 48 training / 8 held-out
  synthetic trajectories of 2 s (40 control steps, DVS at 500 Hz).
* ``paper`` -- as ``small`` with a wider U-Net, more trajectories and steps.
"""
from __future__ import annotations

from eventvla_jax.events import DVSConfig
from eventvla_jax.rgb2event import DataConfig, RGB2EventConfig, UNetConfig
from eventvla_jax.train.optim import TrainConfig

PRESETS = {
    "tiny": RGB2EventConfig(
        name="tiny",
        data=DataConfig(height=32, width=32, history=4, steps=10, n_train=3, n_heldout=2,
                        dvs=DVSConfig(capacity=32_768)),
        model=UNetConfig(history=4, features=8, levels=3, groups=4),
        train=TrainConfig(lr=2e-3, weight_decay=0.0, decay_step=0, batch_size=8, num_steps=30, save_every=15,
                          keep=2, log_every=10),
    ),
    "small": RGB2EventConfig(
        name="small",
        data=DataConfig(height=128, width=128, history=4, steps=40, n_train=48, n_heldout=8,
                        dvs=DVSConfig(capacity=131_072)),
        model=UNetConfig(history=4, features=32, levels=4, groups=8),
        train=TrainConfig(lr=1e-3, weight_decay=1e-4, warmup_steps=500, decay_step=16_000, batch_size=32,
                          num_steps=20_000, save_every=2_000, keep=3, log_every=100),
    ),
    "paper": RGB2EventConfig(
        name="paper",
        data=DataConfig(height=128, width=128, history=4, steps=40, n_train=96, n_heldout=16,
                        dvs=DVSConfig(capacity=131_072)),
        model=UNetConfig(history=4, features=48, levels=4, groups=8),
        train=TrainConfig(lr=1e-3, weight_decay=1e-4, warmup_steps=1_000, decay_step=40_000, batch_size=32,
                          num_steps=50_000, save_every=5_000, keep=3, log_every=100),
    ),
}
