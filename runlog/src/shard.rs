//! Deterministic sharding of a set of inputs across processes (`--shard K/N|auto`), the
//! same on every machine: an input belongs to shard `K` when the FNV-1a hash of its file
//! name is `K - 1` modulo `N` (as nextest's `--partition hash:K/N`). `auto` reads the
//! index from the batch engine's environment.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// A `--shard` value that cannot be used: what was wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--shard: {0}")]
pub struct ShardError(pub String);

/// Which part of the inputs this process takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based index.
    pub index: u64,
    /// Number of shards (at least 1).
    pub count: u64,
}

impl Default for Shard {
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

fn shard_err(why: String) -> ShardError {
    ShardError(why)
}

impl Shard {
    /// Parses `K/N` (1 ≤ K ≤ N ≤ 100000), or `auto` ([`Shard::from_env`]).
    pub fn parse(text: &str) -> Result<Self, ShardError> {
        if text.trim() == "auto" {
            return Self::from_env(&|k| std::env::var(k).ok());
        }
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| shard_err(format!("`{text}`: expected K/N (e.g. 2/3) or auto")))?;
        let num = |s: &str, what: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|e| shard_err(format!("`{text}`: {what} `{s}`: {e}")))
        };
        let (k, n) = (num(k, "K")?, num(n, "N")?);
        Self::new(k, n).map_err(|why| shard_err(format!("`{text}`: {why}")))
    }

    fn new(k: u64, n: u64) -> Result<Self, String> {
        if n == 0 || n > 100_000 {
            return Err(format!("N = {n}: between 1 and 100000 shards"));
        }
        if k == 0 || k > n {
            return Err(format!("K = {k}: between 1 and N = {n} (K counts from 1)"));
        }
        Ok(Self {
            index: k - 1,
            count: n,
        })
    }

    /// The shard from the batch engine's environment (`var` reads a variable): a
    /// Kubernetes Indexed Job (`JOB_COMPLETION_INDEX`, 0-based, with the completion count
    /// in `JOB_COMPLETIONS`, which the Job's template passes), a Slurm job array
    /// (`SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_MIN` and `SLURM_ARRAY_TASK_COUNT`),
    /// or `EXCAVLOG_SHARD=K/N` (a GitHub Actions matrix, anything else).
    pub fn from_env(var: &dyn Fn(&str) -> Option<String>) -> Result<Self, ShardError> {
        // An explicit EXCAVLOG_SHARD wins over what the engine sets.
        if let Some(s) = var("EXCAVLOG_SHARD") {
            if s.trim() == "auto" {
                return Err(shard_err(
                    "auto: EXCAVLOG_SHARD must be K/N, not auto".into(),
                ));
            }
            return Self::parse(&s).map_err(|e| shard_err(format!("auto: EXCAVLOG_SHARD: {e}")));
        }
        let num = |k: &str| -> Result<Option<u64>, ShardError> {
            var(k)
                .map(|v| {
                    v.trim()
                        .parse::<u64>()
                        .map_err(|e| shard_err(format!("auto: {k} = `{v}`: {e}")))
                })
                .transpose()
        };
        let need = |k: &str, given: &str| -> Result<u64, ShardError> {
            num(k)?.ok_or_else(|| shard_err(format!("auto: {given} is set but {k} is not")))
        };
        if let Some(i) = num("JOB_COMPLETION_INDEX")? {
            let n = need(
                "JOB_COMPLETIONS",
                "JOB_COMPLETION_INDEX (pass the Job's completions to the pod)",
            )?;
            return Self::new(i + 1, n).map_err(|w| shard_err(format!("auto (Kubernetes): {w}")));
        }
        if let Some(i) = num("SLURM_ARRAY_TASK_ID")? {
            let n = need("SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_ID")?;
            let min = need("SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_ID")?;
            let step = num("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
            let off = i.checked_sub(min).ok_or_else(|| {
                shard_err(format!(
                    "auto: SLURM_ARRAY_TASK_ID {i} below SLURM_ARRAY_TASK_MIN {min}"
                ))
            })?;
            if off % step != 0 {
                return Err(shard_err(format!(
                    "auto: SLURM_ARRAY_TASK_ID {i} is not SLURM_ARRAY_TASK_MIN {min} plus a multiple of SLURM_ARRAY_TASK_STEP {step}"
                )));
            }
            return Self::new(off / step + 1, n)
                .map_err(|w| shard_err(format!("auto (Slurm): {w}")));
        }
        Err(shard_err(
            "auto: none of JOB_COMPLETION_INDEX, SLURM_ARRAY_TASK_ID or EXCAVLOG_SHARD is set"
                .into(),
        ))
    }

    /// Whether the input named `key` ([`shard_key`]) is this shard's.
    pub fn owns(&self, key: &str) -> bool {
        fnv1a(key.as_bytes()) % self.count == self.index
    }
}

/// FNV-1a, 64 bit: a stable hash (the same on every machine and version).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// What a log is sharded by: its file name (the same however its path is spelt, and on
/// every machine).
pub fn shard_key(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.to_string_lossy().into_owned(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Whether `name` is a shard's output file of `kind`: `_<kind>-K-of-N.json` (K, N digits).
pub fn is_shard_file(name: &str, kind: &str) -> bool {
    name.strip_prefix('_')
        .and_then(|n| n.strip_prefix(kind))
        .and_then(|n| n.strip_prefix('-'))
        .and_then(|n| n.strip_suffix(".json"))
        .and_then(|n| n.split_once("-of-"))
        .is_some_and(|(k, n)| {
            !k.is_empty()
                && !n.is_empty()
                && k.bytes().all(|b| b.is_ascii_digit())
                && n.bytes().all(|b| b.is_ascii_digit())
        })
}

/// The shards `K/N` of `count` whose 0-based index is not in `have`, as `"2/3, 3/3"`, or
/// `None` when none is missing.
pub fn missing(count: u64, have: &std::collections::BTreeSet<u64>) -> Option<String> {
    let m: Vec<String> = (0..count)
        .filter(|k| !have.contains(k))
        .map(|k| format!("{}/{count}", k + 1))
        .collect();
    (!m.is_empty()).then(|| m.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_file_names_and_missing_shards() {
        assert!(is_shard_file("_ci-1-of-3.json", "ci"));
        assert!(is_shard_file("_export-12-of-40.json", "export"));
        assert!(!is_shard_file("_ci-1-of-3.json", "export"));
        assert!(!is_shard_file("_ci--of-3.json", "ci"));
        assert!(!is_shard_file("_ci-1-of-x.json", "ci"));
        assert!(!is_shard_file("_ci.json", "ci"));
        let have: std::collections::BTreeSet<u64> = [0, 2].into_iter().collect();
        assert_eq!(missing(4, &have).as_deref(), Some("2/4, 4/4"));
        assert_eq!(missing(1, &[0].into_iter().collect()), None);
    }

    #[test]
    fn shards_partition_the_inputs() {
        let keys: Vec<String> = (0..500).map(|i| format!("logs/trial-{i}.mcap")).collect();
        for n in [1, 2, 3, 7] {
            let mut owners = vec![0; keys.len()];
            for k in 1..=n {
                let s = Shard::parse(&format!("{k}/{n}")).unwrap();
                for (i, key) in keys.iter().enumerate() {
                    owners[i] += usize::from(s.owns(key));
                }
            }
            assert!(owners.iter().all(|&o| o == 1), "{n} shards");
        }
        for bad in ["0/3", "4/3", "1/0", "x/2", "3", "", "1/100001"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn shard_from_the_engines_environment() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                pairs
                    .iter()
                    .find(|(a, _)| *a == k)
                    .map(|(_, v)| v.to_string())
            }
        };
        let k8s = env(&[("JOB_COMPLETION_INDEX", "2"), ("JOB_COMPLETIONS", "3")]);
        assert_eq!(Shard::from_env(&k8s).unwrap(), Shard { index: 2, count: 3 });
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_MIN", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert_eq!(
            Shard::from_env(&slurm).unwrap(),
            Shard { index: 1, count: 3 }
        );
        let gh = env(&[("EXCAVLOG_SHARD", "3/3")]);
        assert_eq!(Shard::from_env(&gh).unwrap(), Shard { index: 2, count: 3 });
        assert!(Shard::from_env(&env(&[("JOB_COMPLETION_INDEX", "0")])).is_err());
        assert!(Shard::from_env(&env(&[
            ("JOB_COMPLETION_INDEX", "3"),
            ("JOB_COMPLETIONS", "3")
        ]))
        .is_err());
        // A Slurm array with a step (`--array=1-7:3`: tasks 1, 4, 7).
        let step = env(&[
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_STEP", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert_eq!(
            Shard::from_env(&step).unwrap(),
            Shard { index: 2, count: 3 }
        );
        let off = env(&[
            ("SLURM_ARRAY_TASK_ID", "6"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_STEP", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert!(Shard::from_env(&off).is_err());
        assert!(Shard::from_env(&env(&[
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "3")
        ]))
        .is_err());
        // An explicit EXCAVLOG_SHARD wins; `auto` in it is an error, not a loop.
        let both = env(&[
            ("EXCAVLOG_SHARD", "1/2"),
            ("JOB_COMPLETION_INDEX", "2"),
            ("JOB_COMPLETIONS", "3"),
        ]);
        assert_eq!(
            Shard::from_env(&both).unwrap(),
            Shard { index: 0, count: 2 }
        );
        assert!(Shard::from_env(&env(&[("EXCAVLOG_SHARD", " auto ")])).is_err());
        assert!(Shard::from_env(&env(&[])).is_err());
    }
}
