//! The socketcand client against peers that misbehave: one that stops reading (sends
//! never block, the bounded outgoing buffer overflows into `TxOverflow`, the byte stream
//! stays whole), one that sends garbage (`Protocol`, never a panic, bounded memory), one
//! that closes mid-stream (`Closed`), and a server restarted on the same port (opening
//! again works). Also the allow-list and listen-only guard on an opened bus.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use recorder::bus::socketcand::proto::{self, Message, Segmenter, MAX_SEGMENT};
use recorder::bus::socketcand::{
    ClientConfig, ServerConfig, SocketcandClient, SocketcandServer, TX_BUFFER_BYTES,
};
use recorder::{Bus, BusError, BusUrl, Frame, Hub};

const T: Duration = Duration::from_secs(5);

/// Reads from `s` until `want` has arrived (the handshake of a scripted peer).
fn read_until(s: &mut TcpStream, want: &str) {
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    let end = Instant::now() + T;
    while !String::from_utf8_lossy(&got).contains(want) {
        assert!(Instant::now() < end, "peer: no {want:?} in {got:?}");
        let n = s.read(&mut buf).unwrap();
        assert!(n > 0, "peer: client closed before {want:?}");
        got.extend_from_slice(&buf[..n]);
    }
}

/// The server's half of the handshake, as SPEC §8.1 describes it: `< hi >`, `< ok >` to
/// `< open can0 >`, `< ok >` to `< rawmode >`, each answer on its own.
fn handshake(s: &mut TcpStream) {
    s.set_nodelay(true).unwrap();
    s.set_read_timeout(Some(T)).unwrap();
    s.write_all(b"< hi >").unwrap();
    read_until(s, "< open can0 >");
    s.write_all(b"< ok >").unwrap();
    read_until(s, "< rawmode >");
    s.write_all(b"< ok >").unwrap();
    std::thread::sleep(Duration::from_millis(20));
}

/// A scripted socketcand server on a free port: accepts one client, does the handshake
/// and hands the stream to `script`.
fn peer<R: Send + 'static>(
    script: impl FnOnce(TcpStream) -> R + Send + 'static,
) -> (SocketAddr, JoinHandle<R>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let h = std::thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        handshake(&mut s);
        script(s)
    });
    (addr, h)
}

fn connect(addr: SocketAddr) -> SocketcandClient {
    SocketcandClient::connect(addr, "can0", ClientConfig::default()).unwrap()
}

/// A long `< send … >` segment (29-bit ID, 8 bytes).
fn big_frame(i: u32) -> Frame {
    Frame::new(
        0x1ABC_DEF0,
        true,
        &[0xDE, 0xAD, 0xBE, 0xEF, i as u8, 2, 3, 4],
    )
    .unwrap()
}

#[test]
fn a_peer_that_stops_reading_never_blocks_a_send_and_overflows_the_buffer() {
    let (go_tx, go_rx) = mpsc::channel::<()>();
    let (addr, h) = peer(move |mut s| {
        // Stop reading until told to, then read everything and count the segments.
        go_rx.recv().unwrap();
        s.set_read_timeout(Some(T)).unwrap();
        let mut seg = Segmenter::new();
        let mut buf = vec![0u8; 65536];
        let mut sends = 0u64;
        loop {
            // The client closes with SO_LINGER 0 (a reset): the end of the stream either way.
            let n = s.read(&mut buf).unwrap_or(0);
            if n == 0 {
                break;
            }
            seg.push(&buf[..n]);
            while let Some(r) = seg.next_segment() {
                let text = r.unwrap();
                match proto::parse(text).unwrap() {
                    Message::Send(f) => {
                        assert_eq!(f.id(), 0x1ABC_DEF0, "{text}");
                        sends += 1;
                    }
                    m => panic!("unexpected {m:?}"),
                }
            }
        }
        assert_eq!(seg.pending(), 0, "a half segment was left on the wire");
        sends
    });
    let mut c = connect(addr);
    let start = Instant::now();
    let mut durations = Vec::with_capacity(1 << 20);
    let mut sent_ok = 0u64;
    let overflow = loop {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no overflow after {sent_ok} frames"
        );
        let t0 = Instant::now();
        let r = c.send(&big_frame(sent_ok as u32));
        durations.push(t0.elapsed());
        match r {
            Ok(()) => sent_ok += 1,
            Err(BusError::TxOverflow { queued_bytes }) => break queued_bytes,
            Err(e) => panic!("after {sent_ok} frames: {e}"),
        }
    };
    // The buffer is full: what is queued is the buffer minus less than one segment.
    assert!(
        overflow <= TX_BUFFER_BYTES && overflow > TX_BUFFER_BYTES - 64,
        "{overflow}"
    );
    assert_eq!(c.tx_queued(), overflow);
    // More sends keep failing at once, and recv / try_recv do not block either.
    for i in 0..100 {
        let t0 = Instant::now();
        assert!(matches!(
            c.send(&big_frame(i)),
            Err(BusError::TxOverflow { .. })
        ));
        durations.push(t0.elapsed());
    }
    let t0 = Instant::now();
    assert!(c.try_recv().unwrap().is_none());
    assert!(c.recv(Duration::from_millis(20)).unwrap().is_none());
    let dt = t0.elapsed();
    assert!(dt < Duration::from_millis(200), "{dt:?}");
    let slow: Vec<(usize, Duration)> = durations
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, d)| *d > Duration::from_millis(1))
        .collect();
    eprintln!("sends over 1 ms: {slow:?}");
    durations.sort_unstable();
    let max = *durations.last().unwrap();
    let p999 = durations[durations.len() * 999 / 1000];
    eprintln!(
        "{} sends before overflow ({} KiB queued); per send: p99.9 {p999:?}, max {max:?}",
        sent_ok,
        overflow / 1024
    );
    // Before: a send blocked for its 100 ms write timeout. Now a send is a syscall; the
    // max allows for the test machine's scheduler.
    assert!(p999 < Duration::from_millis(2), "p99.9 {p999:?}");
    assert!(max < Duration::from_millis(25), "max {max:?}");

    // The peer reads again: receive calls flush the buffer, sends succeed again, and the
    // peer sees every accepted frame exactly once, whole.
    go_tx.send(()).unwrap();
    let end = Instant::now() + T;
    while c.tx_queued() > 0 {
        assert!(
            Instant::now() < end,
            "{} bytes never flushed",
            c.tx_queued()
        );
        let _ = c.recv(Duration::from_millis(5)).unwrap();
    }
    for i in 0..10 {
        c.send(&big_frame(i)).unwrap();
        sent_ok += 1;
    }
    while c.tx_queued() > 0 {
        assert!(Instant::now() < end);
        let _ = c.recv(Duration::from_millis(5)).unwrap();
    }
    // What the kernel still holds at the close is discarded on purpose (SO_LINGER 0: no
    // late commands), so let the peer take it first.
    std::thread::sleep(Duration::from_millis(300));
    drop(c);
    assert_eq!(h.join().unwrap(), sent_ok);
}

#[test]
fn a_small_buffer_is_honoured() {
    let (_stop_tx, stop_rx) = mpsc::channel::<()>();
    let (addr, _h) = peer(move |s| {
        let _ = stop_rx.recv();
        drop(s);
    });
    let cfg = ClientConfig {
        tx_buffer: 1000,
        ..ClientConfig::default()
    };
    let mut c = SocketcandClient::connect(addr, "can0", cfg).unwrap();
    let end = Instant::now() + Duration::from_secs(60);
    let q = loop {
        assert!(Instant::now() < end);
        match c.send(&big_frame(0)) {
            Ok(()) => {}
            Err(BusError::TxOverflow { queued_bytes }) => break queued_bytes,
            Err(e) => panic!("{e}"),
        }
    };
    assert!(q <= 1000 && q > 900, "{q}");
}

/// Runs `garbage` through a peer that then closes; collects what the client's `recv`
/// returns until `Closed`. Checks the client's input buffer stays bounded.
fn feed(garbage: Vec<u8>) -> Vec<Result<Frame, String>> {
    let (addr, h) = peer(move |mut s| {
        s.write_all(&garbage).unwrap();
        // Let the client read it all before the FIN.
        std::thread::sleep(Duration::from_millis(50));
    });
    let mut c = connect(addr);
    let mut out = Vec::new();
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(
            Instant::now() < end,
            "no Closed after {} results",
            out.len()
        );
        let r = c.recv(Duration::from_millis(100));
        assert!(
            c.rx_buffered() <= MAX_SEGMENT + 4096,
            "{} bytes buffered",
            c.rx_buffered()
        );
        match r {
            Ok(Some(f)) => out.push(Ok(f)),
            Ok(None) => {}
            Err(BusError::Protocol { message, text }) => {
                assert!(
                    text.len() <= MAX_SEGMENT + 4,
                    "{} bytes of text",
                    text.len()
                );
                out.push(Err(message))
            }
            Err(BusError::Closed(_)) => break,
            Err(e) => panic!("unexpected {e:?}"),
        }
    }
    h.join().unwrap();
    out
}

fn frames(out: &[Result<Frame, String>]) -> Vec<u32> {
    out.iter()
        .filter_map(|r| r.as_ref().ok().map(Frame::id))
        .collect()
}

fn errors(out: &[Result<Frame, String>]) -> usize {
    out.iter().filter(|r| r.is_err()).count()
}

const GOOD: &[u8] = b"< frame 321 1.000000 AA >";

#[test]
fn a_bad_identifier_is_a_protocol_error_and_the_stream_goes_on() {
    let mut g = b"< frame zz 1.0 >".to_vec();
    g.extend_from_slice(GOOD);
    let out = feed(g);
    assert_eq!(errors(&out), 1, "{out:?}");
    assert!(out[0].is_err());
    assert_eq!(frames(&out), [0x321]);
}

#[test]
fn an_unbalanced_bracket_is_a_protocol_error() {
    let mut g = b"< frame 123 1.000000 11 ".to_vec();
    g.extend_from_slice(GOOD);
    g.extend_from_slice(b" > stray > <<< ");
    g.extend_from_slice(GOOD);
    let out = feed(g);
    assert!(errors(&out) >= 2, "{out:?}");
    assert!(out[0].is_err(), "{out:?}");
    assert_eq!(frames(&out), [0x321, 0x321]);
}

#[test]
fn a_megabyte_without_a_closing_bracket_is_bounded() {
    let mut g = b"< frame 123 1.000000 ".to_vec();
    g.extend(std::iter::repeat_n(b'a', 1 << 20));
    g.extend_from_slice(GOOD);
    let out = feed(g);
    assert!(errors(&out) >= 1, "{out:?}");
    assert!(out[0].is_err());
    // The frame after the garbage still comes through.
    assert_eq!(frames(&out), [0x321]);
}

#[test]
fn non_utf8_is_a_protocol_error() {
    let mut g = b"< frame 123 1.000000 \xff\xfe >".to_vec();
    g.extend_from_slice(b"\xc3\x28\x80\xff");
    g.extend_from_slice(GOOD);
    g.extend_from_slice(b"< \xe2\x82 >");
    let out = feed(g);
    assert_eq!(errors(&out), 3, "{out:?}");
    assert_eq!(frames(&out), [0x321]);
}

#[test]
fn random_bytes_never_panic() {
    // A fixed xorshift stream of bytes biased towards the protocol's characters.
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let alphabet = b"<> frame send0123456789abcdefABCDEF.\xff\n";
    let g: Vec<u8> = (0..200_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            alphabet[(x % alphabet.len() as u64) as usize]
        })
        .collect();
    let out = feed(g);
    assert!(errors(&out) > 0);
}

#[test]
fn a_peer_that_closes_mid_stream_is_closed() {
    // Mid-segment.
    let (addr, h) = peer(|mut s| {
        s.write_all(b"< frame 123 1.000000 11 >< frame 12").unwrap();
        std::thread::sleep(Duration::from_millis(30));
    });
    let mut c = connect(addr);
    assert_eq!(c.recv(T).unwrap().map(|f| f.id()), Some(0x123));
    h.join().unwrap();
    assert!(matches!(c.recv(T), Err(BusError::Closed(_))));
    // Right after the handshake, while the client only sends: a send or a receive
    // reports Closed soon (the first write after the FIN may still be accepted).
    let (addr, h) = peer(drop);
    let mut c = connect(addr);
    h.join().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let end = Instant::now() + T;
    let err = loop {
        assert!(Instant::now() < end, "the close was never reported");
        match c.send(&big_frame(1)) {
            Ok(()) => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => break e,
        }
    };
    assert!(matches!(err, BusError::Closed(_)), "{err:?}");
}

#[test]
fn opening_again_after_the_server_restarts_on_the_same_port() {
    let cfg = || ServerConfig::default();
    let s = SocketcandServer::bind_with("127.0.0.1:0", cfg(), Hub::default()).unwrap();
    let addr = s.local_addr();
    let url = BusUrl::parse(&format!("socketcand://{addr}/can0")).unwrap();
    let allowed = [(0x123, false)];
    let mut node = s.endpoint();
    let mut c = url.open_guarded(&allowed, false).unwrap();
    let f = Frame::new(0x123, false, &[1]).unwrap();
    c.send(&f).unwrap();
    assert_eq!(node.recv(T).unwrap().map(|f| f.id()), Some(0x123));

    // The server goes away: the client sees the connection lost, opening fails.
    drop(node);
    s.shutdown();
    let end = Instant::now() + T;
    loop {
        assert!(Instant::now() < end, "the client never saw the server go");
        match c.recv(Duration::from_millis(50)) {
            Err(BusError::Closed(_)) | Err(BusError::Io { .. }) => break,
            Ok(_) => {}
            Err(e) => panic!("{e:?}"),
        }
    }
    assert!(url.open_guarded(&allowed, false).is_err());

    // A new server on the same port: the same URL opens again and works both ways.
    let s2 = SocketcandServer::bind_with(addr, cfg(), Hub::default()).unwrap();
    assert_eq!(s2.local_addr(), addr);
    let mut node = s2.endpoint();
    let mut c = url.open_guarded(&allowed, false).unwrap();
    c.send(&f).unwrap();
    assert_eq!(node.recv(T).unwrap().map(|f| f.id()), Some(0x123));
    let back = Frame::new(0x456, false, &[2]).unwrap();
    let end = Instant::now() + T;
    let got = loop {
        assert!(Instant::now() < end);
        node.send(&back).unwrap();
        if let Some(g) = c.recv(Duration::from_millis(100)).unwrap() {
            break g;
        }
    };
    assert_eq!(got.id(), 0x456);
}

#[test]
fn the_opened_bus_is_guarded() {
    let s = SocketcandServer::bind("127.0.0.1:0").unwrap();
    let url = BusUrl::parse(&format!("socketcand://{}/can0", s.local_addr())).unwrap();
    let mut node = s.endpoint();
    let mut c = url.open_guarded(&[(0x123, false)], false).unwrap();
    assert!(matches!(
        c.send(&Frame::new(0x124, false, &[]).unwrap()),
        Err(BusError::NotAllowed { id: 0x124 })
    ));
    let mut lo = url.open_guarded(&[(0x123, false)], true).unwrap();
    assert!(matches!(
        lo.send(&Frame::new(0x123, false, &[]).unwrap()),
        Err(BusError::ListenOnly)
    ));
    c.send(&Frame::new(0x123, false, &[7]).unwrap()).unwrap();
    // Only the allowed frame from the non-listen-only client reached the bus.
    assert_eq!(node.recv(T).unwrap().map(|f| f.data()[0]), Some(7));
    assert!(node.recv(Duration::from_millis(200)).unwrap().is_none());
    assert_eq!(s.stats().frames_in, 1);
    // A listen-only bus still receives.
    node.send(&Frame::new(0x7, false, &[]).unwrap()).unwrap();
    let end = Instant::now() + T;
    loop {
        assert!(Instant::now() < end);
        // (It also gets the other client's 0x123.)
        if let Some(f) = lo.recv(Duration::from_millis(100)).unwrap() {
            if f.id() == 0x7 {
                break;
            }
        }
        node.send(&Frame::new(0x7, false, &[]).unwrap()).unwrap();
    }
}
