//! Helpers shared by the CLI tests: the release binary, and a command's output checked
//! for success (0) or a clear error (2).

#![allow(dead_code)] // not every test binary uses every helper
#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test.
pub fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

/// `o`, asserted to have succeeded (its stdout and stderr shown if not).
pub fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The stderr of `o`, asserted to have exited 2 (an error).
pub fn fails(o: Output) -> String {
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The stdout of a successful `o`, as JSON.
pub fn json(o: Output) -> serde_json::Value {
    serde_json::from_slice(&ok(o).stdout).unwrap()
}

/// `excavlog sim EXTRA... --out DIR/NAME.mcap`; returns the log's path.
pub fn sim(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(format!("{name}.mcap"));
    ok(excavlog()
        .arg("sim")
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    out
}

/// Every file under `dir` (relative path → bytes).
pub fn tree(dir: &std::path::Path) -> std::collections::BTreeMap<std::path::PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// `excavlog merge DIRS... --out OUT`.
pub fn merge(dirs: &[&std::path::Path], out: &std::path::Path) -> Output {
    excavlog()
        .arg("merge")
        .args(dirs)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}
