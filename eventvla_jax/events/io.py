"""Reading and writing event recordings: ``.npz``, DSEC-style HDF5 and text;
reading event-camera recordings in their native formats (Prophesee EVT 2.0 /
EVT 3.0 ``.raw`` and ``.dat``, iniVation AEDAT 4, N-MNIST ``.bin``; see
:mod:`eventvla_jax.events.formats`).

Every loader returns an :class:`~eventvla_jax.events.stream.EventStream`
whose absolute times are exact: ``stream.t0_us + stream.t`` equals the file's
int64 µs timestamps, also far beyond 2**31 µs (an hour is 3.6e9 µs).  One
stream spans at most ``MAX_SPAN_US`` (~35.8 min); longer recordings are read
with :func:`iter_windows`, which gives each window its own origin.

Formats (``load_events`` dispatches on the suffix):

``.npz``  arrays ``x, y`` (integers), ``t`` (integer absolute µs), ``p``
    ({-1, +1} or {0, 1}, integers or bool) and 0-d ``height, width``.
    :func:`save_npz` writes int64 ``t``, int8 ``p`` in {-1, +1}, uncompressed
    by default.
``.h5`` / ``.hdf5``  DSEC layout: datasets ``events/x``, ``events/y``,
    ``events/t``, ``events/p``; optional scalar ``t_offset`` (µs; event times
    are ``t_offset + events/t``); optional ``ms_to_idx`` with
    ``ms_to_idx[k]`` = index of the first event with ``events/t >= 1000 k``
    (relative to ``t_offset``); optional sensor size as root attributes (or
    scalar datasets) ``height``, ``width`` -- DSEC files have none, so pass
    ``height=480, width=640`` for them.  :func:`save_h5` writes int64
    relative ``t``, uint8 ``p`` in {0, 1}, ``t_offset`` = first timestamp,
    ``ms_to_idx`` and the size attributes.  Needs h5py (``pip install
    eventvla-jax[io]``, which also brings hdf5plugin: it is imported before
    reading, so DSEC's Blosc / Zstd-compressed files open as they are; a
    dataset whose filter is not installed is refused on opening, naming it).
``.txt``  one event ``t x y p`` per line, whitespace separated (RPG / ECD
    ``events.txt``); blank lines and ``#`` comments are skipped; polarity
    {0, 1} or {-1, +1}.  ``time_unit="s"``: ``t`` in seconds, parsed as
    float64 and converted with :func:`seconds_to_us` (round half to even,
    exact for any µs-resolution timestamp below ~142 years); a file whose
    first timestamps are all written as whole numbers (not all 0) is refused
    as ambiguous (most likely integer µs: pass ``time_unit="us"``);
    ``time_unit="us"``: integer µs.  :func:`save_txt` writes seconds with
    exactly six decimals from integer arithmetic (no float rounding) and
    polarity in {0, 1}.
``.raw`` / ``.dat`` / ``.aedat4`` (or ``.aedat``) / ``.bin``  native
    event-camera formats, read only (:func:`load_prophesee`,
    :func:`load_aedat4`, :func:`load_nmnist`), decoded by expelliarmus,
    aedat or numpy (:mod:`eventvla_jax.events.formats`; ``pip install
    'eventvla-jax[io]'``).  The sensor size comes from the file when it
    stores one; a ``.raw`` file's EVT version comes from its header.

Memory behaviour:

* HDF5: only the needed slices are read.  Time boundaries are located with
  ``ms_to_idx`` (a few element reads, then a search inside one millisecond)
  or, without it, a binary search on ``events/t`` by element reads that
  finishes on one block of at most 4096 timestamps.  ``iter_windows`` holds
  one window in memory.
* ``.npz``: members stored uncompressed (what :func:`save_npz` writes by
  default) are memory-mapped, so the same slice-only reads apply.  Members of
  a compressed ``.npz`` (``np.savez_compressed``) cannot be mapped and are
  decompressed whole on opening: use uncompressed ``.npz`` or HDF5 for big
  recordings.
* Text: read as a stream in blocks of ``chunk_bytes``; ``iter_windows`` holds
  one window plus one block.  Text has no index, so a window reader started
  at ``start_us`` still parses every line before it.
* Native camera formats: decoded as a stream of blocks (``chunk_events``
  events; one packet for AEDAT 4), as text: one window plus one block in
  memory, every block before ``start_us`` decoded and dropped.

Timestamps must be sorted.  Text files are checked line by line (a line
number is given on failure), native camera files event by event (the
event's index in the file is given); for HDF5 / ``.npz`` (not read whole) the
search checks the order of every timestamp it reads -- its probes and the
block of at most 4096 around each window boundary -- and every loaded slice
or window is checked by ``EventStream.from_numpy``, so an unsorted file read
by time window is an error, not an empty window.
"""
from __future__ import annotations

import importlib
import os
import struct
import warnings
import zipfile
from collections.abc import Mapping
from typing import Iterator, Optional

import numpy as np

from . import formats as _native
from .stream import (
    MAX_SPAN_US,
    EventStream,
    _as_int,
    _as_polarity,
    _as_time,
    _check_range,
)

__all__ = [
    "SUPPORTED_SUFFIXES",
    "load_events",
    "load_npz",
    "save_npz",
    "load_h5",
    "save_h5",
    "load_txt",
    "save_txt",
    "load_prophesee",
    "load_aedat4",
    "load_nmnist",
    "iter_windows",
    "seconds_to_us",
]

SUPPORTED_SUFFIXES = (".npz", ".h5", ".hdf5", ".txt", ".raw", ".dat", ".aedat4", ".aedat", ".bin")
_FORMATS = {"npz": "npz", "h5": "h5", "hdf5": "h5", "txt": "txt", "raw": "raw", "evt2": "evt2", "evt3": "evt3",
            "dat": "dat", "aedat4": "aedat4", "aedat": "aedat4", "bin": "nmnist", "nmnist": "nmnist"}
_SUFFIX_FORMAT = {".npz": "npz", ".h5": "h5", ".hdf5": "h5", ".txt": "txt", **_native.NATIVE_SUFFIXES}
_NATIVE_KINDS = ("raw", "evt2", "evt3", "dat", "aedat4", "nmnist")
_CHUNK_BYTES = 1 << 22  # text block size (4 MiB, ~150k events)
_CHUNK_EVENTS = 1 << 18  # events per decoded block of a native camera file
_MAX_LINE_BYTES = 1 << 20
_SEARCH_BLOCK = 4096  # binary search reads element-wise down to this many timestamps
_MS_BLOCK = 1 << 20  # ms_to_idx entries computed per step when writing
_COLS = ("x", "y", "t", "p")


# ------------------------------------------------------------------ helpers
def seconds_to_us(t_s) -> np.ndarray:
    """Seconds -> integral microseconds.

    Args:
      t_s: array-like of seconds, converted to float64 (never float32).
    Returns:
      int64 µs, ``np.rint(t_s * 1e6)`` (round half to even).  float64 holds
      µs-resolution times exactly enough for this to be exact up to ~4e15 µs.
    """
    t = np.asarray(t_s, dtype=np.float64) * 1e6
    if not np.isfinite(t).all():
        i = int(np.argmin(np.isfinite(t)))
        raise ValueError(f"t_s[{i}]={np.ravel(t_s)[i]} is not finite")
    return np.rint(t).astype(np.int64)


def _import_h5py():
    try:
        import h5py
    except ImportError as e:
        raise ImportError(
            "reading or writing HDF5 event files needs h5py: pip install 'eventvla-jax[io]'"
        ) from e
    try:  # registers the Blosc / Zstd / LZ4 ... filters DSEC files are written with
        importlib.import_module("hdf5plugin")
    except ImportError:
        pass
    return h5py


def _require_file(path: str) -> None:
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a directory, not an event file")


def _format_of(path: str, fmt: Optional[str]) -> str:
    if fmt is not None:
        key = str(fmt).lower().lstrip(".")
        if key not in _FORMATS:
            raise ValueError(f"unknown fmt={fmt!r}; supported: {sorted(_FORMATS)}")
        return _FORMATS[key]
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in _SUFFIX_FORMAT:
        raise ValueError(
            f"{path}: unsupported file type {suffix or '(no suffix)'!r}; "
            f"supported: {', '.join(SUPPORTED_SUFFIXES)}"
        )
    return _SUFFIX_FORMAT[suffix]


def _int_arg(name: str, v, minimum: int = 0, maximum: Optional[int] = None) -> Optional[int]:
    if v is None:
        return None
    if isinstance(v, np.ndarray) and v.ndim == 0:
        v = v[()]
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer, float, np.floating)):
        raise ValueError(f"{name} must be an integer, got {v!r}")
    if isinstance(v, (float, np.floating)) and not (np.isfinite(v) and v == int(v)):
        raise ValueError(f"{name} must be an integral number, got {v!r}")
    v = int(v)
    if v < minimum or (maximum is not None and v > maximum):
        hi = "" if maximum is None else f" and <= {maximum}"
        raise ValueError(f"{name} must be >= {minimum}{hi}, got {v}")
    return v


_DSEC_HINT = "pass height= and width= (DSEC event files: height=480, width=640)"


def _resolve_size(path: str, file_h, file_w, height, width, hint: str = "") -> tuple[int, int]:
    out = []
    for name, arg, stored in (("height", height, file_h), ("width", width, file_w)):
        arg = _int_arg(name, arg, minimum=1)
        if arg is not None and stored is not None and arg != stored:
            raise ValueError(f"{path}: {name}={arg} was passed but the file stores {name}={stored}")
        val = arg if arg is not None else stored
        if val is None:
            raise ValueError(f"{path}: the file does not store the sensor size ({name}); {hint or _DSEC_HINT}")
        out.append(int(val))
    return out[0], out[1]


def _to_stream(path, ev, height, width, capacity, t0_us, context=""):
    try:
        return EventStream.from_numpy(
            ev["x"], ev["y"], ev["t"], ev["p"], height, width, capacity=capacity, t0_us=t0_us
        )
    except ValueError as e:
        raise ValueError(f"{path}{context}: {e}") from e


def _host_events(path: str, events, height, width, need_size: bool = True):
    """Validated host copy of events to save: dict of (n,) arrays, t absolute int64 µs."""
    where = f"cannot save {path}"
    if isinstance(events, EventStream):
        if np.ndim(events.valid) != 1:
            raise ValueError(f"{where}: expected an unbatched EventStream, got valid.shape {np.shape(events.valid)}")
        for name, arg, val in (("height", height, events.height), ("width", width, events.width)):
            if arg is not None and int(arg) != val:
                raise ValueError(f"{where}: {name}={arg} was passed but the stream has {name}={val}")
        height, width = events.height, events.width
        ev = events.to_numpy()
    elif isinstance(events, Mapping):
        missing = [k for k in _COLS if k not in events]
        if missing:
            raise ValueError(
                f"{where}: events lack {missing}; expected keys 'x', 'y', 't' (absolute µs), 'p'"
            )
        ev = {k: np.asarray(events[k]) for k in _COLS}
        if height is None and "height" in events:
            height = int(np.asarray(events["height"]))
        if width is None and "width" in events:
            width = int(np.asarray(events["width"]))
    else:
        raise ValueError(f"{where}: expected an EventStream or a dict with x, y, t, p; got {type(events).__name__}")
    if need_size and (height is None or width is None):
        raise ValueError(f"{where}: height and width are required")
    try:
        for k, v in ev.items():
            if v.ndim != 1:
                raise ValueError(f"{k} must be 1-D, got shape {v.shape}")
            if len(v) != len(ev["x"]):
                raise ValueError(f"mismatched lengths: x has {len(ev['x'])} events but {k} has {len(v)}")
        out = {"x": _as_int("x", ev["x"]), "y": _as_int("y", ev["y"])}
        if height is not None:
            height = _int_arg("height", height, minimum=1)
            _check_range("y", out["y"], height)
        if width is not None:
            width = _int_arg("width", width, minimum=1)
            _check_range("x", out["x"], width)
        out["t"] = _as_time(ev["t"])
        out["p"] = _as_polarity(ev["p"])
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from e
    return out, height, width


def _check_columns(path: str, cols: dict, label) -> int:
    """Check 1-D integer columns of equal length; returns the event count."""
    for k in _COLS:
        a = cols[k]
        if len(a.shape) != 1:
            raise ValueError(f"{path}: {label(k)} must be 1-D, got shape {tuple(a.shape)}")
        kind = np.dtype(a.dtype).kind
        if not (kind in "iu" or (k == "p" and kind == "b")):
            expected = {"t": "integer microseconds", "p": "integer or bool polarity"}.get(k, "integer pixels")
            raise ValueError(f"{path}: {label(k)} has dtype {a.dtype}, expected {expected}")
    n = int(cols["x"].shape[0])
    for k in _COLS[1:]:
        if int(cols[k].shape[0]) != n:
            raise ValueError(
                f"{path}: lengths differ: {label('x')} has {n} events but {label(k)} has {cols[k].shape[0]}"
            )
    return n


def _scalar_int(path: str, what: str, value) -> int:
    a = np.asarray(value)
    if a.size != 1 or a.dtype.kind not in "iu":
        raise ValueError(f"{path}: {what} must be an integer scalar, got dtype {a.dtype} shape {a.shape}")
    return int(a.reshape(()))


class _Unsorted(ValueError):
    """``arr[i] > arr[j]`` for ``i < j`` found while searching (the column is not sorted)."""

    def __init__(self, i: int, ti: int, j: int, tj: int):
        self.i, self.ti, self.j, self.tj = i, ti, j, tj
        super().__init__(f"[{i}]={ti} > [{j}]={tj}")


def _bisect(arr, value: int, lo: int, hi: int) -> int:
    """First index i in [lo, hi] with arr[i] >= value (arr sorted; element reads).

    Checks what it reads -- the probed elements and the final block of at most ``_SEARCH_BLOCK``
    around the boundary -- for order, raising :class:`_Unsorted` (a search on unsorted data would
    otherwise return a meaningless index, e.g. an empty window)."""
    probes = []
    while hi - lo > _SEARCH_BLOCK:
        mid = (lo + hi) // 2
        v = int(arr[mid])
        probes.append((mid, v))
        if v < value:
            lo = mid + 1
        else:
            hi = mid
    block = np.asarray(arr[lo:hi]).astype(np.int64)
    if len(block) > 1:
        dec = np.diff(block) < 0
        if dec.any():
            k = int(np.argmax(dec))
            raise _Unsorted(lo + k, int(block[k]), lo + k + 1, int(block[k + 1]))
    if len(block):
        probes += [(lo, int(block[0])), (hi - 1, int(block[-1]))]
    probes.sort()
    for (i, ti), (j, tj) in zip(probes, probes[1:]):
        if ti > tj:
            raise _Unsorted(i, ti, j, tj)
    return lo + int(np.searchsorted(block, np.int64(value), side="left"))


# ---------------------------------------------------------- random access
class _RandomAccess:
    """Sorted event columns that can be sliced without reading them whole."""

    path: str
    cols: dict
    n: int
    t_label: str = "events/t"
    t_offset: int = 0
    ms_to_idx = None
    file_height: Optional[int] = None
    file_width: Optional[int] = None

    def _guard(self, fn, what):
        return fn()

    def size(self, height, width):
        return _resolve_size(self.path, self.file_height, self.file_width, height, width)

    def t_abs(self, i: int) -> int:
        return self._guard(lambda: int(self.cols["t"][i]), f"events/t[{i}]") + self.t_offset

    def index(self, t_abs_us: int, hint: int = 0) -> int:
        """First event index with absolute time >= t_abs_us (n if none)."""
        rel = int(t_abs_us) - self.t_offset
        lo, hi = 0, self.n
        if self.ms_to_idx is not None and self.n:
            lo, hi = self._ms_bounds(rel)
        lo = max(lo, min(int(hint), hi))
        try:
            return self._guard(lambda: _bisect(self.cols["t"], rel, lo, hi), "events/t")
        except _Unsorted as e:
            raise ValueError(
                f"{self.path}: {self.t_label} is not sorted by time ({self.t_label}[{e.i}]={e.ti} > "
                f"{self.t_label}[{e.j}]={e.tj}): a time window cannot be located; sort the events by t and "
                "save the file again"
            ) from None

    def _ms(self, k: int) -> int:
        v = self._guard(lambda: int(self.ms_to_idx[k]), f"ms_to_idx[{k}]")
        if not 0 <= v <= self.n:
            raise ValueError(f"{self.path}: ms_to_idx[{k}]={v} is outside [0, {self.n}] (the event count)")
        bound = 1000 * k
        t = self.cols["t"]
        after = v < self.n and self._guard(lambda: int(t[v]), f"events/t[{v}]") < bound
        before = v > 0 and self._guard(lambda: int(t[v - 1]), f"events/t[{v - 1}]") >= bound
        if after or before:
            raise ValueError(
                f"{self.path}: ms_to_idx[{k}]={v} does not match events/t "
                f"(expected the index of the first event with t >= {bound} µs)"
            )
        return v

    def _ms_bounds(self, rel: int) -> tuple[int, int]:
        m = self.ms_len
        if rel < 0:
            return 0, self._ms(0)
        k = rel // 1000
        if k >= m - 1:
            return self._ms(m - 1), self.n
        lo, hi = self._ms(k), self._ms(k + 1)
        if lo > hi:
            raise ValueError(f"{self.path}: ms_to_idx decreases at {k + 1} ({lo} > {hi})")
        return lo, hi

    def read(self, lo: int, hi: int) -> dict:
        def get():
            out = {k: np.asarray(self.cols[k][lo:hi]) for k in ("x", "y", "p")}
            out["t"] = np.asarray(self.cols["t"][lo:hi]).astype(np.int64) + self.t_offset
            return out

        return self._guard(get, f"events {lo}..{hi}")

    def close(self):
        pass


class _NpzSource(_RandomAccess):
    t_label = "array 't'"

    def __init__(self, path: str):
        self.path = path
        _require_file(path)
        try:
            zf = zipfile.ZipFile(path)
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
            raise ValueError(f"{path}: not a readable .npz file (corrupted or truncated?): {e}") from e
        with zf:
            members = {}
            for info in zf.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                members[name] = info
            missing = [k for k in _COLS if k not in members]
            if missing:
                raise ValueError(
                    f"{path}: missing array {missing[0]!r} (expected x, y, t, p; found {sorted(members)})"
                )
            self.cols = {k: self._member(zf, members[k], k) for k in _COLS}
            size = {}
            for k in ("height", "width"):
                if k in members:
                    size[k] = _scalar_int(path, f"array {k!r}", self._member(zf, members[k], k))
        self.file_height, self.file_width = size.get("height"), size.get("width")
        self.n = _check_columns(path, self.cols, lambda k: f"array {k!r}")

    def _member(self, zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str):
        path = self.path
        try:
            if info.compress_type == zipfile.ZIP_STORED and not info.flag_bits & 1:
                mapped = self._map(info, name)
                if mapped is not None:
                    return mapped
            with zf.open(info) as member:
                arr = np.lib.format.read_array(member, allow_pickle=False)
        except ValueError as e:
            if str(e).startswith(path):
                raise
            raise ValueError(f"{path}: array {name!r} is unreadable (corrupted, truncated or pickled?): {e}") from e
        except (zipfile.BadZipFile, OSError, EOFError, struct.error) as e:
            raise ValueError(f"{path}: array {name!r} is unreadable (corrupted or truncated?): {e}") from e
        except Exception as e:  # zlib.error and friends from a damaged compressed member
            raise ValueError(f"{path}: array {name!r} is unreadable (corrupted or truncated?): {e}") from e
        return arr

    def _map(self, info: zipfile.ZipInfo, name: str):
        """Memory-map an uncompressed 1-D member; None to fall back to a full read."""
        path = self.path
        with open(path, "rb") as fh:
            fh.seek(info.header_offset)
            local = fh.read(30)
            if len(local) < 30 or local[:4] != b"PK\x03\x04":
                raise ValueError(f"{path}: array {name!r}: bad zip local header (corrupted file?)")
            fn_len, extra_len = struct.unpack("<HH", local[26:30])
            start = info.header_offset + 30 + fn_len + extra_len
            fh.seek(start)
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                return None
            offset = fh.tell()
        if dtype.hasobject:
            raise ValueError(f"{path}: array {name!r} has dtype {dtype}, expected integers")
        count = int(np.prod(shape, dtype=np.int64))
        nbytes = count * dtype.itemsize
        if offset - start + nbytes != info.file_size or offset + nbytes > os.path.getsize(path):
            raise ValueError(f"{path}: array {name!r} is truncated or corrupted (size does not match its header)")
        if len(shape) != 1 or count == 0:
            return None
        return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape)


def _check_filters(h5py, path: str, name: str, ds) -> None:
    """Refuse a dataset whose HDF5 compression filter is not installed (reads would fail later)."""
    plist = ds.id.get_create_plist()
    for i in range(plist.get_nfilters()):
        code, _flags, _values, label = plist.get_filter(i)
        if not h5py.h5z.filter_avail(code):
            label = label.decode("latin-1", "replace") if isinstance(label, bytes) else str(label)
            raise ValueError(
                f"{path}: dataset {name!r} is compressed with HDF5 filter {code} ({label or 'unnamed'}), which "
                f"is not installed: {_native.INSTALL_HINT} (brings hdf5plugin, which DSEC's Blosc / Zstd "
                "files need)"
            )


class _H5Source(_RandomAccess):
    def __init__(self, path: str):
        h5py = _import_h5py()
        self.path = path
        _require_file(path)
        try:
            self.f = h5py.File(path, "r")
        except OSError as e:
            raise ValueError(f"{path}: not a readable HDF5 file (corrupted or truncated?): {e}") from e
        try:
            self._open(h5py)
        except BaseException:
            self.f.close()
            raise

    def _dataset(self, h5py, name):
        try:
            obj = self.f[name]
        except (KeyError, OSError, RuntimeError) as e:
            raise ValueError(f"{self.path}: cannot read {name!r}: {e}") from e
        if not isinstance(obj, h5py.Dataset):
            raise ValueError(f"{self.path}: {name!r} is a {type(obj).__name__}, expected a dataset")
        return obj

    def _open(self, h5py):
        path, f = self.path, self.f
        cols = {}
        for k in _COLS:
            name = f"events/{k}"
            if name not in f:
                raise ValueError(f"{path}: missing dataset {name!r}")
            cols[k] = self._dataset(h5py, name)
        self.cols = cols
        self.n = _check_columns(path, cols, lambda k: f"dataset 'events/{k}'")
        for k, ds in cols.items():
            _check_filters(h5py, path, f"events/{k}", ds)
        if "t_offset" in f:
            ds = self._dataset(h5py, "t_offset")
            self.t_offset = _scalar_int(path, "dataset 't_offset'", self._guard(lambda: ds[()], "t_offset"))
        self.ms_to_idx = None
        if "ms_to_idx" in f:
            ds = self._dataset(h5py, "ms_to_idx")
            if len(ds.shape) != 1 or ds.dtype.kind not in "iu":
                raise ValueError(
                    f"{path}: dataset 'ms_to_idx' has dtype {ds.dtype} shape {ds.shape}, expected 1-D integers"
                )
            if ds.shape[0] > 0:
                self.ms_to_idx, self.ms_len = ds, int(ds.shape[0])
        size = {}
        for k in ("height", "width"):
            if k in f.attrs:
                size[k] = _scalar_int(path, f"attribute {k!r}", f.attrs[k])
            elif k in f:
                ds = self._dataset(h5py, k)
                size[k] = _scalar_int(path, f"dataset {k!r}", self._guard(lambda: ds[()], k))
        self.file_height, self.file_width = size.get("height"), size.get("width")

    def _guard(self, fn, what):
        try:
            return fn()
        except OSError as e:
            raise ValueError(
                f"{self.path}: cannot read {what} ({e}); the file may be truncated, or use a compression "
                f"filter that is not installed (DSEC files need hdf5plugin: {_native.INSTALL_HINT})"
            ) from e

    def close(self):
        self.f.close()


def _load_random(src: _RandomAccess, height, width, capacity, t_start_us, t_end_us) -> EventStream:
    try:
        t_start = _int_arg("t_start_us", t_start_us)
        t_end = _int_arg("t_end_us", t_end_us)
        if t_start is not None and t_end is not None and t_end <= t_start:
            raise ValueError(f"t_end_us={t_end} must be > t_start_us={t_start}")
        h, w = src.size(height, width)
        lo = 0 if t_start is None else src.index(t_start)
        hi = src.n if t_end is None else max(src.index(t_end, hint=lo), lo)
        ev = src.read(lo, hi)
    finally:
        src.close()
    context = f" (events {lo}..{hi})" if lo or hi != src.n else ""
    return _to_stream(src.path, ev, h, w, capacity, t_start, context)


# -------------------------------------------------------------------- .npz
def save_npz(path, events, height: Optional[int] = None, width: Optional[int] = None, compress: bool = False) -> None:
    """Write events to ``path`` (.npz; the name is used as given).

    Args:
      events: an unbatched :class:`EventStream`, or a dict with (n,) arrays
        ``x, y``, ``t`` (absolute integer µs, sorted), ``p`` (and optionally
        ``height``, ``width``).
      height, width: sensor size; required for a dict without them.
      compress: ``np.savez_compressed`` (smaller, but read whole on loading)
        instead of uncompressed members (memory-mapped on loading).
    """
    path = os.fspath(path)
    ev, h, w = _host_events(path, events, height, width)
    coord = np.uint16 if max(h, w) <= 65536 else np.int32
    arrays = dict(
        x=ev["x"].astype(coord),
        y=ev["y"].astype(coord),
        t=ev["t"].astype(np.int64),
        p=ev["p"].astype(np.int8),
        height=np.int64(h),
        width=np.int64(w),
    )
    with open(path, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)


def load_npz(
    path,
    height: Optional[int] = None,
    width: Optional[int] = None,
    capacity: Optional[int] = None,
    t_start_us: Optional[int] = None,
    t_end_us: Optional[int] = None,
) -> EventStream:
    """Load a .npz recording (or its events in ``[t_start_us, t_end_us)``, absolute µs).

    height/width default to the stored ``height``/``width`` arrays (a passed
    value that differs raises).  The origin is ``t_start_us`` if given, else
    the first timestamp.
    """
    return _load_random(_NpzSource(os.fspath(path)), height, width, capacity, t_start_us, t_end_us)


# -------------------------------------------------------------------- HDF5
def save_h5(
    path,
    events,
    height: Optional[int] = None,
    width: Optional[int] = None,
    with_ms_to_idx: bool = True,
    compression: Optional[str] = None,
) -> None:
    """Write events in the DSEC layout (see the module docstring).

    Args:
      events: an unbatched :class:`EventStream` or a dict with absolute
        integer µs ``t`` (see :func:`save_npz`).
      height, width: sensor size (stored as root attributes); required for a
        dict.
      with_ms_to_idx: also write the ``ms_to_idx`` index (8 bytes per ms of
        recording: 29 MB for an hour).
      compression: h5py filter for every dataset, e.g. ``"gzip"``; None
        writes contiguous datasets.
    """
    h5py = _import_h5py()
    path = os.fspath(path)
    ev, h, w = _host_events(path, events, height, width)
    t = ev["t"]
    n = len(t)
    t_offset = int(t[0]) if n else 0
    rel = t - t_offset
    kw = {"compression": compression} if compression and n else {}
    coord = np.uint16 if max(h, w) <= 65536 else np.int32
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.create_dataset("x", data=ev["x"].astype(coord), **kw)
        g.create_dataset("y", data=ev["y"].astype(coord), **kw)
        g.create_dataset("t", data=rel.astype(np.int64), **kw)
        g.create_dataset("p", data=(ev["p"] > 0).astype(np.uint8), **kw)
        f.create_dataset("t_offset", data=np.int64(t_offset))
        if with_ms_to_idx:
            m = int(rel[-1]) // 1000 + 2 if n else 1
            ms_kw = {"compression": compression, "chunks": (min(m, 1 << 16),)} if compression else {}
            ds = f.create_dataset("ms_to_idx", shape=(m,), dtype=np.uint64, **ms_kw)
            for a in range(0, m, _MS_BLOCK):
                bounds = np.arange(a, min(a + _MS_BLOCK, m), dtype=np.int64) * 1000
                ds[a : a + len(bounds)] = np.searchsorted(rel, bounds, side="left").astype(np.uint64)
        f.attrs["height"] = np.int64(h)
        f.attrs["width"] = np.int64(w)


def load_h5(
    path,
    height: Optional[int] = None,
    width: Optional[int] = None,
    t_start_us: Optional[int] = None,
    t_end_us: Optional[int] = None,
    capacity: Optional[int] = None,
) -> EventStream:
    """Load the events of a DSEC-style HDF5 file in ``[t_start_us, t_end_us)``.

    Times are absolute µs (``t_offset + events/t``); only the slice between
    the two bounds is read (via ``ms_to_idx`` when present, else a binary
    search on ``events/t``).  height/width are required unless the file
    stores them.  The origin is ``t_start_us`` if given, else the first
    event in the slice.
    """
    return _load_random(_H5Source(os.fspath(path)), height, width, capacity, t_start_us, t_end_us)


# -------------------------------------------------------------------- text
def _bad_line(path, lines, first_line, time_unit):
    """Raise for the first line of a block that is not 4 numeric columns."""
    conv = int if time_unit == "us" else float
    hint = " (time_unit='us' expects integer microseconds)" if time_unit == "us" else ""
    for i, line in enumerate(lines):
        body = line.split("#", 1)[0].split()
        if not body:
            continue
        ok = len(body) == 4
        if ok:
            try:
                [conv(b) for b in body]
            except ValueError:
                ok = False
        if not ok:
            raise ValueError(
                f"{path}: line {first_line + i}: expected 4 numeric columns 't x y p'{hint}, "
                f"got {line.strip()[:80]!r}"
            )
    raise ValueError(
        f"{path}: lines {first_line}..{first_line + len(lines) - 1}: cannot parse as 't x y p'{hint}"
    )


_UNIT_LINES = 1000  # data lines of the first block whose time tokens decide whether seconds are plausible


def _check_seconds(path, lines, first_line: int, t_s: np.ndarray) -> None:
    """Refuse (ValueError naming ``time_unit``) a file read as seconds whose first timestamps are all
    written as whole numbers, not all 0: most likely integer microseconds.  Seconds of a recording
    have a fractional part (``save_txt`` writes ``s.uuuuuu``)."""
    nums, toks = [], []
    for i, line in enumerate(lines):
        body = line.split("#", 1)[0].split()
        if body:
            nums.append(first_line + i)
            toks.append(body[0])
            if len(toks) == _UNIT_LINES:
                break
    whole = all(tok.lstrip("+-").isdigit() for tok in toks)
    head = t_s[: len(toks)]
    if not whole or not np.any(head != 0):
        return
    span = float(head.max() - head.min())
    raise ValueError(
        f"{path}: lines {nums[0]}..{nums[-1]}: the timestamps are all whole numbers ({toks[0]} .. {toks[-1]}): "
        f"read as seconds (time_unit='s', the default) they span {span:g} s, as microseconds {span / 1e6:g} s. "
        f"Pass time_unit='us' for integer microseconds; seconds need a decimal point (e.g. {toks[0]}.0) to be "
        "read with time_unit='s'"
    )


def _parse_block(path, block: bytes, first_line: int, time_unit: str, height: int, width: int, state: dict):
    """Parse complete lines into validated event arrays (None when no data line)."""
    try:
        text = block.decode("utf-8")
    except UnicodeDecodeError as e:
        line = first_line + block.count(b"\n", 0, e.start)
        raise ValueError(f"{path}: line {line}: not UTF-8 text; expected 't x y p' per line") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    dtype = np.int64 if time_unit == "us" else np.float64
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arr = np.loadtxt(lines, dtype=dtype, comments="#", ndmin=2)
    except ValueError:
        _bad_line(path, lines, first_line, time_unit)
    if arr.shape[0] == 0:
        return None
    if arr.shape[1] != 4:
        _bad_line(path, lines, first_line, time_unit)

    def fail(rows_bad, msg):
        r = int(np.argmax(rows_bad))
        data_lines = [first_line + i for i, s in enumerate(lines) if s.split("#", 1)[0].strip()]
        raise ValueError(f"{path}: line {data_lines[r]}: {msg(r)}")

    if time_unit == "s":
        finite = np.isfinite(arr).all(axis=1)
        if not finite.all():
            fail(~finite, lambda r: f"value is not finite: {arr[r].tolist()}")
        if not state["unit_checked"]:
            state["unit_checked"] = True
            _check_seconds(path, lines, first_line, arr[:, 0])
        t_us = arr[:, 0] * 1e6
        bad = ~(np.abs(t_us) < 2.0**62)
        if bad.any():
            fail(bad, lambda r: f"timestamp {arr[r, 0]} s is out of range")
        t = np.rint(t_us).astype(np.int64)
        rest = arr[:, 1:]
        integral = (rest == np.round(rest)).all(axis=1)
        if not integral.all():
            fail(~integral, lambda r: f"x, y, p must be integers, got {rest[r].tolist()}")
        rest = rest.astype(np.int64)
    else:
        t, rest = arr[:, 0], arr[:, 1:]
    x, y, p = rest[:, 0], rest[:, 1], rest[:, 2]
    if (t < 0).any():
        fail(t < 0, lambda r: f"timestamp {t[r]} µs is negative")
    prev = state["last_t"]
    dec = np.diff(t, prepend=t[0] if prev is None else prev) < 0
    if dec.any():
        def msg(r):
            before = prev if r == 0 else int(t[r - 1])
            return f"timestamp {int(t[r])} µs is earlier than the previous event's {before} µs: events must be sorted by time"
        fail(dec, msg)
    for name, v, size in (("x", x, width), ("y", y, height)):
        bad = (v < 0) | (v >= size)
        if bad.any():
            fail(bad, lambda r: f"{name}={int(v[r])} is outside the sensor (0 <= {name} < {size})")
    bad = ~((p == -1) | (p == 0) | (p == 1))
    if bad.any():
        fail(bad, lambda r: f"polarity {int(p[r])} is not in {{-1, +1}} or {{0, 1}}")
    neg, zero = p == -1, p == 0
    conflict = None
    if state["zero"] and neg.any():
        conflict = neg
    elif state["neg"] and zero.any():
        conflict = zero
    elif neg.any() and zero.any():
        conflict = neg if np.argmax(neg) > np.argmax(zero) else zero
    if conflict is not None:
        fail(conflict, lambda r: f"polarity {int(p[r])} mixes conventions: the file must use {{-1, +1}} or {{0, 1}}")
    state["neg"] |= bool(neg.any())
    state["zero"] |= bool(zero.any())
    state["last_t"] = int(t[-1])
    return {"x": x, "y": y, "t": t, "p": np.where(p == 1, 1, -1).astype(np.int8)}


def _txt_chunks(path: str, time_unit: str, height: int, width: int, chunk_bytes: int) -> Iterator[dict]:
    """Stream a text file as validated event blocks (absolute int64 µs)."""
    _require_file(path)
    state = {"last_t": None, "neg": False, "zero": False, "unit_checked": False}
    line = 1  # number of the first line of the next block
    carry = b""
    with open(path, "rb") as f:
        while True:
            data = f.read(chunk_bytes)
            if data:
                data = carry + data
                cut = data.rfind(b"\n")
                if cut < 0:
                    carry = data
                    if len(carry) > _MAX_LINE_BYTES:
                        raise ValueError(
                            f"{path}: line {line} is longer than {_MAX_LINE_BYTES} bytes: not a 't x y p' text file"
                        )
                    continue
                block, carry = data[: cut + 1], data[cut + 1 :]
            else:
                block, carry = carry, b""
            if block:
                ev = _parse_block(path, block, line, time_unit, height, width, state)
                line += block.count(b"\n")
                if ev is not None:
                    yield ev
            if not data:
                return


def _check_time_unit(time_unit):
    if time_unit not in ("s", "us"):
        raise ValueError(f"time_unit must be 's' or 'us', got {time_unit!r}")


def _txt_size(path, height, width):
    if height is None or width is None:
        raise ValueError(f"{path}: text files do not store the sensor size: pass height= and width=")
    return _int_arg("height", height, minimum=1), _int_arg("width", width, minimum=1)


def _concat(parts: list) -> dict:
    if not parts:
        return {"x": np.zeros(0, np.int64), "y": np.zeros(0, np.int64), "t": np.zeros(0, np.int64), "p": np.zeros(0, np.int8)}
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([q[k] for q in parts]) for k in _COLS}


def _slice(ev: dict, lo: int, hi: Optional[int] = None) -> dict:
    return {k: v[lo:hi] for k, v in ev.items()}


def load_txt(
    path,
    height: Optional[int] = None,
    width: Optional[int] = None,
    time_unit: str = "s",
    capacity: Optional[int] = None,
    t_start_us: Optional[int] = None,
    t_end_us: Optional[int] = None,
    chunk_bytes: int = _CHUNK_BYTES,
) -> EventStream:
    """Load a ``t x y p`` text file (events in ``[t_start_us, t_end_us)``, absolute µs).

    height, width: sensor size, required (text does not store it).

    The file is streamed in blocks of ``chunk_bytes``; only the selected
    events are kept, and reading stops at the first block past ``t_end_us``
    (lines after it are not checked).  time_unit: ``"s"`` (float seconds,
    rounded half to even to µs) or ``"us"`` (integer µs).
    """
    path = os.fspath(path)
    _check_time_unit(time_unit)
    h, w = _txt_size(path, height, width)
    t_start, t_end = _int_arg("t_start_us", t_start_us), _int_arg("t_end_us", t_end_us)
    if t_start is not None and t_end is not None and t_end <= t_start:
        raise ValueError(f"t_end_us={t_end} must be > t_start_us={t_start}")
    chunk_bytes = _int_arg("chunk_bytes", chunk_bytes, minimum=1)
    return _load_blocks(path, _txt_chunks(path, time_unit, h, w, chunk_bytes), h, w, capacity, t_start, t_end)


def _time_range(t_start_us, t_end_us):
    t_start, t_end = _int_arg("t_start_us", t_start_us), _int_arg("t_end_us", t_end_us)
    if t_start is not None and t_end is not None and t_end <= t_start:
        raise ValueError(f"t_end_us={t_end} must be > t_start_us={t_start}")
    return t_start, t_end


def _load_blocks(path, blocks, h, w, capacity, t_start, t_end) -> EventStream:
    """Keep the events of sorted, validated blocks that lie in [t_start, t_end); stop decoding at the
    first block past t_end."""
    parts = []
    for ev in blocks:
        t = ev["t"]
        if t_end is not None and t[0] >= t_end:
            break
        lo = 0 if t_start is None else int(np.searchsorted(t, t_start, side="left"))
        hi = len(t) if t_end is None else int(np.searchsorted(t, t_end, side="left"))
        if hi > lo:
            parts.append(_slice(ev, lo, hi))
    return _to_stream(path, _concat(parts), h, w, capacity, t_start)


def save_txt(path, events, height: Optional[int] = None, width: Optional[int] = None, time_unit: str = "s") -> None:
    """Write ``t x y p`` lines (polarity 0/1).

    time_unit ``"s"`` writes ``seconds.micro`` with six decimals computed in
    integers (exact), ``"us"`` integer µs.  height/width are only used to
    check the coordinates (text does not store them).
    """
    path = os.fspath(path)
    _check_time_unit(time_unit)
    ev, _, _ = _host_events(path, events, height, width, need_size=False)
    fmt = "%d.%06d %d %d %d" if time_unit == "s" else "%d %d %d %d"
    step = 1 << 16
    with open(path, "w") as f:
        for a in range(0, len(ev["t"]), step):
            t = ev["t"][a : a + step]
            cols = [t // 1_000_000, t % 1_000_000] if time_unit == "s" else [t]
            cols += [ev["x"][a : a + step], ev["y"][a : a + step], (ev["p"][a : a + step] > 0).astype(np.int64)]
            np.savetxt(f, np.stack(cols, axis=1), fmt=fmt)


# ------------------------------------------------------- native camera files
def _native_source(path: str, kind: str, height, width, chunk_events):
    """(validated block factory, height, width) of a native recording; checks header and decoder."""
    chunk_events = _int_arg("chunk_events", chunk_events, minimum=1)
    src = _native.open_native(path, kind)
    h, w = _resolve_size(path, src.info.height, src.info.width, height, width, src.info.size_hint)
    return (lambda: _native.validated_blocks(path, src.blocks(chunk_events), h, w)), h, w


def _load_native(path, kind, height, width, capacity, t_start_us, t_end_us, chunk_events) -> EventStream:
    path = os.fspath(path)
    t_start, t_end = _time_range(t_start_us, t_end_us)
    blocks, h, w = _native_source(path, kind, height, width, chunk_events)
    return _load_blocks(path, blocks(), h, w, capacity, t_start, t_end)


def load_prophesee(
    path,
    height: Optional[int] = None,
    width: Optional[int] = None,
    capacity: Optional[int] = None,
    t_start_us: Optional[int] = None,
    t_end_us: Optional[int] = None,
    chunk_events: int = _CHUNK_EVENTS,
) -> EventStream:
    """Load a Prophesee recording (events in ``[t_start_us, t_end_us)``, absolute µs).

    ``.raw``: EVT 2.0 or EVT 3.0, whichever the header names; ``.dat``: CD
    events.  Decoded by expelliarmus (``pip install 'eventvla-jax[io]'``)
    in blocks of ``chunk_events`` events; decoding stops at the first block
    past ``t_end_us``.  height/width default to the header's geometry
    (``% geometry``, ``% format ...;height=;width=``, ``% Height`` /
    ``% Width``); headers without one need them passed (a passed value that
    differs from a stored one raises).  Times are the camera's µs.
    """
    path = os.fspath(path)
    kind = "dat" if os.path.splitext(path)[1].lower() == ".dat" else "raw"
    return _load_native(path, kind, height, width, capacity, t_start_us, t_end_us, chunk_events)


def load_aedat4(
    path,
    height: Optional[int] = None,
    width: Optional[int] = None,
    capacity: Optional[int] = None,
    t_start_us: Optional[int] = None,
    t_end_us: Optional[int] = None,
) -> EventStream:
    """Load the polarity events of an iniVation AEDAT 4 file (``[t_start_us, t_end_us)``, absolute µs).

    Decoded packet by packet by aedat (``pip install 'eventvla-jax[io]'``);
    the event stream with the lowest id is read (frames, IMU samples and
    triggers are skipped).  The sensor size is the stream's (``sizeX`` /
    ``sizeY``); times are the file's, µs since the Unix epoch for DV
    recordings.
    """
    return _load_native(path, "aedat4", height, width, capacity, t_start_us, t_end_us, _CHUNK_EVENTS)


def load_nmnist(
    path,
    height: Optional[int] = None,
    width: Optional[int] = None,
    capacity: Optional[int] = None,
    t_start_us: Optional[int] = None,
    t_end_us: Optional[int] = None,
    chunk_events: int = _CHUNK_EVENTS,
) -> EventStream:
    """Load an N-MNIST / N-Caltech101 ``.bin`` sample (5-byte ATIS events; see
    :mod:`eventvla_jax.events.formats`).  height, width: required (the file
    does not store them; N-MNIST is 34 x 34).  Needs only numpy."""
    return _load_native(path, "nmnist", height, width, capacity, t_start_us, t_end_us, chunk_events)


# ------------------------------------------------------------------ windows
def _next_window(k: int, t_next: int, start: int, window: int, stride: int) -> int:
    """The first window index after ``k`` whose window can hold an event at ``t_next``."""
    return max(k + 1, (t_next - window - start) // stride + 1)


def _random_windows(src: _RandomAccess, start, end, window, stride, skip_empty: bool = False):
    """(k, a, b, lo, hi): window k = [a, b) absolute µs holds events lo..hi.

    skip_empty: leave out empty windows, jumping straight to the next one with an event (sizing the
    capacity of a sparse recording costs one step per event, not one per window)."""
    if start is None or end is None:
        if src.n == 0:
            return
        first, last = src.t_abs(0), src.t_abs(src.n - 1)
        if last < first:
            raise ValueError(
                f"{src.path}: {src.t_label} is not sorted by time (the first event is at {first} µs, the last at "
                f"{last} µs): sort the events by t and save the file again"
            )
        start = first if start is None else start
        end = last + 1 if end is None else end
    memo: dict = {}
    hint = 0
    k = 0
    while True:
        a = start + k * stride
        if a >= end:
            return
        b = min(a + window, end)
        lo = memo[a] if a in memo else src.index(a, hint)
        hi = memo[b] if b in memo else src.index(b, lo)
        memo = {a: lo, b: hi}
        hint = lo
        if skip_empty and hi == lo:
            if lo >= src.n:
                return
            k = _next_window(k, src.t_abs(lo), start, window, stride)
            continue
        yield k, a, b, lo, hi
        k += 1


def _sequential_windows(chunks: Iterator[dict], start, end, window, stride, skip_empty: bool = False):
    """(k, a, b, events) over a sorted stream of event blocks, one window in memory (``skip_empty``:
    as :func:`_random_windows`)."""
    it = iter(chunks)
    eof = False
    buf = _concat([])

    def pull():
        nonlocal eof
        try:
            return next(it)
        except StopIteration:
            eof = True
            return None

    if start is None:
        while not eof and len(buf["t"]) == 0:
            c = pull()
            if c is not None:
                buf = c
        if len(buf["t"]) == 0:
            return
        start = int(buf["t"][0])
    k = 0
    while True:
        a = start + k * stride
        if end is not None and a >= end:
            return
        b = a + window if end is None else min(a + window, end)
        buf = _slice(buf, int(np.searchsorted(buf["t"], a, side="left")))
        parts = [buf]
        last = int(buf["t"][-1]) if len(buf["t"]) else None
        while not eof and (last is None or last < b):
            c = pull()
            if c is not None:
                c = _slice(c, int(np.searchsorted(c["t"], a, side="left")))
                if len(c["t"]):
                    parts.append(c)
                    last = int(c["t"][-1])
        buf = _concat(parts)
        if end is None and eof and len(buf["t"]) == 0:
            return  # past the last event
        hi = int(np.searchsorted(buf["t"], b, side="left"))
        if skip_empty and hi == 0:
            if len(buf["t"]) == 0:
                return  # no event left
            k = _next_window(k, int(buf["t"][0]), start, window, stride)
            continue
        yield k, a, b, _slice(buf, 0, hi)
        k += 1


def _overflow(path, k, a, b, n, capacity, on_overflow):
    if on_overflow == "raise":
        raise ValueError(
            f"{path}: window {k} [{a}, {b}) µs holds {n} events, more than capacity={capacity}; pass a "
            "larger capacity (capacity=None sizes it to the fullest window) or on_overflow='truncate'"
        )
    warnings.warn(
        f"{path}: window {k} [{a}, {b}) µs: dropped the {n - capacity} oldest of {n} events (capacity={capacity})",
        RuntimeWarning,
        stacklevel=3,
    )


def _emit_random(src, windows, h, w, capacity, on_overflow):
    try:
        for k, a, b, lo, hi in windows:
            if hi - lo > capacity:
                _overflow(src.path, k, a, b, hi - lo, capacity, on_overflow)
                lo = hi - capacity
            ev = src.read(lo, hi)
            yield _to_stream(src.path, ev, h, w, capacity, a, f": window {k} [{a}, {b}) µs (events {lo}..{hi})")
    finally:
        src.close()


def _emit_sequential(path, windows, h, w, capacity, on_overflow):
    for k, a, b, ev in windows:
        n = len(ev["t"])
        if n > capacity:
            _overflow(path, k, a, b, n, capacity, on_overflow)
            ev = _slice(ev, n - capacity)
        yield _to_stream(path, ev, h, w, capacity, a, f": window {k} [{a}, {b}) µs")


def iter_windows(
    path,
    window_us: int,
    height: Optional[int] = None,
    width: Optional[int] = None,
    capacity: Optional[int] = None,
    start_us: Optional[int] = None,
    end_us: Optional[int] = None,
    stride_us: Optional[int] = None,
    fmt: Optional[str] = None,
    *,
    time_unit: str = "s",
    on_overflow: str = "raise",
    chunk_bytes: int = _CHUNK_BYTES,
    chunk_events: int = _CHUNK_EVENTS,
) -> Iterator[EventStream]:
    """Read a recording as consecutive fixed-capacity windows.

    Window k covers ``[a_k, min(a_k + window_us, end_us))`` with
    ``a_k = start_us + k * stride_us`` (absolute µs) for every ``a_k <
    end_us``; empty windows are yielded too.  Each stream has origin
    ``t0_us = a_k`` and the same ``capacity``, so one compiled function serves
    every window.

    Args:
      window_us: window length, 1 .. MAX_SPAN_US µs.
      height, width: sensor size; required for text and for files that do
        not store it.
      capacity: events per window; None sizes it to the fullest window with a
        first pass (HDF5 / .npz: boundary searches only; text and native
        camera files: one extra parse / decode of the whole file -- pass it
        for big files) that jumps over empty windows, so a sparse recording
        costs one step per event at most.
      start_us, end_us: absolute µs; default the first timestamp and one past
        the last.
      stride_us: window step (default ``window_us``; smaller overlaps,
        larger skips events).
      fmt: "npz", "h5", "txt", "raw" (Prophesee EVT 2.0 / 3.0 as the
        header says; "evt2" / "evt3" also check it), "dat", "aedat4" or
        "nmnist" (default from the suffix).
      time_unit: text only, "s" or "us".
      on_overflow: "raise" (default: ValueError naming the window and its
        count) or "truncate" (keep the newest ``capacity`` events, warn).
      chunk_bytes: text block size.
      chunk_events: events per decoded block of a Prophesee or N-MNIST file
        (AEDAT 4 is read a packet at a time).
    Yields:
      EventStream per window.  HDF5 / .npz files are opened (and their layout
      checked) by this call, native camera files have their header read;
      text and native files are decoded lazily while iterating.
    """
    path = os.fspath(path)
    kind = _format_of(path, fmt)
    window = _int_arg("window_us", window_us, minimum=1, maximum=MAX_SPAN_US)
    stride = window if stride_us is None else _int_arg("stride_us", stride_us, minimum=1)
    start, end = _int_arg("start_us", start_us), _int_arg("end_us", end_us)
    if start is not None and end is not None and end <= start:
        raise ValueError(f"end_us={end} must be > start_us={start}")
    capacity = _int_arg("capacity", capacity, minimum=1)
    if on_overflow not in ("raise", "truncate"):
        raise ValueError(f"on_overflow must be 'raise' or 'truncate', got {on_overflow!r}")
    if kind == "txt" or kind in _NATIVE_KINDS:
        if kind == "txt":
            _check_time_unit(time_unit)
            chunk_bytes = _int_arg("chunk_bytes", chunk_bytes, minimum=1)
            h, w = _txt_size(path, height, width)
            _require_file(path)

            def blocks():
                return _txt_chunks(path, time_unit, h, w, chunk_bytes)
        else:
            blocks, h, w = _native_source(path, kind, height, width, chunk_events)

        def windows(skip_empty=False):
            return _sequential_windows(blocks(), start, end, window, stride, skip_empty)

        if capacity is None:
            capacity = max([len(ev["t"]) for *_, ev in windows(skip_empty=True)] + [1])
        return _emit_sequential(path, windows(), h, w, capacity, on_overflow)
    src = _NpzSource(path) if kind == "npz" else _H5Source(path)
    try:
        h, w = src.size(height, width)
        if capacity is None:
            capacity = max([hi - lo for *_, lo, hi in _random_windows(src, start, end, window, stride, True)] + [1])
    except BaseException:
        src.close()
        raise
    return _emit_random(src, _random_windows(src, start, end, window, stride), h, w, capacity, on_overflow)


# ----------------------------------------------------------------- dispatch
def load_events(path, **kw) -> EventStream:
    """Load a recording, dispatching on the suffix (see ``SUPPORTED_SUFFIXES``).

    Keyword arguments go to :func:`load_npz`, :func:`load_h5`,
    :func:`load_txt`, :func:`load_prophesee` (``.raw``: EVT 2.0 / 3.0 from
    the header; ``.dat``), :func:`load_aedat4` (``.aedat4`` / ``.aedat``)
    or :func:`load_nmnist` (``.bin``).
    """
    path = os.fspath(path)
    kind = _format_of(path, None)
    loader = {"npz": load_npz, "h5": load_h5, "txt": load_txt, "raw": load_prophesee, "dat": load_prophesee,
              "aedat4": load_aedat4, "nmnist": load_nmnist}[kind]
    return loader(path, **kw)
