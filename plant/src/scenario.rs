//! Scenario definitions: pose, inertia setting, predictor, set-point schedule, duration,
//! seed and plant options, loadable from TOML; and their resolution into the parameter
//! sets of the plant and the controller.

use crate::limits;
use crate::machine::{Machine, MachineKind, MachineSpec};
use crate::swing::{PlantParams, J_CAB, J_UP_EXTENDED, J_UP_FLEXED};
use controller::{registry, ControllerSpec, Smc, SmcParams};
use hydraulics::{positive, ActuatorParams, ParamError};
use serde::{Deserialize, Serialize};

/// Configuration of the front attachment, which sets the plant's `J_up`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Pose {
    /// Boom, arm and bucket extended: `J_up = 1.34e5`.
    #[default]
    Extended,
    /// Flexed: `J_up = 5.66e4`.
    Flexed,
    /// `J_up` as given in `[plant]`.
    Custom,
}

impl Pose {
    /// The pose's nominal `J_up` (for `Custom`, `None`).
    pub fn j_up(self) -> Option<f64> {
        match self {
            Pose::Extended => Some(J_UP_EXTENDED),
            Pose::Flexed => Some(J_UP_FLEXED),
            Pose::Custom => None,
        }
    }

    /// Parses `extended` or `flexed` (or `custom`).
    pub fn parse(s: &str) -> Result<Self, UnknownName> {
        match s {
            "extended" => Ok(Pose::Extended),
            "flexed" => Ok(Pose::Flexed),
            "custom" => Ok(Pose::Custom),
            other => Err(UnknownName {
                what: "pose",
                given: other.to_string(),
                expected: "extended or flexed",
            }),
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Pose::Extended => "extended",
            Pose::Flexed => "flexed",
            Pose::Custom => "custom",
        }
    }
}

/// The paper's inertia settings of the controller (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Setting {
    /// `M_c = M_p = J_cab`.
    A,
    /// `M_c = J_cab`, `M_p = J_up`.
    B,
    /// `M_c = M_p = J_up`.
    C,
}

impl Setting {
    /// `(M_c, M_p)` for a body of inertia `j_up`.
    pub fn inertias(self, j_up: f64) -> (f64, f64) {
        match self {
            Setting::A => (J_CAB, J_CAB),
            Setting::B => (J_CAB, j_up),
            Setting::C => (j_up, j_up),
        }
    }

    /// Parses `A`, `B` or `C`.
    pub fn parse(s: &str) -> Result<Self, UnknownName> {
        match s {
            "A" | "a" => Ok(Setting::A),
            "B" | "b" => Ok(Setting::B),
            "C" | "c" => Ok(Setting::C),
            other => Err(UnknownName {
                what: "setting",
                given: other.to_string(),
                expected: "A, B or C",
            }),
        }
    }
}

/// A name that is not one of a choice's ([`Pose::parse`], [`Setting::parse`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{given}` (expected {expected})")]
pub struct UnknownName {
    /// What was being named (`pose`, `setting`).
    pub what: &'static str,
    /// The name given.
    pub given: String,
    /// The names there are.
    pub expected: &'static str,
}

/// One step of the set-point schedule: from time `t` on, the set-point is `p_d`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetpointStep {
    /// Time the step takes effect [s].
    pub t: f64,
    /// Set-point [rad].
    pub p_d: f64,
}

/// A simulated trial. Every field has the reference scenario's default; unknown TOML
/// keys are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// A label for tables and file names.
    pub name: String,
    /// Pose: sets the plant's `J_up` (and the Settings' `J_up`).
    pub pose: Pose,
    /// Inertia setting of the controller; ignored for an inertia given in `m_c`/`m_p`.
    pub setting: Setting,
    /// Explicit controller inertia `M_c` [kg m^2] (overrides the setting).
    pub m_c: Option<f64>,
    /// Explicit predictor inertia `M_p` [kg m^2] (overrides the setting).
    pub m_p: Option<f64>,
    /// Predictor look-ahead `Td_hat` [s].
    pub td_hat: f64,
    /// Switching-surface time constant `H` [s].
    pub h: f64,
    /// Controller period `T` [s].
    pub period: f64,
    /// Estimated external force `g_hat` [N m].
    pub g_hat: f64,
    /// Set-point schedule (the first step should be at `t = 0`).
    pub setpoints: Vec<SetpointStep>,
    /// Duration [s]: ticks `0..=round(duration/period)`.
    pub duration: f64,
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Controller version and overrides, `NAME@VERSION[,KEY=VALUE…]`.
    pub controller: String,
    /// The controller's nominal actuator model (Table 1 by default).
    pub controller_actuator: ActuatorParams,
    /// The plant (its `j_up` is set by `pose` unless the pose is `custom`): replay's
    /// model of the machine, and the simulated machine itself unless `machine` says
    /// otherwise.
    pub plant: PlantParams,
    /// The simulated machine (`[machine]`); absent: `paper-swing` from `plant`.
    #[serde(skip_serializing_if = "MachineSpec::is_default")]
    pub machine: MachineSpec,
}

impl Default for Scenario {
    /// The reference scenario: extended pose, Setting B, `Td_hat = 0.3 s`, 90°, 12 s.
    fn default() -> Self {
        Self {
            name: "reference".to_string(),
            pose: Pose::Extended,
            setting: Setting::B,
            m_c: None,
            m_p: None,
            td_hat: 0.3,
            h: 1.5,
            period: 0.01,
            g_hat: 0.0,
            setpoints: vec![SetpointStep {
                t: 0.0,
                p_d: std::f64::consts::FRAC_PI_2,
            }],
            duration: 12.0,
            seed: 0,
            controller: "smc@1".to_string(),
            controller_actuator: ActuatorParams::default(),
            plant: PlantParams::default(),
            machine: MachineSpec::default(),
        }
    }
}

/// Errors found when loading or resolving a scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// The TOML text does not parse (syntax, unknown key, wrong type).
    #[error("scenario: {0}")]
    Toml(String),
    /// A parameter is out of its domain.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The controller spec is wrong.
    #[error(transparent)]
    Controller(#[from] controller::RegistryError),
    /// Something else (set-point schedule, duration...).
    #[error("scenario: {0}")]
    Invalid(String),
}

/// Checks that the integration `step` divides the controller's `period`: the plant
/// advances a whole number of steps per tick, so a step that does not divide it would run
/// the machine's clock faster or slower than the controller's.
fn divides(section: &str, step: f64, period: f64) -> Result<(), ScenarioError> {
    let n = period / step;
    if (n - n.round()).abs() <= 1e-9 * n.max(1.0) {
        Ok(())
    } else {
        Err(ScenarioError::Invalid(format!(
            "{section} `step` = {step} s: must divide `period` = {period} s (a whole number of \
             steps per tick; {n:.4} here)"
        )))
    }
}

impl MachineSpec {
    /// Checks the machine's settings in `pose`: `swing-compressible`'s parameters as
    /// given (an inertia the preset replaces must still be a number) and as run; and that
    /// no setting is given that the model would ignore (`inertia`, `[machine.compressible]`
    /// with `paper-swing`).
    pub fn validate(&self, pose: Pose) -> Result<(), ScenarioError> {
        match self.model {
            MachineKind::SwingCompressible => {
                self.compressible.validate()?;
                self.compressible_params(pose).validate()?;
                Ok(())
            }
            MachineKind::PaperSwing if !self.is_default() => Err(ScenarioError::Invalid(
                "[machine]: `inertia` and `[machine.compressible]` apply to \
                 model = \"swing-compressible\" only; the machine is paper-swing (from \
                 [plant])"
                    .to_string(),
            )),
            MachineKind::PaperSwing => Ok(()),
        }
    }
}

impl Scenario {
    /// Checks that the simulated machine's integration step divides the controller's
    /// period `ctl_period` (the one the plant is advanced by, after the spec's overrides).
    pub fn check_step(&self, ctl_period: f64) -> Result<(), ScenarioError> {
        match self.machine.model {
            MachineKind::PaperSwing => divides("[plant]", self.plant.step, ctl_period),
            MachineKind::SwingCompressible => divides(
                "[machine.compressible]",
                self.machine.compressible.step,
                ctl_period,
            ),
        }
    }

    /// Parses and validates a scenario from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Toml(e.to_string()))?;
        s.validate()?;
        Ok(s)
    }

    /// The scenario as TOML (what the log attaches).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Number of ticks after tick 0: `K = round(duration / period)`.
    pub fn last_tick(&self) -> u64 {
        (self.duration / self.period).round() as u64
    }

    /// The plant's parameters with the pose applied.
    pub fn plant_params(&self) -> PlantParams {
        let mut p = self.plant;
        if let Some(j) = self.pose.j_up() {
            p.j_up = j;
        }
        p
    }

    /// Sets the machine's valve deadtime [s]: `[plant] td` (what replay models), and
    /// `swing-compressible`'s spool deadtime when that is the machine (set the model
    /// first).
    pub fn set_deadtime(&mut self, td: f64) {
        self.plant.td = td;
        if self.is_compressible() {
            self.machine.compressible.td = td;
        }
    }

    /// Sets the gyro's noise standard deviation [rad/s], as [`Scenario::set_deadtime`].
    pub fn set_gyro_noise(&mut self, std: f64) {
        self.plant.realism.gyro_noise_std = std;
        if self.is_compressible() {
            self.machine.compressible.gyro_noise_std = std;
        }
    }

    /// Sets the gyro's bias [rad/s], as [`Scenario::set_deadtime`].
    pub fn set_gyro_bias(&mut self, bias: f64) {
        self.plant.realism.gyro_bias = bias;
        if self.is_compressible() {
            self.machine.compressible.gyro_bias = bias;
        }
    }

    /// Sets the constant external torque on the cab [N m], as [`Scenario::set_deadtime`].
    pub fn set_external_torque(&mut self, torque: f64) {
        self.plant.realism.external_torque = torque;
        if self.is_compressible() {
            self.machine.compressible.external_torque = torque;
        }
    }

    fn is_compressible(&self) -> bool {
        self.machine.model == MachineKind::SwingCompressible
    }

    /// The simulated machine ([`MachineSpec::build`]) seeded with `seed`.
    pub fn build_machine(&self) -> Result<Machine, ScenarioError> {
        Ok(self
            .machine
            .build(&self.plant_params(), self.pose, self.seed)?)
    }

    /// The controller's parameters before the spec's overrides.
    pub fn controller_params(&self) -> SmcParams {
        let j_up = self.pose.j_up().unwrap_or(self.plant.j_up);
        let (m_c, m_p) = self.setting.inertias(j_up);
        SmcParams {
            t: self.period,
            h: self.h,
            m_c: self.m_c.unwrap_or(m_c),
            m_p: self.m_p.unwrap_or(m_p),
            td_hat: self.td_hat,
            g_hat: self.g_hat,
            v_max: None,
            actuator: self.controller_actuator,
        }
    }

    /// The parsed controller spec.
    pub fn controller_spec(&self) -> Result<ControllerSpec, ScenarioError> {
        Ok(registry::parse_spec(&self.controller)?)
    }

    /// Builds the controller the scenario names.
    pub fn build_controller(&self) -> Result<Smc, ScenarioError> {
        Ok(registry::build(
            &self.controller_spec()?,
            &self.controller_params(),
        )?)
    }

    /// Checks the whole scenario, naming the field and value that is wrong. The ranges
    /// (see [`crate::limits`]): `period` 1 ms to 1 s (also the built controller's, after
    /// the spec's overrides); `duration` > 0 and at most [`limits::MAX_TICKS`] periods;
    /// 1 to [`limits::MAX_SETPOINTS`] set-point steps, each `t` in 0..=30 days and
    /// increasing, `|p_d|` at most 100 rad; `m_c`, `m_p` finite and > 0; the plant's
    /// `step` 1 µs to 1 ms and at most the period, `td` 0 to 10 s, and its realism
    /// options bounded (see [`crate::Realism::validate`]).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        positive("duration", self.duration)?;
        limits::within(
            "period",
            self.period,
            limits::PERIOD_MIN,
            limits::PERIOD_MAX,
            "must be between 0.001 and 1 s",
        )?;
        if let Some(m) = self.m_c {
            positive("m_c", m)?;
        }
        if let Some(m) = self.m_p {
            positive("m_p", m)?;
        }
        let ticks = self.duration / self.period;
        if ticks.round() > limits::MAX_TICKS as f64 {
            return Err(ScenarioError::Invalid(format!(
                "`duration` = {} s: must be at most {} periods ({} s at period {} s): \
                 a simulated run keeps every tick in memory",
                self.duration,
                limits::MAX_TICKS,
                limits::MAX_TICKS as f64 * self.period,
                self.period
            )));
        }
        if self.setpoints.is_empty() {
            return Err(ScenarioError::Invalid(
                "`setpoints` is empty: give at least one {t, p_d}".into(),
            ));
        }
        if self.setpoints.len() > limits::MAX_SETPOINTS {
            return Err(ScenarioError::Invalid(format!(
                "`setpoints` has {} steps: must be at most {}",
                self.setpoints.len(),
                limits::MAX_SETPOINTS
            )));
        }
        let mut last = f64::NEG_INFINITY;
        for (i, s) in self.setpoints.iter().enumerate() {
            let t_ok = s.t.is_finite() && (0.0..=limits::TIME_MAX).contains(&s.t);
            let p_ok = s.p_d.is_finite() && s.p_d.abs() <= limits::P_D_MAX;
            if !(t_ok && p_ok) {
                return Err(ScenarioError::Invalid(format!(
                    "setpoints[{i}] = {{t = {}, p_d = {}}}: t must be between 0 and {} s \
                     (30 days), |p_d| at most {} rad",
                    s.t,
                    s.p_d,
                    limits::TIME_MAX,
                    limits::P_D_MAX
                )));
            }
            if s.t <= last {
                return Err(ScenarioError::Invalid(format!(
                    "setpoints[{i}].t = {} does not come after the previous step",
                    s.t
                )));
            }
            last = s.t;
        }
        let plant = self.plant_params();
        limits::within(
            "step",
            plant.step,
            limits::STEP_MIN,
            limits::STEP_MAX,
            "must be between 1e-6 and 1e-3 s",
        )?;
        if plant.step > self.period {
            return Err(ScenarioError::Invalid(format!(
                "[plant] `step` = {} s: must not exceed the period {} s",
                plant.step, self.period
            )));
        }
        limits::within(
            "td",
            plant.td,
            0.0,
            limits::TD_MAX,
            "must be between 0 and 10 s",
        )?;
        plant.validate()?;
        self.machine.validate(self.pose)?;
        if self.machine.model == MachineKind::SwingCompressible {
            let m = self.machine.compressible_params(self.pose);
            if m.step > self.period {
                return Err(ScenarioError::Invalid(format!(
                    "[machine.compressible] `step` = {} s: must not exceed the period {} s",
                    m.step, self.period
                )));
            }
        }
        for (k, v) in &self.controller_spec()?.overrides {
            if k == "t" && !(v.is_finite() && (limits::PERIOD_MIN..=limits::PERIOD_MAX).contains(v))
            {
                return Err(ScenarioError::Invalid(format!(
                    "controller `{}`: override t = {v}: must be between {} and {} s",
                    self.controller,
                    limits::PERIOD_MIN,
                    limits::PERIOD_MAX
                )));
            }
        }
        let ctl = self.build_controller()?;
        let t = controller::Controller::period(&ctl);
        if !(limits::PERIOD_MIN..=limits::PERIOD_MAX).contains(&t) {
            return Err(ScenarioError::Invalid(format!(
                "controller `{}`: period t = {t} s: must be between {} and {} s",
                self.controller,
                limits::PERIOD_MIN,
                limits::PERIOD_MAX
            )));
        }
        Ok(())
    }

    /// The set-point at tick `k` (the latest step whose tick is `<= k`; before the first
    /// step, the first step's value).
    pub fn setpoint_at(&self, k: u64) -> f64 {
        let mut p_d = self.setpoints.first().map_or(0.0, |s| s.p_d);
        for s in &self.setpoints {
            if (s.t / self.period).round() as u64 <= k {
                p_d = s.p_d;
            } else {
                break;
            }
        }
        p_d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_reference() {
        let s = Scenario::default();
        s.validate().unwrap();
        assert_eq!(s.last_tick(), 1200);
        let c = s.controller_params();
        assert_eq!((c.m_c, c.m_p, c.td_hat), (J_CAB, J_UP_EXTENDED, 0.3));
        assert_eq!(s.plant_params().j_up, J_UP_EXTENDED);
    }

    #[test]
    fn toml_round_trip_and_errors() {
        let s = Scenario {
            pose: Pose::Flexed,
            setting: Setting::C,
            ..Default::default()
        };
        let back = Scenario::from_toml_str(&s.to_toml()).unwrap();
        assert_eq!(back, s);
        let e = Scenario::from_toml_str("td_hat = -0.1").unwrap_err();
        assert!(e.to_string().contains("td_hat"), "{e}");
        let e = Scenario::from_toml_str("bogus = 1").unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
        let e = Scenario::from_toml_str("[plant]\nj_cab = 0.0").unwrap_err();
        assert!(e.to_string().contains("j_cab"), "{e}");
        let e = Scenario::from_toml_str("h = nan").unwrap_err();
        assert!(e.to_string().contains("`h`"), "{e}");
        let e = Scenario::from_toml_str("[plant.actuator]\nq = -1.0").unwrap_err();
        assert!(e.to_string().contains("`q`"), "{e}");
        let e = Scenario::from_toml_str("controller = \"pid@1\"").unwrap_err();
        assert!(e.to_string().contains("pid@1"), "{e}");
    }

    #[test]
    fn numbers_out_of_range_are_named() {
        let cases = [
            ("period = 0.0", "`period`"),
            ("period = 1e-12", "`period`"),
            ("period = 2.0", "`period`"),
            ("duration = 1e300", "`duration`"),
            ("duration = 10001.0", "`duration`"),
            ("duration = -1.0", "`duration`"),
            ("[plant]\nstep = 1e-300", "`step`"),
            ("[plant]\nstep = 0.02", "`step`"),
            ("period = 0.001\n[plant]\nstep = 0.001", ""),
            ("[plant]\ntd = 11.0", "`td`"),
            (
                "[plant.realism]\ngyro_noise_std = 1e300",
                "`gyro_noise_std`",
            ),
            ("[plant.realism]\ngyro_bias = -11.0", "`gyro_bias`"),
            (
                "[plant.realism]\nexternal_torque = 1e10",
                "`external_torque`",
            ),
            ("[[setpoints]]\nt = 0.0\np_d = 1e300", "setpoints[0]"),
            ("[[setpoints]]\nt = 1e300\np_d = 1.0", "setpoints[0]"),
            (
                "controller = \"smc@1,t=1e-12\"",
                "override t = 0.000000000001",
            ),
            ("controller = \"smc@1,t=5\"", "override t = 5"),
        ];
        for (text, needle) in cases {
            match Scenario::from_toml_str(text) {
                Ok(_) => assert!(needle.is_empty(), "{text} loaded"),
                Err(e) => {
                    assert!(!needle.is_empty(), "{text}: {e}");
                    assert!(e.to_string().contains(needle), "{text}: {e}");
                }
            }
        }
        // The edges load: a million ticks, the shortest and longest periods.
        for text in [
            "duration = 10000.0",
            "period = 0.001\nduration = 1000.0",
            "period = 1.0\nduration = 1.0",
        ] {
            Scenario::from_toml_str(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        }
        let many: String = (0..=limits::MAX_SETPOINTS)
            .map(|i| format!("[[setpoints]]\nt = {i}.0\np_d = 0.0\n"))
            .collect();
        let e = Scenario::from_toml_str(&many).unwrap_err();
        assert!(e.to_string().contains("`setpoints` has 1001 steps"), "{e}");
    }

    #[test]
    fn schedule_lookup() {
        let s = Scenario {
            setpoints: vec![
                SetpointStep { t: 0.0, p_d: 1.0 },
                SetpointStep { t: 5.0, p_d: -1.0 },
            ],
            ..Default::default()
        };
        assert_eq!(s.setpoint_at(0), 1.0);
        assert_eq!(s.setpoint_at(499), 1.0);
        assert_eq!(s.setpoint_at(500), -1.0);
    }
}
