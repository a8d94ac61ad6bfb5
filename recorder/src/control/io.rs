//! The loop's side of a tick's bus traffic: sending (and logging what was sent), and what
//! happens on a bus error (a fault, one try to close the valve, the bus dropped, a re-open
//! with back-off).

use super::link::Link;
use super::tx_confirm::TxConfirm;
use crate::bus::BusError;
use crate::frame::Frame;
use crate::integrity::RollingCounter;
use crate::log_writer::{Counters, Dir, LogQueue, Record};
use crate::roles::RecorderStatus;
use controller::faults;
use safety::{BusFaultKind, Command, Safety, ShortText};
use std::fmt::Write as _;
use std::sync::atomic::Ordering;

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
pub(super) const REOPEN_BACKOFF_NS: (u64, u64) = (100_000_000, 2_000_000_000);

/// The loop's side of a tick's bus traffic: sends, and what happens on a bus error.
pub(super) struct Io<'a> {
    pub(super) queue: &'a LogQueue,
    pub(super) status: &'a crate::roles::StatusCodec,
    /// The tick being run (for the heartbeat sent on a bus error).
    pub(super) tick: u64,
    pub(super) spool: &'a crate::roles::SpoolCodec,
    pub(super) spool_counter: RollingCounter,
    pub(super) counters: &'a Counters,
    pub(super) listen_only: bool,
    /// When to try re-opening a failed bus [loop ns], and the current back-off.
    pub(super) reopen_at: Option<u64>,
    pub(super) backoff: u64,
    pub(super) down_since: u64,
    pub(super) outages: u64,
    /// Sent frames waiting for the interface's echo.
    pub(super) tx: TxConfirm,
}

impl Io<'_> {
    /// A bus error: a fault, one try to close the valves, the bus dropped, a re-open
    /// scheduled.
    pub(super) fn bus_error(
        &mut self,
        link: &mut dyn Link,
        safety: &mut Safety,
        e: &BusError,
        sending: bool,
    ) {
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
    pub(super) fn try_send(&mut self, link: &mut dyn Link, f: &Frame) -> Result<(), BusError> {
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
    pub(super) fn send(&mut self, link: &mut dyn Link, safety: &mut Safety, f: &Frame) -> bool {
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
    pub(super) fn send_command(
        &mut self,
        link: &mut dyn Link,
        safety: &mut Safety,
        cmd: Command,
    ) -> bool {
        match self
            .spool
            .encode(cmd.u(), cmd.enable(), self.spool_counter.next_value())
        {
            Ok(f) => self.send(link, safety, &f),
            Err(_) => false,
        }
    }

    /// Tries to re-open a failed bus when its back-off has passed; a note on success.
    pub(super) fn maybe_reopen(
        &mut self,
        link: &mut dyn Link,
        now: u64,
        log_ns: u64,
        t: f64,
        tick: u64,
    ) {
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
