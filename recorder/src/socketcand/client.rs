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
//! the next segment. A closed connection is [`BusError::Closed`].

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::proto::{self, LineBuf, Message, Segmenter};
use crate::bus::{Bus, BusError};
use crate::frame::Frame;

/// Settings of a [`SocketcandClient`].
#[derive(Debug, Clone, Copy)]
pub struct ClientConfig {
    /// Time allowed for the TCP connect. Default 5 s.
    pub connect_timeout: Duration,
    /// Time allowed for the whole handshake. Default 5 s.
    pub handshake_timeout: Duration,
    /// Time a `send` may block on a full TCP buffer. Default 100 ms.
    pub write_timeout: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            connect_timeout: Duration::from_secs(5),
            handshake_timeout: Duration::from_secs(5),
            write_timeout: Duration::from_millis(100),
        }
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
        stream
            .set_write_timeout(Some(config.write_timeout.max(Duration::from_millis(1))))
            .map_err(|e| io("configuring", e))?;
        let mut c = SocketcandClient {
            stream,
            seg: Segmenter::new(),
            peer: peer.clone(),
            line: LineBuf::new(),
            read_buf: Box::new([0; 4096]),
            ignored: 0,
        };
        let deadline = deadline_after(config.handshake_timeout);
        c.expect(deadline, "the greeting", |m| matches!(m, Message::Hi))?;
        c.write_raw(format!("< open {channel} >").as_bytes())?;
        c.expect(deadline, "the answer to open", |m| matches!(m, Message::Ok))?;
        c.write_raw(b"< rawmode >")?;
        c.expect(deadline, "the answer to rawmode", |m| {
            matches!(m, Message::Ok)
        })?;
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

    fn write_raw(&mut self, bytes: &[u8]) -> Result<(), BusError> {
        self.stream
            .write_all(bytes)
            .map_err(|e| BusError::io(format!("writing to socketcand {}", self.peer), e))
    }

    /// Waits for one segment during the handshake and checks it.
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
fn deadline_after(timeout: Duration) -> Instant {
    let now = Instant::now();
    now.checked_add(timeout)
        .or_else(|| now.checked_add(Duration::from_secs(100 * 365 * 86_400)))
        .unwrap_or(now)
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
        let Self {
            stream, line, peer, ..
        } = self;
        stream
            .write_all(line.as_bytes())
            .map_err(|e| BusError::io(format!("writing to socketcand {peer}"), e))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let deadline = deadline_after(timeout);
        loop {
            if let Some(f) = self.next_buffered()? {
                return Ok(Some(f));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if !self.fill(left)? {
                return Ok(None);
            }
        }
    }
}
