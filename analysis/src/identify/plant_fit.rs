//! Output-error fit of the reference plant `paper-swing` to a log: the recorded commands
//! fed open loop through the plant model, the measured velocity matched by
//! Levenberg-Marquardt over the free parameters, with standard errors that stay honest
//! when the residuals are correlated.
//!
//! This is the machinery `excavlog identify` uses for the deadtime (free parameters `td`
//! and the gyro `bias`), written so that a plant calibration (more free parameters, several
//! logs) can reuse it: [`FitParam`] names what is free, [`PlantFit::fit`] does the rest.
//!
//! # Model
//!
//! The measured velocity at tick `k` is `v[k] = w_c(t_k; theta) + b + e[k]`: the cab
//! velocity of `paper-swing` with parameters `theta`, started at rest, driven by the logged
//! command `u` (what the valve got) zero-order held over each period and delayed by the
//! total delay `tau = T_d + latency`, plus a gyro bias `b` and noise `e`. `latency` is the
//! time from the gyro sample a tick uses to the moment its command reaches the valve (0 in
//! `excavlog sim` logs, the recorder's 2 ms tick offset in virtual recordings; read from
//! the CAN frame times, see `identify`). The delay is applied exactly, not on the
//! integration grid: the command of substep `i` is the average of the delayed held command
//! over the substep, `(1 - f) c[i - m] + f c[i - m - 1]` with `tau / h = m + f`, so the
//! fit is continuous in `tau` and equals the plant's own deadtime line when `tau` is a
//! whole number of substeps.
//!
//! # Estimation and uncertainty
//!
//! A coarse grid over the delay (the other parameters at their start values, the bias
//! profiled out in closed form) finds the basin; Levenberg-Marquardt on all free
//! parameters (Jacobian by central differences) refines it. The covariance is the sandwich
//! `A^-1 S A^-1` with `A = J'J` and `S` the Newey-West (Bartlett) long-run covariance of
//! the scores `J_k r_k` with a bandwidth from the residuals' autocorrelation: with white
//! gyro noise and the right model it is `sigma^2 (J'J)^-1`; residuals correlated by a
//! model that is not the machine widen it instead of being counted as independent samples.
//! The standard error is never taken below the white-noise figure (a short log's long-run
//! variance estimate is itself noisy and errs low).

use super::IdentifyError;
use plant::{CompressibleParams, PaperSwing, PlantParams, Realism, SwingCompressible};
use serde::Serialize;

/// A parameter the fit may estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FitParam {
    /// Valve deadtime `T_d` [s].
    Td,
    /// Constant gyro bias [rad/s].
    Bias,
    /// Whole upper body inertia `J_up` [kg m^2].
    JUp,
    /// Cab inertia `J_cab` [kg m^2].
    JCab,
    /// Actuator-cab stiffness `k_s` [N m/rad].
    Ks,
    /// Actuator-cab damping `d_s` [N m s/rad].
    Ds,
    /// Cab-attachment stiffness `k_l` [N m/rad].
    Kl,
    /// Cab-attachment damping `d_l` [N m s/rad].
    Dl,
    /// Valve lag natural frequency `w0` [rad/s] (`swing-compressible`: the spool's).
    W0,
    /// Coulomb friction torque of the swing bearing [N m].
    CoulombFriction,
    /// Viscous friction of the swing bearing [N m s/rad].
    ViscousFriction,
    /// Effective bulk modulus of the oil [Pa] (`swing-compressible` only).
    BulkModulus,
}

impl FitParam {
    /// Every parameter, in the order of their names.
    pub const ALL: [FitParam; 12] = [
        FitParam::Td,
        FitParam::Bias,
        FitParam::JUp,
        FitParam::JCab,
        FitParam::Ks,
        FitParam::Ds,
        FitParam::Kl,
        FitParam::Dl,
        FitParam::W0,
        FitParam::CoulombFriction,
        FitParam::ViscousFriction,
        FitParam::BulkModulus,
    ];

    /// The name on the command line and in JSON (`td`, `bias`, `j_up`, …).
    pub fn name(self) -> &'static str {
        match self {
            FitParam::Td => "td",
            FitParam::Bias => "bias",
            FitParam::JUp => "j_up",
            FitParam::JCab => "j_cab",
            FitParam::Ks => "k_s",
            FitParam::Ds => "d_s",
            FitParam::Kl => "k_l",
            FitParam::Dl => "d_l",
            FitParam::W0 => "w0",
            FitParam::CoulombFriction => "coulomb_friction",
            FitParam::ViscousFriction => "viscous_friction",
            FitParam::BulkModulus => "bulk_modulus",
        }
    }

    /// Parses a name of [`FitParam::name`].
    pub fn parse(s: &str) -> Result<Self, IdentifyError> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s.trim())
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|p| p.name()).collect();
                IdentifyError::UnknownParam {
                    name: s.to_string(),
                    expected: names.join(", "),
                }
            })
    }

    /// The parameter's value in `p` (the bias: the gyro's, `realism.gyro_bias`).
    pub fn get(self, p: &PlantParams) -> f64 {
        match self {
            FitParam::Td => p.td,
            FitParam::Bias => p.realism.gyro_bias,
            FitParam::JUp => p.j_up,
            FitParam::JCab => p.j_cab,
            FitParam::Ks => p.k_s,
            FitParam::Ds => p.d_s,
            FitParam::Kl => p.k_l,
            FitParam::Dl => p.d_l,
            FitParam::W0 => p.w0,
            FitParam::CoulombFriction => p.realism.coulomb_friction,
            FitParam::ViscousFriction => p.realism.viscous_friction,
            FitParam::BulkModulus => f64::NAN,
        }
    }

    /// The parameter's value in `swing-compressible`'s `c` (the bias: its gyro's).
    pub fn get_compressible(self, c: &CompressibleParams) -> f64 {
        match self {
            FitParam::Td => c.td,
            FitParam::Bias => c.gyro_bias,
            FitParam::JUp => c.j_up,
            FitParam::JCab => c.j_cab,
            FitParam::Ks => c.k_s,
            FitParam::Ds => c.d_s,
            FitParam::Kl => c.k_l,
            FitParam::Dl => c.d_l,
            FitParam::W0 => c.w0,
            FitParam::CoulombFriction => c.coulomb_friction,
            FitParam::ViscousFriction => c.viscous_friction,
            FitParam::BulkModulus => c.bulk_modulus,
        }
    }

    /// Sets the parameter in `swing-compressible`'s `c` (the bias: nothing).
    pub fn set_compressible(self, c: &mut CompressibleParams, x: f64) {
        match self {
            FitParam::Td => c.td = x,
            FitParam::Bias => {}
            FitParam::JUp => c.j_up = x,
            FitParam::JCab => c.j_cab = x,
            FitParam::Ks => c.k_s = x,
            FitParam::Ds => c.d_s = x,
            FitParam::Kl => c.k_l = x,
            FitParam::Dl => c.d_l = x,
            FitParam::W0 => c.w0 = x,
            FitParam::CoulombFriction => c.coulomb_friction = x,
            FitParam::ViscousFriction => c.viscous_friction = x,
            FitParam::BulkModulus => c.bulk_modulus = x,
        }
    }

    /// Sets the parameter in `p` (the bias is not a plant parameter: nothing).
    pub fn set(self, p: &mut PlantParams, x: f64) {
        match self {
            FitParam::Td => p.td = x,
            FitParam::Bias => {}
            FitParam::JUp => p.j_up = x,
            FitParam::JCab => p.j_cab = x,
            FitParam::Ks => p.k_s = x,
            FitParam::Ds => p.d_s = x,
            FitParam::Kl => p.k_l = x,
            FitParam::Dl => p.d_l = x,
            FitParam::W0 => p.w0 = x,
            FitParam::CoulombFriction => p.realism.coulomb_friction = x,
            FitParam::ViscousFriction => p.realism.viscous_friction = x,
            FitParam::BulkModulus => {}
        }
    }
}

/// One log's data for the fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitData {
    /// Controller period `T` [s]; command `u[k]` is held over `[k T, (k+1) T)`.
    pub period: f64,
    /// Commands the valve got, one per tick.
    pub u: Vec<f64>,
    /// Measured velocity [rad/s], one per tick (sampled at `k T`).
    pub v: Vec<f64>,
    /// Ticks whose velocity enters the residual (false: a gyro fault, a dropout).
    pub mask: Vec<bool>,
    /// Time from the gyro sample to the command reaching the valve [s].
    pub latency: f64,
}

/// Settings of a fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Free parameters (must include [`FitParam::Td`]).
    pub free: Vec<FitParam>,
    /// Deadtime search range [s].
    pub td_range: [f64; 2],
    /// Coarse grid step of the deadtime [s].
    pub grid_step: f64,
    /// Most Levenberg-Marquardt iterations.
    pub max_iter: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            free: vec![FitParam::Td, FitParam::Bias],
            td_range: [0.0, 1.0],
            grid_step: 0.005,
            max_iter: 30,
        }
    }
}

/// An estimated parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamEstimate {
    /// Its name ([`FitParam::name`]).
    pub name: &'static str,
    /// Start value (the log's plant, or the reference's).
    pub start: f64,
    /// Estimate.
    pub value: f64,
    /// Standard error (sandwich, Newey-West).
    pub std_error: f64,
    /// Standard error assuming white residuals, `sigma sqrt((J'J)^-1)`, for comparison.
    pub std_error_white: f64,
    /// A plant parameter the optimiser stopped at its bound (a factor 1000 from its start):
    /// the model cannot explain the log with a plausible value.
    pub at_bound: bool,
}

/// The result of a fit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitResult {
    /// One entry per free parameter, in the order asked.
    pub params: Vec<ParamEstimate>,
    /// Correlation matrix of the estimates (row-major, same order).
    pub correlation: Vec<Vec<f64>>,
    /// Residual RMS at the start values as given [rad/s].
    pub rms_start: f64,
    /// Residual RMS at the start values with the delay of the coarse grid (the bias
    /// profiled out) [rad/s].
    pub rms_before: f64,
    /// Residual RMS after the fit [rad/s].
    pub rms_after: f64,
    /// Residuals in the fit.
    pub samples: usize,
    /// Newey-West bandwidth [ticks].
    pub bandwidth: usize,
    /// Lag-1 autocorrelation of the residuals.
    pub rho1: f64,
    /// Fraction of the variance of the measured velocity the model explains.
    pub r_squared: f64,
    /// Levenberg-Marquardt iterations run.
    pub iterations: usize,
    /// Coarse profile over the delay: `(T_d, RSS(T_d) / RSS_min)`, the bias profiled out.
    pub profile: Vec<[f64; 2]>,
}

impl FitResult {
    /// The estimate of `p`, if it was free.
    pub fn get(&self, p: FitParam) -> Option<&ParamEstimate> {
        self.params.iter().find(|e| e.name == p.name())
    }
}

/// Simulates the cab velocity at each tick for plant `params` (its own `td` ignored: the
/// command is delayed by `tau` exactly), commands `u` held over `period`. Realism options
/// (noise, bias, friction aside) are off: this is the model of the truth.
pub fn simulate_velocity(
    params: &PlantParams,
    tau: f64,
    u: &[f64],
    period: f64,
    out: &mut Vec<f64>,
) -> Result<(), IdentifyError> {
    let mut p = *params;
    p.td = 0.0;
    p.realism = Realism {
        coulomb_friction: params.realism.coulomb_friction,
        viscous_friction: params.realism.viscous_friction,
        external_torque: params.realism.external_torque,
        ..Realism::default()
    };
    let mut plant = PaperSwing::new(p, 0).map_err(|e| IdentifyError::Plant(Box::new(e)))?;
    if !(tau.is_finite() && tau >= 0.0) {
        return Err(IdentifyError::DelayRange {
            period,
            step: p.step,
            tau,
        });
    }
    delayed_velocity(&mut plant, p.step, tau, u, period, out, |_, _| Ok(()))
}

/// Drives `plant` (step `step`) from its state with the commands `u`, each held over
/// `period` and delayed by `tau` exactly: the command of substep `i` is the average of
/// the delayed held command over it, `(1 - f) c[i - m] + f c[i - m - 1]` with
/// `tau / step = m + f`. Pushes the cab velocity at each tick (before its command) into
/// `out`; `after_tick` sees the state after each tick's substeps and may stop the run.
fn delayed_velocity<P: plant::SwingPlant>(
    plant: &mut P,
    step: f64,
    tau: f64,
    u: &[f64],
    period: f64,
    out: &mut Vec<f64>,
    mut after_tick: impl FnMut(usize, &plant::SwingState) -> Result<(), IdentifyError>,
) -> Result<(), IdentifyError> {
    let sub = (period / step).round();
    if !(1.0..=1e6).contains(&sub) {
        return Err(IdentifyError::DelayRange { period, step, tau });
    }
    let sub = sub as usize;
    // A delay within 1e-9 substeps of a whole number is that number (0.3 / 1e-4 is
    // 2999.9999999999995 in floating point; the plant's line rounds it too).
    let x = tau / step;
    let x = if (x - x.round()).abs() < 1e-9 {
        x.round()
    } else {
        x
    };
    let m = x.floor();
    let f = x - m;
    let m = m as usize;
    let c = |j: Option<usize>| j.and_then(|j| u.get(j / sub)).copied().unwrap_or(0.0);
    out.clear();
    for k in 0..u.len() {
        out.push(plant.state().w_c);
        for s in 0..sub {
            let i = k * sub + s;
            let ud = (1.0 - f) * c(i.checked_sub(m)) + f * c(i.checked_sub(m + 1));
            plant.substep(ud);
        }
        after_tick(k, plant.state())?;
    }
    Ok(())
}

/// The cab velocity of plant `params` at every integration substep (`n T / h + 1`
/// values from 0), driven by commands `u` held over `period` with no delay at all (its
/// own `td` is ignored). The plant is time-invariant and at rest before the first command,
/// so the response to the command delayed by `tau` is this trajectory shifted by `tau`
/// ([`shifted`]): one simulation serves every delay.
pub fn substep_velocity(
    params: &PlantParams,
    u: &[f64],
    period: f64,
) -> Result<Vec<f64>, IdentifyError> {
    let mut p = *params;
    p.td = 0.0;
    p.realism = Realism {
        coulomb_friction: params.realism.coulomb_friction,
        viscous_friction: params.realism.viscous_friction,
        ..Realism::default()
    };
    let mut plant = PaperSwing::new(p, 0).map_err(|e| IdentifyError::Plant(Box::new(e)))?;
    let sub = (period / p.step).round();
    if !(1.0..=1e6).contains(&sub) || (u.len() as f64) * sub > 1e9 {
        return Err(IdentifyError::TrajectoryRange {
            period,
            step: p.step,
            ticks: u.len(),
        });
    }
    let sub = sub as usize;
    let mut out = Vec::with_capacity(u.len() * sub + 1);
    out.push(plant.state().w_c);
    for &c in u {
        for _ in 0..sub {
            plant.substep(c);
            out.push(plant.state().w_c);
        }
    }
    Ok(out)
}

/// Samples a substep trajectory of [`substep_velocity`] (step `h`) at the ticks `k T`,
/// `k < n`, delayed by `tau`: linear interpolation between substeps, 0 before the start.
pub fn shifted(traj: &[f64], h: f64, period: f64, n: usize, tau: f64, out: &mut Vec<f64>) {
    out.clear();
    let sub = (period / h).round();
    let d = tau / h;
    let d = if (d - d.round()).abs() < 1e-9 {
        d.round()
    } else {
        d
    };
    out.extend((0..n).map(|k| {
        let x = k as f64 * sub - d;
        if x <= 0.0 {
            return if x == 0.0 { traj[0] } else { 0.0 };
        }
        let i = x.floor();
        let f = x - i;
        let i = i as usize;
        match (traj.get(i), traj.get(i + 1)) {
            (Some(a), Some(b)) => a + f * (b - a),
            (Some(a), None) => *a,
            _ => traj.last().copied().unwrap_or(0.0),
        }
    }));
}

/// Solves `a x = b` for symmetric positive (semi)definite `a` by Gaussian elimination with
/// partial pivoting; `None` when singular.
pub fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].is_nan() || a[piv][col].abs() <= 1e-300 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..n {
            let f = a[r][col] / a[col][col];
            if f != 0.0 {
                let (top, bottom) = a.split_at_mut(r);
                for (x, p) in bottom[0][col..].iter_mut().zip(&top[col][col..]) {
                    *x -= f * p;
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let mut s = b[r];
        for c in r + 1..n {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

fn inverse(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut cols = Vec::with_capacity(n);
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        cols.push(solve(a.to_vec(), e)?);
    }
    Some(
        (0..n)
            .map(|i| (0..n).map(|j| cols[j][i]).collect())
            .collect(),
    )
}

/// The fit of one plant to one log.
#[derive(Debug, Clone)]
pub struct PlantFit<'a> {
    base: PlantParams,
    /// Fit `swing-compressible` from these start values instead of `paper-swing`.
    compressible: Option<CompressibleParams>,
    data: &'a [FitData],
    opts: &'a FitOptions,
    sims: usize,
    /// Per log: the undelayed substep trajectory of the last plant parameters simulated.
    cache: Vec<Option<(PlantParams, Vec<f64>)>>,
    /// Every log's mask, then velocity, one after the other (the residual's order).
    mask: Vec<bool>,
    v: Vec<f64>,
}

impl<'a> PlantFit<'a> {
    /// A fit of `base` (start values of the free parameters, fixed values of the others) to
    /// `data`: one log, or several fitted together (each simulated from rest with its own
    /// commands and latency; one parameter vector and one gyro bias for all).
    pub fn new(base: PlantParams, data: &'a [FitData], opts: &'a FitOptions) -> Self {
        Self {
            base,
            compressible: None,
            data,
            opts,
            sims: 0,
            cache: vec![None; data.len()],
            mask: data.iter().flat_map(|d| d.mask.iter().copied()).collect(),
            v: data.iter().flat_map(|d| d.v.iter().copied()).collect(),
        }
    }

    /// A fit of `swing-compressible` from `base` (start values of the free parameters,
    /// fixed values of the others) to `data`. The delay is applied to the command exactly
    /// (as for `paper-swing`) with the spool's own deadtime set to 0, so the fitted `td` is
    /// the whole command-to-spool delay; each evaluation simulates the model (no time
    /// shift: its pressures need not start in equilibrium).
    pub fn new_compressible(
        base: CompressibleParams,
        data: &'a [FitData],
        opts: &'a FitOptions,
    ) -> Result<Self, IdentifyError> {
        let mut f = Self::new(PlantParams::default(), data, opts);
        f.compressible = Some(base);
        Ok(f)
    }

    /// The start value of `p`.
    fn start_of(&self, p: FitParam) -> f64 {
        match &self.compressible {
            Some(c) => p.get_compressible(c),
            None => p.get(&self.base),
        }
    }

    /// Plant simulations run so far (for cost figures).
    pub fn simulations(&self) -> usize {
        self.sims
    }

    /// Model velocity for parameter vector `theta` (in the order of `opts.free`), every
    /// log's ticks one after the other.
    fn model(&mut self, theta: &[f64], out: &mut Vec<f64>) -> Result<(), IdentifyError> {
        out.clear();
        let mut one = Vec::new();
        for i in 0..self.data.len() {
            self.model_of(i, theta, &mut one)?;
            out.extend_from_slice(&one);
        }
        Ok(())
    }

    /// Model velocity of log `i` for `theta`.
    fn model_of(
        &mut self,
        i: usize,
        theta: &[f64],
        out: &mut Vec<f64>,
    ) -> Result<(), IdentifyError> {
        let data = &self.data[i];
        if let Some(base) = self.compressible {
            let mut c = base;
            let mut tau = c.td;
            // The gyro bias the log's machine has, unless it is fitted.
            let mut bias = c.gyro_bias;
            for (fp, &x) in self.opts.free.iter().zip(theta) {
                match fp {
                    FitParam::Td => tau = x,
                    FitParam::Bias => bias = x,
                    other => other.set_compressible(&mut c, x),
                }
            }
            self.sims += 1;
            compressible_velocity(&c, tau + data.latency, &data.u, data.period, out)?;
            if bias != 0.0 {
                out.iter_mut().for_each(|v| *v += bias);
            }
            return Ok(());
        }
        let mut p = self.base;
        let mut tau = p.td;
        // The gyro bias the log's plant has, unless it is fitted.
        let mut bias = p.realism.gyro_bias;
        for (fp, &x) in self.opts.free.iter().zip(theta) {
            match fp {
                FitParam::Td => tau = x,
                FitParam::Bias => bias = x,
                other => other.set(&mut p, x),
            }
        }
        let tau = tau + data.latency;
        if p.realism.external_torque != 0.0 {
            // A constant torque moves the plant before the first command: no time shift.
            self.sims += 1;
            simulate_velocity(&p, tau, &data.u, data.period, out)?;
        } else {
            p.td = 0.0;
            let fresh = self.cache[i].as_ref().is_none_or(|(q, _)| *q != p);
            if fresh {
                self.sims += 1;
                let traj = substep_velocity(&p, &data.u, data.period)?;
                self.cache[i] = Some((p, traj));
            }
            let Some((_, traj)) = &self.cache[i] else {
                return Err(IdentifyError::NoTrajectory);
            };
            shifted(traj, p.step, data.period, data.u.len(), tau, out);
        }
        if bias != 0.0 {
            out.iter_mut().for_each(|v| *v += bias);
        }
        Ok(())
    }

    fn residuals(&self, model: &[f64]) -> Vec<f64> {
        (0..model.len())
            .filter(|&k| self.mask[k])
            .map(|k| self.v[k] - model[k])
            .collect()
    }

    /// Runs the fit.
    pub fn fit(&mut self) -> Result<FitResult, IdentifyError> {
        if self.data.is_empty()
            || self
                .data
                .iter()
                .any(|d| d.v.len() != d.u.len() || d.mask.len() != d.u.len())
        {
            return Err(IdentifyError::Lengths);
        }
        let n = self.v.len();
        let free = self.opts.free.clone();
        let td_i = free
            .iter()
            .position(|p| *p == FitParam::Td)
            .ok_or(IdentifyError::TdNotFree)?;
        let bias_i = free.iter().position(|p| *p == FitParam::Bias);
        for (i, p) in free.iter().enumerate() {
            if free[..i].contains(p) {
                return Err(IdentifyError::Twice { name: p.name() });
            }
        }
        let [lo, hi] = self.opts.td_range;
        let step = self.opts.grid_step;
        if !(lo.is_finite() && hi.is_finite() && lo >= 0.0 && hi > lo && step > 0.0) {
            return Err(IdentifyError::EmptyRange { lo, hi });
        }
        let samples = self.mask.iter().filter(|m| **m).count();
        if samples < 10 * (free.len() + 1) {
            return Err(IdentifyError::TooFewTicks { samples });
        }
        // Start values.
        if self.compressible.is_none() {
            if let Some(p) = free.iter().find(|p| **p == FitParam::BulkModulus) {
                return Err(IdentifyError::NotForModel { name: p.name() });
            }
        }
        let mut theta: Vec<f64> = free.iter().map(|p| self.start_of(*p)).collect();
        let start = theta.clone();
        let mut buf = Vec::with_capacity(n);
        // The residual at the start values, as given.
        self.model(&theta, &mut buf)?;
        let rss_start: f64 = self.residuals(&buf).iter().map(|x| x * x).sum();
        // Coarse grid over the delay, the bias profiled out.
        let steps = ((hi - lo) / step).round().max(1.0) as usize;
        let mut grid = Vec::with_capacity(steps + 1);
        for i in 0..=steps {
            let td = (lo + i as f64 * step).min(hi);
            theta[td_i] = td;
            if let Some(b) = bias_i {
                theta[b] = 0.0;
            }
            self.model(&theta, &mut buf)?;
            let mut r = self.residuals(&buf);
            if bias_i.is_some() {
                let mean = r.iter().sum::<f64>() / r.len() as f64;
                r.iter_mut().for_each(|x| *x -= mean);
            }
            grid.push((td, r.iter().map(|x| x * x).sum::<f64>()));
        }
        let (g_best, &(td0, rss0)) = grid
            .iter()
            .enumerate()
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
            .ok_or(IdentifyError::EmptyGrid)?;
        let _ = g_best;
        theta[td_i] = td0;
        if let Some(b) = bias_i {
            self.model(&theta, &mut buf)?;
            let r = self.residuals(&buf);
            theta[b] = r.iter().sum::<f64>() / r.len() as f64;
        }
        let rms_before = (rss0 / samples as f64).sqrt();

        // Levenberg-Marquardt.
        let scale: Vec<f64> = free
            .iter()
            .zip(&start)
            .map(|(p, s)| match p {
                FitParam::Td => 5e-4,
                FitParam::Bias => 1e-5,
                _ => 1e-3 * s.abs().max(1e-9),
            })
            .collect();
        // Physical parameters stay positive: within a factor 1000 of their start (a start
        // that is not positive is refused, so no step can reach 0 and fail the plant).
        for (p, s) in free.iter().zip(&start) {
            if !matches!(p, FitParam::Td | FitParam::Bias) && (!s.is_finite() || *s <= 0.0) {
                return Err(IdentifyError::NotPositive {
                    name: p.name(),
                    start: *s,
                });
            }
        }
        let bounds = |p: FitParam, s: f64, x: f64| -> f64 { clamp_param(p, s, x, lo, hi) };
        let mut cur = {
            self.model(&theta, &mut buf)?;
            self.residuals(&buf)
        };
        let mut rss = cur.iter().map(|x| x * x).sum::<f64>();
        let mut lambda = 1e-3;
        let mut iterations = 0;
        let p = free.len();
        let mut jac = self.jacobian(&theta, &scale, bias_i)?;
        for _ in 0..self.opts.max_iter {
            iterations += 1;
            let (a, g) = normal_equations(&jac, &cur);
            let mut improved = false;
            for _ in 0..12 {
                let mut am = a.clone();
                for i in 0..p {
                    am[i][i] += lambda * a[i][i].max(1e-300);
                }
                let Some(delta) = solve(am, g.clone()) else {
                    lambda *= 10.0;
                    continue;
                };
                let trial: Vec<f64> = (0..p)
                    .map(|i| bounds(free[i], start[i], theta[i] + delta[i]))
                    .collect();
                self.model(&trial, &mut buf)?;
                let r = self.residuals(&buf);
                let rss_t = r.iter().map(|x| x * x).sum::<f64>();
                if rss_t.is_finite() && rss_t < rss {
                    let rel = (rss - rss_t) / rss.max(1e-300);
                    theta = trial;
                    cur = r;
                    rss = rss_t;
                    lambda = (lambda * 0.3).max(1e-9);
                    improved = rel > 1e-10;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
            jac = self.jacobian(&theta, &scale, bias_i)?;
        }
        // Covariance: sandwich with a Newey-West meat.
        let m = cur.len();
        let (a, _) = normal_equations(&jac, &cur);
        let ainv = inverse(&a).ok_or(IdentifyError::Singular)?;
        let sigma2 = rss / (m as f64 - p as f64).max(1.0);
        let mean_r = cur.iter().sum::<f64>() / m as f64;
        let var_r = cur.iter().map(|x| (x - mean_r).powi(2)).sum::<f64>() / m as f64;
        let acf = |l: usize| -> f64 {
            if var_r <= 0.0 || l >= m {
                return 0.0;
            }
            (l..m)
                .map(|k| (cur[k] - mean_r) * (cur[k - l] - mean_r))
                .sum::<f64>()
                / (m as f64 * var_r)
        };
        let rho1 = acf(1);
        // Bandwidth: four times the lag where the residuals' autocorrelation falls inside the
        // white-noise band, at least 10, at most a fifth of the samples.
        let band = 2.0 / (m as f64).sqrt();
        let cap = (m / 5).max(4);
        let mut l0 = 1;
        while l0 < cap && acf(l0).abs() > band {
            l0 += 1;
        }
        let bandwidth = (4 * l0).clamp(10, cap);
        let scores: Vec<Vec<f64>> = (0..m)
            .map(|k| (0..p).map(|i| jac[i][k] * cur[k]).collect())
            .collect();
        let mut s = vec![vec![0.0; p]; p];
        for l in 0..=bandwidth {
            let w = if l == 0 {
                1.0
            } else {
                1.0 - l as f64 / (bandwidth + 1) as f64
            };
            for k in l..m {
                for i in 0..p {
                    for j in 0..p {
                        let x = scores[k][i] * scores[k - l][j];
                        s[i][j] += if l == 0 {
                            x
                        } else {
                            w * (x + scores[k - l][i] * scores[k][j])
                        };
                    }
                }
            }
        }
        let cov = mat_mul(&mat_mul(&ainv, &s), &ainv);
        let mut params = Vec::with_capacity(p);
        for i in 0..p {
            params.push(ParamEstimate {
                name: free[i].name(),
                start: start[i],
                value: theta[i],
                // Never below the white-noise figure: a short log's Newey-West estimate
                // of the long-run variance is itself noisy and errs low.
                std_error: cov[i][i].max(sigma2 * ainv[i][i]).max(0.0).sqrt(),
                std_error_white: (sigma2 * ainv[i][i]).max(0.0).sqrt(),
                at_bound: match free[i] {
                    FitParam::Bias => false,
                    // The searched range: the best delay may lie beyond it.
                    FitParam::Td => theta[i] <= lo + 1e-12 || theta[i] >= hi - 1e-12,
                    _ => {
                        theta[i] <= 1e-3 * start[i].abs() * (1.0 + 1e-9)
                            || theta[i] >= 1e3 * start[i].abs() * (1.0 - 1e-9)
                    }
                },
            });
        }
        // Correlations from the Jacobian, `(J'J)^-1` normalised: what the logs can tell
        // apart, whatever the residuals' size (a noise-free fit has a covariance of 0).
        let correlation = (0..p)
            .map(|i| {
                (0..p)
                    .map(|j| {
                        if i == j {
                            1.0
                        } else {
                            ainv[i][j] / (ainv[i][i] * ainv[j][j]).sqrt().max(1e-300)
                        }
                    })
                    .collect()
            })
            .collect();
        let vm: Vec<f64> = (0..n)
            .filter(|&k| self.mask[k])
            .map(|k| self.v[k])
            .collect();
        let vmean = vm.iter().sum::<f64>() / vm.len() as f64;
        let vvar = vm.iter().map(|x| (x - vmean).powi(2)).sum::<f64>();
        let rss_min = grid
            .iter()
            .map(|g| g.1)
            .fold(f64::INFINITY, f64::min)
            .min(rss);
        Ok(FitResult {
            params,
            correlation,
            rms_start: (rss_start / samples as f64).sqrt(),
            rms_before,
            rms_after: (rss / m as f64).sqrt(),
            samples: m,
            bandwidth,
            rho1,
            r_squared: if vvar > 0.0 { 1.0 - rss / vvar } else { 0.0 },
            iterations,
            profile: grid
                .iter()
                .map(|&(t, r)| [t, r / rss_min.max(1e-300)])
                .collect(),
        })
    }

    /// Jacobian of the model, `jac[i][k] = d model_k / d theta_i`, over the masked ticks.
    fn jacobian(
        &mut self,
        theta: &[f64],
        scale: &[f64],
        bias_i: Option<usize>,
    ) -> Result<Vec<Vec<f64>>, IdentifyError> {
        let mut cols = Vec::with_capacity(theta.len());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let [lo, _] = self.opts.td_range;
        for i in 0..theta.len() {
            if Some(i) == bias_i {
                cols.push(vec![1.0; self.mask.iter().filter(|m| **m).count()]);
                continue;
            }
            let h = scale[i];
            let mut tp = theta.to_vec();
            let mut tm = theta.to_vec();
            tp[i] += h;
            tm[i] -= h;
            // A delay at the lower bound (0), or a plant parameter at its positive bound,
            // differences one-sided: the model is never run outside the bounds.
            let fp = self.opts.free[i];
            let one_sided = match fp {
                FitParam::Td => tm[i] < lo.max(0.0),
                FitParam::Bias => false,
                _ => tm[i] < 1e-3 * self.start_of(fp).abs(),
            };
            if one_sided {
                tm[i] = theta[i];
            }
            self.model(&tp, &mut a)?;
            self.model(&tm, &mut b)?;
            let span = tp[i] - tm[i];
            cols.push(
                (0..a.len())
                    .filter(|&k| self.mask[k])
                    .map(|k| (a[k] - b[k]) / span)
                    .collect(),
            );
        }
        Ok(cols)
    }
}

/// The cab velocity at each tick of `swing-compressible` with parameters `c` (its spool
/// deadtime replaced by `tau`, applied to the command exactly as [`simulate_velocity`]
/// does; the gyro's errors off), started at rest, commands `u` held over `period`.
pub fn compressible_velocity(
    c: &CompressibleParams,
    tau: f64,
    u: &[f64],
    period: f64,
    out: &mut Vec<f64>,
) -> Result<(), IdentifyError> {
    let mut p = *c;
    p.td = 0.0;
    p.gyro_noise_std = 0.0;
    p.gyro_bias = 0.0;
    p.gyro_resolution = 0.0;
    p.gyro_jitter = 0.0;
    let mut plant = SwingCompressible::new(p, 0).map_err(|e| IdentifyError::Plant(Box::new(e)))?;
    if !(0.0..=60.0).contains(&tau) {
        return Err(IdentifyError::DelayRange {
            period,
            step: p.step,
            tau,
        });
    }
    delayed_velocity(&mut plant, p.step, tau, u, period, out, |k, state| {
        if state.w_c.is_finite() {
            Ok(())
        } else {
            Err(IdentifyError::NonFiniteModel { tick: k })
        }
    })
}

/// Parameter `p` (start value `s`) held in its bounds: the delay in `[lo, hi]`, the bias
/// free, a plant parameter within a factor 1000 of its (positive) start.
fn clamp_param(p: FitParam, s: f64, x: f64, lo: f64, hi: f64) -> f64 {
    match p {
        FitParam::Td => x.clamp(lo, hi),
        FitParam::Bias => x,
        _ => x.clamp(1e-3 * s.abs(), 1e3 * s.abs()),
    }
}

/// `(J'J, J'r)` for columns `jac[i]`.
fn normal_equations(jac: &[Vec<f64>], r: &[f64]) -> (Vec<Vec<f64>>, Vec<f64>) {
    let p = jac.len();
    let mut a = vec![vec![0.0; p]; p];
    let mut g = vec![0.0; p];
    for i in 0..p {
        g[i] = jac[i].iter().zip(r).map(|(x, y)| x * y).sum();
        for j in i..p {
            let s: f64 = jac[i].iter().zip(&jac[j]).map(|(x, y)| x * y).sum();
            a[i][j] = s;
            a[j][i] = s;
        }
    }
    (a, g)
}

fn mat_mul(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let n = a.len();
    let m = b[0].len();
    (0..n)
        .map(|i| {
            (0..m)
                .map(|j| (0..b.len()).map(|k| a[i][k] * b[k][j]).sum())
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for p in FitParam::ALL {
            assert_eq!(FitParam::parse(p.name()).ok(), Some(p));
        }
        assert!(FitParam::parse("nope").is_err());
    }

    #[test]
    fn exact_delay_matches_the_plants_own_line() {
        let params = PlantParams {
            td: 0.3,
            ..PlantParams::default()
        };
        let u: Vec<f64> = (0..300).map(|k| if k < 150 { 0.4 } else { -0.2 }).collect();
        let mut plant = PaperSwing::new(params, 0).expect("plant");
        let truth: Vec<f64> = plant::run_open_loop(&mut plant, &u, 0.01)
            .iter()
            .take(u.len())
            .map(|(s, _)| s.w_c)
            .collect();
        let mut ours = Vec::new();
        simulate_velocity(&params, 0.3, &u, 0.01, &mut ours).expect("sim");
        for (a, b) in truth.iter().zip(&ours) {
            assert!((a - b).abs() <= 1e-12 * a.abs().max(1e-9), "{a} vs {b}");
        }
        // The shifted undelayed trajectory is the same response.
        let traj = substep_velocity(&params, &u, 0.01).expect("traj");
        shifted(&traj, params.step, 0.01, u.len(), 0.3, &mut ours);
        for (a, b) in truth.iter().zip(&ours) {
            assert!((a - b).abs() <= 1e-12 * a.abs().max(1e-9), "{a} vs {b}");
        }
    }
}
