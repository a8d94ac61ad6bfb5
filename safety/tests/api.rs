//! The small parts of the public API the property test does not pin down on its own: the
//! fault-bit and heartbeat tables, names for logs, the rolling-counter check (against its
//! own reference model) and the position integrator's edge cases.

use controller::faults;
use proptest::prelude::*;
use safety::{
    BusFaultKind, Cause, Command, Config, CounterCheck, CounterStatus, Event, FrameFault,
    GyroSample, OperatorSample, Position, Refusal, Safety, ShortText, State, Verdict,
};
use std::collections::BTreeSet;

mod common;
use common::{model_bit, model_code};

const MS: u64 = 1_000_000;

fn frame_faults(signal: &'static str) -> Vec<FrameFault> {
    vec![
        FrameFault::BadCrc {
            computed: 1,
            received: 2,
        },
        FrameFault::OutOfRange { signal, value: 9.5 },
        FrameFault::NonFinite { signal },
        FrameFault::NotAvailable,
        FrameFault::SensorStatus { status: 3 },
        FrameFault::Malformed { need: 8, got: 3 },
    ]
}

const BUS_KINDS: [BusFaultKind; 5] = [
    BusFaultKind::Receive,
    BusFaultKind::Send,
    BusFaultKind::Overflow,
    BusFaultKind::Closed,
    BusFaultKind::Malformed,
];

fn all_causes() -> Vec<Cause> {
    let mut v = vec![
        Cause::GyroStale { age_ns: 25 * MS },
        Cause::GyroStale { age_ns: u64::MAX },
        Cause::GyroCounter {
            expected: 3,
            got: 9,
        },
        Cause::OperatorStale { age_ns: 60 * MS },
        Cause::OperatorCounter {
            expected: 4,
            got: 1,
        },
        Cause::EnableCleared,
        Cause::DeadManReleased,
        Cause::Controller {
            fault: faults::NON_FINITE_INPUT,
        },
        Cause::Controller {
            fault: faults::STALE_SENSOR | faults::COUNTER_JUMP,
        },
    ];
    v.extend(frame_faults("yaw_rate").into_iter().map(Cause::GyroFrame));
    v.extend(
        frame_faults("set_point")
            .into_iter()
            .map(Cause::OperatorFrame),
    );
    v.extend(BUS_KINDS.iter().map(|&kind| Cause::Bus {
        kind,
        detail: ShortText::new("connection reset by peer"),
    }));
    v
}

#[test]
fn cause_bits_and_codes() {
    for c in all_causes() {
        assert_eq!(c.bit(), model_bit(&c), "bit of {c:?}");
        assert_eq!(c.heartbeat_code(), model_code(&c), "code of {c:?}");
        assert_ne!(c.bit() & (faults::LATCHED | faults::LISTEN_ONLY), c.bit());
        assert_eq!(
            c.is_release(),
            matches!(c, Cause::EnableCleared | Cause::DeadManReleased),
            "is_release of {c:?}"
        );
    }
}

#[test]
fn causes_display_their_details() {
    let mut seen = BTreeSet::new();
    for c in all_causes() {
        let s = c.to_string();
        assert!(!s.is_empty() && s != "xyzzy", "{c:?} displays as {s:?}");
        seen.insert(s.clone());
        match c {
            Cause::Bus { kind, .. } => {
                assert!(s.contains("connection reset by peer"), "{s}");
                assert!(s.contains(kind.name()), "{s}");
            }
            Cause::GyroCounter { expected, got } | Cause::OperatorCounter { expected, got } => {
                assert!(
                    s.contains(&format!("expected {expected}, got {got}")),
                    "{s}"
                );
            }
            // Ages in milliseconds.
            Cause::GyroStale { age_ns: 25_000_000 } => assert!(s.contains("25.0 ms"), "{s}"),
            Cause::OperatorStale { age_ns } => {
                assert!(s.contains(&format!("{:.1} ms", age_ns as f64 / 1e6)), "{s}");
            }
            Cause::Controller { fault } => {
                assert!(s.contains(&faults::describe(fault)), "{s}");
            }
            _ => {}
        }
    }
    assert_eq!(
        seen.len(),
        all_causes().len(),
        "causes display alike: {seen:?}"
    );
    for f in frame_faults("yaw_rate") {
        let s = f.to_string();
        assert!(!s.is_empty() && s != "xyzzy", "{f:?} displays as {s:?}");
    }
    let texts: BTreeSet<String> = frame_faults("yaw_rate")
        .iter()
        .map(|f| f.to_string())
        .collect();
    assert_eq!(texts.len(), 6, "frame faults display alike: {texts:?}");
}

#[test]
fn names_for_logs() {
    assert_eq!(State::Disarmed.name(), "disarmed");
    assert_eq!(State::Armed.name(), "armed");
    assert_eq!(State::Engaged.name(), "engaged");
    let names: BTreeSet<&str> = BUS_KINDS.iter().map(|k| k.name()).collect();
    assert_eq!(names.len(), BUS_KINDS.len());
    for n in &names {
        assert!(
            !n.is_empty() && *n != "xyzzy" && n.to_lowercase() == *n,
            "{n:?}"
        );
    }
    let events = [
        Event::Armed,
        Event::Engaged,
        Event::Disarmed(Cause::EnableCleared),
        Event::EngageRefused(Refusal::Gyro),
    ];
    let whats: BTreeSet<&str> = events.iter().map(|e| e.what()).collect();
    assert_eq!(whats.len(), events.len(), "{whats:?}");
    for w in &whats {
        assert!(!w.is_empty() && *w != "xyzzy", "{w:?}");
    }
    assert_eq!(
        Event::EngageRefused(Refusal::ListenOnly).what(),
        Event::EngageRefused(Refusal::Gyro).what()
    );
    // Issue 11: `/operator/event` logs arm, engage and release; a fault's disarm is not a
    // release.
    assert_eq!(Event::Armed.what(), "arm");
    assert_eq!(Event::Engaged.what(), "engage");
    assert_eq!(Event::Disarmed(Cause::EnableCleared).what(), "release");
    assert_eq!(Event::Disarmed(Cause::DeadManReleased).what(), "release");
    for c in all_causes().into_iter().filter(|c| !c.is_release()) {
        let w = Event::Disarmed(c).what();
        assert!(w != "release" && !w.is_empty(), "{c:?}: {w}");
    }
}

#[test]
fn config_defaults_follow_the_spec() {
    for period in [MS, 10 * MS, 20 * MS] {
        let c = Config::for_period(period);
        assert_eq!(c.gyro_stale_ns, 2 * period);
        assert_eq!(c.operator_timeout_ns, 5 * period);
        assert_eq!(c.gyro_counter_bits, 4);
        assert_eq!(c.operator_counter_bits, Some(4));
        assert!(!c.listen_only);
        assert_eq!(c.yaw_rate_range, (-4.0, 4.0));
        assert_eq!(c.set_point_range, (-20.0, 20.0));
    }
}

#[test]
fn heartbeat_state_and_engaged() {
    let v = |state, fault| Verdict {
        state,
        fault,
        code: 0,
        set_point: None,
    };
    assert_eq!(v(State::Disarmed, 0).heartbeat_state(), 0);
    assert_eq!(v(State::Armed, 0).heartbeat_state(), 1);
    assert_eq!(v(State::Engaged, 0).heartbeat_state(), 2);
    let latched = faults::LATCHED | faults::BAD_CRC;
    assert_eq!(v(State::Disarmed, latched).heartbeat_state(), 3);
    assert_eq!(v(State::Armed, latched).heartbeat_state(), 1);
    assert!(v(State::Engaged, 0).engaged());
    assert!(!v(State::Armed, 0).engaged());
    assert!(!v(State::Disarmed, 0).engaged());
}

/// Fresh means "not older than" the limit: an age of exactly the limit is fresh, one
/// nanosecond more is stale.
#[test]
fn staleness_limits_are_inclusive() {
    let cfg = Config::for_period(10 * MS);
    let start = |s: &mut Safety| {
        s.on_gyro(100 * MS, gyro(0));
        s.on_operator(100 * MS, op(0, false));
        s.on_gyro(105 * MS, gyro(1));
        s.on_operator(105 * MS, op(1, true));
        assert_eq!(s.evaluate(105 * MS).state, State::Engaged);
    };
    let mut s = Safety::new(cfg);
    start(&mut s);
    assert_eq!(
        s.evaluate(105 * MS + cfg.gyro_stale_ns).state,
        State::Engaged
    );
    assert_eq!(
        s.evaluate(105 * MS + cfg.gyro_stale_ns + 1).state,
        State::Disarmed
    );
    assert_eq!(
        s.latched(),
        Some(Cause::GyroStale {
            age_ns: cfg.gyro_stale_ns + 1
        })
    );
    let mut s = Safety::new(cfg);
    start(&mut s);
    let mut c = 2;
    for t in (115..)
        .step_by(10)
        .take_while(|t| t * MS <= 105 * MS + cfg.operator_timeout_ns)
    {
        s.on_gyro(t * MS, gyro(c));
        c = (c + 1) % 16;
    }
    let edge = 105 * MS + cfg.operator_timeout_ns;
    assert_eq!(s.evaluate(edge).state, State::Engaged);
    s.on_gyro(edge + 1, gyro(c));
    assert_eq!(s.evaluate(edge + 1).state, State::Disarmed);
    assert_eq!(
        s.latched(),
        Some(Cause::OperatorStale {
            age_ns: cfg.operator_timeout_ns + 1
        })
    );
}

/// More events between two `take_events` than the log keeps (32): the first 32 are kept,
/// the rest counted in `lost_causes`, and the state stays right.
#[test]
fn events_beyond_the_log_are_counted() {
    let mut s = Safety::new(Config::for_period(10 * MS));
    for i in 0..20u8 {
        s.on_operator(MS * u64::from(i), op(i % 16, false)); // Armed
        s.on_bus_error(BusFaultKind::Receive, "x"); // Disarmed(Bus)
    }
    assert_eq!(s.state(), State::Disarmed);
    let events: Vec<Event> = s.take_events().collect();
    assert_eq!(events.len(), 32);
    assert_eq!(events[0], Event::Armed);
    assert!(matches!(events[31], Event::Disarmed(Cause::Bus { .. })));
    assert_eq!(s.take_causes().count(), 20);
    assert_eq!(s.lost_causes(), 8);
    // Taking empties the log: the next round starts from nothing lost anew.
    s.on_operator(30 * MS, op(4, false));
    assert_eq!(s.take_events().collect::<Vec<_>>(), vec![Event::Armed]);
    assert_eq!(s.lost_causes(), 8);
    // Causes beyond 32 are counted too.
    for _ in 0..40 {
        s.on_bus_error(BusFaultKind::Send, "y");
    }
    assert_eq!(s.take_causes().count(), 32);
    assert_eq!(s.lost_causes(), 16);
    assert_eq!(
        s.take_events().count(),
        1,
        "one disarm: the other faults came disarmed"
    );
}

fn gyro(counter: u8) -> Result<GyroSample, FrameFault> {
    Ok(GyroSample {
        yaw_rate: 0.5,
        status: 0,
        counter,
    })
}

fn op(counter: u8, enable: bool) -> Result<OperatorSample, FrameFault> {
    Ok(OperatorSample {
        enable,
        dead_man: true,
        set_point: 1.0,
        counter: Some(counter),
    })
}

#[test]
fn closed_command() {
    assert_eq!(Command::CLOSED.u(), 0.0);
    assert!(!Command::CLOSED.enable());
}

// --- the rolling counter ----------------------------------------------------------------

/// Reference: each value must be the previous accepted plus one modulo 2^bits.
#[derive(Debug, Clone, Default)]
struct CounterModel {
    bits: u8,
    last: Option<u8>,
}

impl CounterModel {
    fn modulus(&self) -> u16 {
        1 << self.bits.clamp(1, 8)
    }
    fn expected(&self) -> u8 {
        self.last
            .map_or(0, |l| ((u16::from(l) + 1) % self.modulus()) as u8)
    }
    fn check(&mut self, got: u8) -> CounterStatus {
        let m = self.modulus();
        if u16::from(got) >= m {
            return CounterStatus::Invalid { got };
        }
        let expected = self.expected();
        let status = match self.last {
            None => CounterStatus::First,
            Some(l) if l == got => CounterStatus::Repeated,
            Some(_) if got == expected => CounterStatus::Ok,
            Some(_) => CounterStatus::Jump {
                expected,
                got,
                skipped: ((u16::from(got) + m - u16::from(expected)) % m) as u8,
            },
        };
        self.last = Some(got);
        status
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn counter_matches_model(
        bits in 0u8..=10,
        ops in prop::collection::vec(
            prop_oneof![
                6 => Just(None),               // the next value
                2 => any::<u8>().prop_map(Some),
                1 => Just(Some(255)),
            ],
            1..60,
        ),
        resets in prop::collection::vec(any::<bool>(), 60),
    ) {
        let mut c = CounterCheck::new(bits);
        let mut m = CounterModel { bits, last: None };
        prop_assert_eq!(c.expected(), 0);
        for (i, op) in ops.iter().enumerate() {
            if resets[i] && i % 7 == 3 {
                c.reset();
                m.last = None;
            }
            let v = op.unwrap_or_else(|| m.expected());
            let want = m.check(v);
            let got = c.check(v);
            prop_assert_eq!(got, want, "value {} (bits {})", v, bits);
            prop_assert_eq!(got.is_ok(), matches!(want, CounterStatus::First | CounterStatus::Ok));
            prop_assert_eq!(c.last(), m.last);
            prop_assert_eq!(c.expected(), m.expected());
        }
    }
}

#[test]
fn counter_wraps_at_its_width() {
    for bits in 1..=8u8 {
        let m = 1u16 << bits;
        let mut c = CounterCheck::new(bits);
        assert_eq!(c.check((m - 1) as u8), CounterStatus::First);
        assert_eq!(c.check(0), CounterStatus::Ok, "bits {bits}");
        assert_eq!(u16::from(c.expected()), 1 % m);
        if m < 256 {
            assert_eq!(c.check(m as u8), CounterStatus::Invalid { got: m as u8 });
            assert_eq!(c.last(), Some(0), "an invalid value is not remembered");
        }
    }
    let mut c = CounterCheck::new(0); // clamped to 1 bit
    assert_eq!(c.check(2), CounterStatus::Invalid { got: 2 });
    assert_eq!(c.check(1), CounterStatus::First);
    assert_eq!(c.check(0), CounterStatus::Ok);
    let mut c = CounterCheck::new(9); // clamped to 8 bits
    assert_eq!(c.check(255), CounterStatus::First);
    assert_eq!(c.check(0), CounterStatus::Ok);
    assert!(!CounterStatus::Repeated.is_ok());
    assert!(!CounterStatus::Invalid { got: 1 }.is_ok());
    assert!(!CounterStatus::Jump {
        expected: 1,
        got: 3,
        skipped: 2
    }
    .is_ok());
}

// --- the position ---------------------------------------------------------------------

#[test]
fn position_integrates_each_sample_over_its_own_interval() {
    let mut p = Position::new(1.5, 20 * MS);
    assert_eq!(p.p(), 1.5);
    assert_eq!(
        p.on_sample(100 * MS, 2.0),
        None,
        "the first sample starts the clock"
    );
    assert_eq!(p.p(), 1.5);
    assert_eq!(p.on_sample(110 * MS, 1.0), None);
    assert!((p.p() - (1.5 + 0.010)).abs() < 1e-12, "{}", p.p());
    // An interval of exactly the threshold is not a gap.
    assert_eq!(p.on_sample(130 * MS, -1.0), None);
    assert!((p.p() - (1.5 + 0.010 - 0.020)).abs() < 1e-12, "{}", p.p());
    // A sample older than the previous is ignored.
    assert_eq!(p.on_sample(120 * MS, 3.0), None);
    assert!((p.p() - 1.49).abs() < 1e-12, "{}", p.p());
    // A sample at the same time adds nothing.
    assert_eq!(p.on_sample(130 * MS, 0.5), None);
    assert!((p.p() - 1.49).abs() < 1e-12, "{}", p.p());
    assert_eq!(p.error_bound(), 0.0);
    // A 0.5 s gap: integrated all the same, bounded by gap × max |v|: every speed seen so
    // far counts, the ignored 3.0 too (the bound errs on the safe side).
    let g = p.on_sample(630 * MS, 0.5).expect("a gap");
    assert_eq!((g.from_ns, g.to_ns), (130 * MS, 630 * MS));
    assert!((g.seconds() - 0.5).abs() < 1e-12);
    assert!((g.error_bound - 1.5).abs() < 1e-12, "{g:?}");
    assert!((p.p() - (1.49 + 0.25)).abs() < 1e-12, "{}", p.p());
    // The sample after the gap counts for max |v| too.
    let g = p.on_sample(660 * MS, -4.0).expect("a gap");
    assert!((g.error_bound - 0.030 * 4.0).abs() < 1e-12, "{g:?}");
    assert!((p.error_bound() - (1.5 + 0.12)).abs() < 1e-12);
    assert!((p.p() - (1.74 - 0.12)).abs() < 1e-12, "{}", p.p());
}
