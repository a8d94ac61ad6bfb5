//! A sharded gate (`replay ci DIR --shard K/N --results OUT`) and the merge of its shards
//! (`excavlog merge OUT... --out DIR`).
//!
//! Each shard writes its result whole as `OUT/_ci-K-of-N.json` ([`CiResults`]): the shard,
//! the directory, the fingerprints of the manifest, candidates and plant file, every log of
//! the gate in the unsharded order, and the full result (cases and description) of each log
//! the shard owns. [`merge`] checks that the files are the shards `1..N` of one gate, each
//! exactly once, that together they hold every log once, and rebuilds the unsharded
//! report (logs in the unsharded order), whose text, JUnit and markdown equal those of the
//! unsharded run except for wall times: the merged total time is the sum of the shards'.

use super::{CiReport, Fingerprints, LogResult};
use crate::error::{ReplayError, Result};
use runlog::shard::{shard_key, Shard};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The format of [`CiResults`].
pub const RESULTS_FORMAT: u32 = 1;

/// The name of the merged gate's result file in `merge --out`.
pub const MERGED_RESULTS: &str = "_ci.json";

/// A gate's (or one shard's) result, as written to `_ci-K-of-N.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CiResults {
    /// The format ([`RESULTS_FORMAT`]).
    pub format: u32,
    /// The shard that wrote it (1/1 for a whole gate).
    pub shard: Shard,
    /// The golden-log directory as the shard was given it (the reports name it).
    pub dir: PathBuf,
    /// What the results depend on besides the logs.
    pub fingerprints: Fingerprints,
    /// Every log of the gate, in the unsharded order.
    pub entries: Vec<String>,
    /// Wall time of the shard [s].
    pub time: f64,
    /// The result of each log the shard owns, in the unsharded order.
    pub logs: Vec<LogResult>,
}

impl CiResults {
    /// The result file of `report` (a report of `--bless` cannot be one).
    pub fn of(report: &CiReport) -> Self {
        Self {
            format: RESULTS_FORMAT,
            shard: report.shard,
            dir: report.dir.clone(),
            fingerprints: report.fingerprints.clone(),
            entries: report.entries.clone(),
            time: report.time,
            logs: report.logs.clone(),
        }
    }

    /// The file name of a shard's result (`_ci-K-of-N.json`).
    pub fn file_name(shard: Shard) -> String {
        format!("_ci-{}-of-{}.json", shard.index + 1, shard.count)
    }

    /// As pretty JSON, with a final newline.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map(|s| s + "\n")
            .map_err(|e| ReplayError::input("ci results", format!("cannot serialise: {e}")))
    }
}

/// Writes `report`'s result as `dir/_ci-K-of-N.json` (whole); returns its path.
pub fn write_results(dir: &Path, report: &CiReport) -> Result<PathBuf> {
    if report.bless {
        return Err(ReplayError::input(
            "--results",
            "a --bless run writes no shard result",
        ));
    }
    if dir.exists() && !dir.is_dir() {
        return Err(ReplayError::input(
            dir.display().to_string(),
            "exists and is not a directory: --results names a directory",
        ));
    }
    let path = dir.join(CiResults::file_name(report.shard));
    super::write_atomic(&path, CiResults::of(report).to_json()?.as_bytes())?;
    Ok(path)
}

/// Whether `name` is a shard's result file name (`_ci-K-of-N.json`).
pub fn is_results_name(name: &str) -> bool {
    runlog::shard::is_shard_file(name, "ci")
}

/// The shard result files in `dir`, sorted by name.
pub fn result_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| ReplayError::io(dir, "listing", e))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| ReplayError::io(dir, "listing", e))?;
        if is_results_name(&e.file_name().to_string_lossy()) {
            out.push(e.path());
        }
    }
    out.sort();
    Ok(out)
}

/// Reads and checks one result file: its format, its name against its shard, and that
/// each log it holds is one of its entries and owned by its shard.
pub fn read_results(path: &Path) -> Result<CiResults> {
    let bad = |why: String| ReplayError::input(path.display().to_string(), why);
    let text = std::fs::read_to_string(path).map_err(|e| ReplayError::io(path, "reading", e))?;
    let r: CiResults = serde_json::from_str(&text)
        .map_err(|e| bad(format!("not a `replay ci --results` file: {e}")))?;
    if r.format != RESULTS_FORMAT {
        return Err(bad(format!(
            "format {} (this excavlog reads format {RESULTS_FORMAT})",
            r.format
        )));
    }
    if r.shard.count == 0 || r.shard.index >= r.shard.count {
        return Err(bad(format!(
            "shard index {} of {}: not a shard",
            r.shard.index, r.shard.count
        )));
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if name != CiResults::file_name(r.shard) {
        return Err(bad(format!(
            "holds shard {}/{} but is named {name} (expected {})",
            r.shard.index + 1,
            r.shard.count,
            CiResults::file_name(r.shard)
        )));
    }
    let entries: BTreeSet<&str> = r.entries.iter().map(String::as_str).collect();
    if entries.len() != r.entries.len() {
        return Err(bad("lists a log twice among its entries".into()));
    }
    let mut seen = BTreeSet::new();
    for l in &r.logs {
        if !entries.contains(l.file.as_str()) {
            return Err(bad(format!(
                "holds {}, which is not among its entries",
                l.file
            )));
        }
        if !r.shard.owns(&shard_key(Path::new(&l.file))) {
            return Err(bad(format!(
                "holds {}, which shard {}/{} does not own",
                l.file,
                r.shard.index + 1,
                r.shard.count
            )));
        }
        if !seen.insert(l.file.as_str()) {
            return Err(bad(format!("holds {} twice", l.file)));
        }
    }
    Ok(r)
}

/// Why `b` is not a shard of the same gate as `a`, or `None`.
fn disagreement(a: &CiResults, b: &CiResults) -> Option<String> {
    let (fa, fb) = (&a.fingerprints, &b.fingerprints);
    if fa.manifest != fb.manifest {
        Some(format!(
            "another manifest (fingerprint {} against {})",
            fb.manifest, fa.manifest
        ))
    } else if fa.candidates != fb.candidates {
        Some(format!(
            "other candidate controllers (fingerprint {} against {})",
            fb.candidates, fa.candidates
        ))
    } else if fa.plant != fb.plant {
        Some(format!(
            "another --plant file (fingerprint {} against {})",
            fb.plant, fa.plant
        ))
    } else if a.shard.count != b.shard.count {
        Some(format!(
            "{} shards against {}",
            b.shard.count, a.shard.count
        ))
    } else if a.entries != b.entries {
        Some(format!(
            "another set of logs ({} against {}: the directory held other .mcap files)",
            b.entries.len(),
            a.entries.len()
        ))
    } else {
        None
    }
}

/// The shards' results in `dirs` merged into the unsharded gate's report (see the
/// [module documentation](self)). Nothing is written; every inconsistency is an error
/// naming the file.
pub fn merge(dirs: &[PathBuf]) -> Result<CiReport> {
    let mut files = Vec::new();
    for d in dirs {
        let fs = result_files(d)?;
        if fs.is_empty() {
            return Err(ReplayError::input(
                d.display().to_string(),
                "holds no _ci-K-of-N.json: not the --results directory of `replay ci --shard`",
            ));
        }
        files.extend(fs);
    }
    let mut shards: BTreeMap<u64, (PathBuf, CiResults)> = BTreeMap::new();
    let mut first: Option<(PathBuf, CiResults)> = None;
    for f in files {
        let r = read_results(&f)?;
        if let Some((fp, fr)) = &first {
            if let Some(why) = disagreement(fr, &r) {
                return Err(ReplayError::input(
                    f.display().to_string(),
                    format!("is not a shard of the gate of {}: {why}", fp.display()),
                ));
            }
        } else {
            first = Some((f.clone(), r.clone()));
        }
        if let Some((other, _)) = shards.get(&r.shard.index) {
            return Err(ReplayError::input(
                f.display().to_string(),
                format!(
                    "shard {}/{} is given twice (also {}): give each shard's results once",
                    r.shard.index + 1,
                    r.shard.count,
                    other.display()
                ),
            ));
        }
        shards.insert(r.shard.index, (f, r));
    }
    let Some((_, first)) = first else {
        return Err(ReplayError::input("merge", "no shard results given"));
    };
    let n = first.shard.count;
    let have = shards.keys().copied().collect();
    if let Some(missing) = runlog::shard::missing(n, &have) {
        return Err(ReplayError::input(
            "merge",
            format!("shards missing: {missing} (give every shard's --results directory)"),
        ));
    }
    let mut by_file: BTreeMap<String, (PathBuf, LogResult)> = BTreeMap::new();
    for (f, r) in shards.values() {
        for l in &r.logs {
            if let Some((other, _)) = by_file.get(&l.file) {
                return Err(ReplayError::input(
                    f.display().to_string(),
                    format!("holds {}, which {} holds too", l.file, other.display()),
                ));
            }
            by_file.insert(l.file.clone(), (f.clone(), l.clone()));
        }
    }
    let mut logs = Vec::with_capacity(first.entries.len());
    for e in &first.entries {
        let Some((_, l)) = by_file.remove(e) else {
            let owner = (0..n)
                .find(|&k| Shard { index: k, count: n }.owns(&shard_key(Path::new(e))))
                .map_or_else(|| "?".to_string(), |k| format!("{}/{n}", k + 1));
            let file = shards
                .values()
                .find(|(_, r)| format!("{}/{n}", r.shard.index + 1) == owner)
                .map_or_else(|| "merge".to_string(), |(f, _)| f.display().to_string());
            return Err(ReplayError::input(
                file,
                format!("has no result for {e}, which shard {owner} owns"),
            ));
        };
        logs.push(l);
    }
    let (_, shard1) = &shards[&0];
    Ok(CiReport {
        dir: shard1.dir.clone(),
        logs,
        changes: Vec::new(),
        bless: false,
        blessed: false,
        refused: Vec::new(),
        unblessed: 0,
        time: shards.values().map(|(_, r)| r.time).sum(),
        shard: Shard::default(),
        entries: first.entries.clone(),
        fingerprints: first.fingerprints.clone(),
    })
}

/// The files [`write_merged`] writes into `--out`.
pub const MERGED_FILES: [&str; 4] = ["junit.xml", "report.md", "summary.txt", MERGED_RESULTS];

/// Writes the merged report into `out`: `junit.xml`, `report.md`, `summary.txt` (the text
/// report) and, last, [`MERGED_RESULTS`] (the whole gate's result, shard 1/1), each whole.
pub fn write_merged(out: &Path, report: &CiReport) -> Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(ReplayError::input(
            out.display().to_string(),
            "exists and is not a directory: --out names the merged results' directory",
        ));
    }
    // A result file from an earlier merge would make a half-written merge look complete.
    let last = out.join(MERGED_RESULTS);
    if last.is_file() {
        std::fs::remove_file(&last).map_err(|e| ReplayError::io(&last, "removing", e))?;
    }
    let texts = [
        super::report_junit(report),
        super::report_markdown(report),
        super::report_text(report),
        CiResults::of(report).to_json()?,
    ];
    for (name, text) in MERGED_FILES.iter().zip(&texts) {
        super::write_atomic(&out.join(name), text.as_bytes())?;
    }
    Ok(())
}
