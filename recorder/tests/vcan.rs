//! SocketCAN against a real `vcan` interface (`EXCAVLOG_VCAN`, default `vcan0`; it
//! must carry CAN FD: `ip link add dev vcan0 type vcan && ip link set vcan0 mtu 72 up`).
//! Runs only where one exists; elsewhere it prints why it skipped and passes, unless
//! `EXCAVLOG_VCAN_REQUIRED=1` (the kernel test, `tests/kernel/`, runs it in a guest
//! that has one), where not running is a failure.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
#![cfg(target_os = "linux")]

use std::io::Write as _;
use std::time::Duration;

use recorder::bus::socketcan::SocketCanBus;
use recorder::{Bus, BusError, Frame};

/// The interface under test.
fn iface() -> String {
    std::env::var("EXCAVLOG_VCAN").unwrap_or_else(|_| "vcan0".into())
}

/// Prints past the test harness's output capture, so the skip is visible in
/// a plain `cargo test` run; fails instead under `EXCAVLOG_VCAN_REQUIRED=1`.
fn skip(why: &str) {
    assert!(
        std::env::var("EXCAVLOG_VCAN_REQUIRED").as_deref() != Ok("1"),
        "EXCAVLOG_VCAN_REQUIRED=1 but the vcan test cannot run: {why}"
    );
    let _ = writeln!(std::io::stderr(), "SKIPPED vcan test: {why}");
}

/// Opens two sockets on vcan0, or explains why the test cannot run.
fn open_pair() -> Option<(SocketCanBus, SocketCanBus)> {
    let iface = iface();
    let iface = iface.as_str();
    if !std::path::Path::new("/sys/class/net").join(iface).exists() {
        skip(&format!(
            "no {iface} interface (create one with `ip link add dev {iface} type vcan && ip link set {iface} mtu 72 up`)"
        ));
        return None;
    }
    match (SocketCanBus::open(iface), SocketCanBus::open(iface)) {
        (Ok(a), Ok(b)) => Some((a, b)),
        (Err(BusError::Unsupported(m)), _) | (_, Err(BusError::Unsupported(m))) => {
            skip(&m);
            None
        }
        (Err(e), _) | (_, Err(e)) => panic!("{iface} exists but cannot be opened: {e}"),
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
            .expect("frame on the vcan interface");
        assert_eq!(&got, f);
        assert!(!got.is_echo(), "another socket's frame is no echo: {got:?}");
        let ts = got.timestamp_ns().expect("kernel timestamp");
        let now = recorder::bus::hub::now_ns();
        assert!(now >= ts && now - ts < 5_000_000_000, "ts {ts} now {now}");
        // The sender gets its own frame back, in order, marked as the confirmation,
        // stamped when the kernel passed it on (the same moment the listener's copy was).
        let echo = a
            .recv(Duration::from_secs(2))
            .unwrap()
            .expect("the echo of a sent frame");
        assert_eq!(&echo, f);
        assert!(echo.is_echo(), "{echo:?}");
        let ets = echo.timestamp_ns().expect("kernel timestamp on the echo");
        assert!(ets.abs_diff(ts) <= 1_000_000, "echo {ets} vs listener {ts}");
    }
    assert!(a.confirms_tx());
    assert!(a.recv(Duration::from_millis(50)).unwrap().is_none());
}

/// Without `confirm_tx`, nothing comes back.
#[test]
fn without_confirmation_own_frames_do_not_come_back() {
    use recorder::bus::socketcan::SocketCanConfig;
    let Some((_, mut b)) = open_pair() else {
        return;
    };
    let cfg = SocketCanConfig {
        confirm_tx: false,
        ..SocketCanConfig::default()
    };
    let mut a = SocketCanBus::open_with(&iface(), cfg).unwrap();
    while a.try_recv().unwrap().is_some() {}
    while b.try_recv().unwrap().is_some() {}
    let f = Frame::new(0x456, false, &[9]).unwrap();
    a.send(&f).unwrap();
    assert_eq!(b.recv(Duration::from_secs(2)).unwrap(), Some(f));
    assert!(!a.confirms_tx());
    assert!(a.recv(Duration::from_millis(50)).unwrap().is_none());
}

/// With hardware timestamps asked for (`socketcan://IFACE?timestamps=hardware`), frames
/// still carry the kernel's software timestamp (the loop's freshness needs it); vcan has
/// no hardware clock, so the hardware timestamp stays absent.
#[test]
fn hardware_mode_keeps_the_kernel_timestamp() {
    use recorder::bus::socketcan::{SocketCanConfig, TimestampMode};
    let Some((mut a, _)) = open_pair() else {
        return;
    };
    let iface = iface();
    let cfg = SocketCanConfig {
        timestamps: TimestampMode::Hardware,
        ..SocketCanConfig::default()
    };
    let mut b = SocketCanBus::open_with(&iface, cfg).unwrap();
    while b.try_recv().unwrap().is_some() {}
    let f = Frame::new(0x321, false, &[1, 2, 3]).unwrap();
    a.send(&f).unwrap();
    let got = b.recv(Duration::from_secs(2)).unwrap().expect("frame");
    assert_eq!(got, f);
    assert!(
        got.timestamp_ns().is_some(),
        "kernel timestamp in hardware mode"
    );
    assert_eq!(
        got.hw_timestamp_ns(),
        None,
        "vcan has no hardware timestamps"
    );
    assert!(b.local_timestamps());
}

/// A receiver that does not read while a burst comes loses frames in the kernel; it is
/// told how many (`SO_RXQ_OVFL`): what it reads plus what was dropped is what was sent.
#[test]
fn a_full_receive_queue_is_counted_not_silent() {
    let Some((mut a, mut b)) = open_pair() else {
        return;
    };
    while b.try_recv().unwrap().is_some() {}
    let start = b.rx_dropped();
    let f = Frame::new(0x555, false, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    let mut sent = 0u64;
    for _ in 0..200_000 {
        match a.send(&f) {
            Ok(()) => sent += 1,
            Err(BusError::TxOverflow { .. }) => {}
            Err(e) => panic!("{e}"),
        }
    }
    let mut read = 0u64;
    while let Some(got) = b.recv(Duration::from_millis(200)).unwrap() {
        if got == f {
            read += 1;
        }
    }
    // The kernel reports the count with the next frame queued after a drop (a full queue
    // takes none until it is read): one more.
    a.send(&f).unwrap();
    sent += 1;
    while let Some(got) = b.recv(Duration::from_millis(200)).unwrap() {
        if got == f {
            read += 1;
        }
    }
    let dropped = b.rx_dropped() - start;
    assert!(dropped > 0, "sent {sent}, read {read}: no drop reported");
    // (Frames can also be dropped before any socket, in the device's backlog.)
    assert!(
        read + dropped <= sent,
        "read {read} + dropped {dropped} > sent {sent}"
    );
    assert!(
        read + dropped >= sent / 2,
        "read {read} + dropped {dropped} of {sent}"
    );
}

/// A classic 8-byte frame's raw DLC (9..15) is kept as the kernel delivered it.
#[test]
fn a_raw_dlc_is_kept() {
    let Some((mut a, mut b)) = open_pair() else {
        return;
    };
    while b.try_recv().unwrap().is_some() {}
    let f = Frame::new(0x123, false, &[0x11; 8])
        .unwrap()
        .with_raw_dlc(14)
        .unwrap();
    a.send(&f).unwrap();
    let got = b.recv(Duration::from_secs(2)).unwrap().expect("frame");
    assert_eq!(got.len8_dlc(), Some(14), "{got:?}");
}
