//! Physical parameters of the swing actuator (Table 1 of the paper) and their validation.
//!
//! The parameter set is plain data: it is what a TOML file names, what a log's metadata
//! carries and what the robustness study perturbs. Derived constants live in
//! [`crate::Actuator`], computed once from a validated set.

use serde::{Deserialize, Serialize};

/// Error raised when a parameter set is not physically meaningful or cannot be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// A field holds a value that is not allowed (non-finite, zero or negative, out of range).
    #[error("parameter `{field}` = {value}: {reason}")]
    Invalid {
        /// Name of the field as written in TOML.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What is required of it.
        reason: &'static str,
    },
    /// The TOML text could not be parsed into a parameter set (syntax, unknown key, type).
    #[error("actuator parameters: {0}")]
    Toml(String),
}

/// Actuator parameters at the motor, as in Table 1 of the paper, plus the swing reduction.
///
/// Areas are per motor radian; the model multiplies them by [`ActuatorParams::gear_ratio`]
/// to express everything at the swing axis (SPEC §2). Unknown TOML keys are rejected.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorParams {
    /// Head-side equivalent area A_h [m^3/rad of the motor].
    pub a_h: f64,
    /// Rod-side equivalent area A_r [m^3/rad of the motor].
    pub a_r: f64,
    /// Head-side relief pressure P_hM [Pa].
    pub p_hm: f64,
    /// Rod-side relief pressure P_rM [Pa].
    pub p_rm: f64,
    /// Pump relief pressure P_M [Pa].
    pub p_m: f64,
    /// Pump flow Q [m^3/s].
    pub q: f64,
    /// Pump-to-head opening a_ph [m^2].
    pub a_ph: f64,
    /// Pump-to-rod opening a_pr [m^2].
    pub a_pr: f64,
    /// Rod-to-tank opening a_tr [m^2].
    pub a_tr: f64,
    /// Head-to-tank opening a_th [m^2].
    pub a_th: f64,
    /// Bleed-off opening a_b [m^2].
    pub a_b: f64,
    /// Spool stroke at which the bleed-off closes, u_b [-].
    pub u_b: f64,
    /// Discharge coefficient of the pump-to-head orifice C_ph [-].
    pub c_ph: f64,
    /// Discharge coefficient of the pump-to-rod orifice C_pr [-].
    pub c_pr: f64,
    /// Discharge coefficient of the rod-to-tank orifice C_tr [-].
    pub c_tr: f64,
    /// Discharge coefficient of the head-to-tank orifice C_th [-].
    pub c_th: f64,
    /// Discharge coefficient of the bleed-off orifice C_b [-].
    pub c_b: f64,
    /// Oil density rho [kg/m^3].
    pub rho: f64,
    /// Reduction ratio N between motor and swing axis [-].
    pub gear_ratio: f64,
}

impl Default for ActuatorParams {
    /// Table 1 of the paper (simulated 20-ton excavator), `N = 130`.
    fn default() -> Self {
        Self {
            a_h: 2.05e-5,
            a_r: 2.05e-5,
            p_hm: 29e6,
            p_rm: 29e6,
            p_m: 35e6,
            q: 3.7e-3,
            a_ph: 1.2e-4,
            a_pr: 1.2e-4,
            a_tr: 5.0e-5,
            a_th: 5.0e-5,
            a_b: 1.0e-4,
            u_b: 0.1,
            c_ph: 0.6,
            c_pr: 0.6,
            c_tr: 0.6,
            c_th: 0.6,
            c_b: 0.6,
            rho: 850.0,
            gear_ratio: 130.0,
        }
    }
}

/// Names of the 18 Table 1 symbols, in the order of [`ActuatorParams::symbols`].
pub const SYMBOLS: [&str; 18] = [
    "a_h", "a_r", "p_hm", "p_rm", "p_m", "q", "a_ph", "a_pr", "a_tr", "a_th", "a_b", "u_b", "c_ph",
    "c_pr", "c_tr", "c_th", "c_b", "rho",
];

impl ActuatorParams {
    /// The 18 Table 1 symbols in the order of [`SYMBOLS`] (the gear ratio is not one of them).
    pub fn symbols(&self) -> [f64; 18] {
        [
            self.a_h, self.a_r, self.p_hm, self.p_rm, self.p_m, self.q, self.a_ph, self.a_pr,
            self.a_tr, self.a_th, self.a_b, self.u_b, self.c_ph, self.c_pr, self.c_tr, self.c_th,
            self.c_b, self.rho,
        ]
    }

    /// Mutable references to the 18 Table 1 symbols, in the order of [`SYMBOLS`].
    pub fn symbols_mut(&mut self) -> [&mut f64; 18] {
        [
            &mut self.a_h,
            &mut self.a_r,
            &mut self.p_hm,
            &mut self.p_rm,
            &mut self.p_m,
            &mut self.q,
            &mut self.a_ph,
            &mut self.a_pr,
            &mut self.a_tr,
            &mut self.a_th,
            &mut self.a_b,
            &mut self.u_b,
            &mut self.c_ph,
            &mut self.c_pr,
            &mut self.c_tr,
            &mut self.c_th,
            &mut self.c_b,
            &mut self.rho,
        ]
    }

    /// This set with each Table 1 symbol multiplied by the matching factor.
    pub fn scaled(&self, factors: &[f64; 18]) -> Self {
        let mut out = *self;
        for (s, k) in out.symbols_mut().into_iter().zip(factors) {
            *s *= k;
        }
        out
    }

    /// Checks that every field is finite and strictly positive (and `u_b <= 1`).
    pub fn validate(&self) -> Result<(), ParamError> {
        for (name, value) in SYMBOLS
            .iter()
            .zip(self.symbols())
            .chain(std::iter::once((&"gear_ratio", self.gear_ratio)))
        {
            positive(name, value)?;
        }
        if self.u_b > 1.0 {
            return Err(ParamError::Invalid {
                field: "u_b",
                value: self.u_b,
                reason: "must not exceed the full spool stroke 1",
            });
        }
        Ok(())
    }

    /// Parses and validates a TOML table of parameters; missing keys take Table 1 values.
    pub fn from_toml_str(text: &str) -> Result<Self, ParamError> {
        let p: Self = toml::from_str(text).map_err(|e| ParamError::Toml(e.to_string()))?;
        p.validate()?;
        Ok(p)
    }
}

/// Returns an error naming `field` unless `value` is finite and strictly positive.
pub fn positive(field: &'static str, value: f64) -> Result<(), ParamError> {
    if !value.is_finite() {
        Err(ParamError::Invalid {
            field,
            value,
            reason: "must be finite",
        })
    } else if value <= 0.0 {
        Err(ParamError::Invalid {
            field,
            value,
            reason: "must be strictly positive",
        })
    } else {
        Ok(())
    }
}
