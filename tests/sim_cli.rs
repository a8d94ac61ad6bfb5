//! End-to-end tests of `excavlog sim` and `excavlog score` through the binary.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::Path;
use std::process::Command;

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

fn score_json(files: &[&Path]) -> serde_json::Value {
    let out = excavlog()
        .arg("score")
        .args(files)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn sim_then_score_gives_the_check_value_with_exact_keys() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ref.mcap");
    let out = excavlog()
        .args([
            "sim",
            "--pose",
            "extended",
            "--setting",
            "B",
            "--td-hat",
            "0.3",
            "--out",
        ])
        .arg(&log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(log.exists());
    assert!(!dir.path().join("ref.mcap.partial").exists());
    let v = score_json(&[&log]);
    let arr = v.as_array().unwrap();
    assert_eq!(arr.len(), 1);
    let o = arr[0].as_object().unwrap();
    let mut keys: Vec<&str> = o.keys().map(String::as_str).collect();
    keys.sort_unstable();
    let mut want = vec![
        "file",
        "segment",
        "p_d",
        "t_reach",
        "t_sliding",
        "sigma_rms",
        "sigma_max",
        "penetration",
        "final_error",
        "settle_time",
        "overshoot",
        "u_tv",
        "u_sign_changes",
        "pred_rmse",
    ];
    want.sort_unstable();
    assert_eq!(keys, want);
    assert_eq!(o["t_reach"].as_f64().unwrap(), 1.59);
    assert!((o["sigma_rms"].as_f64().unwrap() - 0.011806).abs() < 1e-6);
    assert!((o["final_error"].as_f64().unwrap() - 9.08e-4).abs() < 1e-6);
    assert!((o["u_tv"].as_f64().unwrap() - 1.2349).abs() < 1e-4);
    assert_eq!(o["u_sign_changes"].as_u64(), Some(0));
}

#[test]
fn flags_override_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("s.toml");
    std::fs::write(
        &cfg,
        "pose = \"flexed\"\nsetting = \"A\"\ntd_hat = 0.2\nduration = 4.0\n\
         [[setpoints]]\nt = 0.0\np_d = 0.5\n[[setpoints]]\nt = 2.0\np_d = -0.2\n",
    )
    .unwrap();
    let log = dir.path().join("a.mcap");
    let st = excavlog()
        .args(["sim", "--config"])
        .arg(&cfg)
        .args(["--duration", "3", "--out"])
        .arg(&log)
        .status()
        .unwrap();
    assert!(st.success());
    let v = score_json(&[&log]);
    let arr = v.as_array().unwrap();
    // Two set-point segments, the second one negative.
    assert_eq!(arr.len(), 2);
    assert_eq!(arr[1]["p_d"].as_f64(), Some(-0.2));
    assert_eq!(arr[1]["segment"].as_u64(), Some(1));
}

#[test]
fn bad_input_is_named_and_exits_2() {
    let dir = tempfile::tempdir().unwrap();
    let out_file = dir.path().join("x.mcap");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--td-hat".into(), "-0.1".into()], "td_hat"),
        (vec!["--h".into(), "0".into()], "`h`"),
        (vec!["--duration".into(), "nan".into()], "duration"),
        (vec!["--controller".into(), "pid@3".into()], "pid@3"),
        (vec!["--controller".into(), "smc@1,m_c=-5".into()], "m_c"),
    ];
    for (args, needle) in cases {
        let out = excavlog()
            .arg("sim")
            .args(&args)
            .arg("--out")
            .arg(&out_file)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!out_file.exists(), "{args:?} left an output");
    }
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[plant.actuator]\nrho = -850.0\n").unwrap();
    let out = excavlog()
        .args(["sim", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out_file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("rho"));

    // score: a non-MCAP file is named, the good one still scored, exit 2.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let good = dir.path().join("good.mcap");
    assert!(excavlog()
        .args(["sim", "--td-hat", "0.3", "--duration", "2", "--out"])
        .arg(&good)
        .status()
        .unwrap()
        .success());
    let out = excavlog()
        .arg("score")
        .arg(&junk)
        .arg(&good)
        .arg("--json")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("junk.mcap"));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 1);
}

#[test]
fn settings_study_writes_the_whole_grid() {
    let dir = tempfile::tempdir().unwrap();
    let out = excavlog()
        .args(["sim", "--study", "settings", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let logs = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "mcap")
        })
        .count();
    assert_eq!(logs, 48);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("scores.json")).unwrap())
            .unwrap();
    assert_eq!(summary.as_array().unwrap().len(), 48);
}

/// `score` and `identify` print through the one stdout helper: a reader that went away
/// (`| head -1`) ends the command quietly with its own exit code, a full disk
/// (`>/dev/full`) is an error with a message and exit 2; never a panic (exit 101).
#[test]
fn a_closed_or_full_stdout_is_never_a_panic() {
    let log = Path::new(env!("CARGO_MANIFEST_DIR")).join("logs/flexed-B-multi.mcap");
    let log = log.to_str().unwrap();
    let cases: [&[&str]; 5] = [
        &["score", log, "--json"],
        &["score", log],
        &["identify", log, "--json"],
        &["identify", log],
        &["replay", "check", log, "--json"],
    ];
    for args in cases {
        // The pipe is closed before the command writes anything.
        let mut child = excavlog()
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{args:?} | closed: {err}");
        assert_ne!(o.status.code(), Some(101), "{args:?} | closed: {err}");
        {
            assert!(
                matches!(o.status.code(), Some(0 | 3)),
                "{args:?} | closed: {:?} {err}",
                o.status
            );
        }

        if !Path::new("/dev/full").exists() {
            continue;
        }
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let o = excavlog().args(args).stdout(full).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{args:?} >/dev/full: {err}");
        {
            assert_eq!(o.status.code(), Some(2), "{args:?} >/dev/full: {err}");
            assert!(err.contains("writing to stdout"), "{args:?}: {err}");
        }
    }
}
