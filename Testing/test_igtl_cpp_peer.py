"""The codec against a peer built on the OpenIGTLink C++ library (Debian's libopenigtlink-dev
1.11, installed by .ci/run): every message type the robot link uses goes both ways through a real
socket. OpenIGTLink 1.11 has header version 1 only, so that is the version exchanged here (the
shared byte streams cover version 2). Skipped with the reason where the library cannot be found."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import free_port
from vcpp.link.igtl import NDArrayMessage, QueryMessage, SensorMessage, StatusMessage, StringMessage, TransformMessage
from vcpp.link.protocol import Connection, command

SOURCE = Path(__file__).resolve().parent / "cpp" / "igtl_peer.cxx"
INCLUDE = Path("/usr/include/openigtlink")


def _build(source: Path, tmp_path_factory) -> Path:
    if shutil.which("g++") is None:
        pytest.skip("g++ is not installed")
    if not (INCLUDE / "igtlStringMessage.h").exists():
        pytest.skip("the OpenIGTLink C++ library is not installed (apt-get install libopenigtlink-dev)")
    out = tmp_path_factory.mktemp("cpp") / source.stem
    r = subprocess.run(["g++", "-O1", "-std=c++11", f"-I{INCLUDE}", str(source), "-o", str(out), "-lOpenIGTLink"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"the C++ peer does not build here: {r.stderr[-300:]}")
    return out


@pytest.fixture(scope="module")
def peer_binary(tmp_path_factory):
    return _build(SOURCE, tmp_path_factory)


@pytest.fixture
def peer(peer_binary):
    port = free_port()
    proc = subprocess.Popen([str(peer_binary), str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "LISTENING"
    end = time.monotonic() + 10
    while True:
        try:
            conn = Connection.connect("127.0.0.1", port, 2.0)
            break
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.05)
    yield conn, proc
    conn.close()
    proc.wait(10)


def _answer(conn, name, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv(0.1)
        if m is not None and m.device_name == name:
            return m
    raise AssertionError(f"no {name} from the C++ peer")


def test_every_message_of_the_link_both_ways_with_the_cpp_library(peer):
    conn, proc = peer
    q = np.array([-60.25, -10.5, 0.7853981633974483])
    pose = np.array([[0.0, -1.0, 0.0, 12.5], [1.0, 0.0, 0.0, -3.25], [0.0, 0.0, 1.0, 40.0], [0, 0, 0, 1]])
    conn.send(command(7, "MOVE_TO_TARGET"))  # STRING CMD_7
    conn.send(StringMessage(device_name="PLAN_ID", string="3fa9c0ffee", encoding=106))
    conn.send(StatusMessage(device_name="TARGET", code=10, subcode=123456789012, error_name="JOINT_LIMITS",
                            status_string="target outside the joint limits"))
    conn.send(TransformMessage(device_name="TGT_5", matrix=pose))
    conn.send(NDArrayMessage(device_name="JNT_5", array=q))
    conn.send(SensorMessage(device_name="CURRENT_JOINTS", values=q))
    conn.send(QueryMessage(prefix="GET", data_type="STATUS", device_name=""))
    # what the C++ library decoded from our bytes (its own CRC check and unpacking) ...
    s = _answer(conn, "ECHO_CMD_7")
    assert isinstance(s, StringMessage) and s.string == "MOVE_TO_TARGET"
    s = _answer(conn, "ECHO_PLAN_ID")
    assert s.string == "3fa9c0ffee" and s.encoding == 106
    st = _answer(conn, "ECHO_TARGET")
    assert (st.code, st.subcode, st.error_name, st.status_string) == (10, 123456789012, "JOINT_LIMITS",
                                                                       "target outside the joint limits")
    tr = _answer(conn, "ECHO_TGT_5")
    assert np.allclose(tr.matrix, pose, atol=1e-5)  # TRANSFORM is float32 on the wire
    nd = _answer(conn, "ECHO_JNT_5")
    assert np.array_equal(np.asarray(nd.array, float).ravel(), q)  # float64 both ways, exactly
    se = _answer(conn, "ECHO_CURRENT_JOINTS")
    assert np.array_equal(np.asarray(se.values, float), q)
    rep = _answer(conn, "REPLY")
    assert (rep.code, rep.subcode, rep.error_name, rep.status_string) == (1, 42, "OK_FROM_CXX", "GET_STATUS")
    conn.close()
    out = proc.stdout.read()
    # ... and printed, as the C++ side saw it
    assert "STRING CMD_7 3 MOVE_TO_TARGET" in out and "STRING PLAN_ID 106 3fa9c0ffee" in out
    assert "STATUS TARGET 10 123456789012 JOINT_LIMITS target outside the joint limits" in out
    assert "NDARRAY JNT_5 11 3 -60.25 -10.5 0.785398163" in out
    assert "SENSOR CURRENT_JOINTS 3 -60.25 -10.5 0.785398163" in out
    assert "GET_STATUS" in out and "CRC_ERROR" not in out
    line = next(x for x in out.splitlines() if x.startswith("TRANSFORM TGT_5"))
    vals = np.array(line.split()[2:], float).reshape(3, 4)
    assert np.allclose(vals, pose[:3], atol=1e-5)


def test_a_corrupted_body_is_caught_by_the_cpp_crc_check(peer):
    from vcpp.link.igtl import encode

    conn, proc = peer
    data = bytearray(encode(StringMessage(device_name="PLAN_ID", string="abc")))
    data[-1] ^= 0x01  # flip a bit of the body: our CRC-64 no longer matches
    conn.send_raw(bytes(data))
    conn.send(StringMessage(device_name="AFTER", string="ok"))
    assert _answer(conn, "ECHO_AFTER").string == "ok"
    conn.close()
    assert "CRC_ERROR STRING PLAN_ID" in proc.stdout.read()


def test_a_brp_navigation_on_the_cpp_library_runs_normal_operation_against_the_controller(controller,
                                                                                       tmp_path_factory):
    """The library's own messages (STRING encoding 3, GET_STATUS, GET_TRANS, float32 transforms) through
    the BRP phases against `vcpp controller`: the C++ side checks every answer in order."""
    nav = _build(SOURCE.with_name("brp_navigation.cxx"), tmp_path_factory)
    ctl = controller("--time-scale", "0.05")
    # a tip the r17 tubes reach: l1 = 20 mm, l2 = 10 mm, alpha = 0.7 rad, by the constant-curvature formula
    r, l1, l2, a = 17.0, 20.0, 10.0, 0.7
    d = r * (1 - np.cos(l2 / r))
    tip = (np.sin(a) * d, -np.cos(a) * d, l1 + r * np.sin(l2 / r))
    run = subprocess.run([str(nav), str(ctl.port), *(f"{v:.6f}" for v in tip)], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0 and run.stdout.startswith("OK"), run.stdout + run.stderr
    assert int(run.stdout.split()[1]) >= 3  # positions streamed on the way (0.4 s of motion)
