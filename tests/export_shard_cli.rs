//! `excavlog export --shard` and `excavlog merge` of its datasets (issue 10, item 2): logs
//! exported unsharded and as 3 shard processes (one with `--shard auto` from a Slurm job
//! array's environment), merged into a tree byte for byte the unsharded one; inconsistent
//! or damaged shards are refused with nothing written.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

mod common;

use common::{excavlog, fails, merge, ok, sim, tree};

use std::path::{Path, PathBuf};
use std::process::Command;

/// `export INPUTS... --parquet OUT EXTRA...`, with no shard variables from the environment.
fn export(inputs: &[&Path], out: &Path, extra: &[&str]) -> Command {
    let mut c = excavlog();
    c.arg("export")
        .args(inputs)
        .arg("--parquet")
        .arg(out)
        .args(extra);
    for v in [
        "EXCAVLOG_SHARD",
        "JOB_COMPLETION_INDEX",
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_COUNT",
    ] {
        c.env_remove(v);
    }
    c
}

const MANIFEST: &str = "_export-1-of-1.json";

fn manifest(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
}

#[test]
fn a_sharded_export_merges_into_the_unsharded_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let logs = d.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let n = 8;
    for i in 0..n {
        let pd = format!("{}", 30 + 10 * (i % 5));
        sim(
            &logs,
            &format!("trial-{i:02}"),
            &["--duration", "4", "--pd-deg", &pd, "--seed", &i.to_string()],
        );
    }

    // Unsharded (the directory as input), and as one shard of one.
    let u = d.join("u");
    ok(export(&[&logs], &u, &[]).output().unwrap());
    let whole = d.join("whole");
    ok(export(&[&logs], &whole, &["--shard", "1/1"])
        .output()
        .unwrap());
    let (tu, tw) = (tree(&u), tree(&whole));
    assert!(
        !tu.contains_key(Path::new(MANIFEST)),
        "no manifest unsharded"
    );
    let m = manifest(&whole, MANIFEST);
    assert_eq!(m["input_logs"], n);
    assert_eq!(m["run_ids"].as_array().unwrap().len(), n);
    let mut without = tw.clone();
    without.remove(Path::new(MANIFEST));
    assert_eq!(
        without, tu,
        "--shard 1/1 exports what the unsharded export does"
    );
    // 8 runs × 10 tables.
    assert_eq!(tu.len(), n * 10);

    // Three shard processes, the third a Slurm array task (ids 1-3, this is 3).
    let s: Vec<PathBuf> = (1..=3).map(|k| d.join(format!("s{k}"))).collect();
    let mut runs = 0;
    for (k, out) in s.iter().enumerate() {
        let o = if k == 2 {
            export(&[&logs], out, &["--shard", "auto"])
                .env("SLURM_ARRAY_TASK_ID", "3")
                .env("SLURM_ARRAY_TASK_MIN", "1")
                .env("SLURM_ARRAY_TASK_COUNT", "3")
                .output()
                .unwrap()
        } else {
            export(&[&logs], out, &["--shard", &format!("{}/3", k + 1)])
                .output()
                .unwrap()
        };
        ok(o);
        let m = manifest(out, &format!("_export-{}-of-3.json", k + 1));
        let ids = m["run_ids"].as_array().unwrap().len();
        assert!(ids < n, "shard {} exported {ids} of {n}", k + 1);
        assert_eq!(tree(out).len(), ids * 10 + 1);
        runs += ids;
    }
    assert_eq!(runs, n, "the shards partition the logs");

    let merged = d.join("merged");
    let o = ok(merge(&[&s[0], &s[1], &s[2]], &merged));
    assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("{n} runs merged")));
    assert_eq!(
        tree(&merged),
        tw,
        "merged = export --shard 1/1, byte for byte"
    );
    // Merging again into the same --out changes nothing.
    ok(merge(&[&s[2], &s[1], &s[0]], &merged));
    assert_eq!(tree(&merged), tw);

    // All shards into one shared directory (a shared file system): one input to merge.
    let shared = d.join("shared");
    for k in 1..=3 {
        ok(export(&[&logs], &shared, &["--shard", &format!("{k}/3")])
            .output()
            .unwrap());
    }
    let merged2 = d.join("merged2");
    ok(merge(&[&shared], &merged2));
    assert_eq!(tree(&merged2), tw);
}

#[test]
fn inconsistent_or_damaged_shards_are_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let logs = d.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    for i in 0..6 {
        sim(
            &logs,
            &format!("run-{i}"),
            &["--duration", "3", "--seed", &i.to_string()],
        );
    }
    let s: Vec<PathBuf> = (1..=3).map(|k| d.join(format!("s{k}"))).collect();
    for (k, out) in s.iter().enumerate() {
        ok(export(&[&logs], out, &["--shard", &format!("{}/3", k + 1)])
            .output()
            .unwrap());
    }
    let out = d.join("out");
    let refused = |dirs: &[&Path], want: &str| {
        let e = fails(merge(dirs, &out));
        assert!(e.contains(want), "{want}: {e}");
        assert!(!out.exists(), "nothing written ({want})");
    };
    refused(&[&s[0], &s[1]], "shards missing: 3/3");
    // A shard of an export of other inputs (one log fewer).
    let fewer: Vec<PathBuf> = (0..5).map(|i| logs.join(format!("run-{i}.mcap"))).collect();
    let foreign = d.join("foreign");
    let refs: Vec<&Path> = fewer.iter().map(PathBuf::as_path).collect();
    ok(export(&refs, &foreign, &["--shard", "3/3"])
        .output()
        .unwrap());
    refused(&[&s[0], &s[1], &foreign], "the input sets differ");
    // Re-exporting other inputs into a shard's directory is refused too.
    let e = fails(export(&refs, &s[0], &["--shard", "1/3"]).output().unwrap());
    assert!(e.contains("holds another export"), "{e}");
    // A damaged partition (truncated), named; a partition no manifest lists.
    let damaged = d.join("damaged");
    std::fs::create_dir_all(&damaged).unwrap();
    let mut victim = None;
    for (rel, bytes) in tree(&s[2]) {
        let p = damaged.join(&rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        let cut = rel.starts_with("ticks") && victim.is_none();
        std::fs::write(
            &p,
            if cut {
                &bytes[..bytes.len() / 2]
            } else {
                &bytes[..]
            },
        )
        .unwrap();
        if cut {
            victim = Some(rel);
        }
    }
    let victim = victim.expect("shard 3/3 exported a run");
    refused(
        &[&s[0], &s[1], &damaged],
        &format!("{}: not readable Parquet", damaged.join(&victim).display()),
    );
    let stray = s[0].join("ticks/run_id=stray-000000000000");
    std::fs::create_dir_all(&stray).unwrap();
    std::fs::copy(s[2].join(&victim), stray.join("part-0.parquet")).unwrap();
    refused(
        &[&s[0], &s[1], &s[2]],
        "run stray-000000000000 is in no manifest",
    );
    std::fs::remove_dir_all(&stray).unwrap();
    // A listed run with a table missing.
    let lacking = d.join("lacking");
    for (rel, bytes) in tree(&s[2]) {
        if rel.starts_with("scores") {
            continue;
        }
        let p = lacking.join(&rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, bytes).unwrap();
    }
    refused(
        &[&s[0], &s[1], &lacking],
        "the tables scores of it are missing",
    );
    // --out holding a different file at a partition's path.
    std::fs::create_dir_all(out.join(victim.parent().unwrap())).unwrap();
    std::fs::write(out.join(&victim), b"not this").unwrap();
    let e = fails(merge(&[&s[0], &s[1], &s[2]], &out));
    assert!(e.contains("already in --out"), "{e}");
    assert_eq!(tree(&out).len(), 1, "nothing else written");
    std::fs::remove_dir_all(&out).unwrap();
    // The same shards merge once all is well.
    ok(merge(&[&s[0], &s[1], &s[2]], &out));
    assert_eq!(
        manifest(&out, MANIFEST)["run_ids"]
            .as_array()
            .unwrap()
            .len(),
        6
    );
}
