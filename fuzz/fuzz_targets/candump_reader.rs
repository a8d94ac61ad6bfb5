//! Fuzz target: arbitrary bytes as a `candump -L` file, read and written back (see
//! `fuzz/invariants.rs`).

#![no_main]

use libfuzzer_sys::fuzz_target;

include!("../invariants.rs");

fuzz_target!(|data: &[u8]| check_candump(data));
