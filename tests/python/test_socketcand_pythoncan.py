"""python-can 4.6 against excavlog's socketcand server (SPEC section 8).

Starts `recorder/examples/socketcand_echo.rs` (through `cargo run --release`),
connects with `can.Bus(interface="socketcand", ...)`, sends frames from
python and receives what the server's in-process nodes and other clients
send. Needs `pip install python-can pytest`; skipped when python-can is
missing.

The example's echo node answers every frame with the same data on `id + 1`;
with `--gyro-hz` it also streams `SwingGyro` (0x120) frames of the built-in
DBC.
"""

import os
import select
import struct
import subprocess
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 900  # includes building the example if needed
RECV_TIMEOUT_S = 5.0


def crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.fixture(scope="module")
def server():
    built = ROOT / "target" / "release" / "examples" / "socketcand_echo"
    # The example `cargo build --release --workspace --all-targets` made; `cargo run -p`
    # would resolve the package's features alone and rebuild.
    head = [str(built)] if built.exists() else [
        "cargo", "run", "--release", "-q", "-p", "recorder", "--example", "socketcand_echo", "--"]
    cmd = [*head, "--bind", "127.0.0.1:0", "--gyro-hz", "100", "--max-seconds", "300"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
        assert ready, "socketcand_echo did not start"
        line = proc.stdout.readline().strip()
        if not line:
            rc = proc.wait(timeout=60)
            pytest.fail(f"socketcand_echo exited with status {rc} before listening (build error? see stderr)")
        assert line.startswith("LISTENING "), f"unexpected first line {line!r}"
        host, port = line.split()[1].rsplit(":", 1)
        yield host, int(port)
    finally:
        if proc.stdin:
            proc.stdin.close()  # the example stops when stdin closes
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def open_bus(server):
    host, port = server
    return can.Bus(interface="socketcand", host=host, port=port, channel="can0")


def recv_id(bus, arbitration_id, is_extended=False, timeout=RECV_TIMEOUT_S):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.1)
        if (
            msg is not None
            and msg.arbitration_id == arbitration_id
            and msg.is_extended_id == is_extended
        ):
            return msg
    raise AssertionError(f"no frame 0x{arbitration_id:X} within {timeout} s")


def test_standard_frame_round_trip(server):
    with open_bus(server) as bus:
        bus.send(can.Message(arbitration_id=0x123, data=[0xDE, 0x0A, 0x00, 0xFF], is_extended_id=False))
        msg = recv_id(bus, 0x124)
        assert bytes(msg.data) == bytes([0xDE, 0x0A, 0x00, 0xFF])
        assert msg.dlc == 4
        assert abs(msg.timestamp - time.time()) < 60


def test_extended_and_empty_frames(server):
    with open_bus(server) as bus:
        bus.send(can.Message(arbitration_id=0x1ABCDEF, data=[1, 2, 3, 4, 5, 6, 7, 8], is_extended_id=True))
        msg = recv_id(bus, 0x1ABCDF0, is_extended=True)
        assert bytes(msg.data) == bytes(range(1, 9))
        bus.send(can.Message(arbitration_id=0x010, data=[], is_extended_id=False))
        msg = recv_id(bus, 0x011)
        assert msg.dlc == 0 and bytes(msg.data) == b""


def test_two_clients_see_each_other(server):
    with open_bus(server) as a, open_bus(server) as b:
        a.send(can.Message(arbitration_id=0x321, data=[0xAA, 0x55], is_extended_id=False))
        msg = recv_id(b, 0x321)  # the other client's frame itself
        assert bytes(msg.data) == b"\xaa\x55"
        b.send(can.Message(arbitration_id=0x654, data=[0x01], is_extended_id=False))
        msg = recv_id(a, 0x654)
        assert bytes(msg.data) == b"\x01"


def test_injected_gyro_frames(server):
    with open_bus(server) as bus:
        counters = []
        end = time.monotonic() + RECV_TIMEOUT_S
        while len(counters) < 20 and time.monotonic() < end:
            msg = bus.recv(timeout=0.1)
            if msg is None or msg.arbitration_id != 0x120:
                continue
            data = bytes(msg.data)
            assert len(data) == 8
            assert data[7] == crc8_j1850(data[:7]), data.hex()
            yaw = struct.unpack("<i", data[:3] + (b"\xff" if data[2] & 0x80 else b"\x00"))[0] * 1e-6
            assert -0.5000001 <= yaw <= 0.5000001
            assert data[3] == 0  # status OK
            counters.append(data[6] & 0x0F)
        assert len(counters) == 20, f"only {len(counters)} gyro frames"
        steps = [(b - a) % 16 for a, b in zip(counters, counters[1:])]
        assert steps.count(1) >= len(steps) - 1, counters


def test_many_frames_in_order(server):
    with open_bus(server) as a, open_bus(server) as b:
        for i in range(200):
            a.send(can.Message(arbitration_id=0x500, data=i.to_bytes(2, "little"), is_extended_id=False))
        seen = []
        end = time.monotonic() + RECV_TIMEOUT_S
        while len(seen) < 200 and time.monotonic() < end:
            msg = b.recv(timeout=0.1)
            if msg is not None and msg.arbitration_id == 0x500:
                seen.append(int.from_bytes(bytes(msg.data), "little"))
        assert seen == list(range(200))


def test_reconnect_many_times(server):
    # Each handshake must see exactly one `< ok >` per recv, even while the
    # gyro streams at 100 Hz.
    for _ in range(10):
        with open_bus(server) as bus:
            recv_id(bus, 0x120)
