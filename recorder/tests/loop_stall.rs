//! A control loop that was away (the process stopped, swapped out or starved) does not
//! resume control by itself: a tick later than the operator timeout is a latched fault, the
//! valve stays closed until the operator engages again. Shorter lateness is only counted.
//! The machine is the simulated one in virtual time, so the stall is exact.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use recorder::bus::BusError;
use recorder::control::{machine_config, record, Link, RecordOptions, VirtualLink};
use recorder::frame::Frame;
use recorder::log_writer::Counters;
use recorder::sim_machine::SimMachine;
use recorder::trial::LoadedTrial;

/// The virtual machine's link, where the wait for the first deadline at or after
/// `stall_at_ns` returns `stall_ns` late (the machine ran on meanwhile, its frames queued).
struct StallLink {
    inner: VirtualLink,
    stall_at_ns: u64,
    stall_ns: u64,
    stalled: bool,
}

impl Link for StallLink {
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
        if !self.stalled && deadline_ns >= self.stall_at_ns {
            self.stalled = true;
            return self.inner.wait_until(deadline_ns + self.stall_ns, on_frame);
        }
        self.inner.wait_until(deadline_ns, on_frame)
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        self.inner.send(f)
    }
}

/// Records 5 s with a stall of `stall_ns` at 3 s; returns the log.
fn run(stall_ns: u64) -> (schema::Log, tempfile::TempDir) {
    let trial = LoadedTrial::example().unwrap();
    let machine = SimMachine::new(machine_config(&trial), &trial.dbc, &trial.roles).unwrap();
    let mut link = StallLink {
        inner: VirtualLink::new(machine, trial.allowed_tx()),
        stall_at_ns: 3_000_000_000,
        stall_ns,
        stalled: false,
    };
    let dir = tempfile::tempdir().unwrap();
    let opts = RecordOptions {
        out_dir: dir.path().to_path_buf(),
        listen_only: false,
        duration: Some(5.0),
        bus_name: "sim (virtual, stalling)".into(),
        fail_after_bytes: None,
        first_deadline_ns: recorder::control::VIRTUAL_TICK_OFFSET_NS,
    };
    let counters = Arc::new(Counters::default());
    let summary = record(&trial, &mut link, &opts, &AtomicBool::new(false), counters).unwrap();
    (schema::Log::open(&summary.writer.files[0]).unwrap(), dir)
}

#[test]
fn a_stall_longer_than_the_operator_timeout_disarms_and_latches() {
    let (log, _dir) = run(600_000_000);
    let late = log
        .ticks()
        .iter()
        .find(|(_, t)| t.lateness > 0.5)
        .map(|(lt, t)| (*lt, *t))
        .expect("the late tick");
    let (lt, tick) = late;
    // The late tick itself sends nothing (u = 0, the enable bit clear)...
    assert!(
        tick.u == 0.0 && !tick.enabled && tick.overridden,
        "{tick:?}"
    );
    // ...for the latched cause...
    let fault = log
        .faults()
        .iter()
        .find(|(_, f)| f.latched && f.cause.contains("control loop stalled"))
        .unwrap_or_else(|| panic!("{:?}", log.faults()));
    assert_eq!(fault.0, lt);
    assert!(fault.1.code & controller::faults::DEADLINE != 0);
    // ...and nothing after it either: the operator never gave a new engaging edge.
    let before: Vec<_> = log.ticks().iter().filter(|(t, _)| *t < lt).collect();
    assert!(
        before.iter().any(|(_, t)| t.u != 0.0),
        "engaged before the stall"
    );
    assert!(log
        .ticks()
        .iter()
        .filter(|(t, _)| *t >= lt)
        .all(|(_, t)| t.u == 0.0 && !t.enabled));
    // The heartbeat says why: FaultCode 10, TickOverrun.
    let hb: Vec<_> = log
        .can_tx()
        .iter()
        .filter(|(t, f)| f.id == 0x7A0 && *t >= lt)
        .collect();
    assert!(hb.iter().any(|(_, f)| f.data[1] == 10), "{hb:?}");
}

#[test]
fn a_late_tick_within_the_operator_timeout_only_counts() {
    let (log, _dir) = run(30_000_000);
    let (lt, tick) = log
        .ticks()
        .iter()
        .find(|(_, t)| t.lateness > 0.025)
        .map(|(lt, t)| (*lt, *t))
        .expect("the late tick");
    assert!(tick.enabled && tick.u != 0.0, "{tick:?}");
    assert!(
        log.faults().iter().all(|(_, f)| !f.latched),
        "{:?}",
        log.faults()
    );
    assert!(log
        .ticks()
        .iter()
        .filter(|(t, _)| *t > lt)
        .all(|(_, t)| t.enabled));
}
