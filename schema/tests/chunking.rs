//! Chunks: explicit flushes, the size bound, the log-time span bound, `flush_if_due`, and
//! byte-for-byte determinism.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use std::io::Cursor;

use common::*;
use schema::{Log, LogWriter, WriterOptions};

fn summary(bytes: &[u8]) -> mcap::Summary {
    mcap::Summary::read(bytes).unwrap().unwrap()
}

#[test]
fn flush_chunk_closes_a_chunk_and_writes_it_out() {
    let mut w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta()).unwrap();
    let start = w.bytes_written();
    assert!(!w.has_open_chunk());
    w.write_tick(0, &tick(0)).unwrap();
    assert!(w.has_open_chunk());
    // Nothing of the open chunk is written yet...
    assert_eq!(w.bytes_written(), start);
    w.flush_chunk().unwrap();
    // ...and all of it after the flush.
    assert!(w.bytes_written() > start);
    assert!(!w.has_open_chunk());
    // A flush with no open chunk writes nothing.
    let after = w.bytes_written();
    w.flush_chunk().unwrap();
    assert_eq!(w.bytes_written(), after);
    w.write_tick(1, &tick(1)).unwrap();
    let bytes = w.finish_into_inner().unwrap().into_inner();
    // The definitions chunk, then one chunk per flush.
    assert_eq!(summary(&bytes).chunk_indexes.len(), 3);
    assert_eq!(Log::from_bytes(&bytes).unwrap().ticks().len(), 2);
}

#[test]
fn explicit_chunks_hold_what_was_written_between_flushes() {
    let (bytes, boundaries) = chunked_ticks(95, 10);
    let s = summary(&bytes);
    // Definitions + 9 full chunks + the rest (5 ticks) closed by finish.
    assert_eq!(s.chunk_indexes.len(), 11);
    assert_eq!(boundaries.len(), 10);
    for (i, idx) in s.chunk_indexes.iter().enumerate().skip(1).take(9) {
        let k0 = (i as u64 - 1) * 10;
        assert_eq!(idx.message_start_time, k0 * 10_000_000);
        assert_eq!(idx.message_end_time, (k0 + 9) * 10_000_000);
        assert_eq!(idx.compression, "zstd");
    }
    let log = Log::from_bytes(&bytes).unwrap();
    assert_eq!(log.ticks().len(), 95);
}

#[test]
fn chunk_size_bounds_every_chunk() {
    let size = 1500;
    let options = WriterOptions::default()
        .chunk_size(size)
        .max_chunk_span(None);
    let mut w = LogWriter::with_options(Cursor::new(Vec::new()), "mem", &meta(), options).unwrap();
    let mut largest = 0;
    for k in 0..500 {
        let m = can_frame(k);
        largest = largest.max(prost::Message::encoded_len(&m) as u64 + 31);
        w.write_can_rx(k, &m).unwrap();
    }
    let bytes = w.finish_into_inner().unwrap().into_inner();
    let s = summary(&bytes);
    assert!(s.chunk_indexes.len() > 10);
    for idx in &s.chunk_indexes[1..] {
        assert!(
            idx.uncompressed_size < size + largest,
            "chunk of {} bytes",
            idx.uncompressed_size
        );
    }
    assert_eq!(Log::from_bytes(&bytes).unwrap().can_rx().len(), 500);
}

#[test]
fn chunks_span_less_than_the_configured_log_time() {
    // Default options: 1 s span, 1 MiB size. 100 Hz ticks over 10 s.
    let mut w = LogWriter::new(Cursor::new(Vec::new()), "mem", &meta()).unwrap();
    for k in 0..1000 {
        w.write_tick(k * 10_000_000, &tick(k)).unwrap();
    }
    let bytes = w.finish_into_inner().unwrap().into_inner();
    let s = summary(&bytes);
    assert_eq!(s.chunk_indexes.len(), 1 + 10);
    for idx in &s.chunk_indexes[1..] {
        assert!(idx.message_end_time - idx.message_start_time < 1_000_000_000);
    }
}

#[test]
fn flush_if_due_closes_only_old_chunks() {
    let options = WriterOptions::default().max_chunk_span(Some(500));
    let mut w = LogWriter::with_options(Cursor::new(Vec::new()), "mem", &meta(), options).unwrap();
    assert!(!w.flush_if_due(10_000).unwrap(), "no open chunk");
    w.write_tick(1000, &tick(0)).unwrap();
    assert!(!w.flush_if_due(1499).unwrap());
    assert!(w.has_open_chunk());
    assert!(w.flush_if_due(1500).unwrap());
    assert!(!w.has_open_chunk());
    let options = WriterOptions::default().max_chunk_span(None);
    let mut w = LogWriter::with_options(Cursor::new(Vec::new()), "mem", &meta(), options).unwrap();
    w.write_tick(0, &tick(0)).unwrap();
    assert!(!w.flush_if_due(u64::MAX).unwrap(), "span disabled");
}

#[test]
fn same_input_same_bytes() {
    assert_eq!(full_log(), full_log());
    let (a, _) = chunked_ticks(50, 7);
    let (b, _) = chunked_ticks(50, 7);
    assert_eq!(a, b);
}

#[test]
fn options_accessors() {
    let o = WriterOptions::default();
    assert_eq!(o.get_chunk_size(), WriterOptions::DEFAULT_CHUNK_SIZE);
    assert_eq!(o.get_max_chunk_span(), Some(1_000_000_000));
    assert_eq!(WriterOptions::default().chunk_size(0).get_chunk_size(), 1);
}
