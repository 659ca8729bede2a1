"""Demonstration datasets: on-disk shards (``demos``), training windows (``loader``) and expert
demo generation on device (``generate``; imported lazily, it pulls in MuJoCo/MJX)."""
from .demos import DemoFormatError, ShardWriter, find_shards, open_shard, shard_dir
from .loader import DemoDataset, dataset_summary

_GENERATE = ("generate_demos", "episode_seed", "keep_mask", "rollout_batch", "DemoGenerationError")

__all__ = ["DemoFormatError", "ShardWriter", "find_shards", "open_shard", "shard_dir", "DemoDataset", "dataset_summary",
           *_GENERATE]


def __getattr__(name):
    if name in _GENERATE:
        from . import generate

        return getattr(generate, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
