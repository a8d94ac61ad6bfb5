//! The [`Bus`] trait every CAN backend implements, its error type, and the
//! `scheme://…` addresses that pick a backend.
//!
//! | address | backend |
//! |---|---|
//! | `socketcan://IFACE` | Linux SocketCAN raw socket ([`crate::bus::socketcan`]) |
//! | `socketcand://HOST:PORT/CHANNEL` | TCP client of a socketcand server ([`crate::bus::socketcand::SocketcandClient`]) |
//! | `sim://NAME` | in-process bus ([`crate::bus::hub::Hub`]); built in process, not by [`BusUrl::open`] |
//!
//! The recorder's real-time loop owns one `Box<dyn Bus>`; it calls
//! [`Bus::try_recv`] / [`Bus::recv`] and [`Bus::send`] from a single thread.
//! [`AllowedIds`] wraps any bus so that it refuses to send identifiers the
//! configuration does not allow (SPEC §8), or anything at all when
//! listen-only; [`BusUrl::open_guarded`] (and [`guard`] for an in-process
//! bus) hands out only the wrapped bus. Sends never block: a backend whose
//! outgoing queue is full fails the send with [`BusError::TxOverflow`].

use std::time::Duration;

use crate::frame::{Frame, FrameError, Iface};

pub mod hub;
#[cfg(target_os = "linux")]
pub mod socketcan;
pub mod socketcand;
mod url;

pub use url::BusUrl;

/// Errors of a bus backend. Each variant says what failed and where.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// An operating-system I/O call failed.
    #[error("{context}: {cause}")]
    Io {
        /// What was being done, e.g. "reading from socketcand 127.0.0.1:29536".
        context: String,
        /// The OS error (in the message, so not also a `source()`: printed once).
        cause: std::io::Error,
    },
    /// The peer closed the connection or the bus was shut down.
    #[error("bus closed: {0}")]
    Closed(String),
    /// The peer sent something that breaks the protocol.
    #[error("protocol error: {message} (in {text:?})")]
    Protocol {
        /// What is wrong.
        message: String,
        /// The offending text (a socketcand segment, a line…).
        text: String,
    },
    /// The backend cannot do this (e.g. CAN FD over socketcand, or AF_CAN
    /// missing from the kernel).
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// A bus address could not be parsed.
    #[error("invalid bus address {url:?}: {reason}")]
    InvalidUrl {
        /// The address as given.
        url: String,
        /// Why it is invalid and what the expected form is.
        reason: String,
    },
    /// A frame could not be built from what was received.
    #[error("bad frame: {0}")]
    Frame(FrameError),
    /// The configuration does not allow sending this identifier.
    #[error("sending identifier 0x{id:X} is not allowed by the configuration")]
    NotAllowed {
        /// The refused identifier.
        id: u32,
    },
    /// The bus was opened listen-only: nothing is ever sent.
    #[error("the bus is listen-only: nothing is sent")]
    ListenOnly,
    /// The backend's bounded outgoing buffer is full (the peer or the device
    /// does not take frames fast enough); the frame was not queued. The
    /// caller treats this as a bus fault.
    #[error("outgoing buffer full ({queued_bytes} bytes queued): the peer is not taking frames")]
    TxOverflow {
        /// Bytes waiting to be sent when the frame was refused: the client's
        /// own buffer (socketcand) or the socket's send queue (SocketCAN,
        /// `SIOCOUTQ`; 0 if the kernel does not say).
        queued_bytes: usize,
    },
    /// Frames the bus took were never confirmed as sent ([`Bus::confirms_tx`]): no echo
    /// came, or a later frame's came first. They did not reach the bus.
    #[error(
        "{lost} sent frame(s) never confirmed by the interface, the first (0x{id:X}) \
         {waited_ms:.1} ms ago: it did not reach the bus"
    )]
    Unconfirmed {
        /// Identifier of the first frame lost.
        id: u32,
        /// How many were lost.
        lost: u64,
        /// How long ago the first was sent [ms].
        waited_ms: f64,
    },
}

impl From<FrameError> for BusError {
    fn from(e: FrameError) -> Self {
        Self::Frame(e)
    }
}

impl BusError {
    /// Builds a [`BusError::Io`] with a context string.
    pub fn io(context: impl Into<String>, cause: std::io::Error) -> Self {
        BusError::Io {
            context: context.into(),
            cause,
        }
    }
}

/// A CAN bus endpoint: send frames, receive the frames other nodes send.
///
/// Implementations do not return their own sent frames from `recv` (like a
/// SocketCAN socket without `CAN_RAW_RECV_OWN_MSGS`).
pub trait Bus: Send {
    /// Sends one frame without blocking: a backend whose outgoing queue is
    /// full returns [`BusError::TxOverflow`] (socketcand, SocketCAN); the
    /// in-process hub drops the frame for a receiver whose queue is full.
    fn send(&mut self, f: &Frame) -> Result<(), BusError>;

    /// Waits up to `timeout` for one frame; `Ok(None)` when none came in time.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError>;

    /// Returns a frame if one is already waiting, without blocking.
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        self.recv(Duration::ZERO)
    }

    /// Bytes accepted by [`Bus::send`] but not yet handed to the transport
    /// (0 for backends without an outgoing buffer of their own).
    fn tx_queued(&self) -> usize {
        0
    }

    /// Whether received frames carry receive timestamps of this host's own wall clock
    /// (`CLOCK_REALTIME`), taken when the frame arrived and not when it was read:
    /// SocketCAN's kernel timestamps. The control loop then dates a frame by them, so a
    /// frame that waited in a queue is as old as it really is. `false` for timestamps of
    /// another host's clock (socketcand) or none.
    fn local_timestamps(&self) -> bool {
        false
    }
    /// Whether every frame sent comes back from [`Bus::recv`] once it has gone out, as a
    /// frame marked [`Frame::is_echo`] stamped with when it did (SocketCAN's
    /// `CAN_RAW_RECV_OWN_MSGS`), in the order sent. A sent frame whose echo never comes
    /// did not reach the bus. `false`: a send only says the backend took the frame.
    fn confirms_tx(&self) -> bool {
        false
    }
    /// Received frames the backend lost before they could be read, since it was opened
    /// (SocketCAN: the kernel's count of frames dropped because the socket's receive
    /// queue was full, `SO_RXQ_OVFL`). 0 for backends that cannot lose them silently.
    fn rx_dropped(&self) -> u64 {
        0
    }
    /// The interface this bus is (marked on the frames it receives, and logged with the
    /// frames sent on it); empty when it has no name of its own (the in-process hub).
    fn iface(&self) -> Iface {
        Iface::default()
    }
}

impl<B: Bus + ?Sized> Bus for Box<B> {
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        (**self).send(f)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        (**self).recv(timeout)
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        (**self).try_recv()
    }
    fn tx_queued(&self) -> usize {
        (**self).tx_queued()
    }
    fn local_timestamps(&self) -> bool {
        (**self).local_timestamps()
    }
    fn confirms_tx(&self) -> bool {
        (**self).confirms_tx()
    }
    fn rx_dropped(&self) -> u64 {
        (**self).rx_dropped()
    }
    fn iface(&self) -> Iface {
        (**self).iface()
    }
}

/// Wraps any bus (an opened backend, an in-process [`crate::bus::hub::HubEndpoint`])
/// in [`AllowedIds`]: only `(identifier, extended)` pairs in `allowed` may be
/// sent, and with `listen_only` nothing is (SPEC §8).
pub fn guard<B: Bus>(bus: B, allowed: &[(u32, bool)], listen_only: bool) -> AllowedIds<B> {
    AllowedIds::new(bus, allowed.iter().copied()).with_listen_only(listen_only)
}

/// Opens a bus (again).
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn Bus>, BusError> + Send>;

/// A bus that comes back when its interface does: when the device is gone (`ENODEV`,
/// `ENXIO`: a SocketCAN interface deleted, a USB adapter unplugged, which unbinds the
/// socket for good) it drops the socket and opens the bus again, at most every
/// [`Reopening::RETRY`], until it is back. Meanwhile sends fail (as the interface's own
/// would) and receives wait out their timeout. Other errors pass through unchanged.
pub struct Reopening {
    inner: Option<Box<dyn Bus>>,
    open: Opener,
    next_try: std::time::Instant,
    /// Times the bus was opened again.
    pub reopened: u64,
}

#[allow(
    clippy::disallowed_methods,
    reason = "the simulated machine's bus (excavlog machine): it waits between attempts to re-open its interface; the recorder's loop re-opens through RealLink without blocking"
)]
impl Reopening {
    /// Least time between two attempts to open the bus again.
    pub const RETRY: Duration = Duration::from_millis(200);

    /// Opens the bus with `open` (an error now is the caller's: the bus must exist at
    /// start).
    pub fn new(mut open: Opener) -> Result<Self, BusError> {
        let inner = open()?;
        Ok(Self {
            inner: Some(inner),
            open,
            next_try: std::time::Instant::now(),
            reopened: 0,
        })
    }

    fn gone(e: &BusError) -> bool {
        matches!(e, BusError::Io { cause, .. }
            if matches!(cause.raw_os_error(), Some(libc::ENODEV | libc::ENXIO)))
    }

    /// The bus, opened again if it is gone and an attempt is due.
    fn bus(&mut self) -> Option<&mut Box<dyn Bus>> {
        if self.inner.is_none() && std::time::Instant::now() >= self.next_try {
            self.next_try = std::time::Instant::now() + Self::RETRY;
            if let Ok(b) = (self.open)() {
                self.inner = Some(b);
                self.reopened += 1;
            }
        }
        self.inner.as_mut()
    }

    fn check<T>(&mut self, r: Result<T, BusError>) -> Result<T, BusError> {
        if let Err(e) = &r {
            if Self::gone(e) {
                self.inner = None;
                self.next_try = std::time::Instant::now() + Self::RETRY;
            }
        }
        r
    }
}

#[allow(
    clippy::disallowed_methods,
    reason = "the simulated machine's bus (excavlog machine): it waits between attempts to re-open its interface; the recorder's loop re-opens through RealLink without blocking"
)]
impl Bus for Reopening {
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        let Some(b) = self.bus() else {
            return Err(BusError::io(
                "the interface is gone (being opened again)",
                std::io::Error::from_raw_os_error(libc::ENODEV),
            ));
        };
        let r = b.send(f);
        self.check(r)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let Some(b) = self.bus() else {
            std::thread::sleep(timeout.min(Self::RETRY));
            return Ok(None);
        };
        let r = b.recv(timeout);
        self.check(r)
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        let Some(b) = self.bus() else {
            return Ok(None);
        };
        let r = b.try_recv();
        self.check(r)
    }
    fn tx_queued(&self) -> usize {
        self.inner.as_ref().map_or(0, |b| b.tx_queued())
    }
    fn local_timestamps(&self) -> bool {
        self.inner.as_ref().is_some_and(|b| b.local_timestamps())
    }
    fn confirms_tx(&self) -> bool {
        self.inner.as_ref().is_some_and(|b| b.confirms_tx())
    }
    fn rx_dropped(&self) -> u64 {
        self.inner.as_ref().map_or(0, |b| b.rx_dropped())
    }
    fn iface(&self) -> Iface {
        self.inner.as_ref().map(|b| b.iface()).unwrap_or_default()
    }
}

/// Wraps a bus so that [`Bus::send`] refuses identifiers not in the allow list
/// with [`BusError::NotAllowed`] (SPEC §8: the recorder sends only the IDs its
/// config allows), error frames always, and everything with
/// [`BusError::ListenOnly`] when listen-only. A refused frame never reaches
/// the wrapped bus. Receiving is unchanged.
pub struct AllowedIds<B> {
    inner: B,
    /// (identifier, extended) pairs, sorted.
    allowed: Vec<(u32, bool)>,
    listen_only: bool,
}

impl<B: Bus> AllowedIds<B> {
    /// Wraps `inner`; `allowed` lists `(identifier, extended)` pairs.
    pub fn new(inner: B, allowed: impl IntoIterator<Item = (u32, bool)>) -> Self {
        let mut allowed: Vec<_> = allowed.into_iter().collect();
        allowed.sort_unstable();
        allowed.dedup();
        AllowedIds {
            inner,
            allowed,
            listen_only: false,
        }
    }

    /// Makes every send fail with [`BusError::ListenOnly`] (when `on`).
    pub fn with_listen_only(mut self, on: bool) -> Self {
        self.listen_only = on;
        self
    }

    /// Whether this bus refuses every send.
    pub fn is_listen_only(&self) -> bool {
        self.listen_only
    }

    /// Whether a frame with this identifier may be sent.
    pub fn is_allowed(&self, id: u32, extended: bool) -> bool {
        self.allowed.binary_search(&(id, extended)).is_ok()
    }

    /// The wrapped bus.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }

    /// Unwraps the bus.
    pub fn into_inner(self) -> B {
        self.inner
    }
}

impl<B: Bus> Bus for AllowedIds<B> {
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        if self.listen_only {
            return Err(BusError::ListenOnly);
        }
        if f.is_error() || !self.is_allowed(f.id(), f.is_extended()) {
            return Err(BusError::NotAllowed { id: f.id() });
        }
        self.inner.send(f)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        self.inner.recv(timeout)
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        self.inner.try_recv()
    }
    fn tx_queued(&self) -> usize {
        self.inner.tx_queued()
    }
    fn local_timestamps(&self) -> bool {
        self.inner.local_timestamps()
    }
    fn confirms_tx(&self) -> bool {
        self.inner.confirms_tx()
    }
    fn rx_dropped(&self) -> u64 {
        self.inner.rx_dropped()
    }
    fn iface(&self) -> Iface {
        self.inner.iface()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
#[allow(
    clippy::disallowed_methods,
    reason = "tests wait for the re-open interval"
)]
mod tests {
    use super::*;

    struct Sink(Vec<Frame>);
    impl Bus for Sink {
        fn send(&mut self, f: &Frame) -> Result<(), BusError> {
            self.0.push(*f);
            Ok(())
        }
        fn recv(&mut self, _: Duration) -> Result<Option<Frame>, BusError> {
            Ok(None)
        }
    }

    #[test]
    fn allow_list() {
        let mut b = AllowedIds::new(Sink(vec![]), [(0x200, false), (0x7A0, false)]);
        b.send(&Frame::new(0x200, false, &[1]).unwrap()).unwrap();
        assert!(matches!(
            b.send(&Frame::new(0x201, false, &[1]).unwrap()),
            Err(BusError::NotAllowed { id: 0x201 })
        ));
        assert!(b.send(&Frame::new(0x200, true, &[1]).unwrap()).is_err());
        assert_eq!(b.into_inner().0.len(), 1);
    }

    #[test]
    fn guard_refuses_before_the_transport() {
        let allowed = [(0x200, false), (0x123, true)];
        let mut b = guard(Sink(vec![]), &allowed, false);
        assert!(!b.is_listen_only());
        b.send(&Frame::new(0x200, false, &[1]).unwrap()).unwrap();
        b.send(&Frame::new(0x123, true, &[2]).unwrap()).unwrap();
        // Same number, other format: refused.
        assert!(matches!(
            b.send(&Frame::new(0x123, false, &[3]).unwrap()),
            Err(BusError::NotAllowed { id: 0x123 })
        ));
        // Error frames are never sent, whatever their "identifier".
        assert!(matches!(
            b.send(&Frame::new_error(0x200, &[]).unwrap()),
            Err(BusError::NotAllowed { .. })
        ));
        assert_eq!(b.into_inner().0.len(), 2);
        // An empty allow-list sends nothing.
        let mut b = guard(Sink(vec![]), &[], false);
        assert!(b.send(&Frame::new(0x200, false, &[]).unwrap()).is_err());
        assert!(b.into_inner().0.is_empty());
    }

    #[test]
    fn listen_only_sends_nothing() {
        let mut b = guard(Sink(vec![]), &[(0x200, false)], true);
        assert!(b.is_listen_only());
        for f in [
            Frame::new(0x200, false, &[1]).unwrap(),
            Frame::new(0x201, false, &[1]).unwrap(),
        ] {
            assert!(matches!(b.send(&f), Err(BusError::ListenOnly)));
        }
        assert!(b.recv(Duration::ZERO).unwrap().is_none());
        assert!(b.into_inner().0.is_empty());
    }

    #[test]
    fn guard_works_on_the_hub_and_boxed() {
        let hub = crate::bus::hub::Hub::default();
        let mut other = hub.endpoint();
        let mut g: Box<dyn Bus> = Box::new(guard(hub.endpoint(), &[(0x10, false)], false));
        g.send(&Frame::new(0x10, false, &[1]).unwrap()).unwrap();
        assert!(g.send(&Frame::new(0x11, false, &[1]).unwrap()).is_err());
        assert_eq!(other.try_recv().unwrap().map(|f| f.id()), Some(0x10));
        assert_eq!(other.try_recv().unwrap(), None);
        assert_eq!(g.tx_queued(), 0);
        // Receiving goes through.
        other.send(&Frame::new(0x99, false, &[]).unwrap()).unwrap();
        assert_eq!(g.try_recv().unwrap().map(|f| f.id()), Some(0x99));
        let mut lo = guard(hub.endpoint(), &[(0x10, false)], true);
        assert!(matches!(
            lo.send(&Frame::new(0x10, false, &[1]).unwrap()),
            Err(BusError::ListenOnly)
        ));
        assert_eq!(other.try_recv().unwrap(), None);
    }
    #[test]
    fn reopening_comes_back_when_the_device_does() {
        use std::sync::atomic::{AtomicU32, Ordering};
        use std::sync::Arc;
        /// Fails every send with ENODEV after `ok` sends.
        struct Flaky(u32);
        impl Bus for Flaky {
            fn send(&mut self, _: &Frame) -> Result<(), BusError> {
                if self.0 == 0 {
                    return Err(BusError::io(
                        "x",
                        std::io::Error::from_raw_os_error(libc::ENODEV),
                    ));
                }
                self.0 -= 1;
                Ok(())
            }
            fn recv(&mut self, _: Duration) -> Result<Option<Frame>, BusError> {
                Ok(None)
            }
        }
        let opens = Arc::new(AtomicU32::new(0));
        let o = opens.clone();
        let mut bus = Reopening::new(Box::new(move || {
            // The second open fails (the interface not back yet), the third works.
            match o.fetch_add(1, Ordering::SeqCst) {
                1 => Err(BusError::Closed("not yet".into())),
                _ => Ok(Box::new(Flaky(2)) as Box<dyn Bus>),
            }
        }))
        .unwrap();
        let f = Frame::new(1, false, &[]).unwrap();
        assert!(bus.send(&f).is_ok() && bus.send(&f).is_ok());
        assert!(bus.send(&f).is_err(), "the device is gone");
        // No attempt before RETRY; then one that fails, then one that works.
        assert!(bus.send(&f).is_err());
        assert_eq!(opens.load(Ordering::SeqCst), 1);
        std::thread::sleep(Reopening::RETRY);
        assert!(bus.send(&f).is_err());
        assert_eq!(opens.load(Ordering::SeqCst), 2);
        std::thread::sleep(Reopening::RETRY);
        assert!(bus.send(&f).is_ok(), "back");
        assert_eq!((opens.load(Ordering::SeqCst), bus.reopened), (3, 1));
        // Other errors pass through without dropping the bus.
        let mut other =
            Reopening::new(Box::new(|| Ok(Box::new(Flaky(0)) as Box<dyn Bus>))).unwrap();
        let _ = other.send(&f);
        assert_eq!(other.reopened, 0);
    }
}
