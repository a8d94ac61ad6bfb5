"""candump files through `excavlog import-candump` then `export-candump`, against
python-can 4.6's `CanutilsLogWriter` / `CanutilsLogReader` and the forms can-utils'
`lib.h` documents.

* A file python-can writes (every frame kind it has: classic standard/extended, remote,
  CAN FD with BRS/ESI, error frames, FD error frames, received and sent, several
  interfaces) comes back from import + export as the same frames for python-can's
  reader: IDs, data, DLC, flags, interface, direction, microsecond timestamps.
* Each line form of `lib.h` (raw DLC `_E`, `R8_9`, `R7`, lower case `r`, dotted data, FD
  flags, error frames with CAN_ERR_FLAG) imports, and exports in candump's canonical form,
  keeping the remote DLC and the raw DLC.

Uses `target/release/excavlog` or `$EXCAVLOG_BIN`.
"""

import os
import random
import subprocess
from pathlib import Path

import pytest

can = pytest.importorskip("can")

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("EXCAVLOG_BIN", str(ROOT / "target" / "release" / "excavlog"))


@pytest.fixture(scope="module")
def binary():
    if not Path(BIN).exists():
        pytest.skip(f"{BIN} not built (cargo build --release)")
    return BIN


def round_trip(tmp_path, text, name="in.log"):
    src = tmp_path / name
    src.write_text(text)
    mcap = tmp_path / "x.mcap"
    back = tmp_path / "back.log"
    for args in (["import-candump", str(src), str(mcap)],
                 ["export-candump", "--direction", str(mcap), str(back)]):
        r = subprocess.run([BIN, *args], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    return back


def read(path):
    with can.CanutilsLogReader(str(path)) as r:
        return list(r)


def fields(m):
    if m.is_error_frame:
        # python-can's reader keeps only this of an error frame.
        return ("error", round(m.timestamp * 1e6))
    return (round(m.timestamp * 1e6), m.channel, m.arbitration_id, m.is_extended_id,
            m.is_remote_frame, m.is_fd, m.bitrate_switch, m.error_state_indicator,
            m.dlc, bytes(m.data or b""), m.is_rx)


def python_can_messages(rng, n=400):
    t = 1_700_000_000.0
    out = []
    for i in range(n):
        t += rng.randrange(1, 5000) / 1e6
        kind = rng.choice(["std", "ext", "remote", "fd", "error", "fd_error"])
        extended = kind != "std" and rng.random() < 0.5
        aid = rng.randrange(1 << 29) if extended else rng.randrange(1 << 11)
        chan = rng.choice(["can0", "vcan1", "can2"])
        kw = dict(timestamp=round(t, 6), channel=chan, is_rx=rng.random() < 0.7)
        if kind in ("std", "ext"):
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            m = can.Message(arbitration_id=aid, is_extended_id=extended, data=data, **kw)
        elif kind == "remote":
            m = can.Message(arbitration_id=aid, is_extended_id=extended, is_remote_frame=True,
                            dlc=0, **kw)
        elif kind == "fd":
            n_ = rng.choice([0, 1, 5, 8, 12, 16, 20, 24, 32, 48, 64])
            data = bytes(rng.randrange(256) for _ in range(n_))
            m = can.Message(arbitration_id=aid, is_extended_id=extended, is_fd=True,
                            bitrate_switch=rng.random() < 0.5,
                            error_state_indicator=rng.random() < 0.5, data=data, **kw)
        else:
            m = can.Message(is_error_frame=True, is_fd=(kind == "fd_error"), **kw)
        out.append(m)
    return out


def test_python_can_files_round_trip(binary, tmp_path):
    rng = random.Random(8)
    msgs = python_can_messages(rng)
    src = tmp_path / "pc.log"
    with can.CanutilsLogWriter(str(src)) as w:
        for m in msgs:
            w.on_message_received(m)
    text = src.read_text()
    assert " R\n" in text and " T\n" in text and "##" in text and "20000080##0" in text
    back = round_trip(tmp_path, text)
    want = [fields(m) for m in read(src)]
    got = [fields(m) for m in read(back)]
    assert len(got) == len(want) == len(msgs)
    for i, (g, w) in enumerate(zip(got, want)):
        assert g == w, f"frame {i}: {g} vs {w}"


LIB_H = [
    # (line as written, canonical candump line excavlog writes back)
    ("123#", "123#"),
    ("12345678#", "12345678#"),
    ("123#R", "123#R"),
    ("123#R0", "123#R"),
    ("123#R7", "123#R7"),
    ("123#R8_9", "123#R8_9"),
    ("7A1#r", "7A1#R"),
    ("123#00", "123#00"),
    ("123#1122334455667788", "123#1122334455667788"),
    ("123#1122334455667788_E", "123#1122334455667788_E"),
    ("123#11.22.33.44.55.66.77.88", "123#1122334455667788"),
    ("123#11.2233.44556677.88", "123#1122334455667788"),
    ("32345678#112233", "32345678#112233"),
    ("123##0112233", "123##0112233"),
    ("123##1112233", "123##1112233"),
    ("123##2112233", "123##2112233"),
    ("123##3", "123##3"),
    ("20000080##0", "20000080#"),
    ("1ABCDEF0#DEADBEEF", "1ABCDEF0#DEADBEEF"),
]


def test_lib_h_forms_round_trip(binary, tmp_path):
    lines = []
    for i, (frame, _) in enumerate(LIB_H):
        suffix = ["", " R", " T"][i % 3]
        lines.append(f"({1700000000 + i}.{i:06d}) can{i % 3} {frame}{suffix}")
    back = round_trip(tmp_path, "\n".join(lines) + "\n").read_text().splitlines()
    assert len(back) == len(LIB_H)
    for i, ((frame, canon), line) in enumerate(zip(LIB_H, back)):
        suffix = " T" if i % 3 == 2 else " R"
        assert line == f"({1700000000 + i}.{i:06d}) can{i % 3} {canon}{suffix}", frame
    # python-can reads what excavlog writes, for the forms python-can knows.
    for line, (frame, canon) in zip(back, LIB_H):
        if "_" in canon:
            continue
        p = tmp_path / "one.log"
        p.write_text(line + "\n")
        (m,) = read(p)
        if "R" in canon.split("#", 1)[1] and not canon.startswith("2"):
            assert m.is_remote_frame and m.dlc == int(canon.split("#R")[1] or "0")


def test_errors_name_the_line(binary, tmp_path):
    src = tmp_path / "bad.log"
    src.write_text("(1.000000) can0 123#00 R\n(2.000000) can0 123#R9\n")
    r = subprocess.run([BIN, "import-candump", str(src), str(tmp_path / "x.mcap")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "line 2" in r.stderr and "123#R9" in r.stderr, r.stderr
