//! What a log says about the deadtime and the predictor.
//!
//! # Deadtime
//!
//! The plant's valve deadtime `T_d` is estimated by an output-error fit of the reference
//! plant `paper-swing` ([`plant_fit`]): the commands the valve got (`u`) are fed open loop
//! through the plant model, delayed by `T_d` plus the log's sample-to-valve latency, and the
//! simulated cab velocity is matched to the measured one (`v`), with the gyro bias free.
//! The plant's other parameters are the log's (`plant` metadata of simulated and virtual
//! recordings) or the reference's. Ticks with a fault flag are left out of the residual.
//!
//! Why not the former ARX fit: a second-order ARX model cannot represent the valve's lag,
//! the two compliances and the actuator's nonlinear flow; the delay absorbed the missing
//! lag (+1.8 ms noise-free on `excavlog sim` logs), the recorder's 2 ms from gyro sample to
//! command was attributed to the plant (+5 ms on the golden recordings), and gyro noise in
//! the regressors (errors in variables) biased it by up to 75 ms while the likelihood
//! interval counted correlated residuals as independent samples.
//!
//! The uncertainty is the sandwich standard error with a Newey-West long-run covariance of
//! the scores (see [`plant_fit`]); the interval is `estimate ± z sigma` at
//! [`DeadtimeOptions::level`] (95 % by default). Its coverage is measured on a seeded
//! benchmark of simulated logs (`tests/identify_benchmark.rs`, figures in the README).
//!
//! **Not identifiable** (an answer, not an error: `identifiable = false` and `verdict`)
//! when the plant model does not fit the log (residual RMS above [`MODEL_RATIO_MAX`] times
//! the gyro noise estimated from the log, see [`gyro_noise`]: the interval would cover the
//! noise only), a free plant parameter stopped at its bound, the estimate is at the edge
//! of the searched range, or either
//! * the interval's half-width exceeds [`DeadtimeOptions::max_half_width`] (20 ms, two
//!   controller periods by default): the motion is too small for the noise; or
//! * the coarse profile over the delay has another local minimum, outside the interval,
//!   whose excess residual is within the interval's own threshold,
//!   `(RSS_j - RSS_min) / (s^2 c) < z^2` with `s^2` the residual variance and `c` the
//!   ratio of the sandwich to the white-noise variance: two delays explain the log alike.
//!
//! The suggested `Td_hat` is the estimate rounded to a whole number of controller periods
//! (the predictor's horizon is `n = floor(Td_hat/T)` ticks).
//!
//! # Predictor
//!
//! The realised error of the predictor over its own horizon, `p_hat[k] - p[k+n]`, with its
//! RMS (SPEC §7 `pred_rmse`, over the whole run) and distribution.

pub mod plant_fit;

use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use plant::PlantParams;
use plant_fit::{FitData, FitOptions, FitParam, FitResult, PlantFit};
use serde::Serialize;

/// Confidence levels accepted (`--level` and [`DeadtimeOptions::level`]), inclusive.
pub const LEVEL_RANGE: [f64; 2] = [0.5, 0.999];

/// The model-adequacy threshold: a fit whose residual RMS is more than this many times the
/// gyro noise (estimated from the log alone, [`gyro_noise`]) does not describe the log,
/// and its interval (which covers the noise only) is not reported as identified. On the
/// benchmark (`tests/identify_benchmark.rs`, 200 logs) the largest ratio is given in the
/// README; a plant 5 % off in one inertia is well above it.
pub const MODEL_RATIO_MAX: f64 = 2.0;

/// The CAN quantisation of the gyro velocity (1e-6 rad/s a bit): the noise floor
/// `1e-6/sqrt(12)` of [`gyro_noise`].
pub const GYRO_QUANTUM: f64 = 1e-6;

/// What the recording path leaves in the residual of an exact model without gyro noise
/// (CAN quantisation of command and velocity, the recorder's sample-to-valve timing):
/// up to 2.6e-5 rad/s on the benchmark's noise-free virtual recordings, at any step size;
/// twice that is the floor of the adequacy test's expected residual.
pub const RECORDING_FLOOR: f64 = 5e-5;

/// Why a deadtime cannot be estimated from the data at all (bad options, too little or
/// unusable data, a fit that cannot run): [`estimate_deadtime`], [`check_level`] and the
/// plant fit ([`plant_fit`]). A log that can be fitted but does not pin the delay down is
/// not an error.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The confidence level is outside [`LEVEL_RANGE`].
    #[error(
        "confidence level {level} must be between {} and {}",
        LEVEL_RANGE[0],
        LEVEL_RANGE[1]
    )]
    Level {
        /// The level given.
        level: f64,
    },
    /// The largest half-width asked for is not a positive number.
    #[error("largest half-width {half_width} s must be a positive number")]
    HalfWidth {
        /// The half-width given [s].
        half_width: f64,
    },
    /// The sample-to-valve latency is not in [0, 1) s.
    #[error("sample-to-valve latency {latency} s out of range")]
    Latency {
        /// The latency [s].
        latency: f64,
    },
    /// The delay range is empty (or not finite).
    #[error("empty delay range [{lo}, {hi}] s")]
    EmptyRange {
        /// Lower end [s].
        lo: f64,
        /// Upper end [s].
        hi: f64,
    },
    /// The delay grid would take more than [`MAX_GRID`] fits.
    #[error(
        "searching [{tau_min}, {tau_max:e}] s in steps of {step:e} s takes {grid:e} fits (at \
         most {MAX_GRID})"
    )]
    GridTooLarge {
        /// Lower end [s].
        tau_min: f64,
        /// Upper end [s].
        tau_max: f64,
        /// Grid step [s].
        step: f64,
        /// Number of fits it would take.
        grid: f64,
    },
    /// The series (times, commands, velocities, mask) differ in length.
    #[error("series of different lengths")]
    Lengths,
    /// A tick with a NaN or infinite value.
    #[error("tick {tick} has a non-finite time, command or velocity")]
    NonFinite {
        /// Its index.
        tick: usize,
    },
    /// Fewer than two ticks: no period.
    #[error("fewer than two ticks")]
    FewTicks,
    /// The tick times do not increase.
    #[error("tick times do not increase (median step {median} s)")]
    NotIncreasing {
        /// The median step [s].
        median: f64,
    },
    /// More than 5 % of the tick intervals are off the period.
    #[error(
        "{irregular} of {intervals} tick intervals differ from the period {period} s by more \
         than 25%"
    )]
    Irregular {
        /// Intervals off by more than 25 %.
        irregular: usize,
        /// All intervals.
        intervals: usize,
        /// The median period [s].
        period: f64,
    },
    /// Too few ticks for the largest delay searched.
    #[error("{n} ticks are too few to search delays up to {tau_max:e} s (need at least {need:e})")]
    TooFewForDelays {
        /// Ticks in the data.
        n: usize,
        /// Largest delay searched [s].
        tau_max: f64,
        /// Ticks needed.
        need: f64,
    },
    /// The command is zero throughout.
    #[error("the command is zero throughout: nothing excites the plant")]
    NoExcitation,
    /// The measured velocity is constant.
    #[error("the measured velocity never changes: the plant did not move")]
    NoMotion,
    /// A `--fit` name that is no parameter.
    #[error("unknown parameter `{name}` (expected one of {expected})")]
    UnknownParam {
        /// The name given.
        name: String,
        /// The names known, comma-separated.
        expected: String,
    },
    /// The deadtime is not among the free parameters.
    #[error("the deadtime `td` must be free")]
    TdNotFree,
    /// A free parameter listed twice.
    #[error("parameter `{name}` given twice")]
    Twice {
        /// Its name.
        name: &'static str,
    },
    /// A parameter the model being fitted does not have.
    #[error("`{name}` is a parameter of swing-compressible only (fit it with the model swing-compressible)")]
    NotForModel {
        /// Its name.
        name: &'static str,
    },
    /// The model's state stopped being finite (parameters the model cannot run with).
    #[error("the model's state is not finite at tick {tick}: a parameter is out of what it can run with")]
    NonFiniteModel {
        /// The tick.
        tick: usize,
    },
    /// A free plant parameter that does not start positive.
    #[error("parameter `{name}` starts at {start}: a free plant parameter must be positive")]
    NotPositive {
        /// Its name.
        name: &'static str,
        /// Its start value.
        start: f64,
    },
    /// Too few usable (unmasked) ticks for the free parameters.
    #[error("{samples} usable ticks are too few to fit")]
    TooFewTicks {
        /// Usable ticks.
        samples: usize,
    },
    /// The model plant does not build from the parameters.
    #[error(transparent)]
    Plant(Box<dyn std::error::Error + Send + Sync>),
    /// The period, the plant's integration step or the delay are out of range.
    #[error("period {period} s / step {step} s or delay {tau} s out of range")]
    DelayRange {
        /// Controller period [s].
        period: f64,
        /// Integration step [s].
        step: f64,
        /// Delay [s].
        tau: f64,
    },
    /// The substep trajectory would be too long.
    #[error("period {period} s / step {step} s x {ticks} ticks out of range")]
    TrajectoryRange {
        /// Controller period [s].
        period: f64,
        /// Integration step [s].
        step: f64,
        /// Ticks.
        ticks: usize,
    },
    /// Internal: the cached trajectory is missing.
    #[error("no trajectory")]
    NoTrajectory,
    /// Internal: the delay grid is empty.
    #[error("empty grid")]
    EmptyGrid,
    /// `J'J` is singular.
    #[error("the parameters are not identifiable (singular J'J)")]
    Singular,
}

/// Checks a confidence level: the one check of `--level` and the library.
pub fn check_level(level: f64) -> std::result::Result<(), IdentifyError> {
    if (LEVEL_RANGE[0]..=LEVEL_RANGE[1]).contains(&level) {
        Ok(())
    } else {
        Err(IdentifyError::Level { level })
    }
}

/// A level as a percentage in its shortest form: 95, 99.9 (never "100").
pub fn percent(level: f64) -> String {
    format!("{}", (level * 100.0 * 1e6).round() / 1e6)
}

/// The gyro's white-noise level [rad/s] estimated from the measured velocity alone: the
/// second differences of consecutive usable ticks, `v[k+1] - 2 v[k] + v[k-1]`, have
/// variance `6 sigma^2` for white noise and almost nothing from the smooth motion at
/// 100 Hz; a robust scale (median absolute value / 0.6745) keeps the few ticks of a
/// step's onset out. Floored at the CAN quantisation `1e-6/sqrt(12)`.
pub fn gyro_noise(v: &[f64], mask: &[bool]) -> f64 {
    let mut d: Vec<f64> = (1..v.len().saturating_sub(1))
        .filter(|&k| mask[k - 1] && mask[k] && mask[k + 1])
        .map(|k| (v[k + 1] - 2.0 * v[k] + v[k - 1]).abs())
        .collect();
    let floor = GYRO_QUANTUM / 12f64.sqrt();
    if d.is_empty() {
        return floor;
    }
    let mid = d.len() / 2;
    let (_, med, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    (*med / 0.6745 / 6f64.sqrt()).max(floor)
}

/// RMS of the measured acceleration `(v[k+1] - v[k]) / T` over usable ticks [rad/s^2].
pub fn accel_rms(v: &[f64], mask: &[bool], period: f64) -> f64 {
    let d: Vec<f64> = (1..v.len())
        .filter(|&k| mask[k - 1] && mask[k])
        .map(|k| (v[k] - v[k - 1]) / period)
        .collect();
    if d.is_empty() {
        return 0.0;
    }
    (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
}

/// Most candidate delays of the coarse grid.
pub const MAX_GRID: usize = 100_000;

/// Settings of the deadtime fit.
#[derive(Debug, Clone, PartialEq)]
pub struct DeadtimeOptions {
    /// Smallest delay tried [s]; `None`: 0.
    pub tau_min: Option<f64>,
    /// Largest delay tried [s].
    pub tau_max: f64,
    /// Step of the coarse grid [s] (the fit then refines continuously).
    pub step: f64,
    /// Free parameters (`td` must be one; `bias` by default too).
    pub free: Vec<FitParam>,
    /// Confidence level of the interval ([`LEVEL_RANGE`], 0.5 to 0.999).
    pub level: f64,
    /// Largest interval half-width still called identified [s].
    pub max_half_width: f64,
}

impl Default for DeadtimeOptions {
    fn default() -> Self {
        Self {
            tau_min: None,
            tau_max: 1.0,
            step: 1e-3,
            free: vec![FitParam::Td, FitParam::Bias],
            level: 0.95,
            max_half_width: 0.02,
        }
    }
}

/// The deadtime estimate of one log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeadtimeEstimate {
    /// Whether the log pins the deadtime down (see the module's criterion).
    pub identifiable: bool,
    /// Why not, when it does not.
    pub verdict: Option<String>,
    /// Estimated plant deadtime [s].
    pub td_estimate: f64,
    /// Its standard error (one standard deviation, sandwich) [s].
    pub td_uncertainty: f64,
    /// Confidence interval at `level` [s].
    pub td_interval: [f64; 2],
    /// Confidence level of `td_interval`.
    pub level: f64,
    /// The look-ahead `Td_hat` this suggests: a whole number of periods [s]; NaN (null
    /// in JSON) when not identifiable.
    pub td_hat_suggested: f64,
    /// Controller period found in the log [s].
    pub period: f64,
    /// Time from the gyro sample to the command at the valve, from the CAN frame times
    /// (0 without frames) [s]; the fitted total delay is `td_estimate + latency`.
    pub latency: f64,
    /// Delays searched [s].
    pub search: [f64; 2],
    /// Samples in the fit.
    pub samples: usize,
    /// Ticks left out (fault flags).
    pub masked: usize,
    /// Fraction of the variance of the measured velocity the fit explains.
    pub r_squared: f64,
    /// Gyro noise estimated from the measured velocity alone ([`gyro_noise`]) [rad/s].
    pub gyro_noise: f64,
    /// What the model's delay resolution alone leaves in the residual: the RMS measured
    /// acceleration times half the plant's integration step [rad/s].
    pub resolution: f64,
    /// Residual RMS over `hypot(gyro_noise, resolution, RECORDING_FLOOR)`: about 1 (at most) when the model
    /// fits the log; above [`MODEL_RATIO_MAX`] it does not.
    pub model_ratio: f64,
    /// The fit: every free parameter with its standard errors, residuals, profile.
    pub fit: FitResult,
    /// Coarse profile over the delay, `(tau, RSS(tau)/RSS_min)`, for plotting.
    pub curve: Vec<[f64; 2]>,
}

/// The predictor's realised error over its horizon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PredictorError {
    /// Horizon `n` [ticks].
    pub horizon: usize,
    /// Horizon `n T` [s].
    pub horizon_s: f64,
    /// Pairs `(k, k + n)` in the run.
    pub samples: usize,
    /// RMS of `p_hat[k] - p[k+n]` [rad] (null without samples).
    pub pred_rmse: Option<f64>,
    /// Mean error [rad].
    pub mean: Option<f64>,
    /// Largest absolute error [rad].
    pub max_abs: Option<f64>,
    /// Quantiles `(q, value)` for q = 0, 0.05, 0.25, 0.5, 0.75, 0.95, 1 [rad].
    pub quantiles: Vec<[f64; 2]>,
    /// Histogram: bin edges [rad] and counts.
    pub histogram: Histogram,
}

/// A histogram of equal-width bins.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Histogram {
    /// `counts.len() + 1` edges.
    pub edges: Vec<f64>,
    /// Counts per bin.
    pub counts: Vec<u64>,
}

/// Everything `excavlog identify` reports about a log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identification {
    /// The log.
    pub file: String,
    /// Whether the deadtime is identifiable from this log.
    pub identifiable: bool,
    /// Why not, when it is not.
    pub verdict: Option<String>,
    /// Estimated plant deadtime [s].
    pub td_estimate: f64,
    /// Its standard error [s].
    pub td_uncertainty: f64,
    /// Confidence interval at `fit.level` [s].
    pub td_interval: [f64; 2],
    /// Suggested `Td_hat` [s]; NaN (null in JSON) when not identifiable.
    pub td_hat_suggested: f64,
    /// The `Td_hat` the controller ran with [s], from the log's metadata.
    pub td_hat_configured: Option<f64>,
    /// The simulated plant's true deadtime [s], when the log is a simulation.
    pub plant_td: Option<f64>,
    /// Details of the fit.
    pub fit: DeadtimeEstimate,
    /// The predictor's realised error.
    pub predictor: PredictorError,
}

/// Median sampling period of `t`, checked to be uniform.
pub(crate) fn period_of(t: &[f64]) -> std::result::Result<f64, IdentifyError> {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return Err(IdentifyError::FewTicks);
    }
    d.sort_by(f64::total_cmp);
    let med = d[d.len() / 2];
    if !(med.is_finite() && med > 0.0) {
        return Err(IdentifyError::NotIncreasing { median: med });
    }
    let irregular = d.iter().filter(|x| (**x - med).abs() > 0.25 * med).count();
    if irregular * 20 > d.len() {
        return Err(IdentifyError::Irregular {
            irregular,
            intervals: d.len(),
            period: med,
        });
    }
    Ok(med)
}

/// Standard normal quantile (Acklam's rational approximation, |error| < 1.2e-9).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.383_577_518_672_69e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let tail = |q: f64| {
        let q = (-2.0 * q.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail(p)
    } else if p > 1.0 - 0.02425 {
        -tail(1.0 - p)
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Estimates the deadtime of plant `base` (its other parameters held, or free as `opts`
/// says) from tick times `t` [s], commands the valve got `u`, measured velocity `v`
/// [rad/s] and the ticks to use (`mask`), with the sample-to-valve `latency` [s]. The
/// error says why the log cannot be fitted at all; a log that can be fitted but does not
/// pin the delay down is an estimate with `identifiable = false`.
pub fn estimate_deadtime(
    base: &PlantParams,
    t: &[f64],
    u: &[f64],
    v: &[f64],
    mask: &[bool],
    latency: f64,
    opts: &DeadtimeOptions,
) -> std::result::Result<DeadtimeEstimate, IdentifyError> {
    let n = t.len();
    if u.len() != n || v.len() != n || mask.len() != n {
        return Err(IdentifyError::Lengths);
    }
    if let Some(i) = (0..n).find(|&i| !(t[i].is_finite() && u[i].is_finite() && v[i].is_finite())) {
        return Err(IdentifyError::NonFinite { tick: i });
    }
    check_level(opts.level)?;
    if !(opts.max_half_width.is_finite() && opts.max_half_width > 0.0) {
        return Err(IdentifyError::HalfWidth {
            half_width: opts.max_half_width,
        });
    }
    if !(latency.is_finite() && (0.0..1.0).contains(&latency)) {
        return Err(IdentifyError::Latency { latency });
    }
    // The period to the microsecond: tick times are k T in floating point.
    let period = (period_of(t)? * 1e6).round() / 1e6;
    let tau_min = opts.tau_min.unwrap_or(0.0).max(0.0);
    let tau_max = opts.tau_max;
    if !(opts.step > 0.0 && tau_max > tau_min && tau_min.is_finite()) {
        return Err(IdentifyError::EmptyRange {
            lo: tau_min,
            hi: tau_max,
        });
    }
    // In floating point: a huge `tau_max` must not wrap into a small requirement.
    let need = (tau_max / period).ceil() * 3.0 + 50.0;
    if need.is_nan() || need > n as f64 {
        return Err(IdentifyError::TooFewForDelays { n, tau_max, need });
    }
    let grid = ((tau_max - tau_min) / opts.step).round();
    if grid.is_nan() || grid > MAX_GRID as f64 {
        return Err(IdentifyError::GridTooLarge {
            tau_min,
            tau_max,
            step: opts.step,
            grid,
        });
    }
    if u.iter().all(|x| x.abs() < 1e-9) {
        return Err(IdentifyError::NoExcitation);
    }
    let v_span = v.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
        - v.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    if v_span.is_nan() || v_span <= 1e-9 {
        return Err(IdentifyError::NoMotion);
    }
    let data = FitData {
        period,
        u: u.to_vec(),
        v: v.to_vec(),
        mask: mask.to_vec(),
        latency,
    };
    let fopts = FitOptions {
        free: opts.free.clone(),
        td_range: [tau_min, tau_max],
        grid_step: opts.step,
        ..FitOptions::default()
    };
    let fit = PlantFit::new(*base, std::slice::from_ref(&data), &fopts).fit()?;
    let td = fit
        .get(FitParam::Td)
        .ok_or(IdentifyError::TdNotFree)?
        .clone();
    let z = normal_quantile(0.5 + 0.5 * opts.level);
    // The model resolves delays to its integration step h (the simulated plant's own
    // deadtime line is rounded to it): a uniform error of h in quadrature.
    let se = td.std_error.hypot(base.step / 12f64.sqrt());
    let half = z * se;
    // A delay is never negative: the interval stops at 0.
    let interval = [(td.value - half).max(0.0), td.value + half];
    // The second criterion: another dip of the profile as good as the interval's edge.
    let inflation = if td.std_error_white > 0.0 && td.std_error.is_finite() {
        (td.std_error / td.std_error_white).powi(2).max(1.0)
    } else {
        1.0
    };
    let m = fit.samples as f64;
    let s2 = fit.rms_after.powi(2) * m / (m - fit.params.len() as f64).max(1.0);
    let rss_min = fit.rms_after.powi(2) * m;
    let prof = &fit.profile;
    let rival = (1..prof.len().saturating_sub(1))
        .filter(|&i| prof[i][1] <= prof[i - 1][1] && prof[i][1] <= prof[i + 1][1])
        .filter(|&i| (prof[i][0] - td.value).abs() > (3.0 * half).max(5.0 * opts.step))
        .map(|i| (prof[i][0], (prof[i][1] - 1.0) * rss_min / (s2 * inflation)))
        .filter(|(_, d)| *d < z * z)
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let noise = gyro_noise(v, mask);
    // What an adequate model leaves: the gyro noise, and the model's delay resolution
    // (its integration step h: a delay off by up to h/2 leaves |dv/dt| h/2).
    let resolution = accel_rms(v, mask, period) * base.step / 2.0;
    let ratio = fit.rms_after / noise.hypot(resolution).hypot(RECORDING_FLOOR);
    let at_bound: Vec<&str> = fit
        .params
        .iter()
        .filter(|p| p.at_bound)
        .map(|p| p.name)
        .collect();
    // At the edge: within two grid steps of the searched range's end (or its start when
    // it is not 0): the best delay may lie outside.
    let edge = 2.0 * opts.step;
    let at_edge = td.value >= tau_max - edge || (tau_min > 0.0 && td.value <= tau_min + edge);
    // The floors keep the ratio finite; a NaN (non-finite residual) counts as a mismatch.
    let verdict = if ratio.is_nan() || ratio > MODEL_RATIO_MAX {
        Some(format!(
            "not identifiable from this log: the plant model does not fit it (residual RMS \
             {:.2e} rad/s is {ratio:.1}x the gyro noise {noise:.2e} rad/s, above {MODEL_RATIO_MAX}x); \
             the interval would only cover the noise, not the model's error",
            fit.rms_after
        ))
    } else if !at_bound.is_empty() {
        Some(format!(
            "not identifiable from this log: the fit stopped at the bound of {} (a factor 1000 \
             from the log's value): the model does not explain the log with plausible values",
            at_bound.join(", ")
        ))
    } else if at_edge {
        Some(format!(
            "not identifiable from this log: the estimate {:.4} s is at the edge of the searched \
             range {tau_min}..{tau_max} s; the true delay may lie outside (raise --max-delay)",
            td.value
        ))
    } else if !half.is_finite() || half > opts.max_half_width {
        Some(format!(
            "not identifiable from this log: the {} % interval is ± {:.4} s, wider than ± {} s \
             (the motion is too small for the gyro noise: residual RMS {:.2e} rad/s)",
            percent(opts.level),
            half,
            opts.max_half_width,
            fit.rms_after
        ))
    } else if let Some((tau, d)) = rival {
        Some(format!(
            "not identifiable from this log: a delay of {tau:.3} s explains it almost as well \
             as {:.3} s (excess residual {d:.2} < {:.2})",
            td.value,
            z * z
        ))
    } else {
        None
    };
    let k = (td.value / period).round().max(0.0);
    Ok(DeadtimeEstimate {
        identifiable: verdict.is_none(),
        td_hat_suggested: if verdict.is_none() {
            (k * period * 1e6).round() / 1e6
        } else {
            f64::NAN
        },
        verdict,
        td_estimate: td.value,
        td_uncertainty: se,
        td_interval: interval,
        level: opts.level,
        period,
        latency,
        search: [tau_min, tau_max],
        samples: fit.samples,
        masked: mask.iter().filter(|m| !**m).count(),
        r_squared: fit.r_squared,
        gyro_noise: noise,
        resolution,
        model_ratio: ratio,
        curve: fit.profile.clone(),
        fit,
    })
}

/// The time from the gyro sample a tick uses to its command on the bus, from the log's
/// CAN frames: the receive time of the last frame before the tick of the 100 Hz received
/// identifier that is freshest, and the send time of the last per-tick transmitted
/// identifier sent before the next tick (medians over the run). 0 when the log has no
/// frames (`excavlog sim`). Bus latency before the receive stamp is not seen.
pub fn sample_to_valve_latency(run: &LoadedRun) -> f64 {
    let ticks: Vec<u64> = run.log.ticks().iter().map(|(ns, _)| *ns).collect();
    if ticks.len() < 10 {
        return 0.0;
    }
    let per_id = |frames: &[(u64, schema::pb::CanFrame)]| {
        let mut m: std::collections::BTreeMap<u32, Vec<u64>> = Default::default();
        for (ns, f) in frames {
            m.entry(f.id).or_default().push(*ns);
        }
        m.retain(|_, v| v.len() * 10 >= ticks.len() * 9);
        m
    };
    let median = |mut x: Vec<u64>| -> Option<u64> {
        x.sort_unstable();
        x.get(x.len() / 2).copied()
    };
    // Sample side: per id, median of tick - last frame at or before the tick.
    let rx = per_id(run.log.can_rx())
        .values()
        .filter_map(|times| {
            let ages: Vec<u64> = ticks
                .iter()
                .filter_map(|&tk| {
                    let i = times.partition_point(|&t| t <= tk);
                    (i > 0).then(|| tk - times[i - 1])
                })
                .collect();
            median(ages)
        })
        .min();
    let tx = per_id(run.log.can_tx())
        .values()
        .filter_map(|times| {
            let lags: Vec<u64> = ticks
                .windows(2)
                .filter_map(|w| {
                    let i = times.partition_point(|&t| t < w[0]);
                    times.get(i).filter(|&&t| t < w[1]).map(|&t| t - w[0])
                })
                .collect();
            median(lags)
        })
        .max();
    match (rx, tx) {
        (Some(a), Some(b)) => (a + b) as f64 * 1e-9,
        _ => 0.0,
    }
}

/// Quantile `q` of sorted data (linear interpolation).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let i = pos.floor() as usize;
    let f = pos - i as f64;
    match sorted.get(i + 1) {
        Some(b) => sorted[i] * (1.0 - f) + b * f,
        None => sorted[i],
    }
}

/// The realised predictor errors `p_hat[k] - p[k+n]` of a run, in tick order.
pub fn predictor_errors(p_hat: &[f64], p: &[f64], horizon: usize) -> Vec<f64> {
    if p.len() <= horizon {
        return Vec::new();
    }
    (0..p.len() - horizon)
        .map(|k| p_hat[k] - p[k + horizon])
        .collect()
}

/// The distribution of the predictor's realised error.
pub fn predictor_error(p_hat: &[f64], p: &[f64], horizon: usize, period: f64) -> PredictorError {
    let e = predictor_errors(p_hat, p, horizon);
    let mut out = PredictorError {
        horizon,
        horizon_s: horizon as f64 * period,
        samples: e.len(),
        pred_rmse: None,
        mean: None,
        max_abs: None,
        quantiles: Vec::new(),
        histogram: Histogram::default(),
    };
    if e.is_empty() {
        return out;
    }
    let n = e.len() as f64;
    out.pred_rmse = Some((e.iter().map(|x| x * x).sum::<f64>() / n).sqrt());
    out.mean = Some(e.iter().sum::<f64>() / n);
    out.max_abs = Some(e.iter().fold(0.0, |a: f64, b| a.max(b.abs())));
    let mut s = e.clone();
    s.sort_by(f64::total_cmp);
    out.quantiles = [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0]
        .iter()
        .map(|&q| [q, quantile(&s, q)])
        .collect();
    let (lo, hi) = (s[0], s[s.len() - 1]);
    let bins = 40usize;
    let width = if hi > lo {
        (hi - lo) / bins as f64
    } else {
        1e-9
    };
    let mut counts = vec![0u64; bins];
    for x in &e {
        let i = (((x - lo) / width) as usize).min(bins - 1);
        counts[i] += 1;
    }
    out.histogram = Histogram {
        edges: (0..=bins).map(|i| lo + i as f64 * width).collect(),
        counts,
    };
    out
}

/// The measured velocity of each tick of `r` and whether it enters a fit: a tick with a
/// gyro fault, or without a reading (NaN: before the first sample, a dropout), is left
/// out (its velocity 0); its command still drives the model.
pub(crate) fn measured_velocity(r: &runlog::LogRun) -> (Vec<f64>, Vec<bool>) {
    r.ticks
        .iter()
        .map(|m| {
            let ok = m.v.is_finite();
            (if ok { m.v } else { 0.0 }, ok && m.fault == 0)
        })
        .unzip()
}

/// The plant a log's deadtime is fitted with: the log's own (`plant` metadata of
/// simulations and virtual recordings), else the reference `paper-swing`.
pub fn plant_of(run: &LoadedRun) -> PlantParams {
    run.run
        .as_ref()
        .and_then(|r| r.plant.as_ref())
        .map(|p| p.params)
        .unwrap_or_default()
}

/// Identifies the deadtime and the predictor's error of a loaded run. A log that does not
/// pin the deadtime down is `Ok` with `identifiable = false` and the reason in `verdict`.
pub fn identify(run: &LoadedRun, opts: &DeadtimeOptions) -> Result<Identification> {
    let r = run.require_run()?;
    let file = run.file();
    let (v_meas, mask) = measured_velocity(r);
    let latency = sample_to_valve_latency(run);
    let fit = estimate_deadtime(&plant_of(run), &r.t, &r.u, &v_meas, &mask, latency, opts)
        .map_err(|e| AnalysisError::Identify {
            file: file.clone(),
            why: e.to_string(),
        })?;
    let predictor = predictor_error(&r.p_hat, &r.p, r.horizon, fit.period);
    Ok(Identification {
        file,
        identifiable: fit.identifiable,
        verdict: fit.verdict.clone(),
        td_estimate: fit.td_estimate,
        td_uncertainty: fit.td_uncertainty,
        td_interval: fit.td_interval,
        td_hat_suggested: fit.td_hat_suggested,
        td_hat_configured: r
            .identity
            .params
            .get("td_hat")
            .and_then(serde_json::Value::as_f64),
        plant_td: r.plant.as_ref().map(|p| p.params.td),
        fit,
        predictor,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Open-loop commands through the reference plant with deadtime `td`: the true
    /// velocity plus seeded white noise of `noise` rad/s.
    fn synthetic(td: f64, noise: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let params = PlantParams {
            td,
            ..PlantParams::default()
        };
        let u: Vec<f64> = (0..800)
            .map(|k| match k / 100 {
                0 => 0.0,
                1 | 4 => 0.5,
                2 | 5 => -0.3,
                _ => 0.1 * ((k as f64) * 0.05).sin(),
            })
            .collect();
        let mut plant = plant::PaperSwing::new(params, 0).expect("plant");
        let mut rng = plant::rng::Rng::new(3);
        let v = plant::run_open_loop(&mut plant, &u, 0.01)
            .iter()
            .take(u.len())
            .map(|(s, _)| s.w_c + noise * rng.normal())
            .collect();
        let t = (0..u.len()).map(|k| k as f64 * 0.01).collect();
        (t, u, v)
    }

    fn run(td: f64, noise: f64) -> std::result::Result<DeadtimeEstimate, IdentifyError> {
        let (t, u, v) = synthetic(td, noise);
        let mask = vec![true; t.len()];
        let opts = DeadtimeOptions {
            tau_max: 0.8,
            ..DeadtimeOptions::default()
        };
        estimate_deadtime(&PlantParams::default(), &t, &u, &v, &mask, 0.0, &opts)
    }

    #[test]
    fn finds_the_delay_exactly_without_noise() {
        for td in [0.05, 0.2, 0.3337] {
            let e = run(td, 0.0).expect("fits");
            assert!(e.identifiable, "{:?}", e.verdict);
            assert!(
                (e.td_estimate - td).abs() < 2e-4,
                "td {td}: estimate {} ± {}",
                e.td_estimate,
                e.td_uncertainty
            );
        }
    }

    #[test]
    fn refuses_what_it_cannot_tell() {
        let t: Vec<f64> = (0..500).map(|k| k as f64 * 0.01).collect();
        let z = vec![0.0; 500];
        let m = vec![true; 500];
        let p = PlantParams::default();
        let o = DeadtimeOptions::default();
        assert!(estimate_deadtime(&p, &t, &z, &z, &m, 0.0, &o).is_err());
        assert!(estimate_deadtime(&p, &t[..10], &z[..10], &z[..10], &m[..10], 0.0, &o).is_err());
    }

    #[test]
    fn huge_or_fine_searches_are_refused_not_hung() {
        let (t, u, v) = synthetic(0.2, 0.0);
        let m = vec![true; t.len()];
        for (tau_max, step) in [(1e300, 1e-3), (f64::MAX, 1e-3), (0.5, 1e-12)] {
            let opts = DeadtimeOptions {
                tau_max,
                step,
                ..DeadtimeOptions::default()
            };
            let e = estimate_deadtime(&PlantParams::default(), &t, &u, &v, &m, 0.0, &opts)
                .expect_err("refused")
                .to_string();
            assert!(e.contains("too few") || e.contains("fits"), "{e}");
        }
    }

    /// A free plant parameter far from the log's truth is held positive: the fit ends
    /// with an answer (identified or a verdict saying why not), never an error from a
    /// plant with `k_s = 0`.
    #[test]
    fn a_free_parameter_is_never_driven_to_zero() {
        let (t, u, v) = synthetic(0.2, 1e-4);
        let m = vec![true; t.len()];
        for factor in [1e-2, 1e2] {
            let base = PlantParams {
                k_s: PlantParams::default().k_s * factor,
                ..PlantParams::default()
            };
            let opts = DeadtimeOptions {
                tau_max: 0.8,
                free: vec![FitParam::Td, FitParam::Bias, FitParam::Ks],
                ..DeadtimeOptions::default()
            };
            let e = estimate_deadtime(&base, &t, &u, &v, &m, 0.0, &opts).expect("an answer");
            let ks = e.fit.get(FitParam::Ks).expect("k_s");
            assert!(ks.value > 0.0, "{ks:?}");
            assert!(e.identifiable || e.verdict.is_some());
        }
    }

    #[test]
    fn normal_quantiles() {
        assert!((normal_quantile(0.975) - 1.959964).abs() < 1e-6);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(0.001) + 3.090232).abs() < 1e-5);
    }

    #[test]
    fn predictor_error_distribution() {
        let p: Vec<f64> = (0..100).map(|k| k as f64).collect();
        let p_hat: Vec<f64> = (0..100).map(|k| k as f64 + 3.0 + 0.5).collect();
        let e = predictor_error(&p_hat, &p, 3, 0.01);
        assert_eq!(e.samples, 97);
        assert!((e.pred_rmse.expect("rmse") - 0.5).abs() < 1e-12);
        assert_eq!(e.histogram.counts.iter().sum::<u64>(), 97);
    }
}
