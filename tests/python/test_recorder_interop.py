"""The recorder and the simulated machine against other tools.

* python-can 4.6 (socketcand interface) connected to `excavlog machine` sees the gyro
  frames and moves the swing by sending spool commands;
* a log's CAN frames exported by `excavlog export-candump` read back by python-can's
  candump reader, frame for frame;
* a recording killed with SIGKILL: the Python `mcap` reader gets every message of every
  complete chunk from the partial file, and exactly those are what `excavlog recover`
  keeps.

Uses the release binary `target/release/excavlog` (built by scripts/test.sh), or
`$EXCAVLOG_BIN`.
"""

import os
import signal
import struct
import subprocess
import time
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message
from mcap_protobuf.decoder import DecoderFactory

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("EXCAVLOG_BIN", str(ROOT / "target" / "release" / "excavlog"))


def crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def spool_command(u: float, enable: bool, counter: int) -> bytes:
    """SpoolCommand (0x200) as the DBC lays it out: SpoolU 0|16 signed, 1/32767;
    SpoolEnable 16|1; SpoolCounter 48|4; SpoolCrc 56|8 (CRC-8 J1850 over bytes 0-6)."""
    raw = round(u * 32767)
    b = bytearray(8)
    b[0:2] = struct.pack("<h", raw)
    b[2] = 1 if enable else 0
    b[6] = counter & 0x0F
    b[7] = crc8_j1850(bytes(b[:7]))
    return bytes(b)


def yaw_rate(data: bytes) -> float:
    raw = int.from_bytes(data[0:3], "little", signed=True)
    return raw * 1e-6


@pytest.fixture
def machine():
    proc = subprocess.Popen(
        [BIN, "machine", "--listen", "127.0.0.1:0", "--duration", "30", "--enable-at", "0"],
        stdout=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()
    addr = next(w for w in line.split() if w.startswith("127.0.0.1:"))
    host, port = addr.split(":")
    yield host, int(port)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10)


def test_python_can_sees_the_gyro_and_moves_the_swing(machine):
    host, port = machine
    bus = can.Bus(interface="socketcand", host=host, port=port, channel="can0")
    try:
        # Gyro frames arrive at 100 Hz with a valid CRC and a rolling counter.
        gyro = []
        deadline = time.time() + 5
        while len(gyro) < 20 and time.time() < deadline:
            m = bus.recv(timeout=1.0)
            if m is not None and m.arbitration_id == 0x120:
                gyro.append(bytes(m.data))
        assert len(gyro) == 20
        for d in gyro:
            assert d[7] == crc8_j1850(d[:7])
        counters = [d[6] & 0x0F for d in gyro]
        assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
        assert abs(yaw_rate(gyro[-1])) < 1e-3  # at rest

        # Command u = 0.6 for 2 s at 100 Hz: the swing accelerates.
        counter = 0
        last_rate = 0.0
        t_end = time.time() + 2.0
        next_send = time.time()
        while time.time() < t_end:
            if time.time() >= next_send:
                bus.send(can.Message(arbitration_id=0x200, is_extended_id=False,
                                     data=spool_command(0.6, True, counter)))
                counter = (counter + 1) % 16
                next_send += 0.01
            m = bus.recv(timeout=0.005)
            if m is not None and m.arbitration_id == 0x120:
                last_rate = yaw_rate(bytes(m.data))
        assert last_rate > 0.05, f"swing did not move: {last_rate} rad/s"
    finally:
        bus.shutdown()


def run(*args, **kw):
    return subprocess.run([BIN, *args], check=True, capture_output=True, text=True, **kw)


def test_candump_export_reads_back_in_python_can(tmp_path):
    run("record", "--bus", "sim", "--fast", "--duration", "1", "--out", str(tmp_path))
    log = next(tmp_path.glob("*.mcap"))
    dump = tmp_path / "frames.log"
    run("export-candump", str(log), str(dump))

    # The frames of the log, in log-time order, as the Python mcap reader decodes them.
    frames = []
    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(topics=["/can/rx", "/can/tx"]):
            frames.append((message.log_time, msg.id, bytes(msg.data)))
    frames.sort(key=lambda x: x[0])
    assert len(frames) > 200

    read = list(can.LogReader(str(dump)))
    assert len(read) == len(frames)
    for (t, fid, data), m in zip(frames, read):
        assert m.arbitration_id == fid
        assert bytes(m.data) == data
        assert abs(m.timestamp - t * 1e-9) < 1e-5
        assert m.channel == "can0"


def count_stream(path: Path) -> int:
    """Messages the Python mcap stream reader gets from a (possibly cut) file."""
    n = 0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Message):
                    n += 1
        except Exception:
            pass  # the cut: everything before it was read
    return n


def test_sigkill_partial_file_is_read_by_python_mcap_and_recovered(tmp_path):
    proc = subprocess.Popen([BIN, "record", "--bus", "sim", "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(3.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert not list(tmp_path.glob("*.mcap")), "a killed recording must not look complete"
    partial = next(tmp_path.glob("*.mcap.partial"))

    in_partial = count_stream(partial)
    assert in_partial > 500

    out = tmp_path / "recovered.mcap"
    run("recover", str(partial), str(out))
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "the recovered file is indexed"
        recovered = sum(1 for _ in reader.iter_messages())
        ticks = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/controller/tick"])]
    # Every message of every complete chunk, nothing more, nothing less.
    assert recovered == in_partial
    assert len(ticks) > 200
    assert [t.tick for t in ticks] == list(range(len(ticks)))
