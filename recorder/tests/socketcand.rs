//! socketcand client ↔ server over loopback TCP: round trips, several
//! clients, in-process injection, python-can's exact handshake reads, split
//! segments, bad input, limits and shutdown.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]
#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use recorder::bus::socketcand::{ClientConfig, ServerConfig, SocketcandClient, SocketcandServer};
use recorder::{Bus, BusError, BusUrl, Frame, Hub};

const T: Duration = Duration::from_secs(5);

fn server() -> SocketcandServer {
    SocketcandServer::bind("127.0.0.1:0").unwrap()
}

fn client(s: &SocketcandServer) -> SocketcandClient {
    SocketcandClient::connect(s.local_addr(), "can0", ClientConfig::default()).unwrap()
}

/// Receives until a frame with `id` arrives (skipping others) or times out.
fn recv_id(b: &mut impl Bus, id: u32) -> Frame {
    let end = Instant::now() + T;
    while Instant::now() < end {
        if let Some(f) = b.recv(Duration::from_millis(100)).unwrap() {
            if f.id() == id {
                return f;
            }
        }
    }
    panic!("no frame 0x{id:X} within {T:?}");
}

fn assert_silent(b: &mut impl Bus, for_: Duration) {
    if let Some(f) = b.recv(for_).unwrap() {
        panic!("unexpected frame {f:?}");
    }
}

#[test]
fn client_to_in_process_and_back() {
    let s = server();
    let mut node = s.endpoint();
    let mut c = client(&s);
    let f = Frame::new(0x123, false, &[0xDE, 0xAD, 0x0A, 0x00]).unwrap();
    c.send(&f).unwrap();
    let got = recv_id(&mut node, 0x123);
    assert_eq!(got, f);
    assert!(got.timestamp_ns().is_some());
    let back = Frame::new(0x1ABC_DEF0, true, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    node.send(&back).unwrap();
    let got = recv_id(&mut c, 0x1ABC_DEF0);
    assert_eq!(got, back);
    assert!(got.is_extended());
    // Timestamps survive the trip with microsecond precision.
    let stamped = Frame::new(0x10, false, &[])
        .unwrap()
        .with_timestamp_ns(Some(1_700_000_000_123_456_789));
    node.send(&stamped).unwrap();
    let got = recv_id(&mut c, 0x10);
    assert_eq!(got.timestamp_ns(), Some(1_700_000_000_123_456_000));
    assert!(got.data().is_empty());
}

#[test]
fn two_clients_see_each_other_but_not_themselves() {
    let s = server();
    let mut a = client(&s);
    let mut b = client(&s);
    let fa = Frame::new(0x100, false, &[0xA]).unwrap();
    let fb = Frame::new(0x200, false, &[0xB, 0xC]).unwrap();
    a.send(&fa).unwrap();
    b.send(&fb).unwrap();
    assert_eq!(recv_id(&mut b, 0x100), fa);
    assert_eq!(recv_id(&mut a, 0x200), fb);
    assert_silent(&mut a, Duration::from_millis(150));
    assert_silent(&mut b, Duration::from_millis(50));
    assert_eq!(s.stats().frames_in, 2);
}

#[test]
fn many_frames_in_order_and_url_open() {
    let s = server();
    let url = BusUrl::parse(&format!("socketcand://{}/can0", s.local_addr())).unwrap();
    let mut a = url.open().unwrap();
    let mut b = url.open().unwrap();
    // In bursts of 25 (the client's outgoing buffer is bounded to a few dozen ticks of
    // traffic on purpose: a burst of 500 unread frames is an overflow, a bus fault).
    for burst in 0..20u32 {
        for i in burst * 25..(burst + 1) * 25 {
            let f = Frame::new(i & 0x7FF, false, &i.to_le_bytes()).unwrap();
            a.send(&f).unwrap();
        }
        for i in burst * 25..(burst + 1) * 25 {
            let _ = a.try_recv(); // lets the client flush its outgoing buffer
            let f = b.recv(T).unwrap().expect("frame");
            assert_eq!(f.id(), i & 0x7FF);
            assert_eq!(f.data(), i.to_le_bytes());
        }
    }
}

#[test]
fn try_recv_does_not_block() {
    let s = server();
    let mut c = client(&s);
    let t0 = Instant::now();
    assert!(c.try_recv().unwrap().is_none());
    assert!(t0.elapsed() < Duration::from_millis(50));
    let t0 = Instant::now();
    assert!(c.recv(Duration::from_millis(30)).unwrap().is_none());
    let dt = t0.elapsed();
    assert!(
        dt >= Duration::from_millis(25) && dt < Duration::from_millis(500),
        "{dt:?}"
    );
}

fn read_once(s: &mut TcpStream) -> String {
    let mut buf = [0u8; 256];
    let n = s.read(&mut buf).unwrap();
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

/// Does what python-can's `SocketCanDaemonBus.__init__` does, byte for byte,
/// while frames are injected continuously: each answer must be exactly one
/// segment read by one `recv`.
#[test]
fn handshake_answers_arrive_alone_like_python_can_expects() {
    let s = server();
    let mut node = s.endpoint();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    let injector = std::thread::Builder::new()
        .name("test-injector".into())
        .spawn(move || {
            let f = Frame::new(0x120, false, &[1, 2, 3]).unwrap();
            while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                node.send(&f).unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
        })
        .unwrap();
    for _ in 0..5 {
        let mut t = TcpStream::connect(s.local_addr()).unwrap();
        t.set_read_timeout(Some(T)).unwrap();
        assert_eq!(read_once(&mut t), "< hi >");
        t.write_all(b"< open can0 >").unwrap();
        assert_eq!(read_once(&mut t), "< ok >");
        t.write_all(b"< rawmode >").unwrap();
        assert_eq!(read_once(&mut t), "< ok >");
        // Then frames stream in python-can's format.
        let mut got = String::new();
        while !got.contains(" >") {
            got.push_str(&read_once(&mut t));
        }
        assert!(got.starts_with("< frame 120 "), "{got}");
        assert!(got.contains(" 010203 >"), "{got}");
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    injector.join().unwrap();
}

#[test]
fn python_can_send_format_and_split_segments() {
    let s = server();
    let mut node = s.endpoint();
    let mut t = TcpStream::connect(s.local_addr()).unwrap();
    t.set_nodelay(true).unwrap();
    t.set_read_timeout(Some(T)).unwrap();
    assert_eq!(read_once(&mut t), "< hi >");
    t.write_all(b"< open can0 >").unwrap();
    assert_eq!(read_once(&mut t), "< ok >");
    t.write_all(b"< rawmode >").unwrap();
    assert_eq!(read_once(&mut t), "< ok >");
    // What python-can sends for Message(arbitration_id=0x123, data=[0xde, 0xa, 0]),
    // an empty extended frame, and an 8-byte one, written byte by byte.
    let text = b"< send 123 3 de a 0 >< send 01ABCDEF 0  >< send 7FF 8 1 2 3 4 5 6 7 ff >";
    for b in text {
        t.write_all(std::slice::from_ref(b)).unwrap();
        std::thread::sleep(Duration::from_micros(200));
    }
    assert_eq!(
        recv_id(&mut node, 0x123),
        Frame::new(0x123, false, &[0xDE, 0x0A, 0x00]).unwrap()
    );
    let e = recv_id(&mut node, 0x1AB_CDEF);
    assert!(e.is_extended() && e.data().is_empty());
    assert_eq!(
        recv_id(&mut node, 0x7FF).data(),
        &[1, 2, 3, 4, 5, 6, 7, 0xFF]
    );
    // Several segments in one write.
    t.write_all(b"< send 001 1 1 >< send 002 1 2 >< send 003 1 3 >")
        .unwrap();
    for id in 1..=3 {
        assert_eq!(recv_id(&mut node, id).data(), &[id as u8]);
    }
}

#[test]
fn bad_input_is_counted_not_fatal() {
    let s = server();
    let mut node = s.endpoint();
    let mut t = TcpStream::connect(s.local_addr()).unwrap();
    t.set_read_timeout(Some(T)).unwrap();
    assert_eq!(read_once(&mut t), "< hi >");
    // Before open: an error answer naming the problem.
    t.write_all(b"< send 123 1 1 >").unwrap();
    assert!(read_once(&mut t).starts_with("< error "));
    t.write_all(b"< open can0 >").unwrap();
    assert_eq!(read_once(&mut t), "< ok >");
    t.write_all(b"< rawmode >").unwrap();
    assert_eq!(read_once(&mut t), "< ok >");
    t.write_all(
        b"garbage < send XYZ 1 1 >< send 123 2 1 >< send 123 1 1 2 >< bogus >< send 456 1 7 >",
    )
    .unwrap();
    assert_eq!(recv_id(&mut node, 0x456).data(), &[7]);
    assert!(s.stats().protocol_errors >= 5, "{:?}", s.stats());
    // Echo still works.
    t.write_all(b"< echo >").unwrap();
    assert_eq!(read_once(&mut t), "< echo >");
}

#[test]
fn wrong_channel_is_refused_with_a_message() {
    let cfg = ServerConfig {
        channels: vec!["can0".into()],
        ..ServerConfig::default()
    };
    let s = SocketcandServer::bind_with("127.0.0.1:0", cfg, Hub::default()).unwrap();
    match SocketcandClient::connect(s.local_addr(), "can7", ClientConfig::default()) {
        Err(BusError::Protocol { text, .. }) => assert!(text.contains("can7"), "{text}"),
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("can7 was accepted"),
    }
    assert!(SocketcandClient::connect(s.local_addr(), "can0", ClientConfig::default()).is_ok());
}

#[test]
fn fd_frames_are_refused_by_the_client() {
    let s = server();
    let mut c = client(&s);
    let f = Frame::new_fd(0x1, false, &[0; 12], true, false).unwrap();
    assert!(matches!(c.send(&f), Err(BusError::Unsupported(_))));
    // And not forwarded to clients by the server.
    let mut node = s.endpoint();
    node.send(&f).unwrap();
    node.send(&Frame::new(0x2, false, &[]).unwrap()).unwrap();
    assert_eq!(recv_id(&mut c, 0x2).id(), 2);
}

#[test]
fn max_clients_is_enforced() {
    let cfg = ServerConfig {
        max_clients: 2,
        ..ServerConfig::default()
    };
    let s = SocketcandServer::bind_with("127.0.0.1:0", cfg, Hub::default()).unwrap();
    let _a = client(&s);
    let _b = client(&s);
    let r = SocketcandClient::connect(s.local_addr(), "can0", ClientConfig::default());
    assert!(r.is_err());
    assert_eq!(s.stats().refused, 1);
    drop(_a);
    // The slot frees once the server notices the disconnect.
    let end = Instant::now() + T;
    while s.stats().active > 1 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(SocketcandClient::connect(s.local_addr(), "can0", ClientConfig::default()).is_ok());
}

#[test]
fn shutdown_closes_clients_and_stops() {
    let s = server();
    let addr = s.local_addr();
    let mut c = client(&s);
    assert!(s.wait_for_clients(1, T));
    let t0 = Instant::now();
    s.shutdown();
    assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    let end = Instant::now() + T;
    let closed = loop {
        match c.recv(Duration::from_millis(50)) {
            Err(BusError::Closed(_)) | Err(BusError::Io { .. }) => break true,
            _ if Instant::now() > end => break false,
            _ => {}
        }
    };
    assert!(closed, "client did not see the shutdown");
    assert!(SocketcandClient::connect(
        addr,
        "can0",
        ClientConfig {
            connect_timeout: Duration::from_millis(500),
            handshake_timeout: Duration::from_millis(500),
            ..ClientConfig::default()
        }
    )
    .is_err());
}

#[test]
fn shutdown_handle_from_another_thread() {
    let s = server();
    let h = s.shutdown_handle();
    let t = std::thread::Builder::new()
        .name("test-stopper".into())
        .spawn(move || h.shutdown())
        .unwrap();
    t.join().unwrap();
    drop(s); // joins; must not hang
}

#[test]
fn server_on_a_shared_hub() {
    let hub = Hub::default();
    let mut machine = hub.endpoint();
    let s =
        SocketcandServer::bind_with("127.0.0.1:0", ServerConfig::default(), hub.clone()).unwrap();
    let mut c = client(&s);
    c.send(&Frame::new(0x200, false, &[9]).unwrap()).unwrap();
    assert_eq!(recv_id(&mut machine, 0x200).data(), &[9]);
    machine
        .send(&Frame::new(0x120, false, &[8]).unwrap())
        .unwrap();
    assert_eq!(recv_id(&mut c, 0x120).data(), &[8]);
}

#[test]
fn client_against_a_stub_server_that_splits_everything() {
    // A server that sends the greeting and answers one byte at a time and
    // glues a frame to the rawmode answer: our client must cope.
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let srv = std::thread::Builder::new()
        .name("test-stub".into())
        .spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            s.set_nodelay(true).unwrap();
            let slow = |s: &mut TcpStream, t: &[u8]| {
                for b in t {
                    s.write_all(std::slice::from_ref(b)).unwrap();
                    std::thread::sleep(Duration::from_micros(300));
                }
            };
            slow(&mut s, b"< hi >");
            let mut buf = [0u8; 64];
            let n = s.read(&mut buf).unwrap();
            assert_eq!(&buf[..n], b"< open vcan3 >");
            slow(&mut s, b"< ok >");
            let n = s.read(&mut buf).unwrap();
            assert_eq!(&buf[..n], b"< rawmode >");
            s.write_all(b"< ok >< frame 123 1.000002 CAFE >< frame 1FFFFFFF 2.0  >< frame 12")
                .unwrap();
            std::thread::sleep(Duration::from_millis(20));
            s.write_all(b"3 3.0 bad >< frame 124 4.5 01 >").unwrap();
            let n = s.read(&mut buf).unwrap();
            assert_eq!(&buf[..n], b"< send 321 2 1 ab >");
        })
        .unwrap();
    let mut c = SocketcandClient::connect(addr, "vcan3", ClientConfig::default()).unwrap();
    let f = c.recv(T).unwrap().unwrap();
    assert_eq!(f, Frame::new(0x123, false, &[0xCA, 0xFE]).unwrap());
    assert_eq!(f.timestamp_ns(), Some(1_000_002_000));
    let f = c.recv(T).unwrap().unwrap();
    assert!(f.is_extended() && f.id() == 0x1FFF_FFFF);
    match c.recv(T) {
        Err(BusError::Protocol { text, .. }) => assert_eq!(text, "< frame 123 3.0 bad >"),
        other => panic!("{other:?}"),
    }
    let f = c.recv(T).unwrap().unwrap();
    assert_eq!(f.id(), 0x124);
    c.send(&Frame::new(0x321, false, &[1, 0xAB]).unwrap())
        .unwrap();
    srv.join().unwrap();
    assert!(matches!(c.recv(T), Err(BusError::Closed(_))));
}

#[test]
fn idle_connections_are_dropped_after_the_handshake_timeout() {
    let cfg = ServerConfig {
        handshake_timeout: Duration::from_millis(100),
        ..ServerConfig::default()
    };
    let s = SocketcandServer::bind_with("127.0.0.1:0", cfg, Hub::default()).unwrap();
    let mut t = TcpStream::connect(s.local_addr()).unwrap();
    t.set_read_timeout(Some(T)).unwrap();
    assert_eq!(read_once(&mut t), "< hi >");
    assert_eq!(read_once(&mut t), "< error handshake timeout >");
    let mut rest = Vec::new();
    assert_eq!(t.read_to_end(&mut rest).unwrap(), 0, "connection closed");
}

#[test]
fn huge_timeouts_and_bad_channels_do_not_panic() {
    let s = server();
    let mut node = s.endpoint();
    let mut c = client(&s);
    node.send(&Frame::new(0x42, false, &[1]).unwrap()).unwrap();
    assert_eq!(c.recv(Duration::MAX).unwrap().unwrap().id(), 0x42);
    for bad in ["", "can 0", "can0>", "<x"] {
        assert!(matches!(
            SocketcandClient::connect(s.local_addr(), bad, ClientConfig::default()),
            Err(BusError::InvalidUrl { .. })
        ));
    }
}
