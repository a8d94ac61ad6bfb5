//! Parquet export (issue 5, item 1): layout, values against the log, units, metadata,
//! CAN signals through the attached DBC; and atomic output.

mod common;

use analysis::export::{export_run, partition_file};
use analysis::load::{open_all, LoadedRun};
use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, Int64Type, UInt32Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::Path;

fn read(path: &Path) -> (RecordBatch, Vec<(String, String)>) {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let b = ParquetRecordBatchReaderBuilder::try_new(f).expect("parquet");
    let kv = b
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|v| {
            v.iter()
                .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
                .collect()
        })
        .unwrap_or_default();
    let schema = b.schema().clone();
    let batches: Vec<RecordBatch> = b
        .build()
        .expect("reader")
        .map(|r| r.expect("batch"))
        .collect();
    let batch = arrow::compute::concat_batches(&schema, &batches).expect("concat");
    (batch, kv)
}

#[test]
fn sim_and_recorder_logs_export_with_values_units_and_metadata() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = common::sim_log(dir.path(), "sim-a", 0.3, 0.3, 4.0);
    let (rec, n_rec) = common::recorder_like_log(dir.path(), "trial-1");
    let out = dir.path().join("ds");
    let (runs, errors) = open_all(&[sim.clone(), rec.clone()]);
    assert!(errors.is_empty());
    for r in &runs {
        export_run(r, &out).expect("exports");
    }
    let id_of = |p: &Path| {
        runs.iter()
            .find(|r| r.path == p)
            .map(|r| r.run_id.clone())
            .expect("run")
    };
    let (sim_id, rec_id) = (id_of(&sim), id_of(&rec));
    assert!(sim_id.starts_with("sim-a-"), "{sim_id}");
    // Ticks of the simulation: every value as in the log.
    let log = schema::Log::open(&sim).expect("log");
    let (ticks, kv) = read(&partition_file(&out, "ticks", &sim_id));
    assert_eq!(ticks.num_rows(), log.ticks().len());
    let col = |name: &str| {
        ticks
            .column_by_name(name)
            .unwrap_or_else(|| panic!("column {name}"))
            .as_primitive::<Float64Type>()
            .clone()
    };
    for (i, (lt, m)) in log.ticks().iter().enumerate().step_by(37) {
        assert_eq!(col("p").value(i).to_bits(), m.p.to_bits());
        assert_eq!(col("f_hi").value(i).to_bits(), m.f_hi.to_bits());
        assert_eq!(col("sigma_hat").value(i).to_bits(), m.sigma_hat.to_bits());
        let lts = ticks
            .column_by_name("log_time_ns")
            .expect("lt")
            .as_primitive::<Int64Type>();
        assert_eq!(lts.value(i) as u64, *lt);
    }
    let schema = ticks.schema();
    let unit = |c: &str| {
        schema
            .field_with_name(c)
            .expect("field")
            .metadata()
            .get("unit")
            .cloned()
    };
    assert_eq!(unit("p").as_deref(), Some("rad"));
    assert_eq!(unit("v").as_deref(), Some("rad/s"));
    assert_eq!(unit("f").as_deref(), Some("N m"));
    assert_eq!(unit("t").as_deref(), Some("s"));
    let kv: std::collections::HashMap<_, _> = kv.into_iter().collect();
    assert_eq!(
        kv.get("excavlog.run_id").map(String::as_str),
        Some(sim_id.as_str())
    );
    assert_eq!(kv.get("kind").map(String::as_str), Some("sim"));
    assert!(kv
        .get("controller")
        .is_some_and(|c| c.contains("\"td_hat\"")));
    assert!(
        kv.contains_key("scenario")
            && kv.contains_key("plant")
            && kv.contains_key("schema_version")
    );
    let (plant, _) = read(&partition_file(&out, "plant_state", &sim_id));
    assert_eq!(plant.num_rows(), log.plant_states().len());

    // The recorder-like log: frames, decoded signals, status, faults, runs row.
    let rlog = schema::Log::open(&rec).expect("log");
    let (frames, _) = read(&partition_file(&out, "can_frames", &rec_id));
    assert_eq!(frames.num_rows(), 2 * n_rec);
    let msg = frames
        .column_by_name("message")
        .expect("message")
        .as_string::<i32>();
    assert!((0..frames.num_rows()).all(|i| matches!(msg.value(i), "SwingGyro" | "SpoolCommand")));
    let (sig, _) = read(&partition_file(&out, "can_signals", &rec_id));
    let names = sig
        .column_by_name("signal")
        .expect("signal")
        .as_string::<i32>();
    let vals = sig
        .column_by_name("value")
        .expect("value")
        .as_primitive::<Float64Type>();
    let ids = sig
        .column_by_name("id")
        .expect("id")
        .as_primitive::<UInt32Type>();
    let yaw: Vec<f64> = (0..sig.num_rows())
        .filter(|&i| names.value(i) == "YawRate")
        .map(|i| vals.value(i))
        .collect();
    assert_eq!(yaw.len(), n_rec);
    for (y, (_, f)) in yaw.iter().zip(rlog.can_rx()) {
        let _ = f;
        assert!(y.is_finite());
    }
    for (k, (_, t)) in rlog.ticks().iter().enumerate().step_by(29) {
        assert!(
            (yaw[k] - t.v).abs() <= 0.6e-6,
            "tick {k}: {} vs {}",
            yaw[k],
            t.v
        );
    }
    assert!((0..sig.num_rows()).all(|i| ids.value(i) == 0x120 || ids.value(i) == 0x200));
    let units = sig.column_by_name("unit").expect("unit").as_string::<i32>();
    let i = (0..sig.num_rows())
        .find(|&i| names.value(i) == "YawRate")
        .expect("yaw");
    assert_eq!(units.value(i), "rad/s");
    let (status, _) = read(&partition_file(&out, "recorder_status", &rec_id));
    assert_eq!(status.num_rows(), rlog.recorder_statuses().len());
    let (faults, _) = read(&partition_file(&out, "faults", &rec_id));
    assert_eq!(faults.num_rows(), 1);
    assert_eq!(
        faults
            .column_by_name("flags")
            .expect("flags")
            .as_string::<i32>()
            .value(0),
        "GYRO_COUNTER"
    );

    let (runs_t, _) = read(&partition_file(&out, "runs", &rec_id));
    assert_eq!(runs_t.num_rows(), 1);
    let kind = runs_t
        .column_by_name("kind")
        .expect("kind")
        .as_string::<i32>();
    assert_eq!(kind.value(0), "record");
    let sr = runs_t
        .column_by_name("sigma_rms")
        .expect("sigma_rms")
        .as_primitive::<Float64Type>();
    let r = LoadedRun::open(&rec, "x".into()).expect("loads");
    assert_eq!(Some(sr.value(0)), r.scores[0].sigma_rms);
    let md = runs_t
        .column_by_name("metadata")
        .expect("metadata")
        .as_map();
    let keys = md.keys().as_string::<i32>();
    let found: Vec<&str> = (0..keys.len()).map(|i| keys.value(i)).collect();
    assert!(found.contains(&"machine") && found.contains(&"trial"));
    // Nothing temporary is left behind.
    for e in walk(&out) {
        let name = e
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        assert!(!name.starts_with('.'), "left over: {}", e.display());
    }
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).expect("dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn every_table_exists_for_every_run_even_empty() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = common::sim_log(dir.path(), "only-sim", 0.3, 0.3, 1.0);
    let run = LoadedRun::open(&sim, "only-sim".into()).expect("loads");
    let out = dir.path().join("ds");
    let x = export_run(&run, &out).expect("exports");
    assert_eq!(x.files.len(), analysis::tables::TABLES.len());
    for t in analysis::tables::TABLES {
        let p = partition_file(&out, t, "only-sim");
        assert!(p.is_file(), "{}", p.display());
    }
    let (can, _) = read(&partition_file(&out, "can_frames", "only-sim"));
    assert_eq!(can.num_rows(), 0);
    assert!(can.schema().field_with_name("data").is_ok());
}

#[test]
fn large_logs_take_the_parallel_paths_and_round_trip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = common::sim_log(dir.path(), "src", 0.3, 0.3, 2.0);
    let src = schema::Log::open(&src).expect("reads");
    let meta = schema::RunMetadata::with_kind(schema::RunKind::Sim);
    let mut w =
        schema::LogWriter::new(std::io::Cursor::new(Vec::new()), "mem", &meta).expect("writer");
    let n = 70_000;
    for k in 0..n {
        let mut t = src.ticks()[k % src.ticks().len()].1;
        t.tick = k as u64;
        t.fault = (k % 3) as u32;
        w.write_tick(k as u64 * 10_000_000, &t).expect("tick");
    }
    let bytes = w.finish_into_inner().expect("finish").into_inner();
    let log = schema::Log::from_bytes(&bytes).expect("reads");
    let batch = analysis::tables::ticks(&log).expect("table");
    let path = dir.path().join("big.parquet");
    let f = std::fs::File::create(&path).expect("file");
    analysis::export::write_parquet(f, "ticks", &batch, Vec::new(), &path).expect("writes");
    let (back, _) = read(&path);
    assert_eq!(back.num_rows(), n);
    assert_eq!(back.schema().fields().len(), batch.schema().fields().len());
    for name in ["p", "sigma_hat", "lateness"] {
        let a = back
            .column_by_name(name)
            .expect("col")
            .as_primitive::<Float64Type>();
        for (i, (_, m)) in log.ticks().iter().enumerate().step_by(997) {
            let want = match name {
                "p" => m.p,
                "sigma_hat" => m.sigma_hat,
                _ => m.lateness,
            };
            assert_eq!(a.value(i).to_bits(), want.to_bits(), "{name}[{i}]");
        }
    }
    let fault = back
        .column_by_name("fault")
        .expect("fault")
        .as_primitive::<UInt32Type>();
    let tick = back
        .column_by_name("tick")
        .expect("tick")
        .as_primitive::<Int64Type>();
    let enabled = back
        .column_by_name("enabled")
        .expect("enabled")
        .as_boolean();
    for i in (0..n).step_by(1009) {
        assert_eq!(fault.value(i), (i % 3) as u32);
        assert_eq!(tick.value(i), i as i64);
        assert_eq!(enabled.value(i), log.ticks()[i].1.enabled);
    }
}

#[test]
fn runs_row_scores_the_longest_segment() {
    use controller::Controller;
    let dir = tempfile::tempdir().expect("tempdir");
    let s = plant::Scenario {
        setpoints: vec![
            plant::SetpointStep { t: 0.0, p_d: 0.0 },
            plant::SetpointStep {
                t: 0.02,
                p_d: std::f64::consts::FRAC_PI_2,
            },
        ],
        duration: 3.0,
        name: "two-seg".into(),
        ..plant::Scenario::default()
    };
    let id = s.build_controller().expect("controller").identity().clone();
    let trace = plant::simulate(&s).expect("simulates");
    let path = runlog::write_trace(
        &dir.path().join("two-seg.mcap"),
        &s,
        &id,
        &trace,
        schema::RunKind::Sim,
    )
    .expect("writes");
    let run = LoadedRun::open(&path, "two-seg".into()).expect("loads");
    assert_eq!(run.scores.len(), 2);
    let out = dir.path().join("ds");
    export_run(&run, &out).expect("exports");
    let (runs_t, _) = read(&partition_file(&out, "runs", "two-seg"));
    let seg = runs_t
        .column_by_name("segment")
        .expect("segment")
        .as_primitive::<Int64Type>();
    assert_eq!(seg.value(0), 1);
    let sr = runs_t
        .column_by_name("sigma_rms")
        .expect("sigma_rms")
        .as_primitive::<Float64Type>();
    assert_eq!(Some(sr.value(0)), run.scores[1].sigma_rms);
    let (scores_t, _) = read(&partition_file(&out, "scores", "two-seg"));
    assert_eq!(scores_t.num_rows(), 2);
}

/// Issue 13, defect 8: run ids come from the log's content, not its file name.
mod run_identity {
    use super::*;
    use analysis::load::open_logs;

    fn runs_source(out: &Path, id: &str) -> String {
        let (_, kv) = read(&partition_file(out, "runs", id));
        kv.into_iter()
            .find(|(k, _)| k == "excavlog.source_file")
            .map(|(_, v)| v)
            .expect("source_file")
    }

    #[test]
    fn two_logs_with_one_file_name_keep_both_runs() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        std::fs::create_dir_all(&a).expect("a");
        std::fs::create_dir_all(&b).expect("b");
        let la = common::sim_log(&a, "baseline", 0.3, 0.3, 2.0);
        let lb = common::sim_log(&b, "baseline", 0.3, 0.45, 2.0);
        let out = dir.path().join("ds");
        let ra = LoadedRun::open_identified(&la).expect("a");
        let rb = LoadedRun::open_identified(&lb).expect("b");
        assert_ne!(ra.run_id, rb.run_id);
        export_run(&ra, &out).expect("a exports");
        export_run(&rb, &out).expect("b exports");
        let parts: Vec<_> = std::fs::read_dir(out.join("runs"))
            .expect("runs")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(parts.len(), 2, "{parts:?}");
        assert_eq!(runs_source(&out, &ra.run_id), la.display().to_string());
        assert_eq!(runs_source(&out, &rb.run_id), lb.display().to_string());
        // For people (recordings, reports) they are `baseline` and `baseline-2`.
        let o = open_logs(&[la.clone(), lb.clone()]);
        let labels: Vec<_> = o.runs.iter().map(|r| r.label.as_str()).collect();
        assert_eq!(labels, ["baseline", "baseline-2"]);
    }

    #[test]
    fn the_same_log_anywhere_has_one_id_and_re_exports_identically() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = common::sim_log(dir.path(), "ext", 0.3, 0.3, 2.0);
        let copy = dir.path().join("renamed-copy.mcap");
        std::fs::copy(&log, &copy).expect("copy");
        let r1 = LoadedRun::open_identified(&log).expect("log");
        let r2 = LoadedRun::open_identified(&copy).expect("copy");
        assert_eq!(r1.run_id, r2.run_id);
        assert!(r1.run_id.starts_with("ext-"), "{}", r1.run_id);
        assert_eq!(r1.content_sha256.len(), 64);
        let out = dir.path().join("ds");
        export_run(&r1, &out).expect("first");
        let (t1, _) = read(&partition_file(&out, "ticks", &r1.run_id));
        export_run(&r2, &out).expect("again, from the copy");
        let (t2, _) = read(&partition_file(&out, "ticks", &r1.run_id));
        assert_eq!(t1.columns(), t2.columns(), "same rows");
        assert_eq!(
            std::fs::read_dir(out.join("ticks")).expect("ticks").count(),
            1
        );
        // Given twice in one call: read once, the repeat named.
        let o = open_logs(&[log.clone(), copy.clone(), log.clone()]);
        assert_eq!(o.runs.len(), 1);
        assert_eq!(o.duplicates.len(), 2);
        assert_eq!(o.duplicates[0], (copy.clone(), log.clone()));
    }

    #[test]
    fn a_different_log_under_a_taken_id_is_refused_and_nothing_replaced() {
        let dir = tempfile::tempdir().expect("tempdir");
        let la = common::sim_log(dir.path(), "x", 0.3, 0.3, 2.0);
        let lb = common::sim_log(dir.path(), "y", 0.3, 0.45, 2.0);
        let out = dir.path().join("ds");
        let ra = LoadedRun::open_identified(&la).expect("a");
        let mut rb = LoadedRun::open_identified(&lb).expect("b");
        export_run(&ra, &out).expect("a");
        let before = std::fs::read(partition_file(&out, "ticks", &ra.run_id)).expect("ticks");
        // A digest-prefix collision, forced: b under a's id.
        rb.run_id = ra.run_id.clone();
        let e = export_run(&rb, &out).expect_err("refused");
        let msg = e.to_string();
        assert!(msg.contains("already taken"), "{msg}");
        assert!(msg.contains(&ra.content_sha256), "{msg}");
        let after = std::fs::read(partition_file(&out, "ticks", &ra.run_id)).expect("ticks");
        assert_eq!(before, after);
    }

    #[test]
    fn numeric_names_give_ids_that_are_not_numbers() {
        let dir = tempfile::tempdir().expect("tempdir");
        for name in ["001", "1", "1e5", "2026-12-16"] {
            let log = common::sim_log(dir.path(), name, 0.3, 0.3, 1.0);
            let r = LoadedRun::open_identified(&log).expect("log");
            assert!(r.run_id.starts_with(&format!("{name}-")), "{}", r.run_id);
            assert!(r.run_id.parse::<f64>().is_err(), "{}", r.run_id);
            assert!(r.run_id.parse::<i64>().is_err(), "{}", r.run_id);
        }
    }
}
