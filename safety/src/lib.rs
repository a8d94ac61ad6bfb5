//! The recorder's safety state machine (SPEC §8.1): the contract with the people near the
//! machine, as one small module with no I/O. Decoded frames, bus errors and the clock go
//! in; the decision of each tick comes out.
//!
//! States: [`State::Disarmed`] (power-up, and after every fault or release),
//! [`State::Armed`] (a fresh, valid operator frame with Enable = 0 was seen) and
//! [`State::Engaged`] (a rising edge of Enable with the dead-man held, every input fresh
//! and valid). Any fault disarms on the tick it is seen and stays latched until the next
//! engaging edge.
//!
//! The spool command that may leave the recorder is a [`Command`], which only
//! [`Safety::command`] builds: its `u` is non-zero only when the state is engaged, so the
//! invariant `u_sent ≠ 0 ⇒ engaged` holds by construction.
//!
//! Allocation-free and `Copy` throughout, so the real-time loop can run it. The daemon,
//! the simulated machine's tests and replay all run this same code.

mod position;
mod text;

pub use can::counter::{CounterCheck, CounterStatus};
pub use position::{Gap, Position};
pub use text::ShortText;

use controller::faults;

/// Settings of the state machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// A gyro sample older than this [ns] (by its receive time) is stale (SPEC: 2 periods).
    pub gyro_stale_ns: u64,
    /// An operator frame older than this [ns] is stale (SPEC: `operator_timeout`, default
    /// 5 periods).
    pub operator_timeout_ns: u64,
    /// Bits of the gyro's rolling counter.
    pub gyro_counter_bits: u8,
    /// Bits of the operator frame's rolling counter, if it has one.
    pub operator_counter_bits: Option<u8>,
    /// Listen-only: never engage, `u_sent = 0` always.
    pub listen_only: bool,
    /// Allowed yaw rates `[lo, hi]` [rad/s] (the DBC's range); outside it a sample is a
    /// fault even if the decoder let it through.
    pub yaw_rate_range: (f64, f64),
    /// Allowed set-points `[lo, hi]` [rad] (the DBC's range).
    pub set_point_range: (f64, f64),
}

impl Config {
    /// The SPEC defaults for a controller period [ns]: gyro stale after 2 periods,
    /// operator after 5, 4-bit counters on both frames, transmitting, the trial machine's
    /// DBC ranges (|v| ≤ 4 rad/s, set-point in [-20, 20] rad).
    pub fn for_period(period_ns: u64) -> Self {
        Self {
            gyro_stale_ns: 2 * period_ns,
            operator_timeout_ns: 5 * period_ns,
            gyro_counter_bits: 4,
            operator_counter_bits: Some(4),
            listen_only: false,
            yaw_rate_range: (-4.0, 4.0),
            set_point_range: (-20.0, 20.0),
        }
    }
}

/// The three states of SPEC §8.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Power-up, and after every fault or release: `u = 0`.
    Disarmed,
    /// A fresh, valid operator frame with Enable = 0 was seen: ready for an engaging edge.
    Armed,
    /// The controller's command goes out.
    Engaged,
}

impl State {
    /// Lower-case name for logs.
    pub fn name(self) -> &'static str {
        match self {
            State::Disarmed => "disarmed",
            State::Armed => "armed",
            State::Engaged => "engaged",
        }
    }
}

/// One gyro frame, decoded (before the state machine's checks of its counter and value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroSample {
    /// Yaw rate [rad/s].
    pub yaw_rate: f64,
    /// Sensor status (0 = OK).
    pub status: u8,
    /// Rolling counter.
    pub counter: u8,
}

/// One operator frame, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorSample {
    /// Enable switch.
    pub enable: bool,
    /// Dead-man button held.
    pub dead_man: bool,
    /// Set-point [rad].
    pub set_point: f64,
    /// Rolling counter, if the frame has one.
    pub counter: Option<u8>,
}

/// Why a received frame could not be used (found by the frame's decoder).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameFault {
    /// CRC mismatch.
    BadCrc {
        /// CRC computed over the payload.
        computed: u8,
        /// CRC carried in the frame.
        received: u8,
    },
    /// A value outside its allowed range.
    OutOfRange {
        /// Signal role, e.g. `yaw_rate`, `set_point`.
        signal: &'static str,
        /// The value.
        value: f64,
    },
    /// A value that is NaN or infinite.
    NonFinite {
        /// Signal role.
        signal: &'static str,
    },
    /// The sender's "not available" code.
    NotAvailable,
    /// A sensor status other than OK.
    SensorStatus {
        /// The status.
        status: u8,
    },
    /// Too short, a remote or error frame, or the wrong frame type.
    Malformed {
        /// Payload bytes needed (0 when the kind is wrong).
        need: u8,
        /// Payload bytes received.
        got: u8,
    },
}

impl std::fmt::Display for FrameFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameFault::BadCrc { computed, received } => write!(
                f,
                "CRC 0x{received:02X} in frame, computed 0x{computed:02X}"
            ),
            FrameFault::OutOfRange { signal, value } => {
                write!(f, "{signal} = {value} out of range")
            }
            FrameFault::NonFinite { signal } => write!(f, "{signal} is not finite"),
            FrameFault::NotAvailable => write!(f, "value not available"),
            FrameFault::SensorStatus { status } => write!(f, "sensor status {status} (not OK)"),
            FrameFault::Malformed { need: 0, got } => {
                write!(f, "remote, error or wrong-type frame ({got} bytes)")
            }
            FrameFault::Malformed { need, got } => write!(f, "{got} data bytes, need {need}"),
        }
    }
}

/// What kind of bus error happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusFaultKind {
    /// Receiving failed.
    Receive,
    /// Sending failed.
    Send,
    /// The outgoing buffer is full (the peer does not read).
    Overflow,
    /// The connection was lost or the interface went down.
    Closed,
    /// The peer sent something that breaks the protocol.
    Malformed,
}

impl BusFaultKind {
    /// Lower-case name for logs.
    pub fn name(self) -> &'static str {
        match self {
            BusFaultKind::Receive => "receive failure",
            BusFaultKind::Send => "send failure",
            BusFaultKind::Overflow => "outgoing buffer full",
            BusFaultKind::Closed => "connection lost",
            BusFaultKind::Malformed => "malformed input",
        }
    }
}

/// The cause of a fault, for the log (allocation-free, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cause {
    /// No new gyro sample for `age_ns` (`u64::MAX`: none ever came).
    GyroStale {
        /// Age of the newest sample [ns].
        age_ns: u64,
    },
    /// The gyro frame failed its checks.
    GyroFrame(FrameFault),
    /// The gyro's counter jumped (or does not fit its width).
    GyroCounter {
        /// Expected value.
        expected: u8,
        /// Received value.
        got: u8,
    },
    /// No new operator frame for `age_ns`.
    OperatorStale {
        /// Age of the newest frame [ns].
        age_ns: u64,
    },
    /// The operator frame failed its checks.
    OperatorFrame(FrameFault),
    /// The operator frame's counter jumped.
    OperatorCounter {
        /// Expected value.
        expected: u8,
        /// Received value.
        got: u8,
    },
    /// The operator cleared Enable while engaged.
    EnableCleared,
    /// The operator released the dead-man while engaged.
    DeadManReleased,
    /// The controller's own output was not finite, or it flagged a fault, while engaged.
    Controller {
        /// The controller's fault bits (plus [`faults::NON_FINITE_INPUT`] for a
        /// non-finite `u`).
        fault: u32,
    },
    /// A bus error.
    Bus {
        /// What failed.
        kind: BusFaultKind,
        /// The error's own message (truncated).
        detail: ShortText,
    },
    /// The loop itself ran a tick this late, longer than the operator timeout: for that
    /// long nobody was in control of the valve (the process was stopped, swapped out or
    /// starved), however fresh the frames that waited for it look.
    TickOverrun {
        /// How late the tick ran [ns].
        late_ns: u64,
    },
}

impl Cause {
    /// The fault bit of this cause (the log format's `FaultFlag`).
    pub fn bit(&self) -> u32 {
        match self {
            Cause::GyroStale { .. } => faults::STALE_SENSOR,
            Cause::GyroFrame(FrameFault::BadCrc { .. }) => faults::BAD_CRC,
            Cause::GyroFrame(FrameFault::NonFinite { .. } | FrameFault::NotAvailable) => {
                faults::NON_FINITE_INPUT
            }
            Cause::GyroFrame(FrameFault::SensorStatus { .. }) => faults::SENSOR_STATUS,
            Cause::GyroFrame(FrameFault::OutOfRange { .. } | FrameFault::Malformed { .. }) => {
                faults::OUT_OF_RANGE
            }
            Cause::GyroCounter { .. } => faults::COUNTER_JUMP,
            Cause::OperatorStale { .. } => faults::OPERATOR_STALE,
            Cause::OperatorFrame(_) | Cause::OperatorCounter { .. } => faults::OPERATOR_FRAME,
            Cause::EnableCleared | Cause::DeadManReleased => faults::OPERATOR_RELEASE,
            Cause::Controller { .. } => faults::CONTROLLER_OUTPUT,
            Cause::Bus {
                kind: BusFaultKind::Send | BusFaultKind::Overflow,
                ..
            } => faults::TX,
            Cause::Bus { .. } => faults::BUS,
            Cause::TickOverrun { .. } => faults::DEADLINE,
        }
    }

    /// The heartbeat's fault code (the DBC's `FaultCode` value table).
    pub fn heartbeat_code(&self) -> u8 {
        match self {
            Cause::GyroStale { .. } => 1,
            Cause::GyroCounter { .. } => 2,
            Cause::GyroFrame(FrameFault::BadCrc { .. }) => 3,
            Cause::GyroFrame(FrameFault::SensorStatus { .. }) => 5,
            Cause::GyroFrame(_) => 4,
            Cause::EnableCleared => 6,
            Cause::DeadManReleased => 7,
            Cause::OperatorFrame(FrameFault::OutOfRange {
                signal: "set_point",
                ..
            }) => 11,
            Cause::OperatorFrame(_) | Cause::OperatorCounter { .. } => 8,
            Cause::Bus { .. } => 9,
            Cause::OperatorStale { .. } => 12,
            Cause::Controller { .. } => 13,
            Cause::TickOverrun { .. } => 10,
        }
    }

    /// Whether the cause is the operator's own action (a release), not a failure.
    pub fn is_release(&self) -> bool {
        matches!(self, Cause::EnableCleared | Cause::DeadManReleased)
    }
}

impl std::fmt::Display for Cause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |ns: u64| ns as f64 * 1e-6;
        match self {
            Cause::GyroStale { age_ns: u64::MAX } => write!(f, "stale gyro: no sample received"),
            Cause::GyroStale { age_ns } => {
                write!(f, "stale gyro: newest sample {:.1} ms old", ms(*age_ns))
            }
            Cause::GyroFrame(e) => write!(f, "gyro frame: {e}"),
            Cause::GyroCounter { expected, got } => {
                write!(f, "gyro counter jump: expected {expected}, got {got}")
            }
            Cause::OperatorStale { age_ns } => {
                write!(f, "stale operator frame: newest {:.1} ms old", ms(*age_ns))
            }
            Cause::OperatorFrame(e) => write!(f, "operator frame: {e}"),
            Cause::OperatorCounter { expected, got } => {
                write!(f, "operator counter jump: expected {expected}, got {got}")
            }
            Cause::EnableCleared => write!(f, "operator cleared Enable"),
            Cause::DeadManReleased => write!(f, "operator released the dead-man"),
            Cause::Controller { fault } => write!(
                f,
                "controller output not usable ({})",
                faults::describe(*fault)
            ),
            Cause::Bus { kind, detail } => write!(f, "bus {}: {detail}", kind.name()),
            Cause::TickOverrun { late_ns } => write!(
                f,
                "control loop stalled: the tick ran {:.1} ms late",
                ms(*late_ns)
            ),
        }
    }
}

/// A state change, for `/operator/event`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// `disarmed → armed`.
    Armed,
    /// `armed → engaged` (clears the latched fault).
    Engaged,
    /// `armed/engaged → disarmed`, with its cause.
    Disarmed(Cause),
    /// An engaging edge came but an input was not fresh and valid (or listen-only).
    EngageRefused(Refusal),
}

impl Event {
    /// Short name for the log's `what` field.
    pub fn what(&self) -> &'static str {
        match self {
            Event::Armed => "arm",
            Event::Engaged => "engage",
            Event::Disarmed(c) if c.is_release() => "release",
            Event::Disarmed(_) => "disarm",
            Event::EngageRefused(_) => "engage refused",
        }
    }
}

/// Why an engaging edge was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No gyro sample yet, or the newest one is stale or was bad.
    Gyro,
    /// The recorder is listen-only.
    ListenOnly,
}

/// What the state machine decided for one tick, before the controller runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// The state in force.
    pub state: State,
    /// Fault bits: the latched ones (with [`faults::LATCHED`]), or 0.
    pub fault: u32,
    /// The heartbeat's fault code of the latched fault (0 = none).
    pub code: u8,
    /// The operator's set-point (engaged only: the newest valid operator frame's).
    pub set_point: Option<f64>,
}

impl Verdict {
    /// Whether the state is engaged.
    pub fn engaged(&self) -> bool {
        self.state == State::Engaged
    }
    /// The heartbeat's `RecState` code: 0 disarmed, 1 armed, 2 engaged, 3 disarmed with a
    /// latched fault.
    pub fn heartbeat_state(&self) -> u8 {
        match self.state {
            State::Disarmed if self.fault & faults::LATCHED != 0 => 3,
            State::Disarmed => 0,
            State::Armed => 1,
            State::Engaged => 2,
        }
    }
}

/// The spool command of one tick. Only [`Safety::command`] builds one, so `u` is non-zero
/// only when engaged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    u: f64,
    enable: bool,
}

impl Command {
    /// The closed-valve command (`u = 0`, enable bit clear): always safe to send.
    pub const CLOSED: Command = Command {
        u: 0.0,
        enable: false,
    };
    /// `u` to send, finite, in `[-1, 1]`, 0 unless engaged.
    pub fn u(&self) -> f64 {
        self.u
    }
    /// The enable bit to send (set only when engaged).
    pub fn enable(&self) -> bool {
        self.enable
    }
}

/// Outcome of a gyro frame, for the position integrator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GyroUse {
    /// A new, valid sample: integrate it.
    Sample(f64),
    /// Not a new sample (a repeated counter): ignore.
    Repeated,
    /// Refused (a fault was raised).
    Refused,
}

const PENDING: usize = 32;

/// The safety state machine of SPEC §8.1.
#[derive(Debug, Clone)]
pub struct Safety {
    cfg: Config,
    state: State,
    gyro_counter: CounterCheck,
    op_counter: Option<CounterCheck>,
    /// Receive time of the newest new, valid gyro sample.
    gyro_rx: Option<u64>,
    /// Whether the newest gyro frame was valid.
    gyro_ok: bool,
    gyro_stale: bool,
    op_rx: Option<u64>,
    op_stale: bool,
    /// Enable in the previous valid operator frame (None after a bad frame).
    prev_enable: Option<bool>,
    set_point: Option<f64>,
    latched: Option<Cause>,
    latched_bits: u32,
    causes: [Option<Cause>; PENDING],
    events: [Option<Event>; PENDING],
    lost_causes: u64,
}

impl Safety {
    /// A new state machine: disarmed, nothing received.
    pub fn new(cfg: Config) -> Self {
        Self {
            gyro_counter: CounterCheck::new(cfg.gyro_counter_bits),
            op_counter: cfg.operator_counter_bits.map(CounterCheck::new),
            cfg,
            state: State::Disarmed,
            gyro_rx: None,
            gyro_ok: false,
            gyro_stale: false,
            op_rx: None,
            op_stale: false,
            prev_enable: None,
            set_point: None,
            latched: None,
            latched_bits: 0,
            causes: [None; PENDING],
            events: [None; PENDING],
            lost_causes: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The state now.
    pub fn state(&self) -> State {
        self.state
    }

    /// The fault that disarmed the machine and is latched, if any.
    pub fn latched(&self) -> Option<Cause> {
        self.latched
    }

    /// Faults and events not kept for [`Safety::take_causes`] / [`Safety::take_events`]
    /// because more than 32 came between two calls (the state stays right; only their
    /// log lines are lost, and the daemon logs the count).
    pub fn lost_causes(&self) -> u64 {
        self.lost_causes
    }

    fn push_event(&mut self, e: Event) {
        match self.events.iter_mut().find(|s| s.is_none()) {
            Some(slot) => *slot = Some(e),
            None => self.lost_causes += 1,
        }
    }

    /// Raises a fault: disarms on this tick, latches, queues the cause for the log.
    fn fault(&mut self, cause: Cause) {
        if self.state != State::Disarmed {
            self.state = State::Disarmed;
            self.push_event(Event::Disarmed(cause));
        }
        if self.latched.is_none() {
            self.latched = Some(cause);
        }
        self.latched_bits |= cause.bit();
        match self.causes.iter_mut().find(|s| s.is_none()) {
            Some(slot) => *slot = Some(cause),
            None => self.lost_causes += 1,
        }
    }

    fn gyro_fresh(&self, now_ns: u64) -> bool {
        self.gyro_ok
            && self
                .gyro_rx
                .is_some_and(|t| now_ns.saturating_sub(t) <= self.cfg.gyro_stale_ns)
    }

    /// A gyro frame arrived at `rx_ns` (receive time), decoded as `frame`.
    pub fn on_gyro(&mut self, rx_ns: u64, frame: Result<GyroSample, FrameFault>) -> GyroUse {
        let s = match frame {
            Ok(s) if !s.yaw_rate.is_finite() => Err(FrameFault::NonFinite { signal: "yaw_rate" }),
            Ok(s) if s.status != 0 => Err(FrameFault::SensorStatus { status: s.status }),
            // `!(lo <= v && v <= hi)`: a NaN bound refuses everything.
            Ok(s)
                if !(s.yaw_rate >= self.cfg.yaw_rate_range.0
                    && s.yaw_rate <= self.cfg.yaw_rate_range.1) =>
            {
                Err(FrameFault::OutOfRange {
                    signal: "yaw_rate",
                    value: s.yaw_rate,
                })
            }
            other => other,
        };
        let s = match s {
            Ok(s) => s,
            Err(e) => {
                self.gyro_ok = false;
                self.fault(Cause::GyroFrame(e));
                return GyroUse::Refused;
            }
        };
        match self.gyro_counter.check(s.counter) {
            CounterStatus::First | CounterStatus::Ok => {}
            CounterStatus::Repeated => return GyroUse::Repeated,
            CounterStatus::Jump { expected, got, .. } => {
                self.fault(Cause::GyroCounter { expected, got });
            }
            CounterStatus::Invalid { got } => {
                self.gyro_ok = false;
                let expected = self.gyro_counter.expected();
                self.fault(Cause::GyroCounter { expected, got });
                return GyroUse::Refused;
            }
        }
        self.gyro_rx = Some(rx_ns);
        self.gyro_ok = true;
        self.gyro_stale = false;
        GyroUse::Sample(s.yaw_rate)
    }

    /// An operator frame arrived at `rx_ns`, decoded as `frame`.
    pub fn on_operator(&mut self, rx_ns: u64, frame: Result<OperatorSample, FrameFault>) {
        let s = match frame {
            Ok(s) if !s.set_point.is_finite() => Err(FrameFault::NonFinite {
                signal: "set_point",
            }),
            Ok(s)
                if !(s.set_point >= self.cfg.set_point_range.0
                    && s.set_point <= self.cfg.set_point_range.1) =>
            {
                Err(FrameFault::OutOfRange {
                    signal: "set_point",
                    value: s.set_point,
                })
            }
            other => other,
        };
        let s = match s {
            Ok(s) => s,
            Err(e) => {
                self.prev_enable = None;
                self.fault(Cause::OperatorFrame(e));
                return;
            }
        };
        if let Some(check) = self.op_counter.as_mut() {
            let Some(counter) = s.counter else {
                self.prev_enable = None;
                self.fault(Cause::OperatorFrame(FrameFault::Malformed {
                    need: 0,
                    got: 0,
                }));
                return;
            };
            match check.check(counter) {
                CounterStatus::First | CounterStatus::Ok => {}
                CounterStatus::Repeated => return,
                CounterStatus::Jump { expected, got, .. } => {
                    // A new frame, but frames were lost: it can neither arm nor be half of
                    // an engaging edge.
                    self.op_rx = Some(rx_ns);
                    self.op_stale = false;
                    self.prev_enable = None;
                    self.fault(Cause::OperatorCounter { expected, got });
                    return;
                }
                CounterStatus::Invalid { got } => {
                    let expected = check.expected();
                    self.prev_enable = None;
                    self.fault(Cause::OperatorCounter { expected, got });
                    return;
                }
            }
        }
        self.op_rx = Some(rx_ns);
        self.op_stale = false;
        let edge = self.prev_enable == Some(false) && s.enable;
        self.prev_enable = Some(s.enable);
        match self.state {
            State::Engaged => {
                if !s.enable {
                    self.fault(Cause::EnableCleared);
                } else if !s.dead_man {
                    self.fault(Cause::DeadManReleased);
                } else {
                    self.set_point = Some(s.set_point);
                }
            }
            State::Disarmed => {
                if !s.enable {
                    self.state = State::Armed;
                    self.push_event(Event::Armed);
                }
            }
            State::Armed => {
                if edge && s.dead_man {
                    if self.cfg.listen_only {
                        self.push_event(Event::EngageRefused(Refusal::ListenOnly));
                    } else if !self.gyro_fresh(rx_ns) {
                        self.push_event(Event::EngageRefused(Refusal::Gyro));
                    } else {
                        self.state = State::Engaged;
                        self.latched = None;
                        self.latched_bits = 0;
                        self.set_point = Some(s.set_point);
                        self.push_event(Event::Engaged);
                    }
                }
            }
        }
    }

    /// The tick about to be decided runs `late_ns` after its deadline. Later than the
    /// operator timeout is a fault (latched, like a lost operator frame): the valve had no
    /// fresh command for that long, and the engaged state must not resume by itself.
    pub fn on_tick_late(&mut self, late_ns: u64) {
        if late_ns > self.cfg.operator_timeout_ns {
            self.fault(Cause::TickOverrun { late_ns });
        }
    }

    /// A bus error happened at `now_ns`.
    pub fn on_bus_error(&mut self, kind: BusFaultKind, detail: &str) {
        self.fault(Cause::Bus {
            kind,
            detail: ShortText::new(detail),
        });
    }

    /// The decision for the tick at `now_ns` (after this tick's frames were fed): checks
    /// the age of both inputs, then reports the state and the latched faults.
    pub fn evaluate(&mut self, now_ns: u64) -> Verdict {
        if let Some(t) = self.gyro_rx {
            let age = now_ns.saturating_sub(t);
            if age > self.cfg.gyro_stale_ns && !self.gyro_stale {
                self.gyro_stale = true;
                self.fault(Cause::GyroStale { age_ns: age });
            }
        }
        if let Some(t) = self.op_rx {
            let age = now_ns.saturating_sub(t);
            if age > self.cfg.operator_timeout_ns && !self.op_stale {
                self.op_stale = true;
                self.fault(Cause::OperatorStale { age_ns: age });
            }
        }
        self.verdict()
    }

    fn verdict(&self) -> Verdict {
        let mut fault = self.latched_bits;
        if self.latched.is_some() {
            fault |= faults::LATCHED;
        }
        if self.cfg.listen_only {
            fault |= faults::LISTEN_ONLY;
        }
        Verdict {
            state: self.state,
            fault,
            code: self.latched.map_or(0, |c| c.heartbeat_code()),
            set_point: if self.state == State::Engaged {
                self.set_point
            } else {
                None
            },
        }
    }

    /// The command for this tick from the controller's output `u` and fault bits: the
    /// controller's `u` (clamped to `[-1, 1]`) when engaged, else [`Command::CLOSED`]. A
    /// non-finite `u` or a controller fault while engaged is itself a fault (disarms now).
    pub fn command(&mut self, u: f64, controller_fault: u32) -> Command {
        if self.state == State::Engaged && (!u.is_finite() || controller_fault != 0) {
            let extra = if u.is_finite() {
                0
            } else {
                faults::NON_FINITE_INPUT
            };
            self.fault(Cause::Controller {
                fault: controller_fault | extra,
            });
        }
        if self.state == State::Engaged {
            Command {
                u: u.clamp(-1.0, 1.0),
                enable: true,
            }
        } else {
            Command::CLOSED
        }
    }

    /// The verdict as it stands (after [`Safety::command`], which may have disarmed).
    pub fn current(&self) -> Verdict {
        self.verdict()
    }

    /// The faults raised since the last call, oldest first.
    pub fn take_causes(&mut self) -> impl Iterator<Item = Cause> + '_ {
        self.causes.iter_mut().filter_map(Option::take)
    }

    /// The state changes since the last call, oldest first.
    pub fn take_events(&mut self) -> impl Iterator<Item = Event> + '_ {
        self.events.iter_mut().filter_map(Option::take)
    }
}

#[cfg(test)]
mod tests;
