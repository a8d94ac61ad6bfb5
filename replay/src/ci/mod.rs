//! `excavlog replay ci DIR`: the regression gate on the golden logs.
//!
//! For every log of `DIR/manifest.toml` ([`Manifest`]) it runs
//!
//! 1. the **open-loop check** with the controller that ran (bit-exact unless the entry sets
//!    `open_loop_tol`): a divergence means a compiled-in version changed behaviour, which a
//!    new version number should have announced; it cannot be blessed away;
//! 2. the **recorded scores** (SPEC §7 of the log as recorded) against the expectations;
//! 3. the **closed-loop scores** of the baseline on the built-in plant against the
//!    expectations, and the **plant fidelity**;
//! 4. optionally, **candidate** controllers (`--controller`), scored on the baseline's
//!    window, against the baseline's expectations: a candidate fails where it is worse.
//!
//! A score *regresses* when it is worse (all SPEC §7 scores are lower-is-better) than
//! expected by more than `max(abs, rel*|expected|)`; a better score passes with a note
//! (bless to record it). A score that was defined and is no longer (the run stops
//! reaching the band) regresses; a changed set-point or segment count fails.
//!
//! The gate fails closed: every number of the manifest is checked when it is read
//! (finite, tolerances non-negative, each named on error), every score key of an
//! expectation must be present (`"undefined"` for a score the run does not define), and
//! a gate with no log is an error. Hold segments (the controller not in charge) are
//! expected as holds and carry no scores.
//!
//! `--bless` rewrites the expectations from what the logs give now and prints every
//! change; logs in `DIR` missing from the manifest are added. It refuses (exit 2, naming
//! them) while any log has an error or an open-loop divergence, and writes regressions
//! only with `--accept-regressions` (they are printed as regressions either way).
//! Outputs: a summary table, JUnit XML and a markdown report, each written whole (via a
//! temporary file). Exit: 0 all pass, 1 a divergence or regression, 2 an error
//! (unreadable log, manifest, refused bless).

mod bless;
mod evaluate;
mod manifest;
mod report;
pub mod shard;
#[cfg(test)]
mod tests;

pub use manifest::{
    builtin_tol, tolerance_keys, write_atomic, Entry, ExpectedFidelity, Manifest, ManifestError,
    Tol, Tolerances, MANIFEST, MANIFEST_VERSION, MAX_ABS_TOL, MAX_OPEN_LOOP_TOL, MAX_REL_TOL,
    REACH_DEPENDENT, UNDEFINED, UNORDERED_WHEN_UNDEFINED,
};
pub use report::{report_junit, report_markdown, report_text};

use crate::error::{ReplayError, Result};
use crate::variants::Variant;
use rayon::prelude::*;
use runlog::shard::{shard_key, Shard};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Verdict of one test case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// As expected.
    Pass,
    /// Diverged or regressed.
    Fail,
    /// Could not be evaluated (bad log, missing file...).
    Error,
}

/// One test case of one log (`open_loop`, `recorded_scores`, `closed_loop_scores`,
/// `fidelity`, `candidate NAME`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    /// Case name.
    pub name: String,
    /// Verdict.
    pub status: Status,
    /// One line for the summary.
    pub summary: String,
    /// Every difference found (regressions, improvements, divergences).
    pub details: Vec<String>,
    /// Wall time [s].
    pub time: f64,
}

impl Case {
    fn error(name: &str, why: String) -> Self {
        Self {
            name: name.into(),
            status: Status::Error,
            summary: "error".into(),
            details: vec![why],
            time: 0.0,
        }
    }
}

/// The cases of one log, and what it gives now (for `--bless`; not kept in a shard's
/// result file).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogResult {
    /// File name.
    pub file: String,
    /// The manifest's description.
    pub description: String,
    /// The cases, in order.
    pub cases: Vec<Case>,
    /// What the log gives now, as manifest expectations.
    #[serde(skip)]
    pub actual: Option<Entry>,
}

impl LogResult {
    /// The worst status of the cases.
    pub fn status(&self) -> Status {
        if self.cases.iter().any(|c| c.status == Status::Error) {
            Status::Error
        } else if self.cases.iter().any(|c| c.status == Status::Fail) {
            Status::Fail
        } else {
            Status::Pass
        }
    }

    fn case(&self, name: &str) -> Option<&Case> {
        self.cases.iter().find(|c| c.name == name)
    }
}

/// What `replay ci` found.
#[derive(Debug, Clone)]
pub struct CiReport {
    /// The directory.
    pub dir: PathBuf,
    /// One result per log.
    pub logs: Vec<LogResult>,
    /// With `--bless`: every expectation that changed.
    pub changes: Vec<String>,
    /// Whether `--bless` was asked for.
    pub bless: bool,
    /// Whether the manifest was rewritten.
    pub blessed: bool,
    /// With `--bless`: the errors and divergences that stopped it (nothing written).
    pub refused: Vec<String>,
    /// With `--bless` without `--accept-regressions`: regressed cases not written.
    pub unblessed: usize,
    /// Wall time [s].
    pub time: f64,
    /// The part of the logs this report covers (1/1: all of them).
    pub shard: Shard,
    /// Every log of the gate (the manifest's entries, then the unlisted `.mcap` files), in
    /// the unsharded order, whichever shard this report covers.
    pub entries: Vec<String>,
    /// What the results depend on besides the logs, for merging shards.
    pub fingerprints: Fingerprints,
}

/// Fingerprints (FNV-1a, 64 bit, hex) of what a gate's results depend on besides the
/// logs: shards can only be merged when they agree.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fingerprints {
    /// The manifest file's bytes (`none` when there is none).
    pub manifest: String,
    /// The candidate controllers: label, name, version and overrides of each, in order.
    pub candidates: String,
    /// The `--plant` file's TOML, or `none`.
    pub plant: String,
}

impl Fingerprints {
    /// The fingerprints of a gate over the manifest `manifest_bytes` with `opts`.
    pub fn of(manifest_bytes: Option<&[u8]>, opts: &CiOptions) -> Self {
        let hex = |b: &[u8]| format!("{:016x}", runlog::shard::fnv1a(b));
        let cands: Vec<String> = opts
            .candidates
            .iter()
            .map(|v| {
                format!(
                    "{}\t{}@{} {}",
                    v.label,
                    v.spec.name,
                    v.spec.version,
                    v.overrides_json()
                )
            })
            .collect();
        Self {
            manifest: manifest_bytes.map_or_else(|| "none".into(), hex),
            candidates: hex(cands.join("\n").as_bytes()),
            plant: opts
                .plant
                .as_ref()
                .map_or_else(|| "none".into(), |(_, f)| hex(f.to_toml().as_bytes())),
        }
    }
}

impl CiReport {
    /// Count of logs per status.
    pub fn counts(&self) -> (usize, usize, usize) {
        let mut c = (0, 0, 0);
        for l in &self.logs {
            match l.status() {
                Status::Pass => c.0 += 1,
                Status::Fail => c.1 += 1,
                Status::Error => c.2 += 1,
            }
        }
        c
    }

    /// 0 all pass, 1 any failure (or regressions `--bless` did not write), 2 any error
    /// (or a refused `--bless`).
    pub fn exit_code(&self) -> u8 {
        if !self.refused.is_empty() {
            return 2;
        }
        match self.counts() {
            (_, _, e) if e > 0 => 2,
            (_, f, _) if f > 0 => 1,
            _ => 0,
        }
    }
}

/// Options of [`run_ci`].
#[derive(Debug, Clone, Default)]
pub struct CiOptions {
    /// Rewrite the expectations.
    pub bless: bool,
    /// With `bless`: write regressions too (they are printed as regressions).
    pub accept_regressions: bool,
    /// Candidate controllers scored against the baseline's expectations.
    pub candidates: Vec<Variant>,
    /// A plant file every log's closed loop and fidelity run on, in place of its own plant
    /// and of the manifest's `plant` (path, file).
    pub plant: Option<(std::path::PathBuf, runlog::plant_file::PlantFile)>,
    /// Evaluate only the logs whose file name this shard owns (not with `bless`).
    pub shard: Option<Shard>,
}

/// The `.mcap` files of `dir`, sorted.
fn list_logs(dir: &Path) -> Result<Vec<String>> {
    let rd =
        std::fs::read_dir(dir).map_err(|e| ReplayError::io(dir, "listing the golden logs", e))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| ReplayError::io(dir, "listing the golden logs", e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".mcap") && e.path().is_file() {
            out.push(name);
        }
    }
    out.sort();
    Ok(out)
}

/// A description for a log new to the manifest, from its metadata.
fn describe_new(dir: &Path, file: &str) -> String {
    schema::Log::open(&dir.join(file))
        .ok()
        .and_then(|l| l.metadata().get("scenario_name").cloned())
        .map_or_else(
            || "added by --bless".to_string(),
            |n| format!("{n} (added by --bless)"),
        )
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".into())
}

/// Runs the gate over `dir` (see the [module documentation](self)).
pub fn run_ci(dir: &Path, opts: &CiOptions) -> Result<CiReport> {
    let t0 = Instant::now();
    let mpath = dir.join(MANIFEST);
    if opts.bless && opts.shard.is_some() {
        return Err(ReplayError::input(
            "--bless",
            "cannot be sharded (--shard): blessing rewrites the one manifest from every \
             log's results; bless in one unsharded run",
        ));
    }
    let manifest = if mpath.exists() || !opts.bless {
        Manifest::load(&mpath)?
    } else {
        Manifest::default()
    };
    let files = list_logs(dir)?;
    let mut entries: Vec<(Entry, bool)> = manifest.logs.iter().map(|e| (e.clone(), true)).collect();
    for f in &files {
        if !manifest.logs.iter().any(|e| &e.file == f) {
            entries.push((Entry::new(f, describe_new(dir, f)), false));
        }
    }
    if entries.is_empty() {
        return Err(ReplayError::input(
            mpath.display().to_string(),
            format!(
                "no golden logs: the manifest lists none and {} holds no .mcap file, so the \
                 gate would check nothing",
                dir.display()
            ),
        ));
    }
    let shard = opts.shard.unwrap_or_default();
    let order: Vec<String> = entries.iter().map(|(e, _)| e.file.clone()).collect();
    let manifest_bytes = if mpath.exists() {
        Some(std::fs::read(&mpath).map_err(|e| ReplayError::io(&mpath, "reading", e))?)
    } else {
        None
    };
    let fingerprints = Fingerprints::of(manifest_bytes.as_deref(), opts);
    entries.retain(|(e, _)| shard.owns(&shard_key(Path::new(&e.file))));
    let mut logs: Vec<LogResult> = entries
        .par_iter()
        .map(|(e, listed)| {
            if !files.contains(&e.file) {
                return LogResult {
                    file: e.file.clone(),
                    description: e.description.clone(),
                    cases: vec![Case::error(
                        "load",
                        format!(
                            "{}: listed in {MANIFEST} but not found",
                            dir.join(&e.file).display()
                        ),
                    )],
                    actual: None,
                };
            }
            let mut r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                evaluate::evaluate(&manifest, dir, e, opts)
            }))
            .unwrap_or_else(|p| LogResult {
                file: e.file.clone(),
                description: e.description.clone(),
                cases: vec![Case::error(
                    "load",
                    format!(
                        "{}: replaying it panicked ({}): a bug on this input; report it with \
                         the log",
                        dir.join(&e.file).display(),
                        panic_message(p.as_ref())
                    ),
                )],
                actual: None,
            });
            if !listed && !opts.bless {
                r.cases.insert(
                    0,
                    Case {
                        name: "manifest".into(),
                        status: Status::Fail,
                        summary: "not in manifest".into(),
                        details: vec![format!(
                            "{} is not in {MANIFEST}: add it with --bless",
                            e.file
                        )],
                        time: 0.0,
                    },
                );
            }
            r
        })
        .collect();

    let b = if opts.bless {
        bless::bless(&manifest, &mpath, &entries, &mut logs, opts)?
    } else {
        bless::Blessing::default()
    };
    Ok(CiReport {
        dir: dir.to_path_buf(),
        logs,
        changes: b.changes,
        bless: opts.bless,
        blessed: b.blessed,
        refused: b.refused,
        unblessed: b.unblessed,
        time: t0.elapsed().as_secs_f64(),
        shard,
        entries: order,
        fingerprints,
    })
}
