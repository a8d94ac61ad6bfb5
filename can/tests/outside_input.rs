//! The stable counterpart of the DBC and candump fuzz targets (`fuzz/fuzz_targets/`):
//! arbitrary bytes and mutated seed files never make the loaders panic, and every candump
//! frame read writes back as a line that reads as the same frame.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use can::candump::{format_line, parse_line, CandumpReader};
use can::dbc::{Dbc, LoadMode};
use proptest::prelude::*;

const DBC_SEED: &str = include_str!("../../fuzz/seeds/dbc/ext_mux.dbc");
const CANDUMP_SEED: &str = include_str!("../../fuzz/seeds/candump/libh.log");

/// A seed with `edits` bytes replaced: small mutations keep most of the grammar.
fn mutate(seed: &str, edits: &[(usize, u8)]) -> Vec<u8> {
    let mut b = seed.as_bytes().to_vec();
    for (at, v) in edits {
        let i = at % b.len();
        b[i] = *v;
    }
    b
}

fn use_dbc(bytes: &[u8]) {
    let Ok((dbc, warnings)) = Dbc::load_bytes(bytes, "prop", LoadMode::Lenient) else {
        return;
    };
    if !warnings.is_empty() {
        assert!(Dbc::load_bytes(bytes, "prop", LoadMode::Strict).is_err());
    }
    let payload: Vec<u8> = bytes.iter().rev().take(64).copied().collect();
    for m in dbc.messages() {
        for v in m.decode_truncated(&payload).values() {
            let _ = (v.raw(), v.label());
        }
    }
}

fn use_candump(bytes: &[u8]) {
    for rec in CandumpReader::new(bytes).flatten() {
        let line = format_line("can0", &rec.frame, rec.direction);
        assert_eq!(parse_line(&line).unwrap(), rec, "{line}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn dbc_bytes_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
                             junk in proptest::collection::vec(any::<u8>(), 0..200)) {
        use_dbc(&mutate(DBC_SEED, &edits));
        use_dbc(&junk);
    }

    #[test]
    fn candump_bytes_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
                                 junk in proptest::collection::vec(any::<u8>(), 0..200)) {
        use_candump(&mutate(CANDUMP_SEED, &edits));
        use_candump(&junk);
    }
}
