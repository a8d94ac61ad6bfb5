//! Sent frames on a bus that confirms them ([`super::Link::confirms_tx`]): each waits for
//! its echo, is logged when the echo comes (stamped with it), and counts as lost when the
//! echo does not come in time or a later frame's echo passes it.

use crate::bus::BusError;
use crate::frame::Frame;
use crate::log_writer::{Dir, LogQueue, Record};

/// How long a sent frame may wait for the interface's echo before it counts as lost: five
/// periods of the trial machine. A frame is on a 500 kbit/s bus in well under 1 ms; on a
/// bus where no node acknowledges, the echo never comes.
pub(super) const TX_CONFIRM_TIMEOUT_NS: u64 = 50_000_000;

/// Sent frames waiting for their echo, at most (a tick sends two).
pub(super) const TX_PENDING_MAX: usize = 64;

/// The sent frames of a bus that confirms them ([`Link::confirms_tx`]), waiting for their
/// echoes. A frame is logged as sent when its echo comes, at the loop time read before the
/// send and with the echo's kernel timestamp (when it went out); a frame whose echo never
/// comes is logged with no timestamp (`kernel_timestamp_ns` 0: written, never confirmed).
#[derive(Default)]
pub(super) struct TxConfirm {
    /// (loop time read just before the send [ns], the frame sent), oldest first.
    pub(super) pending: std::collections::VecDeque<(u64, Frame)>,
    /// Frames found lost since the loop last looked ([`TxConfirm::take_lost`]): passed
    /// over by a later frame's echo, or waiting too long.
    pub(super) lost: u64,
    /// The first of them.
    pub(super) first_lost: Option<(u64, Frame)>,
    /// Frames logged unconfirmed in all.
    pub(super) unconfirmed: u64,
    /// How many of the oldest pending frames may have had their echo dropped by the
    /// kernel (our receive queue overflowed while they waited): a missing echo of theirs
    /// is no proof that they did not go out, so they are logged unconfirmed, not lost.
    uncertain: usize,
    /// The latest receive timestamp of any frame read (echoes too) [log-time ns]: the
    /// socket's queue is FIFO, so the echo of a frame sent before it would have been
    /// read already.
    seen_to: u64,
    /// Frames read (echoes too) since the last [`TxConfirm::expire`].
    read: u64,
}

impl TxConfirm {
    /// A frame handed to the bus at loop time `sent_ns`.
    pub(super) fn sent(&mut self, sent_ns: u64, f: Frame, queue: &LogQueue, log_base: u64) {
        if self.pending.len() >= TX_PENDING_MAX {
            self.drop_oldest(queue, log_base);
        }
        self.pending.push_back((sent_ns, f));
    }

    /// The receive queue overflowed since the last tick: every frame waiting now may have
    /// lost its echo, and so may those passed over since (already logged unconfirmed; no
    /// longer counted as lost: the overflow is the fault).
    pub(super) fn echoes_may_be_lost(&mut self) {
        self.uncertain = self.pending.len();
        self.lost = 0;
        self.first_lost = None;
    }

    fn pop(&mut self) -> Option<((u64, Frame), bool)> {
        let sent = self.pending.pop_front()?;
        let uncertain = self.uncertain > 0;
        self.uncertain = self.uncertain.saturating_sub(1);
        Some((sent, uncertain))
    }

    /// The oldest pending frame has no echo and will get none: lost, or (when its echo may
    /// have been dropped) just unconfirmed.
    fn drop_oldest(&mut self, queue: &LogQueue, log_base: u64) {
        match self.pop() {
            Some((sent, false)) => self.lose(sent, queue, log_base),
            Some((sent, true)) => self.log_unconfirmed(sent, queue, log_base),
            None => {}
        }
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
    pub(super) fn on_echo(&mut self, echo: &Frame, queue: &LogQueue, log_base: u64) -> bool {
        let Some(i) = self.pending.iter().position(|(_, f)| f == echo) else {
            return false;
        };
        for _ in 0..i {
            self.drop_oldest(queue, log_base);
        }
        if let Some(((t, f), _)) = self.pop() {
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

    /// A frame was read, stamped `stamp` (the kernel's receive time).
    pub(super) fn saw(&mut self, stamp: Option<u64>) {
        self.read += 1;
        if let Some(t) = stamp {
            self.seen_to = self.seen_to.max(t);
        }
    }

    /// Frames still without an echo `TX_CONFIRM_TIMEOUT_NS` after they were sent are lost,
    /// once the loop has read past where their echo would be in the queue: a frame
    /// received after they were sent (the kernel queues in order, and would have put the
    /// echo first; the drop count, if it was dropped, comes with the frames after it),
    /// or nothing read at all since the last call (the queue is empty). A backlog still
    /// being read (a burst) is not a loss.
    pub(super) fn expire(&mut self, now_ns: u64, queue: &LogQueue, log_base: u64) {
        let idle = std::mem::take(&mut self.read) == 0;
        while let Some(&(t, _)) = self.pending.front() {
            if now_ns.saturating_sub(t) <= TX_CONFIRM_TIMEOUT_NS {
                break;
            }
            if !idle && self.seen_to <= (log_base + t).saturating_add(1_000_000) {
                break;
            }
            self.drop_oldest(queue, log_base);
        }
    }

    /// The loss found since the last call, as the bus error it is.
    pub(super) fn take_lost(&mut self, now_ns: u64) -> Option<BusError> {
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
    pub(super) fn flush(&mut self, queue: &LogQueue, log_base: u64) {
        while let Some((old, _)) = self.pop() {
            self.log_unconfirmed(old, queue, log_base);
        }
        self.lost = 0;
        self.first_lost = None;
    }
}
