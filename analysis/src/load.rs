//! Reading logs for analysis: a [`LoadedRun`] is one log read strictly (every chunk CRC
//! checked, format version known), with its run id and, when it describes a controlled
//! run, the per-tick series and SPEC §7 scores.
//!
//! A log that is not a controlled run (no controller metadata, no ticks) still loads: its
//! tables export and its CAN frames show, only the scores and series are absent
//! ([`LoadedRun::run_problem`] says why).

use crate::error::{AnalysisError, Result};
use runlog::LogRun;
use schema::Log;
use scores::SegmentScores;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// One log, read and ready for every kind of analysis.
#[derive(Debug, Clone)]
pub struct LoadedRun {
    /// The path as given.
    pub path: PathBuf,
    /// Identifier of the run in datasets and recordings: the file stem made safe for a
    /// path segment and a Hive partition value (`[A-Za-z0-9._-]`), unique within one call.
    pub run_id: String,
    /// The whole log.
    pub log: Log,
    /// The log as a controlled run, if it is one.
    pub run: Option<LogRun>,
    /// Why [`Self::run`] is absent, if it is.
    pub run_problem: Option<String>,
    /// SPEC §7 scores per set-point segment (empty without a run).
    pub scores: Vec<SegmentScores>,
}

impl LoadedRun {
    /// Reads the log at `path` with the given run id.
    pub fn open(path: &Path, run_id: String) -> Result<Self> {
        if path.is_dir() {
            return Err(AnalysisError::Input {
                file: path.display().to_string(),
                why: "is a directory, not a log file".into(),
            });
        }
        let log = Log::open(path)?;
        Ok(Self::from_log(path.to_path_buf(), run_id, log))
    }

    /// Wraps a log already read.
    pub fn from_log(path: PathBuf, run_id: String, log: Log) -> Self {
        let (run, run_problem, scores) = match LogRun::from_log(&log) {
            Ok(r) => match r.scores() {
                Ok(s) => (Some(r), None, s),
                Err(e) => (Some(r), Some(e.to_string()), Vec::new()),
            },
            Err(e) => (None, Some(e.to_string()), Vec::new()),
        };
        Self {
            path,
            run_id,
            log,
            run,
            run_problem,
            scores,
        }
    }

    /// The log's name for messages (the path as given).
    pub fn file(&self) -> String {
        self.path.display().to_string()
    }

    /// The run, or an error naming the file and why it is not a controlled run.
    pub fn require_run(&self) -> Result<&LogRun> {
        self.run.as_ref().ok_or_else(|| AnalysisError::Input {
            file: self.file(),
            why: format!(
                "not a controlled run: {}",
                self.run_problem.as_deref().unwrap_or("no controller ticks")
            ),
        })
    }
}

/// A file stem made safe as a path segment and Hive partition value: characters outside
/// `[A-Za-z0-9._-]` become `_`, a leading `.` or `_` (hidden to dataset readers) becomes
/// `r`, and an empty result is `run`.
pub fn sanitize_run_id(stem: &str) -> String {
    let mut s: String = stem
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.starts_with(['.', '_']) {
        s.replace_range(0..1, "r");
    }
    if s.is_empty() {
        s = "run".into();
    }
    s
}

/// Run ids for `paths`: each file's sanitised stem, with `-2`, `-3`… appended to repeats.
pub fn run_ids(paths: &[PathBuf]) -> Vec<String> {
    let mut seen = BTreeSet::new();
    paths
        .iter()
        .map(|p| {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let base = sanitize_run_id(&stem);
            let mut id = base.clone();
            let mut k = 2;
            while !seen.insert(id.clone()) {
                id = format!("{base}-{k}");
                k += 1;
            }
            id
        })
        .collect()
}

/// Reads every log. A log that fails is reported in the error list with the file named;
/// the others are returned, so a caller can go on and still exit with an error.
pub fn open_all(paths: &[PathBuf]) -> (Vec<LoadedRun>, Vec<AnalysisError>) {
    let ids = run_ids(paths);
    let mut runs = Vec::new();
    let mut errors = Vec::new();
    for (p, id) in paths.iter().zip(ids) {
        match LoadedRun::open(p, id) {
            Ok(r) => runs.push(r),
            Err(e) => errors.push(e),
        }
    }
    (runs, errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_safe_and_unique() {
        assert_eq!(sanitize_run_id("extended-B-td300"), "extended-B-td300");
        assert_eq!(sanitize_run_id("a b/c=d"), "a_b_c_d");
        assert_eq!(sanitize_run_id(".hidden"), "rhidden");
        assert_eq!(sanitize_run_id(""), "run");
        let ids = run_ids(&[
            PathBuf::from("x/trial.mcap"),
            PathBuf::from("y/trial.mcap"),
            PathBuf::from("z/trial.mcap"),
        ]);
        assert_eq!(ids, ["trial", "trial-2", "trial-3"]);
    }
}
