//! The simulated machine: the reference plant `paper-swing` (or `swing-compressible`, as the
//! scenario's `[machine]` says) behind the trial machine's CAN frames. It sends the swing gyro (with the DBC's quantisation, rolling counter and CRC)
//! at its period, plays the operator panel (enable, dead-man, set-point schedule), and
//! consumes the spool command like the valve ECU does (CRC checked, enable bit honoured,
//! watchdog). Deadtime and valve lag are inside the plant.
//!
//! The machine runs on its own clock in nanoseconds from its start: [`SimMachine::advance_to`]
//! integrates the plant substep by substep up to a time and emits the frames due on the
//! way, so a command that arrives between two gyro frames takes effect when it arrives.
//! The same machine runs in virtual time (in-process, deterministic, as fast as the CPU
//! allows) or in real time behind a socketcand server ([`serve`]).

#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "the simulated machine runs on its own clock and thread (or process), not in the recorder's loop"
)]

use crate::bus::socketcand::SocketcandServer;
use crate::bus::{Bus, BusError};
use crate::dbc::Dbc;
pub use crate::error::{InjectionError, MachineError};
use crate::frame::Frame;
use crate::integrity::RollingCounter;
use crate::roles::{OperatorInput, RoleCodecs, Roles};
use plant::{Machine, Scenario, SwingPlant, SwingState};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// A fault the simulated machine injects, for testing the recorder's safety layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InjectionKind {
    /// No gyro frames for the duration.
    GyroDropout,
    /// The next gyro frame carries a wrong CRC.
    BadCrc,
    /// The next gyro frame reports the yaw rate as not available (the signal's
    /// most negative raw value, which the recorder reads as NaN).
    Nan,
    /// The next gyro frame skips one counter value.
    CounterJump,
    /// The operator releases Enable and the dead-man for the duration, then re-enables
    /// (Enable 0 → 1: an engaging edge).
    OperatorRelease,
    /// Enable is 0 for the duration, the dead-man stays held: the operator re-arms (or,
    /// while engaged, disengages and re-engages at the end).
    EnableOff,
    /// The dead-man is released for the duration while Enable stays 1 (pressing it again
    /// must not re-engage).
    DeadmanRelease,
    /// No operator frames for the duration (the panel's link is lost).
    OperatorDropout,
    /// The next operator frame carries a wrong CRC.
    OperatorCrc,
    /// The next operator frame skips one counter value.
    OperatorCounterJump,
    /// The next gyro frame reports a sensor status fault (3).
    SensorStatus,
    /// The next gyro frame carries a yaw rate outside the DBC range (6 rad/s).
    GyroRange,
    /// The gyro repeats its counter for the duration (frozen frames).
    GyroFreeze,
}

/// One injected fault: what, when [s from the machine's start], for how long [s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Injection {
    /// What to inject.
    pub kind: InjectionKind,
    /// When it starts [s].
    pub at: f64,
    /// How long it lasts [s] (dropout and release; the one-shot kinds ignore it).
    pub duration: f64,
}

impl Injection {
    /// The names `parse` accepts.
    pub const KINDS: [&'static str; 13] = [
        "gyro-dropout",
        "bad-crc",
        "nan",
        "counter-jump",
        "operator-release",
        "enable-off",
        "deadman-release",
        "operator-dropout",
        "operator-crc",
        "operator-counter-jump",
        "sensor-status",
        "gyro-range",
        "gyro-freeze",
    ];

    /// Parses `KIND@T[:DURATION]`, e.g. `gyro-dropout@3.0:0.1`, `bad-crc@4`, `nan@5`,
    /// `counter-jump@6`, `operator-release@7:0.5`.
    pub fn parse(text: &str) -> Result<Self, InjectionError> {
        let (kind, rest) = text
            .split_once('@')
            .ok_or_else(|| InjectionError::Form(text.to_string()))?;
        let kind = match kind {
            "gyro-dropout" => InjectionKind::GyroDropout,
            "bad-crc" => InjectionKind::BadCrc,
            "nan" => InjectionKind::Nan,
            "counter-jump" => InjectionKind::CounterJump,
            "operator-release" => InjectionKind::OperatorRelease,
            "enable-off" => InjectionKind::EnableOff,
            "deadman-release" => InjectionKind::DeadmanRelease,
            "operator-dropout" => InjectionKind::OperatorDropout,
            "operator-crc" => InjectionKind::OperatorCrc,
            "operator-counter-jump" => InjectionKind::OperatorCounterJump,
            "sensor-status" => InjectionKind::SensorStatus,
            "gyro-range" => InjectionKind::GyroRange,
            "gyro-freeze" => InjectionKind::GyroFreeze,
            other => {
                return Err(InjectionError::Kind {
                    text: text.to_string(),
                    kind: other.to_string(),
                    known: Self::KINDS.join(", "),
                })
            }
        };
        let (at, duration) = match rest.split_once(':') {
            Some((a, d)) => (a, Some(d)),
            None => (rest, None),
        };
        let num = |s: &str, what: &'static str| -> Result<f64, InjectionError> {
            s.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| InjectionError::Time {
                    text: text.to_string(),
                    what,
                    value: s.to_string(),
                })
        };
        Ok(Self {
            kind,
            at: num(at, "start")?,
            duration: match duration {
                Some(d) => num(d, "duration")?,
                None => 0.1,
            },
        })
    }
}

/// How the simulated machine behaves.
#[derive(Debug, Clone)]
pub struct MachineConfig {
    /// The plant (pose, parameters, realism, deadtime) and the operator's set-point
    /// schedule; `seed` seeds the gyro noise.
    pub scenario: Scenario,
    /// Gyro frame period [s] (the gyro runs at 100 Hz or more).
    pub gyro_period: f64,
    /// Operator frame period [s].
    pub operator_period: f64,
    /// When the operator enables [s]; before that Enable = 0 (the recorder arms on it).
    /// 0 holds the switch from power-up: the recorder must never engage then.
    pub enable_at: f64,
    /// The valve ECU closes the valve when no valid command came for this long [s].
    pub command_timeout: f64,
    /// Faults to inject.
    pub injections: Vec<Injection>,
}

impl Default for MachineConfig {
    fn default() -> Self {
        Self {
            scenario: Scenario::default(),
            gyro_period: 0.01,
            operator_period: 0.02,
            enable_at: 0.1,
            command_timeout: 0.05,
            injections: Vec::new(),
        }
    }
}

fn ns(seconds: f64) -> u64 {
    (seconds * 1e9).round().max(0.0) as u64
}

/// The reference plant behind CAN frames, on its own clock.
pub struct SimMachine {
    cfg: MachineConfig,
    plant: Machine,
    codecs: RoleCodecs,
    substeps: u64,
    h_ns: u64,
    u_cmd: f64,
    last_cmd_ns: Option<u64>,
    next_gyro_ns: u64,
    next_op_ns: u64,
    gyro_counter: RollingCounter,
    op_counter: RollingCounter,
    outbox: VecDeque<Frame>,
    /// One-shot injections already done.
    fired: Vec<bool>,
    commands_received: u64,
    commands_rejected: u64,
}

impl std::fmt::Debug for SimMachine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimMachine")
            .field("time_ns", &self.time_ns())
            .field("u_cmd", &self.u_cmd)
            .finish_non_exhaustive()
    }
}

impl SimMachine {
    /// A machine at rest at time 0.
    pub fn new(cfg: MachineConfig, dbc: &Dbc, roles: &Roles) -> Result<Self, MachineError> {
        cfg.scenario.validate()?;
        for (name, v) in [
            ("gyro_period", cfg.gyro_period),
            ("operator_period", cfg.operator_period),
            ("command_timeout", cfg.command_timeout),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(MachineError::Time { name, value: v });
            }
        }
        let codecs = RoleCodecs::new(dbc, roles)?;
        let plant = cfg.scenario.build_machine()?;
        let h_ns = ns(plant.step()).max(1);
        Ok(Self {
            gyro_counter: RollingCounter::new(codecs.gyro.counter_bits()),
            op_counter: RollingCounter::new(codecs.operator.counter_bits().unwrap_or(4)),
            fired: vec![false; cfg.injections.len()],
            cfg,
            plant,
            codecs,
            substeps: 0,
            h_ns,
            u_cmd: 0.0,
            last_cmd_ns: None,
            next_gyro_ns: 0,
            next_op_ns: 0,
            outbox: VecDeque::with_capacity(64),
            commands_received: 0,
            commands_rejected: 0,
        })
    }

    /// The machine's time [ns since its start].
    pub fn time_ns(&self) -> u64 {
        self.substeps * self.h_ns
    }

    /// The plant's true state.
    pub fn state(&self) -> &SwingState {
        self.plant.state()
    }

    /// The command the valve is applying now.
    pub fn applied_command(&self) -> f64 {
        self.u_cmd
    }

    /// Spool commands accepted and rejected (bad CRC, wrong frame) so far.
    pub fn command_counts(&self) -> (u64, u64) {
        (self.commands_received, self.commands_rejected)
    }

    fn active(&self, kind: InjectionKind, t: f64) -> bool {
        self.cfg
            .injections
            .iter()
            .any(|i| i.kind == kind && t >= i.at && t < i.at + i.duration)
    }

    /// Takes the one-shot injection of `kind` due at `t`, if any.
    fn take_once(&mut self, kind: InjectionKind, t: f64) -> bool {
        for (i, inj) in self.cfg.injections.iter().enumerate() {
            if inj.kind == kind && !self.fired[i] && t >= inj.at {
                self.fired[i] = true;
                return true;
            }
        }
        false
    }

    fn emit_gyro(&mut self, t_ns: u64) {
        let t = t_ns as f64 * 1e-9;
        if self.active(InjectionKind::GyroDropout, t) {
            return;
        }
        let (_, v) = self.plant.read_sensors(self.cfg.gyro_period);
        if self.take_once(InjectionKind::CounterJump, t) {
            self.gyro_counter.next_value();
        }
        let counter = if self.active(InjectionKind::GyroFreeze, t) {
            self.gyro_counter.peek().wrapping_sub(1) & 0x0F
        } else {
            self.gyro_counter.next_value()
        };
        let sig = self.codecs.gyro.yaw_rate_signal();
        let v = v.clamp(sig.min(), sig.max());
        let status = if self.take_once(InjectionKind::SensorStatus, t) {
            3
        } else {
            0
        };
        let Ok(frame) = self.codecs.gyro.encode(v, status, counter) else {
            return;
        };
        let mut data = [0u8; 64];
        let n = frame.len();
        data[..n].copy_from_slice(frame.data());
        let mut edited = false;
        if self.take_once(InjectionKind::Nan, t) {
            // "Not available": the most negative raw value of the signed signal.
            let sig = self.codecs.gyro.yaw_rate_signal();
            sig.insert_raw(1u64 << (sig.size() - 1), &mut data[..n]);
            self.codecs.gyro.seal(&mut data[..n]);
            edited = true;
        }
        if self.take_once(InjectionKind::GyroRange, t) {
            let sig = self.codecs.gyro.yaw_rate_signal();
            let raw = (6.0 / sig.resolution()).round() as u64;
            sig.insert_raw(raw, &mut data[..n]);
            self.codecs.gyro.seal(&mut data[..n]);
            edited = true;
        }
        if self.take_once(InjectionKind::BadCrc, t) {
            data[n - 1] ^= 0x5A;
            edited = true;
        }
        let out = if edited {
            match Frame::new(frame.id(), frame.is_extended(), &data[..n]) {
                Ok(f) => f,
                Err(_) => return,
            }
        } else {
            frame
        };
        self.outbox.push_back(out.with_timestamp_ns(Some(t_ns)));
    }

    fn emit_operator(&mut self, t_ns: u64) {
        let t = t_ns as f64 * 1e-9;
        if self.active(InjectionKind::OperatorDropout, t) {
            return;
        }
        let released = self.active(InjectionKind::OperatorRelease, t);
        let on = t >= self.cfg.enable_at && !released;
        let tick = (t / self.cfg.scenario.period).round() as u64;
        if self.take_once(InjectionKind::OperatorCounterJump, t) {
            self.op_counter.next_value();
        }
        let input = OperatorInput {
            enable: on && !self.active(InjectionKind::EnableOff, t),
            dead_man: on && !self.active(InjectionKind::DeadmanRelease, t),
            set_point: self.cfg.scenario.setpoint_at(tick),
            counter: Some(self.op_counter.next_value()),
        };
        if let Ok(f) = self.codecs.operator.encode(&input) {
            let f = if self.take_once(InjectionKind::OperatorCrc, t) {
                let mut data = [0u8; 64];
                let n = f.len();
                data[..n].copy_from_slice(f.data());
                data[n - 1] ^= 0x5A;
                match Frame::new(f.id(), f.is_extended(), &data[..n]) {
                    Ok(g) => g,
                    Err(_) => return,
                }
            } else {
                f
            };
            self.outbox.push_back(f.with_timestamp_ns(Some(t_ns)));
        }
    }

    /// Integrates the plant up to `t_ns`, emitting the gyro and operator frames due on the
    /// way (each stamped with its machine time).
    pub fn advance_to(&mut self, t_ns: u64) {
        let gyro_ns = ns(self.cfg.gyro_period).max(1);
        let op_ns = ns(self.cfg.operator_period).max(1);
        let timeout_ns = ns(self.cfg.command_timeout);
        while self.time_ns() + self.h_ns <= t_ns {
            let now = self.time_ns();
            while self.next_op_ns <= now {
                self.emit_operator(self.next_op_ns);
                self.next_op_ns += op_ns;
            }
            while self.next_gyro_ns <= now {
                self.emit_gyro(self.next_gyro_ns);
                self.next_gyro_ns += gyro_ns;
            }
            if let Some(last) = self.last_cmd_ns {
                if now.saturating_sub(last) > timeout_ns {
                    self.u_cmd = 0.0;
                }
            }
            self.plant.substep(self.u_cmd);
            self.substeps += 1;
        }
    }

    /// Takes a frame from the bus as the valve ECU would: a valid spool command sets the
    /// valve input (0 when its enable bit is clear); anything else is ignored.
    pub fn receive(&mut self, f: &Frame) {
        // An echo is one of the machine's own frames handed back, never a command.
        if f.is_echo() || !self.codecs.spool.matches(f) {
            return;
        }
        match self.codecs.spool.decode(f) {
            Ok(cmd) => {
                self.commands_received += 1;
                let u = if cmd.enable && cmd.u.is_finite() {
                    cmd.u.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                self.u_cmd = u;
                self.last_cmd_ns = Some(self.time_ns());
            }
            Err(_) => {
                // A corrupt command closes the valve, like the ECU's own check does.
                self.commands_rejected += 1;
                self.u_cmd = 0.0;
            }
        }
    }

    /// The next frame the machine sent, in order.
    pub fn pop_frame(&mut self) -> Option<Frame> {
        self.outbox.pop_front()
    }
}

/// Runs `machine` in real time on `bus` until `stop` is set (or `duration` passes):
/// every 1 ms it integrates to the wall-clock time and forwards its frames, and every
/// frame from the bus reaches it as soon as it is read. The first bus error ends it.
pub fn run_realtime(
    machine: SimMachine,
    bus: &mut dyn Bus,
    stop: &AtomicBool,
    duration: Option<Duration>,
) -> Result<SimMachine, BusError> {
    run_realtime_with(machine, bus, stop, duration, &mut |e| Err(e))
}

/// What the machine does when its bus fails: `Ok(())` to drop that frame (or that read)
/// and go on, `Err` to stop with the error.
pub type OnBusError<'a> = dyn FnMut(BusError) -> Result<(), BusError> + 'a;

/// [`run_realtime`] with a policy for bus errors, for a machine on a real interface
/// that must outlive the interface going down and up (`ip link set vcan0 down`): the
/// swing keeps moving under its last valid command until the valve's watchdog closes it,
/// as a machine's would.
pub fn run_realtime_with(
    mut machine: SimMachine,
    bus: &mut dyn Bus,
    stop: &AtomicBool,
    duration: Option<Duration>,
    on_error: &mut OnBusError<'_>,
) -> Result<SimMachine, BusError> {
    let start = std::time::Instant::now();
    let epoch = crate::bus::hub::now_ns();
    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let elapsed = start.elapsed();
        if duration.is_some_and(|d| elapsed >= d) {
            break;
        }
        // Frames that came in are applied at the time they are read.
        loop {
            match bus.try_recv() {
                Ok(Some(f)) => {
                    machine.advance_to(start.elapsed().as_nanos() as u64);
                    machine.receive(&f);
                }
                Ok(None) => break,
                Err(e) => {
                    on_error(e)?;
                    break;
                }
            }
        }
        machine.advance_to(start.elapsed().as_nanos() as u64);
        while let Some(f) = machine.pop_frame() {
            let stamped = f.with_timestamp_ns(f.timestamp_ns().map(|t| epoch + t));
            if let Err(e) = bus.send(&stamped) {
                on_error(e)?;
            }
        }
        match bus.recv(Duration::from_micros(500)) {
            Ok(Some(f)) => {
                machine.advance_to(start.elapsed().as_nanos() as u64);
                machine.receive(&f);
            }
            Ok(None) => {}
            Err(e) => {
                on_error(e)?;
                // Do not spin on a bus that fails at once.
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }
    Ok(machine)
}

/// Checks a `--listen` address before [`serve`] binds it. The simulated machine takes
/// spool commands from anyone who connects, so by default it only listens on loopback
/// (`127.0.0.0/8`, `::1`). `Ok(None)`: every address `listen` resolves to is loopback.
/// `Ok(Some(warning))`: some are not (e.g. `0.0.0.0`), and `allow_remote` says that is
/// wanted; print the warning. `Err`: not loopback and not allowed, or not an address.
pub fn check_listen(listen: &str, allow_remote: bool) -> Result<Option<String>, ListenError> {
    use std::net::ToSocketAddrs;
    let addrs: Vec<std::net::SocketAddr> = listen
        .to_socket_addrs()
        .map_err(|cause| ListenError::Address {
            listen: listen.to_string(),
            cause,
        })?
        .collect();
    if addrs.is_empty() {
        return Err(ListenError::Nothing(listen.to_string()));
    }
    let remote: Vec<String> = addrs
        .iter()
        .filter(|a| !a.ip().is_loopback())
        .map(|a| a.ip().to_string())
        .collect();
    if remote.is_empty() {
        return Ok(None);
    }
    let what = remote_warning(listen, &remote.join(", "));
    if allow_remote {
        Ok(Some(what))
    } else {
        Err(ListenError::Remote {
            listen: listen.to_string(),
            remote: remote.join(", "),
        })
    }
}

fn remote_warning(listen: &str, remote: &str) -> String {
    format!(
        "--listen {listen} is not a loopback address ({remote}): anyone on that network can \
         connect and drive the simulated machine"
    )
}

/// Why `--listen` is refused ([`check_listen`]).
#[derive(Debug, thiserror::Error)]
pub enum ListenError {
    /// Not a `HOST:PORT` address.
    #[error("--listen {listen}: not a HOST:PORT address ({cause})")]
    Address {
        /// The address as given.
        listen: String,
        /// The resolver's answer.
        cause: std::io::Error,
    },
    /// It resolves to no address.
    #[error("--listen {0}: the address resolves to nothing")]
    Nothing(String),
    /// Not loopback, and remote listening was not asked for.
    #[error(
        "{}; refused: listen on 127.0.0.1 or ::1, or pass --allow-remote",
        remote_warning(listen, remote)
    )]
    Remote {
        /// The address as given.
        listen: String,
        /// Its non-loopback addresses, `0.0.0.0, …`.
        remote: String,
    },
}

/// Serves the machine over socketcand on `listen` until `stop` is set: every client sees
/// the machine's frames and each other's (a bus). Clients come and go: one that
/// disconnects (or breaks its connection) leaves the machine running for the next. Check
/// `listen` with [`check_listen`] first.
pub fn serve(
    machine: SimMachine,
    listen: &str,
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    on_bound: impl FnOnce(std::net::SocketAddr),
) -> Result<SimMachine, BusError> {
    let server = SocketcandServer::bind(listen)?;
    on_bound(server.local_addr());
    let mut ep = server.endpoint();
    let m = run_realtime(machine, &mut ep, &stop, duration);
    server.shutdown();
    m
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod listen_tests {
    use super::check_listen;

    #[test]
    fn loopback_only_unless_allowed() {
        for ok in ["127.0.0.1:0", "127.0.0.2:29536", "localhost:0", "[::1]:0"] {
            assert_eq!(check_listen(ok, false).ok(), Some(None), "{ok}");
        }
        for remote in [
            "0.0.0.0:0",
            "[::]:0",
            "192.168.1.10:29536",
            "[::ffff:10.0.0.1]:1",
        ] {
            let e = check_listen(remote, false).unwrap_err().to_string();
            assert!(e.contains("--allow-remote") && e.contains(remote), "{e}");
            let w = check_listen(remote, true).unwrap().unwrap_or_default();
            assert!(w.contains("anyone on that network"), "{w}");
        }
        for bad in ["", "127.0.0.1", "1.2.3.4:99999"] {
            assert!(check_listen(bad, true).is_err(), "{bad}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excavator_dbc;

    fn machine(inj: Vec<Injection>) -> SimMachine {
        let cfg = MachineConfig {
            injections: inj,
            ..MachineConfig::default()
        };
        SimMachine::new(cfg, &excavator_dbc().unwrap(), &Roles::default()).unwrap()
    }

    #[test]
    fn parses_injections() {
        let i = Injection::parse("gyro-dropout@3.0:0.25").unwrap();
        assert_eq!(i.kind, InjectionKind::GyroDropout);
        assert_eq!((i.at, i.duration), (3.0, 0.25));
        assert_eq!(Injection::parse("nan@5").unwrap().kind, InjectionKind::Nan);
        assert!(Injection::parse("smoke@1")
            .unwrap_err()
            .to_string()
            .contains("smoke"));
        assert!(Injection::parse("nan@-1").is_err());
        assert!(Injection::parse("nan").is_err());
    }

    #[test]
    fn emits_gyro_and_operator_frames_at_their_periods() {
        let mut m = machine(vec![]);
        m.advance_to(100_000_000); // 100 ms
        let codecs = RoleCodecs::new(&excavator_dbc().unwrap(), &Roles::default()).unwrap();
        let (mut gyro, mut op) = (0, 0);
        while let Some(f) = m.pop_frame() {
            if codecs.gyro.matches(&f) {
                codecs.gyro.decode(&f).unwrap();
                gyro += 1;
            } else if codecs.operator.matches(&f) {
                let o = codecs.operator.decode(&f).unwrap();
                // The default operator enables at 0.1 s: Enable = 0 before (the recorder
                // arms on it), never from power-up.
                assert!(!o.enable && !o.dead_man);
                assert!((o.set_point - std::f64::consts::FRAC_PI_2).abs() < 1e-5);
                op += 1;
            }
        }
        assert_eq!(gyro, 10);
        assert_eq!(op, 5);
    }

    #[test]
    fn consumes_commands_and_moves() {
        let mut m = machine(vec![]);
        let codecs = RoleCodecs::new(&excavator_dbc().unwrap(), &Roles::default()).unwrap();
        let mut c = RollingCounter::new(4);
        for k in 0..100u64 {
            let f = codecs.spool.encode(0.5, true, c.next_value()).unwrap();
            m.receive(&f);
            m.advance_to((k + 1) * 10_000_000);
        }
        assert!(m.state().w_c > 0.05, "{:?}", m.state());
        // The enable bit clear closes the valve.
        let f = codecs.spool.encode(0.5, false, c.next_value()).unwrap();
        m.receive(&f);
        assert_eq!(m.applied_command(), 0.0);
    }

    #[test]
    fn injections_show_on_the_wire() {
        let mut m = machine(vec![
            Injection::parse("bad-crc@0.05").unwrap(),
            Injection::parse("nan@0.1").unwrap(),
            Injection::parse("gyro-dropout@0.2:0.05").unwrap(),
        ]);
        m.advance_to(300_000_000);
        let codecs = RoleCodecs::new(&excavator_dbc().unwrap(), &Roles::default()).unwrap();
        let mut gyro_times = Vec::new();
        let mut bad = 0;
        let mut out_of_range = 0;
        while let Some(f) = m.pop_frame() {
            if !codecs.gyro.matches(&f) {
                continue;
            }
            gyro_times.push(f.timestamp_ns().unwrap());
            match codecs.gyro.decode(&f) {
                Err(crate::roles::RoleFault::BadCrc { .. }) => bad += 1,
                Err(crate::roles::RoleFault::OutOfRange { .. }) => out_of_range += 1,
                Err(e) => panic!("{e}"),
                Ok(_) => {}
            }
        }
        assert_eq!(bad, 1);
        assert_eq!(out_of_range, 1);
        // 30 periods minus the 5 of the dropout.
        assert_eq!(gyro_times.len(), 25);
        assert!(!gyro_times.contains(&200_000_000));
    }
}
