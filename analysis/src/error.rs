//! The error type of the crate: every variant names the file (log, output) it is about
//! and what is wrong, so the CLI prints it once and the user knows what to fix.

use std::path::PathBuf;

/// What went wrong while analysing logs or writing outputs.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AnalysisError {
    /// The log could not be read (missing, not MCAP, damaged, newer format...). The message
    /// of the log layer already names the file.
    #[error(transparent)]
    Log(#[from] schema::SchemaError),
    /// The log reads but does not describe a run that can be scored.
    #[error(transparent)]
    Run(#[from] runlog::RunLogError),
    /// The log's content is unusable for what was asked.
    #[error("{file}: {why}")]
    Input {
        /// The log.
        file: String,
        /// What is wrong with it.
        why: String,
    },
    /// The DBC attached to a log does not parse.
    #[error("{file}: the attached DBC `{attachment}` cannot be used")]
    Dbc {
        /// The log.
        file: String,
        /// The attachment's name.
        attachment: String,
        /// Why, from the DBC codec.
        #[source]
        why: can::DbcError,
    },
    /// An I/O call on an output (or input) path failed.
    #[error("{}: {what}: {source}", path.display())]
    Io {
        /// The path concerned.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Building an Arrow table failed (a bug if it ever happens: the columns are built here).
    #[error("building the `{table}` table: {source}")]
    Arrow {
        /// The table.
        table: String,
        /// What Arrow said.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// Writing a Parquet file failed.
    #[error("{}: writing Parquet: {source}", path.display())]
    Parquet {
        /// The file being written.
        path: PathBuf,
        /// What the Parquet writer said.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// The Rerun SDK refused (file sink, spawning the viewer, serialising).
    #[error("rerun: {what}: {why}")]
    Rerun {
        /// What was being done.
        what: String,
        /// What the SDK said.
        why: String,
    },
    /// Drawing a figure failed.
    #[error("{}: drawing the figure: {why}", path.display())]
    Plot {
        /// The figure file.
        path: PathBuf,
        /// What the plotting library said.
        why: String,
    },
    /// The deadtime cannot be identified from this log.
    #[error("{file}: cannot identify the deadtime: {why}")]
    Identify {
        /// The log.
        file: String,
        /// Why not.
        why: String,
    },
}

impl AnalysisError {
    /// Wraps an I/O error with the path and the action that failed.
    pub fn io(path: impl Into<PathBuf>, what: &'static str, source: std::io::Error) -> Self {
        AnalysisError::Io {
            path: path.into(),
            what,
            source,
        }
    }
}

/// The error and its causes on one line, each cause once: a cause whose text the message
/// already contains is not repeated (some layers put their cause in their message, others
/// only in the chain).
pub fn describe(e: &(dyn std::error::Error + 'static)) -> String {
    let mut msg = e.to_string();
    let mut src = e.source();
    while let Some(s) = src {
        let t = s.to_string();
        if !msg.contains(&t) {
            msg.push_str(": ");
            msg.push_str(&t);
        }
        src = s.source();
    }
    msg
}

/// Result with [`AnalysisError`].
pub type Result<T, E = AnalysisError> = std::result::Result<T, E>;
