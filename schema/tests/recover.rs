//! `recover` and `Log::open_lenient`: a log cut in the middle keeps exactly its complete
//! chunks; a complete log is copied whole; a corrupt chunk in the middle is dropped alone.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use common::*;
use schema::{
    partial_path, recover, recover_bytes, Log, LogWriter, SchemaError, RECOVERY_METADATA_NAME,
};

#[test]
fn cut_in_the_middle_keeps_every_complete_chunk() {
    let per_chunk = 10;
    let (bytes, boundaries) = chunked_ticks(200, per_chunk);
    // boundaries[0] is the end of the definitions chunk; boundaries[j] the end of the j-th
    // tick chunk (with its message indexes).
    for j in [1usize, 2, 7, 13, 19] {
        let cut = ((boundaries[j] + boundaries[j + 1]) / 2) as usize;
        let (repaired, report) = recover_bytes(&bytes[..cut], "cut").unwrap();
        let kept = j as u64 * per_chunk;
        assert_eq!(report.messages, kept, "cut in chunk {}", j + 1);
        assert_eq!(report.chunks, 1 + j as u64, "definitions chunk + {j}");
        assert_eq!(report.chunks_dropped, 0);
        assert_eq!(report.orphan_messages, 0);
        assert_eq!(report.bytes_kept, boundaries[j]);
        assert_eq!(report.bytes_lost, cut as u64 - boundaries[j]);
        assert_eq!(report.input_bytes, cut as u64);
        assert!(!report.input_complete);
        assert!(report.stop_reason.is_some());
        assert!(report.lost_anything());
        let version = schema::SCHEMA_VERSION.to_string();
        assert_eq!(report.schema_version.as_deref(), Some(version.as_str()));

        let log = Log::from_bytes(&repaired).unwrap();
        let want: Vec<_> = (0..kept).map(|k| (k * 10_000_000, tick(k))).collect();
        assert_eq!(log.ticks(), &want[..]);
        assert_eq!(log.metadata(), Log::from_bytes(&bytes).unwrap().metadata());
        let (name, rec) = log.metadata_records().last().unwrap();
        assert_eq!(name, RECOVERY_METADATA_NAME);
        assert_eq!(rec["messages"], kept.to_string());
        assert_eq!(rec["bytes_lost"], report.bytes_lost.to_string());
    }
}

#[test]
fn cut_exactly_at_a_chunk_boundary_loses_nothing_read() {
    let (bytes, boundaries) = chunked_ticks(100, 10);
    let cut = boundaries[4] as usize;
    let (_, report) = recover_bytes(&bytes[..cut], "cut").unwrap();
    assert_eq!(report.messages, 40);
    assert_eq!(report.bytes_lost, 0);
    assert!(report.stop_reason.is_none());
    assert!(!report.input_complete);
}

#[test]
fn a_complete_log_is_copied_whole() {
    let bytes = full_log();
    let original = Log::from_bytes(&bytes).unwrap();
    let (repaired, report) = recover_bytes(&bytes, "full").unwrap();
    assert!(report.input_complete);
    assert_eq!(report.bytes_lost, 0);
    assert_eq!(report.bytes_kept, bytes.len() as u64);
    assert!(!report.lost_anything(), "{report:?}");
    assert_eq!(report.messages, original.message_count());
    assert_eq!(report.attachments, 1);
    assert_eq!(report.metadata_records, 1);
    let log = Log::from_bytes(&repaired).unwrap();
    assert_eq!(log.ticks(), original.ticks());
    assert_eq!(log.plant_states(), original.plant_states());
    assert_eq!(log.can_rx(), original.can_rx());
    assert_eq!(log.can_tx(), original.can_tx());
    assert_eq!(log.setpoints(), original.setpoints());
    assert_eq!(log.attachments(), original.attachments());
    assert_eq!(log.topics(), original.topics());
}

#[test]
fn a_corrupt_chunk_in_the_middle_is_dropped_alone() {
    let (mut bytes, boundaries) = chunked_ticks(100, 10);
    // Flip a byte in the middle of the 5th tick chunk's compressed data.
    let at = ((boundaries[4] + boundaries[5]) / 2) as usize;
    bytes[at] ^= 0x55;
    assert!(Log::from_bytes(&bytes).is_err());
    let (repaired, report) = recover_bytes(&bytes, "flipped").unwrap();
    assert_eq!(report.chunks_dropped, 1, "{report:?}");
    assert_eq!(report.messages, 90);
    assert_eq!(report.problems.len(), 1);
    // The rest of the file, summary and footer included, was read.
    assert!(report.input_complete);
    assert_eq!(report.bytes_lost, 0);
    assert!(report.lost_anything());
    let ticks: Vec<u64> = Log::from_bytes(&repaired)
        .unwrap()
        .ticks()
        .iter()
        .map(|(_, t)| t.tick)
        .collect();
    let want: Vec<u64> = (0..40).chain(50..100).collect();
    assert_eq!(ticks, want);
}

#[test]
fn recover_a_killed_writers_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("trial.mcap");
    let mut w = LogWriter::create(&path, &meta()).unwrap();
    for k in 0..30 {
        w.write_tick(k * 10_000_000, &tick(k)).unwrap();
        if k % 10 == 9 {
            w.flush_chunk().unwrap();
        }
    }
    w.write_tick(30 * 10_000_000, &tick(30)).unwrap();
    let complete_part = w.bytes_written();
    // Simulate the kill: the process dies with 1 tick in the open chunk. (Dropping the
    // writer would write the summary, so cut the file at what was on disk.)
    std::mem::forget(w);
    let partial = partial_path(&path);
    let on_disk = std::fs::read(&partial).unwrap();
    assert_eq!(on_disk.len() as u64, complete_part);
    assert!(Log::open(&partial).is_err());

    let out = dir.path().join("trial.recovered.mcap");
    let report = recover(&partial, &out).unwrap();
    assert_eq!(report.messages, 30);
    assert_eq!(report.bytes_lost, 0);
    assert!(!partial_path(&out).exists());
    let log = Log::open(&out).unwrap();
    assert_eq!(log.ticks().len(), 30);

    let (lenient, report2) = Log::open_lenient(&partial).unwrap();
    assert_eq!(lenient.ticks(), log.ticks());
    assert_eq!(report2.messages, 30);

    let err = recover(&out, &out).unwrap_err();
    assert!(matches!(err, SchemaError::SameFile { .. }), "{err}");
}

#[test]
fn recover_refuses_what_is_not_mcap_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("notes.txt");
    std::fs::write(&input, b"not a log").unwrap();
    let out = dir.path().join("out.mcap");
    let err = recover(&input, &out).unwrap_err();
    assert!(matches!(err, SchemaError::NotMcap { .. }), "{err}");
    assert!(!out.exists());
    assert!(!partial_path(&out).exists());
}
