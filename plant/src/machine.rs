//! One interface over the machine models: the [`SwingPlant`] trait both plants implement,
//! and [`Machine`], the enum a simulated machine, `excavlog sim --machine` or the
//! recorder's sim bus selects by name.

use crate::compressible::InertiaPreset;
use crate::compressible::{CompressibleParams, SwingCompressible, COMPRESSIBLE_NAME};
use crate::scenario::Pose;
use crate::swing::{PaperSwing, PlantParams, SwingState};
use crate::PLANT_NAME;
use hydraulics::ParamError;
use serde::{Deserialize, Serialize};

/// Names of the machine models, in the order of [`MachineKind`].
pub const MACHINE_NAMES: [&str; 2] = [PLANT_NAME, COMPRESSIBLE_NAME];

/// What drives a plant and reads it: one substep, a held period, the sensors, the state.
pub trait SwingPlant {
    /// The model's name (`paper-swing`, `swing-compressible`).
    fn name(&self) -> &'static str;
    /// Integration step `h` [s].
    fn step(&self) -> f64;
    /// One integration substep with command `u_cmd`.
    fn substep(&mut self, u_cmd: f64);
    /// Holds `u_cmd` for one controller period (rounded to whole substeps).
    fn advance(&mut self, u_cmd: f64, period: f64) {
        let n = (period / self.step()).round() as usize;
        for _ in 0..n {
            self.substep(u_cmd);
        }
    }
    /// Reads the sensors at a tick: `(p_k, v_k)` as the controller sees them.
    fn read_sensors(&mut self, period: f64) -> (f64, f64);
    /// The true mechanical and valve state.
    fn state(&self) -> &SwingState;
}

impl SwingPlant for PaperSwing {
    fn name(&self) -> &'static str {
        PLANT_NAME
    }
    fn step(&self) -> f64 {
        self.params().step
    }
    #[inline]
    fn substep(&mut self, u_cmd: f64) {
        PaperSwing::substep(self, u_cmd);
    }
    #[inline]
    fn advance(&mut self, u_cmd: f64, period: f64) {
        PaperSwing::advance(self, u_cmd, period);
    }
    fn read_sensors(&mut self, period: f64) -> (f64, f64) {
        PaperSwing::read_sensors(self, period)
    }
    fn state(&self) -> &SwingState {
        PaperSwing::state(self)
    }
}

impl SwingPlant for SwingCompressible {
    fn name(&self) -> &'static str {
        COMPRESSIBLE_NAME
    }
    fn step(&self) -> f64 {
        self.params().step
    }
    #[inline]
    fn substep(&mut self, u_cmd: f64) {
        SwingCompressible::substep(self, u_cmd);
    }
    #[inline]
    fn advance(&mut self, u_cmd: f64, period: f64) {
        SwingCompressible::advance(self, u_cmd, period);
    }
    fn read_sensors(&mut self, period: f64) -> (f64, f64) {
        SwingCompressible::read_sensors(self, period)
    }
    fn state(&self) -> &SwingState {
        SwingCompressible::state(self)
    }
}

/// Which machine model (`paper-swing` or `swing-compressible` in TOML).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MachineKind {
    #[default]
    /// The reference plant of SPEC §6.
    PaperSwing,
    /// The compressible-oil machine of `plant/README.md`.
    SwingCompressible,
}

impl MachineKind {
    /// Parses `paper-swing` or `swing-compressible`.
    pub fn parse(name: &str) -> Result<Self, MachineError> {
        match name {
            PLANT_NAME => Ok(MachineKind::PaperSwing),
            COMPRESSIBLE_NAME => Ok(MachineKind::SwingCompressible),
            other => Err(MachineError::UnknownModel(other.to_string())),
        }
    }

    /// The model's name.
    pub fn name(self) -> &'static str {
        match self {
            MachineKind::PaperSwing => PLANT_NAME,
            MachineKind::SwingCompressible => COMPRESSIBLE_NAME,
        }
    }
}

/// Errors of building a machine by name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MachineError {
    /// The name is not a machine model.
    #[error("unknown machine model `{0}` (expected paper-swing or swing-compressible)")]
    UnknownModel(String),
    /// A parameter is out of its domain.
    #[error(transparent)]
    Param(#[from] ParamError),
}

/// A machine of either model, behind one interface ([`SwingPlant`]).
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // one per simulated machine, never in a collection
pub enum Machine {
    /// `paper-swing`.
    PaperSwing(PaperSwing),
    /// `swing-compressible`.
    SwingCompressible(SwingCompressible),
}

impl Machine {
    /// Builds the model `name`: `paper-swing` from `plant`, `swing-compressible` from
    /// `compressible` (each ignores the other set), with the sensor noise seeded by `seed`.
    pub fn from_name(
        name: &str,
        plant: &PlantParams,
        compressible: &CompressibleParams,
        seed: u64,
    ) -> Result<Self, MachineError> {
        Ok(match MachineKind::parse(name)? {
            MachineKind::PaperSwing => Machine::PaperSwing(PaperSwing::new(*plant, seed)?),
            MachineKind::SwingCompressible => {
                Machine::SwingCompressible(SwingCompressible::new(*compressible, seed)?)
            }
        })
    }

    /// Which model this is.
    pub fn kind(&self) -> MachineKind {
        match self {
            Machine::PaperSwing(_) => MachineKind::PaperSwing,
            Machine::SwingCompressible(_) => MachineKind::SwingCompressible,
        }
    }
}

impl SwingPlant for Machine {
    fn name(&self) -> &'static str {
        self.kind().name()
    }
    fn step(&self) -> f64 {
        match self {
            Machine::PaperSwing(m) => SwingPlant::step(m),
            Machine::SwingCompressible(m) => SwingPlant::step(m),
        }
    }
    #[inline]
    fn substep(&mut self, u_cmd: f64) {
        match self {
            Machine::PaperSwing(m) => m.substep(u_cmd),
            Machine::SwingCompressible(m) => m.substep(u_cmd),
        }
    }
    #[inline]
    fn advance(&mut self, u_cmd: f64, period: f64) {
        match self {
            Machine::PaperSwing(m) => m.advance(u_cmd, period),
            Machine::SwingCompressible(m) => m.advance(u_cmd, period),
        }
    }
    fn read_sensors(&mut self, period: f64) -> (f64, f64) {
        match self {
            Machine::PaperSwing(m) => m.read_sensors(period),
            Machine::SwingCompressible(m) => m.read_sensors(period),
        }
    }
    fn state(&self) -> &SwingState {
        match self {
            Machine::PaperSwing(m) => m.state(),
            Machine::SwingCompressible(m) => m.state(),
        }
    }
}

/// The machine a simulation runs: the `[machine]` table of a scenario (`excavlog sim
/// --config`) or of a trial configuration (`record --bus sim`, `excavlog machine`).
/// Absent: `paper-swing` built from the scenario's `[plant]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MachineSpec {
    /// The model: `paper-swing` (default) or `swing-compressible`.
    pub model: MachineKind,
    /// `swing-compressible`'s inertias: `simulation` (the paper's Section IV-A, default) or
    /// `experiment` (Section V-A's ratios), in the scenario's pose. Ignored for
    /// `paper-swing` and for the pose `custom` (then `compressible`'s `j_cab`, `j_up`).
    pub inertia: InertiaPreset,
    /// `swing-compressible`'s parameters (`plant/README.md`); its `j_cab` and `j_up` are
    /// set by `inertia` and the pose unless the pose is `custom`.
    pub compressible: CompressibleParams,
}

impl MachineSpec {
    /// True for the default (`paper-swing`, nothing else set): logs then carry no
    /// `[machine]` table, as before it existed.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The log metadata of this machine in `pose` (`schema`'s key `machine`): `{"model":
    /// NAME}` plus `"params"` for `swing-compressible` (those of `paper-swing` are the
    /// log's `plant`).
    pub fn metadata_json(&self, pose: Pose) -> String {
        let v = match self.model {
            MachineKind::PaperSwing => serde_json::json!({ "model": self.model.name() }),
            MachineKind::SwingCompressible => serde_json::json!({
                "model": self.model.name(),
                "params": self.compressible_params(pose),
            }),
        };
        v.to_string()
    }

    /// `swing-compressible`'s parameters with the inertias of `inertia` in `pose`.
    pub fn compressible_params(&self, pose: Pose) -> CompressibleParams {
        let mut p = self.compressible;
        if let Some((j_cab, j_up)) = self.inertia.inertias(pose) {
            p.j_cab = j_cab;
            p.j_up = j_up;
        }
        p
    }

    /// Builds the machine: `paper-swing` from `plant` (the scenario's, pose applied), or
    /// `swing-compressible` from [`MachineSpec::compressible_params`].
    pub fn build(&self, plant: &PlantParams, pose: Pose, seed: u64) -> Result<Machine, ParamError> {
        Ok(match self.model {
            MachineKind::PaperSwing => Machine::PaperSwing(PaperSwing::new(*plant, seed)?),
            MachineKind::SwingCompressible => Machine::SwingCompressible(SwingCompressible::new(
                self.compressible_params(pose),
                seed,
            )?),
        })
    }
}
