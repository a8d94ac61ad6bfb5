"""The DBC codec (the `can` crate, through `excavlog dbc decode|encode`) against cantools.

DBCs are generated with cantools' own API (every signal kind: Intel and Motorola, signed,
unsigned, float32/float64, scaled and offset, value tables, simple multiplexing, and
extended multiplexing: a multiplexor that is itself multiplexed, multiplexer id lists
that become SG_MUL_VAL_ ranges), written as DBC text by cantools and read back by both
tools. Random payloads (with valid multiplexor values) are then decoded by both:

* every signal cantools decodes, and only those, is decoded by excavlog, with the same
  physical value (bit for bit), the same raw integer and the same VAL_ label;
* encoding cantools' decoded values with excavlog gives the bytes cantools encodes, and
  decoding those gives the values back (round trip).

Some DBCs are written in Windows-1252 (non-ASCII units and comments), as cantools reads
DBC files by default. Uses `target/release/excavlog` or `$EXCAVLOG_BIN`.
"""

import json
import math
import os
import random
import struct
import subprocess
from pathlib import Path

import pytest

cantools = pytest.importorskip("cantools")
from cantools.database import Database, Message, Signal  # noqa: E402
from cantools.database.conversion import BaseConversion  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BIN = os.environ.get("EXCAVLOG_BIN", str(ROOT / "target" / "release" / "excavlog"))

N_DBCS = int(os.environ.get("DBC_CASES", "100"))
FRAMES_PER_MESSAGE = 25


class Layout:
    """Free bits of a payload; places Intel and Motorola signals without overlap."""

    def __init__(self, size):
        self.size = size
        self.used = set()

    @staticmethod
    def bits(start, length, order):
        """Physical bit ids (byte * 8 + bit) a signal occupies, or None if it does not fit."""
        out = []
        if order == "little_endian":
            out = list(range(start, start + length))
        else:
            q = (start // 8) * 8 + (7 - start % 8)  # MSB, counted MSB first
            for k in range(q, q + length):
                out.append((k // 8) * 8 + (7 - k % 8))
        return out

    def place(self, rng, length, order, tries=200):
        for _ in range(tries):
            start = rng.randrange(self.size * 8)
            b = self.bits(start, length, order)
            if max(b) >= self.size * 8 or (order == "big_endian" and
                                            (start // 8) * 8 + (7 - start % 8) + length > self.size * 8):
                continue
            if self.used.isdisjoint(b):
                self.used.update(b)
                return start
        return None


def scaling(rng, is_float=False):
    choice = rng.randrange(5)
    if choice == 0:
        return 1, 0
    if choice == 1:
        return rng.choice([0.5, 0.1, 0.01, 1e-3, 0.25, 2, 10]), rng.choice([0, -40, 100, 0.5])
    if choice == 2:
        return rng.uniform(-5, 5) or 1.0, rng.uniform(-1000, 1000)
    if choice == 3:
        return rng.choice([1e-6, 3.0517578125e-05, 1 / 32767]), 0
    return -rng.choice([1, 0.5, 0.125]), rng.uniform(-10, 10)


def make_signal(rng, layout, name, **mux):
    kind = rng.choice(["u", "u", "s", "s", "f32", "f64"])
    order = rng.choice(["little_endian", "big_endian"])
    if kind == "f32":
        length = 32
    elif kind == "f64":
        length = 64
    else:
        length = rng.choice([1, 2, 3, 4, 7, 8, 11, 12, 16, 17, 24, 31, 32, 33, 48, 63, 64])
    start = layout.place(rng, length, order)
    if start is None:
        return None
    scale, offset = scaling(rng)
    choices = None
    if kind == "u" and length <= 8 and rng.random() < 0.5:
        choices = {v: f"V{v}_{rng.randrange(99)}" for v in rng.sample(range(1 << length), min(3, 1 << length))}
        scale, offset = 1, 0
    conv = BaseConversion.factory(scale=scale, offset=offset, choices=choices,
                                  is_float=kind.startswith("f"))
    unit = rng.choice(["", "rad/s", "m", "°C", "µs"])
    return Signal(name, start, length, byte_order=order, is_signed=(kind == "s"),
                  conversion=conv, unit=unit, **mux)


def make_mux(layout, rng, name, ids_needed, **mux):
    length = max(2, (max(ids_needed)).bit_length())
    order = rng.choice(["little_endian", "big_endian"])
    start = layout.place(rng, length, order)
    if start is None:
        return None
    return Signal(name, start, length, byte_order=order, is_multiplexer=True, **mux)


def make_message(rng, frame_id, name, extended):
    size = rng.choice([8, 8, 8, 4, 16, 64])
    layout = Layout(size)
    signals = []
    n = 0

    def add(sig):
        nonlocal n
        if sig is not None:
            signals.append(sig)
        n += 1

    for _ in range(rng.randrange(1, 5)):
        add(make_signal(rng, layout, f"S{n}"))
    style = rng.choice(["plain", "simple", "extended"])
    if style != "plain":
        mux = make_mux(layout, rng, "MUX", [7])
        if mux is not None:
            signals.append(mux)
            for v in range(3):
                ids = [v] if style == "simple" else rng.choice([[v], [v, v + 3], [v, v + 1, 6]])
                add(make_signal(rng, layout, f"X{n}", multiplexer_ids=ids, multiplexer_signal="MUX"))
            if style == "extended":
                mux2 = make_mux(layout, rng, "MUX2", [5], multiplexer_ids=[4],
                                multiplexer_signal="MUX")
                if mux2 is not None:
                    signals.append(mux2)
                    for v in range(3):
                        add(make_signal(rng, layout, f"Y{n}", multiplexer_ids=rng.choice([[v], [v, 5]]),
                                        multiplexer_signal="MUX2"))
    return Message(frame_id, name, size, signals, is_extended_frame=extended, is_fd=size > 8)


def make_db(rng):
    msgs = []
    ids = set()
    for k in range(rng.randrange(1, 4)):
        extended = rng.random() < 0.4
        while True:
            fid = rng.randrange(1 << 29) if extended else rng.randrange(1 << 11)
            if (fid, extended) not in ids:
                ids.add((fid, extended))
                break
        msgs.append(make_message(rng, fid, f"Msg{k}", extended))
    return Database(messages=msgs)


def random_raw(rng, sig):
    if sig.is_float:
        if sig.length == 32:
            return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]
        return rng.uniform(-1e12, 1e12)
    if sig.is_signed:
        return rng.randrange(-(1 << (sig.length - 1)), 1 << (sig.length - 1))
    return rng.randrange(1 << sig.length)


def children_ids(msg, mux):
    """The multiplexor values the children of `mux` are present for."""
    return sorted({i for c in msg.signals if c.multiplexer_signal == mux for i in c.multiplexer_ids})


def payload(rng, msg):
    """Random raw values for one random branch of the multiplexing tree, encoded by cantools
    (unused bits random through padding), so cantools can decode it."""
    raw = {}
    for s in msg.signals:
        if s.multiplexer_signal is None:
            if s.is_multiplexer:
                ids = children_ids(msg, s.name)
                raw[s.name] = rng.choice(ids) if ids else 0
            else:
                raw[s.name] = random_raw(rng, s)
    changed = True
    while changed:
        changed = False
        for s in msg.signals:
            if s.name in raw or s.multiplexer_signal not in raw:
                continue
            if raw[s.multiplexer_signal] not in s.multiplexer_ids:
                continue
            ids = children_ids(msg, s.name)
            raw[s.name] = (rng.choice(ids) if ids else 0) if s.is_multiplexer else random_raw(rng, s)
            changed = True
    return bytes(msg.encode(raw, scaling=False, padding=rng.random() < 0.5, strict=False))


def fmt_id(msg):
    return f"{msg.frame_id:08X}" if msg.is_extended_frame else f"{msg.frame_id:03X}"


def candump_line(msg, data):
    sep = "##0" if len(data) > 8 else "#"
    return f"(0.000000) can0 {fmt_id(msg)}{sep}{data.hex().upper()}"


def excavlog(*args, input_text=None):
    r = subprocess.run([BIN, *args], capture_output=True, text=True, input=input_text)
    assert r.returncode == 0, f"excavlog {' '.join(args)}: {r.stderr}"
    return r.stdout


def as_float(v):
    if isinstance(v, str):
        return float(v)
    return float(v)


def same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.fixture(scope="module")
def binary():
    if not Path(BIN).exists():
        pytest.skip(f"{BIN} not built (cargo build --release)")
    return BIN


@pytest.mark.parametrize("seed", range(N_DBCS))
def test_decode_and_encode_match_cantools(binary, tmp_path, seed):
    rng = random.Random(1000 + seed)
    db = make_db(rng)
    text = db.as_dbc_string()
    # What users have: the DBC text, read back by cantools.
    ref = cantools.database.load_string(text, "dbc")
    dbc = tmp_path / "gen.dbc"
    if seed % 3 == 0:
        text = text.replace('VERSION ""', 'VERSION "Température ±"', 1)
        dbc.write_bytes(text.encode("cp1252"))
        ref = cantools.database.load_file(str(dbc), encoding="cp1252")
    else:
        dbc.write_text(text, encoding="utf-8")

    lines, expect = [], []
    for msg in ref.messages:
        for _ in range(FRAMES_PER_MESSAGE):
            data = payload(rng, msg)
            lines.append(candump_line(msg, data))
            expect.append((msg, data))
    frames = tmp_path / "frames.log"
    frames.write_text("\n".join(lines) + "\n")
    got = [json.loads(x) for x in excavlog("dbc", "decode", "--dbc", str(dbc), str(frames)).splitlines()]
    assert len(got) == len(expect)

    encode_lines = []
    for (msg, data), g in zip(expect, got):
        assert g.get("error") is None, g
        assert g["message"] == msg.name
        phys = msg.decode(data, decode_choices=False)
        raw = msg.decode(data, scaling=False, decode_choices=False)
        named = msg.decode(data, decode_choices=True)
        ctx = f"seed {seed} {msg.name} {data.hex()}"
        assert set(g["signals"]) == set(phys), ctx
        for name, v in phys.items():
            sig = msg.get_signal_by_name(name)
            assert same(as_float(g["signals"][name]), float(v)), f"{ctx} {name}: {g['signals'][name]} vs {v}"
            if not sig.is_float:
                assert int(g["raw"][name]) == raw[name], f"{ctx} {name}"
            label = named[name].name if hasattr(named[name], "name") else None
            assert g["labels"].get(name) == label, f"{ctx} {name}"
        encode_lines.append(json.dumps({"message": msg.name,
                                        "signals": {k: repr(float(v)) for k, v in phys.items()}}))

    # Encode: excavlog's bytes are cantools' bytes (unused bits 0), and decode back.
    vals = tmp_path / "values.jsonl"
    vals.write_text("\n".join(encode_lines) + "\n")
    out = excavlog("dbc", "encode", "--dbc", str(dbc), str(vals)).splitlines()
    assert len(out) == len(expect)
    for (msg, data), line in zip(expect, out):
        # The same inputs to both encoders: the values as floats (excavlog's API is f64;
        # an integer above 2^53 is the float nearest to it for both).
        phys = {k: float(v) for k, v in msg.decode(data, decode_choices=False).items()}
        want = bytes(msg.encode(phys, padding=False, strict=False))
        hexdata = line.split("#", 1)[1].lstrip("#")
        if line.split("#", 1)[1].startswith("#"):
            hexdata = hexdata[1:]
        assert bytes.fromhex(hexdata) == want, f"seed {seed} {msg.name}: {hexdata} vs {want.hex()}"
        back = msg.decode(bytes.fromhex(hexdata), decode_choices=False)
        for k, v in phys.items():
            b = float(back[k])
            assert same(b, v) or math.isclose(b, v, rel_tol=2**-52), f"seed {seed} {msg.name} {k}"


def test_case_count_is_meaningful():
    """The differential run covers enough frames to mean something."""
    assert N_DBCS * FRAMES_PER_MESSAGE >= 500
