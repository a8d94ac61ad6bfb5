"""Interop test of `excavlog export` (issue 5, item 1): the Parquet dataset reads as one
dataset in pyarrow and DuckDB, with the log's values, units in the Arrow field metadata,
run metadata in the files' key-value metadata, and SPEC §7 scores in the `runs` table.

Needs: pip install pyarrow duckdb mcap mcap-protobuf-support pytest
"""

import json

import pytest

from analysis_helpers import can_log, read_ticks, run, sim

pa = pytest.importorskip("pyarrow")
ds = pytest.importorskip("pyarrow.dataset")
pq = pytest.importorskip("pyarrow.parquet")
duckdb = pytest.importorskip("duckdb")


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    logs = [
        sim(d / "ext-td300.mcap", td_hat=0.3),
        sim(d / "ext-td150.mcap", td_hat=0.15),
        can_log(d / "trial-7.mcap"),
    ]
    out = d / "dataset"
    r = run("export", *logs, "--parquet", out)
    assert "3 runs exported" in r.stdout, r.stdout + r.stderr
    return logs, out


def ids_by_stem(out):
    """{source file stem: run id}, read from the `runs` files' key-value metadata."""
    ids = {}
    for f in (out / "runs").glob("run_id=*/part-0.parquet"):
        kv = pq.read_metadata(f).metadata
        stem = kv[b"excavlog.source_file"].decode().rsplit("/", 1)[-1].removesuffix(".mcap")
        assert f.parent.name == "run_id=" + kv[b"excavlog.run_id"].decode()
        ids[stem] = kv[b"excavlog.run_id"].decode()
    return ids


def test_ticks_read_as_one_dataset_with_the_logs_values(campaign):
    logs, out = campaign
    t = ds.dataset(out / "ticks", format="parquet", partitioning="hive").to_table()
    ids = ids_by_stem(out)
    assert set(ids) == {"ext-td300", "ext-td150", "trial-7"}
    assert set(t.column("run_id").to_pylist()) == set(ids.values())
    for log in logs:
        rid = ids[log.stem]
        mine = t.filter(pa.compute.equal(t.column("run_id"), rid)).sort_by("tick")
        ref = read_ticks(log)
        assert mine.num_rows == len(ref)
        for i in range(0, len(ref), 41):
            lt, m = ref[i]
            row = {k: mine.column(k)[i].as_py() for k in ("log_time_ns", "tick", "p", "v", "u", "f_lo", "sigma")}
            assert row["log_time_ns"] == lt
            assert row["tick"] == m.tick
            for k in ("p", "v", "u", "f_lo", "sigma"):
                assert row[k] == getattr(m, k), (rid, i, k)


def test_units_and_run_metadata(campaign):
    _, out = campaign
    rid = ids_by_stem(out)["ext-td300"]
    f = out / "ticks" / f"run_id={rid}" / "part-0.parquet"
    schema = pq.read_schema(f)
    unit = lambda c: schema.field(c).metadata[b"unit"].decode()
    assert unit("p") == "rad" and unit("v") == "rad/s" and unit("f") == "N m" and unit("t") == "s"
    # Unit and description of a protobuf field come from its .proto comment.
    desc = lambda c: schema.field(c).metadata[b"description"].decode()
    assert unit("sigma") == "rad" and desc("sigma").startswith("Switching function sigma = p - p_d + H v")
    assert b"unit" not in schema.field("enabled").metadata
    kv = pq.read_metadata(f).metadata
    assert kv[b"excavlog.run_id"] == rid.encode()
    assert len(kv[b"excavlog.content_sha256"]) == 64
    assert kv[b"kind"] == b"sim"
    controller = json.loads(kv[b"controller"])
    assert controller["params"]["td_hat"] == 0.3
    assert b"scenario" in kv and b"plant" in kv and b"schema_version" in kv


def test_duckdb_reads_the_campaign_and_scores_match_score_json(campaign):
    logs, out = campaign
    ids = ids_by_stem(out)
    stem_of = {v: k for k, v in ids.items()}
    con = duckdb.connect()
    counts = dict(con.execute(
        f"SELECT run_id, count(*) FROM read_parquet('{out}/ticks/*/*.parquet', hive_partitioning=true) GROUP BY run_id"
    ).fetchall())
    assert counts[ids["ext-td300"]] == len(read_ticks(logs[0]))
    runs = con.execute(
        f"SELECT run_id, kind, td_hat, sigma_rms, t_reach, pred_rmse, n_ticks FROM read_parquet('{out}/runs/*/*.parquet', hive_partitioning=true) ORDER BY run_id"
    ).fetchall()
    assert sorted(r[0] for r in runs) == sorted(ids.values())
    scores = json.loads(run("score", "--json", *logs).stdout)
    by_file = {s["file"].rsplit("/", 1)[-1].removesuffix(".mcap"): s for s in scores if s.get("segment", 0) == 0}
    for rid, kind, td_hat, sigma_rms, t_reach, pred_rmse, n_ticks in runs:
        ref = by_file[stem_of[rid]]
        assert sigma_rms == pytest.approx(ref["sigma_rms"], rel=1e-12, abs=1e-15)
        assert t_reach == pytest.approx(ref["t_reach"], rel=1e-12)
        assert pred_rmse == pytest.approx(ref["pred_rmse"], rel=1e-12)
    assert dict((r[0], r[1]) for r in runs)[ids["trial-7"]] == "record"
    # A join across tables: ticks per run against the runs table.
    bad = con.execute(
        f"""SELECT r.run_id FROM read_parquet('{out}/runs/*/*.parquet', hive_partitioning=true) r
            JOIN (SELECT run_id, count(*) n FROM read_parquet('{out}/ticks/*/*.parquet', hive_partitioning=true) GROUP BY run_id) t
            USING (run_id) WHERE r.n_ticks <> t.n"""
    ).fetchall()
    assert bad == []


def test_can_tables_decode_through_the_attached_dbc(campaign):
    logs, out = campaign
    t7 = ids_by_stem(out)["trial-7"]
    con = duckdb.connect()
    frames = con.execute(
        f"SELECT direction, id, message, count(*) FROM read_parquet('{out}/can_frames/*/*.parquet', hive_partitioning=true) WHERE run_id='{t7}' GROUP BY ALL ORDER BY ALL"
    ).fetchall()
    n = len(read_ticks(logs[2]))
    assert frames == [("rx", 0x120, "SwingGyro", n), ("tx", 0x200, "SpoolCommand", n)]
    # The decoded gyro yaw rate is the tick's measured velocity (CAN resolution 1e-6).
    rows = con.execute(
        f"""SELECT s.value, t.v FROM read_parquet('{out}/can_signals/*/*.parquet', hive_partitioning=true) s
            JOIN read_parquet('{out}/ticks/*/*.parquet', hive_partitioning=true) t
              ON s.run_id = t.run_id AND s.log_time_ns = t.log_time_ns - 1000000
            WHERE s.run_id = '{t7}' AND s.signal = 'YawRate'"""
    ).fetchall()
    assert len(rows) == n
    assert max(abs(a - b) for a, b in rows) <= 0.6e-6
    unit = con.execute(
        f"SELECT DISTINCT unit FROM read_parquet('{out}/can_signals/*/*.parquet', hive_partitioning=true) WHERE signal='YawRate'"
    ).fetchall()
    assert unit == [("rad/s",)]
    md = con.execute(
        f"SELECT metadata['machine'], metadata['trial'] FROM read_parquet('{out}/runs/*/*.parquet', hive_partitioning=true) WHERE run_id='{t7}'"
    ).fetchall()
    assert md[0] in [("test-bench", "T-042"), (["test-bench"], ["T-042"])]


def test_bad_input_is_named_and_exits_2(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    good = sim(tmp_path / "good.mcap", duration=1.0)
    out = tmp_path / "ds"
    r = run("export", good, junk, "--parquet", out, check=False)
    assert r.returncode == 2
    assert str(junk) in r.stderr and "not an MCAP file" in r.stderr
    assert "panicked" not in r.stderr
    # The good log is still exported, nothing half-written is visible.
    (rid,) = ids_by_stem(out).values()
    assert (out / "ticks" / f"run_id={rid}" / "part-0.parquet").exists()
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]


def test_a_recorder_log_exports_its_can_signals(tmp_path):
    """A log written by the recorder daemon itself (`excavlog record --bus sim --fast`),
    when this build has the recorder: CAN signals decode through the DBC it attached."""
    if run("record", "--help", check=False).returncode != 0:
        pytest.skip("this build has no `excavlog record`")
    rec = tmp_path / "rec"
    run("record", "--bus", "sim", "--fast", "--duration", "3", "--out", rec)
    logs = sorted(rec.glob("*.mcap"))
    assert logs, "the recorder wrote no log"
    out = tmp_path / "ds"
    run("export", *logs, "--parquet", out)
    con = duckdb.connect()
    rid = ids_by_stem(out)[logs[0].stem]
    frames = dict(con.execute(
        f"SELECT direction || ':' || message, count(*) FROM read_parquet('{out}/can_frames/*/*.parquet', hive_partitioning=true) WHERE run_id='{rid}' GROUP BY ALL"
    ).fetchall())
    assert frames.get("rx:SwingGyro", 0) > 100 and frames.get("tx:SpoolCommand", 0) > 100, frames
    yaw = con.execute(
        f"SELECT count(*), min(unit), max(abs(value)) FROM read_parquet('{out}/can_signals/*/*.parquet', hive_partitioning=true) WHERE run_id='{rid}' AND signal='YawRate'"
    ).fetchone()
    assert yaw[0] == frames["rx:SwingGyro"] and yaw[1] == "rad/s" and 0 < yaw[2] < 4
    kind = con.execute(
        f"SELECT kind FROM read_parquet('{out}/runs/*/*.parquet', hive_partitioning=true) WHERE run_id='{rid}'"
    ).fetchone()
    assert kind == ("record",)


def test_run_ids_come_from_content_not_file_names(tmp_path):
    """Issue 13, defect 8: `a/baseline.mcap` and `b/baseline.mcap` are two runs, the same
    log exported twice is one, and logs named `001.mcap` and `1.mcap` read back as two
    string-typed runs in the README's pyarrow and DuckDB reads."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = sim(tmp_path / "a" / "baseline.mcap", td_hat=0.3, duration=1.0)
    b = sim(tmp_path / "b" / "baseline.mcap", td_hat=0.45, duration=1.0)
    out = tmp_path / "ds"
    run("export", a, "--parquet", out)
    run("export", b, "--parquet", out)
    r = run("export", a, a, "--parquet", out)
    assert "same log" in r.stderr, r.stderr
    sources = sorted(
        pq.read_metadata(f).metadata[b"excavlog.source_file"].decode()
        for f in (out / "runs").glob("run_id=*/part-0.parquet")
    )
    assert sources == sorted([str(a), str(b)])
    # Numbers as file names.
    n1 = sim(tmp_path / "001.mcap", td_hat=0.3, duration=1.0)
    n2 = sim(tmp_path / "1.mcap", td_hat=0.2, duration=1.0)
    out2 = tmp_path / "ds2"
    run("export", n1, n2, "--parquet", out2)
    t = ds.dataset(out2 / "runs", format="parquet", partitioning="hive").to_table()
    assert pa.types.is_string(t.schema.field("run_id").type) or pa.types.is_dictionary(
        t.schema.field("run_id").type
    ), t.schema
    assert t.num_rows == 2 and len(set(t.column("run_id").to_pylist())) == 2
    ticks = ds.dataset(out2 / "ticks", format="parquet", partitioning="hive").to_table()
    assert len(set(ticks.column("run_id").to_pylist())) == 2
    con = duckdb.connect()
    rows = con.execute(
        f"SELECT run_id, typeof(run_id), td_hat FROM read_parquet('{out2}/runs/*/*.parquet', hive_partitioning=true) ORDER BY td_hat"
    ).fetchall()
    assert [r[1] for r in rows] == ["VARCHAR", "VARCHAR"], rows
    assert [r[2] for r in rows] == [0.2, 0.3], rows


def test_the_runs_table_says_which_machine_a_run_was_recorded_on(tmp_path):
    """`plant_name` is the plant that models the machine (what replay runs); `machine` is
    the simulated machine itself, from the log's metadata `machine`."""
    paper = sim(tmp_path / "paper.mcap")
    comp = tmp_path / "comp.mcap"
    run("sim", "--machine", "swing-compressible", "--duration", "4", "--out", comp)
    out = tmp_path / "dataset"
    run("export", paper, comp, "--parquet", out)
    t = ds.dataset(out / "runs", format="parquet", partitioning="hive").to_table()
    by_file = {
        f.rsplit("/", 1)[-1]: (m, p)
        for f, m, p in zip(
            t.column("source_file").to_pylist(),
            t.column("machine").to_pylist(),
            t.column("plant_name").to_pylist(),
        )
    }
    assert by_file == {
        "paper.mcap": ("paper-swing", "paper-swing"),
        "comp.mcap": ("swing-compressible", "paper-swing"),
    }
    desc = t.schema.field("machine").metadata[b"description"].decode()
    assert "metadata `machine`" in desc
