//! One interface over the machine models: the [`SwingPlant`] trait both plants implement,
//! and [`Machine`], the enum a simulated machine, `excavlog sim --machine` or the
//! recorder's sim bus selects by name.

use crate::compressible::{CompressibleParams, SwingCompressible, COMPRESSIBLE_NAME};
use crate::swing::{PaperSwing, PlantParams, SwingState};
use crate::PLANT_NAME;
use hydraulics::ParamError;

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

/// Which machine model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum MachineKind {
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
