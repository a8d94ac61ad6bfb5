//! Reading logs for analysis: a [`LoadedRun`] is one log read strictly (every chunk CRC
//! checked, format version known), with its run id and, when it describes a controlled
//! run, the per-tick series and SPEC §7 scores.
//!
//! A run's id comes from the log's content, not its file name ([`content_run_id`]): the
//! trial id (or scenario name) the log names, then 12 hex digits of the SHA-256 of the
//! file's bytes. The same log gets the same id wherever it lies, two different logs get
//! different ids (the full digest is kept, and export checks it), and the id is never
//! a number to a dataset reader that infers partition types.
//!
//! A log that is not a controlled run (no controller metadata, no ticks) still loads: its
//! tables export and its CAN frames show, only the scores and series are absent
//! ([`LoadedRun::run_problem`] says why).

use crate::error::{AnalysisError, Result};
use runlog::LogRun;
use schema::Log;
use scores::SegmentScores;
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One log, read and ready for every kind of analysis.
#[derive(Debug, Clone)]
pub struct LoadedRun {
    /// The path as given.
    pub path: PathBuf,
    /// Identifier of the run in datasets and recordings, safe as a path segment and a
    /// Hive partition value (`[A-Za-z0-9._-]`): [`content_run_id`] for logs opened by
    /// [`open_logs`], or the id a caller gave.
    pub run_id: String,
    /// Name of the run for people (entity paths in a Rerun recording, legends, report
    /// headings): the file stem made safe by [`sanitize_run_id`], unique within one
    /// [`open_logs`] call (`-2`, `-3`… on repeats). Not stable across calls: datasets use
    /// [`Self::run_id`].
    pub label: String,
    /// SHA-256 of the file's bytes, lowercase hex (empty for a log wrapped from memory
    /// by [`Self::from_log`]).
    pub content_sha256: String,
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
        let mut r = Self::open_identified(path)?;
        r.label = run_id.clone();
        r.run_id = run_id;
        Ok(r)
    }

    /// Reads the log at `path` (a file, or an object-storage URL); its run id is
    /// [`content_run_id`].
    pub fn open_identified(path: &Path) -> Result<Self> {
        if path.is_dir() {
            return Err(AnalysisError::Input {
                file: path.display().to_string(),
                why: "is a directory, not a log file".into(),
            });
        }
        // A local file, or an object (`s3://…`) read by ranges.
        let bytes = crate::store::read_log_bytes(path)?;
        let log = Log::from_bytes_named(&bytes, &path.display().to_string())?;
        let sha = hex(&Sha256::digest(&bytes));
        let id = content_run_id(&log, path, &sha);
        let mut r = Self::from_log(path.to_path_buf(), id, log);
        r.label = sanitize_run_id(&stem(path));
        r.content_sha256 = sha;
        Ok(r)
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
            label: run_id.clone(),
            run_id,
            content_sha256: String::new(),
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

/// The file stem of `path`, lossily as text.
fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Lowercase hex of `bytes`.
fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(bytes.len() * 2), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

/// Hex digits of the content digest in a run id (48 bits: a collision among a million
/// logs has odds near 2e-3; export compares the full digest, so one is refused, not
/// merged).
pub const RUN_ID_HASH_DIGITS: usize = 12;

/// The run id of `log`, whose file `path` has SHA-256 `sha256_hex`: the log's name (its
/// `trial_id`, else its `scenario_name`, else the file stem), made safe by
/// [`sanitize_run_id`], then `-` and the first [`RUN_ID_HASH_DIGITS`] hex digits of the
/// digest. The `-` and the hex digits keep it a string to pyarrow and DuckDB whatever the
/// name is (`001` gives `001-3fa2…`, not the integer 1).
pub fn content_run_id(log: &Log, path: &Path, sha256_hex: &str) -> String {
    let meta = log.metadata();
    let name = ["trial_id", "scenario_name"]
        .iter()
        .filter_map(|k| meta.get(*k))
        .map(|v| v.trim())
        .find(|v| !v.is_empty())
        .map(str::to_string)
        .unwrap_or_else(|| stem(path));
    let hash: String = sha256_hex.chars().take(RUN_ID_HASH_DIGITS).collect();
    format!("{}-{hash}", sanitize_run_id(&name))
}

/// What [`open_logs`] read.
#[derive(Debug, Default)]
pub struct Opened {
    /// The logs read, in the order given, each once.
    pub runs: Vec<LoadedRun>,
    /// One error per log that cannot be read, naming its file.
    pub errors: Vec<AnalysisError>,
    /// Logs left out because an earlier argument is the same log (same bytes):
    /// `(path, path of the one kept)`.
    pub duplicates: Vec<(PathBuf, PathBuf)>,
}

/// Reads every log, each with its [`content_run_id`]. A log that fails is reported in
/// the error list with the file named; the others are returned, so a caller can go on
/// and still exit with an error. A log given twice (the same path, or a copy) is read
/// once and the repeat listed in [`Opened::duplicates`].
pub fn open_logs(paths: &[PathBuf]) -> Opened {
    let mut out = Opened::default();
    let mut seen: BTreeMap<String, PathBuf> = BTreeMap::new();
    let mut labels = BTreeSet::new();
    for p in paths {
        match LoadedRun::open_identified(p) {
            Ok(mut r) => {
                if let Some(first) = seen.get(&r.content_sha256) {
                    out.duplicates.push((p.clone(), first.clone()));
                } else {
                    seen.insert(r.content_sha256.clone(), p.clone());
                    let base = r.label.clone();
                    let mut k = 2;
                    while !labels.insert(r.label.clone()) {
                        r.label = format!("{base}-{k}");
                        k += 1;
                    }
                    out.runs.push(r);
                }
            }
            Err(e) => out.errors.push(e),
        }
    }
    out
}

/// [`open_logs`] without the list of repeats: `(runs, errors)`.
pub fn open_all(paths: &[PathBuf]) -> (Vec<LoadedRun>, Vec<AnalysisError>) {
    let o = open_logs(paths);
    (o.runs, o.errors)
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
    }

    #[test]
    fn hex_is_lowercase_two_digits_per_byte() {
        assert_eq!(hex(&[0x00, 0x0f, 0xa0, 0xff]), "000fa0ff");
    }
}
