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
    // Ticks of the simulation: every value as in the log.
    let log = schema::Log::open(&sim).expect("log");
    let (ticks, kv) = read(&partition_file(&out, "ticks", "sim-a"));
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
    assert_eq!(kv.get("excavlog.run_id").map(String::as_str), Some("sim-a"));
    assert_eq!(kv.get("kind").map(String::as_str), Some("sim"));
    assert!(kv
        .get("controller")
        .is_some_and(|c| c.contains("\"td_hat\"")));
    assert!(
        kv.contains_key("scenario")
            && kv.contains_key("plant")
            && kv.contains_key("schema_version")
    );
    let (plant, _) = read(&partition_file(&out, "plant_state", "sim-a"));
    assert_eq!(plant.num_rows(), log.plant_states().len());

    // The recorder-like log: frames, decoded signals, status, faults, runs row.
    let rlog = schema::Log::open(&rec).expect("log");
    let (frames, _) = read(&partition_file(&out, "can_frames", "trial-1"));
    assert_eq!(frames.num_rows(), 2 * n_rec);
    let msg = frames
        .column_by_name("message")
        .expect("message")
        .as_string::<i32>();
    assert!((0..frames.num_rows()).all(|i| matches!(msg.value(i), "SwingGyro" | "SpoolCommand")));
    let (sig, _) = read(&partition_file(&out, "can_signals", "trial-1"));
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
    let (status, _) = read(&partition_file(&out, "recorder_status", "trial-1"));
    assert_eq!(status.num_rows(), rlog.recorder_statuses().len());
    let (faults, _) = read(&partition_file(&out, "faults", "trial-1"));
    assert_eq!(faults.num_rows(), 1);
    assert_eq!(
        faults
            .column_by_name("flags")
            .expect("flags")
            .as_string::<i32>()
            .value(0),
        "GYRO_COUNTER"
    );

    let (runs_t, _) = read(&partition_file(&out, "runs", "trial-1"));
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
