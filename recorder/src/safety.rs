//! The recorder's safety layer (SPEC §8): decides each tick whether the controller's
//! command may go out, or `u = 0` (all main valves closed).
//!
//! * `u = 0` from the start until the operator enables (a rising edge of Enable with the
//!   dead-man held);
//! * a stale gyro (older than `stale_periods` periods), a counter jump, a bad CRC, a
//!   non-finite or out-of-range value, a sensor status fault: `u = 0` on that same tick,
//!   latched until the operator re-enables (a new rising edge), logged with its cause;
//! * releasing the dead-man or the enable switch: `u = 0` at once, and re-enabling needs
//!   a new rising edge.
//!
//! Pure state machine: no clock, no I/O, no allocation; the loop feeds it frames and times.

use crate::integrity::{CounterCheck, CounterStatus};
use crate::roles::{GyroReading, OperatorInput, RoleFault};
use controller::faults;

/// Settings of the safety layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// Controller period [ns].
    pub period_ns: u64,
    /// A gyro sample older than this many periods is stale.
    pub stale_periods: u64,
    /// Bits of the gyro's rolling counter.
    pub counter_bits: u8,
}

/// The cause of a fault, for the log (allocation-free).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cause {
    /// No gyro sample for `age_ns`.
    Stale {
        /// Age of the last sample [ns] (`u64::MAX` when none ever came).
        age_ns: u64,
    },
    /// The gyro frame failed its checks.
    Gyro(RoleFault),
    /// The gyro reported "not available" (read as NaN).
    NotAvailable,
    /// The gyro's counter jumped.
    Counter {
        /// Expected value.
        expected: u8,
        /// Received value.
        got: u8,
    },
    /// The operator released the dead-man or the enable switch.
    OperatorRelease,
    /// The operator frame failed its checks.
    Operator(RoleFault),
}

impl Cause {
    /// The fault bit of this cause.
    pub fn bit(&self) -> u32 {
        match self {
            Cause::Stale { .. } => faults::STALE_SENSOR,
            Cause::Gyro(RoleFault::BadCrc { .. }) | Cause::Operator(RoleFault::BadCrc { .. }) => {
                faults::BAD_CRC
            }
            Cause::Gyro(RoleFault::NonFinite { .. }) | Cause::NotAvailable => {
                faults::NON_FINITE_INPUT
            }
            Cause::Gyro(_) | Cause::Operator(_) => faults::OUT_OF_RANGE,
            Cause::Counter { .. } => faults::COUNTER_JUMP,
            Cause::OperatorRelease => faults::OPERATOR_RELEASE,
        }
    }
}

impl std::fmt::Display for Cause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Cause::Stale { age_ns: u64::MAX } => write!(f, "stale gyro: no sample received"),
            Cause::Stale { age_ns } => {
                write!(
                    f,
                    "stale gyro: last sample {:.1} ms old",
                    *age_ns as f64 * 1e-6
                )
            }
            Cause::Gyro(e) => write!(f, "gyro frame: {e}"),
            Cause::NotAvailable => write!(f, "gyro yaw rate not available (NaN)"),
            Cause::Counter { expected, got } => {
                write!(f, "gyro counter jump: expected {expected}, got {got}")
            }
            Cause::OperatorRelease => write!(f, "operator released enable/dead-man"),
            Cause::Operator(e) => write!(f, "operator frame: {e}"),
        }
    }
}

/// What the safety layer decided for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// Whether the controller's command may be sent (else `u = 0`, enable bit clear).
    pub allow: bool,
    /// Fault bits in force this tick (including [`faults::LATCHED`] when latched).
    pub fault: u32,
    /// Whether the operator has enabled (and not released since).
    pub enabled: bool,
}

/// The safety state machine.
#[derive(Debug, Clone)]
pub struct Safety {
    cfg: SafetyConfig,
    counter: CounterCheck,
    last_gyro_ns: Option<u64>,
    yaw_rate: f64,
    latched: u32,
    enabled: bool,
    last_enable_input: bool,
    set_point: Option<f64>,
    /// Faults detected since the last [`Safety::take_new`], at most 8 kept.
    pending: [Option<Cause>; 8],
}

impl Safety {
    /// A new layer: not enabled, nothing received.
    pub fn new(cfg: SafetyConfig) -> Self {
        Self {
            counter: CounterCheck::new(cfg.counter_bits),
            cfg,
            last_gyro_ns: None,
            yaw_rate: f64::NAN,
            latched: 0,
            enabled: false,
            last_enable_input: false,
            set_point: None,
            pending: [None; 8],
        }
    }

    fn raise(&mut self, cause: Cause) {
        self.latched |= cause.bit();
        if let Some(slot) = self.pending.iter_mut().find(|s| s.is_none()) {
            *slot = Some(cause);
        }
    }

    /// A gyro frame arrived at `rx_ns`, decoded as `reading`; `not_available` when its
    /// raw value is the signal's "not available" code.
    pub fn on_gyro(
        &mut self,
        rx_ns: u64,
        reading: Result<GyroReading, RoleFault>,
        not_available: bool,
    ) {
        match reading {
            Ok(r) if not_available || !r.yaw_rate.is_finite() => {
                let _ = self.counter.check(r.counter);
                self.raise(Cause::NotAvailable);
            }
            Ok(r) => match self.counter.check(r.counter) {
                CounterStatus::First | CounterStatus::Ok => {
                    self.last_gyro_ns = Some(rx_ns);
                    self.yaw_rate = r.yaw_rate;
                }
                CounterStatus::Repeated => {}
                CounterStatus::Jump { expected, got, .. } => {
                    self.raise(Cause::Counter { expected, got });
                    self.last_gyro_ns = Some(rx_ns);
                    self.yaw_rate = r.yaw_rate;
                }
                CounterStatus::Invalid { got } => self.raise(Cause::Counter {
                    expected: self.counter.last().map_or(0, |c| c.wrapping_add(1)),
                    got,
                }),
            },
            Err(RoleFault::OutOfRange { .. }) if not_available => self.raise(Cause::NotAvailable),
            Err(e) => self.raise(Cause::Gyro(e)),
        }
    }

    /// An operator frame arrived.
    pub fn on_operator(&mut self, input: Result<OperatorInput, RoleFault>) {
        match input {
            Ok(o) => {
                let armed = o.enable && o.dead_man;
                if armed && !self.last_enable_input {
                    // Rising edge: enable, and clear what was latched.
                    self.enabled = true;
                    self.latched = 0;
                }
                if !armed && self.enabled {
                    self.enabled = false;
                    self.raise(Cause::OperatorRelease);
                    // Release is not a latched fault: the next rising edge re-enables.
                    self.latched &= !faults::OPERATOR_RELEASE;
                }
                self.last_enable_input = armed;
                if o.set_point.is_finite() {
                    self.set_point = Some(o.set_point);
                }
            }
            Err(e) => self.raise(Cause::Operator(e)),
        }
    }

    /// The latest valid yaw rate (NaN before the first).
    pub fn yaw_rate(&self) -> f64 {
        self.yaw_rate
    }

    /// The operator's latest set-point, if any came.
    pub fn set_point(&self) -> Option<f64> {
        self.set_point
    }

    /// The decision for the tick at `now_ns` (after this tick's frames were fed).
    pub fn evaluate(&mut self, now_ns: u64) -> Verdict {
        // Staleness is judged once the gyro has spoken (before that nothing is allowed
        // anyway); an enabled loop that never heard the gyro is stale at once.
        if self.last_gyro_ns.is_some() || self.enabled {
            let age = self
                .last_gyro_ns
                .map_or(u64::MAX, |t| now_ns.saturating_sub(t));
            if age > self.cfg.stale_periods * self.cfg.period_ns
                && self.latched & faults::STALE_SENSOR == 0
            {
                self.raise(Cause::Stale { age_ns: age });
            }
        }
        let fault = if self.latched != 0 {
            self.latched | faults::LATCHED
        } else {
            0
        };
        Verdict {
            allow: self.enabled && self.latched == 0 && self.last_gyro_ns.is_some(),
            fault,
            enabled: self.enabled,
        }
    }

    /// The faults detected since the last call, oldest first.
    pub fn take_new(&mut self) -> impl Iterator<Item = Cause> + '_ {
        self.pending.iter_mut().filter_map(Option::take)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 10_000_000;

    fn safety() -> Safety {
        Safety::new(SafetyConfig {
            period_ns: P,
            stale_periods: 2,
            counter_bits: 4,
        })
    }

    fn gyro(counter: u8) -> Result<GyroReading, RoleFault> {
        Ok(GyroReading {
            yaw_rate: 0.1,
            status: 0,
            counter,
        })
    }

    fn op(on: bool) -> Result<OperatorInput, RoleFault> {
        Ok(OperatorInput {
            enable: on,
            dead_man: on,
            set_point: 1.0,
            counter: None,
        })
    }

    #[test]
    fn zero_until_enabled_then_allows() {
        let mut s = safety();
        s.on_gyro(0, gyro(0), false);
        assert!(!s.evaluate(P / 2).allow);
        s.on_operator(op(true));
        s.on_gyro(P, gyro(1), false);
        let v = s.evaluate(P + P / 2);
        assert!(v.allow && v.enabled && v.fault == 0);
    }

    #[test]
    fn each_fault_zeroes_the_same_tick_and_latches() {
        type Inject = fn(&mut Safety, u64);
        let cases: [(&str, Inject, u32); 4] = [
            (
                "crc",
                |s, t| {
                    s.on_gyro(
                        t,
                        Err(RoleFault::BadCrc {
                            computed: 1,
                            received: 2,
                        }),
                        false,
                    )
                },
                faults::BAD_CRC,
            ),
            (
                "nan",
                |s, t| s.on_gyro(t, gyro(5), true),
                faults::NON_FINITE_INPUT,
            ),
            (
                "jump",
                |s, t| s.on_gyro(t, gyro(9), false),
                faults::COUNTER_JUMP,
            ),
            (
                "range",
                |s, t| {
                    s.on_gyro(
                        t,
                        Err(RoleFault::OutOfRange {
                            signal: "yaw_rate",
                            value: 9.0,
                        }),
                        false,
                    )
                },
                faults::OUT_OF_RANGE,
            ),
        ];
        for (name, inject, bit) in cases {
            let mut s = safety();
            s.on_operator(op(true));
            for k in 0..5u64 {
                s.on_gyro(k * P, gyro(k as u8), false);
                assert!(s.evaluate(k * P + 1).allow, "{name}");
            }
            inject(&mut s, 5 * P);
            let v = s.evaluate(5 * P + 1);
            assert!(!v.allow, "{name}");
            assert_ne!(v.fault & bit, 0, "{name}: {:#x}", v.fault);
            assert_eq!(s.take_new().count(), 1, "{name}");
            // Latched: good frames do not clear it.
            s.on_gyro(6 * P, gyro(10), false);
            s.on_gyro(7 * P, gyro(11), false);
            assert!(!s.evaluate(7 * P + 1).allow, "{name}");
            // Operator re-enable (release, then rising edge) clears it.
            s.on_operator(op(false));
            s.on_operator(op(true));
            s.on_gyro(8 * P, gyro(12), false);
            assert!(s.evaluate(8 * P + 1).allow, "{name}");
        }
    }

    #[test]
    fn stale_gyro_after_two_periods() {
        let mut s = safety();
        s.on_operator(op(true));
        s.on_gyro(0, gyro(0), false);
        assert!(s.evaluate(2 * P).allow);
        let v = s.evaluate(2 * P + 1);
        assert!(!v.allow);
        assert_ne!(v.fault & faults::STALE_SENSOR, 0);
        let causes: Vec<Cause> = s.take_new().collect();
        assert!(matches!(causes[..], [Cause::Stale { .. }]), "{causes:?}");
        assert!(causes[0].to_string().contains("stale"));
    }

    #[test]
    fn operator_release_zeroes_and_needs_a_new_edge() {
        let mut s = safety();
        s.on_operator(op(true));
        s.on_gyro(0, gyro(0), false);
        assert!(s.evaluate(1).allow);
        s.on_operator(op(false));
        let v = s.evaluate(2);
        assert!(!v.allow && !v.enabled);
        assert!(matches!(s.take_new().next(), Some(Cause::OperatorRelease)));
        s.on_operator(op(true));
        assert!(s.evaluate(3).allow);
    }
}
