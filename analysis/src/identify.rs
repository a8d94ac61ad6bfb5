//! What a log says about the deadtime and the predictor.
//!
//! # Deadtime
//!
//! The plant's valve deadtime `T_d` is estimated from the commands that were sent (`u`)
//! and the measured velocity (`v`) alone, by a least-squares fit of delayed-command models
//! over candidate delays `tau` (a 1 ms grid over `[tau_min, tau_max]`, refined by a
//! parabola through the best three points):
//!
//! ```text
//! v[k+1] - v[k] = a1 v[k] + a2 (v[k] - v[k-1]) + b0 ub(k) + b1 (ub(k) - ub(k-1)) + c
//! ub(k) = (1/T) ∫ over [t_k, t_k+T) of u(t - tau) dt = (1 - f) u[k-m] + f u[k-m-1]
//! ```
//!
//! with `m = floor(tau/T)`, `f = tau/T - m`: the exact average of the zero-order-held,
//! delayed command over each sample interval, so the fit is continuous in `tau` and
//! resolves delays far below the sampling period. The second-order ARX part absorbs the
//! valve's lag and the drive's compliance, so the delay that minimises the residual is
//! the pure deadtime. Commands before the first tick count as 0 (the valve was closed).
//! `tau_min` (default 2 periods) keeps the command of the same and previous tick out of
//! the regressors: in closed loop they depend on the same gyro noise as `v[k]`.
//!
//! The uncertainty is the half-width of the profile-likelihood set: the delays whose
//! residual stays within `N_eff ln(RSS(tau)/RSS_min) <= 1` (one standard deviation under
//! Gaussian residuals), with `N_eff` the sample count corrected for the residuals'
//! lag-1 autocorrelation, floored at the 1 ms grid. The set need not be contiguous: a
//! second dip of the residual nearly as deep as the best widens it. It says how sharply
//! the log pins the delay down, not how wrong the model structure is.
//!
//! The suggested `Td_hat` is the estimate rounded to a whole number of controller periods
//! (the predictor's horizon is `n = floor(Td_hat/T)` ticks).
//!
//! Checked on simulated logs of the reference plant with `T_d` = 0.2, 0.3 and 0.4 s
//! (tests/identify.rs): within 5 ms. Gyro noise biases the fit (errors in the velocity
//! regressors): with 1e-3 rad/s of white noise and more, the true delay's dip in the
//! residual broadens and a second dip about 75 ms later (the drive's compliance) can win;
//! the uncertainty then covers both when they are equally deep.
//!
//! # Predictor
//!
//! The realised error of the predictor over its own horizon, `p_hat[k] - p[k+n]`, with its
//! RMS (SPEC §7 `pred_rmse`, over the whole run) and distribution.

use crate::error::{AnalysisError, Result};
use crate::load::LoadedRun;
use serde::Serialize;

/// Most candidate delays one search fits.
pub const MAX_GRID: usize = 100_000;

/// Settings of the deadtime search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadtimeOptions {
    /// Smallest delay tried [s]; `None`: two controller periods.
    pub tau_min: Option<f64>,
    /// Largest delay tried [s].
    pub tau_max: f64,
    /// Grid step [s].
    pub step: f64,
}

impl Default for DeadtimeOptions {
    fn default() -> Self {
        Self {
            tau_min: None,
            tau_max: 1.0,
            step: 1e-3,
        }
    }
}

/// The deadtime estimate of one log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeadtimeEstimate {
    /// Estimated plant deadtime [s].
    pub td_estimate: f64,
    /// Its uncertainty (one standard deviation) [s].
    pub td_uncertainty: f64,
    /// The look-ahead `Td_hat` this suggests: a whole number of periods [s].
    pub td_hat_suggested: f64,
    /// Controller period found in the log [s].
    pub period: f64,
    /// Delays searched [s].
    pub search: [f64; 2],
    /// Samples in the fit.
    pub samples: usize,
    /// Effective independent samples (autocorrelation-corrected).
    pub effective_samples: f64,
    /// Fraction of the variance of `v[k+1] - v[k]` the best model explains.
    pub r_squared: f64,
    /// Residual curve on a 10 ms grid, `(tau, RSS(tau)/RSS_min)`, for plotting.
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
    /// Estimated plant deadtime [s].
    pub td_estimate: f64,
    /// Its uncertainty [s].
    pub td_uncertainty: f64,
    /// Suggested `Td_hat` [s].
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

/// Solves the small dense system `a x = b` (row-major `n x n`) by Gaussian elimination
/// with partial pivoting; `None` when singular.
fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..N {
            let f = a[r][col] / a[col][col];
            if f != 0.0 {
                let pivot_row = a[col];
                for (x, p) in a[r][col..].iter_mut().zip(&pivot_row[col..]) {
                    *x -= f * p;
                }
                b[r] -= f * b[col];
            }
        }
    }
    let mut x = [0.0; N];
    for r in (0..N).rev() {
        let mut s = b[r];
        for c in r + 1..N {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Number of parameters of the model.
const P: usize = 5;

/// The fit at one delay: residual sum of squares and lag-1 autocorrelation of residuals.
struct Fit {
    rss: f64,
    rho: f64,
}

/// `ub(k)` for every k: the delayed zero-order-held command averaged over each interval.
fn delayed(u: &[f64], tau: f64, period: f64, out: &mut Vec<f64>) {
    let x = tau / period;
    let m = x.floor();
    let f = x - m;
    let m = m as usize;
    out.clear();
    out.extend((0..u.len()).map(|k| {
        let a = k.checked_sub(m).map_or(0.0, |i| u[i]);
        let b = k.checked_sub(m + 1).map_or(0.0, |i| u[i]);
        (1.0 - f) * a + f * b
    }));
}

fn fit_at(v: &[f64], ub: &[f64], scale: &[f64; P]) -> Option<Fit> {
    let n = v.len();
    let row = |k: usize| -> ([f64; P], f64) {
        let x = [v[k], v[k] - v[k - 1], ub[k], ub[k] - ub[k - 1], 1.0];
        let mut xs = [0.0; P];
        for i in 0..P {
            xs[i] = x[i] / scale[i];
        }
        (xs, v[k + 1] - v[k])
    };
    let mut ata = [[0.0; P]; P];
    let mut aty = [0.0; P];
    for k in 1..n - 1 {
        let (x, y) = row(k);
        for i in 0..P {
            aty[i] += x[i] * y;
            for j in i..P {
                ata[i][j] += x[i] * x[j];
            }
        }
    }
    for i in 1..P {
        let (upper, lower) = ata.split_at_mut(i);
        for (j, row) in upper.iter().enumerate() {
            lower[0][j] = row[i];
        }
    }
    // A touch of ridge keeps a constant command (ub == 0 columns) solvable.
    for (i, r) in ata.iter_mut().enumerate() {
        r[i] += 1e-12 * (1.0 + r[i]);
    }
    let th = solve(ata, aty)?;
    let mut rss = 0.0;
    let mut prev: Option<f64> = None;
    let mut num = 0.0;
    for k in 1..n - 1 {
        let (x, y) = row(k);
        let r = y - (0..P).map(|i| x[i] * th[i]).sum::<f64>();
        rss += r * r;
        if let Some(p) = prev {
            num += p * r;
        }
        prev = Some(r);
    }
    let rho = if rss > 0.0 { num / rss } else { 0.0 };
    Some(Fit { rss, rho })
}

/// Median sampling period of `t`, checked to be uniform.
fn period_of(t: &[f64]) -> std::result::Result<f64, String> {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return Err("fewer than two ticks".into());
    }
    d.sort_by(f64::total_cmp);
    let med = d[d.len() / 2];
    if !(med.is_finite() && med > 0.0) {
        return Err(format!("tick times do not increase (median step {med} s)"));
    }
    let irregular = d.iter().filter(|x| (**x - med).abs() > 0.25 * med).count();
    if irregular * 20 > d.len() {
        return Err(format!(
            "{irregular} of {} tick intervals differ from the period {med} s by more than 25%",
            d.len()
        ));
    }
    Ok(med)
}

/// Estimates the deadtime from tick times `t` [s], commands sent `u` and measured
/// velocity `v` [rad/s]. The error says why the log cannot tell.
pub fn estimate_deadtime(
    t: &[f64],
    u: &[f64],
    v: &[f64],
    opts: &DeadtimeOptions,
) -> std::result::Result<DeadtimeEstimate, String> {
    let n = t.len();
    if u.len() != n || v.len() != n {
        return Err("series of different lengths".into());
    }
    if let Some(i) = (0..n).find(|&i| !(t[i].is_finite() && u[i].is_finite() && v[i].is_finite())) {
        return Err(format!(
            "tick {i} has a non-finite time, command or velocity"
        ));
    }
    // The period to the microsecond: tick times are k T in floating point.
    let period = (period_of(t)? * 1e6).round() / 1e6;
    let tau_min = opts.tau_min.unwrap_or(2.0 * period).max(0.0);
    let tau_max = opts.tau_max;
    if !(opts.step > 0.0 && tau_max > tau_min) {
        return Err(format!("empty delay range [{tau_min}, {tau_max}] s"));
    }
    // In floating point: a huge `tau_max` must not wrap into a small requirement.
    let need = (tau_max / period).ceil() * 3.0 + 50.0;
    if need.is_nan() || need > n as f64 {
        return Err(format!(
            "{n} ticks are too few to search delays up to {tau_max} s (need at least {need})"
        ));
    }
    // The grid is bounded by the log's length (checked above); a tiny step is not.
    let grid = ((tau_max - tau_min) / opts.step).round();
    if grid.is_nan() || grid > MAX_GRID as f64 {
        return Err(format!(
            "searching [{tau_min}, {tau_max}] s in steps of {} s takes {grid} fits (at most {MAX_GRID})",
            opts.step
        ));
    }
    let u_span = u.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
        - u.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    let v_span = v.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
        - v.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    if u_span.is_nan() || (u_span <= 1e-6 && u.iter().all(|x| x.abs() < 1e-9)) {
        return Err("the command is zero throughout: nothing excites the plant".into());
    }
    if v_span.is_nan() || v_span <= 1e-9 {
        return Err("the measured velocity never changes: the plant did not move".into());
    }
    // Column scales (RMS) for conditioning.
    let rms = |x: &mut dyn Iterator<Item = f64>| {
        let (s, c) = x.fold((0.0, 0usize), |(s, c), y| (s + y * y, c + 1));
        (s / c.max(1) as f64).sqrt().max(1e-12)
    };
    let sv = rms(&mut v.iter().copied());
    let sdv = rms(&mut v.windows(2).map(|w| w[1] - w[0]));
    let su = rms(&mut u.iter().copied());
    let sdu = rms(&mut u.windows(2).map(|w| w[1] - w[0]));
    let scale = [sv, sdv, su, sdu, 1.0];

    let steps = grid as usize;
    let mut taus = Vec::with_capacity(steps + 1);
    let mut fits = Vec::with_capacity(steps + 1);
    let mut ub = Vec::with_capacity(n);
    for i in 0..=steps {
        let tau = tau_min + i as f64 * opts.step;
        delayed(u, tau, period, &mut ub);
        let f = fit_at(v, &ub, &scale);
        taus.push(tau);
        fits.push(f);
    }
    let (best, best_fit) = fits
        .iter()
        .enumerate()
        .filter_map(|(i, f)| f.as_ref().map(|f| (i, f)))
        .min_by(|a, b| a.1.rss.total_cmp(&b.1.rss))
        .ok_or_else(|| "no delay gives a solvable fit".to_string())?;
    let rss_min = best_fit.rss;
    let rss = |i: usize| fits[i].as_ref().map_or(f64::INFINITY, |f| f.rss);
    // Parabolic refinement through the best three grid points.
    let mut td = taus[best];
    if best > 0 && best < steps {
        let (a, b, c) = (rss(best - 1), rss(best), rss(best + 1));
        let den = a - 2.0 * b + c;
        if den > 0.0 && den.is_finite() {
            let off = 0.5 * (a - c) / den;
            td += off.clamp(-0.5, 0.5) * opts.step;
        }
    }
    let rows = n - 2;
    let rho = best_fit.rho.clamp(-0.95, 0.95);
    let n_eff = (rows as f64 * (1.0 - rho) / (1.0 + rho)).max(P as f64 + 1.0);
    if rss_min.is_nan() || rss_min <= 0.0 {
        // A perfect fit: the grid is the only limit.
        return Ok(finish(
            td, opts.step, period, tau_min, tau_max, rows, n_eff, 1.0, &taus, &fits, 1.0,
        ));
    }
    // Profile-likelihood set: every delay within Δ = 1 of the best, contiguous or not (a
    // second dip as deep as the best one widens the uncertainty instead of hiding).
    let within = |i: usize| n_eff * (rss(i) / rss_min).ln() <= 1.0;
    let inside: Vec<usize> = (0..=steps).filter(|&i| within(i)).collect();
    let (lo, hi) = (
        inside.first().copied().unwrap_or(best),
        inside.last().copied().unwrap_or(best),
    );
    let mut unc = (0.5 * (taus[hi] - taus[lo])).max(opts.step);
    if lo == 0 || hi == steps {
        // The set reaches the edge of the search: the delay is not pinned down.
        unc = unc.max(0.5 * (tau_max - tau_min));
    }
    let dv: Vec<f64> = v.windows(2).map(|w| w[1] - w[0]).collect();
    let mean = dv.iter().sum::<f64>() / dv.len() as f64;
    let var: f64 = dv.iter().map(|x| (x - mean) * (x - mean)).sum();
    let r2 = if var > 0.0 { 1.0 - rss_min / var } else { 0.0 };
    Ok(finish(
        td, unc, period, tau_min, tau_max, rows, n_eff, r2, &taus, &fits, rss_min,
    ))
}

#[allow(clippy::too_many_arguments)]
fn finish(
    td: f64,
    unc: f64,
    period: f64,
    tau_min: f64,
    tau_max: f64,
    rows: usize,
    n_eff: f64,
    r2: f64,
    taus: &[f64],
    fits: &[Option<Fit>],
    rss_min: f64,
) -> DeadtimeEstimate {
    let every = ((0.01 / (taus.get(1).copied().unwrap_or(0.01) - taus[0])).round() as usize).max(1);
    let curve = taus
        .iter()
        .zip(fits)
        .step_by(every)
        .filter_map(|(t, f)| f.as_ref().map(|f| [*t, f.rss / rss_min.max(1e-300)]))
        .collect();
    let n = (td / period).round().max(0.0);
    DeadtimeEstimate {
        td_estimate: td,
        td_uncertainty: unc,
        td_hat_suggested: (n * period * 1e6).round() / 1e6,
        period,
        search: [tau_min, tau_max],
        samples: rows,
        effective_samples: n_eff,
        r_squared: r2,
        curve,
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

/// Identifies the deadtime and the predictor's error of a loaded run.
pub fn identify(run: &LoadedRun, opts: &DeadtimeOptions) -> Result<Identification> {
    let r = run.require_run()?;
    let file = run.file();
    let v_meas: Vec<f64> = r.ticks.iter().map(|m| m.v).collect();
    let fit =
        estimate_deadtime(&r.t, &r.u, &v_meas, opts).map_err(|why| AnalysisError::Identify {
            file: file.clone(),
            why,
        })?;
    let predictor = predictor_error(&r.p_hat, &r.p, r.horizon, fit.period);
    Ok(Identification {
        file,
        td_estimate: fit.td_estimate,
        td_uncertainty: fit.td_uncertainty,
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

    /// A first-order velocity plant driven through a pure delay of `td` (substeps of
    /// 1e-4 s), sampled every 10 ms.
    fn synthetic(td: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let period = 0.01;
        let h = 1e-4;
        let n = 1500;
        let sub = 100;
        let nd = (td / h).round() as usize;
        let mut hist = vec![0.0; n * sub + nd + 1];
        let (mut t, mut u, mut v) = (Vec::new(), Vec::new(), Vec::new());
        let mut w = 0.0f64;
        for k in 0..n {
            let cmd = if (k / 150) % 2 == 0 { 1.0 } else { -0.5 }
                * (1.0 + 0.3 * ((k as f64) * 0.07).sin());
            t.push(k as f64 * period);
            v.push(w);
            u.push(cmd);
            for s in 0..sub {
                let i = k * sub + s;
                hist[i] = cmd;
                let ud = if i >= nd { hist[i - nd] } else { 0.0 };
                w += h * (2.0 * ud - 4.0 * w);
            }
        }
        (t, u, v)
    }

    #[test]
    fn finds_a_pure_delay() {
        for td in [0.05, 0.2, 0.333] {
            let (t, u, v) = synthetic(td);
            let e = estimate_deadtime(&t, &u, &v, &DeadtimeOptions::default()).expect("fits");
            assert!(
                (e.td_estimate - td).abs() < 0.005,
                "td {td}: estimate {} ± {}",
                e.td_estimate,
                e.td_uncertainty
            );
            assert!(e.td_uncertainty > 0.0 && e.td_uncertainty < 0.05);
        }
    }

    #[test]
    fn refuses_what_it_cannot_tell() {
        let t: Vec<f64> = (0..500).map(|k| k as f64 * 0.01).collect();
        let z = vec![0.0; 500];
        assert!(estimate_deadtime(&t, &z, &z, &DeadtimeOptions::default()).is_err());
        assert!(
            estimate_deadtime(&t[..10], &z[..10], &z[..10], &DeadtimeOptions::default()).is_err()
        );
    }

    #[test]
    fn huge_or_fine_searches_are_refused_not_hung() {
        let (t, u, v) = synthetic(0.2);
        for (tau_max, step) in [(1e300, 1e-3), (f64::MAX, 1e-3), (0.5, 1e-12)] {
            let opts = DeadtimeOptions {
                tau_max,
                step,
                ..DeadtimeOptions::default()
            };
            let e = estimate_deadtime(&t, &u, &v, &opts).expect_err("refused");
            assert!(e.contains("too few") || e.contains("fits"), "{e}");
        }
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
