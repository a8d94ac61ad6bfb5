//! `excavlog identify` through the binary: exit 3 when the deadtime is not identifiable
//! from a log, 0 when it is, and every number of its command line checked (exit 2).

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

/// A simulated 6 s log of a set-point step of `step_deg` with gyro noise `noise` rad/s,
/// written by `excavlog sim --config`.
fn sim_log(dir: &Path, name: &str, step_deg: f64, noise: f64) -> PathBuf {
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "name = \"{name}\"\nduration = 6.0\nseed = 11\n\
             [[setpoints]]\nt = 0.0\np_d = {}\n\
             [plant.realism]\ngyro_noise_std = {noise:e}\n",
            step_deg.to_radians()
        ),
    )
    .unwrap();
    let out = dir.join(format!("{name}.mcap"));
    let o = excavlog()
        .args(["sim", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn identify(file: &Path, extra: &[&str]) -> Output {
    excavlog()
        .arg("identify")
        .arg(file)
        .args(["--json", "--fit", "td,bias"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn exit_3_when_not_identifiable_0_when_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let small = sim_log(dir.path(), "small", 0.0, 2e-3);
    let clean = sim_log(dir.path(), "clean", 5.0, 0.0);

    let o = identify(&small, &[]);
    assert_eq!(o.status.code(), Some(3), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("not identifiable"), "{err}");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["identifiable"], false, "{j}");
    assert!(j["td_hat_suggested"].is_null(), "{j}");

    let o = identify(&clean, &[]);
    assert_eq!(o.status.code(), Some(0), "{o:?}");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["identifiable"], true, "{j}");
    assert!(
        (j["td_estimate"].as_f64().unwrap() - 0.3).abs() < 1e-3,
        "{j}"
    );
}

#[test]
fn every_number_of_the_command_line_is_checked() {
    let dir = tempfile::tempdir().unwrap();
    let clean = sim_log(dir.path(), "clean", 5.0, 0.0);
    for (flag, value, says) in [
        ("--max-delay", "1e300", "delays up to 1e300 s"),
        ("--max-delay", "NaN", "--max-delay"),
        ("--max-delay", "-1", "--max-delay"),
        ("--level", "1.0", "--level"),
        ("--level", "NaN", "--level"),
        ("--max-half-width", "0", "--max-half-width"),
        ("--fit", "bias", "--fit"),
        ("--fit", "td,td", "--fit"),
        ("--fit", "td,nope", "--fit"),
    ] {
        let o = excavlog()
            .arg("identify")
            .arg(&clean)
            .args([&format!("{flag}={value}")])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag}={value} accepted: {err}");
        assert!(err.contains(says), "{flag}={value}: {err}");
        assert!(o.stdout.is_empty(), "{flag}={value} printed a result");
    }
}
