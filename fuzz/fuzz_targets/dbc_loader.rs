//! Fuzz target: arbitrary bytes as a DBC file. Both loads (strict and lenient) must
//! refuse what they cannot use with an error, never panic (the `can-dbc` parser's panics
//! are caught, but libFuzzer's panic hook still reports them, so they are found here);
//! whatever loads must decode and encode any payload without panicking.

#![no_main]

use can::dbc::{Dbc, LoadMode};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The strict load differs from the lenient one only where the lenient one warns (a
    // parse error is the same error in both): parse twice only then.
    let Ok((dbc, warnings)) = Dbc::load_bytes(data, "fuzz", LoadMode::Lenient) else {
        return;
    };
    if !warnings.is_empty() {
        assert!(Dbc::load_bytes(data, "fuzz", LoadMode::Strict).is_err());
    }
    let payload: Vec<u8> = data.iter().rev().take(64).copied().collect();
    for m in dbc.messages() {
        for v in m.decode_truncated(&payload).values() {
            let _ = (v.raw(), v.label());
        }
        let values: Vec<(&str, f64)> = m
            .signals()
            .iter()
            .map(|s| (s.name(), s.decode(&payload)))
            .collect();
        let _ = m.encode(&values);
    }
});
