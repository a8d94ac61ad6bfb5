//! Benchmarks of issue 5, item 6: export throughput in tick rows per second (target
//! ≥ 5 M/s), the report of a 60 s log (target < 1 s) and `view --save` of a 60 s log
//! (target < 1 s), each end to end from the log file where it says so.
//!
//! Run: `cargo bench -p analysis` (figures in target/criterion).

use analysis::export::{export_run, write_parquet};
use analysis::load::LoadedRun;
use analysis::tables;
use controller::Controller;
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use plant::Scenario;
use schema::{LogWriter, RunKind};
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A simulated 60 s run of the reference scenario, written to `dir`.
fn sixty_seconds(dir: &Path) -> PathBuf {
    let s = Scenario {
        duration: 60.0,
        name: "bench-60s".into(),
        ..Scenario::default()
    };
    let id = s.build_controller().expect("controller").identity().clone();
    let trace = plant::simulate(&s).expect("simulates");
    runlog::write_trace(&dir.join("bench-60s.mcap"), &s, &id, &trace, RunKind::Sim).expect("writes")
}

/// A log in memory with `n` ticks (the 60 s run's ticks repeated, re-indexed).
fn many_ticks(src: &schema::Log, n: usize) -> schema::Log {
    let meta = schema::RunMetadata::with_kind(RunKind::Sim);
    let mut w = LogWriter::new(std::io::Cursor::new(Vec::new()), "bench", &meta).expect("writer");
    let ticks = src.ticks();
    for k in 0..n {
        let (_, t) = &ticks[k % ticks.len()];
        let mut t = *t;
        t.tick = k as u64;
        t.t = k as f64 * 0.01;
        w.write_tick(k as u64 * 10_000_000, &t).expect("tick");
    }
    let bytes = w.finish_into_inner().expect("finish").into_inner();
    schema::Log::from_bytes(&bytes).expect("reads")
}

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let log60 = sixty_seconds(dir.path());
    let src = schema::Log::open(&log60).expect("reads");

    let n = 1_000_000;
    let big = many_ticks(&src, n);
    let mut g = c.benchmark_group("export");
    g.sample_size(10).measurement_time(Duration::from_secs(8));
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("ticks table + parquet file, 1M tick rows", |b| {
        let path = dir.path().join("ticks.parquet");
        // The previous file is removed outside the timing: an export writes new files.
        b.iter_batched(
            || {
                let _ = std::fs::remove_file(&path);
            },
            |()| {
                let batch = tables::ticks(&big).expect("table");
                let f = std::io::BufWriter::with_capacity(
                    1 << 20,
                    std::fs::File::create(&path).expect("file"),
                );
                let f = write_parquet(f, "ticks", &batch, Vec::new(), &path).expect("parquet");
                black_box(f.into_inner().expect("flush"))
            },
            BatchSize::PerIteration,
        )
    });
    let batch = tables::ticks(&big).expect("table");
    g.bench_function("parquet encode only (to io::sink), 1M tick rows", |b| {
        b.iter(|| {
            black_box(
                write_parquet(
                    std::io::sink(),
                    "ticks",
                    &batch,
                    Vec::new(),
                    Path::new("sink"),
                )
                .expect("parquet"),
            )
        })
    });
    g.bench_function("ticks table only, 1M tick rows", |b| {
        b.iter(|| black_box(tables::ticks(&big).expect("table").num_rows()))
    });
    let run60 = LoadedRun::open(&log60, "bench-60s".into()).expect("loads");
    g.throughput(Throughput::Elements(src.ticks().len() as u64));
    g.bench_function("export_run of a 60 s log (all tables, files)", |b| {
        let out = dir.path().join("ds");
        b.iter(|| black_box(export_run(&run60, &out).expect("exports")))
    });
    g.finish();

    let mut g = c.benchmark_group("outputs_60s");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    g.bench_function(
        "report of a 60 s log (load + identify + figures + html)",
        |b| {
            let out = dir.path().join("report");
            b.iter(|| {
                let run = LoadedRun::open(&log60, "bench-60s".into()).expect("loads");
                black_box(analysis::report::report(&[run], &out).expect("report"))
            })
        },
    );
    g.bench_function("view --save of a 60 s log (load + rrd)", |b| {
        let out = dir.path().join("v.rrd");
        b.iter(|| {
            let run = LoadedRun::open(&log60, "bench-60s".into()).expect("loads");
            analysis::view::view(&[run], &analysis::view::Sink::Save(out.clone())).expect("view");
        })
    });
    g.bench_function("load of a 60 s log (MCAP read + scores)", |b| {
        b.iter(|| black_box(LoadedRun::open(&log60, "bench-60s".into()).expect("loads")))
    });
    g.finish();
}

criterion_group!(analysis_benches, benches);
criterion_main!(analysis_benches);
