//! Unit tests of the state machine: one scenario per rule of SPEC §8.1.
#![allow(clippy::unwrap_used)]

use super::*;

const P: u64 = 10_000_000;

fn safety() -> Safety {
    Safety::new(Config::for_period(P))
}

struct Bench {
    s: Safety,
    t: u64,
    g: u8,
    o: u8,
}

impl Bench {
    fn new() -> Self {
        Self {
            s: safety(),
            t: 0,
            g: 0,
            o: 0,
        }
    }
    fn gyro(&mut self) -> GyroUse {
        let c = self.g;
        self.g = (self.g + 1) % 16;
        self.s.on_gyro(
            self.t,
            Ok(GyroSample {
                yaw_rate: 0.1,
                status: 0,
                counter: c,
            }),
        )
    }
    fn op(&mut self, enable: bool, dead_man: bool) {
        let c = self.o;
        self.o = (self.o + 1) % 16;
        self.s.on_operator(
            self.t,
            Ok(OperatorSample {
                enable,
                dead_man,
                set_point: 1.0,
                counter: Some(c),
            }),
        );
    }
    /// One period: a gyro frame, an operator frame, the tick.
    fn tick(&mut self, enable: bool, dead_man: bool) -> Verdict {
        self.t += P;
        self.gyro();
        self.op(enable, dead_man);
        self.s.evaluate(self.t + 1)
    }
    fn engage(&mut self) {
        self.tick(false, false);
        let v = self.tick(true, true);
        assert!(v.engaged(), "{v:?}");
    }
}

#[test]
fn switch_held_from_power_up_never_engages() {
    let mut b = Bench::new();
    for _ in 0..100 {
        let v = b.tick(true, true);
        assert_eq!(v.state, State::Disarmed);
        assert_eq!(b.s.command(0.5, 0), Command::CLOSED);
    }
}

#[test]
fn arm_then_edge_engages_and_sends() {
    let mut b = Bench::new();
    assert_eq!(b.tick(false, false).state, State::Armed);
    assert_eq!(b.tick(false, true).state, State::Armed);
    assert!(b.tick(true, true).engaged());
    let c = b.s.command(0.5, 0);
    assert_eq!((c.u(), c.enable()), (0.5, true));
    assert_eq!(b.s.command(7.0, 0).u(), 1.0);
    let events: Vec<_> = b.s.take_events().collect();
    assert_eq!(events, [Event::Armed, Event::Engaged]);
}

#[test]
fn edge_without_dead_man_does_not_engage_and_dead_man_later_does_not_either() {
    let mut b = Bench::new();
    b.tick(false, false);
    assert_eq!(b.tick(true, false).state, State::Armed);
    // Pressing the dead-man while Enable stays 1 is not an edge.
    assert_eq!(b.tick(true, true).state, State::Armed);
}

#[test]
fn dead_man_again_does_not_clear_a_latched_fault() {
    let mut b = Bench::new();
    b.engage();
    b.t += P;
    b.g = (b.g + 3) % 16; // counter jump
    b.gyro();
    b.op(true, true);
    let v = b.s.evaluate(b.t + 1);
    assert_eq!(v.state, State::Disarmed);
    assert_ne!(v.fault & faults::COUNTER_JUMP, 0);
    // Release and press the dead-man with Enable held: still disarmed, still latched.
    b.tick(true, false);
    let v = b.tick(true, true);
    assert_eq!(v.state, State::Disarmed);
    assert_ne!(v.fault & faults::LATCHED, 0);
    // Enable 0 (arm), then the edge: engaged, cleared.
    b.tick(false, false);
    let v = b.tick(true, true);
    assert!(v.engaged());
    assert_eq!(v.fault, 0);
}

#[test]
fn operator_timeout_disarms() {
    let mut b = Bench::new();
    b.engage();
    // Gyro goes on, operator frames stop.
    for k in 1..=5u64 {
        b.t += P;
        b.gyro();
        let v = b.s.evaluate(b.t);
        assert_eq!(v.engaged(), k * P <= 5 * P, "tick {k}");
    }
    b.t += P;
    b.gyro();
    let v = b.s.evaluate(b.t);
    assert_eq!(v.state, State::Disarmed);
    assert_ne!(v.fault & faults::OPERATOR_STALE, 0);
    let c: Vec<_> = b.s.take_causes().collect();
    assert!(matches!(c[..], [Cause::OperatorStale { .. }]), "{c:?}");
}

#[test]
fn repeated_counter_is_not_a_sample_and_goes_stale() {
    let mut b = Bench::new();
    b.engage();
    let last = b.g.wrapping_sub(1) % 16;
    for _ in 0..3 {
        b.t += P;
        let r = b.s.on_gyro(
            b.t,
            Ok(GyroSample {
                yaw_rate: 0.1,
                status: 0,
                counter: last,
            }),
        );
        assert_eq!(r, GyroUse::Repeated);
        b.op(true, true);
    }
    let v = b.s.evaluate(b.t);
    assert_eq!(v.state, State::Disarmed);
    assert_ne!(v.fault & faults::STALE_SENSOR, 0);
}

#[test]
fn each_frame_fault_disarms_on_its_tick() {
    let cases: [(FrameFault, u32, u8); 4] = [
        (
            FrameFault::BadCrc {
                computed: 1,
                received: 2,
            },
            faults::BAD_CRC,
            3,
        ),
        (FrameFault::NotAvailable, faults::NON_FINITE_INPUT, 4),
        (
            FrameFault::OutOfRange {
                signal: "yaw_rate",
                value: 9.0,
            },
            faults::OUT_OF_RANGE,
            4,
        ),
        (
            FrameFault::SensorStatus { status: 3 },
            faults::SENSOR_STATUS,
            5,
        ),
    ];
    for (fault, bit, code) in cases {
        let mut b = Bench::new();
        b.engage();
        b.t += P;
        assert_eq!(b.s.on_gyro(b.t, Err(fault)), GyroUse::Refused);
        let v = b.s.evaluate(b.t);
        assert_eq!(v.state, State::Disarmed, "{fault:?}");
        assert_eq!(v.fault, bit | faults::LATCHED, "{fault:?}");
        assert_eq!(v.code, code, "{fault:?}");
        // An operator frame fault: operator bit, operator code.
        let mut b = Bench::new();
        b.engage();
        b.t += P;
        b.s.on_operator(b.t, Err(fault));
        let v = b.s.evaluate(b.t);
        assert_eq!(v.state, State::Disarmed);
        assert_eq!(v.fault, faults::OPERATOR_FRAME | faults::LATCHED);
        assert_eq!(v.code, 8);
    }
}

#[test]
fn controller_fault_and_bus_error_disarm() {
    let mut b = Bench::new();
    b.engage();
    assert_eq!(b.s.command(f64::NAN, 0), Command::CLOSED);
    assert_eq!(b.s.current().state, State::Disarmed);
    assert_eq!(b.s.current().code, 13);
    let mut b = Bench::new();
    b.engage();
    b.s.on_bus_error(BusFaultKind::Closed, "peer closed");
    assert_eq!(b.s.command(0.3, 0), Command::CLOSED);
    let v = b.s.current();
    assert_eq!((v.state, v.code), (State::Disarmed, 9));
    assert_ne!(v.fault & faults::BUS, 0);
    let c: Vec<_> = b.s.take_causes().collect();
    assert_eq!(c[0].to_string(), "bus connection lost: peer closed");
}

#[test]
fn listen_only_never_engages() {
    let mut s = Safety::new(Config {
        listen_only: true,
        ..Config::for_period(P)
    });
    let mut b = Bench::new();
    std::mem::swap(&mut b.s, &mut s);
    b.tick(false, false);
    let v = b.tick(true, true);
    assert_eq!(v.state, State::Armed);
    assert_ne!(v.fault & faults::LISTEN_ONLY, 0);
    assert!(b
        .s
        .take_events()
        .any(|e| e == Event::EngageRefused(Refusal::ListenOnly)));
}

#[test]
fn edge_with_stale_gyro_is_refused() {
    let mut b = Bench::new();
    b.tick(false, false);
    b.t += 5 * P;
    b.op(true, true);
    let v = b.s.evaluate(b.t);
    assert_eq!(v.state, State::Disarmed);
    assert!(b
        .s
        .take_events()
        .any(|e| e == Event::EngageRefused(Refusal::Gyro)));
}

#[test]
fn position_integrates_each_sample_over_its_interval() {
    let mut p = Position::new(0.0, 2 * P);
    assert_eq!(p.on_sample(0, 1.0), None);
    assert_eq!(p.on_sample(P, 1.0), None);
    assert!((p.p() - 0.01).abs() < 1e-15);
    let g = p.on_sample(P + 50 * P, 2.0).unwrap();
    assert!((p.p() - (0.01 + 1.0)).abs() < 1e-12);
    assert!((g.seconds() - 0.5).abs() < 1e-12);
    assert!((g.error_bound - 1.0).abs() < 1e-12);
    assert_eq!(p.on_sample(0, 5.0), None, "older sample ignored");
    assert_eq!(p.on_sample(52 * P, f64::NAN), None);
}

#[test]
fn short_text_truncates_at_char_boundary() {
    let s = "é".repeat(60);
    let t = ShortText::new(&s);
    assert_eq!(t.as_str().len(), 94);
}

#[test]
fn events_beyond_the_buffer_are_counted_not_lost_silently() {
    let mut b = Bench::new();
    b.t += P;
    b.gyro();
    b.op(false, false); // armed: 1 event
    for _ in 0..20 {
        b.op(true, true); // engaged
        b.op(false, false); // Enable cleared: disarmed (one fault)
        b.op(false, false); // armed again
    }
    // 61 events and 20 faults in one tick: 32 events kept, 29 counted as lost.
    assert_eq!(b.s.take_events().count(), 32);
    assert_eq!(b.s.take_causes().count(), 20);
    assert_eq!(b.s.lost_causes(), 29);
    assert_eq!(b.s.state(), State::Armed);
}
