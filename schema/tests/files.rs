//! File-backed writing: the `.partial` file until `finish`, the rename, syncing, reading a
//! file back and errors that name the file.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use common::*;
use schema::{partial_path, Log, LogWriter, SchemaError, WriterOptions};

#[test]
fn writes_to_partial_and_renames_on_finish() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let partial = partial_path(&path);
    assert_eq!(partial, dir.path().join("run.mcap.partial"));

    let mut w = LogWriter::create(&path, &meta()).unwrap();
    assert_eq!(w.partial_file(), Some(partial.as_path()));
    for k in 0..10 {
        w.write_tick(k, &tick(k)).unwrap();
    }
    w.flush_chunk().unwrap();
    assert!(partial.exists());
    assert!(!path.exists(), "the final name appears only when complete");
    let done = w.finish().unwrap();
    assert_eq!(done, path);
    assert!(path.exists());
    assert!(!partial.exists());
    let log = Log::open(&path).unwrap();
    assert_eq!(log.ticks().len(), 10);
    assert_eq!(log.file(), path.display().to_string());
}

#[test]
fn dropped_writer_leaves_only_the_partial() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    {
        let mut w = LogWriter::create(&path, &meta()).unwrap();
        for k in 0..10 {
            w.write_tick(k, &tick(k)).unwrap();
        }
        // Dropped without finish (an error path, a panic unwinding...).
    }
    assert!(!path.exists());
    assert!(partial_path(&path).exists());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, vec!["killed.mcap.partial".to_owned()]);
}

#[test]
fn finish_replaces_an_old_log() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    std::fs::write(&path, b"old").unwrap();
    let mut w = LogWriter::create(&path, &meta()).unwrap();
    w.write_tick(0, &tick(0)).unwrap();
    w.finish().unwrap();
    assert_eq!(Log::open(&path).unwrap().ticks().len(), 1);
}

#[test]
fn sync_on_flush_writes_everything_closed_to_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    let options = WriterOptions::default().sync_on_flush(true);
    let mut w = LogWriter::create_with_options(&path, &meta(), options).unwrap();
    w.write_tick(0, &tick(0)).unwrap();
    w.flush_chunk().unwrap();
    let on_disk = std::fs::metadata(partial_path(&path)).unwrap().len();
    assert_eq!(on_disk, w.bytes_written());
    w.finish().unwrap();
}

#[test]
fn create_fails_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no/such/dir/run.mcap");
    let err = LogWriter::create(&path, &meta()).unwrap_err();
    assert!(matches!(err, SchemaError::Io { .. }));
    assert!(err.to_string().contains("run.mcap.partial"), "{err}");
}

#[test]
fn open_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.mcap");
    let err = Log::open(&missing).unwrap_err();
    assert!(err.to_string().contains("missing.mcap"), "{err}");

    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let err = Log::open(&empty).unwrap_err();
    assert!(matches!(err, SchemaError::Empty { .. }), "{err}");
    assert!(err.to_string().contains("empty.mcap"), "{err}");

    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, b"hello, this is not an MCAP file at all").unwrap();
    let err = Log::open(&text).unwrap_err();
    assert!(matches!(err, SchemaError::NotMcap { .. }), "{err}");
    assert!(err.to_string().contains("notes.mcap"), "{err}");

    let cut = dir.path().join("cut.mcap");
    let bytes = full_log();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = Log::open(&cut).unwrap_err();
    assert!(matches!(err, SchemaError::Truncated { .. }), "{err}");
    assert!(err.to_string().contains("cut.mcap"), "{err}");
    assert!(err.to_string().contains("recover"), "{err}");
}
