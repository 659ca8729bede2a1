"""Demonstration datasets: on-disk shards (``demos``) and training windows (``loader``)."""
from .demos import DemoFormatError, ShardWriter, find_shards, open_shard, shard_dir
from .loader import DemoDataset, dataset_summary

__all__ = ["DemoFormatError", "ShardWriter", "find_shards", "open_shard", "shard_dir", "DemoDataset", "dataset_summary"]
