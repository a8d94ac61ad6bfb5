//! Plant calibration: the parameters of replay's plant (`paper-swing`) fitted to recorded
//! trials, so that a counterfactual runs on a plant that behaves like the machine.
//!
//! Every log's recorded commands are fed open loop through the plant from rest (each log
//! with its own sample-to-valve latency), and one parameter vector (and one gyro bias) is
//! fitted to all their measured velocities together by the Levenberg-Marquardt machinery
//! `identify` uses ([`crate::identify::plant_fit`]): a coarse grid over the deadtime, then
//! all free parameters, with bounds, standard errors and correlations from the Jacobian
//! (sandwich, Newey-West).
//!
//! The plant file's `td` is the loop's delay as closed-loop replay models it: replay
//! applies a command at its tick and measures at the tick, so the valve deadtime the fit
//! finds plus the median sample-to-valve latency of the logs (0 for `excavlog sim`
//! logs). The fitted gyro bias becomes the plant's `gyro_bias`.
//!
//! With the model `swing-compressible` the same fit runs on that model (the compressible
//! oil, the spool, the friction; parameters also `bulk_modulus`, `coulomb_friction`,
//! `viscous_friction`), from the log's own machine parameters when it was recorded on
//! that model, else from its defaults; its plant file names `swing-compressible` with a
//! `[plant.compressible]` table, and replay runs that model. Each evaluation simulates the
//! model (about 25 ms for 12 s), so its deadtime grid is coarser (10 ms).
//!
//! A parameter is reported as not identifiable from the given logs when it stopped at a
//! bound, when its 95 % interval is wider than a fifth of its value (the deadtime: wider
//! than 20 ms), or when it is correlated beyond 0.98 with another free parameter (the logs
//! cannot tell the two apart). Its fitted value is still written, with the warning.

use crate::identify::plant_fit::{FitData, FitOptions, FitParam, FitResult, PlantFit};
use crate::identify::{measured_velocity, period_of, plant_of, sample_to_valve_latency};
use crate::{AnalysisError, LoadedRun};
use plant::{CompressibleParams, MachineKind};
use runlog::plant_file::{FittedParam, PlantFile, Provenance, SourceLog};
use runlog::PlantInfo;
use serde::Serialize;

/// Settings of a calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// The model fitted: replay's `paper-swing` (default) or `swing-compressible`.
    pub model: MachineKind,
    /// Free parameters (`td` must be one).
    pub free: Vec<FitParam>,
    /// Largest deadtime searched [s].
    pub td_max: f64,
    /// Step of the deadtime's coarse grid [s].
    pub grid_step: f64,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        Self {
            model: MachineKind::PaperSwing,
            free: vec![FitParam::Td, FitParam::Bias, FitParam::JUp],
            td_max: 1.0,
            grid_step: 2e-3,
        }
    }
}

/// Correlation beyond which two free parameters are reported as not separable.
pub const MAX_CORRELATION: f64 = 0.98;
/// Largest 95 % half-width of a plant parameter still called identified, as a fraction of
/// its value.
pub const MAX_REL_HALF_WIDTH: f64 = 0.2;
/// Largest 95 % half-width of the deadtime still called identified [s].
pub const MAX_TD_HALF_WIDTH: f64 = 0.02;

/// A calibrated plant.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    /// The plant file to write (the fitted plant and its provenance).
    pub plant_file: PlantFile,
    /// The fit.
    pub fit: FitResult,
    /// Sample-to-valve latency of each log [s], in the order given.
    pub latency: Vec<f64>,
    /// Latency added to the fitted deadtime in the plant's `td` [s].
    pub latency_added: f64,
    /// What the fit could not pin down, and other things to know.
    pub warnings: Vec<String>,
}

fn input(file: String, why: impl Into<String>) -> AnalysisError {
    AnalysisError::Input {
        file,
        why: why.into(),
    }
}

/// One log's data for the fit, checked.
fn fit_data(run: &LoadedRun, td_max: f64) -> Result<FitData, AnalysisError> {
    let file = run.file();
    let r = run.require_run()?;
    let (v, mask) = measured_velocity(r);
    let n = r.t.len();
    if let Some(i) = (0..n).find(|&i| !(r.t[i].is_finite() && r.u[i].is_finite())) {
        return Err(input(
            file,
            format!("tick {i} has a non-finite time or command"),
        ));
    }
    let period =
        (period_of(&r.t).map_err(|e| input(file.clone(), e.to_string()))? * 1e6).round() / 1e6;
    let need = (td_max / period).ceil() * 3.0 + 50.0;
    if need > n as f64 {
        return Err(input(
            file,
            format!("{n} ticks are too few to fit a deadtime up to {td_max} s (at least {need})"),
        ));
    }
    if r.u.iter().all(|x| x.abs() < 1e-9) {
        return Err(input(
            file,
            "the command is 0 throughout: nothing excites the plant",
        ));
    }
    let latency = sample_to_valve_latency(run);
    Ok(FitData {
        period,
        u: r.u.clone(),
        v,
        mask,
        latency,
    })
}

/// Fits replay's plant to `runs` (at least one).
pub fn calibrate(
    runs: &[LoadedRun],
    opts: &CalibrateOptions,
) -> Result<Calibration, AnalysisError> {
    let first = runs
        .first()
        .ok_or_else(|| input("calibrate".into(), "no log given"))?;
    if !opts.free.contains(&FitParam::Td) {
        return Err(input(
            "calibrate".into(),
            "the free parameters must include `td`",
        ));
    }
    if !(opts.td_max.is_finite() && opts.td_max > 0.0 && opts.td_max <= 10.0) {
        return Err(input(
            "calibrate".into(),
            format!("largest deadtime {} s must be in (0, 10] s", opts.td_max),
        ));
    }
    let data = runs
        .iter()
        .map(|r| fit_data(r, opts.td_max))
        .collect::<Result<Vec<_>, _>>()?;
    let base = plant_of(first);
    let mut warnings = Vec::new();
    if let Some(other) = runs.iter().skip(1).find(|r| plant_of(r) != base) {
        warnings.push(format!(
            "the logs name different plants: start values and fixed parameters are {}'s, not {}'s",
            first.file(),
            other.file()
        ));
    }
    let compressible = opts.model == MachineKind::SwingCompressible;
    let fopts = FitOptions {
        free: opts.free.clone(),
        td_range: [0.0, opts.td_max],
        grid_step: if compressible {
            opts.grid_step.max(0.01)
        } else {
            opts.grid_step
        },
        max_iter: 50,
    };
    let base_c = if compressible {
        let (c, from_log) = compressible_of(first);
        if !from_log {
            warnings.push(format!(
                "{} was not recorded on swing-compressible: start values and fixed parameters are the model's defaults",
                first.file()
            ));
        }
        Some(c)
    } else {
        None
    };
    let failed =
        |e: crate::identify::IdentifyError| input(first.file(), format!("the fit failed: {e}"));
    let fit = match base_c {
        Some(c) => PlantFit::new_compressible(c, &data, &fopts)
            .map_err(failed)?
            .fit()
            .map_err(failed)?,
        None => PlantFit::new(base, &data, &fopts).fit().map_err(failed)?,
    };

    let mut latencies: Vec<f64> = data.iter().map(|d| d.latency).collect();
    let latency: Vec<f64> = latencies.clone();
    latencies.sort_by(f64::total_cmp);
    let latency_added = latencies[latencies.len() / 2];
    let mut params = base;
    let mut fitted_c = base_c;
    for (p, e) in opts.free.iter().zip(&fit.params) {
        match (p, fitted_c.as_mut()) {
            (FitParam::Td, Some(c)) => c.td = e.value + latency_added,
            (FitParam::Bias, Some(c)) => c.gyro_bias = e.value,
            (other, Some(c)) => other.set_compressible(c, e.value),
            (FitParam::Td, None) => params.td = e.value + latency_added,
            (FitParam::Bias, None) => params.realism.gyro_bias = e.value,
            (other, None) => other.set(&mut params, e.value),
        }
    }
    // The deadtime line holds whole substeps: the plant rounds `td` to its step.
    let invalid = |e: hydraulics::ParamError| {
        input(
            first.file(),
            format!("the fitted plant is not valid ({e}): fix a parameter with --params"),
        )
    };
    params.validate().map_err(invalid)?;
    if let Some(c) = &fitted_c {
        c.validate().map_err(invalid)?;
    }
    warnings.extend(identifiability(&opts.free, &fit));
    if fit.r_squared < 0.5 {
        warnings.push(format!(
            "the fitted plant explains {:.0} % of the measured velocity's variance: a start value is probably far off (the log's plant metadata gives them)",
            100.0 * fit.r_squared.max(0.0)
        ));
    }
    let provenance = Provenance {
        tool: format!("excavlog {} calibrate", env!("CARGO_PKG_VERSION")),
        logs: runs
            .iter()
            .zip(&data)
            .map(|(r, d)| SourceLog {
                file: r.file(),
                run_id: Some(r.run_id.clone()),
                ticks: d.mask.iter().filter(|m| **m).count(),
            })
            .collect(),
        params: fit
            .params
            .iter()
            .map(|e| FittedParam {
                name: e.name.to_string(),
                start: e.start,
                value: e.value,
                std_error: e.std_error,
            })
            .collect(),
        rms_before: fit.rms_start,
        rms_after: fit.rms_after,
        r_squared: fit.r_squared,
        samples: fit.samples,
        latency_added,
        warnings: warnings.clone(),
    };
    Ok(Calibration {
        plant_file: PlantFile {
            plant: PlantInfo {
                name: opts.model.name().to_string(),
                params,
                compressible: fitted_c,
            },
            calibration: Some(provenance),
        },
        fit,
        latency,
        latency_added,
        warnings,
    })
}

/// `swing-compressible`'s parameters of the machine `run` was recorded on (metadata
/// `machine`), and whether the log had them; else the model's defaults.
fn compressible_of(run: &LoadedRun) -> (CompressibleParams, bool) {
    let from_log = run
        .log
        .metadata()
        .get(schema::keys::MACHINE)
        .and_then(|j| serde_json::from_str::<serde_json::Value>(j).ok())
        .filter(|v| v["model"] == plant::COMPRESSIBLE_NAME)
        .and_then(|v| serde_json::from_value::<CompressibleParams>(v["params"].clone()).ok());
    match from_log {
        Some(c) => (c, true),
        None => (CompressibleParams::default(), false),
    }
}

/// The warnings for the parameters `fit` does not pin down (see the module's criterion).
pub fn identifiability(free: &[FitParam], fit: &FitResult) -> Vec<String> {
    let mut out = Vec::new();
    for (i, (p, e)) in free.iter().zip(&fit.params).enumerate() {
        let half = 1.96 * e.std_error;
        let why = if e.at_bound && *p == FitParam::Td {
            Some(format!(
                "stopped at the end of the searched range ({:.4} s; see --max-delay)",
                e.value
            ))
        } else if e.at_bound {
            Some(format!(
                "stopped at its bound ({:.4e}, a factor 1000 from its start)",
                e.value
            ))
        } else if *p == FitParam::Td && half > MAX_TD_HALF_WIDTH {
            Some(format!(
                "95 % interval ±{:.1} ms, wider than ±{:.0} ms",
                half * 1e3,
                MAX_TD_HALF_WIDTH * 1e3
            ))
        } else if !matches!(p, FitParam::Td | FitParam::Bias)
            && half > MAX_REL_HALF_WIDTH * e.value.abs()
        {
            Some(format!(
                "95 % interval ±{:.0} % of its value, wider than ±{:.0} %",
                100.0 * half / e.value.abs().max(1e-300),
                100.0 * MAX_REL_HALF_WIDTH
            ))
        } else {
            let partner = (0..free.len())
                .filter(|&j| j != i)
                .map(|j| (j, fit.correlation[i][j]))
                .filter(|(_, c)| c.abs() > MAX_CORRELATION)
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
            partner.map(|(j, c)| {
                format!(
                    "correlated {c:+.3} with `{}`: these logs cannot tell the two apart",
                    free[j].name()
                )
            })
        };
        if let Some(why) = why {
            out.push(format!(
                "`{}` is not identifiable from these logs: {why}",
                e.name
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::plant_fit::compressible_velocity;

    /// `swing-compressible` fitted from its defaults to a response of the same model with
    /// another deadtime, bulk modulus and inertia recovers them.
    #[test]
    fn a_compressible_fit_recovers_the_parameters_from_the_defaults() {
        let truth = CompressibleParams {
            j_up: 1.2e5,
            bulk_modulus: 1.2e9,
            ..CompressibleParams::default()
        };
        let u: Vec<f64> = (0..600)
            .map(|k| match k / 100 {
                0 => 0.0,
                1 | 4 => 0.6,
                2 => -0.4,
                _ => 0.15 * ((k as f64) * 0.07).sin(),
            })
            .collect();
        let mut v = Vec::new();
        compressible_velocity(&truth, 0.34, &u, 0.01, &mut v).expect("simulates");
        let data = [FitData {
            period: 0.01,
            mask: vec![true; u.len()],
            u,
            v,
            latency: 0.0,
        }];
        let opts = FitOptions {
            free: vec![FitParam::Td, FitParam::JUp, FitParam::BulkModulus],
            td_range: [0.0, 0.8],
            grid_step: 0.01,
            max_iter: 50,
        };
        let fit = PlantFit::new_compressible(CompressibleParams::default(), &data, &opts)
            .expect("fit")
            .fit()
            .expect("fits");
        let get = |p: FitParam| fit.get(p).expect("free").value;
        assert!((get(FitParam::Td) - 0.34).abs() < 1e-3, "{fit:?}");
        assert!((get(FitParam::JUp) / 1.2e5 - 1.0).abs() < 1e-2, "{fit:?}");
        assert!(
            (get(FitParam::BulkModulus) / 1.2e9 - 1.0).abs() < 2e-2,
            "{fit:?}"
        );
        assert!(fit.rms_after < 1e-2 * fit.rms_start, "{fit:?}");
    }
}
