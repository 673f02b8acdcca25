"""OpenIGTLink codec: the 58-byte header (versions 1 and 2), CRC-64, message bodies, a stream reader.

Pure Python, big-endian throughout. Messages are small dataclasses, one per type with its own
``pack``/``unpack`` (:mod:`.messages`, which also holds the type table); ``encode``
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
from dataclasses import dataclass
from typing import Iterator


from .messages import (MAX_STRING, TYPES, US_ASCII, UTF_8, CommandMessage, Message, NDArrayMessage,  # noqa: F401
                       PointElement, PointMessage, PositionMessage, ProtocolError, QueryMessage, RawMessage,
                       SensorMessage, StatusMessage, StringMessage, TransformMessage, _decode_text, _fixed,
                       _unfixed, message_class)

HEADER = struct.Struct(">H12s20sQQQ")
HEADER_SIZE = HEADER.size  # 58
EXT_HEADER = struct.Struct(">HHII")
#: Largest body accepted on receive (bytes); larger ones are skipped without being stored.
MAX_BODY = 16 * 1024 * 1024
MAX_METADATA_ENTRIES = 256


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


def encode(msg: Message, version: int | None = None) -> bytes:
    """One message as bytes; header version 1 unless ``version`` (or the message) says 2."""
    version = msg.header_version if version is None else version
    if version not in (1, 2):
        raise ProtocolError("header version", f"{version} is not 1 or 2")
    content = msg.pack()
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
    return message_class(header.type_name).unpack(content, header.type_name, common)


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
