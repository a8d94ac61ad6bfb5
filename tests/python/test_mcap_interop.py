"""Interop test: an excavlog log decodes with the stock Python MCAP libraries alone.

This is the promise of the format: `mcap` + `mcap-protobuf-support` (and so Foxglove)
read every channel of a log with no excavlog code, using only the protobuf schemas
embedded in the file.

The log comes from the environment variable EXCAVLOG_MCAP when it is set (any excavlog
log: only the format is checked, plus the sample's values if it is the sample), else it is
generated with `cargo run --release -p schema --example write_sample -- OUT.mcap`, whose
values are checked exactly (keep them in step with schema/examples/write_sample.rs).

Run: pip install mcap mcap-protobuf-support pytest && pytest tests/python
"""

import json
import math
import os
import subprocess
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

REPO = Path(__file__).resolve().parents[2]

CHANNELS = {
    "/controller/tick": "excavlog.v1.Tick",
    "/plant/state": "excavlog.v1.PlantState",
    "/setpoint": "excavlog.v1.Setpoint",
    "/fault": "excavlog.v1.Fault",
    "/can/rx": "excavlog.v1.CanFrame",
    "/can/tx": "excavlog.v1.CanFrame",
    "/recorder/status": "excavlog.v1.RecorderStatus",
    "/operator/event": "excavlog.v1.OperatorEvent",
}

TICKS = 50
PERIOD_NS = 10_000_000


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    env = os.environ.get("EXCAVLOG_MCAP")
    if env:
        return Path(env)
    out = tmp_path_factory.mktemp("interop") / "sample.mcap"
    built = REPO / "target" / "release" / "examples" / "write_sample"
    cmd = [str(built)] if built.exists() else [
        "cargo", "run", "--release", "--quiet", "-p", "schema", "--example", "write_sample", "--"]
    subprocess.run(
        [*cmd, str(out)],
        cwd=REPO,
        check=True,
    )
    assert out.exists(), "write_sample did not produce its output"
    assert not Path(str(out) + ".partial").exists(), "partial file left behind"
    return out


@pytest.fixture(scope="module")
def decoded(log_path):
    """topic -> [(log_time, decoded message)], plus the reader's summary."""
    by_topic = defaultdict(list)
    schemas = {}
    with open(log_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        header = reader.get_header()
        for schema, channel, message, proto in reader.iter_decoded_messages():
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            by_topic[channel.topic].append((message.log_time, proto))
    with open(log_path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    return {
        "by_topic": by_topic,
        "schemas": schemas,
        "summary": summary,
        "header": header,
        "metadata": metadata,
        "attachments": attachments,
    }


def is_sample(decoded):
    return decoded["metadata"].get("excavlog", {}).get("sample") == "write_sample"


def test_header_and_metadata(decoded):
    assert decoded["header"].library.startswith("excavlog ")
    assert decoded["header"].profile == ""
    meta = decoded["metadata"]["excavlog"]
    # Version 2 (issue 8): frame records keep a remote frame's DLC and their interface.
    assert meta["schema_version"] == "2"
    assert meta["software_version"]
    assert meta.get("kind") in {"sim", "record", "replay"}
    for key in ("controller", "plant", "scenario"):
        if key in meta:
            json.loads(meta[key])


def test_every_channel_declared_with_protobuf_schema(decoded):
    channels = {c.topic: c for c in decoded["summary"].channels.values()}
    schemas = decoded["summary"].schemas
    for topic, name in CHANNELS.items():
        assert topic in channels, f"channel {topic} missing"
        ch = channels[topic]
        assert ch.message_encoding == "protobuf"
        assert schemas[ch.schema_id].name == name
        assert schemas[ch.schema_id].encoding == "protobuf"


def test_every_message_decodes(decoded, log_path):
    summary = decoded["summary"]
    counts = summary.statistics.channel_message_counts
    total = sum(len(v) for v in decoded["by_topic"].values())
    assert total == summary.statistics.message_count
    for ch_id, n in counts.items():
        topic = summary.channels[ch_id].topic
        assert len(decoded["by_topic"][topic]) == n, topic
    for topic, (name, enc, msg_enc) in decoded["schemas"].items():
        assert enc == "protobuf" and msg_enc == "protobuf"
        for _, proto in decoded["by_topic"][topic]:
            assert proto.DESCRIPTOR.full_name == name


def expected_tick(k):
    kf = float(k)
    p = kf / 1000.0
    v = kf / 100.0
    p_d = math.pi / 2
    overridden = k % 10 == 7
    u_ctrl = ((k % 21) - 10.0) / 10.0
    return {
        "tick": k, "t": kf * 0.01, "p": p, "v": v, "p_d": p_d,
        "u": 0.0 if overridden else u_ctrl, "u_ctrl": u_ctrl,
        "enabled": k >= 5, "overridden": overridden,
        "p_hat": p + 0.5, "v_hat": v + 0.25, "v_f": v + 0.125,
        "v_s": (p_d - p) / 1.51, "f_star": kf * 100.0,
        "f_lo": -77285.0, "f_hi": 77285.0, "f": min(max(kf * 100.0, -77285.0), 77285.0),
        "sigma": p - p_d + 1.5 * v, "sigma_hat": p + 0.5 - p_d + 1.5 * (v + 0.25),
        "fault": 1 if overridden else 0, "lateness": kf * 1e-6,
    }


def test_sample_values(decoded):
    if not is_sample(decoded):
        pytest.skip("not the write_sample log: only the format was checked")
    t = decoded["by_topic"]
    meta = decoded["metadata"]["excavlog"]
    assert meta["kind"] == "sim"
    assert json.loads(meta["controller"])["name"] == "sliding-mode"
    assert json.loads(meta["plant"])["name"] == "paper-swing"
    assert json.loads(meta["scenario"])["name"] == "write_sample"

    assert len(t["/controller/tick"]) == TICKS
    for k, (log_time, tick) in enumerate(t["/controller/tick"]):
        assert log_time == k * PERIOD_NS
        for field, want in expected_tick(k).items():
            assert getattr(tick, field) == want, (k, field)

    plant = t["/plant/state"]
    assert len(plant) == TICKS
    for k, (_, s) in enumerate(plant):
        e = expected_tick(k)
        assert (s.tick, s.t, s.x_c, s.w_c) == (k, e["t"], e["p"], e["v"])
        assert (s.x_l, s.w_l, s.x_a) == (e["p"] * 0.5, e["v"] * 0.5, e["p"] * 2.0)
        assert (s.f_act, s.u_f) == (e["f"], e["u"] * 0.5)

    rx = t["/can/rx"]
    assert len(rx) == TICKS
    for k, (log_time, fr) in enumerate(rx):
        assert fr.bus == "vcan0" and fr.id == 0x101 and not fr.extended
        assert fr.data == bytes([k, 1, 2, 3, 4, 5, 6, 7])
        assert fr.hw_timestamp_ns == 0
        assert fr.kernel_timestamp_ns == 1_700_000_000_000_000_000 + log_time
    tx = t["/can/tx"]
    assert len(tx) == TICKS
    for k, (_, fr) in enumerate(tx):
        assert fr.id == 0x18FF0201 and fr.extended
        assert fr.fd == (k % 2 == 1) and fr.brs == fr.fd and not fr.esi
        assert not fr.rtr and not fr.error
        assert fr.data == bytes([k] * (12 if k % 2 == 1 else 8))

    sp = [(lt, s.t, s.p_d, s.source) for lt, s in t["/setpoint"]]
    assert sp == [(0, 0.0, math.pi / 2, "scenario"), (30 * PERIOD_NS, 0.3, 1.0, "operator")]

    faults = t["/fault"]
    assert len(faults) == 1
    _, f = faults[0]
    # The bit value comes from the FaultFlag enum embedded in the log's own schema.
    stale = f.DESCRIPTOR.file.enum_types_by_name["FaultFlag"].values_by_name["FAULT_FLAG_GYRO_STALE"].number
    assert stale == 2
    assert (f.tick, f.code, f.latched) == (17, stale, True)
    assert f.t == 17 * 0.01 and f.cause == "gyro sample 25 ms old"

    ops = [(o.enable, o.deadman, o.p_d, o.what) for _, o in t["/operator/event"]]
    assert ops == [(True, True, math.pi / 2, "enable"), (True, False, 1.0, "deadman released")]

    st = t["/recorder/status"]
    assert [s.ticks for _, s in st] == [10, 20, 30, 40, 50]
    assert [s.deadline_misses for _, s in st] == [0, 1, 2, 3, 4]
    assert [s.faults for _, s in st] == [0, 1, 1, 1, 1]
    assert all(s.queue_depth == 3 and s.lateness_max == 2e-4 for _, s in st)
    assert all(s.bytes_written > 0 for _, s in st)

    att = decoded["attachments"]["config.toml"]
    assert att.media_type == "application/toml"
    assert att.data == b"[controller]\nH = 1.5\n"

    # Several chunks, all zstd.
    chunks = decoded["summary"].chunk_indexes
    assert len(chunks) > 2
    assert all(c.compression == "zstd" for c in chunks)
