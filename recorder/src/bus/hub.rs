//! An in-process CAN bus: the `sim` backend's plumbing.
//!
//! A [`Hub`] is a cloneable handle to one bus. Each [`Hub::endpoint`] is a
//! [`Bus`]: every frame an endpoint sends reaches every *other* endpoint (not
//! itself), in send order per sender, like nodes on a wire. The simulated
//! machine, the recorder and a [`crate::bus::socketcand::SocketcandServer`] can all
//! sit on the same hub.
//!
//! Each endpoint has a bounded receive queue. A sender never blocks: when a
//! receiver's queue is full the frame is dropped for that receiver and its
//! [`HubEndpoint::dropped`] counter goes up (a slow node loses frames, it does
//! not stall the bus).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::bus::{Bus, BusError};
use crate::frame::Frame;

/// Settings of a [`Hub`].
#[derive(Debug, Clone, Copy)]
pub struct HubConfig {
    /// Receive queue length of each endpoint, in frames. Default 4096.
    pub capacity: usize,
    /// Give frames sent without a timestamp the sender's wall-clock time, as a
    /// receiving kernel would. Default `true`; turn off for deterministic runs
    /// that stamp frames themselves.
    pub stamp_missing: bool,
}

impl Default for HubConfig {
    fn default() -> Self {
        HubConfig {
            capacity: 4096,
            stamp_missing: true,
        }
    }
}

struct Subscriber {
    id: u64,
    tx: SyncSender<Frame>,
    dropped: Arc<AtomicU64>,
}

struct HubInner {
    subs: Mutex<Vec<Subscriber>>,
    next_id: AtomicU64,
    config: HubConfig,
}

impl HubInner {
    #[allow(
        clippy::disallowed_methods,
        reason = "the in-process hub is the simulated machine's bus (record --bus sim, tests): a send \
                  copies the frame to each endpoint under this lock, held for that copy only; a \
                  machine's bus (SocketCAN, socketcand) takes no lock in the loop"
    )]
    fn subs(&self) -> MutexGuard<'_, Vec<Subscriber>> {
        // A panic while holding the lock cannot leave the Vec inconsistent
        // (all updates are single push/retain calls), so poisoning is ignored.
        self.subs.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn broadcast(&self, from: u64, f: &Frame) {
        let mut f = *f;
        if self.config.stamp_missing && f.timestamp_ns().is_none() {
            f.set_timestamp_ns(Some(now_ns()));
        }
        let subs = self.subs();
        for s in subs.iter().filter(|s| s.id != from) {
            match s.tx.try_send(f) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    s.dropped.fetch_add(1, Ordering::Relaxed);
                }
                // The endpoint is being dropped; it removes itself.
                Err(TrySendError::Disconnected(_)) => {}
            }
        }
    }
}

/// Wall-clock time in nanoseconds since the Unix epoch (0 if the clock is
/// before 1970).
#[allow(
    clippy::disallowed_methods,
    reason = "the one wall clock: rt::realtime_ns and the hub's frame stamps read it here"
)]
pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// A cloneable handle to one in-process bus.
#[derive(Clone)]
pub struct Hub {
    inner: Arc<HubInner>,
}

impl Default for Hub {
    fn default() -> Self {
        Hub::new(HubConfig::default())
    }
}

impl Hub {
    /// A new, empty bus.
    pub fn new(config: HubConfig) -> Self {
        Hub {
            inner: Arc::new(HubInner {
                subs: Mutex::new(Vec::new()),
                next_id: AtomicU64::new(1),
                config: HubConfig {
                    capacity: config.capacity.max(1),
                    ..config
                },
            }),
        }
    }

    /// Attaches a new node to the bus. It receives frames sent after this call.
    pub fn endpoint(&self) -> HubEndpoint {
        let id = self.inner.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = mpsc::sync_channel(self.inner.config.capacity);
        let dropped = Arc::new(AtomicU64::new(0));
        self.inner.subs().push(Subscriber {
            id,
            tx,
            dropped: dropped.clone(),
        });
        HubEndpoint {
            hub: self.inner.clone(),
            id,
            rx,
            dropped,
        }
    }

    /// How many endpoints are attached.
    pub fn endpoint_count(&self) -> usize {
        self.inner.subs().len()
    }
}

/// One node on a [`Hub`]. Detaches itself when dropped.
pub struct HubEndpoint {
    hub: Arc<HubInner>,
    id: u64,
    rx: Receiver<Frame>,
    dropped: Arc<AtomicU64>,
}

impl HubEndpoint {
    /// Frames lost because this endpoint's queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// A cloneable sender that sends as this endpoint (its frames do not come
    /// back to this endpoint), for sending from another thread than the one
    /// receiving.
    pub fn sender(&self) -> HubSender {
        HubSender {
            hub: self.hub.clone(),
            id: self.id,
        }
    }

    /// A handle to the hub this endpoint is on.
    pub fn hub(&self) -> Hub {
        Hub {
            inner: self.hub.clone(),
        }
    }
}

/// Sends onto a [`Hub`] on behalf of one endpoint; see [`HubEndpoint::sender`].
#[derive(Clone)]
pub struct HubSender {
    hub: Arc<HubInner>,
    id: u64,
}

impl HubSender {
    /// Sends a frame to every endpoint except the one this sender belongs to.
    /// Never blocks (full queues drop and count).
    pub fn send(&self, f: &Frame) {
        self.hub.broadcast(self.id, f);
    }
}

impl Drop for HubEndpoint {
    fn drop(&mut self) {
        let id = self.id;
        self.hub.subs().retain(|s| s.id != id);
    }
}

impl Bus for HubEndpoint {
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        self.hub.broadcast(self.id, f);
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        if timeout.is_zero() {
            return self.try_recv();
        }
        match self.rx.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => {
                Err(BusError::Closed("in-process hub endpoint detached".into()))
            }
        }
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        match self.rx.try_recv() {
            Ok(f) => Ok(Some(f)),
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => {
                Err(BusError::Closed("in-process hub endpoint detached".into()))
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    fn fr(id: u32) -> Frame {
        Frame::new(id, false, &[id as u8]).unwrap()
    }

    #[test]
    fn frames_reach_all_other_endpoints() {
        let hub = Hub::default();
        let mut a = hub.endpoint();
        let mut b = hub.endpoint();
        let mut c = hub.clone().endpoint();
        assert_eq!(hub.endpoint_count(), 3);
        a.send(&fr(1)).unwrap();
        b.send(&fr(2)).unwrap();
        assert_eq!(a.try_recv().unwrap(), Some(fr(2)));
        assert_eq!(a.try_recv().unwrap(), None);
        assert_eq!(b.recv(Duration::from_millis(10)).unwrap(), Some(fr(1)));
        assert_eq!(b.try_recv().unwrap(), None);
        assert_eq!(c.try_recv().unwrap(), Some(fr(1)));
        let got = c.try_recv().unwrap().unwrap();
        assert_eq!(got, fr(2));
        assert!(got.timestamp_ns().is_some());
        drop(c);
        assert_eq!(hub.endpoint_count(), 2);
        assert_eq!(a.recv(Duration::from_millis(5)).unwrap(), None);
    }

    #[test]
    fn full_queue_drops_and_counts() {
        let hub = Hub::new(HubConfig {
            capacity: 2,
            stamp_missing: false,
        });
        let mut a = hub.endpoint();
        let mut b = hub.endpoint();
        for i in 0..5 {
            a.send(&fr(i)).unwrap();
        }
        assert_eq!(b.dropped(), 3);
        assert_eq!(b.try_recv().unwrap(), Some(fr(0)));
        let f1 = b.try_recv().unwrap().unwrap();
        assert_eq!(f1, fr(1));
        assert_eq!(f1.timestamp_ns(), None);
        assert_eq!(b.try_recv().unwrap(), None);
    }

    #[test]
    fn cross_thread() {
        let hub = Hub::default();
        let mut rx = hub.endpoint();
        let mut tx = hub.endpoint();
        let t = std::thread::Builder::new()
            .name("hub-test-tx".into())
            .spawn(move || {
                for i in 0..100 {
                    tx.send(&fr(i)).unwrap();
                }
            })
            .unwrap();
        let mut n = 0;
        while n < 100 {
            if let Some(f) = rx.recv(Duration::from_secs(2)).unwrap() {
                assert_eq!(f.id(), n);
                n += 1;
            } else {
                panic!("timed out after {n} frames");
            }
        }
        t.join().unwrap();
    }
}
