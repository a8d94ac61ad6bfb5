//! Scenario definitions: pose, inertia setting, predictor, set-point schedule, duration,
//! seed and plant options, loadable from TOML; and their resolution into the parameter
//! sets of the plant and the controller.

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
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "extended" => Ok(Pose::Extended),
            "flexed" => Ok(Pose::Flexed),
            "custom" => Ok(Pose::Custom),
            other => Err(format!(
                "unknown pose `{other}` (expected extended or flexed)"
            )),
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
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "A" | "a" => Ok(Setting::A),
            "B" | "b" => Ok(Setting::B),
            "C" | "c" => Ok(Setting::C),
            other => Err(format!("unknown setting `{other}` (expected A, B or C)")),
        }
    }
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
    /// The plant (its `j_up` is set by `pose` unless the pose is `custom`).
    pub plant: PlantParams,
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

impl Scenario {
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

    /// Checks the whole scenario, naming the field and value that is wrong.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        positive("duration", self.duration)?;
        positive("period", self.period)?;
        if let Some(m) = self.m_c {
            positive("m_c", m)?;
        }
        if let Some(m) = self.m_p {
            positive("m_p", m)?;
        }
        if self.duration / self.period > 1e8 {
            return Err(ScenarioError::Invalid(format!(
                "duration {} s is more than 1e8 periods",
                self.duration
            )));
        }
        if self.setpoints.is_empty() {
            return Err(ScenarioError::Invalid(
                "`setpoints` is empty: give at least one {t, p_d}".into(),
            ));
        }
        let mut last = f64::NEG_INFINITY;
        for (i, s) in self.setpoints.iter().enumerate() {
            if !s.t.is_finite() || !s.p_d.is_finite() || s.t < 0.0 {
                return Err(ScenarioError::Invalid(format!(
                    "setpoints[{i}] = {{t = {}, p_d = {}}}: t must be finite and >= 0, p_d finite",
                    s.t, s.p_d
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
        self.plant_params().validate()?;
        self.build_controller()?;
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
