"""OpenIGTLink codec: the 58-byte header (versions 1 and 2), CRC-64, message bodies, a stream reader.

Pure Python, big-endian throughout. Messages are small dataclasses; ``encode``
turns one into bytes and :class:`MessageReader` turns a byte stream back into
messages, enforcing limits on the way in. Every violation is a
:class:`ProtocolError` naming the field. A message with a valid header but a
bad body (CRC, sizes, strings) is consumed whole, so the reader stays in step
with the stream; a header that is itself invalid means the stream cannot be
trusted any more (``recoverable = False``) and the connection should be closed.

Field layout: ``docs/openigtlink-fields.md``.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ..errors import VCPPError

HEADER = struct.Struct(">H12s20sQQQ")
HEADER_SIZE = HEADER.size  # 58
EXT_HEADER = struct.Struct(">HHII")
#: Largest body accepted on receive (bytes); larger ones are skipped without being stored.
MAX_BODY = 16 * 1024 * 1024
MAX_STRING = 65535
MAX_METADATA_ENTRIES = 256
US_ASCII = 3
UTF_8 = 106


class ProtocolError(VCPPError):
    """A message that breaks the OpenIGTLink rules; ``field`` names what was wrong."""

    def __init__(self, field_name: str, message: str, recoverable: bool = True):
        super().__init__(f"OpenIGTLink {field_name}: {message}")
        self.field = field_name
        self.recoverable = recoverable


# ------------------------------------------------------------------ CRC ----
_POLY = 0x42F0E1EBA9EA3693
_MASK = (1 << 64) - 1


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i << 56
        for _ in range(8):
            c = ((c << 1) ^ _POLY) if c & (1 << 63) else (c << 1)
        table.append(c & _MASK)
    return table


_TABLE = _crc_table()


def crc64(data: bytes, crc: int = 0) -> int:
    """CRC-64/ECMA-182 (polynomial 0x42F0E1EBA9EA3693, init 0, not reflected), as OpenIGTLink uses."""
    t = _TABLE
    for b in data:
        crc = t[((crc >> 56) ^ b) & 0xFF] ^ ((crc << 8) & _MASK)
    return crc


# ------------------------------------------------------------ timestamps ---
def timestamp_now() -> float:
    return time.time()


def _pack_time(t: float) -> int:
    sec = int(t)
    frac = int(round((t - sec) * 2**32))
    if frac >= 2**32:
        sec, frac = sec + 1, 0
    return (sec << 32) | frac


def _unpack_time(v: int) -> float:
    return (v >> 32) + (v & 0xFFFFFFFF) / 2**32


# ------------------------------------------------------------- messages ----
@dataclass
class Message:
    """Fields every message has. ``timestamp`` in seconds since 1970; ``None`` = the time of encoding."""

    device_name: str = ""
    timestamp: float | None = None
    header_version: int = 1
    metadata: dict[str, str] = field(default_factory=dict)
    message_id: int = 0
    #: the header's 64-bit timestamp as received (seconds << 32 | fraction), kept for exact re-encoding
    timestamp_raw: int | None = field(default=None, repr=False, compare=False)

    TYPE = ""

    @property
    def type_name(self) -> str:
        return self.TYPE


@dataclass
class StringMessage(Message):
    string: str = ""
    encoding: int = US_ASCII
    TYPE = "STRING"


@dataclass
class StatusMessage(Message):
    """``code``: 1 OK, 0 invalid, 2 unknown error, 3 panic, 4 not found, 5 access denied,
    6 busy, 7 time out, 8 overflow, 9 checksum error, 10 configuration error, ... 19 not ready."""

    code: int = 1
    subcode: int = 0
    error_name: str = ""
    status_string: str = ""
    TYPE = "STATUS"


@dataclass
class TransformMessage(Message):
    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))
    TYPE = "TRANSFORM"


@dataclass
class PositionMessage(Message):
    """Position (mm) and orientation quaternion (x, y, z, w)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    TYPE = "POSITION"


@dataclass
class PointElement:
    name: str = ""
    group: str = ""
    rgba: tuple[int, int, int, int] = (255, 255, 255, 255)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    owner: str = ""


@dataclass
class PointMessage(Message):
    points: list[PointElement] = field(default_factory=list)
    TYPE = "POINT"


@dataclass
class NDArrayMessage(Message):
    array: np.ndarray = field(default_factory=lambda: np.zeros(0))
    TYPE = "NDARRAY"


@dataclass
class SensorMessage(Message):
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status: int = 0
    unit: int = 0
    TYPE = "SENSOR"


@dataclass
class CommandMessage(Message):
    command_id: int = 0
    command_name: str = ""
    command: str = ""
    encoding: int = US_ASCII
    reply: bool = False  # RTS_COMMAND when True

    @property
    def type_name(self) -> str:
        return "RTS_COMMAND" if self.reply else "COMMAND"


@dataclass
class QueryMessage(Message):
    """GET_<T>, STT_<T>, STP_<T>, RTS_<T> (not RTS_COMMAND); ``body`` kept as sent."""

    prefix: str = "GET"
    data_type: str = ""
    body: bytes = b""

    @property
    def type_name(self) -> str:
        return f"{self.prefix}_{self.data_type}"


@dataclass
class RawMessage(Message):
    """A message of a type this codec does not decode (skipped by its body size)."""

    raw_type: str = ""
    body: bytes = b""

    @property
    def type_name(self) -> str:
        return self.raw_type


# --------------------------------------------------------------- helpers ---
def _fixed(text: str, size: int, what: str) -> bytes:
    try:
        b = text.encode("ascii", errors="strict") if text else b""
    except UnicodeEncodeError:
        raise ProtocolError(what, f"'{text}' is not ASCII: OpenIGTLink names are ASCII") from None
    if len(b) > size:
        raise ProtocolError(what, f"'{text}' is longer than {size} bytes")
    return b.ljust(size, b"\0")


def _unfixed(b: bytes, what: str) -> str:
    """A fixed-size name as text. The standard says ASCII; a peer's UTF-8 (or other) bytes are kept
    readable, undecodable bytes and control characters as '?', so the message is still read (and
    matches no name we use) instead of costing the connection."""
    s = b.split(b"\0", 1)[0]
    text = s.decode("utf-8", errors="replace")
    return "".join(c if (c.isprintable() and c != "\ufffd") else "?" for c in text)


def _encode_text(text: str, encoding: int) -> bytes:
    try:
        return text.encode("utf-8" if encoding == UTF_8 else "ascii")
    except UnicodeEncodeError:
        raise ProtocolError("STRING", f"'{text[:40]}' is not ASCII: send it with the UTF-8 encoding (106)") from None


def _decode_text(b: bytes, encoding: int, what: str) -> str:
    try:
        return b.decode("utf-8" if encoding == UTF_8 else "ascii")
    except UnicodeDecodeError:
        raise ProtocolError(what, f"is not valid text in encoding {encoding}") from None


_ND_TYPES = {2: ">i1", 3: ">u1", 4: ">i2", 5: ">u2", 6: ">i4", 7: ">u4", 10: ">f4", 11: ">f8", 13: ">c16"}
_ND_CODES = {np.dtype(v).newbyteorder("="): k for k, v in _ND_TYPES.items()}


# ------------------------------------------------------------ encoding ----
def encode_body(msg: Message) -> bytes:
    """The content of a message (without the v2 extended header and metadata)."""
    if isinstance(msg, StringMessage):
        b = _encode_text(msg.string, msg.encoding)
        if len(b) > MAX_STRING:
            raise ProtocolError("STRING length", f"{len(b)} bytes is over {MAX_STRING}")
        return struct.pack(">HH", msg.encoding, len(b)) + b
    if isinstance(msg, StatusMessage):
        return struct.pack(">Hq", msg.code, msg.subcode) + _fixed(msg.error_name, 20, "STATUS error name") + \
            _encode_text(msg.status_string, 3) + b"\0"
    if isinstance(msg, TransformMessage):
        m = np.asarray(msg.matrix, float)
        vals = np.concatenate([m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3]])
        return vals.astype(">f4").tobytes()
    if isinstance(msg, PositionMessage):
        return np.concatenate([msg.position, msg.quaternion]).astype(">f4").tobytes()
    if isinstance(msg, PointMessage):
        out = b""
        for p in msg.points:
            out += _fixed(p.name, 64, "POINT name") + _fixed(p.group, 32, "POINT group") + bytes(p.rgba) + \
                np.array([*p.position, p.radius], dtype=">f4").tobytes() + _fixed(p.owner, 20, "POINT owner")
        return out
    if isinstance(msg, NDArrayMessage):
        a = np.asarray(msg.array)
        code = _ND_CODES.get(a.dtype.newbyteorder("="))
        if code is None:
            raise ProtocolError("NDARRAY type", f"{a.dtype} cannot be sent")
        if a.ndim > 255:
            raise ProtocolError("NDARRAY dim", "more than 255 dimensions")
        return struct.pack(">BB", code, a.ndim) + struct.pack(f">{a.ndim}H", *a.shape) + \
            a.astype(_ND_TYPES[code]).tobytes()
    if isinstance(msg, SensorMessage):
        v = np.asarray(msg.values, float).ravel()
        if len(v) > 255:
            raise ProtocolError("SENSOR larray", "more than 255 values")
        return struct.pack(">BBQ", len(v), msg.status, msg.unit) + v.astype(">f8").tobytes()
    if isinstance(msg, CommandMessage):
        b = _encode_text(msg.command, msg.encoding)
        return struct.pack(">I", msg.command_id) + _fixed(msg.command_name, 20, "COMMAND name") + \
            struct.pack(">HI", msg.encoding, len(b)) + b
    if isinstance(msg, (QueryMessage, RawMessage)):
        return msg.body
    raise ProtocolError("type", f"cannot encode {type(msg).__name__}")


def encode(msg: Message, version: int | None = None) -> bytes:
    """One message as bytes; header version 1 unless ``version`` (or the message) says 2."""
    version = msg.header_version if version is None else version
    if version not in (1, 2):
        raise ProtocolError("header version", f"{version} is not 1 or 2")
    content = encode_body(msg)
    if version == 2:
        items = [(k.encode("utf-8"), v.encode("utf-8")) for k, v in msg.metadata.items()]
        meta_header = struct.pack(">H", len(items)) + b"".join(
            struct.pack(">HHI", len(k), UTF_8 if not _is_ascii(v) else US_ASCII, len(v)) for k, v in items)
        meta = b"".join(k + v for k, v in items)
        body = EXT_HEADER.pack(EXT_HEADER.size, len(meta_header), len(meta), msg.message_id) + content + meta_header + meta
    else:
        body = content
    if msg.timestamp is None:
        raw_ts = _pack_time(timestamp_now())
    elif msg.timestamp_raw is not None and abs(_unpack_time(msg.timestamp_raw) - msg.timestamp) < 1e-6:
        raw_ts = msg.timestamp_raw  # as read: float seconds cannot hold all 64 bits
    else:
        raw_ts = _pack_time(msg.timestamp)
    header = HEADER.pack(version, _fixed(msg.type_name, 12, "type"), _fixed(msg.device_name, 20, "device name"),
                         raw_ts, len(body), crc64(body))
    return header + body


def _is_ascii(b: bytes) -> bool:
    return all(c < 128 for c in b)


# ------------------------------------------------------------ decoding ----
@dataclass
class Header:
    version: int
    type_name: str
    device_name: str
    timestamp: float
    body_size: int
    crc: int
    timestamp_raw: int = 0


def decode_header(b: bytes) -> Header:
    """Parse and check a 58-byte header (raises non-recoverable ProtocolErrors)."""
    if len(b) != HEADER_SIZE:
        raise ProtocolError("header", f"{len(b)} bytes, expected {HEADER_SIZE}", recoverable=False)
    version, t, d, ts, size, crc = HEADER.unpack(b)
    if version not in (1, 2, 3):
        raise ProtocolError("header version", f"{version} is not 1, 2 or 3", recoverable=False)
    try:
        type_name = _unfixed(t, "type")
        device = _unfixed(d, "device name")
    except ProtocolError as exc:
        raise ProtocolError(exc.field, str(exc).split(": ", 1)[1], recoverable=False) from None
    if not type_name:
        raise ProtocolError("type", "is empty", recoverable=False)
    return Header(version, type_name, device, _unpack_time(ts), size, crc, ts)


def decode(header: Header, body: bytes) -> Message:
    """A message from its parsed header and body (CRC checked first)."""
    if len(body) != header.body_size:
        raise ProtocolError("body size", f"got {len(body)} bytes, header says {header.body_size}")
    if crc64(body) != header.crc:
        raise ProtocolError("CRC", f"body CRC does not match the header's 0x{header.crc:016x}")
    metadata: dict[str, str] = {}
    message_id = 0
    content = body
    if header.version >= 2:
        if len(body) < EXT_HEADER.size:
            raise ProtocolError("extended header", "body shorter than the 12-byte extended header")
        ext_size, mh_size, m_size, message_id = EXT_HEADER.unpack(body[:EXT_HEADER.size])
        if ext_size < EXT_HEADER.size or ext_size + mh_size + m_size > len(body):
            raise ProtocolError("extended header", f"sizes {ext_size}+{mh_size}+{m_size} exceed the body ({len(body)})")
        content = body[ext_size:len(body) - mh_size - m_size]
        metadata = _decode_metadata(body[len(body) - mh_size - m_size:len(body) - m_size], body[len(body) - m_size:])
    common = dict(device_name=header.device_name, timestamp=header.timestamp, header_version=min(header.version, 2),
                  metadata=metadata, message_id=message_id, timestamp_raw=header.timestamp_raw)
    return _decode_content(header.type_name, content, common)


def _decode_metadata(mh: bytes, m: bytes) -> dict[str, str]:
    if not mh:
        return {}
    if len(mh) < 2:
        raise ProtocolError("metadata header", "too short")
    (count,) = struct.unpack(">H", mh[:2])
    if count > MAX_METADATA_ENTRIES or len(mh) != 2 + 8 * count:
        raise ProtocolError("metadata header", f"{count} entries do not fit its {len(mh)} bytes")
    out, off = {}, 0
    for i in range(count):
        ks, enc, vs = struct.unpack(">HHI", mh[2 + 8 * i:10 + 8 * i])
        if off + ks + vs > len(m):
            raise ProtocolError("metadata", f"entry {i} runs past the metadata ({len(m)} bytes)")
        key = _decode_text(m[off:off + ks], UTF_8, "metadata key")
        out[key] = _decode_text(m[off + ks:off + ks + vs], enc, "metadata value")
        off += ks + vs
    return out


def _need(content: bytes, n: int, what: str) -> None:
    if len(content) < n:
        raise ProtocolError(what, f"body has {len(content)} bytes, needs {n}")


def _decode_content(type_name: str, c: bytes, common: dict) -> Message:
    if type_name == "STRING":
        _need(c, 4, "STRING header")
        enc, n = struct.unpack(">HH", c[:4])
        if len(c) != 4 + n:
            raise ProtocolError("STRING length", f"says {n} bytes, body holds {len(c) - 4}")
        return StringMessage(string=_decode_text(c[4:], enc, "STRING text"), encoding=enc, **common)
    if type_name == "STATUS":
        _need(c, 30, "STATUS")
        code, sub = struct.unpack(">Hq", c[:10])
        name = _unfixed(c[10:30], "STATUS error name")
        text = c[30:].split(b"\0", 1)[0]
        return StatusMessage(code=code, subcode=sub, error_name=name,
                             status_string=_decode_text(text, US_ASCII, "STATUS string"), **common)
    if type_name == "TRANSFORM":
        if len(c) != 48:
            raise ProtocolError("TRANSFORM body", f"{len(c)} bytes, expected 48")
        v = np.frombuffer(c, ">f4").astype(float)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = v[0:3], v[3:6], v[6:9], v[9:12]
        return TransformMessage(matrix=m, **common)
    if type_name == "POSITION":
        if len(c) not in (28, 24, 20, 16, 12):
            raise ProtocolError("POSITION body", f"{len(c)} bytes, expected 12, 16, 20, 24 or 28")
        v = np.frombuffer(c, ">f4").astype(float)
        quat = np.array([0.0, 0.0, 0.0, 1.0])
        if len(v) == 7:
            quat = v[3:7]
        elif len(v) > 3:  # the short forms carry the first components; w is derived
            quat[: len(v) - 3] = v[3:]
            quat[3] = np.sqrt(max(0.0, 1.0 - float(np.sum(v[3:] ** 2))))
        return PositionMessage(position=v[:3], quaternion=quat, **common)
    if type_name == "POINT":
        if len(c) % 136:
            raise ProtocolError("POINT body", f"{len(c)} bytes is not a multiple of 136")
        pts = []
        for i in range(0, len(c), 136):
            e = c[i:i + 136]
            vals = np.frombuffer(e[100:116], ">f4").astype(float)
            pts.append(PointElement(_unfixed(e[0:64], "POINT name"), _unfixed(e[64:96], "POINT group"),
                                    tuple(e[96:100]), tuple(vals[:3]), float(vals[3]), _unfixed(e[116:136], "POINT owner")))
        return PointMessage(points=pts, **common)
    if type_name == "NDARRAY":
        _need(c, 2, "NDARRAY header")
        code, dim = c[0], c[1]
        if code not in _ND_TYPES:
            raise ProtocolError("NDARRAY type", f"scalar type {code} is not known")
        _need(c, 2 + 2 * dim, "NDARRAY size")
        shape = struct.unpack(f">{dim}H", c[2:2 + 2 * dim])
        dt = np.dtype(_ND_TYPES[code])
        n = int(np.prod(shape)) if dim else 0
        if len(c) != 2 + 2 * dim + n * dt.itemsize:
            raise ProtocolError("NDARRAY data", f"shape {shape} of {dt} needs {n * dt.itemsize} bytes, got {len(c) - 2 - 2 * dim}")
        arr = np.frombuffer(c[2 + 2 * dim:], dt).astype(dt.newbyteorder("=")).reshape(shape)
        return NDArrayMessage(array=arr, **common)
    if type_name == "SENSOR":
        _need(c, 10, "SENSOR header")
        n, status, unit = struct.unpack(">BBQ", c[:10])
        if len(c) != 10 + 8 * n:
            raise ProtocolError("SENSOR data", f"larray {n} needs {8 * n} bytes, got {len(c) - 10}")
        return SensorMessage(values=np.frombuffer(c[10:], ">f8").astype(float), status=status, unit=unit, **common)
    if type_name in ("COMMAND", "RTS_COMMAND"):
        _need(c, 30, f"{type_name} header")
        (cid,) = struct.unpack(">I", c[:4])
        name = _unfixed(c[4:24], "COMMAND name")
        enc, n = struct.unpack(">HI", c[24:30])
        if len(c) != 30 + n:
            raise ProtocolError("COMMAND length", f"says {n} bytes, body holds {len(c) - 30}")
        return CommandMessage(command_id=cid, command_name=name, command=_decode_text(c[30:], enc, "COMMAND text"),
                              encoding=enc, reply=type_name == "RTS_COMMAND", **common)
    for prefix in ("GET", "STT", "STP", "RTS"):
        if type_name.startswith(prefix + "_") and len(type_name) > 4:
            return QueryMessage(prefix=prefix, data_type=type_name[4:], body=bytes(c), **common)
    return RawMessage(raw_type=type_name, body=bytes(c), **common)


# -------------------------------------------------------------- reading ----
class MessageReader:
    """Incremental decoder of a byte stream: ``feed(data)`` yields messages.

    Memory stays bounded: a body over ``max_body`` is skipped as it arrives, never
    stored, and reported as a ProtocolError once passed. Errors in a message are
    raised after the whole message is consumed, so the next ``feed`` continues in
    step. After an invalid header (``recoverable = False``) the reader drops what
    it holds; the caller should close the connection.
    """

    def __init__(self, max_body: int = MAX_BODY):
        self.max_body = max_body
        self._buf = bytearray()
        self._header: Header | None = None
        self._skip = 0
        self.broken = False

    def feed(self, data: bytes) -> Iterator[Message]:
        """Add bytes and yield every complete message; raises ProtocolError for a bad one."""
        if self.broken:
            raise ProtocolError("stream", "an earlier header was invalid; reconnect", recoverable=False)
        if self._skip:
            take = min(self._skip, len(data))
            self._skip -= take
            data = data[take:]
            if self._skip == 0 and self._header is not None:
                h, self._header = self._header, None
                self._buf.extend(data)
                raise ProtocolError("body size", f"{h.body_size} bytes is over the {self.max_body}-byte limit; skipped")
        self._buf.extend(data)
        while True:
            if self._header is None:
                if len(self._buf) < HEADER_SIZE:
                    return
                raw = bytes(self._buf[:HEADER_SIZE])
                try:
                    h = decode_header(raw)
                except ProtocolError:
                    self.broken = True
                    self._buf.clear()
                    raise
                del self._buf[:HEADER_SIZE]
                if h.body_size > self.max_body:
                    take = min(h.body_size, len(self._buf))
                    del self._buf[:take]
                    self._skip = h.body_size - take
                    if self._skip:
                        self._header = h
                        return
                    raise ProtocolError("body size", f"{h.body_size} bytes is over the {self.max_body}-byte limit; skipped")
                self._header = h
            h = self._header
            if len(self._buf) < h.body_size:
                return
            body = bytes(self._buf[:h.body_size])
            del self._buf[:h.body_size]
            self._header = None
            yield decode(h, body)

    def feed_all(self, data: bytes) -> tuple[list[Message], list[ProtocolError]]:
        """Feed ``data`` and drain: every good message, and the errors of the bad ones.

        Stops at a non-recoverable error (which is the last in the list).
        """
        messages: list[Message] = []
        errors: list[ProtocolError] = []
        chunk = data
        while True:
            try:
                for m in self.feed(chunk):
                    messages.append(m)
                return messages, errors
            except ProtocolError as exc:
                errors.append(exc)
                if not exc.recoverable:
                    return messages, errors
            chunk = b""

    @property
    def buffered(self) -> int:
        return len(self._buf)


def decode_all(data: bytes) -> list[Message]:
    """Every message of a complete byte string (raises on the first bad one)."""
    return list(MessageReader().feed(data))
