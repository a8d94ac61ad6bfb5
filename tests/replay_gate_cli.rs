//! `excavlog replay ci` fails closed, through the binary, on copies of `logs/` with one
//! thing changed (issue 13): `--bless` refuses errors, a short `params_hash` is an error
//! naming the key (never a panic), a closed stdout ends quietly with the reports written,
//! and the JUnit XML parses whatever the labels hold.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

fn run(args: &[&str]) -> Output {
    excavlog().args(args).output().unwrap()
}

fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A copy of the golden logs and their manifest.
fn golden_copy() -> Option<(tempfile::TempDir, PathBuf)> {
    let logs = Path::new(env!("CARGO_MANIFEST_DIR")).join("logs");
    if !logs.join("manifest.toml").exists() {
        eprintln!("no logs/manifest.toml: skipped");
        return None;
    }
    let dir = tempfile::tempdir().unwrap();
    let g = dir.path().join("logs");
    std::fs::create_dir_all(&g).unwrap();
    for e in std::fs::read_dir(&logs).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".mcap") || name.ends_with(".plant.toml") || name == "manifest.toml" {
            std::fs::copy(e.path(), g.join(&name)).unwrap();
        }
    }
    Some((dir, g))
}

/// Rewrites a log with `edit` applied to its metadata (ticks, plant states, faults kept).
fn with_metadata(src: &Path, dst: &Path, edit: impl Fn(&str, &str) -> String) {
    let log = schema::Log::open(src).unwrap();
    let mut meta = schema::RunMetadata::new();
    for (k, v) in log.metadata() {
        if k != schema::keys::SCHEMA_VERSION {
            meta.set(k.clone(), edit(k, v));
        }
    }
    let mut w = schema::LogWriter::create(dst, &meta).unwrap();
    for (ns, t) in log.setpoints() {
        w.write_setpoint(*ns, t).unwrap();
    }
    for (ns, t) in log.ticks() {
        w.write_tick(*ns, t).unwrap();
    }
    for (ns, p) in log.plant_states() {
        w.write_plant_state(*ns, p).unwrap();
    }
    for (ns, f) in log.faults() {
        w.write_fault(*ns, f).unwrap();
    }
    w.finish().unwrap();
}

/// Whether `path` is well-formed XML to Python's parser (`None`: no python3 here).
fn python_parses_xml(path: &Path) -> Option<Result<(), String>> {
    let o = Command::new("python3")
        .args([
            "-c",
            "import sys, xml.dom.minidom; xml.dom.minidom.parse(sys.argv[1])",
        ])
        .arg(path)
        .output()
        .ok()?;
    Some(if o.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&o.stderr).into_owned())
    })
}

#[test]
fn bless_refuses_a_garbage_and_a_truncated_golden_log() {
    let Some((_d, g)) = golden_copy() else { return };
    let manifest = std::fs::read(g.join("manifest.toml")).unwrap();
    std::fs::write(
        g.join("extended-A-td300.mcap"),
        b"garbage, not an MCAP file",
    )
    .unwrap();
    let b = g.join("flexed-B-td150.mcap");
    let bytes = std::fs::read(&b).unwrap();
    std::fs::write(&b, &bytes[..bytes.len() / 3]).unwrap();
    let o = run(&["replay", "ci", s(&g)]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("2 errors"), "{}", text(&o));
    for bless in [vec!["--bless"], vec!["--bless", "--accept-regressions"]] {
        let mut args = vec!["replay", "ci", s(&g)];
        args.extend(bless);
        let o = run(&args);
        let t = text(&o);
        assert_eq!(code(&o), 2, "{t}");
        assert!(
            t.contains("--bless refused")
                && t.contains("extended-A-td300.mcap")
                && t.contains("flexed-B-td150.mcap"),
            "{t}"
        );
        assert_eq!(std::fs::read(g.join("manifest.toml")).unwrap(), manifest);
    }
}

#[test]
fn a_short_params_hash_is_an_error_naming_the_key_never_a_panic() {
    let Some((d, g)) = golden_copy() else { return };
    let log = g.join("sim-extended-B-td300.mcap");
    let tmp = d.path().join("tmp.mcap");
    with_metadata(&log, &tmp, |k, v| {
        if k == schema::keys::CONTROLLER {
            let mut j: serde_json::Value = serde_json::from_str(v).unwrap();
            j["params_hash"] = "ab".into();
            j.to_string()
        } else {
            v.to_string()
        }
    });
    std::fs::rename(&tmp, &log).unwrap();
    let out = d.path().join("out");
    for args in [
        vec!["replay", "check", s(&log)],
        vec!["replay", "sim", s(&log), "--out", s(&out), "--json"],
        vec!["replay", "sweep", s(&log), "--grid", "td_hat=0.2,0.3"],
        vec!["score", s(&log)],
    ] {
        let o = run(&args);
        assert_eq!(code(&o), 2, "{args:?}: {}", text(&o));
        assert!(
            text(&o).contains("`controller`") && !text(&o).contains("panicked"),
            "{args:?}: {}",
            text(&o)
        );
    }
    let junit = d.path().join("junit.xml");
    let o = run(&["replay", "ci", s(&g), "--junit", s(&junit)]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
    let x = std::fs::read_to_string(&junit).unwrap();
    assert!(
        x.contains("<error") && x.contains("sim-extended-B-td300"),
        "{x}"
    );
}

#[test]
fn a_closed_stdout_ends_quietly_with_the_reports_written() {
    let Some((d, g)) = golden_copy() else { return };
    let md = d.path().join("report.md");
    let junit = d.path().join("junit.xml");
    let mut child = excavlog()
        .args([
            "replay",
            "ci",
            s(&g),
            "--markdown",
            s(&md),
            "--junit",
            s(&junit),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before anything is written, as `| head -0` would.
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
    assert!(std::fs::read_to_string(&md)
        .unwrap()
        .contains("# Replay CI: passed"));
    assert!(std::fs::read_to_string(&junit)
        .unwrap()
        .contains("</testsuites>"));

    let log = g.join("sim-extended-B-td300.mcap");
    for args in [
        vec!["replay", "check", s(&log)],
        vec!["replay", "sweep", s(&log), "--grid", "td_hat=0.2,0.3"],
    ] {
        let mut child = excavlog()
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        assert_eq!(code(&o), 0, "{args:?}: {}", text(&o));
    }
}

#[test]
fn junit_is_valid_xml_whatever_the_labels_hold() {
    let Some((d, g)) = golden_copy() else { return };
    let variants = d.path().join("v.toml");
    std::fs::write(
        &variants,
        "[[variant]]\nlabel = \"odd \\uFFFF\\uFFFE\\u0001<&>\\\"' é 😀\"\ncontroller = \"smc@1\"\nparams = { td_hat = 0.45 }\n",
    )
    .unwrap();
    let junit = d.path().join("junit.xml");
    let o = run(&[
        "replay",
        "ci",
        s(&g),
        "--controller-file",
        s(&variants),
        "--junit",
        s(&junit),
    ]);
    assert!(code(&o) == 0 || code(&o) == 1, "{}", text(&o));
    let x = std::fs::read_to_string(&junit).unwrap();
    assert!(x.contains("candidate odd"), "{x}");
    for c in x.chars() {
        let u = c as u32;
        assert!(
            matches!(u, 0x9 | 0xA | 0xD | 0x20..=0xD7FF | 0xE000..=0xFFFD | 0x10000..=0x10FFFF),
            "U+{u:04X} is not an XML character"
        );
    }
    match python_parses_xml(&junit) {
        Some(r) => r.unwrap(),
        None => eprintln!("no python3: the XML parser check is skipped"),
    }
}

/// The manifest of `g` with `from` replaced by `to` once (asserting it was there).
fn edit_manifest(g: &Path, from: &str, to: &str) {
    let m = std::fs::read_to_string(g.join("manifest.toml")).unwrap();
    assert!(m.contains(from), "{from}");
    std::fs::write(g.join("manifest.toml"), m.replacen(from, to, 1)).unwrap();
}

#[test]
fn an_undefined_score_of_a_reaching_segment_is_a_manifest_error() {
    // Segment 1 of extended-A-td300 reaches the band (t_reach = 1.86): its sigma_rms
    // cannot be undefined. It used to pass as "expected undefined, now 0.0724 (improved)".
    let Some((_d, g)) = golden_copy() else { return };
    edit_manifest(
        &g,
        "sigma_rms = 0.07243947177245291",
        "sigma_rms = \"undefined\"",
    );
    let o = run(&["replay", "ci", s(&g)]);
    let t = text(&o);
    assert_eq!(code(&o), 2, "{t}");
    assert!(
        t.contains("extended-A-td300.mcap")
            && t.contains("recorded segment 1")
            && t.contains("sigma_rms")
            && !t.contains("(improved)"),
        "{t}"
    );
}

#[test]
fn tolerances_beyond_their_bounds_and_a_float_version_are_refused() {
    let Some((_d, g)) = golden_copy() else { return };
    let orig = std::fs::read_to_string(g.join("manifest.toml")).unwrap();
    for (from, to, needle) in [
        ("rel = 0.01\n", "rel = 1e308\n", "rel = 1e308"),
        (
            "open_loop_tol = 0.0\n",
            "open_loop_tol = 1e308\n",
            "open_loop_tol = 1e308",
        ),
        (
            "[tolerance.keys.t_reach]\nabs = 0.02",
            "[tolerance.keys.t_reach]\nabs = 1e300",
            "keys.t_reach.abs = 1e300",
        ),
        ("version = 2\n", "version = 2.0\n", "must be an integer"),
    ] {
        std::fs::write(g.join("manifest.toml"), &orig).unwrap();
        edit_manifest(&g, from, to);
        let o = run(&["replay", "ci", s(&g)]);
        let t = text(&o);
        assert_eq!(code(&o), 2, "{to}: {t}");
        assert!(t.contains(needle) && !t.contains("missing"), "{to}: {t}");
        assert!(!t.contains("0000000000"), "{to}: {t}");
    }
}
