"""Training batches gathered on the accelerator from a device-resident copy of the demos.

:class:`DemoDataset` builds each batch on the host: it gathers the rows of the memory-mapped shards, decodes
uint8 images and event maps to float32 and the train loop copies the result to the device.  At 64 px a stage-3
batch of 64 anchors with an 8-step event history and an 8-step future-PREI target is ~50 MB of float32, built
by NumPy on the host for every step.  :class:`DeviceBatches` instead puts every stored row on the device
once, as stored (uint8 images and event maps, float32 proprio and actions: the dataset's bytes, e.g. ~0.5 GB
for 110 episodes at 64 px with the wrist view), and gathers and decodes a batch in one jitted call from the
anchor indices.  The indices come from :meth:`DemoDataset.sample_indices` (the same ``(seed, step)`` draw),
and the values are the host loader's bit for bit: uint8 maps are decoded through a 256-entry float32 table
made by NumPy's ``q / 255`` (XLA would rewrite a division by 255 as a multiplication, an ulp off), float16
maps by a cast.

Shapes and meaning of every field: :mod:`.loader` (``rgb`` / ``wrist`` ``(B, H, W, 3)``, ``events``
``(B, history, H, W, C)`` zero before the episode start, ``actions`` ``(B, K, 7)`` and ``future_prei``
``(B, K, H, W, 3)`` repeating the last step past the episode end).  Shards of mixed event encodings are
refused (one stored dtype per field on the device).
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .loader import DemoDataset

# q -> q / 255 as the host decodes it (np.divide(q, float32(255)) and uint8 / float32(255) alike)
_U8_TABLE = np.divide(np.arange(256, dtype=np.uint8), np.float32(255), dtype=np.float32)


def _decode(a: jax.Array) -> jax.Array:
    """Stored maps -> float32 in [0, 1]: uint8 through :data:`_U8_TABLE`, float16 by a cast."""
    if a.dtype == jnp.uint8:  # a table, not a division: XLA turns x / 255 into x * (1 / 255), off by an ulp
        return jnp.asarray(_U8_TABLE)[a.astype(jnp.int32)]
    return a.astype(jnp.float32)


class DeviceBatches:
    """The rows of ``data`` (a :class:`DemoDataset`) on the default device; :meth:`get` / :meth:`batch_fn` as the
    dataset's, returning device arrays.  ``with_events=False`` leaves the event maps on the host (a stage that
    trains the RGB pathway alone never reads them).  Memory: the stored bytes of the fields it keeps."""

    def __init__(self, data: DemoDataset, *, with_events: bool = True):
        if not isinstance(data, DemoDataset):
            raise TypeError(f"DeviceBatches needs a DemoDataset, got {type(data).__name__}")
        if with_events and len(data.event_encodings) != 1:
            raise ValueError(f"{data.root}: shards of different event encodings {list(data.event_encodings)} cannot "
                             "share one device array; re-make the demos with one encoding or use host batches")
        self.data, self.with_events = data, bool(with_events)
        offsets = np.cumsum([0] + [s.num_steps for s in data.shards])
        self._offset = offsets[:-1]

        def stack(field):
            return jnp.asarray(np.concatenate([np.asarray(s.arrays[field]) for s in data.shards]))

        self._fields = {"agentview": stack("agentview"), "proprio": stack("proprio"), "action": stack("action")}
        if data.use_wrist:
            self._fields["wrist"] = stack("wrist")
        if self.with_events:
            self._fields["events"] = stack(data.event_field)
            if data.has_future_prei:
                self._fields["prei"] = (self._fields["events"] if data.event_field == "prei" else stack("prei"))
        off = self._offset[data._sid]
        # per anchor: its global row, the first and last global row of its episode, its instruction's tokens
        self._row = jnp.asarray((off + data._row).astype(np.int32))
        self._first = jnp.asarray((off + data._first).astype(np.int32))
        self._last = jnp.asarray((off + data._last).astype(np.int32))
        self._tokens = jnp.asarray(data._tokens[data._sid])
        self._mask = jnp.asarray(data._mask[data._sid])
        self._gather = jax.jit(self._gather_impl, static_argnames=("with_events",))

    def __len__(self) -> int:
        return len(self.data)

    @property
    def nbytes(self) -> int:
        """Bytes of the device-resident rows (fields shared by two names counted once)."""
        return sum(a.nbytes for a in {id(a): a for a in self._fields.values()}.values())

    def _gather_impl(self, fields, idx, row, first, last, tokens, mask, with_events: bool):
        from ..model.policy import Batch

        d = self.data
        r, f0, f1 = row[idx], first[idx], last[idx]
        out = {"rgb": _decode(fields["agentview"][r]), "proprio": fields["proprio"][r].astype(jnp.float32)}
        if "wrist" in fields:
            out["wrist"] = _decode(fields["wrist"][r])
        fut = jnp.minimum(r[:, None] + jnp.arange(d.chunk)[None], f1[:, None])
        out["actions"] = fields["action"][fut].astype(jnp.float32)
        if with_events:
            hist = r[:, None] + jnp.arange(-d.history + 1, 1)[None]  # (B, h), oldest first
            inside = hist >= f0[:, None]
            ev = _decode(fields["events"][jnp.maximum(hist, f0[:, None])])
            out["events"] = ev * inside[..., None, None, None].astype(jnp.float32)
            if "prei" in fields:
                nxt = jnp.minimum(r[:, None] + 1 + jnp.arange(d.chunk)[None], f1[:, None])
                out["future_prei"] = _decode(fields["prei"][nxt])
        return Batch(rgb=out["rgb"], proprio=out["proprio"], tokens=tokens[idx], token_mask=mask[idx],
                     events=out.get("events"), wrist=out.get("wrist"), actions=out["actions"],
                     future_prei=out.get("future_prei"))

    def get(self, indices, with_events: bool = True):
        """The :class:`~eventvla_jax.model.Batch` of the anchor ``indices`` (device arrays; values as
        :meth:`DemoDataset.get`).  ``with_events=True`` needs a copy made with events."""
        idx = np.asarray(indices, np.int64).reshape(-1)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= len(self):
            raise ValueError(f"anchor indices must lie in [0, {len(self)}), got "
                             f"{'none' if idx.size == 0 else f'min {idx.min()} max {idx.max()}'}")
        if with_events and not self.with_events:
            raise ValueError("this DeviceBatches holds no event maps (made with with_events=False)")
        return self._gather(self._fields, jnp.asarray(idx.astype(np.int32)), self._row, self._first, self._last,
                            self._tokens, self._mask, with_events=bool(with_events))

    def batch_fn(self, seed: int, batch_size: int, pool: Optional[np.ndarray] = None, with_events: bool = True):
        """``fn(step, key) -> Batch`` drawing the anchors of :meth:`DemoDataset.batch_fn` (same seed, step and
        pool), gathered on the device."""
        data = self.data

        def fn(step, key=None):
            return self.get(data.sample_indices(seed, int(step), batch_size, pool), with_events=with_events)

        return fn


__all__ = ["DeviceBatches"]
