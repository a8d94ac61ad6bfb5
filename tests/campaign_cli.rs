//! `excavlog replay campaign` and `excavlog merge` (issue 10, items 1 and 2 in part): a
//! campaign over generated logs, sharded 1 and 3 ways as separate processes, merged
//! results equal to the unsharded ones byte for byte; resumable; bad input refused.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn excavlog() -> Command {
    Command::new(env!("CARGO_BIN_EXE_excavlog"))
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Every file under `dir` (relative path → bytes).
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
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

const VARIANTS: [&str; 2] = ["smc@1,td_hat=0.4", "smc-satvel@1,v_max=0.5"];

fn campaign(logs: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut c = excavlog();
    c.args(["replay", "campaign"])
        .arg(logs)
        .arg("--out")
        .arg(out)
        .arg("--quiet");
    for v in VARIANTS {
        c.args(["--controller", v]);
    }
    c.args(extra);
    c.output().unwrap()
}

#[test]
fn a_sharded_campaign_merges_into_the_unsharded_one() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let logs = d.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let n = 24;
    for i in 0..n {
        let td = format!("{:.3}", 0.28 + 0.005 * (i % 9) as f64);
        let pd = format!("{}", 30 + 5 * (i % 7));
        ok(excavlog()
            .args([
                "sim",
                "--duration",
                "8",
                "--plant-td",
                &td,
                "--pd-deg",
                &pd,
                "--seed",
                &i.to_string(),
                "--out",
            ])
            .arg(logs.join(format!("trial-{i:03}.mcap")))
            .output()
            .unwrap());
    }
    let one = d.join("one");
    let o = ok(campaign(&logs, &one, &["--json"]));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = summary.as_array().unwrap();
    assert_eq!(rows.len(), 3, "{summary}");
    for r in rows {
        assert_eq!(r["runs"].as_u64(), Some(n), "{r}");
    }
    let base = rows.iter().find(|r| r["label"] == "baseline").unwrap();
    assert_eq!(base["median_sigma_rms_ratio"].as_f64(), Some(1.0));
    let files = tree(&one);
    assert_eq!(files.len(), 3 * n as usize);

    // Three shards as three processes, merged.
    let mut shards = Vec::new();
    let mut owned = 0;
    for k in 1..=3 {
        let s = d.join(format!("shard{k}"));
        let o = ok(campaign(&logs, &s, &["--shard", &format!("{k}/3")]));
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        let took: usize = e
            .split(": ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        owned += took;
        shards.push(s);
    }
    assert_eq!(owned, n as usize, "the shards partition the logs");
    let merged = d.join("merged");
    let o = ok(excavlog()
        .arg("merge")
        .args(&shards)
        .arg("--out")
        .arg(&merged)
        .arg("--json")
        .output()
        .unwrap());
    let msum: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(msum, summary, "the merged summary equals the unsharded one");
    assert_eq!(
        tree(&merged),
        files,
        "the merged dataset equals the unsharded one byte for byte"
    );

    // Resumable: a rerun runs nothing and gives the same summary.
    let o = ok(campaign(&logs, &one, &["--json"]));
    assert!(String::from_utf8_lossy(&o.stderr).contains(&format!("0 run, {n} already done")));
    assert_eq!(
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap(),
        summary
    );
    // A part file removed is run again.
    let first = files.keys().next().unwrap().clone();
    std::fs::remove_file(one.join(&first)).unwrap();
    let o = ok(campaign(&logs, &one, &[]));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("1 run"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(tree(&one), files);

    // Shard from the engines' environment.
    let o = ok(excavlog()
        .args(["replay", "campaign"])
        .arg(&logs)
        .args(["--shard", "auto", "--quiet", "--out"])
        .arg(d.join("k8s"))
        .env("JOB_COMPLETION_INDEX", "1")
        .env("JOB_COMPLETIONS", "3")
        .output()
        .unwrap());
    assert!(String::from_utf8_lossy(&o.stderr).starts_with("shard 2/3"));
    let k8s = tree(&d.join("k8s"));
    let shard2: BTreeMap<_, _> = tree(&shards[1])
        .into_iter()
        .filter(|(p, _)| p.starts_with("variant=baseline"))
        .collect();
    assert_eq!(k8s, shard2, "auto under Kubernetes is shard 2/3");

    // A merge of shards that disagree is refused, naming the file.
    let bad = d.join("bad");
    std::fs::create_dir_all(bad.join(first.parent().unwrap())).unwrap();
    std::fs::write(bad.join(&first), b"not parquet").unwrap();
    let o = excavlog()
        .arg("merge")
        .arg(&one)
        .arg(&bad)
        .arg("--out")
        .arg(d.join("m2"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("differs"));
    for (args, want) in [
        (vec!["--shard", "0/3"], "K counts from 1"),
        (vec!["--shard", "4/3"], "between 1 and N"),
        (vec!["--shard", "auto"], "auto: none of"),
    ] {
        let o = campaign(&logs, &d.join("x"), &args);
        assert_eq!(o.status.code(), Some(2));
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(want),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}
