//! `excavlog machine` through the binary: it keeps serving when its socketcand client
//! goes away (the recorder reconnects after a bus error), and it listens on a
//! non-loopback address only with `--allow-remote`, saying who can then drive it.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use recorder::socketcand::{ClientConfig, SocketcandClient};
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
