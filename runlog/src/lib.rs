//! Conversions between runs in memory and logs: a simulated [`plant::Trace`] written as a
//! log, and any log (simulated, recorded, replayed) read back as per-tick series with the
//! controller identity, scenario and plant that produced it, ready to be scored (SPEC §7).
//!
//! It sits between the pure crates (`controller`, `plant`, `scores`) and the log format
//! (`schema`), so that the CLI, the recorder, replay and analysis all agree on what a log
//! says.

pub mod plant_file;
pub mod shard;

use controller::{Identity, TickInput, TickOutput};
use plant::{PlantParams, Scenario, TickRecord, Trace, PLANT_NAME};
use schema::{keys, pb, Log, LogWriter, RunKind, RunMetadata, SchemaError};
use scores::{SegmentScores, Series};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors of reading a log as a run or writing a run as a log.
#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    /// The log format layer failed (I/O, corrupt file, newer schema...).
    #[error(transparent)]
    Schema(#[from] SchemaError),
    /// A metadata key the run needs is absent.
    #[error("{file}: metadata key `{key}` is missing ({why})")]
    MissingMetadata {
        /// The log.
        file: String,
        /// The key.
        key: &'static str,
        /// Why it is needed.
        why: &'static str,
    },
    /// A metadata value does not parse.
    #[error("{file}: metadata key `{key}` does not parse: {why}")]
    BadMetadata {
        /// The log.
        file: String,
        /// The key.
        key: &'static str,
        /// The parse error.
        why: String,
    },
    /// A required channel has no messages.
    #[error("{file}: channel `{channel}` has no messages ({why})")]
    MissingChannel {
        /// The log.
        file: String,
        /// The topic.
        channel: &'static str,
        /// Why it is needed.
        why: &'static str,
    },
    /// The ticks cannot be scored.
    #[error("{file}: {why}")]
    Score {
        /// The log.
        file: String,
        /// What is wrong.
        why: String,
    },
}

/// The plant a log was simulated against, as its metadata carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantInfo {
    /// Plant name (`paper-swing`, or `swing-compressible` for a replay plant calibrated as
    /// that model).
    pub name: String,
    /// Its parameters (`paper-swing`'s; for `swing-compressible` the log's, kept for what
    /// reads them).
    pub params: PlantParams,
    /// `swing-compressible`'s parameters, when that is the plant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compressible: Option<plant::CompressibleParams>,
}

/// The metadata of a simulated run of `scenario` with the controller `identity`.
pub fn sim_metadata(scenario: &Scenario, identity: &Identity, kind: RunKind) -> RunMetadata {
    let plant = PlantInfo {
        name: PLANT_NAME.to_string(),
        params: scenario.plant_params(),
        compressible: None,
    };
    let mut m = RunMetadata::with_kind(kind);
    m.set(keys::CONTROLLER, json(identity));
    m.set(keys::PLANT, json(&plant));
    m.set(keys::SCENARIO, json(scenario));
    m.set(keys::MACHINE, scenario.machine.metadata_json(scenario.pose));
    m.set("seed", scenario.seed.to_string());
    m.set("scenario_name", scenario.name.clone());
    m
}

/// The model of the simulated machine a log was recorded on (its metadata `machine`,
/// which [`sim_metadata`] and the recorder's `--bus sim` write): `None` for a real machine,
/// one behind a bus, or a log from before the key.
pub fn machine_model(meta: &std::collections::BTreeMap<String, String>) -> Option<String> {
    let v: serde_json::Value = serde_json::from_str(meta.get(keys::MACHINE)?).ok()?;
    v.get("model")?.as_str().map(str::to_string)
}

fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
}

/// Nanoseconds of a tick time, on the run's clock (simulations start at 0).
pub fn time_ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

/// One controller tick as every producer logs it (the recorder's loop, simulations,
/// replays, synthetic trials): what the controller was given and computed, what the
/// machine was sent, and who was in charge. [`TickLog::to_pb`] is the one conversion to
/// the `/controller/tick` message.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickLog {
    /// Tick index `k`.
    pub tick: u64,
    /// Time of the tick on the run's clock [s].
    pub t: f64,
    /// What the controller was given (measured `p`, `v`, the set-point).
    pub input: TickInput,
    /// What it computed (`u_ctrl` and every internal variable).
    pub out: TickOutput,
    /// The command sent to the machine (0 unless the controller is in charge).
    pub u_sent: f64,
    /// The enable bit of the command sent: on only while the controller is engaged.
    pub enabled: bool,
    /// Something other than the controller decided `u_sent` (safety layer, operator,
    /// injected fault).
    pub overridden: bool,
    /// Fault bits raised outside the controller (safety verdict, injected fault); the
    /// logged `fault` is these with the controller's own.
    pub fault_extra: u32,
    /// How late the tick ran [s] (0 in simulation).
    pub lateness: f64,
}

impl TickLog {
    /// The tick of a simulated closed-loop run: always enabled, overridden when the
    /// command sent differs from the controller's.
    pub fn simulated(rec: &TickRecord) -> Self {
        Self {
            tick: rec.tick,
            t: rec.t,
            input: rec.input,
            out: rec.out,
            u_sent: rec.u_sent,
            enabled: true,
            overridden: rec.u_sent.to_bits() != rec.out.u.to_bits(),
            fault_extra: 0,
            lateness: 0.0,
        }
    }

    /// The `/controller/tick` message.
    pub fn to_pb(&self) -> pb::Tick {
        let o: &TickOutput = &self.out;
        pb::Tick {
            tick: self.tick,
            t: self.t,
            p: self.input.p,
            v: self.input.v,
            p_d: self.input.p_d,
            u: self.u_sent,
            u_ctrl: o.u,
            enabled: self.enabled,
            overridden: self.overridden,
            p_hat: o.p_hat,
            v_hat: o.v_hat,
            v_f: o.v_f,
            v_s: o.v_s,
            f_star: o.f_star,
            f_lo: o.f_lo,
            f_hi: o.f_hi,
            f: o.f,
            sigma: o.sigma,
            sigma_hat: o.sigma_hat,
            fault: self.fault_extra | o.fault,
            lateness: self.lateness,
        }
    }
}

/// A simulated tick record as the `/controller/tick` message.
pub fn tick_message(rec: &TickRecord) -> pb::Tick {
    TickLog::simulated(rec).to_pb()
}

/// A tick record's plant state as the `/plant/state` message.
pub fn plant_message(rec: &TickRecord) -> pb::PlantState {
    let s = &rec.plant;
    pb::PlantState {
        tick: rec.tick,
        t: rec.t,
        x_c: s.x_c,
        w_c: s.w_c,
        x_l: s.x_l,
        w_l: s.w_l,
        x_a: s.x_a,
        f_act: s.f_act,
        u_f: s.u_f,
    }
}

/// Streams the records of a simulated run into a log, in tick order: ticks, plant
/// states, set-point changes and faults.
#[derive(Debug)]
pub struct TraceSink<W: std::io::Write + std::io::Seek> {
    writer: LogWriter<W>,
    last_p_d: Option<f64>,
    source: String,
}

impl<W: std::io::Write + std::io::Seek> TraceSink<W> {
    /// Wraps a writer; `source` names where the set-points come from (`scenario`,
    /// `replay`...).
    pub fn new(writer: LogWriter<W>, source: &str) -> Self {
        Self {
            writer,
            last_p_d: None,
            source: source.to_string(),
        }
    }

    /// Writes one tick's records.
    pub fn push(&mut self, rec: &TickRecord) -> Result<(), SchemaError> {
        let ns = time_ns(rec.t);
        if self.last_p_d.map(f64::to_bits) != Some(rec.input.p_d.to_bits()) {
            self.writer.write_setpoint(
                ns,
                &pb::Setpoint {
                    t: rec.t,
                    p_d: rec.input.p_d,
                    source: self.source.clone(),
                },
            )?;
            self.last_p_d = Some(rec.input.p_d);
        }
        self.writer.write_tick(ns, &tick_message(rec))?;
        self.writer.write_plant_state(ns, &plant_message(rec))?;
        if rec.out.fault != 0 {
            self.writer.write_fault(
                ns,
                &pb::Fault {
                    t: rec.t,
                    tick: rec.tick,
                    code: rec.out.fault,
                    cause: controller::faults::describe(rec.out.fault),
                    latched: false,
                },
            )?;
        }
        Ok(())
    }

    /// The writer, to attach files or finish.
    pub fn into_writer(self) -> LogWriter<W> {
        self.writer
    }
}

/// Writes a whole simulated trace of `scenario` to `path` (via a `.partial` file renamed
/// on success), with the scenario TOML attached.
pub fn write_trace(
    path: &Path,
    scenario: &Scenario,
    identity: &Identity,
    trace: &Trace,
    kind: RunKind,
) -> Result<PathBuf, SchemaError> {
    let meta = sim_metadata(scenario, identity, kind);
    let writer = LogWriter::create(path, &meta)?;
    let mut sink = TraceSink::new(writer, "scenario");
    for rec in &trace.ticks {
        sink.push(rec)?;
    }
    let mut w = sink.into_writer();
    w.attach(
        "scenario.toml",
        "application/toml",
        scenario.to_toml().as_bytes(),
    )?;
    w.finish()
}

/// A log read back as a run: what ran, and the per-tick series to score.
#[derive(Debug, Clone)]
pub struct LogRun {
    /// The log's name (path as given).
    pub file: String,
    /// What produced it.
    pub kind: String,
    /// The controller identity from the metadata.
    pub identity: Identity,
    /// The scenario, for simulated and replayed runs.
    pub scenario: Option<Scenario>,
    /// The plant, for simulated and replayed runs.
    pub plant: Option<PlantInfo>,
    /// Every `/controller/tick` message, in order.
    pub ticks: Vec<pb::Tick>,
    /// Tick times [s].
    pub t: Vec<f64>,
    /// Position scored: the plant's true `x_c` when the log has plant states, else the
    /// measured `p`.
    pub p: Vec<f64>,
    /// Velocity scored, likewise.
    pub v: Vec<f64>,
    /// Set-point per tick.
    pub p_d: Vec<f64>,
    /// Command sent per tick.
    pub u: Vec<f64>,
    /// Predicted position per tick.
    pub p_hat: Vec<f64>,
    /// Whether the controller was in charge per tick ([`engaged`]).
    pub engaged: Vec<bool>,
    /// Whether `p`, `v` are the plant's truth (simulation) or measurements (trial).
    pub plant_truth: bool,
    /// `H` of the controller [s].
    pub h: f64,
    /// Predictor horizon `n` of the controller.
    pub horizon: usize,
}

impl LogRun {
    /// Reads a log as a run. Needs the `controller` metadata and `/controller/tick`.
    pub fn from_log(log: &Log) -> Result<Self, RunLogError> {
        let file = log.file().to_string();
        let meta = log.metadata();
        let raw = meta
            .get(keys::CONTROLLER)
            .ok_or_else(|| RunLogError::MissingMetadata {
                file: file.clone(),
                key: keys::CONTROLLER,
                why: "the controller identity is needed to score and replay",
            })?;
        let identity: Identity =
            serde_json::from_str(raw).map_err(|e| RunLogError::BadMetadata {
                file: file.clone(),
                key: keys::CONTROLLER,
                why: e.to_string(),
            })?;
        check_identity(&identity).map_err(|e| RunLogError::BadMetadata {
            file: file.clone(),
            key: keys::CONTROLLER,
            why: e.to_string(),
        })?;
        let params: controller::SmcParams = serde_json::from_value(identity.params.clone())
            .map_err(|e| RunLogError::BadMetadata {
                file: file.clone(),
                key: keys::CONTROLLER,
                why: format!("controller parameters: {e}"),
            })?;
        let scenario =
            match meta.get(keys::SCENARIO) {
                Some(s) => Some(serde_json::from_str::<Scenario>(s).map_err(|e| {
                    RunLogError::BadMetadata {
                        file: file.clone(),
                        key: keys::SCENARIO,
                        why: e.to_string(),
                    }
                })?),
                None => None,
            };
        let plant = match meta.get(keys::PLANT) {
            Some(s) => Some(serde_json::from_str::<PlantInfo>(s).map_err(|e| {
                RunLogError::BadMetadata {
                    file: file.clone(),
                    key: keys::PLANT,
                    why: e.to_string(),
                }
            })?),
            None => None,
        };
        let ticks: Vec<pb::Tick> = log.ticks().iter().map(|(_, t)| *t).collect();
        if ticks.is_empty() {
            return Err(RunLogError::MissingChannel {
                file,
                channel: schema::topics::TICK,
                why: "a run is scored on its controller ticks",
            });
        }
        // Plant truth, matched to ticks by tick index.
        let states = log.plant_states();
        let plant_truth = !states.is_empty();
        let (p, v) = if plant_truth {
            let mut by_tick = std::collections::HashMap::with_capacity(states.len());
            for (_, s) in states {
                by_tick.insert(s.tick, (s.x_c, s.w_c));
            }
            let mut p = Vec::with_capacity(ticks.len());
            let mut v = Vec::with_capacity(ticks.len());
            for t in &ticks {
                let (x, w) = by_tick
                    .get(&t.tick)
                    .copied()
                    .ok_or_else(|| RunLogError::Score {
                        file: file.clone(),
                        why: format!(
                            "tick {} has no `{}` message although the log has plant states",
                            t.tick,
                            schema::topics::PLANT_STATE
                        ),
                    })?;
                p.push(x);
                v.push(w);
            }
            (p, v)
        } else {
            (
                ticks.iter().map(|t| t.p).collect(),
                ticks.iter().map(|t| t.v).collect(),
            )
        };
        Ok(Self {
            file,
            kind: meta.get(keys::KIND).cloned().unwrap_or_default(),
            t: ticks.iter().map(|t| t.t).collect(),
            p_d: ticks.iter().map(|t| t.p_d).collect(),
            u: ticks.iter().map(|t| t.u).collect(),
            p_hat: ticks.iter().map(|t| t.p_hat).collect(),
            engaged: ticks.iter().map(engaged).collect(),
            ticks,
            p,
            v,
            plant_truth,
            h: params.h,
            horizon: params.horizon(),
            identity,
            scenario,
            plant,
        })
    }

    /// Opens and reads a log file as a run.
    pub fn open(path: &Path) -> Result<Self, RunLogError> {
        Self::from_log(&Log::open(path)?)
    }

    /// The series to score.
    pub fn series(&self) -> Series<'_> {
        Series {
            t: &self.t,
            p: &self.p,
            v: &self.v,
            p_d: &self.p_d,
            u: &self.u,
            p_hat: &self.p_hat,
            horizon: self.horizon,
            h: self.h,
        }
    }

    /// The SPEC §7 scores of every set-point segment (holds marked).
    pub fn scores(&self) -> Result<Vec<SegmentScores>, RunLogError> {
        scores::score_engaged(&self.series(), Some(&self.engaged)).map_err(|e| RunLogError::Score {
            file: self.file.clone(),
            why: e.0,
        })
    }
}

/// Per-tick columns of a run, owned, ready to be scored: the one place a simulated trace
/// becomes scores (the plant's truth `x_c`, `w_c`).
#[derive(Debug, Clone, Default)]
pub struct Columns {
    /// Tick times [s].
    pub t: Vec<f64>,
    /// Position [rad].
    pub p: Vec<f64>,
    /// Velocity [rad/s].
    pub v: Vec<f64>,
    /// Set-point [rad].
    pub p_d: Vec<f64>,
    /// Command sent.
    pub u: Vec<f64>,
    /// Predicted position [rad].
    pub p_hat: Vec<f64>,
    /// Whether the controller was in charge per tick; empty: on every tick.
    pub engaged: Vec<bool>,
    /// Predictor horizon in ticks.
    pub horizon: usize,
    /// Switching-surface time constant `H` [s].
    pub h: f64,
}

impl Columns {
    /// The columns of a simulated trace, on the plant's truth.
    pub fn from_trace(trace: &Trace, h: f64) -> Self {
        let col = |f: fn(&TickRecord) -> f64| trace.ticks.iter().map(f).collect::<Vec<_>>();
        Columns {
            t: col(|r| r.t),
            p: col(|r| r.plant.x_c),
            v: col(|r| r.plant.w_c),
            p_d: col(|r| r.input.p_d),
            u: col(|r| r.u_sent),
            p_hat: col(|r| r.out.p_hat),
            engaged: Vec::new(),
            horizon: trace.horizon,
            h,
        }
    }

    /// These columns with the controller in charge where `ticks` (the recording a
    /// counterfactual replays, tick for tick) says so ([`engaged`]).
    pub fn with_engaged(mut self, ticks: &[pb::Tick]) -> Self {
        self.engaged = ticks.iter().map(engaged).collect();
        self
    }

    /// The columns as a [`Series`].
    pub fn series(&self) -> Series<'_> {
        Series {
            t: &self.t,
            p: &self.p,
            v: &self.v,
            p_d: &self.p_d,
            u: &self.u,
            p_hat: &self.p_hat,
            horizon: self.horizon,
            h: self.h,
        }
    }

    /// Scores on each segment's own window (plain SPEC §7), holds marked.
    pub fn score_own(&self) -> Vec<SegmentScores> {
        let engaged = (!self.engaged.is_empty()).then_some(self.engaged.as_slice());
        scores::score_engaged(&self.series(), engaged).unwrap_or_default()
    }
}

/// Whether the controller was in charge at a recorded tick: engaged by the operator and
/// its command not overridden by the safety layer.
pub fn engaged(t: &pb::Tick) -> bool {
    t.enabled && !t.overridden
}

/// Checks the shape of a controller identity read from a log: a name, and a parameter
/// hash of 16 hex digits (what [`controller::Identity::new`] writes).
pub fn check_identity(id: &Identity) -> Result<(), IdentityError> {
    if id.name.trim().is_empty() {
        return Err(IdentityError::EmptyName);
    }
    if id.params_hash.len() != 16 || !id.params_hash.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(IdentityError::BadHash(
            id.params_hash.escape_debug().to_string(),
        ));
    }
    if !id.params.is_object() {
        return Err(IdentityError::ParamsNotObject);
    }
    Ok(())
}

/// What is wrong with a controller identity read from a log ([`check_identity`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdentityError {
    /// The name is empty (or blank).
    #[error("the controller name is empty")]
    EmptyName,
    /// The parameter hash is not 16 hex digits (the hash as found, escaped).
    #[error("params_hash `{0}` is not 16 hex digits")]
    BadHash(String),
    /// `params` is not a JSON object.
    #[error("params is not an object")]
    ParamsNotObject,
}

/// Scores of a trace in memory (the plant's truth), as [`LogRun::scores`] would give
/// after writing and reading it back.
pub fn score_trace(trace: &Trace, h: f64) -> Vec<SegmentScores> {
    Columns::from_trace(trace, h).score_own()
}

/// Writes `text` to stdout, for every command that prints more than a status line (the
/// CLI, replay, analysis): a closed pipe (`| head`) ends the output quietly (`Ok`), any
/// other write error (a full disk) is returned, so no command panics on its stdout.
pub fn write_stdout(text: &str) -> std::io::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use controller::faults;
    use schema::pb::FaultFlag;

    /// The log format's fault bits and the controller's are the same numbers.
    #[test]
    fn fault_bits_agree() {
        assert_eq!(FaultFlag::GyroNonFinite as u32, faults::NON_FINITE_INPUT);
        assert_eq!(FaultFlag::GyroStale as u32, faults::STALE_SENSOR);
        assert_eq!(FaultFlag::GyroCounter as u32, faults::COUNTER_JUMP);
        assert_eq!(FaultFlag::GyroCrc as u32, faults::BAD_CRC);
        assert_eq!(FaultFlag::GyroRange as u32, faults::OUT_OF_RANGE);
        assert_eq!(FaultFlag::Operator as u32, faults::OPERATOR_RELEASE);
        assert_eq!(FaultFlag::Latched as u32, faults::LATCHED);
    }
}
