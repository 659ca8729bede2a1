"""Training windows from demo shards -> :class:`eventvla_jax.model.Batch`.

For an anchor step ``t`` of an episode the loader returns

- ``rgb``  agentview at t, float32 in [0, 1]  (``wrist`` likewise when stored and wanted),
- ``proprio`` at t,
- ``tokens`` / ``token_mask`` of the task instruction,
- ``events`` the PREI history ``t-history+1 .. t`` (oldest first; zeros before the episode
  start, as the env's history is zero at reset),
- ``actions`` the chunk ``t .. t+K-1`` (past the episode end the last action is repeated),
- ``future_prei`` the PREI maps ``t+1 .. t+K`` (past the end the last map is repeated).

Every step of every episode is an anchor.  Arrays stay memory-mapped; a batch
reads only its rows.  Sampling is a pure function of ``(seed, step)`` so a
resumed training run sees the same batches.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .demos import Shard, find_shards, open_shard


class DemoDataset:
    """All shards under ``root`` (optionally only some suites) as one index of anchors."""

    def __init__(self, root, *, history: int = 8, chunk: int = 8, suites: Optional[Sequence[str]] = None,
                 tokenizer=None, max_text_len: int = 32, use_wrist: bool = False):
        if history < 1 or chunk < 1:
            raise ValueError(f"history and chunk must be >= 1, got {history}, {chunk}")
        self.root = root
        paths = find_shards(root, list(suites) if suites is not None else None)
        if not paths:
            raise ValueError(f"{root}: no demo shards found" + (f" for suites {list(suites)}" if suites else ""))
        self.shards: list[Shard] = [open_shard(p) for p in paths]
        sizes = {s.meta["image_size"] for s in self.shards}
        if len(sizes) != 1:
            raise ValueError(f"{root}: shards have different image sizes {sorted(sizes)}")
        self.image_size = sizes.pop()
        if use_wrist:
            bad = [str(s.path) for s in self.shards if "wrist" not in s.arrays]
            if bad:
                raise ValueError(f"use_wrist=True but these shards store no wrist images: {bad[:3]}")
        self.history, self.chunk, self.use_wrist = int(history), int(chunk), bool(use_wrist)
        self.max_text_len = int(max_text_len)
        self.instructions = [s.meta["instruction"] for s in self.shards]
        if tokenizer is None:
            from ..model.language import WordTokenizer

            tokenizer = WordTokenizer.from_instructions(sorted(set(self.instructions)))
        self.tokenizer = tokenizer
        # per anchor: shard id, row, first and last row of its episode
        sid, row, first, last = [], [], [], []
        for i, s in enumerate(self.shards):
            for start, length, _seed in s.episodes:
                r = np.arange(start, start + length)
                sid.append(np.full(length, i))
                row.append(r)
                first.append(np.full(length, start))
                last.append(np.full(length, start + length - 1))
        self._sid = np.concatenate(sid)
        self._row = np.concatenate(row)
        self._first = np.concatenate(first)
        self._last = np.concatenate(last)
        ids, mask = self.tokenizer.encode(self.instructions, self.max_text_len)
        self._tokens, self._mask = np.asarray(ids, np.int32), np.asarray(mask, bool)

    def __len__(self) -> int:
        return len(self._row)

    @property
    def num_episodes(self) -> int:
        return sum(len(s.episodes) for s in self.shards)

    def get(self, indices) -> "object":
        """The :class:`~eventvla_jax.model.Batch` of the given anchor indices (numpy arrays)."""
        from ..model.policy import Batch

        idx = np.asarray(indices, np.int64).reshape(-1)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= len(self):
            raise ValueError(f"anchor indices must lie in [0, {len(self)}), got min {idx.min()} max {idx.max()}")
        b, s = len(idx), self.image_size
        out = {
            "rgb": np.zeros((b, s, s, 3), np.float32),
            "proprio": np.zeros((b, 8), np.float32),
            "events": np.zeros((b, self.history, s, s, 3), np.float32),
            "actions": np.zeros((b, self.chunk, 7), np.float32),
            "future_prei": np.zeros((b, self.chunk, s, s, 3), np.float32),
        }
        if self.use_wrist:
            out["wrist"] = np.zeros((b, s, s, 3), np.float32)
        tokens = self._tokens[self._sid[idx]]
        mask = self._mask[self._sid[idx]]
        for i in np.unique(self._sid[idx]):
            sel = np.nonzero(self._sid[idx] == i)[0]
            sh = self.shards[i].arrays
            r, first, last = self._row[idx[sel]], self._first[idx[sel]], self._last[idx[sel]]
            out["rgb"][sel] = sh["agentview"][r] / np.float32(255)
            if self.use_wrist:
                out["wrist"][sel] = sh["wrist"][r] / np.float32(255)
            out["proprio"][sel] = sh["proprio"][r]
            hist = r[:, None] + np.arange(-self.history + 1, 1)[None]  # (n, h)
            inside = hist >= first[:, None]
            vals = sh["prei"][np.maximum(hist, first[:, None]).reshape(-1)].astype(np.float32)
            out["events"][sel] = vals.reshape(hist.shape + (s, s, 3)) * inside[..., None, None, None]
            fut = np.minimum(r[:, None] + np.arange(self.chunk)[None], last[:, None])
            out["actions"][sel] = sh["action"][fut.reshape(-1)].reshape(fut.shape + (7,))
            nxt = np.minimum(r[:, None] + 1 + np.arange(self.chunk)[None], last[:, None])
            out["future_prei"][sel] = sh["prei"][nxt.reshape(-1)].astype(np.float32).reshape(nxt.shape + (s, s, 3))
        return Batch(rgb=out["rgb"], proprio=out["proprio"], tokens=tokens, token_mask=mask, events=out["events"],
                     wrist=out.get("wrist"), actions=out["actions"], future_prei=out["future_prei"])

    def sample_indices(self, seed: int, step: int, batch_size: int) -> np.ndarray:
        """Anchor indices of training step ``step``: a pure function of ``(seed, step)``."""
        rng = np.random.default_rng([int(seed), int(step)])
        return rng.integers(0, len(self), int(batch_size))

    def batch_fn(self, seed: int, batch_size: int):
        """``fn(step, key) -> Batch`` for :func:`eventvla_jax.train.loop.train` (the key is unused:
        sampling derives from ``(seed, step)`` on the host)."""

        def fn(step, key=None):
            return self.get(self.sample_indices(seed, int(step), batch_size))

        return fn


def dataset_summary(root) -> str:
    """A short Markdown summary (suite, task, episodes, steps) of a dataset folder."""
    rows = ["| suite | task | episodes | steps |", "|---|---|---|---|"]
    for p in find_shards(root):
        sh = open_shard(p)
        rows.append(f"| {sh.meta['suite']} | {sh.meta['task']} | {sh.meta['num_episodes']} | {sh.meta['num_steps']} |")
    return "\n".join(rows)


__all__ = ["DemoDataset", "dataset_summary"]
