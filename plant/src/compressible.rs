//! The machine model `swing-compressible`: the circuit of the paper's Fig. 1 in swing
//! coordinates with what the quasistatic model Γ leaves out: compressible oil in the two
//! chambers and the pump line, square-root-law orifices, relief and check valves with
//! finite gradients, motor leakage, the spool's deadtime, lag and dead band, bearing
//! friction with stick-slip, and a MEMS gyro (noise, bias, quantisation, sample jitter).
//!
//! Equations, units, defaults and sources: `plant/README.md`. Numerics: per substep the
//! three pressures are advanced by backward Euler (Newton on a 3x3 SPD system, unconditionally
//! stable), the spool lag and the bodies by the same semi-implicit Euler as `paper-swing`.

use crate::gyro::{GyroErrors, ReportedPosition};
use crate::limits::within;
use crate::rng::Rng;
use crate::swing::{SwingState, J_CAB, J_UP_EXTENDED, J_UP_FLEXED};
use crate::Pose;
use hydraulics::{positive, ActuatorParams, ParamError};
use serde::{Deserialize, Serialize};

/// Name of this machine model, as configs and logs carry it.
pub const COMPRESSIBLE_NAME: &str = "swing-compressible";

/// Inertia ratio `J_up,ex / J_cab` of the experiment's excavator (paper Section V-A).
pub const EXPERIMENT_RATIO_EXTENDED: f64 = 9.92;
/// Inertia ratio `J_up,fl / J_cab` of the experiment's excavator (paper Section V-A).
pub const EXPERIMENT_RATIO_FLEXED: f64 = 4.61;
/// Cab inertia of the experiment preset [kg m^2]: `J_up,ex` of the simulation (1.34e5)
/// divided by 9.92 (the paper gives only the ratios; the scale keeps the extended pose's
/// whole-body inertia, hence the hydraulic natural frequency, of the simulation).
pub const J_CAB_EXPERIMENT: f64 = J_UP_EXTENDED / EXPERIMENT_RATIO_EXTENDED;

/// Which inertias a preset takes: the paper's simulation (Section IV-A) or its
/// experiment's ratios (Section V-A).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InertiaPreset {
    /// `J_cab = 3.37e4`, `J_up = 1.34e5` (extended) or `5.66e4` (flexed).
    #[default]
    Simulation,
    /// `J_cab = 1.34e5/9.92 = 1.351e4`, `J_up = 9.92 J_cab` (extended) or `4.61 J_cab`
    /// (flexed).
    Experiment,
}

impl InertiaPreset {
    /// `(J_cab, J_up)` of the preset in `pose` (`None` for [`Pose::Custom`]).
    pub fn inertias(self, pose: Pose) -> Option<(f64, f64)> {
        match (self, pose) {
            (_, Pose::Custom) => None,
            (InertiaPreset::Simulation, Pose::Extended) => Some((J_CAB, J_UP_EXTENDED)),
            (InertiaPreset::Simulation, Pose::Flexed) => Some((J_CAB, J_UP_FLEXED)),
            (InertiaPreset::Experiment, Pose::Extended) => Some((
                J_CAB_EXPERIMENT,
                J_CAB_EXPERIMENT * EXPERIMENT_RATIO_EXTENDED,
            )),
            (InertiaPreset::Experiment, Pose::Flexed) => {
                Some((J_CAB_EXPERIMENT, J_CAB_EXPERIMENT * EXPERIMENT_RATIO_FLEXED))
            }
        }
    }
}

/// Parameters of `swing-compressible`. Every field has a documented default (unit,
/// value, source in `plant/README.md`); unknown TOML keys are rejected.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompressibleParams {
    /// Cab inertia `J_cab` [kg m^2]; default 3.37e4 (paper IV-A).
    pub j_cab: f64,
    /// Whole upper body inertia `J_up` [kg m^2]; default 1.34e5 (paper IV-A, extended).
    pub j_up: f64,
    /// Cab-attachment stiffness `k_l` [N m/rad]; default 1.0e8 (SPEC §6).
    pub k_l: f64,
    /// Cab-attachment damping `d_l` [N m s/rad]; default 6.0e5 (SPEC §6).
    pub d_l: f64,
    /// Actuator-cab stiffness `k_s` [N m/rad]; default 5.0e7 (paper IV-A).
    pub k_s: f64,
    /// Actuator-cab damping `d_s` [N m s/rad]; default 3.0e5 (paper IV-A).
    pub d_s: f64,
    /// Bearing Coulomb friction `F_c` [N m]; default 2.0e3 (assumed, 2.6 % of `F_hM`).
    pub coulomb_friction: f64,
    /// Bearing viscous friction `d_v` [N m s/rad]; default 5.0e3 (assumed).
    pub viscous_friction: f64,
    /// Constant external torque `g` on the cab [N m]; default 0 (level ground).
    pub external_torque: f64,
    /// Table 1 of the paper: areas per motor radian, gear ratio 130, relief settings,
    /// pump flow, orifice areas and coefficients, bleed opening, oil density.
    pub actuator: ActuatorParams,
    /// Effective bulk modulus of oil, hoses and entrained air `beta` [Pa]; default 1.4e9.
    pub bulk_modulus: f64,
    /// Oil volume of the head side at `x_a = 0` (hoses, valve passages, motor ports)
    /// `V_h0` [m^3]; default 2.0e-3.
    pub volume_head: f64,
    /// Oil volume of the rod side at `x_a = 0` `V_r0` [m^3]; default 2.0e-3.
    pub volume_rod: f64,
    /// Oil volume of the pump line between pump and valve block `V_p` [m^3]; default 1.0e-3.
    pub volume_pump: f64,
    /// Fraction `lambda` of the swept volume `N A x_a` the chambers store [-]: 0 for a
    /// continuous-rotation motor (default: 130 motor turns per swing turn), 1 for a vane
    /// actuator; volumes are floored at 10 % of `V_h0`, `V_r0`.
    pub volume_change: f64,
    /// Pressure drop `p_lam` [Pa] below which orifice flow turns laminar (regularises the
    /// square root at 0); default 1.0e4.
    pub laminar_pressure: f64,
    /// Pressure rise [Pa] over its setting at which a relief valve (the two port reliefs
    /// and the pump relief) passes the full pump flow `Q`; default 1.0e6.
    pub relief_override: f64,
    /// Depression below tank [Pa] at which an anti-cavitation check valve passes the
    /// full pump flow `Q`; default 1.0e5.
    pub check_override: f64,
    /// Cross-port leakage of the motor `K_lk` [m^3/(s Pa)]; default 5.0e-12 (about 4 % of
    /// `Q` at 29 MPa, a volumetric efficiency of 96 %).
    pub leakage: f64,
    /// Spool deadtime `T_d` [s] (CAN, ECU, pilot valves); default 0.30.
    pub td: f64,
    /// Spool lag natural frequency `w0` [rad/s]; default 30.
    pub w0: f64,
    /// Spool lag damping ratio `zeta` [-]; default 0.9.
    pub zeta: f64,
    /// Spool dead band as a fraction of the stroke [-]: the overlap the valve ECU leaves
    /// uncompensated; default 0.0005.
    pub dead_band: f64,
    /// Standard deviation of the gyro's white noise [rad/s]; default 1.0e-3.
    pub gyro_noise_std: f64,
    /// Gyro bias left after zeroing [rad/s]; default 2.0e-4.
    pub gyro_bias: f64,
    /// Gyro quantisation step [rad/s]; default 1.0e-4 (0 = none).
    pub gyro_resolution: f64,
    /// Constant age of the gyro's sample at a read [s]; default 2.0e-3.
    pub gyro_latency: f64,
    /// Extra sample age, uniform in `[0, gyro_jitter)` at each read [s]; default 1.0e-3.
    pub gyro_jitter: f64,
    /// The position `p` read is the integral of the gyro (`p_k = p_{k-1} + T v_k`), as on
    /// the paper's machine; else the true cab angle. Default true.
    pub integrate_position: bool,
    /// Pressure of both chambers at the start [Pa]; default 0 (tank: the machine starts
    /// with the spool centred and the chambers relieved). The pump line starts at 0.
    pub initial_pressure: f64,
    /// Integration step `h` [s]; default 1.0e-4 (as `paper-swing`).
    pub step: f64,
}

impl Default for CompressibleParams {
    /// The documented defaults (simulation inertias, extended pose).
    fn default() -> Self {
        Self {
            j_cab: J_CAB,
            j_up: J_UP_EXTENDED,
            k_l: 1.0e8,
            d_l: 6.0e5,
            k_s: 5.0e7,
            d_s: 3.0e5,
            coulomb_friction: 2.0e3,
            viscous_friction: 5.0e3,
            external_torque: 0.0,
            actuator: ActuatorParams::default(),
            bulk_modulus: 1.4e9,
            volume_head: 2.0e-3,
            volume_rod: 2.0e-3,
            volume_pump: 1.0e-3,
            volume_change: 0.0,
            laminar_pressure: 1.0e4,
            relief_override: 1.0e6,
            check_override: 1.0e5,
            leakage: 5.0e-12,
            td: 0.30,
            w0: 30.0,
            zeta: 0.9,
            dead_band: 0.0005,
            gyro_noise_std: 1.0e-3,
            gyro_bias: 2.0e-4,
            gyro_resolution: 1.0e-4,
            gyro_latency: 2.0e-3,
            gyro_jitter: 1.0e-3,
            integrate_position: true,
            initial_pressure: 0.0,
            step: 1.0e-4,
        }
    }
}

/// Largest bulk modulus accepted [Pa] (the limit test uses 1.4e13).
const BETA_MAX: f64 = 1e15;
/// Largest oil volume of one side [m^3].
const VOLUME_MAX: f64 = 1.0;

impl CompressibleParams {
    /// The defaults with the inertias of `preset` in `pose` (unchanged for `Custom`).
    pub fn preset(pose: Pose, preset: InertiaPreset) -> Self {
        let mut p = Self::default();
        if let Some((j_cab, j_up)) = preset.inertias(pose) {
            p.j_cab = j_cab;
            p.j_up = j_up;
        }
        p
    }

    /// The model reduced toward `paper-swing` (limit test): bulk modulus `beta_scale`
    /// times the default, the spool of SPEC §6 (0.3 s, 94.2 rad/s, `zeta = 1`, no dead
    /// band), near-ideal valves (`p_lam` 1 Pa, overrides 1 kPa), no leakage, no friction,
    /// an ideal gyro.
    pub fn quasistatic_limit(beta_scale: f64) -> Self {
        Self {
            bulk_modulus: 1.4e9 * beta_scale,
            laminar_pressure: 1.0,
            relief_override: 1.0e3,
            check_override: 1.0e3,
            leakage: 0.0,
            td: 0.3,
            w0: 94.2,
            zeta: 1.0,
            dead_band: 0.0,
            coulomb_friction: 0.0,
            viscous_friction: 0.0,
            gyro_noise_std: 0.0,
            gyro_bias: 0.0,
            gyro_resolution: 0.0,
            gyro_latency: 0.0,
            gyro_jitter: 0.0,
            integrate_position: false,
            ..Self::default()
        }
    }

    /// Hydraulic stiffness at the swing axis at `x_a = 0`,
    /// `k_h = beta (N A_h)^2 / V_h0 + beta (N A_r)^2 / V_r0` [N m/rad].
    pub fn hydraulic_stiffness(&self) -> f64 {
        let n = self.actuator.gear_ratio;
        let (ah, ar) = (n * self.actuator.a_h, n * self.actuator.a_r);
        self.bulk_modulus * (ah * ah / self.volume_head + ar * ar / self.volume_rod)
    }

    /// Lowest undamped natural frequency of the swing on trapped oil [Hz]: the oil spring
    /// `k_h` in series with `k_s` (`k_e = 1/(1/k_h + 1/k_s)`) holding the cab, the link
    /// `k_l` to the attachment; the lower root of
    /// `J_cab J_l w^4 - (J_cab k_l + J_l (k_e + k_l)) w^2 + k_e k_l = 0`
    /// (`sqrt(k_e / J_cab)` without attachment).
    pub fn natural_frequency_hz(&self) -> f64 {
        let k_e = 1.0 / (1.0 / self.hydraulic_stiffness() + 1.0 / self.k_s);
        let (jc, jl, kl) = (self.j_cab, self.j_up - self.j_cab, self.k_l);
        let w2 = if jl > 0.0 {
            let b = jc * kl + jl * (k_e + kl);
            let c = jc * jl;
            // Lower root, written to avoid cancellation.
            2.0 * k_e * kl / (b + (b * b - 4.0 * c * k_e * kl).sqrt())
        } else {
            k_e / jc
        };
        w2.sqrt() / std::f64::consts::TAU
    }

    /// Checks every field, naming the first one out of its range. The ranges keep the
    /// explicit parts of the scheme inside their stability margin (`h w0 <= 0.5`, link
    /// and friction terms `h omega <= 0.5`) and every division defined.
    pub fn validate(&self) -> Result<(), ParamError> {
        for (f, v) in [
            ("j_cab", self.j_cab),
            ("j_up", self.j_up),
            ("k_l", self.k_l),
            ("d_l", self.d_l),
            ("k_s", self.k_s),
            ("d_s", self.d_s),
            ("w0", self.w0),
            ("zeta", self.zeta),
        ] {
            positive(f, v)?;
        }
        if self.j_up < self.j_cab {
            return Err(ParamError::Invalid {
                field: "j_up",
                value: self.j_up,
                reason: "must be at least j_cab (the attachment's inertia is j_up - j_cab)",
            });
        }
        within(
            "step",
            self.step,
            crate::limits::STEP_MIN,
            crate::limits::STEP_MAX,
            "must be between 1e-6 and 1e-3 s",
        )?;
        within(
            "td",
            self.td,
            0.0,
            crate::limits::TD_MAX,
            "must be between 0 and 10 s",
        )?;
        within(
            "bulk_modulus",
            self.bulk_modulus,
            1e7,
            BETA_MAX,
            "must be between 1e7 and 1e15 Pa (oil: about 1.4e9)",
        )?;
        for (f, v) in [
            ("volume_head", self.volume_head),
            ("volume_rod", self.volume_rod),
            ("volume_pump", self.volume_pump),
        ] {
            within(f, v, 1e-6, VOLUME_MAX, "must be between 1e-6 and 1 m^3")?;
        }
        within(
            "volume_change",
            self.volume_change,
            0.0,
            1.0,
            "must be between 0 (motor) and 1 (vane actuator)",
        )?;
        within(
            "laminar_pressure",
            self.laminar_pressure,
            1e-3,
            1e6,
            "must be between 1e-3 and 1e6 Pa",
        )?;
        within(
            "relief_override",
            self.relief_override,
            1.0,
            1e7,
            "must be between 1 Pa and 10 MPa",
        )?;
        within(
            "check_override",
            self.check_override,
            1.0,
            1e7,
            "must be between 1 Pa and 10 MPa",
        )?;
        within(
            "leakage",
            self.leakage,
            0.0,
            1e-9,
            "must be between 0 and 1e-9 m^3/(s Pa)",
        )?;
        within(
            "dead_band",
            self.dead_band,
            0.0,
            0.5,
            "must be between 0 and 0.5 of the stroke",
        )?;
        within(
            "coulomb_friction",
            self.coulomb_friction,
            0.0,
            crate::limits::TORQUE_MAX,
            "must be between 0 and 1e9 N m",
        )?;
        within(
            "viscous_friction",
            self.viscous_friction,
            0.0,
            crate::limits::TORQUE_MAX,
            "must be between 0 and 1e9 N m s/rad",
        )?;
        within(
            "external_torque",
            self.external_torque,
            -crate::limits::TORQUE_MAX,
            crate::limits::TORQUE_MAX,
            "must be between -1e9 and 1e9 N m",
        )?;
        within(
            "gyro_noise_std",
            self.gyro_noise_std,
            0.0,
            crate::limits::GYRO_NOISE_MAX,
            "must be between 0 and 10 rad/s",
        )?;
        within(
            "gyro_bias",
            self.gyro_bias,
            -crate::limits::GYRO_BIAS_MAX,
            crate::limits::GYRO_BIAS_MAX,
            "must be between -10 and 10 rad/s",
        )?;
        within(
            "gyro_resolution",
            self.gyro_resolution,
            0.0,
            crate::limits::GYRO_RESOLUTION_MAX,
            "must be between 0 and 1 rad/s",
        )?;
        within(
            "gyro_latency",
            self.gyro_latency,
            0.0,
            0.1,
            "must be between 0 and 0.1 s",
        )?;
        within(
            "gyro_jitter",
            self.gyro_jitter,
            0.0,
            0.1,
            "must be between 0 and 0.1 s",
        )?;
        within(
            "initial_pressure",
            self.initial_pressure,
            0.0,
            self.actuator.p_hm.min(self.actuator.p_rm),
            "must be between 0 and the port relief settings",
        )?;
        self.actuator.validate()?;
        let h = self.step;
        if h * self.w0 > 0.5 {
            return Err(ParamError::Invalid {
                field: "w0",
                value: self.w0,
                reason: "step * w0 must be at most 0.5 (explicit spool lag)",
            });
        }
        let j_l = self.j_up - self.j_cab;
        let inv_j = 1.0 / self.j_cab + if j_l > 0.0 { 1.0 / j_l } else { 0.0 };
        if h * (self.k_l * inv_j).sqrt() > 0.5 {
            return Err(ParamError::Invalid {
                field: "k_l",
                value: self.k_l,
                reason: "step * sqrt(k_l (1/J_cab + 1/J_l)) must be at most 0.5",
            });
        }
        if h * self.d_l * inv_j > 0.5 {
            return Err(ParamError::Invalid {
                field: "d_l",
                value: self.d_l,
                reason: "step * d_l (1/J_cab + 1/J_l) must be at most 0.5",
            });
        }
        if h * self.d_s / self.j_cab > 0.5 {
            return Err(ParamError::Invalid {
                field: "d_s",
                value: self.d_s,
                reason: "step * d_s / J_cab must be at most 0.5",
            });
        }
        if self.td / h > 1e6 {
            return Err(ParamError::Invalid {
                field: "td",
                value: self.td,
                reason: "deadtime longer than 1e6 integration steps",
            });
        }
        Ok(())
    }

    /// Parses and validates a TOML table; missing keys take the defaults.
    pub fn from_toml_str(text: &str) -> Result<Self, ParamError> {
        let p: Self = toml::from_str(text).map_err(|e| ParamError::Toml(e.to_string()))?;
        p.validate()?;
        Ok(p)
    }

    /// The parameters as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

/// The hydraulic part of the state, beside the common [`SwingState`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct HydraulicState {
    /// Head-side chamber pressure `P_h` [Pa] (gauge, tank = 0).
    pub p_h: f64,
    /// Rod-side chamber pressure `P_r` [Pa].
    pub p_r: f64,
    /// Pump-line pressure `P_p` [Pa].
    pub p_p: f64,
    /// Actuator velocity at the swing axis `w_a` [rad/s] over the last substep.
    pub w_a: f64,
    /// Spool opening after the dead band `u_o ∈ [-1, 1]`.
    pub u_open: f64,
    /// Newton iterations of the last substep.
    pub newton_iters: u32,
}

/// Counters of the pressure solver over the whole run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SolverStats {
    /// Substeps integrated.
    pub substeps: u64,
    /// Newton iterations in all.
    pub iterations: u64,
    /// Substeps whose Newton iteration hit the iteration cap before its tolerance.
    pub unconverged: u64,
}

/// Newton's tolerance on the pressure update [Pa].
const NEWTON_TOL: f64 = 1e-3;
/// Newton's iteration cap per substep.
const NEWTON_MAX_ITERS: u32 = 60;
/// Largest pressure change of one Newton iteration [Pa].
const NEWTON_MAX_STEP: f64 = 2e7;
/// Volumes are floored at this fraction of their value at `x_a = 0`.
const VOLUME_FLOOR: f64 = 0.1;

/// Regularised square-root orifice: `Q = g x / sqrt(|x| + a)` and `dQ/dx`.
#[inline]
fn orifice(g: f64, x: f64, a: f64) -> (f64, f64) {
    if g == 0.0 {
        return (0.0, 0.0);
    }
    let ax = x.abs();
    let s = ax + a;
    let inv = 1.0 / s.sqrt();
    (g * x * inv, g * inv * (0.5 * ax + a) / s)
}

/// One-way linear valve above `set`: `Q = k max(0, x - set)` and `dQ/dx`.
#[inline]
fn relief(k: f64, x: f64, set: f64) -> (f64, f64) {
    if x > set {
        (k * (x - set), k)
    } else {
        (0.0, 0.0)
    }
}

/// Derived constants, computed once.
#[derive(Debug, Clone, Copy)]
struct Consts {
    /// `N A_h`, `N A_r` [m^3/rad at the swing axis].
    na_h: f64,
    na_r: f64,
    /// `C_* a_* sqrt(2/rho)` of the five orifices [m^3/(s sqrt(Pa))].
    c_ph: f64,
    c_pr: f64,
    c_th: f64,
    c_tr: f64,
    c_b: f64,
    /// Relief gradient `Q / relief_override` and check gradient `Q / check_override`.
    k_rel: f64,
    k_cv: f64,
    inv_jl: Option<f64>,
    nd: usize,
}

/// The `swing-compressible` machine: state, deadtime line, gyro history and sensor RNG.
#[derive(Debug, Clone)]
pub struct SwingCompressible {
    params: CompressibleParams,
    c: Consts,
    state: SwingState,
    hyd: HydraulicState,
    stats: SolverStats,
    line: Vec<f64>,
    pos: usize,
    /// Cab velocity of the last substeps (ring), for the gyro's sample age.
    hist: Vec<f64>,
    hist_pos: usize,
    rng: Rng,
    /// The position the sensors report (the integrated gyro, or the true angle).
    position: ReportedPosition,
}

impl SwingCompressible {
    /// A machine at rest at zero (chambers at `initial_pressure`, pump line at tank
    /// pressure), the sensor noise seeded by `seed`.
    pub fn new(params: CompressibleParams, seed: u64) -> Result<Self, ParamError> {
        params.validate()?;
        let a = &params.actuator;
        let n = a.gear_ratio;
        let k = (2.0 / a.rho).sqrt();
        let j_l = params.j_up - params.j_cab;
        let c = Consts {
            na_h: n * a.a_h,
            na_r: n * a.a_r,
            c_ph: a.c_ph * a.a_ph * k,
            c_pr: a.c_pr * a.a_pr * k,
            c_th: a.c_th * a.a_th * k,
            c_tr: a.c_tr * a.a_tr * k,
            c_b: a.c_b * a.a_b * k,
            k_rel: a.q / params.relief_override,
            k_cv: a.q / params.check_override,
            inv_jl: (j_l > 0.0).then(|| 1.0 / j_l),
            nd: (params.td / params.step).round() as usize,
        };
        let hist_len =
            ((params.gyro_latency + params.gyro_jitter) / params.step).ceil() as usize + 2;
        Ok(Self {
            params,
            c,
            state: SwingState::default(),
            hyd: HydraulicState {
                p_h: params.initial_pressure,
                p_r: params.initial_pressure,
                ..HydraulicState::default()
            },
            stats: SolverStats::default(),
            line: vec![0.0; c.nd],
            pos: 0,
            hist: vec![0.0; hist_len],
            hist_pos: 0,
            rng: Rng::new(seed),
            position: ReportedPosition::new(),
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &CompressibleParams {
        &self.params
    }

    /// The mechanical and valve state (the fields `paper-swing` has too; `f_act` is
    /// `N A_h P_h - N A_r P_r`, `u_f` the spool position before the dead band).
    pub fn state(&self) -> &SwingState {
        &self.state
    }

    /// Pressures, actuator velocity and opening.
    pub fn hydraulics(&self) -> &HydraulicState {
        &self.hyd
    }

    /// The pressure solver's counters.
    pub fn solver_stats(&self) -> &SolverStats {
        &self.stats
    }

    /// One substep with command `u_cmd`: spool, pressures (backward Euler), bodies.
    #[inline]
    pub fn substep(&mut self, u_cmd: f64) {
        let p = &self.params;
        let c = self.c;
        let h = p.step;
        // Spool: deadtime, second-order lag (as SPEC §6), dead band.
        let u_d = if self.line.is_empty() {
            u_cmd
        } else {
            let out = self.line[self.pos];
            self.line[self.pos] = u_cmd;
            self.pos += 1;
            if self.pos == self.line.len() {
                self.pos = 0;
            }
            out
        };
        let s = &mut self.state;
        s.y2 += h * (p.w0 * p.w0 * (u_d - s.y1) - 2.0 * p.zeta * p.w0 * s.y2);
        s.y1 += h * s.y2;
        s.u_f = s.y1.clamp(-1.0, 1.0);
        let u_o = if p.dead_band > 0.0 {
            let m = (s.u_f.abs() - p.dead_band).max(0.0) / (1.0 - p.dead_band);
            m.copysign(s.u_f)
        } else {
            s.u_f
        };
        let (up, un) = (u_o.max(0.0), (-u_o).max(0.0));
        let (g_ph, g_tr, g_pr, g_th) = (c.c_ph * up, c.c_tr * up, c.c_pr * un, c.c_th * un);
        let g_b = c.c_b * p.actuator.u_b;
        // Actuator coupling as SPEC §6: w_a = (f - a0)/b with f from the new pressures.
        let a0 = p.k_s * (s.x_a - s.x_c) - p.d_s * s.w_c;
        let b = p.k_s * h + p.d_s;
        let inv_b = 1.0 / b;
        let lam = p.volume_change;
        let v_h = (p.volume_head + lam * c.na_h * s.x_a).max(VOLUME_FLOOR * p.volume_head);
        let v_r = (p.volume_rod - lam * c.na_r * s.x_a).max(VOLUME_FLOOR * p.volume_rod);
        let inv_beta_h = 1.0 / (p.bulk_modulus * h);
        let (ch, cr, cp) = (
            v_h * inv_beta_h,
            v_r * inv_beta_h,
            p.volume_pump * inv_beta_h,
        );
        let act = &p.actuator;
        let lamp = p.laminar_pressure;
        let (h0, r0, p0) = (self.hyd.p_h, self.hyd.p_r, self.hyd.p_p);
        let (mut ph, mut pr, mut pp) = (h0, r0, p0);
        let mut iters = 0;
        let mut converged = false;
        while iters < NEWTON_MAX_ITERS {
            iters += 1;
            let (q_ph, d_ph) = orifice(g_ph, (pp - ph).max(0.0), lamp);
            let (q_pr, d_pr) = orifice(g_pr, (pp - pr).max(0.0), lamp);
            let (q_th, d_th) = orifice(g_th, ph, lamp);
            let (q_tr, d_tr) = orifice(g_tr, pr, lamp);
            let (q_b, d_b) = orifice(g_b, pp, lamp);
            let (q_rh, d_rh) = relief(c.k_rel, ph, act.p_hm);
            let (q_rr, d_rr) = relief(c.k_rel, pr, act.p_rm);
            let (q_rp, d_rp) = relief(c.k_rel, pp, act.p_m);
            let (q_ch, d_ch) = relief(c.k_cv, -ph, 0.0);
            let (q_cr, d_cr) = relief(c.k_cv, -pr, 0.0);
            let q_lk = p.leakage * (ph - pr);
            let w_a = (c.na_h * ph - c.na_r * pr - a0) * inv_b;
            let fh = ch * (ph - h0) - q_ph + q_th + q_rh - q_ch + q_lk + c.na_h * w_a;
            let fr = cr * (pr - r0) - q_pr + q_tr + q_rr - q_cr - q_lk - c.na_r * w_a;
            let fp = cp * (pp - p0) - act.q + q_ph + q_pr + q_b + q_rp;
            // Symmetric positive definite Jacobian.
            let jhh = ch + d_ph + d_th + d_rh + d_ch + p.leakage + c.na_h * c.na_h * inv_b;
            let jrr = cr + d_pr + d_tr + d_rr + d_cr + p.leakage + c.na_r * c.na_r * inv_b;
            let jpp = cp + d_ph + d_pr + d_b + d_rp;
            let jhr = -p.leakage - c.na_h * c.na_r * inv_b;
            let (jhp, jrp) = (-d_ph, -d_pr);
            // Solve J d = -F with the adjugate of the symmetric 3x3 J.
            let a11 = jrr * jpp - jrp * jrp;
            let a12 = jhp * jrp - jhr * jpp;
            let a13 = jhr * jrp - jrr * jhp;
            let a22 = jhh * jpp - jhp * jhp;
            let a23 = jhr * jhp - jhh * jrp;
            let a33 = jhh * jrr - jhr * jhr;
            let inv_det = 1.0 / (jhh * a11 + jhr * a12 + jhp * a13);
            let dh = -(a11 * fh + a12 * fr + a13 * fp) * inv_det;
            let dr = -(a12 * fh + a22 * fr + a23 * fp) * inv_det;
            let dp = -(a13 * fh + a23 * fr + a33 * fp) * inv_det;
            let big = dh.abs().max(dr.abs()).max(dp.abs());
            let scale = if big > NEWTON_MAX_STEP {
                NEWTON_MAX_STEP / big
            } else {
                1.0
            };
            ph += scale * dh;
            pr += scale * dr;
            pp += scale * dp;
            if big <= NEWTON_TOL {
                converged = true;
                break;
            }
        }
        self.stats.substeps += 1;
        self.stats.iterations += u64::from(iters);
        if !converged {
            self.stats.unconverged += 1;
        }
        let f = c.na_h * ph - c.na_r * pr;
        let w_a = (f - a0) * inv_b;
        s.x_a += h * w_a;
        s.f_act = f;
        self.hyd = HydraulicState {
            p_h: ph,
            p_r: pr,
            p_p: pp,
            w_a,
            u_open: u_o,
            newton_iters: iters,
        };
        // Bodies, as SPEC §6, with implicit Coulomb + viscous bearing friction.
        let tl = if c.inv_jl.is_some() {
            p.k_l * (s.x_c - s.x_l) + p.d_l * (s.w_c - s.w_l)
        } else {
            0.0
        };
        let z = s.w_c + h * (f - tl + p.external_torque) / p.j_cab;
        let stick = h * p.coulomb_friction / p.j_cab;
        s.w_c = if z.abs() <= stick {
            0.0
        } else {
            (z - stick.copysign(z)) / (1.0 + h * p.viscous_friction / p.j_cab)
        };
        s.x_c += h * s.w_c;
        if let Some(inv_jl) = c.inv_jl {
            s.w_l += h * tl * inv_jl;
            s.x_l += h * s.w_l;
        }
        self.hist_pos += 1;
        if self.hist_pos == self.hist.len() {
            self.hist_pos = 0;
        }
        self.hist[self.hist_pos] = s.w_c;
    }

    /// Holds `u_cmd` for one controller period `period` (rounded to whole substeps).
    #[inline]
    pub fn advance(&mut self, u_cmd: f64, period: f64) {
        let n = (period / self.params.step).round() as usize;
        for _ in 0..n {
            self.substep(u_cmd);
        }
    }

    /// Reads the gyro at a controller tick: the cab velocity `latency + jitter U[0,1)` ago
    /// (linear between substeps), plus bias and white noise, quantised; and `p` (the
    /// integrated gyro, or the true cab angle). `period` is the integration interval.
    pub fn read_sensors(&mut self, period: f64) -> (f64, f64) {
        let p = self.params;
        let mut age = p.gyro_latency;
        if p.gyro_jitter > 0.0 {
            age += p.gyro_jitter * self.rng.uniform();
        }
        let steps = age / p.step;
        let i = steps.floor();
        let frac = steps - i;
        let n = self.hist.len();
        let i = (i as usize).min(n - 2);
        let at = |k: usize| self.hist[(self.hist_pos + n - k) % n];
        let w_true = at(i) + frac * (at(i + 1) - at(i));
        let errors = GyroErrors {
            bias: p.gyro_bias,
            noise_std: p.gyro_noise_std,
            resolution: p.gyro_resolution,
        };
        let v = errors.read(w_true, &mut self.rng);
        let pos = self
            .position
            .read(self.state.x_c, v, period, p.integrate_position);
        (pos, v)
    }
}
