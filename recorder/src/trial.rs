//! The trial configuration (TOML): which DBC and signals, which IDs may be sent, which
//! controller with which parameters, the built-in plant that models the machine (for
//! replay and for the simulated machine), logging, real-time and safety settings.

use crate::dbc::Dbc;
use crate::machine::Injection;
use crate::roles::Roles;
use controller::{registry, Smc, SmcParams};
use plant::Scenario;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The example trial shipped with the recorder: the simulated machine, the paper's
/// scenario with Setting B.
pub const EXAMPLE_TRIAL: &str = include_str!("../trials/sim-paper-b.toml");

/// Logging settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSettings {
    /// Start a new file after this many MiB.
    pub rotate_mb: f64,
    /// Start a new file after this many seconds.
    pub rotate_s: f64,
    /// Close a chunk at least this often [s] (what a power cut can lose).
    pub chunk_s: f64,
    /// Capacity of the queue between the control thread and the writer [records].
    pub queue: usize,
}

impl Default for LogSettings {
    fn default() -> Self {
        Self {
            rotate_mb: 512.0,
            rotate_s: 900.0,
            chunk_s: 1.0,
            queue: 1 << 16,
        }
    }
}

/// Real-time settings of the control thread.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// SCHED_FIFO priority (1-99); 0 leaves the default scheduler.
    pub fifo_priority: i32,
    /// Lock all memory (`mlockall`) so the loop never page-faults.
    pub mlockall: bool,
}

/// Safety settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySettings {
    /// A gyro sample older than this many periods is stale (SPEC §8: 2).
    pub stale_periods: u64,
}

impl Default for SafetySettings {
    fn default() -> Self {
        Self { stale_periods: 2 }
    }
}

/// The simulated machine's extra settings (`--bus sim` and `excavlog machine`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSettings {
    /// When the simulated operator enables [s].
    pub enable_at: f64,
    /// Faults to inject, `KIND@T[:DURATION]`.
    pub injections: Vec<String>,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            enable_at: 0.5,
            injections: Vec::new(),
        }
    }
}

/// A trial configuration. Unknown keys are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrialConfig {
    /// Trial identifier (file names, metadata).
    pub trial_id: String,
    /// Who runs the trial.
    pub operator: String,
    /// Which machine.
    pub machine_id: String,
    /// DBC file, relative to the config file; absent: the built-in `excavator.dbc`.
    pub dbc: Option<PathBuf>,
    /// Role table (TOML), relative to the config file; absent: the built-in roles.
    pub roles: Option<PathBuf>,
    /// IDs the recorder may transmit; absent: the spool command and the heartbeat.
    pub allowed_tx: Option<Vec<u32>>,
    /// Controller version and overrides, `NAME@VERSION[,KEY=VALUE…]`.
    pub controller: String,
    /// The controller's parameters before the spec's overrides.
    pub controller_params: SmcParams,
    /// The built-in plant that models the machine and the set-point schedule the
    /// simulated operator follows.
    pub model: Scenario,
    /// The simulated machine's operator timing and injected faults.
    pub sim: SimSettings,
    /// Logging.
    pub log: LogSettings,
    /// Real-time scheduling.
    pub rt: RtSettings,
    /// Safety.
    pub safety: SafetySettings,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            trial_id: "trial".into(),
            operator: String::new(),
            machine_id: String::new(),
            dbc: None,
            roles: None,
            allowed_tx: None,
            controller: "smc@1".into(),
            controller_params: SmcParams::default(),
            model: Scenario::default(),
            sim: SimSettings::default(),
            log: LogSettings::default(),
            rt: RtSettings::default(),
            safety: SafetySettings::default(),
        }
    }
}

/// A trial configuration with its files loaded and checked.
#[derive(Debug, Clone)]
pub struct LoadedTrial {
    /// The configuration.
    pub config: TrialConfig,
    /// Its TOML text (attached to the log).
    pub text: String,
    /// The DBC.
    pub dbc: Dbc,
    /// Name of the DBC file (attachment name).
    pub dbc_name: String,
    /// The role table.
    pub roles: Roles,
    /// Injected faults of the simulated machine.
    pub injections: Vec<Injection>,
}

impl LoadedTrial {
    /// Parses and checks a trial configuration; `base` is the folder relative paths start
    /// from. Every error names the file, field or value.
    pub fn from_toml(text: &str, origin: &str, base: &Path) -> Result<Self, String> {
        let config: TrialConfig =
            toml::from_str(text).map_err(|e| format!("trial config {origin}: {e}"))?;
        let (dbc, dbc_name) = match &config.dbc {
            Some(p) => {
                let path = base.join(p);
                let d = Dbc::from_file(&path).map_err(|e| format!("trial config {origin}: {e}"))?;
                let name = path
                    .file_name()
                    .map_or("machine.dbc".into(), |n| n.to_string_lossy().into_owned());
                (d, name)
            }
            None => (
                crate::excavator_dbc().map_err(|e| format!("built-in DBC: {e}"))?,
                "excavator.dbc".to_string(),
            ),
        };
        let roles = match &config.roles {
            Some(p) => {
                Roles::from_file(base.join(p)).map_err(|e| format!("trial config {origin}: {e}"))?
            }
            None => Roles::default(),
        };
        crate::roles::RoleCodecs::new(&dbc, &roles)
            .map_err(|e| format!("trial config {origin}: roles against {dbc_name}: {e}"))?;
        config
            .model
            .validate()
            .map_err(|e| format!("trial config {origin}: [model]: {e}"))?;
        let injections = config
            .sim
            .injections
            .iter()
            .map(|s| Injection::parse(s).map_err(|e| format!("trial config {origin}: [sim] {e}")))
            .collect::<Result<Vec<_>, _>>()?;
        if !(config.sim.enable_at.is_finite() && config.sim.enable_at >= 0.0) {
            return Err(format!(
                "trial config {origin}: [sim] enable_at = {} must be a time >= 0",
                config.sim.enable_at
            ));
        }
        let loaded = Self {
            text: text.to_string(),
            config,
            dbc,
            dbc_name,
            roles,
            injections,
        };
        loaded
            .build_controller()
            .map_err(|e| format!("trial config {origin}: {e}"))?;
        let l = &loaded.config.log;
        for (name, v) in [
            ("log.rotate_mb", l.rotate_mb),
            ("log.rotate_s", l.rotate_s),
            ("log.chunk_s", l.chunk_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("trial config {origin}: `{name}` = {v} must be > 0"));
            }
        }
        if l.queue < 16 {
            return Err(format!(
                "trial config {origin}: `log.queue` = {} must be at least 16",
                l.queue
            ));
        }
        if !(0..=99).contains(&loaded.config.rt.fifo_priority) {
            return Err(format!(
                "trial config {origin}: `rt.fifo_priority` = {} must be 0 (off) to 99",
                loaded.config.rt.fifo_priority
            ));
        }
        if loaded.config.safety.stale_periods == 0 {
            return Err(format!(
                "trial config {origin}: `safety.stale_periods` must be at least 1"
            ));
        }
        Ok(loaded)
    }

    /// Loads a trial configuration file.
    pub fn from_file(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("reading trial config {}: {e}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_toml(&text, &path.display().to_string(), base)
    }

    /// The shipped example trial (simulated machine, the paper's scenario, Setting B).
    pub fn example() -> Result<Self, String> {
        let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("trials");
        Self::from_toml(EXAMPLE_TRIAL, "trials/sim-paper-b.toml (built in)", &base)
    }

    /// The controller the configuration names.
    pub fn build_controller(&self) -> Result<Smc, registry::RegistryError> {
        registry::build(
            &registry::parse_spec(&self.config.controller)?,
            &self.config.controller_params,
        )
    }

    /// The IDs the recorder may send: the configured list, or the spool command and the
    /// heartbeat of the role table.
    pub fn allowed_tx(&self) -> Vec<(u32, bool)> {
        let codecs = crate::roles::RoleCodecs::new(&self.dbc, &self.roles);
        match (&self.config.allowed_tx, codecs) {
            (Some(ids), Ok(c)) => ids
                .iter()
                .map(|id| {
                    let ext = [c.spool.message(), c.status.message()]
                        .iter()
                        .find(|m| m.id() == *id)
                        .is_some_and(|m| m.is_extended());
                    (*id, ext)
                })
                .collect(),
            (Some(ids), Err(_)) => ids.iter().map(|id| (*id, *id > 0x7FF)).collect(),
            (None, Ok(c)) => vec![
                (c.spool.message().id(), c.spool.message().is_extended()),
                (c.status.message().id(), c.status.message().is_extended()),
            ],
            (None, Err(_)) => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_trial_loads() {
        let t = LoadedTrial::example().unwrap();
        assert_eq!(t.config.controller, "smc@1");
        let c = t.build_controller().unwrap();
        assert_eq!(controller::Controller::horizon(&c), 30);
        assert_eq!(t.allowed_tx(), vec![(0x200, false), (0x7A0, false)]);
    }

    #[test]
    fn bad_configs_are_named() {
        let base = Path::new(".");
        let cases = [
            ("bogus = 1", "bogus"),
            ("[controller_params]\nh = -1.0", "`h`"),
            ("controller = \"pid@1\"", "pid@1"),
            ("[log]\nqueue = 1", "log.queue"),
            ("[sim]\ninjections = [\"smoke@1\"]", "smoke"),
            ("dbc = \"/nonexistent.dbc\"", "nonexistent.dbc"),
            ("[model.plant]\nk_s = 0.0", "k_s"),
        ];
        for (text, needle) in cases {
            let e = LoadedTrial::from_toml(text, "t.toml", base).unwrap_err();
            assert!(e.contains(needle) && e.contains("t.toml"), "{text}: {e}");
        }
    }
}
