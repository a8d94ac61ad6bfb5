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
    #[error("{file}: plant parameters (metadata key `plant`): {error}")]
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

    /// Writing a log (or a report) failed: the message holds the whole cause.
    #[error("writing {}: {}", path.display(), schema::error_chain(error))]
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

/// Runs `f`, turning a panic inside it (a bug of a controller version or of the plant on
/// this input: a regression tool must report it, not crash) into an error naming the
/// file, what ran and the tick `tick` holds when it happened.
pub fn guard<T>(
    file: &str,
    what: &str,
    tick: &std::cell::Cell<u64>,
    f: impl FnOnce() -> T,
) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| {
        let msg = p
            .downcast_ref::<&str>()
            .map(|s| (*s).to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        ReplayError::Unusable {
            file: file.to_string(),
            why: format!(
                "{what} panicked at tick {} ({msg}): a bug on this input; report it with \
                 the log",
                tick.get()
            ),
        }
    })
}

/// Result of replay operations.
pub type Result<T, E = ReplayError> = std::result::Result<T, E>;
