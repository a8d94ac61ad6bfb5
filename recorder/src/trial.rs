//! The trial configuration (TOML): which DBC and signals, which IDs may be sent, which
//! controller with which parameters, the built-in plant that models the machine (for
//! replay and for the simulated machine), logging, real-time and safety settings.

use crate::dbc::Dbc;
pub use crate::error::TrialError;
use crate::roles::Roles;
use crate::sim_machine::Injection;
use controller::{registry, Smc, SmcParams};
use plant::Scenario;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The example trial shipped with the recorder: the simulated machine, the paper's
/// scenario with Setting B.
pub const EXAMPLE_TRIAL: &str = include_str!("../trials/sim-paper-b.toml");

/// The ranges of the trial configuration's numbers (besides the `[model]` ones, which are
/// [`plant::limits`]). Each keeps a bad value from dividing by zero, looping without end,
/// allocating without bound or silently switching a check off.
pub mod limits {
    /// `[log] rotate_mb`: 1 MiB to 64 GiB.
    pub const ROTATE_MB: (f64, f64) = (1.0, 65_536.0);
    /// `[log] rotate_s`: 1 s to 30 days.
    pub const ROTATE_S: (f64, f64) = (1.0, plant::limits::TIME_MAX);
    /// `[log] chunk_s`: 10 ms to 1 s (SPEC §8.1: a chunk is written at least every second).
    pub const CHUNK_S: (f64, f64) = (0.01, 1.0);
    /// `[log] queue` [records]: the queue is allocated up front (160 bytes a record), so
    /// at most 160 MB.
    pub const QUEUE: (usize, usize) = (16, 1_000_000);
    /// `[safety] stale_periods`.
    pub const STALE_PERIODS: (u64, u64) = (1, 10);
    /// `[safety] operator_timeout_periods`.
    pub const OPERATOR_TIMEOUT_PERIODS: (u64, u64) = (1, 50);
    /// `[safety] operator_timeout_periods` × the period: at most this [s].
    pub const OPERATOR_TIMEOUT_MAX_S: f64 = 1.0;
    /// `[rt] fifo_priority` (0: the default scheduler).
    pub const FIFO_PRIORITY: (i32, i32) = (0, 99);
    /// `[sim] enable_at`, an injection's start and duration [s]: 0 to 30 days.
    pub const TIME: (f64, f64) = (0.0, plant::limits::TIME_MAX);
    /// `trial_id`: at most this many bytes (the log's file names add `-NNN.mcap.partial`
    /// and must stay under the file systems' 255).
    pub const TRIAL_ID_MAX: usize = 128;
    /// `[sim] injections`: at most this many.
    pub const MAX_INJECTIONS: usize = 1_000;
    /// `allowed_tx`: at most this many IDs, each at most the largest 29-bit ID.
    pub const MAX_ALLOWED_TX: usize = 64;
    /// Largest CAN ID (29 bits).
    pub const MAX_CAN_ID: u32 = 0x1FFF_FFFF;
    /// The recorder's period (`[controller_params] t`, after the controller spec's
    /// overrides) [s]: 1 ms to 1 s.
    pub const PERIOD: (f64, f64) = (plant::limits::PERIOD_MIN, plant::limits::PERIOD_MAX);
    /// A recording's or the simulated machine's `--duration` [s]: > 0, at most 30 days.
    pub const DURATION_MAX: f64 = plant::limits::TIME_MAX;
}

/// `[{section}] {key} = {value}: must be {range}`.
fn range_error(section: &str, key: &str, value: impl std::fmt::Display, range: &str) -> TrialError {
    TrialError::invalid(format!("[{section}] {key} = {value}"), range)
}

/// Checks `trial_id`, which names the log files (`ID-NNN.mcap`): checked before anything
/// runs, so that a trial is never driven without a file to log it to.
fn check_trial_id(id: &str) -> Result<(), TrialError> {
    let ok = !id.is_empty()
        && id.len() <= limits::TRIAL_ID_MAX
        && !id.starts_with('.')
        && !id
            .chars()
            .any(|c| std::path::is_separator(c) || c.is_control());
    if ok {
        Ok(())
    } else {
        Err(TrialError::invalid(
            format!("trial_id = {id:?}"),
            format!(
                "a file name stem: 1 to {} bytes, no path separator or control character, \
                 not starting with `.`",
                limits::TRIAL_ID_MAX
            ),
        ))
    }
}

/// Checks a float against a closed range; NaN and infinities fail.
fn check_f64(
    section: &str,
    key: &str,
    v: f64,
    (lo, hi): (f64, f64),
    unit: &str,
) -> Result<(), TrialError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(range_error(
            section,
            key,
            v,
            &format!("between {lo} and {hi}{unit}"),
        ))
    }
}

/// Checks a time given on a command line (`--duration`): finite, > 0, at most 30 days.
/// The message names the flag.
pub fn check_cli_duration(flag: &str, d: f64) -> Result<(), TrialError> {
    if d.is_finite() && d > 0.0 && d <= limits::DURATION_MAX {
        Ok(())
    } else {
        Err(TrialError::invalid(
            format!("{flag} {d}"),
            format!(
                "a time > 0 and at most {} s (30 days)",
                limits::DURATION_MAX
            ),
        ))
    }
}

/// Checks an injected fault's start and duration (0 to 30 days); `what` names where it
/// came from (`[sim] injections[2]`, `--inject`).
pub fn check_injection(what: &str, i: &Injection) -> Result<(), TrialError> {
    let (lo, hi) = limits::TIME;
    for (name, v) in [("start", i.at), ("duration", i.duration)] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(TrialError::invalid(
                format!("{what}: {name} {v}"),
                format!("between {lo} and {hi} s (30 days)"),
            ));
        }
    }
    Ok(())
}

/// Logging settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSettings {
    /// Start a new file after this many MiB (1 to 65536).
    pub rotate_mb: f64,
    /// Start a new file after this many seconds (1 to 30 days).
    pub rotate_s: f64,
    /// Close a chunk at least this often [s] (what a power cut can lose): 0.01 to 1.
    pub chunk_s: f64,
    /// Capacity of the queue between the control thread and the writer [records]: 16 to
    /// 1 000 000 (allocated up front).
    pub queue: usize,
}

impl LogSettings {
    /// Checks every field against [`limits`]; the error names the field.
    pub fn validate(&self) -> Result<(), TrialError> {
        check_f64(
            "log",
            "rotate_mb",
            self.rotate_mb,
            limits::ROTATE_MB,
            " MiB",
        )?;
        check_f64("log", "rotate_s", self.rotate_s, limits::ROTATE_S, " s")?;
        check_f64("log", "chunk_s", self.chunk_s, limits::CHUNK_S, " s")?;
        let (lo, hi) = limits::QUEUE;
        if !(lo..=hi).contains(&self.queue) {
            return Err(range_error(
                "log",
                "queue",
                self.queue,
                &format!("between {lo} and {hi} records"),
            ));
        }
        Ok(())
    }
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

impl RtSettings {
    /// Checks `fifo_priority` (0 to 99).
    pub fn validate(&self) -> Result<(), TrialError> {
        let (lo, hi) = limits::FIFO_PRIORITY;
        if !(lo..=hi).contains(&self.fifo_priority) {
            return Err(range_error(
                "rt",
                "fifo_priority",
                self.fifo_priority,
                &format!("between {lo} (off) and {hi}"),
            ));
        }
        Ok(())
    }
}

/// Safety settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySettings {
    /// A gyro sample older than this many periods is stale (SPEC §8.1: 2); 1 to 10.
    pub stale_periods: u64,
    /// An operator frame older than this many periods is stale (SPEC §8.1
    /// `operator_timeout`: 5); 1 to 50, and at most 1 s at the trial's period.
    pub operator_timeout_periods: u64,
}

impl Default for SafetySettings {
    fn default() -> Self {
        Self {
            stale_periods: 2,
            operator_timeout_periods: 5,
        }
    }
}

impl SafetySettings {
    /// Checks both fields against [`limits`]; `period` is the recorder's period [s].
    pub fn validate(&self, period: f64) -> Result<(), TrialError> {
        let (lo, hi) = limits::STALE_PERIODS;
        if !(lo..=hi).contains(&self.stale_periods) {
            return Err(range_error(
                "safety",
                "stale_periods",
                self.stale_periods,
                &format!("between {lo} and {hi} periods"),
            ));
        }
        let (lo, hi) = limits::OPERATOR_TIMEOUT_PERIODS;
        if !(lo..=hi).contains(&self.operator_timeout_periods) {
            return Err(range_error(
                "safety",
                "operator_timeout_periods",
                self.operator_timeout_periods,
                &format!("between {lo} and {hi} periods"),
            ));
        }
        let timeout = self.operator_timeout_periods as f64 * period;
        // A little slack so that e.g. 50 periods of 20 ms count as 1 s.
        if timeout > limits::OPERATOR_TIMEOUT_MAX_S * (1.0 + 1e-9) {
            return Err(range_error(
                "safety",
                "operator_timeout_periods",
                self.operator_timeout_periods,
                &format!(
                    "at most {} s, that is at most {} periods at the recorder's period \
                     {period} s (`t` in [controller_params], or a `t=` override in \
                     `controller`), not {timeout} s",
                    limits::OPERATOR_TIMEOUT_MAX_S,
                    (limits::OPERATOR_TIMEOUT_MAX_S / period + 1e-9).floor()
                ),
            ));
        }
        Ok(())
    }

    /// The operator timeout [ns] at `period_ns`.
    pub fn operator_timeout_ns(&self, period_ns: u64) -> u64 {
        self.operator_timeout_periods.saturating_mul(period_ns)
    }
}

/// The simulated machine's extra settings (`--bus sim` and `excavlog machine`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSettings {
    /// When the simulated operator enables [s]: 0 to 30 days.
    pub enable_at: f64,
    /// Faults to inject, `KIND@T[:DURATION]` (start and duration 0 to 30 days); at most
    /// 1000.
    pub injections: Vec<String>,
}

impl SimSettings {
    /// Checks `enable_at` and the number of injections (each is checked when parsed).
    pub fn validate(&self) -> Result<(), TrialError> {
        check_f64("sim", "enable_at", self.enable_at, limits::TIME, " s")?;
        if self.injections.len() > limits::MAX_INJECTIONS {
            return Err(TrialError::invalid(
                format!("[sim] injections: {} of them", self.injections.len()),
                format!("at most {}", limits::MAX_INJECTIONS),
            ));
        }
        Ok(())
    }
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
    /// The simulated machine of `record --bus sim` and `excavlog machine`: `[machine]
    /// model = "swing-compressible"` (with `inertia` and `[machine.compressible]`); absent:
    /// `paper-swing` from `[model.plant]`. Set here, not in `[model]`.
    pub machine: plant::MachineSpec,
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
            machine: plant::MachineSpec::default(),
            sim: SimSettings::default(),
            log: LogSettings::default(),
            rt: RtSettings::default(),
            safety: SafetySettings::default(),
        }
    }
}

impl TrialConfig {
    /// Checks the numbers that need nothing else: `[log]`, `[rt]`, `[sim]`, the
    /// `[safety]` counts, `allowed_tx` and `[controller_params] t`. The error names the
    /// section and the field.
    pub fn validate_numbers(&self) -> Result<(), TrialError> {
        check_trial_id(&self.trial_id)?;
        self.log.validate()?;
        self.rt.validate()?;
        self.sim.validate()?;
        check_f64(
            "controller_params",
            "t",
            self.controller_params.t,
            limits::PERIOD,
            " s (the recorder's period)",
        )?;
        // The counts alone (the timeout in seconds needs the built controller's period).
        self.safety.validate(limits::PERIOD.0)?;
        if let Some(ids) = &self.allowed_tx {
            if ids.len() > limits::MAX_ALLOWED_TX {
                return Err(TrialError::invalid(
                    format!("allowed_tx: {} IDs", ids.len()),
                    format!("at most {}", limits::MAX_ALLOWED_TX),
                ));
            }
            if let Some((k, id)) = ids
                .iter()
                .enumerate()
                .find(|(_, id)| **id > limits::MAX_CAN_ID)
            {
                return Err(TrialError::invalid(
                    format!("allowed_tx[{k}] = {id:#X}"),
                    format!("a CAN ID, at most {:#X}", limits::MAX_CAN_ID),
                ));
            }
        }
        Ok(())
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
    /// from. Every error names the file, field or value; every number is checked against
    /// its range ([`limits`], [`plant::limits`]).
    pub fn from_toml(text: &str, origin: &str, base: &Path) -> Result<Self, TrialError> {
        let config: TrialConfig = toml::from_str(text).map_err(|e| TrialError::Toml {
            origin: origin.to_string(),
            source: Box::new(e),
        })?;
        let bad = |e: TrialError| e.in_file(origin);
        if !config.model.machine.is_default() {
            return Err(bad(TrialError::invalid(
                "[model.machine]",
                "absent: the simulated machine is the trial's `[machine]`",
            )));
        }
        // The machine is part of the scenario the simulated machine runs (and the log's
        // `scenario` metadata says which it was).
        let mut config = config;
        config.model.machine = config.machine;
        // The numbers first: cheap, and nothing below should see an absurd one.
        config.validate_numbers().map_err(bad)?;
        let (dbc, dbc_name) = match &config.dbc {
            Some(p) => {
                let path = base.join(p);
                let d = Dbc::from_file(&path).map_err(|source| TrialError::Dbc {
                    origin: origin.to_string(),
                    source,
                })?;
                let name = path
                    .file_name()
                    .map_or("machine.dbc".into(), |n| n.to_string_lossy().into_owned());
                (d, name)
            }
            None => (
                crate::excavator_dbc().map_err(TrialError::BuiltinDbc)?,
                "excavator.dbc".to_string(),
            ),
        };
        let roles_error = |context: String| {
            move |source| TrialError::Roles {
                origin: origin.to_string(),
                context,
                source,
            }
        };
        let roles = match &config.roles {
            Some(p) => Roles::from_file(base.join(p)).map_err(roles_error(String::new()))?,
            None => Roles::default(),
        };
        crate::roles::RoleCodecs::new(&dbc, &roles)
            .map_err(roles_error(format!(": roles against {dbc_name}")))?;
        config
            .machine
            .validate(config.model.pose)
            .map_err(|source| TrialError::Machine {
                origin: origin.to_string(),
                source,
            })?;
        config
            .model
            .validate()
            .map_err(|source| TrialError::Model {
                origin: origin.to_string(),
                source,
            })?;
        let injections = config
            .sim
            .injections
            .iter()
            .enumerate()
            .map(|(index, s)| {
                let i = Injection::parse(s).map_err(|source| TrialError::Injection {
                    origin: origin.to_string(),
                    index,
                    source,
                })?;
                check_injection(&format!("[sim] injections[{index}] = {s:?}"), &i).map_err(bad)?;
                Ok(i)
            })
            .collect::<Result<Vec<_>, TrialError>>()?;
        let loaded = Self {
            text: text.to_string(),
            config,
            dbc,
            dbc_name,
            roles,
            injections,
        };
        loaded.validate().map_err(bad)?;
        Ok(loaded)
    }

    /// Checks what needs the built controller: the recorder's period (after the
    /// controller spec's overrides) is 1 ms to 1 s, and the safety timeouts fit it. Also
    /// for a configuration changed after loading; the error names the field.
    pub fn validate(&self) -> Result<(), TrialError> {
        let c = &self.config;
        c.validate_numbers()?;
        // A period override in the spec, before the controller's own checks (which would
        // complain about the predictor horizon of a tiny period instead).
        let (lo, hi) = limits::PERIOD;
        let spec = registry::parse_spec(&c.controller)?;
        for (k, v) in &spec.overrides {
            if k == "t" && !(v.is_finite() && (lo..=hi).contains(v)) {
                return Err(TrialError::invalid(
                    format!("controller = {:?}: override t = {v}", c.controller),
                    format!("between {lo} and {hi} s (the recorder's period)"),
                ));
            }
        }
        let ctl = self.build_controller()?;
        let period = controller::Controller::period(&ctl);
        if !(period.is_finite() && (lo..=hi).contains(&period)) {
            return Err(TrialError::invalid(
                format!(
                    "controller = {:?}: the recorder's period t = {period} s",
                    c.controller
                ),
                format!("between {lo} and {hi} s"),
            ));
        }
        c.safety.validate(period)?;
        if self.injections.len() > limits::MAX_INJECTIONS {
            return Err(TrialError::invalid(
                format!("{} injections", self.injections.len()),
                format!("at most {}", limits::MAX_INJECTIONS),
            ));
        }
        for (k, i) in self.injections.iter().enumerate() {
            check_injection(&format!("injection {k}"), i)?;
        }
        Ok(())
    }

    /// Loads a trial configuration file.
    #[allow(
        clippy::disallowed_methods,
        reason = "configuration is read at start, before the control loop"
    )]
    pub fn from_file(path: &Path) -> Result<Self, TrialError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrialError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_toml(&text, &path.display().to_string(), base)
    }

    /// The shipped example trial (simulated machine, the paper's scenario, Setting B).
    pub fn example() -> Result<Self, TrialError> {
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
            ("[log]\nqueue = 1", "[log] queue = 1"),
            ("[sim]\ninjections = [\"smoke@1\"]", "smoke"),
            ("dbc = \"/nonexistent.dbc\"", "nonexistent.dbc"),
            ("[model.plant]\nk_s = 0.0", "k_s"),
        ];
        for (text, needle) in cases {
            let e = crate::error::chain(&LoadedTrial::from_toml(text, "t.toml", base).unwrap_err());
            assert!(e.contains(needle) && e.contains("t.toml"), "{text}: {e}");
        }
    }
}
