//! SocketCAN against a real `vcan0` interface. Runs only where one exists
//! (`ip link add dev vcan0 type vcan && ip link set up vcan0`); elsewhere it
//! prints why it skipped and passes.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
#![cfg(target_os = "linux")]

use std::io::Write as _;
use std::time::Duration;

use recorder::socketcan_bus::SocketCanBus;
use recorder::{Bus, BusError, Frame};

const IFACE: &str = "vcan0";

/// Prints past the test harness's output capture, so the skip is visible in
/// a plain `cargo test` run.
fn skip(why: &str) {
    let _ = writeln!(std::io::stderr(), "SKIPPED vcan0 test: {why}");
}

/// Opens two sockets on vcan0, or explains why the test cannot run.
fn open_pair() -> Option<(SocketCanBus, SocketCanBus)> {
    if !std::path::Path::new("/sys/class/net").join(IFACE).exists() {
        skip(&format!(
            "no {IFACE} interface (create one with `ip link add dev {IFACE} type vcan && ip link set up {IFACE}`)"
        ));
        return None;
    }
    match (SocketCanBus::open(IFACE), SocketCanBus::open(IFACE)) {
        (Ok(a), Ok(b)) => Some((a, b)),
        (Err(BusError::Unsupported(m)), _) | (_, Err(BusError::Unsupported(m))) => {
            skip(&m);
            None
        }
        (Err(e), _) | (_, Err(e)) => panic!("{IFACE} exists but cannot be opened: {e}"),
    }
}

#[test]
fn vcan0_classic_fd_and_timestamps() {
    let Some((mut a, mut b)) = open_pair() else {
        return;
    };
    // Drain anything else on the bus.
    while b.try_recv().unwrap().is_some() {}
    let frames = [
        Frame::new(0x123, false, &[0xDE, 0xAD, 0xBE, 0xEF]).unwrap(),
        Frame::new(0x1ABC_DEF0, true, &[]).unwrap(),
        Frame::new_remote(0x300, false, 2).unwrap(),
        Frame::new_fd(0x200, false, &[7; 16], true, false).unwrap(),
    ];
    for f in &frames {
        a.send(f).unwrap();
    }
    for f in &frames {
        let got = b
            .recv(Duration::from_secs(2))
            .unwrap()
            .expect("frame on vcan0");
        assert_eq!(&got, f);
        let ts = got.timestamp_ns().expect("kernel timestamp");
        let now = recorder::hub::now_ns();
        assert!(now >= ts && now - ts < 5_000_000_000, "ts {ts} now {now}");
    }
    // Own frames do not come back.
    assert!(a.recv(Duration::from_millis(50)).unwrap().is_none());
}
