//! Fuzz target: arbitrary bytes as a DBC file, loaded strictly and leniently, then used
//! (see `fuzz/invariants.rs`). The `can-dbc` parser's panics are caught by the loader,
//! but libFuzzer's panic hook still reports them, so they are found here.

#![no_main]

use libfuzzer_sys::fuzz_target;

include!("../invariants.rs");

fuzz_target!(|data: &[u8]| check_dbc(data));
