//! Run metadata: the string key/values stored in the log's `excavlog` metadata record.
//!
//! The writer always adds [`keys::SCHEMA_VERSION`] and, unless the caller gives one,
//! [`keys::SOFTWARE_VERSION`]. Callers add what describes the run: its [`RunKind`], the
//! controller and plant parameters and the scenario (as JSON), so that a log replays
//! without guessing what ran.

use std::{collections::BTreeMap, fmt, str::FromStr};

/// Name of the MCAP metadata record that holds the run metadata.
pub const METADATA_NAME: &str = "excavlog";

/// Well-known metadata keys.
pub mod keys {
    /// Format version of the log, a positive integer as text (see [`crate::SCHEMA_VERSION`]).
    /// Set by the writer.
    pub const SCHEMA_VERSION: &str = "schema_version";
    /// Version of the software that wrote the log (default: this crate's version).
    pub const SOFTWARE_VERSION: &str = "software_version";
    /// What produced the log: `sim`, `record` or `replay` (see [`super::RunKind`]).
    pub const KIND: &str = "kind";
    /// The controller's name, version and parameters, as JSON.
    pub const CONTROLLER: &str = "controller";
    /// The plant's name and parameters, as JSON (simulations and closed-loop replays).
    pub const PLANT: &str = "plant";
    /// The scenario (set-points, duration, options), as JSON.
    pub const SCENARIO: &str = "scenario";
    /// The simulated machine the run was recorded on, as JSON `{"model": NAME, "params":
    /// …}` (`params` for models other than `paper-swing`, whose are in [`PLANT`]): set
    /// when the machine was simulated in the process (`sim`, `record --bus sim`); absent
    /// for a real machine or one behind a bus.
    pub const MACHINE: &str = "machine";
    /// Where a closed-loop replay's plant came from when it was not the log's own: the
    /// plant file's path and its calibration provenance (logs, fitted parameters,
    /// residuals), as JSON (see `runlog::plant_file`).
    pub const PLANT_CALIBRATION: &str = "plant_calibration";
}

/// What produced a log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RunKind {
    /// A simulation against a built-in plant.
    Sim,
    /// A trial recorded on the machine by the recorder daemon.
    Record,
    /// A replay of a recorded log (open or closed loop).
    Replay,
}

impl RunKind {
    /// The value stored under [`keys::KIND`].
    pub const fn as_str(self) -> &'static str {
        match self {
            RunKind::Sim => "sim",
            RunKind::Record => "record",
            RunKind::Replay => "replay",
        }
    }
}

impl fmt::Display for RunKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The text is not one of `sim`, `record`, `replay`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown run kind `{0}` (expected sim, record or replay)")]
pub struct UnknownRunKind(pub String);

impl FromStr for RunKind {
    type Err = UnknownRunKind;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sim" => Ok(RunKind::Sim),
            "record" => Ok(RunKind::Record),
            "replay" => Ok(RunKind::Replay),
            other => Err(UnknownRunKind(other.to_owned())),
        }
    }
}

/// Key/values describing a run, written once at the start of the log.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunMetadata {
    /// The entries, sorted by key. [`keys::SCHEMA_VERSION`] must not be among them: the writer
    /// sets it.
    pub entries: BTreeMap<String, String>,
}

impl RunMetadata {
    /// Empty metadata (the writer still adds the schema and software versions).
    pub fn new() -> Self {
        Self::default()
    }

    /// Metadata with [`keys::KIND`] set.
    pub fn with_kind(kind: RunKind) -> Self {
        Self::new().with(keys::KIND, kind.as_str())
    }

    /// Sets `key` to `value`, replacing any previous value; returns `self` for chaining.
    pub fn with(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.set(key, value);
        self
    }

    /// Sets `key` to `value`, replacing any previous value.
    pub fn set(&mut self, key: impl Into<String>, value: impl Into<String>) -> &mut Self {
        self.entries.insert(key.into(), value.into());
        self
    }

    /// The value of `key`, if set.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries.get(key).map(String::as_str)
    }
}
