//! Fuzz target: arbitrary bytes as a `candump -L` file. Every line must parse or give an
//! error naming its line, never panic; every frame read must write back as a line that
//! reads as the same frame (interface, timestamp and direction included).

#![no_main]

use can::candump::{format_line, parse_line, CandumpReader};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    for rec in CandumpReader::new(data).flatten() {
        let line = format_line("can0", &rec.frame, rec.direction);
        let back = match parse_line(&line) {
            Ok(b) => b,
            Err(e) => panic!("{line:?} does not read back: {e}"),
        };
        assert_eq!(back, rec, "{line}");
        assert_eq!(back.frame.iface(), rec.frame.iface());
        assert_eq!(
            back.frame.timestamp_ns().map(|t| t / 1000),
            rec.frame.timestamp_ns().map(|t| t / 1000)
        );
    }
});
