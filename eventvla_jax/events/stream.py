"""Fixed-capacity event streams as JAX pytrees.

An :class:`EventStream` holds up to ``capacity`` DVS events ``(x, y, t, p)``.
Time is kept as **int32 microseconds relative to a per-stream origin**
``t0_us`` so that a 1 µs resolution survives long recordings: the absolute
time of event ``i`` is ``t0_us + t[i]``.  One stream may span at most
``MAX_SPAN_US`` (2**31 - 1 µs, about 35.8 minutes); hour-long recordings are
read as consecutive windows (``eventvla_jax.events.io.iter_windows``), each
with its own origin, so no precision is lost at any point of the file.

The representations (``prei``, ``time_surface``, ...) take an absolute
``t_end_us`` by default, converted exactly on the host with
``stream.local_time``; inside ``jit`` / ``vmap`` they need the local time
(µs since ``t0_us``) and say so with ``local=True``.

``t0_us`` is stored as a pytree leaf (two int32 words, ``hi * 2**31 + lo``)
so that streams with different origins share one compiled function.
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

MAX_SPAN_US = 2**31 - 1
_WORD = 2**31
MAX_TIME_US = 2**62 - 1  # the largest origin two int32 words hold (~146,000 years)
# the ecosystem's structured-array convention (Tonic, expelliarmus, aedat): one record per event
STRUCT_DTYPE = np.dtype([("x", np.int16), ("y", np.int16), ("t", np.int64), ("p", np.int8)])
_STRUCT_FIELDS = ("x", "y", "t", "p")


def _split_origin(t0_us: int) -> np.ndarray:
    if t0_us < 0:
        raise ValueError(f"time origin must be >= 0 µs, got {t0_us}")
    if t0_us > MAX_TIME_US:
        raise ValueError(f"time origin {t0_us} µs is beyond the largest supported time 2**62 - 1 µs "
                         "(~146,000 years): are the timestamps in µs?")
    return np.array([t0_us // _WORD, t0_us % _WORD], dtype=np.int32)


@struct.dataclass
class EventStream:
    """Up to N events on a ``height x width`` sensor.

    Fields (leading batch axes allowed, e.g. after ``jax.vmap``):
      x, y:  (N,) int32 pixel column / row, ``0 <= x < width``, ``0 <= y < height``
      t:     (N,) int32 µs since the origin, non-decreasing over valid events
      p:     (N,) int8 polarity in {-1, +1}
      valid: (N,) bool, True for real events; padding has ``valid=False``
      t0_words: (2,) int32 origin in µs as ``[hi, lo]`` (see :attr:`t0_us`)
      height, width: static sensor size in pixels
    Padding slots (``valid=False``) sit after the valid events, have
    ``x = y = 0``, ``p = +1`` and ``t`` equal to the last valid timestamp, and
    are never counted by any representation.
    """

    x: jax.Array
    y: jax.Array
    t: jax.Array
    p: jax.Array
    valid: jax.Array
    t0_words: jax.Array
    height: int = struct.field(pytree_node=False)
    width: int = struct.field(pytree_node=False)

    # ------------------------------------------------------------------ host API
    @classmethod
    def from_numpy(
        cls,
        x,
        y,
        t_us,
        p,
        height: int,
        width: int,
        capacity: Optional[int] = None,
        t0_us: Optional[int] = None,
    ) -> "EventStream":
        """Validate host arrays and build a padded stream.

        Args:
          x, y: (n,) integer pixel coordinates (integral floats are accepted).
          t_us: (n,) absolute timestamps in microseconds, finite, non-decreasing
            (integers, or floats holding integral µs values).
          p: (n,) polarity in {-1, +1} or {0, 1} (0 is mapped to -1).
          height, width: sensor size in pixels.
          capacity: padded length N >= n (default n, at least 1).
          t0_us: time origin in µs (default: the first timestamp, or 0 when
            empty).  Must be <= the first timestamp.
        Raises:
          ValueError naming the field and the first offending index.
        """
        height, width = int(height), int(width)
        if height <= 0 or width <= 0:
            raise ValueError(f"sensor size must be positive, got height={height}, width={width}")
        arrays = {"x": x, "y": y, "t_us": t_us, "p": p}
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        for k, v in arrays.items():
            if v.ndim != 1:
                raise ValueError(f"{k} must be 1-D, got shape {v.shape}")
        n = len(arrays["x"])
        for k, v in arrays.items():
            if len(v) != n:
                raise ValueError(
                    f"mismatched lengths: x has {n} events but {k} has {len(v)}"
                )
        xi = _as_int("x", arrays["x"])
        yi = _as_int("y", arrays["y"])
        _check_range("x", xi, width)
        _check_range("y", yi, height)
        pi = _as_polarity(arrays["p"])
        ti = _as_time(arrays["t_us"])
        if t0_us is None:
            t0_us = int(ti[0]) if n else 0
        t0_us = int(t0_us)
        if n and ti[0] < t0_us:
            raise ValueError(f"t_us[0]={int(ti[0])} lies before the origin t0_us={t0_us}")
        rel = ti - t0_us
        if n and rel[-1] > MAX_SPAN_US:
            bad = int(np.argmax(rel > MAX_SPAN_US))
            raise ValueError(
                f"t_us[{bad}] is {int(rel[bad])} µs after the origin; one EventStream spans at "
                f"most {MAX_SPAN_US} µs (~35.8 min): read long recordings in windows "
                "(eventvla_jax.events.io.iter_windows)"
            )
        if capacity is None:
            capacity = max(n, 1)
        capacity = int(capacity)
        if capacity < n:
            raise ValueError(f"capacity {capacity} is smaller than the event count {n}")
        return cls.from_arrays_unchecked(xi, yi, rel, pi, height, width, capacity, t0_us)

    @classmethod
    def from_structured(
        cls,
        events,
        sensor_size,
        capacity: Optional[int] = None,
        t0_us: Optional[int] = None,
    ) -> "EventStream":
        """Build a stream from a NumPy structured array of events (Tonic's convention).

        Args:
          events: (n,) structured array with fields ``x``, ``y``, ``t``
            (absolute µs, sorted) and ``p`` ({0, 1}, bool or {-1, +1}), in any
            order; other fields are ignored.  This is what Tonic's datasets
            and readers return (and expelliarmus / aedat decoders).
          sensor_size: Tonic's order, ``(width, height)`` or ``(width,
            height, polarities)`` with polarities 1 or 2, e.g.
            ``tonic.datasets.NMNIST.sensor_size == (34, 34, 2)``.
          capacity, t0_us: as :meth:`from_numpy`.
        Raises:
          ValueError naming a missing field, a bad ``sensor_size``, or (from
          :meth:`from_numpy`) the first offending event.
        """
        arr = np.asarray(events)
        names = arr.dtype.names
        if names is None:
            raise ValueError(
                f"expected a structured array with fields x, y, t, p, got dtype {arr.dtype} "
                "(for separate arrays use EventStream.from_numpy)"
            )
        missing = [k for k in _STRUCT_FIELDS if k not in names]
        if missing:
            raise ValueError(f"the structured array lacks field(s) {missing}; it has {list(names)}")
        if arr.ndim != 1:
            raise ValueError(f"expected a 1-D structured array of events, got shape {arr.shape}")
        try:
            size = tuple(int(v) for v in sensor_size)
        except (TypeError, ValueError):
            raise ValueError(f"sensor_size must be (width, height[, polarities]), got {sensor_size!r}") from None
        if len(size) not in (2, 3) or (len(size) == 3 and size[2] not in (1, 2)):
            raise ValueError(
                f"sensor_size must be Tonic's (width, height) or (width, height, polarities) with polarities "
                f"1 or 2, got {sensor_size!r}"
            )
        width, height = size[0], size[1]
        return cls.from_numpy(arr["x"], arr["y"], arr["t"], arr["p"], height, width, capacity=capacity, t0_us=t0_us)

    def to_structured(self, dtype=None) -> np.ndarray:
        """Valid events as a NumPy structured array (unbatched stream; the inverse of
        :meth:`from_structured`).

        dtype: a structured dtype with fields ``x, y, t, p`` (e.g.
          ``tonic.datasets.NMNIST.dtype``); default ``STRUCT_DTYPE``: x, y
          int16, t int64 absolute µs, p int8 in {0, 1} (1 = ON).  Polarity is
          always written as {0, 1} (``True``/``False`` for a bool field), as
          Tonic's transforms index polarity channels with it.
        """
        ev = self.to_numpy()
        dt = STRUCT_DTYPE if dtype is None else np.dtype(dtype)
        if dt.names is None or any(k not in dt.names for k in _STRUCT_FIELDS):
            raise ValueError(f"dtype must be structured with fields x, y, t, p, got {dt}")
        out = np.zeros(len(ev["t"]), dtype=dt)
        vals = {"x": ev["x"], "y": ev["y"], "t": ev["t"], "p": (ev["p"] > 0).astype(np.int8)}
        for k, v in vals.items():
            field = dt.fields[k][0]
            if field.kind in "iu" and len(v) and (v.max() > np.iinfo(field).max or v.min() < np.iinfo(field).min):
                raise ValueError(f"field {k!r} of dtype {field} cannot hold the values ({v.min()} .. {v.max()})")
            out[k] = v
        return out

    @classmethod
    def from_arrays_unchecked(cls, x, y, t_rel, p, height, width, capacity, t0_us=0):
        """Pad already-validated host arrays (t relative to ``t0_us``) to ``capacity``."""
        n = len(x)
        pad = capacity - n
        last_t = int(t_rel[-1]) if n else 0
        xs = np.concatenate([np.asarray(x, np.int32), np.zeros(pad, np.int32)])
        ys = np.concatenate([np.asarray(y, np.int32), np.zeros(pad, np.int32)])
        ts = np.concatenate([np.asarray(t_rel, np.int64).astype(np.int32), np.full(pad, last_t, np.int32)])
        ps = np.concatenate([np.asarray(p, np.int8), np.ones(pad, np.int8)])
        valid = np.concatenate([np.ones(n, bool), np.zeros(pad, bool)])
        return cls(
            x=jnp.asarray(xs),
            y=jnp.asarray(ys),
            t=jnp.asarray(ts),
            p=jnp.asarray(ps),
            valid=jnp.asarray(valid),
            t0_words=jnp.asarray(_split_origin(int(t0_us))),
            height=int(height),
            width=int(width),
        )

    @classmethod
    def empty(cls, height: int, width: int, capacity: int, t0_us: int = 0) -> "EventStream":
        """A stream with no valid events."""
        z = np.zeros(0, np.int64)
        return cls.from_arrays_unchecked(z, z, z, z, height, width, max(int(capacity), 1), t0_us)

    # ---------------------------------------------------------------- properties
    @property
    def capacity(self) -> int:
        return int(self.x.shape[-1])

    @property
    def t0_us(self) -> int:
        """Absolute origin in µs (host only; unbatched streams)."""
        w = np.asarray(self.t0_words, dtype=np.int64)
        if w.shape != (2,):
            raise ValueError("t0_us is defined for an unbatched stream")
        return int(w[0]) * _WORD + int(w[1])

    def local_time(self, t_abs_us: int) -> int:
        """Absolute µs -> the stream's local int32 time base (host side)."""
        rel = int(t_abs_us) - self.t0_us
        if not -_WORD <= rel <= MAX_SPAN_US:
            raise ValueError(f"time {t_abs_us} µs is outside this stream's int32 range")
        return rel

    def num_valid(self) -> jax.Array:
        """Number of valid (non-padding) events, () int32 (per stream when batched)."""
        return jnp.sum(self.valid, axis=-1, dtype=jnp.int32)

    def to_numpy(self) -> dict:
        """Valid events as host arrays with absolute int64 µs timestamps (unbatched)."""
        v = np.asarray(self.valid)
        if v.ndim != 1:
            raise ValueError("to_numpy is defined for an unbatched stream")
        return {
            "x": np.asarray(self.x)[v],
            "y": np.asarray(self.y)[v],
            "t": np.asarray(self.t, np.int64)[v] + self.t0_us,
            "p": np.asarray(self.p)[v],
        }


def stack_streams(streams) -> EventStream:
    """Stack unbatched streams of equal capacity and sensor size on a new axis 0."""
    streams = list(streams)
    if not streams:
        raise ValueError("stack_streams needs at least one stream")
    h, w, c = streams[0].height, streams[0].width, streams[0].capacity
    for i, s in enumerate(streams):
        if (s.height, s.width, s.capacity) != (h, w, c):
            raise ValueError(
                f"stream {i} has (height, width, capacity)={(s.height, s.width, s.capacity)}, "
                f"expected {(h, w, c)}"
            )
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *streams)


# ------------------------------------------------------------------ validation
def _as_int(name: str, v: np.ndarray) -> np.ndarray:
    if v.size == 0:
        return v.astype(np.int64)
    if np.issubdtype(v.dtype, np.integer):
        return v.astype(np.int64)
    if np.issubdtype(v.dtype, np.bool_):
        raise ValueError(f"{name} must hold integers, got dtype bool")
    if np.issubdtype(v.dtype, np.floating):
        finite = np.isfinite(v)
        if not finite.all():
            i = int(np.argmin(finite))
            raise ValueError(f"{name}[{i}]={v[i]} is not finite")
        integral = v == np.round(v)
        if not integral.all():
            i = int(np.argmin(integral))
            raise ValueError(f"{name}[{i}]={v[i]} is not an integer coordinate")
        return v.astype(np.int64)
    raise ValueError(f"{name} must hold integers, got dtype {v.dtype}")


def _check_range(name: str, v: np.ndarray, size: int) -> None:
    bad = (v < 0) | (v >= size)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}[{i}]={int(v[i])} is outside the sensor (0 <= {name} < {size})")


def _as_polarity(p: np.ndarray) -> np.ndarray:
    if p.size == 0:
        return p.astype(np.int8)
    if np.issubdtype(p.dtype, np.bool_):
        p = p.astype(np.int64)
    if np.issubdtype(p.dtype, np.floating):
        if not np.isfinite(p).all():
            i = int(np.argmin(np.isfinite(p)))
            raise ValueError(f"p[{i}]={p[i]} is not a valid polarity")
    elif not np.issubdtype(p.dtype, np.integer):
        raise ValueError(f"p must be numeric, got dtype {p.dtype}")
    pm = (p == -1) | (p == 1)
    zo = (p == 0) | (p == 1)
    if pm.all():
        return p.astype(np.int8)
    if zo.all():
        return np.where(p == 0, -1, 1).astype(np.int8)
    either = pm | zo
    if not either.all():
        i = int(np.argmax(~either))
        raise ValueError(f"p[{i}]={p[i]} is not a valid polarity: expected {{-1, +1}} or {{0, 1}}")
    # every value is in {-1, 0, 1} but both -1 and 0 occur: the later kind is the offender
    first_neg, first_zero = int(np.argmax(p == -1)), int(np.argmax(p == 0))
    i = max(first_neg, first_zero)
    raise ValueError(
        f"p[{i}]={p[i]} mixes polarity conventions: use {{-1, +1}} or {{0, 1}}, not both"
    )


def _as_time(t: np.ndarray) -> np.ndarray:
    """(n,) timestamps -> int64 µs, checked: finite, integral, >= 0, < 2**62, non-decreasing; float
    times must be exact (float32 holds every integer µs only up to 2**24 µs, ~16.8 s)."""
    if t.size == 0:
        return t.astype(np.int64)
    if np.issubdtype(t.dtype, np.floating):
        finite = np.isfinite(t)
        if not finite.all():
            i = int(np.argmin(finite))
            raise ValueError(f"t_us[{i}]={t[i]} is not finite")
        exact = 2 ** (np.finfo(t.dtype).nmant + 1)  # every integer up to this is representable
        if np.abs(t).max() > exact:
            i = int(np.argmax(np.abs(t) > exact))
            raise ValueError(
                f"t_us is {t.dtype} with values above 2**{np.finfo(t.dtype).nmant + 1} µs (t_us[{i}]={t[i]}), "
                f"which {t.dtype} cannot hold exactly (rounded to multiples of "
                f"{int(np.spacing(t.dtype.type(np.abs(t).max())))} µs): pass int64 µs"
            )
        integral = t == np.round(t)
        if not integral.all():
            i = int(np.argmin(integral))
            raise ValueError(
                f"t_us[{i}]={t[i]} is not an integral number of microseconds "
                "(convert seconds to µs first)"
            )
        t = t.astype(np.int64)
    elif np.issubdtype(t.dtype, np.integer):
        t = t.astype(np.int64)
    else:
        raise ValueError(f"t_us must be numeric, got dtype {t.dtype}")
    if t[0] < 0:
        raise ValueError(f"t_us[0]={int(t[0])} is negative")
    if t.max() > MAX_TIME_US:
        i = int(np.argmax(t > MAX_TIME_US))
        raise ValueError(f"t_us[{i}]={int(t[i])} is beyond the largest supported time 2**62 - 1 µs "
                         "(~146,000 years): are the timestamps in µs?")
    dec = np.diff(t) < 0
    if dec.any():
        i = int(np.argmax(dec)) + 1
        raise ValueError(
            f"timestamps decrease at t_us[{i}]={int(t[i])} < t_us[{i - 1}]={int(t[i - 1])}: "
            "events must be sorted by time"
        )
    return t
