//! The recorder's control loop: every period, at an absolute deadline, it takes the frames
//! that came in (gyro, operator), lets the safety layer decide, runs the controller,
//! sends the spool command (or `u = 0`), and pushes every frame, tick, fault, operator
//! event and status sample to the logging queue. It never waits on the disk.
//!
//! The loop talks to the machine through a [`Link`]: a real bus in real time
//! ([`RealLink`]), or the simulated machine in virtual time ([`VirtualLink`],
//! deterministic and as fast as the CPU allows).

use crate::bus::{Bus, BusError};
use crate::frame::{Frame, Iface};
use crate::integrity::RollingCounter;
use crate::logging::{
    Counters, Dir, LogQueue, Record, SinkConfig, StatusRec, TickRec, WriterHandle, WriterReport,
};
use crate::machine::SimMachine;
use crate::roles::{RecorderStatus, RoleCodecs};
use crate::trial::LoadedTrial;
use controller::faults;
use controller::{Controller, TickInput};
use safety::{
    BusFaultKind, Command, Config as SafetyConfig, Event, FrameFault, Gap, GyroUse, Position,
    Safety, ShortText,
};
use schema::{keys, RunKind, RunMetadata};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How the loop meets the machine: time, frames in, frames out, and the bus's own life
/// (it can fail, be closed and re-opened).
pub trait Link {
    /// Now [ns] on the loop's monotonic clock (0 at the link's start).
    fn now_ns(&self) -> u64;
    /// Log time [ns] of a loop time (wall clock in real time; the loop time in virtual
    /// time).
    fn log_time_ns(&self, loop_ns: u64) -> u64;
    /// Receives frames until `deadline_ns`, handing each to `on_frame` with its receive
    /// time, and returns at the deadline (absolute: lateness does not accumulate). A bus
    /// error returns at once; a closed bus just waits.
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError>;
    /// Sends a frame (an error when the bus is closed).
    fn send(&mut self, f: &Frame) -> Result<(), BusError>;
    /// Whether the bus is open.
    fn is_open(&self) -> bool {
        true
    }
    /// The bus's interface (empty when closed or unnamed), logged with each sent frame.
    fn iface(&self) -> Iface {
        Iface::default()
    }
    /// Whether the open bus hands back each sent frame once it went out
    /// ([`Bus::confirms_tx`]); the loop then logs a sent frame when its echo comes.
    fn confirms_tx(&self) -> bool {
        false
    }
    /// Drops the bus after an error (the loop goes on without it).
    fn close(&mut self) {}
    /// Opens the bus again after [`Link::close`].
    /// `Ok(true)` when it is open again, `Ok(false)` while an attempt is still under way
    /// (never blocks the caller).
    fn reopen(&mut self) -> Result<bool, BusError> {
        Ok(true)
    }
}

/// Most frames taken at a deadline before the tick runs (about a period of a saturated
/// 1 Mbit/s bus, 8 periods of the trial machine's traffic).
const MAX_DRAIN: usize = 256;

/// Opens a bus again after an error.
pub type Reopen<B> = Box<dyn FnMut() -> Result<B, BusError> + Send>;

/// Where a re-open thread hands back the opener and its result.
type ReopenResult<B> = std::sync::mpsc::Receiver<(Reopen<B>, Result<B, BusError>)>;

/// A bus in real time: `clock_nanosleep` to absolute deadlines, frames read while waiting
/// and stamped with `CLOCK_MONOTONIC` on receipt (or the kernel's receive time, when the
/// backend gives one).
pub struct RealLink<B: Bus> {
    bus: Option<B>,
    reopen: Option<Reopen<B>>,
    /// A re-open attempt running on its own thread (a connect and handshake can take
    /// seconds; the control thread never waits for it).
    pending: Option<ReopenResult<B>>,
    start_mono: u64,
    start_wall: u64,
}

impl<B: Bus> RealLink<B> {
    /// Starts the link's clock now; the bus cannot be re-opened after an error.
    pub fn new(bus: B) -> Self {
        Self {
            bus: Some(bus),
            reopen: None,
            pending: None,
            start_mono: crate::rt::monotonic_ns(),
            start_wall: crate::rt::realtime_ns(),
        }
    }

    /// Like [`RealLink::new`], with a way to re-open the bus after an error.
    pub fn with_reopen(bus: B, reopen: Reopen<B>) -> Self {
        Self {
            reopen: Some(reopen),
            ..Self::new(bus)
        }
    }
}

/// When a frame read at loop time `read_ns` arrived, on the loop clock: `read_ns` less
/// its age by its kernel timestamp `kernel_wall_ns` against the wall clock read now
/// (`wall_now_ns`). Ages are measured against the wall clock of the moment, so slewing
/// and steps of that clock since the start do not accumulate. A timestamp in the future
/// (a clock step) counts as age 0, so a frame is never dated later than it was read;
/// a backward step makes frames look older, which only ever makes a freshness check
/// stricter.
pub fn arrival(read_ns: u64, kernel_wall_ns: Option<u64>, wall_now_ns: u64) -> u64 {
    match kernel_wall_ns {
        Some(k) => read_ns.saturating_sub(wall_now_ns.saturating_sub(k)),
        None => read_ns,
    }
}

impl<B: Bus + 'static> Link for RealLink<B> {
    fn iface(&self) -> Iface {
        self.bus.as_ref().map(Bus::iface).unwrap_or_default()
    }
    fn now_ns(&self) -> u64 {
        crate::rt::monotonic_ns() - self.start_mono
    }
    fn log_time_ns(&self, loop_ns: u64) -> u64 {
        self.start_wall + loop_ns
    }
    fn wait_until(
        &mut self,
        deadline_ns: u64,
        on_frame: &mut dyn FnMut(Frame, u64),
    ) -> Result<(), BusError> {
        let Some(bus) = self.bus.as_mut() else {
            crate::rt::sleep_until(self.start_mono + deadline_ns);
            return Ok(());
        };
        // Read frames until shortly before the deadline, then sleep to it exactly.
        const MARGIN_NS: u64 = 300_000;
        let now = |s: u64| crate::rt::monotonic_ns() - s;
        let local = bus.local_timestamps();
        let start_mono = self.start_mono;
        // A frame's receive time on the loop clock: when it was read, less how long it
        // waited in the kernel's queue by its own kernel timestamp (see `arrival`).
        let stamp = |f: &Frame| {
            let read = now(start_mono);
            if local {
                arrival(read, f.timestamp_ns(), crate::rt::realtime_ns())
            } else {
                read
            }
        };
        loop {
            let t = now(self.start_mono);
            if t + MARGIN_NS >= deadline_ns {
                break;
            }
            let wait = Duration::from_nanos(deadline_ns - t - MARGIN_NS);
            if let Some(f) = bus.recv(wait)? {
                let t = stamp(&f);
                on_frame(f, t);
            }
        }
        crate::rt::sleep_until(self.start_mono + deadline_ns);
        // What came in the last moments, bounded: a flood must not hold the tick (what is
        // left waits for the next period).
        for _ in 0..MAX_DRAIN {
            let Some(f) = bus.try_recv()? else { break };
            let t = stamp(&f);
            on_frame(f, t);
        }
        Ok(())
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        match self.bus.as_mut() {
            Some(b) => b.send(f),
            None => Err(BusError::Closed("the bus is down".into())),
        }
    }
    fn is_open(&self) -> bool {
        self.bus.is_some()
    }
    fn confirms_tx(&self) -> bool {
        self.bus.as_ref().is_some_and(Bus::confirms_tx)
    }
    fn close(&mut self) {
        self.bus = None;
    }
    fn reopen(&mut self) -> Result<bool, BusError> {
        use std::sync::mpsc::TryRecvError;
        if let Some(rx) = &self.pending {
            return match rx.try_recv() {
                Err(TryRecvError::Empty) => Ok(false),
                Err(TryRecvError::Disconnected) => {
                    self.pending = None;
                    Err(BusError::Closed("the re-open thread died".into()))
                }
                Ok((open, result)) => {
                    self.pending = None;
                    self.reopen = Some(open);
                    self.bus = Some(result?);
                    Ok(true)
                }
            };
        }
        let Some(mut open) = self.reopen.take() else {
            return Err(BusError::Unsupported("this bus cannot be re-opened".into()));
        };
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::Builder::new()
            .name("excavlog-bus-reopen".into())
            .spawn(move || {
                let r = open();
                let _ = tx.send((open, r));
            })
            .map_err(|e| BusError::io("starting the bus re-open thread", e))?;
        self.pending = Some(rx);
        Ok(false)
    }
}

/// The simulated machine in virtual time: waiting to a deadline integrates the machine to
/// it; sending a frame hands it to the machine at the current time. Deterministic. The
/// allow-list is applied as on a real bus.
pub struct VirtualLink {
    machine: SimMachine,
    now: u64,
    allowed: Vec<(u32, bool)>,
}

impl VirtualLink {
    /// A link to `machine` at time 0 that may send the identifiers in `allowed`.
    pub fn new(machine: SimMachine, allowed: Vec<(u32, bool)>) -> Self {
        Self {
            machine,
            now: 0,
            allowed,
        }
    }
    /// The machine (for tests: its true state).
    pub fn machine(&self) -> &SimMachine {
        &self.machine
    }
}

impl Link for VirtualLink {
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
        self.machine.advance_to(deadline_ns);
        self.now = self.now.max(deadline_ns);
        while let Some(f) = self.machine.pop_frame() {
            let t = f.timestamp_ns().unwrap_or(self.now);
            on_frame(f, t);
        }
        Ok(())
    }
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        if !self.allowed.contains(&(f.id(), f.is_extended())) {
            return Err(BusError::NotAllowed { id: f.id() });
        }
        self.machine.receive(f);
        Ok(())
    }
}

/// Options of one recording.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// Output directory.
    pub out_dir: PathBuf,
    /// Record without transmitting anything.
    pub listen_only: bool,
    /// Stop after this long [s] (else at `stop`).
    pub duration: Option<f64>,
    /// Bus description for the metadata (`sim`, `socketcand://…`).
    pub bus_name: String,
    /// Test hook: the disk fails after this many bytes.
    pub fail_after_bytes: Option<u64>,
    /// Offset of the first tick after the loop starts [ns] (virtual time: the offset to
    /// the machine's gyro frames).
    pub first_deadline_ns: u64,
}

/// What a recording did.
#[derive(Debug, Clone, Default)]
pub struct RecordSummary {
    /// Ticks run.
    pub ticks: u64,
    /// Frames received and sent.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Records dropped (queue full or disk errors).
    pub dropped: u64,
    /// Faults raised.
    pub faults: u64,
    /// Ticks a whole period late or more.
    pub deadline_misses: u64,
    /// Largest lateness [s].
    pub lateness_max: f64,
    /// Times the bus failed and was dropped (then re-opened with back-off).
    pub bus_outages: u64,
    /// Sent frames the bus never confirmed (on a bus that confirms, [`Link::confirms_tx`]).
    pub frames_tx_unconfirmed: u64,
    /// Sum of the position error bounds of the gyro gaps [rad].
    pub position_error_bound: f64,
    /// The writer's report (files written).
    pub writer: WriterReport,
    /// Warnings (real-time settings not permitted...).
    pub warnings: Vec<String>,
}

/// The metadata of a recorded trial.
pub fn trial_metadata(
    trial: &LoadedTrial,
    identity: &controller::Identity,
    bus: &str,
) -> RunMetadata {
    let c = &trial.config;
    // The plant as the recorder sees it: the model, measured through this recorder's
    // sensor chain (position integrated from the gyro, the DBC's yaw-rate resolution).
    let mut params = c.model.plant_params();
    params.realism.integrate_position = true;
    if params.realism.gyro_resolution == 0.0 {
        if let Ok(codecs) = RoleCodecs::new(&trial.dbc, &trial.roles) {
            params.realism.gyro_resolution = codecs.gyro.yaw_rate_signal().resolution();
        }
    }
    let plant = serde_json::json!({
        "name": plant::PLANT_NAME,
        "params": params,
    });
    let mut m = RunMetadata::with_kind(RunKind::Record);
    m.set(
        keys::CONTROLLER,
        serde_json::to_string(identity).unwrap_or_default(),
    );
    m.set(keys::PLANT, plant.to_string());
    m.set(
        keys::SCENARIO,
        serde_json::to_string(&c.model).unwrap_or_default(),
    );
    m.set("trial_id", c.trial_id.clone());
    m.set("operator", c.operator.clone());
    m.set("machine_id", c.machine_id.clone());
    m.set("bus", bus.to_string());
    m.set("dbc", trial.dbc_name.clone());
    m
}

/// The safety state machine's settings for a trial.
pub fn safety_config(
    trial: &LoadedTrial,
    codecs: &RoleCodecs,
    period_ns: u64,
    listen_only: bool,
) -> SafetyConfig {
    let s = &trial.config.safety;
    SafetyConfig {
        gyro_stale_ns: s.stale_periods.saturating_mul(period_ns),
        operator_timeout_ns: s.operator_timeout_periods.saturating_mul(period_ns),
        gyro_counter_bits: codecs.gyro.counter_bits(),
        operator_counter_bits: codecs.operator.counter_bits(),
        listen_only,
        yaw_rate_range: dbc_range(codecs.gyro.yaw_rate_signal()),
        set_point_range: dbc_range(codecs.operator.set_point_signal()),
    }
}

/// A signal's DBC range (unbounded when the DBC gives none, `[0|0]`).
fn dbc_range(s: &crate::dbc::SignalDef) -> (f64, f64) {
    if s.has_range() {
        (s.min(), s.max())
    } else {
        (f64::NEG_INFINITY, f64::INFINITY)
    }
}

/// The bus error's kind for the safety state machine.
fn bus_fault_kind(e: &BusError, sending: bool) -> BusFaultKind {
    match e {
        BusError::TxOverflow { .. } => BusFaultKind::Overflow,
        BusError::Closed(_) => BusFaultKind::Closed,
        BusError::Protocol { .. } | BusError::Frame(_) => BusFaultKind::Malformed,
        _ if sending => BusFaultKind::Send,
        _ => BusFaultKind::Receive,
    }
}

/// First wait before re-opening a failed bus, and the longest (doubling in between).
const REOPEN_BACKOFF_NS: (u64, u64) = (100_000_000, 2_000_000_000);

/// Checks, before anything is sent, that the allow-list lets the recorder send its
/// command and its heartbeat (unless listen-only).
pub fn check_allow_list(trial: &LoadedTrial, codecs: &RoleCodecs) -> Result<(), String> {
    let allowed = trial.allowed_tx();
    for (what, m) in [
        ("spool command", codecs.spool.message()),
        ("heartbeat", codecs.status.message()),
    ] {
        if !allowed.contains(&(m.id(), m.is_extended())) {
            return Err(format!(
                "the allow-list ({}) lacks the {what} 0x{:X} ({}): the recorder must send it \
                 every tick",
                allowed
                    .iter()
                    .map(|(id, _)| format!("0x{id:X}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                m.id(),
                m.name()
            ));
        }
    }
    Ok(())
}

/// The loop's side of a tick's bus traffic: sends, and what happens on a bus error.
struct Io<'a> {
    queue: &'a LogQueue,
    status: &'a crate::roles::StatusCodec,
    /// The tick being run (for the heartbeat sent on a bus error).
    tick: u64,
    spool: &'a crate::roles::SpoolCodec,
    spool_counter: RollingCounter,
    counters: &'a Counters,
    listen_only: bool,
    /// When to try re-opening a failed bus [loop ns], and the current back-off.
    reopen_at: Option<u64>,
    backoff: u64,
    down_since: u64,
    outages: u64,
    /// Sent frames waiting for the interface's echo.
    tx: TxConfirm,
}

/// How long a sent frame may wait for the interface's echo before it counts as lost: five
/// periods of the trial machine. A frame is on a 500 kbit/s bus in well under 1 ms; on a
/// bus where no node acknowledges, the echo never comes.
const TX_CONFIRM_TIMEOUT_NS: u64 = 50_000_000;

/// Sent frames waiting for their echo, at most (a tick sends two).
const TX_PENDING_MAX: usize = 64;

/// The sent frames of a bus that confirms them ([`Link::confirms_tx`]), waiting for their
/// echoes. A frame is logged as sent when its echo comes, at the loop time read before the
/// send and with the echo's kernel timestamp (when it went out); a frame whose echo never
/// comes is logged with no timestamp (`kernel_timestamp_ns` 0: written, never confirmed).
#[derive(Default)]
struct TxConfirm {
    /// (loop time read just before the send [ns], the frame sent), oldest first.
    pending: std::collections::VecDeque<(u64, Frame)>,
    /// Frames found lost since the loop last looked ([`TxConfirm::take_lost`]): passed
    /// over by a later frame's echo, or waiting too long.
    lost: u64,
    /// The first of them.
    first_lost: Option<(u64, Frame)>,
    /// Frames logged unconfirmed in all.
    unconfirmed: u64,
}

impl TxConfirm {
    /// A frame handed to the bus at loop time `sent_ns`.
    fn sent(&mut self, sent_ns: u64, f: Frame, queue: &LogQueue, log_base: u64) {
        if self.pending.len() >= TX_PENDING_MAX {
            if let Some(old) = self.pending.pop_front() {
                self.lose(old, queue, log_base);
            }
        }
        self.pending.push_back((sent_ns, f));
    }

    fn log_unconfirmed(&mut self, (t, f): (u64, Frame), queue: &LogQueue, log_base: u64) {
        self.unconfirmed += 1;
        queue.push(
            log_base + t,
            Record::Frame {
                dir: Dir::Tx,
                frame: f.with_timestamp_ns(None),
            },
        );
    }

    fn lose(&mut self, sent: (u64, Frame), queue: &LogQueue, log_base: u64) {
        self.lost += 1;
        self.first_lost.get_or_insert(sent);
        self.log_unconfirmed(sent, queue, log_base);
    }

    /// The echo of a sent frame: the oldest pending frame equal to it is logged as sent,
    /// stamped with the echo's time; the frames sent before it are lost (a bus hands
    /// echoes back in the order sent). `false` when no pending frame is equal to it (an
    /// echo of a frame sent before the bus was re-opened).
    fn on_echo(&mut self, echo: &Frame, queue: &LogQueue, log_base: u64) -> bool {
        let Some(i) = self.pending.iter().position(|(_, f)| f == echo) else {
            return false;
        };
        for _ in 0..i {
            if let Some(old) = self.pending.pop_front() {
                self.lose(old, queue, log_base);
            }
        }
        if let Some((t, f)) = self.pending.pop_front() {
            queue.push(
                log_base + t,
                Record::Frame {
                    dir: Dir::Tx,
                    frame: f.with_timestamp_ns(echo.timestamp_ns()),
                },
            );
        }
        true
    }

    /// Frames still without an echo `TX_CONFIRM_TIMEOUT_NS` after they were sent are lost.
    fn expire(&mut self, now_ns: u64, queue: &LogQueue, log_base: u64) {
        while let Some(&(t, _)) = self.pending.front() {
            if now_ns.saturating_sub(t) <= TX_CONFIRM_TIMEOUT_NS {
                break;
            }
            if let Some(old) = self.pending.pop_front() {
                self.lose(old, queue, log_base);
            }
        }
    }

    /// The loss found since the last call, as the bus error it is.
    fn take_lost(&mut self, now_ns: u64) -> Option<BusError> {
        if self.lost == 0 {
            return None;
        }
        let (t, f) = self.first_lost.take()?;
        let e = BusError::Unconfirmed {
            id: f.id(),
            lost: self.lost,
            waited_ms: now_ns.saturating_sub(t) as f64 * 1e-6,
        };
        self.lost = 0;
        Some(e)
    }

    /// The bus is gone: what still waits is logged unconfirmed (not a new fault: the
    /// bus's failure is one already).
    fn flush(&mut self, queue: &LogQueue, log_base: u64) {
        while let Some(old) = self.pending.pop_front() {
            self.log_unconfirmed(old, queue, log_base);
        }
        self.lost = 0;
        self.first_lost = None;
    }
}

impl Io<'_> {
    /// A bus error: a fault, one try to close the valves, the bus dropped, a re-open
    /// scheduled.
    fn bus_error(&mut self, link: &mut dyn Link, safety: &mut Safety, e: &BusError, sending: bool) {
        safety.on_bus_error(bus_fault_kind(e, sending), &e.to_string());
        if link.is_open() {
            if !self.listen_only {
                if let Ok(closed) = self
                    .spool
                    .encode(0.0, false, self.spool_counter.next_value())
                {
                    if self.try_send(link, &closed).is_ok() {
                        // And the heartbeat: disarmed with the fault, on this tick.
                        let st = RecorderStatus {
                            state: 3,
                            fault: safety.current().code,
                            tick: self.tick,
                            drops: self.counters.dropped(),
                        };
                        if let Ok(hb) = self.status.encode(&st) {
                            let _ = self.try_send(link, &hb);
                        }
                    }
                }
            }
            link.close();
            self.tx.flush(self.queue, link.log_time_ns(0));
            let now = link.now_ns();
            self.down_since = now;
            self.outages += 1;
            self.counters.bus_outages.fetch_add(1, Ordering::Relaxed);
            self.reopen_at = Some(now + self.backoff);
        }
    }

    /// Sends `f` and, when the bus took it, logs it as sent at the loop time read just
    /// before the send (a frame cannot be on the bus before it was handed to the kernel);
    /// on a bus that confirms its frames, once the echo comes (see [`TxConfirm`]).
    fn try_send(&mut self, link: &mut dyn Link, f: &Frame) -> Result<(), BusError> {
        let sent_ns = link.now_ns();
        link.send(f)?;
        self.counters.frames_tx.fetch_add(1, Ordering::Relaxed);
        if link.confirms_tx() {
            let f = f.with_iface(link.iface());
            self.tx.sent(sent_ns, f, self.queue, link.log_time_ns(0));
            return Ok(());
        }
        self.queue.push(
            link.log_time_ns(sent_ns),
            Record::Frame {
                dir: Dir::Tx,
                frame: f.with_iface(link.iface()),
            },
        );
        Ok(())
    }

    /// Sends `f`; whether it went out (nothing goes out when listen-only or the bus is
    /// down; a failure is a bus error).
    fn send(&mut self, link: &mut dyn Link, safety: &mut Safety, f: &Frame) -> bool {
        if self.listen_only || !link.is_open() {
            return false;
        }
        match self.try_send(link, f) {
            Ok(()) => true,
            Err(e) => {
                self.bus_error(link, safety, &e, true);
                false
            }
        }
    }

    /// Sends the spool command of this tick.
    fn send_command(&mut self, link: &mut dyn Link, safety: &mut Safety, cmd: Command) -> bool {
        match self
            .spool
            .encode(cmd.u(), cmd.enable(), self.spool_counter.next_value())
        {
            Ok(f) => self.send(link, safety, &f),
            Err(_) => false,
        }
    }

    /// Tries to re-open a failed bus when its back-off has passed; a note on success.
    fn maybe_reopen(&mut self, link: &mut dyn Link, now: u64, log_ns: u64, t: f64, tick: u64) {
        let Some(at) = self.reopen_at else { return };
        if now < at {
            return;
        }
        match link.reopen() {
            // Under way on its own thread: look again next tick.
            Ok(false) => self.reopen_at = Some(now + 1),
            Ok(true) => {
                self.reopen_at = None;
                self.backoff = REOPEN_BACKOFF_NS.0;
                let mut text = ShortText::new("");
                let _ = write!(
                    text,
                    "bus re-opened after {:.3} s down; disarmed until the operator re-arms and \
                     re-engages",
                    (now - self.down_since) as f64 * 1e-9
                );
                self.queue.push(
                    log_ns,
                    Record::Note {
                        t,
                        tick,
                        code: faults::BUS,
                        text,
                    },
                );
            }
            Err(_) => {
                self.backoff = (self.backoff * 2).min(REOPEN_BACKOFF_NS.1);
                self.reopen_at = Some(now + self.backoff);
            }
        }
    }
}

/// Runs a recording on `link` until `stop` is set or the duration passes. The loop only
/// publishes [`Counters`]; whoever wants a status line draws it from them on another
/// thread.
pub fn record(
    trial: &LoadedTrial,
    link: &mut dyn Link,
    opts: &RecordOptions,
    stop: &AtomicBool,
    counters: Arc<Counters>,
) -> Result<RecordSummary, String> {
    let cfg = &trial.config;
    let mut ctl = trial.build_controller().map_err(|e| e.to_string())?;
    let identity = ctl.identity().clone();
    let codecs = RoleCodecs::new(&trial.dbc, &trial.roles).map_err(|e| e.to_string())?;
    if !opts.listen_only {
        check_allow_list(trial, &codecs)?;
    }
    let period = ctl.period();
    let period_ns = (period * 1e9).round() as u64;
    if !(period.is_finite() && period_ns > 0) {
        return Err(format!("controller period {period} s: must be > 0"));
    }
    let mut summary = RecordSummary::default();

    let queue = LogQueue::new(cfg.log.queue, counters.clone());
    let sink = SinkConfig {
        dir: opts.out_dir.clone(),
        stem: cfg.trial_id.clone(),
        meta: {
            let mut m = trial_metadata(trial, &identity, &opts.bus_name);
            m.set(
                "tx_confirmation",
                if link.confirms_tx() {
                    "echo: a /can/tx frame is logged when the interface handed it back, \
                     kernel_timestamp_ns = when it went out (0: never confirmed)"
                } else {
                    "none: a /can/tx frame is logged when the bus took it"
                },
            );
            m
        },
        attachments: vec![
            (
                "trial.toml".into(),
                "application/toml".into(),
                trial.text.clone().into_bytes(),
            ),
            (
                trial.dbc_name.clone(),
                "text/x-dbc".into(),
                trial.dbc.source().as_bytes().to_vec(),
            ),
        ],
        rotate_bytes: (cfg.log.rotate_mb * 1024.0 * 1024.0) as u64,
        rotate_ns: (cfg.log.rotate_s * 1e9) as u64,
        chunk_ns: (cfg.log.chunk_s * 1e9) as u64,
        fail_after_bytes: opts.fail_after_bytes,
        wall_clock: link.log_time_ns(0) != 0,
    };
    let writer = WriterHandle::start(&queue, sink)
        .map_err(|e| format!("output directory {}: {e}", opts.out_dir.display()))?;

    // Real-time settings: a clear warning now (not at the end) when not permitted.
    let mut rt_results = Vec::new();
    if cfg.rt.mlockall {
        rt_results.push(crate::rt::lock_memory());
    }
    if cfg.rt.fifo_priority > 0 {
        rt_results.push(crate::rt::set_fifo(cfg.rt.fifo_priority));
    }
    for w in rt_results.into_iter().filter_map(Result::err) {
        eprintln!("warning: {w}");
        summary.warnings.push(w);
    }

    let safety_cfg = safety_config(trial, &codecs, period_ns, opts.listen_only);
    let mut safety = Safety::new(safety_cfg);
    let mut position = Position::new(0.0, safety_cfg.gyro_stale_ns);
    let yaw_sig = codecs.gyro.yaw_rate_signal().clone();
    let na_raw = -(1i128 << (yaw_sig.size() - 1));
    let mut io = Io {
        queue: &queue,
        status: &codecs.status,
        tick: 0,
        spool: &codecs.spool,
        spool_counter: RollingCounter::new(codecs.spool.counter_bits()),
        counters: &counters,
        listen_only: opts.listen_only,
        reopen_at: None,
        backoff: REOPEN_BACKOFF_NS.0,
        down_since: 0,
        outages: 0,
        tx: TxConfirm::default(),
    };
    // The first tick comes one offset after the loop starts (real time: after the files
    // are open), so it has the frames of that interval.
    let start_ns = link.now_ns().saturating_add(opts.first_deadline_ns);
    let end_ns = opts
        .duration
        .map(|d| start_ns.saturating_add((d * 1e9).min(u64::MAX as f64) as u64));

    let mut deadline = start_ns;
    let mut v = f64::NAN;
    let mut p_hold: Option<f64> = None;
    let mut last_p_d: Option<f64> = None;
    let mut tick: u64 = 0;
    let mut lat_max = 0u64;
    let mut gaps: [Option<Gap>; 4] = [None; 4];
    let mut lost_logged = 0u64;

    loop {
        if stop.load(Ordering::Relaxed) || end_ns.is_some_and(|e| deadline > e) {
            break;
        }
        let t = tick as f64 * period;
        io.tick = tick;
        // The frames of this period.
        let log_base = link.log_time_ns(0);
        let waited = {
            let (queue, counters, codecs) = (&queue, &counters, &codecs);
            let (safety, position, v, gaps) = (&mut safety, &mut position, &mut v, &mut gaps);
            let tx = &mut io.tx;
            let mut on_frame = |f: Frame, rx: u64| {
                if f.is_echo() {
                    // Our own frame, confirmed: logged as sent, not as received.
                    tx.on_echo(&f, queue, log_base);
                    return;
                }
                counters.frames_rx.fetch_add(1, Ordering::Relaxed);
                queue.push(
                    log_base + rx,
                    Record::Frame {
                        dir: Dir::Rx,
                        frame: f,
                    },
                );
                if f.is_error() {
                    // An error frame is the interface reporting a bus error (bus-off,
                    // a failed transmission...): SPEC §8.1, any bus error disarms.
                    let mut text = ShortText::new("");
                    let _ = write!(text, "error frame, class 0x{:X}", f.id());
                    safety.on_bus_error(BusFaultKind::Receive, text.as_str());
                } else if codecs.gyro.matches(&f) {
                    let na = f.data().len() >= yaw_sig.min_len()
                        && yaw_sig.raw_value(f.data()) == na_raw;
                    let decoded = if na {
                        Err(FrameFault::NotAvailable)
                    } else {
                        codecs.gyro.decode(&f).map(Into::into).map_err(Into::into)
                    };
                    if let GyroUse::Sample(rate) = safety.on_gyro(rx, decoded) {
                        *v = rate;
                        if let Some(g) = position.on_sample(rx, rate) {
                            if let Some(slot) = gaps.iter_mut().find(|s| s.is_none()) {
                                *slot = Some(g);
                            }
                        }
                    }
                } else if codecs.operator.matches(&f) {
                    safety.on_operator(
                        rx,
                        codecs
                            .operator
                            .decode(&f)
                            .map(Into::into)
                            .map_err(Into::into),
                    );
                }
            };
            link.wait_until(deadline, &mut on_frame)
        };
        if let Err(e) = waited {
            io.bus_error(link, &mut safety, &e, false);
            // Sleep out the rest of the period without the bus.
            let _ = link.wait_until(deadline, &mut |_, _| {});
        }
        let now = link.now_ns();
        let log_ns = link.log_time_ns(now);
        let lateness = now.saturating_sub(deadline);
        lat_max = lat_max.max(lateness);
        counters.lateness_last_ns.store(lateness, Ordering::Relaxed);
        counters.lateness_max_ns.store(lat_max, Ordering::Relaxed);
        if lateness >= period_ns {
            counters.deadline_misses.fetch_add(1, Ordering::Relaxed);
        }
        if !link.is_open() {
            io.maybe_reopen(link, now, log_ns, t, tick);
        }
        // A sent frame the bus never confirmed did not reach the valve: a bus error.
        io.tx.expire(now, &queue, log_base);
        if let Some(e) = io.tx.take_lost(now) {
            io.bus_error(link, &mut safety, &e, true);
        }

        // Decide, run the controller, decide again on its output.
        let verdict = safety.evaluate(now);
        let p = position.p();
        let p_d = match verdict.set_point {
            Some(sp) if verdict.engaged() => sp,
            _ => *p_hold.get_or_insert(p),
        };
        let mut cmd = Command::CLOSED;
        let (out, _) = controller::tick_then_override(&mut ctl, &TickInput { p, v, p_d }, |out| {
            let decided = safety.command(out.u, out.fault);
            let verdict = safety.current();
            // The heartbeat with the state and fault of this very tick, then the command
            // frame (every tick: u = 0 and the enable bit clear unless engaged). A heartbeat
            // that cannot be sent is a bus error: the command is then the closed one.
            let st = RecorderStatus {
                state: verdict.heartbeat_state(),
                fault: verdict.code,
                tick,
                drops: counters.dropped(),
            };
            if let Ok(f) = codecs.status.encode(&st) {
                io.send(link, &mut safety, &f);
            }
            let decided = if safety.state() == safety::State::Engaged {
                decided
            } else {
                Command::CLOSED
            };
            // What the valve got: nothing sent is u = 0 (the predictor's U holds that).
            if io.send_command(link, &mut safety, decided) {
                cmd = decided;
            }
            cmd.u()
        });
        let verdict = safety.current();

        for cause in safety.take_causes() {
            counters.faults.fetch_add(1, Ordering::Relaxed);
            queue.push(log_ns, Record::Fault { t, tick, cause });
        }
        if safety.lost_causes() > lost_logged {
            let mut text = ShortText::new("");
            let _ = write!(
                text,
                "{} faults or events in one tick were not logged one by one",
                safety.lost_causes() - lost_logged
            );
            lost_logged = safety.lost_causes();
            queue.push(
                log_ns,
                Record::Note {
                    t,
                    tick,
                    code: verdict.fault,
                    text,
                },
            );
        }
        for ev in safety.take_events() {
            match ev {
                Event::Engaged => p_hold = None,
                Event::Disarmed(_) => p_hold = Some(p),
                _ => {}
            }
            queue.push(
                log_ns,
                Record::Operator {
                    t,
                    // Engaged after this event (not at the end of the tick: several
                    // events can come in one tick).
                    enable: matches!(ev, Event::Engaged),
                    p_d,
                    what: ev.what(),
                },
            );
        }
        for g in gaps.iter_mut().filter_map(Option::take) {
            let mut text = ShortText::new("");
            let _ = write!(
                text,
                "gyro gap of {:.3} s integrated; position error bound {:.4} rad",
                g.seconds(),
                g.error_bound
            );
            queue.push(
                log_ns,
                Record::Note {
                    t,
                    tick,
                    code: faults::STALE_SENSOR,
                    text,
                },
            );
        }
        if last_p_d.map(f64::to_bits) != Some(p_d.to_bits()) {
            queue.push(
                log_ns,
                Record::Setpoint {
                    t,
                    p_d,
                    source: if verdict.engaged() {
                        "operator"
                    } else {
                        "hold"
                    },
                },
            );
            last_p_d = Some(p_d);
        }

        let fault = verdict.fault | out.fault;
        counters.state.store(
            u64::from(safety.current().heartbeat_state()),
            Ordering::Relaxed,
        );
        counters
            .queue_depth
            .store(queue.depth() as u64, Ordering::Relaxed);

        queue.push(
            log_ns,
            Record::Tick(TickRec {
                tick,
                t,
                p,
                v,
                p_d,
                u: cmd.u(),
                u_ctrl: out.u,
                enabled: cmd.enable(),
                // The safety layer is in charge unless engaged (and clamps even then).
                overridden: !cmd.enable() || cmd.u().to_bits() != out.u.to_bits(),
                p_hat: out.p_hat,
                v_hat: out.v_hat,
                v_f: out.v_f,
                v_s: out.v_s,
                f_star: out.f_star,
                f_lo: out.f_lo,
                f_hi: out.f_hi,
                f: out.f,
                sigma: out.sigma,
                sigma_hat: out.sigma_hat,
                fault,
                lateness: lateness as f64 * 1e-9,
            }),
        );
        counters.ticks.fetch_add(1, Ordering::Relaxed);
        if tick.is_multiple_of(10) {
            queue.push(
                log_ns,
                Record::Status(StatusRec {
                    t,
                    ticks: tick + 1,
                    frames_rx: counters.frames_rx.load(Ordering::Relaxed),
                    frames_tx: counters.frames_tx.load(Ordering::Relaxed),
                    queue_depth: queue.depth() as u32,
                    dropped: counters.dropped(),
                    deadline_misses: counters.deadline_misses.load(Ordering::Relaxed),
                    lateness_last: lateness as f64 * 1e-9,
                    lateness_max: lat_max as f64 * 1e-9,
                    faults: counters.faults.load(Ordering::Relaxed),
                }),
            );
        }
        tick += 1;
        deadline = deadline.saturating_add(period_ns);
        // More than one period behind: skip to the next deadline instead of bursting.
        if now > deadline.saturating_add(period_ns) {
            let behind = (now - deadline) / period_ns;
            deadline = deadline.saturating_add(behind.saturating_mul(period_ns));
        }
    }
    // Leave the valves closed, and say so.
    io.send_command(link, &mut safety, Command::CLOSED);
    let st = RecorderStatus {
        state: 4,
        fault: safety.current().code,
        tick,
        drops: counters.dropped(),
    };
    if let Ok(f) = codecs.status.encode(&st) {
        io.send(link, &mut safety, &f);
    }
    // The echoes of the last frames (frames from others in that moment are logged too).
    let log_base = link.log_time_ns(0);
    let until = link.now_ns().saturating_add(TX_CONFIRM_TIMEOUT_NS);
    while !io.tx.pending.is_empty() && link.is_open() && link.now_ns() < until {
        let step = link.now_ns().saturating_add(1_000_000).min(until);
        let tx = &mut io.tx;
        let waited = link.wait_until(step, &mut |f, rx| {
            if f.is_echo() {
                tx.on_echo(&f, &queue, log_base);
            } else {
                counters.frames_rx.fetch_add(1, Ordering::Relaxed);
                queue.push(
                    log_base + rx,
                    Record::Frame {
                        dir: Dir::Rx,
                        frame: f,
                    },
                );
            }
        });
        if waited.is_err() {
            break;
        }
    }
    io.tx.flush(&queue, log_base);
    if io.tx.unconfirmed > 0 {
        let mut text = ShortText::new("");
        let _ = write!(
            text,
            "{} sent frames were never confirmed by the interface (logged with no \
             timestamp)",
            io.tx.unconfirmed
        );
        queue.push(
            link.log_time_ns(link.now_ns()),
            Record::Note {
                t: tick as f64 * period,
                tick,
                code: faults::BUS,
                text,
            },
        );
    }
    summary.frames_tx_unconfirmed = io.tx.unconfirmed;
    summary.bus_outages = io.outages;
    summary.writer = writer.finish();
    summary.ticks = counters.ticks.load(Ordering::Relaxed);
    summary.frames_rx = counters.frames_rx.load(Ordering::Relaxed);
    summary.frames_tx = counters.frames_tx.load(Ordering::Relaxed);
    summary.dropped = counters.dropped();
    summary.faults = counters.faults.load(Ordering::Relaxed);
    summary.deadline_misses = counters.deadline_misses.load(Ordering::Relaxed);
    summary.lateness_max = lat_max as f64 * 1e-9;
    summary.position_error_bound = position.error_bound();
    Ok(summary)
}

/// The simulated machine a trial configuration describes (`[model]` and `[sim]`).
pub fn machine_config(trial: &LoadedTrial) -> crate::machine::MachineConfig {
    crate::machine::MachineConfig {
        scenario: trial.config.model.clone(),
        enable_at: trial.config.sim.enable_at,
        injections: trial.injections.clone(),
        ..crate::machine::MachineConfig::default()
    }
}

/// Offset of the recorder's ticks after the simulated machine's gyro frames in virtual
/// time [ns]: the bus and processing latency of a real installation, fixed so that
/// virtual recordings are reproducible.
pub const VIRTUAL_TICK_OFFSET_NS: u64 = 2_000_000;

/// Records a trial against the simulated machine in virtual time (deterministic, as fast
/// as the CPU allows) for its duration. Returns the summary and the machine at the end.
pub fn record_virtual(
    trial: &LoadedTrial,
    opts: &RecordOptions,
) -> Result<(RecordSummary, SimMachine), String> {
    record_virtual_until(trial, opts, &AtomicBool::new(false))
}

/// [`record_virtual`] that also ends when `stop` is set (SIGINT/SIGTERM in `--fast`), with
/// a finished file.
pub fn record_virtual_until(
    trial: &LoadedTrial,
    opts: &RecordOptions,
    stop: &AtomicBool,
) -> Result<(RecordSummary, SimMachine), String> {
    let machine = SimMachine::new(machine_config(trial), &trial.dbc, &trial.roles)?;
    let mut link = VirtualLink::new(machine, trial.allowed_tx());
    let opts = RecordOptions {
        first_deadline_ns: VIRTUAL_TICK_OFFSET_NS,
        ..opts.clone()
    };
    let summary = record(trial, &mut link, &opts, stop, Arc::new(Counters::default()))?;
    Ok((summary, link.machine))
}
