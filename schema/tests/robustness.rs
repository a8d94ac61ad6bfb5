//! No input makes the reader or `recover` panic: every truncation of a valid log, and
//! random byte flips and garbage, give an `Err` (or, for harmless damage, an `Ok`), never a
//! panic, and never a caught parser panic either.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

mod common;

use common::*;
use schema::{recover_bytes, Log, SchemaError};

/// A small deterministic PRNG (xorshift64*), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn no_parser_panic<T>(r: &Result<T, SchemaError>, what: &str) {
    if let Err(SchemaError::ParserPanic { what: p, .. }) = r {
        panic!("{what}: the MCAP parser panicked (caught): {p}");
    }
}

/// Reads `bytes` strictly and leniently; checks no panic escapes or was caught.
fn read_all_ways(bytes: &[u8], what: &str) -> bool {
    let strict = Log::from_bytes_named(bytes, what);
    no_parser_panic(&strict, what);
    let recovered = recover_bytes(bytes, what);
    no_parser_panic(&recovered, what);
    if let Ok((repaired, report)) = &recovered {
        // What recover writes is always a valid MCAP file.
        assert!(mcap::Summary::read(repaired).is_ok(), "{what}: {report}");
        let again = Log::from_bytes_named(repaired, what);
        no_parser_panic(&again, what);
    }
    strict.is_ok()
}

#[test]
fn every_truncation_is_refused_without_panic() {
    let bytes = small_log();
    assert!(Log::from_bytes(&bytes).is_ok());
    // Every byte through the header, metadata and definitions, and through the end of
    // the summary (where most record kinds are); every 7th byte in between.
    let dense = 2048.min(bytes.len());
    let tail = bytes.len().saturating_sub(1024).max(dense);
    let cuts = (0..dense)
        .chain((dense..tail).step_by(7))
        .chain(tail..bytes.len());
    let mut tried = 0;
    for cut in cuts {
        let ok = read_all_ways(&bytes[..cut], &format!("cut at {cut}"));
        assert!(
            !ok,
            "a log cut at byte {cut} of {} was accepted",
            bytes.len()
        );
        tried += 1;
    }
    assert!(
        tried > 2048 + 1024 + 500,
        "{tried} cuts of {} bytes",
        bytes.len()
    );
}

#[test]
fn truncation_errors_say_truncated() {
    let bytes = full_log();
    for cut in (9..bytes.len()).step_by(97) {
        let err = Log::from_bytes_named(&bytes[..cut], "x.mcap").unwrap_err();
        assert!(
            matches!(err, SchemaError::Truncated { .. }),
            "cut at {cut}: {err}"
        );
    }
}

#[test]
fn random_byte_flips_never_panic() {
    let bytes = full_log();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut refused = 0;
    for i in 0..3000 {
        let mut damaged = bytes.clone();
        let flips = 1 + rng.below(4);
        for _ in 0..flips {
            let at = rng.below(damaged.len());
            damaged[at] ^= 1 << rng.below(8);
        }
        if !read_all_ways(&damaged, &format!("flip round {i}")) {
            refused += 1;
        }
    }
    // CRCs cover the data and summary sections: almost every flip is caught.
    assert!(
        refused > 2900,
        "only {refused} of 3000 damaged logs refused"
    );
}

#[test]
fn random_bytes_overwritten_and_garbage_never_panic() {
    let bytes = full_log();
    let mut rng = Rng(42);
    for i in 0..1000 {
        let mut damaged = bytes.clone();
        // Overwrite a run of bytes with random values (hits length fields hard).
        let at = rng.below(damaged.len());
        let len = 1 + rng.below(16);
        for b in damaged.iter_mut().skip(at).take(len) {
            *b = rng.next() as u8;
        }
        read_all_ways(&damaged, &format!("overwrite round {i}"));
    }
    // Pure garbage after a valid magic.
    for i in 0..300 {
        let mut g = mcap::MAGIC.to_vec();
        let n = rng.below(4096);
        g.extend((0..n).map(|_| rng.next() as u8));
        assert!(!read_all_ways(&g, &format!("garbage {i}")));
    }
}

#[test]
fn hostile_lengths_are_refused() {
    // A metadata record claiming a 4 GiB string, and an attachment record whose data
    // length leaves no room for its CRC: both have tripped MCAP parsers.
    let mut g = mcap::MAGIC.to_vec();
    // Header record: opcode 1, length 8, two empty strings.
    g.push(0x01);
    g.extend(8u64.to_le_bytes());
    g.extend([0u8; 8]);
    // Metadata record: name length 0xFFFF_FFF0.
    g.push(0x0c);
    g.extend(8u64.to_le_bytes());
    g.extend(0xFFFF_FFF0u32.to_le_bytes());
    g.extend([0u8; 4]);
    assert!(!read_all_ways(&g, "huge string"));

    let mut g = mcap::MAGIC.to_vec();
    g.push(0x01);
    g.extend(8u64.to_le_bytes());
    g.extend([0u8; 8]);
    // Attachment: times, empty name, empty media type, data length 0, and no CRC.
    let mut body = Vec::new();
    body.extend([0u8; 16]);
    body.extend([0u8; 8]);
    body.extend(0u64.to_le_bytes());
    g.push(0x09);
    g.extend((body.len() as u64).to_le_bytes());
    g.extend(&body);
    assert!(!read_all_ways(&g, "short attachment"));
}
