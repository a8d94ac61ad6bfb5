//! A socketcand server with an in-process echo node and an optional simulated
//! gyro, for interoperability tests (python-can, `tests/python/`).
//!
//! ```text
//! cargo run --release -p recorder --example socketcand_echo -- \
//!     [--bind 127.0.0.1:0] [--gyro-hz 100] [--max-seconds 60] [--stream-delay-ms 50]
//! ```
//!
//! Prints `LISTENING HOST:PORT` on stdout once the server accepts clients.
//! Every frame a client sends reaches the other clients, and the echo node
//! answers it with the same data on identifier `id + 1` (wrapping within 11
//! or 29 bits). With `--gyro-hz N` it also sends `SwingGyro` frames of the
//! built-in DBC (yaw rate `0.5 sin(t)` rad/s, rolling counter, CRC) N times a
//! second. Stops when stdin closes or after `--max-seconds`, then prints the
//! server's counters on stderr.
#![allow(
    clippy::disallowed_methods,
    clippy::disallowed_macros,
    reason = "tests, benches and examples drive the recorder from outside its control loop"
)]

use std::io::{BufRead, Write};
use std::time::{Duration, Instant};

use recorder::bus::socketcand::{ServerConfig, SocketcandServer};
use recorder::integrity::RollingCounter;
use recorder::{Bus, Frame, Hub, RoleCodecs, Roles};

struct Args {
    bind: String,
    gyro_hz: f64,
    max_seconds: f64,
    stream_delay_ms: u64,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        bind: "127.0.0.1:0".into(),
        gyro_hz: 0.0,
        max_seconds: 60.0,
        stream_delay_ms: 50,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--bind" => a.bind = val()?,
            "--gyro-hz" => a.gyro_hz = val()?.parse().map_err(|e| format!("--gyro-hz: {e}"))?,
            "--max-seconds" => {
                a.max_seconds = val()?.parse().map_err(|e| format!("--max-seconds: {e}"))?
            }
            "--stream-delay-ms" => {
                a.stream_delay_ms = val()?
                    .parse()
                    .map_err(|e| format!("--stream-delay-ms: {e}"))?
            }
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if !(a.gyro_hz >= 0.0 && a.gyro_hz <= 10_000.0) {
        return Err("--gyro-hz must be in 0..=10000".into());
    }
    if !(a.max_seconds > 0.0 && a.max_seconds <= 3600.0) {
        return Err("--max-seconds must be in (0, 3600]".into());
    }
    Ok(a)
}

fn echo_of(f: &Frame) -> Option<Frame> {
    if f.is_remote() || f.is_error() || f.is_fd() {
        return None;
    }
    let mask = if f.is_extended() { 0x1FFF_FFFF } else { 0x7FF };
    Frame::new((f.id() + 1) & mask, f.is_extended(), f.data()).ok()
}

fn run() -> Result<(), String> {
    let args = parse_args()?;
    let dbc = recorder::excavator_dbc().map_err(|e| e.to_string())?;
    let roles = RoleCodecs::new(&dbc, &Roles::default()).map_err(|e| e.to_string())?;
    let hub = Hub::default();
    let config = ServerConfig {
        stream_delay: Duration::from_millis(args.stream_delay_ms),
        ..ServerConfig::default()
    };
    let server = SocketcandServer::bind_with(args.bind.as_str(), config, hub.clone())
        .map_err(|e| e.to_string())?;
    let mut node = hub.endpoint();
    let stop = server.shutdown_handle();
    {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("stdin-watch".into())
            .spawn(move || {
                let stdin = std::io::stdin();
                let mut line = String::new();
                while matches!(stdin.lock().read_line(&mut line), Ok(n) if n > 0) {
                    line.clear();
                }
                stop.shutdown();
            })
            .map_err(|e| e.to_string())?;
    }
    println!("LISTENING {}", server.local_addr());
    std::io::stdout().flush().map_err(|e| e.to_string())?;

    let start = Instant::now();
    let end = start + Duration::from_secs_f64(args.max_seconds);
    let period = (args.gyro_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / args.gyro_hz));
    let mut next_gyro = start;
    let mut counter = RollingCounter::new(roles.gyro.counter_bits());
    while !stop.is_shutdown() && Instant::now() < end {
        let wait = match period {
            Some(_) => next_gyro
                .saturating_duration_since(Instant::now())
                .min(Duration::from_millis(5)),
            None => Duration::from_millis(5),
        };
        if let Some(f) = node.recv(wait).map_err(|e| e.to_string())? {
            if let Some(reply) = echo_of(&f) {
                node.send(&reply).map_err(|e| e.to_string())?;
            }
        }
        if let Some(p) = period {
            if Instant::now() >= next_gyro {
                let t = start.elapsed().as_secs_f64();
                let g = roles
                    .gyro
                    .encode(0.5 * t.sin(), 0, counter.next_value())
                    .map_err(|e| e.to_string())?;
                node.send(&g).map_err(|e| e.to_string())?;
                next_gyro += p;
            }
        }
    }
    let stats = server.stats();
    server.shutdown();
    eprintln!("socketcand_echo: stopped; {stats:?}");
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("socketcand_echo: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
