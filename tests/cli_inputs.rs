//! The command lines against inputs an adversary chose (issue 8's review): an output that
//! is the input, names that cannot become files, errors that name the flag or file.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::Path;
use std::process::{Command, Output};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exit 2, the error line naming each of `says`.
fn refused(o: &Output, says: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    for s in says {
        assert!(e.contains(s), "`{s}` not in: {e}");
    }
}

#[test]
fn an_output_that_is_the_input_is_refused_and_the_input_kept() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let candump = d.join("in.log");
    std::fs::write(&candump, "(1.000000) can0 123#1122\n").unwrap();
    let hard = d.join("hard.log");
    std::fs::hard_link(&candump, &hard).unwrap();
    let sym = d.join("sym.log");
    std::os::unix::fs::symlink(&candump, &sym).unwrap();
    for out in [&candump, &hard, &sym] {
        let o = excavlog()
            .arg("import-candump")
            .arg(&candump)
            .arg(out)
            .output()
            .unwrap();
        refused(&o, &["would overwrite its own input"]);
    }
    assert_eq!(
        std::fs::read_to_string(&candump).unwrap(),
        "(1.000000) can0 123#1122\n"
    );

    let log = d.join("frames.mcap");
    let o = excavlog()
        .arg("import-candump")
        .arg(&candump)
        .arg(&log)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read(&log).unwrap();
    let o = excavlog()
        .arg("export-candump")
        .arg(&log)
        .arg(&log)
        .output()
        .unwrap();
    refused(&o, &["export-candump would overwrite its own input"]);
    let o = excavlog()
        .arg("view")
        .arg(&log)
        .arg("--save")
        .arg(&log)
        .output()
        .unwrap();
    refused(&o, &["would overwrite its own input"]);
    assert_eq!(std::fs::read(&log).unwrap(), before);
    assert!(!Path::new(&format!("{}.partial", log.display())).exists());
}

/// A `trial_id` that cannot name a file is refused before anything runs: the recorder once
/// drove a whole trial whose every log file failed to open ("File name too long").
#[test]
fn a_trial_id_that_cannot_name_a_file_is_refused_before_the_trial() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let long = "a".repeat(300);
    for (k, id) in [long.as_str(), ".hidden", "../escape", "a\tb", ""]
        .iter()
        .enumerate()
    {
        let cfg = d.join(format!("t{k}.toml"));
        std::fs::write(&cfg, format!("trial_id = {id:?}\n")).unwrap();
        let out = d.join(format!("out{k}"));
        let o = excavlog()
            .args([
                "record",
                "--bus",
                "sim",
                "--fast",
                "--duration",
                "1",
                "--config",
            ])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        refused(&o, &["trial_id", &format!("t{k}.toml"), "file name stem"]);
        assert!(
            !out.exists() || std::fs::read_dir(&out).unwrap().next().is_none(),
            "{id:?}: something was written"
        );
    }
}

#[test]
fn errors_name_the_flag_or_the_config_field() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = excavlog()
        .args([
            "record",
            "--bus",
            "sim",
            "--fast",
            "--duration",
            "1",
            "--inject",
            "smoke@1",
            "--out",
        ])
        .arg(d.join("a"))
        .output()
        .unwrap();
    refused(
        &o,
        &["--inject: injection `smoke@1`", "unknown kind `smoke`"],
    );
    let cfg = d.join("empty-allow.toml");
    std::fs::write(&cfg, "allowed_tx = []\n").unwrap();
    let o = excavlog()
        .args([
            "record",
            "--bus",
            "sim",
            "--fast",
            "--duration",
            "1",
            "--config",
        ])
        .arg(&cfg)
        .arg("--out")
        .arg(d.join("b"))
        .output()
        .unwrap();
    refused(&o, &["`allowed_tx`", "spool command 0x200"]);
    let o = excavlog()
        .args(["sim", "--controller", "smc@2", "--out"])
        .arg(d.join("c.mcap"))
        .output()
        .unwrap();
    refused(&o, &["--controller smc@2", "unknown controller"]);
    let o = excavlog()
        .args([
            "record",
            "--bus",
            "socketcand://127.0.0.1:1/can0",
            "--duration",
            "1",
            "--out",
        ])
        .arg(d.join("d"))
        .output()
        .unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    // The OS error once, not twice.
    let refusedx = "Connection refused";
    assert_eq!(e.matches(refusedx).count(), 1, "{e}");
}

/// An operator who holds Enable from power-up never arms the recorder (SPEC §8.1: a rising
/// edge arms); the summary says so instead of ending as if a trial had run.
#[test]
fn an_enable_held_from_the_start_is_reported_as_never_engaged() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = d.join("held.toml");
    std::fs::write(&cfg, "[sim]\nenable_at = 0.0\n").unwrap();
    let record = |cfg: Option<&Path>, out: &str| -> String {
        let mut c = excavlog();
        c.args(["record", "--bus", "sim", "--fast", "--duration", "3"]);
        if let Some(cfg) = cfg {
            c.arg("--config").arg(cfg);
        }
        let o = c.arg("--out").arg(d.join(out)).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    assert!(record(Some(&cfg), "held").contains("never engaged"));
    assert!(!record(None, "edge").contains("never engaged"));
}
