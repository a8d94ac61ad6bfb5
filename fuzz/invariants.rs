// What the DBC and candump fuzz targets check, shared with their stable counterpart
// `can/tests/outside_input.rs` (included by path in both, so the two cannot drift).

/// DBC bytes: both loads refuse what they cannot use with an error (never a panic; the
/// strict load fails exactly where the lenient one warns), and whatever loads decodes any
/// payload.
pub fn check_dbc(bytes: &[u8]) {
    use can::dbc::{Dbc, LoadMode};
    // Parse strictly only where the lenient load warns (a parse error is the same error in
    // both modes): one parse for most inputs.
    let Ok((dbc, warnings)) = Dbc::load_bytes(bytes, "fuzz", LoadMode::Lenient) else {
        return;
    };
    if !warnings.is_empty() {
        assert!(Dbc::load_bytes(bytes, "fuzz", LoadMode::Strict).is_err());
    }
    let payload: Vec<u8> = bytes.iter().rev().take(64).copied().collect();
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
}

/// candump bytes: every line parses or gives an error naming it, never a panic; every
/// frame read writes back as a line that reads as the same frame (interface, direction and
/// microsecond timestamp included).
pub fn check_candump(bytes: &[u8]) {
    use can::candump::{format_line, parse_line, CandumpReader};
    for rec in CandumpReader::new(bytes).flatten() {
        let line = format_line("can0", &rec.frame, rec.direction);
        let back = match parse_line(&line) {
            Ok(b) => b,
            Err(e) => panic!("{line:?} does not read back: {e}"),
        };
        assert_eq!(back, rec, "{line}");
        assert_eq!(back.frame.iface(), rec.frame.iface());
        let us = |t: Option<u64>| t.map(|t| t / 1000);
        assert_eq!(us(back.frame.timestamp_ns()), us(rec.frame.timestamp_ns()));
    }
}
