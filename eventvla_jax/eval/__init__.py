"""Closed-loop evaluation: rollouts on device, sweeps over tasks x levels, Wilson statistics, report
tables / plots / videos (``report`` is imported on demand: ``from eventvla_jax.eval import report``)."""

from .rollout import (Rollout, RolloutConfig, RolloutResult, as_levels, check_suites, episode_keys, load_policy,
                      make_rollout, suite_env, suite_horizon, task_indices)
from .stats import Z95, mean_rate, pool, rate, wilson
from .sweep import SuiteCounts, run_suite, trial_keys

__all__ = ["Rollout", "RolloutConfig", "RolloutResult", "as_levels", "check_suites", "episode_keys", "load_policy",
           "make_rollout", "suite_env", "suite_horizon", "task_indices", "Z95", "mean_rate", "pool", "rate", "wilson",
           "SuiteCounts", "run_suite", "trial_keys"]
