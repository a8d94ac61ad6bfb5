//! A log loaded for replay: what ran (controller identity and parameters), against what
//! (the plant its metadata names, the noise seed, the initial position), and the per-tick
//! inputs replay re-feeds (measured `p`, `v`, set-point, enable, overrides).
//!
//! The same code reads logs written by `excavlog sim`, by the recorder and by replay
//! itself: they share the channels. Everything a replay needs is checked here once, with
//! errors that name the file and the key or channel, so the replay engines can assume a
//! consistent recording.

use crate::error::{ReplayError, Result};
use controller::{Identity, SmcParams};
use plant::{PlantParams, COMPRESSIBLE_NAME, PLANT_NAME};
use runlog::plant_file::PlantFile;
use runlog::{LogRun, PlantInfo};
use schema::{keys, pb, Log};
use std::path::Path;

/// A log ready to be replayed.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The log as a scorable run (identity, scenario, plant, ticks, series).
    pub run: LogRun,
    /// The parameters of the controller that ran, from its identity.
    pub base_params: SmcParams,
    /// The plant the metadata names, if any (closed-loop replay needs it).
    pub plant: Option<PlantInfo>,
    /// Seed of the simulated sensor noise (metadata `seed`, else the scenario's, else 0).
    pub seed: u64,
    /// Controller period `T` [s].
    pub period: f64,
    /// Position of the machine at the first tick [rad]: the plant truth when the log has
    /// it, else the first measured `p`. Closed-loop replay starts the plant there.
    pub p0: f64,
    /// The `/fault` messages of the log (copied into counterfactual logs: a fault is the
    /// environment's, replayed as an override at the same tick).
    pub faults: Vec<pb::Fault>,
    /// The model of the simulated machine the log was recorded on (metadata `machine`),
    /// when it was simulated: closed-loop replay runs `paper-swing` whatever it is, so a
    /// machine of another model makes the counterfactual's error the plant's misfit
    /// (which the plant fidelity measures).
    pub machine: Option<String>,
    /// Things the user should know (the run does not start at rest, at tick 0...).
    pub warnings: Vec<String>,
    /// The plant file closed-loop replay uses instead of the log's plant, with its path
    /// ([`Self::use_plant_file`]).
    pub plant_file: Option<(std::path::PathBuf, PlantFile)>,
}

/// Largest magnitude of a recorded `p` [rad], `v` [rad/s] or `p_d` [rad] replay accepts.
pub const MAX_ABS_INPUT: f64 = 1e6;

/// Velocity [rad/s] above which a run is taken to start in motion (a warning).
pub const MOVING_AT_START: f64 = 0.02;

/// Most plant substeps per controller tick a log may ask for (the reference is 100).
pub const MAX_SUBSTEPS_PER_TICK: f64 = 100_000.0;
/// Longest deadtime line, in substeps, a log may ask for (the reference is 3000).
pub const MAX_DEADTIME_SUBSTEPS: f64 = 10_000_000.0;

/// The metadata key simulations and replays use for the noise seed.
pub const SEED_KEY: &str = "seed";

impl Recording {
    /// Opens and checks a log.
    pub fn open(path: &Path) -> Result<Self> {
        let log = Log::open(path).map_err(runlog::RunLogError::from)?;
        Self::from_log(&log)
    }

    /// Reads a log held in memory (`name` is used in messages).
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let log = Log::from_bytes_named(bytes, name).map_err(runlog::RunLogError::from)?;
        Self::from_log(&log)
    }

    /// Interprets a log already read.
    pub fn from_log(log: &Log) -> Result<Self> {
        let run = LogRun::from_log(log)?;
        let file = run.file.clone();
        let unusable = |why: String| ReplayError::Unusable {
            file: file.clone(),
            why,
        };
        let base_params: SmcParams =
            serde_json::from_value(run.identity.params.clone()).map_err(|e| {
                unusable(format!(
                    "metadata key `{}`: controller parameters do not parse: {e}",
                    keys::CONTROLLER
                ))
            })?;
        let period = base_params.t;
        if !(period.is_finite() && period > 0.0) {
            return Err(unusable(format!(
                "metadata key `{}`: controller period t = {period} is not positive",
                keys::CONTROLLER
            )));
        }
        // Ticks must be consecutive: the predictor's state depends on every tick.
        for w in run.ticks.windows(2) {
            if w[1].tick != w[0].tick.wrapping_add(1) {
                return Err(unusable(format!(
                    "channel `{}` jumps from tick {} to tick {} (messages dropped or \
                     reordered?): replay needs every tick",
                    schema::topics::TICK,
                    w[0].tick,
                    w[1].tick
                )));
            }
        }
        // Values no sensor gives: the controller would be fed numbers its model
        // overflows on. (Non-finite values are fine: the controller faults on them.)
        for t in &run.ticks {
            for (name, x) in [("p", t.p), ("v", t.v), ("p_d", t.p_d)] {
                if x.is_finite() && x.abs() > MAX_ABS_INPUT {
                    return Err(unusable(format!(
                        "channel `{}`, tick {}: {name} = {x:e} is outside any physical \
                         range (|{name}| <= {MAX_ABS_INPUT:e}); refusing to feed it to a \
                         controller",
                        schema::topics::TICK,
                        t.tick
                    )));
                }
            }
        }
        let meta = log.metadata();
        let machine = runlog::machine_model(meta);
        let seed = match meta.get(SEED_KEY) {
            Some(s) => s.trim().parse::<u64>().map_err(|e| {
                unusable(format!(
                    "metadata key `{SEED_KEY}` = `{s}` is not a seed: {e}"
                ))
            })?,
            None => run.scenario.as_ref().map_or(0, |s| s.seed),
        };
        let mut warnings = Vec::new();
        let first = &run.ticks[0];
        if first.tick != 0 {
            warnings.push(format!(
                "the log starts at tick {} (a rotated file?): the controller's state before \
                 it is unknown, so the first {} ticks of an open-loop replay may differ",
                first.tick,
                base_params.horizon().max(1)
            ));
        }
        let p0 = match log.plant_states().first() {
            Some((_, s)) => s.x_c,
            None if first.p.is_finite() => first.p,
            None => 0.0,
        };
        // Moving at the start? The plant's truth when the log has it, else the mean
        // measured velocity of the first ticks (one noisy sample says little).
        let v0 = match log.plant_states().first() {
            Some((_, s)) => s.w_c,
            None => {
                let first: Vec<f64> = run
                    .ticks
                    .iter()
                    .take(10)
                    .map(|t| t.v)
                    .filter(|v| v.is_finite())
                    .collect();
                if first.is_empty() {
                    0.0
                } else {
                    first.iter().sum::<f64>() / first.len() as f64
                }
            }
        };
        if v0.abs() > MOVING_AT_START {
            warnings.push(format!(
                "the swing moves at the first tick (v = {v0:.4} rad/s): the built-in plant \
                 starts at rest, so closed-loop replay differs from the start"
            ));
        }
        Ok(Self {
            base_params,
            plant: run.plant.clone(),
            seed,
            period,
            p0,
            faults: log.faults().iter().map(|(_, f)| f.clone()).collect(),
            machine,
            warnings,
            plant_file: None,
            run,
        })
    }

    /// A note for a closed-loop replay of this log when it was recorded on a simulated
    /// machine of another model than the plant replay runs.
    pub fn machine_note(&self) -> Option<String> {
        let plant = self.plant.as_ref().map_or(PLANT_NAME, |p| {
            if p.compressible.is_some() {
                COMPRESSIBLE_NAME
            } else {
                PLANT_NAME
            }
        });
        let m = self.machine.as_deref().filter(|m| *m != plant)?;
        Some(format!(
            "the log was recorded on the simulated machine `{m}`; closed-loop replay runs \
             the plant `{plant}` (the plant fidelity below says how well it fits)"
        ))
    }

    /// Closed-loop replay of this log runs `file`'s plant (read from `path`, e.g. one
    /// `excavlog calibrate` fitted) instead of the plant the log's metadata names; the
    /// log's noise seed stays. Every log the replay writes names the file and its
    /// provenance (metadata `plant_calibration`).
    pub fn use_plant_file(&mut self, path: &Path, file: &PlantFile) {
        self.plant = Some(file.plant.clone());
        self.plant_file = Some((path.to_path_buf(), file.clone()));
    }

    /// Which plant closed-loop replay of this log runs, in one line.
    pub fn plant_description(&self) -> String {
        match &self.plant_file {
            Some((path, f)) => f.describe(path),
            None => format!("{PLANT_NAME} with the log's own parameters (metadata `plant`)"),
        }
    }

    /// The log's name as given.
    pub fn file(&self) -> &str {
        &self.run.file
    }

    /// The identity of the controller that ran.
    pub fn identity(&self) -> &Identity {
        &self.run.identity
    }

    /// The recorded ticks.
    pub fn ticks(&self) -> &[pb::Tick] {
        &self.run.ticks
    }

    /// The plant parameters for closed-loop replay, checking that the plant is one this
    /// build has.
    pub fn plant_params(&self) -> Result<PlantParams> {
        let info = self.plant.as_ref().ok_or_else(|| ReplayError::Unusable {
            file: self.file().to_string(),
            why: format!(
                "metadata key `{}` is missing: closed-loop replay needs the plant that \
                 models the machine (name and parameters)",
                keys::PLANT
            ),
        })?;
        let known = matches!(
            (info.name.as_str(), &info.compressible),
            (PLANT_NAME, None) | (COMPRESSIBLE_NAME, Some(_))
        );
        if !known {
            return Err(ReplayError::Unusable {
                file: self.file().to_string(),
                why: format!(
                    "metadata key `{}` names plant `{}`{}; replay runs `{PLANT_NAME}`, or \
                     `{COMPRESSIBLE_NAME}` with its parameters",
                    keys::PLANT,
                    info.name,
                    if info.compressible.is_some() {
                        " with swing-compressible parameters"
                    } else {
                        ""
                    }
                ),
            });
        }
        let plant_err = |error| ReplayError::Plant {
            file: self.file().to_string(),
            error,
        };
        info.params.validate().map_err(plant_err)?;
        if let Some(c) = &info.compressible {
            c.validate().map_err(plant_err)?;
        }
        // Bound the work and memory a log can ask for: substeps per tick, and the
        // deadtime line (one slot per substep of deadtime).
        let (step, td) = match &info.compressible {
            Some(c) => (c.step, c.td),
            None => (info.params.step, info.params.td),
        };
        let p = plant::PlantParams {
            step,
            td,
            ..info.params
        };
        let substeps = (self.period / p.step).round();
        let line = (p.td / p.step).round();
        if !(1.0..=MAX_SUBSTEPS_PER_TICK).contains(&substeps) || line > MAX_DEADTIME_SUBSTEPS {
            return Err(ReplayError::Unusable {
                file: self.file().to_string(),
                why: format!(
                    "{}: integration step {} s with period {} s and deadtime \
                     {} s gives {substeps} substeps per tick and a deadtime line of {line} \
                     substeps (at most {MAX_SUBSTEPS_PER_TICK} and {MAX_DEADTIME_SUBSTEPS})",
                    match &self.plant_file {
                        Some((path, _)) => format!("plant file {}", path.display()),
                        None => format!("metadata key `{}`", keys::PLANT),
                    },
                    p.step,
                    self.period,
                    p.td
                ),
            });
        }
        Ok(info.params)
    }

    /// Number of overridden ticks (safety layer forced the command).
    pub fn overridden_ticks(&self) -> usize {
        self.ticks().iter().filter(|t| t.overridden).count()
    }
}
