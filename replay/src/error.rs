//! The error type of replay. Every variant names the file, the key or the controller
//! spec it is about and what is wrong, so that the CLI can print it once with `{:#}` and
//! a user knows what to fix. All of them map to exit code 2.

use std::path::PathBuf;

/// What can go wrong while loading logs, building controller variants, replaying or
/// writing outputs.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read or interpreted as a run (I/O, not MCAP, truncated,
    /// newer schema, missing channel or metadata...).
    #[error(transparent)]
    Log(#[from] runlog::RunLogError),

    /// The log is readable but does not hold what replay needs.
    #[error("{file}: {why}")]
    Unusable {
        /// The log.
        file: String,
        /// What is missing or inconsistent, and what to do.
        why: String,
    },

    /// A controller spec (`NAME@VERSION[,KEY=VALUE…]`) or variant is wrong.
    #[error("{context}: {error}")]
    Controller {
        /// Where the spec came from (`--controller smc@2`, `variants.toml: variant 3`...).
        context: String,
        /// What the registry said.
        error: controller::RegistryError,
    },

    /// The plant could not be built from the log's parameters (or perturbed ones).
    #[error("{file}: plant parameters: {error}")]
    Plant {
        /// The log.
        file: String,
        /// The validation error, naming the field.
        error: hydraulics::ParamError,
    },

    /// A text input (variants file, manifest, `--grid`...) is malformed.
    #[error("{what}: {why}")]
    Input {
        /// The file or option concerned.
        what: String,
        /// What is wrong with it.
        why: String,
    },

    /// Reading or writing a file failed.
    #[error("{}: {what}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        error: std::io::Error,
    },

    /// Writing a log failed.
    #[error("writing {}: {error}", path.display())]
    Write {
        /// The log being written.
        path: PathBuf,
        /// The log format's error.
        error: schema::SchemaError,
    },
}

impl ReplayError {
    /// An I/O error on `path` while doing `what`.
    pub fn io(path: impl Into<PathBuf>, what: &'static str, error: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            what,
            error,
        }
    }

    /// A malformed input.
    pub fn input(what: impl Into<String>, why: impl Into<String>) -> Self {
        Self::Input {
            what: what.into(),
            why: why.into(),
        }
    }
}

/// Result of replay operations.
pub type Result<T, E = ReplayError> = std::result::Result<T, E>;
