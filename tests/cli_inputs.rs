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
