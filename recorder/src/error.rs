//! The recorder library's errors. Each names the file, field, flag or device and what was
//! wrong with it. As in `schema`'s errors, the underlying error is the `source()`, not
//! repeated in the message, so the binary's `{:#}` prints each cause once; [`chain`] gives
//! the same text for a status line or a test.

use crate::roles::RoleError;
use crate::DbcError;
use std::path::PathBuf;

/// A trial configuration (or a command line's trial setting) that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// A value outside what it must be: `WHAT: must be RULE`, where `WHAT` names the
    /// field (`[log] rotate_mb = 0`, `allowed_tx[2] = 0x800`, `--duration 0`).
    #[error("{what}: must be {rule}")]
    Invalid {
        /// The field and its value.
        what: String,
        /// What it must be.
        rule: String,
    },
    /// The file could not be read.
    #[error("reading trial config {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The TOML does not parse or has an unknown field.
    #[error("trial config {origin}")]
    Toml {
        /// The file (or the built-in example).
        origin: String,
        /// The parser's message (with line and column).
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The configuration's DBC file.
    #[error("trial config {origin}")]
    Dbc {
        /// The trial config file.
        origin: String,
        /// Why the DBC was refused.
        #[source]
        source: DbcError,
    },
    /// The built-in DBC (a build defect, never user input).
    #[error("built-in DBC")]
    BuiltinDbc(#[source] DbcError),
    /// The role table file, or the roles against the DBC.
    #[error("trial config {origin}{context}")]
    Roles {
        /// The trial config file.
        origin: String,
        /// `: roles against FILE.dbc` when the roles do not fit the DBC, else empty.
        context: String,
        /// Why.
        #[source]
        source: RoleError,
    },
    /// The `[model]` scenario.
    #[error("trial config {origin}: [model]")]
    Model {
        /// The trial config file.
        origin: String,
        /// Why.
        #[source]
        source: plant::ScenarioError,
    },
    /// The `[machine]` table.
    #[error("trial config {origin}: [machine]")]
    Machine {
        /// The trial config file.
        origin: String,
        /// Why.
        #[source]
        source: plant::ScenarioError,
    },
    /// An injection of `[sim] injections` does not parse.
    #[error("trial config {origin}: [sim] injections[{index}]")]
    Injection {
        /// The trial config file.
        origin: String,
        /// Its index in the list.
        index: usize,
        /// Why.
        #[source]
        source: InjectionError,
    },
    /// The controller spec or its parameters.
    #[error(transparent)]
    Controller(#[from] controller::registry::RegistryError),
    /// A [`TrialError::Invalid`] (or controller error) found while loading a file.
    #[error("trial config {origin}")]
    In {
        /// The trial config file.
        origin: String,
        /// The error.
        #[source]
        source: Box<TrialError>,
    },
}

impl TrialError {
    /// A [`TrialError::Invalid`].
    pub fn invalid(what: impl Into<String>, rule: impl Into<String>) -> Self {
        Self::Invalid {
            what: what.into(),
            rule: rule.into(),
        }
    }

    /// This error as found in the file `origin`.
    pub fn in_file(self, origin: &str) -> Self {
        Self::In {
            origin: origin.to_string(),
            source: Box::new(self),
        }
    }
}

/// An injected fault's text (`KIND@T[:DURATION]`) that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InjectionError {
    /// No `@`.
    #[error("injection `{0}`: expected KIND@T[:DURATION]")]
    Form(String),
    /// A kind that does not exist.
    #[error("injection `{text}`: unknown kind `{kind}` ({known})")]
    Kind {
        /// The whole text.
        text: String,
        /// The kind given.
        kind: String,
        /// The kinds there are.
        known: String,
    },
    /// A start or duration that is not a time >= 0.
    #[error("injection `{text}`: {what} `{value}` is not a time >= 0")]
    Time {
        /// The whole text.
        text: String,
        /// `start` or `duration`.
        what: &'static str,
        /// The value given.
        value: String,
    },
}

/// The simulated machine cannot be built from its configuration.
#[derive(Debug, thiserror::Error)]
pub enum MachineError {
    /// The scenario (plant, set-points) is invalid.
    #[error(transparent)]
    Scenario(#[from] plant::ScenarioError),
    /// The roles do not fit the DBC.
    #[error(transparent)]
    Roles(#[from] RoleError),
    /// A period or timeout of the machine that is not a time > 0.
    #[error("machine: `{name}` = {value} must be a time > 0")]
    Time {
        /// The setting.
        name: &'static str,
        /// Its value [s].
        value: f64,
    },
}

/// A recording that cannot start (nothing was sent; files already written are finished).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The trial's controller cannot be built.
    #[error(transparent)]
    Controller(#[from] controller::registry::RegistryError),
    /// The roles do not fit the DBC.
    #[error(transparent)]
    Roles(#[from] RoleError),
    /// The simulated machine cannot be built.
    #[error(transparent)]
    Machine(#[from] MachineError),
    /// The allow-list lacks a frame the recorder must send every tick.
    #[error(
        "the allow-list (the trial config's `allowed_tx`: [{allowed}]) lacks the {what} \
         0x{id:X} ({name}): the recorder must send it every tick (or record --listen-only)"
    )]
    AllowList {
        /// The allowed IDs, `0x200, 0x7A0`.
        allowed: String,
        /// `spool command` or `heartbeat`.
        what: &'static str,
        /// The missing ID.
        id: u32,
        /// Its DBC message name.
        name: String,
    },
    /// The controller's period is not a time > 0.
    #[error("controller period {0} s: must be > 0")]
    Period(f64),
    /// The output directory cannot be used.
    #[error("output directory {}", path.display())]
    OutDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

/// A real-time setting the process is not permitted (the recorder runs on without it and
/// says so).
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// `sched_setscheduler(SCHED_FIFO)` refused.
    #[error(
        "SCHED_FIFO priority {priority} not permitted ({cause}); running with the default \
         scheduler (give the process CAP_SYS_NICE or an rtprio limit)"
    )]
    Fifo {
        /// The priority asked for.
        priority: i32,
        /// The kernel's answer (in the message: the recorder runs on, this is a warning).
        cause: std::io::Error,
    },
    /// `mlockall` refused.
    #[error(
        "mlockall not permitted ({0}); memory may page (raise RLIMIT_MEMLOCK or give \
         CAP_IPC_LOCK)"
    )]
    Mlock(std::io::Error),
}

/// A log file that cannot be created, written or finished (the writer notes it and goes
/// on with the next file).
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// An I/O step on a file failed.
    #[error("{}: {what}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The step (`creating`, `flushing`, `syncing`, …).
        what: &'static str,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer failed (its error names the file).
    #[error(transparent)]
    Log(#[from] schema::SchemaError),
    /// Every file name of the sequence is taken.
    #[error("{}: no free `{stem}-NNN.mcap` name after 1000 tries", dir.display())]
    NoFreeName {
        /// The output directory.
        dir: PathBuf,
        /// The file stem.
        stem: String,
    },
    /// The file index would overflow.
    #[error("{}: no file index left", dir.display())]
    NoIndex {
        /// The output directory.
        dir: PathBuf,
    },
}

/// An error with its chain of causes, `a: b: c` ([`schema::error_chain`]).
pub use schema::error_chain as chain;
