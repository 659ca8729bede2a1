"""Table 8 presets (App. C, downstream validation; ``experiments/table8.py --config <name>``):
``configs.get("tiny", "table8")`` -> :class:`~eventvla_jax.pipeline.table8.Table8Config`.

* ``tiny``  -- CPU, ~10-15 min: exercises the machinery end to end; its success rates say nothing about the
  representations.
* ``small`` -- one GPU: the small experiment and simulator, every task, 50 demos / 50 trials per task.
"""
from eventvla_jax import degrade
from eventvla_jax.pipeline.table8 import Table8Config

PRESETS = {
    # CPU, ~10-15 min: 32 px, 2 object tasks, 6 simulator episodes of 12 control steps, 3 demos per task,
    # the tiny experiment's few dozen training steps, 2 rollouts per task of 60 steps. Exercises the
    # machinery end to end; its success rates say nothing about the representations.
    "tiny": Table8Config(
        name="tiny", experiment="tiny", simulator="tiny",
        sim_data={"steps": 12, "n_train": 4, "n_heldout": 2},
        sim_train={"num_steps": 500, "save_every": 250, "log_every": 100},
        suites=("object",), tasks={"object": ("pick_alphabet_soup_place_basket", "pick_cream_cheese_place_basket")},
        video_start=(10, 60), demos_per_task=3, demo_batch=6, levels=("clean", "ll_severe"), trials=2,
        eval_batch=4, max_steps=60,
    ),
    # one GPU (not run here): the small experiment and simulator, every task, 50 demos / 50 trials per task.
    "small": Table8Config(
        name="small", experiment="small", simulator="small", sim_data={}, sim_train={},
        suites=("spatial", "object", "goal", "long"), video_start=(10, 150), demos_per_task=50, demo_batch=64,
        levels=tuple(degrade.LEVEL_NAMES), trials=50, eval_batch=50,
    ),
}
