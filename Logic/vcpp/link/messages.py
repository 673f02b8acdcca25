"""OpenIGTLink message types: one class per type with its own ``pack`` and ``unpack``, and the type table.

Field layouts: ``docs/openigtlink-fields.md``. The header, CRC and the stream reader are in
:mod:`.igtl`, which re-exports every name here.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from ..errors import VCPPError

MAX_STRING = 65535
US_ASCII = 3
UTF_8 = 106


class ProtocolError(VCPPError):
    """A message that breaks the OpenIGTLink rules; ``field`` names what was wrong."""

    def __init__(self, field_name: str, message: str, recoverable: bool = True):
        super().__init__(f"OpenIGTLink {field_name}: {message}")
        self.field = field_name
        self.recoverable = recoverable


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

    def pack(self) -> bytes:
        """The message's content (without the v2 extended header and metadata), big-endian."""
        raise ProtocolError("type", f"cannot encode {type(self).__name__}")

    @classmethod
    def unpack(cls, content: bytes, type_name: str, common: dict) -> "Message":
        """The message from its content; ``common`` holds the header's fields (device name, time ...)."""
        raise NotImplementedError


@dataclass
class StringMessage(Message):
    string: str = ""
    encoding: int = US_ASCII
    TYPE = "STRING"

    def pack(self) -> bytes:
        b = _encode_text(self.string, self.encoding)
        if len(b) > MAX_STRING:
            raise ProtocolError("STRING length", f"{len(b)} bytes is over {MAX_STRING}")
        return struct.pack(">HH", self.encoding, len(b)) + b

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "StringMessage":
        _need(c, 4, "STRING header")
        enc, n = struct.unpack(">HH", c[:4])
        if len(c) != 4 + n:
            raise ProtocolError("STRING length", f"says {n} bytes, body holds {len(c) - 4}")
        return cls(string=_decode_text(c[4:], enc, "STRING text"), encoding=enc, **common)


@dataclass
class StatusMessage(Message):
    """``code``: 1 OK, 0 invalid, 2 unknown error, 3 panic, 4 not found, 5 access denied,
    6 busy, 7 time out, 8 overflow, 9 checksum error, 10 configuration error, ... 19 not ready."""

    code: int = 1
    subcode: int = 0
    error_name: str = ""
    status_string: str = ""
    TYPE = "STATUS"

    def pack(self) -> bytes:
        return struct.pack(">Hq", self.code, self.subcode) + _fixed(self.error_name, 20, "STATUS error name") + \
            _encode_text(self.status_string, 3) + b"\0"

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "StatusMessage":
        _need(c, 30, "STATUS")
        code, sub = struct.unpack(">Hq", c[:10])
        name = _unfixed(c[10:30], "STATUS error name")
        text = c[30:].split(b"\0", 1)[0]
        return cls(code=code, subcode=sub, error_name=name,
                   status_string=_decode_text(text, US_ASCII, "STATUS string"), **common)


@dataclass
class TransformMessage(Message):
    matrix: np.ndarray = field(default_factory=lambda: np.eye(4))
    TYPE = "TRANSFORM"

    def pack(self) -> bytes:
        m = np.asarray(self.matrix, float)
        return np.concatenate([m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3]]).astype(">f4").tobytes()

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "TransformMessage":
        if len(c) != 48:
            raise ProtocolError("TRANSFORM body", f"{len(c)} bytes, expected 48")
        v = np.frombuffer(c, ">f4").astype(float)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = v[0:3], v[3:6], v[6:9], v[9:12]
        return cls(matrix=m, **common)


@dataclass
class PositionMessage(Message):
    """Position (mm) and orientation quaternion (x, y, z, w)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    TYPE = "POSITION"

    def pack(self) -> bytes:
        return np.concatenate([self.position, self.quaternion]).astype(">f4").tobytes()

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "PositionMessage":
        if len(c) not in (28, 24, 20, 16, 12):
            raise ProtocolError("POSITION body", f"{len(c)} bytes, expected 12, 16, 20, 24 or 28")
        v = np.frombuffer(c, ">f4").astype(float)
        quat = np.array([0.0, 0.0, 0.0, 1.0])
        if len(v) == 7:
            quat = v[3:7]
        elif len(v) > 3:  # the short forms carry the first components; w is derived
            quat[: len(v) - 3] = v[3:]
            quat[3] = np.sqrt(max(0.0, 1.0 - float(np.sum(v[3:] ** 2))))
        return cls(position=v[:3], quaternion=quat, **common)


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

    def pack(self) -> bytes:
        out = b""
        for p in self.points:
            out += _fixed(p.name, 64, "POINT name") + _fixed(p.group, 32, "POINT group") + bytes(p.rgba) + \
                np.array([*p.position, p.radius], dtype=">f4").tobytes() + _fixed(p.owner, 20, "POINT owner")
        return out

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "PointMessage":
        if len(c) % 136:
            raise ProtocolError("POINT body", f"{len(c)} bytes is not a multiple of 136")
        pts = []
        for i in range(0, len(c), 136):
            e = c[i:i + 136]
            vals = np.frombuffer(e[100:116], ">f4").astype(float)
            pts.append(PointElement(_unfixed(e[0:64], "POINT name"), _unfixed(e[64:96], "POINT group"),
                                    tuple(e[96:100]), tuple(vals[:3]), float(vals[3]), _unfixed(e[116:136], "POINT owner")))
        return cls(points=pts, **common)


@dataclass
class NDArrayMessage(Message):
    array: np.ndarray = field(default_factory=lambda: np.zeros(0))
    TYPE = "NDARRAY"

    def pack(self) -> bytes:
        a = np.asarray(self.array)
        code = _ND_CODES.get(a.dtype.newbyteorder("="))
        if code is None:
            raise ProtocolError("NDARRAY type", f"{a.dtype} cannot be sent")
        if a.ndim > 255:
            raise ProtocolError("NDARRAY dim", "more than 255 dimensions")
        return struct.pack(">BB", code, a.ndim) + struct.pack(f">{a.ndim}H", *a.shape) + \
            a.astype(_ND_TYPES[code]).tobytes()

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "NDArrayMessage":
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
        return cls(array=np.frombuffer(c[2 + 2 * dim:], dt).astype(dt.newbyteorder("=")).reshape(shape), **common)


@dataclass
class SensorMessage(Message):
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status: int = 0
    unit: int = 0
    TYPE = "SENSOR"

    def pack(self) -> bytes:
        v = np.asarray(self.values, float).ravel()
        if len(v) > 255:
            raise ProtocolError("SENSOR larray", "more than 255 values")
        return struct.pack(">BBQ", len(v), self.status, self.unit) + v.astype(">f8").tobytes()

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "SensorMessage":
        _need(c, 10, "SENSOR header")
        n, status, unit = struct.unpack(">BBQ", c[:10])
        if len(c) != 10 + 8 * n:
            raise ProtocolError("SENSOR data", f"larray {n} needs {8 * n} bytes, got {len(c) - 10}")
        return cls(values=np.frombuffer(c[10:], ">f8").astype(float), status=status, unit=unit, **common)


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

    def pack(self) -> bytes:
        b = _encode_text(self.command, self.encoding)
        return struct.pack(">I", self.command_id) + _fixed(self.command_name, 20, "COMMAND name") + \
            struct.pack(">HI", self.encoding, len(b)) + b

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "CommandMessage":
        _need(c, 30, f"{type_name} header")
        (cid,) = struct.unpack(">I", c[:4])
        name = _unfixed(c[4:24], "COMMAND name")
        enc, n = struct.unpack(">HI", c[24:30])
        if len(c) != 30 + n:
            raise ProtocolError("COMMAND length", f"says {n} bytes, body holds {len(c) - 30}")
        return cls(command_id=cid, command_name=name, command=_decode_text(c[30:], enc, "COMMAND text"),
                   encoding=enc, reply=type_name == "RTS_COMMAND", **common)


@dataclass
class QueryMessage(Message):
    """GET_<T>, STT_<T>, STP_<T>, RTS_<T> (not RTS_COMMAND); ``body`` kept as sent."""

    prefix: str = "GET"
    data_type: str = ""
    body: bytes = b""

    @property
    def type_name(self) -> str:
        return f"{self.prefix}_{self.data_type}"

    def pack(self) -> bytes:
        return self.body

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "QueryMessage":
        return cls(prefix=type_name[:3], data_type=type_name[4:], body=bytes(c), **common)


@dataclass
class RawMessage(Message):
    """A message of a type this codec does not decode (skipped by its body size)."""

    raw_type: str = ""
    body: bytes = b""

    @property
    def type_name(self) -> str:
        return self.raw_type

    def pack(self) -> bytes:
        return self.body

    @classmethod
    def unpack(cls, c: bytes, type_name: str, common: dict) -> "RawMessage":
        return cls(raw_type=type_name, body=bytes(c), **common)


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


def _need(content: bytes, n: int, what: str) -> None:
    if len(content) < n:
        raise ProtocolError(what, f"body has {len(content)} bytes, needs {n}")


_ND_TYPES = {2: ">i1", 3: ">u1", 4: ">i2", 5: ">u2", 6: ">i4", 7: ">u4", 10: ">f4", 11: ">f8", 13: ">c16"}
_ND_CODES = {np.dtype(v).newbyteorder("="): k for k, v in _ND_TYPES.items()}


#: The message types by their header type name: adding a type is one class above and one entry here.
TYPES: dict[str, type[Message]] = {cls.TYPE: cls for cls in (StringMessage, StatusMessage, TransformMessage,
                                                             PositionMessage, PointMessage, NDArrayMessage,
                                                             SensorMessage)}
TYPES.update(COMMAND=CommandMessage, RTS_COMMAND=CommandMessage)
QUERY_PREFIXES = ("GET", "STT", "STP", "RTS")


def message_class(type_name: str) -> type[Message]:
    """The class that decodes a header type name (queries by their prefix; others raw)."""
    if type_name in TYPES:
        return TYPES[type_name]
    if type_name[:3] in QUERY_PREFIXES and type_name[3:4] == "_" and len(type_name) > 4:
        return QueryMessage
    return RawMessage
