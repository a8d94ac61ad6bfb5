//! Sent frames on a bus that confirms them (SocketCAN's own-message echo): each is logged
//! when its echo comes, with the echo's timestamp; one that never comes, or that a later
//! frame's echo passes over, did not reach the bus and is a latched bus fault. The bus here
//! is the simulated machine in virtual time with echoes added, so every case is exact and
//! reproducible; the kernel test does the same on vcan.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::collections::VecDeque;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use recorder::bus::BusError;
use recorder::control::{machine_config, record, Link, RecordOptions, RecordSummary, VirtualLink};
use recorder::frame::Frame;
use recorder::log_writer::Counters;
use recorder::sim_machine::SimMachine;
use recorder::trial::LoadedTrial;

/// Echo delay after the send [ns] (a frame's time on a 500 kbit/s bus, about).
const ECHO_NS: u64 = 250_000;

/// Which echoes the bus withholds.
#[derive(Clone, Copy)]
enum Withhold {
    None,
    /// Every echo from this time on [ns] (nobody acknowledges any more).
    From(u64),
    /// The echo of the n-th frame sent (0-based).
    Nth(u64),
    /// The echo of the n-th frame sent, dropped by the kernel with our receive queue full
    /// (the drop count says so).
    DroppedEcho(u64),
    /// From `.0` for `.1` [ns] the socket is behind a backlog (a burst): the frames read
    /// are old (stamped 20 ms before `.0`, before any send whose echo waits) and no echo
    /// comes; then all of them come.
    Backlog(u64, u64),
    /// None, but from this time on [ns] another node sends a copy of the recorder's next
    /// frame (a second commander on the bus).
    Foreign(u64),
}

/// The virtual machine's link, plus an echo of every frame sent, handed back on the next
/// wait (stamped `ECHO_NS` after the send), except those withheld.
struct EchoLink {
    inner: VirtualLink,
    echoes: VecDeque<(u64, Frame)>,
    withhold: Withhold,
    sent: u64,
    open: bool,
    /// Another node's frames, delivered as received (not echoes).
    foreign: Vec<(u64, Frame)>,
    /// Frames "the kernel" dropped so far.
    dropped: u64,
}

impl Link for EchoLink {
    fn now_ns(&self) -> u64 {
        self.inner.now_ns()
    }
    fn log_time_ns(&self, loop_ns: u64) -> u64 {
        self.inner.log_time_ns(loop_ns)
    }
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError> {
        let behind = match self.withhold {
            Withhold::Backlog(at, len) => (at..at + len).contains(&deadline_ns).then_some(at),
            _ => None,
        };
        let echoes = if behind.is_some() {
            VecDeque::new()
        } else {
            std::mem::take(&mut self.echoes)
        };
        let open = self.open;
        // The machine's frames first, then the echoes due (both in time order is not
        // needed: the loop takes whatever came before the deadline).
        self.inner.wait_until(deadline_ns, &mut |f, t| {
            if open {
                match behind {
                    Some(at) => on_frame(f.with_timestamp_ns(Some(at - 20_000_000)), t),
                    None => on_frame(f, t),
                }
            }
        })?;
        for (t, f) in echoes {
            if open {
                on_frame(f.with_echo(true).with_timestamp_ns(Some(t)), t);
            }
        }
        for (t, f) in std::mem::take(&mut self.foreign) {
            on_frame(f.with_timestamp_ns(Some(t)), t);
        }
        Ok(())
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        if !self.open {
            return Err(BusError::Closed("closed".into()));
        }
        self.inner.send(f)?;
        let n = self.sent;
        self.sent += 1;
        let now = self.inner.now_ns();
        let withheld = match self.withhold {
            Withhold::None | Withhold::Backlog(..) => false,
            Withhold::From(t) => now >= t,
            Withhold::Nth(k) => n == k,
            Withhold::DroppedEcho(k) => {
                if n == k {
                    self.dropped += 1;
                }
                n == k
            }
            Withhold::Foreign(t) => {
                if now >= t && self.foreign.is_empty() && n % 2 == 1 {
                    self.foreign.push((now + 2 * ECHO_NS, *f));
                    self.withhold = Withhold::None;
                }
                false
            }
        };
        if !withheld {
            self.echoes.push_back((now + ECHO_NS, *f));
        }
        Ok(())
    }
    fn is_open(&self) -> bool {
        self.open
    }
    fn confirms_tx(&self) -> bool {
        self.open
    }
    fn rx_dropped(&self) -> u64 {
        self.dropped
    }
    fn close(&mut self) {
        self.open = false;
        self.echoes.clear();
    }
    fn reopen(&mut self) -> Result<bool, BusError> {
        self.open = true;
        Ok(true)
    }
}

fn run(withhold: Withhold, seconds: f64) -> (RecordSummary, schema::Log, tempfile::TempDir) {
    let trial = LoadedTrial::example().unwrap();
    let machine = SimMachine::new(machine_config(&trial), &trial.dbc, &trial.roles).unwrap();
    let mut link = EchoLink {
        inner: VirtualLink::new(machine, trial.allowed_tx()),
        echoes: VecDeque::new(),
        withhold,
        sent: 0,
        open: true,
        foreign: Vec::new(),
        dropped: 0,
    };
    let dir = tempfile::tempdir().unwrap();
    let opts = RecordOptions {
        out_dir: dir.path().to_path_buf(),
        listen_only: false,
        duration: Some(seconds),
        bus_name: "sim (virtual, echoing)".into(),
        fail_after_bytes: None,
        first_deadline_ns: recorder::control::VIRTUAL_TICK_OFFSET_NS,
    };
    let summary = record(
        &trial,
        &mut link,
        &opts,
        &AtomicBool::new(false),
        Arc::new(Counters::default()),
    )
    .unwrap();
    let log = schema::Log::open(&summary.writer.files[0]).unwrap();
    (summary, log, dir)
}

/// The latched send faults (a frame that did not go out): (log time, cause).
fn bus_faults(log: &schema::Log) -> Vec<(u64, String)> {
    log.faults()
        .iter()
        .filter(|(_, f)| f.latched && f.code & controller::faults::TX != 0)
        .map(|(t, f)| (*t, f.cause.clone()))
        .collect()
}

#[test]
fn every_confirmed_frame_is_logged_once_with_its_echo_time() {
    let (summary, log, _dir) = run(Withhold::None, 3.0);
    let tx = log.can_tx();
    assert_eq!(
        tx.len() as u64,
        summary.frames_tx,
        "each sent frame logged once"
    );
    assert!(tx.len() > 500);
    for (t, f) in tx {
        assert_eq!(f.kernel_timestamp_ns, t + ECHO_NS, "{f:?} logged at {t}");
    }
    assert_eq!(summary.frames_tx_unconfirmed, 0);
    assert!(bus_faults(&log).is_empty(), "{:?}", bus_faults(&log));
    // Echoes are not received frames.
    assert!(log
        .can_rx()
        .iter()
        .all(|(_, f)| f.id != 0x200 && f.id != 0x7A0));
    assert!(log
        .metadata()
        .get("tx_confirmation")
        .is_some_and(|v| v.starts_with("echo")));
}

#[test]
fn echoes_that_stop_coming_are_a_bus_fault_within_the_timeout() {
    let stop_ns = 2_000_000_000;
    let (summary, log, _dir) = run(Withhold::From(stop_ns), 3.0);
    let faults = bus_faults(&log);
    let (t, cause) = faults.first().expect("a bus fault");
    assert!(cause.contains("never confirmed"), "{cause}");
    // Found on the first tick after the 50 ms timeout of the first frame withheld.
    assert!(
        *t > stop_ns + 50_000_000 && *t <= stop_ns + 70_000_000,
        "fault at {t}"
    );
    // The fault's tick closed the valve.
    let tick = log.ticks().iter().find(|(lt, _)| lt == t).unwrap().1;
    assert!(tick.u == 0.0 && tick.overridden, "{tick:?}");
    // The frames withheld are logged, without a timestamp, and counted.
    let unconfirmed: Vec<_> = log
        .can_tx()
        .iter()
        .filter(|(_, f)| f.kernel_timestamp_ns == 0)
        .collect();
    assert!(!unconfirmed.is_empty());
    assert_eq!(unconfirmed.len() as u64, summary.frames_tx_unconfirmed);
    assert!(unconfirmed.iter().all(|(lt, _)| *lt >= stop_ns));
    assert!(log
        .can_tx()
        .iter()
        .all(|(lt, f)| f.kernel_timestamp_ns != 0 || *lt >= stop_ns));
    assert_eq!(log.can_tx().len() as u64, summary.frames_tx);
}

#[test]
fn an_echo_passed_over_by_a_later_one_is_a_loss_on_that_tick() {
    // Frame 200 is in tick 100 (two frames a tick): its successor's echo comes with it.
    let (summary, log, _dir) = run(Withhold::Nth(200), 3.0);
    let faults = bus_faults(&log);
    let (t, cause) = faults.first().expect("a bus fault");
    assert!(cause.contains("1 sent frame(s) never confirmed"), "{cause}");
    let lost: Vec<_> = log
        .can_tx()
        .iter()
        .filter(|(_, f)| f.kernel_timestamp_ns == 0)
        .collect();
    assert!(!lost.is_empty());
    let (sent_at, _) = lost[0];
    // Found on the next tick, not after the timeout.
    assert!(
        *t > *sent_at && *t <= sent_at + 10_000_000,
        "{t} vs {sent_at}"
    );
    assert_eq!(log.can_tx().len() as u64, summary.frames_tx);
}

#[test]
fn another_node_sending_the_recorders_own_ids_is_a_latched_fault() {
    let at = 2_000_000_000;
    let (_, log, _dir) = run(Withhold::Foreign(at), 3.0);
    let fault = log
        .faults()
        .iter()
        .find(|(_, f)| f.latched && f.cause.contains("two commanders"))
        .unwrap_or_else(|| panic!("{:?}", log.faults()));
    assert!(fault.0 > at && fault.0 <= at + 20_000_000, "{}", fault.0);
    let (lt, _) = fault;
    assert!(log
        .ticks()
        .iter()
        .filter(|(t, _)| t >= lt)
        .all(|(_, t)| t.u == 0.0 && !t.enabled));
    // The copy is logged as received, the original as sent (confirmed by its echo).
    assert!(log
        .can_rx()
        .iter()
        .any(|(_, f)| f.id == 0x200 || f.id == 0x7A0));
    assert!(log.can_tx().iter().all(|(_, f)| f.kernel_timestamp_ns != 0));
}

#[test]
fn an_echo_the_kernel_dropped_is_a_receive_fault_not_a_lost_frame() {
    let (summary, log, _dir) = run(Withhold::DroppedEcho(200), 3.0);
    let causes: Vec<_> = log
        .faults()
        .iter()
        .filter(|(_, f)| f.latched)
        .map(|(_, f)| f.cause.clone())
        .collect();
    assert!(
        causes
            .iter()
            .any(|c| c.contains("the kernel dropped 1 received frames")),
        "{causes:?}"
    );
    assert!(
        !causes.iter().any(|c| c.contains("never confirmed")),
        "{causes:?}"
    );
    assert_eq!(summary.frames_rx_dropped, 1);
    // The frame is logged, unconfirmed (its echo is unknown, not proof of a loss).
    assert_eq!(
        log.can_tx()
            .iter()
            .filter(|(_, f)| f.kernel_timestamp_ns == 0)
            .count(),
        1
    );
    assert_eq!(log.can_tx().len() as u64, summary.frames_tx);
}

#[test]
fn echoes_behind_a_backlog_are_late_not_lost() {
    // 120 ms behind a burst: longer than the 50 ms timeout, but the loop is still reading
    // frames from before the sends, so the echoes are not due yet.
    let at = 2_000_000_000;
    let (summary, log, _dir) = run(Withhold::Backlog(at, 120_000_000), 3.0);
    let causes: Vec<_> = log.faults().iter().map(|(_, f)| f.cause.clone()).collect();
    assert!(
        !causes.iter().any(|c| c.contains("never confirmed")),
        "{causes:?}"
    );
    assert_eq!(summary.frames_tx_unconfirmed, 0, "{causes:?}");
    assert!(log.can_tx().iter().all(|(_, f)| f.kernel_timestamp_ns != 0));
}
