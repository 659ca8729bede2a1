"""On-disk format of demonstration datasets (per-task shards of ``.npy`` files).

Layout::

    <root>/<suite>/<task_name>/shard_00000/
        meta.json            schema, suite, task, instruction, image size, control rate,
                             per-episode seeds, number of steps
        episodes.npy         (E, 3) int64 [start step, length, seed]
        agentview.npy        (N, H, W, 3) uint8   RGB at each control step (clean)
        wrist.npy            (N, H, W, 3) uint8   (optional)
        prei.npy             (N, H, W, C) float16 the event map of that step, in [0, 1]
                             (PREI of the DVS events, C = 3, or a learned event source's map)
        time_surface.npy     (N, H, W, 2) float16 (optional) a second event map of that step
        proprio.npy          (N, 8) float32       EE position 3, EE orientation 3, fingers 2
        action.npy           (N, 7) float32       action executed at that step, in [-1, 1]

Event fields (:data:`EVENT_FIELDS`): ``meta['event_sources']`` names the event source kind of
each stored event field (``dvs_prei`` -- the env's DVS emulator + PREI --, ``learned_prei`` or
``learned_ts`` -- the frozen RGB-to-event simulator); the channel count follows from the kind
(:data:`SOURCE_CHANNELS`, also written as ``meta['event_channels']``).  Shards written before
these keys existed hold ``{"prei": "dvs_prei"}``.

``N`` is the total number of steps of the shard's episodes, stored back to
back (episode ``e`` is rows ``start:start + length``).  Every file is a plain
uncompressed ``.npy`` so :func:`open_shard` memory-maps it; nothing is read
until a sample is drawn.  A shard is written into a temporary folder and
renamed into place when complete, so an interrupted writer never leaves a
half shard behind and a resumed generator simply skips finished shards.

Only the newest PREI map of each step is stored; the loader rebuilds the
``history``-long PREI window from the neighbouring rows (zeros before the
episode start, as the env's history starts at reset).
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

SCHEMA = "eventvla-demos/1"
FIELDS = {  # name: (dtype, trailing-shape kind)
    "agentview": (np.uint8, "image"),
    "wrist": (np.uint8, "image"),
    "prei": (np.float16, "events"),
    "time_surface": (np.float16, "events"),
    "proprio": (np.float32, (8,)),
    "action": (np.float32, (7,)),
}
REQUIRED = ("agentview", "prei", "proprio", "action")
EVENT_FIELDS = tuple(k for k, (_, kind) in FIELDS.items() if kind == "events")
SOURCE_CHANNELS = {"dvs_prei": 3, "learned_prei": 3, "learned_ts": 2}  # event source kind -> map channels
DEFAULT_EVENT_SOURCES = {"prei": "dvs_prei"}


def check_event_sources(event_sources) -> dict:
    """``{event field: source kind}`` validated (fields of :data:`EVENT_FIELDS`, 'prei' present, kinds of
    :data:`SOURCE_CHANNELS`); returns a plain dict in :data:`EVENT_FIELDS` order."""
    if not isinstance(event_sources, dict) or "prei" not in event_sources:
        raise ValueError(f"event_sources must be a dict event field -> source kind with a 'prei' entry, got "
                         f"{event_sources!r}")
    bad = [k for k in event_sources if k not in EVENT_FIELDS]
    if bad:
        raise ValueError(f"unknown event fields {bad}; valid event fields are {list(EVENT_FIELDS)}")
    kinds = [v for v in event_sources.values() if v not in SOURCE_CHANNELS]
    if kinds:
        raise ValueError(f"unknown event source kinds {kinds}; valid kinds are {list(SOURCE_CHANNELS)}")
    return {k: event_sources[k] for k in EVENT_FIELDS if k in event_sources}


def shard_event_sources(meta: dict) -> dict:
    """The ``{event field: source kind}`` of a shard's meta (old shards: ``{'prei': 'dvs_prei'}``)."""
    return check_event_sources(dict(meta.get("event_sources", DEFAULT_EVENT_SOURCES)))


class DemoFormatError(ValueError):
    """A shard on disk does not follow the format (names the file and field)."""


def shard_dir(root, suite: str, task: str, index: int = 0) -> Path:
    return Path(root) / suite / task / f"shard_{index:05d}"


def _check_episode(ep: dict, image_size: int, with_wrist: bool, event_sources: Optional[dict] = None) -> int:
    sources = DEFAULT_EVENT_SOURCES if event_sources is None else event_sources
    need = REQUIRED + (("wrist",) if with_wrist else ()) + tuple(k for k in sources if k not in REQUIRED)
    missing = [k for k in need if k not in ep]
    if missing:
        raise ValueError(f"episode is missing fields {missing}; expected {list(need)}")
    undeclared = [k for k in ep if k in EVENT_FIELDS and k not in sources]
    if undeclared:
        raise ValueError(f"episode has event fields {undeclared} that the shard's event_sources {sources} do not "
                         "declare")
    n = len(ep["action"])
    if n == 0:
        raise ValueError("an episode must have at least one step")
    for k in ep:
        if k not in FIELDS:
            raise ValueError(f"unknown episode field {k!r}; valid fields are {sorted(FIELDS)}")
        a = np.asarray(ep[k])
        dtype, kind = FIELDS[k]
        shape = _trailing(kind, k, image_size, sources)
        if a.shape != (n,) + shape:
            raise ValueError(f"episode field {k!r} has shape {a.shape}, expected {(n,) + shape}")
        if k in ("agentview", "wrist") and a.dtype != np.uint8:
            raise ValueError(f"episode field {k!r} must be uint8 RGB, got {a.dtype}")
        if k != "agentview" and k != "wrist" and not np.all(np.isfinite(a)):
            raise ValueError(f"episode field {k!r} holds non-finite values")
    if np.abs(np.asarray(ep["action"])).max() > 1.0 + 1e-6:
        raise ValueError("actions must be normalised to [-1, 1]")
    for k in sources:
        p = np.asarray(ep[k], np.float32)
        if p.min() < 0 or p.max() > 1:
            raise ValueError(f"{k} must lie in [0, 1]")
    return n


def _trailing(kind, name: str, image_size: int, sources: dict) -> tuple:
    if kind == "image":
        return (image_size, image_size, 3)
    if kind == "events":
        return (image_size, image_size, SOURCE_CHANNELS[sources[name]]) if name in sources else (image_size,
                                                                                                image_size, 3)
    return kind


@dataclass
class ShardWriter:
    """Collects episodes of one task and writes them as one shard on :meth:`close`."""

    root: Path
    suite: str
    task: str
    instruction: str
    image_size: int
    index: int = 0
    with_wrist: bool = False
    control_hz: float = 20.0
    event_sources: Optional[dict] = None  # {event field: source kind}; None = {'prei': 'dvs_prei'}

    def __post_init__(self):
        self.root = Path(self.root)
        self.event_sources = check_event_sources(dict(DEFAULT_EVENT_SOURCES if self.event_sources is None
                                                      else self.event_sources))
        self._episodes: list[dict] = []
        self._seeds: list[int] = []

    @property
    def path(self) -> Path:
        return shard_dir(self.root, self.suite, self.task, self.index)

    def add_episode(self, episode: dict, seed: int) -> None:
        """Append one episode: a dict of per-step arrays (see the module docstring)."""
        _check_episode(episode, self.image_size, self.with_wrist, self.event_sources)
        self._episodes.append({k: np.asarray(v, FIELDS[k][0]) for k, v in episode.items()})
        self._seeds.append(int(seed))

    def __len__(self) -> int:
        return len(self._episodes)

    def close(self) -> Path:
        """Write the shard atomically (temporary folder, then rename); returns its path."""
        if not self._episodes:
            raise ValueError(f"shard {self.path} has no episodes to write")
        final = self.path
        if final.exists():
            raise FileExistsError(f"{final} already exists; shards are never overwritten")
        tmp = final.with_name(final.name + f".tmp-{os.getpid()}")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        lengths = [len(e["action"]) for e in self._episodes]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        np.save(tmp / "episodes.npy", np.stack([starts, lengths, self._seeds], 1).astype(np.int64))
        fields = [k for k in FIELDS if k in self._episodes[0]]
        for k in fields:
            np.save(tmp / f"{k}.npy", np.concatenate([e[k] for e in self._episodes], 0))
        meta = {"schema": SCHEMA, "suite": self.suite, "task": self.task, "instruction": self.instruction,
                "image_size": self.image_size, "control_hz": self.control_hz, "fields": fields,
                "event_sources": self.event_sources,
                "event_channels": {k: SOURCE_CHANNELS[v] for k, v in self.event_sources.items()},
                "num_episodes": len(lengths), "num_steps": int(sum(lengths)), "seeds": self._seeds}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        os.replace(tmp, final)
        return final


@dataclass
class Shard:
    """A memory-mapped shard: ``meta`` dict, ``episodes`` (E, 3) and field arrays."""

    path: Path
    meta: dict
    episodes: np.ndarray
    arrays: dict

    @property
    def num_steps(self) -> int:
        return int(self.meta["num_steps"])


def open_shard(path) -> Shard:
    """Memory-map one shard, checking its format; raises :class:`DemoFormatError`."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such shard folder")
    try:
        meta = json.loads((path / "meta.json").read_text())
    except FileNotFoundError:
        raise DemoFormatError(f"{path}: missing meta.json (an incomplete shard?)") from None
    except json.JSONDecodeError as e:
        raise DemoFormatError(f"{path}/meta.json: not valid JSON ({e})") from None
    if meta.get("schema") != SCHEMA:
        raise DemoFormatError(f"{path}/meta.json: schema {meta.get('schema')!r}, expected {SCHEMA!r}")
    arrays = {}
    for k in ["episodes"] + list(meta.get("fields", [])):
        f = path / f"{k}.npy"
        try:
            arrays[k] = np.load(f, mmap_mode="r")
        except FileNotFoundError:
            raise DemoFormatError(f"{f}: missing field {k!r}") from None
        except ValueError as e:
            raise DemoFormatError(f"{f}: unreadable ({e})") from None
    n = int(meta["num_steps"])
    s = int(meta["image_size"])
    try:
        sources = shard_event_sources(meta)
    except ValueError as e:
        raise DemoFormatError(f"{path}/meta.json: {e}") from None
    undeclared = [k for k in meta.get("fields", []) if k in EVENT_FIELDS and k not in sources]
    absent = [k for k in sources if k not in meta.get("fields", [])]
    if undeclared or absent:
        raise DemoFormatError(f"{path}/meta.json: event fields {meta.get('fields')} do not match event_sources "
                              f"{sources}")
    for k, a in arrays.items():
        if k == "episodes":
            continue
        if k not in FIELDS:
            raise DemoFormatError(f"{path}/meta.json: unknown field {k!r}")
        dtype, kind = FIELDS[k]
        shape = (n,) + _trailing(kind, k, s, sources)
        if a.shape != shape or a.dtype != dtype:
            raise DemoFormatError(f"{path / (k + '.npy')}: field {k!r} has {a.dtype}{a.shape}, expected "
                                  f"{np.dtype(dtype)}{shape}")
    eps = np.asarray(arrays.pop("episodes"))
    if eps.ndim != 2 or eps.shape[1] != 3 or eps[:, 1].sum() != n:
        raise DemoFormatError(f"{path}/episodes.npy: episode table does not cover the {n} steps")
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise DemoFormatError(f"{path}: missing required fields {missing}")
    return Shard(path, meta, eps, arrays)


def find_shards(root, suites: Optional[list[str]] = None) -> list[Path]:
    """Completed shard folders under ``root`` (temporary ones are skipped), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder")
    out = []
    for meta in sorted(root.glob("*/*/shard_*/meta.json")):
        d = meta.parent
        if ".tmp-" in d.name:
            continue
        if suites is not None and d.parent.parent.name not in suites:
            continue
        out.append(d)
    return out
