//! SIGINT and SIGTERM end a recording with a finished, indexed file, in `--fast` (virtual
//! time) as in real time (SPEC §8.1: only a signal or `--duration` ends a recording).

#![allow(clippy::unwrap_used)]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn stop_with(signal: libc::c_int, extra: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_excavlog"))
        .args(["record", "--bus", "sim", "--duration", "100000", "--out"])
        .arg(dir.path())
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("{extra:?}: still running 30 s after signal {signal}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        status.success(),
        "{extra:?} signal {signal}: {status:?}\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(
        files
            .iter()
            .all(|f| f.extension().is_some_and(|e| e == "mcap")),
        "no partial file left: {files:?}"
    );
    assert!(!files.is_empty());
    let mut ticks = 0;
    for f in &files {
        let log = schema::Log::open(f).unwrap();
        ticks += log.ticks().len();
    }
    assert!(ticks > 50, "{extra:?}: {ticks} ticks");
    assert!(stdout.contains("recorded"), "{stdout}");
}

#[test]
fn sigint_finishes_the_file_in_fast_mode() {
    stop_with(libc::SIGINT, &["--fast"]);
}

#[test]
fn sigterm_finishes_the_file_in_fast_mode() {
    stop_with(libc::SIGTERM, &["--fast"]);
}

#[test]
fn sigint_finishes_the_file_in_real_time() {
    stop_with(libc::SIGINT, &[]);
}
