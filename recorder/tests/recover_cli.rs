//! `excavlog recover` through the release binary: exit 2 with a message naming the input
//! and what is missing when nothing usable can be recovered (an empty file, garbage, an
//! MCAP header alone, a log without a message), leaving no output and no temporary file;
//! exit 0 and a valid log otherwise.
//!
//! Needs `target/release/excavlog` (built by `cargo build --release`, as `scripts/test.sh`
//! does); without it the test prints why and passes, unless `EXCAVLOG_STRICT=1`.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use schema::{LogWriter, RunKind, RunMetadata};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The release binary next to this test's own executable (`target/release/deps/..`), or
/// `None` after printing why (a failure under `EXCAVLOG_STRICT=1`).
fn release_binary() -> Option<PathBuf> {
    let bin = std::env::current_exe()
        .ok()
        .and_then(|e| Some(e.parent()?.parent()?.join("excavlog")))
        .filter(|b| b.is_file());
    if bin.is_none() {
        let why = "target/release/excavlog is missing: run `cargo build --release` first";
        assert!(
            std::env::var("EXCAVLOG_STRICT").map_or(true, |v| v != "1"),
            "EXCAVLOG_STRICT=1: {why}"
        );
        eprintln!("skipped: {why}");
    }
    bin
}

fn log(ticks: u64) -> Vec<u8> {
    let meta = RunMetadata::with_kind(RunKind::Record);
    let mut w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta).unwrap();
    for k in 0..ticks {
        let t = schema::pb::Tick {
            tick: k,
            t: k as f64 * 0.01,
            ..Default::default()
        };
        w.write_tick(k * 10_000_000, &t).unwrap();
        if k % 10 == 9 {
            w.flush_chunk().unwrap();
        }
    }
    w.finish_into_inner().unwrap().into_inner()
}

/// Header, metadata and definitions: a recorder killed before its first chunk.
fn started() -> Vec<u8> {
    let meta = RunMetadata::with_kind(RunKind::Record);
    let w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta).unwrap();
    let n = w.bytes_written() as usize;
    let mut b = w.finish_into_inner().unwrap().into_inner();
    b.truncate(n);
    b
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn recover_exits_2_and_writes_nothing_when_nothing_can_be_recovered() {
    let Some(bin) = release_binary() else { return };
    let full = log(0);
    let header_len = 17 + u64::from_le_bytes(full[9..17].try_into().unwrap()) as usize;
    let cases: [(&str, Vec<u8>, &str); 5] = [
        ("empty", Vec::new(), "empty"),
        (
            "garbage",
            b"\x89MCAP0\r\ngarbage after the magic".to_vec(),
            "no `excavlog` metadata",
        ),
        (
            "header only",
            full[..header_len].to_vec(),
            "no `excavlog` metadata",
        ),
        ("no message (cut)", started(), "no message"),
        ("no message (finished)", full.clone(), "no message"),
    ];
    for (what, bytes, says) in cases {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("trial-000.mcap.partial");
        std::fs::write(&input, &bytes).unwrap();
        let out = dir.path().join("trial-000.mcap");
        let o = Command::new(&bin)
            .arg("recover")
            .arg(&input)
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        let stdout = String::from_utf8_lossy(&o.stdout);
        println!("{what}: exit {:?}: {}", o.status.code(), stderr.trim());
        assert_eq!(o.status.code(), Some(2), "{what}: {stdout}{stderr}");
        assert!(stderr.starts_with("error: "), "{what}: {stderr}");
        assert!(
            stderr.contains("trial-000.mcap.partial"),
            "{what}: {stderr}"
        );
        assert!(stderr.contains(says), "{what}: {stderr}");
        assert!(!stdout.contains("recovered 0 messages"), "{what}: {stdout}");
        assert_eq!(
            listing(dir.path()),
            ["trial-000.mcap.partial"],
            "{what}: no output, no temporary file"
        );
        assert_eq!(
            std::fs::read(&input).unwrap(),
            bytes,
            "{what}: input changed"
        );
    }
}

#[test]
fn recover_exits_0_with_a_valid_log_when_messages_survive() {
    let Some(bin) = release_binary() else { return };
    let dir = tempfile::tempdir().unwrap();
    let full = log(30);
    let input = dir.path().join("trial-000.mcap.partial");
    std::fs::write(&input, &full[..full.len() - 300]).unwrap();
    let out = dir.path().join("trial-000.mcap");
    let o = Command::new(&bin)
        .arg("recover")
        .arg(&input)
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("recovered"), "{stdout}");
    let n = schema::Log::open(&out).unwrap().ticks().len();
    assert!(n >= 20, "{n} ticks");
    assert_eq!(
        listing(dir.path()),
        ["trial-000.mcap", "trial-000.mcap.partial"]
    );
}
