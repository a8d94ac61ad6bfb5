//! Benchmarks of the recorder's logging path and control loop:
//!
//! * `log_frames`: sustained throughput of CAN frame records through the lock-free queue
//!   and the writer thread into a chunked, zstd-compressed MCAP file, with zero drops;
//! * then (printed after criterion's groups) the control loop's lateness p50/p99/max and
//!   the process CPU while the bus carries 0 and 100 000 extra frames/s that are all
//!   logged, in real time for a few seconds each.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]

use criterion::{Criterion, Throughput};
use recorder::bus::hub::{Hub, HubConfig};
use recorder::control::{record, RealLink, RecordOptions};
use recorder::frame::Frame;
use recorder::log_writer::{Counters, Dir, LogQueue, Record, SinkConfig, WriterHandle};
use recorder::sim_machine::{run_realtime, SimMachine};
use recorder::trial::LoadedTrial;
use schema::{RunKind, RunMetadata};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const FRAMES: u64 = 200_000;

fn sink(dir: &std::path::Path) -> SinkConfig {
    SinkConfig {
        dir: dir.to_path_buf(),
        stem: "bench".into(),
        meta: RunMetadata::with_kind(RunKind::Record),
        attachments: Vec::new(),
        rotate_bytes: u64::MAX,
        rotate_ns: u64::MAX,
        chunk_ns: 1_000_000_000,
        fail_after_bytes: None,
        wall_clock: false,
    }
}

fn throughput(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut g = c.benchmark_group("logging");
    g.sample_size(10);
    g.throughput(Throughput::Elements(FRAMES));
    g.bench_function("log_frames", |b| {
        b.iter(|| {
            let counters = Arc::new(Counters::default());
            let q = LogQueue::new(1 << 16, counters.clone());
            let w = WriterHandle::start(&q, sink(dir.path())).expect("writer");
            let mut data = [0u8; 8];
            for i in 0..FRAMES {
                data[..8].copy_from_slice(&i.to_le_bytes());
                let f = Frame::new(0x100 + (i % 64) as u32, false, &data).expect("frame");
                // 10 µs apart in log time: 100 000 frames per second of log.
                let rec = Record::Frame {
                    dir: Dir::Rx,
                    frame: f,
                };
                while !q.try_push(i * 10_000, rec) {
                    std::hint::spin_loop();
                }
            }
            let report = w.finish();
            assert_eq!(counters.dropped(), 0);
            assert_eq!(counters.written.load(Ordering::Relaxed), FRAMES);
            report.files.len()
        })
    });
    g.finish();
}

fn cpu_seconds() -> f64 {
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer to a zeroed rusage.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Runs the real-time loop against the simulated machine for `seconds` while a flood
/// thread puts `rate` extra frames/s on the bus. Returns (lateness p50, p99, max [ms],
/// CPU fraction of one core, frames logged, drops).
fn loaded_loop(rate: u64, seconds: f64) -> (f64, f64, f64, f64, u64, u64) {
    let trial = LoadedTrial::example().expect("example trial");
    let dir = tempfile::tempdir().expect("temp dir");
    let hub = Hub::new(HubConfig {
        capacity: 1 << 16,
        stamp_missing: true,
    });
    let machine = SimMachine::new(
        recorder::control::machine_config(&trial),
        &trial.dbc,
        &trial.roles,
    )
    .expect("machine");
    let stop = Arc::new(AtomicBool::new(false));
    let mut mep = hub.endpoint();
    let ms = stop.clone();
    let mt = std::thread::spawn(move || run_realtime(machine, &mut mep, &ms, None));
    let flood = hub.endpoint().sender();
    let fs = stop.clone();
    let ft = std::thread::spawn(move || {
        let start = Instant::now();
        let mut sent = 0u64;
        let f = Frame::new(0x333, false, &[1, 2, 3, 4, 5, 6, 7, 8]).expect("frame");
        while !fs.load(Ordering::Relaxed) {
            let due = (start.elapsed().as_secs_f64() * rate as f64) as u64;
            while sent < due {
                flood.send(&f);
                sent += 1;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    });
    let opts = RecordOptions {
        out_dir: dir.path().to_path_buf(),
        listen_only: false,
        duration: Some(seconds),
        bus_name: "bench".into(),
        fail_after_bytes: None,
        first_deadline_ns: 10_000_000,
    };
    let counters = Arc::new(Counters::default());
    let mut link = RealLink::new(hub.endpoint());
    let cpu0 = cpu_seconds();
    let t0 = Instant::now();
    let never = AtomicBool::new(false);
    let s = record(&trial, &mut link, &opts, &never, counters).expect("record");
    let cpu = (cpu_seconds() - cpu0) / t0.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let _ = mt.join();
    let _ = ft.join();
    let log = schema::Log::open(&s.writer.files[0]).expect("log");
    let mut lat: Vec<f64> = log.ticks().iter().map(|(_, t)| t.lateness * 1e3).collect();
    lat.sort_by(f64::total_cmp);
    let pct = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    (
        pct(0.5),
        pct(0.99),
        lat[lat.len() - 1],
        cpu,
        log.can_rx().len() as u64,
        s.dropped,
    )
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    throughput(&mut c);
    c.final_summary();
    if std::env::args().any(|a| a == "--list" || a == "--test") {
        return;
    }
    let base = loaded_loop(0, 4.0);
    let loaded = loaded_loop(100_000, 4.0);
    println!(
        "control loop, real time, 4 s each (lateness of the tick's start after its deadline):"
    );
    for (name, r) in [
        ("no extra traffic", base),
        ("100 000 frames/s logged", loaded),
    ] {
        println!(
            "  {name:24} lateness p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms  process CPU {:.1} %  frames logged {}  drops {}",
            r.0, r.1, r.2, r.3 * 100.0, r.4, r.5
        );
    }
    println!(
        "  CPU per 10 000 frames/s: {:.2} % of one core (difference of the two runs / 10)",
        (loaded.3 - base.3) * 100.0 / 10.0
    );
}
