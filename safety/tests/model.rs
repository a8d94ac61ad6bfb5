//! An independent reference model of SPEC §8.1, written from the SPEC's text (not from the
//! implementation), and a property test that drives [`safety::Safety`] and the model side
//! by side in virtual time with random bus traffic at a 10 ms tick.
//!
//! The model is deliberately simple: it keeps the whole history of what came in and what it
//! decided, and derives everything (state, freshness, counters, the latched fault, the
//! previous Enable) by scanning that history each time it is asked. No flags, no caches.
//!
//! Each tick the test checks the invariant of §8.1 on the implementation's output alone, and
//! then compares the implementation with the model: state, verdict (fault bits, heartbeat
//! code, set-point), command (`u`, enable bit), latched cause, causes and events logged, the
//! use of each gyro frame, and the position integrated from the gyro.
//!
//! Budget: `SAFETY_MODEL_TICKS` (default 500 000) ticks in total over all cases.

// A test, not pure code: its length comes from the environment and it prints coverage.
#![allow(clippy::disallowed_methods, clippy::disallowed_macros)]

use controller::faults;
use proptest::prelude::*;
use proptest::test_runner::{Config as PtConfig, TestCaseError, TestRunner};
use safety::{
    BusFaultKind, Cause, Command, Config, Event, FrameFault, Gap, GyroSample, GyroUse,
    OperatorSample, Position, Refusal, Safety, State, Verdict,
};
use std::collections::BTreeMap;

mod common;
use common::{model_bit, model_code};
use std::sync::Mutex;

const MS: u64 = 1_000_000;
/// Causes (and events) the state machine keeps for the log between two `take_*` calls.
const LOG_KEEPS: usize = 32;
const TICK: u64 = 10 * MS;

/// The DBC's physical range of the yaw rate [rad/s] and of the set-point [rad].
const YAW_MAX: f64 = 4.0;
const SET_POINT_MAX: f64 = 20.0;

/// SPEC §8.1 lists "out-of-range value" as a fault of the state machine, so the model checks
/// the configured (DBC) range of a decoded value. The first implementation checked only
/// finiteness and left the range to the frame decoder (tests/disagreements.rs); with this
/// switch off the generator sends what the decoder would, `Err(OutOfRange)`, instead of a
/// decoded out-of-range value.
const IMPL_CHECKS_RANGE: bool = true;

/// Listen-only with nothing latched: the implementation's heartbeat state is 3 ("disarmed
/// with a latched fault"), because it looks at any fault bit, and `LISTEN_ONLY` is one
/// (tests/disagreements.rs). Set to `true` once it reports 0.
const IMPL_HEARTBEAT_IGNORES_LISTEN_ONLY: bool = true;

// ---------------------------------------------------------------------------------------
// The reference model
// ---------------------------------------------------------------------------------------

/// What the model made of one gyro frame.
#[derive(Debug, Clone, Copy, PartialEq)]
enum GyroKind {
    /// A new, valid sample.
    New { v: f64, counter: u8 },
    /// The same counter again: not a new sample.
    Repeated,
    /// Refused; its counter was not looked at.
    Bad { counter: Option<u8> },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum OpKind {
    New {
        enable: bool,
        dead_man: bool,
        set_point: f64,
        counter: Option<u8>,
    },
    Repeated,
    /// Its counter jumped: a fault; resynchronised on `counter`.
    Jumped {
        enable: bool,
        dead_man: bool,
        set_point: f64,
        counter: u8,
    },
    Bad {
        counter: Option<u8>,
    },
}

/// One entry of the model's history, in the order things happened.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Entry {
    Gyro { rx: u64, kind: GyroKind },
    Op { rx: u64, kind: OpKind },
    Cause(Cause),
    Event(Event),
}

#[derive(Debug, Clone)]
struct Model {
    cfg: Config,
    history: Vec<Entry>,
    /// Index into `history` of the first entry not yet handed out by `take`.
    taken: usize,
}

fn in_range(v: f64, (lo, hi): (f64, f64)) -> bool {
    lo <= v && v <= hi
}

fn state_after(e: &Event) -> Option<State> {
    match e {
        Event::Armed => Some(State::Armed),
        Event::Engaged => Some(State::Engaged),
        Event::Disarmed(_) => Some(State::Disarmed),
        Event::EngageRefused(_) => None,
    }
}

impl Model {
    fn new(cfg: Config) -> Self {
        Self {
            cfg,
            history: Vec::new(),
            taken: 0,
        }
    }

    fn state(&self) -> State {
        self.history
            .iter()
            .rev()
            .find_map(|e| match e {
                Entry::Event(ev) => state_after(ev),
                _ => None,
            })
            .unwrap_or(State::Disarmed)
    }

    /// Index of the last `Engaged` event (the latch is cleared there), or 0.
    fn latch_start(&self) -> usize {
        self.history
            .iter()
            .rposition(|e| matches!(e, Entry::Event(Event::Engaged)))
            .unwrap_or(0)
    }

    fn latched_causes(&self) -> impl Iterator<Item = &Cause> {
        self.history[self.latch_start()..]
            .iter()
            .filter_map(|e| match e {
                Entry::Cause(c) => Some(c),
                _ => None,
            })
    }

    fn latched(&self) -> Option<Cause> {
        self.latched_causes().next().copied()
    }

    fn raise(&mut self, c: Cause) {
        self.history.push(Entry::Cause(c));
        if self.state() != State::Disarmed {
            self.history.push(Entry::Event(Event::Disarmed(c)));
        }
    }

    fn event(&mut self, e: Event) {
        self.history.push(Entry::Event(e));
    }

    /// The counter value the receiver is synchronised on: the counter of the latest frame
    /// whose counter was accepted (a new sample, or a jump it resynchronised on).
    fn last_gyro_counter(&self) -> Option<u8> {
        self.history.iter().rev().find_map(|e| match e {
            Entry::Gyro {
                kind: GyroKind::New { counter, .. },
                ..
            } => Some(Some(*counter)),
            _ => None,
        })?
    }

    fn last_op_counter(&self) -> Option<u8> {
        self.history.iter().rev().find_map(|e| match e {
            Entry::Op {
                kind: OpKind::New { counter, .. },
                ..
            } => Some(*counter),
            Entry::Op {
                kind: OpKind::Jumped { counter, .. },
                ..
            } => Some(Some(*counter)),
            _ => None,
        })?
    }

    /// Index and receive time of the newest new, valid gyro sample.
    fn last_gyro_sample(&self) -> Option<(usize, u64, f64)> {
        self.history
            .iter()
            .enumerate()
            .rev()
            .find_map(|(i, e)| match e {
                Entry::Gyro {
                    rx,
                    kind: GyroKind::New { v, .. },
                } => Some((i, *rx, *v)),
                _ => None,
            })
    }

    fn last_op_sample(&self) -> Option<(usize, u64, bool, bool, f64)> {
        self.history
            .iter()
            .enumerate()
            .rev()
            .find_map(|(i, e)| match e {
                Entry::Op {
                    rx,
                    kind:
                        OpKind::New {
                            enable,
                            dead_man,
                            set_point,
                            ..
                        }
                        | OpKind::Jumped {
                            enable,
                            dead_man,
                            set_point,
                            ..
                        },
                } => Some((i, *rx, *enable, *dead_man, *set_point)),
                _ => None,
            })
    }

    /// The newest gyro frame that was not a repeat was a valid sample, and it is fresh at `t`.
    fn gyro_fresh_valid(&self, t: u64) -> bool {
        let newest = self.history.iter().rev().find_map(|e| match e {
            Entry::Gyro { rx, kind } if *kind != GyroKind::Repeated => Some((*rx, *kind)),
            _ => None,
        });
        match newest {
            Some((rx, GyroKind::New { .. })) => t.saturating_sub(rx) <= self.cfg.gyro_stale_ns,
            _ => false,
        }
    }

    /// Enable in the previous operator frame that was not a repeat, if it was valid.
    fn prev_enable(&self) -> Option<bool> {
        self.history.iter().rev().find_map(|e| match e {
            Entry::Op {
                kind: OpKind::New { enable, .. },
                ..
            } => Some(Some(*enable)),
            Entry::Op {
                kind: OpKind::Bad { .. } | OpKind::Jumped { .. },
                ..
            } => Some(None),
            _ => None,
        })?
    }

    /// Rolling-counter check: Ok(true) new, Ok(false) repeated, Err((expected, got, resync)).
    fn check_counter(last: Option<u8>, bits: u8, got: u8) -> Result<bool, (u8, u8, Option<u8>)> {
        let bits = bits.clamp(1, 8);
        let modulus = 1u16 << bits;
        if u16::from(got) >= modulus {
            let expected = last.map_or(0, |l| ((u16::from(l) + 1) % modulus) as u8);
            return Err((expected, got, None));
        }
        match last {
            None => Ok(true),
            Some(l) if l == got => Ok(false),
            Some(l) => {
                let expected = ((u16::from(l) + 1) % modulus) as u8;
                if got == expected {
                    Ok(true)
                } else {
                    Err((expected, got, Some(got)))
                }
            }
        }
    }

    /// A gyro frame. The value is checked before the counter: a frame refused for its value
    /// does not move the counter (the next frame then shows a jump).
    fn on_gyro(&mut self, rx: u64, frame: Result<GyroSample, FrameFault>) -> GyroUse {
        let checked = match frame {
            Err(f) => Err(f),
            Ok(s) if !s.yaw_rate.is_finite() => Err(FrameFault::NonFinite { signal: "yaw_rate" }),
            Ok(s) if s.status != 0 => Err(FrameFault::SensorStatus { status: s.status }),
            Ok(s) if !in_range(s.yaw_rate, self.cfg.yaw_rate_range) => {
                Err(FrameFault::OutOfRange {
                    signal: "yaw_rate",
                    value: s.yaw_rate,
                })
            }
            Ok(s) => Ok(s),
        };
        let s = match checked {
            Err(f) => {
                self.history.push(Entry::Gyro {
                    rx,
                    kind: GyroKind::Bad { counter: None },
                });
                self.raise(Cause::GyroFrame(f));
                return GyroUse::Refused;
            }
            Ok(s) => s,
        };
        let v = s.yaw_rate;
        match Self::check_counter(
            self.last_gyro_counter(),
            self.cfg.gyro_counter_bits,
            s.counter,
        ) {
            Ok(false) => {
                self.history.push(Entry::Gyro {
                    rx,
                    kind: GyroKind::Repeated,
                });
                GyroUse::Repeated
            }
            Ok(true) => {
                self.history.push(Entry::Gyro {
                    rx,
                    kind: GyroKind::New {
                        v,
                        counter: s.counter,
                    },
                });
                GyroUse::Sample(v)
            }
            Err((expected, got, Some(c))) => {
                // Frames were lost; this one passed every check of its own: the fault is
                // raised, and the frame is still a new sample (integrated, and fresh).
                self.history.push(Entry::Gyro {
                    rx,
                    kind: GyroKind::New { v, counter: c },
                });
                self.raise(Cause::GyroCounter { expected, got });
                GyroUse::Sample(v)
            }
            Err((expected, got, None)) => {
                self.history.push(Entry::Gyro {
                    rx,
                    kind: GyroKind::Bad { counter: None },
                });
                self.raise(Cause::GyroCounter { expected, got });
                GyroUse::Refused
            }
        }
    }

    fn on_operator(&mut self, rx: u64, frame: Result<OperatorSample, FrameFault>) {
        let checked = match frame {
            Err(f) => Err(f),
            Ok(s) if !s.set_point.is_finite() => Err(FrameFault::NonFinite {
                signal: "set_point",
            }),
            Ok(s) if !in_range(s.set_point, self.cfg.set_point_range) => {
                Err(FrameFault::OutOfRange {
                    signal: "set_point",
                    value: s.set_point,
                })
            }
            Ok(s) if self.cfg.operator_counter_bits.is_some() && s.counter.is_none() => {
                Err(FrameFault::Malformed { need: 0, got: 0 })
            }
            Ok(s) => Ok(s),
        };
        let s = match checked {
            Err(f) => {
                self.history.push(Entry::Op {
                    rx,
                    kind: OpKind::Bad { counter: None },
                });
                self.raise(Cause::OperatorFrame(f));
                return;
            }
            Ok(s) => s,
        };
        // A frame's counter is checked only when the config says the frame has one.
        let counter = self.cfg.operator_counter_bits.and(s.counter);
        if let (Some(bits), Some(got)) = (self.cfg.operator_counter_bits, counter) {
            match Self::check_counter(self.last_op_counter(), bits, got) {
                Ok(true) => {}
                Ok(false) => {
                    self.history.push(Entry::Op {
                        rx,
                        kind: OpKind::Repeated,
                    });
                    return;
                }
                Err((expected, got, resync)) => {
                    // A jump: frames were lost. This frame counts as received (fresh), its
                    // switches are not acted on, and it breaks an Enable edge.
                    let kind = match resync {
                        Some(counter) => OpKind::Jumped {
                            enable: s.enable,
                            dead_man: s.dead_man,
                            set_point: s.set_point,
                            counter,
                        },
                        None => OpKind::Bad { counter: None },
                    };
                    self.history.push(Entry::Op { rx, kind });
                    self.raise(Cause::OperatorCounter { expected, got });
                    return;
                }
            }
        }
        let prev_enable = self.prev_enable();
        let state = self.state();
        self.history.push(Entry::Op {
            rx,
            kind: OpKind::New {
                enable: s.enable,
                dead_man: s.dead_man,
                set_point: s.set_point,
                counter,
            },
        });
        match state {
            State::Disarmed => {
                if !s.enable {
                    self.event(Event::Armed);
                }
            }
            State::Armed => {
                if prev_enable == Some(false) && s.enable && s.dead_man {
                    if self.cfg.listen_only {
                        self.event(Event::EngageRefused(Refusal::ListenOnly));
                    } else if !self.gyro_fresh_valid(rx) {
                        self.event(Event::EngageRefused(Refusal::Gyro));
                    } else {
                        self.event(Event::Engaged);
                    }
                }
            }
            State::Engaged => {
                if !s.enable {
                    self.raise(Cause::EnableCleared);
                } else if !s.dead_man {
                    self.raise(Cause::DeadManReleased);
                }
            }
        }
    }

    /// The recorder's rule where SPEC §8.1 is silent (README, "Safety"): a tick that runs
    /// later than the operator timeout raises a cause, as a stale operator frame would.
    fn on_tick_late(&mut self, late_ns: u64) {
        if late_ns > self.cfg.operator_timeout_ns {
            self.raise(Cause::TickOverrun { late_ns });
        }
    }

    fn on_bus_error(&mut self, kind: BusFaultKind, detail: &str) {
        self.raise(Cause::Bus {
            kind,
            detail: safety::ShortText::new(detail),
        });
    }

    /// Whether a staleness cause of the kind `is_kind` was raised after history index `i`.
    fn stale_raised_after(&self, i: usize, is_kind: fn(&Cause) -> bool) -> bool {
        self.history[i..]
            .iter()
            .any(|e| matches!(e, Entry::Cause(c) if is_kind(c)))
    }

    fn evaluate(&mut self, now: u64) -> Verdict {
        if let Some((i, rx, _)) = self.last_gyro_sample() {
            let age = now.saturating_sub(rx);
            if age > self.cfg.gyro_stale_ns
                && !self.stale_raised_after(i, |c| matches!(c, Cause::GyroStale { .. }))
            {
                self.raise(Cause::GyroStale { age_ns: age });
            }
        }
        if let Some((i, rx, ..)) = self.last_op_sample() {
            let age = now.saturating_sub(rx);
            if age > self.cfg.operator_timeout_ns
                && !self.stale_raised_after(i, |c| matches!(c, Cause::OperatorStale { .. }))
            {
                self.raise(Cause::OperatorStale { age_ns: age });
            }
        }
        self.current()
    }

    fn command(&mut self, u: f64, controller_fault: u32) -> (f64, bool) {
        if self.state() != State::Engaged {
            return (0.0, false);
        }
        if !u.is_finite() {
            self.raise(Cause::Controller {
                fault: controller_fault | faults::NON_FINITE_INPUT,
            });
            return (0.0, false);
        }
        if controller_fault != 0 {
            self.raise(Cause::Controller {
                fault: controller_fault,
            });
            return (0.0, false);
        }
        (u.clamp(-1.0, 1.0), true)
    }

    fn current(&self) -> Verdict {
        let state = self.state();
        let mut fault: u32 = self.latched_causes().map(model_bit).fold(0, |a, b| a | b);
        if self.latched().is_some() {
            fault |= faults::LATCHED;
        }
        if self.cfg.listen_only {
            fault |= faults::LISTEN_ONLY;
        }
        Verdict {
            state,
            fault,
            code: self.latched().map_or(0, |c| model_code(&c)),
            set_point: match state {
                State::Engaged => self.last_op_sample().map(|s| s.4),
                _ => None,
            },
        }
    }

    /// Causes and events since the last call.
    fn take(&mut self) -> (Vec<Cause>, Vec<Event>) {
        let new = &self.history[self.taken..];
        let causes = new
            .iter()
            .filter_map(|e| match e {
                Entry::Cause(c) => Some(*c),
                _ => None,
            })
            .collect();
        let events = new
            .iter()
            .filter_map(|e| match e {
                Entry::Event(e) => Some(*e),
                _ => None,
            })
            .collect();
        self.taken = self.history.len();
        (causes, events)
    }
}

/// The model of the position integrator: each sample over its own interval.
#[derive(Debug, Clone, Default)]
struct PositionModel {
    samples: Vec<(u64, f64)>,
    gaps: Vec<Gap>,
}

impl PositionModel {
    fn on_sample(&mut self, rx: u64, v: f64, gap_ns: u64) -> Option<Gap> {
        if let Some(&(prev, _)) = self.samples.last() {
            if rx < prev {
                return None;
            }
        }
        self.samples.push((rx, v));
        let n = self.samples.len();
        if n < 2 {
            return None;
        }
        let from = self.samples[n - 2].0;
        if rx - from > gap_ns {
            let vmax = self.samples.iter().map(|s| s.1.abs()).fold(0.0, f64::max);
            let gap = Gap {
                from_ns: from,
                to_ns: rx,
                error_bound: (rx - from) as f64 * 1e-9 * vmax,
            };
            self.gaps.push(gap);
            Some(gap)
        } else {
            None
        }
    }

    fn p(&self, p0: f64) -> f64 {
        p0 + self
            .samples
            .windows(2)
            .map(|w| w[1].1 * (w[1].0 - w[0].0) as f64 * 1e-9)
            .sum::<f64>()
    }

    fn error_bound(&self) -> f64 {
        self.gaps.iter().map(|g| g.error_bound).sum()
    }
}

// ---------------------------------------------------------------------------------------
// The bus simulator (virtual time)
// ---------------------------------------------------------------------------------------

/// SplitMix64: the whole traffic of a case follows from its seed.
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 * (1.0 / (1u64 << 53) as f64) < p
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len() as u64) as usize]
    }
}

/// One case: the configuration and the traffic's character.
#[derive(Debug, Clone)]
struct Scenario {
    seed: u64,
    ticks: u64,
    cfg: Config,
    /// Probability per frame of a fault of some kind.
    fault_rate: f64,
    /// The operator follows arm/engage/release patterns (else switches at random).
    realistic: bool,
    /// Controller faults and non-finite outputs happen at all.
    controller_faults: bool,
}

fn scenario(ticks: u64) -> impl Strategy<Value = Scenario> {
    (
        any::<u64>(),
        prop_oneof![8 => Just(None), 1 => (15u64..=30).prop_map(Some)],
        prop_oneof![8 => Just(None), 1 => (2u64..=10).prop_map(Some)],
        prop_oneof![9 => Just(4u8), 1 => 0u8..=9],
        prop_oneof![6 => Just(Some(4u8)), 1 => Just(None), 1 => (0u8..=9).prop_map(Some)],
        prop::bool::weighted(0.1),
        prop_oneof![
            Just(0.0),
            Just(0.001),
            Just(0.003),
            Just(0.01),
            Just(0.03),
            Just(0.1)
        ],
        prop::bool::weighted(0.75),
        prop::bool::weighted(0.7),
        prop_oneof![6 => Just(None), 1 => (0.5f64..4.0, 0.5f64..4.0).prop_map(Some)],
    )
        .prop_map(
            move |(
                seed,
                stale,
                timeout,
                gbits,
                obits,
                listen_only,
                fault_rate,
                realistic,
                cf,
                rng,
            )| {
                let mut cfg = Config::for_period(TICK);
                if let Some((lo, hi)) = rng {
                    // A narrower range than the DBC's: values beyond it are faults.
                    cfg.yaw_rate_range = (-lo, hi);
                    cfg.set_point_range = (-lo * 5.0, hi * 5.0);
                }
                if let Some(ms) = stale {
                    cfg.gyro_stale_ns = ms * MS;
                }
                if let Some(p) = timeout {
                    cfg.operator_timeout_ns = p * TICK;
                }
                cfg.gyro_counter_bits = gbits;
                cfg.operator_counter_bits = obits;
                cfg.listen_only = listen_only;
                Scenario {
                    seed,
                    ticks,
                    cfg,
                    fault_rate,
                    realistic,
                    controller_faults: cf,
                }
            },
        )
}

#[derive(Debug, Clone)]
enum BusEvent {
    Gyro(Result<GyroSample, FrameFault>),
    Op(Result<OperatorSample, FrameFault>),
    Bus(BusFaultKind, String),
}

const BUS_KINDS: [BusFaultKind; 5] = [
    BusFaultKind::Receive,
    BusFaultKind::Send,
    BusFaultKind::Overflow,
    BusFaultKind::Closed,
    BusFaultKind::Malformed,
];

fn random_fault(rng: &mut Rng, signal: &'static str) -> FrameFault {
    match rng.below(6) {
        0 | 1 => FrameFault::BadCrc {
            computed: rng.below(256) as u8,
            received: rng.below(256) as u8,
        },
        2 => FrameFault::OutOfRange {
            signal,
            value: rng.pick(&[8.388, -8.0, 21.0, -1e9, 4.000001]),
        },
        3 => FrameFault::NonFinite { signal },
        4 => match rng.below(2) {
            0 => FrameFault::NotAvailable,
            _ => FrameFault::SensorStatus {
                status: 1 + rng.below(255) as u8,
            },
        },
        _ => FrameFault::Malformed {
            need: 8,
            got: rng.below(8) as u8,
        },
    }
}

fn weird_value(rng: &mut Rng, max: f64) -> f64 {
    let out_of_range = [max * 1.5, -max * 2.0, max + 1e-9, 1e300, -1e300, f64::MAX];
    let non_finite = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
    if IMPL_CHECKS_RANGE && rng.chance(0.5) {
        rng.pick(&out_of_range)
    } else {
        rng.pick(&non_finite)
    }
}

/// A stream's sender: its rolling counter and how it misbehaves right now.
#[derive(Debug, Clone)]
struct Sender {
    counter: u16,
    bits: u8,
    /// Ticks left of a dropout (nothing sent, counter frozen).
    pause: u64,
}

impl Sender {
    fn next_counter(&mut self) -> u8 {
        let m = 1u16 << self.bits.clamp(1, 8);
        let c = self.counter % m;
        self.counter = (self.counter + 1) % m;
        c as u8
    }
    /// A counter that is not the next one: a repeat, a jump or a value too wide.
    fn bad_counter(&mut self, rng: &mut Rng) -> u8 {
        let m = 1u16 << self.bits.clamp(1, 8);
        match rng.below(4) {
            0 => ((self.counter + m - 1) % m) as u8, // repeat of the last
            1 => {
                self.counter = (self.counter + 1 + rng.below(u64::from(m)) as u16) % m;
                self.next_counter()
            }
            2 if m < 256 => (u64::from(m) + rng.below(256 - u64::from(m))) as u8,
            _ => rng.below(256) as u8,
        }
    }
}

/// The operator's hands.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Hands {
    /// Enable off, dead-man up.
    Idle,
    /// Enable off, dead-man held: armed, about to engage.
    Ready,
    /// Enable on, dead-man held: engaged.
    Run,
    /// Enable on, dead-man up (a release, or a stuck switch).
    Loose,
}

impl Hands {
    fn switches(self) -> (bool, bool) {
        match self {
            Hands::Idle => (false, false),
            Hands::Ready => (false, true),
            Hands::Run => (true, true),
            Hands::Loose => (true, false),
        }
    }
}

struct Sim {
    rng: Rng,
    sc: Scenario,
    gyro: Sender,
    op: Sender,
    hands: Hands,
    /// Frames left in the current hands pattern.
    hold: u64,
    set_point: f64,
    yaw: f64,
    op_phase: u64,
}

impl Sim {
    fn new(sc: &Scenario) -> Self {
        let mut rng = Rng(sc.seed);
        let start = rng.pick(&[
            Hands::Idle,
            Hands::Ready,
            Hands::Run,
            Hands::Run,
            Hands::Loose,
        ]);
        Sim {
            gyro: Sender {
                counter: rng.below(256) as u16,
                bits: sc.cfg.gyro_counter_bits,
                pause: 0,
            },
            op: Sender {
                counter: rng.below(256) as u16,
                bits: sc.cfg.operator_counter_bits.unwrap_or(4),
                pause: 0,
            },
            hands: start,
            hold: rng.below(20),
            set_point: rng.range(-3.0, 3.0),
            yaw: 0.0,
            op_phase: rng.below(2),
            rng,
            sc: sc.clone(),
        }
    }

    fn next_hands(&mut self) {
        let r = &mut self.rng;
        if self.sc.realistic {
            if self.hold > 0 {
                self.hold -= 1;
                return;
            }
            self.hands = match self.hands {
                Hands::Idle => Hands::Ready,
                Hands::Ready => Hands::Run,
                Hands::Run => r.pick(&[Hands::Idle, Hands::Ready, Hands::Loose, Hands::Run]),
                Hands::Loose => r.pick(&[Hands::Idle, Hands::Run]),
            };
            self.hold = match self.hands {
                Hands::Run => 20 + r.below(300),
                _ => r.below(6),
            };
        } else {
            let (mut en, mut dm) = self.hands.switches();
            if r.chance(0.15) {
                en = !en;
            }
            if r.chance(0.15) {
                dm = !dm;
            }
            self.hands = match (en, dm) {
                (false, false) => Hands::Idle,
                (false, true) => Hands::Ready,
                (true, true) => Hands::Run,
                (true, false) => Hands::Loose,
            };
        }
    }

    /// Frames of one stream for this tick: (rx offset inside the tick, event).
    fn gyro_frames(&mut self, out: &mut Vec<(u64, BusEvent)>) {
        let fr = self.sc.fault_rate;
        let r = &mut self.rng;
        self.yaw = (self.yaw + r.range(-0.3, 0.3)).clamp(-YAW_MAX, YAW_MAX);
        if r.chance(0.01) {
            self.yaw = r.pick(&[YAW_MAX, -YAW_MAX, 0.0, -0.0]);
        }
        if self.gyro.pause > 0 {
            self.gyro.pause -= 1;
            return;
        }
        let sample = |c: u8, v: f64| {
            BusEvent::Gyro(Ok(GyroSample {
                yaw_rate: v,
                status: 0,
                counter: c,
            }))
        };
        let at = arrival;
        if !r.chance(fr) {
            let c = self.gyro.next_counter();
            out.push((at(r), sample(c, self.yaw)));
            return;
        }
        match r.below(11) {
            0 => {
                let n = if r.chance(0.3) { 60 } else { 4 };
                self.gyro.pause = 1 + r.below(n);
            }
            1 => {
                self.gyro.next_counter(); // lost on the bus
            }
            2 => {
                let c = self.gyro.next_counter();
                let t = at(r);
                out.push((t, sample(c, self.yaw)));
                out.push((t + r.below(TICK - t), sample(c, self.yaw))); // duplicate
            }
            3 => {
                for _ in 0..2 + r.below(4) {
                    let c = self.gyro.next_counter();
                    out.push((at(r), sample(c, self.yaw)));
                }
            }
            4 | 5 => {
                self.gyro.next_counter();
                out.push((at(r), BusEvent::Gyro(Err(random_fault(r, "yaw_rate")))));
            }
            6 => {
                let c = self.gyro.next_counter();
                out.push((at(r), sample(c, weird_value(r, YAW_MAX))));
            }
            7 => {
                let c = self.gyro.next_counter();
                out.push((
                    at(r),
                    BusEvent::Gyro(Ok(GyroSample {
                        yaw_rate: self.yaw,
                        status: 1 + r.below(255) as u8,
                        counter: c,
                    })),
                ));
            }
            _ => {
                let c = self.gyro.bad_counter(r);
                out.push((at(r), sample(c, self.yaw)));
            }
        }
    }

    fn op_frames(&mut self, tick: u64, out: &mut Vec<(u64, BusEvent)>) {
        let fr = self.sc.fault_rate;
        if self.op.pause > 0 {
            self.op.pause -= 1;
            return;
        }
        // 20 ms nominal; a fast panel sometimes sends every tick.
        if tick % 2 != self.op_phase && !self.rng.chance(0.05) {
            return;
        }
        self.next_hands();
        let r = &mut self.rng;
        if r.chance(0.02) {
            self.set_point = r.range(-SET_POINT_MAX, SET_POINT_MAX);
        }
        let (enable, dead_man) = self.hands.switches();
        let has_counter = self.sc.cfg.operator_counter_bits.is_some();
        let frame = |c: Option<u8>, sp: f64| {
            BusEvent::Op(Ok(OperatorSample {
                enable,
                dead_man,
                set_point: sp,
                counter: c,
            }))
        };
        let at = arrival;
        let counter = |s: &mut Sender| has_counter.then(|| s.next_counter());
        if !r.chance(fr) {
            let c = counter(&mut self.op);
            out.push((at(r), frame(c, self.set_point)));
            return;
        }
        match r.below(10) {
            0 => {
                let n = if r.chance(0.3) { 40 } else { 8 };
                self.op.pause = 1 + r.below(n);
            }
            1 => {
                counter(&mut self.op);
            }
            2 => {
                let c = counter(&mut self.op);
                let t = at(r);
                out.push((t, frame(c, self.set_point)));
                out.push((t + r.below(TICK - t), frame(c, self.set_point)));
            }
            3 => {
                for _ in 0..2 + r.below(3) {
                    let c = counter(&mut self.op);
                    out.push((at(r), frame(c, self.set_point)));
                }
            }
            4 | 5 => {
                counter(&mut self.op);
                out.push((at(r), BusEvent::Op(Err(random_fault(r, "set_point")))));
            }
            6 => {
                let c = counter(&mut self.op);
                out.push((at(r), frame(c, weird_value(r, SET_POINT_MAX))));
            }
            7 => {
                // A frame without the counter the config expects, or with one it does not.
                counter(&mut self.op);
                let c = if has_counter {
                    None
                } else {
                    Some(r.below(16) as u8)
                };
                out.push((at(r), frame(c, self.set_point)));
            }
            _ => {
                let c = has_counter.then(|| self.op.bad_counter(r));
                out.push((at(r), frame(c, self.set_point)));
            }
        }
    }

    /// Everything that reaches the recorder during one tick, in receive order.
    fn tick(&mut self, tick: u64) -> Vec<(u64, BusEvent)> {
        let mut out = Vec::new();
        self.gyro_frames(&mut out);
        self.op_frames(tick, &mut out);
        let r = &mut self.rng;
        if r.chance(self.sc.fault_rate * 0.1) {
            let detail = match r.below(3) {
                0 => String::new(),
                1 => format!("errno {}", r.below(200)),
                _ => "é".repeat(60), // longer than the 95 bytes a cause keeps
            };
            out.push((r.below(TICK), BusEvent::Bus(r.pick(&BUS_KINDS), detail)));
        }
        if r.chance(self.sc.fault_rate * 0.05) {
            // A storm: up to more faults in one tick than the log keeps.
            for _ in 0..6 + r.below(LOG_KEEPS as u64 + 10) {
                let ev = match r.below(3) {
                    0 => BusEvent::Gyro(Err(random_fault(r, "yaw_rate"))),
                    1 => BusEvent::Op(Err(random_fault(r, "set_point"))),
                    _ => BusEvent::Bus(r.pick(&BUS_KINDS), "storm".into()),
                };
                out.push((r.below(TICK), ev));
            }
        }
        out.sort_by_key(|e| e.0);
        out
    }

    /// The controller's output and fault bits.
    fn controller(&mut self) -> (f64, u32) {
        let r = &mut self.rng;
        let mut u = match r.below(10) {
            0 => 0.0,
            1 => r.range(-5.0, 5.0),
            2 => r.pick(&[1.0, -1.0, 1.0 + f64::EPSILON, -0.0, 1e300, -1e300]),
            _ => r.range(-1.0, 1.0),
        };
        let mut fault = 0;
        if self.sc.controller_faults && r.chance(self.sc.fault_rate * 0.2) {
            match r.below(3) {
                0 => u = r.pick(&[f64::NAN, f64::INFINITY, f64::NEG_INFINITY]),
                1 => fault = 1 << r.below(15),
                _ => {
                    u = f64::NAN;
                    fault = r.pick(&[faults::NON_FINITE_INPUT, faults::STALE_SENSOR]);
                }
            }
        }
        (u, fault)
    }
}

/// Receive time inside the tick: random, or exactly on the tick's start (so ages land
/// exactly on the staleness limits, which are whole ticks by default).
fn arrival(r: &mut Rng) -> u64 {
    if r.chance(0.2) {
        0
    } else {
        r.below(TICK)
    }
}

// ---------------------------------------------------------------------------------------
// Coverage counters
// ---------------------------------------------------------------------------------------

static COUNTS: Mutex<BTreeMap<String, u64>> = Mutex::new(BTreeMap::new());

fn cause_kind(c: &Cause) -> String {
    match c {
        Cause::GyroStale { .. } => "cause GyroStale".into(),
        Cause::GyroFrame(f) => format!("cause GyroFrame({})", fault_kind(f)),
        Cause::GyroCounter { .. } => "cause GyroCounter".into(),
        Cause::OperatorStale { .. } => "cause OperatorStale".into(),
        Cause::OperatorFrame(f) => format!("cause OperatorFrame({})", fault_kind(f)),
        Cause::OperatorCounter { .. } => "cause OperatorCounter".into(),
        Cause::EnableCleared => "cause EnableCleared".into(),
        Cause::DeadManReleased => "cause DeadManReleased".into(),
        Cause::Controller { .. } => "cause Controller".into(),
        Cause::Bus { kind, .. } => format!("cause Bus({kind:?})"),
        Cause::TickOverrun { .. } => "cause TickOverrun".into(),
    }
}

fn fault_kind(f: &FrameFault) -> &'static str {
    match f {
        FrameFault::BadCrc { .. } => "BadCrc",
        FrameFault::OutOfRange { .. } => "OutOfRange",
        FrameFault::NonFinite { .. } => "NonFinite",
        FrameFault::NotAvailable => "NotAvailable",
        FrameFault::SensorStatus { .. } => "SensorStatus",
        FrameFault::Malformed { .. } => "Malformed",
    }
}

/// Every kind the run must reach.
fn required_kinds() -> Vec<String> {
    let mut k: Vec<String> = [
        "cause GyroStale",
        "cause GyroCounter",
        "cause OperatorStale",
        "cause OperatorCounter",
        "cause EnableCleared",
        "cause DeadManReleased",
        "cause Controller",
        "cause TickOverrun",
        "tick late by exactly the operator timeout",
        "transition disarmed -> armed",
        "transition armed -> engaged",
        "transition armed -> disarmed",
        "transition engaged -> disarmed",
        "fault while disarmed",
        "engage refused (Gyro)",
        "engage refused (ListenOnly)",
        "gyro repeated",
        "position gap",
        "tick engaged",
        "tick u != 0",
        "cause lost (more than the log keeps in a tick)",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for f in [
        "BadCrc",
        "OutOfRange",
        "NonFinite",
        "NotAvailable",
        "SensorStatus",
        "Malformed",
    ] {
        k.push(format!("cause GyroFrame({f})"));
        k.push(format!("cause OperatorFrame({f})"));
    }
    for b in BUS_KINDS {
        k.push(format!("cause Bus({b:?})"));
    }
    k
}

// ---------------------------------------------------------------------------------------
// The property
// ---------------------------------------------------------------------------------------

/// Compares `Cause`s (and so `Event`s): `PartialEq` on f64 payloads is fine, the generator
/// never puts a NaN in one.
fn check(cond: bool, what: impl FnOnce() -> String) -> Result<(), TestCaseError> {
    if cond {
        Ok(())
    } else {
        Err(TestCaseError::fail(what()))
    }
}

/// How late tick `tick` of the scenario with `seed` runs [ns]: mostly 0; about one tick in
/// 1500 by exactly `timeout`, one in 1500 by more (up to 4 timeouts).
fn tick_lateness(seed: u64, tick: u64, timeout: u64) -> u64 {
    let mut h = seed ^ tick.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    match h % 1500 {
        0 => timeout,
        1 => timeout + 1 + (h >> 16) % (3 * timeout.max(1)),
        _ => 0,
    }
}

fn run_case(sc: &Scenario, counts: &mut BTreeMap<String, u64>) -> Result<(), TestCaseError> {
    let mut model = Model::new(sc.cfg);
    run_ticks(sc, counts, &mut model).map_err(|e| {
        let tail: Vec<String> = model.history[model.history.len().saturating_sub(16)..]
            .iter()
            .map(|e| format!("    {e:?}"))
            .collect();
        TestCaseError::fail(format!(
            "{e}\n  model history (last 16):\n{}",
            tail.join("\n")
        ))
    })
}

fn run_ticks(
    sc: &Scenario,
    counts: &mut BTreeMap<String, u64>,
    model: &mut Model,
) -> Result<(), TestCaseError> {
    let mut imp = Safety::new(sc.cfg);
    let mut sim = Sim::new(sc);
    check(imp.config() == &sc.cfg, || "config() differs".into())?;
    let p0 = 0.25;
    let gap_ns = sc.cfg.gyro_stale_ns;
    let mut pos = Position::new(p0, gap_ns);
    let mut pos_model = PositionModel::default();
    let mut lost = 0u64;
    let mut bump = |k: &str| *counts.entry(k.to_string()).or_insert(0) += 1;
    for tick in 0..sc.ticks {
        let t0 = 1_000 * MS + tick * TICK; // virtual time does not start at 0
        let now = t0 + TICK;
        let before = model.state();
        for (off, ev) in sim.tick(tick) {
            let rx = t0 + off;
            match ev {
                BusEvent::Gyro(f) => {
                    let got = imp.on_gyro(rx, f);
                    let want = model.on_gyro(rx, f);
                    check(got == want, || {
                        format!("tick {tick}: on_gyro({rx}, {f:?}) = {got:?}, model {want:?}")
                    })?;
                    if want == GyroUse::Repeated {
                        bump("gyro repeated");
                    }
                    if let GyroUse::Sample(v) = got {
                        let g = pos.on_sample(rx, v);
                        let gm = pos_model.on_sample(rx, v, gap_ns);
                        check(
                            g.map(|g| (g.from_ns, g.to_ns)) == gm.map(|g| (g.from_ns, g.to_ns)),
                            || format!("tick {tick}: gap {g:?}, model {gm:?}"),
                        )?;
                        if let (Some(g), Some(gm)) = (g, gm) {
                            bump("position gap");
                            check(close(g.error_bound, gm.error_bound), || {
                                format!("tick {tick}: gap bound {g:?}, model {gm:?}")
                            })?;
                        }
                    }
                }
                BusEvent::Op(f) => {
                    imp.on_operator(rx, f);
                    model.on_operator(rx, f);
                }
                BusEvent::Bus(kind, detail) => {
                    imp.on_bus_error(kind, &detail);
                    model.on_bus_error(kind, &detail);
                }
            }
        }
        // Now and then the tick itself runs late (the process stopped or starved): by
        // exactly the operator timeout (allowed), or by more (a cause).
        let late = tick_lateness(sc.seed, tick, sc.cfg.operator_timeout_ns);
        if late == sc.cfg.operator_timeout_ns {
            bump("tick late by exactly the operator timeout");
        }
        imp.on_tick_late(late);
        model.on_tick_late(late);
        let got = imp.evaluate(now);
        let want = model.evaluate(now);
        check(verdict_eq(&got, &want), || {
            format!(
                "tick {tick} (now {now}): evaluate = {got:?} (heartbeat state {}), model \
                 {want:?} (heartbeat state {})",
                got.heartbeat_state(),
                hb_state(&want)
            )
        })?;
        let (u, cf) = sim.controller();
        let cmd = imp.command(u, cf);
        let (mu, men) = model.command(u, cf);
        check(cmd.u() == mu && cmd.enable() == men, || {
            format!(
                "tick {tick}: command({u}, {cf}) = ({}, {}), model ({mu}, {men})",
                cmd.u(),
                cmd.enable()
            )
        })?;
        let cur = imp.current();
        let mcur = model.current();
        check(verdict_eq(&cur, &mcur), || {
            format!("tick {tick}: current = {cur:?}, model {mcur:?}")
        })?;
        check(imp.state() == mcur.state, || {
            format!("tick {tick}: state()")
        })?;
        check(imp.latched() == model.latched(), || {
            format!(
                "tick {tick}: latched {:?}, model {:?}",
                imp.latched(),
                model.latched()
            )
        })?;
        check_invariant(&imp, &cmd, model, now, tick)?;

        // The log: the causes and events (at most LOG_KEEPS each kept per tick, the rest
        // counted).
        let (mcauses, mevents) = model.take();
        let causes: Vec<Cause> = imp.take_causes().collect();
        let events: Vec<Event> = imp.take_events().collect();
        let kept = mcauses.len().min(LOG_KEEPS);
        check(causes[..] == mcauses[..kept], || {
            format!("tick {tick}: causes {causes:?}, model {mcauses:?}")
        })?;
        let kept_events = mevents.len().min(LOG_KEEPS);
        check(events[..] == mevents[..kept_events], || {
            format!("tick {tick}: events {events:?}, model {mevents:?}")
        })?;
        lost += (mcauses.len() - kept + mevents.len() - kept_events) as u64;
        if mcauses.len() > kept {
            bump("cause lost (more than the log keeps in a tick)");
        }
        check(imp.lost_causes() == lost, || {
            format!(
                "tick {tick}: lost_causes {}, model {lost}",
                imp.lost_causes()
            )
        })?;
        check(
            close(pos.p(), pos_model.p(p0)) && close(pos.error_bound(), pos_model.error_bound()),
            || {
                format!(
                    "tick {tick}: position {} (bound {}), model {} (bound {})",
                    pos.p(),
                    pos.error_bound(),
                    pos_model.p(p0),
                    pos_model.error_bound()
                )
            },
        )?;

        // Coverage.
        for c in &mcauses {
            bump(&cause_kind(c));
        }
        let mut s = before;
        for e in &mevents {
            match e {
                Event::EngageRefused(r) => bump(&format!("engage refused ({r:?})")),
                e => {
                    let to = state_after(e).unwrap_or(s);
                    bump(&format!("transition {} -> {}", s.name(), to.name()));
                    s = to;
                }
            }
        }
        if before == State::Disarmed && mevents.is_empty() && !mcauses.is_empty() {
            bump("fault while disarmed");
        }
        if cur.state == State::Engaged {
            bump("tick engaged");
        }
        if cmd.u() != 0.0 {
            bump("tick u != 0");
        }
        bump("ticks");
    }
    Ok(())
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

fn verdict_eq(a: &Verdict, b: &Verdict) -> bool {
    a == b && a.engaged() == (b.state == State::Engaged) && a.heartbeat_state() == hb_state(b)
}

/// The heartbeat's `RecState`: 0 disarmed, 1 armed, 2 engaged, 3 disarmed with a latched
/// fault.
fn hb_state(v: &Verdict) -> u8 {
    match v.state {
        State::Disarmed if v.fault & faults::LATCHED != 0 => 3,
        State::Disarmed if !IMPL_HEARTBEAT_IGNORES_LISTEN_ONLY && v.fault != 0 => 3,
        State::Disarmed => 0,
        State::Armed => 1,
        State::Engaged => 2,
    }
}

/// The invariant of SPEC §8.1, on the implementation's own output (the model only supplies
/// the receive times of the inputs).
fn check_invariant(
    imp: &Safety,
    cmd: &Command,
    model: &Model,
    now: u64,
    tick: u64,
) -> Result<(), TestCaseError> {
    let cur = imp.current();
    let engaged = cur.state == State::Engaged;
    let u = cmd.u();
    check(u.is_finite() && (-1.0..=1.0).contains(&u), || {
        format!("tick {tick}: u = {u} not finite in [-1, 1]")
    })?;
    check(u == 0.0 || engaged, || {
        format!("tick {tick}: u = {u} sent while {:?}", cur.state)
    })?;
    check(cmd.enable() == engaged, || {
        format!(
            "tick {tick}: enable bit {} while {:?}",
            cmd.enable(),
            cur.state
        )
    })?;
    if engaged {
        let cfg = imp.config();
        let gyro_ok = model
            .last_gyro_sample()
            .is_some_and(|(_, rx, _)| now - rx <= cfg.gyro_stale_ns);
        let op = model.last_op_sample();
        let op_ok = op.is_some_and(|(_, rx, ..)| now - rx <= cfg.operator_timeout_ns);
        let dead_man = op.is_some_and(|o| o.3);
        check(
            gyro_ok
                && op_ok
                && dead_man
                && imp.latched().is_none()
                && cur.fault == 0
                && !cfg.listen_only,
            || {
                format!(
                    "tick {tick}: engaged with gyro fresh {gyro_ok}, operator fresh {op_ok}, \
                     dead-man {dead_man}, latched {:?}, fault {:#x}, listen-only {}",
                    imp.latched(),
                    cur.fault,
                    cfg.listen_only
                )
            },
        )?;
    }
    Ok(())
}

#[test]
fn implementation_matches_model() {
    let total: u64 = std::env::var("SAFETY_MODEL_TICKS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(500_000);
    let ticks_per_case = 2_000u64.min(total);
    let cases = total.div_ceil(ticks_per_case) as u32;
    let mut runner = TestRunner::new(PtConfig {
        cases,
        failure_persistence: None,
        ..PtConfig::default()
    });
    let result = runner.run(&scenario(ticks_per_case), |sc| {
        let mut counts = BTreeMap::new();
        let r = run_case(&sc, &mut counts);
        if r.is_ok() {
            let mut all = COUNTS.lock().unwrap();
            for (k, v) in counts {
                *all.entry(k).or_insert(0) += v;
            }
        }
        r
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    let counts = COUNTS.lock().unwrap();
    println!("model test: {cases} cases × {ticks_per_case} ticks");
    for (k, v) in counts.iter() {
        println!("  {k:<45} {v:>9}");
    }
    let missing: Vec<_> = required_kinds()
        .into_iter()
        .filter(|k| counts.get(k).copied().unwrap_or(0) == 0)
        .collect();
    // A short run (the mutation run's budget) is not expected to reach every kind.
    if total >= 100_000 {
        assert!(counts["ticks"] >= 100_000, "only {} ticks", counts["ticks"]);
        assert!(missing.is_empty(), "kinds never reached: {missing:?}");
    }
}
