//! Durability of the recorder's writer (SPEC §8.1): every closed chunk is `fdatasync`ed at
//! least once per second of log time, each finished file is `fsync`ed, the directory is
//! synced after each partial file is created and after each rename; a recording never
//! overwrites a file; no `SinkConfig` value makes the writer panic, spin or allocate
//! without bound. The counts come from the writer's report; `durability_strace` checks
//! the same counts on the release binary's system calls.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use recorder::log_writer::{Counters, LogQueue, Record, SinkConfig, TickLog, WriterHandle};
use schema::{RunKind, RunMetadata};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

fn sink(dir: &Path, stem: &str) -> SinkConfig {
    SinkConfig {
        dir: dir.to_path_buf(),
        stem: stem.into(),
        meta: RunMetadata::with_kind(RunKind::Record),
        attachments: vec![(
            "trial.toml".into(),
            "application/toml".into(),
            b"x = 1".to_vec(),
        )],
        rotate_bytes: u64::MAX,
        rotate_ns: u64::MAX,
        chunk_ns: S,
        fail_after_bytes: None,
        wall_clock: false,
    }
}

/// Runs a writer over `ticks` ticks 1 ms apart in log time (starting at `t0_ns`), calling
/// `before_first` after the writer started and before the first record; returns the report.
fn record(
    cfg: SinkConfig,
    t0_ns: u64,
    ticks: u64,
    before_first: impl FnOnce(),
) -> recorder::log_writer::WriterReport {
    let counters = Arc::new(Counters::default());
    let q = LogQueue::new(1 << 16, counters.clone());
    let w = WriterHandle::start(&q, cfg).unwrap();
    before_first();
    for k in 0..ticks {
        let rec = Record::Tick(TickLog {
            tick: k,
            t: k as f64 * 1e-3,
            ..TickLog::default()
        });
        while !q.try_push(t0_ns + k * MS, rec) {
            std::thread::sleep(Duration::from_micros(100));
        }
    }
    let report = w.finish();
    assert_eq!(counters.dropped(), 0, "{report:?}");
    report
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn ticks_of(path: &Path) -> Vec<u64> {
    schema::Log::open(path)
        .unwrap()
        .ticks()
        .iter()
        .map(|(_, t)| t.tick)
        .collect()
}

#[test]
fn every_second_of_log_time_is_synced_and_every_rename_too() {
    let dir = tempfile::tempdir().unwrap();
    let seconds = 5;
    let mut cfg = sink(dir.path(), "trial");
    // Rotate every 2 s: three files, so three renames.
    cfg.rotate_ns = 2 * S;
    let r = record(cfg, 0, seconds * 1000, || {});
    println!("{r:?}");
    assert!(r.errors.is_empty() && r.partial_files.is_empty(), "{r:?}");
    assert_eq!(r.files.len(), 3, "{r:?}");
    let all: Vec<u64> = r.files.iter().flat_map(|f| ticks_of(f)).collect();
    assert_eq!(all, (0..seconds * 1000).collect::<Vec<_>>());
    // One per file for its header and attachments, then one per closed chunk: chunks close
    // every second of log time (the last chunk of a file goes with its fsync).
    assert!(
        r.data_syncs >= seconds,
        "{} data syncs for {seconds} s of log in {} files",
        r.data_syncs,
        r.files.len()
    );
    assert_eq!(r.file_syncs, r.files.len() as u64);
    // One after creating each partial file, one after each rename.
    assert_eq!(r.dir_syncs, 2 * r.files.len() as u64);
    assert_eq!(
        names(dir.path()),
        ["trial-000.mcap", "trial-001.mcap", "trial-002.mcap"]
    );
}

#[test]
fn a_chunk_span_over_a_second_is_clamped_to_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sink(dir.path(), "trial");
    cfg.chunk_ns = 10 * S;
    let r = record(cfg, 0, 4000, || {});
    // 1 (header) + chunks closed at 1, 2, 3 s + the last one at finish (that one goes with
    // the file's fsync, which is not an fdatasync).
    assert!(r.data_syncs >= 4, "{r:?}");
    assert_eq!((r.file_syncs, r.dir_syncs), (1, 2), "{r:?}");
}

#[test]
fn a_second_recording_continues_the_numbering_and_leaves_the_first_intact() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sink(dir.path(), "trial");
    cfg.rotate_ns = S;
    let first = record(cfg.clone(), 0, 2500, || {});
    assert_eq!(first.files.len(), 3, "{first:?}");
    let before: Vec<(PathBuf, Vec<u8>)> = first
        .files
        .iter()
        .map(|f| (f.clone(), std::fs::read(f).unwrap()))
        .collect();
    // A partial file of another trial of the same stem, left by a crash: kept, and counted
    // when numbering.
    let crashed = dir.path().join("trial-003.mcap.partial");
    std::fs::write(&crashed, b"a crashed trial").unwrap();
    // Other stems and names that only look similar do not count.
    std::fs::write(dir.path().join("other-009.mcap"), b"other").unwrap();
    std::fs::write(dir.path().join("trial-x01.mcap"), b"odd").unwrap();

    let second = record(cfg, 100 * S, 1500, || {});
    assert!(second.errors.is_empty(), "{second:?}");
    let got: Vec<String> = second
        .files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(got, ["trial-004.mcap", "trial-005.mcap"]);
    for (path, bytes) in &before {
        assert_eq!(&std::fs::read(path).unwrap(), bytes, "{}", path.display());
    }
    assert_eq!(std::fs::read(&crashed).unwrap(), b"a crashed trial");
    assert_eq!(ticks_of(&second.files[0])[0], 0);
    // `file_index` counts the files of a recording, whatever their names.
    for (i, f) in second.files.iter().enumerate() {
        let log = schema::Log::open(f).unwrap();
        assert_eq!(log.metadata().get("file_index"), Some(&i.to_string()));
    }
    assert_eq!(
        names(dir.path()),
        [
            "other-009.mcap",
            "trial-000.mcap",
            "trial-001.mcap",
            "trial-002.mcap",
            "trial-003.mcap.partial",
            "trial-004.mcap",
            "trial-005.mcap",
            "trial-x01.mcap"
        ]
    );
}

#[test]
fn a_file_that_appears_under_the_next_name_is_not_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    // The writer scans the directory when it starts and opens its first file at the first
    // record; these appear in between (another recorder racing for the same names).
    let r = record(sink(&d, "trial"), 0, 1500, || {
        std::fs::write(d.join("trial-000.mcap.partial"), b"precious partial").unwrap();
        std::fs::write(d.join("trial-001.mcap"), b"precious log").unwrap();
    });
    assert!(r.errors.is_empty(), "{r:?}");
    assert_eq!(r.files, [d.join("trial-002.mcap")]);
    assert_eq!(
        std::fs::read(d.join("trial-000.mcap.partial")).unwrap(),
        b"precious partial"
    );
    assert_eq!(
        std::fs::read(d.join("trial-001.mcap")).unwrap(),
        b"precious log"
    );
}

#[test]
fn the_final_rename_never_replaces_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    let counters = Arc::new(Counters::default());
    let q = LogQueue::new(1024, counters.clone());
    let w = WriterHandle::start(&q, sink(&d, "trial")).unwrap();
    q.push(0, Record::Tick(TickLog::default()));
    let partial = d.join("trial-000.mcap.partial");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !partial.exists() {
        assert!(
            Instant::now() < deadline,
            "the writer never opened its file"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    // Someone takes the final name while the file is being written.
    std::fs::write(d.join("trial-000.mcap"), b"precious").unwrap();
    let r = w.finish();
    assert!(r.files.is_empty(), "{r:?}");
    assert_eq!(r.partial_files, std::slice::from_ref(&partial));
    assert!(r.errors.iter().any(|e| e.contains("renaming")), "{r:?}");
    assert_eq!(
        std::fs::read(d.join("trial-000.mcap")).unwrap(),
        b"precious"
    );
    // The partial file is complete (summary and footer), only not renamed.
    assert_eq!(ticks_of(&partial), [0]);
}

#[test]
fn a_dead_disk_does_not_leave_a_file_per_retry() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = sink(dir.path(), "trial");
    // Fails inside the first file's header; the writer retries every second of log time.
    cfg.fail_after_bytes = Some(100);
    let counters = Arc::new(Counters::default());
    let q = LogQueue::new(1 << 16, counters.clone());
    let w = WriterHandle::start(&q, cfg).unwrap();
    for k in 0..5000u64 {
        while !q.try_push(k * MS, Record::Tick(TickLog::default())) {
            std::thread::sleep(Duration::from_micros(100));
        }
    }
    let r = w.finish();
    assert!(r.files.is_empty() && r.partial_files.is_empty(), "{r:?}");
    assert!(r.errors[0].contains("injected write error"), "{r:?}");
    assert_eq!(counters.dropped(), 5000);
    assert!(names(dir.path()).is_empty(), "{:?}", names(dir.path()));
}

#[test]
fn no_sink_config_value_panics_spins_or_allocates_without_bound() {
    // The queue: a capacity of 1e11 records would be terabytes.
    let q = LogQueue::new(usize::MAX, Arc::new(Counters::default()));
    assert_eq!(q.capacity(), LogQueue::MAX_CAPACITY);
    assert_eq!(
        LogQueue::new(0, Arc::new(Counters::default())).capacity(),
        1
    );

    let dir = tempfile::tempdir().unwrap();
    for (i, (chunk_ns, rotate_bytes, rotate_ns, stem)) in [
        (0, 0, 0, ""),
        (1, 1, 1, "../escape"),
        (u64::MAX, u64::MAX, u64::MAX, "a/b"),
        (0, u64::MAX, 0, "x\0y"),
    ]
    .into_iter()
    .enumerate()
    {
        let sub = dir.path().join(i.to_string());
        let mut cfg = sink(&sub, stem);
        (cfg.chunk_ns, cfg.rotate_bytes, cfg.rotate_ns) = (chunk_ns, rotate_bytes, rotate_ns);
        let clamped = cfg.clone().clamped();
        assert!((SinkConfig::MIN_CHUNK_NS..=SinkConfig::MAX_CHUNK_NS).contains(&clamped.chunk_ns));
        let t = Instant::now();
        // 1 s of log time.
        let r = record(cfg, 0, 1000, || {});
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "case {i}: {:?}",
            t.elapsed()
        );
        assert!(r.errors.is_empty(), "case {i}: {r:?}");
        // At most one file per MIN_ROTATE_NS of log time, one sync per MIN_CHUNK_NS.
        assert!(r.files.len() <= 11, "case {i}: {} files", r.files.len());
        assert!(
            r.data_syncs <= 100 + 2 * r.files.len() as u64,
            "case {i}: {r:?}"
        );
        // Every file is inside the output directory.
        for f in &r.files {
            assert_eq!(f.parent().unwrap(), sub, "case {i}");
        }
        let n: usize = r.files.iter().map(|f| ticks_of(f).len()).sum();
        assert_eq!(n, 1000, "case {i}");
    }
}
