"""The OpenIGTLink codec: CRC, the reference implementation's byte streams, pyigtl as a peer, fuzzing."""

from __future__ import annotations

import os

import struct
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import free_port
from vcpp.link.igtl import (HEADER_SIZE, CommandMessage, MessageReader, NDArrayMessage, PositionMessage,
                       ProtocolError, QueryMessage, RawMessage, SensorMessage, StatusMessage, StringMessage,
                       TransformMessage, crc64, decode_all, encode)
from vcpp.link.protocol import Connection

# the byte streams the OpenIGTLink C++ library wrote: beside the checkout (../shared), where
# VCPP_IGTL_VECTORS says, or in the workplace's shared folder
_CANDIDATES = [Path(os.environ["VCPP_IGTL_VECTORS"])] if os.environ.get("VCPP_IGTL_VECTORS") else []
_CANDIDATES += [Path(__file__).resolve().parents[2] / "shared" / "igtl-vectors", Path("/work/shared/igtl-vectors")]
VECTORS = next((p for p in _CANDIDATES if p.exists()), _CANDIDATES[0])


def vector(name: str) -> bytes:
    p = VECTORS / name
    if not p.exists():
        pytest.skip(f"test vectors not found at {VECTORS}")
    return p.read_bytes()


def test_crc64_check_value():
    assert crc64(b"123456789") == 0x6C40DF5F0B497347
    assert crc64(b"") == 0


def test_reference_transform_stream():
    data = vector("transform_v1_tracker.bin")
    msgs = decode_all(data)
    assert [type(m) for m in msgs] == [TransformMessage, TransformMessage]
    assert all(m.device_name == "Tracker" and m.header_version == 1 for m in msgs)
    want1 = np.array([[-1, 0, 0, 50], [0, 0.142857, 0.989743, 0], [0, 0.989743, -0.142857, 50]])
    want2 = np.array([[-0.98861, -0.0988095, 0.113525, 49.0033], [0.0988095, 0.142857, 0.984799, 9.93347],
                      [-0.113525, 0.984799, -0.131467, 49.0033]])
    assert np.allclose(msgs[0].matrix[:3], want1, atol=5e-6)
    assert np.allclose(msgs[1].matrix[:3], want2, atol=5e-5)
    assert b"".join(encode(m) for m in msgs) == data


def test_reference_string_status_point_streams():
    s = decode_all(vector("string_v1_five.bin"))
    assert [m.string for m in s] == ["OpenIGTLink", "Network", "Communication", "Protocol", "Image Guided Therapy"]
    assert all(m.encoding == 3 for m in s)
    st_ = decode_all(vector("status_v1.bin"))[0]
    assert (st_.code, st_.subcode, st_.error_name, st_.status_string) == (1, 128, "OK!", "This is a test to send status message.")
    for name, version in (("point_v1_three.bin", 1), ("point_v2_metadata.bin", 2)):
        data = vector(name)
        (pm,) = decode_all(data)
        assert pm.header_version == version and pm.device_name == "PointSender"
        assert [p.name for p in pm.points] == ["POINT_0", "POINT_1", "POINT_2"]
        assert [p.rgba for p in pm.points] == [(255, 0, 0, 255), (0, 255, 0, 255), (0, 0, 255, 255)]
        assert [p.position for p in pm.points] == [(10, 20, 30), (40, 50, 60), (70, 80, 90)]
        assert [p.radius for p in pm.points] == [15, 45, 75]
        assert all(p.group == "GROUP_0" and p.owner == "IMAGE_0" for p in pm.points)
        if version == 2:
            assert pm.metadata == {"First patient age": "22", "Second patient age": "25"}
        assert encode(pm) == data
    for name in ("string_v1_five.bin", "status_v1.bin"):
        data = vector(name)
        assert b"".join(encode(m) for m in decode_all(data)) == data


@pytest.mark.parametrize(
    "msg",
    [
        StringMessage(device_name="CMD_1", string="MOVE_TO_TARGET"),
        StringMessage(device_name="u", string="Hämatom", encoding=106),
        StatusMessage(device_name="TARGET", code=10, subcode=-5, error_name="JOINT_LIMITS", status_string="outside"),
        TransformMessage(device_name="TGT_3", matrix=np.array([[0, -1, 0, 1.5], [1, 0, 0, -2], [0, 0, 1, 3], [0, 0, 0, 1.0]])),
        PositionMessage(device_name="P", position=np.array([1.0, 2, 3]), quaternion=np.array([0, 0, 0.6, 0.8])),
        NDArrayMessage(device_name="JNT_7", array=np.array([-166.5, -114.25, 2.5])),
        NDArrayMessage(device_name="img", array=np.arange(24, dtype=np.int16).reshape(2, 3, 4)),
        SensorMessage(device_name="CURRENT_JOINTS", values=np.array([1.0, 2.0, 3.0]), unit=5),
        CommandMessage(device_name="c", command_id=9, command_name="Start", command="<Command/>"),
        CommandMessage(device_name="c", command_id=9, command_name="Start", command="<Reply/>", reply=True),
        QueryMessage(prefix="GET", data_type="STATUS"),
        QueryMessage(prefix="STT", data_type="TDATA", body=b"\x00\x00\x00\x10name"),
        RawMessage(raw_type="IMAGE", body=b"\x01\x02\x03"),
    ],
)
@pytest.mark.parametrize("version", [1, 2])
def test_round_trip(msg, version):
    msg.metadata = {"patient": "x", "unit": "mm"} if version == 2 else {}
    msg.message_id = 42 if version == 2 else 0
    (back,) = decode_all(encode(msg, version))
    assert type(back) is type(msg) and back.type_name == msg.type_name and back.device_name == msg.device_name
    assert back.header_version == version and back.metadata == msg.metadata and back.message_id == msg.message_id
    for f in ("string", "code", "subcode", "error_name", "status_string", "command", "command_id", "body", "reply"):
        if hasattr(msg, f):
            assert getattr(back, f) == getattr(msg, f)
    for f in ("matrix", "position", "quaternion", "array", "values"):
        if hasattr(msg, f):
            assert np.allclose(getattr(back, f), getattr(msg, f), atol=1e-6)


def test_crc_error_and_unknown_types_do_not_desynchronise():
    good = encode(StringMessage(device_name="a", string="one"))
    bad = bytearray(encode(StringMessage(device_name="b", string="two")))
    bad[-1] ^= 0x01
    unknown = encode(RawMessage(raw_type="FOO_BAR", body=b"x" * 100))
    reader = MessageReader()
    msgs, errors = reader.feed_all(good + bytes(bad) + unknown + good)
    assert [type(m).__name__ for m in msgs] == ["StringMessage", "RawMessage", "StringMessage"]
    assert len(errors) == 1 and errors[0].field == "CRC" and errors[0].recoverable


def test_oversized_body_is_skipped_without_being_stored():
    big = encode(RawMessage(raw_type="IMAGE", body=bytes(50_000)))
    after = encode(StringMessage(device_name="next", string="ok"))
    reader = MessageReader(max_body=10_000)
    msgs, errs = [], []
    stream = big + after
    for i in range(0, len(stream), 4096):
        m, e = reader.feed_all(stream[i:i + 4096])
        msgs += m
        errs += e
        assert reader.buffered <= 4096 + HEADER_SIZE
    assert [m.device_name for m in msgs] == ["next"]
    assert errs[0].field == "body size"


def test_bad_header_is_unrecoverable():
    reader = MessageReader()
    data = bytearray(encode(StringMessage(string="x")))
    data[0:2] = struct.pack(">H", 77)
    msgs, errs = reader.feed_all(bytes(data))
    assert not msgs and errs[-1].field == "header version" and not errs[-1].recoverable


messages_strategy = st.sampled_from([
    encode(StringMessage(device_name="s", string="hello")),
    encode(StatusMessage(device_name="STOP", status_string="ok")),
    encode(TransformMessage(device_name="t")),
    encode(NDArrayMessage(device_name="JNT_1", array=np.array([1.0, 2.0, 3.0]))),
    encode(SensorMessage(device_name="CURRENT_JOINTS", values=np.array([1.0, 2.0]))),
    encode(StringMessage(device_name="v2", string="meta", metadata={"k": "v"}), 2),
])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    parts=st.lists(messages_strategy, min_size=1, max_size=6),
    cut=st.integers(min_value=0, max_value=10_000),
    flips=st.lists(st.tuples(st.integers(min_value=0, max_value=10_000), st.integers(min_value=1, max_value=255)), max_size=4),
    junk=st.binary(max_size=300),
    chunk=st.integers(min_value=1, max_value=512),
)
def test_fuzzed_streams_raise_only_protocol_errors(parts, cut, flips, junk, chunk):
    stream = bytearray(b"".join(parts))
    for pos, x in flips:  # corrupt bytes anywhere, headers included
        if stream:
            stream[pos % len(stream)] ^= x
    stream = bytes(stream[: max(0, len(stream) - cut % (len(stream) + 1))]) + junk  # truncate, then garbage
    reader = MessageReader(max_body=4096)
    t0 = time.monotonic()
    for i in range(0, len(stream), chunk):
        try:
            reader.feed_all(stream[i:i + chunk])
        except ProtocolError:
            pass  # feed_all collects errors; a broken reader raises when fed again
        except Exception as exc:  # pragma: no cover - the property under test
            raise AssertionError(f"non-protocol error {exc!r}") from exc
        assert reader.buffered <= 4096 + HEADER_SIZE + chunk
    assert time.monotonic() - t0 < 5.0


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=2000))
def test_random_bytes_raise_only_protocol_errors(data):
    reader = MessageReader(max_body=1024)
    try:
        reader.feed_all(data)
    except ProtocolError:
        pass
    assert reader.buffered <= 1024 + HEADER_SIZE + len(data)


def test_interoperates_with_pyigtl_both_ways():
    pyigtl = pytest.importorskip("pyigtl")
    port = free_port()
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    try:
        deadline = time.monotonic() + 5
        conn = None
        while conn is None and time.monotonic() < deadline:
            try:
                conn = Connection.connect("127.0.0.1", port, 1.0)
            except OSError:
                time.sleep(0.05)
        while not server.is_connected() and time.monotonic() < deadline:
            time.sleep(0.05)
        # ours -> pyigtl
        conn.send(StringMessage(device_name="FromVCPP", string="hello pyigtl"))
        m = np.array([[0, -1, 0, 10.5], [1, 0, 0, -3.25], [0, 0, 1, 7], [0, 0, 0, 1.0]])
        conn.send(TransformMessage(device_name="VCPPPose", matrix=m))
        got = server.wait_for_message("FromVCPP", timeout=5)
        assert got is not None and got.string == "hello pyigtl"
        got_t = server.wait_for_message("VCPPPose", timeout=5)
        assert got_t is not None and np.allclose(got_t.matrix, m, atol=1e-5)
        # pyigtl -> ours
        server.send_message(pyigtl.StringMessage("hello vcpp", device_name="FromPyigtl"))
        server.send_message(pyigtl.TransformMessage(m, device_name="PyPose"))
        seen = {}
        end = time.monotonic() + 5
        while len(seen) < 2 and time.monotonic() < end:
            msg = conn.recv(0.2)
            if msg is not None:
                seen[msg.device_name] = msg
        assert seen["FromPyigtl"].string == "hello vcpp"
        assert np.allclose(seen["PyPose"].matrix, m, atol=1e-5)
        assert not conn.errors  # pyigtl's CRCs check out
        conn.close()
    finally:
        server.stop()


def test_a_new_message_type_is_one_class_and_one_table_entry(monkeypatch):
    """A toy type: its class packs and unpacks itself; one entry in the type table and the codec
    (header, CRC, the stream reader) carries it."""
    import struct
    from dataclasses import dataclass

    from vcpp.link import messages

    @dataclass
    class TemperatureMessage(messages.Message):
        celsius: float = 0.0
        TYPE = "TEMP"

        def pack(self) -> bytes:
            return struct.pack(">d", self.celsius)

        @classmethod
        def unpack(cls, c, type_name, common):
            messages._need(c, 8, "TEMP")
            return cls(celsius=struct.unpack(">d", c[:8])[0], **common)

    monkeypatch.setitem(messages.TYPES, "TEMP", TemperatureMessage)
    reader = MessageReader()
    got = list(reader.feed(encode(TemperatureMessage(device_name="PROBE", celsius=37.25))))
    assert len(got) == 1 and isinstance(got[0], TemperatureMessage)
    assert got[0].celsius == 37.25 and got[0].device_name == "PROBE"
