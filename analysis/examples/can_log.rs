//! Writes a recorder-like log for interop tests: 3 s of the reference run re-timed to
//! wall-clock log times, a gyro frame received and a spool frame sent per tick (encoded
//! per recorder/dbc/excavator.dbc), recorder status every 10 ticks, a fault, and the DBC
//! attached — what the recorder daemon writes, without needing a bus.
//!
//! Run: `cargo run --release -p analysis --example can_log -- OUT.mcap`

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(out) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: can_log OUT.mcap");
        return ExitCode::from(2);
    };
    let dir = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."));
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "can-log".into());
    let (path, n) = common::recorder_like_log(&dir, &stem);
    let _ = std::fs::remove_file(dir.join(format!("{stem}-src.mcap")));
    println!("{} ({n} ticks)", path.display());
    ExitCode::SUCCESS
}
