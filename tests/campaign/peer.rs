//! A scripted socketcand peer (SPEC §8.1's dialect, server side): greets, takes `open` and
//! `rawmode`, then every 10 ms runs a script that writes gyro/operator frames built with
//! `recorder::RoleCodecs`, raw garbage, duplicates or bursts. A reader thread parses the
//! recorder's `< send … >` segments (the heartbeat's tick counter tells the script which
//! tick the recorder is on) and can be told to stop reading. Clients may reconnect.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use recorder::bus::socketcand::proto::{self, LineBuf, Message, Segmenter};
use recorder::integrity::crc8_j1850;
use recorder::roles::OperatorInput;
use recorder::{Frame, RoleCodecs};

use super::{rec::codecs, wall_ns};

/// Shared between the peer's threads and the test.
#[derive(Default)]
pub struct Shared {
    /// Last heartbeat TickCounter + 1 (0: none yet).
    pub tick_plus1: AtomicU64,
    /// Last heartbeat state.
    pub state: AtomicU64,
    /// `< send … >` segments read.
    pub sends: AtomicU64,
    /// Connections accepted (handshake done).
    pub connections: AtomicU64,
    /// The reader stops reading while set.
    pub stop_reading: AtomicBool,
    /// Wall time [ns] the peer stopped reading (0: never).
    pub stopped_reading_at: AtomicU64,
    /// Accept connection number N (counting accepts) and say nothing for `silent_ms`, then
    /// close it (u64::MAX: never).
    pub silent_accept: AtomicU64,
    pub silent_ms: AtomicU64,
    /// Wall time [ns] of the first byte of each injected event the script marks.
    pub marks: std::sync::Mutex<Vec<(String, u64)>>,
    done: AtomicBool,
}

/// What the script does in one 10 ms step.
pub struct Step<'a> {
    /// Connection number, 0 for the first.
    pub conn: u64,
    /// Steps (10 ms) since this connection's handshake.
    pub n: u64,
    /// Steps since the first connection.
    pub total: u64,
    /// The recorder's tick from its last heartbeat, if any.
    pub rec_tick: Option<u64>,
    pub shared: &'a Shared,
    out: &'a mut Vec<u8>,
    st: &'a mut Panel,
    line: LineBuf,
}

/// The peer's counters and last operator state.
pub struct Panel {
    pub codecs: RoleCodecs,
    pub gyro_counter: u8,
    pub op_counter: u8,
    /// Last encoded frames (for duplicates).
    pub last_gyro: Option<Frame>,
    pub last_op: Option<Frame>,
}

/// The script's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ctl {
    Go,
    /// Close this connection (the recorder will reconnect).
    Close,
    /// End the peer.
    End,
}

impl Step<'_> {
    pub fn frame(&mut self, f: &Frame) {
        proto::format_frame(f, wall_ns(), &mut self.line).unwrap();
        self.out.extend_from_slice(self.line.as_bytes());
    }

    pub fn raw(&mut self, bytes: &[u8]) {
        self.out.extend_from_slice(bytes);
    }

    /// A valid gyro frame with the next counter.
    pub fn gyro(&mut self, yaw: f64) {
        let c = self.st.gyro_counter;
        self.st.gyro_counter = (c + 1) & 0x0F;
        let f = self.st.codecs.gyro.encode(yaw, 0, c).unwrap();
        self.st.last_gyro = Some(f);
        self.frame(&f);
    }

    /// A gyro frame with the next counter and its payload edited by `edit` (CRC resealed
    /// when `reseal`).
    pub fn gyro_edited(&mut self, edit: impl FnOnce(&mut [u8]), reseal: bool) {
        let c = self.st.gyro_counter;
        self.st.gyro_counter = (c + 1) & 0x0F;
        let f = self.st.codecs.gyro.encode(0.0, 0, c).unwrap();
        let mut d = f.data().to_vec();
        edit(&mut d);
        if reseal && d.len() == 8 {
            d[7] = crc8_j1850(&d[..7]);
        }
        let g = Frame::new(f.id(), false, &d).unwrap();
        self.frame(&g);
    }

    /// The previous gyro frame again (a duplicate: same counter).
    pub fn gyro_again(&mut self) {
        if let Some(f) = self.st.last_gyro {
            self.frame(&f);
        }
    }

    /// A valid operator frame with the next counter.
    pub fn op(&mut self, enable: bool, dead_man: bool, set_point: f64) {
        let c = self.st.op_counter;
        self.st.op_counter = (c + 1) & 0x0F;
        let f = self
            .st
            .codecs
            .operator
            .encode(&OperatorInput {
                enable,
                dead_man,
                set_point,
                counter: Some(c),
            })
            .unwrap();
        self.st.last_op = Some(f);
        self.frame(&f);
    }

    /// An operator frame with the next counter, payload edited, CRC resealed.
    pub fn op_edited(&mut self, enable: bool, dead_man: bool, edit: impl FnOnce(&mut [u8])) {
        let c = self.st.op_counter;
        self.st.op_counter = (c + 1) & 0x0F;
        let f = self
            .st
            .codecs
            .operator
            .encode(&OperatorInput {
                enable,
                dead_man,
                set_point: 1.0,
                counter: Some(c),
            })
            .unwrap();
        let mut d = f.data().to_vec();
        edit(&mut d);
        d[7] = crc8_j1850(&d[..7]);
        let g = Frame::new(f.id(), false, &d).unwrap();
        self.frame(&g);
    }

    pub fn op_again(&mut self) {
        if let Some(f) = self.st.last_op {
            self.frame(&f);
        }
    }

    /// Records the wall time of an event (the fault about to be written) under `name`.
    pub fn mark(&self, name: &str) {
        self.shared
            .marks
            .lock()
            .unwrap()
            .push((name.to_string(), wall_ns()));
    }
}

pub type Script = Box<dyn FnMut(&mut Step) -> Ctl + Send>;

/// A running peer.
pub struct Peer {
    pub port: u16,
    pub shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

/// The usual stream: gyro every 10 ms, operator every 20 ms (on even steps).
pub fn usual(s: &mut Step, enable: bool, dead_man: bool) {
    s.gyro(0.0);
    if s.total.is_multiple_of(2) {
        s.op(enable, dead_man, 1.0);
    }
}

fn set_int(fd: i32, level: i32, name: i32, v: i32) {
    // SAFETY: setsockopt with a valid socket and a pointer to an int of the right size.
    unsafe {
        libc::setsockopt(
            fd,
            level,
            name,
            (&v as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        );
    }
}

fn set_rcvbuf(fd: i32, bytes: i32) {
    // SAFETY: setsockopt with a valid socket and a pointer to an int of the right size.
    unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        );
    }
}

impl Peer {
    /// Starts a peer on a fresh loopback port. `small_rcvbuf`: the accepted sockets get a
    /// 4 KiB receive buffer (so a peer that stops reading is felt quickly).
    pub fn start(small_rcvbuf: bool, script: Script) -> Peer {
        Self::start_with(small_rcvbuf, None, script)
    }

    /// Like [`Peer::start`]; `silent`: (accept number, ms) to accept and hold silent.
    pub fn start_with(small_rcvbuf: bool, silent: Option<(u64, u64)>, script: Script) -> Peer {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        if small_rcvbuf {
            use std::os::fd::AsRawFd;
            set_rcvbuf(listener.as_raw_fd(), 4096);
            // A small MSS keeps the client's kernel send buffer small too (it is sized
            // from the MSS), so a peer that stops reading is felt in seconds.
            set_int(
                listener.as_raw_fd(),
                libc::IPPROTO_TCP,
                libc::TCP_MAXSEG,
                536,
            );
        }
        listener.set_nonblocking(true).unwrap();
        let port = listener.local_addr().unwrap().port();
        let shared = Arc::new(Shared::default());
        shared.silent_accept.store(u64::MAX, Ordering::SeqCst);
        if let Some((n, ms)) = silent {
            shared.silent_accept.store(n, Ordering::SeqCst);
            shared.silent_ms.store(ms, Ordering::SeqCst);
        }
        let sh = shared.clone();
        let thread = std::thread::spawn(move || serve(listener, sh, script, small_rcvbuf));
        Peer {
            port,
            shared,
            thread: Some(thread),
        }
    }

    pub fn url(&self) -> String {
        format!("socketcand://127.0.0.1:{}/can0", self.port)
    }

    pub fn stop(&mut self) {
        self.shared.done.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stop();
    }
}

fn read_segment(s: &mut TcpStream, seg: &mut Segmenter, deadline: Instant) -> Option<String> {
    let mut buf = [0u8; 512];
    loop {
        if let Some(r) = seg.next_segment() {
            return r.ok().map(str::to_string);
        }
        if Instant::now() > deadline {
            return None;
        }
        match s.read(&mut buf) {
            Ok(0) => return None,
            Ok(n) => seg.push(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return None,
        }
    }
}

fn handshake(s: &mut TcpStream) -> Option<Segmenter> {
    s.set_read_timeout(Some(Duration::from_millis(100))).ok()?;
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut seg = Segmenter::new();
    s.write_all(b"< hi >").ok()?;
    let open = read_segment(s, &mut seg, deadline)?;
    if !open.starts_with("< open ") {
        return None;
    }
    s.write_all(b"< ok >").ok()?;
    let raw = read_segment(s, &mut seg, deadline)?;
    if raw != "< rawmode >" {
        return None;
    }
    s.write_all(b"< ok >").ok()?;
    // python-can reads each answer with one recv: nothing may follow it at once.
    std::thread::sleep(Duration::from_millis(5));
    Some(seg)
}

fn reader(mut s: TcpStream, mut seg: Segmenter, sh: Arc<Shared>, conn_done: Arc<AtomicBool>) {
    let status = codecs().status;
    let mut buf = [0u8; 4096];
    let _ = s.set_read_timeout(Some(Duration::from_millis(20)));
    while !conn_done.load(Ordering::Relaxed) && !sh.done.load(Ordering::Relaxed) {
        if sh.stop_reading.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => seg.push(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(_) => break,
        }
        while let Some(r) = seg.next_segment() {
            let Ok(text) = r else { continue };
            if let Ok(Message::Send(f)) = proto::parse(text) {
                sh.sends.fetch_add(1, Ordering::Relaxed);
                if status.matches(&f) {
                    if let Ok(st) = status.decode(&f) {
                        sh.tick_plus1.store(st.tick + 1, Ordering::Relaxed);
                        sh.state.store(u64::from(st.state), Ordering::Relaxed);
                    }
                }
            }
        }
    }
    conn_done.store(true, Ordering::Relaxed);
}

fn serve(listener: TcpListener, sh: Arc<Shared>, mut script: Script, small: bool) {
    let mut panel = Panel {
        codecs: codecs(),
        gyro_counter: 0,
        op_counter: 0,
        last_gyro: None,
        last_op: None,
    };
    let mut conn = 0u64;
    let mut accepts = 0u64;
    let mut first_start: Option<Instant> = None;
    while !sh.done.load(Ordering::Relaxed) {
        let mut s = match listener.accept() {
            Ok((s, _)) => s,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
        };
        let _ = s.set_nonblocking(false);
        let _ = s.set_nodelay(true);
        accepts += 1;
        if sh.silent_accept.load(Ordering::SeqCst) == accepts - 1 {
            std::thread::sleep(Duration::from_millis(sh.silent_ms.load(Ordering::SeqCst)));
            continue;
        }
        if small {
            use std::os::fd::AsRawFd;
            set_rcvbuf(s.as_raw_fd(), 4096);
        }
        let Some(seg) = handshake(&mut s) else {
            continue;
        };
        sh.connections.fetch_add(1, Ordering::SeqCst);
        sh.stop_reading.store(false, Ordering::SeqCst);
        let conn_done = Arc::new(AtomicBool::new(false));
        let rd = {
            let (r, sh, cd) = (s.try_clone().unwrap(), sh.clone(), conn_done.clone());
            std::thread::spawn(move || reader(r, seg, sh, cd))
        };
        let _ = s.set_write_timeout(Some(Duration::from_millis(500)));
        let start = Instant::now();
        let t0 = *first_start.get_or_insert(start);
        let mut n = 0u64;
        let mut out = Vec::with_capacity(1024);
        let mut ended = false;
        loop {
            if sh.done.load(Ordering::Relaxed) || conn_done.load(Ordering::Relaxed) {
                break;
            }
            let due = start + Duration::from_millis(10 * n);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            let tp1 = sh.tick_plus1.load(Ordering::Relaxed);
            out.clear();
            let ctl = {
                let mut step = Step {
                    conn,
                    n,
                    total: (Instant::now() - t0).as_millis() as u64 / 10,
                    rec_tick: tp1.checked_sub(1),
                    shared: &sh,
                    out: &mut out,
                    st: &mut panel,
                    line: LineBuf::new(),
                };
                script(&mut step)
            };
            if !out.is_empty() && s.write_all(&out).is_err() {
                break;
            }
            n += 1;
            match ctl {
                Ctl::Go => {}
                Ctl::Close => break,
                Ctl::End => {
                    ended = true;
                    break;
                }
            }
        }
        conn_done.store(true, Ordering::SeqCst);
        let _ = s.shutdown(std::net::Shutdown::Both);
        let _ = rd.join();
        conn += 1;
        if ended {
            // Close the port: reconnections are refused at once.
            break;
        }
    }
}
