"""Event-camera recordings in their native formats, decoded by maintained libraries.

* ``.raw``: Prophesee EVT 2.0 / EVT 3.0, decoded by ``expelliarmus``; the
  sensor size comes from the header's ``% geometry WxH`` or ``% format
  EVT3;height=H;width=W`` line when there is one.
* ``.dat``: Prophesee DAT (CD events), ``expelliarmus``; size from
  ``% Height H`` / ``% Width W`` when present.
* ``.aedat4`` (or ``.aedat``): iniVation AEDAT 4.0, ``aedat``; size always
  stored (the event stream's sizeX / sizeY).
* ``.bin``: N-MNIST / N-Caltech101, decoded here with numpy; size never
  stored (N-MNIST: height=34, width=34).

``expelliarmus`` and ``aedat`` come with ``pip install 'eventvla-jax[io]'``;
a missing one is named in the ImportError.  A ``.raw`` file's encoding is
read from its header (``% evt 2.0`` / ``% evt 3.0`` / ``% format EVT2|EVT3``),
not from the suffix alone; ``.aedat`` files are checked for the AEDAT 4 magic
line.  Older Prophesee headers (e.g. Gen3 / Gen4.1 evaluation kits) name the
camera plugin but not the geometry: pass ``height=`` and ``width=`` then
(Gen3 VGA: 480 x 640, Gen4.1 / IMX636: 720 x 1280).

Every format is read as a stream of decoded blocks (``chunk_events`` events
for Prophesee and N-MNIST files, one packet for AEDAT 4), so a window reader
holds one window plus one block, never the whole file.

N-MNIST / N-Caltech101 ``.bin`` (Orchard et al. 2015): 5 bytes per event,
``x`` (8 bits), ``y`` (8 bits), polarity (1 bit, 1 = ON), timestamp (23 bits,
µs), big-endian.  An event with ``y == 240`` is a timestamp-overflow marker,
not an event: it is dropped and every later timestamp is advanced by
2**13 µs, as in the dataset authors' reader (which Tonic's ``read_mnist_file``
follows).  The N-MNIST sample in the tests (311 ms) holds none.

Events are returned with absolute int64 µs timestamps as the file gives them
(Prophesee: since the camera started; AEDAT 4: µs since the Unix epoch;
N-MNIST: since the sample started).
"""
from __future__ import annotations

import dataclasses
import os
import re
from typing import Iterator, Optional

import numpy as np

from .stream import MAX_TIME_US

__all__ = ["NATIVE_FORMATS", "FileInfo", "file_info", "open_native", "validated_blocks"]

INSTALL_HINT = "pip install 'eventvla-jax[io]'"
NATIVE_FORMATS = ("evt2", "evt3", "dat", "aedat4", "nmnist")
NATIVE_SUFFIXES = {".raw": "raw", ".dat": "dat", ".aedat4": "aedat4", ".aedat": "aedat4", ".bin": "nmnist"}
_HEADER_BYTES = 1 << 16  # Prophesee headers are a few hundred bytes of '% ' lines
_AEDAT4_MAGIC = b"#!AER-DAT4.0\r\n"
_NMNIST_BYTES = 5
_NMNIST_OVERFLOW_Y = 240
_NMNIST_OVERFLOW_US = 1 << 13
_SIZE_HINTS = {
    "evt2": "pass height= and width= (the header names no geometry; Prophesee Gen3 VGA: height=480, width=640)",
    "evt3": "pass height= and width= (the header names no geometry; Prophesee Gen4.1 / IMX636: height=720, "
            "width=1280)",
    "dat": "pass height= and width= (the header has no % Height / % Width lines)",
    "nmnist": "pass height= and width= (N-MNIST: height=34, width=34)",
}


@dataclasses.dataclass(frozen=True)
class FileInfo:
    """What a native recording says about itself.

    format: one of ``NATIVE_FORMATS``.
    height, width: sensor size stored in the file, or None.
    header: the Prophesee header as ``{key: value}`` (first word of each
      ``% `` line -> the rest), the AEDAT 4 event stream (``stream_id``,
      ``width``, ``height``), or empty.
    size_hint: what to pass when the file stores no size.
    """

    format: str
    height: Optional[int]
    width: Optional[int]
    header: dict
    size_hint: str = ""


def _require_file(path: str) -> None:
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a directory, not an event file")


def _prophesee_header(path: str) -> tuple[dict, list]:
    """The leading ``%`` lines of a Prophesee .raw / .dat file: ({key: value}, raw lines)."""
    with open(path, "rb") as f:
        head = f.read(_HEADER_BYTES)
    header, lines, pos = {}, [], 0
    while pos < len(head) and head[pos : pos + 1] == b"%":
        end = head.find(b"\n", pos)
        if end < 0:
            break
        line = head[pos + 1 : end].decode("latin-1").strip()
        pos = end + 1
        lines.append(line)
        if line == "end":
            break
        key, _, value = line.partition(" ")
        if key:
            header.setdefault(key, value.strip())
    return header, lines


def _raw_encoding(path: str, header: dict, lines: list) -> str:
    evt = header.get("evt")
    fmt = header.get("format", "")
    if evt is not None:
        enc = {"2.0": "evt2", "3.0": "evt3"}.get(evt.strip())
        if enc is None:
            raise ValueError(f"{path}: Prophesee encoding 'evt {evt}' is not supported (EVT 2.0 and 3.0 are)")
        return enc
    if fmt:
        name = fmt.split(";", 1)[0].strip().upper()
        enc = {"EVT2": "evt2", "EVT3": "evt3"}.get(name)
        if enc is None:
            raise ValueError(f"{path}: Prophesee encoding {name!r} is not supported (EVT2 and EVT3 are)")
        return enc
    if not lines:
        raise ValueError(f"{path}: not a Prophesee RAW file (no '% ' header lines); expected '% evt 2.0' or "
                         "'% evt 3.0' in the header")
    raise ValueError(f"{path}: the Prophesee header names no encoding ('% evt ...' or '% format ...'); "
                     f"header keys: {sorted(header)}")


def _positive_int(text) -> Optional[int]:
    try:
        v = int(str(text).strip())
    except ValueError:
        return None
    return v if v > 0 else None


def _prophesee_size(header: dict) -> tuple[Optional[int], Optional[int]]:
    geometry = header.get("geometry")
    if geometry:
        m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", geometry)
        if m:
            return _positive_int(m.group(2)), _positive_int(m.group(1))
    fmt = header.get("format", "")
    params = dict(kv.split("=", 1) for kv in fmt.split(";")[1:] if "=" in kv)
    h, w = _positive_int(params.get("height", "")), _positive_int(params.get("width", ""))
    if h and w:
        return h, w
    h, w = _positive_int(header.get("Height", "")), _positive_int(header.get("Width", ""))
    if h and w:
        return h, w
    return None, None


def _sniff_aedat(path: str) -> None:
    with open(path, "rb") as f:
        magic = f.read(len(_AEDAT4_MAGIC))
    if magic == _AEDAT4_MAGIC:
        return
    if magic.startswith(b"#!AER-DAT"):
        version = magic[len(b"#!AER-DAT") :].split(b"\r", 1)[0].decode("latin-1", "replace")
        raise ValueError(f"{path}: AEDAT {version} is not supported, only AEDAT 4.0 (e.g. convert with DV)")
    raise ValueError(f"{path}: not an AEDAT 4 file (the first line is not '#!AER-DAT4.0')")


def _import_expelliarmus(path: str, fmt: str):
    try:
        from expelliarmus import Wizard
    except ImportError as e:
        raise ImportError(f"{path}: reading Prophesee {fmt.upper()} files needs expelliarmus: {INSTALL_HINT}") from e
    return Wizard


def _import_aedat(path: str):
    try:
        import aedat
    except ImportError as e:
        raise ImportError(f"{path}: reading AEDAT 4 files needs aedat: {INSTALL_HINT}") from e
    return aedat


def _aedat_event_stream(path: str, aedat) -> tuple[int, dict]:
    try:
        streams = aedat.Decoder(path).id_to_stream()
    except Exception as e:  # the Rust decoder raises plain RuntimeErrors / OSErrors
        raise ValueError(f"{path}: the AEDAT 4 header cannot be read ({e})") from e
    ids = sorted(sid for sid, s in streams.items() if s.get("type") == "events")
    if not ids:
        kinds = sorted({s.get("type") for s in streams.values()})
        raise ValueError(f"{path}: the AEDAT 4 file has no event stream (streams: {kinds})")
    return ids[0], streams[ids[0]]


def file_info(path, fmt: Optional[str] = None) -> FileInfo:
    """Format and stored sensor size of a native recording (reads the header only).

    fmt: one of ``NATIVE_FORMATS`` or ``"raw"`` (default: from the suffix;
    a ``.raw`` file's EVT version always comes from its header).
    """
    path = os.fspath(path)
    _require_file(path)
    kind = fmt if fmt is not None else NATIVE_SUFFIXES.get(os.path.splitext(path)[1].lower())
    if kind is None:
        raise ValueError(f"{path}: not a native event-camera file (suffixes: {', '.join(NATIVE_SUFFIXES)})")
    if kind in ("raw", "evt2", "evt3"):
        header, lines = _prophesee_header(path)
        enc = _raw_encoding(path, header, lines)
        if kind != "raw" and kind != enc:
            raise ValueError(f"{path}: fmt={kind!r} was passed but the header says {enc!r}")
        h, w = _prophesee_size(header)
        return FileInfo(enc, h, w, header, _SIZE_HINTS[enc])
    if kind == "dat":
        header, lines = _prophesee_header(path)
        if not lines:
            raise ValueError(f"{path}: not a Prophesee DAT file (no '% ' header lines)")
        h, w = _prophesee_size(header)
        return FileInfo("dat", h, w, header, _SIZE_HINTS["dat"])
    if kind == "aedat4":
        _sniff_aedat(path)
        sid, stream = _aedat_event_stream(path, _import_aedat(path))
        h, w = _positive_int(stream.get("height")), _positive_int(stream.get("width"))
        return FileInfo("aedat4", h, w, {"stream_id": sid, "width": w, "height": h})
    if kind == "nmnist":
        size = os.path.getsize(path)
        if size % _NMNIST_BYTES:
            raise ValueError(f"{path}: {size} bytes is not a whole number of 5-byte N-MNIST events "
                             "(truncated, or not an N-MNIST / N-Caltech101 .bin file)")
        return FileInfo("nmnist", None, None, {}, _SIZE_HINTS["nmnist"])
    raise ValueError(f"unknown native format {kind!r}; supported: {NATIVE_FORMATS}")


# ---------------------------------------------------------------- decoders
def _prophesee_blocks(path: str, fmt: str, chunk_events: int) -> Iterator[dict]:
    Wizard = _import_expelliarmus(path, fmt)
    try:
        wizard = Wizard(encoding=fmt, fpath=path, chunk_size=int(chunk_events))
        blocks = wizard.read_chunk()
        while True:
            try:
                arr = next(blocks)
            except StopIteration:
                return
            yield {"x": arr["x"], "y": arr["y"], "t": arr["t"], "p": arr["p"]}
    except (ValueError, TypeError, OSError, RuntimeError) as e:
        raise ValueError(f"{path}: expelliarmus cannot decode the file as {fmt.upper()} ({e})") from e


def _aedat4_blocks(path: str, stream_id: int) -> Iterator[dict]:
    aedat = _import_aedat(path)
    try:
        decoder = aedat.Decoder(path)
    except Exception as e:
        raise ValueError(f"{path}: the AEDAT 4 header cannot be read ({e})") from e
    k = 0
    while True:
        try:
            packet = next(decoder)
        except StopIteration:
            return
        except Exception as e:  # a truncated or damaged packet
            raise ValueError(f"{path}: AEDAT 4 packet {k} cannot be decoded ({e}); the file may be truncated") from e
        k += 1
        if packet.get("stream_id") == stream_id and "events" in packet:
            ev = packet["events"]
            yield {"x": ev["x"], "y": ev["y"], "t": ev["t"], "p": ev["p"]}


def _nmnist_blocks(path: str, chunk_events: int) -> Iterator[dict]:
    """Decode 5-byte N-MNIST events block by block (see the module docstring)."""
    offset = 0
    with open(path, "rb") as f:
        while True:
            raw = np.fromfile(f, dtype=np.uint8, count=_NMNIST_BYTES * int(chunk_events))
            if raw.size == 0:
                return
            if raw.size % _NMNIST_BYTES:
                raise ValueError(f"{path}: the file ends inside an event (not a whole number of 5-byte events)")
            b = raw.reshape(-1, _NMNIST_BYTES).astype(np.int64)
            overflow = b[:, 1] == _NMNIST_OVERFLOW_Y
            shift = offset + _NMNIST_OVERFLOW_US * np.cumsum(overflow)
            offset = int(shift[-1])
            t = ((b[:, 2] & 0x7F) << 16 | b[:, 3] << 8 | b[:, 4]) + shift
            keep = ~overflow
            yield {"x": b[keep, 0], "y": b[keep, 1], "t": t[keep], "p": b[keep, 2] >> 7}


@dataclasses.dataclass(frozen=True)
class NativeSource:
    """An opened native recording: its :class:`FileInfo` and a block reader."""

    path: str
    info: FileInfo

    def blocks(self, chunk_events: int) -> Iterator[dict]:
        """Decoded blocks ``{x, y, t, p}`` in file order (unchecked; see :func:`validated_blocks`)."""
        fmt = self.info.format
        if fmt in ("evt2", "evt3", "dat"):
            return _prophesee_blocks(self.path, fmt, chunk_events)
        if fmt == "aedat4":
            return _aedat4_blocks(self.path, int(self.info.header["stream_id"]))
        return _nmnist_blocks(self.path, chunk_events)


def open_native(path, fmt: Optional[str] = None) -> NativeSource:
    """Check a native recording's header (and that its decoder is installed)."""
    path = os.fspath(path)
    info = file_info(path, fmt)
    if info.format in ("evt2", "evt3", "dat"):
        _import_expelliarmus(path, info.format)
    return NativeSource(path, info)


def validated_blocks(path: str, blocks, height: int, width: int) -> Iterator[dict]:
    """Check decoded blocks and convert them: x, y, t int64 (absolute µs), p int8 in {-1, +1}.

    Raises ValueError naming the event's index in the file for a coordinate
    outside ``height x width``, a polarity other than {0, 1} / bool, a
    negative or out-of-range timestamp, or a timestamp earlier than the one
    before it.
    """
    seen = 0
    last_t = None
    for blk in blocks:
        t_in = np.asarray(blk["t"])
        n = int(t_in.shape[0])
        if n == 0:
            continue

        def fail(mask, msg):
            i = int(np.argmax(mask))
            raise ValueError(f"{path}: event {seen + i}: {msg(i)}")

        if t_in.dtype.kind == "u":
            big = t_in > np.uint64(MAX_TIME_US)
            if big.any():
                fail(big, lambda i: f"timestamp {int(t_in[i])} µs is beyond 2**62 - 1 µs")
        t = t_in.astype(np.int64)
        if t_in.dtype.kind == "i" and (t < 0).any():
            fail(t < 0, lambda i: f"timestamp {int(t[i])} µs is negative")
        dec = np.diff(t, prepend=t[0] if last_t is None else last_t) < 0
        if dec.any():
            def msg(i):
                before = last_t if i == 0 else int(t[i - 1])
                return (f"timestamp {int(t[i])} µs is earlier than the previous event's {before} µs: "
                        "events must be sorted by time")
            fail(dec, msg)
        out = {"t": t}
        for name, size in (("x", width), ("y", height)):
            v = np.asarray(blk[name]).astype(np.int64)
            bad = (v < 0) | (v >= size)
            if bad.any():
                fail(bad, lambda i: f"{name}={int(v[i])} is outside the sensor (0 <= {name} < {size}); "
                                    "pass the sensor's height= and width=")
            out[name] = v
        p = np.asarray(blk["p"])
        if p.dtype.kind != "b":
            bad = (p != 0) & (p != 1)
            if bad.any():
                fail(bad, lambda i: f"polarity {p[i]} is not 0 or 1")
        out["p"] = np.where(p.astype(bool), 1, -1).astype(np.int8)
        seen += n
        last_t = int(t[-1])
        yield out
