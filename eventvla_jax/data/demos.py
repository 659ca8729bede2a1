"""On-disk format of demonstration datasets (per-task shards of ``.npy`` files).

Layout::

    <root>/<suite>/<task_name>/shard_00000/
        meta.json            schema, suite, task, instruction, image size, control rate,
                             per-episode seeds, number of steps, event encoding, event provenance,
                             scene_tasks (suite task indices of the task-group scene the
                             episodes ran in, ``sim.tasks.scene_groups``; None: the shared scene)
        episodes.npy         (E, 3) int64 [start step, length, seed]
        agentview.npy        (N, H, W, 3) uint8   RGB at each control step (clean)
        wrist.npy            (N, H, W, 3) uint8   (optional)
        prei.npy             (N, H, W, C) uint8 (or float16) the event map of that step, in [0, 1]
                             (PREI of the DVS events, C = 3, or a learned event source's map)
        time_surface.npy     (N, H, W, 2) uint8 (or float16) (optional) a second event map of that step
        proprio.npy          (N, 8) float32       EE position 3, EE orientation 3, fingers 2
        action.npy           (N, 7) float32       action executed at that step, in [-1, 1]
        anchor.npy           (N,) bool            (optional) the row is a training sample; the other rows
                             (wait steps, no-op steps) are stored so that every sample's event history and
                             action chunk are the consecutive control steps the env produced.  Shards
                             without the field: every row is a sample.

Event fields (:data:`EVENT_FIELDS`): ``meta['event_sources']`` names the event source kind of
each stored event field (``dvs_prei`` -- the env's DVS emulator + PREI --, ``learned_prei`` or
``learned_ts`` -- the frozen RGB-to-event simulator); the channel count follows from the kind
(:data:`SOURCE_CHANNELS`, also written as ``meta['event_channels']``).  Shards written before
these keys existed hold ``{"prei": "dvs_prei"}``.

**Event encoding** (``meta['event_encoding']``, one value for all event fields of a shard;
:data:`EVENT_ENCODINGS`):

* ``"uint8_255"`` (default, schema ``eventvla-demos/2``): ``q = round(255 x)`` of the float32 map
  ``x`` in [0, 1] (clipped to [0, 1] first; ``round`` is round-half-to-even, as ``np.rint`` /
  ``jnp.round``), decoded as ``q / 255`` in float32.  The decoding error ``|x - q / 255|`` is at most
  ``1 / 510`` (half a quantisation step; plus ~1e-7 of float32 rounding), exact zeros stay exactly 0
  (the maps are mostly zero) and exact ones stay exactly 1.  Half the bytes of float16.
* ``"float16"`` (``event_dtype="float16"`` of :class:`ShardWriter`; schema ``eventvla-demos/1``,
  the format older code writes and reads): the map as float16 (relative error <= 2**-11).

Shards without the key (written before it existed) are ``"float16"``.  An unknown value raises
:class:`DemoFormatError`.  Readers decode through :func:`decode_events` / :meth:`Shard.events`
(float32 in [0, 1]); ``Shard.arrays`` holds the raw stored arrays.  One dataset folder may mix
shards of both encodings (each shard is decoded by its own attribute; decoded values of the two
encodings of the same map differ by at most ~1/510).  Shards of encoding ``uint8_255`` carry schema
``eventvla-demos/2`` so that code predating the encoding refuses them (schema mismatch) instead of
misreading uint8 maps as float16.

**Event provenance** (``meta['event_provenance']``, :func:`shard_event_provenance`): per event field
a JSON dict saying what produced it, ``{"source": kind, ...}``: for ``dvs_prei`` the emulator's
settings (``dvs``, ``prei``, ``event_fps``, ``low_light``, ``low_light_events``), for learned kinds
``checkpoint`` (the simulator's run / checkpoint path as given to the generator, or None),
``channels`` and ``history``.  Shards without the key get ``{"source": kind}`` per field.

``N`` is the total number of steps of the shard's episodes, stored back to
back (episode ``e`` is rows ``start:start + length``).  Every file is a plain
uncompressed ``.npy`` so :func:`open_shard` memory-maps it; nothing is read
until a sample is drawn.  A shard is written into a temporary folder and
renamed into place when complete, so an interrupted writer never leaves a
half shard behind and a resumed generator simply skips finished shards.

Only the newest PREI map of each step is stored; the loader rebuilds the
``history``-long PREI window from the neighbouring rows (zeros before the
episode's first row, as the env's history starts at reset).  The generator stores every control
step from the reset on and marks the training samples in ``anchor``, so these windows (and the
action chunks) are exactly what the env shows the policy in a rollout.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..events.source import DEFAULT_EVENT_SOURCES, SOURCE_CHANNELS

SCHEMA = "eventvla-demos/2"  # schema of uint8-encoded shards (the default)
SCHEMA_V1 = "eventvla-demos/1"  # float16 event maps; what float16 shards are written with
READABLE_SCHEMAS = (SCHEMA_V1, SCHEMA)
EVENT_ENCODINGS = {"uint8_255": np.uint8, "float16": np.float16}  # meta['event_encoding'] -> stored dtype
EVENT_DTYPES = {"uint8": "uint8_255", "float16": "float16"}  # writer option event_dtype -> encoding
ENCODING_SCHEMA = {"uint8_255": SCHEMA, "float16": SCHEMA_V1}
LEGACY_EVENT_ENCODING = "float16"  # shards without meta['event_encoding']
FIELDS = {  # name: (dtype, trailing-shape kind); event fields: dtype of the shard's event encoding
    "agentview": (np.uint8, "image"),
    "wrist": (np.uint8, "image"),
    "prei": (None, "events"),
    "time_surface": (None, "events"),
    "proprio": (np.float32, (8,)),
    "action": (np.float32, (7,)),
    "anchor": (np.bool_, ()),
}
REQUIRED = ("agentview", "prei", "proprio", "action")
EVENT_FIELDS = tuple(k for k, (_, kind) in FIELDS.items() if kind == "events")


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


def check_event_dtype(event_dtype) -> str:
    """The event encoding (:data:`EVENT_ENCODINGS` key) of the writer option ``event_dtype``
    ('uint8' | 'float16'); ValueError otherwise."""
    if not isinstance(event_dtype, str) or event_dtype not in EVENT_DTYPES:
        raise ValueError(f"event_dtype must be one of {list(EVENT_DTYPES)}, got {event_dtype!r}")
    return EVENT_DTYPES[event_dtype]


def encode_events(x, encoding: str) -> np.ndarray:
    """Event maps -> stored array of ``encoding`` (module doc).

    x: float array in [0, 1] (any float dtype), or uint8 ``q`` meaning ``q / 255`` (already encoded
    as ``uint8_255``, e.g. on device).  Returns uint8 ``round(255 clip(x, 0, 1))`` (float32
    arithmetic, round half to even) for ``uint8_255``, float16 for ``float16``."""
    if encoding not in EVENT_ENCODINGS:
        raise ValueError(f"unknown event encoding {encoding!r}; valid: {list(EVENT_ENCODINGS)}")
    a = np.asarray(x)
    if a.dtype == np.uint8:
        return a if encoding == "uint8_255" else (a.astype(np.float32) / np.float32(255)).astype(np.float16)
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"event maps must be floats in [0, 1] or uint8 (q / 255), got {a.dtype}")
    if encoding == "float16":
        return a.astype(np.float16)
    return np.rint(np.clip(a.astype(np.float32), 0.0, 1.0) * np.float32(255)).astype(np.uint8)


def decode_events(a, encoding: str) -> np.ndarray:
    """Stored event maps of ``encoding`` -> float32 in [0, 1] (vectorised; ``uint8_255``: ``q / 255``)."""
    if encoding not in EVENT_ENCODINGS:
        raise ValueError(f"unknown event encoding {encoding!r}; valid: {list(EVENT_ENCODINGS)}")
    a = np.asarray(a)
    want = np.dtype(EVENT_ENCODINGS[encoding])
    if a.dtype != want:
        raise ValueError(f"event maps of encoding {encoding!r} must be {want}, got {a.dtype}")
    if encoding == "uint8_255":
        return np.divide(a, np.float32(255), dtype=np.float32)
    return a.astype(np.float32)


def shard_event_encoding(meta: dict) -> str:
    """The event encoding of a shard's meta (no key: ``'float16'``); ValueError naming the valid ones."""
    enc = meta.get("event_encoding", LEGACY_EVENT_ENCODING)
    if not isinstance(enc, str) or enc not in EVENT_ENCODINGS:
        raise ValueError(f"unknown event_encoding {enc!r}; valid encodings are {list(EVENT_ENCODINGS)}")
    if meta.get("schema") == SCHEMA_V1 and enc != "float16":
        raise ValueError(f"schema {SCHEMA_V1!r} stores float16 event maps, but event_encoding is {enc!r}")
    return enc


def check_event_provenance(provenance, event_sources: dict) -> dict:
    """``{event field: {"source": kind, ...}}`` validated against ``event_sources`` (same fields, same
    kinds, JSON-serialisable); returns it JSON-normalised (tuples -> lists) in :data:`EVENT_FIELDS` order."""
    if not isinstance(provenance, dict) or set(provenance) != set(event_sources):
        raise ValueError(f"event_provenance must be a dict with the event fields {list(event_sources)}, got "
                         f"{provenance!r}")
    for k, v in provenance.items():
        if not isinstance(v, dict) or v.get("source") != event_sources[k]:
            raise ValueError(f"event_provenance[{k!r}] must be a dict with source={event_sources[k]!r}, got {v!r}")
    try:
        norm = json.loads(json.dumps(provenance))
    except (TypeError, ValueError) as e:
        raise ValueError(f"event_provenance must be JSON-serialisable ({e})") from None
    return {k: norm[k] for k in EVENT_FIELDS if k in norm}


def shard_event_provenance(meta: dict) -> dict:
    """The ``{event field: provenance dict}`` of a shard's meta (module doc; old shards: ``{"source": kind}``)."""
    sources = shard_event_sources(meta)
    prov = meta.get("event_provenance")
    if prov is None:
        return {k: {"source": v} for k, v in sources.items()}
    return check_event_provenance(prov, sources)


def shard_event_sources(meta: dict) -> dict:
    """The ``{event field: source kind}`` of a shard's meta (old shards: ``{'prei': 'dvs_prei'}``)."""
    return check_event_sources(dict(meta.get("event_sources", DEFAULT_EVENT_SOURCES)))


class DemoFormatError(ValueError):
    """A shard on disk does not follow the format (names the file and field)."""


ACTION_BOUND = 1.0 + 1e-6  # actions are normalised to [-1, 1] (the env's range), float32 slack


def first_bad_row(name: str, a) -> Optional[tuple[int, str]]:
    """``(row, reason)`` of the first row of ``a`` ((N, D) ``action`` or ``proprio``) that is not finite
    or (``action``) outside [-1, 1]; None if every row is valid.  One vectorised pass (N x 7 / N x 8)."""
    a = np.asarray(a)
    bad = ~np.isfinite(a).all(axis=1)
    if name == "action":
        with np.errstate(invalid="ignore"):
            out = (np.abs(a) > ACTION_BOUND).any(axis=1)
        bad |= out
    if not bad.any():
        return None
    r = int(np.argmax(bad))
    vals = np.array2string(np.asarray(a[r], np.float64), precision=4, max_line_width=200)
    if not np.isfinite(a[r]).all():
        return r, f"holds non-finite values {vals} (must be finite)"
    return r, f"holds {vals}, outside [-1, 1] (actions must be normalised to the env's range)"


def shard_dir(root, suite: str, task: str, index: int = 0) -> Path:
    return Path(root) / suite / task / f"shard_{index:05d}"


def _check_episode(ep: dict, image_size: int, with_wrist: bool, event_sources: Optional[dict] = None,
                   where: str = "episode") -> int:
    """The episode's step count; ValueError naming ``where`` (and the row for actions / proprio)."""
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
        if kind == "events" and a.dtype != np.uint8 and not np.issubdtype(a.dtype, np.floating):
            raise ValueError(f"episode field {k!r} must be float maps in [0, 1] or uint8 (q / 255), got {a.dtype}")
        if k in ("action", "proprio"):
            bad = first_bad_row(k, a)
            if bad is not None:
                raise ValueError(f"{where}: field {k!r} row {bad[0]} {bad[1]}")
        elif k != "agentview" and k != "wrist" and a.dtype != np.uint8 and not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: field {k!r} holds non-finite values")
    if "anchor" in ep and (np.asarray(ep["anchor"]).dtype != np.bool_ or not np.asarray(ep["anchor"]).any()):
        raise ValueError(f"{where}: field 'anchor' must be bool with at least one True row (a training sample)")
    for k in sources:
        p = np.asarray(ep[k])
        if p.dtype != np.uint8 and (p.min() < 0 or p.max() > 1):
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
    event_dtype: str = "uint8"  # 'uint8' (encoding uint8_255) | 'float16' (the schema-1 format); module doc
    event_provenance: Optional[dict] = None  # {event field: {"source": kind, ...}}; None = {"source": kind}
    scene_tasks: Optional[list] = None  # suite task indices of the task-group scene made in; None: the shared scene
    layout_shift: float = 0.0  # m: EnvConfig.layout_shift of the episodes (recorded only when > 0)
    collisions: str = "full"  # EnvConfig.collisions of the episodes' scene (recorded only when not "full": the
    # shards made before the coarse model became the default lack it and are "full")

    def __post_init__(self):
        self.root = Path(self.root)
        self.event_sources = check_event_sources(dict(DEFAULT_EVENT_SOURCES if self.event_sources is None
                                                      else self.event_sources))
        self.event_encoding = check_event_dtype(self.event_dtype)
        self.event_provenance = check_event_provenance(
            {k: {"source": v} for k, v in self.event_sources.items()} if self.event_provenance is None
            else dict(self.event_provenance), self.event_sources)
        self._episodes: list[dict] = []
        self._seeds: list[int] = []

    @property
    def path(self) -> Path:
        return shard_dir(self.root, self.suite, self.task, self.index)

    def add_episode(self, episode: dict, seed: int) -> None:
        """Append one episode: a dict of per-step arrays (see the module docstring; event maps as floats in
        [0, 1] or uint8 ``q`` = already ``uint8_255``-encoded), stored in the shard's event encoding."""
        _check_episode(episode, self.image_size, self.with_wrist, self.event_sources,
                       where=f"{self.path} episode {len(self._episodes)}")
        self._episodes.append({k: (encode_events(v, self.event_encoding) if FIELDS[k][1] == "events"
                                   else np.asarray(v, FIELDS[k][0])) for k, v in episode.items()})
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
        meta = {"schema": ENCODING_SCHEMA[self.event_encoding], "suite": self.suite, "task": self.task,
                "instruction": self.instruction, "image_size": self.image_size, "control_hz": self.control_hz, "fields": fields,
                "event_sources": self.event_sources,
                "event_channels": {k: SOURCE_CHANNELS[v] for k, v in self.event_sources.items()},
                "event_encoding": self.event_encoding, "event_provenance": self.event_provenance,
                "scene_tasks": None if self.scene_tasks is None else [int(i) for i in self.scene_tasks],
                "num_episodes": len(lengths), "num_steps": int(sum(lengths)),
                "num_anchors": int(sum(int(np.sum(e["anchor"])) if "anchor" in e else len(e["action"])
                                       for e in self._episodes)), "seeds": self._seeds}
        if self.layout_shift:
            meta["layout_shift"] = float(self.layout_shift)
        if self.collisions != "full":
            meta["collisions"] = str(self.collisions)
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        os.replace(tmp, final)
        return final


@dataclass
class Shard:
    """A memory-mapped shard: ``meta`` dict, ``episodes`` (E, 3) and field arrays (raw, as stored: event
    fields in the shard's ``event_encoding``; read them decoded with :meth:`events`)."""

    path: Path
    meta: dict
    episodes: np.ndarray
    arrays: dict
    event_encoding: str = LEGACY_EVENT_ENCODING
    provenance: Optional[dict] = None  # {event field: provenance dict} (module doc)

    @property
    def num_steps(self) -> int:
        return int(self.meta["num_steps"])

    def events(self, field: str, rows=slice(None)) -> np.ndarray:
        """Rows of event field ``field`` decoded: ``(len(rows), H, W, C)`` float32 in [0, 1] (one
        vectorised read + decode; ``rows`` any NumPy index)."""
        if field not in self.arrays or FIELDS[field][1] != "events":
            raise ValueError(f"{self.path}: no event field {field!r}; stored event fields: "
                             f"{[k for k in self.arrays if FIELDS[k][1] == 'events']}")
        return decode_events(self.arrays[field][rows], self.event_encoding)


def open_shard(path) -> Shard:
    """Memory-map one shard, checking its format and its actions (finite, in [-1, 1]) and proprio
    (finite) -- two small arrays read in full; raises :class:`DemoFormatError` naming file and row."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such shard folder")
    try:
        meta = json.loads((path / "meta.json").read_text())
    except FileNotFoundError:
        raise DemoFormatError(f"{path}: missing meta.json (an incomplete shard?)") from None
    except json.JSONDecodeError as e:
        raise DemoFormatError(f"{path}/meta.json: not valid JSON ({e})") from None
    if meta.get("schema") not in READABLE_SCHEMAS:
        raise DemoFormatError(f"{path}/meta.json: schema {meta.get('schema')!r}, expected one of "
                              f"{list(READABLE_SCHEMAS)}")
    try:
        encoding = shard_event_encoding(meta)
        provenance = shard_event_provenance(meta)
    except ValueError as e:
        raise DemoFormatError(f"{path}/meta.json: {e}") from None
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
        dtype = EVENT_ENCODINGS[encoding] if kind == "events" else dtype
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
    for k in ("action", "proprio"):
        bad = first_bad_row(k, arrays[k])
        if bad is not None:
            e = int(np.searchsorted(eps[:, 0], bad[0], side="right")) - 1
            raise DemoFormatError(f"{path / (k + '.npy')}: row {bad[0]} (episode {e}, step {bad[0] - int(eps[e, 0])}) "
                                  f"{bad[1]}")
    return Shard(path, meta, eps, arrays, encoding, provenance)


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
