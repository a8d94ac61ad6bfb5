//! Unit tests of the gate: comparisons, tolerances, the manifest's checks, XML escaping.

#![allow(clippy::unwrap_used)] // Tests: a failed unwrap is a failed test.

use super::evaluate::compare_scores;
use super::report::{xml_char, xml_escape};
use super::*;
use scores::SegmentScores;
use std::collections::BTreeMap;

fn seg(sigma_rms: Option<f64>) -> SegmentScores {
    SegmentScores {
        segment: 0,
        p_d: 1.0,
        hold: false,
        t_reach: Some(1.5),
        t_sliding: Some(1.6),
        sigma_rms,
        sigma_max: Some(0.02),
        penetration: Some(0.001),
        final_error: 1e-3,
        settle_time: Some(3.0),
        overshoot: 0.0,
        u_tv: 1.2,
        u_sign_changes: 3,
        pred_rmse: Some(1e-3),
    }
}

#[test]
fn regressions_only_when_worse() {
    let m = Manifest::default();
    let e = Entry::new("x.mcap", String::new());
    let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(Some(0.01005))]);
    assert!(!fail && d.is_empty(), "{d:?}");
    let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(Some(0.0102))]);
    assert!(
        fail && d[0].contains("sigma_rms") && d[0].contains("regressed"),
        "{d:?}"
    );
    let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(Some(0.009))]);
    assert!(!fail && d[0].contains("improved"), "{d:?}");
    let (fail, d) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[seg(None)]);
    assert!(fail && d[0].contains("undefined"), "{d:?}");
    let mut other = seg(Some(0.01));
    other.p_d = 1.1;
    let (fail, _) = compare_scores(&m, &e, "cl", &[seg(Some(0.01))], &[other]);
    assert!(fail);
    let (fail, d) = compare_scores(&m, &e, "cl", &[], &[seg(Some(0.01))]);
    assert!(fail && d[0].contains("--bless"));
}

#[test]
fn tolerance_layers() {
    let mut m = Manifest::default();
    let mut e = Entry::new("x.mcap", String::new());
    assert_eq!(m.tol(&e, "sigma_rms"), (0.01, 1e-9));
    m.tolerance.rel = Some(0.05);
    assert_eq!(m.tol(&e, "sigma_rms").0, 0.05);
    m.tolerance.keys.insert(
        "sigma_rms".into(),
        Tol {
            rel: Some(0.1),
            abs: None,
        },
    );
    assert_eq!(m.tol(&e, "sigma_rms"), (0.1, 1e-9));
    e.tolerance = Some(Tolerances {
        rel: None,
        abs: Some(1.0),
        keys: BTreeMap::new(),
    });
    assert_eq!(m.tol(&e, "sigma_rms"), (0.1, 1.0));
    // The schedule is not loosened by a general tolerance.
    assert_eq!(m.tol(&e, "p_d"), (0.0, 1e-12));
}

#[test]
fn manifest_round_trip_and_errors() {
    let mut m = Manifest::default();
    let mut e = Entry::new("a.mcap", "desc".into());
    e.closed_loop = vec![seg(Some(0.0118)), SegmentScores::hold(1, 0.5)];
    e.fidelity = Some(ExpectedFidelity {
        pos_rms: 0.0,
        vel_rms: 1e-7,
    });
    m.logs.push(e);
    let text = m.to_toml().unwrap();
    assert_eq!(Manifest::parse(&text, "m").unwrap(), m);
    let err = Manifest::parse("version = 3", "m.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("m.toml") && err.contains("version 3"), "{err}");
    let err = Manifest::parse("version = 2\n[[log]]\nfile = \"a\"\nbogus = 1", "m.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("bogus"), "{err}");
    let err = Manifest::parse(
        "version = 2\n[[log]]\nfile = \"a\"\n[[log]]\nfile = \"a\"",
        "m.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("twice"), "{err}");
}

#[test]
fn xml_is_escaped() {
    assert_eq!(
        xml_escape("a<b & \"c\"\u{1}\u{FFFF}\u{FFFE}é\u{1F600}"),
        "a&lt;b &amp; &quot;c&quot;\u{FFFD}\u{FFFD}\u{FFFD}é\u{1F600}"
    );
    for c in ['\u{0}', '\u{8}', '\u{B}', '\u{1F}', '\u{FFFE}', '\u{FFFF}'] {
        assert!(xml_escape(&c.to_string()).chars().all(xml_char), "{c:?}");
    }
}

/// A manifest with one log whose recorded segment 0 is `seg`.
fn manifest_with(seg_lines: &str, extra: &str) -> String {
    format!("version = 2\n{extra}\n[[log]]\nfile = \"a.mcap\"\n[[log.recorded]]\n{seg_lines}\n")
}

fn full_segment() -> String {
    let mut m = Manifest::default();
    let mut e = Entry::new("a.mcap", String::new());
    let mut s = seg(Some(0.01));
    s.settle_time = None;
    s.final_error = 0.1;
    e.recorded = vec![s];
    m.logs.push(e);
    let text = m.to_toml().unwrap();
    let at = text.find("[[log.recorded]]").unwrap() + "[[log.recorded]]".len();
    text[at..].trim().to_string()
}

#[test]
fn every_manifest_number_is_checked_and_named() {
    let full = full_segment();
    assert!(full.contains("settle_time = \"undefined\""), "{full}");
    assert!(Manifest::parse(&manifest_with(&full, ""), "m").is_ok());
    // NaN, infinite and negative tolerances, anywhere.
    for (extra, needle) in [
        ("[tolerance]\nrel = nan", "rel = NaN"),
        ("[tolerance]\nabs = nan", "abs = NaN"),
        ("[tolerance]\nabs = -1e-3", "negative"),
        ("[tolerance]\nrel = inf", "rel = inf"),
        (
            "[tolerance.keys.sigma_rms]\nrel = nan",
            "keys.sigma_rms.rel",
        ),
        ("[tolerance.keys.sigma_rmss]\nrel = 0.1", "sigma_rmss"),
    ] {
        let e = Manifest::parse(&manifest_with(&full, extra), "m.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle) && e.contains("m.toml"), "{extra}: {e}");
    }
    let per_log = manifest_with(&full, "").replace(
        "file = \"a.mcap\"",
        "file = \"a.mcap\"\nopen_loop_tol = nan",
    );
    let e = Manifest::parse(&per_log, "m").unwrap_err().to_string();
    assert!(e.contains("open_loop_tol") && e.contains("a.mcap"), "{e}");
    let per_log = manifest_with(&full, "").replace(
        "file = \"a.mcap\"",
        "file = \"a.mcap\"\nopen_loop_tol = -1.0",
    );
    assert!(Manifest::parse(&per_log, "m").is_err());
    // Expectations: inf, NaN, a deleted key, a wrong type.
    for (from, to, needle) in [
        ("u_tv = 1.2", "u_tv = inf", "u_tv = inf"),
        ("t_reach = 1.5", "t_reach = nan", "t_reach = NaN"),
        ("t_reach = 1.5", "", "`t_reach` is missing"),
        (
            "settle_time = \"undefined\"",
            "",
            "`settle_time` is missing",
        ),
        (
            "final_error = 0.1",
            "final_error = \"undefined\"",
            "always defined",
        ),
        (
            "u_sign_changes = 3",
            "u_sign_changes = -3",
            "u_sign_changes",
        ),
        (
            "u_sign_changes = 3",
            "u_sign_changes = 3.5",
            "u_sign_changes",
        ),
        ("t_reach = 1.5", "t_reach = \"soon\"", "t_reach"),
        ("segment = 0", "segment = 1", "segment"),
    ] {
        assert!(full.contains(from), "{from} in {full}");
        let e = Manifest::parse(&manifest_with(&full.replace(from, to), ""), "m")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(needle) && e.contains("a.mcap"),
            "{from} -> {to}: {e}"
        );
    }
    // A hold has no scores.
    assert!(Manifest::parse(
        &manifest_with("segment = 0\np_d = 0.0\nhold = true", ""),
        "m"
    )
    .is_ok());
    let e = Manifest::parse(
        &manifest_with("segment = 0\np_d = 0.0\nhold = true\nu_tv = 0.0", ""),
        "m",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("hold"), "{e}");
}

#[test]
fn holds_compare_as_holds() {
    let m = Manifest::default();
    let e = Entry::new("x.mcap", String::new());
    let mut hold = seg(Some(0.01));
    hold.hold = true;
    let mut hold_worse = seg(None);
    hold_worse.hold = true;
    // Whatever a hold's formulas give, it is not scored.
    let (fail, d) = compare_scores(&m, &e, "cl", &[hold], &[hold_worse]);
    assert!(!fail && d.is_empty(), "{d:?}");
    let (fail, d) = compare_scores(&m, &e, "cl", &[hold], &[seg(Some(0.01))]);
    assert!(fail && d[0].contains("hold"), "{d:?}");
}
