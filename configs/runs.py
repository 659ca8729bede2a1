"""Run presets of the main job (``experiments/run_all.py --config <name>``): ``configs.get("tiny", "run")``.

A :class:`~eventvla_jax.pipeline.runs.RunConfig` says what the job does with an experiment config
(which tasks, how many demos, methods, rollouts and levels).

* ``tiny``  -- CPU: the ``tiny`` experiment (32x32 images), 2 object tasks, 10 demos per task,
  Event-VLA and the RGB-only baseline, 10 rollouts per task at the suite horizon (the episodes can
  succeed: the experts need 118-188 of the 290 steps) under Clean and LL-Severe.
* ``small`` -- one GPU: the ``small`` experiment (~25 M parameters, 128x128), all 40 tasks,
  50 demos and 50 rollouts per task, the four levels, the Table 3 interface rows.
* ``paper`` -- the ``paper`` experiment (the ``base`` model, ~100 M parameters), all 40 tasks, 50 demos and
  50 rollouts per task, the four levels, every Table 3 row that this code base can train
  (the time-surface row needs its own dataset: demo shards store PREI maps).
"""
from eventvla_jax.pipeline.runs import RunConfig

_TABLE3 = ("eventvla", "rgb_only", "unified", "adapter", "no_common", "no_event_queries", "reg_none", "reg_no_mask")

PRESETS = {
    "tiny": RunConfig(
        name="tiny", experiment="tiny", suites=("object",),
        tasks={"object": ("pick_alphabet_soup_place_basket", "pick_cream_cheese_place_basket")},
        demos_per_task=10, demo_batch=20, methods=("eventvla", "rgb_only"),
        evals=("eventvla", "eventvla:no_events", "rgb_only"), trials=10, levels=("clean", "ll_severe"),
        eval_batch=20, max_steps=None, latency_iters=100, latency_warmup=10,
    ),
    "small": RunConfig(
        name="small", experiment="small", demos_per_task=50, demo_batch=64,
        methods=("eventvla", "rgb_only", "unified", "adapter"), trials=50, eval_batch=50, videos=True,
    ),
    "paper": RunConfig(
        name="paper", experiment="paper", demos_per_task=50, demo_batch=64, methods=_TABLE3,
        trials=50, eval_batch=50, videos=True,
    ),
}
