//! A socketcand server that behaves as one CAN bus.
//!
//! Every connected client is a node on an in-process [`Hub`]: a frame a client
//! sends (`< send … >`) reaches every *other* client as `< frame … >`, and
//! in-process endpoints of the same hub ([`SocketcandServer::endpoint`]) can
//! inject and consume frames too, so the simulated machine can sit behind the
//! server and python-can (or our own [`super::SocketcandClient`]) can talk to it.
//!
//! The handshake follows what python-can 4.6's client needs (SPEC §8): the
//! greeting `< hi >`, and to each of `< open CHANNEL >` and `< rawmode >`
//! exactly one `< ok >` written on its own (TCP_NODELAY, one `write` each),
//! because python-can reads each answer with a single `recv` and compares it
//! exactly. Frames start streaming [`ServerConfig::stream_delay`] (50 ms) after
//! the `rawmode` answer, so they never share a TCP segment with it. Frames
//! that arrive during that delay are queued, not lost.
//!
//! Bounded: at most [`ServerConfig::max_clients`] clients (others get
//! `< error too many clients >` and are closed), bounded per-client queues (a
//! slow client loses frames, counted, and never stalls the bus), a write
//! timeout after which a stuck client is dropped. Two named threads per client
//! plus one accept thread. [`SocketcandServer::shutdown`] (or dropping the
//! server, or a [`ShutdownHandle`]) stops everything within about one
//! [`ServerConfig::poll_interval`].

#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "the socketcand server is the peer's side (the simulated machine, tests), not the control loop"
)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::proto::{self, LineBuf, Message, Segmenter};
use crate::bus::hub::{now_ns, Hub, HubEndpoint, HubSender};
use crate::bus::{Bus, BusError};

/// Settings of a [`SocketcandServer`].
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Channel names clients may `open`; empty (the default) accepts any name.
    /// All channels are the same bus.
    pub channels: Vec<String>,
    /// Most clients connected at once. Default 16.
    pub max_clients: usize,
    /// Pause between the `rawmode` answer and the first streamed frame.
    /// Default 50 ms.
    pub stream_delay: Duration,
    /// How often blocked threads look at the shutdown flag. Default 10 ms.
    pub poll_interval: Duration,
    /// A client that does not take data for this long is dropped. Default 1 s.
    pub write_timeout: Duration,
    /// A client that has not opened a channel this long after connecting is
    /// dropped (it would hold a client slot for nothing). Default 10 s.
    pub handshake_timeout: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            channels: Vec::new(),
            max_clients: 16,
            stream_delay: Duration::from_millis(50),
            poll_interval: Duration::from_millis(10),
            write_timeout: Duration::from_secs(1),
            handshake_timeout: Duration::from_secs(10),
        }
    }
}

/// Stops a [`SocketcandServer`] from anywhere (cloneable, `Send + Sync`).
#[derive(Debug, Clone, Default)]
pub struct ShutdownHandle {
    flag: Arc<AtomicBool>,
}

impl ShutdownHandle {
    /// Asks the server to stop; its threads exit within about one poll interval.
    pub fn shutdown(&self) {
        self.flag.store(true, Ordering::SeqCst);
    }
    /// Whether a shutdown was asked for.
    pub fn is_shutdown(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }
}

/// Counters of a running server.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServerStats {
    /// Connections accepted since start.
    pub connections: u64,
    /// Clients connected now.
    pub active: usize,
    /// Connections refused because `max_clients` were connected.
    pub refused: u64,
    /// `< send >` frames received from clients.
    pub frames_in: u64,
    /// `< frame >` segments written to clients.
    pub frames_out: u64,
    /// Frames that raw mode cannot carry (CAN FD, remote), not forwarded.
    pub unsendable: u64,
    /// Malformed or unexpected segments from clients.
    pub protocol_errors: u64,
}

#[derive(Default)]
struct Counters {
    connections: AtomicU64,
    active: AtomicUsize,
    refused: AtomicU64,
    frames_in: AtomicU64,
    frames_out: AtomicU64,
    unsendable: AtomicU64,
    protocol_errors: AtomicU64,
}

struct Shared {
    config: ServerConfig,
    counters: Counters,
    stop: ShutdownHandle,
}

/// A running socketcand server; see the module docs.
pub struct SocketcandServer {
    addr: SocketAddr,
    hub: Hub,
    shared: Arc<Shared>,
    accept: Option<JoinHandle<()>>,
}

impl SocketcandServer {
    /// Listens on `addr` (use `127.0.0.1:0` for a free port) with the default
    /// configuration and a new hub.
    pub fn bind(addr: impl ToSocketAddrs) -> Result<Self, BusError> {
        Self::bind_with(addr, ServerConfig::default(), Hub::default())
    }

    /// Listens on `addr`, serving the given hub (so in-process nodes already
    /// on it, e.g. the simulated machine, are on the same bus).
    pub fn bind_with(
        addr: impl ToSocketAddrs,
        config: ServerConfig,
        hub: Hub,
    ) -> Result<Self, BusError> {
        let listener = TcpListener::bind(addr)
            .map_err(|e| BusError::io("binding the socketcand server", e))?;
        let local = listener
            .local_addr()
            .map_err(|e| BusError::io("reading the socketcand server address", e))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| BusError::io(format!("configuring socketcand server {local}"), e))?;
        let shared = Arc::new(Shared {
            config,
            counters: Counters::default(),
            stop: ShutdownHandle::default(),
        });
        let accept = {
            let shared = shared.clone();
            let hub = hub.clone();
            std::thread::Builder::new()
                .name(format!("socketcand-accept-{}", local.port()))
                .spawn(move || accept_loop(listener, hub, shared))
                .map_err(|e| BusError::io("starting the socketcand accept thread", e))?
        };
        Ok(SocketcandServer {
            addr: local,
            hub,
            shared,
            accept: Some(accept),
        })
    }

    /// The address the server listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The bus the server serves.
    pub fn hub(&self) -> Hub {
        self.hub.clone()
    }

    /// A new in-process node on the served bus: what it sends reaches every
    /// client, and it receives what clients send.
    pub fn endpoint(&self) -> HubEndpoint {
        self.hub.endpoint()
    }

    /// A handle that stops the server from another thread.
    pub fn shutdown_handle(&self) -> ShutdownHandle {
        self.shared.stop.clone()
    }

    /// Current counters.
    pub fn stats(&self) -> ServerStats {
        let c = &self.shared.counters;
        ServerStats {
            connections: c.connections.load(Ordering::Relaxed),
            active: c.active.load(Ordering::Relaxed),
            refused: c.refused.load(Ordering::Relaxed),
            frames_in: c.frames_in.load(Ordering::Relaxed),
            frames_out: c.frames_out.load(Ordering::Relaxed),
            unsendable: c.unsendable.load(Ordering::Relaxed),
            protocol_errors: c.protocol_errors.load(Ordering::Relaxed),
        }
    }

    /// Waits until at least `n` clients are connected (handshake not
    /// necessarily done) or `timeout` passes; `true` if reached.
    pub fn wait_for_clients(&self, n: usize, timeout: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if self.shared.counters.active.load(Ordering::Relaxed) >= n {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    }

    /// Stops accepting, closes every client and joins all threads.
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.shared.stop.shutdown();
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

impl Drop for SocketcandServer {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

fn accept_loop(listener: TcpListener, hub: Hub, shared: Arc<Shared>) {
    let mut conns: Vec<JoinHandle<()>> = Vec::new();
    let mut next_no = 0u64;
    while !shared.stop.is_shutdown() {
        match listener.accept() {
            Ok((mut stream, peer)) => {
                conns.retain(|h| !h.is_finished());
                let c = &shared.counters;
                if c.active.load(Ordering::SeqCst) >= shared.config.max_clients {
                    c.refused.fetch_add(1, Ordering::Relaxed);
                    let _ = stream.write_all(b"< error too many clients >");
                    continue;
                }
                c.connections.fetch_add(1, Ordering::Relaxed);
                c.active.fetch_add(1, Ordering::SeqCst);
                next_no += 1;
                let no = next_no;
                let shared2 = shared.clone();
                let hub2 = hub.clone();
                let spawned = std::thread::Builder::new()
                    .name(format!("socketcand-rx-{no}"))
                    .spawn(move || {
                        let _active = ActiveGuard(shared2.clone());
                        serve_client(stream, peer, no, hub2, &shared2);
                    });
                match spawned {
                    Ok(h) => conns.push(h),
                    Err(_) => {
                        c.active.fetch_sub(1, Ordering::SeqCst);
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(shared.config.poll_interval);
            }
            Err(_) => {
                // Transient (e.g. out of file descriptors): back off.
                std::thread::sleep(shared.config.poll_interval);
            }
        }
    }
    for h in conns {
        let _ = h.join();
    }
}

struct ActiveGuard(Arc<Shared>);

impl Drop for ActiveGuard {
    fn drop(&mut self) {
        self.0.counters.active.fetch_sub(1, Ordering::SeqCst);
    }
}

type Out = Arc<Mutex<TcpStream>>;

fn reply(out: &Out, text: &str) -> bool {
    let mut s = out.lock().unwrap_or_else(|e| e.into_inner());
    s.write_all(text.as_bytes()).is_ok()
}

enum State {
    Greeted,
    Opened(HubEndpoint),
    Raw,
}

fn serve_client(stream: TcpStream, _peer: SocketAddr, no: u64, hub: Hub, shared: &Arc<Shared>) {
    let cfg = &shared.config;
    let c = &shared.counters;
    let setup = stream
        .set_nonblocking(false)
        .and_then(|()| stream.set_nodelay(true))
        .and_then(|()| {
            stream.set_read_timeout(Some(cfg.poll_interval.max(Duration::from_millis(1))))
        })
        .and_then(|()| {
            stream.set_write_timeout(Some(cfg.write_timeout.max(Duration::from_millis(1))))
        })
        .and_then(|()| stream.try_clone());
    let Ok(write_half) = setup else {
        return;
    };
    let out: Out = Arc::new(Mutex::new(write_half));
    let mut stream = stream;
    if !reply(&out, "< hi >") {
        return;
    }
    let closed = Arc::new(AtomicBool::new(false));
    let mut state = State::Greeted;
    let mut sender: Option<HubSender> = None;
    let mut writer: Option<JoinHandle<()>> = None;
    let mut seg = Segmenter::new();
    let mut buf = [0u8; 4096];
    let connected = Instant::now();

    'conn: while !shared.stop.is_shutdown() && !closed.load(Ordering::SeqCst) {
        if matches!(state, State::Greeted) && connected.elapsed() > cfg.handshake_timeout {
            let _ = reply(&out, "< error handshake timeout >");
            break;
        }
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => seg.push(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue
            }
            Err(_) => break,
        }
        while let Some(r) = seg.next_segment() {
            let raw = matches!(state, State::Raw);
            let text = match r {
                Ok(t) => t,
                Err(e) => {
                    c.protocol_errors.fetch_add(1, Ordering::Relaxed);
                    if !raw && !reply(&out, &format!("< error {} >", sanitize(&e.reason))) {
                        break 'conn;
                    }
                    continue;
                }
            };
            let msg = match proto::parse(text) {
                Ok(m) => m,
                Err(e) => {
                    c.protocol_errors.fetch_add(1, Ordering::Relaxed);
                    if !raw && !reply(&out, &format!("< error {} >", sanitize(&e.reason))) {
                        break 'conn;
                    }
                    continue;
                }
            };
            let ok = match msg {
                Message::Open(ch) => match state {
                    State::Greeted => {
                        if cfg.channels.is_empty() || cfg.channels.iter().any(|c| c == ch) {
                            let ep = hub.endpoint();
                            sender = Some(ep.sender());
                            state = State::Opened(ep);
                            reply(&out, "< ok >")
                        } else {
                            reply(
                                &out,
                                &format!("< error could not open bus {} >", sanitize(ch)),
                            )
                        }
                    }
                    _ => reply(&out, "< error bus already open >"),
                },
                Message::RawMode => match std::mem::replace(&mut state, State::Raw) {
                    State::Opened(mut ep) => {
                        // Frames from before raw mode are not streamed.
                        while let Ok(Some(_)) = ep.try_recv() {}
                        let sent = reply(&out, "< ok >");
                        let shared2 = shared.clone();
                        let out2 = out.clone();
                        let closed2 = closed.clone();
                        writer = std::thread::Builder::new()
                            .name(format!("socketcand-tx-{no}"))
                            .spawn(move || stream_frames(ep, &out2, &shared2, &closed2))
                            .ok();
                        sent && writer.is_some()
                    }
                    State::Raw => reply(&out, "< ok >"),
                    State::Greeted => {
                        state = State::Greeted;
                        reply(&out, "< error no bus open >")
                    }
                },
                Message::Send(f) => match &sender {
                    Some(s) => {
                        c.frames_in.fetch_add(1, Ordering::Relaxed);
                        s.send(&f.with_timestamp_ns(Some(now_ns())));
                        true
                    }
                    None => {
                        c.protocol_errors.fetch_add(1, Ordering::Relaxed);
                        reply(&out, "< error no bus open >")
                    }
                },
                Message::Echo => reply(&out, "< echo >"),
                _ => {
                    c.protocol_errors.fetch_add(1, Ordering::Relaxed);
                    raw || reply(&out, "< error unknown command >")
                }
            };
            if !ok {
                break 'conn;
            }
        }
    }
    closed.store(true, Ordering::SeqCst);
    if let Some(w) = writer {
        let _ = w.join();
    }
    let s = out.lock().unwrap_or_else(|e| e.into_inner());
    let _ = s.shutdown(std::net::Shutdown::Both);
}

/// Keeps a reply inside one `< … >` segment.
fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c == '<' || c == '>' || c.is_control() {
                ' '
            } else {
                c
            }
        })
        .take(200)
        .collect()
}

fn stream_frames(mut ep: HubEndpoint, out: &Out, shared: &Shared, closed: &AtomicBool) {
    let cfg = &shared.config;
    let c = &shared.counters;
    let start = Instant::now();
    while start.elapsed() < cfg.stream_delay {
        if shared.stop.is_shutdown() || closed.load(Ordering::SeqCst) {
            return;
        }
        std::thread::sleep(
            cfg.stream_delay
                .saturating_sub(start.elapsed())
                .min(cfg.poll_interval),
        );
    }
    let mut batch: Vec<u8> = Vec::with_capacity(8192);
    let mut line = LineBuf::new();
    while !shared.stop.is_shutdown() && !closed.load(Ordering::SeqCst) {
        let first = match ep.recv(cfg.poll_interval) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(_) => break,
        };
        batch.clear();
        let mut next = Some(first);
        let mut n = 0u64;
        while let Some(f) = next {
            let ts = f.timestamp_ns().unwrap_or_else(now_ns);
            if proto::format_frame(&f, ts, &mut line).is_ok() {
                batch.extend_from_slice(line.as_bytes());
                n += 1;
            } else {
                c.unsendable.fetch_add(1, Ordering::Relaxed);
            }
            next = if batch.len() < 6000 {
                ep.try_recv().ok().flatten()
            } else {
                None
            };
        }
        if batch.is_empty() {
            continue;
        }
        let ok = {
            let mut s = out.lock().unwrap_or_else(|e| e.into_inner());
            s.write_all(&batch).is_ok()
        };
        if !ok {
            closed.store(true, Ordering::SeqCst);
            break;
        }
        c.frames_out.fetch_add(n, Ordering::Relaxed);
    }
}
