//! The release binary's sync calls, counted by `strace -f -c` over a 3 s real-time
//! recording against the simulated machine: at least one `fdatasync` per second of log
//! time, and three `fsync`s per finished file (the file, and the directory after creating
//! the partial file and after the rename).
//!
//! Needs `target/release/excavlog` (built by `cargo build --release`, as `scripts/test.sh`
//! does) and `strace` (Debian package `strace`). Without either the test prints why and
//! passes, unless `EXCAVLOG_STRICT=1`, where a missing tool is a failure.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::Command;

fn strict() -> bool {
    std::env::var("EXCAVLOG_STRICT").is_ok_and(|v| v == "1")
}

/// Skips the test (or fails it under `EXCAVLOG_STRICT=1`) with a reason.
fn skip(why: &str) {
    assert!(!strict(), "EXCAVLOG_STRICT=1: {why}");
    eprintln!("skipped: {why}");
}

/// The release binary next to this test's own executable (`target/release/deps/..`).
fn release_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let bin = exe.parent()?.parent()?.join("excavlog");
    bin.is_file().then_some(bin)
}

fn on_path(tool: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join(tool))
        .find(|p| p.is_file())
}

/// Calls per system call in an `strace -c` summary.
fn calls(summary: &str, syscall: &str) -> u64 {
    summary
        .lines()
        .filter_map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            // % time, seconds, usecs/call, calls, [errors,] syscall
            (w.last() == Some(&syscall)).then(|| w.get(3)?.parse().ok())?
        })
        .next()
        .unwrap_or(0)
}

fn mcaps(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

#[test]
fn a_real_time_recording_syncs_every_second_and_every_rename() {
    let Some(strace) = on_path("strace") else {
        return skip("strace is not installed (Debian package `strace`)");
    };
    let Some(bin) = release_binary() else {
        return skip("target/release/excavlog is missing: run `cargo build --release` first");
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let summary = dir.path().join("strace.txt");
    let seconds = 3u64;
    let run = Command::new(&strace)
        .args(["-f", "-c", "-e", "trace=fdatasync,fsync", "-o"])
        .arg(&summary)
        .arg(&bin)
        .args(["record", "--bus", "sim", "--duration", &seconds.to_string()])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    if !run.status.success() && stderr.contains("ptrace") {
        return skip(&format!("strace cannot trace here: {stderr}"));
    }
    assert!(
        run.status.success(),
        "{}\n{stderr}",
        String::from_utf8_lossy(&run.stdout)
    );
    let text = std::fs::read_to_string(&summary).unwrap();
    println!("{} ({})\n{text}", bin.display(), strace.display());
    let files = mcaps(&out);
    assert_eq!(files.len(), 1, "{files:?}");
    let (fdatasync, fsync) = (calls(&text, "fdatasync"), calls(&text, "fsync"));
    println!("{seconds} s recorded: {fdatasync} fdatasync, {fsync} fsync");
    // One for the header and attachments, then one per closed chunk, at least every second.
    assert!(fdatasync >= seconds, "{fdatasync} fdatasync in {seconds} s");
    assert!(
        fdatasync <= 3 * seconds + 3,
        "{fdatasync} fdatasync in {seconds} s"
    );
    // The finished file, and its directory after the create and after the rename.
    assert_eq!(fsync, 3 * files.len() as u64, "fsync calls");
    schema::Log::open(&files[0]).unwrap();
}
