//! End-to-end range checks of every command line and config number of `record`,
//! `machine` and `sim` through the binary (issue 11, defect 8): an out-of-range value
//! exits 2 with the field named, in bounded time, and nothing panics (exit 101).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers: a panic is how a test fails

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs `excavlog ARGS` with a deadline; returns (exit code, stderr).
fn run(args: &[&str]) -> (i32, String) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_excavlog"))
        .args(args)
        .current_dir(dir.path())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("excavlog {args:?} did not finish in 30 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    (status.code().unwrap_or(-1), err)
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

/// Exit 2, the needle in stderr, no panic.
fn refused(args: &[&str], needle: &str) {
    let (code, err) = run(args);
    assert_ne!(code, 101, "excavlog {args:?} panicked: {err}");
    assert!(!err.contains("panicked"), "excavlog {args:?}: {err}");
    assert_eq!(code, 2, "excavlog {args:?}: exit {code}: {err}");
    assert!(
        err.contains(needle),
        "excavlog {args:?}: {needle:?} not in {err}"
    );
}

#[test]
fn record_refuses_bad_durations_and_configs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    for d in ["1e300", "-1", "0", "nan", "inf", "2592001"] {
        refused(
            &[
                "record",
                "--bus",
                "sim",
                "--fast",
                "--duration",
                d,
                "--out",
                out,
            ],
            "--duration",
        );
    }
    refused(
        &[
            "record",
            "--bus",
            "sim",
            "--fast",
            "--duration",
            "1",
            "--inject",
            "gyro-dropout@1e300",
            "--out",
            out,
        ],
        "--inject gyro-dropout@1e300",
    );
    let configs = [
        (
            "[log]\nqueue = 100000000000\n",
            "[log] queue = 100000000000",
        ),
        ("[log]\nqueue = 1e11\n", "queue = 1e11"),
        ("[log]\nchunk_s = 0\n", "[log] chunk_s = 0"),
        ("[log]\nrotate_s = 1e300\n", "[log] rotate_s"),
        ("[controller_params]\nt = 1e-12\n", "[controller_params] t"),
        ("[controller_params]\nt = 0\n", "[controller_params] t = 0"),
        ("controller = \"smc@1,t=1e-12\"\n", "override t"),
        ("[model]\nperiod = 1e-12\n", "`period`"),
        (
            "[safety]\nstale_periods = 1000000\n",
            "[safety] stale_periods = 1000000",
        ),
        (
            "[safety]\noperator_timeout_periods = 0\n",
            "operator_timeout_periods = 0",
        ),
        ("[sim]\nenable_at = -1\n", "[sim] enable_at = -1"),
    ];
    for (i, (text, needle)) in configs.iter().enumerate() {
        let cfg = write(dir.path(), &format!("t{i}.toml"), text);
        refused(
            &[
                "record",
                "--bus",
                "sim",
                "--fast",
                "--duration",
                "0.05",
                "--config",
                &cfg,
                "--out",
                out,
            ],
            needle,
        );
        // The file is named too.
        refused(
            &[
                "record",
                "--bus",
                "sim",
                "--fast",
                "--duration",
                "0.05",
                "--config",
                &cfg,
                "--out",
                out,
            ],
            &format!("t{i}.toml"),
        );
    }
}

#[test]
fn record_at_the_range_edges_runs() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(
        dir.path(),
        "edge.toml",
        "[controller_params]\nt = 0.001\n[log]\nqueue = 16\nchunk_s = 0.01\nrotate_mb = 1\n\
         [safety]\nstale_periods = 10\noperator_timeout_periods = 50\n",
    );
    let out = dir.path().join("out");
    let (code, err) = run(&[
        "record",
        "--bus",
        "sim",
        "--fast",
        "--duration",
        "0.05",
        "--config",
        &cfg,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn machine_refuses_bad_numbers() {
    let m = |flag: &'static str, v: &'static str| {
        refused(&["machine", "--listen", "127.0.0.1:0", flag, v], flag);
    };
    for d in ["-1", "1e30", "0", "nan", "inf"] {
        m("--duration", d);
    }
    m("--plant-td", "1e300");
    m("--plant-td", "-0.1");
    m("--pd-deg", "1e300");
    m("--gyro-noise", "nan");
    m("--gyro-noise", "-1");
    m("--gyro-bias", "1e300");
    m("--external-torque", "inf");
    m("--enable-at", "-1");
    m("--enable-at", "1e300");
    refused(
        &[
            "machine",
            "--listen",
            "127.0.0.1:0",
            "--inject",
            "nan@1:1e300",
        ],
        "--inject nan@1:1e300",
    );
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "m.toml", "[model]\nperiod = 0\n");
    refused(
        &["machine", "--listen", "127.0.0.1:0", "--config", &cfg],
        "`period`",
    );
}

#[test]
fn sim_refuses_bad_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    let out = out.to_str().unwrap();
    let s = |flag: &'static str, v: &'static str| {
        refused(&["sim", flag, v, "--out", out], flag);
    };
    for d in ["1e300", "-1", "0", "nan", "2592001"] {
        s("--duration", d);
    }
    s("--td-hat", "-1");
    s("--td-hat", "1e300");
    s("--h", "0");
    s("--h", "nan");
    s("--pd-deg", "inf");
    s("--plant-td", "1e300");
    s("--trials", "100000000000");
    s("--trials", "0");
    // 30 days is within --duration's range, but far more than a million ticks.
    refused(
        &["sim", "--duration", "2592000", "--out", out],
        "`duration`",
    );
    for (text, needle) in [
        ("period = 0\n", "`period`"),
        ("period = 1e-12\n", "`period`"),
        ("duration = 1e300\n", "`duration`"),
        ("[plant]\nstep = 1e-300\n", "`step`"),
        (
            "[plant.realism]\ngyro_noise_std = 1e300\n",
            "`gyro_noise_std`",
        ),
        ("controller = \"smc@1,t=0\"\n", "override t"),
    ] {
        let cfg = write(dir.path(), "s.toml", text);
        refused(&["sim", "--config", &cfg, "--out", out], needle);
    }
}
