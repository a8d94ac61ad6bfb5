//! socketcand TCP client: `socketcand://HOST:PORT/CHANNEL` as a [`Bus`].
//!
//! Handshake (as python-can does it): read `< hi >`, send `< open CHANNEL >`,
//! read `< ok >`, send `< rawmode >`, read `< ok >`. Unlike python-can this
//! client reads through a [`Segmenter`], so it does not care how the server's
//! answers and frames are cut into TCP segments.
//!
//! In raw mode the server streams `< frame … >` segments (returned by
//! [`Bus::recv`] with the server's timestamp) and the client sends
//! `< send … >`. Only classic data frames exist in this protocol: sending a
//! CAN FD, remote or error frame is [`BusError::Unsupported`].
//!
//! A malformed segment is returned once as [`BusError::Protocol`] (naming the
//! segment's text); the stream stays usable and the next call goes on with
//! the next segment. A closed connection is [`BusError::Closed`]. Input is
//! held in a bounded buffer (a segment longer than
//! [`proto::MAX_SEGMENT`] is discarded as a protocol error).
//!
//! Sending never blocks: after the handshake the socket is non-blocking, and
//! what the kernel does not take at once waits in a bounded outgoing buffer
//! ([`TX_BUFFER_BYTES`]) that every `send`, `recv` and `try_recv` flushes as
//! far as the socket allows. A frame that does not fit is refused whole with
//! [`BusError::TxOverflow`] (the byte stream never carries half a segment);
//! the caller treats it as a bus fault and re-opens the bus.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::proto::{self, LineBuf, Message, Segmenter};
use crate::bus::{Bus, BusError};
use crate::frame::{Frame, Iface};

/// Default size of a client's outgoing buffer [bytes]: what the kernel's
/// socket buffer has not taken yet may wait here. 4 KiB is about 30 ticks of
/// the recorder's traffic (a command and a heartbeat per 10 ms tick): together
/// with the kernel send buffer pinned to [`KERNEL_SNDBUF_BYTES`], a peer that
/// stops reading overflows it within about a second, a bus fault, instead of
/// receiving minutes of stale commands when it reads again.
pub const TX_BUFFER_BYTES: usize = 4 * 1024;

/// The kernel send buffer the client asks for (`SO_SNDBUF`; Linux doubles it and
/// enforces a minimum), so the kernel cannot hold minutes of commands either.
pub const KERNEL_SNDBUF_BYTES: libc::c_int = 4 * 1024;

/// Settings of a [`SocketcandClient`].
#[derive(Debug, Clone, Copy)]
pub struct ClientConfig {
    /// Time allowed for the TCP connect. Default 5 s.
    pub connect_timeout: Duration,
    /// Time allowed for the whole handshake. Default 5 s.
    pub handshake_timeout: Duration,
    /// Capacity of the outgoing buffer [bytes]; a send that does not fit is
    /// [`BusError::TxOverflow`]. Default [`TX_BUFFER_BYTES`]; at least one
    /// segment (256 bytes) is always allowed.
    pub tx_buffer: usize,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            connect_timeout: Duration::from_secs(5),
            handshake_timeout: Duration::from_secs(5),
            tx_buffer: TX_BUFFER_BYTES,
        }
    }
}

/// The bounded outgoing byte queue: `buf[start..]` is still to be written.
struct TxQueue {
    buf: Vec<u8>,
    start: usize,
    cap: usize,
}

impl TxQueue {
    fn new(cap: usize) -> Self {
        let cap = cap.max(256);
        TxQueue {
            buf: Vec::with_capacity(cap),
            start: 0,
            cap,
        }
    }

    fn queued(&self) -> usize {
        self.buf.len() - self.start
    }

    fn pending(&self) -> &[u8] {
        &self.buf[self.start..]
    }

    fn consume(&mut self, n: usize) {
        self.start = (self.start + n).min(self.buf.len());
        if self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        }
    }

    /// Appends `bytes` whole, or refuses them (returns `false`) when they do
    /// not fit in the capacity. Never grows past the capacity.
    fn push(&mut self, bytes: &[u8]) -> bool {
        if self.queued() + bytes.len() > self.cap {
            return false;
        }
        if self.buf.len() + bytes.len() > self.cap {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
        true
    }
}

/// A connection to a socketcand server in raw mode.
pub struct SocketcandClient {
    stream: TcpStream,
    seg: Segmenter,
    peer: String,
    line: LineBuf,
    read_buf: Box<[u8; 4096]>,
    /// Non-frame segments seen in raw mode (`< ok >`, `< echo >`, unknown words).
    ignored: u64,
    tx: TxQueue,
    /// The channel, marked on every received frame (empty if longer than a frame keeps).
    iface: Iface,
}

impl SocketcandClient {
    /// Connects, opens `channel` and switches to raw mode.
    pub fn connect(
        addr: impl ToSocketAddrs,
        channel: &str,
        config: ClientConfig,
    ) -> Result<Self, BusError> {
        if channel.is_empty()
            || channel.len() > 64
            || channel
                .bytes()
                .any(|b| b.is_ascii_whitespace() || b == b'<' || b == b'>' || !b.is_ascii_graphic())
        {
            return Err(BusError::InvalidUrl {
                url: channel.to_string(),
                reason: "a socketcand channel is a plain interface name, e.g. can0".into(),
            });
        }
        let addrs: Vec<SocketAddr> = addr
            .to_socket_addrs()
            .map_err(|e| BusError::io("resolving the socketcand address", e))?
            .collect();
        let mut last_err = None;
        let mut stream = None;
        for a in &addrs {
            match TcpStream::connect_timeout(a, config.connect_timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last_err = Some(BusError::io(format!("connecting to socketcand {a}"), e)),
            }
        }
        let stream = match stream {
            Some(s) => s,
            None => {
                return Err(last_err.unwrap_or_else(|| {
                    BusError::Closed("the socketcand address resolved to nothing".into())
                }))
            }
        };
        let peer = stream
            .peer_addr()
            .map(|a| a.to_string())
            .unwrap_or_else(|_| "?".into());
        let io = |what: &str, e| BusError::io(format!("{what} socketcand {peer}"), e);
        stream.set_nodelay(true).map_err(|e| io("configuring", e))?;
        // The handshake writes a few bytes to a fresh socket; bound them anyway.
        stream
            .set_write_timeout(Some(config.handshake_timeout.max(Duration::from_millis(1))))
            .map_err(|e| io("configuring", e))?;
        let mut c = SocketcandClient {
            stream,
            seg: Segmenter::new(),
            peer: peer.clone(),
            line: LineBuf::new(),
            read_buf: Box::new([0; 4096]),
            ignored: 0,
            tx: TxQueue::new(config.tx_buffer),
            iface: Iface::new(channel).unwrap_or_default(),
        };
        let deadline = deadline_after(config.handshake_timeout);
        c.expect(deadline, "the greeting", |m| matches!(m, Message::Hi))?;
        c.write_raw(format!("< open {channel} >").as_bytes())?;
        c.expect(deadline, "the answer to open", |m| matches!(m, Message::Ok))?;
        c.write_raw(b"< rawmode >")?;
        c.expect(deadline, "the answer to rawmode", |m| {
            matches!(m, Message::Ok)
        })?;
        // From here on nothing blocks: reads wait with poll(2) (or a read
        // timeout elsewhere), writes go through the outgoing buffer.
        #[cfg(unix)]
        pin_kernel_buffers(&c.stream);
        #[cfg(unix)]
        let r = c.stream.set_nonblocking(true);
        #[cfg(not(unix))]
        let r = c.stream.set_write_timeout(Some(Duration::from_millis(1)));
        r.map_err(|e| BusError::io(format!("configuring socketcand {}", c.peer), e))?;
        Ok(c)
    }

    /// The server's address.
    pub fn peer(&self) -> &str {
        &self.peer
    }

    /// Non-frame segments received and ignored in raw mode.
    pub fn ignored_segments(&self) -> u64 {
        self.ignored
    }

    /// Received bytes not yet parsed (bounded by about [`proto::MAX_SEGMENT`]
    /// plus one read).
    pub fn rx_buffered(&self) -> usize {
        self.seg.pending()
    }

    /// Writes as much of the outgoing buffer as the socket takes now,
    /// without blocking.
    fn flush_tx(&mut self) -> Result<(), BusError> {
        while self.tx.queued() > 0 {
            match self.stream.write(self.tx.pending()) {
                Ok(0) => {
                    return Err(BusError::Closed(format!(
                        "socketcand {} does not take data any more",
                        self.peer
                    )))
                }
                Ok(n) => self.tx.consume(n),
                Err(e) => match write_error(&self.peer, e) {
                    Some(err) => return Err(err),
                    None => return Ok(()),
                },
            }
        }
        Ok(())
    }

    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), BusError> {
        self.stream
            .write_all(bytes)
            .map_err(|e| BusError::io(format!("writing to socketcand {}", self.peer), e))
    }

    /// Waits for one segment during the handshake and checks it.
    #[allow(
        clippy::disallowed_methods,
        reason = "a receive timeout measured on the monotonic clock; the loop's own time is not read here"
    )]
    fn expect(
        &mut self,
        deadline: Instant,
        what: &str,
        ok: impl Fn(&Message<'_>) -> bool,
    ) -> Result<(), BusError> {
        loop {
            if let Some(r) = self.seg.next_segment() {
                let seg = r.map_err(proto_err)?;
                let m = proto::parse(seg).map_err(proto_err)?;
                if ok(&m) {
                    return Ok(());
                }
                return Err(BusError::Protocol {
                    message: format!(
                        "unexpected reply while waiting for {what} from {}",
                        self.peer
                    ),
                    text: seg.to_string(),
                });
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(BusError::Closed(format!(
                    "timed out waiting for {what} from socketcand {}",
                    self.peer
                )));
            }
            self.fill(left)?;
        }
    }

    /// Reads what is available within `timeout` into the segmenter.
    /// `Ok(false)` on timeout.
    fn fill(&mut self, timeout: Duration) -> Result<bool, BusError> {
        if !self.wait(timeout)? {
            return Ok(false);
        }
        loop {
            match self.stream.read(&mut self.read_buf[..]) {
                Ok(0) => {
                    return Err(BusError::Closed(format!(
                        "socketcand {} closed the connection",
                        self.peer
                    )))
                }
                Ok(n) => {
                    self.seg.push(&self.read_buf[..n]);
                    return Ok(true);
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(false)
                }
                Err(e) => {
                    return Err(BusError::io(
                        format!("reading from socketcand {}", self.peer),
                        e,
                    ))
                }
            }
        }
    }

    #[cfg(unix)]
    fn wait(&mut self, timeout: Duration) -> Result<bool, BusError> {
        use std::os::fd::AsRawFd;
        crate::sys::wait_readable(self.stream.as_raw_fd(), timeout)
            .map_err(|e| BusError::io(format!("waiting for socketcand {}", self.peer), e))
    }

    #[cfg(not(unix))]
    fn wait(&mut self, timeout: Duration) -> Result<bool, BusError> {
        let t = if timeout.is_zero() {
            Duration::from_micros(1)
        } else {
            timeout
        };
        self.stream
            .set_read_timeout(Some(t))
            .map_err(|e| BusError::io(format!("configuring socketcand {}", self.peer), e))?;
        Ok(true)
    }

    /// The next frame already in the buffer, if any.
    fn next_buffered(&mut self) -> Result<Option<Frame>, BusError> {
        while let Some(r) = self.seg.next_segment() {
            let seg = r.map_err(proto_err)?;
            match proto::parse(seg).map_err(proto_err)? {
                Message::Frame(f) | Message::ErrorFrame(f) => return Ok(Some(f)),
                Message::Error(text) => {
                    return Err(BusError::Protocol {
                        message: format!("socketcand {} reported an error", self.peer),
                        text: text.to_string(),
                    })
                }
                _ => self.ignored += 1,
            }
        }
        Ok(None)
    }
}

/// `now + timeout`, saturating (a huge timeout means about a century).
#[allow(
    clippy::disallowed_methods,
    reason = "a receive timeout measured on the monotonic clock; the loop's own time is not read here"
)]
fn deadline_after(timeout: Duration) -> Instant {
    let now = Instant::now();
    now.checked_add(timeout)
        .or_else(|| now.checked_add(Duration::from_secs(100 * 365 * 86_400)))
        .unwrap_or(now)
}

/// Classifies a failed write: `None` when the socket is only full (or the
/// call was interrupted), else the error to return.
fn write_error(peer: &str, e: std::io::Error) -> Option<BusError> {
    use std::io::ErrorKind as K;
    match e.kind() {
        K::WouldBlock | K::TimedOut | K::Interrupted => None,
        K::BrokenPipe | K::ConnectionReset | K::ConnectionAborted | K::NotConnected => Some(
            BusError::Closed(format!("socketcand {peer} closed the connection ({e})")),
        ),
        _ => Some(BusError::io(format!("writing to socketcand {peer}"), e)),
    }
}

fn proto_err(e: proto::ProtoError) -> BusError {
    BusError::Protocol {
        message: e.reason,
        text: e.text,
    }
}

impl Bus for SocketcandClient {
    fn send(&mut self, f: &Frame) -> Result<(), BusError> {
        proto::format_send(f, &mut self.line)
            .map_err(|e| BusError::Unsupported(format!("cannot send {f} over socketcand: {e}")))?;
        self.flush_tx()?;
        let mut rest = self.line.as_bytes();
        if self.tx.queued() == 0 {
            // Fast path: straight to the socket; only a remainder is queued.
            loop {
                match self.stream.write(rest) {
                    Ok(0) => {
                        return Err(BusError::Closed(format!(
                            "socketcand {} does not take data any more",
                            self.peer
                        )))
                    }
                    Ok(n) => {
                        rest = &rest[n..];
                        if rest.is_empty() {
                            return Ok(());
                        }
                    }
                    // Full (or interrupted), maybe after a partial write:
                    // the remainder is queued (it always fits in an empty
                    // queue) so the stream never carries half a segment.
                    Err(e) => match write_error(&self.peer, e) {
                        Some(err) => return Err(err),
                        None => break,
                    },
                }
            }
        }
        if self.tx.push(rest) {
            Ok(())
        } else {
            Err(BusError::TxOverflow {
                queued_bytes: self.tx.queued(),
            })
        }
    }

    #[allow(
        clippy::disallowed_methods,
        reason = "a receive timeout measured on the monotonic clock; the loop's own time is not read here"
    )]
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let deadline = deadline_after(timeout);
        self.flush_tx()?;
        loop {
            if let Some(f) = self.next_buffered()? {
                return Ok(Some(f.with_iface(self.iface)));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if !self.fill(left)? {
                return Ok(None);
            }
            self.flush_tx()?;
        }
    }

    fn tx_queued(&self) -> usize {
        self.tx.queued()
    }

    fn iface(&self) -> Iface {
        self.iface
    }
}

/// A small kernel send buffer, and `SO_LINGER` 0: when the recorder drops the
/// connection after a bus error, commands still queued in the kernel are
/// discarded (the peer sees a reset), never delivered late.
#[cfg(unix)]
fn pin_kernel_buffers(stream: &TcpStream) {
    use std::os::fd::AsRawFd;
    let fd = stream.as_raw_fd();
    let size: libc::c_int = KERNEL_SNDBUF_BYTES;
    let linger = libc::linger {
        l_onoff: 1,
        l_linger: 0,
    };
    // SAFETY: setsockopt on a socket this stream owns, with values of the sizes given.
    unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&size as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_LINGER,
            (&linger as *const libc::linger).cast(),
            std::mem::size_of::<libc::linger>() as libc::socklen_t,
        );
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.
mod tests {
    use super::*;

    #[test]
    fn tx_queue_is_bounded_and_all_or_nothing() {
        let mut q = TxQueue::new(1000);
        assert_eq!(q.cap, 1000);
        assert!(q.push(&[1; 600]));
        assert!(!q.push(&[2; 401]));
        assert_eq!(q.queued(), 600);
        assert!(q.push(&[3; 400]));
        assert_eq!(q.queued(), 1000);
        assert!(!q.push(&[4]));
        q.consume(700);
        assert_eq!(q.queued(), 300);
        assert_eq!(q.pending()[0], 3);
        // Fits after compaction, never past the capacity.
        assert!(q.push(&[5; 700]));
        assert_eq!(q.queued(), 1000);
        assert!(q.buf.len() <= 1000 && q.buf.capacity() <= 1000);
        assert_eq!(q.pending()[299], 3);
        assert_eq!(q.pending()[300], 5);
        q.consume(usize::MAX);
        assert_eq!(q.queued(), 0);
        assert_eq!((q.start, q.buf.len()), (0, 0));
        // A tiny capacity still holds one segment.
        assert_eq!(TxQueue::new(0).cap, 256);
    }

    #[test]
    fn write_errors_are_classified() {
        use std::io::{Error, ErrorKind};
        assert!(write_error("p", Error::from(ErrorKind::WouldBlock)).is_none());
        assert!(write_error("p", Error::from(ErrorKind::Interrupted)).is_none());
        assert!(matches!(
            write_error("p", Error::from(ErrorKind::BrokenPipe)),
            Some(BusError::Closed(_))
        ));
        assert!(matches!(
            write_error("p", Error::from(ErrorKind::ConnectionReset)),
            Some(BusError::Closed(_))
        ));
        assert!(matches!(
            write_error("p", Error::from(ErrorKind::PermissionDenied)),
            Some(BusError::Io { .. })
        ));
    }
}
