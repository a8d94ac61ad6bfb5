//! The recorder's whole tick (decode, safety, controller, send) driven in virtual time by
//! random bus traffic, checked against SPEC §8.1's invariant with a reference written
//! here from the SPEC alone: every spool command frame with `u ≠ 0` must follow an
//! engaging edge (Enable 0 then 1 in consecutive good operator frames, dead-man held, a
//! fresh gyro), with no fault since, a fresh gyro (≤ 2 periods) and operator frame
//! (≤ 5 periods), and the dead-man and Enable held in the newest operator frame.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use recorder::bus::BusError;
use recorder::control::{record, Link, RecordOptions};
use recorder::log_writer::Counters;
use recorder::roles::OperatorInput;
use recorder::trial::LoadedTrial;
use recorder::{Frame, RoleCodecs, Roles};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

const P: u64 = 10_000_000;

#[derive(Debug, Clone)]
enum Ev {
    Frame(Frame),
    BusError,
}

/// A bus that plays a script in virtual time and keeps what the recorder sent.
struct ScriptedLink {
    events: Vec<(u64, Ev)>,
    next: usize,
    now: u64,
    open: bool,
    checker: Checker,
    codecs: RoleCodecs,
}

/// The reference: what SPEC §8.1 allows, from the frames the recorder was given.
#[derive(Default)]
struct Checker {
    gyro_good: Option<u64>,
    gyro_counter: Option<u8>,
    op_good: Option<u64>,
    op_counter: Option<u8>,
    /// Enable of the previous operator frame, if it was good and nothing bad came since.
    prev_enable: Option<bool>,
    /// Enable and dead-man of the newest good operator frame.
    held: bool,
    /// An engaging edge came and nothing bad since.
    edge: bool,
    nonzero_ticks: u64,
    ticks: u64,
    edges: u64,
    bad_events: u64,
}

impl Checker {
    fn bad(&mut self) {
        self.edge = false;
        self.prev_enable = None;
        self.bad_events += 1;
    }
    fn gyro_fresh(&self, t: u64) -> bool {
        self.gyro_good.is_some_and(|g| t - g <= 2 * P)
    }
    fn on_frame(&mut self, codecs: &RoleCodecs, f: &Frame, t: u64) {
        if codecs.gyro.matches(f) {
            match codecs.gyro.decode(f) {
                Ok(r) => {
                    let prev = self.gyro_counter.replace(r.counter);
                    match prev {
                        Some(p) if p == r.counter => {} // repeated: not a sample
                        Some(p) if (p + 1) % 16 != r.counter => {
                            self.bad();
                            self.gyro_good = Some(t);
                        }
                        _ => self.gyro_good = Some(t),
                    }
                }
                Err(_) => self.bad(),
            }
        } else if codecs.operator.matches(f) {
            match codecs.operator.decode(f) {
                Ok(o) => {
                    let c = o.counter.unwrap();
                    let prev = self.op_counter.replace(c);
                    if prev == Some(c) {
                        return;
                    }
                    self.op_good = Some(t);
                    if prev.is_some_and(|p| (p + 1) % 16 != c) {
                        self.bad();
                        self.held = o.enable && o.dead_man;
                        return;
                    }
                    self.held = o.enable && o.dead_man;
                    if !self.held {
                        self.edge = false;
                    }
                    if self.prev_enable == Some(false)
                        && o.enable
                        && o.dead_man
                        && self.gyro_fresh(t)
                    {
                        self.edge = true;
                        self.edges += 1;
                    }
                    self.prev_enable = Some(o.enable);
                }
                Err(_) => {
                    self.bad();
                }
            }
        }
    }
    /// At a tick: staleness is a fault.
    fn on_tick(&mut self, t: u64) {
        let op_fresh = self.op_good.is_some_and(|o| t - o <= 5 * P);
        if self.edge && !(self.gyro_fresh(t) && op_fresh) {
            self.bad();
        }
        self.ticks += 1;
    }
    fn allows_nonzero(&self) -> bool {
        self.edge && self.held
    }
}

impl Link for ScriptedLink {
    fn now_ns(&self) -> u64 {
        self.now
    }
    fn log_time_ns(&self, loop_ns: u64) -> u64 {
        loop_ns
    }
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError> {
        while self.next < self.events.len() && self.events[self.next].0 <= deadline_ns {
            let (t, ev) = self.events[self.next].clone();
            self.next += 1;
            if !self.open {
                continue; // the bus is down: the frame is lost
            }
            match ev {
                Ev::Frame(f) => {
                    self.checker.on_frame(&self.codecs, &f, t);
                    on_frame(f, t);
                }
                Ev::BusError => {
                    self.checker.bad();
                    self.now = t;
                    return Err(BusError::Closed("scripted bus error".into()));
                }
            }
        }
        self.now = self.now.max(deadline_ns);
        self.checker.on_tick(self.now);
        Ok(())
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        assert!(self.open, "sent on a closed bus");
        if self.codecs.spool.matches(f) {
            let cmd = self.codecs.spool.decode(f).unwrap();
            assert!(cmd.u.is_finite() && cmd.u.abs() <= 1.0, "{cmd:?}");
            if cmd.u != 0.0 || cmd.enable {
                assert!(
                    self.checker.allows_nonzero(),
                    "u = {} (enable {}) sent at {} ms without an engaging edge, fresh inputs \
                     and the switches held",
                    cmd.u,
                    cmd.enable,
                    self.now / 1_000_000
                );
                self.checker.nonzero_ticks += 1;
            }
        }
        Ok(())
    }
    fn is_open(&self) -> bool {
        self.open
    }
    fn close(&mut self) {
        self.open = false;
    }
    fn reopen(&mut self) -> Result<bool, BusError> {
        self.open = true;
        Ok(true)
    }
}

/// One period's traffic, as drawn.
#[derive(Debug, Clone)]
struct Step {
    gyro: u8,   // 0 normal, 1 lost, 2 bad CRC, 3 duplicated, 4 late by 3 periods' jitter
    op: u8,     // same codes for the operator frame (sent every other period)
    switch: u8, // operator intent change: 0 keep, 1 release all, 2 enable-only, 3 both
    bus_error: bool,
    jitter: u64, // arrival jitter [ns]
}

fn step() -> impl Strategy<Value = Step> {
    (
        prop_oneof![90 => Just(0u8), 3 => Just(1u8), 2 => Just(2u8), 3 => Just(3u8), 2 => Just(4u8)],
        prop_oneof![90 => Just(0u8), 3 => Just(1u8), 2 => Just(2u8), 3 => Just(3u8), 2 => Just(4u8)],
        prop_oneof![94 => Just(0u8), 3 => Just(1u8), 1 => Just(2u8), 2 => Just(3u8)],
        prop::bool::weighted(0.003),
        0u64..3_000_000,
    )
        .prop_map(|(gyro, op, switch, bus_error, jitter)| Step {
            gyro,
            op,
            switch,
            bus_error,
            jitter,
        })
}

fn script(codecs: &RoleCodecs, steps: &[Step]) -> Vec<(u64, Ev)> {
    let mut ev = Vec::new();
    let (mut gc, mut oc) = (0u8, 0u8);
    let (mut enable, mut dead_man) = (false, false);
    let corrupt = |f: Frame| {
        let mut d = f.data().to_vec();
        let n = d.len();
        d[n - 1] ^= 0x5A;
        Frame::new(f.id(), f.is_extended(), &d).unwrap()
    };
    for (k, s) in steps.iter().enumerate() {
        let t = k as u64 * P;
        match s.switch {
            1 => (enable, dead_man) = (false, false),
            2 => enable = !enable,
            3 => (enable, dead_man) = (true, true),
            _ => {}
        }
        let push = |ev: &mut Vec<(u64, Ev)>, code: u8, f: Frame| match code {
            1 => {}
            2 => ev.push((t + s.jitter, Ev::Frame(corrupt(f)))),
            3 => {
                ev.push((t + s.jitter, Ev::Frame(f)));
                ev.push((t + s.jitter + 1, Ev::Frame(f)));
            }
            4 => ev.push((t + s.jitter + 3 * P / 2, Ev::Frame(f))),
            _ => ev.push((t + s.jitter, Ev::Frame(f))),
        };
        let g = codecs
            .gyro
            .encode(0.05 * ((k as f64) * 0.01).sin(), 0, gc)
            .unwrap();
        gc = (gc + 1) % 16;
        push(&mut ev, s.gyro, g);
        if k % 2 == 0 {
            let o = codecs
                .operator
                .encode(&OperatorInput {
                    enable,
                    dead_man,
                    set_point: 1.0 + (k / 200) as f64 * 0.1,
                    counter: Some(oc),
                })
                .unwrap();
            oc = (oc + 1) % 16;
            push(&mut ev, s.op, o);
        }
        if s.bus_error {
            ev.push((t + 5_000_000, Ev::BusError));
        }
    }
    ev.sort_by_key(|(t, _)| *t);
    ev
}

#[test]
fn no_command_without_an_edge_and_fresh_inputs() {
    let trial = LoadedTrial::example().unwrap();
    let totals = std::cell::Cell::new([0u64; 4]);
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: 200,
        failure_persistence: None,
        ..ProptestConfig::default()
    });
    let result = runner.run(&prop::collection::vec(step(), 500), |steps| {
        let codecs = RoleCodecs::new(&trial.dbc, &Roles::default()).unwrap();
        let mut link = ScriptedLink {
            events: script(&codecs, &steps),
            next: 0,
            now: 0,
            open: true,
            checker: Checker::default(),
            codecs,
        };
        let dir = tempfile::tempdir().unwrap();
        let opts = RecordOptions {
            out_dir: dir.path().to_path_buf(),
            listen_only: false,
            duration: Some(steps.len() as f64 * 0.01 - 0.01),
            bus_name: "scripted".into(),
            fail_after_bytes: None,
            first_deadline_ns: 2_000_000,
        };
        let s = record(
            &trial,
            &mut link,
            &opts,
            &AtomicBool::new(false),
            Arc::new(Counters::default()),
        )
        .unwrap();
        prop_assert_eq!(s.writer.files.len(), 1);
        let c = &link.checker;
        let [a, b, d, e] = totals.get();
        totals.set([
            a + c.ticks,
            b + c.nonzero_ticks,
            d + c.edges,
            e + c.bad_events,
        ]);
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let [ticks, nonzero, edges, bad] = totals.get();
    println!("{ticks} ticks, {nonzero} with u ≠ 0, {edges} engaging edges, {bad} faults");
    assert!(ticks >= 100_000, "{ticks} ticks");
    assert!(
        nonzero > ticks / 20,
        "engaged too rarely to mean anything: {nonzero} of {ticks}"
    );
    assert!(edges > 200 && bad > 1000, "{edges} edges, {bad} faults");
}
