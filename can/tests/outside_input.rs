//! The stable counterpart of the DBC and candump fuzz targets (`fuzz/fuzz_targets/`):
//! arbitrary bytes and mutated seed files never make the loaders panic, and every candump
//! frame read writes back as a line that reads as the same frame.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use proptest::prelude::*;

#[path = "../../fuzz/invariants.rs"]
mod invariants;
use invariants::{check_candump, check_dbc};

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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn dbc_bytes_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
                             junk in proptest::collection::vec(any::<u8>(), 0..200)) {
        check_dbc(&mutate(DBC_SEED, &edits));
        check_dbc(&junk);
    }

    #[test]
    fn candump_bytes_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
                                 junk in proptest::collection::vec(any::<u8>(), 0..200)) {
        check_candump(&mutate(CANDUMP_SEED, &edits));
        check_candump(&junk);
    }
}
