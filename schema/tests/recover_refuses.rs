//! `recover` fails, leaving no output and no temporary file, when what it could read would
//! not make an excavlog log: an empty file, garbage, an MCAP header alone, a log without
//! its `excavlog` metadata, a log without a single message. It never touches its input,
//! even when the output is the input's own final name, and a failure leaves an existing
//! output as it was.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use common::*;
use schema::{recover, Log, LogWriter, SchemaError};
use std::io::Cursor;
use std::path::Path;

/// A finished excavlog log holding `ticks` ticks (chunks of 10).
fn log(ticks: u64) -> Vec<u8> {
    let mut w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta()).unwrap();
    for k in 0..ticks {
        w.write_tick(k * 10_000_000, &tick(k)).unwrap();
        if k % 10 == 9 {
            w.flush_chunk().unwrap();
        }
    }
    w.finish_into_inner().unwrap().into_inner()
}

/// What a writer killed before its first chunk leaves: header, metadata, definitions.
fn started_log() -> Vec<u8> {
    let w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta()).unwrap();
    let n = w.bytes_written() as usize;
    let mut bytes = w.finish_into_inner().unwrap().into_inner();
    bytes.truncate(n);
    bytes
}

/// The MCAP magic and header record, nothing else.
fn header_only() -> Vec<u8> {
    let bytes = log(0);
    assert_eq!(bytes[8], 0x01, "the header record follows the magic");
    let len = u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
    bytes[..17 + len].to_vec()
}

/// A valid MCAP file with a message, written by someone else (no `excavlog` metadata).
fn foreign_mcap() -> Vec<u8> {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    let schema = w.add_schema("Foo", "jsonschema", b"{}").unwrap();
    let ch = w
        .add_channel(schema, "/foo", "json", &Default::default())
        .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        },
        b"{}",
    )
    .unwrap();
    w.finish().unwrap();
    w.into_inner().into_inner()
}

/// Whether an error is the expected variant.
type IsError = fn(&SchemaError) -> bool;

fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn nothing_usable_is_an_error_and_leaves_no_output() {
    let cut = {
        let mut b = log(30);
        // Cut inside the first tick chunk: definitions survive, no message does.
        let started = started_log().len();
        b.truncate(started + 20);
        b
    };
    let cases: [(&str, Vec<u8>, IsError, &str); 6] = [
        (
            "empty",
            Vec::new(),
            |e| matches!(e, SchemaError::Empty { .. }),
            "empty",
        ),
        (
            "garbage",
            b"certainly not a log".to_vec(),
            |e| matches!(e, SchemaError::NotMcap { .. }),
            "not an MCAP file",
        ),
        (
            "header only",
            header_only(),
            |e| matches!(e, SchemaError::MissingMetadata { .. }),
            "no `excavlog` metadata",
        ),
        (
            "foreign",
            foreign_mcap(),
            |e| matches!(e, SchemaError::MissingMetadata { .. }),
            "no `excavlog` metadata",
        ),
        (
            "started, no message",
            started_log(),
            |e| matches!(e, SchemaError::Malformed { .. }),
            "no message",
        ),
        (
            "cut in its first chunk",
            cut,
            |e| matches!(e, SchemaError::Malformed { .. }),
            "no message",
        ),
    ];
    for (what, bytes, is, says) in cases {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap.partial");
        std::fs::write(&input, &bytes).unwrap();
        let out = dir.path().join("out.mcap");
        let err = recover(&input, &out).unwrap_err();
        println!("{what}: {err}");
        assert!(is(&err), "{what}: {err:?}");
        assert!(err.to_string().contains(says), "{what}: {err}");
        assert!(err.to_string().contains("in.mcap.partial"), "{what}: {err}");
        assert_eq!(listing(dir.path()), ["in.mcap.partial"], "{what}");
        assert_eq!(
            std::fs::read(&input).unwrap(),
            bytes,
            "{what}: input changed"
        );

        // A failure leaves an existing output as it was.
        std::fs::write(&out, b"an older output").unwrap();
        recover(&input, &out).unwrap_err();
        assert_eq!(std::fs::read(&out).unwrap(), b"an older output", "{what}");
        assert_eq!(
            listing(dir.path()),
            ["in.mcap.partial", "out.mcap"],
            "{what}"
        );
    }
}

#[test]
fn a_log_finished_without_messages_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("empty-trial.mcap");
    std::fs::write(&input, log(0)).unwrap();
    let out = dir.path().join("out.mcap");
    let err = recover(&input, &out).unwrap_err();
    assert!(matches!(err, SchemaError::Malformed { .. }), "{err:?}");
    assert!(!out.exists());
}

#[test]
fn recovering_a_partial_file_into_its_final_name_keeps_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = log(30);
    // Cut near the end (its summary, or its last chunk).
    let cut = &bytes[..bytes.len() - 200];
    let input = dir.path().join("trial-000.mcap.partial");
    std::fs::write(&input, cut).unwrap();
    let out = dir.path().join("trial-000.mcap");
    let report = recover(&input, &out).unwrap();
    assert!(
        report.excavlog_metadata && report.messages > 0,
        "{report:?}"
    );
    assert_eq!(
        std::fs::read(&input).unwrap(),
        cut,
        "the input is untouched"
    );
    assert_eq!(
        listing(dir.path()),
        ["trial-000.mcap", "trial-000.mcap.partial"]
    );
    assert_eq!(
        Log::open(&out).unwrap().ticks().len() as u64,
        report.messages
    );
}
