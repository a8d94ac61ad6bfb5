"""Interop test of `excavlog view --save` (issue 5, item 2): the `.rrd` is read back by the
Rerun SDK of the same version (`rerun-sdk==0.36.3`): `rerun rrd verify` accepts it, the
recording holds every run under its own entity path with the issue's series on the
`tick`, `time` and `log_time` timelines and the values of the log, and a blueprint is
stored beside it.

Needs: pip install rerun-sdk==0.36.3 mcap mcap-protobuf-support pytest
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from analysis_helpers import can_log, read_ticks, run, sim

rr = pytest.importorskip("rerun")
experimental = pytest.importorskip("rerun.experimental")

ENV = dict(os.environ, RERUN_ANALYTICS="0")

SERIES = [
    "angle/p", "angle/p_d", "velocity/v", "input/u", "sigma/sigma", "force/f",
    "force/f_lo", "force/f_hi", "predictor/p_hat", "predictor/p_realised",
    "recorder/lateness", "phase/state",
]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    assert rr.__version__ == "0.36.3", rr.__version__
    d = tmp_path_factory.mktemp("rrd")
    logs = [sim(d / "trial-sim.mcap", td_hat=0.3), sim(d / "cf-td150.mcap", td_hat=0.15),
            can_log(d / "trial-can.mcap")]
    out = d / "out.rrd"
    r = run("view", *logs, "--save", out)
    assert out.exists(), r.stderr
    return logs, out


def test_rerun_cli_verifies_the_file(recording):
    _, out = recording
    # The CLI rerun-sdk installs next to this interpreter (pyenv shims may lag behind).
    beside = Path(sys.executable).parent / "rerun"
    exe = str(beside) if beside.exists() else shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun CLI of rerun-sdk is not on PATH")
    r = subprocess.run([exe, "rrd", "verify", str(out)], capture_output=True, text=True, env=ENV)
    assert r.returncode == 0, r.stdout + r.stderr


def chunks_by_entity(out):
    reader = experimental.RrdReader(str(out))
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1, "a blueprint is stored with the recording"
    by = {}
    for c in reader.store().stream():
        by.setdefault(str(c.entity_path), []).append(c)
    return by


def test_every_run_has_its_series_and_values(recording):
    logs, out = recording
    by = chunks_by_entity(out)
    for log in logs:
        rid = log.stem
        for s in SERIES:
            assert f"/{rid}/{s}" in by, f"missing /{rid}/{s}"
        temporal = [c for c in by[f"/{rid}/velocity/v"] if not c.is_static]
        rb = temporal[0].to_record_batch()
        names = rb.schema.names
        assert {"tick", "time", "log_time"} <= set(names), names
        ref = read_ticks(log)
        assert rb.num_rows == len(ref)
        ticks = rb.column(names.index("tick")).to_pylist()
        vals = [x[0] for x in rb.column(names.index("Scalars:scalars")).to_pylist()]
        got = dict(zip(ticks, vals))
        for lt, m in ref[::37]:
            assert got[m.tick] == m.v
    # The run's identity as the dataset names it (file, content run id, SHA-256).
    doc = [c for c in by["/trial-sim/run"]][0].to_record_batch()
    text = str(doc.column(doc.schema.names.index("TextDocument:text")).to_pylist())
    assert str(logs[0]) in text and "run_id: " in text and "sha256: " in text, text
    # Phase plane with the switching line, CAN rates and faults of the recorder-like log.
    assert "/trial-sim/phase/switching_line" in by
    assert "/trial-sim/phase/trajectory" in by
    assert any(e.startswith("/trial-can/can/rx_120") for e in by)
    assert any(e.startswith("/trial-can/can/tx_200") for e in by)
    assert "/trial-can/faults" in by
    assert "/trial-can/recorder/dropped" in by


def test_can_rate_is_the_gyro_rate(recording):
    _, out = recording
    by = chunks_by_entity(out)
    c = [c for c in by["/trial-can/can/rx_120"] if not c.is_static][0]
    rb = c.to_record_batch()
    rates = [x[0] for x in rb.column(rb.schema.names.index("Scalars:scalars")).to_pylist()]
    # one gyro frame per 10 ms tick: 100 Hz over every full 1 s window
    assert rates and all(abs(r - 100.0) <= 1.0 for r in rates), rates[:10]


def test_bad_input_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "cut.mcap"
    good = sim(tmp_path / "ok.mcap", duration=1.0)
    bad.write_bytes(good.read_bytes()[:5000])
    out = tmp_path / "x.rrd"
    r = run("view", good, bad, "--save", out, check=False)
    assert r.returncode == 2
    assert str(bad) in r.stderr and "panicked" not in r.stderr
    assert not out.exists()


def test_view_replay_adds_the_replayed_baseline_run(tmp_path):
    """`view --replay`: each run's replayed baseline is a run of its own in the recording
    (`/<run>-replayed/...`), with the same ticks as the recorded run."""
    log = tmp_path / "comp.mcap"
    run("sim", "--machine", "swing-compressible", "--duration", "4", "--out", log)
    out = tmp_path / "replay.rrd"
    r = run("view", log, "--replay", "--save", out)
    assert "replayed baseline on paper-swing" in r.stderr, r.stderr
    by = chunks_by_entity(out)
    for rid in ("comp", "comp-replayed"):
        for s in ("angle/p", "velocity/v", "input/u", "sigma/sigma"):
            assert f"/{rid}/{s}" in by, f"missing /{rid}/{s}"
    rows = lambda rid: sum(c.to_record_batch().num_rows
                           for c in by[f"/{rid}/velocity/v"] if not c.is_static)
    assert rows("comp") == rows("comp-replayed") == len(read_ticks(log))
