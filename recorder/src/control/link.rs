//! How the control loop meets the machine: the [`Link`] trait, a real bus in real time
//! ([`RealLink`]: absolute-deadline sleeps, kernel receive times, re-opening a failed bus on
//! its own thread) and the simulated machine in virtual time ([`VirtualLink`]).

use crate::bus::{Bus, BusError};
use crate::frame::{Frame, Iface};
use crate::sim_machine::SimMachine;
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
    /// Received frames the open bus lost before they were read, since it was opened
    /// ([`Bus::rx_dropped`]).
    fn rx_dropped(&self) -> u64 {
        0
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
            start_mono: crate::control::rt::monotonic_ns(),
            start_wall: crate::control::rt::realtime_ns(),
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
        crate::control::rt::monotonic_ns() - self.start_mono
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
            crate::control::rt::sleep_until(self.start_mono + deadline_ns);
            return Ok(());
        };
        // Read frames until shortly before the deadline, then sleep to it exactly.
        const MARGIN_NS: u64 = 300_000;
        let now = |s: u64| crate::control::rt::monotonic_ns() - s;
        let local = bus.local_timestamps();
        let start_mono = self.start_mono;
        // A frame's receive time on the loop clock: when it was read, less how long it
        // waited in the kernel's queue by its own kernel timestamp (see `arrival`).
        let stamp = |f: &Frame| {
            let read = now(start_mono);
            if local {
                arrival(read, f.timestamp_ns(), crate::control::rt::realtime_ns())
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
        crate::control::rt::sleep_until(self.start_mono + deadline_ns);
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
    fn rx_dropped(&self) -> u64 {
        self.bus.as_ref().map_or(0, Bus::rx_dropped)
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

    /// The machine, at the end of a recording.
    pub fn into_machine(self) -> SimMachine {
        self.machine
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
