"""Training windows from demo shards -> :class:`eventvla_jax.model.Batch`.

For an anchor step ``t`` of an episode the loader returns

- ``rgb``  agentview at t, float32 in [0, 1]  (``wrist`` likewise when stored and wanted),
- ``proprio`` at t,
- ``tokens`` / ``token_mask`` of the task instruction,
- ``events`` the event-map history ``t-history+1 .. t`` of the ``event_field`` (``'prei'``, default,
  or ``'time_surface'``; oldest first; zeros before the episode start, as the env's history is
  zero at reset), ``(history, H, W, C)`` with C the field's channels (:attr:`DemoDataset.event_channels`),
- ``actions`` the chunk ``t .. t+K-1`` (past the episode end the last action is repeated),
- ``future_prei`` the PREI maps ``t+1 .. t+K`` of the ``'prei'`` field (past the end the last map is
  repeated); None when that field holds no PREI (its source is ``learned_ts``): the auxiliary
  future-event loss then has no target.

Every step of an episode that the shard marks as a sample (``anchor``; every step of a shard without
the field) is an anchor; the history and the chunks run over the episode's consecutive stored steps,
anchors or not, so they equal what the env gives the policy at that step.  Arrays stay memory-mapped; a batch
reads only its rows.  Event maps are decoded to float32 in [0, 1] per shard by the shard's
``event_encoding`` (``uint8_255`` or ``float16``, see :mod:`.demos`; one vectorised decode of the
rows a batch reads), so a dataset may mix shards of both encodings
(:attr:`DemoDataset.event_encodings`); :attr:`DemoDataset.provenance` says what produced each
event field.  Sampling is a pure function of ``(seed, step)`` so a resumed training run sees the
same batches.

Held-out episodes: :meth:`DemoDataset.split_episodes` gives the anchors of the last ``k`` episodes of each
task (validation) and of the rest (training); ``sample_indices`` / ``batch_fn`` then draw from the training
anchors only (``pool=``), so a stage can measure its open-loop action error on demos it never trained on.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from ..events.source import SOURCE_CHANNELS, sources_of_repr
from .demos import EVENT_FIELDS, Shard, find_shards, open_shard, shard_event_sources

PREI_SOURCES = sources_of_repr("prei")  # source kinds whose maps are PREI (the future_prei target)


class DemoDataset:
    """All shards under ``root`` (optionally only some suites) as one index of anchors.

    event_field: the stored event map the ``events`` history is read from (module doc); every
    shard must hold it from the same source kind (:attr:`event_source`, :attr:`event_channels`).
    provenance: ``{event field: [distinct provenance dicts of the shards]}`` (:func:`.demos.shard_event_provenance`;
    one entry when every shard's field was made by the same source and settings).
    event_encodings: the sorted distinct event encodings of the shards.
    """

    def __init__(self, root, *, history: int = 8, chunk: int = 8, suites: Optional[Sequence[str]] = None,
                 tokenizer=None, max_text_len: int = 32, use_wrist: bool = False, event_field: str = "prei"):
        if history < 1 or chunk < 1:
            raise ValueError(f"history and chunk must be >= 1, got {history}, {chunk}")
        if event_field not in EVENT_FIELDS:
            raise ValueError(f"event_field must be one of {list(EVENT_FIELDS)}, got {event_field!r}")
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
        kinds = {str(s.path): shard_event_sources(s.meta) for s in self.shards}
        ev_kinds = sorted({k.get(event_field, "<absent>") for k in kinds.values()})
        if len(ev_kinds) != 1 or ev_kinds[0] == "<absent>":
            raise ValueError(f"{root}: event_field {event_field!r} must be stored by every shard from one source "
                             f"kind, found {ev_kinds} ({next(iter(kinds.items()))[0]}: "
                             f"{next(iter(kinds.values()))}, ...)")
        self.event_field, self.event_source = event_field, ev_kinds[0]
        self.event_channels = SOURCE_CHANNELS[self.event_source]
        prei_kinds = sorted({k["prei"] for k in kinds.values()})
        if len(prei_kinds) != 1:
            raise ValueError(f"{root}: the shards' 'prei' fields come from different event sources {prei_kinds}")
        self.has_future_prei = prei_kinds[0] in PREI_SOURCES
        self.event_encodings = tuple(sorted({s.event_encoding for s in self.shards}))
        prov: dict = {}
        for sh in self.shards:
            for k, v in sh.provenance.items():
                if v not in prov.setdefault(k, []):
                    prov[k].append(v)
        self.provenance = prov
        self.history, self.chunk, self.use_wrist = int(history), int(chunk), bool(use_wrist)
        self.max_text_len = int(max_text_len)
        self.instructions = [s.meta["instruction"] for s in self.shards]
        if tokenizer is None:
            from ..model.language import WordTokenizer

            tokenizer = WordTokenizer.from_instructions(sorted(set(self.instructions)))
        self.tokenizer = tokenizer
        # per anchor: shard id, row, first and last row of its episode (rows without the anchor flag --
        # wait and no-op steps -- are history and chunk context only)
        sid, row, first, last, ep = [], [], [], [], []
        n_ep = 0
        for i, s in enumerate(self.shards):
            flag = np.asarray(s.arrays["anchor"]) if "anchor" in s.arrays else None
            for start, length, _seed in s.episodes:
                r = np.arange(start, start + length)
                if flag is not None:
                    r = r[flag[start:start + length]]
                n = len(r)
                sid.append(np.full(n, i))
                row.append(r)
                first.append(np.full(n, start))
                last.append(np.full(n, start + length - 1))
                ep.append(np.full(n, n_ep))
                n_ep += 1
        self._sid = np.concatenate(sid)
        self._row = np.concatenate(row)
        self._first = np.concatenate(first)
        self._last = np.concatenate(last)
        self._ep = np.concatenate(ep)  # per anchor: its episode's index in shard order, then episode order
        # per episode: its task (suite/task of its shard), in the same order
        self._ep_task = [f"{s.meta.get('suite', '?')}/{s.meta.get('task', s.meta.get('instruction', '?'))}"
                         for s in self.shards for _ in s.episodes]
        ids, mask = self.tokenizer.encode(self.instructions, self.max_text_len)
        self._tokens, self._mask = np.asarray(ids, np.int32), np.asarray(mask, bool)

    def __len__(self) -> int:
        return len(self._row)

    @property
    def num_episodes(self) -> int:
        return sum(len(s.episodes) for s in self.shards)

    def get(self, indices, with_events: bool = True) -> "object":
        """The :class:`~eventvla_jax.model.Batch` of the given anchor indices (numpy arrays).  ``with_events=False``
        leaves out the event history and the future-PREI target (``events`` / ``future_prei`` None): a stage
        that trains the RGB pathway alone (stage 1) then reads a sixth of the bytes per sample."""
        from ..model.policy import Batch

        idx = np.asarray(indices, np.int64).reshape(-1)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= len(self):
            raise ValueError(f"anchor indices must lie in [0, {len(self)}), got min {idx.min()} max {idx.max()}")
        b, s, c = len(idx), self.image_size, self.event_channels
        out = {
            "rgb": np.zeros((b, s, s, 3), np.float32),
            "proprio": np.zeros((b, 8), np.float32),
            "actions": np.zeros((b, self.chunk, 7), np.float32),
        }
        if with_events:
            out["events"] = np.zeros((b, self.history, s, s, c), np.float32)
        if with_events and self.has_future_prei:
            out["future_prei"] = np.zeros((b, self.chunk, s, s, 3), np.float32)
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
            if with_events:
                hist = r[:, None] + np.arange(-self.history + 1, 1)[None]  # (n, h)
                inside = hist >= first[:, None]
                vals = self.shards[i].events(self.event_field, np.maximum(hist, first[:, None]).reshape(-1))
                out["events"][sel] = vals.reshape(hist.shape + (s, s, c)) * inside[..., None, None, None]
            fut = np.minimum(r[:, None] + np.arange(self.chunk)[None], last[:, None])
            out["actions"][sel] = sh["action"][fut.reshape(-1)].reshape(fut.shape + (7,))
            if "future_prei" in out:
                nxt = np.minimum(r[:, None] + 1 + np.arange(self.chunk)[None], last[:, None])
                out["future_prei"][sel] = self.shards[i].events("prei", nxt.reshape(-1)).reshape(
                    nxt.shape + (s, s, 3))
        return Batch(rgb=out["rgb"], proprio=out["proprio"], tokens=tokens, token_mask=mask, events=out.get("events"),
                     wrist=out.get("wrist"), actions=out["actions"], future_prei=out.get("future_prei"))

    def split_episodes(self, per_task: int) -> tuple[np.ndarray, np.ndarray]:
        """``(train, val)`` sorted anchor indices: ``val`` holds every anchor of the last ``per_task`` episodes
        of each task (in shard-path order, then the shard's episode order: the demos of the highest seeds of
        a generator run), ``train`` the rest.  ``per_task=0``: every anchor trains, ``val`` is empty.  Raises
        ValueError if a task would keep no training episode."""
        if isinstance(per_task, bool) or not isinstance(per_task, (int, np.integer)) or per_task < 0:
            raise ValueError(f"per_task must be an int >= 0 (episodes held out per task), got {per_task!r}")
        by_task: dict[str, list[int]] = {}
        for e, t in enumerate(self._ep_task):
            by_task.setdefault(t, []).append(e)
        held = []
        for t, eps in sorted(by_task.items()):
            if per_task and len(eps) <= per_task:
                raise ValueError(f"{self.root}: holding out {per_task} episodes per task leaves task {t} no training "
                                 f"episode (it has {len(eps)}); hold out fewer or make more demos")
            held.extend(eps[len(eps) - per_task:] if per_task else [])
        is_val = np.isin(self._ep, np.asarray(held, np.int64))
        return np.nonzero(~is_val)[0], np.nonzero(is_val)[0]

    def sample_indices(self, seed: int, step: int, batch_size: int, pool: Optional[np.ndarray] = None) -> np.ndarray:
        """Anchor indices of training step ``step``: a pure function of ``(seed, step)`` (and ``pool``: the
        anchors to draw from, e.g. the ``train`` half of :meth:`split_episodes`; None = all of them)."""
        rng = np.random.default_rng([int(seed), int(step)])
        if pool is None:
            return rng.integers(0, len(self), int(batch_size))
        pool = np.asarray(pool, np.int64)
        if pool.ndim != 1 or pool.size == 0:
            raise ValueError(f"pool must be a non-empty 1-D array of anchor indices, got shape {pool.shape}")
        return pool[rng.integers(0, len(pool), int(batch_size))]

    def batch_fn(self, seed: int, batch_size: int, pool: Optional[np.ndarray] = None, with_events: bool = True):
        """``fn(step, key) -> Batch`` for :func:`eventvla_jax.train.loop.train` (the key is unused:
        sampling derives from ``(seed, step)`` on the host; ``pool``: as :meth:`sample_indices`;
        ``with_events``: as :meth:`get`)."""

        def fn(step, key=None):
            return self.get(self.sample_indices(seed, int(step), batch_size, pool), with_events=with_events)

        return fn


def dataset_summary(root) -> str:
    """A short Markdown summary (suite, task, episodes, steps) of a dataset folder."""
    rows = ["| suite | task | episodes | steps |", "|---|---|---|---|"]
    for p in find_shards(root):
        sh = open_shard(p)
        rows.append(f"| {sh.meta['suite']} | {sh.meta['task']} | {sh.meta['num_episodes']} | {sh.meta['num_steps']} |")
    return "\n".join(rows)


__all__ = ["DemoDataset", "dataset_summary"]
