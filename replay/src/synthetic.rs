//! Recorder-style logs made in simulation, in process and in milliseconds, for tests (the
//! golden logs themselves are recorded by `excavlog record` against the simulated
//! machine): the same channels as a recorded trial, and none it would not have.
//!
//! What makes them recorder-like: no `/plant/state` (scores then use the measured `p`,
//! `v`); `u = 0` with `overridden` and `enabled = false` until the operator enables;
//! an injected fault (a rejected gyro frame) that holds the last good sample for that tick,
//! forces `u = 0` from that same tick, is latched until the operator re-enables, and is
//! logged on `/fault` (raised, then cleared with code 0) and in each tick's `fault` bits
//! (ORed with the controller's, in [`controller::faults`] bits as the recorder writes
//! them); operator events on `/operator/event`. The
//! controller ticks every period and is told of every override, as SPEC §5 requires.
//!
//! Metadata: `kind = sim` (it is a simulation), `controller`, `plant`, `seed`,
//! `scenario_name`, and `synthetic` describing the emulation; no `scenario`, like a
//! recorded trial.

use crate::error::{ReplayError, Result};
use controller::{Controller, TickInput};
use plant::{PaperSwing, Scenario, PLANT_NAME};
use runlog::{PlantInfo, TickLog};
use schema::{keys, pb, LogWriter, RunKind, RunMetadata};
use std::path::{Path, PathBuf};

/// A fault injected into a synthetic trial.
#[derive(Debug, Clone, PartialEq)]
pub struct InjectedFault {
    /// Tick whose gyro frame is rejected: the fault is raised and `u = 0` on this tick.
    pub tick: u64,
    /// Tick on which the operator re-enables (the latch clears; control resumes).
    pub reenable_tick: u64,
    /// Fault bits ([`controller::faults`] values, as the recorder writes them).
    pub code: u32,
    /// Human-readable cause.
    pub cause: String,
}

/// A synthetic recorder-style trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// The simulated scenario (pose, controller, set-points, duration, realism, seed).
    pub scenario: Scenario,
    /// Tick on which the operator enables control (`u = 0` before).
    pub enable_tick: u64,
    /// An injected fault, if any.
    pub fault: Option<InjectedFault>,
}

/// The messages of a synthetic trial, in tick order.
#[derive(Debug, Clone, Default)]
pub struct TrialLog {
    /// One per tick.
    pub ticks: Vec<pb::Tick>,
    /// Set-point changes.
    pub setpoints: Vec<pb::Setpoint>,
    /// Faults raised and cleared.
    pub faults: Vec<pb::Fault>,
    /// Operator events.
    pub operator: Vec<pb::OperatorEvent>,
}

impl Trial {
    /// Runs the trial.
    pub fn run(&self) -> Result<TrialLog> {
        let s = &self.scenario;
        let bad = |why: String| ReplayError::input(format!("scenario `{}`", s.name), why);
        s.validate().map_err(|e| bad(e.to_string()))?;
        if let Some(f) = &self.fault {
            if f.reenable_tick <= f.tick {
                return Err(bad(format!(
                    "fault re-enable tick {} is not after the fault tick {}",
                    f.reenable_tick, f.tick
                )));
            }
        }
        let mut ctl = s.build_controller().map_err(|e| bad(e.to_string()))?;
        let mut plant =
            PaperSwing::new(s.plant_params(), s.seed).map_err(|e| bad(e.to_string()))?;
        let period = s.period;
        let last = s.last_tick();
        let mut log = TrialLog::default();
        let mut last_good = (0.0, 0.0);
        let mut last_p_d: Option<u64> = None;
        for k in 0..=last {
            let t = k as f64 * period;
            let (mut p, mut v) = plant.read_sensors(period);
            let p_d = s.setpoint_at(k);
            if last_p_d != Some(p_d.to_bits()) {
                log.setpoints.push(pb::Setpoint {
                    t,
                    p_d,
                    source: "operator".into(),
                });
                last_p_d = Some(p_d.to_bits());
            }
            if k == self.enable_tick {
                log.operator.push(pb::OperatorEvent {
                    t,
                    enable: true,
                    deadman: true,
                    p_d,
                    what: "enable".into(),
                });
            }
            let mut fault_bits = 0;
            if let Some(f) = &self.fault {
                if k == f.tick {
                    // The frame is rejected: the controller gets the last good sample.
                    (p, v) = last_good;
                    log.faults.push(pb::Fault {
                        t,
                        tick: k,
                        code: f.code,
                        cause: f.cause.clone(),
                        latched: true,
                    });
                }
                if k == f.reenable_tick {
                    log.faults.push(pb::Fault {
                        t,
                        tick: k,
                        code: 0,
                        cause: "cleared: operator re-enabled".into(),
                        latched: false,
                    });
                    log.operator.push(pb::OperatorEvent {
                        t,
                        enable: true,
                        deadman: true,
                        p_d,
                        what: "re-enable".into(),
                    });
                }
                if (f.tick..f.reenable_tick).contains(&k) {
                    fault_bits = f.code;
                }
            }
            last_good = (p, v);
            let enabled = k >= self.enable_tick;
            let overridden = !enabled || fault_bits != 0;
            let (out, u) =
                controller::tick_then_override(&mut ctl, &TickInput { p, v, p_d }, |out| {
                    if overridden {
                        0.0
                    } else {
                        out.u
                    }
                });
            log.ticks.push(
                TickLog {
                    tick: k,
                    t,
                    input: TickInput { p, v, p_d },
                    out,
                    u_sent: u,
                    enabled,
                    overridden,
                    fault_extra: fault_bits,
                    lateness: 0.0,
                }
                .to_pb(),
            );
            if k < last {
                plant.advance(u, period);
            }
        }
        Ok(log)
    }

    /// A one-line description for the `synthetic` metadata key.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "recorder-style simulation: no /plant/state, operator enables at tick {}",
            self.enable_tick
        );
        if let Some(f) = &self.fault {
            s.push_str(&format!(
                ", fault `{}` (code {}) at tick {} latched until re-enable at tick {}",
                f.cause, f.code, f.tick, f.reenable_tick
            ));
        }
        s
    }

    /// Runs the trial and writes its log to `path` (whole, via a `.partial` file).
    pub fn write(&self, path: &Path) -> Result<PathBuf> {
        let log = self.run()?;
        let s = &self.scenario;
        let ctl = s
            .build_controller()
            .map_err(|e| ReplayError::input(format!("scenario `{}`", s.name), e.to_string()))?;
        let plant = PlantInfo {
            name: PLANT_NAME.into(),
            params: s.plant_params(),
            compressible: None,
        };
        let mut meta = RunMetadata::with_kind(RunKind::Sim);
        meta.set(
            keys::CONTROLLER,
            serde_json::to_string(ctl.identity()).unwrap_or_default(),
        );
        meta.set(
            keys::PLANT,
            serde_json::to_string(&plant).unwrap_or_default(),
        );
        meta.set("seed", s.seed.to_string());
        meta.set("scenario_name", s.name.clone());
        meta.set("synthetic", self.describe());
        let result = (|| {
            let mut w = LogWriter::create(path, &meta)?;
            let (mut si, mut fi, mut oi) = (0, 0, 0);
            for t in &log.ticks {
                let ns = runlog::time_ns(t.t);
                while si < log.setpoints.len() && log.setpoints[si].t <= t.t {
                    w.write_setpoint(ns, &log.setpoints[si])?;
                    si += 1;
                }
                while oi < log.operator.len() && log.operator[oi].t <= t.t {
                    w.write_operator_event(ns, &log.operator[oi])?;
                    oi += 1;
                }
                w.write_tick(ns, t)?;
                while fi < log.faults.len() && log.faults[fi].tick <= t.tick {
                    w.write_fault(ns, &log.faults[fi])?;
                    fi += 1;
                }
            }
            w.attach("scenario.toml", "application/toml", s.to_toml().as_bytes())?;
            w.finish()
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(schema::partial_path(path));
        }
        result.map_err(|error| ReplayError::Write {
            path: path.to_path_buf(),
            error,
        })
    }
}
