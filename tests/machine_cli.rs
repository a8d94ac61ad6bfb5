//! `excavlog machine` through the binary: it keeps serving when its socketcand client
//! goes away (the recorder reconnects after a bus error), and it listens on a
//! non-loopback address only with `--allow-remote`, saying who can then drive it. With
//! `--bus` it stands on a bus instead (here: a socketcand server in front of an
//! in-process bus): same frames, commands move it, and a bus that goes away ends it
//! with a clear error.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use recorder::bus::socketcand::{ClientConfig, SocketcandClient};
use recorder::{excavator_dbc, Bus, RoleCodecs, Roles};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

/// Frames received within `for_`.
fn count_frames(c: &mut SocketcandClient, for_: Duration) -> usize {
    let end = Instant::now() + for_;
    let mut n = 0;
    while Instant::now() < end {
        if c.recv(Duration::from_millis(20)).unwrap().is_some() {
            n += 1;
        }
    }
    n
}

#[test]
fn the_machine_keeps_serving_when_clients_come_and_go() {
    let mut child = excavlog()
        .args(["machine", "--listen", "127.0.0.1:0", "--duration", "8"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let addr = line
        .split_whitespace()
        .find(|w| w.starts_with("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    let codecs = RoleCodecs::new(&excavator_dbc().unwrap(), &Roles::default()).unwrap();
    let mut sent = 0u64;
    for session in 0..4 {
        let mut c = SocketcandClient::connect(addr.as_str(), "can0", ClientConfig::default())
            .unwrap_or_else(|e| panic!("session {session}: {e}"));
        // The gyro alone is 100 Hz.
        let n = count_frames(&mut c, Duration::from_millis(400));
        assert!(n >= 20, "session {session}: only {n} frames in 0.4 s");
        for k in 0..5u8 {
            let f = codecs.spool.encode(0.0, false, k).unwrap();
            c.send(&f).unwrap();
            sent += 1;
        }
        let _ = count_frames(&mut c, Duration::from_millis(50));
        assert!(child.try_wait().unwrap().is_none(), "the machine exited");
        if session == 2 {
            // A client that breaks off in the middle of the handshake.
            let mut raw = TcpStream::connect(addr.as_str()).unwrap();
            let mut hi = [0u8; 6];
            raw.read_exact(&mut hi).unwrap();
            raw.write_all(b"< open ca").unwrap();
        }
        // `c` drops here: the connection closes with frames still streaming.
    }
    let out = child.wait_with_output().unwrap();
    let mut rest = String::new();
    stdout.read_to_string(&mut rest).unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    // "machine stopped at … N commands taken, M rejected": every client's commands
    // reached the machine.
    let taken: u64 = rest
        .split(" commands taken")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no command count in {rest:?}"));
    assert_eq!(taken, sent, "{rest}");
}

fn machine(args: &[&str]) -> Output {
    excavlog()
        .arg("machine")
        .args(args)
        .args(["--duration", "0.3"])
        .output()
        .unwrap()
}

#[test]
fn a_non_loopback_address_needs_allow_remote() {
    for addr in ["0.0.0.0:0", "[::]:0", "10.255.0.1:0"] {
        let out = machine(&["--listen", addr]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{addr}: {stderr}");
        assert!(
            stderr.contains("--allow-remote") && stderr.contains("anyone on that network"),
            "{addr}: {stderr}"
        );
        assert!(!String::from_utf8_lossy(&out.stdout).contains("listening"));
    }
    let out = machine(&["--listen", "0.0.0.0:0", "--allow-remote"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning:")
            && stderr
                .contains("anyone on that network can connect and drive the simulated machine"),
        "{stderr}"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("listening on 0.0.0.0:"));
    for addr in ["127.0.0.1:0", "127.0.0.2:0", "localhost:0"] {
        let out = machine(&["--listen", addr]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{addr}: {stderr}");
        assert!(!stderr.contains("warning"), "{addr}: {stderr}");
    }
}

/// `excavlog machine --bus URL ...` started against a socketcand server of this process.
fn machine_on(
    server: &recorder::bus::socketcand::SocketcandServer,
    extra: &[&str],
) -> std::process::Child {
    let url = format!("socketcand://{}/can0", server.local_addr());
    excavlog()
        .args(["machine", "--bus", &url, "--enable-at", "0"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn on_a_bus_the_machine_sends_the_gyro_and_obeys_commands() {
    let server = recorder::bus::socketcand::SocketcandServer::bind("127.0.0.1:0").unwrap();
    let mut ep = server.endpoint();
    let child = machine_on(&server, &["--duration", "4"]);
    let codecs = RoleCodecs::new(&excavator_dbc().unwrap(), &Roles::default()).unwrap();
    // The gyro at 100 Hz, counters rolling, at rest before any command.
    let mut gyro = Vec::new();
    let end = Instant::now() + Duration::from_secs(1);
    while Instant::now() < end {
        if let Some(f) = ep.recv(Duration::from_millis(20)).unwrap() {
            if let Ok(g) = codecs.gyro.decode(&f) {
                gyro.push(g);
            }
        }
    }
    // The first frames may come before the client connected: count from the first.
    assert!(gyro.len() >= 60, "only {} gyro frames in 1 s", gyro.len());
    for w in gyro.windows(2) {
        assert_eq!(w[1].counter, (w[0].counter + 1) % 16, "{gyro:?}");
    }
    assert!(
        gyro.iter().all(|g| g.yaw_rate.abs() < 1e-3),
        "moving at rest"
    );
    // Spool commands every 10 ms: the swing turns.
    let mut peak: f64 = 0.0;
    for k in 0..150u32 {
        let f = codecs.spool.encode(0.6, true, (k % 16) as u8).unwrap();
        ep.send(&f).unwrap();
        let until = Instant::now() + Duration::from_millis(10);
        while let Some(f) = ep
            .recv(until.saturating_duration_since(Instant::now()))
            .unwrap()
        {
            if let Ok(g) = codecs.gyro.decode(&f) {
                peak = peak.max(g.yaw_rate.abs());
            }
        }
    }
    assert!(peak > 0.05, "the swing did not turn: peak |v| = {peak}");
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("simulated machine on socketcand://"),
        "{stdout}"
    );
    let taken: u64 = stdout
        .split(" commands taken")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no command count in {stdout:?}"));
    assert!(taken >= 100, "{taken} commands taken of 150: {stdout}");
    server.shutdown();
}

#[test]
fn on_a_bus_that_goes_away_the_machine_stops_with_a_clear_error() {
    let server = recorder::bus::socketcand::SocketcandServer::bind("127.0.0.1:0").unwrap();
    let mut ep = server.endpoint();
    let child = machine_on(&server, &["--duration", "20"]);
    // Wait until it stands on the bus, then take the bus away.
    let end = Instant::now() + Duration::from_secs(5);
    let mut seen = false;
    while Instant::now() < end && !seen {
        seen = ep.recv(Duration::from_millis(50)).unwrap().is_some();
    }
    assert!(seen, "no frame from the machine");
    let t0 = Instant::now();
    server.shutdown();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "took {:?} to stop",
        t0.elapsed()
    );
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("error:") && !stderr.contains("panicked"),
        "{stderr}"
    );
}

#[test]
fn bus_and_listen_do_not_mix_and_sim_is_not_a_bus_for_it() {
    let o = machine(&["--bus", "socketcan://vcan0", "--listen", "127.0.0.1:0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot be used with"));
    let o = machine(&["--bus", "sim://x"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not on sim://"));
    // No such interface: named, exit 2, no panic (with or without AF_CAN here).
    let o = machine(&["--bus", "socketcan://exl-none0"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("exl-none0") && !e.contains("panicked"), "{e}");
}
