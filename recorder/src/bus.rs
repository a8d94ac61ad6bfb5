//! The [`Bus`] trait every CAN backend implements, its error type, and the
//! `scheme://…` addresses that pick a backend.
//!
//! | address | backend |
//! |---|---|
//! | `socketcan://IFACE` | Linux SocketCAN raw socket ([`crate::socketcan_bus`]) |
//! | `socketcand://HOST:PORT/CHANNEL` | TCP client of a socketcand server ([`crate::socketcand::SocketcandClient`]) |
//! | `sim://NAME` | in-process bus ([`crate::hub::Hub`]); built in process, not by [`BusUrl::open`] |
//!
//! The recorder's real-time loop owns one `Box<dyn Bus>`; it calls
//! [`Bus::try_recv`] / [`Bus::recv`] and [`Bus::send`] from a single thread.
//! [`AllowedIds`] wraps any bus so that it refuses to send identifiers the
//! configuration does not allow (SPEC §8), or anything at all when
//! listen-only; [`BusUrl::open_guarded`] (and [`guard`] for an in-process
//! bus) hands out only the wrapped bus. Sends never block: a backend whose
//! outgoing queue is full fails the send with [`BusError::TxOverflow`].

use std::fmt;
use std::time::Duration;

use crate::frame::{Frame, FrameError, Iface};

/// Errors of a bus backend. Each variant says what failed and where.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// An operating-system I/O call failed.
    #[error("{context}: {source}")]
    Io {
        /// What was being done, e.g. "reading from socketcand 127.0.0.1:29536".
        context: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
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
    Frame(#[from] FrameError),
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

impl BusError {
    /// Builds a [`BusError::Io`] with a context string.
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        BusError::Io {
            context: context.into(),
            source,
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
    fn iface(&self) -> Iface {
        (**self).iface()
    }
}

/// A parsed bus address (see the module table).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusUrl {
    /// `socketcan://IFACE`, or `socketcan://IFACE?timestamps=hardware` to also log the
    /// adapter's hardware receive timestamps where the interface has them.
    SocketCan {
        /// Interface name, e.g. `can0`, `vcan0`.
        iface: String,
        /// Ask for hardware receive timestamps (`SO_TIMESTAMPING`) beside the kernel's.
        hardware_timestamps: bool,
    },
    /// `socketcand://HOST:PORT/CHANNEL`
    Socketcand {
        /// Host name or address.
        host: String,
        /// TCP port.
        port: u16,
        /// The server-side channel (interface) to open, e.g. `can0`.
        channel: String,
    },
    /// `sim://NAME`: the in-process simulated machine's bus.
    Sim {
        /// A name for logs; the hub itself is passed in process.
        name: String,
    },
}

impl BusUrl {
    /// Parses `socketcan://IFACE`, `socketcand://HOST:PORT/CHANNEL` or `sim://NAME`.
    pub fn parse(url: &str) -> Result<Self, BusError> {
        let bad = |reason: &str| BusError::InvalidUrl {
            url: url.to_string(),
            reason: reason.to_string(),
        };
        let (scheme, rest) = url.split_once("://").ok_or_else(|| {
            bad("expected socketcan://IFACE, socketcand://HOST:PORT/CHANNEL or sim://NAME")
        })?;
        match scheme {
            "socketcan" => {
                let (iface, query) = match rest.split_once('?') {
                    Some((i, q)) => (i, Some(q)),
                    None => (rest, None),
                };
                if iface.is_empty() || iface.contains('/') || iface.len() > 15 {
                    return Err(bad(
                        "expected socketcan://IFACE with an interface name of 1 to 15 characters",
                    ));
                }
                let hardware_timestamps = match query {
                    None | Some("timestamps=kernel") => false,
                    Some("timestamps=hardware") => true,
                    Some(_) => return Err(bad(
                        "the only option is ?timestamps=kernel (default) or ?timestamps=hardware",
                    )),
                };
                Ok(BusUrl::SocketCan {
                    iface: iface.to_string(),
                    hardware_timestamps,
                })
            }
            "socketcand" => {
                let (hostport, channel) = rest
                    .split_once('/')
                    .ok_or_else(|| bad("expected socketcand://HOST:PORT/CHANNEL"))?;
                if channel.is_empty() || channel.contains(['/', ' ', '<', '>']) {
                    return Err(bad("the channel must be a plain interface name, e.g. can0"));
                }
                let (host, port) = hostport
                    .rsplit_once(':')
                    .ok_or_else(|| bad("missing :PORT, expected socketcand://HOST:PORT/CHANNEL"))?;
                let host = host.trim_start_matches('[').trim_end_matches(']');
                if host.is_empty() {
                    return Err(bad("missing host"));
                }
                let port = port
                    .parse::<u16>()
                    .map_err(|_| bad("the port must be a number from 0 to 65535"))?;
                Ok(BusUrl::Socketcand {
                    host: host.to_string(),
                    port,
                    channel: channel.to_string(),
                })
            }
            "sim" => Ok(BusUrl::Sim {
                name: rest.to_string(),
            }),
            _ => Err(bad(
                "unknown scheme; expected socketcan://, socketcand:// or sim://",
            )),
        }
    }

    /// Opens the backend. `sim://` buses live in process: create them with
    /// [`crate::hub::Hub::endpoint`], this returns [`BusError::Unsupported`].
    pub fn open(&self) -> Result<Box<dyn Bus>, BusError> {
        match self {
            BusUrl::SocketCan {
                iface,
                hardware_timestamps,
            } => open_socketcan(iface, *hardware_timestamps),
            BusUrl::Socketcand {
                host,
                port,
                channel,
            } => {
                let c = crate::socketcand::SocketcandClient::connect(
                    (host.as_str(), *port),
                    channel,
                    crate::socketcand::ClientConfig::default(),
                )?;
                Ok(Box::new(c))
            }
            BusUrl::Sim { name } => Err(BusError::Unsupported(format!(
                "sim://{name} is an in-process bus: create it with Hub::endpoint()"
            ))),
        }
    }

    /// Opens the backend and wraps it with [`guard`] before returning it, so
    /// no caller ever holds the unguarded bus: sends of identifiers not in
    /// `allowed` fail with [`BusError::NotAllowed`], and with `listen_only`
    /// every send fails with [`BusError::ListenOnly`] without reaching the
    /// transport.
    pub fn open_guarded(
        &self,
        allowed: &[(u32, bool)],
        listen_only: bool,
    ) -> Result<Box<dyn Bus>, BusError> {
        Ok(Box::new(guard(self.open()?, allowed, listen_only)))
    }
}

/// Wraps any bus (an opened backend, an in-process [`crate::hub::HubEndpoint`])
/// in [`AllowedIds`]: only `(identifier, extended)` pairs in `allowed` may be
/// sent, and with `listen_only` nothing is (SPEC §8).
pub fn guard<B: Bus>(bus: B, allowed: &[(u32, bool)], listen_only: bool) -> AllowedIds<B> {
    AllowedIds::new(bus, allowed.iter().copied()).with_listen_only(listen_only)
}

impl fmt::Display for BusUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusUrl::SocketCan {
                iface,
                hardware_timestamps: false,
            } => write!(f, "socketcan://{iface}"),
            BusUrl::SocketCan {
                iface,
                hardware_timestamps: true,
            } => write!(f, "socketcan://{iface}?timestamps=hardware"),
            BusUrl::Socketcand {
                host,
                port,
                channel,
            } => {
                if host.contains(':') {
                    write!(f, "socketcand://[{host}]:{port}/{channel}")
                } else {
                    write!(f, "socketcand://{host}:{port}/{channel}")
                }
            }
            BusUrl::Sim { name } => write!(f, "sim://{name}"),
        }
    }
}

#[cfg(target_os = "linux")]
fn open_socketcan(iface: &str, hardware_timestamps: bool) -> Result<Box<dyn Bus>, BusError> {
    use crate::socketcan_bus::{SocketCanBus, SocketCanConfig, TimestampMode};
    let config = SocketCanConfig {
        timestamps: if hardware_timestamps {
            TimestampMode::Hardware
        } else {
            TimestampMode::Kernel
        },
        ..SocketCanConfig::default()
    };
    Ok(Box::new(SocketCanBus::open_with(iface, config)?))
}

#[cfg(not(target_os = "linux"))]
fn open_socketcan(iface: &str, _hardware_timestamps: bool) -> Result<Box<dyn Bus>, BusError> {
    Err(BusError::Unsupported(format!(
        "socketcan://{iface}: SocketCAN exists only on Linux"
    )))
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
    fn iface(&self) -> Iface {
        self.inner.iface()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn parse_urls() {
        assert_eq!(
            BusUrl::parse("socketcan://vcan0").unwrap(),
            BusUrl::SocketCan {
                iface: "vcan0".into(),
                hardware_timestamps: false,
            }
        );
        let hw = BusUrl::parse("socketcan://can1?timestamps=hardware").unwrap();
        assert_eq!(
            hw,
            BusUrl::SocketCan {
                iface: "can1".into(),
                hardware_timestamps: true,
            }
        );
        assert_eq!(hw.to_string(), "socketcan://can1?timestamps=hardware");
        assert_eq!(BusUrl::parse(&hw.to_string()).unwrap(), hw);
        for bad in [
            "socketcan://can0?",
            "socketcan://can0?timestamps=gps",
            "socketcan://?timestamps=hardware",
        ] {
            assert!(BusUrl::parse(bad).is_err(), "{bad}");
        }
        let u = BusUrl::parse("socketcand://127.0.0.1:29536/can0").unwrap();
        assert_eq!(
            u,
            BusUrl::Socketcand {
                host: "127.0.0.1".into(),
                port: 29536,
                channel: "can0".into()
            }
        );
        assert_eq!(u.to_string(), "socketcand://127.0.0.1:29536/can0");
        let v6 = BusUrl::parse("socketcand://[::1]:5/can1").unwrap();
        assert_eq!(v6.to_string(), "socketcand://[::1]:5/can1");
        assert!(matches!(
            BusUrl::parse("sim://machine").unwrap(),
            BusUrl::Sim { .. }
        ));
        for bad in [
            "can0",
            "socketcan://",
            "socketcand://host/can0",
            "socketcand://host:99999/can0",
            "socketcand://host:1/",
            "socketcand://:1/can0",
            "foo://x",
        ] {
            let e = BusUrl::parse(bad).unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
        assert!(matches!(
            BusUrl::parse("sim://x").unwrap().open(),
            Err(BusError::Unsupported(_))
        ));
    }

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
        let hub = crate::hub::Hub::default();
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
    fn open_guarded_reports_open_errors() {
        assert!(matches!(
            BusUrl::parse("sim://x")
                .unwrap()
                .open_guarded(&[(1, false)], false),
            Err(BusError::Unsupported(_))
        ));
    }
}
