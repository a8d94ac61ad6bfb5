//! Logs of schema version 1 (the golden logs in `logs/`, written before the frame record
//! kept a remote frame's DLC and each frame's interface) still read with this build, and
//! their frame records convert to frames as they did.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use std::path::Path;

#[test]
fn version_1_golden_logs_read_and_their_frames_convert() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../logs");
    let mut logs = 0;
    let mut frames = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "mcap") {
            continue;
        }
        let log = schema::Log::open(&p).unwrap();
        // The golden logs recorded since (the swing-compressible trials) are of the
        // current version; the others stay version 1 on purpose.
        if log.schema_version() != 1 {
            assert_eq!(
                log.schema_version(),
                schema::SCHEMA_VERSION,
                "{}",
                p.display()
            );
            continue;
        }
        assert!(log.schema_version() < schema::SCHEMA_VERSION);
        for (_, m) in log.can_rx().iter().chain(log.can_tx()) {
            assert_eq!(m.dlc, 0, "a version 1 record has no dlc");
            let f = can::record::from_record(m).unwrap();
            assert_eq!(f.len(), m.data.len());
            assert_eq!(f.iface().as_str(), m.bus);
            frames += 1;
        }
        logs += 1;
    }
    assert!(logs >= 11, "{logs} golden logs");
    assert!(frames > 0, "the golden logs hold CAN frames");
}
