//! `excavlog replay ci --shard` and `excavlog merge` of its results (issue 10, item 2): the
//! golden gate run unsharded and as shard processes (`K/N` and `auto` from a Kubernetes
//! Indexed Job's environment), merged into JUnit, markdown and text equal to the unsharded
//! ones but for wall times; a failure in one shard fails the merge; inconsistent shards are
//! refused with nothing written.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

mod common;

use common::{excavlog, fails, merge};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A copy of `logs/` (its files) in a temporary directory: `(tempdir, copy)`.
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
        if e.path().is_file() {
            std::fs::copy(e.path(), g.join(e.file_name())).unwrap();
        }
    }
    Some((dir, g))
}

/// `replay ci LOGS EXTRA...` with no shard variables from the environment.
fn ci(logs: &Path, extra: &[&str]) -> Command {
    let mut c = excavlog();
    c.args(["replay", "ci"]).arg(logs).args(extra);
    for v in [
        "EXCAVLOG_SHARD",
        "JOB_COMPLETION_INDEX",
        "JOB_COMPLETIONS",
        "SLURM_ARRAY_TASK_ID",
    ] {
        c.env_remove(v);
    }
    c
}

fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `text` with wall times masked: `time="…"` attributes and `(x.xx s)` figures.
fn mask(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(i) = rest.find("time=\"") {
        out.push_str(&rest[..i + 6]);
        rest = &rest[i + 6..];
        let j = rest.find('"').unwrap();
        out.push('T');
        rest = &rest[j..];
    }
    out.push_str(rest);
    let mut masked = String::new();
    let mut rest = out.as_str();
    while let Some(i) = rest.find('(') {
        masked.push_str(&rest[..=i]);
        rest = &rest[i + 1..];
        if let Some(j) = rest.find(" s)") {
            let num = &rest[..j];
            if !num.is_empty() && num.chars().all(|c| c.is_ascii_digit() || c == '.') {
                masked.push('T');
                rest = &rest[j..];
            }
        }
    }
    masked.push_str(rest);
    masked
}

/// The text report of an unsharded run's stdout (without the lines naming the files).
fn report_of(stdout: &str) -> String {
    stdout
        .lines()
        .filter(|l| !l.starts_with("JUnit report: ") && !l.starts_with("markdown report: "))
        .map(|l| format!("{l}\n"))
        .collect()
}

/// The unsharded gate: `(exit code, junit, markdown, text)`.
fn unsharded(logs: &Path, out: &Path, extra: &[&str]) -> (i32, String, String, String) {
    std::fs::create_dir_all(out).unwrap();
    let (j, m) = (out.join("u.xml"), out.join("u.md"));
    let o = ci(logs, extra)
        .arg("--junit")
        .arg(&j)
        .arg("--markdown")
        .arg(&m)
        .output()
        .unwrap();
    (
        code(&o),
        std::fs::read_to_string(&j).unwrap(),
        std::fs::read_to_string(&m).unwrap(),
        report_of(&stdout(&o)),
    )
}

/// Runs shard `k` of `n` (with `--shard K/N`, or `auto` with `env`) into `results`.
fn shard(logs: &Path, results: &Path, spec: &str, env: &[(&str, &str)], extra: &[&str]) -> Output {
    let mut c = ci(logs, extra);
    c.args(["--shard", spec]).arg("--results").arg(results);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// The merged reports equal the unsharded ones, but for wall times.
fn assert_merged_equal(out: &Path, merged: &Output, u: &(i32, String, String, String)) {
    let read = |n: &str| std::fs::read_to_string(out.join(n)).unwrap();
    assert_eq!(
        code(merged),
        u.0,
        "{}",
        String::from_utf8_lossy(&merged.stderr)
    );
    let (junit, md, text) = (read("junit.xml"), read("report.md"), read("summary.txt"));
    assert_eq!(mask(&junit), mask(&u.1));
    assert_eq!(mask(&md), mask(&u.2));
    assert_eq!(mask(&text), mask(&u.3));
    assert_eq!(stdout(merged), text, "merge prints the text report");
    // The mask hides times only: the rest of those lines is there.
    assert!(junit.contains("<testsuites name=\"excavlog replay ci\" tests=\""));
    let whole: serde_json::Value = serde_json::from_str(&read("_ci.json")).unwrap();
    assert_eq!(whole["shard"]["count"], 1);
}

#[test]
fn a_sharded_gate_merges_into_the_unsharded_reports() {
    let Some((dir, logs)) = golden_copy() else {
        return;
    };
    let d = dir.path();
    let u = unsharded(&logs, &d.join("u"), &[]);
    assert_eq!(u.0, 0, "{}", u.3);
    assert!(u.3.contains("13 logs: 13 passed"), "{}", u.3);

    // Three shard processes: 1/3 and 2/3 by hand, the third as a Kubernetes Indexed Job's
    // pod (index 2 of 3 completions).
    let r: Vec<PathBuf> = (1..=3).map(|k| d.join(format!("r{k}"))).collect();
    let mut owned = 0;
    for (k, results) in r.iter().enumerate() {
        let junit = d.join(format!("shard-{}.xml", k + 1));
        let o = if k == 2 {
            let mut c = ci(&logs, &[]);
            c.args(["--shard", "auto", "--results"])
                .arg(results)
                .arg("--junit")
                .arg(&junit)
                .env("JOB_COMPLETION_INDEX", "2")
                .env("JOB_COMPLETIONS", "3");
            c.output().unwrap()
        } else {
            ci(&logs, &[])
                .args(["--shard", &format!("{}/3", k + 1), "--results"])
                .arg(results)
                .arg("--junit")
                .arg(&junit)
                .output()
                .unwrap()
        };
        assert_eq!(code(&o), 0, "{}", String::from_utf8_lossy(&o.stderr));
        let f = results.join(format!("_ci-{}-of-3.json", k + 1));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(f).unwrap()).unwrap();
        assert_eq!(v["shard"]["index"], k as u64);
        assert_eq!(v["entries"].as_array().unwrap().len(), 13);
        let n = v["logs"].as_array().unwrap().len();
        assert!(n < 13, "shard {} took {n} of 13 logs", k + 1);
        assert!(stdout(&o).contains(&format!("{n} logs: {n} passed")));
        // The shard's own JUnit holds its logs' cases only.
        let j = std::fs::read_to_string(&junit).unwrap();
        assert_eq!(j.matches("<testcase ").count(), 4 * n);
        owned += n;
    }
    assert_eq!(owned, 13, "the shards partition the logs");

    let out = d.join("merged");
    let m = merge(&[&r[0], &r[1], &r[2]], &out);
    assert_merged_equal(&out, &m, &u);
    // The shards given in another order merge the same.
    let out2 = d.join("merged2");
    let m2 = merge(&[&r[2], &r[0], &r[1]], &out2);
    assert_merged_equal(&out2, &m2, &u);

    // Five shards: two of them own no log, exit 0 and still write their result.
    let r5: Vec<PathBuf> = (1..=5).map(|k| d.join(format!("five{k}"))).collect();
    let mut empty = 0;
    for (k, results) in r5.iter().enumerate() {
        let o = shard(&logs, results, &format!("{}/5", k + 1), &[], &[]);
        assert_eq!(code(&o), 0, "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(results.join(format!("_ci-{}-of-5.json", k + 1))).unwrap(),
        )
        .unwrap();
        empty += usize::from(v["logs"].as_array().unwrap().is_empty());
    }
    assert_eq!(empty, 2, "shards 1/5 and 4/5 own none of the golden logs");
    let out5 = d.join("merged5");
    let refs: Vec<&Path> = r5.iter().map(PathBuf::as_path).collect();
    let m5 = merge(&refs, &out5);
    assert_merged_equal(&out5, &m5, &u);
}

#[test]
fn a_failure_in_one_shard_fails_the_merged_gate() {
    let Some((dir, logs)) = golden_copy() else {
        return;
    };
    let d = dir.path();
    // This candidate regresses on flexed-B-td150, flexed-C-td450 and extended-B-satvel,
    // all three of shard 1/2; shard 2/2 passes.
    let cand = ["--controller", "smc@1,td_hat=0.3"];
    let u = unsharded(&logs, &d.join("u"), &cand);
    assert_eq!(u.0, 1, "{}", u.3);
    let (r1, r2) = (d.join("r1"), d.join("r2"));
    let o1 = shard(&logs, &r1, "1/2", &[], &cand);
    let o2 = shard(&logs, &r2, "auto", &[("EXCAVLOG_SHARD", "2/2")], &cand);
    assert_eq!(code(&o1), 1, "{}", stdout(&o1));
    assert_eq!(code(&o2), 0, "{}", stdout(&o2));
    assert!(stdout(&o1).contains("FAIL [flexed-C-td450.mcap] candidate smc@1,td_hat=0.3"));
    let out = d.join("merged");
    let m = merge(&[&r1, &r2], &out);
    assert_merged_equal(&out, &m, &u);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.starts_with("# Replay CI: FAILED"), "{md}");
}

#[test]
fn inconsistent_shards_are_refused_and_nothing_is_written() {
    let Some((dir, logs)) = golden_copy() else {
        return;
    };
    let d = dir.path();
    let r: Vec<PathBuf> = (1..=3).map(|k| d.join(format!("r{k}"))).collect();
    for (k, results) in r.iter().enumerate() {
        let o = shard(&logs, results, &format!("{}/3", k + 1), &[], &[]);
        assert_eq!(code(&o), 0);
    }
    let out = d.join("out");
    let refused = |dirs: &[&Path], want: &str| {
        let e = fails(merge(dirs, &out));
        assert!(e.contains(want), "{want}: {e}");
        assert!(!out.exists(), "nothing written ({want})");
    };
    // A missing shard.
    refused(&[&r[0], &r[2]], "shards missing: 2/3");
    // A shard given twice (a copy of its results in another directory).
    let dup = d.join("dup");
    std::fs::create_dir_all(&dup).unwrap();
    std::fs::copy(r[1].join("_ci-2-of-3.json"), dup.join("_ci-2-of-3.json")).unwrap();
    refused(&[&r[0], &r[1], &dup, &r[2]], "shard 2/3 is given twice");
    // A shard of a gate over another manifest (one byte more), or other candidates.
    let other = d.join("other");
    std::fs::create_dir_all(&other).unwrap();
    for e in std::fs::read_dir(&logs).unwrap().flatten() {
        std::fs::copy(e.path(), other.join(e.file_name())).unwrap();
    }
    let mut text = std::fs::read_to_string(other.join("manifest.toml")).unwrap();
    text.push('\n');
    std::fs::write(other.join("manifest.toml"), text).unwrap();
    let foreign = d.join("foreign");
    assert_eq!(code(&shard(&other, &foreign, "3/3", &[], &[])), 0);
    refused(&[&r[0], &r[1], &foreign], "another manifest");
    let cands = d.join("cands");
    let o = shard(
        &logs,
        &cands,
        "3/3",
        &[],
        &["--controller", "smc@1,td_hat=0.3"],
    );
    assert!(code(&o) <= 1);
    refused(&[&r[0], &r[1], &cands], "other candidate controllers");
    // A shard count that differs.
    let two = d.join("two");
    assert!(code(&shard(&logs, &two, "2/2", &[], &[])) == 0);
    refused(&[&r[0], &r[1], &two], "2 shards against 3");
    // A result that claims a log another shard owns, and one that is not JSON.
    let forged = d.join("forged");
    std::fs::create_dir_all(&forged).unwrap();
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r[2].join("_ci-3-of-3.json")).unwrap())
            .unwrap();
    let first: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r[0].join("_ci-1-of-3.json")).unwrap())
            .unwrap();
    v["logs"]
        .as_array_mut()
        .unwrap()
        .push(first["logs"][0].clone());
    std::fs::write(forged.join("_ci-3-of-3.json"), v.to_string()).unwrap();
    refused(&[&r[0], &r[1], &forged], "which shard 3/3 does not own");
    std::fs::write(forged.join("_ci-3-of-3.json"), "{\"format\": 1,").unwrap();
    refused(
        &[&r[0], &r[1], &forged],
        "_ci-3-of-3.json: not a `replay ci --results` file",
    );
    // A directory without results, and a ci result beside an export: one kind at a time.
    refused(&[&r[0], &logs], "holds no shard output");
    let export = d.join("export");
    let o = excavlog()
        .arg("export")
        .arg(logs.join("extended-A-td300.mcap"))
        .arg("--parquet")
        .arg(&export)
        .args(["--shard", "1/1"])
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "{}", String::from_utf8_lossy(&o.stderr));
    refused(&[&r[0], &export], "merge one kind at a time");

    // --bless with --shard is refused, the manifest untouched.
    let before = std::fs::read(logs.join("manifest.toml")).unwrap();
    let e = fails(ci(&logs, &["--bless", "--shard", "1/3"]).output().unwrap());
    assert!(e.contains("--bless"), "{e}");
    let e = fails(
        ci(&logs, &["--bless", "--shard", "auto"])
            .env("EXCAVLOG_SHARD", "1/3")
            .output()
            .unwrap(),
    );
    assert!(e.contains("--bless"), "{e}");
    assert_eq!(std::fs::read(logs.join("manifest.toml")).unwrap(), before);
    // A bad --shard is an error naming it.
    let e = fails(ci(&logs, &["--shard", "4/3"]).output().unwrap());
    assert!(e.contains("--shard"), "{e}");
}
